"""The one batch re-analysis (core.study.batch): progress that counts what came back, each trial's failure kept
apart, cancellation of what has not started, and the trial service analysing for as long as the batch runs;
on a local process pool (the default) and on a Dask cluster (`anklecam reanalyze --scheduler`)."""

import concurrent.futures as cf
import io
import json
from contextlib import redirect_stdout
from pathlib import Path

import pytest

from core.study.batch import BatchReanalysis, FailedTrial, TrialOutcome, analyse_request, local_executor
from core.study.session import State
from core.study.store import Study
from core.study.trials import NO_CALIBRATION, AnalysisRequest, SkippedTrial, TrialService


class HeldExecutor(cf.Executor):
    """Futures that finish only when the test says: the order in which trials come back is the test's."""

    def __init__(self):
        self.futures: list[cf.Future] = []

    def submit(self, fn, /, *args, **kwargs):
        future = cf.Future()
        self.futures.append(future)
        return future

    def finish(self, k: int, outcome=None, error: Exception | None = None) -> None:
        future = self.futures[k]
        future.set_running_or_notify_cancel()
        if error is not None:
            future.set_exception(error)
        else:
            future.set_result(outcome)


def _stored_trials(study: Study, n: int) -> list[AnalysisRequest]:
    """n trials of S01 that were recorded and failed (their videos are never read: the executor is held)."""
    study.add_subject("S01", 75.0, 1.75)
    requests = []
    for _ in range(n):
        trial = study.new_trial("S01", calibration_id=None)
        study.set_trial_state(trial.id, State.FAILED, reason="not analysed yet")
        requests.append(AnalysisRequest(trial_id=trial.id, calibration_id=None, calibration=None, videos=(),
                                        mass_kg=75.0, out_dir=Path(trial.path) / "result"))
    return requests


def test_progress_counts_what_came_back_keeps_each_failure_and_a_cancel_stops_the_rest(tmp_path):
    with Study(tmp_path / "s") as study:
        requests = _stored_trials(study, 3)
        service = TrialService(study)
        states = []
        service.add_listener(lambda e: states.append(e.new) if hasattr(e, "new") else None)
        batch = BatchReanalysis(service, requests)
        executor, came_back = HeldExecutor(), []
        batch.start(executor, on_outcome=came_back.append)
        assert service.state == State.ANALYSING and states == [State.ANALYSING]  # nothing armed beside it
        assert batch.progress.text() == "analysing again: 0 of 3 done..."
        executor.finish(1, TrialOutcome(requests[1].trial_id, None, "its videos are unreadable"))
        progress = batch.file(came_back[-1])
        # the issue: "7 trials analysed again" after the first; now the count of those that came back
        assert progress.text() == "analysing again: 1 of 3 done..." and not progress.finished
        executor.finish(0, error=RuntimeError("worker lost"))  # the executor's own failure: this trial's
        progress = batch.file(came_back[-1])
        assert progress.failed == (FailedTrial(requests[1].trial_id, "its videos are unreadable"),
                                   FailedTrial(requests[0].trial_id, "RuntimeError: worker lost"))
        assert service.state == State.ANALYSING
        assert batch.cancel() == 1  # the third never started
        assert came_back[-1].cancelled and batch.file(came_back[-1]) == batch.progress  # counted once
        progress = batch.progress
        assert progress.finished and (progress.done, progress.filed, progress.cancelled) == (2, 0, 1)
        assert progress.text().startswith("0 trials analysed again (the earlier results are kept); stopped, 1 not "
                                          "started; not analysed again: trial id 2: its videos are unreadable")
        assert service.state == State.FAILED and states[-1] == State.FAILED  # none filed: no estimate in hand
        assert batch.cancel() == 0 and states.count(State.FAILED) == 1  # ended once
        assert [t.state for t in study.trials("S01")] == ["failed"] * 3  # each keeps what it had


def test_a_batch_is_refused_while_a_trial_is_in_hand(tmp_path):
    from core.errors import SessionError

    with Study(tmp_path / "s") as study:
        requests = _stored_trials(study, 1)
        service = TrialService(study)
        service.controller.arm("S01", 2)
        with pytest.raises(SessionError, match="busy \\(armed\\)"):
            BatchReanalysis(service, requests).start(HeldExecutor())


