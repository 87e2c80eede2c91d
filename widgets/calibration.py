"""The calibration wizard: the 13 poses of paper section II-C, one page each, and a summary.

The wizard takes the calibration model (:class:`devices.body.calibration.Calibration`) and a sample
feed (anything with ``samples(signal, seconds)``: the newest samples of the device a pose
concerns, oldest first). It never talks to a driver.

Each pose page shows the instruction, a live plot of the signals that pose concerns over the last
seconds (redrawn at 30 Hz from the feed, only the new samples converted), the deadzone and the
neutral/limit lines captured so far, a steadiness hint, **Capture** and **Redo** for a pose
captured already. A capture runs from the press on (:class:`devices.body.calibration.CaptureAttempt`):
only samples at or after the press count, windows are tried in turn from there until one is
steady, and the page says "Capturing" with the part of the window gathered until it is recorded,
or gives up with the reason after ``capture_timeout_s``. The press time is the feed's ``now()``
when it has one (the clock of its samples), else just after the newest sample it holds at the
press, so only samples that arrive after the click count.
Any pose can be redone from the list at the left. The summary page shows the spans of the
paper's Table I for this participant next to the paper's figures, the derived ranges and the
validation error (naming the pose to redo); **Save** emits ``saved(dict)`` with the calibration
as it goes into ``calibration.json``.

``pose_shown(str)`` tells the console which pose is on screen ("" for the summary), so a
simulated participant can take it.

Once a signal's neutral is captured (the torso's, the head's, the neutral hand height) its plot is
drawn *about* that neutral: the y range is symmetric around it (:func:`symmetric_half_range`,
growing in round steps as the trace or a captured limit needs, never shrinking on the page), so
the deadzone lines at neutral ± the half-width sit at equal distances above and below the
neutral on screen. A range that follows the data instead rescales every frame as the
participant moves into the next pose right after the neutral capture, and the two deadzone
lines then stand at different distances from the neutral (one near the edge, one mid-plot),
which reads as an asymmetric deadzone. The legend sits above the plot area
(:class:`~widgets.liveplot.ScrollingPlot`), so it never covers a reference line's label.
"""

from __future__ import annotations

