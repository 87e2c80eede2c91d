"""Live plots: pyqtgraph items created once, fed with ``setData`` on a timer (docs/design.md, "Style").

:class:`ScrollingPlot` shows the last ``window_s`` seconds of one or more signals against time
relative to the newest sample (the x axis runs from ``-window_s`` to 0, so the trace scrolls),
plus labelled horizontal reference lines (neutral values, captured limits, deadzones) that are
created on first use and only moved or hidden afterwards. Antialiasing is off and the finite
check is skipped; the caller hands over numpy arrays.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QGraphicsItem, QVBoxLayout, QWidget

from widgets import style

pg.setConfigOptions(antialias=False, background=style.BACKGROUND, foreground=style.TEXT_COLOR)


class ScrollingPlot(QWidget):
    """A scrolling window of ``curves`` (name, colour) in ``units`` over ``window_s`` seconds."""

    def __init__(
        self,
        curves: Sequence[tuple[str, str]],
        *,
        units: str = "",
        window_s: float = 5.0,
        title: str = "",
        parent: QWidget | None = None,
    ) -> None:
        super().__init__(parent)
        self.window_s = window_s
        self.plot = pg.PlotWidget()
        self.plot.setMenuEnabled(False)
        self.plot.setMouseEnabled(x=False, y=False)
        self.plot.hideButtons()
        self.plot.showGrid(x=True, y=True, alpha=0.25)
        self.plot.setXRange(-window_s, 0.0, padding=0.0)
        self.plot.setLabel("bottom", "time", units="s")
        if units:
            self.plot.setLabel("left", units)
        if title:
            self.plot.setTitle(title)
        for name in ("left", "bottom"):  # cached pixmaps: not re-rendered on every frame
            self.plot.getAxis(name).setCacheMode(QGraphicsItem.CacheMode.DeviceCoordinateCache)
        # The legend sits in a row of its own above the plot area (the title's row, or one
        # below the time axis when there is a title), never over the traces or the labels of
        # the reference lines.
        item = self.plot.getPlotItem()
        self.legend = pg.LegendItem(colCount=max(1, len(curves)))
        self.legend.setParentItem(item)
        row = 4 if title else 0
        if not title:  # the (empty) title's cell is the legend's
            item.layout.removeItem(item.titleLabel)
            item.titleLabel.setVisible(False)
        item.layout.addItem(self.legend, row, 1)
        item.layout.setRowAlignment(row, Qt.AlignmentFlag.AlignLeft)
        self.curves: dict[str, pg.PlotDataItem] = {}
        for name, color in curves:
            self.curves[name] = self.plot.plot(
                [], [], pen=pg.mkPen(color, width=2), skipFiniteCheck=True
            )
            self.legend.addItem(self.curves[name], name)
        self._lines: dict[str, pg.InfiniteLine] = {}
        self._y_fixed: tuple[float, float] | None = None
        self.updates = 0
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.plot)

    def set_y_range(self, lo: float | None, hi: float | None) -> None:
        """Fix the y range to exactly [lo, hi] (``None``: follow the data)."""
        if lo is None or hi is None:
            self._y_fixed = None
            self.plot.enableAutoRange(axis="y")
        else:
            self._y_fixed = (lo, hi)
            self.plot.setYRange(lo, hi, padding=0.0)

    @property
    def y_range(self) -> tuple[float, float] | None:
        """The fixed y range (None: the range follows the data)."""
        return self._y_fixed

    def set_data(self, t: np.ndarray, values: dict[str, np.ndarray]) -> None:
        """Plot ``values[name]`` against ``t`` (s, any origin), the newest sample at x = 0."""
        t = np.asarray(t, dtype=float)
        x = t - t[-1] if len(t) else t
        for name, item in self.curves.items():
            y = values.get(name)
            if y is None or len(t) == 0:
                item.setData([], [])
            else:
                item.setData(x, np.asarray(y, dtype=float), skipFiniteCheck=True)
        self.updates += 1

    def clear_data(self) -> None:
        for item in self.curves.values():
            item.setData([], [])

    def set_line(
        self,
        key: str,
        value: float | None,
        color: str = style.REFERENCE_LINE_COLOR,
        label: str = "",
        dashed: bool = False,
    ) -> None:
        """Show (or with ``value=None`` hide) the horizontal reference line ``key``."""
        line = self._lines.get(key)
        if value is None or not np.isfinite(value):
            if line is not None:
                line.setVisible(False)
            return
        if line is None:
            pen = pg.mkPen(
                color, width=1.5, style=Qt.PenStyle.DashLine if dashed else Qt.PenStyle.SolidLine
            )
            line = pg.InfiniteLine(
                pos=value,
                angle=0,
                pen=pen,
                movable=False,
                label=label,
                labelOpts={"position": 0.08, "color": color, "anchors": [(0, 1), (0, 1)]},
            )
            self.plot.addItem(line)
            self._lines[key] = line
        line.setValue(float(value))
        if label and line.label is not None:
            line.label.setFormat(label)
        line.setVisible(True)

    def hide_lines(self) -> None:
        for line in self._lines.values():
            line.setVisible(False)

    def line_value(self, key: str) -> float | None:
        """The value of a visible reference line (None when hidden or never shown)."""
        line = self._lines.get(key)
        if line is None or not line.isVisible():
            return None
        return float(line.value())

    def curve_data(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        x, y = self.curves[name].getData()
        if x is None:
            return np.zeros(0), np.zeros(0)
        return np.asarray(x), np.asarray(y)
