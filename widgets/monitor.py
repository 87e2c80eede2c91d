"""The experimenter monitor: a live top view of the course and the swarm, counters and commands.

:class:`MonitorView` is built for one course (``set_course``) and redrawn from a
:class:`MonitorFrame` (plain data; the console makes one from the run loop's newest snapshot at
about 30 Hz, the replay view from a logged sample). Every pyqtgraph item is created once; a frame
only calls ``setData``/``setOpts`` on them:

* walls and gate panels as outlines (static), gate openings as thick segments with their numbers;
* stars not yet collected (gold) and collected (grey; the two sets change only when a star is
  collected);
* agents coloured by state (blue connected, orange disconnected, red crashed), the focal agent
  ringed, with an arrow along the FPV heading;
* the centroid trail (a preallocated buffer);
* elapsed time, gates passed, stars, crashes, disconnections, connected agents, input faults;
* the five delivered commands as bars normalised to their limits (velocities and yaw rate on
  [-1, 1], the spacing from 1 to 5 m on [0, 1]).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QGridLayout, QHBoxLayout, QLabel, QVBoxLayout, QWidget

from sim.config import RHO_MAX, RHO_MIN, V_MAX, YAW_RATE_MAX
from sim.course import Box, Course
from widgets import style

TRAIL_CAPACITY = 120_000  # 20 min at 100 Hz, far more at the 30 Hz display rate


@dataclass(frozen=True)
class MonitorFrame:
    """What the monitor shows at one instant."""

    t: float
    positions: np.ndarray  # (N, 3)
    status: np.ndarray  # (N,) 0 connected, 1 disconnected, 2 crashed
    focal: int
    heading_deg: float
    centroid: np.ndarray  # (3,), NaN when no agent is connected
    u: np.ndarray  # (5,) delivered command
    gates: int = 0
    gates_total: int = 0
    stars: int = 0
    stars_total: int = 0
    crashes: int = 0
    disconnections: int = 0
    faults: int = 0
    fault: bool = False
    done: bool = False
    collected: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))


def command_bars(u: np.ndarray) -> np.ndarray:
    """The bar heights: velocities and yaw rate over their limits, spacing 1..5 m as 0..1."""
    u = np.asarray(u, dtype=float)
    out = np.zeros(5)
    out[:3] = np.clip(u[:3] / V_MAX, -1.0, 1.0)
    out[3] = np.clip(u[3] / YAW_RATE_MAX, -1.0, 1.0)
    out[4] = np.clip((u[4] - RHO_MIN) / (RHO_MAX - RHO_MIN), 0.0, 1.0)
    return np.nan_to_num(out)


def box_outline(box: Box) -> np.ndarray:
    """The horizontal footprint of a box as a closed polyline (5, 2)."""
    hx, hy = box.half_extents[0], box.half_extents[1]
    corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy], [-hx, -hy]])
    c, s = math.cos(math.radians(box.yaw_deg)), math.sin(math.radians(box.yaw_deg))
    rot = np.array([[c, -s], [s, c]])
    return corners @ rot.T + np.asarray(box.center[:2])


def _polylines(shapes: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate polylines with NaN breaks (one item draws them all)."""
    if not shapes:
        return np.zeros(0), np.zeros(0)
    parts = []
    for s in shapes:
        parts.append(s)
        parts.append(np.full((1, 2), np.nan))
    pts = np.vstack(parts)
    return pts[:, 0], pts[:, 1]


