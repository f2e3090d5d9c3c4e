"""One result, the same everywhere (issue 32): the rounding rule over many random intervals, and one trial and one
subject rendered on the screen, in the CSV, in the PDF and by the command line, compared field by field."""

import csv
import json
import re
from dataclasses import replace
from decimal import Decimal

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from app.cli import main
from app.result_view import result_html
from app.history import summary_html
from core.study.formatting import result_lines, show_estimate, trial_figures
from core.study.records import FiledTrial, result_from_summary
from core.study.report import write_subject_report
from core.study.report_pdf import (PRINT_DPI, TRIAL_BLOCK_RECT, report_page_images, subject_report_pages,
                                   trial_block_figure, write_trial_block)
from core.study.store import Study
from core.study.subject_stats import read_fitted_record
from core.analysis.trial import analyse_markers

from test_reports import _texts
from test_session_study import _cal
from test_subject_stats import _file_trial
from worlds import hold_release_trial

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
positive = st.floats(min_value=1e-7, max_value=1e6, allow_nan=False, allow_infinity=False)


@settings(max_examples=600, deadline=None)
@given(value=finite, below=positive, above=positive, se=positive)
def test_a_printed_value_never_lies_outside_its_printed_interval_and_the_interval_never_collapses(value, below,
                                                                                                   above, se):
    lo, hi = value - below, value + above
    shown = show_estimate(value, (lo, hi), se)
    assert (shown.low is None) == (lo <= 0 < value)  # a positive value's end at or below 0 is open: printed 0
    low = shown.low if shown.low is not None else Decimal(0)
    assert shown.high is not None
    assert low <= shown.value <= shown.high
    assert low < shown.high
    if shown.low is not None:  # outward: the printed interval holds the computed one
        assert float(shown.low) <= lo
    assert float(shown.high) >= hi
    text = shown.interval_text()
    assert text.split(" to ")[0] != text.split(" to ")[1]


def test_digits_come_from_the_interval_not_from_a_fixed_table():
    assert show_estimate(966.84, (965.52, 968.13)).interval_text() == "965.5 to 968.2"
    assert str(show_estimate(966.84, (965.52, 968.13)).value) == "966.8"
    # a tight pooled interval that a 1-decimal rule printed as "967 (967 to 967)"
    tight = show_estimate(967.04, (966.98, 967.11))
    assert (str(tight.value), tight.interval_text()) == ("967.040", "966.980 to 967.110")
    # "b 108.9 (109 to 109)": the value outside its own printed interval
    b = show_estimate(108.93, (108.71, 109.12))
    assert (str(b.value), b.interval_text()) == ("108.93", "108.71 to 109.12")
    wide = show_estimate(571.2, (548.3, 622.9))
    assert (str(wide.value), wide.interval_text()) == ("571", "548 to 623")
    assert show_estimate(120.0, (0.0, float("inf"))).interval_text() == "0 to no upper bound"
    assert show_estimate(None, (1, 2)).interval_text() == "none"


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    st_ = Study(tmp_path_factory.mktemp("one-result") / "study")
    cal_id = st_.add_calibration(_cal())
    st_.add_subject("P32", 72.0, 1.75, "")
    for i, accepted in enumerate([True, True]):
        t, ankle, cog, m, _ = hold_release_trial(320 + i, zeta=0.45, reaction_nm=0.0, mass=72.0, h=0.95,
                                                  push=0.07 + 0.01 * i)
        trial = _file_trial(st_, "P32", analyse_markers(t, ankle, cog, mass_kg=m), t, accepted=accepted,
                            day="2026-12-01")
        st_.db.execute("UPDATE trials SET calibration_id=?, note=? WHERE id=?",
                       (cal_id, f"note of trial {i + 1}: calm, feet apart", trial.id))
    st_.db.commit()
    yield st_
    st_.close()


def _plain(html_text: str) -> str:
    text = re.sub(r"<sub>(.*?)</sub>", r"_\1", html_text)
    text = re.sub(r"<[^>]+>", "", text)
    return text.replace("&plusmn;", "±").replace("&deg;", " deg").replace("&zeta;", "zeta").replace(
        "&omega;", "omega")


