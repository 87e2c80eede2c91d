"""The console's main window: the session outline at the left, the page of the current step in
the middle, the devices in the status bar.

The window owns the device rig (started with the window, closed with it), the results root, the
session model and controller, and the replay view. Closing the window during a run asks first,
then stops the run cleanly (its log is closed and marked aborted) before the window closes.

In laptop mode the keyboard drives the virtual sticks while a run page is on screen (before
Start too, so the page's live input shows what a run would get). A key release always reaches
the sticks, whatever is on screen, and the sticks let go of everything when a run starts or
ends and when the console loses the keyboard (another window, a dialog): a key still down at
such a moment never flies the next run. Stick keys are consumed on a run page, so they never
press a button.

Process-wide interpreter settings (GUI-thread garbage collection, the GIL switch interval, the
heap freeze during runs) belong to the command that starts the GUI (:mod:`app.gui_runtime`).
"""

from __future__ import annotations

import dataclasses
import logging
import weakref
from pathlib import Path
from typing import Any

from PySide6.QtCore import QEvent, QObject, Qt, QTimer
from PySide6.QtGui import QAction, QKeyEvent, QKeySequence
from PySide6.QtWidgets import (
    QApplication,
    QComboBox,
    QDialog,
    QDialogButtonBox,
    QDockWidget,
    QLabel,
    QLineEdit,
    QMainWindow,
    QStackedWidget,
    QVBoxLayout,
    QWidget,
)

from app.session import ConsoleSettings, MirrorHost, SessionController
from core.errors import SwarmStudyError
from devices.check import CheckReport, start_check
from devices.model.channels import ChannelMap
from devices.rig import MODE_LABELS, DeviceConfig, DeviceRig
from devices.twins.simulated import STICKS_STATE_NAME
from study.labsettings import LabSettings
from study.labsettings import load as load_lab_settings
from study.records.participants import Participant, ResultsRoot
from study.running import warmup
from widgets import style
from widgets.devicebar import DeviceStatusBar
from widgets.dialogs import PARTICIPANT_KEYS_FLY, QuestionDialog, is_text_entry
from widgets.labsettings import LabSettingsDialog
from widgets.models import SessionModel
from widgets.outline import SessionOutline
from widgets.participant_view import LEAVE_SHORTCUT, ParticipantView
from widgets.questionnaires import FinalPage, SUSPage, TLXPage
from widgets.replay import ReplayView
from widgets.runpage import RunPage
from widgets.start import StartPage
from widgets.tx_setup import TxSetupPage

log = logging.getLogger(__name__)

# The pages the participant answers alone, in their own view (widgets.participant_view).
PARTICIPANT_PAGES = (TLXPage, SUSPage, FinalPage)
WARMUP_POLL_MS = 200
READY_NOTE_MS = 8000  # how long "Simulation ready" stays in the status bar
PREPARING_TEXT = (
    "Preparing the simulation for the first run (compiled once after an install; "
    "the console stays usable)…"
)


def confirm_close_during_run(parent: QWidget) -> bool:
    """Ask before closing during a run (tests replace this). Participant keys cannot answer:
    the experimenter clicks, or presses Ctrl+Y / Ctrl+N (widgets.dialogs)."""
    dialog = QuestionDialog(
        "A run is in progress",
        "A run is in progress. Stop it (its log is kept and marked aborted) and close the console?",
        "Stop the run and close",
        "Keep the run going",
        parent,
    )
    return dialog.exec() == QDialog.DialogCode.Accepted


def why(exc: BaseException) -> str:
    """One line for the experimenter: an OSError as "<file>: <reason>" (a read-only or full
    disk names the file it could not write), the project's errors as they are."""
    if isinstance(exc, OSError) and exc.strerror:
        return f"{exc.filename}: {exc.strerror}" if exc.filename else exc.strerror
    return str(exc)


