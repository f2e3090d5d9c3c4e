"""A per-subject PDF a clinic can file and print: who (pseudonymous ID, mass, height, dates), with which
calibration and how good it was, every trial, the accepted trials' angle records with the fitted model, the
summary (mean ± SD, CV, the pooled estimate with its 95 % interval, the study's test-retest figures) and every
flag explained in words. Matplotlib's PDF canvas only (no GUI toolkit is loaded); A4 portrait."""

from __future__ import annotations

import hashlib
import json
import math
import struct
import textwrap
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from core.errors import InputError
from core.files import atomic_write, read_bytes_file
from core.geometry.calibration_io import calibration_verdict, utc_now
from core.study.report import (FLAG_LEGEND, SubjectSummary, WrittenReport, flag_codes, frame_counts_text,
                               refuse_study_file, subject_report)
from core.study.formatting import show_estimate, show_spread, trial_figures
from core.study.pdf_text import PdfText, quiet_glyphs
from core.study.records import FiledResult, FiledTrial, result_of
from core.study.sources import CALIBRATION_KEY, file_sha256, with_source_warnings
from core.study.store import Study
from core.study.subject_stats import (MAX_FRAMES_CSV_BYTES, QUANTITIES, FittedRecord, fitted_record_path,
                                      read_fitted_record_file, shared_error_text)

A4_IN = (8.27, 11.69)
TRIALS_PER_TABLE_PAGE = 28
PLOTS_PER_PAGE = 3
PRINT_DPI = 150  # a printed page: sharp enough for text at 7 pt, and drawn in a second
LABELS = {"k": ("k", "N m/rad"), "k_s": ("k_s", "N m/rad"), "b": ("b", "N m s/rad"), "k_freq": ("k_freq", "N m/rad"),
          "k_freq_corrected": ("k_freq corr.", "N m/rad")}


def _num(v, digits=1) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{digits}f}"


NOTE_LINES = 4  # a subject's notes on the first page, wrapped; more is cut with a mark (all of it is in the CSV)
NOTE_WIDTH = 64


def _page(title: str, subject_id: str, number: int) -> Figure:
    fig = Figure(figsize=A4_IN)
    fig.text(0.07, 0.965, title, fontsize=14, weight="bold")
    # on its own line above the title: a 40-character ID never runs into it
    fig.text(0.93, 0.988, f"{subject_id}  |  page {number}", fontsize=8, ha="right", color="0.35")
    fig.text(0.07, 0.02, "AnkleCam: effective ankle stiffness from hold-and-release (two webcams, DLT, "
             "release-model fit). Not a diagnosis: read with the clinical examination.", fontsize=7, color="0.4")
    return fig


def _mark_simulated(fig: Figure) -> None:
    """On every page of a report with simulated trials: a page printed alone still says it."""
    fig.text(0.93, 0.943, "SIMULATED: trials from the virtual lab, not from a person", fontsize=8.5, ha="right",
             weight="bold", color="white", bbox={"boxstyle": "square,pad=0.3", "facecolor": "#e65100",
                                                  "edgecolor": "none"})


def _table(fig: Figure, rect, cells, col_labels, *, font=8, col_widths=None):
    ax = fig.add_axes(rect)
    ax.axis("off")
    if not cells:
        ax.text(0, 1, "none", va="top", fontsize=font)
        return ax
    table = ax.table(cellText=cells, colLabels=col_labels, loc="upper left", cellLoc="left",
                     colWidths=col_widths)
    table.auto_set_font_size(False)
    table.set_fontsize(font)
    table.scale(1, 1.25)
    # a cell of several lines (a wrapped flag list) makes its row as tall as it needs, the rows below move down
    lines = [1] + [max(str(c).count("\n") + 1 for c in row) for row in cells]
    celld = table.get_celld()
    if max(lines) > 1:
        base = celld[(0, 0)].get_height()
        y = celld[(0, 0)].get_y()
        for row, n in enumerate(lines):
            for col in range(len(col_labels)):
                celld[(row, col)].set_height(base * n)
                celld[(row, col)].set_y(y - base * n)
            y -= base * n
    for (row, _), cell in celld.items():
        cell.set_edgecolor("0.8")
        if row == 0:
            cell.set_facecolor("0.92")
            cell.set_text_props(weight="bold")
    return ax


