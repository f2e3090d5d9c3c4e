"""A second scene generator, written apart from core/sim (issue 37): nothing here imports core/sim, and the
pipeline never imports this. Its own pendulum (the nonlinear inverted pendulum, sin theta, integrated by a
fixed-step fourth-order Runge-Kutta at 2 kHz), its own subjects (50-110 kg, COG 0.85-1.15 m, k_s 150-450
N m/rad, zeta 0.2-1.3, any lean and sway direction), a hold that is not perfectly still (a small tremor), and a
push of the subject's own after the release in shapes beyond the release model's held-then-fading family:

    none; held_fading (the model's family: held d s, then fading); half_sine (a pulse rising and falling);
    ramp (a step that ramps down linearly); rise_fall (a torque that builds up over tens of ms, then fades);
    biphasic (a push and a smaller pull after it).

Two outputs of a scene:
- angle_record(scene, rng): markers in 3D (t_s (N,), ankle_mm (N, 3), cog_mm (N, 3)) with white noise at jittered
  30 Hz frame times, for core.analysis.trial.analyse_markers: many trials, fast.
- pixel_record(scene, rng): two cameras of its own (pinhole, 640x480, 2-3.5 m away, any side view), green
  sphere markers (each pixel's share of rays meeting the sphere) over a textured background with a leg between
  them, motion blur (sub-frame renders over the exposure), optical blur, Gaussian pixel noise, and MJPG
  compression through cv2.imencode / cv2.imdecode; returns (Calibration of the true cameras, [Frame lists]),
  which core.analysis.video_analysis.track_frames and analyse_tracks take as the app's videos.

    python tests/independent_scenes.py   # draws a few scenes and prints them
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

G_M_S2 = 9.80665
RATE_HZ = 30.0
PUSH_SHAPES = ("none", "held_fading", "half_sine", "ramp", "rise_fall", "biphasic")
ZETA_RANGE = (0.2, 1.3)
IMAGE_SIZE = (640, 480)


@dataclass(frozen=True)
class Scene:
    """One subject and trial. Angles in rad (positive: forward lean), times in s, torques in N m."""

    mass_kg: float
    h_m: float
    k_s: float
    zeta: float
    lean_rad: float
    hold_rad: float  # how far back of the lean the experimenter holds the subject
    t_release_s: float
    duration_s: float
    push: str
    push_nm: float
    push_s: float  # the push's main time scale (how long it is held or lasts)
    fade_s: float
    tremor_rad: float  # the hold's tremor (SD)
    direction_rad: float
    noise_mm: float  # the markers' 3D noise for angle records (SD per coordinate)
    seed: int

    @property
    def inertia_kgm2(self) -> float:
        return self.mass_kg * self.h_m ** 2

    @property
    def mgh(self) -> float:
        return self.mass_kg * G_M_S2 * self.h_m

    @property
    def b(self) -> float:
        return 2.0 * self.zeta * math.sqrt(self.inertia_kgm2 * self.k_s)

    @property
    def k(self) -> float:
        return self.k_s + self.mgh

    def truth(self) -> dict:
        return {"k": self.k, "k_s": self.k_s, "b": self.b, "zeta": self.zeta, "push": self.push}


def draw_scene(seed: int, *, zeta: float | None = None, push: str | None = None) -> Scene:
    """A scene from the seed; zeta and push fixed when given (push: one of PUSH_SHAPES), else drawn (a push in
    about two thirds of scenes)."""
    rng = np.random.default_rng([37, seed])
    mass, h = rng.uniform(50, 110), rng.uniform(0.85, 1.15)
    k_s = rng.uniform(150, 450)
    z = rng.uniform(*ZETA_RANGE) if zeta is None else float(zeta)
    shape = push if push is not None else ("none" if rng.random() < 1 / 3 else str(rng.choice(PUSH_SHAPES[1:])))
    push_nm = 0.0 if shape == "none" else rng.uniform(5, 35) * (1 if rng.random() < 0.85 else -1)
    return Scene(mass_kg=mass, h_m=h, k_s=k_s, zeta=z, lean_rad=rng.uniform(0.0, 0.03),
                 hold_rad=rng.uniform(0.05, 0.10), t_release_s=3.0 + rng.uniform(0, 1.2),
                 duration_s=11.0 + rng.uniform(0, 3), push=shape, push_nm=push_nm, push_s=rng.uniform(0.05, 0.3),
                 fade_s=rng.uniform(0.03, 0.4), tremor_rad=rng.uniform(0, 0.0004),
                 direction_rad=rng.uniform(0, 2 * math.pi), noise_mm=rng.uniform(0.3, 2.5), seed=seed)


def push_torque(scene: Scene, s: float) -> float:
    """The subject's own torque (N m) at s s after the release (0 before it)."""
    if s < 0 or scene.push == "none":
        return 0.0
    a, d, f = scene.push_nm, scene.push_s, scene.fade_s
    if scene.push == "held_fading":
        return a if s < d else a * math.exp(-(s - d) / f)
    if scene.push == "half_sine":
        return a * math.sin(math.pi * s / (2 * d)) if s < 2 * d else 0.0
    if scene.push == "ramp":
        return a if s < d else a * max(0.0, 1.0 - (s - d) / (3 * f))
    if scene.push == "rise_fall":  # an alpha function peaking at d
        return a * (s / d) * math.exp(1.0 - s / d)
    if scene.push == "biphasic":
        return a if s < d else (-0.4 * a if s < 2 * d else -0.4 * a * math.exp(-(s - 2 * d) / f))
    raise ValueError(f"unknown push {scene.push!r}")


