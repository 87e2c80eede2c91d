"""The experimenter monitor: a live top view of the course and the swarm, counters and commands.

:class:`MonitorView` is built for one course (``set_course``) and redrawn from a
:class:`MonitorFrame` (plain data; the console makes one from the run loop's newest snapshot at
about 30 Hz, the replay view from a logged sample):

* walls and gate panels as outlines, gate openings as thick segments with their numbers, a 10 m
  grid, the finish as a chequered line across the corridor (``sim.render.finish_span``);
* stars not yet collected (gold) and collected (grey);
* agents coloured by state (blue connected, orange disconnected, red crosses crashed), the focal
  agent ringed, with a line along the FPV heading;
* the centroid trail;
* elapsed time, gates passed, stars, crashes, disconnections, connected agents, input faults;
* the five delivered commands as bars normalised to their limits (velocities and yaw rate on
  [-1, 1] around a shared zero line, the spacing on its own 1-5 m scale: a track that the bar
  fills upward from 1 m at the bottom, so a spacing never reads as a negative command).

Why the top view is a QPainter widget and not a pyqtgraph plot: Qt paints on the GUI thread while
holding Python's GIL, and the run loop's worker thread needs the GIL at every 10 ms tick. So the
view paints as little as possible per frame: the course, the stars and the trail live in a
cached pixmap (a collected star or a new trail segment is drawn into it once), and a frame only
repaints the small rectangles the agents left and entered. Counters change their text only when
it changes. ``benchmarks/bench_loop.py`` measures the tick jitter this leaves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from PySide6.QtCore import QPointF, QRect, QRectF, Qt
from PySide6.QtGui import (
    QColor,
    QFont,
    QPainter,
    QPaintEvent,
    QPen,
    QPixmap,
    QPolygonF,
    QResizeEvent,
)
from PySide6.QtWidgets import QGridLayout, QHBoxLayout, QLabel, QSizePolicy, QVBoxLayout, QWidget

from core.kinds import AgentStatus
from sim.config import RHO_MAX, RHO_MIN, V_MAX, YAW_RATE_MAX
from sim.course import Course
from sim.progress import RunProgress
from sim.render import finish_span
from study.analysis.metrics import METRIC_BY_KEY
from study.running.runloop import Snapshot
from widgets import style

TRAIL_CAPACITY = 120_000  # points; at TRAIL_STEP_M apart, far more than a course
TRAIL_INITIAL = 4096  # the trail grows (doubling) from this: a run page costs kilobytes, not MB
TRAIL_STEP_M = 0.25
AGENT_R_PX = 4.5
FOCAL_R_PX = 9.0
HEADING_M = 5.0
MARGIN_PX = 28
FINISH_LINE_PX = 6.0


@dataclass(frozen=True)
class MonitorFrame:
    """What the monitor shows at one instant."""

    t: float
    pos: np.ndarray  # (N, 3), as in sim.swarm.SwarmState
    status: np.ndarray  # (N,) 0 connected, 1 disconnected, 2 crashed
    focal: int
    heading_deg: float
    centroid: np.ndarray  # (3,), NaN when no agent is connected
    u: np.ndarray  # (5,) delivered command
    progress: RunProgress = field(default_factory=RunProgress)  # the run's cumulative counts
    fault: bool = False  # the input is failing now
    done: bool = False

    @property
    def collected(self) -> np.ndarray:
        return self.progress.collected

    @classmethod
    def of_snapshot(cls, snapshot: Snapshot) -> MonitorFrame:
        """The run loop's newest snapshot as the monitor shows it."""
        st = snapshot.state
        return cls(
            t=snapshot.t,
            pos=st.pos,
            status=st.status,
            focal=int(st.focal),
            heading_deg=float(st.heading_deg),
            centroid=st.centroid(),
            u=np.asarray(snapshot.u, dtype=float),
            progress=snapshot.progress,
            fault=bool(snapshot.fault),
            done=bool(snapshot.done),
        )


def command_bars(u: np.ndarray) -> np.ndarray:
    """The bar heights: velocities and yaw rate over their limits, spacing 1..5 m as 0..1."""
    u = np.asarray(u, dtype=float)
    out = np.zeros(5)
    out[:3] = np.clip(u[:3] / V_MAX, -1.0, 1.0)
    out[3] = np.clip(u[3] / YAW_RATE_MAX, -1.0, 1.0)
    out[4] = np.clip((u[4] - RHO_MIN) / (RHO_MAX - RHO_MIN), 0.0, 1.0)
    return np.nan_to_num(out)


