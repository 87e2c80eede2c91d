"""The frame log of a run: one row per frame the participant's display submitted, and one row
per input sample that changed the command, with the time it took to reach the display.

Two files in the run folder (docs/design.md section 7), written by the display's side (the
headset's frame thread, or the desktop mirror when it is the participant's display), never by
the 100 Hz run loop:

``frames.csv`` (:data:`FRAME_COLUMNS`)
    ``frame`` (0, 1, ... in submission order), ``display_time_ns`` (the runtime's predicted
    display time, its own clock; empty for the mirror), ``period_ms`` (the runtime's predicted
    display period; the mirror's target period), ``display_t`` (the predicted display time on
    the console's clock, s: the clock of the input samples), ``wait_t``, ``begin_t``, ``end_t``
    (when xrWaitFrame and xrBeginFrame returned, when xrEndFrame returned; the mirror: when it
    began and when it handed the image to Qt), ``render_left_ms``, ``render_right_ms`` (each
    eye's draw calls; empty for an eye not drawn), ``should_render`` (the runtime's word),
    ``rendered`` (a new image was submitted), ``tick_a``, ``tick_b``, ``blend`` (the swarm shown
    is ``(1 - blend) * tick_a + blend * tick_b``), ``shown_tick`` (the newest tick the frame
    shows: ``tick_b`` when ``blend`` > 0, else ``tick_a``), ``shown_t`` (the simulation time
    shown, s), ``newest_tick`` (the newest tick there was when the frame was prepared) and
    ``held`` (1: the display's clock had to wait for the run loop, so the frame shows the
    newest tick rather than its own time). Tick fields are empty for a frame that was not
    rendered.
``input_latency.csv`` (:data:`LATENCY_COLUMNS`)
    ``tick`` (the first tick whose command a new input sample changed), ``input_t`` (that
    sample's own time on the console's clock, the newest of its parts for the body), ``frame``
    (the first rendered frame that shows that tick or a later one), ``display_t`` (that frame's
    predicted display time) and ``latency_ms`` (input to photon: ``display_t - input_t``).

Both are appended while the run goes by a writer thread, flushed several times a second and
fsynced at least once a second (a kill -9 loses at most the last second; the frame thread never
waits for the disk). A write that fails is logged once and ends the log (the display goes on);
the quality block says so (``log_error``).

:func:`frame_quality` turns the two tables into the ``frames`` part of the run's ``quality``
block (:func:`study.records.validity.quality_flags` reads it): the frames shown against the
display rate, the display periods without a new frame (``missed``) and their share, the longest
gap, render time p50/p99, and input-to-photon latency p50/p99/max against the latency budget of
:class:`DisplaySettings`.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from core.config import from_table
from core.errors import ConfigError

log = logging.getLogger(__name__)

FRAMES_NAME = "frames.csv"
LATENCY_NAME = "input_latency.csv"
FRAME_COLUMNS = (
    "frame",
    "display_time_ns",
    "period_ms",
    "display_t",
    "wait_t",
    "begin_t",
    "end_t",
    "render_left_ms",
    "render_right_ms",
    "should_render",
    "rendered",
    "tick_a",
    "tick_b",
    "blend",
    "shown_tick",
    "shown_t",
    "newest_tick",
    "held",
)
LATENCY_COLUMNS = ("tick", "input_t", "frame", "display_t", "latency_ms")
FLUSH_INTERVAL_S = 0.1  # the writer thread writes and flushes the queued rows this often
FSYNC_INTERVAL_S = 1.0
LATENCY_BUDGET_MS = 50.0  # p99 input-to-photon above this flags a run (a setting)
MISSED_FRAMES_LIMIT = 0.01  # display periods without a new frame above this share flag a run
DISPLAYS = ("headset", "mirror")


@dataclass(frozen=True)
class DisplaySettings:
    """The ``[display]`` table of the lab settings: what the frame quality is judged against."""

    latency_budget_ms: float = LATENCY_BUDGET_MS  # p99 input-to-photon above it flags the run

    def __post_init__(self) -> None:
        v = self.latency_budget_ms
        if isinstance(v, bool) or not isinstance(v, int | float) or not 1.0 <= v <= 1000.0:
            raise ConfigError("display.latency_budget_ms", f"must be in [1, 1000] ms, got {v!r}")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DisplaySettings:
        return from_table(cls, data, "display")


@dataclass(frozen=True)
class FrameRow:
    """One row of ``frames.csv`` (see the module docstring); NaN / -1 where there is nothing."""

    frame: int
    display_time_ns: int  # -1: no runtime clock (the mirror)
    period_ms: float
    display_t: float
    wait_t: float
    begin_t: float
    end_t: float
    render_left_ms: float
    render_right_ms: float
    should_render: bool
    rendered: bool
    tick_a: int = -1
    tick_b: int = -1
    blend: float = math.nan
    shown_tick: int = -1
    shown_t: float = math.nan
    newest_tick: int = -1
    held: bool = False

    def line(self) -> str:
        return ",".join(
            (
                str(self.frame),
                str(self.display_time_ns) if self.display_time_ns >= 0 else "",
                _f(self.period_ms, 4),
                _f(self.display_t, 6),
                _f(self.wait_t, 6),
                _f(self.begin_t, 6),
                _f(self.end_t, 6),
                _f(self.render_left_ms, 3),
                _f(self.render_right_ms, 3),
                "1" if self.should_render else "0",
                "1" if self.rendered else "0",
                _i(self.tick_a),
                _i(self.tick_b),
                _f(self.blend, 4),
                _i(self.shown_tick),
                _f(self.shown_t, 6),
                _i(self.newest_tick),
                "1" if self.held else "0",
            )
        )


@dataclass(frozen=True)
class LatencyRow:
    """One row of ``input_latency.csv``."""

    tick: int
    input_t: float
    frame: int
    display_t: float

    @property
    def latency_ms(self) -> float:
        return (self.display_t - self.input_t) * 1e3

    def line(self) -> str:
        return ",".join(
            (
                str(self.tick),
                _f(self.input_t, 6),
                str(self.frame),
                _f(self.display_t, 6),
                _f(self.latency_ms, 3),
            )
        )


def _f(v: float, digits: int) -> str:
    if not math.isfinite(v):
        return ""
    return f"{round(v, digits) + 0.0:.{digits}f}"


def _i(v: int) -> str:
    return str(v) if v >= 0 else ""


class FrameLog:
    """Appends ``frames.csv`` and ``input_latency.csv`` to ``run_dir`` (module docstring).

    :meth:`frame` and :meth:`latency` are called from the display's thread and only queue the
    row; a writer thread (started with the first row) writes, flushes and fsyncs. Files are
    created with the first row, never over existing ones. :meth:`close` writes what is queued,
    fsyncs and closes (idempotent). ``error`` holds the reason once a write failed."""

    def __init__(self, run_dir: Path | str) -> None:
        self.run_dir = Path(run_dir)
        self.error: str | None = None
        self.rows = 0
        self.latency_rows = 0
        self._queue: list[tuple[int, str]] = []  # (file index, line)
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._closing = False
        self._closed = False
        self._thread: threading.Thread | None = None
        self._files: list[IO[str]] = []

    @property
    def paths(self) -> tuple[Path, Path]:
        return self.run_dir / FRAMES_NAME, self.run_dir / LATENCY_NAME

    def frame(self, row: FrameRow) -> None:
        self._put(0, row.line())

    def latency(self, row: LatencyRow) -> None:
        self._put(1, row.line())

    def _put(self, which: int, line: str) -> None:
        with self._lock:
            if self._closing or self.error is not None:
                return
            self._queue.append((which, line))
            if which == 0:
                self.rows += 1
            else:
                self.latency_rows += 1
            if self._thread is None:
                self._thread = threading.Thread(
                    target=self._run, name=f"frame-log-{self.run_dir.name}", daemon=True
                )
                self._thread.start()

    def _open(self) -> None:
        for path, columns in zip(self.paths, (FRAME_COLUMNS, LATENCY_COLUMNS), strict=True):
            # "x": a run folder's logs are never overwritten (a second writer fails here)
            f = open(path, "x", encoding="utf-8", newline="\n")  # noqa: SIM115 - kept open
            self._files.append(f)
            f.write(",".join(columns) + "\n")

    def _run(self) -> None:
        last_sync = time.monotonic()
        try:
            self._open()
            while True:
                self._wake.wait(FLUSH_INTERVAL_S)
                self._wake.clear()
                with self._lock:
                    batch, self._queue = self._queue, []
                    closing = self._closing
                for which, line in batch:
                    self._files[which].write(line + "\n")
                for f in self._files:
                    f.flush()
                now = time.monotonic()
                if closing or now - last_sync >= FSYNC_INTERVAL_S:
                    for f in self._files:
                        os.fsync(f.fileno())
                    last_sync = now
                if closing:
                    return
        except OSError as exc:
            reason = f"{exc.strerror or exc} (errno {exc.errno})" if exc.errno else str(exc)
            with self._lock:
                self.error = f"the frame log could not be written in {self.run_dir}: {reason}"
                self._queue = []
            log.error("%s; the display goes on without it", self.error)
        finally:
            for f in self._files:
                with contextlib.suppress(OSError):
                    f.close()

    def close(self, timeout_s: float = 5.0) -> None:
        """Write the queued rows, fsync and close the files. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = self._closing = True
            thread = self._thread
        if thread is not None:
            self._wake.set()
            thread.join(timeout_s)
            if thread.is_alive():
                log.error(
                    "the frame log of %s did not finish writing in %g s", self.run_dir, timeout_s
                )


