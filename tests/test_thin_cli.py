"""The command line is parsing, core and the one formatter (issue 33 item 4): point tables are joined and
triangulated in core.geometry, trial counts come from the study, and every fit prints through the formatter."""

import json

import numpy as np
import pytest

from app.cli import main
from oracles import paper_synthetic_record
from core.geometry.point_tables import joined_image_points
from core.study.formatting import trial_figures
from core.study.records import result_from_summary
from core.study.store import Study


def test_image_points_are_joined_by_id_in_the_order_first_seen():
    ids, obs = joined_image_points([(["a", "b"], np.array([[1.0, 2.0], [3.0, 4.0]])),
                                    (["c", "a"], np.array([[5.0, 6.0], [7.0, 8.0]]))])
    assert ids == ["a", "b", "c"] and obs.shape == (2, 3, 2)
    np.testing.assert_array_equal(obs[0], [[1, 2], [3, 4], [np.nan, np.nan]])
    np.testing.assert_array_equal(obs[1], [[7, 8], [np.nan, np.nan], [5, 6]])


def test_trial_counts_come_from_the_study_and_the_cli_prints_them(tmp_path, capsys):
    with Study(tmp_path / "s") as study:
        study.add_subject("A01", 70.0, 1.7)
        study.add_subject("B02", 80.0, 1.8)
        for accepted in (True, False, None):
            trial = study.new_trial("A01", calibration_id=None)
            if accepted is not None:
                study.add_result(trial.id, {"k": 900.0, "k_s": 200.0, "b": 100.0}, calibration_id=None)
                study.review_trial(trial.id, accepted=accepted)
        counts = study.trial_counts()
    assert {s: (c.trials, c.accepted) for s, c in counts.items()} == {"A01": (3, 1), "B02": (0, 0)}
    assert main(["subject", "list", "--study", str(tmp_path / "s")]) == 0
    out = capsys.readouterr().out
    assert "A01: 70 kg, 1.7 m; 3 trials, 1 accepted" in out and "B02: 80 kg, 1.8 m; 0 trials, 0 accepted" in out


def test_the_papers_fit_prints_through_the_one_formatter(tmp_path, capsys):
    t, y, _ = paper_synthetic_record(0, 0.002)
    path = tmp_path / "angle.csv"
    path.write_text("t_s,theta_rad\n" + "".join(f"{a},{b}\n" for a, (b, _) in zip(t, y)))
    argv = ["fit", str(path), "--inertia", "100", "--mass", "80", "--h-m", "1", "--method", "paper"]
    assert main(argv + ["--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert main(argv) == 0
    text = capsys.readouterr().out
    e = trial_figures(result_from_summary(doc)).estimates
    for name in ("k", "k_s", "b"):  # the screen's, the CSV's and the PDF's text of the same numbers
        assert e[name].text() in text, name
    assert "+-" not in text and "95 % CI" in text
    assert doc["k"] == pytest.approx(1000, rel=0.02)


def test_a_subjects_report_is_one_typed_summary_whose_json_is_versioned(tmp_path, capsys):
    from core.study.report import SUBJECT_SUMMARY_SCHEMA, SubjectSummary, subject_report

    with Study(tmp_path / "s") as study:
        study.add_subject("A01", 70.0, 1.7)
        for k in (900.0, 960.0):
            trial = study.new_trial("A01", calibration_id=None)
            study.add_result(trial.id, {"k": k, "k_s": k - 700, "b": 100.0}, calibration_id=None)
            study.review_trial(trial.id, accepted=True)
        _, summary = subject_report(study, "A01", pooled=False)
    assert isinstance(summary, SubjectSummary) and summary.spreads["k"].n == 2 and summary.spreads["k"].mean == 930
    assert main(["report", "--study", str(tmp_path / "s"), "--subject", "A01", "--out", str(tmp_path / "r.csv"),
                 "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["schema"] == SUBJECT_SUMMARY_SCHEMA and doc["k"]["n"] == 2 and doc["accepted"] == 2
    assert doc["out"] == [str(tmp_path / "r.csv")]
    assert main(["report", "--study", str(tmp_path / "s"), "--subject", "A01", "--out", str(tmp_path / "r.csv")]) == 0
    assert "2 trials, 2 accepted; k over accepted: 930 ± 42 (CV 4.6 %) N m/rad" in capsys.readouterr().out
