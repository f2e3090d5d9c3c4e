"""The trial's state machine: one set of states for the session in hand and for every trial the study stores
(a stored trial is recording, interrupted, analysing, done or failed; idle and armed come before its row).

    idle -> armed -> recording -> analysing -> done
                  \\-> idle (disarm)   \\-> failed (the analysis gave no estimate)
    recording -> interrupted (a camera failed or the app stopped: every frame so far is kept; or the trial
                              was stopped to be repeated, its frames kept too)
    done | failed | interrupted -> idle (next trial)
    idle | done | failed | interrupted -> analysing (a stored trial analysed again)

core.study.trials drives it; the Qt adapter lives in app/.

An illegal transition raises SessionError, so a double click or a stray key can never skip a state.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from enum import Enum

from core.errors import SessionError


class State(str, Enum):
    IDLE = "idle"
    ARMED = "armed"
    RECORDING = "recording"
    ANALYSING = "analysing"
    DONE = "done"
    FAILED = "failed"
    INTERRUPTED = "interrupted"


TRANSITIONS = {
    State.IDLE: {State.ARMED, State.ANALYSING},
    State.ARMED: {State.RECORDING, State.IDLE},
    State.RECORDING: {State.ANALYSING, State.INTERRUPTED},
    State.ANALYSING: {State.DONE, State.FAILED},
    State.DONE: {State.IDLE, State.ANALYSING},
    State.FAILED: {State.IDLE, State.ANALYSING},
    State.INTERRUPTED: {State.IDLE, State.ANALYSING},
}

STORED_STATES = (State.RECORDING, State.INTERRUPTED, State.ANALYSING, State.DONE, State.FAILED)


@dataclass
class TrialSession:
    """What the controller knows about the trial in hand."""

    subject_id: str
    trial_number: int
    started_monotonic_s: float | None = None
    stopped_monotonic_s: float | None = None
    reason: str = ""
    history: list = field(default_factory=list)


class SessionController:
    """Drives one trial after another for the current subject. Listeners get (old, new, session)."""

    def __init__(self):
        self.state = State.IDLE
        self.session: TrialSession | None = None
        self._listeners = []

    def add_listener(self, fn) -> None:
        self._listeners.append(fn)

    def _go(self, new: State, reason: str = "") -> None:
        if new not in TRANSITIONS[self.state]:
            raise SessionError(f"cannot go from {self.state.value} to {new.value}")
        old, self.state = self.state, new
        if self.session is not None:
            self.session.history.append((time.monotonic(), new.value, reason))
            if reason:
                self.session.reason = reason
        for fn in list(self._listeners):
            fn(old, new, self.session)

    def arm(self, subject_id: str, trial_number: int) -> None:
        if not subject_id:
            raise SessionError("choose a subject before arming a trial")
        if self.state != State.IDLE:
            raise SessionError(f"cannot arm while {self.state.value}")
        self.session = TrialSession(subject_id=subject_id, trial_number=trial_number)
        self._go(State.ARMED)

    def disarm(self) -> None:
        self._go(State.IDLE)
        self.session = None

    def start_recording(self) -> None:
        self._go(State.RECORDING)
        self.session.started_monotonic_s = time.monotonic()

    def stop_recording(self) -> None:
        if self.state != State.RECORDING:  # analysing is also reached by re-analysis, never by a stop
            raise SessionError(f"cannot stop: nothing is recording ({self.state.value})")
        self.session.stopped_monotonic_s = time.monotonic()
        self._go(State.ANALYSING)

    def interrupt(self, reason: str) -> None:
        self.session.stopped_monotonic_s = time.monotonic()
        self._go(State.INTERRUPTED, reason)

    def stop_to_repeat(self, reason: str) -> None:
        """The experimenter stops a trial that will not be analysable, to repeat it: it ends interrupted (its
        frames kept) and is not analysed."""
        if self.state != State.RECORDING:
            raise SessionError(f"cannot stop to repeat: nothing is recording ({self.state.value})")
        self.interrupt(reason)

    def analysis_finished(self, ok: bool, reason: str = "") -> None:
        self._go(State.DONE if ok else State.FAILED, reason)

    def reanalyse(self, subject_id: str, trial_number: int) -> None:
        """A stored trial analysed again (an interrupted recording too: its frames were kept)."""
        if State.ANALYSING not in TRANSITIONS[self.state]:
            raise SessionError(f"cannot analyse while {self.state.value}")
        if self.session is None or self.state == State.IDLE:
            self.session = TrialSession(subject_id=subject_id, trial_number=trial_number)
        self._go(State.ANALYSING)

    def next_trial(self) -> None:
        self._go(State.IDLE)
        self.session = None