def simulate(scene: Scene, step_s: float = 5e-4) -> tuple[np.ndarray, np.ndarray]:
    """(t (M,), theta (M,)) at step_s over the whole trial: quiet stance at the lean, a smooth push back to the
    hold over 1 s, the hold (with tremor), then from the release the nonlinear pendulum
    I theta'' = -b theta' - k (theta - theta_ref) + m g h sin theta + u(t), by RK4."""
    rng = np.random.default_rng([3700, scene.seed])
    inertia, k, mgh, b = scene.inertia_kgm2, scene.k, scene.mgh, scene.b
    theta_ref = scene.lean_rad - mgh * math.sin(scene.lean_rad) / k  # the lean is the equilibrium
    t = np.arange(0.0, scene.duration_s, step_s)
    theta = np.empty_like(t)
    before = t < scene.t_release_s
    s = np.clip((t[before] - 1.0) / 1.0, 0, 1)
    held = scene.lean_rad - scene.hold_rad * s * s * (3 - 2 * s)
    # tremor: smooth noise (a 4 Hz first-order filter of white noise) while held, zero at the release
    tremor = np.zeros(before.sum())
    alpha = math.exp(-step_s * 2 * math.pi * 4)
    e = rng.normal(0, scene.tremor_rad * math.sqrt(1 - alpha * alpha), tremor.size)
    for i in range(1, tremor.size):
        tremor[i] = alpha * tremor[i - 1] + e[i]
    tremor *= np.clip((t[before] - 2.0), 0, 1)
    theta[before] = held + tremor
    x = np.array([theta[before][-1] if before.any() else scene.lean_rad - scene.hold_rad, 0.0])
    t0 = scene.t_release_s

    def accel(tt, th, om):
        return (-b * om - k * (th - theta_ref) + mgh * math.sin(th) + push_torque(scene, tt - t0)) / inertia

    idx = np.flatnonzero(~before)
    tt = t0
    for i in idx:  # RK4 from the release, one step to each sample
        h = t[i] - tt
        th, om = x
        k1 = (om, accel(tt, th, om))
        k2 = (om + 0.5 * h * k1[1], accel(tt + 0.5 * h, th + 0.5 * h * k1[0], om + 0.5 * h * k1[1]))
        k3 = (om + 0.5 * h * k2[1], accel(tt + 0.5 * h, th + 0.5 * h * k2[0], om + 0.5 * h * k2[1]))
        k4 = (om + h * k3[1], accel(tt + h, th + h * k3[0], om + h * k3[1]))
        x = np.array([th + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]),
                      om + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])])
        tt = t[i]
        theta[i] = x[0]
    return t, theta


def _frame_times(scene: Scene, rng, offset_s: float = 0.0) -> np.ndarray:
    n = int((scene.duration_s - 0.1) * RATE_HZ)
    return offset_s + np.arange(n) / RATE_HZ + rng.normal(0, 0.002, n) + 0.02


