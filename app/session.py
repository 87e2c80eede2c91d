"""The Qt wiring of a session: the protocol model -> the page of the next step -> the record.

:class:`SessionController` shows, for the participant on screen, the page of the step the
protocol says comes next (consent, demographics, calibration wizard, a run, a questionnaire, the
final page) and stores what the page submits the moment it is submitted, through
:class:`study.records.participants.Participant` (which completes the step and replaces ``session.json``
atomically). After a crash or a close, opening the participant again recovers interrupted runs
and shows the interrupted step.

:class:`RunController` runs a run step: a :class:`study.running.runjob.RunJob` on a
:class:`app.workers.RunThread`, the monitor (and the FPV mirror) fed from the job's newest
snapshot on a 30 Hz timer, stop requests through the job's event, and the outcome recorded with
the participant when the worker has finished.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from PySide6.QtCore import QCoreApplication, QEventLoop, QObject, Qt, QTimer, Signal, Slot
from PySide6.QtGui import QGuiApplication
from PySide6.QtWidgets import QDockWidget, QLabel, QMainWindow, QPushButton, QVBoxLayout, QWidget

from app.workers import RunThread
from core.errors import SwarmStudyError
from core.kinds import Interface
from devices.body.calibration import Calibration
from devices.body.mapping import BodyMappingConfig
from devices.rig import DeviceRig
from sim.config import SimConfig
from sim.course import Course, load_course
from sim.framelog import MISSED_FRAMES_LIMIT, DisplaySettings
from sim.frames import ForwardingFeed, LiveFrames
from sim.logger import read_meta
from study.labsettings import LabSettings
from study.recording.labrecorder import LabRecorderSettings
from study.recording.lsl import MarkerOutlet, StreamContext
from study.records.consent import ConsentText, load_consent
from study.records.manifest import CONFIG_LAB_SETTINGS
from study.records.participants import Participant
from study.records.protocol import (
    CALIBRATION,
    CONSENT,
    DEMOGRAPHICS,
    FINAL,
    INTERFACE_LABELS,
    SUS,
    TLX,
    Step,
)
from study.records.questionnaire_texts import QuestionnaireTexts
from study.records.validity import frame_flags, meta_validity, quality_flags
from study.running import warmup
from study.running.runjob import RunJob, RunResult, participant_ranges
from study.running.runloop import RunLoopConfig, Snapshot
from widgets import style
from widgets.calibration import CalibrationWizard
from widgets.models import SessionModel
from widgets.monitor import MonitorFrame
from widgets.questionnaires import ConsentPage, DemographicsPage, FinalPage, SUSPage, TLXPage
from widgets.runpage import ENDED, READY, RUNNING, STARTING, STOPPING, RunPage, RunStepInfo

log = logging.getLogger(__name__)

POLL_HZ = 30
PREVIEW_MS = 100  # the live input before a run: 10 Hz
TIMING_WARN_LATE_SHARE = 0.01  # the live timing line turns red above 1 % late ticks
PHASE_MARGIN_S = 0.0015  # poll this long after a predicted tick end
PREPARING_POLL_MS = 100  # a Start during the preparation checks this often whether it is done
PREPARING_RUN_TEXT = (
    "Preparing the simulation (once after an install)… the run starts as soon as it is ready."
)
DOCK_WIDTH_PX = 480  # the docked mirror's first width (one screen); the experimenter may resize
DOCK_MIN_WIDTH_PX = 240
SIGNAL_DEVICE = {"torso": "imu", "head": "head", "separation": "hands", "height": "hands"}


@dataclass
class ConsoleSettings:
    """What a console session runs with (the CLI builds it; tests shorten it)."""

    root: Path = Path("participants")
    sim: SimConfig = field(default_factory=SimConfig)
    runloop: RunLoopConfig = field(default_factory=RunLoopConfig)
    body_mapping: BodyMappingConfig = field(default_factory=BodyMappingConfig)
    consent_file: Path | None = None
    fpv_mirror: bool = True  # show the participant's FPV in a desktop window during runs
    participant_view: bool = True  # questionnaires in the participant's own full-screen view
    warm_up: bool = True  # prepare the simulation in the background when the console opens
    capture_timeout_s: float = 20.0
    lab: LabSettings = field(default_factory=LabSettings)  # the lab settings file read
    labrecorder: LabRecorderSettings = field(default_factory=LabRecorderSettings)
    display: DisplaySettings = field(default_factory=DisplaySettings)  # the frame-quality budget

    @classmethod
    def from_lab(cls, lab: LabSettings, **changes: Any) -> ConsoleSettings:
        """The console's settings from a lab settings file (``changes``: command-line flags).
        The questionnaire texts are read here, so a missing or bad translation is named when
        the console starts, not when the first questionnaire opens."""
        lab.questionnaire_texts()
        values: dict[str, Any] = {
            "root": lab.results_path(),
            "sim": lab.sim,
            "body_mapping": lab.body_mapping,
            "lab": lab,
            "runloop": RunLoopConfig(lsl=lab.lsl),
            "labrecorder": lab.labrecorder,
            "display": lab.display,
        }
        return cls(**(values | changes))

    def snapshot(self, rig: DeviceRig, consent: ConsentText) -> dict[str, Any]:
        """The configuration stored in ``session.json`` at registration."""
        return {
            CONFIG_LAB_SETTINGS: self.lab.provenance(),
            "devices": rig.describe(),
            "sim": self.sim.to_dict(),
            "runloop": self.runloop.to_dict(),
            "labrecorder": dataclasses.asdict(self.labrecorder),
            "body_mapping": self.body_mapping.to_dict(),
            "consent_version": consent.version,
        }


class RigFeed:
    """The calibration wizard's sample feed over the rig's device histories."""

    def __init__(self, rig: DeviceRig) -> None:
        self.rig = rig

    def samples(self, signal: str, seconds: float) -> list[Any]:
        return self.rig.history(SIGNAL_DEVICE[signal]).window(seconds)

    def now(self) -> float:
        """The rig's clock (a capture counts from the press at this time)."""
        return self.rig.clock()


