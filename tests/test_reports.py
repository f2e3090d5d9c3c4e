"""Reports a clinic can file (issues 11 and 13): the CSV's one name per quantity with units, flag codes with a
legend, the calibration's LOO beside its id, the subject's pooled estimate and the study's test-retest rows;
the PDF's pages (identity, calibration verdict, trial table, each accepted trial's angle with the fitted model,
flags in words). Trials from tests/worlds.py, filed as the app files them."""

import csv

import pytest
from matplotlib.text import Text

from core.errors import InputError
from core.study.formatting import show_estimate, trial_figures
from core.study.report import FLAG_LEGEND, write_subject_report
from core.study.report_pdf import subject_report_pages, write_subject_pdf
from core.study.store import Study
from core.analysis.trial import analyse_markers

from test_session_study import _cal
from test_subject_stats import _file_trial
from worlds import hold_release_trial


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    st = Study(tmp_path_factory.mktemp("reports") / "study")
    cal_id = st.add_calibration(_cal())
    st.add_subject("P07", 68.0, 1.70, "right ankle")
    for i, accepted in enumerate([True, False, True]):
        t, ankle, cog, m, _ = hold_release_trial(70 + i, zeta=0.5, reaction_nm=0.0, mass=68.0, h=0.93,
                                                  push=0.06 + 0.01 * i)
        trial = _file_trial(st, "P07", analyse_markers(t, ankle, cog, mass_kg=m), t, accepted=accepted,
                            day="2026-05-04")
        st.db.execute("UPDATE trials SET calibration_id=? WHERE id=?", (cal_id, trial.id))
    yield st
    st.close()


def _texts(figures) -> str:
    cells = [c.get_text().get_text() for f in figures for ax in f.axes for table in ax.tables
             for c in table.get_celld().values()]
    return "\n".join([t.get_text() for f in figures for t in f.findobj(Text)] + cells)


@pytest.mark.slow
def test_the_csv_names_each_quantity_once_with_its_unit_and_gives_the_pooled_estimate(study, tmp_path):
    out = tmp_path / "P07.csv"
    summary = write_subject_report(study, "P07", out).summary
    rows = list(csv.reader(open(out, encoding="utf-8-sig")))
    header = next(r for r in rows if r and r[0] == "subject" and len(r) > 5)
    assert "k_se_Nm_per_rad" in header and "b_ci95_low_Nms_per_rad" in header and "k_se" not in header
    trial = dict(zip(header, rows[rows.index(header) + 1]))
    assert trial["calibration_loo_mm"] == "0.6"
    shown = trial_figures(study.trials("P07")[0]).estimates["k"].shown  # rounded by the one formatter's rule
    assert (trial["k_Nm_per_rad"], trial["k_ci95_low_Nm_per_rad"]) == (str(shown.value), str(shown.low))
    summary_header = rows.index(["over accepted trials", "n", "mean", "sd", "cv_percent", "pooled",
                                 "pooled_ci95_low", "pooled_ci95_high"])
    k_row = rows[summary_header + 1]
    assert k_row[0] == "k_Nm_per_rad" and k_row[1] == "2"
    pooled, lo, hi = (float(v) for v in k_row[5:8])
    assert lo < pooled < hi and summary.pooled.n_trials == 2
    assert any(r and r[0] == "retest_note" and "needs two or more subjects" in r[1] for r in rows)
    legend = rows[rows.index(["flag", "meaning"]) + 1:]
    assert {r[0] for r in legend} == set(FLAG_LEGEND)


@pytest.mark.slow
def test_the_pdf_has_identity_calibration_verdict_trials_plots_and_flags_in_words(study, tmp_path):
    pages, summary = subject_report_pages(study, "P07")
    text = _texts(pages)
    for expected in ("P07", "68.0 kg", "1.70 m", "2026-05-04", "3 recorded, 2 accepted", "pooled (95 % CI)",
                     "good", "k (95 % CI)", "Flags and notes", "k is the number to report"):
        assert expected in text, expected
    assert str(show_estimate(summary.pooled.k, summary.pooled.k_ci95).value) in text
    plot_page = next(p for p in pages if "sway angle, fitted model" in _texts([p]))
    theta_axes = [ax for ax in plot_page.axes if ax.get_ylabel().startswith("theta")]
    assert len(theta_axes) == 2  # one per accepted trial, measured and model drawn
    assert all(len(ax.lines) == 2 for ax in theta_axes)
    out = write_subject_pdf(study, "P07", tmp_path / "P07.pdf").out
    data = open(out, "rb").read()
    assert data.startswith(b"%PDF") and data.count(b"/Type /Page\n") + data.count(b"/Type /Page ") >= len(pages)
    assert not list(tmp_path.glob("*.part"))


