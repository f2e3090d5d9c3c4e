"""From two videos to the result: markers in every frame, sub-frame alignment of the two unsynchronised
cameras, triangulation, theta, release and recoil, the EKF, the FFT check, and the trial's files.

Alignment: webcams expose at their own times. Rather than triangulating a camera-0 frame with the nearest
camera-1 frame (up to half a frame apart, several mm for a swaying body), camera 1's marker tracks are
interpolated to camera 0's timestamps. Frames too far from any camera-1 sample stay missing.
"""

from __future__ import annotations

import csv
import importlib
import json
import threading
import time
from concurrent.futures import FIRST_EXCEPTION, ThreadPoolExecutor, wait
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from core.geometry import dlt
from core.geometry.calibration_io import Calibration
from core.capture.camera import VideoFileCamera
from core.errors import EstimationError, InputError
from core.files import ensure_dir, read_text_file
from core.jsonutil import jsonable, parse_json
from core.sway.angle import sway_angle
from core.markers.detection import DetectorSettings, MarkerTracker, detect_and_track
from core.capture.sync import Pairing, pair_streams
from core.tables import parse_count, parse_float, read_csv_rows
from core.analysis.trial import RESULT_SCHEMA, TrialResult, analyse_markers

MAX_RESIDUAL_PX = 3.0
MAX_MISSING_FRACTION = 0.2
MAX_DROPPED_FRACTION = 0.05
# the cameras' clocks are taken to disagree when the markers say so clearly: an offset over half a frame that
# lowers the moving COG marker's triangulation residual by a fifth (on the virtual lab the offset comes out
# within 3 ms; a 100 ms offset raises the residual by 1.7x, a 200 ms one by 2.6x)
CLOCK_OFFSET_FRAMES = 0.5
CLOCK_RESIDUAL_RATIO = 1.2
# a recorder killed mid-write may list a frame or two its video never got; more is a file cut short
MAX_UNREAD_FRAMES = 3
MIN_LENGTH_RATIO = 0.8  # videos of one trial span the same time; a camera stopped 20 % early is another record
# the other order of the two videos meeting the calibration this many times better means they were swapped
SWAPPED_RATIO = 2.0
END_ON_PX_PER_DEG = 2.5  # a 1 m COG marker 2.5 m away, swaying across the view, moves about 4 px per degree


@dataclass(frozen=True)
class MarkerTrack:
    """One camera's markers over a video. t_s: (N,) capture times; index: (N,) source frame indices;
    positions: (N, 2, 2) px [frame, (ankle, cog), (x, y)], NaN = not seen; candidates: (N,) blobs seen."""

    camera_id: int
    t_s: np.ndarray
    index: np.ndarray
    positions: np.ndarray
    candidates: np.ndarray
    source: str = ""

    @property
    def frames(self) -> int:
        return int(self.t_s.size)


# the modules whose warm_up compiles a kernel (the release model's solve, the EKF, the marker centroid, the error
# model's filters), the slowest to compile first
KERNEL_MODULES = ("core.analysis.release", "core.analysis.ekf", "core.markers.detection", "core.analysis.inference",
                  "core.analysis.trust_region")


def _warm_up_module(name: str) -> None:
    importlib.import_module(name).warm_up()


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel an analysis of videos runs (the analysis process at its
    start; make compiles them at install, compile_kernels)."""
    for name in KERNEL_MODULES:
        _warm_up_module(name)


def compile_kernels(processes: int = 2) -> None:
    """warm_up's kernels compiled into numba's cache by `processes` processes at once (make runs it at install):
    numba compiles on one core, and the release model's kernels alone take about as long as the others."""
    import multiprocessing

    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=processes, mp_context=multiprocessing.get_context("spawn")) as pool:
        for done in [pool.submit(_warm_up_module, name) for name in KERNEL_MODULES]:
            done.result()


def track_frames(frames, camera_id: int = 0, settings: DetectorSettings = DetectorSettings(),
                 source: str = "") -> MarkerTrack:
    """frames: an iterable of Frame. Detects and tracks both markers in each."""
    tracker = MarkerTracker()
    t, idx, pos, cand = [], [], [], []
    for f in frames:
        fix = detect_and_track(f.image, tracker, settings)
        t.append(f.t_capture_s)
        idx.append(f.index)
        pos.append(fix.positions)
        cand.append(fix.candidates)
    return MarkerTrack(camera_id=camera_id, t_s=np.array(t, float), index=np.array(idx, int),
                       positions=np.array(pos, float).reshape(-1, 2, 2), candidates=np.array(cand, int),
                       source=source)


