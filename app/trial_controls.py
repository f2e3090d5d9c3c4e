"""The Trial box: the subject, the state, Arm / Record / Stop (and the Space key, by core's one policy), the
auto-stop, the analysis's progress, the review of the trial in hand and the message line; and the hand-off of a
recorded trial to the analysis process and back to the study. What each state allows is core's
(core.study.session.allows); the buttons only ask it."""

from __future__ import annotations

from PySide6.QtCore import QObject, Qt, Signal
from PySide6.QtWidgets import QCheckBox, QComboBox, QFormLayout, QGroupBox, QHBoxLayout, QLabel, QLineEdit, \
    QProgressBar, QPushButton

from app.subject_dialog import SubjectDialog
from core.errors import AnkleCamError
from core.study.records import FiledTrial
from core.study.report import frame_counts_text
from core.study.session import Action, State, allows
from core.study.trials import AnalysisRequest, AnalysisRequested, StateChanged, TrialFiled


class TrialControls(QGroupBox):
    """service: the window's TrialService (its events come through `events`, a QtTrialService); rig: the
    RigController (formats to record at, the sinks to fill); jobs: app.workers.Jobs."""

    filed = Signal(object)  # the TrialFiled just handled, once the message says it

    def __init__(self, service, events, rig, jobs, study, window):
        super().__init__("Trial")
        self.service, self.rig, self.jobs, self.study, self.window = service, rig, jobs, study, window
        self._build()
        events.state_changed.connect(self._on_state_changed)
        events.analysis_requested.connect(self._analyse)
        events.trial_filed.connect(self._on_trial_filed)
        self.update_buttons(State.IDLE)
        self._analysing: AnalysisRequest | None = None
        self.subject_dialog: SubjectDialog | None = None

    def _build(self) -> None:
        s = QFormLayout(self)
        self.subject_combo = QComboBox()
        s.addRow("Subject", self.subject_combo)
        self.state_label = QLabel(State.IDLE.value)
        self.state_label.setObjectName("stateLabel")
        self.state_label.setStyleSheet("font-size: 18px; font-weight: bold;")
        s.addRow("State", self.state_label)
        buttons = QHBoxLayout()
        self.arm_button = QPushButton("Arm (Space)")
        self.arm_button.clicked.connect(self.arm)
        self.record_button = QPushButton("Record (Space)")
        self.record_button.clicked.connect(self.start_recording)
        self.stop_button = QPushButton("Stop (Space)")
        self.stop_button.clicked.connect(self.stop_recording)
        for b in (self.arm_button, self.record_button, self.stop_button):
            buttons.addWidget(b)
        s.addRow(buttons)
        self.auto_stop = QCheckBox("Stop by itself once the subject has settled")
        self.auto_stop.setChecked(True)
        self.auto_stop.toggled.connect(lambda on: setattr(self.service, "auto_stop", on))
        s.addRow(self.auto_stop)
        self.progress = QProgressBar()
        self.progress.setRange(0, 1)
        self.progress.setValue(0)
        self.progress.setTextVisible(False)
        s.addRow("Analysis", self.progress)
        review = QHBoxLayout()
        self.note_edit = QLineEdit()
        self.note_edit.setPlaceholderText("note on this trial")
        self.accept_button = QPushButton("Accept")
        self.accept_button.clicked.connect(lambda: self.review(True))
        self.reject_button = QPushButton("Reject")
        self.reject_button.clicked.connect(lambda: self.review(False))
        review.addWidget(self.note_edit, 1)
        review.addWidget(self.accept_button)
        review.addWidget(self.reject_button)
        s.addRow(review)
        self.message = QLabel("")
        self.message.setObjectName("trialMessage")
        self.message.setWordWrap(True)
        self.message.setAlignment(Qt.AlignLeft | Qt.AlignTop)
        # a form row gives a wrapped label one line's height: three, so that a message is read whole
        self.message.setMinimumHeight(3 * self.message.fontMetrics().lineSpacing() + 4)
        s.addRow(self.message)

    def subject_id(self) -> str:
        return self.subject_combo.currentText()

    # ---- subjects ----------------------------------------------------------------------------------------
    def refresh_subjects(self, select: str | None = None) -> None:
        self.subject_combo.clear()
        for s in self.study.subjects():
            self.subject_combo.addItem(s.id)
        if select:
            self.subject_combo.setCurrentText(select)

    def add_subject(self) -> None:
        self.subject_dialog = SubjectDialog(self.window, self.study.add_subject)
        self.subject_dialog.accepted.connect(lambda: self.refresh_subjects(select=self.subject_dialog.saved.id))
        self.subject_dialog.open()

    def edit_subject(self, on_saved) -> None:
        """on_saved(): after the subject was saved (the trial list shows its new values)."""
        subject_id = self.subject_id()
        if not subject_id:
            self.message.setText("add a subject first")
            return
        self.subject_dialog = SubjectDialog(self.window, self.study.update_subject, self.study.subject(subject_id))
        self.subject_dialog.accepted.connect(lambda: self._subject_edited(on_saved))
        self.subject_dialog.open()

    def _subject_edited(self, on_saved) -> None:
        s = self.subject_dialog.saved
        self.message.setText(f"{s.id}: {s.mass_kg:g} kg, {s.height_m:g} m saved; trials analysed before keep their "
                             "results (Analyse again uses the new values)")
        on_saved()

    # ---- the trial in hand -------------------------------------------------------------------------------
    def press_space(self) -> None:
        """The Space key: what core's one policy says (arm, record, stop, or nothing, and why)."""
        press = self.service.press_space()
        if press.message:
            self.message.setText(press.message)
        do = {Action.ARM: self.arm, Action.RECORD: self.start_recording, Action.STOP: self.stop_recording}
        if press.action in do:
            do[press.action]()

    def arm(self) -> None:
        try:
            self.service.arm(self.subject_id())
            self.message.setText("armed: press Space or Record to start")
        except AnkleCamError as exc:
            self.message.setText(str(exc))

    def stop_and_repeat(self, warning: str) -> None:
        """The loss warning's button: the trial in hand is stopped, kept (not analysed) and armed again."""
        if not allows(self.service.state, Action.STOP):
            return
        try:
            stopped = self.service.stop_to_repeat(warning)
        except AnkleCamError as exc:
            self.message.setText(str(exc))
            return
        self.arm()
        if allows(self.service.state, Action.RECORD):
            self.message.setText(f"trial {stopped.number} of {stopped.subject_id} stopped to be repeated (its "
                                 "frames are kept in its folder, listed as interrupted and rejected): press Record "
                                 "or Space to record it again")

    def start_recording(self) -> None:
        try:
            sinks = self.service.start_recording(self.rig.formats(), cameras=self.rig.infos())
            self.rig.attach(sinks)
            trial = self.service.trial
            self.message.setText(f"recording trial {trial.number} of {trial.subject_id}")
        except AnkleCamError as exc:
            self.message.setText(str(exc))

    def stop_recording(self) -> None:
        if allows(self.service.state, Action.STOP):
            self.service.stop_recording()

    def review(self, accepted: bool) -> None:
        try:
            self.service.review(accepted, self.note_edit.text())
        except AnkleCamError as exc:
            self.message.setText(str(exc))
            return
        self.note_edit.clear()  # a note belongs to its trial
        trial = self.service.trial
        self.message.setText(f"trial {trial.number} {'accepted' if accepted else 'rejected'}")
        self.window.results.trial_reviewed()

    def _on_state_changed(self, event) -> None:
        if event.old == State.RECORDING:  # the service closed the sinks; the capture threads let go of them
            self.rig.detach()
        if event.new == State.ARMED:
            self.note_edit.clear()
            self.window.loss_warning.setVisible(False)
        trial = event.trial
        named = f"trial {trial.number} of {trial.subject_id}" if trial else "the trial"
        if event.new == State.ANALYSING:
            self.message.setText(f"analysing {named}... (a few seconds; the cameras stay live)")
        elif event.new == State.INTERRUPTED and event.old == State.RECORDING:
            self.message.setText(f"{named} was interrupted ({event.reason}); its frames are kept")
        self.state_label.setText(event.new.value)
        self.update_buttons(event.new)

    def update_buttons(self, state: State) -> None:
        """Each button as the state allows; Accept and Reject say which trial they act on."""
        for button, action in ((self.arm_button, Action.ARM), (self.record_button, Action.RECORD),
                               (self.stop_button, Action.STOP), (self.accept_button, Action.ACCEPT),
                               (self.reject_button, Action.REJECT)):
            button.setEnabled(allows(state, action))
        trial = self.service.trial
        suffix = f" trial {trial.number}" if trial and allows(state, Action.REJECT) else ""
        self.accept_button.setText("Accept" + suffix)
        self.reject_button.setText("Reject" + suffix)
        self.window.update_calibrate_button()

    # ---- the analysis ------------------------------------------------------------------------------------
    def _analyse(self, event) -> None:
        request = event.request
        self.progress.setRange(0, 0)
        self._analysing = request  # one at a time: the state machine has one trial analysing
        # the result first: the trial folder's PNG plots are drawn after it is on screen (_analysed); bound
        # methods of this widget, so the results are filed on the GUI thread (the study's connection lives there)
        self.jobs.in_process(AnalysisRequest.run, request, False, name="analysis", finished=self._analysed,
                             failed=self._analysis_failed)

    def _analysed(self, analysis) -> None:
        request = self._analysing
        if self.window.shut_down:  # the study is closed: it lists the trial to analyse again
            return
        self.service.analysis_finished(request, analysis)
        if analysis.result is not None:
            self.jobs.in_process(AnalysisRequest.write_plots, request, analysis, name="plots",
                                 failed=self._plots_failed)

    def _plots_failed(self, message: str) -> None:
        self.window.statusBar().showMessage(f"the trial's PNG plots were not drawn ({message}); its result and "
                                            "record are filed")

    def _analysis_failed(self, message: str) -> None:
        if not self.window.shut_down:
            self.service.analysis_failed(self._analysing, message)

    def _on_trial_filed(self, event) -> None:
        self.progress.setRange(0, 1)
        trial, analysis = event.trial, event.analysis
        self.progress.setValue(0 if analysis is None else 1)
        named = f"trial {trial.number} of {trial.subject_id}"
        if analysis is None:
            self.message.setText(f"analysis of {named} failed: {event.reason}. Its videos are kept: Analyse again "
                                 "from the Subject's trials tab, or arm the next trial")
        elif event.reanalysis:  # analysed again, it keeps its review: what moved and why, not "accept or reject"
            self.message.setText(event.reanalysis + self.counts_of(trial))
        elif analysis.result is not None:
            self.message.setText(f"{named} analysed: Accept or Reject below act on it (a note helps)"
                                 + self.counts_of(trial))
        else:
            self.message.setText(f"{named}: no estimate ({analysis.error}). Reject it, or record the trial again"
                                 + self.counts_of(trial))
        self.filed.emit(event)

    def counts_of(self, trial: FiledTrial) -> str:
        """The trial's frame counts as the report gives them (core.study.report.frame_counts_text)."""
        listed = self.service.listed_trial(trial.id)
        return f". {frame_counts_text(listed)}." if listed else ""


class QtTrialService(QObject):
    """The thin Qt adapter over core's TrialService: its events as signals (emitted on the GUI thread, which
    is where the service is driven)."""

    state_changed = Signal(object)  # core.study.trials.StateChanged
    analysis_requested = Signal(object)  # AnalysisRequested
    trial_filed = Signal(object)  # TrialFiled

    def __init__(self, service):
        super().__init__()
        self._signals = {StateChanged: self.state_changed, AnalysisRequested: self.analysis_requested,
                         TrialFiled: self.trial_filed}
        service.add_listener(self._relay)

    def _relay(self, event) -> None:
        signal = self._signals.get(type(event))
        if signal is not None:
            signal.emit(event)
