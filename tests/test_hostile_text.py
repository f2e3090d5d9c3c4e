"""Text is inert everywhere it lands (issue 36): a spreadsheet never runs a note as a formula however it is
disguised, a subject ID is one folder on every disk, a terminal never runs a note's escapes, the PDF shows text
as text on its own lines in fonts that have its glyphs, and the command line survives closed or full outputs,
an ASCII locale and an unwritable HOME."""

import json
import os
import subprocess
import warnings

import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.text import Text

from app.cli import main, terminal_text
from core.errors import InputError
from core.study.pdf_text import PdfText
from core.study.report import safe_cell, write_subject_report
from core.study.report_pdf import subject_report_pages, write_subject_pdf
from core.study.store import Study

from test_hard_conditions import CLI, REPO, _env


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


# --- the CSV's formula guard, as a spreadsheet reads a cell --------------------------------------------------

DISGUISED_FORMULAS = [
    "\u00a0=1+1", "\u202f=1", "\u2007=1", "\u200b=1", "\u200c=1", "\u200d-1", "\u2060=1", "\ufeff=1",
    "\u202e=1", "\u2066@x", "\u200e+1", "\u061c=1", "\x7f=1", "\x85=1", "\u2028=1", "\u2029+1", "\u0301=1",
    "\u20dd=1", "\u00ad=1", "\u180e=1", "\ufe66cmd", "\ufe62 1", "\ufe63 1", "\ufe6bx", "\u207c1", "\u208c1",
    "\u207a1", "\u208a1", "\u207b1", "\u208b1", "\u3164=1", "\u2800=1", "\u00a0\u200b\ufeff=HYPERLINK(x)",
    "\u2212 1",
]


@pytest.mark.parametrize("note", DISGUISED_FORMULAS, ids=[ascii(n)[1:7] for n in DISGUISED_FORMULAS])
def test_a_formula_behind_characters_that_print_nothing_or_compatibility_forms_is_guarded(note):
    assert safe_cell(note) == "'" + note


@pytest.mark.parametrize("note", ["fine", "1 = 1", "\u00e9t\u00e9", "cost $5 and $10", "k\u00b2 went up",
                                  "\u00a0right ankle", "S01 \u2212 left"])
def test_notes_that_are_no_formula_stay_as_they_are(note):
    assert safe_cell(note) == note


def test_the_report_csv_guards_a_disguised_note(tmp_path):
    with Study(tmp_path / "st") as st:
        st.add_subject("S01", 70.0, 1.7, "\u200b\ufe66HYPERLINK(\"http://x\")")
        write_subject_report(st, "S01", tmp_path / "r.csv")
    text = (tmp_path / "r.csv").read_text(encoding="utf-8-sig")
    assert "notes,\"'\u200b\ufe66HYPERLINK" in text


# --- subject IDs: one printable name, one folder on every disk ------------------------------------------------

@pytest.mark.parametrize("subject_id, said", [
    ("S01\n", "it holds '\\n'"), ("S01\r", "it holds '\\r'"), ("S\u200b01", "it holds"), ("S01\t", "it holds"),
    ("CON", "device name on Windows"), ("nul", "device name on Windows"), ("COM1", "device name on Windows"),
    ("lpt9.txt", "device name on Windows"), ("Aux.1", "device name on Windows"), ("PRN ", "dot or a space"),
    ("S01.", "dot or a space"), ("S01 ", "dot or a space"), ("S01..", "dot or a space"),
])
def test_subject_ids_that_are_not_one_plain_folder_name_are_refused(tmp_path, subject_id, said):
    with Study(tmp_path / "st") as st:
        with pytest.raises(InputError, match="subject ID") as exc:
            st.add_subject(subject_id, 70.0, 1.7)
        assert said in str(exc.value)
        assert st.subjects() == []
    assert not (tmp_path / "st" / "trials").exists()


def test_ids_differing_only_in_case_are_one_folder_on_many_disks_and_refused(tmp_path, capsys):
    study = tmp_path / "st"
    add = ["subject", "add", "--study", study, "--mass-kg", "70", "--height-m", "1.7"]
    assert run(capsys, *add, "--id", "S01")[0] == 0
    code, _, err = run(capsys, "subject", "add", "--study", study, "--id", "s01", "--mass-kg", "70",
                       "--height-m", "1.7")
    assert code == 2 and "only in upper and lower case" in err and "'S01'" in err
    with Study(study) as st:
        assert [s.id for s in st.subjects()] == ["S01"]
        for fine in ("COM10", "CONSOLE", "S.01", "A-1_b 2"):  # near the reserved names, yet plain names
            st.add_subject(fine, 70.0, 1.7)


