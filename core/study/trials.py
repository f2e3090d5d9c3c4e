"""The trial service: the one owner of a trial, from arming to filing its result. Qt-free; the main window and
the command line drive it and render what it says.

It holds the trial's one state machine (core.study.session: the same states the study stores), the recording
sinks (video, timestamps and marker log per camera), the live processing (markers -> 3D -> theta, the
analysis's own angle), the auto-stop rule, the hand-off to the analysis (an `AnalysisRequest`, run by the
caller wherever it likes: a worker process for the app, in-line for the CLI) and the filing of the result.

Listeners get one event object per change: `StateChanged`, `AnalysisRequested`, `TrialFiled`. They are
called on the thread that called the service (the GUI thread in the app).
"""

from __future__ import annotations

import datetime as _dt
import json
import shutil
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from core.analysis.terms import check_mass
from core.analysis.video_analysis import RECORDING_NOTES, VideoAnalysis, analyse_videos, check_two_cameras, \
    marker_log_path, write_trial_plots
from core.capture.camera import check_against_calibration, timestamps_path
from core.capture.view_check import compare_with_calibration
from core.errors import AnkleCamError, InputError, SessionError
from core.files import atomic_write, check_regular_file, disk_full_error, is_disk_full, open_regular_file, \
    write_text_atomic
from core.geometry.calibration_io import Calibration
from core.jsonutil import jsonable
from core.markers.detection import DetectorSettings, MarkerTracker, detect_and_track
from core.study.recording import RecordingSink
from core.study.formatting import trial_figures
from core.study.records import FiledTrial, result_from_summary
from core.study.session import Action, SessionController, SpaceKey, SpacePress, State, allows, as_state
from core.study.sources import changed_sources, changed_text, checksums
from core.study.store import Study
from core.sway.angle import angle_in_plane
from core.sway.live import LivePoint, LiveProcessor

# Auto-stop: once the subject has moved and then settled, the recording ends by itself.
AUTO_STOP_MIN_S = 8.0  # never before: the release comes a few seconds in, the recoil takes seconds more
AUTO_STOP_STILL_S = 3.0  # the subject has settled when theta stayed within AUTO_STOP_STILL_RAD for this long
AUTO_STOP_STILL_RAD = 0.003
AUTO_STOP_MOVED_RAD = 0.03  # ... after a trial that moved at least this much (a push and release)
LIVE_WINDOW_S = 12.0  # the live trace kept for display
# why a trial filed without a calibration is not analysed again, and what does it (the app's batch and
# `anklecam reanalyze` both say it)
NO_CALIBRATION = ("it has no calibration: it was filed without one; analyse it with one by "
                  "anklecam reanalyze --study DIR --calibration CAL.json")
STOPPED_TO_REPEAT = "stopped to be repeated (it would not be analysable; its frames are kept)"


@dataclass(frozen=True)
class SkippedTrial:
    """A stored trial a batch does not analyse again, and why (no videos, no calibration, files changed since
    its result, still recording). As JSON (`reanalyze --json`): {trial_id, subject, number, reason}."""

    trial_id: int
    subject_id: str
    number: int
    reason: str

    def as_dict(self) -> dict:
        return {"trial_id": self.trial_id, "subject": self.subject_id, "number": self.number, "reason": self.reason}


@dataclass(frozen=True)
class AnalysisRequest:
    """Everything the analysis of one trial needs, picklable for a worker process."""

    trial_id: int
    calibration_id: int | None
    calibration: Calibration
    videos: tuple[Path, ...]
    mass_kg: float
    out_dir: Path
    method: str = "best"
    settings: DetectorSettings = DetectorSettings()
    live_markers: bool = False
    calibration_file: Path | None = None  # the study's file of the calibration, whose checksum is kept

    def run(self, plots: bool = True) -> VideoAnalysis:
        """The analysis, its frames.csv and result.json in out_dir, and (plots) its PNG plots: the app leaves
        them to write_plots, after the result is on screen. Every file of the trial it reads is first checked
        to be a regular file, never a link (to a video outside the study) nor a FIFO (which would hang it)."""
        for video in self.videos:
            check_regular_file(video, "the trial's video")
            check_regular_file(timestamps_path(video), "the video's timestamp file")
            check_regular_file(marker_log_path(video), "the trial's marker log")
        if self.videos:
            check_regular_file(Path(self.videos[0]).parent / RECORDING_NOTES, "the trial's recording notes")
        made_here = not Path(self.out_dir).exists()
        try:
            sources = checksums(self.videos, self.calibration_file)  # of the files as they are read
            analysis = analyse_videos(self.calibration, list(self.videos), mass_kg=self.mass_kg,
                                      out_dir=self.out_dir, method=self.method, settings=self.settings,
                                      live_markers=self.live_markers, plots=plots)
        except BaseException as exc:  # no half-written result folder is left (a full disk, a kill signal's exit)
            if made_here:
                shutil.rmtree(self.out_dir, ignore_errors=True)
            if isinstance(exc, OSError) and is_disk_full(exc, self.out_dir):
                raise disk_full_error(Path(self.out_dir).parent, "the trial's result") from exc
            raise
        if plots:
            write_report_drawing(analysis, self.out_dir)
        return replace(analysis, sources=sources)

    def write_plots(self, analysis: VideoAnalysis) -> dict:
        """The trial folder's PNG plots and the report's drawing of the trial, after the result is on screen."""
        return {**write_trial_plots(analysis, self.out_dir), **write_report_drawing(analysis, self.out_dir)}


