"""The trial service, without Qt: arm, record (frames from the virtual lab through the same sinks and live
processing as the app), stop, analysis, filing, review, interruption by a camera failure and by closing the
app, re-analysis, and the one state machine that the study stores."""

from pathlib import Path

import numpy as np
import pytest

from core.errors import InputError, SessionError
from core.sim.lab import CLOCK_BASE_S, SubjectSpec, VirtualLab, VirtualLabCamera, record_trial
from core.sway.angle import angle_in_plane
from core.study.session import STORED_STATES, SessionController, State
from core.study.report_pdf import subject_report_pages
from core.study.store import TRIAL_STATES, Study
from core.study.trials import AUTO_STOP_MIN_S, AnalysisRequested, SkippedTrial, StateChanged, TrialFiled, TrialService


class Clock:
    def __init__(self, t_s: float):
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s


def _service(tmp_path, calibration, clock=None):
    study = Study(tmp_path / "study")
    study.add_subject("S01", 75.0, 1.75)
    service = TrialService(study, clock=clock or Clock(CLOCK_BASE_S))
    service.set_calibration(calibration)
    events = []
    service.add_listener(events.append)
    return study, service, events


def _record(service, lab, clock, duration_s: float, *, fail_camera_after_s: float | None = None):
    """Feed both lab cameras' frames, in capture order, to the sinks and the live processing, as the capture
    threads and the GUI thread do. Returns the number of frame pairs fed."""
    sinks = service.start_recording([((640, 480), 30.0)] * 2, start_s=CLOCK_BASE_S)
    cams = [VirtualLabCamera(lab, k, duration_s=duration_s) for k in range(2)]
    for cam in cams:
        cam.open()
    pending = [cam.read() for cam in cams]
    while any(f is not None for f in pending):
        slot = min((k for k in range(2) if pending[k] is not None), key=lambda k: pending[k].t_capture_s)
        frame = pending[slot]
        clock.t_s = frame.t_capture_s
        if fail_camera_after_s is not None and frame.t_capture_s - CLOCK_BASE_S > fail_camera_after_s:
            service.interrupt("camera 1 stopped delivering frames (unplugged?)")
            break
        fix = service.live.detect(slot, frame.image)
        sinks[slot].put(frame, fix)
        service.add_fix(slot, fix, frame.t_capture_s)
        if service.state != State.RECORDING:  # stopped by the auto-stop rule
            break
        pending[slot] = cams[slot].read()
    for cam in cams:
        cam.close()
    return sinks


def test_the_stored_states_are_the_state_machines():
    assert TRIAL_STATES == tuple(s.value for s in STORED_STATES)
    assert set(TRIAL_STATES) <= {s.value for s in State}


