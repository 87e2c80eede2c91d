"""The start screen: the results root, the device configuration, registering a new participant
(the next free id suggested, the starting interface the ledger assigns shown before registering)
and resuming one (every participant with their progress), and opening a recorded run for replay.

:class:`StartPage` reads a :class:`study.records.participants.ResultsRoot` (``refresh()`` after any change)
and emits what the experimenter asks for; the console does it.
"""

from __future__ import annotations

import logging
import secrets
from pathlib import Path
from typing import Any

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QDialog,
    QDialogButtonBox,
    QFileDialog,
    QFormLayout,
    QGroupBox,
    QHBoxLayout,
    QInputDialog,
    QLabel,
    QLineEdit,
    QPushButton,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from core.errors import SwarmStudyError
from devices.model.orientation import AXIS_NAMES
from study.records.participants import (
    Participant,
    ParticipantListing,
    RecordError,
    ResultsRoot,
    validate_participant_id,
)
from study.records.protocol import INTERFACE_LABELS
from widgets import style
from widgets.devicecheck import DeviceCheckPanel

log = logging.getLogger(__name__)


def next_free_id(root: ResultsRoot) -> str:
    """``P`` and the number after the highest registered one (ledger and folders), two digits."""
    numbers = [int(pid[1:]) for pid in root.participant_ids()]
    if root.root.is_dir():
        for d in root.root.iterdir():
            if d.is_dir() and d.name.startswith("P") and d.name[1:].isdigit():
                numbers.append(int(d.name[1:]))
    return f"P{max(numbers, default=0) + 1:02d}"


class DeviceDialog(QDialog):
    """Edit the device configuration fields the experimenter may change."""

    def __init__(
        self, modes: dict[str, str], values: dict[str, Any], parent: QWidget | None = None
    ) -> None:
        super().__init__(parent)
        self.setWindowTitle("Devices")
        self.mode = QComboBox()
        for key, label in modes.items():
            self.mode.addItem(label, key)
        self.mode.setCurrentIndex(max(0, self.mode.findData(values.get("mode"))))
        imu = values.get("imu", {})
        self.imu_port = QLineEdit(str(imu.get("port", "")))
        self.imu_port.setPlaceholderText("e.g. /dev/rfcomm0 or COM5")
        self.forward_axis = QComboBox()
        self.forward_axis.addItems(list(AXIS_NAMES))
        self.forward_axis.setCurrentText(str(imu.get("forward_axis", "+z")))
        self.headset = QCheckBox("Use the OpenXR headset (tracking and FPV)")
        self.headset.setChecked(bool(values.get("headset", True)))
        form = QFormLayout()
        form.addRow("Mode", self.mode)
        form.addRow("LPMS-B2 serial port", self.imu_port)
        form.addRow("IMU axis out of the chest", self.forward_axis)
        form.addRow("", self.headset)
        buttons = QDialogButtonBox(
            QDialogButtonBox.StandardButton.Ok | QDialogButtonBox.StandardButton.Cancel
        )
        buttons.accepted.connect(self.accept)
        buttons.rejected.connect(self.reject)
        layout = QVBoxLayout(self)
        layout.addLayout(form)
        layout.addWidget(buttons)

    def values(self) -> dict[str, Any]:
        """The changes: DeviceConfig fields, ``imu`` a table of the ImuConfig fields edited."""
        return {
            "mode": self.mode.currentData(),
            "imu": {
                "port": self.imu_port.text().strip(),
                "forward_axis": self.forward_axis.currentText(),
            },
            "headset": self.headset.isChecked(),
        }


