"""The Virtual lab menu, shown only on the virtual lab: Next day, so that a subject's trials on two days (the
study's test-retest) can be tried in the app as the demo study does."""

from __future__ import annotations

from core.errors import AnkleCamError


class VirtualLabMenu:
    """window: its menu bar; experimenter: core.sim.experimenter.SimulatedExperimenter; say(text): the left
    panel's message."""

    def __init__(self, window, experimenter, service, say):
        self.experimenter, self.service, self.say = experimenter, service, say
        self.next_day_action = window.menuBar().addMenu("&Virtual lab").addAction("Next day (the subject comes back)")
        self.next_day_action.setToolTip("the virtual subject's trials from now on are another day's, its stiffness "
                                        "shifted as a person's is from day to day: for test-retest")
        self.next_day_action.triggered.connect(self.next_day)

    def next_day(self) -> None:
        try:
            day = self.experimenter.next_day(self.service)
        except AnkleCamError as exc:  # during a trial: the subject stays today's
            self.say(str(exc))
            return
        self.say(f"the virtual lab's next day, {day}: the subject's next trials are that day's")
