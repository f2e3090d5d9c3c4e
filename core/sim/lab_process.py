"""A virtual lab camera rendered in its own process, as a webcam's frames come from its own hardware.

Rendering a frame of the virtual lab costs milliseconds of Python and numpy. Done on the capture thread, that
work would compete for the app's interpreter lock and count as the app's own processing; a real webcam costs
the app only a copy. So `ProcessLabCamera` runs a realtime `VirtualLabCamera` in a child process that writes
each frame (its image and the JPEG it was decoded from) into a ring of shared-memory slots when the frame is
due and then sends (slot sequence, stamp) over a pipe. The reader copies the slot out. Like a UVC driver it
holds BUFFERED_FRAMES frames: a reader that falls further behind loses the oldest, and counts them
(`frames_lost`). A slot overwritten while being read (the reader was preempted for a whole ring) is lost
too, never delivered torn.

The child's lab follows the parent's: set_scene and start_trial on the parent lab are forwarded.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections import deque
from multiprocessing import shared_memory

import numpy as np

from core.capture.camera import CameraInfo, Frame
from core.processes import children_ignore_interrupts, exit_with_parent, ignore_interrupts
from core.errors import CameraError
from core.sim.lab import BUFFERED_FRAMES, LabCameraBase, VirtualLab, VirtualLabCamera

RING_SLOTS = 16
START_TIMEOUT_S = 60.0  # the child imports numpy and OpenCV and renders the lab's background first
FRAME_TIMEOUT_S = 5.0
# the first frame after a scene change waits for the new scene's still part to be rendered (the rig: about
# 1.4 s of CPU, which at RENDER_NICENESS beside a busy app can take longer than FRAME_TIMEOUT_S)
SCENE_CHANGE_TIMEOUT_S = 60.0
# A webcam's frames cost the host no CPU; the simulated camera standing in for one must not take the CPU from
# the app it feeds, so its process yields to the app's threads (it still has most of a core to itself).
RENDER_NICENESS = 10


def _ring_bytes(w: int, h: int) -> int:
    return 16 * RING_SLOTS + 2 * RING_SLOTS * h * w * 3


def _ring_views(shm, w: int, h: int):
    """The ring's views: header (slots,) the sequence in each slot (-1 = being written), images (slots, h, w,
    3), jpeg_sizes (slots,) and jpegs (slots, h * w * 3) the frame's JPEG bytes (size 0 = none)."""
    header = np.ndarray((RING_SLOTS,), dtype=np.int64, buffer=shm.buf)
    jpeg_sizes = np.ndarray((RING_SLOTS,), dtype=np.int64, buffer=shm.buf, offset=8 * RING_SLOTS)
    images = np.ndarray((RING_SLOTS, h, w, 3), dtype=np.uint8, buffer=shm.buf, offset=16 * RING_SLOTS)
    jpegs = np.ndarray((RING_SLOTS, h * w * 3), dtype=np.uint8, buffer=shm.buf,
                       offset=16 * RING_SLOTS + RING_SLOTS * h * w * 3)
    return header, images, jpeg_sizes, jpegs


class _Replay:
    """A camera that costs its host nothing, as a webcam's hardware: `frames` frames rendered once, then
    delivered over and over on the camera's own clock (the scene repeats; the timing is real). For measuring
    the app's capture path apart from the simulator's rendering (benchmarks/bench_busy_machine.py)."""

    def __init__(self, camera: VirtualLabCamera, frames: int):
        self.camera = camera
        self.frames = [camera.read() for _ in range(frames)]
        self.fps = camera.timing.fps
        self.t0 = time.monotonic() + 0.1
        self.seq = 0
        self.exposures_skipped = 0

    def read(self) -> Frame:
        due = self.t0 + self.seq / self.fps + self.camera.timing.latency_s
        wait = due - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        frame = self.frames[self.seq % len(self.frames)]
        self.seq += 1
        return Frame(frame.camera_id, self.seq - 1, due, frame.image, encoded=frame.encoded)


