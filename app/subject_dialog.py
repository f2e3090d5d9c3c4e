"""Adding and editing a subject (pseudonymous ID, mass, height, notes); the study validates and files it."""

from __future__ import annotations

from PySide6.QtWidgets import QDialog, QDialogButtonBox, QFormLayout, QLabel, QLineEdit

from core.errors import AnkleCamError, InputError
from core.study.store import validate_subject


class SubjectDialog(QDialog):
    """Add or edit a subject: pseudonymous ID, mass, height, notes. Mass and height start empty (never a default:
    they set the inertia and m g h); OK calls save(id, mass_kg, height_m, notes), which files it (validated by
    core.study.store) or raises, and then the reason is shown here and the dialog stays open."""

    def __init__(self, parent, save, subject=None):
        super().__init__(parent)
        self.save = save
        self.setWindowTitle("Edit subject" if subject else "Add subject")
        self.id_edit = QLineEdit(subject.id if subject else "")
        self.id_edit.setPlaceholderText("a code such as S01, not a name")
        self.id_edit.setReadOnly(subject is not None)  # trials are filed under it
        self.mass = QLineEdit(f"{subject.mass_kg:g}" if subject else "")
        self.mass.setPlaceholderText("kg, e.g. 72.5")
        self.height = QLineEdit(f"{subject.height_m:g}" if subject else "")
        self.height.setPlaceholderText("m, e.g. 1.78")
        self.notes = QLineEdit(subject.notes if subject else "")
        form = QFormLayout(self)
        form.addRow("Subject ID", self.id_edit)
        form.addRow("Mass (kg)", self.mass)
        form.addRow("Height (m)", self.height)
        form.addRow("Notes", self.notes)
        self.error = QLabel("")
        self.error.setObjectName("subjectError")
        self.error.setWordWrap(True)
        self.error.setStyleSheet("color: #b00020")
        self.error.setMinimumWidth(360)  # room for a whole sentence: a range error is read, not clipped
        form.addRow(self.error)
        self._refused = False  # OK was refused: from then on each edit says what is still wrong, or clears it
        for edit in (self.id_edit, self.mass, self.height):  # an error goes once what it named is corrected
            edit.textEdited.connect(self._recheck)
        buttons = QDialogButtonBox(QDialogButtonBox.Ok | QDialogButtonBox.Cancel)
        self.ok_button = buttons.button(QDialogButtonBox.Ok)
        buttons.accepted.connect(self.accept)
        buttons.rejected.connect(self.reject)
        form.addRow(buttons)

    @staticmethod
    def _number(text: str, what: str) -> float:
        try:
            return float(text.strip().replace(",", "."))
        except ValueError:
            raise InputError(f"enter the subject's {what}" if not text.strip() else
                             f"the {what} {text.strip()!r} is not a number") from None

    def _values(self) -> tuple[str, float, float]:
        return (self.id_edit.text().strip(), self._number(self.mass.text(), "mass in kg"),
                self._number(self.height.text(), "height in m"))

    def _recheck(self) -> None:
        """After an edit, once OK was refused: say what is still wrong, or nothing once all is right."""
        if not self._refused:
            return
        try:
            validate_subject(*self._values())
        except AnkleCamError as exc:
            self.error.setText(str(exc))
            return
        self.error.setText("")

    def accept(self) -> None:
        try:
            self.saved = self.save(*self._values(), self.notes.text())
        except AnkleCamError as exc:
            self._refused = True
            self.error.setText(str(exc))
            return
        super().accept()
