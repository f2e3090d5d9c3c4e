"""Study database (subjects, trials, results, lock, crash recovery), reports."""

import csv
import sqlite3

import numpy as np
import pytest

from core.geometry.calibration_io import Calibration
from core.errors import InputError, SessionError
from core.study.report import safe_cell, write_subject_report
from core.study.store import SCHEMA_VERSION, Study
from core.sim.virtual_lab import paper_cameras


def _cal():
    return Calibration(cameras=[c.as_dlt_camera() for c in paper_cameras()],
                       loo={"mean": 0.6, "sd": 0.3, "max": 1.7, "n": 280}, source="test")


def test_subjects_are_validated(tmp_path):
    with Study(tmp_path / "st") as st:
        st.add_subject("S01", 72.5, 1.78, "notes: ok")
        with pytest.raises(InputError, match="already exists"):
            st.add_subject("S01", 70, 1.7)
        with pytest.raises(InputError, match="outside 20-250 kg"):
            st.add_subject("S02", 15, 1.7)
        with pytest.raises(InputError, match="outside 0.8-2.3 m"):
            st.add_subject("S02", 70, 175)
        with pytest.raises(InputError, match="pseudonymous"):
            st.add_subject("../etc", 70, 1.7)
        st.update_subject("S01", 73.0, 1.78)
        assert st.subject("S01").mass_kg == 73.0
        with pytest.raises(InputError, match="no subject"):
            st.subject("nobody")


def test_second_instance_is_refused(tmp_path):
    with Study(tmp_path / "st"):
        with pytest.raises(SessionError, match="open in another AnkleCam"):
            Study(tmp_path / "st")
    Study(tmp_path / "st").close()  # free again once closed


def test_trials_results_and_crash_recovery(tmp_path):
    folder = tmp_path / "stüdy one"
    with Study(folder) as st:
        cal_id = st.add_calibration(_cal())
        st.add_subject("S01", 80, 1.8)
        t1 = st.new_trial("S01", calibration_id=cal_id, simulated=True)
        st.add_result(t1.id, {"k": 1000.0, "k_se": 5.0, "k_s": 215.0, "b": 140.0, "k_freq": 950.0, "frames": 450,
                                 "frames_missing": 3, "zeta": 0.5, "h_m": 1.0}, calibration_id=cal_id)
        st.add_result(t1.id, {"k": 1010.0, "k_se": 5.0, "k_s": 225.0, "b": 141.0, "k_freq": float("nan"),
                                 "warnings": ["camera 1 lost 40 frames (9 %)"]},
                      calibration_id=cal_id, method="paper")  # re-analysis keeps the old result
        st.review_trial(t1.id, accepted=True, note="+SUM(A1)")
        t2 = st.new_trial("S01", calibration_id=cal_id)  # the power goes off while recording
        assert t2.number == 2 and t2.state == "recording"
        assert st.latest_calibration()[1].loo["mean"] == 0.6
    with Study(folder) as st:
        assert st.recovered == [t2.id]
        trials = st.trials("S01")
        assert [t.state for t in trials] == ["done", "interrupted"]
        assert trials[0].result.k == 1010.0 and trials[0].result.k_freq is None
        assert len(st.results_history(t1.id)) == 2
        out = tmp_path / "report S01.csv"
        summary = write_subject_report(st, "S01", out).summary
    assert summary.accepted == 1 and summary.spreads["k"].mean == 1010.0
    rows = list(csv.reader(open(out, encoding="utf-8-sig")))
    header = next(r for r in rows if r and r[0] == "subject" and len(r) > 5)
    first = dict(zip(header, rows[rows.index(header) + 1]))
    assert first["note"] == "'+SUM(A1)" and first["k_Nm_per_rad"] == "1010"
    # a trial with losses is flagged in the report: a short code, the words beside it, the legend below
    assert first["flags"] == "LOST SIM W" and first["flag_details"] == "camera 1 lost 40 frames (9 %)"
    assert first["calibration"] == str(cal_id) and first["calibration_loo_mm"] == "0.6"
    second = dict(zip(header, rows[rows.index(header) + 2]))
    assert second["state"] == "interrupted" and second["flags"] == "CUT" and "cut off" in second["flag_details"]
    legend = {r[0]: r[1] for r in rows[rows.index(["flag", "meaning"]) + 1:]}
    assert set(legend) >= {"LOST", "SIM", "W", "CUT", "PD", "NE"}
    # one name per quantity: the summary rows use the trial columns' names
    labels = [r[0] for r in rows if r]
    assert "k_Nm_per_rad" in labels and "k_EKF_Nm_per_rad" not in labels
    assert summary.pooled is None and "needs 2 or more" in summary.pooled_note


def test_schema_version_and_newer_study_refused(tmp_path):
    with Study(tmp_path / "st") as st:
        assert st._version() == SCHEMA_VERSION
    db = sqlite3.connect(tmp_path / "st" / "study.sqlite")
    db.execute("UPDATE meta SET value='99' WHERE key='schema_version'")
    db.commit()
    db.close()
    with pytest.raises(InputError, match="newer AnkleCam"):
        Study(tmp_path / "st")


def test_broken_database_is_a_clear_error(tmp_path):
    folder = tmp_path / "st"
    folder.mkdir()
    (folder / "study.sqlite").write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(InputError, match="not a readable study database"):
        Study(folder)
    with pytest.raises(InputError, match="does not exist"):
        Study(tmp_path / "absent", create=False)


@pytest.mark.parametrize("value, expected", [
    ("=HYPERLINK(1)", "'=HYPERLINK(1)"), ("+1", "'+1"), ("-2+3", "'-2+3"), ("@x", "'@x"), ("\tx", "'\tx"),
    ("\rx", "'\rx"), ("Zoë S01", "Zoë S01"), (-3.5, -3.5), (7, 7), (float("nan"), ""), (None, ""),
    (np.float64(2.5), 2.5)])
def test_spreadsheet_safe_cells(value, expected):
    assert safe_cell(value) == expected


def test_report_to_an_unwritable_place_says_so(tmp_path):
    with Study(tmp_path / "st") as st:
        st.add_subject("S01", 70, 1.7)
        blocker = tmp_path / "file"
        blocker.write_text("x")
        with pytest.raises(InputError, match="cannot write the report"):
            write_subject_report(st, "S01", blocker / "r.csv")
        assert not list(tmp_path.glob("*.part"))