@pytest.mark.slow
def test_a_trial_from_arming_to_filing(tmp_path, lab_calibration):
    lab, calib = lab_calibration
    lab = VirtualLab(subject=SubjectSpec(duration_s=14.0, zeta=0.4), seed=5)
    clock = Clock(CLOCK_BASE_S)
    study, service, events = _service(tmp_path, calib.calibration, clock)
    with pytest.raises(SessionError, match="arm the trial first"):
        service.start_recording([((640, 480), 30.0)] * 2)
    service.arm("S01")
    assert service.state == State.ARMED and study.trials() == []  # no row before the first frame
    _record(service, lab, clock, 14.0)
    # the auto-stop rule ended it once the subject had settled, and handed it to the analysis
    assert service.state == State.ANALYSING
    requests = [e.request for e in events if isinstance(e, AnalysisRequested)]
    assert len(requests) == 1 and requests[0].live_markers
    trial = study.trial(requests[0].trial_id)
    assert trial.state == "analysing" and trial.frames > 30 * AUTO_STOP_MIN_S
    assert clock.t_s - CLOCK_BASE_S < 14.0, "stopped by the auto-stop rule, before the cameras ran out"
    analysis = requests[0].run()
    filed = service.analysis_finished(requests[0], analysis)
    assert filed.state == "done" and service.state == State.DONE
    k = study.trials("S01")[0].result.k
    assert k == pytest.approx(lab.truth.k, rel=0.03)
    assert [e.trial.id for e in events if isinstance(e, TrialFiled)] == [trial.id]
    # the live view now reads theta in the trial's plane and sign
    np.testing.assert_allclose(service.live.sway.direction, analysis.result.sway.direction)
    assert service.live.sway.direction_source == "trial"
    # and so does the trace already on screen (it once stepped where the plane changed)
    last = service.last_point
    in_trial_plane = float(angle_in_plane(last.cog_mm - last.ankle_mm, analysis.result.sway.direction)[0][0])
    assert abs(last.theta_rad - in_trial_plane) > 1e-4, "the live plane was the trial's already: nothing tested"
    assert service.live_theta[-1] == pytest.approx(in_trial_plane, abs=1e-12)
    with pytest.raises(SessionError, match="arm the trial first"):
        service.start_recording([((640, 480), 30.0)] * 2)
    service.review(True, "good trial")
    assert study.trial(trial.id).note == "good trial"
    # the report's drawing of the trial was made with its plots, once, and the PDF embeds it (issue 32)
    assert len(list(Path(requests[0].out_dir).glob("report-trial-*.png"))) == 1
    pages, _ = subject_report_pages(study, "S01")
    assert sum(len(ax.images) for page in pages for ax in page.axes) == 1
    # the next trial starts without the last one's note and its own number
    service.arm("S01")
    assert service.trial is None and service.controller.session.trial_number == 2
    seen = [(e.old.value, e.new.value) for e in events if isinstance(e, StateChanged)]
    assert seen == [("idle", "armed"), ("armed", "recording"), ("recording", "analysing"), ("analysing", "done"),
                    ("done", "idle"), ("idle", "armed")]
    # re-analysis of the filed trial from the study: a new current result, the old one kept
    service.disarm()
    before = next(t for t in study.trials("S01") if t.id == trial.id)
    request = service.reanalyse(trial.id)
    # the same data as the filed result (its live marker fixes), so the same numbers (issue 32)
    assert service.state == State.ANALYSING and request.live_markers and request.out_dir.name.startswith("result-")
    service.analysis_finished(request, request.run())
    assert len(study.results_history(trial.id)) == 2
    after = next(t for t in study.trials("S01") if t.id == trial.id)
    assert [getattr(after.result, q) for q in ("k", "k_s", "b", "k_ci95", "b_ci95")] == \
        [getattr(before.result, q) for q in ("k", "k_s", "b", "k_ci95", "b_ci95")]
    filed = [e for e in events if isinstance(e, TrialFiled)][-1]
    assert filed.reanalysis.startswith(f"trial {trial.number} analysed again from the same data: k ")
    assert "as before; still accepted" in filed.reanalysis and "accept or reject" not in filed.reanalysis
    study.close()


@pytest.mark.slow
def test_a_camera_failure_keeps_the_recording_and_it_can_be_analysed(tmp_path, lab_calibration):
    lab, calib = lab_calibration
    lab = VirtualLab(subject=SubjectSpec(duration_s=12.0), seed=2)
    clock = Clock(CLOCK_BASE_S)
    study, service, events = _service(tmp_path, calib.calibration, clock)
    service.arm("S01")
    sinks = _record(service, lab, clock, 12.0, fail_camera_after_s=2.0)
    assert service.state == State.INTERRUPTED
    trial = study.trial(service.trial.id)
    assert trial.state == "interrupted" and "unplugged" in trial.reason and trial.frames >= 55
    frame = VirtualLabCamera(lab, 0, duration_s=1.0)
    frame.open()
    sinks[0].put(frame.read(), None)  # a capture thread that has not let go yet: ignored, nothing breaks
    frame.close()
    assert sinks[0].recorder.frames_written == trial.frames or sinks[0].recorder.frames_written >= 55
    request = service.reanalyse()
    assert service.state == State.ANALYSING
    service.analysis_failed(request, "no release in 2 s of recording")
    assert study.trial(trial.id).state == "failed" and service.state == State.FAILED
    with pytest.raises(SessionError, match="can be rejected, not accepted"):
        service.review(True)
    service.review(False, "camera cable")
    study.close()


def test_closing_the_app_mid_trial_keeps_it_as_interrupted_and_says_so_on_reopening(tmp_path, lab_calibration):
    lab, calib = lab_calibration
    clock = Clock(CLOCK_BASE_S)
    study, service, _ = _service(tmp_path, calib.calibration, clock)
    service.arm("S01")
    service.start_recording([((640, 480), 30.0)] * 2)
    service.close()
    trial = study.trials("S01")[0]
    assert trial.state == "interrupted" and "closed while recording" in trial.reason
    study.close()


def test_a_crash_mid_analysis_is_said_on_reopening(tmp_path, lab_calibration):
    _, calib = lab_calibration
    study, service, _ = _service(tmp_path, calib.calibration)
    service.arm("S01")
    service.start_recording([((640, 480), 30.0)] * 2)
    service.stop_recording()
    study.close()  # the app died while the analysis ran
    with Study(tmp_path / "study") as again:
        trial = again.trials("S01")[0]
        assert trial.state == "failed" and "analyse it again" in trial.reason