def _summary_page(pages: list, study: Study, subject, summary: SubjectSummary, trials: list[FiledTrial], pt: PdfText
                  ) -> None:
    fig = _page("Ankle stiffness and damping: subject report", pt.text(subject.id), 1)
    dates = summary.dates
    identity = [("Subject (pseudonymous ID)", pt.text(subject.id)), ("Mass", f"{subject.mass_kg:.1f} kg"),
                ("Height", f"{subject.height_m:.2f} m"),
                ("Trial dates", " to ".join(dict.fromkeys([dates[0], dates[-1]])) if dates else "no trials"),
                ("Trials", f"{summary.trials} recorded, {summary.accepted} accepted"),
                ("Notes", pt.lines(subject.notes or "-", NOTE_WIDTH, NOTE_LINES)),
                ("Study", pt.text(study.folder.name, 80)),
                ("Report made", utc_now()[:16].replace("T", " ") + " UTC")]
    y = 0.92
    for label, value in identity:
        fig.text(0.07, y, label, fontsize=9, color="0.35")
        for line in value if isinstance(value, list) else [value]:
            fig.text(0.34, y, line, fontsize=9)
            y -= 0.018
        y -= 0.004
    y -= 0.015
    fig.text(0.07, y, "Over the accepted trials", fontsize=11, weight="bold")
    pooled = summary.pooled
    cells = []
    for key in ("k", "k_s", "b", "k_freq_corrected"):
        d = summary.spreads[key]
        name, unit = LABELS[key]
        spread = show_spread(d.mean, d.sd, d.cv_percent)
        mean_sd = "-" if spread.mean is None else (f"{spread.mean} \u00b1 {spread.sd}" if spread.sd is not None
                                                   else str(spread.mean))
        shown = show_estimate(pooled.value(key), pooled.ci95(key)) if pooled is not None and key in QUANTITIES \
            else None
        pooled_text = f"{shown.value} ({shown.interval_text()})" if shown and shown.value is not None else "-"
        cells.append([f"{name} ({unit})", str(d.n), mean_sd, "-" if spread.cv_percent is None else
                      str(spread.cv_percent), pooled_text])
    _table(fig, [0.07, y - 0.125, 0.86, 0.115], cells,
           ["quantity", "n", "mean \u00b1 SD", "CV %", "pooled (95 % CI)"], col_widths=[0.22, 0.06, 0.22, 0.1, 0.4])
    y -= 0.135
    shared_error = shared_error_text(pooled)
    lines = ["k is the number to report: the effective ankle stiffness (k = k_s + m g h). k_s is the net stiffness "
             "beyond gravity, b the damping.",
             "The pooled estimate fits one b and one k_s to all accepted trials at once; its interval includes the "
             "spread between trials" + (f"; {shared_error}." if shared_error else "."),
             "k_freq corrected for damping is the cross-check from the natural frequency (FFT); "
             + (f"it differs from k by {summary.k_freq_vs_k_mean_abs_percent:.1f} % on average."
                if summary.k_freq_vs_k_mean_abs_percent is not None else "it was not available.")]
    if summary.pooled_note:
        lines.append("Pooled estimate: " + pt.text(summary.pooled_note, 160))
    for line in lines:
        for chunk in textwrap.wrap(line, 130):
            fig.text(0.07, y, chunk, fontsize=7.5)
            y -= 0.016
        y -= 0.006
    y -= 0.01
    fig.text(0.07, y, "Test-retest over the study", fontsize=11, weight="bold")
    retest = summary.retest
    if retest:
        cells = [[f"{LABELS[q][0]} ({LABELS[q][1]})", f"{r['icc']:.2f}",
                  f"{r['icc_ci95'][0]:.2f} to {r['icc_ci95'][1]:.2f}", _num(r["sem"]),
                  _num(r["mdc95"]), str(r["n_subjects"])] for q, r in retest.items()]
        _table(fig, [0.07, y - 0.1, 0.86, 0.09], cells, ["quantity", "ICC(3,1)", "95 % CI", "SEM", "MDC95",
                                                         "subjects"])
        y -= 0.115
        explained = ("ICC(3,1) over the day means of each subject's first two days; SEM = sqrt(MS error), in the "
                     "quantity's units; MDC95 = 1.96 x sqrt(2) x SEM: a change in one subject smaller than MDC95 is "
                     "within measurement error.")
        for chunk in textwrap.wrap(explained, 130):
            fig.text(0.07, y, chunk, fontsize=7.5)
            y -= 0.016
        y -= 0.01
    else:
        y -= 0.025
        fig.text(0.07, y, pt.text(summary.retest_note or "not available", 130), fontsize=8.5)
        y -= 0.03
    y -= 0.015
    fig.text(0.07, y, "Calibrations used", fontsize=11, weight="bold")
    cells = []
    for cal_id in sorted({t.used_calibration_id for t in trials} - {None}):
        try:
            cal = study.calibration(cal_id)
        except InputError as exc:
            cells.append([str(cal_id), "-", "-", f"unreadable: {pt.text(exc, 60)}"])
            continue
        loo = cal.loo or {}
        filed_mm = study.calibration_loo_mm(cal_id)  # the figure the CSV shows, kept when it was filed
        if _calibration_edited(study, cal_id, trials, filed_mm, loo.get("mean")):
            cells.append([str(cal_id), "-", f"{_num(filed_mm, 2)} / -",
                          "file changed since filed"])
            continue
        cells.append([str(cal_id), pt.text(cal.created_utc[:10]), f"{_num(loo.get('mean'), 2)} / "
                      f"{_num(loo.get('max'), 2)}", calibration_verdict(cal).level])
    _table(fig, [0.07, y - 0.01 - 0.03 * max(len(cells), 1), 0.86, 0.03 * max(len(cells), 1)], cells,
           ["calibration", "made", "LOO mean / worst (mm)", "verdict"], col_widths=[0.15, 0.2, 0.3, 0.35])
    pages.append(fig)


