"""Replay: open any recorded run and scrub through it in the monitor view.

:class:`ReplayModel` (Qt-free) reads a run folder with :func:`sim.runfolder.read_run` (a torn
last line of a crashed run is dropped; the course is found by the one rule of
:func:`sim.course.find_run_course`) and gives the
:class:`~widgets.monitor.MonitorFrame` of any sample: positions, states, focal agent, heading,
centroid and commands from the sample row; gates, stars, crashes, disconnections, faults and the
collected-star mask from the events up to that time.

:class:`ReplayView` is the monitor with a time slider, play/pause and a speed choice; it emits
``frame_changed(MonitorFrame)`` for an FPV mirror.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtWidgets import (
    QComboBox,
    QHBoxLayout,
    QLabel,
    QPushButton,
    QSlider,
    QStyle,
    QVBoxLayout,
    QWidget,
)

from sim.course import recorded_course
from sim.progress import RunProgress
from sim.runfolder import read_run
from study.records.validity import meta_validity, quality_flags
from widgets import style
from widgets.monitor import MonitorFrame, MonitorView

log = logging.getLogger(__name__)

SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)


class ReplayModel:
    """One logged run, indexable by sample.

    ``allow_changed_course`` opens a run whose course file changed since it was flown, with
    the changed geometry (an exploratory look; :func:`sim.course.find_run_course`); without it
    such a run is refused with a message naming both hashes, and :meth:`describe` says when the
    override was used."""

    def __init__(self, run_dir: Path | str, allow_changed_course: bool = False) -> None:
        run = read_run(run_dir)
        self.run = run
        self.run_dir = run.path
        self.meta: dict[str, Any] = dict(run.meta)
        self.truncated = run.truncated
        self.course = run.course(allow_changed=allow_changed_course)
        _, recorded_sha, _ = recorded_course(run.meta)
        self.course_changed = bool(recorded_sha) and self.course.sha256 != recorded_sha
        self.n_agents = run.n_agents
        self.t = run.t
        self.u = run.u
        self.heading = run.heading
        self.focal = run.focal
        self.centroid = run.centroid
        self.pos = run.pos
        self.status = run.status
        self._gate_t = run.event_times("gate")
        self._crash_t = run.event_times("crash")
        self._disc_t = run.event_times("disconnect")
        self._fault_t = run.event_times("fault")
        self._star_t, self._star_idx = run.star_events(len(self.course.stars))
        self.outcome = run.outcome or "unknown"

    def __len__(self) -> int:
        return len(self.t)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0

    def index_at(self, t: float) -> int:
        i = int(np.searchsorted(self.t, t, side="right")) - 1
        return min(max(i, 0), len(self.t) - 1)

    def frame(self, i: int) -> MonitorFrame:
        i = min(max(int(i), 0), len(self.t) - 1)
        t = float(self.t[i])

        def upto(arr: np.ndarray) -> int:
            return int(np.searchsorted(arr, t, side="right"))

        collected = np.zeros(len(self.course.stars), dtype=bool)
        collected[self._star_idx[: upto(self._star_t)]] = True
        return MonitorFrame(
            t=t,
            pos=self.pos[i],
            status=self.status[i],
            focal=int(self.focal[i]),
            heading_deg=float(self.heading[i]),
            centroid=self.centroid[i],
            u=self.u[i],
            progress=RunProgress(
                gates_passed=upto(self._gate_t),
                gates_total=len(self.course.gates),
                stars_collected=int(collected.sum()),
                stars_total=len(self.course.stars),
                crashes=upto(self._crash_t),
                disconnections=upto(self._disc_t),
                faults=upto(self._fault_t),
                collected=collected,
            ),
            done=i == len(self.t) - 1,
        )

    def trail(self, i: int) -> np.ndarray:
        return self.centroid[: i + 1, :2]

    def describe(self) -> str:
        m = self.meta
        rec = "recorded" if m.get("recorded") else "not recorded"
        extra = f"; abort reason: {m['abort_reason']}" if m.get("abort_reason") else ""
        torn = "; log ends with a torn line (crashed)" if self.truncated else ""
        if self.course_changed:
            torn += "; the course file has changed since this run (shown with the new geometry)"
        valid = ""
        if m.get("kind"):
            v = meta_validity(m)
            valid = " · valid" if v.valid else f" · not valid ({v.reason})"
        return (
            f"{m.get('participant', '?')} · {m.get('step', '?')} · {m.get('interface', '?')} · "
            f"{self.course.id} · {rec} · outcome {self.outcome}{valid}{extra}{torn}"
        )

    def flags(self) -> list[str]:
        """The run's timing and input quality flags (study.records.validity)."""
        return quality_flags(self.meta)