@pytest.mark.slow
def test_the_screen_the_csv_the_pdf_and_the_cli_show_the_same_figures(study, tmp_path, capsys):
    trial = study.trials("P32")[0]
    figures = trial_figures(trial)
    assert figures.has_estimate and figures.fixed["ekf_b"].value is not None
    e = figures.estimates
    # the screen
    screen = _plain(result_html(trial, trial.drops))
    for est in e.values():
        assert f"{est.shown.value} {est.unit} (95 % CI {est.shown.interval_text()})" in screen, est.name
    for name in ("k_freq", "k_freq_corrected", "ekf_b", "ekf_k_s", "h_m", "residual_rms_deg"):
        f = figures.fixed[name]
        assert f.text().replace("deg", " deg").replace("  ", " ") in screen.replace("  ", " "), name
    assert "±" not in screen  # one spread shown: the 95 % interval
    # the command line prints the same lines
    cli = "\n".join(result_lines(trial))
    for est in e.values():
        assert est.text() in cli
    for name in ("k_freq", "k_freq_corrected", "ekf_b", "ekf_k_s"):
        assert figures.fixed[name].text() in cli, name
    # the CSV: the same Decimals, as printed
    out = tmp_path / "P32.csv"
    write_subject_report(study, "P32", out)
    rows = list(csv.reader(open(out, encoding="utf-8-sig")))
    header = next(r for r in rows if r and r[0] == "subject" and len(r) > 5)
    row = dict(zip(header, rows[rows.index(header) + 1]))
    for est in e.values():
        value, low, high = est.shown.cells()
        assert (row[f"{est.name}_{est.csv_unit}"], row[f"{est.name}_ci95_low_{est.csv_unit}"],
                row[f"{est.name}_ci95_high_{est.csv_unit}"]) == (str(value), str(low), str(high)), est.name
    assert row["k_freq_Nm_per_rad"] == str(figures.fixed["k_freq"].value)
    assert row["k_freq_corrected_Nm_per_rad"] == str(figures.fixed["k_freq_corrected"].value)
    assert row["ekf_b_Nms_per_rad"] == str(figures.fixed["ekf_b"].value)
    assert row["note"] == "note of trial 1: calm, feet apart"
    # the PDF: the trials table, the plot titles and the notes
    pages, summary = subject_report_pages(study, "P32")
    pdf = _texts(pages)
    for est in e.values():
        assert f"{est.shown.value} ({est.shown.interval_text()})" in pdf, est.name
    assert e["k"].text() in pdf and e["b"].text() in pdf
    assert "note of trial 1: calm, feet apart" in pdf and "note of trial 2" in pdf
    assert "+-" not in pdf
    # the subject: the pooled estimate on screen, in the CSV and in the PDF, from one formatter
    pooled = summary.pooled
    shown = show_estimate(pooled.k, pooled.k_ci95)
    assert f"k {shown.value} (95 % CI {shown.interval_text()})" in _plain(summary_html(study.trials("P32"), pooled, ""))
    k_row = rows[rows.index(["over accepted trials", "n", "mean", "sd", "cv_percent", "pooled", "pooled_ci95_low",
                             "pooled_ci95_high"]) + 1]
    assert k_row[5:8] == [str(v) for v in shown.cells()]
    assert f"{shown.value} ({shown.interval_text()})" in pdf


EKF_LABELS = ("b (N m s/rad)", "k_s (N m/rad)")


def _ekf_axes_of(fig):
    return [ax for ax in fig.axes if any(tx.get_text() in EKF_LABELS for tx in ax.texts)]


def _plot_page(study):
    pages, _ = subject_report_pages(study, "P32")
    return next(p for p in pages if "sway angle, fitted model, b and k_s" in _texts([p]))