def _ankle_and_axis(scene: Scene, rng) -> tuple[np.ndarray, np.ndarray]:
    fwd = np.array([math.cos(scene.direction_rad), math.sin(scene.direction_rad), 0.0])
    return np.array([rng.uniform(-150, 150), rng.uniform(-150, 150), 80.0]), fwd


def markers_at(scene: Scene, t_s: np.ndarray, sim: tuple, ankle: np.ndarray, fwd: np.ndarray) -> np.ndarray:
    """(N, 3) mm: the COG marker at t_s, from the simulated angle (linear between its 0.5 ms steps)."""
    theta = np.interp(t_s, *sim)
    return ankle + scene.h_m * 1000.0 * (np.sin(theta)[:, None] * fwd + np.cos(theta)[:, None] * [0.0, 0.0, 1.0])


def angle_record(scene: Scene):
    """(t_s (N,), ankle_mm (N, 3), cog_mm (N, 3), mass_kg, truth dict): 3D markers with white noise."""
    rng = np.random.default_rng([3701, scene.seed])
    sim = simulate(scene)
    t = np.sort(_frame_times(scene, rng))
    ankle, fwd = _ankle_and_axis(scene, rng)
    cog = markers_at(scene, t, sim, ankle, fwd) + rng.normal(0, scene.noise_mm, (len(t), 3))
    ankle_track = np.tile(ankle, (len(t), 1)) + rng.normal(0, 0.3, (len(t), 3))
    return t, ankle_track, cog, scene.mass_kg, scene.truth()