def timing_line(
    snapshot: Snapshot, paced_ticks: int, frames: LiveFrames | None = None, display: str = ""
) -> tuple[str, bool]:
    """The live timing line of a run and whether it warns (late ticks above 1 %, any fault,
    display periods without a new frame above 1 %). ``frames``: the participant's display
    now (the run's feed), ``display`` its name (``headset``, ``mirror``)."""
    share = snapshot.late_ticks / paced_ticks if paced_ticks else 0.0
    faults = snapshot.progress.faults
    warn = share > TIMING_WARN_LATE_SHARE or faults > 0
    age = snapshot.source_age_s
    age_text = f"{age * 1e3:.0f} ms" if math.isfinite(age) else "none"
    text = (
        f"late ticks {snapshot.late_ticks} ({share:.1%}) · input faults {faults} · "
        f"input age {age_text}"
    )
    if frames is not None and frames.frames:
        text += " · " + display_text(frames, display)
        warn = warn or frames.missed_share > MISSED_FRAMES_LIMIT
    return text, warn


def display_text(frames: LiveFrames, display: str = "") -> str:
    """``headset 71.9 of 72 Hz, 3 missed (0.2 %)``: the display's live frame rate against its
    own rate and the display periods without a new frame so far."""
    rate = f"{frames.rate_hz:.1f}"
    if math.isfinite(frames.display_hz):
        rate += f" of {frames.display_hz:.0f}"
    return f"{display or 'display'} {rate} Hz, {frames.missed} missed ({frames.missed_share:.1%})"


def final_timing_line(quality: dict[str, Any]) -> tuple[str, bool]:
    """The timing line once a run has ended: the whole run's figures from its ``meta.json``
    quality block (the same numbers as the quality flags), not the last live update."""
    late = int(quality.get("late_ticks") or 0)
    share = float(quality.get("late_share") or 0.0)
    faults = int(quality.get("faults") or 0)
    warn = share > TIMING_WARN_LATE_SHARE or faults > 0
    text = f"whole run: late ticks {late} ({share:.1%}) · input faults {faults}"
    frames = quality.get("frames")
    if isinstance(frames, dict):
        rate = frames.get("frame_rate_hz")
        hz = frames.get("display_hz")
        part = f"{frames.get('display') or 'display'} "
        part += f"{float(rate):.1f}" if rate is not None else "n/a"
        part += f" of {float(hz):.0f} Hz" if hz is not None else " Hz"
        part += (
            f", {int(frames.get('missed') or 0)} missed "
            f"({float(frames.get('missed_share') or 0.0):.1%})"
        )
        p50, p99 = frames.get("latency_p50_ms"), frames.get("latency_p99_ms")
        if p50 is not None and p99 is not None:
            part += f", input to photon {float(p50):.0f} ms (p99 {float(p99):.0f})"
        text += " · " + part
        warn = warn or bool(frame_flags(frames))
    return text, warn


def preview_frame(course: Course) -> Any:
    """The FPV input before a run: the view from the course's start pose."""
    from sim.render import FrameInput

    return FrameInput(
        pos=np.array([course.start_position], dtype=float),
        status=np.zeros(1, dtype=np.int8),
        focal=0,
        heading_deg=float(course.start_heading_deg),
        collected=np.zeros(len(course.stars), dtype=bool),
    )