def _assert_ekf_beside_reported(ekf_axes):
    for ax in ekf_axes:
        assert [ln.get_label() for ln in ax.lines] == ["paper's EKF", "reported, 95 % CI"]
        assert len(ax.lines[0].get_xdata()) > 20  # the EKF's track along the recoil, not one point


def test_the_b_and_k_s_figure_is_in_the_pdf_for_each_accepted_trial(study):
    ekf_axes = _ekf_axes_of(_plot_page(study))  # (no kept drawing: drawn for the report)
    assert len(ekf_axes) == 4  # b and k_s for each of the two accepted trials
    _assert_ekf_beside_reported(ekf_axes)


def test_the_report_embeds_each_trials_kept_drawing_only_while_it_shows_that_trial(study):
    trials = [t for t in study.trials("P32") if t.accepted == 1]
    folders = [study.folder / t.folder / t.result.result_dir for t in trials]
    kept = [write_trial_block(t, folder) for t, folder in zip(trials, folders)]  # the analysis process's
    frames = folders[0] / "frames.csv"
    original = frames.read_bytes()
    try:
        # the kept drawing is the report's figure: the EKF's b and k_s beside the reported value, 3 axes a trial
        drawing = trial_block_figure(trials[0], read_fitted_record(study, trials[0]))
        assert len(drawing.axes) == 3
        _assert_ekf_beside_reported(_ekf_axes_of(drawing))
        page = _plot_page(study)
        assert sum(len(ax.images) for ax in page.axes) == 2 and not _ekf_axes_of(page)  # embedded, not drawn
        assert all(im.get_array().shape[:2] == (600, 1550) for ax in page.axes for im in ax.images)
        # printed: each kept drawing's pixels, area-averaged to the printed size, are on the page as they are
        printed = report_page_images(study.folder, "P32")
        assert {(p.width_px, p.height_px) for p in printed} == {(int(8.27 * PRINT_DPI), int(11.69 * PRINT_DPI))}  # A4, whole pixels
        pixels = [np.frombuffer(p.rgba, np.uint8).reshape(p.height_px, p.width_px, 4)[..., :3] for p in printed]
        _, _, w, h = TRIAL_BLOCK_RECT
        for path in kept:
            block = cv2.resize(cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB),
                               (round(w * 8.27 * PRINT_DPI), round(h * 11.69 * PRINT_DPI)), interpolation=cv2.INTER_AREA)
            found = [cv2.matchTemplate(np.ascontiguousarray(rgb), block, cv2.TM_SQDIFF).min() for rgb in pixels]
            assert min(found) == 0, (path.name, found)
            # the page's own title and caption above it are drawn too
            assert (pixels[int(np.argmin(found))][:250] < 100).any()
        # the record edited: its drawing is not the trial's any more, so the report draws it again
        frames.write_bytes(original + b"\n")
        page = _plot_page(study)
        assert sum(len(ax.images) for ax in page.axes) == 1 and len(_ekf_axes_of(page)) == 2
        frames.write_bytes(original)
        # a link where the drawing was is never read through; a PNG whose header claims a huge image is never decoded
        kept[0].unlink()
        kept[0].symlink_to(kept[1])
        big = bytearray(kept[1].read_bytes())
        big[16:24] = (100_000).to_bytes(4, "big") * 2
        kept[1].unlink()
        kept[1].write_bytes(bytes(big))
        page = _plot_page(study)
        assert not any(ax.images for ax in page.axes) and len(_ekf_axes_of(page)) == 4
    finally:
        frames.write_bytes(original)
        for path in kept:
            path.unlink(missing_ok=True)


def test_a_report_with_simulated_trials_says_so_on_every_page(study):
    study.db.execute("UPDATE trials SET simulated=1 WHERE subject_id='P32'")
    try:
        pages, _ = subject_report_pages(study, "P32")
        assert all("SIMULATED" in _texts([p]) for p in pages)
    finally:
        study.db.execute("UPDATE trials SET simulated=0 WHERE subject_id='P32'")
    pages, _ = subject_report_pages(study, "P32")
    assert not any("SIMULATED" in _texts([p]) for p in pages)


