"""The participant's own view: a questionnaire alone, filling a screen, in large type.

The participant answers the NASA-TLX, the SUS and the final questions on screen. They get the
page alone, in a window of its own that fills the second screen when there is one, else the
console's screen: no session outline, no menu, no status bar, nothing of the experimenter's.
Everything is at :data:`PARTICIPANT_VIEW_PT` or larger, and every control works with the mouse
or a touch screen.

The console puts a page here with :meth:`ParticipantView.present` and takes it back with
:meth:`ParticipantView.take_back`: after Submit (the console shows the next step's page) or when
the experimenter leaves the view early, which only a modified shortcut
(:data:`LEAVE_SHORTCUT`) or the console's menu does. A participant key never leaves it: Escape
and closing the window do nothing.
"""

from __future__ import annotations

import logging
from typing import Any

from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QCloseEvent, QGuiApplication, QKeyEvent, QKeySequence, QShortcut
from PySide6.QtWidgets import QApplication, QScrollArea, QVBoxLayout, QWidget

from widgets import style

log = logging.getLogger(__name__)

LEAVE_SHORTCUT = "Ctrl+Shift+E"
PARTICIPANT_VIEW_PT = style.PARTICIPANT_VIEW_PT  # the view's base type (items: 18 pt or more)
MARGIN_PX = 48


def participant_screen(console: QWidget | None) -> Any:
    """The screen the participant's view goes to: the first one that is not the console's,
    else the console's own (else the primary)."""
    screens = QGuiApplication.screens()
    own = console.screen() if console is not None else QGuiApplication.primaryScreen()
    for s in screens:
        if s is not own:
            return s
    return own


class ParticipantView(QWidget):
    """A top-level window that shows one participant-facing page at a time; see the module
    docstring. ``leave_requested`` is the experimenter's shortcut."""

    leave_requested = Signal()

    def __init__(self, console: QWidget | None = None) -> None:
        super().__init__(None)
        self.console = console
        self.setObjectName("participant-view")
        self.setWindowTitle("Questionnaire")
        self.setFont(style.participant_font(PARTICIPANT_VIEW_PT))
        self.page: QWidget | None = None
        self.scroll_area = QScrollArea()
        self.scroll_area.setWidgetResizable(True)
        self.scroll_area.setFrameShape(QScrollArea.Shape.NoFrame)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(MARGIN_PX, MARGIN_PX // 2, MARGIN_PX, MARGIN_PX // 2)
        layout.addWidget(self.scroll_area)
        self.leave_shortcut = QShortcut(QKeySequence(LEAVE_SHORTCUT), self)
        self.leave_shortcut.setContext(Qt.ShortcutContext.WindowShortcut)
        self.leave_shortcut.activated.connect(self.leave_requested.emit)
        self._allow_close = False

    @property
    def showing(self) -> bool:
        return self.page is not None and self.isVisible()

    def present(self, page: QWidget) -> None:
        """Show ``page`` alone, full screen on :func:`participant_screen`."""
        old = self.take_back()
        if old is not None and old is not page:
            log.debug("participant view: %s replaced", type(old).__name__)
        self.page = page
        style.reparent_keeping_fonts(
            page, lambda: self.scroll_area.setWidget(page), PARTICIPANT_VIEW_PT
        )
        screen = participant_screen(self.console)
        self.winId()
        handle = self.windowHandle()
        if handle is not None and screen is not None:
            handle.setScreen(screen)
            self.setGeometry(screen.geometry())
        self.showFullScreen()
        self.raise_()
        self.activateWindow()

    def take_back(self) -> QWidget | None:
        """Hide the view and give its page back (unparented; None when it had none)."""
        page = self.page
        self.page = None
        # The view goes first, with the page still in it: a page made a window of its own
        # while it held the focus would become the application's active window.
        if self.isVisible():
            self.hide()
        if page is not None:
            focus = QApplication.focusWidget()
            if focus is not None and page.isAncestorOf(focus):
                focus.clearFocus()
            page.hide()
            self.scroll_area.takeWidget()
            page.setParent(None)
        return page

    def keyPressEvent(self, event: QKeyEvent) -> None:
        """Escape leaves nothing (QWidget would pass it on to the console)."""
        if event.key() == Qt.Key.Key_Escape:
            event.accept()
            return
        super().keyPressEvent(event)

    def close_for_good(self) -> None:
        self._allow_close = True
        self.take_back()
        self.close()

    def closeEvent(self, event: QCloseEvent) -> None:
        """The window manager's close (Alt+F4, the title bar) does not leave the view; the
        experimenter's shortcut or menu does."""
        if self._allow_close:
            super().closeEvent(event)
            return
        event.ignore()