class StartPage(QWidget):
    register_requested = Signal(str, str, object)  # id, experimenter, seed (or None)
    resume_requested = Signal(str)
    replay_requested = Signal(object)  # Path of a run folder
    root_change_requested = Signal(object)  # Path
    devices_change_requested = Signal(object)  # DeviceDialog.values()
    transmitter_setup_requested = Signal()

    def __init__(
        self,
        root: ResultsRoot,
        *,
        device_modes: dict[str, str] | None = None,
        parent: QWidget | None = None,
    ) -> None:
        super().__init__(parent)
        self.root = root
        self.device_modes = device_modes or {}
        self.device_values: dict[str, Any] = {}
        self._seed: int | None = None
        self.participants: list[Participant] = []

        # Results root and devices.
        self.root_edit = QLineEdit()
        self.root_edit.setReadOnly(True)
        self.root_button = QPushButton("Change…")
        self.devices_label = QLabel("")
        self.devices_label.setWordWrap(True)
        self.devices_button = QPushButton("Change…")
        self.transmitter_button = QPushButton("Transmitter set-up…")
        self.transmitter_button.setToolTip(
            "Find which channel carries each stick and the knob (saved in the lab settings)"
        )
        setup = QGroupBox("Set-up")
        sl = QFormLayout(setup)
        r1 = QHBoxLayout()
        r1.addWidget(self.root_edit, 1)
        r1.addWidget(self.root_button)
        r2 = QHBoxLayout()
        r2.addWidget(self.devices_label, 1)
        r2.addWidget(self.devices_button)
        r2.addWidget(self.transmitter_button)
        sl.addRow("Results root", r1)
        sl.addRow("Devices", r2)

        # Register.
        self.id_edit = QLineEdit()
        self.id_edit.setMaximumWidth(140)
        self.experimenter_edit = QLineEdit()
        self.experimenter_edit.setPlaceholderText("initials")
        self.experimenter_edit.setMaximumWidth(140)
        self.assignment_label = QLabel("")
        self.assignment_label.setWordWrap(True)
        self.assignment_label.setStyleSheet("font-weight: bold;")
        self.register_button = QPushButton("Register and start")
        self.register_button.setMinimumHeight(36)
        self.register_error = style.error_label()
        reg = QGroupBox("New participant")
        rl = QFormLayout(reg)
        rl.addRow("Participant id", self.id_edit)
        rl.addRow("Experimenter", self.experimenter_edit)
        rl.addRow("Starting interface", self.assignment_label)
        rl.addRow("", self.register_button)
        rl.addRow("", self.register_error)

        # Resume.
        self.table = QTableWidget(0, 6)
        self.table.setHorizontalHeaderLabels(
            ["Participant", "Registered (UTC)", "Order", "Progress", "Next step", "Data"]
        )
        self.table.verticalHeader().setVisible(False)
        self.table.setSelectionBehavior(QTableWidget.SelectionBehavior.SelectRows)
        self.table.setSelectionMode(QTableWidget.SelectionMode.SingleSelection)
        self.table.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)
        self.table.horizontalHeader().setStretchLastSection(True)
        self.resume_button = QPushButton("Resume selected")
        self.resume_button.setEnabled(False)
        self.withdraw_button = QPushButton("Withdraw…")
        self.withdraw_button.setToolTip(
            "Record that the selected participant withdrew; the data are kept, the analysis "
            "leaves them out and the next participant takes their order"
        )
        self.withdraw_button.setEnabled(False)
        self._listing: list[ParticipantListing] = []
        self.runs_combo = QComboBox()
        self.runs_combo.setMinimumWidth(320)
        self.replay_button = QPushButton("Replay run")
        self.replay_button.setEnabled(False)
        self.table_error = style.error_label()
        res = QGroupBox("Resume a participant / replay a run")
        rsl = QVBoxLayout(res)
        rsl.addWidget(self.table, 1)
        row = QHBoxLayout()
        row.addWidget(self.resume_button)
        row.addWidget(self.withdraw_button)
        row.addStretch(1)
        row.addWidget(QLabel("Run:"))
        row.addWidget(self.runs_combo)
        row.addWidget(self.replay_button)
        rsl.addLayout(row)
        rsl.addWidget(self.table_error)

        # The pre-session check (the main window gives it the rig).
        self.device_check = DeviceCheckPanel()

        layout = QVBoxLayout(self)
        layout.addWidget(style.title_label("Swarm FPV study console", 22))
        layout.addWidget(setup)
        # Registration beside the check: the check's table is as tall as its rows (17 for the
        # simulated rig) and the resume table keeps the rest of the height.
        top = QHBoxLayout()
        top.addWidget(reg, 2)
        top.addWidget(self.device_check, 3)
        layout.addLayout(top)
        layout.addWidget(res, 1)

        self.root_button.clicked.connect(self._choose_root)
        self.devices_button.clicked.connect(self._choose_devices)
        self.transmitter_button.clicked.connect(self.transmitter_setup_requested)
        self.register_button.clicked.connect(self._register)
        self.resume_button.clicked.connect(self._resume)
        self.withdraw_button.clicked.connect(self._ask_withdraw)
        self.replay_button.clicked.connect(self._replay)
        self.table.itemSelectionChanged.connect(self._selection_changed)
        self.table.cellDoubleClicked.connect(lambda _r, _c: self._resume())
        self.id_edit.textChanged.connect(lambda _t: style.show_error(self.register_error, ""))
        self.refresh()

    # ------------------------------------------------------------------------------------------
    def set_root(self, root: ResultsRoot) -> None:
        self.root = root
        self._seed = None
        self.refresh()

    def set_devices(self, values: dict[str, Any], text: str) -> None:
        self.device_values = dict(values)
        self.devices_label.setText(text)

    def refresh(self) -> None:
        """Re-read the ledger: the suggested id, the assignment, the participant table."""
        self.root_edit.setText(str(self.root.root.resolve()))
        style.show_error(self.table_error, "")
        try:
            listing = self.root.listing()  # a bad participant is a row with its problem
            self.participants = [x.participant for x in listing if x.participant is not None]
            entries = {e.participant: e for e in self.root.ledger()}
            self.id_edit.setText(next_free_id(self.root))
            if not entries and self._seed is None:
                self._seed = secrets.randbits(31)
            start, method, seed = self.root.next_assignment(self._seed if not entries else None)
        except (RecordError, OSError) as exc:
            self.participants = []
            self._listing = []
            entries = {}
            style.show_error(self.table_error, f"Cannot read {self.root.root}: {exc}")
            self.assignment_label.setText("–")
            self.register_button.setEnabled(False)
            self.table.setRowCount(0)
            return
        self.register_button.setEnabled(True)
        label = INTERFACE_LABELS[start]
        if method == "random":
            self.assignment_label.setText(
                f"{label} first (first participant: drawn at random, seed {seed})"
            )
        elif method == "balance":
            self.assignment_label.setText(
                f"{label} first (balancing: the order a withdrawn participant left open)"
            )
        else:
            prev = list(entries.values())[-1]
            self.assignment_label.setText(
                f"{label} first (alternating: {prev.participant} started with "
                f"{INTERFACE_LABELS[prev.starting_interface].lower()})"
            )
        self.assignment = (start, method, seed)
        self._listing = listing
        self.table.setRowCount(len(listing))
        for row, x in enumerate(listing):
            p = x.participant
            if p is None:
                cells = [x.pid, x.entry.registered_at, "", "", f"cannot be opened: {x.problem}", ""]
            else:
                nxt = p.next_step()
                state = "complete" if nxt is None else nxt.title
                if x.withdrawal is not None:
                    state = f"withdrawn: {x.withdrawal.reason}"
                cells = [
                    p.id,
                    x.entry.registered_at,
                    " → ".join(p.condition_order),
                    f"{len(p.completed_steps)}/{len(p.protocol)}",
                    state,
                    "synthetic" if p.synthetic else "",
                ]
            for col, text in enumerate(cells):
                item = QTableWidgetItem(text)
                item.setData(Qt.ItemDataRole.UserRole, x.pid)
                if x.problem:
                    item.setToolTip(x.problem)
                self.table.setItem(row, col, item)
        self.table.resizeColumnsToContents()
        self._selection_changed()

    def selected_id(self) -> str | None:
        rows = self.table.selectionModel().selectedRows() if self.table.selectionModel() else []
        if not rows:
            return None
        item = self.table.item(rows[0].row(), 0)
        return None if item is None else item.text()

    def select(self, pid: str) -> None:
        for row in range(self.table.rowCount()):
            item = self.table.item(row, 0)
            if item is not None and item.text() == pid:
                self.table.selectRow(row)
                return
        raise KeyError(pid)

    def _selection_changed(self) -> None:
        pid = self.selected_id()
        row = next((x for x in self._listing if x.pid == pid), None)
        withdrawn = row is not None and row.withdrawal is not None
        self.resume_button.setEnabled(pid is not None and not withdrawn)
        self.withdraw_button.setEnabled(pid is not None and not withdrawn)
        self.runs_combo.clear()
        p = next((q for q in self.participants if q.id == pid), None)
        if p is not None:
            for d in p.run_dirs():
                if (d / "samples.csv").exists():
                    self.runs_combo.addItem(d.name, str(d))
        self.replay_button.setEnabled(self.runs_combo.count() > 0)

    # ------------------------------------------------------------------------------------------
    def _choose_root(self) -> None:
        path = QFileDialog.getExistingDirectory(self, "Results root", str(self.root.root))
        if path:
            self.root_change_requested.emit(Path(path))

    def _choose_devices(self) -> None:
        dialog = DeviceDialog(self.device_modes, self.device_values, self)
        if dialog.exec() == QDialog.DialogCode.Accepted:
            self.devices_change_requested.emit(dialog.values())

    def _register(self) -> None:
        pid = self.id_edit.text().strip()
        try:
            validate_participant_id(pid)
        except SwarmStudyError as exc:
            style.show_error(self.register_error, str(exc))
            return
        if not self.experimenter_edit.text().strip():
            style.show_error(self.register_error, "Enter the experimenter's initials.")
            return
        seed = self.assignment[2] if self.assignment[1] == "random" else None
        self.register_requested.emit(pid, self.experimenter_edit.text().strip(), seed)

    def show_register_error(self, text: str) -> None:
        style.show_error(self.register_error, text)

    def show_error(self, text: str) -> None:
        """A problem with resuming, replaying or the set-up (shown under the table)."""
        style.show_error(self.table_error, text)

    def _ask_withdraw(self) -> None:
        pid = self.selected_id()
        if pid is None:
            return
        reason, ok = QInputDialog.getText(
            self, f"Withdraw {pid}", f"Why does {pid} leave the study? (stored with the record)"
        )
        if ok:
            self.withdraw(pid, reason)

    def withdraw(self, pid: str, reason: str) -> bool:
        """Record the withdrawal (the experimenter's initials from the register form)."""
        try:
            self.root.withdraw(pid, reason, self.experimenter_edit.text().strip())
        except (SwarmStudyError, OSError) as exc:
            self.show_error(f"{pid} not withdrawn: {exc}")
            return False
        self.refresh()
        return True

    def _resume(self) -> None:
        pid = self.selected_id()
        if pid is not None:
            self.resume_requested.emit(pid)

    def _replay(self) -> None:
        path = self.runs_combo.currentData()
        if path:
            self.replay_requested.emit(Path(path))
