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

What each state allows (`allows`, `Action`) is said here once: the window's buttons, the trial list, the report
and the trial service all ask it. The Space key's one policy (`SpaceKey`) is here too, with its own clock.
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


class Action(str, Enum):
    """What a clinician (or a command) may ask of a trial. For the trial in hand its state is the session's;
    for a stored trial it is the state the study keeps (never idle nor armed)."""

    ARM = "arm"  # start a new trial (the session is free)
    RECORD = "record"
    STOP = "stop"
    ACCEPT = "accept"  # review: only a trial with an estimate can be accepted
    REJECT = "reject"  # review: an analysed trial, with an estimate or without
    REANALYSE = "reanalyse"  # a stored trial's videos analysed again (the session in hand is free)
    EXPORT = "export"  # a report of the subject's trials written or printed
    CALIBRATE = "calibrate"  # the calibration wizard opened (it takes the live frames)
    SWITCH_STUDY = "switch study"  # another study opened in the app's place


_FREE = {Action.ARM, Action.REANALYSE, Action.EXPORT, Action.CALIBRATE, Action.SWITCH_STUDY}
ALLOWED: dict[State, frozenset[Action]] = {
    State.IDLE: frozenset(_FREE),
    State.ARMED: frozenset({Action.RECORD, Action.EXPORT}),
    State.RECORDING: frozenset({Action.STOP, Action.EXPORT}),
    State.ANALYSING: frozenset({Action.EXPORT}),  # the report reads the stored results, the trial listed as analysing
    State.DONE: frozenset(_FREE | {Action.ACCEPT, Action.REJECT}),
    State.FAILED: frozenset(_FREE | {Action.REJECT}),  # no estimate: rejected, never accepted
    State.INTERRUPTED: frozenset(_FREE),  # its frames are kept: analysed again, not reviewed as it is
}


def as_state(state) -> State | None:
    """A State from a State or the string the study stores; None for anything else (a row read from a study is
    untrusted: an unknown state allows nothing, it never raises in a table's refresh)."""
    if isinstance(state, State):
        return state
    try:
        return State(state)
    except ValueError:
        return None


def allows(state, action: Action) -> bool:
    """Whether a trial in `state` (a State or a stored trial's state string) allows `action`."""
    known = as_state(state)
    return known is not None and action in ALLOWED[known]


def analysed(state) -> bool:
    """The analysis of the trial ran to its end (done with an estimate, failed without one)."""
    return as_state(state) in (State.DONE, State.FAILED)


# The Space key: arm, record, stop.
SPACE_REPEAT_S = 0.4  # presses closer than this are one press (a held or bounced key)
MIN_SPACE_RECORDING_S = 2.0  # a stop by Space within this of the start is not taken (the Stop button is)


@dataclass(frozen=True)
class SpacePress:
    """What one press of Space asks for: action (None: nothing), and message, why nothing when there is one."""

    action: Action | None
    message: str = ""


class SpaceKey:
    """The one Space policy. From a free state it arms, from armed it records, from recording it stops; presses
    closer than repeat_s are one press, and a stop within min_recording_s of the start is not taken: a trial
    is never ended by the same burst of presses that started it. clock: monotonic seconds (injectable)."""

    def __init__(self, clock=time.monotonic, *, repeat_s: float = SPACE_REPEAT_S,
                 min_recording_s: float = MIN_SPACE_RECORDING_S):
        self.clock = clock
        self.repeat_s = repeat_s
        self.min_recording_s = min_recording_s
        self._last_s: float | None = None

    def press(self, state: State, recording_s: float = 0.0) -> SpacePress:
        """state: the session's; recording_s: how long the recording in hand has run."""
        now = self.clock()
        if self._last_s is not None and now - self._last_s < self.repeat_s:
            return SpacePress(None)
        self._last_s = now
        if allows(state, Action.STOP):
            if recording_s < self.min_recording_s:
                return SpacePress(None, f"recording: Space stops it after {self.min_recording_s:g} s (or press Stop)")
            return SpacePress(Action.STOP)
        for action in (Action.ARM, Action.RECORD):
            if allows(state, action):
                return SpacePress(action)
        return SpacePress(None)  # analysing: the window already says so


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