@pytest.mark.slow
def test_fit_on_a_trials_angle_record_uses_the_one_estimator(tmp_path, capsys):
    """The angle record of a trial (hold, push, release) gives through `fit` what the trial's analysis gives:
    the release model's b and k_s, not a free response fitted from the first sample."""
    t, ankle, cog, m, truth = hold_release_trial(332, zeta=0.4, reaction_nm=0.0, mass=70.0, h=0.95, push=0.08)
    result = analyse_markers(t, ankle, cog, mass_kg=m)
    path = tmp_path / "frames.csv"
    theta = result.sway.theta_rad
    path.write_text("t_s,theta_rad\n" + "".join(f"{float(a)!r},{'' if not np.isfinite(b) else repr(float(b))}\n"
                                                 for a, b in zip(t, theta)))
    code = main(["fit", str(path), "--mass", str(m), "--h-m", repr(result.sway.h_m), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["estimator"] == "release model"
    for q in ("b", "k_s", "k"):
        assert out[q] == pytest.approx(getattr(result.fit, q) if q != "k" else result.k, rel=1e-9), q
    assert out["ekf_cross_check"]["b"] == pytest.approx(result.extra["ekf_cross_check"]["b"], rel=1e-9)
    main(["fit", str(path), "--mass", str(m), "--h-m", repr(result.sway.h_m)])
    text = capsys.readouterr().out
    assert "release model" in text and trial_figures(result_from_summary(out)).estimates["k"].text() in text


def test_fit_reads_a_filed_trials_frames_csv_and_agrees_with_its_result(study, capsys):
    """A trial's own frames.csv (every column, 6 significant digits) through `fit`: the filed result again."""
    trial = study.trials("P32")[1]
    frames = study.folder / trial.folder / trial.result.result_dir / "frames.csv"
    code = main(["fit", str(frames), "--mass", "72", "--h-m", repr(trial.result.h_m), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["estimator"] == "release model"
    for q in ("k", "k_s", "b"):
        assert out[q] == pytest.approx(getattr(trial.result, q), rel=2e-3), q


def test_a_trial_analysed_again_from_other_markers_says_why_its_numbers_moved():
    from core.study.trials import reanalysis_note

    def listed(accepted=1, result_cal=1, **summary) -> FiledTrial:
        result = replace(result_from_summary({"k": 966.8, "k_ci95": [965.5, 968.1], "marker_source": "live",
                                              **summary}), calibration_id=result_cal)
        return FiledTrial(id=1, subject_id="S01", number=10, state="done", folder="trials/S01/trial-010",
                          path="/study/trials/S01/trial-010", calibration_id=1, started_utc="2026-12-01T09:00:00",
                          frames=300, drops=(0, 0), simulated=0, accepted=accepted, note="", reason="",
                          result=result)

    before = listed()
    after = listed(k=967.3, k_ci95=[966.0, 968.6], marker_source="video")
    note = reanalysis_note(before, after)
    assert note == ("trial 10 analysed again from the markers tracked again in the videos (before: the live view's "
                    "marker fixes): k 966.8 N m/rad (95 % CI 965.5 to 968.1) before, 967.3 N m/rad (95 % CI 966.0 "
                    "to 968.6) now; still accepted")
    assert reanalysis_note(before, listed(result_cal=2)).startswith(
        "trial 10 analysed again with calibration 2 (before: 1): k 966.8 N m/rad (95 % CI 965.5 to 968.1), as before")
    assert reanalysis_note(listed(accepted=None), listed(accepted=None)).endswith(
        "not reviewed yet: accept or reject it")


@pytest.mark.slow
def test_the_pooled_estimate_is_kept_with_the_study_and_fitted_again_only_when_its_trials_change(study,
                                                                                                monkeypatch):
    import core.study.subject_stats as stats

    first = stats.pooled_for_subject(study, "P32")
    assert first[0] is not None
    calls = []
    real = stats.pooled_estimate
    monkeypatch.setattr(stats, "pooled_estimate", lambda data: calls.append(data) or real(data))
    assert stats.pooled_for_subject(study, "P32") == first and calls == []  # kept: an export fits nothing
    # an edited entry is not trusted: fitted again
    study.db.execute("UPDATE pooled_cache SET estimate=? WHERE subject_id='P32'", ('{"k": "967", "k_s": 1}',))
    assert stats.pooled_for_subject(study, "P32")[0].k == pytest.approx(first[0].k) and len(calls) == 1
    # one whose numbers look right but whose trial count was edited away: not read as an estimate, fitted again
    edited = {**first[0].as_dict(), "n_trials": "all of them"}
    study.db.execute("UPDATE pooled_cache SET estimate=? WHERE subject_id='P32'", (json.dumps(edited),))
    assert stats.pooled_for_subject(study, "P32") == first and len(calls) == 2
    calls.clear()
    # another set of trials (one rejected): another key, fitted again, and kept for that set
    trial = study.trials("P32")[1]
    study.review_trial(trial.id, accepted=False)
    try:
        estimate, note = stats.pooled_for_subject(study, "P32")
        assert estimate is None and "needs 2 or more accepted trials" in note and len(calls) == 1
        assert stats.pooled_for_subject(study, "P32") == (estimate, note) and len(calls) == 1
    finally:
        study.review_trial(trial.id, accepted=True)
    assert stats.pooled_for_subject(study, "P32")[0].k == pytest.approx(first[0].k)


def test_an_archived_study_of_the_schema_before_the_pooled_cache_is_still_reported(study, tmp_path):
    import shutil
    import sqlite3

    from core.study.report import subject_report

    copy = tmp_path / "archived"
    shutil.copytree(study.folder, copy)
    db = sqlite3.connect(copy / "study.sqlite")
    db.execute("DROP TABLE pooled_cache")
    db.execute("UPDATE meta SET value='2' WHERE key='schema_version'")
    db.commit()
    db.close()
    with Study(copy, read_only=True) as archived:
        _, summary = subject_report(archived, "P32")
    assert summary.pooled is not None and summary.accepted == 2


def test_a_mean_and_sd_over_trials_print_alike_everywhere_to_the_sds_digits():
    from core.study.formatting import show_spread

    assert show_spread(929.93, 5.87, 0.631).text() == "929.9 \u00b1 5.9 (CV 0.6 %)"
    assert show_spread(116.04, 1.04, 0.9).text() == "116.0 \u00b1 1.0 (CV 0.9 %)"
    assert show_spread(955.1, 19.4, 2.03).text() == "955 \u00b1 19 (CV 2.0 %)"
    assert show_spread(5.0, None).text() == "5.00" and show_spread(None, None).text() == "none"


def test_a_record_cut_at_the_release_starts_there_and_one_that_begins_in_the_hold_does_not():
    from oracles import paper_synthetic_record
    from core.analysis.recoil import recoil_from_first_sample

    t, y, _ = paper_synthetic_record(0, 0.002)
    phase = recoil_from_first_sample(t, y[:, 0])
    assert phase is not None and phase.i_release == 0 and phase.t_release_s == t[0]
    for seed in range(4):  # at the paper's higher noise one sample's spike is larger than the start (it was refused)
        t_noisy, y_noisy, _ = paper_synthetic_record(seed, 0.02, rate_hz=30.0)
        assert recoil_from_first_sample(t_noisy, y_noisy[:, 0]) is not None, seed
    t, ankle, cog, m, _ = hold_release_trial(332, zeta=0.4, reaction_nm=0.0, mass=70.0, h=0.95, push=0.08)
    theta = analyse_markers(t, ankle, cog, mass_kg=m).sway.theta_rad
    assert recoil_from_first_sample(t, theta) is None  # standing first, then the push: the release is found
    held = (t > 2.5) & (t < 3.2)  # the record's part while the subject is held still, before the release
    assert np.ptp(theta[held]) < 0.01
    start = int(np.argmax(t > 2.5))
    assert recoil_from_first_sample(t[start:], theta[start:]) is None  # begins in the hold: not a release there
