"""The README and the pages in docs/ point only at what the repository holds: every relative link (and image)
resolves to a file or folder, and every Python file named in code spans exists."""

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
CODE_PATH = re.compile(r"`((?:core|app|tests|benchmarks|examples|calibration_targets)/[\w./-]+\.(?:py|json|md))\b")


def broken_links(page: Path) -> list[str]:
    text = page.read_text(encoding="utf-8")
    text = re.sub(r"```.*?```", "", text, flags=re.S)  # code blocks hold no links
    broken = []
    for target in LINK.findall(text):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue  # a web address or an anchor in the page
        path = target.split("#", 1)[0]
        if not (page.parent / path).exists():
            broken.append(target)
    return broken


def missing_code_paths(page: Path) -> list[str]:
    return [p for p in CODE_PATH.findall(page.read_text(encoding="utf-8")) if not (REPO / p).exists()]


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_every_relative_link_resolves(page):
    assert broken_links(page) == [], f"{page.relative_to(REPO)} links to what is not in the repository"


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_every_file_named_in_code_exists(page):
    assert missing_code_paths(page) == [], f"{page.relative_to(REPO)} names files that are not in the repository"


def test_the_checks_see_a_broken_link_and_a_missing_file(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("[ok](page.md) [web](https://example.org) [gone](docs/nothing.md#part) ![pic](no.png)\n"
                    "```\n[in code](not-a-link.md)\n```\n`core/api.py` and `core/no_such_module.py: f`\n",
                    encoding="utf-8")
    assert broken_links(page) == ["docs/nothing.md#part", "no.png"]
    assert missing_code_paths(page) == ["core/no_such_module.py"]


def test_the_readme_stays_a_first_read():
    text = (REPO / "README.md").read_text(encoding="utf-8")
    assert "make run" in text and "make test" in text
    assert len(text.splitlines()) <= 180, "the README grew: put the depth in a page under docs/"