class DonePage(QWidget):
    back_requested = Signal()

    def __init__(self, participant: Participant, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        style.make_participant_facing(self)
        layout = QVBoxLayout(self)
        layout.addWidget(style.title_label("Thank you! The session is complete."))
        files = sorted(
            p.relative_to(participant.folder).as_posix() for p in participant.folder.rglob("*.json")
        )
        n_runs = len(participant.run_dirs())
        info = QLabel(
            f"{participant.id}: all {len(participant.protocol)} steps done. "
            f"{n_runs} run folders and {len(files)} records are in {participant.folder}."
        )
        info.setWordWrap(True)
        layout.addWidget(info)
        layout.addStretch(1)
        back = QPushButton("Back to the start screen")
        back.clicked.connect(self.back_requested.emit)
        layout.addWidget(back)


class MirrorHost:
    """The participant's FPV mirror: one widget for the whole session, shown on demand.

    With a second screen it is a window of its own there (:class:`widgets.fpv_mirror.
    FpvMirrorWindow`, shown without activation, never taking the keyboard, remembering where the
    experimenter put it). With one screen it is docked at the right of the console
    (:meth:`attach` gives the console's window), where it can never cover the run controls; the
    dock keeps the width the experimenter gives it. A run of another course only changes the
    course it renders (:meth:`FpvMirror.set_course`). :meth:`hide` puts it away between runs
    (the start screen, a questionnaire); :meth:`close` releases it for good.
    """

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.widget: Any = None  # the FpvMirror
        self.window: Any = None  # the FpvMirrorWindow on a second screen
        self.dock: QDockWidget | None = None  # the dock in the console on one screen
        self.console: QMainWindow | None = None
        # What the mirror shows: a callable returning the newest FrameInput, or a run's display
        # feed when the mirror is the participant's display (laptop mode: it logs the frames).
        self._provider: Any = lambda: None
        self._feed = ForwardingFeed(lambda: self._provider)

    def attach(self, console: QMainWindow) -> None:
        """The console window the mirror docks in (one screen) and hands activation back to."""
        self.console = console

    def set_frames(self, frames: Any) -> None:
        """Show ``frames`` (a callable or a :class:`sim.frames.DisplayFeed`) from the next
        poll, in the mirror already shown."""
        self._provider = frames

    @property
    def docked(self) -> bool:
        return self.dock is not None and self.widget is not None and self.window is None

    def show(self, course: Course, frames: Any) -> None:
        """Show ``frames`` (the newest FrameInput, or a display feed) for ``course``: the same
        mirror widget, with the renderer kept while the course stays the same."""
        if not self.enabled:
            return
        self._provider = frames
        from widgets.fpv_mirror import FpvMirror

        if self.widget is None:
            self.widget = FpvMirror(course, self._feed)
        else:
            self.widget.set_course(course)
            self.widget.set_frames(self._feed)
        if len(QGuiApplication.screens()) >= 2 or self.console is None:
            self._show_in_window()
        else:
            self._show_docked()

    def _show_in_window(self) -> None:
        from widgets.fpv_mirror import FpvMirrorWindow

        if self.dock is not None:
            self.dock.hide()
            self.dock.setWidget(None)  # type: ignore[arg-type]
        if self.window is None:
            self.window = FpvMirrorWindow(self.widget, owner=self.console)
            self.window.show_on_screen(prefer_secondary=True)
        elif not self.window.isVisible():
            self.window.show()
        self.widget.show()

    def _show_docked(self) -> None:
        console = self.console
        assert console is not None
        if self.window is not None:  # the second screen went away: dock it
            self.window.layout().removeWidget(self.widget)
            self.widget.setParent(None)
            self.window.close()
            self.window.deleteLater()
            self.window = None
        if self.dock is None:
            self.dock = QDockWidget("Participant's view (FPV)", console)
            self.dock.setObjectName("fpv-mirror")
            self.dock.setFeatures(QDockWidget.DockWidgetFeature.NoDockWidgetFeatures)
            self.dock.setFocusPolicy(Qt.FocusPolicy.NoFocus)
            console.addDockWidget(Qt.DockWidgetArea.RightDockWidgetArea, self.dock)
            w = self.widget.settings.size[0]
            self.dock.setMinimumWidth(DOCK_MIN_WIDTH_PX)
            console.resizeDocks([self.dock], [min(w, DOCK_WIDTH_PX)], Qt.Orientation.Horizontal)
        if self.dock.widget() is not self.widget:
            self.dock.setWidget(self.widget)
        self.dock.show()
        self.widget.show()

    @property
    def mirror(self) -> Any:
        return self.widget

    def follow_polls(self, on: bool) -> None:
        """During a paced run the mirror renders right after each monitor poll (after a tick
        end, like the monitor) instead of on its own timer; ``on=False`` gives it back."""
        m = self.mirror
        if m is None:
            return
        if on:
            m.timer.stop()
        elif m.isVisible() and m.error is None:
            m.timer.start()

    def refresh(self) -> None:
        m = self.mirror
        if m is not None and m.isVisible():
            m.refresh()

    @property
    def visible(self) -> bool:
        return self.widget is not None and self.widget.isVisible()

    def hide(self) -> None:
        """Put the mirror away (it keeps its renderer, window and place for the next run)."""
        if self.window is not None:
            self.window.hide()
        if self.dock is not None:
            self.dock.hide()
        self._provider = lambda: None

    def close(self) -> None:
        """Release the mirror for good (the console closes)."""
        if self.window is not None:
            self.window.close()
            self.window.deleteLater()
            self.window = None
        if self.widget is not None:
            self.widget.release()
            if self.dock is not None:
                self.dock.setWidget(None)  # type: ignore[arg-type]
            self.widget.deleteLater()
            self.widget = None
        if self.dock is not None:
            if self.console is not None:
                self.console.removeDockWidget(self.dock)
            self.dock.deleteLater()
            self.dock = None


def preview_text(preview: Any) -> str:
    """The live input before a run: its raw signals and the command they would deliver."""
    raw = "  ".join(f"{k} {v:+.2f}" for k, v in preview.signals.items())
    raw_line = f"\nInput now ({preview.source}): {raw}" if raw else ""
    if preview.u is None:
        return f"Input ({preview.source}): {preview.problem}{raw_line}"
    f, lat, v, y, rho = (float(x) for x in preview.u)
    return (
        f"Would deliver: forward {f:+.1f} m/s, lateral {lat:+.1f} m/s, "
        f"vertical {v:+.1f} m/s, yaw {y:+.0f} °/s, spacing {rho:.1f} m{raw_line}"
    )


class RunController(QObject):
    """Runs the run steps of the page it drives; see the module docstring."""

    run_ended = Signal(bool)  # the step was completed
    polled = Signal()  # after every monitor poll (the status bar refreshes in step)
    run_started = Signal()

    def __init__(
        self,
        page: RunPage,
        participant: Participant,
        rig: DeviceRig,
        settings: ConsoleSettings,
        model: SessionModel,
        mirror: MirrorHost,
        course: Course | None = None,
        step: Step | None = None,
        markers: MarkerOutlet | None = None,
    ) -> None:
        super().__init__()
        self.markers = markers  # the session's LSL marker outlet (runs put their events on it)
        self.step = step or participant.next_step()
        self.page = page
        self.participant = participant
        self.rig = rig
        self.settings = settings
        self.model = model
        self.mirror = mirror
        self.job: RunJob | None = None
        # Not ``thread``: an attribute of that name would hide QObject.thread().
        self.run_thread: RunThread | None = None
        self.last_result: RunResult | None = None
        self.last_completed = False
        self._last_snapshot: Any = None
        self._before_start = READY  # the page's state when Start was clicked
        self.preparing_timer = QTimer(self)
        self.preparing_timer.setInterval(PREPARING_POLL_MS)
        self.preparing_timer.timeout.connect(self._prepared)
        self._fpv_frame: Any = None
        self._fpv_snapshot: Any = None
        self.display_name = ""  # the display drawing from the run's feed: headset, mirror, ""
        self.frames_polled = 0
        # A single-shot timer re-armed after each poll: in a paced run it fires just after a
        # tick has ended, so the redraw (which holds the GIL while Qt paints) falls in the
        # loop's idle time instead of on a tick deadline.
        self.timer = QTimer(self)
        self.timer.setSingleShot(True)
        self.timer.setTimerType(Qt.TimerType.PreciseTimer)
        self.timer.timeout.connect(self._poll_and_rearm)
        page.start_requested.connect(self.start)
        page.stop_requested.connect(self.stop)
        page.end_requested.connect(self.end_practice)
        page.keep_requested.connect(self.keep)
        # The body preview maps the live posture with the participant's calibration.
        self._ranges: Any = None
        if self.step is not None and self.step.interface == Interface.BODY:
            try:
                self._ranges = participant_ranges(participant, settings.body_mapping)
            except SwarmStudyError as exc:
                log.warning("no calibration for the input preview: %s", exc)
        self.preview_timer = QTimer(self)
        self.preview_timer.setInterval(PREVIEW_MS)
        self.preview_timer.timeout.connect(self.update_preview)
        if self.step is not None and self.step.is_run:
            self.preview_timer.start()
            self.update_preview()
        if course is not None:
            rig.prepare_course(course)
            # The FPV shows the start pose until the run starts; its renderer (slow to create
            # on software OpenGL) is made now, not in the first ticks of the run.
            self._fpv_frame = preview_frame(course)
            self.mirror.show(course, self.fpv_frame)
            self.rig.frames = self.fpv_frame

    @property
    def running(self) -> bool:
        return self.run_thread is not None

    def release(self) -> None:
        """The step's page is being replaced: stop the timers and let go of the run (its loop,
        simulation and logger) and the page now, not when Qt gets round to deleting this object
        (a whole study day in one console must not keep every run alive)."""
        self.timer.stop()
        self.preview_timer.stop()
        self.preparing_timer.stop()
        if self.run_thread is not None:  # never while a run goes; the session refuses that
            log.warning("releasing the run controller of a running run; it keeps running")
            return
        self.job = None
        self._last_snapshot = self._fpv_snapshot = self._fpv_frame = None

    @Slot()
    def update_preview(self) -> None:
        """Before a run (and between attempts): the live input and whether Start may go."""
        if self.running or self.step is None or self.step.interface is None:
            return
        try:
            preview = self.rig.preview(self.step.interface, self._ranges)
        except (SwarmStudyError, KeyError) as exc:
            self.page.set_preview(f"Input: {exc}", str(exc))
            return
        self.page.set_preview(preview_text(preview), preview.blocking)

    def _refuse(self, text: str) -> None:
        log.error("cannot start the run: %s", text)
        state = self.page.state
        if state == STARTING:
            state = self._before_start
        self.page.set_state(
            state if state in (READY, ENDED) else ENDED,
            f"Cannot start the run: {text}",
            completed=False,
            why_invalid=self.page.why_invalid,
        )

    @Slot()
    def start(self) -> None:
        """Start the run. The page says so at once; when the simulation is still being prepared
        (:mod:`study.running.warmup`) it says "preparing…" and the run starts when that is done."""
        if self.running or self.step is None or self.page.state == STARTING:
            return
        self.update_preview()
        if self.page.start_blocked:
            self._refuse(self.page.start_blocked)
            return
        self._before_start = self.page.state
        prep = warmup.current()
        if prep is not None and not prep.done:
            log.info("Start: waiting for the simulation to be prepared")
            self.page.set_state(STARTING, PREPARING_RUN_TEXT)
            self.preparing_timer.start()
            return
        self.page.set_state(STARTING)
        self.page.repaint()  # the page answers the click before the run is built
        self._begin()

    @Slot()
    def _prepared(self) -> None:
        prep = warmup.current()
        if prep is not None and not prep.done:
            return
        self.preparing_timer.stop()
        if self.page.state != STARTING:
            return
        self.update_preview()
        if self.page.start_blocked:
            self._refuse(self.page.start_blocked)
            return
        self.page.set_state(STARTING)
        self._begin()

    def _begin(self) -> None:
        assert self.step is not None  # start() and _prepared() begin only a run step's run
        try:
            job = RunJob(
                self.participant,
                self.rig,
                sim_config=self.settings.sim,
                loop_config=self.settings.runloop,
                body_mapping=self.settings.body_mapping,
                expected_step=self.step.id,
                markers=self.markers,
                recorder=self.settings.labrecorder,
                display=self.settings.display,
            )
        except (SwarmStudyError, OSError) as exc:
            self._refuse(str(exc))
            return
        self.preview_timer.stop()
        self.rig.neutral_inputs()  # nothing held before Start flies the run
        self.job = job
        self._last_snapshot = None
        self.page.monitor.reset_trail()
        self.run_thread = RunThread(job)
        self.run_thread.finished.connect(self._finished)
        self.page.set_state(RUNNING)
        self.page.set_timing("", False)
        self._show_run_display(job)
        self.model.refresh()
        self.mirror.follow_polls(True)
        self.run_thread.start()
        self.timer.start(round(1000 / POLL_HZ))
        self.run_started.emit()

    @Slot(str)
    def stop(self, reason: str) -> None:
        if self.run_thread is None:
            return
        self.run_thread.request_stop(reason)
        self.page.set_state(STOPPING)

    @Slot()
    def end_practice(self) -> None:
        """Free practice: its normal end (outcome ``ended``)."""
        if self.run_thread is None or self.job is None or not self.job.free_practice:
            return
        self.job.request_end()
        self.page.set_state(STOPPING)

    @Slot(str)
    def keep(self, reason: str) -> None:
        """Keep the invalid run that just ended as recorded, for the experimenter's reason."""
        job = self.job
        if self.running or job is None or self.last_completed:
            return
        try:
            job.keep(reason)
        except (SwarmStudyError, OSError) as exc:  # OSError: a read-only or full disk
            self._refuse(f"the run was not kept: {exc}")
            return
        self.last_completed = True
        self.model.refresh()
        self.page.set_state(
            ENDED,
            f"{job.run_id}: kept as recorded although {self.page.why_invalid} ({reason}).",
            completed=True,
        )
        self.run_ended.emit(True)

    def _show_run_display(self, job: RunJob) -> None:
        """The participant's display draws the run from its feed (and so writes the frame
        log): the headset when there is one, else the mirror (laptop mode). The other display
        (the experimenter's mirror beside a headset) shows the newest tick."""
        self.rig.frames = self.fpv_frame
        self.mirror.set_frames(self.fpv_frame)
        self.display_name = ""
        if job.display is None:
            return
        if self.rig.headset is not None:
            self.rig.frames = job.display
            self.display_name = "headset"
        elif self.mirror.enabled:
            self.mirror.set_frames(job.display)
            self.display_name = "mirror"

    def fpv_frame(self) -> Any:
        """The newest swarm state as the FPV renderer's input (the same object until it changes)."""
        job = self.job
        if job is None:
            return self._fpv_frame
        snap = job.snapshot()
        if snap is None or snap is self._fpv_snapshot:
            return self._fpv_frame
        from sim.render import FrameInput

        self._fpv_snapshot = snap
        self._fpv_frame = FrameInput.from_state(snap.state, snap.progress.collected)
        return self._fpv_frame

    def next_poll_ms(self, now: float | None = None) -> int:
        """Milliseconds to the next poll: about 1/POLL_HZ, aligned to just after a tick end."""
        period = 1.0 / POLL_HZ
        job = self.job
        if job is None or not job.input.paced:
            return round(period * 1000)
        now = time.monotonic() if now is None else now
        snap = job.snapshot()
        last = snap.wall if snap is not None else 0.0
        if last <= 0.0 or now - last > 0.5:
            return round(period * 1000)
        dt = job.sim_config.dt
        k = math.ceil((now + period - last) / dt)
        when = last + k * dt + PHASE_MARGIN_S
        return max(0, round((when - now) * 1000))

    @Slot()
    def _poll_and_rearm(self) -> None:
        self.poll()
        self.mirror.refresh()
        self.polled.emit()
        if self.running:
            self.timer.start(self.next_poll_ms())

    @Slot()
    def poll(self) -> None:
        """30 Hz: the newest snapshot to the monitor (nothing when the loop has not moved)."""
        job = self.job
        if job is None:
            return
        snap = job.snapshot()
        if snap is None or snap is self._last_snapshot:
            return
        self._last_snapshot = snap
        self.page.show_frame(MonitorFrame.of_snapshot(snap))
        self.frames_polled += 1
        if self.frames_polled % POLL_HZ == 1:  # once a second
            live = job.display.live() if job.display is not None else None
            self.page.set_timing(
                *timing_line(snap, job.loop.stats.paced_ticks, live, self.display_name)
            )

    @Slot(object)
    def _finished(self, result: RunResult | None) -> None:
        self.timer.stop()
        self.rig.neutral_inputs()  # a key still down now must not fly the next run
        self.mirror.follow_polls(False)
        self.rig.frames = self.fpv_frame  # the run's feed is closed: the final tick from here
        self.mirror.set_frames(self.fpv_frame)
        job, thread = self.job, self.run_thread
        assert job is not None and thread is not None
        thread.wait()
        self.poll()
        self.run_thread = None
        self.last_result = result
        record_error = ""
        try:
            completed = job.finish()
        except (SwarmStudyError, OSError) as exc:
            # A full or read-only disk: the page still leaves "running" and says why.
            log.error("recording the run's end failed: %s", exc)
            completed = False
            record_error = f"the run's end could not be recorded: {exc}"
        self.last_completed = completed
        self.model.refresh()
        why_invalid = ""
        flags: list[str] = []
        try:
            meta = read_meta(job.run_dir)
            flags = quality_flags(meta)
            quality = meta.get("quality")
            if isinstance(quality, dict):
                self.page.set_timing(*final_timing_line(quality))
            if not completed:
                why_invalid = meta_validity(meta).reason
        except (SwarmStudyError, OSError) as exc:
            log.error("reading %s: %s", job.run_dir, exc)
        if result is None:
            text = f"The run failed; its log is kept in {job.run_dir.name}."
        else:
            s = result.summary
            line = s.line() if s is not None else result.outcome
            text = f"{result.run_id}: {line}"
            if result.abort_reason:
                text += f" (abort reason: {result.abort_reason})"
            if result.error:
                text += f" [{result.error}]"
        if record_error:
            text += f" [{record_error}]"
        if not completed:
            text += (
                f". Not valid ({why_invalid or 'the run did not end normally'}): repeat it "
                "(default), or keep it as recorded with a reason."
            )
        self.page.set_state(ENDED, text, completed=completed, why_invalid=why_invalid, flags=flags)
        if not completed:
            self.preview_timer.start()
        self.run_ended.emit(completed)

    def shutdown(self, reason: str, timeout_s: float = 15.0) -> bool:
        """Stop a running run and wait (processing events) until its end is recorded."""
        if self.run_thread is None:
            return True
        self.stop(reason)
        deadline = time.monotonic() + timeout_s
        while self.run_thread is not None and time.monotonic() < deadline:
            QCoreApplication.processEvents(QEventLoop.ProcessEventsFlag.AllEvents, 50)
            if self.run_thread is not None and not self.run_thread.is_running():
                # The finished signal is queued; deliver it.
                QCoreApplication.processEvents()
        return self.run_thread is None


class SessionController(QObject):
    """Shows and records the steps of the participant on screen."""

    page_changed = Signal(object)  # the new page widget
    back_to_start = Signal()
    run_polled = Signal()  # the run page polled the run (about 30 Hz, after a tick end)
    run_active_changed = Signal(bool)

    def __init__(
        self,
        rig: DeviceRig,
        settings: ConsoleSettings,
        model: SessionModel,
        show_page: Callable[[QWidget], None],
        mirror: MirrorHost,
    ) -> None:
        super().__init__()
        self.rig = rig
        self.settings = settings
        self.model = model
        self._show_page = show_page
        self.mirror = mirror
        self.consent: ConsentText = load_consent(settings.consent_file)
        self.page: QWidget | None = None
        self.step: Step | None = None
        self.runs: RunController | None = None
        self._courses: dict[str, Course] = {}
        self.markers: MarkerOutlet | None = None  # LSL markers while a participant is open

    @property
    def participant(self) -> Participant | None:
        return self.model.participant

    @property
    def run_active(self) -> bool:
        return self.runs is not None and self.runs.running

    def open(self, participant: Participant) -> None:
        """Resume ``participant``: interrupted runs are recorded, then the next step shows."""
        lost = participant.recover()
        if lost:
            log.warning("%s: interrupted runs recorded: %s", participant.id, ", ".join(lost))
        self.model.set_participant(participant)
        self._open_markers(participant)
        self.show_current()

    def _open_markers(self, participant: Participant) -> None:
        """With LSL on, one marker stream while the participant is open (study.recording.lsl)."""
        self._close_markers()
        lsl = self.settings.runloop.lsl
        if not lsl.enabled:
            return
        from sim.provenance import software_info

        sw = software_info()
        context = StreamContext(
            participant=participant.id,
            software_version=str(sw.get("version") or ""),
            git_sha=str(sw.get("git_sha") or ""),
        )
        try:
            self.markers = MarkerOutlet(lsl, context)
        except (RuntimeError, OSError) as exc:  # liblsl could not open the outlet
            log.error("LSL marker stream not available: %s", exc)

    def _close_markers(self) -> None:
        if self.markers is not None:
            self.markers.close()
            self.markers = None

    def redo(self, step_id: str, reason: str) -> str:
        """Redo a completed step (see :meth:`Participant.redo_step`); "" or the error text."""
        p = self.participant
        if p is None:
            return "no participant is open"
        if self.run_active:
            return "a run is in progress"
        try:
            p.redo_step(step_id, reason)
        except (SwarmStudyError, OSError) as exc:  # OSError: a read-only or full disk
            log.error("redo %s: %s", step_id, exc)
            return str(exc)
        self.show_current()
        return ""

    def close_participant(self) -> None:
        self.rig.assume_pose(None)
        self._drop_runs()
        if self.model.participant is not None:
            self.model.participant.close()  # release its writer lock (study.records.participants)
        self.model.set_participant(None)
        self._close_markers()
        self.page = None
        self.step = None

    def _drop_runs(self) -> None:
        if self.runs is not None:
            self.runs.release()
            self.runs.deleteLater()
            self.runs = None

    def texts(self) -> QuestionnaireTexts:
        """The questionnaire texts of the lab settings' language (read once, then cached)."""
        return self.settings.lab.questionnaire_texts()

    def course(self, course_id: str) -> Course:
        if course_id not in self._courses:
            self._courses[course_id] = load_course(course_id)
        return self._courses[course_id]

    # ------------------------------------------------------------------------------------------
    def show_current(self) -> None:
        p = self.participant
        if p is None:
            return
        self._drop_runs()
        self.rig.assume_pose(None)
        step = p.next_step()
        self.step = step
        if step is None or not step.is_run:
            self.mirror.hide()  # the FPV is a run's; the participant's view may need the screen
        page = self._page_for(p, step)
        self.page = page
        self._show_page(page)
        self.model.refresh()
        self.page_changed.emit(page)

    def _page_for(self, p: Participant, step: Step | None) -> QWidget:
        if step is None:
            done = DonePage(p)
            done.back_requested.connect(self.back_to_start.emit)
            return done
        label = INTERFACE_LABELS.get(step.interface or "", "")
        if step.kind == CONSENT:
            c = self.consent
            consent = ConsentPage(c.text, c.version, c.sha256)
            initials = p.manifest.experimenter  # typed at registration
            if initials:
                consent.initials.setText(initials)
            consent.accepted.connect(lambda initials: self._consent(initials, True))
            consent.declined.connect(lambda initials: self._consent(initials, False))
            return consent
        if step.kind == DEMOGRAPHICS:
            demographics = DemographicsPage(texts=self.texts())
            demographics.submitted.connect(lambda r: self._submit(p.submit_demographics, r))
            return demographics
        if step.kind == CALIBRATION:
            cal = Calibration(forward_axis=self.rig.config.imu.forward_axis)
            wizard = CalibrationWizard(
                cal,
                RigFeed(self.rig),
                self.settings.body_mapping,
                capture_timeout_s=self.settings.capture_timeout_s,
            )
            wizard.pose_shown.connect(lambda pose: self.rig.assume_pose(pose or None))
            wizard.saved.connect(lambda data: self._submit(p.submit_calibration, data))
            return wizard
        if step.kind == TLX:
            tlx = TLXPage(label, np.random.default_rng(), texts=self.texts())
            tlx.submitted.connect(lambda r: self._submit(p.submit_tlx, r))
            return tlx
        if step.kind == SUS:
            sus = SUSPage(label, texts=self.texts())
            sus.submitted.connect(lambda r: self._submit(p.submit_sus, r))
            return sus
        if step.kind == FINAL:
            final = FinalPage(texts=self.texts())
            final.submitted.connect(lambda r: self._submit(p.submit_final, r))
            return final
        # A run step.
        assert step.course is not None and step.interface is not None and step.block is not None
        run_page = RunPage()
        info = RunStepInfo(
            step_id=step.id,
            title=step.title,
            kind=step.kind,
            interface=step.interface,
            interface_label=label,
            course_id=step.course,
            block=step.block,
            recorded=step.recorded,
            failed_attempts=len(self.model.failed_attempts(step.id)),
            free_practice_s=p.protocol.settings.free_practice_s,
            keyboard=self.rig.uses_keyboard,
        )
        run_page.show_step(info, self.course(step.course))
        self.runs = RunController(
            run_page,
            p,
            self.rig,
            self.settings,
            self.model,
            self.mirror,
            self.course(step.course),
            step=step,
            markers=self.markers,
        )
        self.runs.polled.connect(self.run_polled.emit)
        self.runs.run_started.connect(lambda: self.run_active_changed.emit(True))
        self.runs.run_ended.connect(lambda _completed: self.run_active_changed.emit(False))
        run_page.continue_requested.connect(self.show_current)
        return run_page

    def _consent(self, initials: str, accepted: bool) -> None:
        p = self.participant
        assert p is not None
        c = self.consent
        try:
            p.submit_consent(c.text, c.version, initials, accepted)
        except (SwarmStudyError, OSError) as exc:
            self._report(exc)
            return
        if accepted:
            self.show_current()
        else:
            self.model.refresh()
            self.back_to_start.emit()

    def _submit(self, submit: Callable[[Any], Any], response: Any) -> None:
        try:
            submit(response)
        except (SwarmStudyError, OSError) as exc:  # OSError: a full or read-only disk
            self._report(exc)
            return
        if self.markers is not None and self.step is not None:
            self.markers.submitted(self.step.kind, self.step.id)  # after it is on disk
        self.show_current()

    def _report(self, exc: Exception) -> None:
        log.error("%s", exc)
        page = self.page
        error = getattr(page, "error", None)
        if isinstance(error, QLabel):
            style.show_error(error, f"Not saved: {exc}")
