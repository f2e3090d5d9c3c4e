"""Pairing two unsynchronised camera streams by timestamp, and the report of skew and drops.

Webcams are not genlocked: each exposes on its own clock. Frames are paired when their capture times are
within max_skew_s (default: half a frame period); a frame with no partner is unpaired. A drop is a gap in a
stream's timestamps longer than 1.5 frame periods (or a gap in the frame index, when the source counts).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from core.errors import InputError


@dataclass(frozen=True)
class StreamStats:
    """One camera's stream: frames, estimated drops, median period and frame rate, jitter (SD of the period,
    s), and its real frame rate over the whole recording (the slope of time on frame index, lost frames
    counted: a camera's crystal is not the nominal 30 fps)."""

    frames: int
    drops: int
    period_s: float
    fps: float
    jitter_s: float
    real_fps: float = float("nan")

    def as_dict(self) -> dict:
        return {"frames": self.frames, "drops": self.drops, "period_s": self.period_s, "fps": self.fps,
                "jitter_s": self.jitter_s, "real_fps": self.real_fps}


@dataclass(frozen=True)
class Pairing:
    """pairs: (P, 2) int indices into stream 0 and 1; skew_s: (P,) t1 - t0; unpaired: per stream count."""

    pairs: np.ndarray
    skew_s: np.ndarray
    unpaired: tuple[int, int]
    streams: tuple[StreamStats, StreamStats]
    max_skew_s: float

    @property
    def drift_ms_per_min(self) -> float:
        """How far camera 1's frames run ahead of camera 0's per minute of recording (ms), from their real
        frame rates: two webcams never keep exactly the same rate, so the pairs' skew saws through a frame
        period and back at this rate."""
        f0, f1 = self.streams[0].real_fps, self.streams[1].real_fps
        if not (np.isfinite(f0) and np.isfinite(f1) and f0 > 0 and f1 > 0):
            return float("nan")
        return float((f1 / f0 - 1.0) * 60_000.0)

    def as_dict(self) -> dict:
        s = self.skew_s
        return {"pairs": int(len(self.pairs)), "unpaired": list(self.unpaired), "max_skew_s": self.max_skew_s,
                "drift_ms_per_min": self.drift_ms_per_min,
                "skew_median_s": float(np.median(s)) if s.size else None,
                "skew_max_abs_s": float(np.max(np.abs(s))) if s.size else None,
                "cameras": [st.as_dict() for st in self.streams]}


def stream_stats(t_s: np.ndarray, index: np.ndarray | None = None) -> StreamStats:
    t = np.asarray(t_s, float)
    if t.size < 2:
        return StreamStats(frames=int(t.size), drops=0, period_s=float("nan"), fps=float("nan"),
                           jitter_s=float("nan"))
    dt = np.diff(t)
    period = float(np.median(dt))
    drops = int(np.sum(np.maximum(np.round(dt / period) - 1, 0))) if period > 0 else 0
    if index is not None and len(index) == len(t):
        drops = max(drops, int(np.sum(np.maximum(np.diff(np.asarray(index)) - 1, 0))))
    regular = dt[dt < 1.5 * period]
    # each frame's number in the camera's own count: a gap of whole periods counts its lost frames, and so does a
    # skip in the frame index (a source that numbers only what it delivered shows its losses in time alone)
    steps = np.maximum(np.round(dt / period), 1.0) if period > 0 else np.ones_like(dt)
    if index is not None and len(index) == len(t):
        steps = np.maximum(steps, np.diff(np.asarray(index, float)))
    slope = float(np.polyfit(np.concatenate([[0.0], np.cumsum(steps)]), t, 1)[0])
    return StreamStats(frames=int(t.size), drops=drops, period_s=period, fps=1.0 / period if period > 0 else 0.0,
                       jitter_s=float(np.std(regular)) if regular.size > 1 else 0.0,
                       real_fps=1.0 / slope if slope > 0 else float("nan"))


def pair_streams(t0_s, t1_s, *, max_skew_s: float | None = None, index0=None, index1=None) -> Pairing:
    """Pair frames of two streams (timestamps (N0,), (N1,), increasing) one-to-one by nearest time."""
    t0, t1 = np.asarray(t0_s, float), np.asarray(t1_s, float)
    for name, t in (("camera 0", t0), ("camera 1", t1)):
        if t.ndim != 1 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise InputError(f"{name}: timestamps must be finite and strictly increasing")
    s0, s1 = stream_stats(t0, index0), stream_stats(t1, index1)
    if max_skew_s is None:
        periods = [p for p in (s0.period_s, s1.period_s) if np.isfinite(p)]
        max_skew_s = 0.5 * min(periods) if periods else 0.02
    if t0.size == 0 or t1.size == 0:
        return Pairing(np.zeros((0, 2), int), np.zeros(0), (t0.size, t1.size), (s0, s1), max_skew_s)
    j = np.clip(np.searchsorted(t1, t0), 1, len(t1) - 1) if len(t1) > 1 else np.zeros(len(t0), int)
    if len(t1) > 1:
        j = np.where(np.abs(t1[j - 1] - t0) <= np.abs(t1[j] - t0), j - 1, j)
    skew = t1[j] - t0
    ok = np.abs(skew) <= max_skew_s
    # one-to-one: where two frames of stream 0 claim one of stream 1, keep the closer
    pairs = []
    best: dict[int, int] = {}
    for i in np.flatnonzero(ok):
        jj = int(j[i])
        if jj not in best or abs(skew[i]) < abs(skew[best[jj]]):
            best[jj] = int(i)
    for jj, i in sorted(best.items(), key=lambda kv: kv[1]):
        pairs.append((i, jj))
    pairs_arr = np.array(pairs, int).reshape(-1, 2)
    skews = t1[pairs_arr[:, 1]] - t0[pairs_arr[:, 0]] if len(pairs_arr) else np.zeros(0)
    return Pairing(pairs=pairs_arr, skew_s=skews, unpaired=(int(t0.size - len(pairs_arr)),
                                                            int(t1.size - len(pairs_arr))),
                   streams=(s0, s1), max_skew_s=float(max_skew_s))


class LivePairer:
    """Incremental pairing for live capture: push frames from either camera, get (frame0, frame1) pairs.

    Keeps a short buffer per camera; a frame older than the newest partner by more than max_skew_s can no
    longer be paired and is counted as unpaired."""

    def __init__(self, max_skew_s: float = 1.0 / 60.0, buffer: int = 8):
        self.max_skew_s = max_skew_s
        self._buf = (deque(maxlen=buffer), deque(maxlen=buffer))
        self.unpaired = [0, 0]
        self.paired = 0
        self.last_skew_s = float("nan")

    def push(self, camera_slot: int, item, t_s: float) -> list[tuple]:
        """camera_slot: 0 or 1; item: anything (a Frame, detections); t_s: its capture time."""
        buf = self._buf[camera_slot]
        if len(buf) == buf.maxlen:
            self.unpaired[camera_slot] += 1
        buf.append((t_s, item))
        out = []
        a, b = self._buf
        while a and b:
            ta, tb = a[0][0], b[0][0]
            if abs(tb - ta) <= self.max_skew_s:
                # take the best partner: the next frame of the later stream may be closer still
                if len(a) > 1 and abs(a[1][0] - tb) < abs(tb - ta):
                    a.popleft()
                    self.unpaired[0] += 1
                    continue
                if len(b) > 1 and abs(b[1][0] - ta) < abs(tb - ta):
                    b.popleft()
                    self.unpaired[1] += 1
                    continue
                (ta, ia), (tb, ib) = a.popleft(), b.popleft()
                self.paired += 1
                self.last_skew_s = tb - ta
                out.append((ia, ib))
            elif ta < tb:
                a.popleft()
                self.unpaired[0] += 1
            else:
                b.popleft()
                self.unpaired[1] += 1
        return out