import logging
import math
import re
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np
from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtWidgets import (
    QGridLayout,
    QHBoxLayout,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QPushButton,
    QStackedWidget,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from core.errors import ConfigError
from devices.body.calibration import (
    POSES,
    TABLE_I,
    Calibration,
    CalibrationError,
    CalibrationRanges,
    CaptureAttempt,
    Pose,
    PoseCapture,
    capture_pose,
    press_after,
    wrap_deg,
)
from devices.body.mapping import BodyMappingConfig
from devices.body.samples import hand_signals
from devices.common.history import HISTORY_S
from devices.model.orientation import TorsoInclination, rotation_from_wxyz, sample_rotation
from widgets import style
from widgets.liveplot import ScrollingPlot

log = logging.getLogger(__name__)

PLOT_HZ = 30
PLOT_WINDOW_S = 6.0
HINT_EVERY = 6  # steadiness hint every 6th frame (5 Hz)
CAPTURE_TRY_EVERY = 3  # capture attempts at 10 Hz

SIGNAL_CURVES = {
    "torso": (
        ("θ sagittal (+ forward)", style.SERIES_COLORS[0]),
        ("φ lateral (+ right)", style.SERIES_COLORS[1]),
    ),
    "head": (("head yaw deviation (+ right)", style.SERIES_COLORS[0]),),
    "separation": (("controller separation", style.SERIES_COLORS[0]),),
    "height": (("mean controller height", style.SERIES_COLORS[0]),),
}
SIGNAL_UNITS = {"torso": "°", "head": "°", "separation": "m", "height": "m"}

# The captured poses each signal's page draws as reference lines: (pose, label); the torso's
# with the index of the angle it shows (0 sagittal θ, 1 lateral φ), which is also its colour.
TORSO_LINES = (
    ("torso_forward", 0, "θ+"),
    ("torso_backward", 0, "θ−"),
    ("torso_left", 1, "φ−"),
    ("torso_right", 1, "φ+"),
)
HEAD_LINES = (("head_left", "ψL"), ("head_right", "ψR"))
SEPARATION_LINES = (("separation_min", "s min"), ("separation_max", "s max"))
HEIGHT_LINES = (("height_min", "h min"), ("height_neutral", "h0"), ("height_max", "h max"))

_DEG = re.compile(r"(?<=\d) ?deg\b")
SPAN_LABELS = {
    "sagittal_torso_deg": ("Sagittal torso", "°"),
    "lateral_torso_deg": ("Lateral torso", "°"),
    "head_yaw_deg": ("Head yaw", "°"),
    "controller_separation_m": ("Controller separation", "m"),
    "controller_height_m": ("Controller height", "m"),
}
POSE_TITLES = {
    "torso_neutral": "Torso: neutral",
    "torso_forward": "Torso: maximum forward",
    "torso_backward": "Torso: maximum backward",
    "torso_left": "Torso: maximum left",
    "torso_right": "Torso: maximum right",
    "head_neutral": "Head: neutral",
    "head_left": "Head: maximum left",
    "head_right": "Head: maximum right",
    "separation_min": "Controllers: minimum separation",
    "separation_max": "Controllers: maximum separation",
    "height_min": "Controllers: minimum height",
    "height_neutral": "Controllers: neutral height",
    "height_max": "Controllers: maximum height",
}


def ui_text(message: str) -> str:
    """A calibration message for the screen: the model writes plain-ASCII "deg" (log files,
    exceptions), the wizard shows "°" everywhere else, so the two are unified here."""
    return _DEG.sub("°", message)


def capture_message(exc: CalibrationError) -> str:
    """The reason a capture failed, without the pose id the exception starts with (the page
    already names the pose) and in the wizard's units."""
    text = str(exc)
    prefix = f"{exc.pose}: "
    if text.startswith(prefix):
        text = text[len(prefix) :]
    return ui_text(text)


def steadiness_hint(exc: CalibrationError) -> str:
    """The live hint for a window that cannot be captured. The model's own "not steady: ..."
    message already says so; other reasons (too few samples, lost tracking) get the prefix."""
    reason = capture_message(exc)
    return reason if reason.startswith("not steady") else f"not steady: {reason}"


def symmetric_half_range(extent: float, minimum: float) -> float:
    """The half-height of a plot drawn about a neutral: ``extent`` (the largest distance from
    the neutral of the trace and the lines to show) with 15 % headroom, at least ``minimum``
    (the deadzone with the same headroom), rounded up to a round number (1, 1.5, 2, 2.5, 3, 4,
    5, 6 or 8 times a power of ten: 34.5 -> 40, 5.75 -> 6)."""
    need = max(extent, minimum) * 1.15
    if not math.isfinite(need) or need <= 0:
        return 1.0
    power = 10.0 ** math.floor(math.log10(need))
    for step in _ROUND_STEPS:
        if need <= step * power * (1 + 1e-12):
            return step * power
    return 10.0 * power


_ROUND_STEPS = (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0)


class CalibrationFeed(Protocol):
    def samples(self, signal: str, seconds: float) -> list[Any]:
        """The samples of the last ``seconds`` of the device behind ``signal`` (torso, head,
        separation or height), oldest first."""
        ...


class _Converted:
    """Signal values of the samples seen so far, converting each new sample once."""

    def __init__(
        self,
        convert: Callable[[Any], tuple[float, ...]],
        maxlen: int = 4096,
        unwrap_deg: bool = False,
    ) -> None:
        self.convert = convert
        self.unwrap_deg = unwrap_deg
        self.t: deque[float] = deque(maxlen=maxlen)
        self.v: deque[tuple[float, ...]] = deque(maxlen=maxlen)

    def update(self, samples: list[Any]) -> None:
        last = self.t[-1] if self.t else -math.inf
        for s in samples:
            if s.t > last:
                try:
                    vals = self.convert(s)
                except (ValueError, TypeError):
                    continue
                if self.unwrap_deg and self.v:
                    # Angles come wrapped to [-180, 180): continue from the previous value
                    # instead, so a yaw near +-180 is a continuous trace (np.unwrap, sample by
                    # sample), not a jump from +179 to -179 across the whole plot.
                    prev = self.v[-1]
                    vals = tuple(p + wrap_deg(v - p) for p, v in zip(prev, vals, strict=True))
                self.t.append(float(s.t))
                self.v.append(vals)

    def arrays(self, seconds: float) -> tuple[np.ndarray, np.ndarray]:
        if not self.t:
            return np.zeros(0), np.zeros((0, 0))
        t = np.fromiter(self.t, dtype=float)
        v = np.asarray(self.v, dtype=float)
        keep = t >= t[-1] - seconds
        return t[keep], v[keep]


class PosePage(QWidget):
    """One pose: instruction, live plot, steadiness, Capture/Redo."""

    capture_clicked = Signal()

    def __init__(self, pose: Pose, number: int, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.pose = pose
        title = style.title_label(f"Pose {number} of {len(POSES)}: {POSE_TITLES[pose.id]}", 20)
        instruction = style.wrap_label(pose.instruction, point_size=16)
        self.plot = ScrollingPlot(
            SIGNAL_CURVES[pose.signal], units=SIGNAL_UNITS[pose.signal], window_s=PLOT_WINDOW_S
        )
        self.plot.setMinimumHeight(260)
        self.reference_note = QLabel("")
        self.reference_note.setStyleSheet(f"color: {style.MUTED_COLOR};")
        self.hint = QLabel("waiting for samples…")
        self.status = QLabel("not captured yet")
        self.status.setWordWrap(True)
        self.status.setStyleSheet("font-weight: bold;")
        self.capture_button = QPushButton("Capture")
        self.capture_button.setMinimumHeight(40)
        self.capture_button.setDefault(True)
        self.redo_button = QPushButton("Redo this pose")
        self.redo_button.setVisible(False)
        row = QHBoxLayout()
        row.addWidget(self.hint, 1)
        row.addWidget(self.redo_button)
        row.addWidget(self.capture_button)
        layout = QVBoxLayout(self)
        layout.addWidget(title)
        layout.addWidget(instruction)
        layout.addWidget(self.plot, 1)
        layout.addWidget(self.reference_note)
        layout.addLayout(row)
        layout.addWidget(self.status)
        self.capture_button.clicked.connect(self.capture_clicked.emit)
        self.redo_button.clicked.connect(self.capture_clicked.emit)


class SummaryPage(QWidget):
    save_clicked = Signal()
    redo_clicked = Signal(str)

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.table = QTableWidget(len(SPAN_LABELS), 4)
        self.table.setHorizontalHeaderLabels(
            ["Input span", "This participant", "Paper mean ± SD (N = 14)", "Paper range"]
        )
        self.table.verticalHeader().setVisible(False)
        self.table.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)
        self.table.horizontalHeader().setStretchLastSection(True)
        self._span_items: list[QTableWidgetItem] = []  # the "This participant" column
        for row, key in enumerate(SPAN_LABELS):
            name, unit = SPAN_LABELS[key]
            mean, sd, lo, hi = TABLE_I[key]
            d = 2 if unit == "m" else 1
            cells = [
                f"{name} ({unit})",
                "–",
                f"{mean:.{d}f} ± {sd:.{d}f}",
                f"{lo:.{d}f}–{hi:.{d}f}",
            ]
            items = [QTableWidgetItem(text) for text in cells]
            for col, item in enumerate(items):
                self.table.setItem(row, col, item)
            self._span_items.append(items[1])
        self.table.resizeColumnsToContents()
        self.table.setMinimumHeight(190)
        self.ranges_label = QLabel("")
        self.ranges_label.setWordWrap(True)
        self.ranges_label.setStyleSheet("font-family: monospace;")
        self.error = style.error_label()
        self.redo_button = QPushButton("Redo")
        self.redo_button.setVisible(False)
        self.save_button = QPushButton("Save calibration")
        self.save_button.setMinimumHeight(40)
        self.save_button.setEnabled(False)
        self._redo_pose = ""
        buttons = QHBoxLayout()
        buttons.addWidget(self.redo_button)
        buttons.addStretch(1)
        buttons.addWidget(self.save_button)
        layout = QVBoxLayout(self)
        layout.addWidget(style.title_label("Calibration summary (paper Table I)", 20))
        layout.addWidget(self.table)
        layout.addWidget(self.ranges_label)
        layout.addWidget(self.error)
        layout.addStretch(1)
        layout.addLayout(buttons)
        self.save_button.clicked.connect(self.save_clicked.emit)
        self.redo_button.clicked.connect(lambda: self.redo_clicked.emit(self._redo_pose))

    def show_result(
        self,
        spans: dict[str, float] | None,
        ranges: CalibrationRanges | None,
        error: str,
        pose: str,
    ) -> None:
        for row, key in enumerate(SPAN_LABELS):
            _name, unit = SPAN_LABELS[key]
            d = 2 if unit == "m" else 1
            item = self._span_items[row]
            if spans is None or key not in spans:
                item.setText("–")
                item.setForeground(style.qcolor(style.TEXT_COLOR))
                continue
            v = spans[key]
            _mean, _sd, lo, hi = TABLE_I[key]
            item.setText(f"{v:.{d}f}" + ("" if lo <= v <= hi else "  (outside the paper's range)"))
            item.setForeground(
                style.qcolor(style.TEXT_COLOR if lo <= v <= hi else style.WARN_COLOR)
            )
        self.table.resizeColumnsToContents()
        if ranges is not None:
            r = ranges
            self.ranges_label.setText(
                f"θ− {r.theta_minus:+.1f}°  θ+ {r.theta_plus:+.1f}°   φ− {r.phi_minus:+.1f}°  "
                f"φ+ {r.phi_plus:+.1f}°   ψ0 {r.psi0:.1f}°  ψL {r.psi_left:+.1f}°  "
                f"ψR {r.psi_right:+.1f}°\ns {r.s_min:.3f}–{r.s_max:.3f} m   "
                f"h {r.h_min:.3f} / {r.h0:.3f} / {r.h_max:.3f} m"
            )
        else:
            self.ranges_label.setText("")
        style.show_error(self.error, error)
        self._redo_pose = pose
        self.redo_button.setVisible(bool(pose))
        if pose:
            self.redo_button.setText(f"Redo {POSE_TITLES.get(pose, pose).lower()}")
        self.save_button.setEnabled(not error and spans is not None)


class CalibrationWizard(QWidget):
    """The 13 pose pages and the summary; see the module docstring."""

    saved = Signal(object)  # dict: Calibration.to_dict()
    pose_shown = Signal(str)
    captured = Signal(str)

    def __init__(
        self,
        calibration: Calibration,
        feed: CalibrationFeed,
        mapping_config: BodyMappingConfig | None = None,
        *,
        capture_timeout_s: float = 20.0,
        parent: QWidget | None = None,
    ) -> None:
        super().__init__(parent)
        self.calibration = calibration
        self.feed = feed
        self.mapping_config = mapping_config or BodyMappingConfig()
        self.capture_timeout_s = capture_timeout_s
        self._capturing: str | None = None
        self._attempt: CaptureAttempt | None = None
        self._capture_started = 0.0
        self._frame = 0
        self._provisional: tuple[float, float, float, float] | None = None
        self._converted: dict[str, _Converted] = {}
        # Per pose page: the half-height of its plot about the neutral (grows, never shrinks).
        self._half_range: dict[str, float] = {}

        self.list = QListWidget()
        self.list.setMaximumWidth(290)
        for i, p in enumerate(POSES, start=1):
            self.list.addItem(QListWidgetItem(f"{i:2d}. {POSE_TITLES[p.id]}"))
        self.list.addItem(QListWidgetItem("Summary"))
        self.stack = QStackedWidget()
        self.pages: dict[str, PosePage] = {}
        for i, p in enumerate(POSES, start=1):
            page = PosePage(p, i)
            page.capture_clicked.connect(lambda pid=p.id: self.start_capture(pid))
            self.pages[p.id] = page
            self.stack.addWidget(page)
        self.summary = SummaryPage()
        self.summary.save_clicked.connect(self._save)
        self.summary.redo_clicked.connect(self.show_pose)
        self.stack.addWidget(self.summary)
        self.back_button = QPushButton("◀ Previous")
        self.next_button = QPushButton("Next ▶")
        nav = QHBoxLayout()
        nav.addWidget(self.back_button)
        nav.addStretch(1)
        nav.addWidget(self.next_button)
        right = QVBoxLayout()
        right.addWidget(self.stack, 1)
        right.addLayout(nav)
        layout = QHBoxLayout(self)
        layout.addWidget(self.list)
        layout.addLayout(right, 1)
        self.list.currentRowChanged.connect(self._row_changed)
        self.back_button.clicked.connect(lambda: self._step(-1))
        self.next_button.clicked.connect(lambda: self._step(+1))
        self.timer = QTimer(self)
        self.timer.setInterval(int(1000 / PLOT_HZ))
        self.timer.timeout.connect(self.tick)
        self._refresh_marks()
        first = calibration.next_pose()
        self.show_pose(first.id if first is not None else "")

    # ---- navigation ---------------------------------------------------------------------------
    @property
    def current_pose(self) -> str:
        """The pose on screen ("" for the summary)."""
        w = self.stack.currentWidget()
        return w.pose.id if isinstance(w, PosePage) else ""

    def show_pose(self, pose_id: str) -> None:
        """Show ``pose_id`` ("" or "summary": the summary page)."""
        row = len(POSES) if pose_id in ("", "summary") else [p.id for p in POSES].index(pose_id)
        if self.list.currentRow() != row:
            self.list.setCurrentRow(row)
        else:
            self._row_changed(row)

    def _step(self, d: int) -> None:
        row = min(max(self.list.currentRow() + d, 0), len(POSES))
        self.show_pose(POSES[row].id if row < len(POSES) else "")

    def _row_changed(self, row: int) -> None:
        if row < 0:
            return
        self._capturing = None
        self._attempt = None
        self.stack.setCurrentIndex(row)
        self.back_button.setEnabled(row > 0)
        self.next_button.setEnabled(row < len(POSES))
        pose = self.current_pose
        self._provisional = None
        if pose:
            page = self.pages[pose]
            page.plot.clear_data()
            self._converted.pop(page.pose.signal, None)
            self._half_range.pop(pose, None)
            self._update_page_status(pose)
        else:
            self._update_summary()
        self.pose_shown.emit(pose)

    # ---- capture ------------------------------------------------------------------------------
    def start_capture(self, pose_id: str) -> None:
        """Record ``pose_id`` from the first steady window of samples taken from now on."""
        if self.current_pose != pose_id:
            self.show_pose(pose_id)
        page = self.pages[pose_id]
        self._capturing = pose_id
        self._attempt = CaptureAttempt(
            pose_id, self._press_time(page.pose.signal), self.calibration.settings
        )
        self._capture_started = time.monotonic()
        page.capture_button.setEnabled(False)
        page.redo_button.setEnabled(False)
        self._show_capturing(page, self._attempt)

    def _press_time(self, signal: str) -> float:
        """The press, on the clock of the samples: the feed's ``now()``, else just after the
        newest sample it holds over the span the capture reads (:func:`press_after`)."""
        now = getattr(self.feed, "now", None)
        if callable(now):
            return float(now())
        return press_after(self.feed.samples(signal, HISTORY_S))

    def _show_capturing(self, page: PosePage, attempt: CaptureAttempt) -> None:
        window_s = self.calibration.settings.window_s
        text = (
            f"Capturing: hold the pose still… {min(attempt.progress_s, window_s):.1f} of "
            f"{window_s:g} s"
        )
        if attempt.last_error is not None:
            text += f" (the last window: {steadiness_hint(attempt.last_error)})"
        page.status.setText(text)
        page.status.setStyleSheet(f"font-weight: bold; color: {style.ACCENT_COLOR};")

    def _give_up_reason(self, attempt: CaptureAttempt) -> str:
        if attempt.last_error is not None:
            return capture_message(attempt.last_error)
        if not attempt.seen:
            return "no samples since Capture was pressed; check the device"
        return (
            f"only {attempt.progress_s:.1f} s of samples since Capture was pressed "
            f"(a window is {self.calibration.settings.window_s:g} s)"
        )

    def _try_capture(self) -> None:
        pose_id, attempt = self._capturing, self._attempt
        assert pose_id is not None and attempt is not None
        page = self.pages[pose_id]
        cap = attempt.offer(self.feed.samples(page.pose.signal, HISTORY_S))
        if cap is None:
            if time.monotonic() - self._capture_started > self.capture_timeout_s:
                self._capturing = self._attempt = None
                page.status.setText(
                    f"No steady window in {self.capture_timeout_s:g} s after Capture: "
                    f"{self._give_up_reason(attempt)}"
                )
                page.status.setStyleSheet(f"font-weight: bold; color: {style.FAULT_COLOR};")
                page.capture_button.setEnabled(True)
                page.redo_button.setEnabled(True)
            else:
                self._show_capturing(page, attempt)
            return
        self._capturing = self._attempt = None
        self.calibration.record(cap)
        log.info(
            "captured %s (spread %.3g, %d samples, %d window(s) tried)",
            pose_id,
            cap.spread,
            cap.n,
            attempt.windows,
        )
        if pose_id == "torso_neutral":
            self._converted.pop("torso", None)
        if pose_id == "head_neutral":
            self._converted.pop("head", None)
        self._refresh_marks()
        self.captured.emit(pose_id)
        nxt = self.calibration.next_pose()
        self.show_pose(nxt.id if nxt is not None else "")

    def _update_page_status(self, pose_id: str) -> None:
        page = self.pages[pose_id]
        cap = self.calibration.captures.get(pose_id)
        page.capture_button.setEnabled(True)
        page.redo_button.setEnabled(True)
        if cap is None:
            page.status.setText("Not captured yet: ask for the pose, then press Capture.")
            page.status.setStyleSheet("font-weight: bold;")
            page.capture_button.setVisible(True)
            page.redo_button.setVisible(False)
        else:
            unit = "°" if page.pose.signal in ("torso", "head") else " m"
            page.status.setText(
                f"Captured: {cap.n} samples over {cap.t_end - cap.t_start:.2f} s, "
                f"spread {cap.spread:.3g}{unit}."
            )
            page.status.setStyleSheet(f"font-weight: bold; color: {style.OK_COLOR};")
            page.capture_button.setVisible(False)
            page.redo_button.setVisible(True)

    def _refresh_marks(self) -> None:
        for i, p in enumerate(POSES):
            mark = "✓" if p.id in self.calibration.captures else "  "
            self.list.item(i).setText(f"{mark} {i + 1:2d}. {POSE_TITLES[p.id]}")
        done = self.calibration.complete
        self.list.item(len(POSES)).setText(("✓ " if done else "   ") + "Summary")

    # ---- summary ------------------------------------------------------------------------------
    def validation(self) -> tuple[CalibrationRanges | None, str, str]:
        """(ranges, error text, pose to redo) of the calibration as it stands."""
        try:
            ranges = self.calibration.validate(self.mapping_config)
        except CalibrationError as exc:
            ranges = None
            try:
                ranges = self.calibration.ranges()
            except CalibrationError:
                ranges = None
            return ranges, ui_text(str(exc)), exc.pose
        except ConfigError as exc:
            return None, ui_text(str(exc)), "torso_neutral"
        return ranges, "", ""

    def _update_summary(self) -> None:
        ranges, error, pose = self.validation()
        spans = ranges.spans() if ranges is not None else None
        if self.calibration.missing:
            missing = self.calibration.missing
            error = f"{len(missing)} pose(s) not captured yet: " + ", ".join(missing)
            pose = missing[0]
        self.summary.show_result(spans, ranges, error, pose)

    def _save(self) -> None:
        ranges, error, _pose = self.validation()
        if error or ranges is None or not self.calibration.complete:
            self._update_summary()
            return
        self.saved.emit(self.calibration.to_dict())

    # ---- live plots ---------------------------------------------------------------------------
    def showEvent(self, event: Any) -> None:
        super().showEvent(event)
        self.timer.start()

    def hideEvent(self, event: Any) -> None:
        self.timer.stop()
        super().hideEvent(event)

    def _torso_reference(self) -> TorsoInclination | None:
        neutral = self.calibration.captures.get("torso_neutral")
        q = _quaternion(neutral) if neutral is not None else self._provisional
        if q is None:
            return None
        try:
            return TorsoInclination(q, self.calibration.forward_axis)
        except ConfigError:
            return None

    def _converter(self, signal: str, samples: list[Any]) -> _Converted | None:
        conv = self._converted.get(signal)
        if conv is not None:
            return conv
        if signal == "torso":
            if "torso_neutral" not in self.calibration.captures and self._provisional is None:
                if not samples:
                    return None
                try:
                    rot = sample_rotation(samples[-1])
                except ValueError:
                    return None
                q = rot.as_quat()  # x, y, z, w
                self._provisional = (float(q[3]), float(q[0]), float(q[1]), float(q[2]))
            incl = self._torso_reference()
            if incl is None:
                return None
            conv = _Converted(incl.of_sample)
        elif signal == "head":
            neutral = self.calibration.captures.get("head_neutral")
            if neutral is None:
                conv = _Converted(lambda s: (float(s.yaw_deg),), unwrap_deg=True)
            else:
                psi0 = _number(neutral)
                conv = _Converted(lambda s: (wrap_deg(psi0 - float(s.yaw_deg)),), unwrap_deg=True)
        elif signal == "separation":
            conv = _Converted(lambda s: (hand_signals(s)[1],))
        else:
            conv = _Converted(lambda s: (hand_signals(s)[0],))
        self._converted[signal] = conv
        return conv

    def tick(self) -> None:
        """One redraw (30 Hz while shown): the plot, the steadiness hint, a capture attempt."""
        self._frame += 1
        pose = self.current_pose
        if not pose:
            return
        page = self.pages[pose]
        if self._capturing == pose and self._frame % CAPTURE_TRY_EVERY == 0:
            self._try_capture()  # may move on to the next page
            if self.current_pose != pose:
                return
        signal = page.pose.signal
        samples = self.feed.samples(signal, PLOT_WINDOW_S)
        conv = self._converter(signal, samples)
        if conv is None:
            page.hint.setText("waiting for samples…")
            return
        conv.update(samples)
        t, v = conv.arrays(PLOT_WINDOW_S)
        if len(t):
            names = [name for name, _c in SIGNAL_CURVES[signal]]
            page.plot.set_data(t, {n: v[:, i] for i, n in enumerate(names)})
        self._draw_lines(page)
        if self._frame % HINT_EVERY == 0:
            self._hint(page, samples)

    def _hint(self, page: PosePage, samples: list[Any]) -> None:
        window_s = self.calibration.settings.window_s
        window = [s for s in samples if samples and s.t >= samples[-1].t - window_s]
        try:
            cap = capture_pose(page.pose.id, window, self.calibration.settings)
        except CalibrationError as exc:
            page.hint.setText(steadiness_hint(exc))
            page.hint.setStyleSheet(f"color: {style.FAULT_COLOR};")
            return
        unit = "°" if page.pose.signal in ("torso", "head") else " m"
        limit = self.calibration.settings.max_spread(page.pose.signal)
        page.hint.setText(f"steady: spread {cap.spread:.3g}{unit} (limit {limit:g}{unit})")
        page.hint.setStyleSheet(f"color: {style.OK_COLOR};")

    def _fit_about(self, page: PosePage, centre: float | None, lines: list[float]) -> None:
        """Draw the page's plot about ``centre`` (a captured neutral): a y range symmetric
        around it that holds the trace and ``lines`` and grows in round steps; ``None`` (no
        neutral yet): the range follows the data."""
        plot = page.plot
        pose = page.pose.id
        if centre is None:
            if self._half_range.pop(pose, None) is not None or plot.y_range is not None:
                plot.set_y_range(None, None)
            return
        extent = max((abs(v - centre) for v in lines), default=0.0)
        for name in plot.curves:
            _x, y = plot.curve_data(name)
            if len(y):
                extent = max(extent, float(np.nanmax(np.abs(y - centre))))
        dz = max((abs(v - centre) for v in lines[:2]), default=0.0)  # the deadzone lines
        half = symmetric_half_range(extent, dz)
        old = self._half_range.get(pose)
        if old is not None and half <= old and plot.y_range == (centre - old, centre + old):
            return
        half = max(half, old or 0.0)
        self._half_range[pose] = half
        plot.set_y_range(centre - half, centre + half)

    def _draw_lines(self, page: PosePage) -> None:
        """The reference lines of the page's signal: its deadzone about the neutral and one
        line per captured pose of that signal (hidden until captured)."""
        draw = {
            "torso": self._draw_torso_lines,
            "head": self._draw_head_lines,
            "separation": self._draw_separation_lines,
        }.get(page.pose.signal, self._draw_height_lines)
        draw(page)

    def _draw_torso_lines(self, page: PosePage) -> None:
        caps = self.calibration.captures
        incl = self._torso_reference()
        real = "torso_neutral" in caps
        page.reference_note.setText(
            "relative to the captured neutral posture"
            if real
            else "no neutral yet: relative to the posture when this page opened"
        )
        dz = self.mapping_config.deadzone_torso_deg
        _deadzone_lines(page.plot, (dz, -dz) if real else (None, None), _degree_deadzone(dz))
        values: dict[str, float] = {}
        if real and incl is not None:
            for pid, idx, _label in TORSO_LINES:
                cap = caps.get(pid)
                if cap is not None:
                    values[pid] = incl(rotation_from_wxyz(_quaternion(cap)))[idx]
        lines = [(pid, label, style.SERIES_COLORS[idx]) for pid, idx, label in TORSO_LINES]
        shown = _capture_lines(page.plot, lines, values, "°")
        self._fit_about(page, 0.0 if real else None, [dz, -dz, *shown])

    def _draw_head_lines(self, page: PosePage) -> None:
        caps = self.calibration.captures
        neutral = caps.get("head_neutral")
        if neutral is None:
            page.reference_note.setText(
                "no neutral yet: raw headset yaw (counter-clockwise, unwrapped)"
            )
            page.plot.hide_lines()
            self._fit_about(page, None, [])
            return
        psi0 = _number(neutral)
        page.reference_note.setText(f"deviation from the neutral yaw ψ0 = {psi0:.1f}° (+ = right)")
        dz = self.mapping_config.deadzone_yaw_deg
        _deadzone_lines(page.plot, (dz, -dz), _degree_deadzone(dz))
        values = {p: wrap_deg(psi0 - _number(c)) for p, c in _captured(caps, HEAD_LINES).items()}
        shown = _capture_lines(page.plot, _series(HEAD_LINES), values, "°")
        self._fit_about(page, 0.0, [dz, -dz, *shown])

    def _draw_separation_lines(self, page: PosePage) -> None:
        page.reference_note.setText("distance between the two controllers")
        caps = _captured(self.calibration.captures, SEPARATION_LINES)
        values = {p: _number(c) for p, c in caps.items()}
        _capture_lines(page.plot, _series(SEPARATION_LINES), values, "m")

    def _draw_height_lines(self, page: PosePage) -> None:
        page.reference_note.setText("mean height of the two controllers")
        h0 = self.calibration.captures.get("height_neutral")
        dz = self.mapping_config.deadzone_height_m
        h0v = None if h0 is None else _number(h0)
        band = (None, None) if h0v is None else (h0v + dz, h0v - dz)
        _deadzone_lines(page.plot, band, ("deadzone", ""))
        caps = _captured(self.calibration.captures, HEIGHT_LINES)
        values = {p: _number(c) for p, c in caps.items()}
        shown = _capture_lines(page.plot, _series(HEIGHT_LINES), values, "m")
        dz_shown = [v for v in band if v is not None]
        self._fit_about(page, h0v, [*dz_shown, *shown])


def _number(cap: PoseCapture) -> float:
    """A head, separation or height capture's value (one number)."""
    if isinstance(cap.value, tuple):
        raise TypeError(f"{cap.pose}: a torso capture holds a quaternion, not one number")
    return float(cap.value)


def _quaternion(cap: PoseCapture) -> tuple[float, float, float, float]:
    """A torso capture's value: the orientation quaternion (w, x, y, z)."""
    if not isinstance(cap.value, tuple):
        raise TypeError(f"{cap.pose}: not a torso capture (no quaternion)")
    return cap.value


def _captured(
    captures: dict[str, PoseCapture], lines: Sequence[tuple[str, str]]
) -> dict[str, PoseCapture]:
    return {pid: captures[pid] for pid, _label in lines if pid in captures}


def _series(lines: Sequence[tuple[str, str]]) -> list[tuple[str, str, str]]:
    """(pose, label, colour) in the first series colour."""
    return [(pid, label, style.SERIES_COLORS[0]) for pid, label in lines]


def _degree_deadzone(dz: float) -> tuple[str, str]:
    return f"deadzone +{dz:g}°", f"−{dz:g}°"


def _deadzone_lines(
    plot: ScrollingPlot, band: tuple[float | None, float | None], labels: tuple[str, str]
) -> None:
    """The two dashed deadzone lines at ``band`` (upper, lower; None hides one)."""
    plot.set_line("dz+", band[0], style.REFERENCE_LINE_COLOR, labels[0], dashed=True)
    plot.set_line("dz-", band[1], style.REFERENCE_LINE_COLOR, labels[1], dashed=True)


def _capture_lines(
    plot: ScrollingPlot,
    lines: Sequence[tuple[str, str, str]],
    values: dict[str, float],
    unit: str,
) -> list[float]:
    """One line per (pose, label, colour) at its value, hidden while the pose has none; the
    values shown, in order. Angles are labelled ``θ+ +31.0°``, lengths ``h0 1.120 m``."""
    shown = []
    for pid, label, color in lines:
        value = values.get(pid)
        text = ""
        if value is not None:
            shown.append(value)
            text = f"{label} {value:+.1f}°" if unit == "°" else f"{label} {value:.3f} m"
        plot.set_line(pid, value, color, text)
    return shown


def summary_grid(spans: dict[str, float]) -> QGridLayout:
    """A small read-only grid of spans (used by the session's calibration step summary)."""
    grid = QGridLayout()
    for row, key in enumerate(SPAN_LABELS):
        name, unit = SPAN_LABELS[key]
        grid.addWidget(QLabel(f"{name}:"), row, 0)
        v = spans.get(key)
        sep = "" if unit == "°" else " "  # 12.3°, 0.45 m
        value = QLabel("–" if v is None else f"{v:.2f}{sep}{unit}")
        value.setAlignment(Qt.AlignmentFlag.AlignRight)
        grid.addWidget(value, row, 1)
    return grid