# --- the terminal ---------------------------------------------------------------------------------------------

def test_subject_list_prints_a_notes_escapes_and_line_breaks_inert(tmp_path, capsys):
    study = tmp_path / "st"
    note = "a\x1b]0;pwned\x07b\x1b[2J\rc\nS99: 1 kg, 1 m; 99 trials, 99 accepted\u202e\x9b"
    assert run(capsys, "subject", "add", "--study", study, "--id", "S01", "--mass-kg", "70", "--height-m", "1.7",
               "--notes", note)[0] == 0
    code, out, _ = run(capsys, "subject", "list", "--study", study)
    assert code == 0
    assert out.count("\n") == 1 and out.startswith("S01: 70 kg")  # one subject, one line
    assert not any(ch in out for ch in "\x1b\x07\r\u202e\x9b")
    assert "\\x1b]0;pwned\\x07" in out and "\\u202e" in out
    code, out, _ = run(capsys, "subject", "list", "--study", study, "--json")
    assert json.loads(out)["subjects"][0]["notes"] == note and "\x1b" not in out  # the JSON keeps it, escaped


def test_an_error_naming_a_hostile_path_is_one_inert_line(tmp_path, capsys):
    code, out, err = run(capsys, "report", "--study", tmp_path / "x\x1b[2J\ny", "--subject", "S01", "--out",
                         tmp_path / "r.csv")
    assert code == 2 and err.count("\n") == 1 and "\x1b" not in err and "\\x1b[2J\\ny" in err


@pytest.mark.parametrize("text, shown", [("a\x1bb", "a\\x1bb"), ("x\ry", "x\\ry"), ("\x08", "\\x08"),
                                         ("\x7f", "\\x7f"), ("\u2028", "\\u2028"), ("tab\tok", "tab\tok"),
                                         ("caf\u00e9 \u4e2d", "caf\u00e9 \u4e2d")])
def test_terminal_text_escapes_only_what_a_terminal_would_act_on(text, shown):
    assert terminal_text(text) == shown


# --- the command line's outputs and locale --------------------------------------------------------------------

def _cli(args, **kw):
    return subprocess.run(CLI + [str(a) for a in args], cwd=REPO, env=_env(**kw.pop("env", {})),
                          capture_output=True, text=True, timeout=120, **kw)


@pytest.mark.slow
def test_a_closed_or_full_standard_output_is_said_and_the_subject_is_added(tmp_path):
    study = tmp_path / "st"
    add = ["subject", "add", "--study", study, "--mass-kg", "70", "--height-m", "1.7"]
    closed = subprocess.run(CLI + [str(a) for a in add] + ["--id", "S01"], cwd=REPO, env=_env(), stdout=None,
                            stderr=subprocess.PIPE, text=True, timeout=120, close_fds=True,
                            preexec_fn=lambda: os.close(1))
    assert closed.returncode == 2
    assert "output could not be written (standard output is closed)" in closed.stderr
    assert "S01: 70 kg, 1.7 m added" in closed.stderr and closed.stderr.count("\n") == 1, closed.stderr
    with open("/dev/full", "w") as full:
        proc = subprocess.run(CLI + [str(a) for a in add] + ["--id", "S02"], cwd=REPO, env=_env(), stdout=full,
                              stderr=subprocess.PIPE, text=True, timeout=120)
    assert proc.returncode == 2
    assert "No space left on device" in proc.stderr and "S02: 70 kg, 1.7 m added" in proc.stderr
    assert proc.stderr.count("\n") == 1, proc.stderr
    listed = _cli(["subject", "list", "--study", study])
    assert listed.stdout.startswith("S01: 70 kg") and "S02: 70 kg" in listed.stdout


@pytest.mark.slow
def test_a_closed_standard_error_leaves_the_exit_status_as_it_is(tmp_path):
    args = ["report", "--study", tmp_path / "absent", "--subject", "S01", "--out", tmp_path / "r.csv"]
    shown = _cli(args)
    closed = subprocess.run(CLI + [str(a) for a in args], cwd=REPO, env=_env(), stdout=subprocess.PIPE,
                            timeout=120, preexec_fn=lambda: os.close(2))
    assert shown.returncode == closed.returncode == 2


