"""One batch re-analysis of stored trials, for the app's "Analyse all again" and `anklecam reanalyze` alike:
each trial analysed on a pluggable executor, filed in the study as its result comes back (so a batch stopped
half-way keeps what it finished), with progress, cancellation and each trial's failure kept apart.

The executor is any concurrent.futures.Executor: a local process pool by default (`local_executor`), the
app's own analysis process, or a Dask cluster for a multi-site study (`dask_executor`, the optional `cluster`
extra: `anklecam reanalyze --scheduler ADDRESS`). The analyses run there; the filing runs on the thread that
owns the study (its sqlite connection lives there), in `file` or `run`.

While a batch runs the trial service is analysing (its state machine's ANALYSING): no trial is armed beside it,
and when it ends the service holds the last trial filed (done or failed), as after one trial analysed again.
"""

from __future__ import annotations

import concurrent.futures as cf
import threading
from dataclasses import dataclass, field

from core.errors import AnkleCamError, InputError
from core.processes import children_ignore_interrupts, die_with_parent
from core.study.trials import AnalysisRequest, TrialService, reanalysis_note


@dataclass(frozen=True)
class TrialOutcome:
    """One trial's analysis as it comes back from the executor: analysis (a VideoAnalysis) or error."""

    trial_id: int
    analysis: object | None
    error: str = ""
    cancelled: bool = False  # never started: the batch was stopped first


@dataclass(frozen=True)
class FailedTrial:
    """A trial of a batch that came back without a result filed (its earlier results are kept): why. As JSON
    (`reanalyze --json`): {trial_id, error}."""

    trial_id: int
    error: str

    def as_dict(self) -> dict:
        return {"trial_id": self.trial_id, "error": self.error}


@dataclass(frozen=True)
class BatchProgress:
    """Where a batch is. done: trials come back (filed or failed) of total; failed: a FailedTrial each;
    cancelled: trials never started (the batch was stopped); note: the last trial's, in words
    (core.study.trials.reanalysis_note), '' for a failure."""

    total: int
    done: int = 0
    failed: tuple[FailedTrial, ...] = ()
    cancelled: int = 0
    note: str = ""

    @property
    def filed(self) -> int:
        return self.done - len(self.failed)

    @property
    def finished(self) -> bool:
        return self.done + self.cancelled >= self.total

    def text(self) -> str:
        """The progress in words, as the trial list shows it: 'analysing again: 3 of 7 done...' until the end, then
        how many were analysed again, and which were not."""
        if not self.finished and self.cancelled:
            return (f"stopping: {self.done} of {self.total} done, {self.cancelled} not to be started; the trials "
                    "under way are filed as they come back...")
        if not self.finished:
            return f"analysing again: {self.done} of {self.total} done..."
        text = f"{self.filed} trial{'s' if self.filed != 1 else ''} analysed again (the earlier results are kept)"
        if self.cancelled:
            text += f"; stopped, {self.cancelled} not started"
        if self.failed:
            text += "; not analysed again: " + "; ".join(f"trial id {f.trial_id}: {f.error}" for f in self.failed)
        return text


def analyse_request(request: AnalysisRequest) -> TrialOutcome:
    """One stored trial, on a worker (a process, a cluster's worker): top-level, so that it pickles."""
    try:
        return TrialOutcome(request.trial_id, request.run(), "")
    except AnkleCamError as exc:
        return TrialOutcome(request.trial_id, None, str(exc))


def outcome_of(future: cf.Future, trial_id: int) -> TrialOutcome:
    """A finished future's outcome. A failure of the executor itself (a worker process killed, a cluster's
    worker lost, an error the analysis did not expect) is that trial's failure: the batch goes on."""
    if future.cancelled():
        return TrialOutcome(trial_id, None, "not started: the batch was stopped", cancelled=True)
    try:
        return future.result()
    except Exception as exc:  # noqa: BLE001 - whatever the executor raised, it is this trial's, said with its type
        return TrialOutcome(trial_id, None, f"{type(exc).__name__}: {exc}")


def local_executor(jobs: int = 2) -> cf.Executor:
    """A local process pool: its workers die with this process (killed with -9 too) and hold no copy of the
    study's lock; they are started by the batch's submits, born ignoring Ctrl+C (BatchReanalysis.start), so
    Ctrl+C stops the batch here, without a traceback per worker."""
    return cf.ProcessPoolExecutor(max_workers=max(1, jobs), initializer=die_with_parent)


