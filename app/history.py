"""The subject's trials: every trial with its date, k, k_s and b with their 95 % intervals, state, review and
flags; the subject's summary (n, mean +- SD and CV over the accepted trials, the pooled estimate); and what a
clinician does with a past trial: look at it, accept or reject it with a note (nothing is ever deleted),
analyse it again, and export or print the subject's report."""

from __future__ import annotations

import html
import re

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (QAbstractItemView, QHBoxLayout, QHeaderView, QLabel, QLineEdit, QPushButton,
                               QTableWidget, QTableWidgetItem, QVBoxLayout, QWidget)

from core.study.formatting import show_estimate, show_spread, trial_figures
from core.study.records import FiledTrial
from core.study.report import FLAG_LEGEND, flag_codes
from core.study.subject_stats import SubjectPooled, describe, shared_error_text
from core.study.session import Action, allows

COLUMNS = ["trial", "date", "state", "accepted", "k (N m/rad)", "k_s (N m/rad)", "b (N m s/rad)", "flags", "note"]


def flag_words(code: str) -> str:
    """A flag's meaning for the clinician: the report's legend without the spreadsheet's column names (a
    bracket that names one, such as lost_cam*, is a CSV reader's aside)."""
    return re.sub(r" \([^()]*[a-z]_[a-z*][^()]*\)", "", FLAG_LEGEND[code])


FLAGS_TIP = "\n".join(f"{code}: {flag_words(code)}" for code in FLAG_LEGEND)


def _value(t: FiledTrial, key: str) -> str:
    """The one formatter's value and 95 % interval (core.study.formatting), as the result view shows them."""
    e = trial_figures(t).estimates[key]
    return "-" if e.shown.value is None else f"{e.shown.value} ({e.shown.interval_text()})"


def _pooled(pooled: SubjectPooled, key: str) -> str:
    shown = show_estimate(pooled.value(key), pooled.ci95(key))
    return f"{shown.value} (95 % CI {shown.interval_text()})"


def summary_html(trials: list[FiledTrial], pooled: SubjectPooled | None, pooled_note: str) -> str:
    """n, mean +- SD and CV of k, k_s and b over the accepted trials, and the pooled estimate (or why not)."""
    accepted = [t for t in trials if t.accepted == 1 and t.has_estimate]
    parts = [f"<b>{len(accepted)}</b> of {len(trials)} trials accepted"]
    for key, label, unit in (("k", "k", "N m/rad"), ("k_s", "k<sub>s</sub>", "N m/rad"), ("b", "b", "N m s/rad")):
        d = describe(getattr(t.result, key) for t in accepted)
        spread = show_spread(d["mean"], d["sd"], d["cv_percent"])
        if spread.mean is None:
            continue
        text = f"{label} {spread.mean}"
        if spread.sd is not None:
            text += f" &plusmn; {spread.sd} SD" + (f" (CV {spread.cv_percent} %)" if spread.cv_percent is not None
                                                    else "")
        parts.append(text + f" {unit}")
    shared_error = shared_error_text(pooled)
    if pooled is not None:
        parts.append(f"<b>pooled</b>: k {_pooled(pooled, 'k')}, k<sub>s</sub> {_pooled(pooled, 'k_s')}, "
                     f"b {_pooled(pooled, 'b')}"
                     + (f"; {html.escape(shared_error)}" if shared_error else ""))
    elif pooled_note:
        parts.append(f"<span style='color:#555'>pooled: {html.escape(pooled_note)}</span>")
    return "; ".join(parts[:4]) + ("<br>" + "<br>".join(parts[4:]) if parts[4:] else "")


