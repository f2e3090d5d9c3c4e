"""The virtual lab over two simulated days through the app's own trial flow (issue 34, item 6): a person-like
subject measured on two days, each trial recorded, analysed, filed and accepted by the TrialService, so that the
study's own figures - each subject's CV and pooled estimate, the study's test-retest - come from the app's data."""

import datetime as dt

import pytest

from core.errors import InputError
from core.sim.demo import demo_study_text, run_demo_study
from core.study.store import Study

pytestmark = pytest.mark.slow


def test_two_simulated_days_give_cv_pooled_estimate_and_test_retest_from_the_apps_data(tmp_path):
    out = run_demo_study(tmp_path / "study", days=2, trials_per_day=1, duration_s=10.0, fps=15.0)
    trials = out["trials"]
    assert len(trials) == 4 and all(t["simulated"] for t in trials)
    assert all(t["state"] == "done" and t["accepted"] == 1 for t in trials), [t["reason"] for t in trials]
    for subject, summary in out["subjects"].items():
        days = sorted({dt.date.fromisoformat(t["started_utc"][:10]) for t in trials if t["subject_id"] == subject})
        assert len(days) == 2 and (days[1] - days[0]).days == 1
        assert summary["accepted"] == 2
        assert summary["k"]["cv_percent"] > 0.1  # a person varies: the metronome gave 0.0 %
        assert summary["pooled"] is not None, summary["pooled_note"]
    assert out["retest_note"] == "" and set(out["retest"]) == {"k", "k_s", "b"}
    assert out["retest"]["k"]["n_subjects"] == 2
    text = demo_study_text(out)
    assert "test-retest" in text and "ICC(3,1)" in text and "V01" in text and "V02" in text


def test_a_real_trial_is_never_stamped_on_another_day(tmp_path):
    study = Study(tmp_path / "s")
    try:
        study.add_subject("S01", 75.0, 1.75)
        with pytest.raises(InputError, match="only a simulated trial can be stamped on another day"):
            study.new_trial("S01", calibration_id=None, days_later=1)
        assert study.trials() == []
        later = study.new_trial("S01", calibration_id=None, simulated=True, days_later=1)
        assert dt.date.fromisoformat(later.started_utc[:10]) == \
            dt.datetime.now(dt.timezone.utc).date() + dt.timedelta(days=1)
    finally:
        study.close()


def test_only_a_simulated_study_has_a_next_day(tmp_path):
    from core.errors import SessionError
    from core.study.trials import TrialService

    with Study(tmp_path / "s") as study:
        with pytest.raises(SessionError, match="only a simulated study has another day"):
            TrialService(study).next_simulated_day()
        service = TrialService(study, simulated=True)
        tomorrow = dt.datetime.now(dt.timezone.utc).date() + dt.timedelta(days=1)
        assert service.next_simulated_day() == tomorrow.isoformat()