def devices_text(rig: DeviceRig) -> str:
    cfg = rig.config
    text = MODE_LABELS[cfg.mode]
    if cfg.mode == "hardware":
        text += f"; IMU port {cfg.imu.port or '(none)'}, axis {cfg.imu.forward_axis}"
        text += "; headset on" if cfg.headset else "; headset off"
    if cfg.free_running:
        text += f"; runs free-running, devices at {cfg.time_scale:g}× real time"
    if rig.notes:
        text += "\n" + "\n".join(f"• {n}" for n in rig.notes)
    return text


class _KeyboardSticks(QObject):
    """Application-wide key filter: the keyboard steers the virtual sticks on a run page.

    It holds the window weakly: a filter that kept its window alive would put the whole window
    in a reference cycle, destroyed by whichever garbage collection came next.
    """

    def __init__(self, window: MainWindow) -> None:
        super().__init__(window)
        self._window = weakref.ref(window)

    def eventFilter(self, obj: QObject, event: QEvent) -> bool:
        t = event.type()
        if t in (QEvent.Type.ApplicationDeactivate, QEvent.Type.WindowDeactivate):
            w = self._window()
            if w is not None and (t == QEvent.Type.ApplicationDeactivate or obj is w):
                w.rig.neutral_inputs()  # the console lost the keyboard: let go of every key
            return False
        if t not in (QEvent.Type.KeyPress, QEvent.Type.KeyRelease):
            return False
        w = self._window()
        if w is None:
            return False
        rig = w.rig
        if rig.sticks is None or not rig.uses_keyboard:
            return False
        assert isinstance(event, QKeyEvent)
        if event.modifiers() & (
            Qt.KeyboardModifier.ControlModifier | Qt.KeyboardModifier.AltModifier
        ):
            return False  # the experimenter's shortcuts (Ctrl+Return...) are not stick keys
        name = QKeySequence(event.key()).toString()
        if name not in rig.sticks.bindings.keys:
            return False
        flies = w.keys_fly()
        if t == QEvent.Type.KeyRelease:
            if not event.isAutoRepeat():
                rig.sticks.key_up(name)  # always: a key let go anywhere is let go
            return flies
        if not flies:
            return False  # typing in a dialog (e.g. the abort reason) does not fly the swarm
        if not event.isAutoRepeat():
            rig.sticks.key_down(name)
        return True