def _serve(lab: VirtualLab, index: int, seed, max_frames, shm_name: str, frame_conn, command_conn,
           niceness: int = RENDER_NICENESS, replay_frames: int | None = None) -> None:
    """The child: render camera `index` in real time into the ring until told to stop or orphaned (or, with
    replay_frames, replay that many frames rendered first: `_Replay`)."""
    ignore_interrupts()
    if hasattr(os, "nice"):
        os.nice(niceness)
    shm = shared_memory.SharedMemory(name=shm_name)
    header = images = jpeg_sizes = jpegs = None
    try:
        camera = VirtualLabCamera(lab, index, realtime=True, seed=seed, own_clock=True)
        info = camera.open()
        lab.prepare(index)  # within the start timeout, so that the first frame is no slower than the next
        if replay_frames:  # rendered as fast as it can, once
            offline = VirtualLabCamera(lab, index, seed=seed)
            offline.open()
            camera = _Replay(offline, replay_frames)
        w, h = info.width, info.height
        header, images, jpeg_sizes, jpegs = _ring_views(shm, w, h)
        frame_conn.send(("ready", info))
        exit_with_parent(poll_s=0.5)  # the app died: do not render for nobody
        seq = 0
        while True:
            while command_conn.poll():
                name, args = command_conn.recv()
                if name == "stop":
                    return
                getattr(lab, name)(*args)
            if max_frames is not None and seq >= max_frames:
                frame_conn.send(("end",))
                return
            frame = camera.read()
            slot = seq % RING_SLOTS
            header[slot] = -1  # being written
            images[slot] = frame.image
            # the JPEG bytes too, as an MJPG webcam hands them over: the app's recorder stores them untouched
            encoded = frame.encoded if frame.encoded is not None and len(frame.encoded) <= jpegs.shape[1] else b""
            jpegs[slot, :len(encoded)] = np.frombuffer(encoded, np.uint8)
            jpeg_sizes[slot] = len(encoded)
            header[slot] = seq
            frame_conn.send(("frame", seq, frame.t_capture_s, camera.exposures_skipped, lab.scene))
            seq += 1
    except (BrokenPipeError, EOFError, ConnectionResetError):
        return  # the parent went away
    finally:
        del header, images, jpeg_sizes, jpegs  # views into the segment must go before it can close
        shm.close()


