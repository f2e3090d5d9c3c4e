"""The results side of the window: the Result tab (the trial just analysed, or a past one picked in the list,
shaped alike), the Subject's trials tab, the subject's pooled estimate (fitted in the analysis process, kept
with the study), and Analyse again, one trial or all of a subject's (core.study.batch, on the analysis
process, with progress; a batch is stopped when the window closes)."""

from __future__ import annotations

from PySide6.QtCore import QEvent, QObject, Qt, Signal
from PySide6.QtWidgets import QLabel, QTabWidget

from app.history import TrialHistory
from app.result_view import ResultView
from core.analysis.video_analysis import fitted_columns
from core.errors import AnkleCamError
from core.study.batch import BatchReanalysis
from core.study.records import FiledTrial, result_from_summary
from core.study.session import Action, allows
from core.study.subject_stats import (keep_pooled, kept_pooled, pooled_estimate, pooled_key, read_fitted_record,
                                      subject_records)


class ResultsPresenter(QObject):
    """controls: the TrialControls (the subject chosen, the message line); jobs: app.workers.Jobs."""

    trial_finished = Signal(object)  # the VideoAnalysis of the trial just analysed (None: it failed)
    pooled_fitted = Signal(str, str, object)  # subject, key, (estimate, note): from the job's thread to this one
    batch_outcome = Signal(object)  # a core.study.batch.TrialOutcome, from the executor's thread to this one

    def __init__(self, service, study, controls, jobs):
        super().__init__()
        self.service, self.study, self.controls, self.jobs = service, study, controls, jobs
        self.batch: BatchReanalysis | None = None
        self._skipped: list = []  # core.study.trials.SkippedTrial
        self.pooled_fitted.connect(self._keep_pooled)  # a bound method: runs on the GUI thread, owner of the study
        self.batch_outcome.connect(self._file_batch_outcome)
        self.result_view = ResultView()
        self.no_trial_yet = QLabel("No trial yet: arm and record one, or show a past trial from the Subject's "
                                   "trials tab.", self.result_view)
        self.no_trial_yet.setObjectName("noTrialYet")
        self.no_trial_yet.setAlignment(Qt.AlignCenter)
        self.no_trial_yet.setWordWrap(True)
        self.no_trial_yet.setAutoFillBackground(True)  # covers the empty plots, axes and legend
        self.no_trial_yet.setStyleSheet("background: palette(window); color: #555; font-size: 15px;")
        self.result_view.installEventFilter(self)
        self.history = TrialHistory(study)
        self.history.trial_chosen.connect(self.show_past_trial)
        self.history.reanalyse_requested.connect(self.reanalyse)
        self.history.reanalyse_all_requested.connect(self.reanalyse_subject)
        self.history.batch_stop_requested.connect(self.stop_batch_by_request)
        self.history.reviewed.connect(self.update_pooled)
        self.tabs = QTabWidget()
        self.tabs.addTab(self.result_view, "Result")
        self.tabs.addTab(self.history, "Subject's trials")
        # read again when looked at: a trial filed meanwhile (anklecam analyze --study) is listed too
        self.tabs.currentChanged.connect(lambda i: self.history.refresh() if self.tabs.widget(i) is self.history
                                         else None)
        controls.subject_combo.currentTextChanged.connect(self._on_subject_changed)
        controls.filed.connect(self._on_trial_filed)

    def eventFilter(self, watched, event) -> bool:
        if watched is self.result_view and event.type() == QEvent.Resize:
            self.no_trial_yet.setGeometry(self.result_view.rect())
        return super().eventFilter(watched, event)

    def _say(self, text: str) -> None:
        self.controls.message.setText(text)

    # ---- a trial shown ------------------------------------------------------------------------------------
    def _show_trial_view(self, *args) -> None:
        """The result view with a trial in it (the "no trial yet" cover goes)."""
        self.no_trial_yet.setVisible(False)
        self.result_view.show_trial(*args)

    def show_analysis(self, analysis, trial: FiledTrial | None) -> None:
        """A trial just analysed (its VideoAnalysis), with the counts the study and the report give: its result
        read as the study reads it once filed (core.study.records.result_from_summary)."""
        model, in_fit = fitted_columns(analysis.result, analysis.t_s)
        self._show_trial_view(f"Result of trial {trial.number} of {trial.subject_id}" if trial else
                              "Result of the last trial", analysis.t_s, analysis.measured_theta_rad(), model,
                              in_fit, result_from_summary(analysis.summary()), trial.drops if trial else None)

    def show_past_trial(self, trial: FiledTrial) -> None:
        """A trial picked in the history, shown as after its recording (from its filed record)."""
        title = f"Trial {trial.number} of {trial.subject_id}, {trial.started_utc[:10]}"
        try:
            rec = read_fitted_record(self.study, trial)
        except AnkleCamError as exc:
            self._show_trial_view(title, [], None, None, [], trial, trial.drops)
            self.history.message.setText(f"no plot for trial {trial.number}: {exc}")
        else:
            self._show_trial_view(title, rec.t_s, rec.theta_rad, rec.theta_model_rad, rec.in_release_fit, trial,
                                  trial.drops)
        self.tabs.setCurrentWidget(self.result_view)
        self._say(self.past_trial_text(trial))

    def past_trial_text(self, shown: FiledTrial) -> str:
        """The left panel's words while a past trial is shown: which one, and what its buttons act on."""
        text = (f"Showing trial {shown.number} of {shown.subject_id} ({shown.started_utc[:10]}, "
                f"{shown.state}): accept or reject it in the Subject's trials tab.")
        current = self.service.trial
        if current is not None and allows(self.service.state, Action.REJECT):
            if current.id == shown.id:
                return (f"Showing trial {shown.number} of {shown.subject_id}, the one just recorded: Accept "
                        "and Reject below act on it.")
            text += (f" Accept and Reject below act on trial {current.number} of {current.subject_id}, the "
                     "one just recorded.")
        return text

    def _on_trial_filed(self, event) -> None:
        """After the trial controls said it: the result shown, the list and the pooled estimate brought up to
        date."""
        if event.analysis is None:
            self.history.refresh()
            self.trial_finished.emit(None)
            return
        self.show_analysis(event.analysis, event.trial)
        self.history.refresh()
        self.tabs.setCurrentWidget(self.result_view)
        self.history.message.setText("")
        self.update_pooled()
        self.trial_finished.emit(event.analysis)

    def trial_reviewed(self) -> None:
        self.history.refresh()
        self.update_pooled()

    # ---- the subject's pooled estimate --------------------------------------------------------------------
    def _on_subject_changed(self, subject_id: str) -> None:
        self.history.set_subject(subject_id)
        self.update_pooled()

    def update_pooled(self) -> None:
        """The subject's pooled estimate, fitted in the analysis process (records read here, on the study's
        thread); shown when it comes back."""
        subject = self.controls.subject_id()
        if not subject:
            return
        try:
            key = pooled_key(self.study, subject)
            kept = kept_pooled(self.study, subject, key)  # kept with the study: the same results, the same code
            data = subject_records(self.study, subject) if kept is None else None
        except AnkleCamError as exc:
            self.history.set_pooled(subject, None, str(exc))
            return
        if kept is not None:
            self.history.set_pooled(subject, *kept)
            return
        if len(data.records) < 2:
            self.history.set_pooled(subject, *pooled_estimate(data))  # says why, without a fit
            return
        self.history.set_pooled(subject, None, "fitting...")
        self.jobs.in_process(pooled_estimate, data, name="pooled",
                             finished=lambda result: self.pooled_fitted.emit(subject, key, result),
                             failed=lambda message: self.history.set_pooled(subject, None, message))

    def _keep_pooled(self, subject: str, key: str, result) -> None:
        """Kept with the study (so an export never fits it again), then shown."""
        try:
            keep_pooled(self.study, subject, key, *result)
        except AnkleCamError as exc:
            self.history.message.setText(f"the pooled estimate could not be kept with the study: {exc}")
        self.history.set_pooled(subject, *result)

    # ---- analysed again -----------------------------------------------------------------------------------
    def reanalyse(self, trial_id: int) -> None:
        try:
            self.service.reanalyse(trial_id)
        except AnkleCamError as exc:
            self.history.message.setText(str(exc))
            return
        self.history.message.setText("analysing again (the earlier result is kept)...")

    def reanalyse_subject(self, subject_id: str) -> None:
        """Every recorded trial of the subject analysed again, one after the other on the analysis process,
        each filed as it comes back, with progress; a trial that fails keeps its earlier results."""
        try:
            batch, self._skipped = BatchReanalysis.of_subject(self.service, subject_id)
            self.batch = batch  # before it starts: a result may come back at once
            batch.start(self.jobs.analysis_process, on_outcome=self.batch_outcome.emit)
        except AnkleCamError as exc:
            self.batch = None
            self.history.message.setText(str(exc))
            return
        self._show_batch_progress(batch.progress)
        if batch.progress.finished:  # nothing to analyse again
            self.batch = None
        else:
            self.history.set_batch_running(True)

    def _file_batch_outcome(self, outcome) -> None:
        batch = self.batch
        if batch is None:  # stopped (the window closed): the study keeps what was filed
            return
        progress = batch.file(outcome)
        if outcome.analysis is not None and not outcome.cancelled:
            self.show_analysis(outcome.analysis, self.service.listed_trial(outcome.trial_id))
            self.trial_finished.emit(outcome.analysis)
        self.history.refresh()
        self._show_batch_progress(progress)
        if progress.finished:
            self._batch_ended()

    def _batch_ended(self) -> None:
        self.batch = None
        self.history.set_batch_running(False)
        self.update_pooled()

    def _show_batch_progress(self, progress) -> None:
        """On the trial list, and on the left panel the last trial's note (what moved and why), then the end."""
        text = progress.text()
        if progress.finished and self._skipped:
            text += "; skipped: " + "; ".join(f"trial {s.number}: {s.reason}" for s in self._skipped)
        self.history.message.setText(text)
        if progress.finished or progress.note:
            self._say(text if progress.finished else progress.note)

    def stop_batch_by_request(self) -> None:
        """Stop analysing: the trials not started are not; the ones under way are filed as they come back."""
        batch = self.batch
        if batch is None:
            return
        self.history.stop_batch_button.setEnabled(False)
        batch.cancel()
        self._show_batch_progress(batch.progress)
        if batch.progress.finished:
            self._batch_ended()

    def stop_batch(self) -> None:
        """The window is closing: the trials not started are not; the study keeps what was filed."""
        batch, self.batch = self.batch, None
        if batch is not None:
            batch.cancel()
