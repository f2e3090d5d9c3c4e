"""What the study returns is typed (issue 32, item 2): a stored trial is a frozen FiledTrial whose FiledResult
round-trips what was filed, a misspelt field fails at once, and a fresh analysis' summary reads into the same
FiledResult as the study reads back."""

import dataclasses
import math
import sqlite3

import pytest

from core.errors import InputError
from core.study.records import EkfCrossCheck, FiledResult, FiledTrial, result_from_summary
from core.study.store import Study

EKF = {"b": 141.5, "k_s": 208.0, "t_s": [0.0, 0.1, 0.2], "b_track": [100.0, 130.0, 141.5],
       "b_sd": [30.0, 12.0, 6.0], "k_s_track": [250.0, 215.0, 208.0], "k_s_sd": [40.0, 15.0, 7.0]}
SUMMARY = {"k": 966.8, "k_se": 0.3, "k_s": 212.4, "k_s_se": 2.1, "b": 140.2, "b_se": 1.5, "h_m": 0.95,
           "zeta": 0.45, "omega_n": 5.71, "k_freq": 916.8, "k_over_mgh": 1.43, "t_recoil_s": 3.2, "frames": 420,
           "frames_missing": 7, "error": None, "k_ci95": [965.5, 968.1], "k_s_ci95": [208.0, math.inf],
           "b_ci95": [136.0, 144.9], "release_amplitude_deg": 5.7, "t_release_s": 2.9, "inertia_kgm2": 65.0,
           "k_freq_corrected": 963.0, "warnings": ["camera 1 lost 40 frames (9 %)"],
           "poorly_determined": ["net stiffness k_s"], "ekf_cross_check": EKF, "release_model": "free",
           "marker_source": "live", "sync": {"cameras": [{"drops": 0}, {"drops": 40}]}, "result_dir": "result",
           "k_freq_reason": None}


@pytest.fixture
def study(tmp_path):
    with Study(tmp_path / "study") as st:
        st.add_subject("S01", 72.0, 1.75)
        yield st


def test_a_stored_trial_is_a_frozen_record_that_round_trips_what_was_filed(study):
    new = study.new_trial("S01", calibration_id=None, simulated=True)
    assert isinstance(new, FiledTrial) and new.result is None and not new.has_estimate
    assert (new.number, new.state, new.drops, new.simulated, new.accepted) == (1, "recording", (), 1, None)
    study.add_result(new.id, SUMMARY, calibration_id=None)
    study.review_trial(new.id, accepted=True, note="calm")
    trial = study.trial(new.id)
    assert trial == study.trials("S01")[0]  # one reading, by id or listed
    r = trial.result
    assert isinstance(r, FiledResult) and trial.has_estimate and (trial.state, trial.accepted) == ("done", 1)
    assert (r.k, r.k_se, r.k_s, r.b, r.frames, r.frames_missing) == (966.8, 0.3, 212.4, 140.2, 420, 7)
    assert r.k_ci95 == (965.5, 968.1) and r.b_ci95 == (136.0, 144.9)
    assert r.k_s_ci95 == (208.0, math.inf)  # stored as null (JSON has no infinity), read as an open upper end
    assert r.warnings == ("camera 1 lost 40 frames (9 %)",) and trial.warnings == r.warnings
    assert r.poorly_determined == ("net stiffness k_s",) and r.lost_frames == (0, 40)
    assert r.ekf_cross_check == EkfCrossCheck(141.5, 208.0, *(tuple(EKF[n]) for n in
                                                              ("t_s", "b_track", "b_sd", "k_s_track", "k_s_sd")))
    assert (r.release_model, r.marker_source, r.result_dir, r.method) == ("free", "live", "result", "best")
    # frozen, and a misspelt field fails at once instead of reading None
    with pytest.raises(dataclasses.FrozenInstanceError):
        trial.note = "edited"
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.k = 1.0
    with pytest.raises(AttributeError):
        trial.result.k_ci  # noqa: B018
    with pytest.raises(AttributeError):
        trial.k  # the estimate is the result's, not the row's  # noqa: B018


def test_a_fresh_analysis_reads_into_the_same_record_as_the_study_reads_back(study):
    trial = study.new_trial("S01", calibration_id=None)
    fresh = result_from_summary({**SUMMARY, "k_se": float("nan")})  # NaN is no figure, as the study stores it
    study.add_result(trial.id, {**SUMMARY, "k_se": float("nan")}, calibration_id=None)
    stored = study.trial(trial.id).result
    assert fresh.k_se is None and fresh == dataclasses.replace(stored, id=None, method=None)


def test_what_a_stored_summary_does_not_hold_well_formed_is_left_out(study):
    trial = study.new_trial("S01", calibration_id=None)
    study.add_result(trial.id, {**SUMMARY, "ekf_cross_check": {**EKF, "t_s": [0.0, 0.2, 0.1]},
                                "k_ci95": ["965", 968.1], "warnings": ["kept", 3], "marker_source": "camera",
                                "release_model": "=cmd"}, calibration_id=None)
    r = study.trial(trial.id).result
    assert r.ekf_cross_check is None and r.k_ci95 is None and r.warnings == ("kept",)
    assert r.marker_source is None and r.release_model is None and r.k == 966.8


def test_a_damaged_result_row_is_refused_by_the_trial_too(study):
    trial = study.new_trial("S01", calibration_id=None)
    study.add_result(trial.id, SUMMARY, calibration_id=None)
    db = sqlite3.connect(study.folder / "study.sqlite")
    db.execute("UPDATE results SET k='nine hundred'")  # a REAL column keeps text that is no number
    db.commit()
    db.close()
    with pytest.raises(InputError, match="stored k reads 'nine hundred', not a finite number"):
        study.trial(trial.id)


def test_a_read_only_view_reads_its_trials_once_so_a_report_is_one_snapshot(tmp_path):
    with Study(tmp_path / "s") as study:
        study.add_subject("S01", 75.0, 1.75)
        study.new_trial("S01", calibration_id=None)
        with Study(tmp_path / "s", read_only=True) as view:
            first = view.trials("S01")
            study.new_trial("S01", calibration_id=None)  # filed while the report is being made
            assert [t.number for t in view.trials("S01")] == [1] and view.trials("S01") == first
            assert [t.number for t in study.trials("S01")] == [1, 2]  # the study itself reads what is there
        with Study(tmp_path / "s", read_only=True) as view:  # the next report sees it
            assert [t.number for t in view.trials("S01")] == [1, 2]


def test_every_result_of_a_trial_is_kept_typed_and_the_current_one_is_what_the_trial_shows(study):
    new = study.new_trial("S01", calibration_id=None, simulated=True)
    study.add_result(new.id, SUMMARY, calibration_id=None)
    study.add_result(new.id, {**SUMMARY, "k": 970.2, "marker_source": "video"}, calibration_id=None)
    past = study.results_history(new.id)
    assert [p.current for p in past] == [False, True]
    assert [(p.result.k, p.result.marker_source) for p in past] == [(966.8, "live"), (970.2, "video")]
    assert past[1].result == study.trial(new.id).result and past[0].created_utc <= past[1].created_utc
    db = sqlite3.connect(study.folder / "study.sqlite")
    with db:
        db.execute("UPDATE results SET k='soft' WHERE trial_id=? AND current=0", (new.id,))
    db.close()
    with pytest.raises(InputError, match=r"result 1's stored k reads 'soft'.*restore it from a backup"):
        study.results_history(new.id)
