"""The virtual lab's experimenter, who reacts to the trial service as a person beside the subject would: when
a trial is armed the next (varied) subject is simulated, so that Record starts at once; at Record the push,
hold and release begin a moment later, and the recording's first frame is taken then, so every recorded frame
shows the new trial. The pipeline never imports this (the app wires it when it runs on the virtual lab)."""

from __future__ import annotations

from core.study.session import State
from core.study.trials import StateChanged, TrialService

TRIAL_LEAD_S = 0.1  # by then every camera process has heard of the new trial


class SimulatedExperimenter:
    """Listens to `service` and drives `lab` (a core.sim.lab.VirtualLab)."""

    def __init__(self, lab, service: TrialService, *, lead_s: float = TRIAL_LEAD_S):
        self.lab = lab
        self.lead_s = lead_s
        service.add_listener(self._on_event)
        service.recording_begins = self.begin_trial

    def _on_event(self, event) -> None:
        if isinstance(event, StateChanged) and event.new == State.ARMED:
            self.lab.prepare_trial()  # the virtual subject of the next trial, simulated before Record

    def begin_trial(self) -> float:
        """Push, hold and let go from lead_s from now; returns the monotonic s of the trial's start."""
        self.lab.prepare_trial()  # done at Arm already, normally
        origin = self.lab.scene_now() + self.lead_s
        self.lab.start_trial(origin)
        return self.lab.wall_origin() + origin

    def next_day(self, service: TrialService) -> str:
        """The subject comes back the next day (its stiffness shifts as a person's does from day to day, and its
        trials are stamped a day later), so that test-retest can be tried in the app. Returns the new day."""
        day = service.next_simulated_day()  # refused during a trial: the subject stays the same then
        self.lab.next_day()
        return day
