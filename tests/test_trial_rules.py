"""The rules of a trial, in core: what each state allows (the window's buttons, the trial list, the report and
the trial service ask it), and the Space key's one policy, on a fake clock."""

import ast
import re
from pathlib import Path

import pytest

from core.study.session import ALLOWED, Action, SpaceKey, State, allows, analysed, as_state
from fake_capture import FakeClock as SteppedClock  # monotonic seconds that move when the test says

REPO = Path(__file__).resolve().parents[1]


def test_each_state_allows_what_the_clinic_does_and_nothing_else():
    free = {Action.ARM, Action.REANALYSE, Action.EXPORT, Action.CALIBRATE, Action.SWITCH_STUDY}
    assert set(ALLOWED) == set(State)
    assert ALLOWED[State.IDLE] == free
    assert ALLOWED[State.ARMED] == {Action.RECORD, Action.EXPORT}  # no second arm, no switch mid-trial
    assert ALLOWED[State.RECORDING] == {Action.STOP, Action.EXPORT}
    assert ALLOWED[State.ANALYSING] == {Action.EXPORT}
    assert ALLOWED[State.DONE] == free | {Action.ACCEPT, Action.REJECT}
    assert ALLOWED[State.FAILED] == free | {Action.REJECT}  # without an estimate: never accepted
    assert ALLOWED[State.INTERRUPTED] == free  # analysed again from its kept frames, not reviewed as it is


def test_a_stored_trials_state_string_is_asked_as_the_state_and_an_unknown_one_allows_nothing():
    assert allows("done", Action.ACCEPT) and allows("failed", Action.REJECT) and not allows("failed", Action.ACCEPT)
    assert allows("interrupted", Action.REANALYSE) and not allows("recording", Action.REANALYSE)
    for hostile in ("DONE", "", "done; DROP TABLE trials", None, 3):  # a study's rows are untrusted
        assert as_state(hostile) is None and not any(allows(hostile, a) for a in Action)
    assert analysed("done") and analysed(State.FAILED) and not analysed("interrupted") and not analysed("x")


def test_space_arms_records_and_stops_with_one_press_each():
    clock = SteppedClock()
    space = SpaceKey(clock)
    assert space.press(State.IDLE).action == Action.ARM
    clock.advance(0.5)
    assert space.press(State.ARMED).action == Action.RECORD
    clock.advance(2.5)
    assert space.press(State.RECORDING, recording_s=2.5).action == Action.STOP
    clock.advance(0.5)
    assert space.press(State.ANALYSING).action is None  # busy: the window already says so
    for finished in (State.DONE, State.FAILED, State.INTERRUPTED):  # the next trial armed from a finished one
        clock.advance(1.0)
        assert space.press(finished).action == Action.ARM


def test_presses_closer_than_the_repeat_time_are_one_press():
    clock = SteppedClock()
    space = SpaceKey(clock, repeat_s=0.4)
    assert space.press(State.IDLE).action == Action.ARM
    for _ in range(3):  # a bounced or held key: 0.13 s apart, all within 0.4 s of the press taken
        clock.advance(0.13)
        assert space.press(State.ARMED).action is None
    clock.advance(0.13)  # 0.52 s after the press taken
    assert space.press(State.ARMED).action == Action.RECORD


def test_a_burst_of_presses_never_stops_the_recording_it_started():
    """Eight presses 0.15 s apart (issue 11, bug 7): one arm, one record, and no stop within the minimum
    recording, which says why and names the Stop button."""
    clock = SteppedClock()
    space = SpaceKey(clock, repeat_s=0.4, min_recording_s=2.0)
    state, started_s, actions, messages = State.IDLE, None, [], []
    for _ in range(8):
        press = space.press(state, 0.0 if started_s is None else clock() - started_s)
        if press.action is not None:
            actions.append(press.action)
        if press.message:
            messages.append(press.message)
        if press.action == Action.ARM:
            state = State.ARMED
        elif press.action == Action.RECORD:
            state, started_s = State.RECORDING, clock()
        clock.advance(0.15)
    assert actions == [Action.ARM, Action.RECORD] and state == State.RECORDING
    assert messages == ["recording: Space stops it after 2 s (or press Stop)"]
    clock.advance(2.0)
    assert space.press(State.RECORDING, clock() - started_s).action == Action.STOP


def test_the_trial_service_presses_space_on_its_own_clock(tmp_path):
    from core.study.store import Study
    from core.study.trials import TrialService

    clock = SteppedClock()
    with Study(tmp_path / "s") as study:
        service = TrialService(study, clock=clock)
        assert service.press_space().action == Action.ARM
        assert service.press_space().action is None  # the same instant: one press
        clock.advance(0.5)  # past the repeat time (0.4 s)
        assert service.press_space().action == Action.ARM  # still idle: the caller did not arm
        assert not hasattr(service, "toggle")  # the second Space policy is gone


STATE_WORDS = {s.value for s in State}


def _state_literals_compared(path: Path) -> list[str]:
    """Comparisons (==, !=, in, not in) of a state's name as a string literal, in one source file."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Compare):
            for part in [node.left, *node.comparators]:
                values = part.elts if isinstance(part, (ast.Tuple, ast.List, ast.Set)) else [part]
                found += [f"{path.name}:{node.lineno}: {v.value!r}" for v in values
                          if isinstance(v, ast.Constant) and v.value in STATE_WORDS]
    return found


@pytest.mark.parametrize("folder", ["app", "core/study"])
def test_no_state_rule_is_written_outside_the_state_machine(folder):
    """Every caller asks core.study.session; none compares a state's name itself (issue 33, item 2)."""
    files = [p for p in (REPO / folder).glob("*.py") if p.name != "session.py"]
    assert files
    found = [hit for p in files for hit in _state_literals_compared(p)]
    assert not found, found


def test_the_literal_check_finds_a_state_compared_as_a_string(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("def f(t):\n    return t.state in ('done', 'failed') or t.state == 'armed'\n")
    assert [re.sub(r".*: ", "", h) for h in _state_literals_compared(bad)] == ["'done'", "'failed'", "'armed'"]


class FakeLab:
    """What the simulated experimenter asks of the virtual lab, noted."""

    def __init__(self):
        self.calls = []

    def prepare_trial(self):
        self.calls.append("prepare")

    def scene_now(self):
        return 5.0

    def start_trial(self, origin):
        self.calls.append(("start", origin))

    def wall_origin(self):
        return 1000.0


def test_the_simulated_experimenter_reacts_to_the_trial_services_events(tmp_path):
    """At Arm the next subject is simulated; at Record the push begins lead_s later and the recording's first
    frame is taken then (core.sim.experimenter; the window no longer drives the lab)."""
    from core.geometry.calibration_io import Calibration
    from core.sim.experimenter import SimulatedExperimenter
    from core.sim.virtual_lab import paper_cameras
    from core.study.store import Study
    from core.study.trials import TrialService

    with Study(tmp_path / "s") as study:
        study.add_subject("S01", 75.0, 1.75)
        study.add_calibration(Calibration(cameras=[c.as_dlt_camera() for c in paper_cameras()]))
        service = TrialService(study, simulated=True)
        lab = FakeLab()
        SimulatedExperimenter(lab, service, lead_s=0.1)
        service.arm("S01")
        assert lab.calls == ["prepare"]
        sinks = service.start_recording([((640, 480), 30.0)] * 2)
        assert lab.calls == ["prepare", "prepare", ("start", 5.1)]
        assert [s.start_s for s in sinks] == [pytest.approx(1005.1)] * 2
        service.interrupt("the test is over")
        assert study.trials("S01")[0].simulated
