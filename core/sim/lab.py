"""The virtual lab's scenes and cameras: the calibration rig, and a subject doing a hold-and-release trial
with two green markers, seen by two simulated webcams (core.sim.virtual_lab) and rendered to real frames
(core.sim.render). Ground truth is kept with every scene.

World frame as in the rig file: mm, Z up, the rig (and later the subject) near (90, 90, 0).
Timing: camera c exposes at t = phase_c + n / fps on the scene clock; its frame is stamped
latency_c + jitter later (that is what a host's monotonic clock sees); frames can be dropped.
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np

from core.capture.camera import CameraInfo, Frame, CameraSourceBase
from core.errors import CameraError, InputError
from core.analysis.pendulum import HoldReleaseTruth, damping_for_ratio, simulate_hold_release
from core.sim.render import (MARKER_BGR, Sensor, SensorModel, draw_capsules, draw_sphere, render_lab_background,
                         render_rig, to_uint8)
from core.geometry.rig import Rig, load_rig
from core.sim.virtual_lab import TrueCamera, paper_cameras

MARKER_RADIUS_MM = 20.0
# A marker protrudes from the body: a camera sees it from up to 115 deg off its outward direction
MARKER_HIDDEN_COS = float(np.cos(np.radians(115.0)))
ANKLE_POSITION_MM = (90.0, 90.0, 80.0)
FACING_CAMERAS_DEG = 225.0  # both paper cameras stand towards -x, -y of the rig
SIDE_ON_DEG = 135.0  # sagittal sway seen from the side by both cameras, as a lab sets them up
SIM_RATE_HZ = 500.0
CLOCK_BASE_S = 1000.0  # simulated monotonic clock at scene time 0
RECENT_TRIALS = 8
BUFFERED_FRAMES = 10  # a UVC driver queues frames for a reader that is late: the 10 buffers AnkleCam asks V4L2 for
# A realtime virtual camera keeping its own clock renders a late frame still, stamped when it was due, as a
# webcam's hardware delivers its frames whatever the host is doing; only a renderer this far behind (the
# machine has been starved for seconds) skips ahead to now, and counts the exposures it skipped.
MAX_RENDER_LAG_S = 2.0


@dataclass(frozen=True)
class CameraTiming:
    phase_s: float = 0.0
    latency_s: float = 0.030
    jitter_s: float = 0.001
    fps: float = 30.0
    drop_probability: float = 0.0


DEFAULT_TIMING = (CameraTiming(phase_s=0.0, latency_s=0.030), CameraTiming(phase_s=0.013, latency_s=0.036))


@dataclass(frozen=True)
class SubjectSpec:
    """A subject for the virtual lab. sway_deg: direction of forward sway in world XY (deg from +X);
    zeta sets b = 2 zeta sqrt(I k_s) unless b is given."""

    mass_kg: float = 75.0
    h_m: float = 1.0
    k: float = 1000.0
    zeta: float = 0.4
    b: float | None = None
    lean_rad: float = 0.02
    push_rad: float = 0.10  # held about 0.1 rad behind the lean, as in the paper (III)
    sway_deg: float = SIDE_ON_DEG
    ankle_mm: tuple[float, float, float] = ANKLE_POSITION_MM
    t_push_s: float = 1.0
    t_hold_s: float = 2.5
    t_release_s: float = 4.5
    duration_s: float = 20.0
    sway_noise_nm: float = 0.0
    active_nm: float = 25.0  # the subject's own resistance to the push, outlasting the release (phase C)
    reaction_s: float = 0.25

    def damping(self) -> float:
        return float(self.b) if self.b is not None else damping_for_ratio(self.zeta, self.k, self.mass_kg,
                                                                           self.h_m)


@dataclass(frozen=True)
class Hidden:
    """A marker ('ankle' or 'cog') hidden from one camera over [t0_s, t1_s) of the scene clock."""

    camera: int
    marker: str
    t0_s: float
    t1_s: float


@dataclass(frozen=True)
class Faults:
    hidden: tuple[Hidden, ...] = ()
    stray_green_mm: tuple[float, float, float] | None = None  # a second green object (a ball) in view
    stray_radius_mm: float = 30.0


@dataclass(frozen=True)
class SubjectVariation:
    """How a person varies, for a virtual subject that is not a metronome.

    Between trials: the experimenter's push is push_rad times a factor drawn in push_factor; k falls with the
    release amplitude as k (push / push_rad) ** k_amplitude_exponent (stiffness falls with sway amplitude:
    Loram, Maganaris and Lakie, J Physiol 2007), and k and b vary beyond that by k_cv and b_cv (log-normal).
    Over trials days_apart = 1 (`VirtualLab.next_day`) k shifts by day_k_cv, as a person's on another day.
    Within a trial, each marker moves on the body by skin and clothing: white (SD *_white_mm) plus a part that
    varies slowly (SD *_slow_mm, first-order Gauss-Markov with time constant slow_tau_s), per axis, in mm."""

    push_factor: tuple[float, float] = (0.35, 1.3)
    k_amplitude_exponent: float = -0.15
    k_cv: float = 0.03
    b_cv: float = 0.05
    day_k_cv: float = 0.04
    cog_white_mm: float = 0.25
    cog_slow_mm: float = 0.4
    ankle_white_mm: float = 0.12
    ankle_slow_mm: float = 0.15
    slow_tau_s: float = 0.4


PERSON_LIKE = SubjectVariation()


def gauss_markov(rng: np.random.Generator, n: int, dt_s: float, sd: float, tau_s: float) -> np.ndarray:
    """(n,) a stationary first-order Gauss-Markov sequence sampled every dt_s: SD sd, time constant tau_s."""
    a = np.exp(-dt_s / tau_s)
    e = rng.normal(0.0, 1.0, n)
    # started from a draw of the stationary law, not from rest, so that the whole sequence has SD sd; the
    # recursion written out (scipy.signal's lfilter costs a camera process 1.4 s to import)
    x = np.empty(n)
    x[0] = sd * e[0]
    gain = np.sqrt(1 - a * a) * sd
    for i in range(1, n):
        x[i] = gain * e[i] + a * x[i - 1]
    return x


class SubjectMotion:
    """The subject's sway angle over the scene clock (eq. 6, simulated finely and interpolated), and with a
    SubjectVariation each marker's motion on the body (`marker_noise_mm`: (N, 2, 3) [sample, (ankle, cog),
    xyz] mm on the same grid, else None)."""

    def __init__(self, spec: SubjectSpec, seed: int = 0, variation: SubjectVariation | None = None):
        self.spec = spec
        self.t_s = np.arange(0.0, spec.duration_s + 1.0, 1.0 / SIM_RATE_HZ)
        rng = np.random.default_rng(seed)
        states, truth = simulate_hold_release(
            self.t_s, mass_kg=spec.mass_kg, h_m=spec.h_m, k=spec.k, b=spec.damping(), lean_rad=spec.lean_rad,
            push_rad=spec.push_rad, t_push_s=spec.t_push_s, t_hold_s=spec.t_hold_s,
            t_release_s=spec.t_release_s, sway_noise_nm=spec.sway_noise_nm, active_nm=spec.active_nm,
            reaction_s=spec.reaction_s, rng=rng)
        self.theta = states[:, 0]
        self.truth: HoldReleaseTruth = truth
        self.marker_noise_mm = None
        if variation is not None:
            n, dt = self.t_s.size, 1.0 / SIM_RATE_HZ
            noise = np.zeros((n, 2, 3))
            for m, (white, slow) in enumerate(((variation.ankle_white_mm, variation.ankle_slow_mm),
                                               (variation.cog_white_mm, variation.cog_slow_mm))):
                for axis in range(3):
                    noise[:, m, axis] = (gauss_markov(rng, n, dt, slow, variation.slow_tau_s)
                                         + rng.normal(0.0, white, n))
            self.marker_noise_mm = noise

    def theta_at(self, t_s) -> np.ndarray:
        return np.interp(t_s, self.t_s, self.theta)

    def noise_at(self, t_s: float) -> np.ndarray:
        """(2, 3) the markers' motion on the body at t_s (mm), zeros without a variation. The white part is
        sampled at the nearest simulation step, so each frame gets its own."""
        if self.marker_noise_mm is None:
            return np.zeros((2, 3))
        i = int(np.clip(round(float(t_s) * SIM_RATE_HZ), 0, self.t_s.size - 1))
        return self.marker_noise_mm[i]


def varied_subject(spec: SubjectSpec, variation: SubjectVariation, rng: np.random.Generator,
                   day_factor: float = 1.0) -> SubjectSpec:
    """One trial's subject: the push drawn, k following the release amplitude (see SubjectVariation), k and b
    varied by their CVs, k shifted by the day's factor."""
    push_factor = rng.uniform(*variation.push_factor)
    k = (spec.k * day_factor * push_factor ** variation.k_amplitude_exponent
         * np.exp(rng.normal(0.0, variation.k_cv)))
    mgh = spec.mass_kg * 9.81 * spec.h_m
    k = max(k, 1.2 * mgh)  # a person who stands
    b = spec.damping() * np.exp(rng.normal(0.0, variation.b_cv))
    return replace(spec, k=float(k), b=float(b), push_rad=float(spec.push_rad * push_factor))


