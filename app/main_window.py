"""The console's main window: the session outline at the left, the page of the current step in
the middle, the devices in the status bar.

The window owns the device rig (started with the window, closed with it), the results root, the
session model and controller, and the replay view. Closing the window during a run asks first,
then stops the run cleanly (its log is closed and marked aborted) before the window closes.
In laptop mode the keyboard drives the virtual sticks while a run is on screen.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Any

from PySide6.QtCore import QEvent, QObject, Qt
from PySide6.QtGui import QAction, QKeyEvent, QKeySequence
from PySide6.QtWidgets import (
    QApplication,
    QDockWidget,
    QMainWindow,
    QMessageBox,
    QStackedWidget,
    QWidget,
)

from app.devices import MODE_LABELS, DeviceConfig, DeviceRig
from app.session import ConsoleSettings, MirrorHost, SessionController
from sim.errors import SwarmStudyError
from study.records import ResultsRoot
from widgets.devicebar import DeviceStatusBar
from widgets.models import SessionModel
from widgets.outline import SessionOutline
from widgets.replay import ReplayView
from widgets.start import StartPage

log = logging.getLogger(__name__)

# While the console runs, the interpreter hands the GIL over after 0.5 ms instead of 5 ms, so the
# run-loop thread waking at a tick deadline gets it back promptly while the GUI thread redraws.
GIL_SWITCH_INTERVAL_S = 0.0005


def confirm_close_during_run(parent: QWidget) -> bool:
    """Ask before closing during a run (tests replace this)."""
    answer = QMessageBox.question(
        parent,
        "A run is in progress",
        "A run is in progress. Stop it (its log is kept and marked aborted) and close the console?",
        QMessageBox.StandardButton.Yes | QMessageBox.StandardButton.No,
        QMessageBox.StandardButton.No,
    )
    return answer == QMessageBox.StandardButton.Yes


def devices_text(rig: DeviceRig) -> str:
    cfg = rig.config
    text = MODE_LABELS[cfg.mode]
    if cfg.mode == "hardware":
        text += f"; IMU port {cfg.imu_port or '(none)'}, axis {cfg.imu_forward_axis}"
        text += "; headset on" if cfg.headset else "; headset off"
    if cfg.free_running:
        text += f"; runs free-running, devices at {cfg.time_scale:g}× real time"
    if rig.notes:
        text += "\n" + "\n".join(f"• {n}" for n in rig.notes)
    return text


class _KeyboardSticks(QObject):
    """Application-wide key filter: the keyboard steers the virtual sticks during a run."""

    def __init__(self, window: MainWindow) -> None:
        super().__init__(window)
        self.window = window

    def eventFilter(self, obj: QObject, event: QEvent) -> bool:
        t = event.type()
        if t not in (QEvent.Type.KeyPress, QEvent.Type.KeyRelease):
            return False
        w = self.window
        rig = w.rig
        if rig.sticks is None or not rig.uses_keyboard or not w.session.run_active:
            return False
        if QApplication.activeModalWidget() is not None:
            return False  # typing in a dialog (e.g. the abort reason) does not fly the swarm
        assert isinstance(event, QKeyEvent)
        name = QKeySequence(event.key()).toString()
        b = rig.sticks.bindings
        keys = {k for pair in (b.forward, b.lateral, b.yaw, b.throttle, b.knob) for k in pair}
        keys.add(b.centre_throttle)
        if name not in keys:
            return False
        if event.isAutoRepeat():
            return True
        if t == QEvent.Type.KeyPress:
            rig.sticks.key_down(name)
        else:
            rig.sticks.key_up(name)
        return True


class MainWindow(QMainWindow):
    def __init__(
        self,
        settings: ConsoleSettings | None = None,
        devices: DeviceConfig | None = None,
        *,
        rig: DeviceRig | None = None,
    ) -> None:
        super().__init__()
        self.settings = settings or ConsoleSettings()
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
        self.setWindowTitle("swarm-study console")
        self.resize(1400, 900)
        self.root = ResultsRoot(self.settings.root)
        self.rig = rig or DeviceRig(
            devices or DeviceConfig(), body_mapping=self.settings.body_mapping
        )
        self.rig.start()
        self._closed = False
        self.model = SessionModel()
        self.mirror = MirrorHost(self.settings.fpv_mirror)
        self.stack = QStackedWidget()
        self.setCentralWidget(self.stack)
        self.start_page = StartPage(self.root, device_modes=MODE_LABELS)
        self.replay = ReplayView()
        self.stack.addWidget(self.start_page)
        self.stack.addWidget(self.replay)
        self._step_page: QWidget | None = None
        self.session = SessionController(
            self.rig, self.settings, self.model, self._show_step_page, self.mirror
        )
        self.outline = SessionOutline(self.model)
        dock = QDockWidget("Session", self)
        dock.setObjectName("session-outline")
        dock.setWidget(self.outline)
        dock.setFeatures(QDockWidget.DockWidgetFeature.NoDockWidgetFeatures)
        dock.setMinimumWidth(290)
        self.addDockWidget(Qt.DockWidgetArea.LeftDockWidgetArea, dock)
        self.devicebar = DeviceStatusBar(self.rig.status)
        self.statusBar().addPermanentWidget(self.devicebar, 1)
        self._update_devices_text()

        self.start_page.register_requested.connect(self.register)
        self.start_page.resume_requested.connect(self.resume)
        self.start_page.replay_requested.connect(self.open_replay)
        self.start_page.root_change_requested.connect(self.set_root)
        self.start_page.devices_change_requested.connect(self._devices_requested)
        self.session.back_to_start.connect(self.show_start)
        self.session.run_active_changed.connect(self._run_active_changed)
        self.session.run_polled.connect(self._run_polled)
        self._polls = 0
        self.replay.close_requested.connect(self.show_start)
        self.replay.frame_changed.connect(self._replay_frame)
        self._replay_fpv: Any = None

        menu = self.menuBar().addMenu("&Session")
        self.start_action = QAction("Start screen", self)
        self.start_action.triggered.connect(self.show_start)
        menu.addAction(self.start_action)
        quit_action = QAction("Quit", self)
        quit_action.setShortcut(QKeySequence.StandardKey.Quit)
        quit_action.triggered.connect(self.close)
        menu.addAction(quit_action)
        self._keys = _KeyboardSticks(self)
        app = QApplication.instance()
        if app is not None:
            app.installEventFilter(self._keys)
        self.show_start()

    # ---- pages --------------------------------------------------------------------------------
    def _show_step_page(self, page: QWidget) -> None:
        old = self._step_page
        self.stack.addWidget(page)
        self.stack.setCurrentWidget(page)
        self._step_page = page
        if old is not None and old is not page:
            self.stack.removeWidget(old)
            old.deleteLater()

    def current_page(self) -> QWidget:
        return self.stack.currentWidget()

    def show_start(self) -> None:
        if self.session.run_active:
            self.statusBar().showMessage("A run is in progress: end or abort it first.", 5000)
            return
        self.replay.stop()
        self.mirror.close()
        self.session.close_participant()
        if self._step_page is not None:
            self.stack.removeWidget(self._step_page)
            self._step_page.deleteLater()
            self._step_page = None
        self.start_page.refresh()
        self.stack.setCurrentWidget(self.start_page)

    def _run_active_changed(self, active: bool) -> None:
        """During a run the status bar refreshes in step with the monitor (just after a tick
        end, every sixth poll: 5 Hz) instead of on its own timer."""
        if active:
            self.devicebar.timer.stop()
            self._polls = 0
        elif not self._closed:
            self.devicebar.timer.start()

    def _run_polled(self) -> None:
        self._polls += 1
        if self._polls % 6 == 0:
            self.devicebar.refresh()

    # ---- start screen actions -----------------------------------------------------------------
    def register(self, pid: str, experimenter: str, seed: int | None) -> None:
        try:
            p = self.root.register(
                pid,
                config=self.settings.snapshot(self.rig, self.session.consent),
                seed=seed,
                synthetic=self.rig.config.simulated,
                experimenter=experimenter,
            )
        except SwarmStudyError as exc:
            self.start_page.show_register_error(str(exc))
            return
        self.session.open(p)

    def resume(self, pid: str) -> None:
        try:
            p = self.root.open(pid)
        except SwarmStudyError as exc:
            self.start_page.show_error(f"Cannot resume {pid}: {exc}")
            return
        self.session.open(p)

    def set_root(self, path: Path) -> None:
        if self.session.run_active:
            return
        self.settings.root = Path(path)
        self.root = ResultsRoot(path)
        self.start_page.set_root(self.root)

    def _devices_requested(self, values: dict[str, Any]) -> None:
        values = dict(values)
        if values.get("mode", self.rig.config.mode) != "synthetic":
            values.update(free_running=False, time_scale=1.0)  # only synthetic runs go faster
        try:
            config = self.rig.config.replace(**values)
        except SwarmStudyError as exc:
            self.start_page.show_error(f"Devices not changed: {exc}")
            return
        self.set_devices(config)

    def set_devices(self, config: DeviceConfig) -> None:
        """Replace the rig (not during a run): the old devices are closed first."""
        if self.session.run_active:
            return
        self.rig.close()
        self.rig = DeviceRig(config, body_mapping=self.settings.body_mapping)
        self.rig.start()
        self.session.rig = self.rig
        self.devicebar.set_provider(self.rig.status)
        self._update_devices_text()
        if self.model.participant is not None:
            self.session.show_current()  # the step's page on the new devices

    def _update_devices_text(self) -> None:
        self.start_page.set_devices(self.rig.config.to_dict(), devices_text(self.rig))
        self.devicebar.set_note("simulated devices" if self.rig.config.simulated else "")

    # ---- replay -------------------------------------------------------------------------------
    def open_replay(self, run_dir: Path) -> None:
        try:
            model = self.replay.open(run_dir)
        except SwarmStudyError as exc:
            self.start_page.show_error(f"Cannot replay {Path(run_dir).name}: {exc}")
            return
        self.stack.setCurrentWidget(self.replay)
        self.mirror.show(model.course, lambda: self._replay_fpv)
        self._replay_frame(model.frame(self.replay.slider.value()))

    def _replay_frame(self, frame: Any) -> None:
        if not self.mirror.enabled:
            return
        from sim.render import FrameInput

        self._replay_fpv = FrameInput(
            positions=frame.positions,
            status=frame.status,
            focal=frame.focal,
            heading_deg=frame.heading_deg,
            collected=frame.collected,
        )

    # ---- closing ------------------------------------------------------------------------------
    def closeEvent(self, event: Any) -> None:
        if self.session.run_active:
            if not confirm_close_during_run(self):
                event.ignore()
                return
            runs = self.session.runs
            assert runs is not None
            if not runs.shutdown("console closed by the experimenter during the run"):
                log.error("the run did not stop in time; closing anyway")
        self.shutdown()
        super().closeEvent(event)

    def shutdown(self) -> None:
        """Release everything the window owns (idempotent)."""
        if self._closed:
            return
        self._closed = True
        app = QApplication.instance()
        if app is not None:
            app.removeEventFilter(self._keys)
        self.devicebar.timer.stop()
        self.replay.stop()
        self.mirror.close()
        self.rig.close()
        sys.setswitchinterval(self._switch_interval)