# --- pixels -------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Pinhole:
    """A camera: K (3, 3), R (3, 3) world to camera, centre (3,) mm; P = K [R | -R C] (3, 4)."""

    K: np.ndarray
    R: np.ndarray
    centre_mm: np.ndarray

    @property
    def P(self) -> np.ndarray:
        P = self.K @ np.hstack([self.R, -self.R @ self.centre_mm[:, None]])
        return P / P[2, 3]

    def project(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) mm -> (N, 2) px and (N,) depth mm."""
        cam = (np.asarray(X, float) - self.centre_mm) @ self.R.T
        uv = cam @ self.K.T
        return uv[:, :2] / uv[:, 2:3], cam[:, 2]


def look_at(centre: np.ndarray, target: np.ndarray, focal_px: float) -> Pinhole:
    z = target - centre
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    K = np.array([[focal_px, 0, IMAGE_SIZE[0] / 2 - 0.5], [0, focal_px, IMAGE_SIZE[1] / 2 - 0.5], [0, 0, 1]])
    return Pinhole(K=K, R=np.vstack([x, y, z]), centre_mm=np.asarray(centre, float))


def cameras_for(scene: Scene, rng, ankle: np.ndarray) -> list[Pinhole]:
    """Two cameras 2-3.5 m from the subject, 0.8-1.3 m high, each 35-90 degrees off the line of sway (a side
    view; never end-on), on the same or opposite sides."""
    target = ankle + [0.0, 0.0, 0.5 * scene.h_m * 1000.0]
    cams, azimuths = [], []
    while len(cams) < 2:
        alpha = math.radians(rng.uniform(35, 90))
        az = scene.direction_rad + rng.choice([0.0, math.pi]) + rng.choice([-1.0, 1.0]) * alpha
        if any(abs(math.remainder(az - other, 2 * math.pi)) < math.radians(30) for other in azimuths):
            continue  # the two cameras at least 30 degrees apart, as a stereo pair needs
        azimuths.append(az)
        dist = rng.uniform(2000, 3500)
        centre = ankle + [dist * math.cos(az), dist * math.sin(az), rng.uniform(800, 1300) - 80.0]
        cams.append(look_at(centre, target, rng.uniform(520, 760)))
    return cams


def _background(rng) -> np.ndarray:
    h, w = IMAGE_SIZE[1], IMAGE_SIZE[0]
    base = np.array([rng.uniform(0.5, 0.8), rng.uniform(0.5, 0.75), rng.uniform(0.5, 0.8)])  # greyish, not green
    base[1] = min(base[1], base[0], base[2])  # never greener than it is red or blue
    texture = cv2.GaussianBlur(rng.normal(0, 0.05, (h, w)).astype(np.float32), (0, 0), 3)
    ramp = np.linspace(-0.08, 0.08, h, dtype=np.float32)[:, None]
    return np.clip(base[None, None, :] + (texture + ramp)[..., None], 0, 1).astype(np.float32)


MARKER_BGR = (0.2, 0.85, 0.3)
LEG_BGR = (0.25, 0.2, 0.45)
SUBFRAMES = 4


SPHERE_SAMPLES = 8  # per pixel side where a sphere's outline crosses the pixel


def sphere_coverage(cam: Pinhole, centre_mm: np.ndarray, radius_mm: float, x0: int, y0: int, w: int, h: int,
                    samples: int = SPHERE_SAMPLES) -> np.ndarray:
    """(h, w) the share of each pixel of the region whose top-left pixel is (x0, y0) that sees the sphere: the rays
    through the pixel that meet it, from samples x samples rays on a grid where its outline crosses the pixel (its
    four corners disagree), one ray elsewhere. This is the sphere's true image (an ellipse off the axis) at its
    true place: cv2.circle's anti-aliased disc put its own centroid up to 0.25 px (RMS 0.1 px at a radius of
    3.5-7 px) from the centre it was given, varying with the sub-pixel position, and its area 10-25 % too large."""
    c = cam.R @ (np.asarray(centre_mm, float) - cam.centre_mm)  # the centre in camera coordinates, mm
    reach2 = c @ c - radius_mm ** 2
    fx, fy, px, py = cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]

    def sees(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Whether the rays through pixel positions u, v (broadcast) meet the sphere."""
        dx, dy = (u - px) / fx, (v - py) / fy
        along = dx * c[0] + dy * c[1] + c[2]
        return (along > 0) & (along * along >= (dx * dx + dy * dy + 1.0) * reach2)

    corners = sees(x0 - 0.5 + np.arange(w + 1)[None, :], y0 - 0.5 + np.arange(h + 1)[:, None]).astype(np.int8)
    count = corners[:-1, :-1] + corners[1:, :-1] + corners[:-1, 1:] + corners[1:, 1:]
    alpha = (count == 4).astype(np.float32)
    rows, cols = np.nonzero((count > 0) & (count < 4))
    if rows.size:
        offsets = (np.arange(samples) + 0.5) / samples - 0.5
        u = (x0 + cols)[:, None, None] + offsets[None, None, :]
        v = (y0 + rows)[:, None, None] + offsets[None, :, None]
        alpha[rows, cols] = sees(u, v).mean(axis=(1, 2))
    return alpha


def _draw(image: np.ndarray, cam: Pinhole, ankle: np.ndarray, cog: np.ndarray, radius_mm: float, gain: float,
          offset: np.ndarray, leg_bgr: tuple = LEG_BGR) -> None:
    """The leg (anti-aliased at 1/16 px, cv2's fixed-point shift) and over it both marker spheres
    (sphere_coverage), into image: a region of the frame whose top-left pixel is offset (2,); colours (0-1)
    scaled by gain."""
    (a, c), depth = cam.project(np.vstack([ankle, cog]))
    shift = 4
    scale = 1 << shift
    cv2.line(image, tuple(int(round(v * scale)) for v in a - offset), tuple(int(round(v * scale)) for v in c - offset),
             tuple(gain * v for v in leg_bgr), max(2, int(cam.K[0, 0] * 60 / depth[1])), cv2.LINE_AA, shift)
    colour = gain * np.array(MARKER_BGR, np.float32)
    for centre, p, d in ((ankle, a, depth[0]), (cog, c, depth[1])):
        reach = cam.K[0, 0] * radius_mm / d + 3  # px around the projected centre; the ellipse is barely larger
        x0, y0 = (np.floor(p - reach).astype(int) - offset.astype(int)).clip(0)
        x1, y1 = np.minimum(np.ceil(p + reach).astype(int) - offset.astype(int) + 1, image.shape[1::-1])
        if x1 <= x0 or y1 <= y0:
            continue
        alpha = sphere_coverage(cam, centre, radius_mm, x0 + int(offset[0]), y0 + int(offset[1]), x1 - x0, y1 - y0)
        region = image[y0:y1, x0:x1]
        region += alpha[..., None] * (colour - region)