def test_a_trial_whose_videos_cannot_be_read_is_that_trials_failure(tmp_path):
    """analyse_request keeps AnkleCam's own errors as the trial's outcome (files that are no videos): on a
    worker, nothing is raised; the batch says it of that trial and goes on."""
    from core.geometry.calibration_io import Calibration
    from core.sim.virtual_lab import paper_cameras

    with Study(tmp_path / "s") as study:
        request = _stored_trials(study, 1)[0]
        folder = Path(study.trial(request.trial_id).path)
        videos = (folder / "cam0.avi", folder / "cam1.avi")
        for video in videos:
            video.write_bytes(b"not a video" * 100)
        calibration = Calibration(cameras=[c.as_dlt_camera() for c in paper_cameras()])
        outcome = analyse_request(AnalysisRequest(**{**request.__dict__, "videos": videos,
                                                     "calibration": calibration}))
        assert outcome.analysis is None and not outcome.cancelled
        assert "cam0.avi" in outcome.error, outcome.error


@pytest.fixture(scope="module")
def study_of_two_recordings(tmp_path_factory):
    """A study holding two recorded virtual-lab trials of S01 (one 9 s recording at 15 fps filed twice, with
    the lab's own cameras as the calibration), not analysed yet."""
    from dataclasses import replace

    from core.geometry.calibration_io import Calibration
    from core.sim.lab import DEFAULT_TIMING, SubjectSpec, VirtualLab, record_trial

    timing = tuple(replace(t, fps=15.0) for t in DEFAULT_TIMING)  # half the rendering and tracking
    lab = VirtualLab(subject=SubjectSpec(duration_s=9.0), seed=31, timing=timing)
    videos, _ = record_trial(lab, tmp_path_factory.mktemp("recording"))
    calibration = Calibration(cameras=[c.as_dlt_camera() for c in lab.cameras])
    folder = tmp_path_factory.mktemp("study") / "S"
    with Study(folder) as study:
        study.add_subject("S01", 75.0, 1.75)
        service = TrialService(study)
        for _ in range(2):
            request = service.import_recording("S01", videos, calibration)
            service.analysis_failed(request, "not analysed yet")
            service.controller.next_trial()
    return folder


def _reanalyze(*argv) -> tuple[int, dict]:
    from app.cli import main

    out = io.StringIO()
    with redirect_stdout(out):
        code = main(["reanalyze", *argv, "--json"])
    return code, json.loads(out.getvalue())


@pytest.mark.slow
def test_reanalyze_runs_on_a_local_dask_cluster(study_of_two_recordings):
    """`anklecam reanalyze --scheduler ADDRESS`: the trials analysed by a Dask cluster's worker and filed here
    (issue 33, item 3)."""
    distributed = pytest.importorskip("distributed", reason="Dask's distributed is the optional 'cluster' extra: "
                                                            "pip install 'anklecam[cluster]'")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) \
            as cluster:
        code, out = _reanalyze("--study", str(study_of_two_recordings), "--scheduler", cluster.scheduler_address)
    assert code == 0, out
    assert (out["trials"], out["reanalysed"], out["failed"], out["skipped"]) == (2, 2, [], [])
    with Study(study_of_two_recordings, create=False) as study:
        trials = study.trials("S01")
        assert [t.state for t in trials] == ["done", "done"] and all(t.result.k for t in trials)


@pytest.mark.slow
def test_the_local_pool_and_the_cluster_file_the_same_numbers(study_of_two_recordings):
    """The default executor (a local process pool) gives what the cluster gave: one runner, two executors."""
    with Study(study_of_two_recordings, create=False) as study:
        before = [t.result.k for t in study.trials("S01")]
        service = TrialService(study)
        requests, skipped = service.stored_requests()
        assert len(requests) == 2 and not skipped
        progress_seen = []
        with local_executor(jobs=2) as executor:
            progress = BatchReanalysis(service, requests).run(executor, on_progress=progress_seen.append)
        assert [p.done for p in progress_seen] == [1, 2] and progress.filed == 2 and progress.finished
        assert service.state == State.DONE
        after = [t.result.k for t in study.trials("S01")]
    if all(before):  # analysed on the cluster first (the test above): the same data, the same numbers
        assert after == before
    assert all(after)


def test_a_trial_still_recording_is_skipped_and_said(tmp_path):
    """Only finished recordings are analysed again; one still recording (another window has it) is named."""
    with Study(tmp_path / "s") as study:
        _stored_trials(study, 1)
        recording = study.new_trial("S01", calibration_id=None)
        requests, skipped = TrialService(study).stored_requests(subject_id="S01")
        assert requests == []
        assert SkippedTrial(recording.id, "S01", 2, "it is recording, not a finished recording") in skipped
        assert [s.reason for s in skipped if s.number == 1] == [NO_CALIBRATION]
