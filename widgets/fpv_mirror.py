"""Desktop mirror of the participant's stereoscopic FPV (the left eye, or both side by side).

Without a headset the console shows it in its own window, on a second screen when there is one,
so a study can run with a monitor; with a headset it lets the experimenter see what the
participant sees. It renders with its own offscreen :class:`sim.render.FpvRenderer` (EGL on Linux)
and paints the image with QPainter, so it works on every Qt platform, ``offscreen`` included.

Public API
----------
``FpvMirror(course, frames, settings=None, mode="left")``
    ``frames`` is a snapshot provider: a callable returning the newest
    :class:`sim.render.FrameInput` (or None before a run). The widget polls it on a QTimer at
    ``settings.fps`` (30 Hz by default) while it is visible, never per sim tick; a provider that
    returns the very same object again is not re-rendered. ``set_mode("left" | "side_by_side")``,
    ``refresh()`` (one poll, returns True when a new image was shown), ``set_frames(provider)``
    (another provider, e.g. the next run's), ``release()``. A snapshot that does not fit the
    mirror's course (a run of another course) is skipped with one warning.
    ``last_image`` holds the newest (H, W, 3) RGB image; ``error`` a message when no OpenGL
    context could be created (the widget then shows the message instead).
``FpvMirrorWindow(mirror)``   a top-level window around a mirror;
    ``show_on_screen(prefer_secondary=True, fullscreen=False)`` places it.
``choose_screen(screens, primary, prefer_secondary)``   the screen rule, testable without Qt.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import numpy as np
from PySide6.QtCore import QRect, Qt, QTimer
from PySide6.QtGui import QColor, QGuiApplication, QImage, QPainter, QScreen
from PySide6.QtWidgets import QVBoxLayout, QWidget

from sim.course import Course
from sim.render import FpvRenderer, FrameInput, RenderSettings

log = logging.getLogger(__name__)

MODES = ("left", "side_by_side")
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
        frames: Callable[[], FrameInput | None],
        settings: RenderSettings | None = None,
        mode: str = "left",
        parent: QWidget | None = None,
        renderer_factory: Callable[[], FpvRenderer] | None = None,
    ) -> None:
        super().__init__(parent)
        self.course = course
        self.settings = settings or RenderSettings()
        self._frames = frames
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

    def set_frames(self, frames: Callable[[], FrameInput | None]) -> None:
        """Poll another snapshot provider from now on."""
        self._frames = frames
        self._last_frame = None

    # ------------------------------------------------------------------------------------------
    def refresh(self) -> bool:
        """Poll the provider once; render and repaint when it has a new snapshot."""
        self.polls += 1
        if self.error is not None:
            return False
        frame = self._frames()
        if frame is None or frame is self._last_frame:
            return False
        if self._renderer is None:
            try:
                self._renderer = self._factory()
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
        p.fillRect(self.rect(), QColor(0, 0, 0))
        if self._qimage is not None:
            p.setRenderHint(QPainter.RenderHint.SmoothPixmapTransform, True)
            p.drawImage(self.image_rect(), self._qimage)
        else:
            p.setPen(QColor(200, 200, 200))
            text = self.error or "FPV mirror: waiting for the swarm"
            p.drawText(self.rect(), Qt.AlignmentFlag.AlignCenter | Qt.TextFlag.TextWordWrap, text)
        p.end()


class FpvMirrorWindow(QWidget):
    """A top-level window holding a mirror, for a second screen."""

    def __init__(self, mirror: FpvMirror) -> None:
        super().__init__(None)
        self.mirror = mirror
        self.setWindowTitle("Swarm FPV")
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(mirror)
        w, h = mirror.settings.size
        if mirror.mode == "side_by_side":
            w *= 2
        self.resize(w, h)

    def show_on_screen(self, prefer_secondary: bool = True, fullscreen: bool = False) -> QScreen:
        """Show on the second screen when present (else the primary); returns the screen."""
        screen = choose_screen(
            QGuiApplication.screens(), QGuiApplication.primaryScreen(), prefer_secondary
        )
        self.winId()  # create the native window so it can be put on the screen first
        handle = self.windowHandle()
        if handle is not None:
            handle.setScreen(screen)
        geo = screen.availableGeometry()
        self.resize(min(self.width(), geo.width()), min(self.height(), geo.height()))
        self.move(geo.topLeft())
        if fullscreen:
            self.showFullScreen()
        else:
            self.show()
        return screen

    def closeEvent(self, event: Any) -> None:
        self.mirror.release()
        super().closeEvent(event)
