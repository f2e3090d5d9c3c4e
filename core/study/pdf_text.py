"""Text as it goes into the PDF report: always text (a '$' is a dollar, never matplotlib's mathtext), on one
line (a note's line breaks and control characters cannot overprint the next row), cut with a visible mark, and
drawn in fonts that have its glyphs: DejaVu Sans, then any installed font that has the characters it lacks (CJK
notes in a CJK font); a character no installed font has is shown as '?', without matplotlib's glyph warnings."""

from __future__ import annotations

import contextlib
import logging
import re
import textwrap
import unicodedata
import warnings
from functools import lru_cache

import matplotlib
from matplotlib import font_manager

BASE_FONT = "DejaVu Sans"
CUT_MARK = "\u2026"  # the ellipsis: DejaVu Sans has it
MISSING_GLYPH = "?"


@lru_cache(maxsize=None)
def _charmap(path: str) -> frozenset:
    """The code points a font file has glyphs for (empty when it cannot be read)."""
    from matplotlib.ft2font import FT2Font

    try:
        return frozenset(FT2Font(path).get_charmap())
    except (OSError, RuntimeError, ValueError):
        return frozenset()


def _font_file(family: str) -> str | None:
    """The file matplotlib draws family's regular face from (None when it has none by that name)."""
    try:
        return font_manager.findfont(font_manager.FontProperties(family=family), fallback_to_default=False)
    except ValueError:
        return None


@lru_cache(maxsize=64)
def _fonts_for(needed: frozenset) -> tuple[tuple[str, ...], frozenset]:
    """(font family names to draw with, first the base font; the code points none of them has)."""
    families, lacking = [BASE_FONT], set(needed) - _charmap(_font_file(BASE_FONT) or "")
    # matplotlib's Last Resort font has every code point, as boxes: that is what is to be avoided
    names = sorted({f.name for f in font_manager.fontManager.ttflist} - {BASE_FONT})
    for name in names if lacking else []:
        with quiet_glyphs():
            path = _font_file(name)
        if name.startswith("Last Resort") or path is None:
            continue
        has = lacking & _charmap(path)
        if has:
            families.append(name)
            lacking -= has
        if not lacking:
            break
    return tuple(families), frozenset(lacking)


def _printable(text: str) -> str:
    """One line: line breaks and tabs become spaces, other control and format characters (ESC, bidi
    controls, zero-width) are left out."""
    out = []
    for ch in str(text):
        category = unicodedata.category(ch)
        if ch in "\r\n\t\v\f\u2028\u2029\x85":
            out.append(" ")
        elif category not in ("Cc", "Cf", "Cs", "Co", "Cn"):
            out.append(ch)
    return re.sub(" {2,}", " ", "".join(out)).strip()


class PdfText:
    """The fonts and the character substitution for one report's texts (give every text the report will
    draw): families for rcParams, and text() / lines() making each text safe to draw with them."""

    def __init__(self, texts):
        needed = frozenset(ord(ch) for t in texts for ch in _printable(t) if ord(ch) > 126)
        self.families, self.lacking = _fonts_for(needed)

    def text(self, value, limit: int | None = None) -> str:
        """value as one safe line, cut to limit characters with the cut mark."""
        line = "".join(MISSING_GLYPH if ord(ch) in self.lacking else ch for ch in _printable(value))
        if limit is not None and len(line) > limit:
            line = line[:limit - 1].rstrip() + CUT_MARK
        return line

    def lines(self, value, width: int, max_lines: int) -> list[str]:
        """value wrapped to lines of width characters, at most max_lines (the last then ends in the mark)."""
        chunks = textwrap.wrap(self.text(value), width, break_long_words=True) or [""]
        if len(chunks) > max_lines:
            chunks = chunks[:max_lines]
            chunks[-1] = chunks[-1][:width - 1].rstrip() + CUT_MARK
        return chunks

    @contextlib.contextmanager
    def drawing(self):
        """Inside: every Text made keeps its string as plain text (never mathtext) and these fonts, drawn
        wherever it is saved later."""
        with matplotlib.rc_context({"text.parse_math": False, "font.family": list(self.families)}), quiet_glyphs():
            yield


@contextlib.contextmanager
def quiet_glyphs():
    """matplotlib's warnings of a glyph missing from a font, and its font search's log lines (a CJK font with
    no bold face for a bold title), are not shown: PdfText substituted what no font has, and a text it was not
    given draws as a box and says nothing."""
    log = logging.getLogger("matplotlib.font_manager")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=r".*[Gg]lyph .* missing from")
            yield
    finally:
        log.setLevel(level)
