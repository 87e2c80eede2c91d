"""The run page: one run step of a block (free practice, practice traversal, recorded runs).

The page shows what the step is, the experimenter's instruction, the live monitor, and the
buttons of the run's life cycle: **Start**; while running **End free practice** (free practice:
its normal end) or **Abort run…** (asks for a reason, the partial log is kept and marked
aborted); when it ended, the outcome and either **Continue** (the run was valid and completed
the step) or **Repeat run** (the default) and **Keep as recorded…** (an invalid run kept with the
experimenter's reason). It emits requests and never runs anything itself; the console's run
controller answers them and calls :meth:`RunPage.set_state`.

Participant keys never press these buttons: none takes the keyboard focus or is a default
button, so Space or Return (which fly the swarm in laptop mode) cannot start or continue a run.
The experimenter uses the mouse or the explicit shortcuts ``Ctrl+Return`` (Start, Repeat or
Continue, whichever is offered) and ``Ctrl+.`` (End free practice). Both work from whichever
console window is active (the FPV mirror's too), but not through a modal dialog.

The buttons that end a run (**End free practice**, **Abort run…**) sit at the left end of the
row, Start and Continue at the right, so a second click on Start never lands on them; and they
ignore clicks (and ``Ctrl+.``) for their first :data:`ARM_DELAY_S` after they appear. Between the
click on Start and the first tick the page is ``starting``: it says so at once, and when the
simulation is still being prepared (the first Start after an install, :mod:`study.running.warmup`) it
says "preparing…" and the run starts when that is done.

Before Start the page shows the live input and the command it would deliver, and Start is
disabled, with the reason, while that command is not neutral (an RC-style throttle warning).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtGui import QKeySequence, QShortcut
from PySide6.QtWidgets import (
    QComboBox,
    QDialog,
    QDialogButtonBox,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QSizePolicy,
    QVBoxLayout,
    QWidget,
)

from sim.course import Course
from widgets import style
from widgets.dialogs import ExperimenterDialog, experimenter_button
from widgets.monitor import MonitorFrame, MonitorView

log = logging.getLogger(__name__)

READY, STARTING, RUNNING, STOPPING, ENDED = "ready", "starting", "running", "stopping", "ended"
ARM_DELAY_S = 1.0  # End and Abort ignore clicks this long after they appear
ABORT_REASONS = (
    "participant asked to stop",
    "participant unwell (motion sickness)",
    "device problem",
    "tracking lost",
    "experimenter error",
    "other",
)


@dataclass(frozen=True)
class RunStepInfo:
    """What the page says about the step."""

    step_id: str
    title: str
    kind: str  # free_practice, practice_run, recorded_run
    interface: str
    interface_label: str
    course_id: str
    block: int
    recorded: bool
    failed_attempts: int = 0
    free_practice_s: float = 180.0
    keyboard: bool = False  # the keyboard flies (laptop mode)


class AbortDialog(ExperimenterDialog):
    """Asks why a run is aborted: a preset reason and optional free text. It comes up during a
    run, so participant keys answer nothing (:class:`widgets.dialogs.ExperimenterDialog`): the
    experimenter clicks, or presses Ctrl+Y (abort) or Ctrl+N (keep flying)."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__("Abort run", "Abort run", "Keep flying", parent)
        self.reason = QComboBox()
        self.reason.addItems(ABORT_REASONS)
        self.reason.setFocusPolicy(Qt.FocusPolicy.ClickFocus)  # the arrow keys stay the sticks'
        self.detail = QLineEdit()
        self.detail.setPlaceholderText("details (optional; click here to type)")
        self.detail.setFocusPolicy(Qt.FocusPolicy.ClickFocus)
        self.body.addWidget(
            QLabel("The partial log is kept and marked aborted; the run can be repeated.")
        )
        self.body.addWidget(self.reason)
        self.body.addWidget(self.detail)

    def text(self) -> str:
        d = self.detail.text().strip()
        return self.reason.currentText() + (f": {d}" if d else "")


