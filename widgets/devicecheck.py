"""The start screen's pre-session check panel: one button, a pass/fail table, the verdict.

Built from :mod:`devices.check`: the panel asks its starter for a
:class:`~devices.check.PendingCheck` (the main window binds it to the current rig), lets the event
loop run for the check window (the console keeps drawing and the devices keep streaming), then
finishes the check and shows one row per device and check, failures in red. ``checked`` carries
the :class:`~devices.check.CheckReport`, which the main window saves with the participant's
session (``checks/device-check.json``).

The table is as tall as its rows (compact rows, one line each), so a full check of the simulated
rig (17 rows) is read at a glance without scrolling; only a report taller than
:data:`MAX_SCREEN_SHARE` of the screen scrolls.
"""

from __future__ import annotations

from collections.abc import Callable

from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtGui import QBrush, QColor
from PySide6.QtWidgets import (
    QGroupBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QPushButton,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from devices.check import CHECK_S, CheckReport, PendingCheck
from widgets import style

VERDICT_COLOURS = {"pass": style.OK_COLOR, "FAIL": style.FAULT_COLOR, "info": style.INFO_COLOR}
MAX_SCREEN_SHARE = 0.5  # the table never takes more of the screen's height than this
ROW_PADDING_PX = 6  # a row is one line of text plus this


class DeviceCheckPanel(QGroupBox):
    """The check's button, table and verdict line."""

    checked = Signal(object)  # CheckReport

    def __init__(self, duration_s: float = CHECK_S, parent: QWidget | None = None) -> None:
        super().__init__("Pre-session device check", parent)
        self.duration_s = duration_s
        self._starter: Callable[[], PendingCheck] | None = None
        self._pending: PendingCheck | None = None
        self.report: CheckReport | None = None
        self.button = QPushButton(f"Check devices ({duration_s:g} s)")
        self.verdict = QLabel("Not checked yet: run the check before the participant arrives.")
        self.verdict.setWordWrap(True)
        self.table = QTableWidget(0, 5)
        self.table.setHorizontalHeaderLabels(["Device", "Check", "Value", "Expected", ""])
        self.table.verticalHeader().setVisible(False)
        self.table.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)
        header = self.table.horizontalHeader()
        header.setSectionResizeMode(QHeaderView.ResizeMode.ResizeToContents)
        header.setSectionResizeMode(2, QHeaderView.ResizeMode.Stretch)
        rows = self.table.verticalHeader()
        rows.setSectionResizeMode(QHeaderView.ResizeMode.Fixed)
        rows.setMinimumSectionSize(1)
        rows.setDefaultSectionSize(self.table.fontMetrics().height() + ROW_PADDING_PX)
        self.table.setWordWrap(False)
        self.table.setMinimumHeight(120)
        self.table.setVisible(False)
        row = QHBoxLayout()
        row.addWidget(self.button)
        row.addWidget(self.verdict, 1)
        layout = QVBoxLayout(self)
        layout.addLayout(row)
        layout.addWidget(self.table, 1)
        self.button.clicked.connect(self.start)
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setTimerType(Qt.TimerType.PreciseTimer)  # the window is the rate's divisor
        self._timer.timeout.connect(self._finish)

    def set_starter(self, starter: Callable[[], PendingCheck]) -> None:
        """What begins a check (the main window: ``lambda: start_check(rig)``)."""
        self._starter = starter

    @property
    def running(self) -> bool:
        return self._pending is not None

    def start(self) -> None:
        if self._starter is None or self._pending is not None:
            return
        self._pending = self._starter()
        self.button.setEnabled(False)
        self.verdict.setText(f"Checking the devices for {self.duration_s:g} s…")
        self._timer.start(round(self.duration_s * 1000))

    def _finish(self) -> None:
        pending, self._pending = self._pending, None
        self.button.setEnabled(True)
        if pending is None:
            return
        self.show_report(pending.finish())
        self.checked.emit(self.report)

    def cancel(self) -> None:
        """Forget a check in progress (the rig it watches is being replaced)."""
        self._timer.stop()
        self._pending = None
        self.button.setEnabled(True)

    def rows_height(self) -> int:
        """The table's height that shows every row: header, rows, frame, and a horizontal
        scroll bar if the columns need one."""
        t = self.table
        h = t.horizontalHeader().sizeHint().height() + 2 * t.frameWidth()
        h += sum(t.rowHeight(r) for r in range(t.rowCount()))
        if t.horizontalScrollBar().isVisible():
            h += t.horizontalScrollBar().sizeHint().height()
        return h

    def _fit_rows(self) -> None:
        """Make the table as tall as its rows, within :data:`MAX_SCREEN_SHARE` of the screen."""
        screen = self.screen()
        cap = round(screen.availableGeometry().height() * MAX_SCREEN_SHARE) if screen else 600
        height = min(self.rows_height(), cap)
        self.table.setMinimumHeight(height)
        self.table.setMaximumHeight(max(height, self.rows_height()))
        self.updateGeometry()

    def show_report(self, report: CheckReport) -> None:
        self.report = report
        self.table.setRowCount(len(report.items))
        for r, item in enumerate(report.items):
            values = (item.device, item.item, item.value, item.expected, item.verdict)
            for c, text in enumerate(values):
                cell = QTableWidgetItem(text)
                cell.setToolTip(text)
                if c == 4:
                    cell.setForeground(QBrush(QColor(VERDICT_COLOURS[item.verdict])))
                self.table.setItem(r, c, cell)
        self.table.setVisible(True)
        self._fit_rows()
        when = report.started_at.replace("T", " ").replace("+00:00", " UTC")
        if report.passed:
            self.verdict.setText(f"All {len(report.items)} checks passed ({report.mode}, {when}).")
            self.verdict.setStyleSheet(f"color: {VERDICT_COLOURS['pass']}; font-weight: bold;")
        else:
            first = report.failures[0]
            self.verdict.setText(
                f"{len(report.failures)} check(s) failed ({report.mode}, {when}); first: "
                f"{first.device} {first.item}: {first.value}"
            )
            self.verdict.setStyleSheet(f"color: {VERDICT_COLOURS['FAIL']}; font-weight: bold;")
