"""The File menu: open another study, make a new one, the recent studies (this user's), the reports, Quit.
Switching studies is refused while a trial is in hand (core's state machine says when); the window closes and
the launcher opens the app again on the study chosen. Where file dialogs start is remembered per user."""

from __future__ import annotations

import os
from pathlib import Path

from PySide6.QtCore import QSettings, Qt
from PySide6.QtGui import QKeySequence
from PySide6.QtWidgets import QFileDialog

from app.camera_picker import SETTINGS
from core.errors import AnkleCamError
from core.study.session import Action, allows
from core.study.store import Study

RECENT_STUDIES = 6


def recent_studies() -> list[str]:
    """The study folders this user opened last, newest first: a folder that is there but belongs to another
    user (another account's study in the same settings) is not listed; one that is missing is (its drive may
    be unplugged), and opening it says so."""
    value = QSettings(*SETTINGS).value("recent_studies", [])
    values = [value] if isinstance(value, str) else list(value or [])
    return [v for v in values if isinstance(v, str) and _this_users(v)][:RECENT_STUDIES]


def _this_users(folder: str) -> bool:
    try:
        owner = os.stat(folder).st_uid
    except OSError:
        return True  # missing (listed, and refused when chosen) or unreadable (said when opened)
    return not hasattr(os, "getuid") or owner == os.getuid()


def remember_study(folder: str) -> None:
    folder = str(Path(folder).resolve())
    QSettings(*SETTINGS).setValue("recent_studies", [folder] + [v for v in recent_studies() if v != folder])


def last_folder(default: Path) -> str:
    """Where the last file dialog was answered (a study, a report), else `default`: the next one starts there."""
    value = QSettings(*SETTINGS).value("last_folder", "")
    return value if isinstance(value, str) and value and Path(value).is_dir() else str(default)


def remember_folder(folder: str | Path) -> None:
    QSettings(*SETTINGS).setValue("last_folder", str(Path(folder)))


def study_not_found_text(folder: str | Path) -> str:
    return f"{folder}: not found: is the drive connected? (nothing was created there)"


class StudyMenu:
    """window: the main window (its menu bar, notice(), study_switch_requested, close); reports: the
    ReportsPresenter; say(text): the trial panel's message line."""

    def __init__(self, window, study, service, reports, say):
        self.window, self.study, self.service, self.say = window, study, service, say
        menu = window.menuBar().addMenu("&File")
        open_action = menu.addAction("&Open study...")
        open_action.setShortcut(QKeySequence.Open)
        open_action.triggered.connect(lambda: self.open_study())
        new_action = menu.addAction("&New study...")
        new_action.setShortcut(QKeySequence.New)
        new_action.triggered.connect(lambda: self.new_study())
        self.recent_menu = menu.addMenu("Recent studies")
        self.recent_menu.aboutToShow.connect(self._fill_recent)
        menu.addSeparator()
        for kind, text in (("csv", "&Export CSV report..."), ("pdf", "Export &PDF report..."),
                           ("print", "P&rint report...")):
            action = menu.addAction(text)
            action.triggered.connect(lambda _=False, kind=kind: reports.export_report(kind))
        menu.addSeparator()
        self.quit_action = menu.addAction("&Quit")
        # the platform's own Quit keys, and Ctrl+Q wherever the platform has none (Cmd+Q on a Mac)
        keys = [k for k in QKeySequence.keyBindings(QKeySequence.Quit) if not k.isEmpty()]
        self.quit_action.setShortcuts(keys or [QKeySequence("Ctrl+Q")])
        self.quit_action.setShortcutContext(Qt.ApplicationShortcut)
        self.quit_action.triggered.connect(window.close)
        remember_study(str(study.folder))

    def _fill_recent(self) -> None:
        self.recent_menu.clear()
        here = str(self.study.folder.resolve())
        for folder in recent_studies():
            if folder != here:
                missing = not Path(folder).exists()
                action = self.recent_menu.addAction(folder + (" (not found)" if missing else ""))
                action.triggered.connect(lambda _=False, folder=folder: self.open_study(folder))
        if self.recent_menu.isEmpty():
            self.recent_menu.addAction("(none yet)").setEnabled(False)

    def _busy_with_a_trial(self) -> bool:
        if not allows(self.service.state, Action.SWITCH_STUDY):
            self.say(f"a trial is {self.service.state.value}: finish it before opening another study")
            return True
        return False

    def open_study(self, folder: str | None = None) -> bool:
        """Switch to another, existing study (a folder with its study.sqlite): checked to open here first, then
        this window closes and the app opens again on it. Nothing is ever created here (File > New study... does
        that): a missing folder is refused with its path. Refused while a trial is recording or analysing."""
        if self._busy_with_a_trial():
            return False
        if folder is None:
            folder = QFileDialog.getExistingDirectory(self.window, "Open a study folder",
                                                      last_folder(self.study.folder.parent))
            if not folder:
                return False
            remember_folder(Path(folder).parent)
        if not Path(folder).exists():
            self.say(study_not_found_text(folder))
            self.window.notice("Study not found", study_not_found_text(folder))
            return False
        return self._switch_to(folder, create=False)

    def new_study(self) -> bool:
        """File > New study...: a new folder, named in a dialog, made into an empty study; then the app opens on
        it. An existing folder that is not empty is refused (a study is never made over other files)."""
        if self._busy_with_a_trial():
            return False
        path, _ = QFileDialog.getSaveFileName(self.window, "New study: name its folder",
                                              last_folder(self.study.folder.parent))
        if not path:
            return False
        folder = Path(path)
        remember_folder(folder.parent)
        if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
            self.window.notice("Study not created", f"{folder} already exists and is not an empty folder: choose a "
                                                    "new name (to open an existing study, use File > Open study...)")
            return False
        if not folder.parent.is_dir():
            self.window.notice("Study not created", study_not_found_text(folder.parent))
            return False
        return self._switch_to(str(folder), create=True)

    def _switch_to(self, folder: str, *, create: bool) -> bool:
        if Path(folder).resolve() == self.study.folder.resolve():
            self.say(f"{folder} is the study already open")
            return False
        try:
            Study(folder, create=create).close()  # opens it, and lets go at once: the new window takes it
        except AnkleCamError as exc:
            hint = "" if create else "\n\nTo start a study there, use File > New study..."
            self.window.notice("Study not opened", f"{folder} cannot be opened as a study:\n{exc}{hint}")
            return False
        remember_study(folder)
        self.window.study_switch_requested.emit(str(folder))
        self.window.close()
        return True
