"""The subject's report: CSV or PDF to a file the clinician names, or printed. Written in the analysis process
from a read-only view of the study (the pooled fit and the plots take seconds); what became of it is said on
both panels."""

from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import QObject, QRect, Qt, Signal
from PySide6.QtGui import QImage, QPageSize, QPainter
from PySide6.QtPrintSupport import QPrintDialog, QPrinter
from PySide6.QtWidgets import QDialog, QFileDialog

from app.study_menu import last_folder, remember_folder
from core.study.report_pdf import report_page_images, write_report_of_study

KINDS = {"csv": ("csv", "CSV (*.csv)"), "pdf": ("pdf", "PDF (*.pdf)")}


class ReportsPresenter(QObject):
    """window: the main window (the dialogs' parent, its notice()); controls and history: where it is said."""

    _written = Signal(str)  # the report's text, from the job's thread to this one
    _pages = Signal(object)  # the pages to print (core.study.report_pdf.PageImage each)
    _failed = Signal(str)  # why the report was not made

    def __init__(self, window, study, controls, history, jobs):
        super().__init__()
        self.window, self.study, self.controls, self.history, self.jobs = window, study, controls, history, jobs
        self._written.connect(self._say)
        self._pages.connect(self._print_pages)
        self._failed.connect(self._not_written)
        history.report_requested.connect(self.export_report)

    def _say(self, text: str) -> None:
        self.controls.message.setText(text)
        self.history.message.setText(text)

    def _not_written(self, message: str) -> None:
        self.window.notice("Report not written", message)

    def export_report(self, kind: str = "csv") -> None:
        """kind: 'csv' or 'pdf' (to a file named in a dialog) or 'print'."""
        subject = self.controls.subject_id()
        if not subject:
            self.controls.message.setText("add a subject first")
            return
        if kind == "print":
            self._say("making the report...")
            self.jobs.in_process(report_page_images, self.study.folder, subject, name="report",
                                 finished=self._pages.emit, failed=self._failed.emit)
            return
        suffix, name = KINDS[kind]
        start = Path(last_folder(self.study.folder)) / f"{subject}-report.{suffix}"
        path, _ = QFileDialog.getSaveFileName(self.window, f"Export the {suffix.upper()} report", str(start), name)
        if not path:
            return
        remember_folder(Path(path).parent)
        self._say("making the report...")
        self.jobs.in_process(write_report_of_study, self.study.folder, subject, path, kind, name="report",
                             finished=lambda written: self._written.emit(f"report written: {written.out}"),
                             failed=self._failed.emit)

    def _print_pages(self, images: list) -> None:
        printer = QPrinter(QPrinter.HighResolution)
        printer.setPageSize(QPageSize(QPageSize.A4))
        dialog = QPrintDialog(printer, self.window)
        if dialog.exec() != QDialog.Accepted:
            self._say("printing cancelled")
            return
        painter = QPainter()
        if not painter.begin(printer):
            self.window.notice("Not printed", "the printer could not be started; check it is on and chosen")
            return
        for i, page_image in enumerate(images):
            if i:
                printer.newPage()
            image = QImage(page_image.rgba, page_image.width_px, page_image.height_px, QImage.Format_RGBA8888)
            page = painter.viewport()
            size = image.size().scaled(page.size(), Qt.KeepAspectRatio)
            painter.drawImage(QRect(page.x(), page.y(), size.width(), size.height()), image)
        painter.end()
        self._say(f"report sent to the printer ({len(images)} pages)")