def _calibration_edited(study: Study, cal_id: int, trials: list[FiledTrial], filed_mm, file_mean) -> bool:
    """Whether calibration cal_id's file differs from what was filed: its checksum is not the one a result
    kept, or its LOO mean is not the one the study recorded (the CSV's)."""
    kept = {t.result.sources.get(CALIBRATION_KEY) for t in trials if t.result is not None
            and t.result.calibration_id == cal_id and t.result.sources} - {None}
    if kept and file_sha256(study.calibration_file(cal_id)) not in kept:
        return True
    return filed_mm is not None and not (isinstance(file_mean, (int, float)) and math.isclose(file_mean, filed_mm,
                                                                                             rel_tol=1e-9))


def _estimate_cell(figures, name: str) -> str:
    e = figures.estimates[name]
    return "-" if e.shown.value is None else f"{e.shown.value} ({e.shown.interval_text()})"


def _trial_pages(pages: list, subject_id: str, trials: list[FiledTrial], first_page: int, pt: PdfText) -> int:
    page = first_page
    for start in range(0, max(len(trials), 1), TRIALS_PER_TABLE_PAGE):
        fig = _page("Trials", subject_id, page)
        cells = []
        for t in trials[start:start + TRIALS_PER_TABLE_PAGE]:
            figures = trial_figures(t)  # once a row: its three estimates and zeta
            zeta = figures.fixed["zeta"].value
            cells.append([str(t.number), pt.text(t.started_utc[:10]), t.state,
                          {None: "-", 1: "yes", 0: "no"}[t.accepted], _estimate_cell(figures, "k"),
                          _estimate_cell(figures, "k_s"), _estimate_cell(figures, "b"),
                          "-" if zeta is None else str(zeta),
                          "\n".join(textwrap.wrap(" ".join(flag_codes(t)), 12)) or "-"])
        _table(fig, [0.04, 0.1, 0.92, 0.84], cells, ["trial", "date", "state", "accepted", "k (95 % CI)",
                                                     "k_s (95 % CI)", "b (95 % CI)", "zeta", "flags"],
               font=6.8, col_widths=[0.05, 0.1, 0.09, 0.07, 0.19, 0.17, 0.17, 0.05, 0.11])
        fig.text(0.04, 0.075, "k and k_s in N m/rad, b in N m s/rad; each with its 95 % confidence interval.",
                 fontsize=7.5, color="0.3")
        pages.append(fig)
        page += 1
    return page


