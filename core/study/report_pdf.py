"""A per-subject PDF a clinic can file and print: who (pseudonymous ID, mass, height, dates), with which
calibration and how good it was, every trial, the accepted trials' angle records with the fitted model, the
summary (mean +- SD, CV, the pooled estimate with its 95 % interval, the study's test-retest figures) and every
flag explained in words. Matplotlib's PDF canvas only (no GUI toolkit is loaded); A4 portrait."""

from __future__ import annotations

import math
import os
import textwrap
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.figure import Figure

from core.analysis.release import interval_text
from core.errors import InputError
from core.geometry.calibration_io import calibration_verdict, utc_now
from core.study.report import FLAG_LEGEND, flag_codes, frame_counts_text, refuse_study_file, subject_report
from core.study.store import Study
from core.study.subject_stats import read_fitted_record, shared_error_text

A4_IN = (8.27, 11.69)
TRIALS_PER_TABLE_PAGE = 28
PLOTS_PER_PAGE = 3
LABELS = {"k": ("k", "N m/rad"), "k_s": ("k_s", "N m/rad"), "b": ("b", "N m s/rad"), "k_freq": ("k_freq", "N m/rad")}


def _num(v, digits=1) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{digits}f}"


def _interval(lo_hi, digits: int = 0) -> str:
    return interval_text(lo_hi, digits) if lo_hi and lo_hi[0] is not None else "-"


def _page(title: str, subject_id: str, number: int) -> Figure:
    fig = Figure(figsize=A4_IN)
    fig.text(0.07, 0.965, title, fontsize=14, weight="bold")
    fig.text(0.93, 0.965, f"{subject_id}  |  page {number}", fontsize=8, ha="right", color="0.35")
    fig.text(0.07, 0.02, "AnkleCam: effective ankle stiffness from hold-and-release (two webcams, DLT, "
             "release-model fit). Not a diagnosis: read with the clinical examination.", fontsize=7, color="0.4")
    return fig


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
    for (row, _), cell in table.get_celld().items():
        cell.set_edgecolor("0.8")
        if row == 0:
            cell.set_facecolor("0.92")
            cell.set_text_props(weight="bold")
    return ax


def _summary_page(pages: list, study: Study, subject, summary: dict, trials: list[dict]) -> None:
    fig = _page("Ankle stiffness and damping: subject report", subject.id, 1)
    dates = summary["dates"]
    identity = [("Subject (pseudonymous ID)", subject.id), ("Mass", f"{subject.mass_kg:.1f} kg"),
                ("Height", f"{subject.height_m:.2f} m"),
                ("Trial dates", " to ".join(dict.fromkeys([dates[0], dates[-1]])) if dates else "no trials"),
                ("Trials", f"{summary['trials']} recorded, {summary['accepted']} accepted"),
                ("Notes", subject.notes or "-"), ("Study", study.folder.name),
                ("Report made", utc_now()[:16].replace("T", " ") + " UTC")]
    y = 0.92
    for label, value in identity:
        fig.text(0.07, y, label, fontsize=9, color="0.35")
        fig.text(0.34, y, str(value)[:80], fontsize=9)
        y -= 0.022
    y -= 0.015
    fig.text(0.07, y, "Over the accepted trials", fontsize=11, weight="bold")
    pooled = summary.get("pooled") or {}
    cells = []
    for key in ("k", "k_s", "b", "k_freq"):
        d = summary[key]
        name, unit = LABELS[key]
        mean_sd = "-" if d["mean"] is None else _num(d["mean"]) + (f" +- {_num(d['sd'])}" if d["sd"] is not None
                                                                   else "")
        pooled_text = (f"{_num(pooled[key])} ({_interval(pooled[f'{key}_ci95'])})" if key in pooled else "-")
        cells.append([f"{name} ({unit})", str(d["n"]), mean_sd, _num(d["cv_percent"]), pooled_text])
    _table(fig, [0.07, y - 0.125, 0.86, 0.115], cells,
           ["quantity", "n", "mean +- SD", "CV %", "pooled (95 % CI)"], col_widths=[0.22, 0.06, 0.22, 0.1, 0.4])
    y -= 0.135
    shared_error = shared_error_text(pooled)
    lines = ["k is the number to report: the effective ankle stiffness (k = k_s + m g h). k_s is the net stiffness "
             "beyond gravity, b the damping.",
             "The pooled estimate fits one b and one k_s to all accepted trials at once; its interval includes the "
             "spread between trials" + (f"; {shared_error}." if shared_error else "."),
             "k_freq is the cross-check from the natural frequency (FFT); "
             + (f"it differs from k by {summary['k_freq_vs_k_percent']['mean_abs']:.1f} % on average."
                if summary["k_freq_vs_k_percent"]["mean_abs"] is not None else "it was not available.")]
    if summary.get("pooled_note"):
        lines.append("Pooled estimate: " + summary["pooled_note"][:160])
    for line in lines:
        for chunk in textwrap.wrap(line, 130):
            fig.text(0.07, y, chunk, fontsize=7.5)
            y -= 0.016
        y -= 0.006
    y -= 0.01
    fig.text(0.07, y, "Test-retest over the study", fontsize=11, weight="bold")
    retest = summary.get("retest") or {}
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
        fig.text(0.07, y, summary.get("retest_note") or "not available", fontsize=8.5)
        y -= 0.03
    y -= 0.015
    fig.text(0.07, y, "Calibrations used", fontsize=11, weight="bold")
    cells = []
    for cal_id in sorted({t["result_cal"] if t.get("result_cal") is not None else t["calibration_id"]
                          for t in trials} - {None}):
        try:
            cal = study.calibration(cal_id)
        except InputError as exc:
            cells.append([str(cal_id), "-", "-", f"unreadable: {str(exc)[:60]}"])
            continue
        verdict = calibration_verdict(cal)
        loo = cal.loo or {}
        cells.append([str(cal_id), cal.created_utc[:10], f"{_num(loo.get('mean'), 2)} / {_num(loo.get('max'), 2)}",
                      verdict.level])
    _table(fig, [0.07, y - 0.01 - 0.03 * max(len(cells), 1), 0.86, 0.03 * max(len(cells), 1)], cells,
           ["calibration", "made", "LOO mean / worst (mm)", "verdict"], col_widths=[0.15, 0.2, 0.3, 0.35])
    pages.append(fig)