def test_a_pdf_over_a_study_file_or_into_an_unwritable_place_is_refused(study, tmp_path):
    with pytest.raises(InputError, match="is a file of the study itself"):
        write_subject_pdf(study, "P07", study.folder / "study.sqlite")
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(InputError, match="cannot write the report"):
        write_subject_pdf(study, "P07", blocker / "r.pdf")
    assert not list(tmp_path.glob("**/*.part"))


def test_a_trial_whose_record_is_gone_is_said_in_the_pdf_not_dropped_silently(study, tmp_path):
    first = next(t for t in study.trials("P07") if t.accepted == 1)
    record = study.folder / first.folder / "result" / "frames.csv"
    kept = record.read_bytes()
    record.unlink()
    try:
        pages, summary = subject_report_pages(study, "P07")
        text = _texts(pages)
        assert f"no plot for trial {first.number}" in text
        assert summary.pooled is None and "1 of 2 accepted have one" in summary.pooled_note
    finally:
        record.write_bytes(kept)


@pytest.mark.slow
def test_frame_counts_add_up_the_same_way_in_the_csv_the_pdf_and_on_screen(tmp_path, lab_calibration):
    """Camera 1 loses an eighth of its frames (issue 34, item 8): the trial's recorded frames are camera 0's,
    the camera the analysis pairs by, so the frames analysed never exceed them (the CSV once said 209 recorded
    and 265 analysed), and analysed = with + without a 3D position, in the CSV and in the PDF's words."""
    from dataclasses import replace

    from core.sim.lab import DEFAULT_TIMING, SubjectSpec, VirtualLab
    from core.study.report import frame_counts, frame_counts_text
    from core.study.trials import AnalysisRequested
    from test_trial_service import Clock, _record, _service
    from core.sim.lab import CLOCK_BASE_S

    _, calib = lab_calibration
    timing = (DEFAULT_TIMING[0], replace(DEFAULT_TIMING[1], drop_probability=0.12))
    lab = VirtualLab(subject=SubjectSpec(duration_s=12.0, zeta=0.4), seed=5, timing=timing)
    clock = Clock(CLOCK_BASE_S)
    study, service, events = _service(tmp_path, calib.calibration, clock)
    service.max_record_s = 11.0
    service.arm("S01")
    _record(service, lab, clock, 12.0)
    request = next(e.request for e in events if isinstance(e, AnalysisRequested))
    service.analysis_finished(request, request.run())
    out = tmp_path / "S01.csv"
    write_subject_report(study, "S01", out)
    rows = list(csv.reader(open(out, encoding="utf-8-sig")))
    header = next(r for r in rows if r and r[0] == "subject" and len(r) > 5)
    row = dict(zip(header, rows[rows.index(header) + 1]))
    recorded, analysed, without = (int(row[c]) for c in ("frames_recorded", "frames_analysed", "frames_missing"))
    lost0, lost1 = int(row["lost_cam0"]), int(row["lost_cam1"])
    assert lost1 > 0.05 * recorded and lost0 == 0, row
    assert without <= analysed <= recorded, row
    trial = study.trials("S01")[0]
    counts = frame_counts(trial)
    assert (counts["recorded"], counts["analysed"], counts["without_3d"], counts["lost"]) == \
           (recorded, analysed, without, [lost0, lost1])
    assert counts["with_3d"] + counts["without_3d"] == counts["analysed"]
    text = frame_counts_text(trial)
    assert text == (f"Frames: camera 0 recorded {recorded} (camera 0 lost 0; camera 1 lost {lost1}); {analysed} "
                    f"analysed = {analysed - without} with a 3D position + {without} without")
    pages, _ = subject_report_pages(study, "S01")
    assert text in " ".join(_texts(pages).split())  # the PDF wraps its lines
    study.close()
