"""The main window: both cameras live with marker overlays, the live sway angle, the trial controls and the
result of the last trial. It lays out and wires; each workflow has its room: the cameras in rig_controller,
the live figures in live_panel, the trial in trial_controls, results and Analyse again in results_presenter,
reports in reports_presenter, studies in study_menu. The rules are core's (core.study.session, .trials)."""

from __future__ import annotations

import time

import pyqtgraph as pg
from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtGui import QKeySequence, QShortcut
from PySide6.QtWidgets import QGridLayout, QHBoxLayout, QLabel, QMainWindow, QMessageBox, QPushButton, QVBoxLayout, \
    QWidget

from app.live_panel import LivePanel, refresh_live
from app.live_view import CameraView
from app.reports_presenter import ReportsPresenter
from app.result_view import LEVEL_COLOURS
from app.results_presenter import ResultsPresenter
from app.rig_controller import RigController
from app.study_menu import StudyMenu
from app.virtual_lab_menu import VirtualLabMenu
from app.trial_controls import QtTrialService, TrialControls
from app.workers import Jobs
from core.errors import AnkleCamError
from core.geometry.calibration_io import calibration_verdict
from core.markers.detection import tune_from_click, with_hsv
from core.study.session import Action, allows
from core.study.trials import TrialService

pg.setConfigOptions(imageAxisOrder="row-major", antialias=False)  # software painting: keep it cheap


