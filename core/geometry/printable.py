"""Printable checkerboards for a rig, as SVG at exact scale (1 SVG unit = 1 mm, page size in mm).

Each page carries one board with a white quiet zone, its id, and a 100 mm check bar: print at 100 % (no
"fit to page"), then measure the bar and a few squares; if they are off, the printer scaled the page.
"""

from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import escape

from core.errors import InputError
from core.files import ensure_dir
from core.geometry.rig import Board, Rig

CHECK_BAR_MM = 100.0


def board_svg(board: Board, *, margin_mm: float = 20.0, rig_name: str = "") -> str:
    s = board.square_mm
    w_board, h_board = board.cols * s, board.rows * s
    bar_space = 28.0
    width = w_board + 2 * margin_mm
    width = max(width, CHECK_BAR_MM + 2 * margin_mm)
    height = h_board + 2 * margin_mm + bar_space
    x0 = (width - w_board) / 2
    y0 = margin_mm
    rects = []
    for j in range(board.rows):
        for i in range(board.cols):
            if (i + j) % 2 == 0:  # the square at (0, 0) is black, as in the rig file
                rects.append(f'<rect x="{x0 + i * s:.3f}" y="{y0 + j * s:.3f}" width="{s:.3f}" height="{s:.3f}"/>')
    bar_y = y0 + h_board + 12.0
    bar_x = (width - CHECK_BAR_MM) / 2
    ticks = "".join(f'<line x1="{bar_x + t:.3f}" y1="{bar_y - 2:.3f}" x2="{bar_x + t:.3f}" y2="{bar_y + 4:.3f}" '
                    f'stroke="black" stroke-width="0.3"/>' for t in range(0, 101, 10))
    label = escape(f"{rig_name + ': ' if rig_name else ''}board {board.id}, {board.cols}x{board.rows} squares of "
                   f"{s:g} mm. Print at 100 %: the bar must measure {CHECK_BAR_MM:g} mm.")
    return (f'<?xml version="1.0" encoding="UTF-8"?>\n'
            f'<svg xmlns="http://www.w3.org/2000/svg" width="{width:.3f}mm" height="{height:.3f}mm" '
            f'viewBox="0 0 {width:.3f} {height:.3f}">\n'
            f'<rect x="0" y="0" width="{width:.3f}" height="{height:.3f}" fill="white"/>\n'
            f'<g fill="black">{"".join(rects)}</g>\n'
            f'<rect x="{bar_x:.3f}" y="{bar_y:.3f}" width="{CHECK_BAR_MM:.3f}" height="2" fill="black"/>{ticks}\n'
            f'<text x="{width / 2:.3f}" y="{bar_y + 10:.3f}" font-family="sans-serif" font-size="3.5" '
            f'text-anchor="middle">{label}</text>\n'
            f'</svg>\n')


def write_boards(rig: Rig, out_dir: str | Path) -> list[Path]:
    """One SVG per board (boards of one design share a file). Returns the paths written."""
    out = ensure_dir(out_dir)
    paths, done = [], set()
    for board in rig.boards:
        design = (board.cols, board.rows, board.square_mm)
        if design in done:
            continue
        done.add(design)
        count = sum(1 for b in rig.boards if (b.cols, b.rows, b.square_mm) == design)
        path = out / f"board_{board.cols}x{board.rows}_{board.square_mm:g}mm_print_{count}.svg"
        try:
            path.write_text(board_svg(board, rig_name=rig.name.split(":")[0]), encoding="utf-8")
        except OSError as exc:
            raise InputError(f"cannot write {path}: {exc.strerror or exc}") from exc
        paths.append(path)
    return paths
