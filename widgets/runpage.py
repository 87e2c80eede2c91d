"""The run page: one run step of a block (free practice, practice traversal, recorded runs).

The page shows what the step is, the experimenter's instruction, the live monitor, and the
buttons of the run's life cycle: **Start**; while running **End free practice** (free practice:
the normal end) or **Abort run…** (asks for a reason, the partial log is kept and marked
aborted); when it ended, the outcome and either **Continue** (the step is complete) or
**Repeat run** (the step is flown again under a new run id). It emits requests and never runs
anything itself; the console's run controller answers them and calls :meth:`RunPage.set_state`.
"""

from __future__ import annotations

from dataclasses import dataclass

from PySide6.QtCore import Signal
from PySide6.QtWidgets import (
    QComboBox,
    QDialog,
    QDialogButtonBox,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QPushButton,
    QVBoxLayout,
    QWidget,
)

from sim.course import Course
from widgets import style
from widgets.monitor import MonitorFrame, MonitorView

READY, RUNNING, STOPPING, ENDED = "ready", "running", "stopping", "ended"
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


class AbortDialog(QDialog):
    """Asks why a run is aborted: a preset reason and optional free text."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setWindowTitle("Abort run")
        self.reason = QComboBox()
        self.reason.addItems(ABORT_REASONS)
        self.detail = QLineEdit()
        self.detail.setPlaceholderText("details (optional)")
        buttons = QDialogButtonBox(
            QDialogButtonBox.StandardButton.Ok | QDialogButtonBox.StandardButton.Cancel
        )
        buttons.button(QDialogButtonBox.StandardButton.Ok).setText("Abort run")
        buttons.accepted.connect(self.accept)
        buttons.rejected.connect(self.reject)
        layout = QVBoxLayout(self)
        layout.addWidget(
            QLabel("The partial log is kept and marked aborted; the run can be repeated.")
        )
        layout.addWidget(self.reason)
        layout.addWidget(self.detail)
        layout.addWidget(buttons)

    def text(self) -> str:
        d = self.detail.text().strip()
        return self.reason.currentText() + (f": {d}" if d else "")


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
    stop_requested = Signal(str)  # reason
    continue_requested = Signal()

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.info: RunStepInfo | None = None
        self.state = READY
        self.title = style.title_label("", 20)
        self.badge = QLabel("")
        self.help = style.wrap_label("")
        self.keyboard_help = style.wrap_label(
            "Keyboard: W/S forward/back, A/D left/right, ←/→ turn the view, ↑/↓ throttle "
            "(stays put; Space centres it), Q/E spacing.",
            color=style.MUTED_COLOR,
        )
        self.attempts = QLabel("")
        self.attempts.setStyleSheet("color: #a05a00;")
        self.monitor = MonitorView()
        self.start_button = QPushButton("Start")
        self.end_button = QPushButton("End free practice")
        self.abort_button = QPushButton("Abort run…")
        self.continue_button = QPushButton("Continue")
        self.repeat_button = QPushButton("Repeat run (new run id)")
        for b in (self.start_button, self.continue_button, self.repeat_button, self.end_button):
            b.setMinimumHeight(40)
        self.result = QLabel("")
        self.result.setWordWrap(True)
        self.result.setStyleSheet("font-weight: bold;")
        head = QHBoxLayout()
        head.addWidget(self.title, 1)
        head.addWidget(self.badge)
        buttons = QHBoxLayout()
        buttons.addWidget(self.result, 1)
        for b in (
            self.abort_button,
            self.end_button,
            self.repeat_button,
            self.start_button,
            self.continue_button,
        ):
            buttons.addWidget(b)
        layout = QVBoxLayout(self)
        layout.addLayout(head)
        layout.addWidget(self.help)
        layout.addWidget(self.keyboard_help)
        layout.addWidget(self.attempts)
        layout.addWidget(self.monitor, 1)
        layout.addLayout(buttons)
        self.start_button.clicked.connect(self.start_requested.emit)
        self.repeat_button.clicked.connect(self.start_requested.emit)
        self.continue_button.clicked.connect(self.continue_requested.emit)
        self.end_button.clicked.connect(self._end_practice)
        self.abort_button.clicked.connect(self._abort)
        self.set_state(READY)

    def show_step(self, info: RunStepInfo, course: Course) -> None:
        self.info = info
        self.title.setText(f"Block {info.block}: {info.title}")
        color = style.INTERFACE_COLORS.get(info.interface, "#444444")
        rec = "RECORDED" if info.recorded else "not recorded"
        self.badge.setText(f"{info.interface_label} · {info.course_id} · {rec}")
        self.badge.setStyleSheet(
            f"background: {color}; color: white; font-weight: bold; padding: 6px; border-radius: 4px;"
        )
        run = info.step_id.rsplit("run", 1)[-1] if info.kind == "recorded_run" else ""
        self.help.setText(
            KIND_HELP[info.kind].format(
                minutes=info.free_practice_s / 60.0, run=run, course=info.course_id
            )
        )
        self.keyboard_help.setVisible(info.keyboard)
        n = info.failed_attempts
        self.attempts.setText(
            f"{n} earlier attempt(s) of this step did not complete it (aborted or interrupted); "
            "their folders are kept."
            if n
            else ""
        )
        self.monitor.set_course(course)
        self.result.setText("")
        self.set_state(READY)

    def set_state(self, state: str, result: str = "", completed: bool = False) -> None:
        self.state = state
        free = self.info is not None and self.info.kind == "free_practice"
        self.start_button.setVisible(state == READY)
        self.end_button.setVisible(state in (RUNNING, STOPPING) and free)
        self.abort_button.setVisible(state in (RUNNING, STOPPING))
        self.end_button.setEnabled(state == RUNNING)
        self.abort_button.setEnabled(state == RUNNING)
        self.continue_button.setVisible(state == ENDED and completed)
        self.repeat_button.setVisible(state == ENDED and not completed)
        if state == STOPPING:
            self.result.setText("Stopping the run…")
        elif state in (READY, RUNNING):
            self.result.setText("")
        if result:
            self.result.setText(result)
            self.result.setStyleSheet(
                f"font-weight: bold; color: {style.OK_COLOR if completed else '#a05a00'};"
            )

    def show_frame(self, frame: MonitorFrame) -> None:
        self.monitor.show_frame(frame)

    def _end_practice(self) -> None:
        self.stop_requested.emit("free practice ended by the experimenter")

    def _abort(self) -> None:
        reason = ask_abort_reason(self)
        if reason is None:
            return
        self.stop_requested.emit(reason)