class MainWindow(QMainWindow):
    trial_finished = Signal(object)  # the VideoAnalysis of the trial just analysed
    study_switch_requested = Signal(str)  # the study folder to open instead (the launcher reopens the app on it)

    def __init__(self, sources, study, *, lab=None, auto_stop_s: float | None = None, clock=time.monotonic):
        """lab: the virtual lab the sources film (its experimenter then reacts to the trials); clock: monotonic
        seconds for the trial service (the Space key's policy, the recording's length)."""
        super().__init__()
        self.study = study
        self.lab = lab
        self.shut_down = False
        self.setWindowTitle("AnkleCam" + (" - SIMULATED" if lab is not None else ""))
        self.service = TrialService(study, simulated=lab is not None, clock=clock)
        self.service.max_record_s = auto_stop_s
        if lab is not None:
            from core.sim.experimenter import SimulatedExperimenter

            self.experimenter = SimulatedExperimenter(lab, self.service)
        self.events = QtTrialService(self.service)
        self.jobs = Jobs()
        self.rig = RigController(sources, self.service)
        self._build()
        self.rig.said.connect(self.trial.message.setText)
        self.rig.noticed.connect(lambda title, text: self.notice(title, text))
        self.rig.camera_stopped.connect(lambda _slot: self.reconnect_button.setVisible(True))
        self.rig.start()
        self.timer = QTimer(self)
        self.timer.timeout.connect(self._refresh)
        self.timer.start(33)
        QShortcut(QKeySequence(Qt.Key_Space), self, activated=self.trial.press_space)
        self.study_menu = StudyMenu(self, study, self.service, self.reports, self.trial.message.setText)
        self._build_camera_menu()
        if lab is not None:
            self.virtual_lab_menu = VirtualLabMenu(self, self.experimenter, self.service, self.trial.message.setText)
        self.trial.refresh_subjects()
        self._show_calibration()
        self._say_what_was_cut_off()

    @property
    def calibration(self):
        return self.service.calibration

    @property
    def calibration_id(self):
        return self.service.calibration_id

    # ---- layout ------------------------------------------------------------------------------------------
    def _build(self) -> None:
        central = QWidget()
        root = QVBoxLayout(central)
        if self.lab is not None:
            banner = QLabel("SIMULATED - virtual lab cameras, not a patient")
            banner.setObjectName("simulatedBanner")
            banner.setAlignment(Qt.AlignCenter)
            banner.setStyleSheet("background: #f57c00; color: white; font-weight: bold; font-size: 16px; "
                                 "padding: 4px;")
            root.addWidget(banner)
        top = QHBoxLayout()
        self.calibration_label = QLabel()
        top.addWidget(self.calibration_label, 1)
        self.calibrate_button = self._button(top, "Calibrate...", self.open_wizard)
        self.subject_button = self._button(top, "Add subject...", lambda: self.trial.add_subject())
        self.edit_subject_button = self._button(top, "Edit subject...",
                                                lambda: self.trial.edit_subject(self.results.history.refresh))
        self.edit_subject_button.setToolTip("change the selected subject's mass, height or notes")
        self.reconnect_button = self._button(top, "Reconnect cameras", self.reconnect)
        self.reconnect_button.setStyleSheet("background: #c62828; color: white; font-weight: bold;")
        self.reconnect_button.setVisible(False)
        root.addLayout(top)
        self.loss_warning = QLabel("")
        self.loss_warning.setObjectName("lossWarning")
        self.loss_warning.setWordWrap(True)
        self.loss_warning.setStyleSheet("background: #c62828; color: white; font-weight: bold; padding: 4px;")
        self.loss_warning.setVisible(False)
        self.loss_warning.setToolTip("Over 5 % of a camera's frames lost, the trial is flagged LOST and may have "
                                     "too few frames with both markers in 3D to be analysed.")
        loss_row = QHBoxLayout()  # across the window: seen at once
        loss_row.addWidget(self.loss_warning, 1)
        # a trial that will not be analysable is stopped and recorded again at once (issue 34, item 1)
        self.repeat_button = QPushButton("Stop and repeat trial")
        self.repeat_button.setObjectName("repeatTrial")
        self.repeat_button.setToolTip("Stop this recording and arm the trial again. What was recorded stays in the "
                                      "trial's folder, listed as interrupted and rejected; it is not analysed.")
        self.repeat_button.setStyleSheet("background: #c62828; color: white; font-weight: bold; padding: 4px;")
        self.repeat_button.clicked.connect(lambda: self.trial.stop_and_repeat(self.loss_warning.text()))
        self.repeat_button.setVisible(False)
        loss_row.addWidget(self.repeat_button)
        root.addLayout(loss_row)

        grid = QGridLayout()
        self.views = [CameraView("Camera 0"), CameraView("Camera 1")]
        for k, v in enumerate(self.views):
            v.clicked.connect(lambda x, y, k=k: self.tune_marker_colour(k, x, y))
            grid.addWidget(v, 0, k)
        self.live = LivePanel()
        grid.addWidget(self.live, 0, 2)
        for column in range(3):
            grid.setColumnStretch(column, 3)
        root.addLayout(grid, 3)

        bottom = QHBoxLayout()
        self.trial = TrialControls(self.service, self.events, self.rig, self.jobs, self.study, self)
        bottom.addWidget(self.trial, 2)
        self.results = ResultsPresenter(self.service, self.study, self.trial, self.jobs)
        self.results.trial_finished.connect(self.trial_finished)
        self.reports = ReportsPresenter(self, self.study, self.trial, self.results.history, self.jobs)
        bottom.addWidget(self.results.tabs, 5)
        root.addLayout(bottom, 2)
        self.setCentralWidget(central)
        self.statusBar().showMessage(f"study: {self.study.folder}")

    @staticmethod
    def _button(row, text: str, clicked) -> QPushButton:
        button = QPushButton(text)
        button.clicked.connect(clicked)
        row.addWidget(button)
        return button

    def _build_camera_menu(self) -> None:
        menu = self.menuBar().addMenu("&Cameras")
        self.camera_settings_actions = []
        for slot in range(len(self.rig.threads)):
            action = menu.addAction(f"Camera {slot} settings...")
            action.setShortcut(QKeySequence(f"Ctrl+Shift+{slot + 1}"))
            adjustable = self.rig.adjustable(slot)
            action.setEnabled(adjustable)
            if not adjustable:
                action.setToolTip("a simulated camera has no exposure or gain to set")
            action.triggered.connect(lambda _=False, slot=slot: self.open_camera_settings(slot))
            self.camera_settings_actions.append(action)

    def _say_what_was_cut_off(self) -> None:
        """Trials the study found still recording when it opened: AnkleCam or the computer stopped during them
        (a crash, a power cut, a window closed mid-trial). Their frames are kept; the clinician is told."""
        names = []
        for trial_id in getattr(self.study, "recovered", []):
            try:
                trial = self.study.trial(trial_id)
            except AnkleCamError:
                continue
            names.append(f"trial {trial.number} of {trial.subject_id}")
        if names:
            self.trial.message.setText(f"AnkleCam stopped during {', '.join(names)} last time: the frames recorded "
                                       "are kept and the trial is listed as interrupted (it can be analysed from its "
                                       "videos)")

    # ---- live --------------------------------------------------------------------------------------------
    def _refresh(self) -> None:
        self.update_calibrate_button()
        self.rig.check_views()
        refresh_live(self.rig, self.service, self.views, self.live, self.loss_warning)
        self.repeat_button.setVisible(self.loss_warning.isVisible() and allows(self.service.state, Action.STOP))

    def tune_marker_colour(self, slot: int, x: float, y: float) -> None:
        """A click on a marker sets the colour range both cameras look for."""
        image = self.rig.newest_image(slot)
        if image is None:
            return
        try:
            hsv = tune_from_click(image, x, y)
        except AnkleCamError as exc:
            self.trial.message.setText(str(exc))
            return
        self.service.set_detector_settings(with_hsv(self.service.live.settings, hsv))
        self.trial.message.setText(f"marker colour set from camera {slot}: H {hsv.h_lo}-{hsv.h_hi}, S >= "
                                   f"{hsv.s_lo}, V >= {hsv.v_lo}")

    def reconnect(self) -> None:
        if self.rig.reconnect():
            self.reconnect_button.setVisible(False)

    def open_camera_settings(self, slot: int) -> None:
        from app.camera_settings import CameraSettingsDialog

        self.camera_settings = CameraSettingsDialog(self, self.rig, self.service, slot)
        self.camera_settings.open()

    def notice(self, title: str, text: str) -> None:
        """A non-modal message: the app keeps running (and recording the other camera's state) behind it."""
        box = QMessageBox(QMessageBox.Warning, title, text, QMessageBox.Ok, self)
        box.setModal(False)
        box.show()
        self.last_notice = box

    # ---- calibration -------------------------------------------------------------------------------------
    def update_calibrate_button(self) -> None:
        """The wizard captures the rig from the live frames: it opens once both cameras deliver them."""
        cameras_ready = self.rig.ready()
        enabled = cameras_ready and allows(self.service.state, Action.CALIBRATE)
        if self.calibrate_button.isEnabled() != enabled:
            self.calibrate_button.setEnabled(enabled)
        tip = "" if cameras_ready else "waiting for both cameras to deliver frames"
        if self.calibrate_button.toolTip() != tip:
            self.calibrate_button.setToolTip(tip)

    def _show_calibration(self) -> None:
        if self.calibration is None:
            self.calibration_label.setText("<b style='color:#c62828'>No calibration</b>: run Calibrate... with the "
                                           "rig in view")
            return
        loo = self.calibration.loo
        verdict = calibration_verdict(self.calibration)
        self.calibration_label.setText(
            f"Calibration #{self.calibration_id}, {self.calibration.created_utc[:16].replace('T', ' ')} UTC, "
            + (f"LOO {loo['mean']:.2f} mm: " if loo else "")
            + f"<b style='color:{LEVEL_COLOURS[verdict.level]}'>{verdict.level}</b>")
        self.calibration_label.setToolTip(verdict.text())

    def set_calibration(self, cal) -> None:
        try:
            self.service.set_calibration(cal)
        except AnkleCamError as exc:
            self.trial.message.setText(str(exc))
            return
        if self.trial.message.text().startswith("calibrate the cameras first"):
            self.trial.message.setText("calibrated: add a subject, then arm a trial")
        self._show_calibration()
        self.rig.check_formats()

    def open_wizard(self) -> None:
        from app.wizard import CalibrationWizard

        self.wizard = CalibrationWizard(self, self.rig, self.jobs, self.set_calibration, lab=self.lab)
        self.wizard.open()

    # ---- shutdown ----------------------------------------------------------------------------------------
    def shutdown(self) -> None:
        if self.shut_down:
            return
        self.shut_down = True
        self.results.stop_batch()
        self.service.close()  # a recording in progress is kept as interrupted
        self.timer.stop()
        self.rig.stop()
        self.jobs.shutdown()

    def closeEvent(self, event) -> None:
        """Closing while a trial records asks first (its frames are kept either way, as interrupted); a quit
        by SIGTERM or Ctrl+C in the terminal does not ask: nobody may be there to answer."""
        from app.launcher import TERMINATION_SIGNALS_RECEIVED

        if allows(self.service.state, Action.STOP) and not TERMINATION_SIGNALS_RECEIVED:
            trial = self.service.trial
            box = QMessageBox(QMessageBox.Question, "A trial is recording",
                              f"Trial {trial.number} of {trial.subject_id} is recording. Close AnkleCam "
                              "anyway? The frames recorded so far are kept and the trial is listed as "
                              "interrupted.", QMessageBox.Yes | QMessageBox.No, self)
            box.setObjectName("closeWhileRecording")
            box.setDefaultButton(QMessageBox.No)
            self.close_question = box
            # while the question is open the recording goes on, but does not stop by itself: after Yes the trial
            # ends as the question says (interrupted), never analysed or half-analysed behind it
            held = self.service.auto_stop, self.service.max_record_s
            self.service.auto_stop, self.service.max_record_s = False, None
            box.exec()
            self.service.auto_stop, self.service.max_record_s = held
            if box.standardButton(box.clickedButton()) != QMessageBox.Yes:
                event.ignore()
                return
        self.shutdown()
        super().closeEvent(event)