def write_report_drawing(analysis: VideoAnalysis, out_dir: str | Path) -> dict:
    """The drawing of the trial that its reports embed (core.study.report_pdf.write_trial_block), made once here
    rather than on every export; {} without an estimate."""
    from core.study.report_pdf import write_trial_block  # matplotlib's PDF side, loaded only when drawing

    if analysis.result is None:
        return {}
    return {"report_drawing_png": str(write_trial_block(result_from_summary(analysis.summary()), out_dir))}


@dataclass(frozen=True)
class StateChanged:
    old: State
    new: State
    trial: FiledTrial | None
    reason: str = ""


@dataclass(frozen=True)
class AnalysisRequested:
    request: AnalysisRequest


def _marker_source(trial: FiledTrial) -> str | None:
    return trial.result.marker_source if trial.result is not None else None


def _result_calibration(trial: FiledTrial) -> int | None:
    return trial.result.calibration_id if trial.result is not None else None


def reanalysis_note(before: FiledTrial, after: FiledTrial) -> str:
    """A trial analysed again, in words: its review kept, k before and after (the one formatter's), and, when
    they differ, why: another marker source (the live view's fixes, or the markers tracked again in the
    videos), another calibration, or the same data (then the numbers are the same)."""
    k_before, k_after = (trial_figures(t).estimates["k"] for t in (before, after))
    review = {1: "still accepted", 0: "still rejected", None: "not reviewed yet: accept or reject it"}[
        after.accepted]
    moved = f"k {k_before.text()} before, {k_after.text()} now" if k_before.shown.value != k_after.shown.value \
        else f"k {k_after.text()}, as before"
    sources = {"live": "the live view's marker fixes", "video": "the markers tracked again in the videos"}
    why = []
    source_before, source_after = _marker_source(before), _marker_source(after)
    if source_before != source_after and source_after in sources:
        why.append(f"from {sources[source_after]} (before: {sources.get(source_before, 'an older AnkleCam')})")
    cal_before, cal_after = _result_calibration(before), _result_calibration(after)
    if cal_before != cal_after:
        why.append(f"with calibration {cal_after} (before: {cal_before})")
    if not why:
        why.append("from the same data")
    return f"trial {after.number} analysed again {' and '.join(why)}: {moved}; {review}"


@dataclass(frozen=True)
class TrialFiled:
    """An analysis was filed: analysis is the VideoAnalysis, or None when it failed (reason says why)."""

    trial: FiledTrial
    analysis: VideoAnalysis | None
    reason: str = ""
    reanalysis: str = ""  # for a trial analysed again: what moved and why (reanalysis_note), else ""


@dataclass
class _Recording:
    sinks: list[RecordingSink]
    started_s: float
    cameras: list = field(default_factory=list)  # CameraInfo per camera, as each opened
    theta_lo: float = np.inf
    theta_hi: float = -np.inf
    written: list[int] = field(default_factory=list)