class ProcessLabCamera(LabCameraBase):
    """A CameraSource: camera `index` of `lab`, rendered in real time by a child process (see module doc).

    max_frames: end of stream (read() gives None) after that many frames; None = forever.
    frames_lost: frames the reader was too slow to take before the driver's buffer overflowed.
    simulator_skipped: exposures the rendering process itself did not render in time (the simulation's own
    shortfall, which a webcam's hardware does not have)."""

    def __init__(self, lab: VirtualLab, index: int, camera_id: int | None = None, *, seed: int | None = None,
                 max_frames: int | None = None, fail_after_frames: int | None = None,
                 niceness: int = RENDER_NICENESS, replay_frames: int | None = None):
        super().__init__(lab, index, camera_id, fail_after_frames)
        self.seed = seed
        self.niceness = niceness  # of the rendering process (benchmarks/bench_busy_machine.py compares them)
        self.replay_frames = replay_frames  # see _Replay
        self.max_frames = max_frames
        self.frames_lost = 0
        self.simulator_skipped = 0
        self._process = None
        self._shm = None
        self._awaited_scene = None  # a scene asked for whose first frame has not come yet

    def open(self) -> CameraInfo:
        if self.info is not None:
            return self.info
        w, h = self.lab.cameras[self.index].image_size
        self._shm = shared_memory.SharedMemory(create=True, size=_ring_bytes(w, h))
        self._header, self._images, self._jpeg_sizes, self._jpegs = _ring_views(self._shm, w, h)
        self._header[:] = -1
        ctx = mp.get_context("spawn")  # never fork a process that runs Qt threads
        self._frames, child_frames = ctx.Pipe(duplex=False)
        child_commands, self._commands = ctx.Pipe(duplex=False)
        self.lab.wall_origin()  # fix the shared scene clock before the lab is copied
        self._process = ctx.Process(target=_serve, name=f"virtual-camera-{self.index}", daemon=True,
                                    args=(self.lab, self.index, self.seed, self.max_frames, self._shm.name,
                                          child_frames, child_commands, self.niceness, self.replay_frames))
        with children_ignore_interrupts():
            self._process.start()
        child_frames.close()
        child_commands.close()
        self.lab.add_listener(self._forward)
        try:
            message = self._receive(START_TIMEOUT_S, "start")
        except CameraError:
            self.close()
            raise
        self.info = message[1]
        self._pending: deque = deque()
        self._ended = False
        self._delivered = 0
        self.frames_lost = 0
        self.simulator_skipped = 0
        return self.info

    def _forward(self, name: str, *args) -> None:
        if name == "set_scene":
            self._awaited_scene = args[0]
        try:
            self._commands.send((name, args))
        except (BrokenPipeError, OSError):
            pass  # the renderer is gone; the next read says so

    def _receive(self, timeout_s: float, what: str):
        if not self._frames.poll(timeout_s):
            alive = self._process is not None and self._process.is_alive()
            raise CameraError(f"virtual camera {self.camera_id} delivered no {what} frame within {timeout_s:.0f} s"
                              + ("" if alive else " (its rendering process ended)") + "; reconnect the cameras")
        try:
            return self._frames.recv()
        except (EOFError, OSError) as exc:
            raise CameraError(f"virtual camera {self.camera_id}: its rendering process ended; reconnect the "
                              "cameras") from exc

    def read(self) -> Frame | None:
        self._check_failure()
        while True:
            if not self._pending and not self._ended:
                waiting = self._awaited_scene is not None
                self._take(self._receive(SCENE_CHANGE_TIMEOUT_S if waiting else FRAME_TIMEOUT_S, "new"))
            while not self._ended and self._frames.poll(0):
                self._take(self._frames.recv())
            while len(self._pending) > BUFFERED_FRAMES:  # the driver's buffers overflowed: oldest lost
                self._pending.popleft()
                self.frames_lost += 1
            if not self._pending:
                return None  # end of stream
            _, seq, t_capture, self.simulator_skipped, _ = self._pending.popleft()
            slot = seq % RING_SLOTS
            image = self._images[slot].copy()
            size = int(self._jpeg_sizes[slot])
            encoded = self._jpegs[slot, :size].tobytes() if 0 < size <= self._jpegs.shape[1] else None
            if self._header[slot] == seq:
                break
            self.frames_lost += 1  # overwritten while we copied it: lost, never torn
        frame = Frame(self.camera_id, self._delivered, t_capture, image, encoded=encoded)
        self._delivered += 1
        return frame

    @property
    def lost_by_this_computer(self) -> int:
        """Frames lost to this computer's load: read too late (frames_lost) or not rendered in time
        (simulator_skipped: a webcam's hardware would have delivered them)."""
        return self.frames_lost + self.simulator_skipped

    @property
    def backlog(self) -> int:
        """Frames delivered and waiting to be read (at most BUFFERED_FRAMES; more are lost)."""
        return len(self._pending) if self.info is not None else 0

    def _take(self, message) -> None:
        if message[0] == "end":
            self._ended = True
        else:
            if message[4] == self._awaited_scene:
                self._awaited_scene = None
            self._pending.append(message)

    def close(self) -> None:
        self.lab.remove_listener(self._forward)
        if self._process is not None:
            self._forward("stop")
            deadline = time.monotonic() + 5.0
            while self._process.is_alive() and time.monotonic() < deadline:
                try:  # keep the frame pipe flowing, so that a child blocked on it sees the stop
                    if self._frames.poll(0.05):
                        self._frames.recv()
                except (EOFError, OSError):
                    break
            self._process.join(timeout=2.0)
            if self._process.is_alive():
                self._process.terminate()
                self._process.join(timeout=5.0)
            self._process = None
            self._frames.close()
            self._commands.close()
        if self._shm is not None:
            self._header = self._images = self._jpeg_sizes = self._jpegs = None
            self._shm.close()
            self._shm.unlink()
            self._shm = None
        self.info = None