def dask_executor(address: str) -> cf.Executor:
    """The workers of the Dask cluster whose scheduler is at `address` (tcp://host:8786), as an executor. Each
    worker must see the study's folder at the same path (a shared drive) and have AnkleCam installed."""
    try:
        from distributed import Client
    except ImportError as exc:
        raise InputError("--scheduler needs Dask's distributed scheduler: pip install 'anklecam[cluster]'") from exc
    try:
        client = Client(address, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise InputError(f"no Dask scheduler answered at {address} ({exc}); start one (dask scheduler) or check "
                         "the address") from exc
    return _ClosingExecutor(client.get_executor(pure=False), client)


class _ClosingExecutor(cf.Executor):
    """A Dask client's executor that closes the client with it."""

    def __init__(self, executor: cf.Executor, client):
        self._executor, self._client = executor, client

    def submit(self, fn, /, *args, **kwargs):
        return self._executor.submit(fn, *args, **kwargs)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """cancel_futures: the trials not started are dropped with the client (Dask's executor has no such
        argument; closing the client cancels what it still holds)."""
        try:
            self._executor.shutdown(wait=wait and not cancel_futures)
        finally:
            self._client.close()


@dataclass
class BatchReanalysis:
    """requests: the stored trials to analyse again (TrialService.stored_requests, or `for_trials`)."""

    service: TrialService
    requests: list[AnalysisRequest]
    progress: BatchProgress = field(init=False)

    def __post_init__(self):
        self.progress = BatchProgress(total=len(self.requests))
        self._by_id = {r.trial_id: r for r in self.requests}
        self._futures: dict[cf.Future, int] = {}
        self._lock = threading.Lock()
        self._ended = False
        self._last_filed: int | None = None

    @classmethod
    def of_subject(cls, service: TrialService, subject_id: str) -> tuple[BatchReanalysis, list[dict]]:
        """The batch of every recorded trial of the subject, each with its own calibration and from the markers
        its current result was computed from (the app's Analyse all again), and the ones that cannot be analysed
        again, said as TrialService.stored_requests says them."""
        requests, skipped = service.stored_requests(subject_id=subject_id, same_markers=True)
        return cls(service, requests), skipped

    def start(self, executor: cf.Executor, on_outcome=None) -> None:
        """Submit every trial. on_outcome(TrialOutcome), if given, is called as each comes back, on the
        executor's thread: hand it to the study's thread, which files it (`file`)."""
        if self.requests:
            self.service.begin_batch(self.requests[0].trial_id)
        with children_ignore_interrupts():  # a process pool starts its workers as the jobs are submitted
            futures = [(executor.submit(analyse_request, request), request.trial_id) for request in self.requests]
        with self._lock:
            self._futures.update(futures)
        if on_outcome is not None:  # called at once for a future already done
            for future, trial_id in futures:
                future.add_done_callback(lambda f, trial_id=trial_id: on_outcome(outcome_of(f, trial_id)))

    def file(self, outcome: TrialOutcome) -> BatchProgress:
        """File one trial's outcome (on the study's thread): its result, or its failure kept in the progress
        (the trial keeps its earlier results). The last one ends the batch."""
        if outcome.cancelled or self.progress.finished:  # counted by cancel
            return self.progress
        note, failed = "", self.progress.failed
        request = self._by_id[outcome.trial_id]
        if outcome.analysis is None:
            failed += (FailedTrial(outcome.trial_id, outcome.error),)
        else:
            try:
                before = self.service.listed_trial(outcome.trial_id)
                self.service.file_result(request, outcome.analysis)
                note = reanalysis_note(before, self.service.listed_trial(outcome.trial_id)) if before else ""
                self._last_filed = outcome.trial_id
            except AnkleCamError as exc:
                failed += (FailedTrial(outcome.trial_id, str(exc)),)
        self.progress = BatchProgress(self.progress.total, self.progress.done + 1, failed,
                                      self.progress.cancelled, note)
        self._end_if_finished()
        return self.progress

    def cancel(self) -> int:
        """Stop the batch: trials not yet started are not; the ones running are filed when they come back.
        Returns how many were cancelled."""
        with self._lock:
            futures = list(self._futures)
        n = sum(1 for f in futures if not f.cancelled() and f.cancel())  # a cancelled one says True again
        self.progress = BatchProgress(self.progress.total, self.progress.done, self.progress.failed,
                                      self.progress.cancelled + n, self.progress.note)
        self._end_if_finished()
        return n

    def _end_if_finished(self) -> None:
        if self.progress.finished and self.requests and not self._ended:
            self._ended = True
            self.service.end_batch(self._last_filed)

    def run(self, executor: cf.Executor, on_progress=None) -> BatchProgress:
        """The whole batch here (the command line): each result filed as it comes; Ctrl+C cancels what has not
        started and is raised again, what was filed stays."""
        self.start(executor)
        with self._lock:
            futures = dict(self._futures)
        try:
            for future in cf.as_completed(futures):
                progress = self.file(outcome_of(future, futures[future]))
                if on_progress is not None:
                    on_progress(progress)
        except KeyboardInterrupt:
            self.cancel()
            executor.shutdown(wait=False, cancel_futures=True)
            raise
        return self.progress
