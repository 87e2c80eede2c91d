"""Replay: open any recorded run and scrub through it in the monitor view.

:class:`ReplayModel` (Qt-free) reads a run folder (``meta.json``, ``samples.csv``,
``events.csv``; a torn last line of a crashed run is dropped) and gives the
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

from core.errors import LogError
from sim.logger import read_meta
from study.metrics import course_of, read_events, read_samples
from study.validity import meta_validity, quality_flags
from widgets import style
from sim.progress import RunProgress
from widgets.monitor import MonitorFrame, MonitorView

log = logging.getLogger(__name__)

SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)


class ReplayModel:
    """One logged run, indexable by sample."""

    def __init__(self, run_dir: Path | str) -> None:
        self.run_dir = Path(run_dir)
        self.meta: dict[str, Any] = read_meta(self.run_dir)
        samples, self.truncated = read_samples(self.run_dir)
        events, trunc_e = read_events(self.run_dir)
        self.truncated = self.truncated or trunc_e
        if samples.empty:
            raise LogError(f"{self.run_dir}: samples.csv has no rows")
        course = course_of(self.meta, self.run_dir)
        if course is None:
            raise LogError(f"{self.run_dir}: the run's course cannot be found")
        self.course = course
        n = int(self.meta.get("n_agents", 0)) or sum(
            1 for c in samples.columns if c.startswith("s") and c[1:].isdigit()
        )
        self.n_agents = n
        self.t = samples["t"].to_numpy(float)
        self.u = samples[["u_fwd", "u_lat", "u_vert", "u_yaw", "u_rho"]].to_numpy(float)
        self.heading = samples["heading"].to_numpy(float)
        self.focal = np.nan_to_num(samples["focal"].to_numpy(float), nan=-1).astype(int)
        self.centroid = samples[["cx", "cy", "cz"]].to_numpy(float)
        cols = [f"{a}{i}" for i in range(n) for a in ("x", "y", "z")]
        self.pos = samples[cols].to_numpy(float).reshape(len(samples), n, 3)
        self.status = np.nan_to_num(samples[[f"s{i}" for i in range(n)]].to_numpy(float)).astype(
            int
        )
        ev = events
        kind = ev["event"].astype(str).to_numpy()
        et = ev["t"].to_numpy(float)

        def times(k: str) -> np.ndarray:
            return np.sort(et[kind == k])

        self._gate_t = times("gate")
        self._crash_t = times("crash")
        self._disc_t = times("disconnect")
        self._fault_t = times("fault")
        star_rows = kind == "star"
        self._star_t = et[star_rows]
        self._star_idx = ev["star"].to_numpy(float)[star_rows].astype(int)
        order = np.argsort(self._star_t, kind="stable")
        self._star_t = self._star_t[order]
        self._star_idx = self._star_idx[order]
        self.outcome = str(self.meta.get("outcome", "unknown"))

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

        n_stars = upto(self._star_t)
        collected = np.zeros(len(self.course.stars), dtype=bool)
        idx = self._star_idx[:n_stars]
        collected[idx[(idx >= 0) & (idx < len(collected))]] = True
        return MonitorFrame(
            t=t,
            positions=self.pos[i],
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
        valid = ""
        if m.get("kind"):
            v = meta_validity(m)
            valid = " · valid" if v.valid else f" · not valid ({v.reason})"
        return (
            f"{m.get('participant', '?')} · {m.get('step', '?')} · {m.get('interface', '?')} · "
            f"{self.course.id} · {rec} · outcome {self.outcome}{valid}{extra}{torn}"
        )

    def flags(self) -> list[str]:
        """The run's timing and input quality flags (study.validity)."""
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
        self.flags = style.wrap_label("", color="#a05a00")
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

    def open(self, run_dir: Path | str) -> ReplayModel:
        self.stop()
        model = ReplayModel(run_dir)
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