def _pen(color: str, width: float = 1.0) -> QPen:
    pen = QPen(QColor(color))
    pen.setWidthF(width)
    return pen


class TopView(QWidget):
    """The course from above with the swarm; paints only what changed (see the module docstring)."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setAttribute(Qt.WidgetAttribute.WA_OpaquePaintEvent)
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Expanding)
        self.setMinimumSize(320, 240)
        self.course: Course | None = None
        self._bounds = (0.0, 1.0, 0.0, 1.0)  # world x0, x1, y0, y1
        self._scale = 1.0
        self._origin = (0.0, 0.0)
        self._static: QPixmap | None = None
        self.collected = np.zeros(0, dtype=bool)
        self.trail = np.full((TRAIL_INITIAL, 2), np.nan)
        self.trail_n = 0
        self._trail_drawn = 0
        self.positions = np.zeros((0, 2))
        self.status = np.zeros(0, dtype=int)
        self.focal = -1
        self.heading_deg = 0.0
        self._dirty = QRect()
        self._agent_pens = [_pen(c, 1.0) for c in style.AGENT_COLORS]
        self._agent_brushes = [QColor(c) for c in style.AGENT_COLORS]
        self._crash_pen = _pen(style.AGENT_COLORS[2], 2.0)
        self._focal_pen = _pen(style.FOCAL_COLOR, 2.0)
        self._trail_pen = _pen(style.TRAIL_COLOR, 2.0)
        self.static_renders = 0
        self.finish_segment: np.ndarray | None = None  # (2, 2) x, y of the finish line's ends

    # ---- geometry ---------------------------------------------------------------------------
    def set_course(self, course: Course) -> None:
        self.course = course
        pts = np.vstack(
            [b.footprint(closed=True) for b in course.walls if b.name not in ("floor", "ceiling")]
            or [np.zeros((1, 2)), np.ones((1, 2))]
        )
        self._bounds = (pts[:, 0].min(), pts[:, 0].max(), pts[:, 1].min(), pts[:, 1].max())
        a, b, _z0, _z1 = finish_span(course)
        self.finish_segment = np.array([a, b])
        self.collected = np.zeros(len(course.stars), dtype=bool)
        self.positions = np.zeros((0, 2))
        self.status = np.zeros(0, dtype=int)
        self.focal = -1
        self.trail[: self.trail_n] = np.nan
        self.trail_n = 0
        self._render_static()
        self.update()

    def _fit(self) -> None:
        x0, x1, y0, y1 = self._bounds
        w = max(1, self.width() - 2 * MARGIN_PX)
        h = max(1, self.height() - 2 * MARGIN_PX)
        s = min(w / max(x1 - x0, 1e-6), h / max(y1 - y0, 1e-6))
        self._scale = s
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        self._origin = (self.width() / 2 - s * cx, self.height() / 2 + s * cy)

    def to_px(self, x: float, y: float) -> QPointF:
        ox, oy = self._origin
        return QPointF(ox + self._scale * x, oy - self._scale * y)

    def _poly(self, pts: np.ndarray) -> QPolygonF:
        return QPolygonF([self.to_px(float(x), float(y)) for x, y in pts])

    def resizeEvent(self, event: QResizeEvent) -> None:
        super().resizeEvent(event)
        self._render_static()

    # ---- the cached layer: course, stars, trail ---------------------------------------------------
    def _render_static(self) -> None:
        self._fit()
        pm = QPixmap(max(1, self.width()), max(1, self.height()))
        pm.fill(QColor(style.BACKGROUND))
        p = QPainter(pm)
        course = self.course
        if course is not None:
            x0, x1, y0, y1 = self._bounds
            p.setPen(_pen(style.MAP_GRID_COLOR))
            font = QFont()
            font.setPointSize(8)
            p.setFont(font)
            for gx in np.arange(math.floor(x0 / 10) * 10, x1 + 1e-9, 10.0):
                a, b = self.to_px(gx, y0), self.to_px(gx, y1)
                p.drawLine(a, b)
            for gy in np.arange(math.floor(y0 / 10) * 10, y1 + 1e-9, 10.0):
                p.drawLine(self.to_px(x0, gy), self.to_px(x1, gy))
            p.setPen(_pen(style.MUTED_COLOR))
            for gx in np.arange(math.ceil(x0 / 20) * 20, x1 + 1e-9, 20.0):
                q = self.to_px(gx, y0)
                p.drawText(
                    QRectF(q.x() - 20, q.y() + 4, 40, 14), Qt.AlignmentFlag.AlignCenter, f"{gx:.0f}"
                )
            for gy in np.arange(math.ceil(y0 / 20) * 20, y1 + 1e-9, 20.0):
                q = self.to_px(x0, gy)
                p.drawText(
                    QRectF(q.x() - 26, q.y() - 7, 22, 14), Qt.AlignmentFlag.AlignRight, f"{gy:.0f}"
                )
            p.drawText(QRectF(4, 2, 200, 14), Qt.AlignmentFlag.AlignLeft, "x, y in m (grid 10 m)")
            p.setPen(_pen(style.WALL_COLOR, 2.0))
            for box in course.walls:
                if box.name not in ("floor", "ceiling"):
                    p.drawPolyline(self._poly(box.footprint(closed=True)))
            p.setPen(_pen(style.GATE_COLOR, 1.0))
            for g in course.gates:
                for box in g.panel_boxes():
                    p.drawPolyline(self._poly(box.footprint(closed=True)))
            p.setPen(_pen(style.GATE_COLOR, 4.0))
            bold = QFont()
            bold.setBold(True)
            for g in course.gates:
                c = np.asarray(g.center[:2])
                lat = g.lateral[:2]
                p.setPen(_pen(style.GATE_COLOR, 4.0))
                p.drawLine(
                    self.to_px(*(c - lat * g.width / 2)), self.to_px(*(c + lat * g.width / 2))
                )
                p.setFont(bold)
                q = self.to_px(*(c + lat * (g.width / 2 + 1.5)))
                p.drawText(
                    QRectF(q.x() - 16, q.y() - 16, 32, 14),
                    Qt.AlignmentFlag.AlignCenter,
                    f"G{g.index + 1}",
                )
            self._paint_finish(p)
            p.setPen(Qt.PenStyle.NoPen)
            for i, (x, y, _z) in enumerate(course.stars):
                self._paint_star(p, float(x), float(y), bool(self.collected[i]))
            self._paint_trail(p, 0, self.trail_n)
        p.end()
        self._static = pm
        self._trail_drawn = self.trail_n
        self.static_renders += 1

    def _paint_finish(self, p: QPainter) -> None:
        """The finish line: a dark line with light dashes (a chequered flag's colours) and its
        label beyond the line, on the far side of the finish plane."""
        if self.finish_segment is None or self.course is None:
            return
        a, b = (self.to_px(float(x), float(y)) for x, y in self.finish_segment)
        p.setPen(_pen(style.FINISH_COLOR, FINISH_LINE_PX))
        p.drawLine(a, b)
        dash = QPen(QColor(style.FINISH_DASH_COLOR))
        dash.setWidthF(FINISH_LINE_PX - 3.0)
        dash.setDashPattern([1.5, 1.5])
        dash.setCapStyle(Qt.PenCapStyle.FlatCap)
        p.setPen(dash)
        p.drawLine(a, b)
        n = np.asarray(self.course.finish_normal[:2], dtype=float)
        mid = self.finish_segment.mean(axis=0) + n * 2.5
        q = self.to_px(float(mid[0]), float(mid[1]))
        bold = QFont()
        bold.setBold(True)
        p.setFont(bold)
        p.setPen(_pen(style.FINISH_COLOR))
        p.drawText(QRectF(q.x() - 30, q.y() - 8, 60, 16), Qt.AlignmentFlag.AlignCenter, "finish")

    def _paint_star(self, p: QPainter, x: float, y: float, done: bool) -> QRect:
        q = self.to_px(x, y)
        if done:
            p.setBrush(QColor(style.STAR_DONE_COLOR))
            r = 1.5
        else:
            p.setBrush(QColor(style.STAR_COLOR))
            r = 2.5
        p.drawEllipse(q, r, r)
        return QRect(int(q.x() - 4), int(q.y() - 4), 9, 9)

    def _paint_trail(self, p: QPainter, start: int, stop: int) -> QRect:
        """Draw trail segments start-1 .. stop-1 into ``p``; returns their pixel bounds."""
        a = max(start - 1, 0)
        if stop - a < 2:
            return QRect()
        pts = self.trail[a:stop]
        p.setPen(self._trail_pen)
        p.setBrush(Qt.BrushStyle.NoBrush)
        p.drawPolyline(self._poly(pts))
        ox, oy = self._origin
        xs = ox + self._scale * pts[:, 0]
        ys = oy - self._scale * pts[:, 1]
        return QRect(
            int(xs.min()) - 3,
            int(ys.min()) - 3,
            int(xs.max() - xs.min()) + 7,
            int(ys.max() - ys.min()) + 7,
        )

    def set_collected(self, collected: np.ndarray) -> None:
        """Stars collected (bool per star): new ones are drawn into the cached layer."""
        if self.course is None or self._static is None:
            return
        collected = np.asarray(collected, dtype=bool)
        if len(collected) != len(self.collected):
            collected = np.zeros(len(self.collected), dtype=bool)
        new = collected & ~self.collected
        if (self.collected & ~collected).any():  # stars un-collected (replay went back)
            self.collected = collected.copy()
            self._render_static()
            self.update()
            return
        if not new.any():
            return
        self.collected = collected.copy()
        p = QPainter(self._static)
        p.setPen(Qt.PenStyle.NoPen)
        p.setBrush(QColor(style.BACKGROUND))
        for i in np.flatnonzero(new):
            x, y, _z = self.course.stars[i]
            q = self.to_px(float(x), float(y))
            p.setBrush(QColor(style.BACKGROUND))
            p.drawEllipse(q, 3.0, 3.0)
            self._dirty = self._dirty.united(self._paint_star(p, float(x), float(y), True))
        p.end()

    def reset_trail(self) -> None:
        had = self.trail_n > 0
        self.trail[: self.trail_n] = np.nan
        self.trail_n = 0
        if had:
            self._render_static()
            self.update()

    def _trail_room(self, n: int) -> None:
        """Grow the trail buffer (doubling, up to TRAIL_CAPACITY) to hold ``n`` points."""
        size = len(self.trail)
        if n <= size or size >= TRAIL_CAPACITY:
            return
        while size < n:
            size *= 2
        grown = np.full((min(size, TRAIL_CAPACITY), 2), np.nan)
        grown[: self.trail_n] = self.trail[: self.trail_n]
        self.trail = grown

    def release(self) -> None:
        """Give back what a finished page holds (the trail buffer, the cached course picture):
        the console calls it when the page is replaced, before Qt deletes the widget."""
        self.trail = np.full((TRAIL_INITIAL, 2), np.nan)
        self.trail_n = self._trail_drawn = 0
        self._static = None
        self.positions = np.zeros((0, 2))
        self.status = np.zeros(0, dtype=int)

    def set_trail(self, points: np.ndarray) -> None:
        pts = np.asarray(points, dtype=float)[:, :2]
        pts = pts[np.all(np.isfinite(pts), axis=1)][-TRAIL_CAPACITY:]
        self.trail[: self.trail_n] = np.nan
        self._trail_room(len(pts))
        self.trail_n = len(pts)
        self.trail[: self.trail_n] = pts
        self._render_static()
        self.update()

    def append_trail(self, c: np.ndarray) -> None:
        if not np.all(np.isfinite(c[:2])):
            return
        n = self.trail_n
        if n and float(np.hypot(*(self.trail[n - 1] - c[:2]))) < TRAIL_STEP_M:
            return  # points closer than TRAIL_STEP_M are not kept
        self._trail_room(n + 1)
        if n >= TRAIL_CAPACITY:
            keep = TRAIL_CAPACITY // 2
            self.trail[:keep] = self.trail[n - keep : n]
            self.trail[keep:] = np.nan
            self.trail_n = keep
            self.trail[self.trail_n] = c[:2]
            self.trail_n += 1
            self._render_static()
            self.update()
            return
        self.trail[n] = c[:2]
        self.trail_n = n + 1
        if self._static is not None:
            p = QPainter(self._static)
            self._dirty = self._dirty.united(self._paint_trail(p, self._trail_drawn, self.trail_n))
            p.end()
            self._trail_drawn = self.trail_n

    # ---- the moving layer: agents -------------------------------------------------------------
    def _agents_rect(self) -> QRect:
        if len(self.positions) == 0:
            return QRect()
        ox, oy = self._origin
        xs = ox + self._scale * self.positions[:, 0]
        ys = oy - self._scale * self.positions[:, 1]
        pad = FOCAL_R_PX + 3
        if 0 <= self.focal < len(self.positions):
            h = math.radians(self.heading_deg)
            hx = xs[self.focal] + self._scale * HEADING_M * math.cos(h)
            hy = ys[self.focal] - self._scale * HEADING_M * math.sin(h)
            xs = np.append(xs, hx)
            ys = np.append(ys, hy)
        return QRect(
            int(xs.min() - pad),
            int(ys.min() - pad),
            int(xs.max() - xs.min() + 2 * pad + 1),
            int(ys.max() - ys.min() + 2 * pad + 1),
        )

    def set_agents(
        self, positions: np.ndarray, status: np.ndarray, focal: int, heading_deg: float
    ) -> None:
        before = self._agents_rect()
        self.positions = np.asarray(positions, dtype=float)[:, :2].copy()
        self.status = np.asarray(status, dtype=int).copy()
        self.focal = int(focal)
        self.heading_deg = float(heading_deg)
        self._dirty = self._dirty.united(before).united(self._agents_rect())

    def flush(self) -> None:
        """Schedule the repaint of what changed since the last flush."""
        if not self._dirty.isEmpty():
            self.update(self._dirty)
            self._dirty = QRect()

    def paintEvent(self, event: QPaintEvent) -> None:
        p = QPainter(self)
        r = event.rect()
        if self._static is not None:
            p.drawPixmap(r, self._static, r)
        else:
            p.fillRect(r, QColor(style.BACKGROUND))
        pos, status = self.positions, self.status
        if len(pos):
            ox, oy = self._origin
            s = self._scale
            for state in (2, 1, 0):
                idx = np.flatnonzero(status == state)
                if not len(idx):
                    continue
                if state == AgentStatus.CRASHED:
                    p.setPen(self._crash_pen)
                    for i in idx:
                        x, y = ox + s * pos[i, 0], oy - s * pos[i, 1]
                        p.drawLine(QPointF(x - 3.5, y - 3.5), QPointF(x + 3.5, y + 3.5))
                        p.drawLine(QPointF(x - 3.5, y + 3.5), QPointF(x + 3.5, y - 3.5))
                    continue
                p.setPen(self._agent_pens[state])
                p.setBrush(self._agent_brushes[state])
                for i in idx:
                    p.drawEllipse(
                        QPointF(ox + s * pos[i, 0], oy - s * pos[i, 1]), AGENT_R_PX, AGENT_R_PX
                    )
            f = self.focal
            if 0 <= f < len(pos):
                c = QPointF(ox + s * pos[f, 0], oy - s * pos[f, 1])
                p.setPen(self._focal_pen)
                p.setBrush(Qt.BrushStyle.NoBrush)
                p.drawEllipse(c, FOCAL_R_PX, FOCAL_R_PX)
                h = math.radians(self.heading_deg)
                p.drawLine(
                    c,
                    QPointF(
                        c.x() + s * HEADING_M * math.cos(h), c.y() - s * HEADING_M * math.sin(h)
                    ),
                )
        p.end()


class CommandBars(QWidget):
    """The five delivered commands as bars, with values: the four velocities and the yaw rate
    around a shared zero line, the spacing ρ* in a slot of its own whose scale runs from 1 m at
    the bottom to 5 m at the top (the zero line does not cross it, so its bar, which always
    grows upward from the bottom, cannot be read as hanging below zero)."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setAttribute(Qt.WidgetAttribute.WA_OpaquePaintEvent)
        self.values = np.zeros(5)
        self.u = np.zeros(5)
        self.setMinimumHeight(170)
        self.setMaximumHeight(200)

    def set_values(self, bars: np.ndarray, u: np.ndarray) -> None:
        bars = np.round(np.asarray(bars, dtype=float), 3)
        u = np.asarray(u, dtype=float)
        if np.array_equal(bars, self.values) and np.array_equal(
            np.round(u, 1), np.round(self.u, 1)
        ):
            return
        self.values = bars
        self.u = u.copy()
        self.update()

    def _axes(self) -> tuple[float, float, float, float]:
        """(top, bottom, mid, half) of the bar area in pixels."""
        top, bottom = 6.0, float(self.height() - 40)
        return top, bottom, (top + bottom) / 2, (bottom - top) / 2

    def bar_rect(self, i: int) -> QRectF:
        """Where bar ``i`` is filled: from the zero line for a command (up for positive, down
        for negative), from the bottom of its track upward for the spacing."""
        top, bottom, mid, half = self._axes()
        slot = self.width() / 5
        bar_w = slot * 0.55
        x = slot * i + (slot - bar_w) / 2
        v = float(self.values[i])
        if i == 4:
            return QRectF(x, bottom - v * (bottom - top), bar_w, v * (bottom - top))
        y1 = mid - v * half
        return QRectF(x, min(mid, y1), bar_w, abs(y1 - mid))

    def paintEvent(self, event: QPaintEvent) -> None:
        p = QPainter(self)
        w = self.width()
        top, bottom, mid, half = self._axes()
        slot = w / 5
        cmd_w = 4 * slot  # the four commands share the zero line; the spacing has its own axis
        p.fillRect(self.rect(), QColor(style.BACKGROUND))
        p.setPen(_pen(style.BAR_GRID_COLOR))
        for frac in (-1.0, -0.5, 0.5, 1.0):
            y = mid - frac * half
            p.drawLine(QPointF(0, y), QPointF(cmd_w - 4, y))
        p.setPen(_pen(style.BAR_ZERO_COLOR))
        p.drawLine(QPointF(0, mid), QPointF(cmd_w - 4, mid))
        p.setPen(_pen(style.BAR_DIVIDER_COLOR))
        p.drawLine(QPointF(cmd_w, top), QPointF(cmd_w, bottom))  # separates the two scales
        rho = self.bar_rect(4)
        track = QRectF(rho.x(), top, rho.width(), bottom - top)
        p.fillRect(track, QColor(style.RHO_TRACK_COLOR))
        small = QFont()
        small.setPointSize(7)
        p.setFont(small)
        for metres in range(int(RHO_MIN), int(RHO_MAX) + 1):  # a tick per metre, 1 m at the bottom
            y = bottom - (metres - RHO_MIN) / (RHO_MAX - RHO_MIN) * (bottom - top)
            p.setPen(_pen(style.RHO_TICK_COLOR))
            p.drawLine(QPointF(track.left() - 3, y), QPointF(track.left(), y))
            if metres in (RHO_MIN, RHO_MAX):
                p.setPen(_pen(style.MUTED_COLOR))
                p.drawText(
                    QRectF(track.right() + 1, y - 7, w - track.right() - 1, 14),
                    Qt.AlignmentFlag.AlignLeft | Qt.AlignmentFlag.AlignVCenter,
                    f"{metres:g}",
                )
        p.setFont(QFont())
        fill = QColor(style.COMMAND_BAR_COLOR)
        fill_rho = QColor(style.RHO_COLOR)
        for i in range(5):
            p.fillRect(self.bar_rect(i), fill_rho if i == 4 else fill)
            p.setPen(_pen(style.BAR_TEXT_COLOR))
            p.drawText(
                QRectF(slot * i, bottom + 2, slot, 16),
                Qt.AlignmentFlag.AlignCenter,
                style.COMMAND_LABELS[i],
            )
            p.drawText(
                QRectF(slot * i, bottom + 18, slot, 16),
                Qt.AlignmentFlag.AlignCenter,
                f"{self.u[i]:+.1f}" if i < 4 else f"{self.u[i]:.1f}",
            )
        p.end()


class MonitorView(QWidget):
    """Top view, counters and command bars for the experimenter."""

    def __init__(self, course: Course | None = None, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.course: Course | None = None
        self.frames_shown = 0
        self._last_t = -math.inf
        self._texts: dict[str, str] = {}
        self._fault_style: bool | None = None
        self.view = TopView()
        self.bars = CommandBars()
        self.labels: dict[str, QLabel] = {}
        grid = QGridLayout()
        names = (
            ("time", "Elapsed"),
            ("gates", "Gates"),
            ("stars", "Stars"),
            # The run's counts under the labels of the metrics they become (one label each).
            ("crashes", METRIC_BY_KEY["crashes"].label),
            ("disconnections", METRIC_BY_KEY["disconnections"].label),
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
            value.setMinimumWidth(90)
            grid.addWidget(name, i, 0)
            grid.addWidget(value, i, 1)
            self.labels[key] = value
        self.fault_banner = QLabel("INPUT FAULT: the swarm is held (zero velocity)")
        self.fault_banner.setWordWrap(True)
        self.fault_banner.setStyleSheet(
            f"background: {style.FAULT_COLOR}; color: {style.ON_COLOR_TEXT}; font-weight: bold;"
            " padding: 4px;"
        )
        self.fault_banner.setVisible(False)
        legend = QLabel(
            f"<span style='color:{style.AGENT_COLORS[0]}'>●</span> connected  "
            f"<span style='color:{style.AGENT_COLORS[1]}'>●</span> disconnected  "
            f"<span style='color:{style.AGENT_COLORS[2]}'>✕</span> crashed  "
            f"◯ focal  <span style='color:{style.TRAIL_COLOR}'>—</span> centroid"
        )
        legend.setWordWrap(True)
        side = QVBoxLayout()
        side.addLayout(grid)
        side.addWidget(self.fault_banner)
        side.addWidget(QLabel("Delivered commands (m/s, m/s, m/s, °/s, m)"))
        side.addWidget(self.bars)
        side.addWidget(legend)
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
        self.view.set_course(course)
        self._last_t = -math.inf
        for key in self.labels:
            self._set_text(key, "–")

    def reset_trail(self) -> None:
        self._last_t = -math.inf
        self.view.reset_trail()

    def release(self) -> None:
        """See :meth:`TopView.release`."""
        self.view.release()

    def set_trail(self, points: np.ndarray) -> None:
        """Replace the trail with ``points`` (K, 2+) (replay: the centroid up to the shown time)."""
        self.view.set_trail(points)

    def _set_text(self, key: str, text: str) -> None:
        if self._texts.get(key) != text:
            self._texts[key] = text
            self.labels[key].setText(text)

    def show_frame(self, frame: MonitorFrame, *, trail: bool = True) -> None:
        """Redraw the moving parts from ``frame`` (texts and styles only where they changed)."""
        v = self.view
        if trail:
            if frame.t < self._last_t:  # a new run started
                v.reset_trail()
            self._last_t = frame.t
            v.append_trail(np.asarray(frame.centroid, dtype=float))
        v.set_collected(frame.collected)
        v.set_agents(frame.pos, frame.status, frame.focal, frame.heading_deg)
        v.flush()
        status = np.asarray(frame.status, dtype=int)
        minutes, seconds = divmod(max(frame.t, 0.0), 60.0)
        self._set_text("time", f"{int(minutes):d}:{seconds:04.1f}")
        pr = frame.progress
        self._set_text("gates", f"{pr.gates_passed}/{pr.gates_total}")
        self._set_text("stars", f"{pr.stars_collected}/{pr.stars_total}")
        self._set_text("crashes", str(pr.crashes))
        self._set_text("disconnections", str(pr.disconnections))
        self._set_text("agents", f"{int((status == AgentStatus.CONNECTED).sum())}/{len(status)}")
        u = np.asarray(frame.u, dtype=float)
        self._set_text("spacing", f"{u[4]:.2f} m")
        self._set_text("faults", str(pr.faults))
        faulty = pr.faults > 0
        if faulty != self._fault_style:
            self._fault_style = faulty
            self.labels["faults"].setStyleSheet(
                "font-size: 15px; font-weight: bold;"
                + (f" color: {style.FAULT_COLOR};" if faulty else "")
            )
        if self.fault_banner.isVisibleTo(self) != bool(frame.fault):
            self.fault_banner.setVisible(bool(frame.fault))
        self.bars.set_values(command_bars(u), u)
        self.frames_shown += 1

    # ---- for tests and screenshots ------------------------------------------------------------
    def trail_points(self) -> np.ndarray:
        return self.view.trail[: self.view.trail_n].copy()

    def counter(self, key: str) -> str:
        return self.labels[key].text()

    def agents_shown(self) -> tuple[np.ndarray, np.ndarray]:
        """x, y of every agent drawn."""
        return self.view.positions[:, 0].copy(), self.view.positions[:, 1].copy()

    def stars_shown(self) -> tuple[int, int]:
        """(not collected, collected) stars drawn."""
        c = self.view.collected
        return int((~c).sum()), int(c.sum())