def test_refusals_name_the_fix(tmp_path, lab_calibration):
    _, calib = lab_calibration
    study = Study(tmp_path / "study")
    study.add_subject("S01", 75.0, 1.75)
    service = TrialService(study)
    with pytest.raises(SessionError, match="calibrate the cameras first"):
        service.arm("S01")
    service.set_calibration(calib.calibration)
    with pytest.raises(InputError, match="no subject 'S02'"):
        service.arm("S02")
    with pytest.raises(SessionError, match="choose a subject"):
        service.arm("")
    with pytest.raises(SessionError, match="nothing is recording"):
        service.stop_recording()
    with pytest.raises(SessionError, match="no trial to analyse again"):
        service.reanalyse()
    with pytest.raises(InputError, match="does not exist"):
        service.import_recording("S01", [tmp_path / "missing0.avi", tmp_path / "missing1.avi"], calib.calibration)
    assert study.trials() == []  # a refused import leaves nothing behind
    service.arm("S01")
    service.start_recording([((640, 480), 30.0)] * 2)
    with pytest.raises(SessionError, match="stop the recording"):
        service.set_calibration(calib.calibration)
    with pytest.raises(SessionError, match="busy"):
        service.reanalyse(1)
    study.close()


@pytest.mark.slow
def test_an_imported_recording_is_filed_as_the_app_files_one(tmp_path, lab_calibration):
    lab, calib = lab_calibration
    lab = VirtualLab(subject=SubjectSpec(duration_s=12.0), seed=4)
    videos, truth = record_trial(lab, tmp_path / "rec")
    study, service, events = _service(tmp_path, calib.calibration)
    request = service.import_recording("S01", videos, calib.calibration)
    trial = study.trial(request.trial_id)
    assert trial.state == "analysing" and sorted(p.name for p in request.videos) == ["cam0.avi", "cam1.avi"]
    assert all(p.with_name(p.name + ".timestamps.csv").is_file() for p in request.videos)
    service.analysis_finished(request, request.run())
    row = study.trials("S01")[0]
    assert row.state == "done" and row.result.k == pytest.approx(truth.truth.k, rel=0.03)
    assert [past.current for past in study.results_history(row.id)] == [True]
    assert len(study.latest_sway_direction()) == 2  # the filed result's plane of sway
    study.close()
    # a new service on the study reads theta live as that trial did
    with Study(tmp_path / "study") as again:
        assert TrialService(again).live.sway.direction_source == "trial"


def test_the_state_machine_refuses_illegal_steps():
    c = SessionController()
    seen = []
    c.add_listener(lambda old, new, s: seen.append(new.value))
    with pytest.raises(SessionError, match="idle to recording"):
        c.start_recording()
    with pytest.raises(SessionError, match="choose a subject"):
        c.arm("", 1)
    c.arm("S01", 1)
    c.start_recording()
    c.stop_recording()
    with pytest.raises(SessionError, match="analysing to idle"):
        c.next_trial()
    c.analysis_finished(True)
    c.next_trial()
    c.arm("S01", 2)
    c.start_recording()
    c.interrupt("camera 1 unplugged")
    assert c.state == State.INTERRUPTED and c.session.reason == "camera 1 unplugged"
    c.reanalyse("S01", 2)
    c.analysis_finished(False, "no release")
    assert seen == ["armed", "recording", "analysing", "done", "idle", "armed", "recording", "interrupted",
                    "analysing", "failed"]
    with pytest.raises(SessionError):
        c.stop_recording()


def test_a_batch_reanalysis_lists_the_trials_it_cannot_do(tmp_path):
    from core.geometry.calibration_io import Calibration
    from core.sim.virtual_lab import paper_cameras

    cal = Calibration(cameras=[c.as_dlt_camera() for c in paper_cameras()],
                      loo={"mean": 0.6, "sd": 0.3, "max": 1.7, "n": 280}, source="test")
    study, service, _ = _service(tmp_path, cal)
    for _ in range(2):
        service.arm("S01")
        service.start_recording([((640, 480), 30.0)] * 2)
        service.analysis_failed(service.stop_recording(), "not analysed in this test")
    first, second = study.trials("S01")
    for video in Path(second.path).glob("cam*.avi"):
        video.unlink()  # the videos of a trial lost (a disk restored without them)
    requests, skipped = service.stored_requests()
    assert [r.trial_id for r in requests] == [first.id]
    assert requests[0].out_dir.name.startswith("result-") and not requests[0].live_markers
    assert skipped == [SkippedTrial(second.id, "S01", 2, f"its videos are not in {second.path}")]
    study.close()