def _trial_pages(pages: list, subject_id: str, trials: list[dict], first_page: int) -> int:
    page = first_page
    for start in range(0, max(len(trials), 1), TRIALS_PER_TABLE_PAGE):
        fig = _page("Trials", subject_id, page)
        cells = []
        for t in trials[start:start + TRIALS_PER_TABLE_PAGE]:
            cells.append([str(t["number"]), t["started_utc"][:10], t["state"],
                          {None: "-", 1: "yes", 0: "no"}[t["accepted"]],
                          "-" if t["k"] is None else f"{_num(t['k'], 0)} ({_interval(t.get('k_ci95'))})",
                          _num(t["k_s"], 0), _num(t["b"], 1), _num(t["zeta"], 2),
                          " ".join(flag_codes(t)) or "-"])
        _table(fig, [0.05, 0.1, 0.9, 0.84], cells, ["trial", "date", "state", "accepted", "k (95 % CI)",
                                                     "k_s", "b", "zeta", "flags"],
               font=7.5, col_widths=[0.06, 0.12, 0.11, 0.09, 0.25, 0.08, 0.08, 0.07, 0.14])
        pages.append(fig)
        page += 1
    return page


def _plot_pages(pages: list, study: Study, subject_id: str, accepted: list[dict], first_page: int
                ) -> tuple[int, list]:
    page, missing = first_page, []
    records = []
    for t in accepted:
        try:
            records.append((t, read_fitted_record(study, t)))
        except InputError as exc:
            missing.append(f"trial {t['number']}: {exc}")
    for start in range(0, len(records), PLOTS_PER_PAGE):
        fig = _page("Accepted trials: sway angle and the fitted model", subject_id, page)
        for i, (t, rec) in enumerate(records[start:start + PLOTS_PER_PAGE]):
            ax = fig.add_axes([0.1, 0.69 - i * 0.3, 0.84, 0.22])
            ax.plot(rec.t_s, np.degrees(rec.theta_rad), ".", ms=1.8, color="0.45", label="measured")
            ax.plot(rec.t_s, np.degrees(rec.theta_model_rad), "-", lw=1.3, color="tab:red", label="fitted model")
            if rec.in_release_fit.any():
                ax.axvspan(rec.t_s[rec.in_release_fit][0], rec.t_s[rec.in_release_fit][-1], color="tab:orange",
                           alpha=0.12, label="fitted from the release")
            residual = (f"; residual RMS {t['residual_rms_deg']:.3f} deg" if t.get("residual_rms_deg") is not None
                        else "")
            ax.set_title(f"trial {t['number']} ({t['started_utc'][:10]}): k {_num(t['k'], 0)} N m/rad "
                         f"(95 % CI {_interval(t.get('k_ci95'))}), b {_num(t['b'])} N m s/rad{residual}", fontsize=8.5)
            ax.set_xlabel("time (s)", fontsize=8)
            ax.set_ylabel("theta (deg, forward +)", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=6.5, loc="best")
        pages.append(fig)
        page += 1
    return page, missing


