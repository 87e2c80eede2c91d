"""Dialogs and buttons the participant's keys cannot answer.

In laptop mode the participant flies with the keyboard (W/A/S/D, the arrows, Space...), and a
dialog that comes up during a run would otherwise take those keys: a Space on the focused "No"
of a question closed it, and the run went on unattended. What the experimenter answers during
a run is therefore an :class:`ExperimenterDialog`:

* none of its buttons takes the keyboard focus or is a default button, so Space, Return and
  Enter press nothing, and Escape does not close it either;
* it is answered with the mouse, or with its modified shortcuts: **Ctrl+Y** for the action,
  **Ctrl+N** for the way back;
* while it is up during a run, the stick keys still fly the swarm (its
  ``participantKeysFly`` property tells the console's key filter so), except in a text field
  the experimenter clicked into, which gets what is typed.
"""

from __future__ import annotations

from typing import Any

from PySide6.QtCore import Qt
from PySide6.QtGui import QKeyEvent, QKeySequence, QShortcut
from PySide6.QtWidgets import (
    QAbstractSpinBox,
    QComboBox,
    QDialog,
    QHBoxLayout,
    QKeySequenceEdit,
    QLineEdit,
    QPlainTextEdit,
    QPushButton,
    QTextEdit,
    QVBoxLayout,
    QWidget,
)

from widgets import style

ACCEPT_SHORTCUT = "Ctrl+Y"
REJECT_SHORTCUT = "Ctrl+N"
PARTICIPANT_KEYS_FLY = "participantKeysFly"  # the property the console's key filter reads


def experimenter_button(text: str) -> QPushButton:
    """A button only the mouse (or an explicit shortcut) presses: it never takes the keyboard
    focus and is never a default button, so participant keys cannot activate it."""
    b = QPushButton(text)
    b.setFocusPolicy(Qt.FocusPolicy.NoFocus)
    b.setAutoDefault(False)
    b.setDefault(False)
    return b


def is_text_entry(widget: QWidget | None) -> bool:
    """Whether typing into ``widget`` enters text (a line or text edit, a spin box, an editable
    combo box, a key-sequence field): keys then belong to it, never to the sticks."""
    if widget is None:
        return False
    if isinstance(widget, QLineEdit):
        return not widget.isReadOnly()
    if isinstance(widget, QTextEdit | QPlainTextEdit):
        return not widget.isReadOnly()
    if isinstance(widget, QAbstractSpinBox | QKeySequenceEdit):
        return True
    return isinstance(widget, QComboBox) and widget.isEditable()


class ExperimenterDialog(QDialog):
    """A modal question for the experimenter that participant keys cannot answer; see the
    module docstring. ``body`` is the layout above the buttons."""

    def __init__(
        self,
        title: str,
        accept_text: str,
        reject_text: str,
        parent: QWidget | None = None,
        *,
        text: str = "",
    ) -> None:
        super().__init__(parent)
        self.setWindowTitle(title)
        self.setProperty(PARTICIPANT_KEYS_FLY, True)
        self.accept_button = experimenter_button(f"{accept_text} ({ACCEPT_SHORTCUT})")
        self.reject_button = experimenter_button(f"{reject_text} ({REJECT_SHORTCUT})")
        self.accept_button.clicked.connect(self.accept)
        self.reject_button.clicked.connect(self.reject)
        for seq, slot in ((ACCEPT_SHORTCUT, self.accept), (REJECT_SHORTCUT, self.reject)):
            shortcut = QShortcut(QKeySequence(seq), self)
            shortcut.setContext(Qt.ShortcutContext.WindowShortcut)
            shortcut.activated.connect(slot)
        layout = QVBoxLayout(self)
        self.body = QVBoxLayout()
        if text:
            self.body.addWidget(style.wrap_label(text))
        layout.addLayout(self.body)
        hint = style.wrap_label(
            "Participant keys do not answer this question: click, or use the shortcuts.",
            color=style.MUTED_COLOR,
        )
        layout.addWidget(hint)
        row = QHBoxLayout()
        row.addStretch(1)
        row.addWidget(self.reject_button)
        row.addWidget(self.accept_button)
        layout.addLayout(row)

    def keyPressEvent(self, event: QKeyEvent) -> None:
        """Unmodified keys answer nothing (QDialog would close on Escape and press its default
        button on Return); modified ones reach the shortcuts."""
        event.accept()

    def closeEvent(self, event: Any) -> None:
        """Closing the window (its title bar) is the way back, as Cancel is."""
        self.setResult(QDialog.DialogCode.Rejected)
        super().closeEvent(event)


class QuestionDialog(ExperimenterDialog):
    """A yes/no :class:`ExperimenterDialog` with a text and no other fields."""

    def __init__(
        self, title: str, text: str, yes: str, no: str, parent: QWidget | None = None
    ) -> None:
        super().__init__(title, yes, no, parent, text=text)
        self.setMinimumWidth(460)