def pixel_record(scene: Scene):
    """(Calibration of the two true cameras, [frames of camera 0, frames of camera 1], mass_kg, truth): each
    frame a core.capture.camera.Frame whose image went through blur, noise and MJPG."""
    from core.capture.camera import Frame
    from core.geometry.calibration_io import Calibration
    from core.geometry.dlt import DltCamera

    rng = np.random.default_rng([3702, scene.seed])
    sim = simulate(scene)
    ankle, fwd = _ankle_and_axis(scene, rng)
    cams = cameras_for(scene, rng, ankle)
    radius_mm = rng.uniform(15, 25)
    exposure_s = rng.uniform(0.008, 0.03)
    blur_px = rng.uniform(0.4, 1.2)
    noise_dn = rng.uniform(1.5, 5.0)
    quality = int(rng.integers(60, 92))
    streams = []
    pad = 32
    for k, cam in enumerate(cams):
        times = np.sort(_frame_times(scene, rng, offset_s=rng.uniform(0, 1 / RATE_HZ)))
        background = _background(rng) * 255.0
        blurred = cv2.GaussianBlur(background, (0, 0), blur_px)
        # pixel noise: white, drawn per frame from a bank at a random offset (drawing 0.9 M normals a frame
        # would take most of the generator's time)
        bank = rng.normal(0, noise_dn, (16, IMAGE_SIZE[1] + pad, IMAGE_SIZE[0] + pad, 3)).astype(np.float32)
        frames = []
        for i, t in enumerate(times):
            sub_t = t - exposure_s + exposure_s * (np.arange(SUBFRAMES) + 0.5) / SUBFRAMES
            cogs = markers_at(scene, sub_t, sim, ankle, fwd)
            # the region the subject's markers and leg cover in this exposure, drawn on its own and blurred
            uv, depth = cam.project(np.vstack([ankle[None], cogs]))
            margin = cam.K[0, 0] * (radius_mm + 80.0) / depth.min() + 4 * blur_px + 4
            x0, y0 = np.maximum(np.floor(uv.min(axis=0) - margin).astype(int), 0)
            x1, y1 = np.minimum(np.ceil(uv.max(axis=0) + margin).astype(int), IMAGE_SIZE)
            image = blurred.copy()
            if x1 > x0 and y1 > y0:
                offset = np.array([x0, y0], float)
                acc = np.zeros((y1 - y0, x1 - x0, 3), np.float32)
                for cog in cogs:
                    patch = background[y0:y1, x0:x1].copy()
                    _draw(patch, cam, ankle, cog, radius_mm, 255.0, offset)
                    acc += patch
                acc = cv2.GaussianBlur(acc / SUBFRAMES, (0, 0), blur_px)
                edge = int(np.ceil(3 * blur_px))  # the patch's own border blurred against nothing: keep the rest's
                inner = (slice(edge, max(edge, acc.shape[0] - edge)), slice(edge, max(edge, acc.shape[1] - edge)))
                image[y0:y1, x0:x1][inner] = acc[inner]
            dy, dx = rng.integers(0, pad, 2)
            image += bank[i % len(bank), dy:dy + IMAGE_SIZE[1], dx:dx + IMAGE_SIZE[0]]
            raw = np.clip(image, 0, 255).astype(np.uint8)
            ok, jpeg = cv2.imencode(".jpg", raw, [cv2.IMWRITE_JPEG_QUALITY, quality])
            if not ok:
                raise RuntimeError(f"cv2.imencode refused frame {i} of camera {k}")
            frames.append(Frame(camera_id=k, index=i, t_capture_s=float(t), image=cv2.imdecode(jpeg, cv2.IMREAD_COLOR)))
        streams.append(frames)
    cal = Calibration(cameras=[DltCamera(dlt=c.P.reshape(-1)[:11], image_size=IMAGE_SIZE) for c in cams],
                      source="independent scene generator (tests/independent_scenes.py)")
    return cal, streams, scene.mass_kg, {**scene.truth(), "jpeg_quality": quality, "noise_dn": noise_dn}


if __name__ == "__main__":
    for seed in range(5):
        print(draw_scene(seed))