def _ekf_axes(fig: Figure, rect, t: FiledTrial | FiledResult, name: str, label: str, *, time_label: bool = True
              ) -> None:
    """The paper's EKF's estimate of b or k_s along the recoil (95 % band) beside the reported value and its
    95 % interval: the figure the result view shows."""
    ax = fig.add_axes(rect)
    result = result_of(t)
    ekf = result.ekf_cross_check if result is not None else None
    e = trial_figures(t).estimates[name]
    ax.tick_params(labelsize=6, labelbottom=time_label)
    # a label above the axes, not a title: a title is placed by measuring the axes at every draw
    ax.text(0, 1.04, label, transform=ax.transAxes, fontsize=7)
    if not ekf or e.shown.value is None:
        ax.axis("off")
        ax.text(0.5, 0.5, "no EKF track filed:\nanalyse the trial again", ha="center", va="center", fontsize=6.5)
        return
    tt, x, sd = (np.asarray(getattr(ekf, k), float) for k in ("t_s", f"{name}_track", f"{name}_sd"))  # EKF_DRAWN
    ax.fill_between(tt, x - 1.96 * sd, x + 1.96 * sd, color="tab:blue", alpha=0.18, lw=0)
    ax.plot(tt, x, "-", color="tab:blue", lw=1.1, label="paper's EKF")
    value = float(e.shown.value)
    settled = x[len(x) // 2:]
    span = [value, *settled[np.isfinite(settled)]] + [float(v) for v in (e.shown.low, e.shown.high) if v is not None]
    lo, hi = min(span), max(span)
    pad = 0.25 * max(hi - lo, 0.02 * abs(value), 1e-6)
    low = float(e.shown.low) if e.shown.low is not None else lo - 10 * pad
    high = float(e.shown.high) if e.shown.high is not None else hi + 10 * pad
    ax.axhspan(low, high, color="tab:red", alpha=0.15, lw=0)
    ax.axhline(value, color="tab:red", ls="--", lw=1.1, label="reported, 95 % CI")
    ax.set_ylim(lo - pad, hi + pad)
    if time_label:
        ax.set_xlabel("time (s)", fontsize=6.5)
    ax.locator_params(nbins=3)  # few ticks and no grid: a tick's text is most of an axes' drawing time


# A trial's drawing on a plot page, in page coordinates below the trial's top: the sway angle, and the EKF's b and
# k_s beside it. The same drawing is kept in the result folder as an image (TRIAL_BLOCK_*), made once in the
# analysis process after the result: a report embeds it instead of drawing 3 axes a trial on every export.
THETA_RECT = (0.09, 0.0, 0.5, 0.2)
EKF_B_RECT = (0.66, 0.115, 0.28, 0.08)
EKF_K_S_RECT = (0.66, 0.0, 0.28, 0.08)
TRIAL_BLOCK_IN = (7.75, 3.0)  # the whole drawing with its labels; at TRIAL_BLOCK_DPI, whole pixels
TRIAL_BLOCK_DPI = 200  # a printed plot stays sharp; 256 spent 60 % more of an export on pixels
TRIAL_BLOCK_RECT = ((1 - TRIAL_BLOCK_IN[0] / A4_IN[0]) / 2, -0.045, TRIAL_BLOCK_IN[0] / A4_IN[0],
                    TRIAL_BLOCK_IN[1] / A4_IN[1])
TRIAL_BLOCK_VERSION = "2"  # bumped with any change of _draw_trial: a block of another version is drawn again
MAX_TRIAL_BLOCK_BYTES = 8 * 1024 * 1024
EKF_DRAWN = ("t_s", "b_track", "b_sd", "k_s_track", "k_s_sd")  # what _ekf_axes draws of the EKF's cross-check
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _draw_trial(fig: Figure, t: FiledTrial | FiledResult, rec: FittedRecord, place) -> None:
    """Trial t's sway angle with the fitted model and the EKF's b and k_s; place maps a rect below the trial's
    top (x, y, width, height on the page) to fig's coordinates."""
    ax = fig.add_axes(place(THETA_RECT))
    ax.plot(rec.t_s, np.degrees(rec.theta_rad), ".", ms=1.8, color="0.45", label="measured")
    ax.plot(rec.t_s, np.degrees(rec.theta_model_rad), "-", lw=1.3, color="tab:red", label="fitted model")
    if rec.in_release_fit.any():
        ax.axvspan(rec.t_s[rec.in_release_fit][0], rec.t_s[rec.in_release_fit][-1], color="tab:orange",
                   alpha=0.12, label="fitted from the release")
    ax.set_xlabel("time (s)", fontsize=7.5)
    ax.set_ylabel("theta (deg, forward +)", fontsize=7.5)
    ax.tick_params(labelsize=6.5)
    ax.locator_params(nbins=6)
    ax.grid(alpha=0.3)
    _ekf_axes(fig, place(EKF_B_RECT), t, "b", "b (N m s/rad)", time_label=False)
    _ekf_axes(fig, place(EKF_K_S_RECT), t, "k_s", "k_s (N m/rad)")


def _block_size_px() -> tuple[int, int]:
    return round(TRIAL_BLOCK_IN[0] * TRIAL_BLOCK_DPI), round(TRIAL_BLOCK_IN[1] * TRIAL_BLOCK_DPI)


def trial_block_figure(t: FiledTrial | FiledResult, rec: FittedRecord) -> Figure:
    """The drawing of trial t as the report shows it, alone on a figure of the block's size."""
    x0, y0, w, h = TRIAL_BLOCK_RECT
    fig = Figure(figsize=TRIAL_BLOCK_IN)
    _draw_trial(fig, t, rec, lambda r: [(r[0] - x0) / w, (r[1] - y0) / h, r[2] / w, r[3] / h])
    return fig


def trial_block_name(t: FiledTrial | FiledResult, frames_csv: bytes) -> str:
    """The file name of trial t's kept drawing: it names what the drawing shows (the record's bytes, the reported
    figures, the EKF's track, the drawing's version), so a drawing is used only for the trial it was made for."""
    figures = trial_figures(t)
    shown = [_estimate_cell(figures, name) for name in ("k", "k_s", "b")]
    result = result_of(t)
    ekf = result.ekf_cross_check if result is not None else None
    drawn = {name: None if ekf is None else list(getattr(ekf, name)) for name in EKF_DRAWN}
    key = json.dumps([TRIAL_BLOCK_VERSION, hashlib.sha256(frames_csv).hexdigest(), shown, drawn], sort_keys=True,
                     default=str)
    return f"report-trial-{hashlib.sha256(key.encode()).hexdigest()[:24]}.png"


def write_trial_block(t: FiledTrial | FiledResult, result_folder: str | Path) -> Path:
    """For the analysis process, once the result is on screen: trial t's drawing (t: its result, as it is filed:
    core.study.records.result_from_summary of its summary) from
    the result folder's frames.csv, kept there as a PNG for the reports. Returns its path."""
    folder = Path(result_folder)
    frames = folder / "frames.csv"
    data = read_bytes_file(frames, "the trial's frames.csv", max_bytes=MAX_FRAMES_CSV_BYTES, follow_links=False)
    fig = trial_block_figure(t, read_fitted_record_file(frames))
    FigureCanvasAgg(fig)
    path = folder / trial_block_name(t, data)
    with atomic_write(path, "the report's drawing of the trial") as fh, quiet_glyphs():
        fig.savefig(fh, format="png", dpi=TRIAL_BLOCK_DPI)
    return path


def _kept_block(study: Study, t: FiledTrial, frames_csv: bytes) -> np.ndarray | None:
    """Trial t's kept drawing as an (H, W, 3) uint8 image, or None when there is none for what t shows now (not
    made yet, made for other figures or records, or not a PNG of the block's size: then it is drawn here)."""
    try:
        path = study.inside(f"{t.folder}/{t.result.result_dir}/{trial_block_name(t, frames_csv)}",
                            f"trial {t.number} drawing")
        data = read_bytes_file(path, "the trial's drawing", max_bytes=MAX_TRIAL_BLOCK_BYTES, follow_links=False)
    except InputError:  # absent, a link, a FIFO: drawn here, nothing read through it
        return None
    # the PNG header's size before decoding: a small file that decodes to a huge image is never decoded
    if len(data) < 24 or data[:8] != PNG_SIGNATURE or struct.unpack(">II", data[16:24]) != _block_size_px():
        return None
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None or image.shape[1::-1] != _block_size_px():
        return None
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _plot_pages(pages: list, study: Study, subject_id: str, accepted: list[FiledTrial], first_page: int, pt: PdfText,
                raster: list | None) -> tuple[int, list]:
    """Every accepted trial: its sway angle with the fitted model, and the paper's EKF's b and k_s beside the
    reported values (the trial's kept drawing, or drawn here when it has none). raster: None for a PDF; else
    the kept drawings are not put on the page but listed in it as Overlay, to be copied onto the drawn page."""
    page, missing = first_page, []
    drawings = []
    for t in accepted:
        try:
            path = fitted_record_path(study, t)
            data = read_bytes_file(path, "the trial's frames.csv", max_bytes=MAX_FRAMES_CSV_BYTES,
                                   follow_links=False)
            kept = _kept_block(study, t, data)
            drawings.append((t, kept if kept is not None else read_fitted_record_file(path)))
        except InputError as exc:
            missing.append(f"trial {t.number}: {exc}")
    x0, y0, w, h = TRIAL_BLOCK_RECT
    for start in range(0, len(drawings), PLOTS_PER_PAGE):
        fig = _page("Accepted trials: sway angle, fitted model, b and k_s", subject_id, page)
        for i, (t, drawing) in enumerate(drawings[start:start + PLOTS_PER_PAGE]):
            top = 0.655 - i * 0.29
            figures = trial_figures(t)
            rms = figures.fixed["residual_rms_deg"]
            fig.text(0.06, top + 0.222, f"trial {t.number} ({pt.text(t.started_utc[:10])}): k "
                     f"{figures.estimates['k'].text()}, b {figures.estimates['b'].text()}"
                     + (f"; residual RMS {rms.text()}" if rms.value is not None else ""), fontsize=7.5)
            if isinstance(drawing, np.ndarray) and raster is not None:
                # to its printed pixels once here (cv2's area average), then copied onto the drawn page: matplotlib
                # resamples a figure's image however well its pixels already fit (a tenth of the wait to print)
                size_px = (round(w * A4_IN[0] * PRINT_DPI), round(h * A4_IN[1] * PRINT_DPI))
                raster.append(Overlay(fig, cv2.resize(drawing, size_px, interpolation=cv2.INTER_AREA),
                                      round(x0 * A4_IN[0] * PRINT_DPI),
                                      round((1 - top - y0 - h) * A4_IN[1] * PRINT_DPI)))
            elif isinstance(drawing, np.ndarray):
                ax = fig.add_axes([x0, top + y0, w, h])
                ax.axis("off")
                ax.imshow(drawing, interpolation="none", aspect="auto")  # a PDF keeps the image's own pixels
            else:
                _draw_trial(fig, t, drawing, lambda r, top=top: [r[0], top + r[1], r[2], r[3]])
        # one legend a page, at a fixed place ("best" searches the data for a place: seconds for a report)
        fig.legend(handles=[Line2D([], [], ls="", marker=".", color="0.45"), Line2D([], [], color="tab:red"),
                            Patch(color="tab:orange", alpha=0.12), Line2D([], [], color="tab:blue"),
                            Line2D([], [], color="tab:red", ls="--")],
                   labels=["measured", "fitted model", "fitted from the release", "paper's EKF (95 % band)",
                           "reported, 95 % CI"], loc="upper center", bbox_to_anchor=(0.5, 0.93), ncol=5,
                   fontsize=7, frameon=False)
        pages.append(fig)
        page += 1
    return page, missing


def _flag_lines(trials: list[FiledTrial], pt: PdfText) -> list[str]:
    """One paragraph a trial: its codes, its frame counts and, in words, why it is flagged."""
    out = []
    for t in trials:
        codes = flag_codes(t)
        figures = trial_figures(t)
        parts = [t.result.error if t.result is not None else None, t.reason, *t.warnings]
        if t.result is not None and t.result.poorly_determined:
            parts.append("poorly determined: " + " and ".join(t.result.poorly_determined))
        if "KF" in codes:
            parts.append(f"k_freq corrected for damping {figures.fixed['k_freq_corrected'].text()} against k "
                         f"{figures.estimates['k'].shown.value} N m/rad")
        words = "; ".join(dict.fromkeys(p for p in parts if p))
        # every trial, with its frame counts (they add up as on screen and in the CSV), and why it is flagged
        out.append(pt.text(f"trial {t.number} [{' '.join(codes) or 'no flag'}]: {frame_counts_text(t)}"
                           + (f". {words or FLAG_LEGEND[codes[0]]}" if codes or words else "")))
    return out


def _flags_pages(pages: list, subject_id: str, trials: list[FiledTrial], page: int, missing_plots: list[str],
                 pt: PdfText) -> None:
    """The flag legend, then every flagged trial and every trial's note, on as many pages as they need."""
    fig = _page("Flags and notes", subject_id, page)
    y = 0.92
    for code, text in FLAG_LEGEND.items():
        fig.text(0.07, y, code, fontsize=8.5, weight="bold")
        for chunk in textwrap.wrap(text, 110):
            fig.text(0.16, y, chunk, fontsize=8.5)
            y -= 0.018
        y -= 0.004
    paragraphs = [("Per trial", _flag_lines(trials, pt) or ["No trial has a flag."]),
                  ("Notes", [pt.text(f"trial {t.number}: {t.note}") for t in trials if t.note]
                   or ["No notes."]),
                  ("Plots", [pt.text("no plot for " + line) for line in missing_plots])]
    for heading, lines in paragraphs:
        if not lines:
            continue
        y -= 0.02
        if y < 0.1:
            pages.append(fig)
            page += 1
            fig, y = _page("Flags and notes (continued)", subject_id, page), 0.92
        fig.text(0.07, y, heading, fontsize=11, weight="bold")
        y -= 0.028
        for line in lines:
            for k, chunk in enumerate(textwrap.wrap(line, 120) or [""]):
                if y < 0.06:
                    pages.append(fig)
                    page += 1
                    fig, y = _page("Flags and notes (continued)", subject_id, page), 0.92
                fig.text(0.07 if k == 0 else 0.1, y, chunk, fontsize=7.5)
                y -= 0.018
    pages.append(fig)


@dataclass(frozen=True, eq=False)
class Overlay:
    """A kept drawing to copy onto a page drawn at PRINT_DPI: image (H, W, 3) uint8 RGB at its printed size,
    its top-left corner at (x_px, y_px) from the page's top-left corner (over nothing that the page draws)."""

    page: Figure
    image: np.ndarray = field(repr=False)
    x_px: int
    y_px: int


def subject_report_pages(study: Study, subject_id: str, *, raster: list | None = None
                         ) -> tuple[list[Figure], SubjectSummary]:
    """The report's A4 pages as matplotlib figures, and the summary of core.study.report.subject_report.
    raster: a list, to print: the pages are to be drawn at PRINT_DPI, and the kept drawings of trials are
    appended to it as Overlay instead of being put on the pages."""
    _, summary = subject_report(study, subject_id)
    subject = study.subject(subject_id)
    trials = with_source_warnings(study, study.trials(subject_id))
    accepted = [t for t in trials if t.accepted == 1 and t.has_estimate]
    pages: list[Figure] = []
    pt = PdfText([subject.id, subject.notes, str(study.folder), summary.pooled_note, summary.retest_note] +
                 [str(v or "") for t in trials
                  for v in (t.result.error if t.result is not None else None, t.reason, t.started_utc, t.note)] +
                 [w for t in trials for w in t.warnings])
    with pt.drawing():  # each text made here is plain text in fonts that have its glyphs
        shown_id = pt.text(subject.id)
        _summary_page(pages, study, subject, summary, trials, pt)
        page = _trial_pages(pages, shown_id, trials, 2, pt)
        page, missing = _plot_pages(pages, study, shown_id, accepted, page, pt, raster)
        _flags_pages(pages, shown_id, trials, page, missing, pt)
    if any(t.simulated for t in trials):
        for fig in pages:
            _mark_simulated(fig)
    return pages, summary


def write_subject_pdf(study: Study, subject_id: str, path: str | Path) -> WrittenReport:
    """Write the subject's PDF report to path (never over a file of the study)."""
    path = Path(path)
    refuse_study_file(study, path)
    pages, summary = subject_report_pages(study, subject_id)
    with atomic_write(path, "the report") as fh:  # an exclusive temporary, then a rename: no link written through
        with PdfPages(fh, metadata={"Title": f"AnkleCam report {subject_id}", "Creator": "AnkleCam"}) as pdf, \
                quiet_glyphs():
            for fig in pages:
                pdf.savefig(fig)
    return WrittenReport(summary, str(path))


def write_report_of_study(study_folder: str | Path, subject_id: str, path: str | Path, kind: str
                          ) -> WrittenReport:
    """For a worker process or thread: open the study read-only (no lock, its own connection), write the
    subject's report of kind 'csv' or 'pdf' to path."""
    from core.study.report import write_subject_report

    with Study(study_folder, read_only=True) as study:
        if kind == "pdf":
            return write_subject_pdf(study, subject_id, path)
        return write_subject_report(study, subject_id, path)


@dataclass(frozen=True)
class PageImage:
    """A printed page: (height_px, width_px) RGBA, 8 bits a channel, rows top to bottom, at PRINT_DPI."""

    width_px: int
    height_px: int
    rgba: bytes = field(repr=False)


def report_page_images(study_folder: str | Path, subject_id: str) -> list[PageImage]:
    """For a worker: the subject's report pages drawn at PRINT_DPI, to print. Raw pixels, not PNG: the page goes
    to the printer at once, and encoding and decoding it took a tenth of the wait."""
    overlays: list[Overlay] = []
    with Study(study_folder, read_only=True) as study:
        pages, _ = subject_report_pages(study, subject_id, raster=overlays)
    images = []
    for fig in pages:
        fig.set_dpi(PRINT_DPI)
        canvas = FigureCanvasAgg(fig)
        with quiet_glyphs():
            canvas.draw()
        width, height = canvas.get_width_height()
        rgba = np.asarray(canvas.buffer_rgba())  # (height, width, 4), rows top to bottom
        for overlay in (o for o in overlays if o.page is fig):
            h, w = overlay.image.shape[:2]
            rgba[overlay.y_px:overlay.y_px + h, overlay.x_px:overlay.x_px + w, :3] = overlay.image
            rgba[overlay.y_px:overlay.y_px + h, overlay.x_px:overlay.x_px + w, 3] = 255
        images.append(PageImage(width, height, rgba.tobytes()))
    return images