# ----------------------------------------------------------------------------------------------
# Quality


def _pct(values: np.ndarray, q: float) -> float:
    return round(float(np.percentile(values, q)), 3)


def frame_quality(
    frames: Mapping[str, Sequence[float] | np.ndarray],
    latency_ms: Sequence[float] | np.ndarray,
    *,
    display: str,
    budget_ms: float = LATENCY_BUDGET_MS,
) -> dict[str, Any]:
    """The ``frames`` part of a run's ``quality`` block from the frame log's columns
    (``frames``: at least ``period_ms``, ``display_t``, ``rendered``, ``render_left_ms``,
    ``render_right_ms``, ``held``) and the input-to-photon latencies (ms).

    ``missed``: display periods without a new frame: between two consecutive rendered frames
    whose predicted display times are ``k`` periods apart, ``k - 1`` periods showed no new
    frame (a late frame, a frame the runtime said not to render, a frame without a view).
    ``missed_share`` is their share of all display periods from the first rendered frame to the
    last. ``frame_rate_hz``: rendered frames per second over that span; ``display_hz``: the
    runtime's rate (the median period)."""
    period = np.asarray(frames["period_ms"], dtype=float)
    display_t = np.asarray(frames["display_t"], dtype=float)
    rendered = np.asarray(frames["rendered"], dtype=float) > 0
    n = len(display_t)
    q: dict[str, Any] = {
        "display": display,
        "frames": int(n),
        "rendered": int(rendered.sum()),
        "latency_budget_ms": float(budget_ms),
    }
    finite_period = period[np.isfinite(period) & (period > 0)]
    p_ms = float(np.median(finite_period)) if len(finite_period) else math.nan
    q["display_hz"] = round(1e3 / p_ms, 3) if math.isfinite(p_ms) else None
    shown = display_t[rendered & np.isfinite(display_t)]
    if len(shown) >= 2 and math.isfinite(p_ms):
        gaps = np.diff(shown) * 1e3
        periods = np.maximum(np.rint(gaps / p_ms), 1.0)
        missed = int((periods - 1).sum())
        span_periods = int(periods.sum())
        q["missed"] = missed
        q["missed_share"] = round(missed / (span_periods + 1), 5)
        q["longest_gap_ms"] = round(float(gaps.max()), 3)
        q["frame_rate_hz"] = round((len(shown) - 1) / float(shown[-1] - shown[0]), 3)
    else:
        q.update(missed=0, missed_share=0.0, longest_gap_ms=None, frame_rate_hz=None)
    render = (
        np.nansum(
            np.column_stack(
                [
                    np.asarray(frames["render_left_ms"], dtype=float),
                    np.asarray(frames["render_right_ms"], dtype=float),
                ]
            ),
            axis=1,
        )[rendered]
        if n
        else np.zeros(0)
    )
    if len(render):
        q["render_p50_ms"] = _pct(render, 50)
        q["render_p99_ms"] = _pct(render, 99)
    else:
        q["render_p50_ms"] = q["render_p99_ms"] = None
    held = np.asarray(frames.get("held", np.zeros(n)), dtype=float) > 0
    q["held"] = int((held & rendered).sum())
    lat = np.asarray(latency_ms, dtype=float)
    lat = lat[np.isfinite(lat)]
    q["latency_n"] = int(len(lat))
    if len(lat):
        q["latency_p50_ms"] = _pct(lat, 50)
        q["latency_p99_ms"] = _pct(lat, 99)
        q["latency_max_ms"] = round(float(lat.max()), 3)
    else:
        q["latency_p50_ms"] = q["latency_p99_ms"] = q["latency_max_ms"] = None
    return q