def _body_frame(spec: SubjectSpec):
    d = np.radians(spec.sway_deg)
    forward = np.array([np.cos(d), np.sin(d), 0.0])
    lateral = np.cross([0.0, 0.0, 1.0], forward)  # to the subject's left
    return forward, lateral


MIDLINE_FROM_ANKLE_MARKER_MM = 110.0


def marker_positions(spec: SubjectSpec, theta: np.ndarray, *, midline_mm: float = 0.0
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Ankle and COG marker centres (N, 3) mm for sway angle theta (N,). The ankle marker sits on the ankle
    axis (the lateral malleolus); the COG marker on the body's midline, midline_mm along the axis from it
    (to the subject's left when positive), h_m from the axis in the plane of sway."""
    theta = np.atleast_1d(np.asarray(theta, float))
    forward, lateral = _body_frame(spec)
    ankle = np.tile(np.asarray(spec.ankle_mm, float), (theta.size, 1))
    r = 1000.0 * spec.h_m
    cog = ankle + midline_mm * lateral + r * (np.sin(theta)[:, None] * forward +
                                              np.cos(theta)[:, None] * np.array([0.0, 0.0, 1.0]))
    return ankle, cog


class VirtualLab:
    """Two virtual webcams and a scene ('rig' or 'subject'). Thread-safe for one reader per camera."""

    def __init__(self, cameras: list[TrueCamera] | None = None, *, rig: Rig | None = None,
                 subject: SubjectSpec | None = None, faults: Faults | None = None,
                 sensor: SensorModel | None = None, timing=DEFAULT_TIMING, scene: str = "subject",
                 seed: int = 0, variation: SubjectVariation | None = None):
        """variation: a subject who varies as a person does from trial to trial and day to day, with markers
        that move on the body (SubjectVariation; None: every trial the same, markers rigid)."""
        self.cameras = cameras if cameras is not None else paper_cameras()
        self.rig = rig if rig is not None else load_rig()
        self.subject = subject or SubjectSpec()
        self.faults = faults or Faults()
        self.sensor_model = sensor or SensorModel()
        self.timing = tuple(timing)
        if len(self.timing) < len(self.cameras):
            raise InputError("give one CameraTiming per virtual camera")
        self.seed = seed
        self._lock = threading.Lock()
        self._backgrounds: dict[int, np.ndarray] = {}
        self._rig_images: dict[int, np.ndarray] = {}
        self.variation = variation
        self.motion = SubjectMotion(self.subject, seed=seed, variation=variation)
        self._motions = {0.0: self.motion}  # each recent trial's motion, by its origin
        self._trials_started = 0
        self._day_factor = 1.0
        self._next_motion: SubjectMotion | None = None
        # the ankle marker goes on the ankle that faces the cameras; the midline is inwards of it
        forward, lateral = _body_frame(self.subject)
        to_cams = np.mean([c.center_mm for c in self.cameras], axis=0) - np.asarray(self.subject.ankle_mm, float)
        self.midline_mm = -MIDLINE_FROM_ANKLE_MARKER_MM if to_cams @ lateral > 0 else MIDLINE_FROM_ANKLE_MARKER_MM
        self._recent_origins = [0.0]  # the latest trials' origins: the scene before a new one is the old one's
        self._wall_origin = None
        self._listeners: list = []
        self.set_scene(scene)

    # a lab crosses to a rendering process (core.sim.lab_process) without its lock, caches or listeners
    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        for key in ("_lock", "_backgrounds", "_rig_images", "_listeners"):
            state.pop(key, None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()
        self._backgrounds, self._rig_images, self._listeners = {}, {}, []

    def add_listener(self, listener) -> None:
        """listener(method_name, *args) is called after set_scene and start_trial, so that copies of the lab
        in rendering processes follow the experimenter."""
        self._listeners.append(listener)

    def remove_listener(self, listener) -> None:
        if listener in self._listeners:
            self._listeners.remove(listener)

    def _notify(self, name: str, *args) -> None:
        for listener in list(self._listeners):
            listener(name, *args)

    # ---- scene ------------------------------------------------------------------------------------------
    def set_scene(self, scene: str) -> None:
        if scene not in ("rig", "subject"):
            raise InputError(f"unknown virtual lab scene {scene!r}; use 'rig' or 'subject'")
        self.scene = scene
        self._notify("set_scene", scene)

    def wall_origin(self) -> float:
        """The monotonic time of scene time 0, shared by the realtime cameras (one clock for the scene)."""
        with self._lock:
            if self._wall_origin is None:
                self._wall_origin = time.monotonic()
            return self._wall_origin

    def scene_now(self) -> float:
        return time.monotonic() - self.wall_origin()

    def prepare_trial(self) -> None:
        """Simulate the next trial's subject now (0.2-0.3 s with a variation), so that start_trial is instant."""
        if self.variation is not None and self._next_motion is None:
            n = self._trials_started + 1
            rng = np.random.default_rng([self.seed, n, 7])
            spec = varied_subject(self.subject, self.variation, rng, self._day_factor)
            self._next_motion = SubjectMotion(spec, seed=self.seed * 1000 + n, variation=self.variation)

    def next_day(self) -> None:
        """The subject comes back another day: k shifts by the variation's day_k_cv from now on."""
        if self.variation is not None:
            self._day_factor = float(np.exp(np.random.default_rng([self.seed, self._trials_started, 11])
                                            .normal(0.0, self.variation.day_k_cv)))
            self._next_motion = None

    def start_trial(self, scene_time_s: float) -> None:
        """The virtual experimenter starts a new hold-and-release at scene_time_s (quiet stance first); with a
        variation, of a newly varied subject (rendering copies adopt the same one)."""
        origin = float(scene_time_s)
        if self.variation is None:
            self._adopt(origin, self.motion)
            self._notify("start_trial", origin)
            return
        self.prepare_trial()
        motion, self._next_motion = self._next_motion, None
        self._trials_started += 1
        self._adopt(origin, motion)
        self._notify("adopt_trial", origin, motion)

    def adopt_trial(self, scene_time_s: float, motion: SubjectMotion) -> None:
        """A copy of the lab (a rendering process) takes the trial its parent started."""
        self._adopt(float(scene_time_s), motion)

    def _adopt(self, origin: float, motion: SubjectMotion) -> None:
        # a new start replaces any trial that would start at or after it
        self._recent_origins = ([o for o in self._recent_origins if o < origin] + [origin])[-RECENT_TRIALS:]
        self._motions = {o: m for o, m in self._motions.items() if o in self._recent_origins}
        self._motions[origin] = motion
        self.latest_motion = motion

    @property
    def truth(self) -> HoldReleaseTruth:
        """The truth of the latest trial started (the first scene's before any)."""
        return getattr(self, "latest_motion", self.motion).truth

    def _trial_at(self, t_scene_s: float) -> tuple[float, SubjectMotion]:
        origins = self._recent_origins
        i = max(int(np.searchsorted(origins, t_scene_s, side="right")) - 1, 0)
        return origins[i], self._motions.get(origins[i], self.motion)

    def theta_at(self, t_scene_s) -> np.ndarray:
        t_scene = np.asarray(t_scene_s, float)
        # the trial under way at each time: a frame exposed before a new trial's origin shows the old one, so
        # every camera shows the same scene at the same time whenever it heard of the new trial
        origins = np.asarray(self._recent_origins)
        which = np.maximum(np.searchsorted(origins, t_scene, side="right") - 1, 0)
        out = np.empty(t_scene.shape)
        for i in np.unique(which):
            motion = self._motions.get(float(origins[i]), self.motion)
            chosen = which == i
            out[chosen] = motion.theta_at(np.clip(t_scene[chosen] - origins[i], 0.0, motion.spec.duration_s))
        return out

    def marker_noise_at(self, t_scene_s: float) -> np.ndarray:
        """(2, 3) mm: how far the [ankle, cog] markers have moved on the body at t_scene_s (0 when rigid)."""
        origin, motion = self._trial_at(float(t_scene_s))
        return motion.noise_at(np.clip(float(t_scene_s) - origin, 0.0, motion.spec.duration_s))

    def markers_at(self, t_scene_s) -> tuple[np.ndarray, np.ndarray]:
        """Ankle and COG marker centres (N, 3) mm, their motion on the body included."""
        ankle, cog = marker_positions(self.subject, self.theta_at(t_scene_s), midline_mm=self.midline_mm)
        noise = np.array([self.marker_noise_at(t) for t in np.atleast_1d(np.asarray(t_scene_s, float))])
        return ankle + noise[:, 0], cog + noise[:, 1]

    def true_marker_pixels(self, camera: int, t_scene_s: float) -> np.ndarray:
        """(2, 2) projected centres of [ankle, cog] in the camera (distortion included)."""
        a, c = self.markers_at(t_scene_s)
        return self.cameras[camera].project(np.vstack([a, c]))

    # ---- rendering --------------------------------------------------------------------------------------
    def _background(self, cam: int) -> np.ndarray:
        with self._lock:
            if cam not in self._backgrounds:
                self._backgrounds[cam] = to_uint8(render_lab_background(self.cameras[cam]))
            return self._backgrounds[cam]

    def _rig_image(self, cam: int) -> np.ndarray:
        with self._lock:
            if cam not in self._rig_images:
                self._rig_images[cam] = to_uint8(render_rig(self.cameras[cam], self.rig))
            return self._rig_images[cam]

    def prepare(self, cam: int) -> None:
        """Render camera `cam`'s still part of the current scene (the room, or the rig) now, not in the first
        frame: a rendering process does it before it says it is ready, so its first frame comes as fast as the
        rest (rendering the room costs 0.4-0.5 s of CPU, some 30 frames' worth)."""
        if self.scene == "rig":
            self._rig_image(cam)
        else:
            self._background(cam)

    def render_radiance(self, cam: int, t_scene_s: float) -> np.ndarray:
        """The scene before the sensor: (H, W, 3) uint8 BGR."""
        if self.scene == "rig":
            return self._rig_image(cam).copy()
        image = self._background(cam).copy()
        camera = self.cameras[cam]
        theta = float(np.atleast_1d(self.theta_at(t_scene_s))[0])
        self._draw_body(image, camera, theta)
        ankle, cog = marker_positions(self.subject, np.array([theta]), midline_mm=self.midline_mm)
        noise = self.marker_noise_at(t_scene_s)
        ankle, cog = ankle + noise[0], cog + noise[1]
        t_rel = t_scene_s
        forward, lateral = _body_frame(self.subject)
        outward = {"ankle": -np.sign(self.midline_mm) * lateral, "cog": forward}
        for name, pos in (("ankle", ankle[0]), ("cog", cog[0])):
            if any(h.camera == cam and h.marker == name and h.t0_s <= t_rel < h.t1_s for h in self.faults.hidden):
                continue
            to_camera = camera.center_mm - pos
            if to_camera @ outward[name] < MARKER_HIDDEN_COS * np.linalg.norm(to_camera):
                continue  # on the far side of the body: hidden by it
            draw_sphere(image, camera, pos, MARKER_RADIUS_MM, MARKER_BGR)
        if self.faults.stray_green_mm is not None:
            draw_sphere(image, camera, np.asarray(self.faults.stray_green_mm, float), self.faults.stray_radius_mm,
                        MARKER_BGR * 0.95)
        return image

    def _draw_body(self, image: np.ndarray, camera: TrueCamera, theta: float) -> None:
        spec = self.subject
        forward, lateral = _body_frame(spec)
        up = np.array([0.0, 0.0, 1.0])
        ankle = np.asarray(spec.ankle_mm, float)
        # the marker is on the ankle that faces the cameras; the body's midline is 110 mm inwards
        mid = self.midline_mm
        H = 1000.0 * spec.h_m
        c, s = np.cos(theta), np.sin(theta)

        def body(f, l, z):  # body frame -> world, rotated about the ankle axis
            return ankle + (f * c + z * s) * forward + l * lateral + (-f * s + z * c) * up

        def floor(f, l, z):
            return ankle + f * forward + l * lateral + z * up

        parts = []  # (points, radius, colour)
        for leg in (-1.0, 1.0):
            lat = mid + leg * 95.0
            parts.append(((floor(-40, lat, -50), floor(170, lat, -60)), 45.0, (0.20, 0.20, 0.22)))  # shoe
            parts.append(((body(-20, lat, 0), body(-10, lat, 0.48 * H)), 58.0, (0.45, 0.30, 0.20)))  # shank
            parts.append(((body(-10, lat, 0.48 * H), body(-40, lat, 0.86 * H)), 75.0, (0.45, 0.30, 0.20)))
        parts.append(((body(-150, mid, 0.80 * H), body(-140, mid, 1.38 * H)), 150.0, (0.55, 0.35, 0.25)))  # trunk
        for arm in (-1.0, 1.0):
            lat = mid + arm * 215.0
            parts.append(((body(-140, lat, 1.38 * H), body(-120, lat, 0.88 * H)), 45.0, (0.55, 0.35, 0.25)))
        parts.append(((body(-130, mid, 1.48 * H), body(-130, mid, 1.50 * H)), 50.0, (0.55, 0.65, 0.80)))  # neck
        parts.append(((body(-120, mid, 1.62 * H), body(-120, mid, 1.66 * H)), 105.0, (0.55, 0.65, 0.80)))  # head
        draw_capsules(image, camera, np.array([ends for ends, _, _ in parts]), [r for _, r, _ in parts],
                      [colour for _, _, colour in parts])


class LabCameraBase(CameraSourceBase):
    """What the in-process and the process-rendered virtual cameras share: which camera of which lab, and
    the injectable failure (fail_after_frames: a CameraError instead of frame number fail_after_frames)."""

    def __init__(self, lab: VirtualLab, index: int, camera_id: int | None, fail_after_frames: int | None):
        if not 0 <= index < len(lab.cameras):
            raise CameraError(f"the virtual lab has {len(lab.cameras)} cameras; there is no camera {index}")
        self.lab = lab
        self.index = index
        self.camera_id = index if camera_id is None else camera_id
        self.fail_after_frames = fail_after_frames
        self.timing = lab.timing[index]
        self.info = None
        self._delivered = 0

    def _check_failure(self) -> None:
        self._require_open()
        if self.fail_after_frames is not None and self._delivered >= self.fail_after_frames:
            raise CameraError(f"camera {self.camera_id} ({self.info.name}) stopped delivering frames: check its "
                              "cable, then reconnect")


class VirtualLabCamera(LabCameraBase):
    """A CameraSource on the virtual lab: camera `index` of `lab`, delivering frames until duration_s of
    scene time (None = forever). realtime paces frames to the wall clock (the GUI); otherwise frames come
    as fast as they render, stamped with the simulated clock (tests, demo). decode=False is for a reader
    that keeps only the frames' JPEG bytes (record_trial): their images are then the sensor's before the
    JPEG, which saves a decode per frame."""

    def __init__(self, lab: VirtualLab, index: int, camera_id: int | None = None, *, realtime: bool = False,
                 duration_s: float | None = None, seed: int | None = None, fail_after_frames: int | None = None,
                 decode: bool = True, own_clock: bool = False):
        super().__init__(lab, index, camera_id, fail_after_frames)
        self.realtime = realtime
        self.own_clock = own_clock  # realtime: late frames are rendered still (see MAX_RENDER_LAG_S)
        self.decode = decode
        self.duration_s = duration_s
        self._seed = lab.seed * 1000 + 17 * index + 1 if seed is None else seed

    def open(self) -> CameraInfo:
        self._rng = np.random.default_rng(self._seed)
        self._sensor = Sensor(self.lab.sensor_model, self.lab.cameras[self.index].image_size, seed=self._seed)
        self._exposure = 0
        self._delivered = 0
        self.exposures_skipped = 0  # realtime: exposures lost because the reader fell behind
        self._t0_wall = self.lab.wall_origin() if self.realtime else time.monotonic()
        if self.realtime:  # join the scene clock where it is now
            self._exposure = max(0, int((time.monotonic() - self._t0_wall - self.timing.phase_s) * self.timing.fps) + 1)
        w, h = self.lab.cameras[self.index].image_size
        self.info = CameraInfo(name=f"virtual camera {self.index}", width=w, height=h, fps=self.timing.fps,
                               fourcc="MJPG", simulated=True, notes=("SIMULATED",))
        return self.info

    @property
    def scene_time_s(self) -> float:
        """The scene clock now (realtime) or at the next exposure (offline)."""
        if self.realtime:
            return time.monotonic() - self._t0_wall
        return self.timing.phase_s + self._exposure / self.timing.fps

    def read(self) -> Frame | None:
        self._check_failure()
        timing = self.timing
        while True:
            t_exp = timing.phase_s + self._exposure / timing.fps
            self._exposure += 1
            if self.duration_s is not None and t_exp > self.duration_s:
                return None
            if timing.drop_probability and self._rng.random() < timing.drop_probability:
                continue
            break
        jitter = abs(self._rng.normal(0.0, timing.jitter_s)) if timing.jitter_s else 0.0
        if self.realtime:
            due = self._t0_wall + t_exp + timing.latency_s + jitter
            wait = due - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            elif wait < -(MAX_RENDER_LAG_S if self.own_clock else BUFFERED_FRAMES / timing.fps):
                # the reader fell further behind than the driver's buffers hold: those frames are lost, as
                # with a real camera; carry on from now
                caught_up = int((time.monotonic() - self._t0_wall - timing.phase_s) * timing.fps) + 1
                self.exposures_skipped += max(0, caught_up - self._exposure)
                self._exposure = caught_up
                t_exp = timing.phase_s + (self._exposure - 1) / timing.fps
                due = self._t0_wall + t_exp + timing.latency_s + jitter
        image, encoded = self._sensor.expose(self.lab.render_radiance(self.index, t_exp), decode=self.decode)
        # a driver stamps the frame when it arrives, not when the program gets round to reading it
        t_capture = due if self.realtime else CLOCK_BASE_S + t_exp + timing.latency_s + jitter
        frame = Frame(self.camera_id, self._delivered, t_capture, image, encoded=encoded)
        self._delivered += 1
        return frame

    def exposure_time(self, t_capture_s: float) -> float:
        """Scene time of the exposure behind an offline timestamp (for ground truth in tests)."""
        return t_capture_s - CLOCK_BASE_S - self.timing.latency_s

    def close(self) -> None:
        self.info = None


@dataclass(frozen=True)
class LabTrialTruth:
    """What a recorded virtual trial really was."""

    truth: HoldReleaseTruth
    sway_deg: float
    hidden: tuple[Hidden, ...] = field(default=())

    def as_dict(self) -> dict:
        return {**self.truth.as_dict(), "sway_deg": self.sway_deg,
                "hidden": [h.__dict__ for h in self.hidden]}


def record_trial(lab: VirtualLab, out_dir, *, duration_s: float | None = None, names=("cam0.avi", "cam1.avi")
                 ) -> tuple[list, LabTrialTruth]:
    """Record the lab's subject trial to one MJPG video (with timestamp sidecar) per camera, the way the app
    records webcams. Returns (video paths, truth); truth.json is written beside them."""
    import json
    from pathlib import Path

    from core.capture.camera import VideoRecorder
    from core.jsonutil import jsonable

    out = Path(out_dir)
    duration = lab.subject.duration_s if duration_s is None else duration_s

    def record(k: int, name: str) -> Path:
        path = out / name
        with VirtualLabCamera(lab, k, duration_s=duration, decode=False) as cam, \
                VideoRecorder(path, fps=cam.timing.fps) as rec:
            while (frame := cam.read()) is not None:
                rec.write(frame)
        return path

    # each camera on its own thread (OpenCV's drawing and JPEG coding let go of the GIL): 1.6x on two cores;
    # every camera has its own random streams, so the videos are the same as one after the other
    with ThreadPoolExecutor(max_workers=len(lab.cameras)) as pool:
        paths = list(pool.map(record, range(len(lab.cameras)), names[:len(lab.cameras)]))
    truth = LabTrialTruth(truth=lab.truth, sway_deg=lab.subject.sway_deg, hidden=lab.faults.hidden)
    (out / "truth.json").write_text(json.dumps(jsonable(truth.as_dict()), indent=2), encoding="utf-8")
    return paths, truth