class KeepDialog(QDialog):
    """Asks why an invalid run is kept as recorded (required free text)."""

    def __init__(self, why_invalid: str, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setWindowTitle("Keep the run as recorded")
        self.setMinimumWidth(520)
        self.reason = QLineEdit()
        self.reason.setPlaceholderText("why this run counts although it is not valid (required)")
        buttons = QDialogButtonBox(
            QDialogButtonBox.StandardButton.Ok | QDialogButtonBox.StandardButton.Cancel
        )
        self.ok = buttons.button(QDialogButtonBox.StandardButton.Ok)
        self.ok.setText("Keep as recorded")
        self.ok.setEnabled(False)
        self.reason.textChanged.connect(lambda t: self.ok.setEnabled(bool(t.strip())))
        buttons.accepted.connect(self.accept)
        buttons.rejected.connect(self.reject)
        layout = QVBoxLayout(self)
        layout.addWidget(
            style.wrap_label(
                f"This run is not valid ({why_invalid}). Kept as recorded, it completes the step "
                "and the analysis uses it; the report lists it with your reason."
            )
        )
        layout.addWidget(self.reason)
        layout.addWidget(buttons)


def ask_keep_reason(parent: QWidget | None, why_invalid: str) -> str | None:
    """The experimenter's reason to keep an invalid run, or None (tests replace this)."""
    dialog = KeepDialog(why_invalid, parent)
    if dialog.exec() != QDialog.DialogCode.Accepted:
        return None
    return dialog.reason.text().strip() or None


def ask_abort_reason(parent: QWidget | None) -> str | None:
    """The experimenter's reason for an abort, or None when they cancel (tests replace this)."""
    dialog = AbortDialog(parent)
    if dialog.exec() != QDialog.DialogCode.Accepted:
        return None
    return dialog.text()


KIND_HELP = {
    "free_practice": (
        "Free practice on the practice course: the participant manoeuvres freely while you give "
        "the standardised guidance. End it when the participant is familiar with the controls "
        "(suggested about {minutes:.0f} min). Not recorded."
    ),
    "practice_run": (
        "One full traversal of the practice course, not recorded. Remind the participant: "
        "complete the course quickly, pass near gate centres, collect stars, avoid crashes and "
        "disconnections."
    ),
    "recorded_run": (
        "Recorded run {run} of this block on {course}. The participant sees only the FPV. "
        "Start when the participant is ready."
    ),
}


class RunPage(QWidget):
    start_requested = Signal()
    stop_requested = Signal(str)  # reason (abort)
    end_requested = Signal()  # free practice: its normal end
    continue_requested = Signal()
    keep_requested = Signal(str)  # the experimenter's reason

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.info: RunStepInfo | None = None
        self.state = READY
        self.completed = False
        self.why_invalid = ""
        self.start_blocked = ""
        self.title = style.title_label("", 20)
        self.badge = QLabel("")
        self.help = style.wrap_label("")
        self.keyboard_help = style.wrap_label(
            "Keyboard: W/S forward/back, A/D left/right, ←/→ turn the view, ↑/↓ throttle "
            "(stays put; Space centres it), Q/E spacing.",
            color=style.MUTED_COLOR,
        )
        self.shortcut_help = style.wrap_label("", color=style.MUTED_COLOR)
        self.attempts = QLabel("")
        self.attempts.setStyleSheet(f"color: {style.WARN_COLOR};")
        # Both lines wrap and never widen the window (a long unwrapped label would).
        self.inputs = style.wrap_label("")
        self.inputs.setStyleSheet("font-family: monospace;")
        self.blocked = style.wrap_label("", color=style.FAULT_COLOR)
        # The timing line changes during a run: a fixed height of two lines (the loop's, the
        # inputs' and the display's figures wrap there, never cut off), so a new text does not
        # re-lay out the page (which holds the GIL on the GUI thread: tick jitter).
        self.timing = QLabel("")
        self.timing.setWordWrap(True)
        self.timing.setAlignment(Qt.AlignmentFlag.AlignLeft | Qt.AlignmentFlag.AlignTop)
        self.timing.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Fixed)
        self.timing.setFixedHeight(2 * self.timing.fontMetrics().lineSpacing() + 4)
        for label in (self.inputs, self.blocked):
            label.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        self.monitor = MonitorView()
        self.start_button = experimenter_button("Start")
        self.end_button = experimenter_button("End free practice")
        self.abort_button = experimenter_button("Abort run…")
        self.continue_button = experimenter_button("Continue")
        self.repeat_button = experimenter_button("Repeat run (new run id)")
        self.keep_button = experimenter_button("Keep as recorded…")
        for b in (self.start_button, self.continue_button, self.repeat_button, self.end_button):
            b.setMinimumHeight(40)
        self.result = QLabel("")
        self.result.setWordWrap(True)
        self.result.setStyleSheet("font-weight: bold;")
        self.flags = style.wrap_label("", color=style.WARN_COLOR)
        self.flags.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        head = QHBoxLayout()
        head.addWidget(self.title, 1)
        head.addWidget(self.badge)
        # The buttons that end a run at the left, the ones that start or go on at the right:
        # a second click on Start never lands on End or Abort.
        buttons = QHBoxLayout()
        buttons.addWidget(self.end_button)
        buttons.addWidget(self.abort_button)
        buttons.addWidget(self.result, 1)
        for b in (self.keep_button, self.repeat_button, self.start_button, self.continue_button):
            buttons.addWidget(b)
        # End and Abort ignore clicks this long after a run starts (:data:`ARM_DELAY_S`; a scripted
        # session, which never double-clicks, shortens it: app.scripted).
        self.arm_delay_s = ARM_DELAY_S
        self.clock: Callable[[], float] = time.monotonic
        self._armed_at = float("inf")  # when End and Abort take clicks (inf: not running)
        self.arm_timer = QTimer(self)
        self.arm_timer.setSingleShot(True)
        self.arm_timer.timeout.connect(self._arm)
        layout = QVBoxLayout(self)
        layout.addLayout(head)
        layout.addWidget(self.help)
        layout.addWidget(self.keyboard_help)
        layout.addWidget(self.shortcut_help)
        layout.addWidget(self.attempts)
        layout.addWidget(self.monitor, 1)
        layout.addWidget(self.inputs)
        layout.addWidget(self.timing)
        layout.addWidget(self.blocked)
        layout.addWidget(self.flags)
        layout.addLayout(buttons)
        self.start_button.clicked.connect(self._start)
        self.repeat_button.clicked.connect(self._start)
        self.continue_button.clicked.connect(self.continue_requested.emit)
        self.end_button.clicked.connect(self._end_practice)
        self.abort_button.clicked.connect(self._abort)
        self.keep_button.clicked.connect(self._keep)
        # Application-wide: they work with the FPV mirror or the lab settings window active,
        # never through a modal dialog (Qt's application shortcuts respect modality).
        self.primary_shortcut = QShortcut(QKeySequence("Ctrl+Return"), self)
        self.primary_shortcut.setContext(Qt.ShortcutContext.ApplicationShortcut)
        self.primary_shortcut.activated.connect(self.primary_action)
        self.end_shortcut = QShortcut(QKeySequence("Ctrl+."), self)
        self.end_shortcut.setContext(Qt.ShortcutContext.ApplicationShortcut)
        self.end_shortcut.activated.connect(self._end_practice)
        self.set_state(READY)

    def show_step(self, info: RunStepInfo, course: Course) -> None:
        self.info = info
        self.title.setText(f"Block {info.block}: {info.title}")
        color = style.INTERFACE_COLORS.get(info.interface, style.NO_INTERFACE_COLOR)
        rec = "RECORDED" if info.recorded else "not recorded"
        self.badge.setText(f"{info.interface_label} · {info.course_id} · {rec}")
        self.badge.setStyleSheet(
            f"background: {color}; color: {style.text_on(color)}; font-weight: bold; padding: 6px;"
            " border-radius: 4px;"
        )
        run = info.step_id.rsplit("run", 1)[-1] if info.kind == "recorded_run" else ""
        self.help.setText(
            KIND_HELP[info.kind].format(
                minutes=info.free_practice_s / 60.0, run=run, course=info.course_id
            )
        )
        self.keyboard_help.setVisible(info.keyboard)
        shortcuts = "Experimenter: Ctrl+Return starts, repeats or continues"
        if info.kind == "free_practice":
            shortcuts += "; Ctrl+. ends free practice"
        self.shortcut_help.setText(shortcuts + ".")
        n = info.failed_attempts
        self.attempts.setText(
            f"{n} earlier attempt(s) of this step did not count (invalid, aborted or "
            "interrupted); their folders are kept."
            if n
            else ""
        )
        self.monitor.set_course(course)
        self.result.setText("")
        self.set_state(READY)

    # ---- what the controller tells the page -------------------------------------------------
    def set_state(
        self,
        state: str,
        result: str = "",
        completed: bool = False,
        *,
        why_invalid: str = "",
        flags: list[str] | None = None,
    ) -> None:
        """Show the run in ``state``: the buttons it offers, the outcome line (``result``, ok
        when ``completed``) and the run's quality ``flags`` (None: leave them as they are)."""
        self._arm_on(state)
        self.state = state
        self.completed = completed
        self.why_invalid = why_invalid
        self._show_buttons()
        if state == STARTING:
            self.result.setText(result or "Starting the run…")
            self.result.setStyleSheet(f"font-weight: bold; color: {style.MUTED_COLOR};")
            self.flags.setText("")
        else:
            self._show_outcome(result, flags)

    def _arm_on(self, state: str) -> None:
        """A run that starts arms End and Abort after :attr:`arm_delay_s`; any other state
        disarms them."""
        if state == RUNNING and self.state != RUNNING:
            self._armed_at = self.clock() + self.arm_delay_s
            self.arm_timer.start(round(self.arm_delay_s * 1000))
        elif state != RUNNING:
            self._armed_at = float("inf")
            self.arm_timer.stop()

    def _show_buttons(self) -> None:
        """Which buttons (and lines) the page's state offers, and which take clicks."""
        state, completed = self.state, self.completed
        free = self.info is not None and self.info.kind == "free_practice"
        running = state in (RUNNING, STOPPING)
        redo = state == ENDED and not completed
        visible = (
            (self.start_button, state == READY),
            (self.end_button, running and free),
            (self.abort_button, running),
            (self.continue_button, state == ENDED and completed),
            (self.repeat_button, redo),
            (self.keep_button, redo and bool(self.why_invalid)),
            (self.blocked, state in (READY, ENDED) and bool(self.start_blocked)),
            (self.inputs, state != RUNNING),
        )
        for widget, shown in visible:
            widget.setVisible(shown)
        self.start_button.setEnabled(state == READY and not self.start_blocked)
        self.end_button.setEnabled(self.ending_armed)
        self.abort_button.setEnabled(self.ending_armed)
        self.repeat_button.setEnabled(not self.start_blocked)

    def _show_outcome(self, result: str, flags: list[str] | None) -> None:
        """The outcome line and the quality flags outside ``starting``: cleared when a run is
        ready or running, "Stopping the run…" while it stops, then ``result`` when given."""
        if self.state == STOPPING:
            self.result.setText("Stopping the run…")
        elif self.state in (READY, RUNNING):
            self.result.setText("")
            self.flags.setText("")
        if result:
            color = style.OK_COLOR if self.completed else style.WARN_COLOR
            self.result.setText(result)
            self.result.setStyleSheet(f"font-weight: bold; color: {color};")
        if flags is not None:
            self.flags.setText("Timing/input quality: " + "; ".join(flags) + "." if flags else "")

    @property
    def ending_armed(self) -> bool:
        """End and Abort take clicks: the run has gone on for :attr:`arm_delay_s`."""
        return self.state == RUNNING and self.clock() >= self._armed_at

    def _arm(self) -> None:
        if self.state == RUNNING:
            if not self.ending_armed:  # a slow timer: check again when the delay is over
                self.arm_timer.start(max(1, round((self._armed_at - self.clock()) * 1000)))
                return
            self.end_button.setEnabled(True)
            self.abort_button.setEnabled(True)

    def set_preview(self, text: str, blocking: str) -> None:
        """The live input before a run, and why Start is refused now ("" when it is not)."""
        self.inputs.setText(text)
        self.start_blocked = blocking
        self.blocked.setText(f"Start is blocked: {blocking}." if blocking else "")
        self.blocked.setVisible(self.state in (READY, ENDED) and bool(blocking))
        self.start_button.setEnabled(self.state == READY and not blocking)
        self.repeat_button.setEnabled(not blocking)

    def set_timing(self, text: str, warn: bool) -> None:
        """The run's live timing line (late ticks, faults); only what changed is touched."""
        if self.timing.text() != text:
            self.timing.setText(text)
        sheet = f"color: {style.FAULT_COLOR if warn else style.MUTED_COLOR};"
        if self.timing.styleSheet() != sheet:
            self.timing.setStyleSheet(sheet)

    def release(self) -> None:
        """The page is being replaced: give back the monitor's buffers now (Qt deletes the
        widget later, when control returns to the event loop)."""
        self.monitor.release()

    def show_frame(self, frame: MonitorFrame) -> None:
        self.monitor.show_frame(frame)

    # ---- the experimenter's actions ---------------------------------------------------------
    def primary_action(self) -> None:
        """Ctrl+Return: the button the page offers now (Start, Repeat or Continue)."""
        for b in (self.start_button, self.repeat_button, self.continue_button):
            if b.isVisible() and b.isEnabled():
                b.click()
                return

    def _start(self) -> None:
        if self.state not in (READY, ENDED) or self.start_blocked:
            return
        if self.state == ENDED and self.completed:
            return
        self.start_requested.emit()

    def _end_practice(self) -> None:
        free = self.info is not None and self.info.kind == "free_practice"
        if not (free and self.state == RUNNING):
            return
        if not self.ending_armed:
            log.info(
                "End free practice ignored: the run started less than %g s ago", self.arm_delay_s
            )
            return
        self.end_requested.emit()

    def _abort(self) -> None:
        if not self.ending_armed:
            log.info("Abort ignored: the run started less than %g s ago", self.arm_delay_s)
            return
        reason = ask_abort_reason(self)
        if reason is None:
            return
        self.stop_requested.emit(reason)

    def _keep(self) -> None:
        if self.state != ENDED or self.completed or not self.why_invalid:
            return
        reason = ask_keep_reason(self, self.why_invalid)
        if reason:
            self.keep_requested.emit(reason)