class ReplayView(QWidget):
    frame_changed = Signal(object)  # MonitorFrame
    close_requested = Signal()

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.model: ReplayModel | None = None
        self.title = style.title_label("Replay", 20)
        self.info = QLabel("")
        self.info.setWordWrap(True)
        self.flags = style.wrap_label("", color=style.WARN_COLOR)
        self.monitor = MonitorView()
        self.slider = QSlider(Qt.Orientation.Horizontal)
        self.slider.setMinimum(0)
        self.play_button = QPushButton()
        self._show_playing(False)
        self.speed = QComboBox()
        for s in SPEEDS:
            self.speed.addItem(f"{s:g}×", s)
        self.speed.setCurrentIndex(SPEEDS.index(1.0))
        self.time_label = QLabel("0.00 s")
        self.time_label.setMinimumWidth(130)
        self.close_button = QPushButton("Close replay")
        row = QHBoxLayout()
        row.addWidget(self.play_button)
        row.addWidget(self.speed)
        row.addWidget(self.slider, 1)
        row.addWidget(self.time_label)
        row.addWidget(self.close_button)
        layout = QVBoxLayout(self)
        layout.addWidget(self.title)
        layout.addWidget(self.info)
        layout.addWidget(self.flags)
        layout.addWidget(self.monitor, 1)
        layout.addLayout(row)
        self.timer = QTimer(self)
        self.timer.setInterval(33)
        self.timer.timeout.connect(self._advance)
        self._play_t0 = 0.0
        self._play_start = 0.0
        self.slider.valueChanged.connect(self.show_index)
        self.play_button.clicked.connect(self.toggle_play)
        self.close_button.clicked.connect(self._close)

    def open(self, run_dir: Path | str, allow_changed_course: bool = False) -> ReplayModel:
        self.stop()
        model = ReplayModel(run_dir, allow_changed_course)
        self.model = model
        self.title.setText(f"Replay: {model.run_dir.name}")
        self.info.setText(model.describe())
        flags = model.flags()
        self.flags.setText("Timing/input quality: " + "; ".join(flags) + "." if flags else "")
        self.flags.setVisible(bool(flags))
        self.monitor.set_course(model.course)
        self.slider.blockSignals(True)
        self.slider.setMaximum(len(model) - 1)
        self.slider.setValue(0)
        self.slider.blockSignals(False)
        self.show_index(0)
        return model

    def show_index(self, i: int) -> None:
        if self.model is None:
            return
        frame = self.model.frame(i)
        self.monitor.set_trail(self.model.trail(i))
        self.monitor.show_frame(frame, trail=False)
        self.time_label.setText(f"{frame.t:.2f} / {self.model.t[-1]:.2f} s")
        if self.slider.value() != i:
            self.slider.blockSignals(True)
            self.slider.setValue(i)
            self.slider.blockSignals(False)
        self.frame_changed.emit(frame)

    def seek(self, t: float) -> None:
        if self.model is not None:
            self.show_index(self.model.index_at(t))

    def toggle_play(self) -> None:
        if self.timer.isActive():
            self.stop()
        else:
            self.play()

    def play(self) -> None:
        if self.model is None:
            return
        if self.slider.value() >= len(self.model) - 1:
            self.show_index(0)
        self._play_t0 = float(self.model.t[self.slider.value()])
        self._play_start = time.monotonic()
        self.timer.start()
        self._show_playing(True)

    def stop(self) -> None:
        self.timer.stop()
        self._show_playing(False)

    def _show_playing(self, playing: bool) -> None:
        """Pause while playing, Play otherwise: the style's standard media icons and a plain
        word, not the U+23F8 pause glyph, which the default fonts lack (it showed as nothing
        or a missing-glyph box)."""
        pixmap = (
            QStyle.StandardPixmap.SP_MediaPause if playing else QStyle.StandardPixmap.SP_MediaPlay
        )
        self.play_button.setIcon(self.style().standardIcon(pixmap))
        self.play_button.setText("Pause" if playing else "Play")
        self.play_button.setToolTip("Pause the replay" if playing else "Play the replay")

    def _advance(self) -> None:
        if self.model is None:
            self.stop()
            return
        speed = float(self.speed.currentData())
        t = self._play_t0 + (time.monotonic() - self._play_start) * speed
        i = self.model.index_at(t)
        self.show_index(i)
        if i >= len(self.model) - 1:
            self.stop()

    def _close(self) -> None:
        self.stop()
        self.close_requested.emit()