MARKER_LOG_COLUMNS = ["index", "t_capture_s", "ankle_x", "ankle_y", "cog_x", "cog_y", "candidates"]


def marker_log_path(video_path: str | Path) -> Path:
    """Beside a recorded video: the markers the live view found in each of its frames."""
    return Path(str(video_path) + ".markers.csv")


class MarkerLog:
    """Writes the live detection of each recorded frame (the same frames, in the same order, as the video),
    flushed row by row like the timestamp sidecar. Those centroids come from the camera's own frames, before
    the recording's JPEG compression, and save the analysis decoding the video again."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        try:
            self._fh = open(self.path, "w", newline="", encoding="utf-8")
        except OSError as exc:
            raise InputError(f"cannot write {self.path}: {exc.strerror or exc}") from exc
        self._fh.write(",".join(MARKER_LOG_COLUMNS) + "\n")

    def write(self, frame_index: int, t_capture_s: float, fix) -> None:
        """fix: a MarkerFix (positions (2, 2) px, NaN = not seen; candidates)."""
        cells = ["" if not np.isfinite(v) else f"{v:.4f}" for v in np.asarray(fix.positions, float).ravel()]
        self._fh.write(f"{frame_index},{t_capture_s:.6f},{','.join(cells)},{int(fix.candidates)}\n")
        self._fh.flush()

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()


def read_marker_log(path: str | Path, camera_id: int = 0) -> MarkerTrack:
    """A MarkerLog back as a MarkerTrack; InputError naming the file and line when it is not one."""
    rows, _ = read_csv_rows(path, MARKER_LOG_COLUMNS)
    if rows[-1]["candidates"] == "" and len(rows) > 1:
        rows = rows[:-1]  # the last row of a recording cut off mid-write
    t, idx, pos, cand = [], [], [], []
    for row in rows:
        ti = parse_float(row["t_capture_s"], path, row, "t_capture_s")
        if t and ti <= t[-1]:
            raise InputError(f"{path} line {row['__line__']}: the time does not increase")
        idx.append(parse_count(row["index"], path, row, "index"))
        if len(idx) > 1 and idx[-1] <= idx[-2]:
            raise InputError(f"{path} line {row['__line__']}: the frame index does not increase")
        pos.append([parse_float(row[c], path, row, c, allow_missing=True) for c in MARKER_LOG_COLUMNS[2:6]])
        cand.append(parse_count(row["candidates"], path, row, "candidates"))
        t.append(ti)
    return MarkerTrack(camera_id=camera_id, t_s=np.array(t), index=np.array(idx, int),
                       positions=np.array(pos, float).reshape(-1, 2, 2), candidates=np.array(cand, int),
                       source=str(path))


def track_video(path: str | Path, camera_id: int = 0, settings: DetectorSettings = DetectorSettings(), *,
                expected_size=None, stop: threading.Event | None = None) -> MarkerTrack:
    """expected_size: (width, height) px the video must have (its camera's calibrated size), or None.
    stop: set by another camera's failed tracking; this one then ends early (its partial track is of no use)."""
    cam = VideoFileCamera(path, camera_id)
    with cam:
        if expected_size is not None and (cam.info.width, cam.info.height) != tuple(expected_size):
            raise InputError(f"{path} is {cam.info.width}x{cam.info.height} but camera {camera_id} was calibrated "
                             f"at {expected_size[0]}x{expected_size[1]}; analyse it with a calibration made at "
                             "the recording's size")

        def frames():
            while not (stop is not None and stop.is_set()) and (f := cam.read()) is not None:
                yield f
        track = track_frames(frames(), camera_id, settings, source=str(path))
        listed, read = cam.frames_listed, cam.frames_read
        # a container's frame count can be an estimate (duration x rate); the sidecar's is exact
        allowed = MAX_UNREAD_FRAMES if cam.has_timestamps else max(MAX_UNREAD_FRAMES, 0.02 * (listed or 0))
    if stop is not None and stop.is_set():
        return track
    if track.frames == 0:
        raise InputError(f"{path} holds no frames that can be decoded")
    if listed is not None and listed - read > allowed:
        raise InputError(f"{path} is cut short after {read} frames: its timestamp file or header lists {listed}; "
                         "the file was truncated or is damaged there (an interrupted copy, a full disk). Copy it "
                         "again from the original")
    return track


def check_tracks_cover_one_trial(tracks: list[MarkerTrack]) -> None:
    """Refuse videos that cannot be one trial seen by all cameras: clocks that do not overlap, or videos of
    clearly different lengths (a second video cut short, or of another trial)."""
    spans = [(float(tr.t_s[0]), float(tr.t_s[-1])) for tr in tracks if tr.frames > 1]
    if len(spans) < 2:
        return
    describe = "; ".join(f"camera {k} {a:.2f}-{b:.2f} s ({tr.frames} frames)"
                         for k, ((a, b), tr) in enumerate(zip(spans, tracks)))
    overlap = min(b for _, b in spans) - max(a for a, _ in spans)
    shortest = min(b - a for a, b in spans)
    if overlap <= 0:
        raise InputError(f"the cameras' clocks do not overlap ({describe}): the timestamp files were not stamped "
                         "by one clock, or the videos are of different trials; record with AnkleCam, which stamps "
                         "both cameras with one clock")
    longest = max(b - a for a, b in spans)
    if shortest < MIN_LENGTH_RATIO * longest or overlap < MIN_LENGTH_RATIO * longest:
        raise InputError(f"the videos cover different lengths of time ({describe}): one is cut short or belongs "
                         "to another trial; give every camera's whole video of the same trial")


def align_to(reference_t_s: np.ndarray, track: MarkerTrack, max_gap_s: float) -> np.ndarray:
    """Interpolate a track's positions to reference times: (N_ref, 2, 2) px, NaN where the track has no
    sample within max_gap_s on both sides."""
    out = np.full((len(reference_t_s), 2, 2), np.nan)
    t = track.t_s
    for m in range(2):
        ok = np.all(np.isfinite(track.positions[:, m]), axis=1)
        if ok.sum() < 2:
            continue
        ts, ps = t[ok], track.positions[ok, m]
        j = np.searchsorted(ts, reference_t_s)
        inside = (j > 0) & (j < len(ts))
        jj = np.clip(j, 1, len(ts) - 1)
        t_lo, t_hi = ts[jj - 1], ts[jj]
        near = inside & (reference_t_s - t_lo <= max_gap_s) & (t_hi - reference_t_s <= max_gap_s)
        w = np.where(t_hi > t_lo, (reference_t_s - t_lo) / np.where(t_hi > t_lo, t_hi - t_lo, 1.0), 0.0)
        interp = ps[jj - 1] + w[:, None] * (ps[jj] - ps[jj - 1])
        out[near, m] = interp[near]
    return out


@dataclass(frozen=True)
class VideoAnalysis:
    """Everything from one trial's videos. points_2d: (C, N, 2, 2) px aligned to t_s; ankle_mm, cog_mm:
    (N, 3); residual_px: (N, 2) worst reprojection residual per marker; flags: (N,) str."""

    t_s: np.ndarray
    tracks: list[MarkerTrack]
    points_2d: np.ndarray
    ankle_mm: np.ndarray
    cog_mm: np.ndarray
    residual_px: np.ndarray
    pairing: Pairing
    result: TrialResult | None
    error: str = ""
    timings_s: dict = field(default_factory=dict)
    files: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    marker_source: str = "video"  # "video": tracked in the decoded videos; "live": the live view's detection
    sources: dict = field(default_factory=dict)  # {file name: sha256} of what it was computed from

    def measured_theta_rad(self) -> np.ndarray | None:
        """(N,) rad at t_s, NaN where not measured: the sway angle, also when there is no estimate (for the
        plot that shows why); None when the markers do not give one."""
        if self.result is not None:
            return self.result.sway.theta_rad
        try:
            return sway_angle(self.ankle_mm, self.cog_mm).theta_rad
        except EstimationError:
            return None

    @property
    def frames_missing(self) -> int:
        return int(np.sum(~(np.all(np.isfinite(self.ankle_mm), axis=1) & np.all(np.isfinite(self.cog_mm), axis=1))))

    def summary(self) -> dict:
        out = self.result.as_dict() if self.result is not None else {"schema": RESULT_SCHEMA}
        out.update({"frames": int(len(self.t_s)), "frames_missing": self.frames_missing,
                    "sync": self.pairing.as_dict(), "error": self.error or None, "timings_s": self.timings_s,
                    "marker_source": self.marker_source, "sources": dict(self.sources),
                    "warnings": list(self.notes)})
        return out


def triangulate_tracks(calibration: Calibration, tracks: list[MarkerTrack], *,
                       max_residual_px: float = MAX_RESIDUAL_PX):
    """Align the tracks to camera 0's times and triangulate both markers.
    Returns (t_s (N,), points_2d (C, N, 2, 2), ankle (N, 3), cog (N, 3), residual_px (N, 2))."""
    if len(tracks) != len(calibration.cameras):
        raise InputError(f"the calibration has {len(calibration.cameras)} cameras but {len(tracks)} videos were "
                         "given; give one video per calibrated camera, in the calibration's order")
    ref = tracks[0]
    period = float(np.median(np.diff(ref.t_s))) if ref.frames > 1 else 1 / 30
    pts = [ref.positions] + [align_to(ref.t_s, tr, max_gap_s=1.5 * period) for tr in tracks[1:]]
    points_2d = np.stack(pts)  # (C, N, 2, 2)
    out3d, resid = [], np.full((ref.frames, 2), np.nan)
    for m in range(2):
        tri = dlt.triangulate(calibration.cameras, points_2d[:, :, m])
        X = tri.points_3d.copy()
        worst = np.nanmax(np.where(np.isfinite(tri.residuals_px), tri.residuals_px, -np.inf), axis=1)
        worst[~np.isfinite(worst)] = np.nan
        resid[:, m] = worst
        # a marker seen by fewer than all cameras, or far off its rays, is not trusted
        bad = (tri.n_cameras < len(calibration.cameras)) | ~(worst <= max_residual_px)
        X[bad] = np.nan
        out3d.append(X)
    return ref.t_s, points_2d, out3d[0], out3d[1], resid


def estimate_clock_offset(calibration: Calibration, tracks: list[MarkerTrack], *, search_s: float = 0.5
                          ) -> tuple[float, float, float]:
    """How far camera 1's timestamps are off camera 0's, from the markers themselves: (offset_s to add to
    camera 1's times, RMS residual px of the moving COG marker with it, the same without).

    When the two clocks disagree, the moving COG marker is paired with itself at another moment, and its
    two rays miss each other by about its image speed times the offset; the RMS residual of a linear
    triangulation over the frames where it moves fastest is smallest at the true offset. Searched a frame
    apart over +-search_s, then a quarter-frame apart around the best, then refined by a parabola."""
    ref, other = tracks[0], tracks[1]
    if ref.frames < 10 or other.frames < 10:
        return 0.0, float("nan"), float("nan")
    period = float(np.median(np.diff(ref.t_s)))
    cams = calibration.cameras[:2]

    # only the frames where the COG marker moves tell the offset: the fastest quarter in camera 0
    cog = ref.positions[:, 1]
    speed = np.full(ref.frames, np.nan)
    speed[1:-1] = np.linalg.norm(cog[2:] - cog[:-2], axis=1)
    if np.sum(np.isfinite(speed)) < 20:
        return 0.0, float("nan"), float("nan")
    moving = speed >= np.nanpercentile(speed, 75)

    def residual(offset: float) -> float:
        moved = replace(other, t_s=other.t_s + offset)
        pts = np.stack([cog, align_to(ref.t_s, moved, max_gap_s=1.5 * period)[:, 1]])[:, moving]
        seen = np.all(np.isfinite(pts), axis=(0, 2))
        if seen.sum() < 10:
            return float("inf")
        tri = dlt.triangulate(cams, pts[:, seen], refine=False)
        return float(np.sqrt(np.nanmean(np.nanmax(tri.residuals_px, axis=1) ** 2)))

    coarse = np.arange(-search_s, search_s + 1e-9, period)  # a frame apart first, then a quarter-frame
    r = np.array([residual(d) for d in coarse])
    if not np.any(np.isfinite(r)):
        return 0.0, float("nan"), float("nan")
    grid = coarse[int(np.nanargmin(r))] + np.arange(-4, 5) * period / 4
    r = np.array([residual(d) for d in grid])
    i = int(np.nanargmin(r))
    best = float(grid[i])
    if 0 < i < len(grid) - 1 and np.all(np.isfinite(r[i - 1:i + 2])):
        denom = r[i - 1] - 2 * r[i] + r[i + 1]
        if denom > 0:
            best += 0.5 * (r[i - 1] - r[i + 1]) / denom * (grid[1] - grid[0])
    return best, residual(best), residual(0.0)


def _first_view(path) -> np.ndarray | None:
    """The kept-picture form (core.capture.view_check) of a video's first decodable frame, or None."""
    from core.capture.view_check import view_picture

    try:
        with VideoFileCamera(path, 0) as cam:
            frame = cam.read()
    except InputError:  # an unreadable video is refused, with its reason, when it is tracked
        return None
    return view_picture(frame.image) if frame is not None else None


def check_views_against_calibration(calibration: Calibration, videos) -> None:
    """Refuse two videos whose views are each other's camera's as calibrated: each video's first frame against
    the picture of each camera's view kept with the calibration (ORB features of the room, as the start-up view
    check). Claimed only when both videos match the other camera's picture and neither its own; a calibration
    without pictures, or views with too few features (a plain room), says nothing."""
    from core.capture.view_check import MOVED_PX, view_shift_px

    records = list(calibration.hardware)[:2]
    if len(videos) != 2 or len(records) < 2 or any(r is None or r.picture is None for r in records):
        return
    views = [_first_view(v) for v in videos]
    if any(v is None for v in views):
        return

    def matches(record, view) -> bool:
        shift = view_shift_px(record.picture, view, record.width)
        return shift is not None and shift <= MOVED_PX

    if matches(records[1], views[0]) and matches(records[0], views[1]) and \
            not (matches(records[0], views[0]) or matches(records[1], views[1])):
        raise InputError("the two videos are in each other's place: the first shows camera 1's view as it was "
                         "calibrated and the second camera 0's. Give the videos in the calibration's order (camera "
                         "0's first); in a study, put the trial's cam0 and cam1 files (with their timestamps) back "
                         "in their places")


def _ray_miss_rms_px(calibration: Calibration, tracks: list[MarkerTrack]) -> float:
    """RMS over the frames and both markers of the worst camera's reprojection residual (px)."""
    resid = triangulate_tracks(calibration, tracks, max_residual_px=np.inf)[4]
    return float(np.sqrt(np.nanmean(resid ** 2))) if np.isfinite(resid).any() else float("nan")


def check_camera_order(calibration: Calibration, tracks: list[MarkerTrack]) -> None:
    """Refuse two videos given in the other camera's place. The markers' rays are checked against the
    calibration both ways: in the right order they meet as well as the calibration allows; swapped, each video
    is read through the other camera's lens and the rays miss by more (on the virtual lab's mirror-image
    cameras 4x more for the moving COG marker, with 3D points that still look plausible: h 1.021 m instead of
    1.000). InputError when the swapped order fits SWAPPED_RATIO times better."""
    if len(tracks) != 2 or len(calibration.cameras) != 2 or min(tr.frames for tr in tracks) < 10:
        return
    given = _ray_miss_rms_px(calibration, tracks)
    swapped = _ray_miss_rms_px(calibration, [replace(tracks[1], camera_id=0), replace(tracks[0], camera_id=1)])
    if np.isfinite(given) and np.isfinite(swapped) and swapped * SWAPPED_RATIO < given:
        raise InputError(f"the two videos seem to be in each other's place: the markers' rays miss by {given:.3f} "
                         f"px RMS as given and by {swapped:.3f} px with the two exchanged. Give the videos in the "
                         "calibration's order (camera 0's first); in a study, put the trial's cam0 and cam1 files "
                         "(with their timestamps) back in their places")


def sway_visibility_px_per_deg(cameras: list[dlt.DltCamera], ankle_mm: np.ndarray, cog_mm: np.ndarray,
                               direction_xy: np.ndarray) -> np.ndarray:
    """How far the COG marker moves in each image per degree of sway (C,) px, at its median position.
    Sway along a camera's line of sight hardly moves the marker in that camera; if both cameras see the
    plane of sway end-on, theta comes from small image motions and MJPG artefacts weigh heavily."""
    X = np.nanmedian(cog_mm, axis=0)
    A = np.nanmedian(ankle_mm, axis=0)
    h = np.linalg.norm(X - A)
    step = np.append(np.asarray(direction_xy, float), 0.0) * h * np.radians(1.0)
    out = []
    for cam in cameras:
        a, b = cam.project(np.vstack([X - step / 2, X + step / 2]))
        out.append(float(np.linalg.norm(b - a)))
    return np.array(out)


def analyse_tracks(calibration: Calibration, tracks: list[MarkerTrack], *, mass_kg: float,
                   method: str = "best") -> VideoAnalysis:
    t0 = time.perf_counter()
    notes = []
    if len(tracks) == 2:
        offset, r_with, r_without = estimate_clock_offset(calibration, tracks)
        period = float(np.median(np.diff(tracks[0].t_s))) if tracks[0].frames > 1 else 1 / 30
        if abs(offset) > CLOCK_OFFSET_FRAMES * period and r_without > CLOCK_RESIDUAL_RATIO * r_with:
            tracks = [tracks[0], replace(tracks[1], t_s=tracks[1].t_s + offset)]
            notes.append(f"camera 1's timestamps were {-1000 * offset:+.0f} ms off camera 0's (the moving COG "
                         f"marker's rays miss by {r_without:.3f} px RMS as stamped, {r_with:.3f} px corrected): "
                         "corrected; stamp both cameras with one clock")
    check_tracks_cover_one_trial(tracks)
    check_camera_order(calibration, tracks)
    t_s, points_2d, ankle, cog, resid = triangulate_tracks(calibration, tracks)
    pairing = pair_streams(tracks[0].t_s, tracks[1].t_s, index0=tracks[0].index, index1=tracks[1].index) \
        if len(tracks) >= 2 else None
    t1 = time.perf_counter()
    both = np.all(np.isfinite(ankle), axis=1) & np.all(np.isfinite(cog), axis=1)
    missing_fraction = 1.0 - both.mean() if both.size else 1.0
    result, error = None, ""
    if missing_fraction > MAX_MISSING_FRACTION:
        error = (f"both markers were measured in 3D in only {100 * (1 - missing_fraction):.0f} % of the frames "
                 f"(at least {100 * (1 - MAX_MISSING_FRACTION):.0f} % are needed): check that both cameras see "
                 "both markers and the marker colour settings")
    else:
        try:
            result = analyse_markers(t_s - t_s[0], ankle, cog, mass_kg=mass_kg, method=method)
        except EstimationError as exc:
            error = str(exc)
    t2 = time.perf_counter()
    if pairing is not None:
        for k, stream in enumerate(pairing.streams):
            lost = stream.drops / max(stream.frames + stream.drops, 1)
            if lost > MAX_DROPPED_FRACTION:
                notes.append(f"camera {k} lost {stream.drops} frames ({100 * lost:.0f} %): check the USB bandwidth "
                             "(one camera per USB controller) and the lighting (long exposures lower the frame rate)")
    if result is not None and result.fit.b < 0:
        notes.append(f"the fitted damping is negative (b = {result.fit.b:.1f} N m s/rad), which a standing body "
                     "does not have: the recoil phase is probably not a free recoil; look at the theta plot "
                     "and record the trial again")
    if result is not None and result.extra.get("poorly_determined_advice"):
        notes.append(result.extra["poorly_determined_advice"])
    if result is not None:
        vis = sway_visibility_px_per_deg(calibration.cameras, ankle, cog, result.sway.direction)
        result = replace(result, extra={**result.extra, "sway_visibility_px_per_deg": vis.tolist()})
        if np.max(vis) < END_ON_PX_PER_DEG:
            notes.append(f"both cameras see the plane of sway nearly end-on ({', '.join(f'{v:.1f}' for v in vis)} "
                         "px per degree): theta is less precise; place the cameras to the subject's side")
    return VideoAnalysis(t_s=t_s - t_s[0], tracks=tracks, points_2d=points_2d, ankle_mm=ankle, cog_mm=cog,
                         residual_px=resid, pairing=pairing, result=result, error=error,
                         timings_s={"triangulate": t1 - t0, "estimate": t2 - t1}, notes=notes)


def check_two_cameras(calibration: Calibration) -> None:
    """A marker is placed in 3D by the rays of two cameras or more: InputError for a calibration of fewer."""
    n = len(calibration.cameras)
    if n < 2:
        raise InputError(f"the calibration has {n} camera{'' if n == 1 else 's'}; measuring the markers in 3D "
                         "needs two: calibrate both cameras together (anklecam calibrate --points CAM0.csv "
                         "--points CAM1.csv, or calibrate-rig with --camera twice) and give both videos")


def analyse_videos(calibration: Calibration, videos: list[str | Path], *, mass_kg: float,
                   out_dir: str | Path | None = None, method: str = "best",
                   settings: DetectorSettings = DetectorSettings(), plots: bool = True,
                   live_markers: bool = False) -> VideoAnalysis:
    """Track both videos (in parallel: decoding and colour conversion release the GIL), then analyse.
    live_markers: take the markers from each video's MarkerLog (written while recording) when there is one
    for every video, instead of decoding the videos again."""
    check_two_cameras(calibration)
    if len(videos) != len(calibration.cameras):
        raise InputError(f"the calibration has {len(calibration.cameras)} cameras but {len(videos)} videos were "
                         "given; give one --video per calibrated camera, in the calibration's order")
    resolved = [Path(v).resolve() for v in videos]
    if len(set(resolved)) < len(resolved):
        raise InputError("the same video was given for two cameras; give each camera's own video, in the "
                         "calibration's order")
    check_views_against_calibration(calibration, videos)
    t0 = time.perf_counter()
    tracks, note, source = None, "", "video"
    if live_markers:
        try:
            tracks = [read_marker_log(marker_log_path(v), k) for k, v in enumerate(videos)]
            source = "live"
        except InputError as exc:
            note = f"the live markers could not be used ({exc}); the videos were tracked again"
    if tracks is None:
        tracks = _track_all(calibration, videos, settings)
    t_track = time.perf_counter() - t0
    analysis = analyse_tracks(calibration, tracks, mass_kg=mass_kg, method=method)
    recorded = recording_notes(Path(videos[0]).parent)
    analysis = replace(analysis, marker_source=source, notes=([note] if note else []) + recorded + analysis.notes,
                       timings_s={**analysis.timings_s, "track": t_track,
                                  "frames_per_s": sum(tr.frames for tr in tracks) / len(tracks) / max(t_track, 1e-9)})
    if out_dir is not None:
        analysis = replace(analysis, files=write_trial(analysis, out_dir, plots=plots))
    return analysis


def _track_all(calibration: Calibration, videos: list, settings: DetectorSettings) -> list[MarkerTrack]:
    """Every video tracked on its own thread; the first refusal stops the others at once, so a damaged video
    is reported when it is found, not after the other cameras' whole videos. Of several refusals the
    lowest-numbered camera's is raised, whichever came first (a stopped camera refuses nothing)."""
    stop = threading.Event()
    with ThreadPoolExecutor(max_workers=len(videos)) as pool:
        futures = [pool.submit(track_video, v, k, settings, expected_size=calibration.cameras[k].image_size,
                               stop=stop) for k, v in enumerate(videos)]
        wait(futures, return_when=FIRST_EXCEPTION)
        if any(f.done() and f.exception() is not None for f in futures):
            stop.set()
        wait(futures)
    failed = [f.exception() for f in futures if f.exception() is not None]
    if failed:
        raise failed[0]
    return [f.result() for f in futures]


RECORDING_NOTES = "recording.json"  # written by the trial service beside the videos
MAX_RECORDING_NOTES_BYTES = 1_000_000


def recording_notes(folder: Path) -> list[str]:
    """What the trial's notes must say about how it was recorded (recording.json beside the videos, untrusted:
    bounded, and anything not well formed is left out): frames re-encoded because a camera could not hand
    over its own, frames timed by the computer's clock, settings a camera would not lock."""
    path = Path(folder) / RECORDING_NOTES
    if not path.is_file() or path.is_symlink():
        return []
    try:
        data = parse_json(read_text_file(path, "the recording notes", max_bytes=MAX_RECORDING_NOTES_BYTES),
                          str(path))
    except InputError:
        return []
    cameras = data.get("cameras") if isinstance(data, dict) else None
    out = []
    for cam in cameras if isinstance(cameras, list) else []:
        if not isinstance(cam, dict) or cam.get("simulated") is not False:
            continue
        k = cam.get("camera")
        reencoded, written = cam.get("frames_reencoded"), cam.get("frames_written")
        if isinstance(reencoded, int) and isinstance(written, int) and reencoded > 0:
            out.append(f"camera {k}: {reencoded} of {written} frames were re-encoded when recorded (the camera's "
                       "own JPEG frames could not be taken as they are)")
        if cam.get("clock") == "monotonic":
            out.append(f"camera {k}: frames timed by the computer's clock when grabbed (the driver gave no usable "
                       "timestamps), so frame times jitter by the grab's delay")
        for note in cam.get("notes") or []:
            if isinstance(note, str) and "locked" in note:
                out.append(f"camera {k}: {note[:200]}")
    return out


FRAME_COLUMNS = ["t_s", "cam0_ankle_x", "cam0_ankle_y", "cam0_cog_x", "cam0_cog_y", "cam1_ankle_x",
                 "cam1_ankle_y", "cam1_cog_x", "cam1_cog_y", "ankle_X_mm", "ankle_Y_mm", "ankle_Z_mm", "cog_X_mm",
                 "cog_Y_mm", "cog_Z_mm", "theta_rad", "residual_ankle_px", "residual_cog_px", "in_recoil",
                 "missing", "theta_model_rad", "in_release_fit"]


def fitted_columns(res: TrialResult | None, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame of t_s (N,) s: the fitted model's angle (N,) rad (NaN where it was not fitted) and whether
    the frame is one the reported b and k_s were fitted to (N,) bool."""
    theta_model = np.full(len(t_s), np.nan)
    in_release_fit = np.zeros(len(t_s), bool)
    if res is None or len(t_s) == 0:
        return theta_model, in_release_fit
    fit_from = res.extra.get("release_fit_from_s", res.recoil.t_start_s)
    in_release_fit[:res.recoil.i_end] = t_s[:res.recoil.i_end] >= fit_from
    at = np.minimum(np.searchsorted(t_s, res.fit.t_s), len(t_s) - 1)
    same = np.isclose(t_s[at], res.fit.t_s, rtol=0.0, atol=1e-9)
    theta_model[at[same]] = res.fit.theta_est[same]
    return theta_model, in_release_fit


def write_trial(analysis: VideoAnalysis, out_dir: str | Path, *, plots: bool = True) -> dict:
    """The per-frame CSV, the result JSON and (plots) the PNG plots. Returns {name: path}."""
    out = ensure_dir(out_dir)
    files = {}
    res = analysis.result
    measured = analysis.measured_theta_rad()  # kept without an estimate too: the record shows why there is none
    theta = measured if measured is not None else np.full(len(analysis.t_s), np.nan)
    in_recoil = np.zeros(len(analysis.t_s), bool)
    if res is not None:
        in_recoil[res.recoil.i_start:res.recoil.i_end] = True
    theta_model, in_release_fit = fitted_columns(res, analysis.t_s)
    missing = ~(np.all(np.isfinite(analysis.ankle_mm), axis=1) & np.all(np.isfinite(analysis.cog_mm), axis=1))
    path = out / "frames.csv"
    try:
        with open(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(FRAME_COLUMNS)
            p = analysis.points_2d
            for i in range(len(analysis.t_s)):
                row = [analysis.t_s[i], *p[0, i].ravel(), *(p[1, i].ravel() if p.shape[0] > 1 else [np.nan] * 4),
                       *analysis.ankle_mm[i], *analysis.cog_mm[i], theta[i], *analysis.residual_px[i]]
                w.writerow(["" if not np.isfinite(v) else f"{v:.6g}" for v in row] +
                           [int(in_recoil[i]), int(missing[i]),
                            "" if not np.isfinite(theta_model[i]) else f"{theta_model[i]:.6g}", int(in_release_fit[i])])
    except OSError as exc:
        raise InputError(f"cannot write {path}: {exc.strerror or exc}") from exc
    files["frames_csv"] = str(path)
    path = out / "result.json"
    try:
        path.write_text(json.dumps(jsonable(analysis.summary()), indent=2), encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot write {path}: {exc.strerror or exc}") from exc
    files["result_json"] = str(path)
    if plots:
        files.update(write_trial_plots(analysis, out))
    from core.analysis.c3d_export import write_c3d
    from core.analysis.trc_export import write_trc
    if len(analysis.t_s) >= 2:
        files["c3d"] = str(write_c3d(out / "markers.c3d", analysis.t_s, analysis.ankle_mm, analysis.cog_mm,
                                     analysis.residual_px))
        files["trc"] = str(write_trc(out / "markers.trc", analysis.t_s, analysis.ankle_mm, analysis.cog_mm))
    return files


def write_trial_plots(analysis: VideoAnalysis, out_dir: str | Path) -> dict:
    """The trial folder's PNG plots (theta, timestamps, residuals, EKF passes), {name: path}; none without an
    estimate. Apart from write_trial so the app shows the result first and draws these after (most of the
    filing's time is matplotlib's)."""
    from core.analysis.plots import plot_passes, plot_residuals, plot_theta, plot_timestamps

    out = ensure_dir(out_dir)
    files = {}
    res = analysis.result
    if res is not None:
        measured = analysis.measured_theta_rad()
        theta = measured if measured is not None else np.full(len(analysis.t_s), np.nan)
        theta_model, _ = fitted_columns(res, analysis.t_s)
        f = res.fit
        files["theta_png"] = str(plot_theta(out / "theta.png", analysis.t_s, theta, f.t_s, f.theta_est,
                                            t_recoil_s=res.recoil.t_start_s, t_release_s=res.recoil.t_release_s,
                                            title=f"k = {res.k:.0f} N m/rad, b = {f.b:.1f} N m s/rad"))
        fitted = np.isfinite(theta_model)
        pairing = analysis.pairing
        files["timestamps_png"] = str(plot_timestamps(
            out / "timestamps.png", [tr.t_s for tr in analysis.tracks],
            analysis.tracks[0].t_s[pairing.pairs[:, 0]] if len(pairing.pairs) else np.zeros(0), pairing.skew_s,
            drift_ms_per_min=pairing.drift_ms_per_min))
        files["residuals_png"] = str(plot_residuals(
            out / "residuals.png", analysis.t_s[fitted], theta[fitted] - theta_model[fitted],
            rms_deg=res.extra.get("residual_rms_deg"), autocorrelation_1s=res.extra.get("residual_autocorrelation_1s")))
        files["passes_png"] = str(plot_passes(out / "passes.png", f.pass_history, b=f.b, k_s=f.k_s,
                                              b_ci95=res.extra.get("b_ci95"), k_s_ci95=res.extra.get("k_s_ci95")))
    return files