def _flags_page(pages: list, subject_id: str, trials: list[dict], page: int, missing_plots: list[str]) -> None:
    fig = _page("Flags explained", subject_id, page)
    y = 0.92
    for code, text in FLAG_LEGEND.items():
        fig.text(0.07, y, code, fontsize=8.5, weight="bold")
        fig.text(0.16, y, text, fontsize=8.5)
        y -= 0.022
    y -= 0.02
    fig.text(0.07, y, "Per trial", fontsize=11, weight="bold")
    y -= 0.028
    flagged = 0
    for t in trials:
        codes = flag_codes(t)
        parts = [t.get("error"), t.get("reason")] + list(t.get("warnings") or [])
        if t.get("poorly_determined"):
            parts.append("poorly determined: " + " and ".join(t["poorly_determined"]))
        if "KF" in codes:
            parts.append(f"k_freq corrected for damping {t['k_freq_corrected']:.0f} against k {t['k']:.0f} N m/rad")
        words = "; ".join(dict.fromkeys(p for p in parts if p))
        flagged += bool(codes or words)
        words = (f"trial {t['number']} [{' '.join(codes) or 'no flag'}]: {frame_counts_text(t)}"
                 + (f". {words or FLAG_LEGEND[codes[0]]}" if codes or words else ""))
        for k, chunk in enumerate(textwrap.wrap(words, 120)):
            fig.text(0.07 if k == 0 else 0.1, y, chunk, fontsize=7.5)
            y -= 0.018
            if y < 0.06:
                break
        if y < 0.06:
            fig.text(0.07, y, "(more in the CSV report)", fontsize=7.5)
            break
    if not flagged:
        fig.text(0.07, y, "No trial has a flag.", fontsize=8.5)
        y -= 0.02
    for line in missing_plots:
        if y < 0.06:
            break
        fig.text(0.07, y, ("no plot for " + line)[:140], fontsize=7.5)
        y -= 0.018
    pages.append(fig)


def subject_report_pages(study: Study, subject_id: str) -> tuple[list[Figure], dict]:
    """The report's A4 pages as matplotlib figures, and the summary of core.study.report.subject_report."""
    _, summary = subject_report(study, subject_id)
    subject = study.subject(subject_id)
    trials = study.trials(subject_id)
    accepted = [t for t in trials if t["accepted"] == 1 and t["k"] is not None]
    pages: list[Figure] = []
    _summary_page(pages, study, subject, summary, trials)
    page = _trial_pages(pages, subject.id, trials, 2)
    page, missing = _plot_pages(pages, study, subject.id, accepted, page)
    _flags_page(pages, subject.id, trials, page, missing)
    return pages, summary


def write_subject_pdf(study: Study, subject_id: str, path: str | Path) -> dict:
    """Write the subject's PDF report to path (never over a file of the study); returns the summary of
    core.study.report.subject_report with "out"."""
    path = Path(path)
    refuse_study_file(study, path)
    pages, summary = subject_report_pages(study, subject_id)
    tmp = path.with_name(path.name + ".part")
    try:
        with PdfPages(tmp, metadata={"Title": f"AnkleCam report {subject_id}", "Creator": "AnkleCam"}) as pdf:
            for fig in pages:
                pdf.savefig(fig)
        os.replace(tmp, path)
    except OSError as exc:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:  # the folder itself is not there or not writable: nothing was left
            pass
        raise InputError(f"cannot write the report {path}: {exc.strerror or exc}") from exc
    summary["out"] = str(path)
    return summary


def write_report_of_study(study_folder: str | Path, subject_id: str, path: str | Path, kind: str) -> dict:
    """For a worker process or thread: open the study read-only (no lock, its own connection), write the
    subject's report of kind 'csv' or 'pdf' to path; returns the report's summary."""
    from core.study.report import write_subject_report

    with Study(study_folder, read_only=True) as study:
        if kind == "pdf":
            return write_subject_pdf(study, subject_id, path)
        return write_subject_report(study, subject_id, path)


def report_page_images(study_folder: str | Path, subject_id: str, dpi: int = 150) -> list[bytes]:
    """For a worker: the subject's report pages as PNG images (bytes), to print."""
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg

    with Study(study_folder, read_only=True) as study:
        pages, _ = subject_report_pages(study, subject_id)
    images = []
    for fig in pages:
        FigureCanvasAgg(fig)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=dpi)
        images.append(buf.getvalue())
    return images
