"""Desktop mirror of the participant's stereoscopic FPV (the left eye, or both side by side).

Without a headset the console shows it in its own window, on a second screen when there is one,
so a study can run with a monitor; with a headset it lets the experimenter see what the
participant sees. It renders with its own offscreen :class:`sim.render.FpvRenderer` (EGL on Linux)
and paints the image with QPainter, so it works on every Qt platform, ``offscreen`` included.

Public API
----------
``FpvMirror(course, frames, settings=None, mode="left")``
    ``frames`` is a snapshot provider: a callable returning the newest
    :class:`sim.render.FrameInput` (or None before a run), or a :class:`sim.frames.DisplayFeed`.
    The widget polls it on a QTimer at ``settings.fps`` (30 Hz by default) while it is visible,
    never per sim tick; a provider that returns the very same object again is not re-rendered.
    When the mirror is the participant's display (laptop mode) the console gives it the run's
    feed: each poll asks for the swarm at the time the image will be up (now plus the last
    render time), and reports the frame's times back, so the run's frame log holds the mirror's
    frames as it holds the headset's (``display_t`` is when the image was handed to Qt; the
    screen shows it at its next refresh, which is not measured). ``set_mode("left" | "side_by_side")``,
    ``refresh()`` (one poll, returns True when a new image was shown), ``set_frames(provider)``
    (another provider, e.g. the next run's), ``release()``. A snapshot that does not fit the
    mirror's course (a run of another course) is skipped with one warning.
    ``last_image`` holds the newest (H, W, 3) RGB image; ``error`` a message when no OpenGL
    context could be created (the widget then shows the message instead).
``FpvMirror.set_course(course)``   the same widget shows another course (a new renderer).
``FpvMirrorWindow(mirror, owner=None)``   a top-level window around a mirror, for a second
    screen; it is shown without activation and never takes the keyboard (an activation is handed
    back to ``owner``). ``show_on_screen(prefer_secondary=True, fullscreen=False)`` places it:
    where the mirror window was last moved or resized to (``FpvMirrorWindow.remembered``, kept in
    memory for the console's lifetime), else on a secondary screen, else out of the console's
    way on the shared screen (``default_geometry``). The console itself docks the mirror in its
    window when there is one screen (:class:`app.session.MirrorHost`).
``choose_screen(screens, primary, prefer_secondary)``   the screen rule, testable without Qt.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

import numpy as np
from PySide6.QtCore import QEvent, QRect, QSize, Qt, QTimer
from PySide6.QtGui import (
    QColor,
    QGuiApplication,
    QImage,
    QMoveEvent,
    QPainter,
    QResizeEvent,
    QScreen,
)
from PySide6.QtWidgets import QApplication, QVBoxLayout, QWidget

from sim.course import Course
from sim.frames import DisplayFeed, FrameTimes, as_display_feed
from sim.render import FpvRenderer, FrameInput, RenderSettings
from widgets import style

log = logging.getLogger(__name__)

MODES = ("left", "side_by_side")
SHARED_SCREEN_MARGIN_PX = 24  # gap to the screen edge when the mirror shares the console's screen
T = TypeVar("T")


def choose_screen(screens: Sequence[T], primary: T, prefer_secondary: bool = True) -> T:
    """The first screen that is not the primary one when asked for and present, else primary."""
    if prefer_secondary:
        for s in screens:
            if s is not primary:
                return s
    return primary


class FpvMirror(QWidget):
    """What the participant sees, redrawn on a timer; see the module docstring."""

    def __init__(
        self,
        course: Course,
        frames: Callable[[], FrameInput | None] | DisplayFeed,
        settings: RenderSettings | None = None,
        mode: str = "left",
        parent: QWidget | None = None,
        renderer_factory: Callable[[], FpvRenderer] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(parent)
        self.course = course
        self.settings = settings or RenderSettings()
        self._feed = as_display_feed(frames)
        self._clock = clock
        # How long a render takes (a running mean, at most one period): the next image is up
        # that long after the poll begins, which is the display time the feed is asked for.
        self._render_s = 0.0
        self._custom_factory = renderer_factory
        self._factory = renderer_factory or (lambda: FpvRenderer(course, self.settings))
        self._renderer: FpvRenderer | None = None
        self._last_frame: FrameInput | None = None
        self._qimage: QImage | None = None
        self.last_image: np.ndarray | None = None
        self.frames_shown = 0
        self.polls = 0
        self.error: str | None = None
        self.snapshot_errors = 0
        self.mode = "left"
        self.set_mode(mode)
        self.timer = QTimer(self)
        self.timer.setInterval(max(1, round(1000.0 / self.settings.fps)))
        self.timer.timeout.connect(self.refresh)
        self.setMinimumSize(160, 120)
        self.setAttribute(Qt.WidgetAttribute.WA_OpaquePaintEvent)
        self.setFocusPolicy(Qt.FocusPolicy.NoFocus)  # it shows; it never takes the keyboard

    # ------------------------------------------------------------------------------------------
    def set_mode(self, mode: str) -> None:
        """``left`` shows the left eye, ``side_by_side`` both eyes."""
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if mode != self.mode:
            self._last_frame = None  # re-render the current frame in the new layout
        self.mode = mode

    def showEvent(self, event: Any) -> None:
        super().showEvent(event)
        if self.error is None:
            self.timer.start()

    def hideEvent(self, event: Any) -> None:
        self.timer.stop()
        super().hideEvent(event)

    def closeEvent(self, event: Any) -> None:
        self.release()
        super().closeEvent(event)

    def release(self) -> None:
        """Stop polling and free the renderer's OpenGL context. Idempotent."""
        self.timer.stop()
        if self._renderer is not None:
            self._renderer.release()
            self._renderer = None

    def set_course(self, course: Course) -> None:
        """Show ``course`` from now on: the renderer of the old one is released and the next
        poll makes the new one's (the same widget and window stay: one mirror a session)."""
        if course.sha256 == self.course.sha256:
            return
        self.release()
        self.course = course
        if self._custom_factory is None:
            self._factory = lambda: FpvRenderer(course, self.settings)
        self._last_frame = None
        self._qimage = None
        self.last_image = None
        self.snapshot_errors = 0
        if self.isVisible() and self.error is None:
            self.timer.start()
        self.update()

    def set_frames(self, frames: Callable[[], FrameInput | None] | DisplayFeed) -> None:
        """Poll another snapshot provider (or feed) from now on."""
        self._feed = as_display_feed(frames)
        self._last_frame = None

    # ------------------------------------------------------------------------------------------
    def refresh(self) -> bool:
        """Poll the provider once; render and repaint when it has a new snapshot."""
        self.polls += 1
        if self.error is not None:
            return False
        began = self._clock()
        frame = self._feed.frame_at(began + min(self._render_s, 1.0 / self.settings.fps))
        if frame is None or frame is self._last_frame:
            return False
        if self._renderer is None:
            try:
                self._renderer = self._factory()
                began = self._clock()  # building the renderer is not the frame's render time
            except Exception as exc:  # noqa: BLE001 - no GL here: say so in the view, once
                self.error = f"FPV mirror unavailable: {exc}"
                log.error("%s", self.error)
                self.timer.stop()
                self.update()
                return False
        try:
            if self.mode == "left":
                img = self._renderer.render_eye_image(frame, eye=0)
            else:
                img = self._renderer.render_side_by_side(frame)
        except ValueError as exc:  # a snapshot of another course: skip it, say so once
            self._last_frame = frame
            self.snapshot_errors += 1
            if self.snapshot_errors == 1:
                log.warning("FPV mirror: snapshot not shown (%s)", exc)
            return False
        self._last_frame = frame
        self._show(img)
        shown = self._clock()
        took = shown - began
        self._render_s = took if self.frames_shown <= 1 else 0.8 * self._render_s + 0.2 * took
        self._feed.frame_shown(
            FrameTimes(
                source="mirror",
                display_t=shown,
                period_s=1.0 / self.settings.fps,
                wait_t=began,
                begin_t=began,
                end_t=shown,
                render_ms=(took * 1e3, math.nan),  # the whole image, either mode
                display_clock="handed",
            )
        )
        return True

    def _show(self, img: np.ndarray) -> None:
        self.last_image = img
        h, w, _ = img.shape
        self._qimage = QImage(img.data, w, h, 3 * w, QImage.Format.Format_RGB888).copy()
        self.frames_shown += 1
        self.update()

    def image_rect(self) -> QRect:
        """Where the image is painted: as large as fits, aspect ratio kept, centred."""
        if self._qimage is None:
            return QRect()
        iw, ih = self._qimage.width(), self._qimage.height()
        scale = min(self.width() / iw, self.height() / ih)
        w, h = max(1, int(iw * scale)), max(1, int(ih * scale))
        return QRect((self.width() - w) // 2, (self.height() - h) // 2, w, h)

    def paintEvent(self, event: Any) -> None:
        p = QPainter(self)
        p.fillRect(self.rect(), QColor(style.VIDEO_BACKGROUND))
        if self._qimage is not None:
            p.setRenderHint(QPainter.RenderHint.SmoothPixmapTransform, True)
            p.drawImage(self.image_rect(), self._qimage)
        else:
            p.setPen(QColor(style.VIDEO_TEXT_COLOR))
            text = self.error or "FPV mirror: waiting for the swarm"
            p.drawText(self.rect(), Qt.AlignmentFlag.AlignCenter | Qt.TextFlag.TextWordWrap, text)
        p.end()


@dataclass(frozen=True)
class Placement:
    """Where a mirror window was last: its geometry (client area) and the name of its screen."""

    geometry: QRect
    screen: str


def _find_screen(screens: Sequence[Any], placement: Placement) -> Any | None:
    """The connected screen of that name (None: it was unplugged). Some platforms name their
    screens "" or alike; of several with the name, the one holding the window's centre."""
    named = [s for s in screens if s.name() == placement.screen]
    for s in named:
        if s.geometry().contains(placement.geometry.center()):
            return s
    return named[0] if named else None


def _clamped(rect: QRect, area: QRect) -> QRect:
    """``rect`` moved (and if need be shrunk) so it lies inside ``area``."""
    w, h = min(rect.width(), area.width()), min(rect.height(), area.height())
    x = min(max(rect.x(), area.left()), area.left() + area.width() - w)
    y = min(max(rect.y(), area.top()), area.top() + area.height() - h)
    return QRect(x, y, w, h)


def default_geometry(area: QRect, size: QSize, avoid: QRect | None, shared: bool) -> QRect:
    """Where a mirror window goes when there is no remembered placement.

    On a screen of its own (``shared`` False: the participant's monitor) it takes the top-left
    corner at its natural size, as large as fits. On a screen it shares with the console it is
    scaled down to at most half the screen each way (aspect ratio kept) and put in the corner
    that covers least of the console's window ``avoid`` (bottom-right on a tie), so it never
    hides the console's controls behind a 640x480 image at (0, 0).
    """
    w, h = max(1, size.width()), max(1, size.height())
    if not shared:
        return _clamped(QRect(area.topLeft(), QSize(w, h)), area)
    scale = min(1.0, (area.width() // 2) / w, (area.height() // 2) / h)
    w, h = max(160, int(w * scale)), max(120, int(h * scale))
    m = SHARED_SCREEN_MARGIN_PX
    left, top = area.left() + m, area.top() + m
    right, bottom = area.left() + area.width() - m - w, area.top() + area.height() - m - h
    corners = [(right, bottom), (left, bottom), (right, top), (left, top)]
    best: QRect | None = None
    best_overlap = -1
    for x, y in corners:
        r = _clamped(QRect(x, y, w, h), area)
        common = r.intersected(avoid) if avoid is not None else QRect()
        overlap = 0 if common.isEmpty() else common.width() * common.height()
        if best is None or overlap < best_overlap:
            best, best_overlap = r, overlap
    assert best is not None
    return best


class FpvMirrorWindow(QWidget):
    """A top-level window holding a mirror, for a second screen.

    The console makes a new window for every course, so the window's place is remembered at
    class level (:attr:`remembered`, a :class:`Placement`): whenever the experimenter moves or
    resizes a shown window, and when it closes, its geometry and screen are stored, and the next
    window opens there. Only in memory, for the console's lifetime: nothing is written to the
    user's settings (tests stay hermetic). :meth:`forget_placement` clears it.
    """

    remembered: ClassVar[Placement | None] = None

    def __init__(self, mirror: FpvMirror, owner: QWidget | None = None) -> None:
        super().__init__(None)
        self.mirror = mirror
        self.owner = owner  # the console window: activation goes back there
        self._placed = False  # placement events before show_on_screen are not the user's
        self.setWindowTitle("Swarm FPV")
        # Shown without activation and never accepting the keyboard: the experimenter's
        # shortcuts and the participant's stick keys stay with the console.
        self.setAttribute(Qt.WidgetAttribute.WA_ShowWithoutActivating)
        self.setWindowFlag(Qt.WindowType.WindowDoesNotAcceptFocus)
        self.setFocusPolicy(Qt.FocusPolicy.NoFocus)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(mirror)
        w, h = mirror.settings.size
        if mirror.mode == "side_by_side":
            w *= 2
        self.resize(w, h)

    @classmethod
    def forget_placement(cls) -> None:
        """Drop the remembered placement: the next window opens at the default place."""
        cls.remembered = None

    def _console_rect(self) -> QRect | None:
        """The frame of the largest other visible top-level window (the console), if any."""
        best: QRect | None = None
        for w in QApplication.topLevelWidgets():
            if w is self or not w.isVisible() or isinstance(w, FpvMirrorWindow):
                continue
            r = w.frameGeometry()
            if best is None or r.width() * r.height() > best.width() * best.height():
                best = r
        return best

    def placement_for(self, prefer_secondary: bool = True) -> tuple[QScreen, QRect]:
        """The screen and geometry the window opens with: the remembered ones when that screen
        is still connected (clamped to it), else :func:`choose_screen` and
        :func:`default_geometry`."""
        screens = QGuiApplication.screens()
        primary = QGuiApplication.primaryScreen()
        mem = FpvMirrorWindow.remembered
        if mem is not None:
            screen = _find_screen(screens, mem)
            if screen is not None:
                return screen, _clamped(QRect(mem.geometry), screen.availableGeometry())
        screen = choose_screen(screens, primary, prefer_secondary)
        console = self._console_rect()
        shared = len(screens) < 2 or (console is not None and screen.geometry().intersects(console))
        size = mem.geometry.size() if mem is not None else self.size()
        return screen, default_geometry(screen.availableGeometry(), size, console, shared)

    def show_on_screen(self, prefer_secondary: bool = True, fullscreen: bool = False) -> QScreen:
        """Show where the last mirror window was (see the class docstring), else on the second
        screen when present (else the primary, out of the console's way); returns the screen."""
        screen, geo = self.placement_for(prefer_secondary)
        self.winId()  # create the native window so it can be put on the screen first
        handle = self.windowHandle()
        if handle is not None:
            handle.setScreen(screen)
        self.setGeometry(geo)
        if fullscreen:
            self.showFullScreen()
        else:
            self.show()
        self._placed = True
        return screen

    def _remember(self) -> None:
        if not self._placed or not self.isVisible() or self.isFullScreen() or self.isMinimized():
            return
        screen = self.screen()
        FpvMirrorWindow.remembered = Placement(
            QRect(self.geometry()), screen.name() if screen is not None else ""
        )

    def moveEvent(self, event: QMoveEvent) -> None:
        super().moveEvent(event)
        self._remember()

    def resizeEvent(self, event: QResizeEvent) -> None:
        super().resizeEvent(event)
        self._remember()

    def changeEvent(self, event: QEvent) -> None:
        """A platform that activates it anyway (a click on some window managers; Qt's
        offscreen platform on every show) gets the activation handed back to the console."""
        super().changeEvent(event)
        if event.type() == QEvent.Type.ActivationChange and self.isActiveWindow():
            owner = self.owner
            if owner is not None and owner.isVisible():
                owner.activateWindow()

    def closeEvent(self, event: Any) -> None:
        self._remember()
        self.mirror.release()
        super().closeEvent(event)