class TrialHistory(QWidget):
    """The table of the subject's trials and what can be done with one. Emits trial_chosen(trial row) to show
    it, reanalyse_requested(trial id), report_requested(kind: 'csv', 'pdf' or 'print'), reviewed()."""

    trial_chosen = Signal(object)
    reanalyse_requested = Signal(int)
    reanalyse_all_requested = Signal(str)  # the subject
    batch_stop_requested = Signal()  # Stop analysing, while Analyse all again runs
    report_requested = Signal(str)
    reviewed = Signal()

    def __init__(self, study):
        super().__init__()
        self.study = study
        self.subject_id = ""
        self.trials: list[FiledTrial] = []
        self.pooled: tuple[SubjectPooled | None, str] = (None, "")
        lay = QVBoxLayout(self)
        self.summary = QLabel("no subject")
        self.summary.setObjectName("subjectSummary")
        self.summary.setTextFormat(Qt.RichText)
        self.summary.setWordWrap(True)
        self.summary.setToolTip("Over the accepted trials. The pooled estimate fits one b and one k_s to all of "
                                "them at once; its 95 % interval includes the spread between trials.")
        lay.addWidget(self.summary)
        self.table = QTableWidget(0, len(COLUMNS))
        self.table.setObjectName("trialTable")
        self.table.setHorizontalHeaderLabels(COLUMNS)
        self.table.setEditTriggers(QAbstractItemView.NoEditTriggers)
        self.table.setSelectionBehavior(QAbstractItemView.SelectRows)
        self.table.setSelectionMode(QAbstractItemView.SingleSelection)
        self.table.verticalHeader().setVisible(False)
        header = self.table.horizontalHeader()
        header.setSectionResizeMode(QHeaderView.ResizeToContents)
        header.setStretchLastSection(True)
        self.table.horizontalHeaderItem(COLUMNS.index("flags")).setToolTip(FLAGS_TIP)
        self.table.itemSelectionChanged.connect(self._update_buttons)
        self.table.cellDoubleClicked.connect(lambda row, _: self._show(row))
        lay.addWidget(self.table, 1)
        row = QHBoxLayout()
        self.show_button = QPushButton("Show")
        self.show_button.setToolTip("show the trial's plots and result (or double-click it)")
        self.show_button.clicked.connect(lambda: self._show(self._row()))
        self.note_edit = QLineEdit()
        self.note_edit.setPlaceholderText("note on the selected trial")
        self.accept_button = QPushButton("Accept")
        self.accept_button.clicked.connect(lambda: self._review(True))
        self.reject_button = QPushButton("Reject")
        self.reject_button.setToolTip("leave the trial out of the subject's figures (its data is kept; Accept "
                                      "brings it back)")
        self.reject_button.clicked.connect(lambda: self._review(False))
        self.reanalyse_button = QPushButton("Analyse again")
        self.reanalyse_button.setToolTip("analyse the trial's videos again; the earlier result is kept")
        self.reanalyse_button.clicked.connect(self._reanalyse)
        self.reanalyse_all_button = QPushButton("Analyse all again")
        self.reanalyse_all_button.setToolTip("analyse every recorded trial of this subject again, one after the "
                                             "other (after a change of mass or calibration); earlier results are "
                                             "kept")
        self.reanalyse_all_button.clicked.connect(lambda: self.reanalyse_all_requested.emit(self.subject_id))
        self.stop_batch_button = QPushButton("Stop analysing")
        self.stop_batch_button.setToolTip("the trials not yet started are left as they are; the one being analysed "
                                          "is finished and filed")
        self.stop_batch_button.clicked.connect(self.batch_stop_requested)
        self.stop_batch_button.hide()  # only while Analyse all again runs
        for w in (self.show_button, self.note_edit, self.accept_button, self.reject_button, self.reanalyse_button,
                  self.reanalyse_all_button, self.stop_batch_button):
            row.addWidget(w, 1 if w is self.note_edit else 0)
        lay.addLayout(row)
        row = QHBoxLayout()
        self.message = QLabel("")
        self.message.setWordWrap(True)
        row.addWidget(self.message, 1)
        self.csv_button = QPushButton("Export CSV...")
        self.pdf_button = QPushButton("Export PDF...")
        self.print_button = QPushButton("Print...")
        for kind, b in (("csv", self.csv_button), ("pdf", self.pdf_button), ("print", self.print_button)):
            b.clicked.connect(lambda _=False, kind=kind: self.report_requested.emit(kind))
            row.addWidget(b)
        lay.addLayout(row)
        self._update_buttons()

    # ---- contents ----------------------------------------------------------------------------------------
    def set_subject(self, subject_id: str) -> None:
        if subject_id != self.subject_id:
            self.pooled = (None, "")
        self.subject_id = subject_id
        self.refresh()

    def set_pooled(self, subject_id: str, pooled: SubjectPooled | None, note: str) -> None:
        if subject_id == self.subject_id:
            self.pooled = (pooled, note)
            self._show_summary()

    def set_batch_running(self, running: bool) -> None:
        """Analyse all again is under way (Stop analysing shown, Analyse all again not) or over."""
        self.stop_batch_button.setVisible(running)
        self.stop_batch_button.setEnabled(running)
        self.reanalyse_all_button.setVisible(not running)

    def refresh(self) -> None:
        """Read the subject's trials again (after a trial was filed, reviewed or analysed again)."""
        selected = self.selected_trial()
        self.trials = self.study.trials(self.subject_id) if self.subject_id else []
        self.table.setRowCount(len(self.trials))
        for i, t in enumerate(self.trials):
            cells = [str(t.number), t.started_utc[:16].replace("T", " "), t.state,
                     {None: "", 1: "yes", 0: "no"}[t.accepted], _value(t, "k"), _value(t, "k_s"),
                     _value(t, "b"), " ".join(flag_codes(t)), t.note]
            for j, text in enumerate(cells):
                item = QTableWidgetItem(text)
                if COLUMNS[j] == "flags" and text:
                    item.setToolTip("\n".join(f"{c}: {flag_words(c)}" for c in text.split()))
                if t.accepted == 0:
                    item.setForeground(Qt.gray)
                self.table.setItem(i, j, item)
        if selected is not None:
            for i, t in enumerate(self.trials):
                if t.id == selected.id:
                    self.table.selectRow(i)
        self._show_summary()
        self._update_buttons()

    def _show_summary(self) -> None:
        if not self.subject_id:
            self.summary.setText("no subject: add one with Add subject...")
            return
        pooled, note = self.pooled
        self.summary.setText(f"<b>{html.escape(self.subject_id)}</b>: " + summary_html(self.trials, pooled, note))

    # ---- actions -----------------------------------------------------------------------------------------
    def _row(self) -> int:
        rows = self.table.selectionModel().selectedRows()
        return rows[0].row() if rows else -1

    def selected_trial(self) -> FiledTrial | None:
        row = self._row()
        return self.trials[row] if 0 <= row < len(self.trials) else None

    def _update_buttons(self) -> None:
        t = self.selected_trial()
        self.show_button.setEnabled(t is not None)
        self.accept_button.setEnabled(t is not None and t.has_estimate and t.accepted != 1)
        self.reject_button.setEnabled(t is not None and t.accepted != 0 and allows(t.state, Action.REJECT))
        self.reanalyse_button.setEnabled(t is not None and allows(t.state, Action.REANALYSE))
        if t is not None:
            self.note_edit.setText(t.note)
        for b in (self.csv_button, self.pdf_button, self.print_button):
            b.setEnabled(bool(self.subject_id))
        self.reanalyse_all_button.setEnabled(any(allows(t.state, Action.REANALYSE) for t in self.trials))

    def _show(self, row: int) -> None:
        if 0 <= row < len(self.trials):
            self.trial_chosen.emit(self.trials[row])

    def _review(self, accepted: bool) -> None:
        t = self.selected_trial()
        if t is None:
            return
        self.study.review_trial(t.id, accepted=accepted, note=self.note_edit.text())
        self.message.setText(f"trial {t.number} {'accepted' if accepted else 'rejected (its data is kept)'}")
        self.pooled = (None, "")
        self.refresh()
        self.reviewed.emit()

    def _reanalyse(self) -> None:
        t = self.selected_trial()
        if t is not None:
            self.reanalyse_requested.emit(t.id)