class MonitorView(QWidget):
    """Top view, counters and command bars for the experimenter."""

    def __init__(self, course: Course | None = None, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.course: Course | None = None
        self.frames_shown = 0
        self._stars_shown = -1
        self._trail = np.full((TRAIL_CAPACITY, 2), np.nan)
        self._trail_n = 0
        self._last_t = -math.inf
        self._brushes = [pg.mkBrush(c) for c in style.AGENT_COLORS]
        self._pens = [pg.mkPen(c) for c in style.AGENT_COLORS]

        self.view = pg.PlotWidget()
        self.view.setAspectLocked(True)
        self.view.setMenuEnabled(False)
        self.view.hideButtons()
        self.view.showGrid(x=True, y=True, alpha=0.15)
        self.view.setLabel("bottom", "x", units="m")
        self.view.setLabel("left", "y", units="m")
        wall_pen = pg.mkPen(style.WALL_COLOR, width=2)
        self.walls_item = self.view.plot(
            [], [], pen=wall_pen, connect="finite", skipFiniteCheck=True
        )
        self.panels_item = self.view.plot(
            [], [], pen=pg.mkPen(style.GATE_COLOR, width=1), connect="finite", skipFiniteCheck=True
        )
        self.openings_item = self.view.plot(
            [], [], pen=pg.mkPen(style.GATE_COLOR, width=4), connect="finite", skipFiniteCheck=True
        )
        self.stars_item = pg.ScatterPlotItem(
            size=7, pen=None, brush=pg.mkBrush(style.STAR_COLOR), symbol="star", pxMode=True
        )
        self.stars_done_item = pg.ScatterPlotItem(
            size=3, pen=None, brush=pg.mkBrush(style.STAR_DONE_COLOR), symbol="o", pxMode=True
        )
        self.trail_item = self.view.plot(
            [], [], pen=pg.mkPen(style.TRAIL_COLOR, width=2), connect="finite", skipFiniteCheck=True
        )
        self.agents_item = pg.ScatterPlotItem(size=9, pxMode=True)
        self.focal_item = pg.ScatterPlotItem(
            size=18, pen=pg.mkPen(style.FOCAL_COLOR, width=2), brush=None, symbol="o", pxMode=True
        )
        self.heading_item = self.view.plot(
            [], [], pen=pg.mkPen(style.FOCAL_COLOR, width=2), skipFiniteCheck=True
        )
        for item in (self.stars_done_item, self.stars_item, self.agents_item, self.focal_item):
            self.view.addItem(item)
        self._gate_labels: list[pg.TextItem] = []

        # Commands as bars.
        self.bars_plot = pg.PlotWidget()
        self.bars_plot.setMenuEnabled(False)
        self.bars_plot.hideButtons()
        self.bars_plot.setMouseEnabled(x=False, y=False)
        self.bars_plot.setYRange(-1.05, 1.05, padding=0)
        self.bars_plot.setXRange(-0.6, 4.6, padding=0)
        self.bars_plot.showGrid(y=True, alpha=0.25)
        self.bars_plot.setMaximumHeight(190)
        ax = self.bars_plot.getAxis("bottom")
        ax.setTicks([list(enumerate(style.COMMAND_LABELS))])
        self.bars_item = pg.BarGraphItem(
            x=np.arange(5), height=np.zeros(5), width=0.6, brush=pg.mkBrush("#4a6fa5")
        )
        self.bars_plot.addItem(self.bars_item)
        self.bars_plot.addLine(y=0, pen=pg.mkPen("#444444"))

        # Counters.
        self.labels: dict[str, QLabel] = {}
        grid = QGridLayout()
        names = (
            ("time", "Elapsed"),
            ("gates", "Gates"),
            ("stars", "Stars"),
            ("crashes", "Crashes"),
            ("disconnections", "Disconnections"),
            ("agents", "Connected agents"),
            ("spacing", "Spacing ρ*"),
            ("faults", "Input faults"),
        )
        for i, (key, text) in enumerate(names):
            name = QLabel(text + ":")
            name.setStyleSheet(f"color: {style.MUTED_COLOR};")
            value = QLabel("–")
            value.setAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
            value.setStyleSheet("font-size: 15px; font-weight: bold;")
            grid.addWidget(name, i, 0)
            grid.addWidget(value, i, 1)
            self.labels[key] = value
        self.command_text = QLabel("")
        self.command_text.setStyleSheet("font-family: monospace;")
        self.fault_banner = QLabel("INPUT FAULT: the swarm is held (zero velocity)")
        self.fault_banner.setStyleSheet(
            f"background: {style.STALE_COLOR}; color: white; font-weight: bold; padding: 4px;"
        )
        self.fault_banner.setVisible(False)

        side = QVBoxLayout()
        side.addLayout(grid)
        side.addWidget(self.fault_banner)
        side.addWidget(QLabel("Delivered commands (normalised)"))
        side.addWidget(self.bars_plot)
        side.addWidget(self.command_text)
        side.addStretch(1)
        side_w = QWidget()
        side_w.setLayout(side)
        side_w.setMinimumWidth(260)
        side_w.setMaximumWidth(340)
        layout = QHBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.view, 1)
        layout.addWidget(side_w)
        if course is not None:
            self.set_course(course)

    # ------------------------------------------------------------------------------------------
    def set_course(self, course: Course) -> None:
        """Draw the static course (walls, gate panels and openings, stars); clear the trail."""
        self.course = course
        walls = [box_outline(b) for b in course.walls if b.name not in ("floor", "ceiling")]
        self.walls_item.setData(*_polylines(walls))
        panels = []
        openings = []
        for g in course.gates:
            panels += [box_outline(b) for b in g.panel_boxes()]
            c = np.asarray(g.center[:2])
            lat = g.lateral[:2]
            openings.append(np.vstack([c - lat * g.width / 2, c + lat * g.width / 2]))
        self.panels_item.setData(*_polylines(panels))
        self.openings_item.setData(*_polylines(openings))
        for item in self._gate_labels:
            self.view.removeItem(item)
        self._gate_labels = []
        for g in course.gates:
            label = pg.TextItem(f"G{g.index + 1}", color=style.GATE_COLOR, anchor=(0.5, 1.2))
            label.setPos(g.center[0], g.center[1])
            self.view.addItem(label)
            self._gate_labels.append(label)
        self._stars_shown = -1
        self._show_stars(np.zeros(len(course.stars), dtype=bool))
        self.reset_trail()
        self.agents_item.setData([], [])
        self.focal_item.setData([], [])
        self.heading_item.setData([], [])
        xs = [p[0] for w in walls for p in w] or [0.0, 1.0]
        ys = [p[1] for w in walls for p in w] or [0.0, 1.0]
        self.view.setRange(xRange=(min(xs), max(xs)), yRange=(min(ys), max(ys)), padding=0.03)
        for key in self.labels:
            self.labels[key].setText("–")

    def reset_trail(self) -> None:
        self._trail[: self._trail_n] = np.nan
        self._trail_n = 0
        self._last_t = -math.inf
        self.trail_item.setData([], [])

    def set_trail(self, points: np.ndarray) -> None:
        """Replace the trail with ``points`` (K, 2+) (replay: the centroid up to the shown time)."""
        pts = np.asarray(points, dtype=float)[-TRAIL_CAPACITY:, :2]
        self._trail[: self._trail_n] = np.nan
        self._trail_n = len(pts)
        self._trail[: self._trail_n] = pts
        self.trail_item.setData(self._trail[: self._trail_n, 0], self._trail[: self._trail_n, 1])

    def _append_trail(self, t: float, c: np.ndarray) -> None:
        if t < self._last_t:  # a new run started
            self.reset_trail()
        self._last_t = t
        if not np.all(np.isfinite(c[:2])):
            return
        if self._trail_n >= TRAIL_CAPACITY:
            keep = TRAIL_CAPACITY // 2
            self._trail[:keep] = self._trail[self._trail_n - keep : self._trail_n]
            self._trail[keep:] = np.nan
            self._trail_n = keep
        self._trail[self._trail_n] = c[:2]
        self._trail_n += 1
        n = self._trail_n
        self.trail_item.setData(self._trail[:n, 0], self._trail[:n, 1])

    def _show_stars(self, collected: np.ndarray) -> None:
        if self.course is None:
            return
        stars = self.course.stars
        if len(collected) != len(stars):
            collected = np.zeros(len(stars), dtype=bool)
        n = int(collected.sum())
        if n == self._stars_shown:
            return
        self._stars_shown = n
        todo = stars[~collected]
        done = stars[collected]
        self.stars_item.setData(todo[:, 0], todo[:, 1])
        self.stars_done_item.setData(done[:, 0], done[:, 1])

    def show_frame(self, frame: MonitorFrame, *, trail: bool = True) -> None:
        """Redraw the moving parts from ``frame``."""
        pos = np.asarray(frame.positions, dtype=float)
        status = np.asarray(frame.status, dtype=int)
        alive = status != 2
        shown = np.ones(len(pos), dtype=bool)
        brushes = [self._brushes[min(max(int(s), 0), 2)] for s in status]
        symbols = ["o" if a else "x" for a in alive]
        self.agents_item.setData(
            x=pos[shown, 0],
            y=pos[shown, 1],
            brush=brushes,
            pen=None,
            symbol=symbols,
        )
        f = frame.focal
        if 0 <= f < len(pos):
            fx, fy = pos[f, 0], pos[f, 1]
            self.focal_item.setData([fx], [fy])
            h = math.radians(frame.heading_deg)
            self.heading_item.setData([fx, fx + 4.0 * math.cos(h)], [fy, fy + 4.0 * math.sin(h)])
        else:
            self.focal_item.setData([], [])
            self.heading_item.setData([], [])
        if trail:
            self._append_trail(frame.t, np.asarray(frame.centroid, dtype=float))
        self._show_stars(np.asarray(frame.collected, dtype=bool))
        minutes, seconds = divmod(max(frame.t, 0.0), 60.0)
        lab = self.labels
        lab["time"].setText(f"{int(minutes):d}:{seconds:05.2f}")
        lab["gates"].setText(f"{frame.gates}/{frame.gates_total}")
        lab["stars"].setText(f"{frame.stars}/{frame.stars_total}")
        lab["crashes"].setText(str(frame.crashes))
        lab["disconnections"].setText(str(frame.disconnections))
        n_conn = int((status == 0).sum())
        lab["agents"].setText(f"{n_conn}/{len(status)}")
        u = np.asarray(frame.u, dtype=float)
        lab["spacing"].setText(f"{u[4]:.2f} m")
        lab["faults"].setText(str(frame.faults))
        lab["faults"].setStyleSheet(
            "font-size: 15px; font-weight: bold;"
            + (f" color: {style.STALE_COLOR};" if frame.faults else "")
        )
        self.fault_banner.setVisible(bool(frame.fault))
        self.bars_item.setOpts(height=command_bars(u))
        self.command_text.setText(
            "\n".join(
                f"{name:>4} {v:+7.2f} {unit}"
                for name, v, unit in zip(style.COMMAND_LABELS, u, style.COMMAND_UNITS, strict=True)
            )
        )
        self.frames_shown += 1

    # ---- for tests and screenshots ------------------------------------------------------------
    def trail_points(self) -> np.ndarray:
        return self._trail[: self._trail_n].copy()

    def counter(self, key: str) -> str:
        return self.labels[key].text()
