"""The subject, not only the trial (issue 13): the pooled b and k_s of a subject's accepted trials with an interval
that holds, mean +- SD and CV, and test-retest reliability (ICC(3,1), SEM, MDC95) over a study's days. The
trials are written by tests/worlds.py (the nonlinear pendulum, a fading reaction), not by the virtual lab, and
analysed by the same code as a recording; their per-frame records are filed the way the app files them."""

import csv
import json
import math

import numpy as np
import pytest
import scipy.ndimage

from app.history import summary_html
from core.analysis.release import SlowError, debiased_slow_error, max_reaction_nm, shared_slow_error, \
    slow_plus_white
from core.analysis.trial import analyse_markers
from core.analysis.video_analysis import FRAME_COLUMNS, fitted_columns
from core.errors import EstimationError, InputError
from core.study.report import subject_report
from core.study.store import Study
from core.study.subject_stats import describe, icc_3_1, pooled_for_subject, retest_reliability

from worlds import hold_release_trial


def _file_trial(study, subject, result, t_s, *, day=None, accepted=True, result_dir="result"):
    """File an analysed trial as the app does: its frames.csv in the trial's result folder, its summary."""
    trial = study.new_trial(subject, calibration_id=None)
    out = study.folder / trial.folder / result_dir
    out.mkdir()
    model, in_fit = fitted_columns(result, t_s)
    with open(out / "frames.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(FRAME_COLUMNS)
        for i in range(len(t_s)):
            row = {c: "" for c in FRAME_COLUMNS}
            row.update(t_s=f"{t_s[i]:.6g}", theta_rad=f"{result.sway.theta_rad[i]:.6g}",
                       theta_model_rad="" if not np.isfinite(model[i]) else f"{model[i]:.6g}",
                       in_release_fit=int(in_fit[i]), in_recoil=0, missing=0)
            w.writerow([row[c] for c in FRAME_COLUMNS])
    study.add_result(trial.id, {**result.as_dict(), "result_dir": result_dir}, calibration_id=None)
    study.review_trial(trial.id, accepted=accepted)
    if day:
        study.db.execute("UPDATE trials SET started_utc=? WHERE id=?", (f"{day}T10:00:00Z", trial.id))
    return trial


def _subject_with_trials(tmp_path, worlds, *, mass=72.0, h=0.97):
    study = Study(tmp_path / "study")
    study.add_subject("S01", mass, 1.75)
    truths = []
    for seed, kw in worlds:
        t, ankle, cog, m, truth = hold_release_trial(seed, mass=mass, h=h, **kw)
        result = analyse_markers(t, ankle, cog, mass_kg=m)
        _file_trial(study, "S01", result, t)
        truths.append(truth)
    return study, truths


@pytest.mark.slow
def test_the_pooled_estimate_of_four_trials_holds_the_truth_and_is_tighter_than_one_trial(tmp_path):
    # another stiffness, damping, push and sway direction than the virtual lab's; reactions that stop within
    # 30 ms, so that each trial is well determined and pooling narrows the interval
    worlds = [(11 + i, dict(zeta=0.45, reaction_nm=r, tau_s=0.01, k_s=310.0, push=p, direction_deg=-20.0))
              for i, (r, p) in enumerate([(0.0, 0.08), (10.0, 0.06), (0.0, 0.09), (5.0, 0.07)])]
    study, truths = _subject_with_trials(tmp_path, worlds)
    pooled, why = pooled_for_subject(study, "S01")
    assert pooled is not None, why
    assert pooled.n_trials == 4
    assert pooled.slow_error is None  # white marker noise: no slow error is invented
    assert "marker error" not in summary_html(study.trials("S01"), pooled, "")
    single = [t for t in study.trials("S01")]
    for name in ("k", "k_s", "b"):
        lo, hi = pooled.ci95(name)
        # within 3 SE (the 95 % interval itself misses 1 in 20 by design: benchmarks/bench_pooled_coverage.py
        # measures its coverage over many subjects)
        assert abs(pooled.value(name) - truths[0][name]) < 3 * getattr(pooled, f"{name}_se"), (name, pooled.value(name), (lo, hi))
        width = hi - lo
        widths = [getattr(t.result, f"{name}_ci95")[1] - getattr(t.result, f"{name}_ci95")[0] for t in single]
        assert width < np.median(widths), (name, width, widths)
    assert abs(pooled.k - truths[0]["k"]) / truths[0]["k"] < 0.01


@pytest.mark.slow
def test_a_reaction_no_trial_of_an_over_damped_subject_shows_does_not_give_a_tight_wrong_pooled_interval(tmp_path):
    # zeta 1.2 and a 10 N m reaction fading over 0.15 s: every trial's own fit chooses the free model, whose b and
    # k_s the reaction biases the same way in all four; pooled in those models alone the interval was
    # b 369-570 and k_s 313-506 N m/rad, missing the true 319 and 260 (the pooled fit puts every trial in the
    # reaction model now, which holds the free one)
    worlds = [(300 + j, dict(zeta=1.2, reaction_nm=10.0, tau_s=0.15, noise_rad=0.002, push=0.08 * (0.8 + 0.1 * j),
                             direction_deg=-20.0 + 15.0 * j)) for j in range(4)]
    study, truths = _subject_with_trials(tmp_path, worlds)
    assert [t.result.release_model for t in study.trials("S01")] == ["free"] * 4
    pooled, why = pooled_for_subject(study, "S01")
    assert pooled is not None, why
    for name in ("b", "k_s"):
        lo, hi = pooled.ci95(name)
        assert lo <= truths[0][name] <= hi, (name, pooled.value(name), (lo, hi), truths[0][name])


@pytest.mark.parametrize("subject", [5, 11])
@pytest.mark.slow
def test_over_damped_trials_that_cannot_tell_b_from_k_s_do_not_pool_to_a_tight_wrong_interval(tmp_path, subject):
    # zeta 1.6, no reaction, noise 0.01 rad: each trial's interval is wide or open, and the trials share a ridge
    # (b and k_s rising together) that pooling does not close. A Wald interval from the curvature at the optimum
    # missed in 4 of 16 such subjects (these two: b 178 (117-270) and 192 (125-295) for a true 425; k_s 99
    # (62-159) and 112 (69-181) for 260); the profile likelihood in 1 of 16
    worlds = [(700 + 10 * subject + j, dict(zeta=1.6, reaction_nm=0.0, noise_rad=0.01, push=0.1,
                                            direction_deg=10.0 + 20.0 * j)) for j in range(3)]
    study, truths = _subject_with_trials(tmp_path, worlds)
    pooled, why = pooled_for_subject(study, "S01")
    assert pooled is not None, why
    for name in ("b", "k_s"):
        lo, hi = pooled.ci95(name)
        assert lo <= truths[0][name] <= hi, (name, pooled.value(name), (lo, hi), truths[0][name])


@pytest.mark.slow
def test_an_over_damped_subject_is_not_taken_for_a_stiff_body_held_by_an_impossible_reaction(tmp_path):
    """zeta 1.2 at the paper's noise, no reaction. Unbounded, the reaction model fitted one trial's return as a
    body 200 times too stiff held by -2974 N m that fades as the body would have moved: k_s 45683-68791 N m/rad
    for a true 260, wrong and tight; and the subject's three trials pooled to k_s 4066 N m/rad. The reaction is
    the subject's own torque, bounded by what a standing subject can add at the ankle (m g 0.3 m, 212 N m here):
    that trial's intervals are then open and it is marked poorly determined, and the pooled b and k_s are near
    the truth (k_s 270 when the three are pooled directly)."""
    study = Study(tmp_path / "study")
    study.add_subject("S01", 72.0, 1.75)
    results = {}
    for seed in (6, 8, 18):
        t, ankle, cog, mass, truth = hold_release_trial(seed, zeta=1.2, reaction_nm=0.0, noise_rad=0.02)
        results[seed] = analyse_markers(t, ankle, cog, mass_kg=mass)
        _file_trial(study, "S01", results[seed], t)
    d = results[8].as_dict()
    assert abs(d["release_model_estimates"]["reaction"]["reaction_nm"]) <= max_reaction_nm(mass) * (1 + 1e-9)
    for name in ("k", "k_s", "b"):
        lo, hi = d[f"{name}_ci95"]
        assert lo <= truth[name] <= hi, (name, d[name], (lo, hi), truth[name])
    assert d["poorly_determined"] == ["damping b", "net stiffness k_s"]
    assert "over-damped" in d["poorly_determined_advice"]
    pooled, why = pooled_for_subject(study, "S01")
    assert pooled is not None, why
    for name in ("b", "k_s"):
        lo, hi = pooled.ci95(name)
        assert lo <= truth[name] <= hi, (name, pooled.value(name), (lo, hi), truth[name])
        assert 0.5 < pooled.value(name) / truth[name] < 2.0, (name, pooled.value(name), truth[name])


@pytest.mark.slow
def test_the_pooled_damping_is_never_negative():
    """Trials whose angle swings up a little after the release (b -3 N m s/rad, as noise can make a nearly
    undamped subject look): a subject's damping is not negative, so the pooled b stops at 0 and its interval's
    lower end is open (0), where unbounded it was -3 with a Wald interval."""
    from core.analysis.pendulum import free_response
    from core.analysis.pooled import TrialRecord, pooled_fit

    rng = np.random.default_rng(5)
    inertia, records = 67.7, []
    for theta0 in (0.05, 0.06, 0.04):
        t = np.arange(-0.3, 8.0, 1 / 30)
        theta, _ = free_response(np.maximum(t, 0.0), theta0, 0.0, -3.0, 260.0, inertia, 0.01)
        records.append(TrialRecord(t_s=t, theta_rad=theta + rng.normal(0, 0.0005, t.size), inertia_kgm2=inertia,
                                   model="free", b=1.0, b_se=1.0, k_s=260.0, k_s_se=5.0,
                                   max_reaction_nm=max_reaction_nm(72.0)))
    pooled = pooled_fit(records)
    assert 0.0 <= pooled.b < 1.0 and pooled.ci95["b"][0] == 0.0, (pooled.b, pooled.ci95["b"])
    assert abs(pooled.k_s / 260.0 - 1) < 0.02


def _slowly_varying_subject(subject):
    """4 trials of an under-damped subject (zeta 0.3-0.6, a 10 N m reaction) whose marker error is 70 % a
    first-order process of 0.6 s, twice the benchmark's time constant."""
    return [(900 + 10 * subject + j, dict(zeta=0.3 + 0.1 * (subject % 4), reaction_nm=10.0, noise_rad=0.003,
                                          slow_fraction=0.7, slow_tau_s=0.6, direction_deg=40.0 * j + 7 * subject,
                                          push=0.07 + 0.01 * j)) for j in range(4)]


@pytest.mark.slow
def test_the_pooled_fit_models_a_slowly_varying_error_the_trials_share(tmp_path):
    """The trials' residuals together show the slow error (one trial of 10 s says little of it), and the pooled
    fit whitens every trial by it. Taken as white (with only the sandwich to allow for it), this subject's
    pooled k was 962 (948-978) for a true 945; of 16 such subjects, 3 intervals missed then and 2 now, and
    the SD of the errors in pooled SEs fell from 0.85 to 0.63 for b and from 1.20 to 1.08 for k_s. The error is
    corrected for what the fit takes up of it: from the residuals as they are, its time constant was 0.42 s
    for the true 0.6 s (0.21-0.52 s over the 16 subjects), corrected 0.59 s (0.24-0.68 s)."""
    study, truths = _subject_with_trials(tmp_path, _slowly_varying_subject(13))
    rows, summary = subject_report(study, "S01")  # the CSV report's rows, with the pooled fit
    pooled = summary.pooled
    assert pooled is not None, summary.pooled_note
    slow = pooled.slow_error
    assert slow is not None and 0.55 < slow.slow_fraction < 0.85 and 0.45 < slow.time_constant_s < 0.9, slow
    for name in ("k", "k_s", "b"):
        lo, hi = pooled.ci95(name)
        assert lo <= truths[0][name] <= hi, (name, pooled.value(name), (lo, hi), truths[0][name])
    # and it is said where the pooled figures are: the subject view's summary and the CSV report
    said = f"marker error {100 * slow.slow_fraction:.0f} % correlated over {slow.time_constant_s:.2f} s"
    assert said in summary_html(study.trials("S01"), pooled, "")
    assert [r for r in rows if r and r[0] == "pooled_error"][0][1].startswith(said)


def _takes_up_the_slowest_part(thetas):
    """A stand-in for a fit whose own parameters follow the error's slowest part: each record less its 2 s
    running mean."""
    return [theta - scipy.ndimage.uniform_filter1d(theta, 61, mode="nearest") for theta in thetas]


def test_the_shared_slow_error_is_corrected_for_what_the_fit_takes_up():
    # 8 records of 10 s of an error half of which varies over 0.3 s; what is left of it after the stand-in fit
    # looks faster (0.15 s), and the correction, which runs the estimator through the same fit on simulated
    # records, finds the error's own time constant again
    dt_s, n, records = 1 / 30, 300, 8
    rng = np.random.default_rng(1)
    errors = [slow_plus_white(rng, n, math.exp(-dt_s / 0.3), 0.5) for _ in range(records)]
    seen = shared_slow_error(_takes_up_the_slowest_part(errors), [dt_s] * records)
    assert seen is not None and seen.time_constant_s < 0.2, seen
    corrected = debiased_slow_error(seen, _takes_up_the_slowest_part, [np.zeros(n)] * records,
                                    [1.0] * records, [dt_s] * records)
    assert 0.24 < corrected.time_constant_s < 0.36 and 0.4 < corrected.slow_fraction < 0.6, corrected


def test_the_slow_error_is_kept_as_estimated_when_no_simulated_subject_shows_one():
    dt_s, n = 1 / 30, 300
    error = SlowError(math.exp(-dt_s / 0.3), 0.5, dt_s)
    rng = np.random.default_rng(2)

    def fit_leaves_white_noise(thetas):
        return [rng.normal(size=n) for _ in thetas]

    assert debiased_slow_error(error, fit_leaves_white_noise, [np.zeros(n)] * 4, [1.0] * 4, [dt_s] * 4) == error
    # and an error that does not vary slowly at all is not moved
    white = SlowError(0.0, 0.5, dt_s)
    assert debiased_slow_error(white, _takes_up_the_slowest_part, [np.zeros(n)] * 4, [1.0] * 4, [dt_s] * 4) == white


@pytest.mark.slow
def test_trials_that_truly_differ_widen_the_pooled_interval(tmp_path):
    # the same subject stiffer on some trials than others (+-20 % k_s): the pooled interval is the subject's
    worlds = [(31 + i, dict(zeta=0.4, reaction_nm=0.0, k_s=k_s, noise_rad=0.0005))
              for i, k_s in enumerate([210.0, 310.0, 250.0, 290.0])]
    study, truths = _subject_with_trials(tmp_path, worlds)
    pooled, why = pooled_for_subject(study, "S01")
    assert pooled is not None, why
    assert pooled.heterogeneity_k_s > 4.0
    lo, hi = pooled.k_s_ci95
    mean_truth = np.mean([t["k_s"] for t in truths])
    assert lo <= mean_truth <= hi
    assert (hi - lo) / 2 > 0.05 * pooled.k_s


@pytest.mark.slow
def test_a_pooled_estimate_needs_two_trials_with_records_and_says_which_are_left_out(tmp_path):
    study, _ = _subject_with_trials(tmp_path, [(41, dict(zeta=0.4, reaction_nm=0.0))])
    pooled, why = pooled_for_subject(study, "S01")
    assert pooled is None and "needs 2 or more accepted trials" in why
    # a second accepted trial whose record is gone: left out, and said so
    t, ankle, cog, m, _ = hold_release_trial(42, zeta=0.4, reaction_nm=0.0)
    trial = _file_trial(study, "S01", analyse_markers(t, ankle, cog, mass_kg=m), t)
    (study.folder / trial.folder / "result" / "frames.csv").unlink()
    pooled, why = pooled_for_subject(study, "S01")
    assert pooled is None
    assert "1 of 2 accepted have one" in why and "frames.csv" in why and "does not exist" in why


@pytest.mark.slow
def test_a_record_edited_into_nonsense_or_replaced_by_a_link_is_refused_not_read(tmp_path):
    study, _ = _subject_with_trials(tmp_path, [(51, dict(zeta=0.4, reaction_nm=0.0)),
                                              (52, dict(zeta=0.4, reaction_nm=0.0))])
    first, second = study.trials("S01")
    path = study.folder / first.folder / "result" / "frames.csv"
    text = path.read_text().splitlines()
    text[5] = text[5].rsplit(",", 1)[0] + ",yes"
    path.write_text("\n".join(text) + "\n")
    pooled, why = pooled_for_subject(study, "S01")
    assert pooled is None and "'in_release_fit' holds something other than 0 and 1" in why
    other = study.folder / second.folder / "result" / "frames.csv"
    path.unlink()
    path.symlink_to(other)
    pooled, why = pooled_for_subject(study, "S01")
    assert pooled is None and "symbolic link" in why


def test_describe_gives_mean_sd_and_cv_and_none_where_they_are_undefined():
    d = describe([100.0, 110.0, 90.0, None, math.nan])
    assert d["n"] == 3 and d["mean"] == pytest.approx(100.0) and d["sd"] == pytest.approx(10.0)
    assert d["cv_percent"] == pytest.approx(10.0)
    assert describe([5.0]) == {"n": 1, "mean": 5.0, "sd": None, "cv_percent": None}
    assert describe([])["mean"] is None


def test_icc_3_1_matches_shrout_and_fleiss_worked_example():
    # Shrout & Fleiss (1979), Table 2: six targets rated by four judges; ICC(3,1) = 0.71
    ratings = np.array([[9, 2, 5, 8], [6, 1, 3, 2], [8, 4, 6, 8], [7, 1, 2, 6], [10, 5, 6, 9], [6, 2, 4, 7]], float)
    rel = icc_3_1(ratings)
    assert rel.icc == pytest.approx(0.715, abs=0.005)
    lo, hi = rel.icc_ci95
    assert 0.2 < lo < rel.icc < hi < 1.0
    assert rel.sem == pytest.approx(math.sqrt(1.019), abs=0.01)  # MS error of the example
    assert rel.mdc95 == pytest.approx(1.96 * math.sqrt(2) * rel.sem, rel=1e-3)
    with pytest.raises(EstimationError, match="two or more subjects"):
        icc_3_1(ratings[:1])


def test_retest_reliability_over_a_study_uses_each_subjects_first_two_days(tmp_path):
    study = Study(tmp_path / "study")
    rng = np.random.default_rng(7)
    true_k = {s: k for s, k in zip("ABCDEFGHIJ", rng.uniform(700.0, 1000.0, 10))}
    for sid, k in true_k.items():
        study.add_subject(sid, 70.0, 1.7)
        for day in ("2026-03-02", "2026-03-09"):
            for _ in range(2):
                trial = study.new_trial(sid, calibration_id=None)
                kk = k + rng.normal(0, 15.0)
                study.add_result(trial.id, {"k": kk, "k_s": kk - 650.0, "b": 0.0 * kk + 150 + rng.normal(0, 30)},
                                 calibration_id=None)
                study.review_trial(trial.id, accepted=True)
                study.db.execute("UPDATE trials SET started_utc=? WHERE id=?", (f"{day}T10:00:00Z", trial.id))
    rel, why = retest_reliability(study)
    assert why == ""
    assert rel["k"]["n_subjects"] == 10 and rel["k"]["n_sessions"] == 2
    assert rel["k"]["icc"] > 0.9 and rel["k"]["icc_ci95"][0] > 0.5
    # day means of two trials with SD 15: 10.6 N m/rad (99.8 % of such studies give 4-18.5)
    assert 4.0 < rel["k"]["sem"] < 18.5
    assert rel["b"]["icc"] < 0.6  # b differs between subjects only by noise here
    # one subject measured on one day only is not enough
    study2 = Study(tmp_path / "other")
    study2.add_subject("A", 70.0, 1.7)
    assert retest_reliability(study2) == ({}, "test-retest needs two or more subjects measured on two or more "
                                               "days; none is yet")


def test_a_kept_pooled_estimate_is_read_back_as_it_was_and_a_damaged_one_is_named():
    from core.study.subject_stats import SharedSlowError, SubjectPooled

    pooled = SubjectPooled(b=120.0, b_se=4.0, b_ci95=(112.0, 128.0), k_s=300.0, k_s_se=10.0,
                           k_s_ci95=(280.0, math.inf), k=960.0, k_se=10.0, k_ci95=(940.0, math.inf),
                           mgh_Nm_per_rad=660.0, n_trials=3, heterogeneity_b=1.0, heterogeneity_k_s=2.5,
                           slow_error=SharedSlowError(0.6, 0.4))
    kept = json.loads(json.dumps(pooled.as_dict()))  # as the study keeps it: JSON, an open end as null
    assert kept["k_s_ci95"] == [280.0, None]
    assert SubjectPooled.from_dict(kept) == pooled
    for damage, said in (("not a dict", "record is not a pooled estimate"), ({**kept, "k": "960"}, "k is not a number"),
                         ({**kept, "b_se": -1.0}, "b SE is not a number"),
                         ({**kept, "k_s_ci95": [280.0]}, "k_s interval is not two numbers"),
                         ({**kept, "n_trials": 1}, "trial count is not a whole number of 2 or more"),
                         ({**kept, "slow_error": [0.6]}, "shared marker error is not one"),
                         ({**kept, "slow_error": {"slow_fraction": 0.6}}, "time constant is not a number")):
        with pytest.raises(InputError, match=said) as info:
            SubjectPooled.from_dict(damage)
        assert "accept or reject a trial of the subject to fit it again" in str(info.value)