@pytest.mark.parametrize("env", [{"PYTHONIOENCODING": "ascii"}, {"LC_ALL": "C", "PYTHONUTF8": "0",
                                                                 "PYTHONCOERCECLOCALE": "0"}])
@pytest.mark.slow
def test_an_ascii_terminal_gets_escapes_for_what_it_cannot_show(tmp_path, env):
    study = tmp_path / "st"
    add = _cli(["subject", "add", "--study", study, "--id", "S01", "--mass-kg", "70", "--height-m", "1.7",
                "--notes", "\u00e9t\u00e9 \u4e2d"], env=env)
    assert add.returncode == 0 and add.stderr == "", add.stderr
    listed = _cli(["subject", "list", "--study", study], env=env)
    assert listed.returncode == 0 and "UnicodeEncodeError" not in listed.stderr
    assert "\u00e9t\u00e9" in listed.stdout or "\\xe9t\\xe9 \\u4e2d" in listed.stdout
    with Study(study) as st:
        assert st.subject("S01").notes == "\u00e9t\u00e9 \u4e2d"


@pytest.mark.slow
def test_an_unwritable_home_prints_no_matplotlib_warning(tmp_path, run_read_only):
    home = tmp_path / "home"
    home.mkdir()
    study = tmp_path / "st"
    with Study(study) as st:
        st.add_subject("S01", 70.0, 1.7)
    proc = run_read_only([REPO, home], CLI + ["report", "--study", study, "--subject", "S01", "--pdf",
                                              tmp_path / "r.pdf"], cwd=home, env=_env(HOME=str(home)), timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == "" and (tmp_path / "r.pdf").stat().st_size > 0


@pytest.mark.parametrize("args, said", [
    (["demo", "--seed", "-1"], "--seed must be a whole number from 0 to 4294967295, got -1"),
    (["demo", "--seed", "1.5"], "--seed must be a whole number"),
    (["demo", "--sway-deg", "nan"], "--sway-deg must be a finite number, got nan"),
    (["demo", "--sway-deg", "inf"], "--sway-deg must be a finite number"),
    (["reanalyze", "--study", "x", "--jobs", "0"], "--jobs must be a whole number from 1 to 64, got 0"),
    (["reanalyze", "--study", "x", "--jobs", "-3"], "--jobs must be a whole number from 1 to 64, got -3"),
    (["reanalyze", "--study", "x", "--jobs", "9" * 20], "--jobs must be a whole number from 1 to 64"),
    (["subject", "add", "--study", "x", "--id", "S", "--mass-kg", "0", "--height-m", "1.7"],
     "mass 0 kg is outside 20-250 kg"),
    (["subject", "add", "--study", "x", "--id", "S", "--mass-kg", "300", "--height-m", "1.7"],
     "mass 300 kg is outside 20-250 kg"),
    (["subject", "add", "--study", "x", "--id", "S", "--mass-kg", "70", "--height-m", "0.3"],
     "height 0.3 m is outside 0.8-2.3 m"),
])
def test_command_line_numbers_outside_what_works_are_refused_with_the_real_limit(tmp_path, capsys, monkeypatch,
                                                                                  args, said):
    monkeypatch.chdir(tmp_path)
    code, out, err = run(capsys, *args)
    assert code == 2 and said in err and err.count("\n") == 1, err
    assert not (tmp_path / "x").exists()


def test_the_command_lines_limits_are_the_modules_own():
    from app import cli
    from core.analysis.terms import MASS_RANGE_KG
    from core.study.store import HEIGHT_RANGE_M

    assert cli.MASS_RANGE_KG == MASS_RANGE_KG and cli.HEIGHT_RANGE_M == HEIGHT_RANGE_M


# --- the PDF --------------------------------------------------------------------------------------------------

def _texts(figures) -> list[Text]:
    cells = [c.get_text() for f in figures for ax in f.axes for table in ax.tables
             for c in table.get_celld().values()]
    return [t for f in figures for t in f.findobj(Text)] + cells


@pytest.fixture
def hostile_study(tmp_path):
    folder = tmp_path / "study $5 and $10"
    st = Study(folder)
    yield st
    st.close()


@pytest.mark.parametrize("note", ["cost $5 and $10", "$\\frac{", "$x^2$ and $", "a $ b \\$ c $$"])
def test_dollars_in_a_note_and_the_study_folder_are_printed_as_written(hostile_study, tmp_path, note):
    hostile_study.add_subject("S01", 70.0, 1.7, note)
    pages, _ = subject_report_pages(hostile_study, "S01")
    texts = _texts(pages)
    assert any(t.get_text() == note for t in texts)
    assert any(t.get_text() == "study $5 and $10" for t in texts)
    assert not any(t.get_parse_math() for t in texts if "$" in t.get_text())
    write_subject_pdf(hostile_study, "S01", tmp_path / "r.pdf")  # "$\frac{" was a ValueError of mathtext
    assert (tmp_path / "r.pdf").read_bytes().startswith(b"%PDF")


def test_a_multi_line_or_long_note_wraps_on_its_own_lines_with_a_mark_where_cut(hostile_study):
    note = "first\nsecond\r\nthird\x1b[2J " + "word " * 200
    hostile_study.add_subject("S01", 70.0, 1.7, note)
    pages, _ = subject_report_pages(hostile_study, "S01")
    texts = _texts(pages)
    assert not any(ch in t.get_text() for t in texts for ch in "\n\r\x1b")
    shown = [t for t in texts if t.get_text().startswith(("first", "word"))]
    assert shown[0].get_text().startswith("first second third[2J word")
    assert 2 <= len(shown) <= 4 and shown[-1].get_text().endswith("\u2026")
    ys = [t.get_position()[1] for t in shown]
    assert all(a - b > 0.015 for a, b in zip(ys, ys[1:]))  # each a line of its own, none over another
    below = [t for t in texts if t.get_text() == "Study"]
    assert below and below[0].get_position()[1] < ys[-1] - 0.015


def test_a_forty_character_id_does_not_overprint_the_title(hostile_study):
    subject_id = "W" * 40
    hostile_study.add_subject(subject_id, 70.0, 1.7)
    pages, _ = subject_report_pages(hostile_study, subject_id)
    for fig in pages:
        renderer = FigureCanvasAgg(fig).get_renderer()
        header = [t for t in fig.texts if subject_id in t.get_text()]
        title = [t for t in fig.texts if t.get_fontsize() == 14]
        assert header and title
        a, b = header[0].get_window_extent(renderer), title[0].get_window_extent(renderer)
        assert not a.overlaps(b) and a.x1 <= fig.bbox.x1


def test_characters_no_installed_font_has_are_substituted_visibly_and_silently(hostile_study, tmp_path, capfd):
    note = "\u53f3\u8db3\u9996 right ankle \U0001f9b6"
    hostile_study.add_subject("S01", 70.0, 1.7, note)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        write_subject_pdf(hostile_study, "S01", tmp_path / "r.pdf")
        pages, _ = subject_report_pages(hostile_study, "S01")
    assert not [w for w in caught if "lyph" in str(w.message)]
    assert capfd.readouterr().err == ""
    pt = PdfText([note])
    texts = [t.get_text() for t in _texts(pages)]
    for ch in note:
        if ord(ch) in pt.lacking:
            assert not any(ch in t for t in texts)
        else:
            assert any(ch in t for t in texts)
    assert any("right ankle" in t for t in texts)
    assert "DejaVu Sans" in pt.families and not any(f.startswith("Last Resort") for f in pt.families)


def test_a_font_that_has_the_glyphs_the_base_font_lacks_is_chosen():
    from core.study import pdf_text

    base = pdf_text._charmap(pdf_text._font_file(pdf_text.BASE_FONT))
    found = None
    for candidate in ("\u2312", "\u037f", "\u2e80", "\u4e2d", "\u0e01", "\u05d0\u05b8"):
        if not all(ord(c) in base for c in candidate):
            pt = PdfText([candidate])
            if not pt.lacking:
                found = (candidate, pt)
                break
    if found is None:
        pytest.skip("no installed font has a glyph that DejaVu Sans lacks")
    candidate, pt = found
    assert len(pt.families) >= 2 and pt.families[0] == "DejaVu Sans"
    assert not any(f.startswith("Last Resort") for f in pt.families)
    assert pt.text(candidate) == candidate