class TrialService:
    """One trial after another for a study. calibration: the study's latest unless set_calibration is called."""

    def __init__(self, study: Study, *, simulated: bool = False, clock=time.monotonic):
        self.study = study
        self.simulated = simulated
        self.clock = clock
        self.controller = SessionController()
        self.space = SpaceKey(clock)
        self.controller.add_listener(self._on_transition)
        self.calibration_problem = ""  # why the study's latest calibration could not be read, if it could not
        try:
            latest = study.latest_calibration()
        except InputError as exc:  # a link, a FIFO, a damaged file: the stored trials can still be worked on
            latest, self.calibration_problem = None, str(exc)
        self.calibration_id, self.calibration = latest if latest else (None, None)
        self.live = LiveProcessor(self.calibration)
        self.live_t: deque = deque()
        self.live_theta: deque = deque()
        self._live_vectors: deque = deque()  # (3,) ankle->COG mm behind each live theta, to re-read it in a new plane
        self.last_point: LivePoint | None = None
        self._before_reanalysis: FiledTrial | None = None  # the trial's filed result, while it is analysed again
        self.auto_stop = True
        self.max_record_s: float | None = None  # stop after this long whatever the subject does (tests, soak)
        self.simulated_days_later = 0  # simulated trials are stamped this many days on (the virtual lab's next day)
        # () -> the monotonic s a new recording begins at, when something other than now decides it (the virtual
        # lab's experimenter, core.sim.experimenter, starts the push then); called once per Record
        self.recording_begins = None
        self.trial: FiledTrial | None = None
        self.camera_errors: dict[int, list[str]] = {}
        self._recording: _Recording | None = None
        self.sinks_closed: list[RecordingSink] = []  # the last recording's, once closed
        self._listeners = []
        self._adopt_latest_direction()

    # ---- events ------------------------------------------------------------------------------------------
    def add_listener(self, fn) -> None:
        self._listeners.append(fn)

    def _emit(self, event) -> None:
        for fn in list(self._listeners):
            fn(event)

    def _on_transition(self, old: State, new: State, session) -> None:
        self._emit(StateChanged(old, new, self.trial, session.reason if session else ""))

    @property
    def state(self) -> State:
        return self.controller.state

    # ---- calibration, cameras, markers -------------------------------------------------------------------
    def set_calibration(self, calibration: Calibration) -> int:
        """File a new calibration in the study and measure with it from now on."""
        if self.state == State.RECORDING:
            raise SessionError("stop the recording before changing the calibration")
        self.calibration_id = self.study.add_calibration(calibration)
        self.calibration = calibration
        self.live.calibration = calibration
        return self.calibration_id

    def check_cameras(self, infos: dict) -> list[str]:
        """infos: {slot: CameraInfo} as each camera last opened. Records what keeps each camera from being
        measured with (another image size than calibrated) and returns every problem and warning, as messages."""
        problems = []
        self.camera_errors = {}
        rates = [info.fps for info in infos.values() if info.fps and info.fps > 0]
        if rates:  # frames pair live within half the slower camera's period (a webcam may slow down in dim light)
            self.live.pairer.max_skew_s = 0.5 / min(rates)
        for slot, info in infos.items():
            cams = self.calibration.cameras if self.calibration else []
            errors, warnings = check_against_calibration(info, cams[slot].image_size if slot < len(cams) else None,
                                                         slot)
            if errors:
                self.camera_errors[slot] = errors
            problems += errors + warnings
        return problems

    def check_camera_view(self, slot: int, info, image: np.ndarray) -> list[str]:
        """Whether camera `slot` (its CameraInfo, a frame of its view now) is as it was calibrated: size,
        focus, position (core.capture.view_check). Messages, each saying to calibrate again; [] when it is, or
        when the calibration keeps no record of the camera."""
        hardware = self.calibration.hardware if self.calibration is not None else ()
        record = hardware[slot] if slot < len(hardware) else None
        return compare_with_calibration(slot, record, info, image) if record is not None else []

    def set_detector_settings(self, settings: DetectorSettings) -> None:
        """The marker colour both cameras look for (from a click on a marker); the trackers start afresh."""
        self.live.settings = settings
        for tracker in self.live.trackers:
            tracker.reset()

    # ---- live --------------------------------------------------------------------------------------------
    def add_fix(self, slot: int, fix, t_s: float) -> list[LivePoint]:
        """A camera's marker fix (on the GUI thread, in capture order). Returns the frame pairs it completed;
        may stop the recording by the auto-stop rule."""
        points = self.live.add_fix(slot, fix, t_s)
        for point in points:
            self.last_point = point
            if np.isfinite(point.theta_rad):
                self.live_t.append(point.t_s)
                self.live_theta.append(point.theta_rad)
                self._live_vectors.append(point.cog_mm - point.ankle_mm)
                if self._recording is not None and point.t_s >= self._recording.started_s:
                    self._recording.theta_lo = min(self._recording.theta_lo, point.theta_rad)
                    self._recording.theta_hi = max(self._recording.theta_hi, point.theta_rad)
        while self.live_t and self.live_t[0] < self.live_t[-1] - LIVE_WINDOW_S:
            self.live_t.popleft()
            self.live_theta.popleft()
            self._live_vectors.popleft()
        if self.state == State.RECORDING and self.should_stop():
            self.stop_recording()
        return points

    def should_stop(self) -> bool:
        """The auto-stop rule: after AUTO_STOP_MIN_S, once theta moved by AUTO_STOP_MOVED_RAD since Record
        and then stayed within AUTO_STOP_STILL_RAD for AUTO_STOP_STILL_S (or max_record_s has passed)."""
        rec = self._recording
        if rec is None:
            return False
        elapsed = self.clock() - rec.started_s
        if self.max_record_s is not None:
            return elapsed >= self.max_record_s
        if not self.auto_stop or elapsed < AUTO_STOP_MIN_S or not self.live_t:
            return False
        t = np.fromiter(self.live_t, float)
        th = np.fromiter(self.live_theta, float)
        recent = th[t > t[-1] - AUTO_STOP_STILL_S]
        return (recent.size > 30 and np.ptp(recent) < AUTO_STOP_STILL_RAD
                and rec.theta_hi - rec.theta_lo > AUTO_STOP_MOVED_RAD)

    # ---- the trial ---------------------------------------------------------------------------------------
    def arm(self, subject_id: str) -> None:
        if self.calibration is None:
            raise SessionError(f"the study's latest calibration cannot be used ({self.calibration_problem}); "
                               "calibrate the cameras again (Calibrate...)" if self.calibration_problem else
                               "calibrate the cameras first (Calibrate...)")
        if self.camera_errors:
            raise SessionError(next(iter(self.camera_errors.values()))[0])
        if subject_id:
            self.study.subject(subject_id)  # an unknown subject is refused before anything changes
        if self.state in (State.DONE, State.FAILED, State.INTERRUPTED):
            self.controller.next_trial()
        self.trial = None
        self.controller.arm(subject_id, self.study.next_trial_number(subject_id) if subject_id else 0)

    def disarm(self) -> None:
        self.controller.disarm()

    def start_recording(self, formats: list[tuple[tuple[int, int], float]], *, start_s: float | None = None,
                        cameras: list | None = None) -> list[RecordingSink]:
        """formats: per camera ((width, height) px, fps). start_s: monotonic s of the trial's first frame
        (default now); frames stamped earlier are not recorded. cameras: each camera's CameraInfo (what it
        delivers, its clock, its settings), kept with the recording. Returns the sinks, one per camera, that the
        capture threads put their frames into."""
        if not allows(self.state, Action.RECORD):
            raise SessionError("arm the trial first")
        if start_s is None and self.recording_begins is not None:
            start_s = self.recording_begins()
        session = self.controller.session
        trial = self.study.new_trial(session.subject_id, calibration_id=self.calibration_id,
                                     simulated=self.simulated,
                                     days_later=self.simulated_days_later if self.simulated else 0)
        start_s = self.clock() if start_s is None else start_s
        sinks = []
        try:
            for k, (size, fps) in enumerate(formats):
                sinks.append(RecordingSink(Path(trial.path) / f"cam{k}.avi", size, fps or 30.0, start_s=start_s,
                                           detect=self._deferred_detector()))
        except AnkleCamError as exc:
            for sink in sinks:
                sink.close()
            self.study.set_trial_state(trial.id, State.FAILED, reason=str(exc))
            raise
        self.trial = trial
        self._recording = _Recording(sinks=sinks, started_s=start_s, cameras=list(cameras or []))
        self.live.sway.hold_direction(True)
        self.controller.start_recording()
        return sinks

    def _deferred_detector(self):
        """image -> MarkerFix with a tracker of its own: a sink's writer finds the markers of the frames the
        capture thread left out (core.study.recording), apart from the live trackers."""
        tracker, settings = MarkerTracker(), self.live.settings
        return lambda image: detect_and_track(image, tracker, settings)

    def recording_s(self) -> float:
        """How long the recording in hand has run (0 when none is)."""
        return max(0.0, self.clock() - self._recording.started_s) if self._recording else 0.0

    @property
    def sinks(self) -> list[RecordingSink]:
        return self._recording.sinks if self._recording else []

    def _close_recording(self) -> tuple[int, list[int], list[str]]:
        rec, self._recording = self._recording, None
        self.sinks_closed = rec.sinks
        self.live.sway.hold_direction(False)
        written = [s.close() for s in rec.sinks]
        self._write_recording_notes(rec)
        # the trial's frames are camera 0's, the camera the analysis times its frame pairs by (report.frame_counts)
        return (written[0] if written else 0), [s.dropped for s in rec.sinks], [s.error for s in rec.sinks if s.error]

    def _write_recording_notes(self, rec: _Recording) -> None:
        """recording.json beside the videos: per camera what it delivered, its clock and settings, the frames
        written, re-encoded and dropped (the analysis says what matters of it in the trial's notes)."""
        cameras = []
        for k, sink in enumerate(rec.sinks):
            info = rec.cameras[k] if k < len(rec.cameras) else None
            cameras.append({"camera": k, "name": getattr(info, "name", None), "fourcc": getattr(info, "fourcc", None),
                            "clock": getattr(info, "clock", None), "compressed": getattr(info, "compressed", None),
                            "simulated": getattr(info, "simulated", None),
                            "settings": dict(getattr(info, "settings", {}) or {}),
                            "notes": list(getattr(info, "notes", ()) or ()),
                            "frames_written": sink.recorder.frames_written,
                            "frames_reencoded": sink.recorder.frames_reencoded, "recorder_drops": sink.dropped})
        path = Path(self.trial.path) / RECORDING_NOTES
        try:
            write_text_atomic(path, json.dumps(jsonable({"cameras": cameras}), indent=2), "the recording notes")
        except InputError:  # the frames and timestamps are kept either way; these notes only explain them
            pass

    def stop_recording(self) -> AnalysisRequest:
        """End the recording, keep it, and hand it to the analysis (AnalysisRequested)."""
        if self.state != State.RECORDING:
            raise SessionError(f"nothing is recording ({self.state.value})")
        frames, drops, errors = self._close_recording()
        # frames recorded without markers (none found live nor by the writer) are tracked from the videos
        live_markers = not any(sink.unfixed for sink in self.sinks_closed)
        reason = ("recording stopped early: " + "; ".join(errors)) if errors else ""
        self.study.set_trial_state(self.trial.id, State.ANALYSING, frames=frames, drops=drops,
                                   reason=reason or None)
        self.trial = self.study.trial(self.trial.id)
        self.controller.stop_recording()
        return self._request_analysis(live_markers=live_markers)

    def interrupt(self, reason: str) -> None:
        """A camera failed or the app is closing while recording: every frame so far is kept."""
        if self.state != State.RECORDING:
            return
        frames, drops, _ = self._close_recording()
        self.study.set_trial_state(self.trial.id, State.INTERRUPTED, frames=frames, drops=drops, reason=reason)
        self.trial = self.study.trial(self.trial.id)
        self.controller.interrupt(reason)

    def stop_to_repeat(self, why: str) -> FiledTrial:
        """Stop the recording in hand to repeat the trial (it will not be analysable: `why`, e.g. the loss
        warning). Nothing recorded is lost: its videos, timestamps and marker log stay in its folder; the trial is
        kept interrupted, rejected, its reason starting with STOPPED_TO_REPEAT, and not analysed. Returns its row."""
        if self.state != State.RECORDING:
            raise SessionError(f"nothing is recording ({self.state.value})")
        frames, drops, _ = self._close_recording()
        reason = f"{STOPPED_TO_REPEAT}: {why}" if why else STOPPED_TO_REPEAT
        self.study.set_trial_state(self.trial.id, State.INTERRUPTED, frames=frames, drops=drops, reason=reason)
        self.study.review_trial(self.trial.id, accepted=False, note=STOPPED_TO_REPEAT)
        self.trial = self.study.trial(self.trial.id)
        self.controller.stop_to_repeat(reason)
        return self.trial

    def close(self) -> None:
        """The app is closing: a recording in progress is kept as interrupted."""
        self.interrupt("the app was closed while recording")

    def reanalyse(self, trial_id: int | None = None, *, calibration_id: int | None = None) -> AnalysisRequest:
        """Analyse a stored trial again (the current one by default), with its own calibration or another of
        the study's; the earlier results are kept."""
        if not allows(self.state, Action.REANALYSE):
            raise SessionError(f"busy ({self.state.value}); wait for the trial in hand to finish")
        if trial_id is None:
            if self.trial is None:
                raise SessionError("no trial to analyse again")
            trial_id = self.trial.id
        trial = self.study.trial(trial_id)
        cal_id = calibration_id if calibration_id is not None else trial.calibration_id
        if cal_id is None:
            raise InputError(f"trial {trial.number} of {trial.subject_id} has no calibration; give one")
        changed = changed_sources(self.study, trial, check_calibration=cal_id == _result_calibration(trial))
        if changed:
            raise InputError(f"trial {trial.number} of {trial.subject_id}: {changed_text(changed)}")
        self.trial = trial
        self._before_reanalysis = trial
        self.controller.reanalyse(trial.subject_id, trial.number)
        # the same data as the result it replaces, so the same numbers: the live fixes when those were used
        # (tracking the videos again finds the markers a little differently, and is said)
        same_source = _marker_source(trial) == "live"
        return self._request_analysis(live_markers=same_source, calibration_id=cal_id)

    def _request_analysis(self, *, live_markers: bool, calibration_id: int | None = None) -> AnalysisRequest:
        cal_id = self.calibration_id if calibration_id is None else calibration_id
        request = self._request_for(self.trial, cal_id, live_markers=live_markers,
                                    calibration=self.calibration if cal_id == self.calibration_id else None)
        self._emit(AnalysisRequested(request))
        return request

    def _request_for(self, trial: FiledTrial, calibration_id: int, *, live_markers: bool = False, method: str = "best",
                     calibration: Calibration | None = None, dated: bool = False) -> AnalysisRequest:
        """The analysis of a stored trial: its videos, its subject's mass, a new result folder (`result/`
        first, then `result-<time>`, always dated when `dated`), so an earlier result is never overwritten."""
        folder = Path(trial.path)
        out = folder / "result"
        if dated or out.exists():
            out = folder / f"result-{time.strftime('%Y%m%d-%H%M%S')}"
        return AnalysisRequest(trial_id=trial.id, calibration_id=calibration_id,
                               calibration=calibration or self.study.calibration(calibration_id),
                               videos=tuple(sorted(folder.glob("cam*.avi"))),
                               mass_kg=self.study.subject(trial.subject_id).mass_kg, out_dir=out, method=method,
                               settings=self.live.settings, live_markers=live_markers,
                               calibration_file=self.study.calibration_file(calibration_id)
                               if calibration_id is not None else None)

    def file_result(self, request: AnalysisRequest, analysis: VideoAnalysis) -> FiledTrial:
        """File an analysis's result in the study (the trial becomes done with an estimate, failed without);
        earlier results are kept. The live view takes the trial's plane and sign of sway from now on. Returns
        the trial's row."""
        ok = analysis.result is not None
        # where its frames.csv is, for the subject's pooled fit and the PDF report
        summary = {**analysis.summary(), "result_dir": Path(request.out_dir).name}
        self.study.add_result(request.trial_id, summary, calibration_id=request.calibration_id,
                              method=request.method, state=State.DONE if ok else State.FAILED)
        if ok:
            self._adopt_direction(analysis.result.sway.direction)
        return self.study.trial(request.trial_id)

    def stored_requests(self, *, calibration_id: int | None = None, method: str = "best",
                        subject_id: str | None = None, same_markers: bool = False
                        ) -> tuple[list[AnalysisRequest], list[SkippedTrial]]:
        """Every stored trial of the study (of subject_id, if given) that has been recorded, to analyse again in
        a batch (core.study.batch), each with its own calibration or calibration_id's: (requests, skipped),
        skipped: a SkippedTrial for each trial that cannot be (no videos, no
        calibration, files changed since its result). same_markers: from the live view's marker fixes when the
        current result was (as Analyse again does), else the markers are tracked again in the videos."""
        requests, skipped = [], []
        for t in self.study.trials(subject_id) if subject_id is not None else self.study.trials():
            if not allows(t.state, Action.REANALYSE):  # still recording or analysing: not a finished recording
                state = as_state(t.state)  # the study's text, untrusted: only a known state is named
                named = state.value if state else "in no known state"
                skipped.append(SkippedTrial(t.id, t.subject_id, t.number, f"it is {named}, not a finished recording"))
                continue
            cal_id = calibration_id if calibration_id is not None else t.calibration_id
            live = same_markers and _marker_source(t) == "live"
            try:  # its calibration unreadable (a link, a FIFO, damaged): this trial is skipped, saying why
                request = self._request_for(t, cal_id, method=method, dated=True, live_markers=live) \
                    if cal_id is not None else None
                unreadable = ""
            except InputError as exc:
                request, unreadable = None, str(exc)
            changed = changed_sources(self.study, t, check_calibration=cal_id == _result_calibration(t)) \
                if request is not None else []
            reason = (unreadable or NO_CALIBRATION if request is None else
                      f"its videos are not in {t.path}" if len(request.videos) < 2 else
                      changed_text(changed) if changed else "")
            if reason:
                skipped.append(SkippedTrial(t.id, t.subject_id, t.number, reason))
            else:
                requests.append(request)
        return requests, skipped

    def next_simulated_day(self) -> str:
        """The virtual lab's subject comes back the next day: its trials from now on are stamped a day later.
        Returns that day (ISO date). Only on the virtual lab, and only between trials (where a trial may be
        armed), never during one."""
        if not self.simulated:
            raise SessionError("only a simulated study has another day: a real trial is stamped when it is recorded")
        if not allows(self.state, Action.ARM):
            raise SessionError(f"not during a trial ({self.state.value}): finish it first")
        self.simulated_days_later += 1
        return (_dt.datetime.now(_dt.timezone.utc) + _dt.timedelta(days=self.simulated_days_later)).date().isoformat()

    def listed_trial(self, trial_id: int) -> FiledTrial:
        """The trial as the study lists it, with its current result (Study.trial)."""
        return self.study.trial(trial_id)

    def begin_batch(self, trial_id: int) -> None:
        """A batch of stored trials is analysed again (core.study.batch), from `trial_id` on: the service is
        analysing until end_batch."""
        if not allows(self.state, Action.REANALYSE):
            raise SessionError(f"busy ({self.state.value}); wait for the trial in hand to finish")
        trial = self.study.trial(trial_id)
        self.trial = trial
        self.controller.reanalyse(trial.subject_id, trial.number)

    def end_batch(self, last_filed: int | None) -> None:
        """The batch is over: the service holds its last trial filed (done or failed, as the study lists it),
        as after one trial analysed again; failed when none was filed."""
        if self.state != State.ANALYSING:
            return
        if last_filed is not None:
            self.trial = self.study.trial(last_filed)
        ok = last_filed is not None and self.trial.state == State.DONE
        self.controller.analysis_finished(ok, "" if ok else "no estimate from the batch's last trial")

    def analysis_finished(self, request: AnalysisRequest, analysis: VideoAnalysis) -> FiledTrial:
        """File the analysis of the trial in hand; its state goes to done (an estimate) or failed (none, with
        the reason)."""
        ok = analysis.result is not None
        self.trial = self.file_result(request, analysis)
        self.controller.analysis_finished(ok, analysis.error or "")
        before, self._before_reanalysis = self._before_reanalysis, None
        note = ""
        if before is not None and before.id == request.trial_id:
            note = reanalysis_note(before, self.study.trial(request.trial_id))
        self._emit(TrialFiled(self.trial, analysis, analysis.error or "", note))
        return self.trial

    def analysis_failed(self, request: AnalysisRequest, message: str) -> FiledTrial:
        """The analysis itself failed (a worker died, a file was unreadable): the recording is kept."""
        self.study.set_trial_state(request.trial_id, State.FAILED, reason=message)
        self.trial = self.study.trial(request.trial_id)
        self.controller.analysis_finished(False, message)
        self._emit(TrialFiled(self.trial, None, message))
        return self.trial

    def review(self, accepted: bool, note: str = "") -> None:
        if self.trial is None or not allows(self.state, Action.REJECT):
            raise SessionError("no analysed trial to review")
        if accepted and not allows(self.state, Action.ACCEPT):
            raise SessionError("a trial without an estimate can be rejected, not accepted")
        self.study.review_trial(self.trial.id, accepted=accepted, note=note)
        self.trial = self.study.trial(self.trial.id)

    def press_space(self) -> SpacePress:
        """The Space key, by the one policy (core.study.session.SpaceKey, on this service's clock): what it asks
        for now. The caller does it (arming and recording need the cameras, which the caller holds)."""
        return self.space.press(self.state, self.recording_s())

    # ---- a recording made elsewhere ----------------------------------------------------------------------
    def import_recording(self, subject_id: str, videos: list[str | Path], calibration: Calibration, *,
                         mass_kg: float | None = None, method: str = "best",
                         settings: DetectorSettings = DetectorSettings()) -> AnalysisRequest:
        """File videos recorded elsewhere (and their timestamp files) as the subject's next trial, ready to be
        analysed (`anklecam analyze --study`). mass_kg: instead of the subject's (checked). Nothing is filed
        when a video is missing or the calibration has one camera."""
        check_two_cameras(calibration)
        mass_kg = check_mass(self.study.subject(subject_id).mass_kg if mass_kg is None else mass_kg)
        sources = [Path(v) for v in videos]
        for src in sources:
            if src.is_dir():
                raise InputError(f"video {src} does not exist (it is a folder)")
            if not check_regular_file(src, "video", follow_links=True):  # a FIFO or a device is named as such
                raise InputError(f"video {src} does not exist")
            if src.stat().st_size == 0:
                raise InputError(f"video {src} is empty (0 bytes); give the recorded video")
        if self.state != State.IDLE:
            raise SessionError(f"busy ({self.state.value})")
        cal_id = self.study.add_calibration(calibration)
        try:
            trial = self.study.new_trial(subject_id, calibration_id=cal_id, importing=True)
        except BaseException:
            self.study.remove_unused_calibration(cal_id)
            raise
        folder = Path(trial.path)
        try:
            for k, src in enumerate(sources):
                dst = folder / f"cam{k}{src.suffix or '.avi'}"
                _copy_whole(src, dst, "video")
                if timestamps_path(src).is_file():
                    _copy_whole(timestamps_path(src), timestamps_path(dst), "timestamp file")
        except BaseException:  # a copy that did not finish is no recording: nothing of it stays
            self.study.discard_import(trial.id)
            self.study.remove_unused_calibration(cal_id)
            raise
        self.calibration_id = cal_id
        self.calibration = calibration
        self.live.calibration = calibration
        self.controller.arm(subject_id, trial.number)
        self.trial = trial
        self.controller.start_recording()
        self.study.set_trial_state(trial.id, State.ANALYSING)
        self.trial = self.study.trial(trial.id)
        self.controller.stop_recording()
        folder_videos = tuple(folder / f"cam{k}{s.suffix or '.avi'}" for k, s in enumerate(sources))
        request = AnalysisRequest(trial_id=trial.id, calibration_id=self.calibration_id, calibration=calibration,
                                  videos=folder_videos, mass_kg=mass_kg,
                                  out_dir=folder / "result", method=method, settings=settings,
                                  calibration_file=self.study.calibration_file(self.calibration_id))
        self._emit(AnalysisRequested(request))
        return request

    def discard_import(self, request: AnalysisRequest, reason: str) -> None:
        """An imported recording whose analysis could not run is taken out of the study again (its source videos
        stay where they were), so a refused `analyze --study` leaves no trial behind, nor the calibration it
        filed."""
        self.study.discard_import(request.trial_id)
        self.study.remove_unused_calibration(request.calibration_id)
        self.trial = None
        self.controller.analysis_finished(False, reason)
        self.controller.next_trial()

    def import_and_analyse(self, subject_id: str, videos: list[str | Path], calibration: Calibration, *,
                           mass_kg: float | None = None, method: str = "best",
                           settings: DetectorSettings = DetectorSettings()) -> tuple[AnalysisRequest, VideoAnalysis,
                                                                                     FiledTrial]:
        """import_recording, its analysis here and now, and the result filed (`anklecam analyze --study`); a
        recording whose analysis fails or is refused is taken out of the study again (discard_import) and the
        error raised: nothing of a refused import stays."""
        request = self.import_recording(subject_id, videos, calibration, mass_kg=mass_kg, method=method,
                                        settings=settings)
        try:
            analysis = request.run()
            return request, analysis, self.analysis_finished(request, analysis)
        except Exception as exc:  # whatever stopped it, the import is undone and the error goes on
            try:
                self.discard_import(request, str(exc))
            except AnkleCamError:  # (a full disk) it still says import incomplete: the next open takes it out
                pass
            raise

    # ---- start-up ----------------------------------------------------------------------------------------
    def _adopt_latest_direction(self) -> None:
        """The live view reads theta as the study's last analysed trial did (its plane and sign)."""
        direction = self.study.latest_sway_direction()
        if direction is not None:
            self._adopt_direction(direction)

    def _adopt_direction(self, direction_xy) -> None:
        """Read theta in this plane and sign from now on, and the live trace already shown as well: one trace
        with a step where the plane changed would show a motion the subject never made."""
        self.live.sway.adopt_direction(direction_xy)
        if self._live_vectors and self.live.sway.direction is not None:
            theta, _ = angle_in_plane(np.array(self._live_vectors), self.live.sway.direction)
            self.live_theta = deque(theta.tolist())


def _copy_whole(src: Path, dst: Path, kind: str) -> None:
    """src copied to dst whole or not at all (a temporary in dst's folder, then a rename); src must be a regular
    file (a FIFO is refused, never waited on). A full disk raises DiskFullError."""
    with open_regular_file(src, kind) as source:
        with atomic_write(dst, f"the copy of the {kind} {src}") as out:
            shutil.copyfileobj(source, out, 1024 * 1024)
