"""The session outline: every protocol step with its state (done, current, to do).

:class:`SessionOutline` takes a :class:`widgets.models.SessionModel` and redraws whenever the
model says it changed; it is read-only (the protocol decides the order, not the experimenter).
"""

from __future__ import annotations

from PySide6.QtCore import Qt
from PySide6.QtGui import QBrush, QFont
from PySide6.QtWidgets import QLabel, QListWidget, QListWidgetItem, QVBoxLayout, QWidget

from widgets import style
from widgets.models import CURRENT, DONE, SessionModel

MARKS = {DONE: "✓", CURRENT: "▶", "todo": "·"}


class SessionOutline(QWidget):
    def __init__(self, model: SessionModel, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.model = model
        self.header = QLabel("")
        self.header.setWordWrap(True)
        self.header.setStyleSheet("font-weight: bold;")
        self.progress = QLabel("")
        self.progress.setWordWrap(True)
        self.progress.setStyleSheet(f"color: {style.MUTED_COLOR};")
        self.list = QListWidget()
        self.list.setSelectionMode(QListWidget.SelectionMode.NoSelection)
        self.list.setFocusPolicy(Qt.FocusPolicy.NoFocus)
        # The dock is narrow (290 px): long step names wrap onto a second line instead of
        # running on behind a horizontal scrollbar; every item also carries its full name as a
        # tooltip. Adjust re-lays the items out (new wrap points) when the dock is resized.
        self.list.setWordWrap(True)
        self.list.setTextElideMode(Qt.TextElideMode.ElideNone)
        self.list.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        self.list.setResizeMode(QListWidget.ResizeMode.Adjust)
        self.list.setUniformItemSizes(False)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(4, 4, 4, 4)
        layout.addWidget(self.header)
        layout.addWidget(self.progress)
        layout.addWidget(self.list, 1)
        model.changed.connect(self.redraw)
        self.redraw()

    def redraw(self) -> None:
        m = self.model
        self.list.clear()
        p = m.participant
        if p is None:
            self.header.setText("No participant")
            self.progress.setText("Register or resume a participant on the start screen.")
            return
        order = " → ".join(p.condition_order)
        self.header.setText(f"{p.id}" + (" (synthetic)" if p.synthetic else ""))
        self.progress.setText(f"order: {order}\n{m.progress_text()}")
        block = None
        for step in m.steps:
            if step.block != block and step.block is not None:
                block = step.block
                sep = QListWidgetItem(f"Block {block}: {step.interface}")
                sep.setFlags(Qt.ItemFlag.NoItemFlags)
                f = QFont()
                f.setBold(True)
                sep.setFont(f)
                sep.setForeground(
                    QBrush(
                        style.qcolor(
                            style.readable_on_white(
                                style.INTERFACE_COLORS.get(
                                    step.interface or "", style.NO_INTERFACE_COLOR
                                )
                            )
                        )
                    )
                )
                self.list.addItem(sep)
            elif step.block is None and block is not None:
                block = None
            state = m.state(step)
            n_failed = len(m.failed_attempts(step.id))
            n_redo = len(m.redos(step.id))
            notes = []
            if n_failed:
                notes.append(f"{n_failed} invalid attempt{'s' if n_failed != 1 else ''}")
            if n_redo:
                notes.append(f"redone{f' {n_redo}x' if n_redo > 1 else ''}")
            extra = f"  ({', '.join(notes)})" if notes else ""
            item = QListWidgetItem(f"{MARKS[state]}  {step.title}{extra}")
            item.setToolTip(f"{step.title}{extra}")
            item.setData(Qt.ItemDataRole.UserRole, step.id)
            item.setData(Qt.ItemDataRole.UserRole + 1, state)
            if state == DONE:
                item.setForeground(QBrush(style.qcolor(style.OK_COLOR)))
            elif state == CURRENT:
                f = QFont()
                f.setBold(True)
                item.setFont(f)
                item.setBackground(QBrush(style.qcolor(style.HIGHLIGHT_BACKGROUND)))
            else:
                item.setForeground(QBrush(style.qcolor(style.MUTED_COLOR)))
            self.list.addItem(item)

    def states(self) -> dict[str, str]:
        """Step id -> state as shown (tests)."""
        out = {}
        for i in range(self.list.count()):
            item = self.list.item(i)
            sid = item.data(Qt.ItemDataRole.UserRole)
            if sid:
                out[sid] = item.data(Qt.ItemDataRole.UserRole + 1)
        return out