class RedoDialog(QDialog):
    """The experimenter picks a completed step to do again and says why."""

    def __init__(self, steps: list[tuple[str, str]], parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setWindowTitle("Redo a step")
        self.step = QComboBox()
        for sid, title in steps:
            self.step.addItem(title, sid)
        self.reason = QLineEdit()
        self.reason.setPlaceholderText("why the step is done again (required)")
        buttons = QDialogButtonBox(
            QDialogButtonBox.StandardButton.Ok | QDialogButtonBox.StandardButton.Cancel
        )
        ok = buttons.button(QDialogButtonBox.StandardButton.Ok)
        ok.setText("Redo")
        ok.setEnabled(False)
        self.reason.textChanged.connect(lambda text: ok.setEnabled(bool(text.strip())))
        buttons.accepted.connect(self.accept)
        buttons.rejected.connect(self.reject)
        layout = QVBoxLayout(self)
        layout.addWidget(
            QLabel(
                "The earlier record stays on disk, marked superseded; the new one counts.\n"
                "Steps completed after it stay completed."
            )
        )
        layout.addWidget(self.step)
        layout.addWidget(self.reason)
        layout.addWidget(buttons)


def ask_redo(parent: QWidget, steps: list[tuple[str, str]]) -> tuple[str, str] | None:
    """(step id, reason) of the step to redo, or None (tests replace this)."""
    dialog = RedoDialog(steps, parent)
    if dialog.exec() != QDialog.DialogCode.Accepted:
        return None
    return str(dialog.step.currentData()), dialog.reason.text().strip()


def _release(page: QWidget) -> None:
    """Let a replaced page give back its buffers at once: its deletion is deferred to the event
    loop, which a long session (or a scripted one) may not reach between pages."""
    release = getattr(page, "release", None)
    if callable(release):
        release()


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
        self.setWindowTitle("swarm-study console")
        self.resize(1400, 900)
        self.root = ResultsRoot(self.settings.root)
        self.rig = rig or DeviceRig(
            devices or DeviceConfig(),
            body_mapping=self.settings.body_mapping,
            sticks_state=self._sticks_state(),
        )
        self.rig.start()
        self._closed = False
        self.model = SessionModel()
        self.mirror = MirrorHost(self.settings.fpv_mirror)
        self.mirror.attach(self)
        self.stack = QStackedWidget()
        self.setCentralWidget(self.stack)
        self.participant_view = ParticipantView(self)
        self.participant_view.leave_requested.connect(self.leave_participant_view)
        self.handed_over = QLabel(
            "The participant is answering on their own view.\n"
            f"Session → Leave the participant view ({LEAVE_SHORTCUT}) brings the page here."
        )
        self.handed_over.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.stack.addWidget(self.handed_over)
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
        self.start_page.transmitter_setup_requested.connect(self.open_transmitter_setup)
        self.start_page.device_check.set_starter(lambda: start_check(self.rig))
        self.start_page.device_check.checked.connect(self._device_checked)
        self.device_check: CheckReport | None = None
        self.transmitter_map: ChannelMap | None = None  # the last set-up's result
        self.tx_setup_page: TxSetupPage | None = None
        self._device_check_saved: set[str] = set()  # participants the latest check went to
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
        self.redo_action = QAction("Redo a step…", self)
        self.redo_action.triggered.connect(self.redo_step)
        menu.addAction(self.redo_action)
        self.settings_action = QAction("Lab settings…", self)
        self.settings_action.triggered.connect(self.edit_lab_settings)
        menu.addAction(self.settings_action)
        self.leave_view_action = QAction("Leave the participant view", self)
        self.leave_view_action.setShortcut(QKeySequence(LEAVE_SHORTCUT))
        self.leave_view_action.triggered.connect(self.leave_participant_view)
        menu.addAction(self.leave_view_action)
        self.show_view_action = QAction("Show the participant view", self)
        self.show_view_action.triggered.connect(self.show_participant_view)
        menu.addAction(self.show_view_action)
        quit_action = QAction("Quit", self)
        quit_action.setShortcut(QKeySequence.StandardKey.Quit)
        quit_action.triggered.connect(self.close)
        menu.addAction(quit_action)
        self._keys = _KeyboardSticks(self)
        app = QApplication.instance()
        if app is not None:
            app.installEventFilter(self._keys)
        # The first Start must not compile the simulation (study.running.warmup): it is prepared now,
        # in the background, and the status bar says so while it lasts.
        self.warmup = (
            warmup.start(pilot=self.rig.config.mode == "synthetic")
            if self.settings.warm_up
            else None
        )
        self.warmup_timer = QTimer(self)
        self.warmup_timer.setInterval(WARMUP_POLL_MS)
        self.warmup_timer.timeout.connect(self._warmup_poll)
        # A label of its own at the left of the status bar (the device bar fills the rest, so
        # a status message would have no room).
        self.prep_label = QLabel("")
        self.prep_label.setObjectName("preparation")
        self.statusBar().addWidget(self.prep_label)
        if self.warmup is not None and not self.warmup.done:
            self.prep_label.setText(PREPARING_TEXT)
            self.prep_label.setStyleSheet(f"color: {style.WARN_COLOR}; font-weight: bold;")
            self.warmup_timer.start()
        self.show_start()

    def _sticks_state(self) -> Path:
        """Where laptop mode's keyboard knob and throttle are kept across a restart (the
        results root's file, devices.twins.simulated): a restart never changes the spacing."""
        return Path(self.settings.root) / STICKS_STATE_NAME

    # ---- preparation ----------------------------------------------------------------------
    def _warmup_poll(self) -> None:
        w = self.warmup
        if w is None or not w.done:
            return
        self.warmup_timer.stop()
        if w.error is not None:
            self.prep_label.setText(
                f"Preparing the simulation failed ({w.error}); the first run compiles instead."
            )
            self.prep_label.setStyleSheet(f"color: {style.FAULT_COLOR};")
            return
        self.prep_label.setText(f"Simulation ready (prepared in {w.seconds:.1f} s).")
        self.prep_label.setStyleSheet(f"color: {style.OK_COLOR};")
        QTimer.singleShot(READY_NOTE_MS, self.prep_label, self.prep_label.clear)

    def warmup_state(self) -> str:
        """The preparation's state in words (the benchmark prints it)."""
        w = self.warmup
        if w is None:
            return "off"
        if not w.done:
            return "preparing"
        return f"failed: {w.error}" if w.error else f"done in {w.seconds:.1f} s"

    # ---- pages --------------------------------------------------------------------------------
    def _show_step_page(self, page: QWidget) -> None:
        old = self._step_page
        view = self.participant_view
        was_shown = view.isVisible()
        if view.page is not None and view.page is not page:
            view.take_back()
        if isinstance(page, PARTICIPANT_PAGES) and self.settings.participant_view:
            self.stack.setCurrentWidget(self.handed_over)
            view.present(page)
        else:
            self._add_page(page)
            self.stack.setCurrentWidget(page)
            if was_shown and self.isVisible():
                self.activateWindow()  # back to the experimenter after the participant's page
        self._step_page = page
        if old is not None and old is not page:
            self.stack.removeWidget(old)
            _release(old)
            old.deleteLater()

    def _add_page(self, page: QWidget) -> None:
        """Into the stack; a participant-facing page keeps its large type (widgets.style)."""
        if page.property("participantFacing"):
            # (back from the participant's view, the page gets the console's large type again)
            style.reparent_keeping_fonts(
                page, lambda: self.stack.addWidget(page), style.PARTICIPANT_FONT_PT
            )
        else:
            self.stack.addWidget(page)

    def current_page(self) -> QWidget:
        """The page of the step on screen (also when it is in the participant's view)."""
        if self.participant_view.page is not None:
            return self.participant_view.page
        page = self.stack.currentWidget()
        assert page is not None  # the stack holds the start page from the start
        return page

    def leave_participant_view(self) -> None:
        """The experimenter takes the participant's page back into the console (only this
        menu entry or its modified shortcut does it; participant keys do not)."""
        page = self.participant_view.take_back()
        if page is None:
            return
        self._add_page(page)
        self.stack.setCurrentWidget(page)
        self.activateWindow()

    def show_participant_view(self) -> None:
        """Hand the current participant page (back) to the participant's own view."""
        page = self._step_page
        if page is None or not isinstance(page, PARTICIPANT_PAGES):
            self.statusBar().showMessage("No questionnaire is on screen.", 5000)
            return
        if self.participant_view.page is page:
            return
        self.stack.removeWidget(page)
        self.stack.setCurrentWidget(self.handed_over)
        self.participant_view.present(page)

    def keys_fly(self) -> bool:
        """Whether the keyboard moves the virtual sticks now.

        Only while a run page is the current page, this window is the active one (or an
        experimenter's question during a run is, :class:`widgets.dialogs.ExperimenterDialog`),
        and no text-entry widget has the focus; or while the transmitter set-up page is the
        active window's (laptop mode: the keyboard is the radio the set-up watches). Anywhere
        else keys go to the widgets: a lab settings field, a path, a reason."""
        if is_text_entry(QApplication.focusWidget()):
            return False
        active = QApplication.activeWindow()
        page = self.tx_setup_page
        if page is not None and page.isVisible() and page.window() is active:
            return True
        if not self.flying_page_shown or active is None:
            return False
        return active is self or bool(active.property(PARTICIPANT_KEYS_FLY))

    @property
    def flying_page_shown(self) -> bool:
        """A run page is on screen (the keyboard flies, before Start too)."""
        return isinstance(self.stack.currentWidget(), RunPage)

    def redo_step(self) -> None:
        """Session menu: redo a completed step with a reason."""
        p = self.model.participant
        if p is None:
            self.statusBar().showMessage("Open a participant first.", 5000)
            return
        if self.session.run_active:
            self.statusBar().showMessage("A run is in progress: end or abort it first.", 5000)
            return
        steps = [(s.id, s.title) for s in p.redoable_steps()]
        if not steps:
            self.statusBar().showMessage("No completed step can be redone yet.", 5000)
            return
        choice = ask_redo(self, steps)
        if choice is None:
            return
        error = self.session.redo(*choice)
        if error:
            self.statusBar().showMessage(f"Not redone: {error}", 10000)

    def show_start(self) -> None:
        if self.session.run_active:
            self.statusBar().showMessage("A run is in progress: end or abort it first.", 5000)
            return
        self.replay.stop()
        self.mirror.hide()
        self.participant_view.take_back()
        self.session.close_participant()
        if self._step_page is not None:
            self.stack.removeWidget(self._step_page)
            _release(self._step_page)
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
                protocol=self.settings.lab.protocol,
                seed=seed,
                # Laptop mode is a person at the keyboard: only the autopilot is synthetic.
                synthetic=self.rig.config.mode == "synthetic",
                experimenter=experimenter,
            )
        except (SwarmStudyError, OSError) as exc:  # OSError: a read-only or full root
            self.start_page.show_register_error(f"Not registered: {why(exc)}")
            return
        self._open_participant(p, f"Cannot open {p.id}")

    def resume(self, pid: str) -> None:
        """Open ``pid`` again; a read-only or full results root is said on the start screen
        (the participant's writer lock, the recovery of an interrupted run), nothing raised."""
        try:
            p = self.root.open(pid)
        except (SwarmStudyError, OSError) as exc:
            self.start_page.show_error(f"Cannot resume {pid}: {why(exc)}")
            return
        self._open_participant(p, f"Cannot resume {pid}")

    def _open_participant(self, p: Participant, failure: str) -> None:
        self._save_device_check(p)
        try:
            self.session.open(p)
        except (SwarmStudyError, OSError) as exc:
            log.error("%s: %s", failure, exc)
            self.session.close_participant()
            p.close()  # its writer lock goes (the session may not have taken it over)
            self.show_start()
            self.start_page.show_error(f"{failure}: {why(exc)}")

    def _device_checked(self, report: CheckReport) -> None:
        self.device_check = report
        self._device_check_saved = set()

    def _save_device_check(self, p: Participant) -> None:
        """The latest pre-session check goes with the participant it preceded (once each), in
        ``checks/device-check.json`` (``-2``, ``-3``... on later days; never overwritten)."""
        report = self.device_check
        if report is None or p.id in self._device_check_saved:
            return
        data = report.to_dict() | {"devices": self.rig.describe()}
        try:
            rel = p.write_record("checks/device-check.json", data)
        except (SwarmStudyError, OSError) as exc:
            log.error("%s: the device check was not saved: %s", p.id, exc)
            return
        self._device_check_saved.add(p.id)
        log.info("%s: device check saved as %s", p.id, rel)

    def set_root(self, path: Path) -> None:
        if self.session.run_active:
            return
        self.settings.root = Path(path)
        self.root = ResultsRoot(path)
        self.start_page.set_root(self.root)

    def _devices_requested(self, values: dict[str, Any]) -> None:
        """The device dialog's changes: DeviceConfig fields, ``imu`` a table of ImuConfig ones."""
        values = dict(values)
        current = self.rig.config
        if values.get("mode", current.mode) != "synthetic":
            values.update(free_running=False, time_scale=1.0)  # only synthetic runs go faster
        try:
            if "imu" in values:
                values["imu"] = current.imu.replace(**values["imu"])
            config = current.replace(**values)
        except SwarmStudyError as exc:
            self.start_page.show_error(f"Devices not changed: {exc}")
            return
        self.set_devices(config)

    def set_devices(self, config: DeviceConfig) -> None:
        """Replace the rig (not during a run): the old devices are closed first."""
        if self.session.run_active:
            return
        self.start_page.device_check.cancel()
        self.rig.close()
        self.rig = DeviceRig(
            config, body_mapping=self.settings.body_mapping, sticks_state=self._sticks_state()
        )
        self.rig.start()
        self.session.rig = self.rig
        self.devicebar.set_provider(self.rig.status)
        self._update_devices_text()
        if self.model.participant is not None:
            self.session.show_current()  # the step's page on the new devices

    def edit_lab_settings(self) -> LabSettingsDialog:
        """The lab settings page (non-modal); saving applies the settings to the console."""
        lab = self.settings.lab
        dialog = LabSettingsDialog(
            lab,
            Path(lab.source) if lab.source else None,
            transmitter_setup=self._transmitter_map_for_settings,
            parent=self,
        )
        dialog.saved.connect(self.apply_lab_settings)
        dialog.show()
        return dialog

    def open_transmitter_setup(self, *, modal: bool = False) -> QDialog:
        """The transmitter set-up page in a dialog, on the rig's transmitter; the map found is
        saved into the lab settings file (when the console has one) and flies from then on."""
        dialog = QDialog(self)
        dialog.setWindowTitle("Transmitter set-up")
        dialog.resize(760, 560)
        lab = self.settings.lab
        page = TxSetupPage(
            self.rig.transmitter_source(), settings_path=lab.source or None, parent=dialog
        )
        QVBoxLayout(dialog).addWidget(page)
        page.finished.connect(lambda channels: self._transmitter_mapped(channels, dialog))
        page.cancelled.connect(dialog.reject)
        self.tx_setup_page = page
        if modal:
            dialog.exec()
        else:
            dialog.show()
        return dialog

    def _transmitter_mapped(self, channels: ChannelMap, dialog: QDialog) -> None:
        self.transmitter_map = channels
        dialog.accept()
        lab = self.settings.lab
        if lab.source:
            try:
                self.settings.lab = load_lab_settings(lab.source)
            except SwarmStudyError as exc:
                self.start_page.show_error(f"Lab settings not reloaded: {exc}")
        config = self.rig.config.replace(transmitter_channels=channels.to_dict())
        if config != self.rig.config:
            self.set_devices(config)

    def _transmitter_map_for_settings(self) -> dict[str, Any] | None:
        self.transmitter_map = None
        self.open_transmitter_setup(modal=True)
        return None if self.transmitter_map is None else self.transmitter_map.to_dict()

    def apply_lab_settings(self, lab: LabSettings) -> None:
        """Use saved lab settings from now on: the next registration records them; the devices
        are rebuilt when their settings changed (never during a run)."""
        if self.session.run_active:
            self.start_page.show_error("Lab settings saved; they apply after this run.")
            return
        self.settings.lab = lab
        self.settings.sim = lab.sim
        self.settings.body_mapping = lab.body_mapping
        # LSL and LabRecorder: from the next run (the marker stream from the next participant).
        self.settings.runloop = dataclasses.replace(self.settings.runloop, lsl=lab.lsl)
        self.settings.labrecorder = lab.labrecorder
        if lab.results_path() != self.settings.root:
            self.set_root(lab.results_path())
        current = self.rig.config
        keep = {"person_seed", "pilot_noise", "free_running", "time_scale"}
        config = lab.device_config(current.mode, **{k: getattr(current, k) for k in keep})
        if config != current or self.rig.body_mapping != lab.body_mapping:
            self.set_devices(config)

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
            pos=frame.pos,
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
        self.warmup_timer.stop()
        self.replay.stop()
        self.mirror.close()
        self.leave_participant_view()  # its page goes back into the window, to go with it
        self.participant_view.close_for_good()
        self.participant_view.deleteLater()
        self.session.close_participant()
        self.rig.close()
