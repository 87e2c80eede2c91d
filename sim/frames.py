"""What the participant's display shows at each frame: the swarm at the frame's display time.

The simulation ticks at 100 Hz; the headset shows 72 to 120 frames a second. Showing whichever
tick is newest would advance the swarm by one tick on some frames and two on others (at 72 Hz,
a judder of 10 against 20 ms of motion). Instead each frame shows the swarm at its own predicted
display time, interpolated between the two ticks around that time, so the motion advances by
exactly one display period per frame; the camera follows the focal agent the same way (it sits
at the interpolated position).

Display time to simulation time (:class:`DisplayClock`)
    A tick is there only once the run loop has computed it, and a frame's display time lies a
    frame or two in the future, so a frame cannot show its own display time: it shows the
    simulation at ``display_t - offset``. The offset starts one tick (plus a 2 ms margin) behind
    the newest tick of the first frame, so every later frame finds two ticks around its time.
    It never lets a frame run ahead of the newest tick (no extrapolation): when the loop is late
    the offset grows at once and the frame shows the newest tick (``held`` in the frame log).
    When more than one tick of slack has built up over the last second (after a stall) the
    offset shrinks again, by at most 2 % of the display time that passes (the swarm moves 2 %
    fast for a moment rather than jump). The shown time never runs backwards, even when a
    display's predicted times do (it holds the last frame's). In steady running it stays constant, which is what
    makes the motion even; the latency it adds (0 to one tick plus the margin) is measured by
    the input-to-photon figures like every other part of the pipeline.

Feeds
    A display (the headset's frame thread, the desktop mirror) calls a :class:`DisplayFeed`:
    :meth:`~DisplayFeed.frame_at` with the frame's predicted display time (on the console's
    clock) for the :class:`FrameInput` to draw, then :meth:`~DisplayFeed.frame_shown` with the
    frame's :class:`FrameTimes`. A plain callable returning the newest :class:`FrameInput` is a
    feed too (:func:`as_display_feed`: no interpolation, no log). :class:`RecordedFeed` is the
    feed of a run: it reads the run loop's newest ticks (:class:`Tick`), interpolates, writes
    the frame log (:mod:`sim.framelog`), follows each input sample that changed the command to
    the first frame showing it, and keeps live figures (:class:`FrameRateMeter`).

Everything here is plain Python and numpy, no OpenGL and no Qt.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from sim.framelog import (
    LATENCY_BUDGET_MS,
    FrameLog,
    FrameRow,
    LatencyRow,
    frame_quality,
)

if TYPE_CHECKING:
    from sim.swarm import SwarmState

log = logging.getLogger(__name__)

HOLD_MARGIN_S = 0.002  # the display's clock starts one tick and this much behind the newest
SLACK_WINDOW_S = 1.0  # the slack of the display's clock is judged over this much display time
CATCH_UP_RATE = 0.02  # excess delay is removed at this share of the display time passing
METER_WINDOW_S = 2.0  # the live frame rate and missed frames are counted over this window
BLEND_EPS = 1e-6  # a weight below this shows the earlier tick only


@dataclass(frozen=True)
class FrameInput:
    """One snapshot of what the FPV shows, as plain arrays (copied by the caller if shared)."""

    pos: np.ndarray  # (N, 3) m, as in sim.swarm.SwarmState
    status: np.ndarray  # (N,) 0 connected, 1 disconnected, 2 crashed (not drawn)
    focal: int  # the agent whose camera this is (not drawn); -1: keep the last camera
    heading_deg: float  # FPV heading, counter-clockwise from +x
    collected: np.ndarray  # (M,) bool, True = collected (not drawn)

    @classmethod
    def from_state(cls, state: SwarmState, collected: np.ndarray) -> FrameInput:
        """From a :class:`sim.swarm.SwarmState` and the collected-star mask."""
        return cls(
            pos=np.array(state.pos, dtype=float),
            status=np.array(state.status),
            focal=int(state.focal),
            heading_deg=float(state.heading_deg),
            collected=np.array(collected, dtype=bool),
        )


@dataclass(frozen=True)
class Tick:
    """One simulation tick as a display needs it. The arrays are never mutated (they are the
    simulation's own, shared)."""

    tick: int
    t: float  # simulation time (s)
    pos: np.ndarray  # (N, 3)
    status: np.ndarray  # (N,)
    focal: int
    heading_deg: float
    collected: np.ndarray  # (M,) bool
    u: np.ndarray  # (5,) the command delivered at this tick
    input_t: float = math.nan  # own time of the input sample the command came from (nan: none)


@dataclass(frozen=True)
class Blend:
    """Which ticks a frame shows: ``(1 - weight) * a + weight * b``."""

    tick_a: int
    tick_b: int
    weight: float
    shown_t: float  # simulation time shown
    newest_tick: int  # the newest tick available when the frame was prepared
    held: bool  # the frame shows the newest tick because the loop was late

    @property
    def shown_tick(self) -> int:
        """The newest tick the frame shows (``tick_a`` while ``tick_b``'s weight is below
        :data:`BLEND_EPS`: a rounding error does not count as showing it)."""
        return self.tick_b if self.weight > BLEND_EPS else self.tick_a


@dataclass(frozen=True)
class FrameTimes:
    """What a display reports about one frame (times on the console's clock, seconds)."""

    source: str  # "headset" or "mirror"
    display_t: float  # predicted display time
    period_s: float  # the display period (the runtime's prediction; the mirror's target)
    wait_t: float
    begin_t: float
    end_t: float
    render_ms: tuple[float, float] = (math.nan, math.nan)  # each eye's draw calls
    should_render: bool = True
    rendered: bool = True
    display_time_ns: int = -1  # the runtime's own predicted display time (-1: none)
    # where display_t comes from: "runtime" (its prediction, converted to the console's clock),
    # "estimated" (no clock conversion: one period after xrWaitFrame returned), "handed"
    # (the mirror: when the image was handed to Qt; the screen shows it at its next refresh)
    display_clock: str = "runtime"


@runtime_checkable
class DisplayFeed(Protocol):
    """What a display draws from: the frame for a display time, then the frame's times."""

    def frame_at(self, display_t: float) -> FrameInput | None: ...

    def frame_shown(self, times: FrameTimes) -> None: ...


class CallableFeed:
    """A feed around a callable returning the newest :class:`FrameInput` (or None): no
    interpolation, nothing logged (the preview before a run, the experimenter's mirror)."""

    def __init__(self, frames: Callable[[], Any]) -> None:
        self.frames = frames

    def frame_at(self, display_t: float) -> Any:
        return self.frames()

    def frame_shown(self, times: FrameTimes) -> None:
        return None


class ForwardingFeed:
    """A feed that forwards to whatever ``target()`` returns now (a feed or a callable), so
    the owner can swap what a long-lived display shows without reaching into it."""

    def __init__(self, target: Callable[[], Any]) -> None:
        self._target = target

    def frame_at(self, display_t: float) -> Any:
        t = self._target()
        if isinstance(t, DisplayFeed):
            return t.frame_at(display_t)
        return t() if callable(t) else None

    def frame_shown(self, times: FrameTimes) -> None:
        t = self._target()
        if isinstance(t, DisplayFeed):
            t.frame_shown(times)


def as_display_feed(frames: Any) -> DisplayFeed:
    """``frames`` itself when it is a :class:`DisplayFeed`, else a :class:`CallableFeed`."""
    if isinstance(frames, DisplayFeed):
        return frames
    if not callable(frames):
        raise TypeError(f"a display needs a DisplayFeed or a callable, got {frames!r}")
    return CallableFeed(frames)


# ----------------------------------------------------------------------------------------------
# Display time -> simulation time, and the interpolated frame


class DisplayClock:
    """The offset from a frame's display time to the simulation time it shows (module
    docstring). ``dt``: the tick period."""

    def __init__(
        self,
        dt: float,
        *,
        margin_s: float = HOLD_MARGIN_S,
        window_s: float = SLACK_WINDOW_S,
        catch_up: float = CATCH_UP_RATE,
    ) -> None:
        self.dt = dt
        self.margin_s = margin_s
        self.window_s = window_s
        self.catch_up = catch_up
        self.offset: float | None = None
        self._needs: deque[tuple[float, float]] = deque()  # (display_t, need), a window
        self._last_display_t: float | None = None
        self._last_shown = -math.inf

    def shown_time(self, display_t: float, newest_t: float) -> tuple[float, bool]:
        """The simulation time to show at ``display_t`` when the newest tick is at
        ``newest_t``, and whether the frame had to hold at the newest tick."""
        need = display_t - newest_t  # the offset at which this frame shows the newest tick
        held = False
        if self.offset is None:
            self.offset = need + self.dt + self.margin_s
        needs = self._needs
        needs.append((display_t, need))
        while needs and needs[0][0] < display_t - self.window_s:
            needs.popleft()
        if need > self.offset:
            self.offset = need
            held = True
        else:
            ceiling = max(n for _, n in needs) + self.dt + self.margin_s
            last = self._last_display_t
            if self.offset > ceiling and last is not None and display_t > last:
                step = self.catch_up * (display_t - last)
                self.offset = max(ceiling, self.offset - step)
        self._last_display_t = display_t
        shown = display_t - self.offset
        if shown < self._last_shown:
            # a display time earlier than the last one's (a display whose predictions jitter):
            # hold the last frame's time rather than run the swarm backwards
            shown = self._last_shown
        self._last_shown = shown
        return shown, held


def interpolate(a: Tick, b: Tick, weight: float) -> FrameInput:
    """The frame between ticks ``a`` and ``b`` (``weight`` 0: ``a``, 1: ``b``): positions and
    heading interpolated (the heading the short way round), the focal agent, the agents' states
    and the collected stars those of the nearer tick."""
    if weight <= 0.0 or a is b:
        near = a
        pos = a.pos
        heading = a.heading_deg
    elif weight >= 1.0:
        near = b
        pos = b.pos
        heading = b.heading_deg
    else:
        near = a if weight < 0.5 else b
        pos = a.pos + weight * (b.pos - a.pos)
        turn = (b.heading_deg - a.heading_deg + 180.0) % 360.0 - 180.0
        heading = a.heading_deg + weight * turn
    return FrameInput(
        pos=np.asarray(pos, dtype=float),
        status=near.status,
        focal=int(near.focal),
        heading_deg=float(heading),
        collected=near.collected,
    )


class TickBuffer:
    """The newest ticks (in order, at most ``size``) and the blend for a simulation time."""

    def __init__(self, size: int = 256) -> None:
        self.ticks: deque[Tick] = deque(maxlen=size)

    @property
    def newest(self) -> Tick | None:
        return self.ticks[-1] if self.ticks else None

    def add(self, tick: Tick) -> None:
        self.ticks.append(tick)

    def blend_at(self, t: float) -> tuple[Tick, Tick, float]:
        """The ticks around simulation time ``t`` and the weight of the later one; clamped to
        the newest tick (never extrapolated) and to the oldest kept."""
        ticks = self.ticks
        newest = ticks[-1]
        if t >= newest.t:
            return newest, newest, 0.0
        if t <= ticks[0].t:
            return ticks[0], ticks[0], 0.0
        # search from the newest end: the shown time is one or two ticks behind
        for i in range(len(ticks) - 1, 0, -1):
            a = ticks[i - 1]
            if a.t <= t:
                b = ticks[i]
                span = b.t - a.t
                w = (t - a.t) / span if span > 0 else 0.0
                return a, b, min(max(w, 0.0), 1.0)
        return ticks[0], ticks[0], 0.0  # pragma: no cover - the loop returns


# ----------------------------------------------------------------------------------------------
# Live figures


class FrameRateMeter:
    """Frames submitted over the last ``window_s`` of display time: the rate, the display
    periods without a new frame (missed), and the totals. Thread-safe."""

    def __init__(self, window_s: float = METER_WINDOW_S) -> None:
        self.window_s = window_s
        self._lock = threading.Lock()
        self._recent: deque[tuple[float, int]] = deque()  # (display_t, missed before it)
        self.frames = 0  # rendered frames, all told
        self.missed = 0  # display periods without a new frame, all told
        self.period_s = math.nan
        self._last: float | None = None

    def add(self, times: FrameTimes) -> None:
        if not times.rendered or not math.isfinite(times.display_t):
            return
        with self._lock:
            p = times.period_s
            if p > 0 and math.isfinite(p):
                self.period_s = p
            missed = 0
            last = self._last
            if last is not None and math.isfinite(self.period_s):
                missed = max(0, round((times.display_t - last) / self.period_s) - 1)
            self._last = times.display_t
            self.frames += 1
            self.missed += missed
            self._recent.append((times.display_t, missed))
            while self._recent and self._recent[0][0] < times.display_t - self.window_s:
                self._recent.popleft()

    def snapshot(self) -> LiveFrames:
        with self._lock:
            recent = list(self._recent)
            period = self.period_s
            frames, missed = self.frames, self.missed
        rate = 0.0
        if len(recent) >= 2 and recent[-1][0] > recent[0][0]:
            rate = (len(recent) - 1) / (recent[-1][0] - recent[0][0])
        return LiveFrames(
            rate_hz=rate,
            display_hz=1.0 / period if period > 0 and math.isfinite(period) else math.nan,
            missed_recent=sum(m for _, m in recent[1:]),
            recent_periods=len(recent) + sum(m for _, m in recent[1:]),
            frames=frames,
            missed=missed,
            last_display_t=recent[-1][0] if recent else math.nan,
        )


@dataclass(frozen=True)
class LiveFrames:
    """The display's figures now (:meth:`FrameRateMeter.snapshot`)."""

    rate_hz: float  # frames a second over the meter's window
    display_hz: float  # the display's own rate (nan before a frame)
    missed_recent: int  # display periods without a new frame in the window
    recent_periods: int  # display periods in the window
    frames: int  # rendered frames so far
    missed: int  # display periods without a new frame so far
    last_display_t: float

    @property
    def missed_share_recent(self) -> float:
        return self.missed_recent / self.recent_periods if self.recent_periods else 0.0

    @property
    def missed_share(self) -> float:
        periods = self.frames + self.missed
        return self.missed / periods if periods else 0.0


# ----------------------------------------------------------------------------------------------
# The feed of a run


@dataclass
class _Record:
    """What a :class:`RecordedFeed` keeps of its frames for the quality block."""

    period_ms: list[float] = field(default_factory=list)
    display_t: list[float] = field(default_factory=list)
    rendered: list[bool] = field(default_factory=list)
    render_left_ms: list[float] = field(default_factory=list)
    render_right_ms: list[float] = field(default_factory=list)
    held: list[bool] = field(default_factory=list)
    latency_ms: list[float] = field(default_factory=list)


class RecordedFeed:
    """The display feed of one run (module docstring): frames interpolated at their display
    time from the run loop's ticks, every frame logged in ``run_dir`` (:class:`FrameLog`).

    ``ticks(after)`` returns the ticks newer than tick number ``after`` that the run loop still
    holds, oldest first; a gap (the display did not look for longer than the loop keeps) is
    counted in ``ticks_unseen`` and its input changes are lost to the latency figures. ``dt``:
    the tick period. One display calls :meth:`frame_at` / :meth:`frame_shown` from its thread;
    :meth:`close` (any thread) ends the log and returns the ``frames`` quality block."""

    def __init__(
        self,
        ticks: Callable[[int], Sequence[Tick]],
        run_dir: Path | str,
        dt: float,
        *,
        budget_ms: float = LATENCY_BUDGET_MS,
        clock: DisplayClock | None = None,
    ) -> None:
        self._ticks = ticks
        self.log = FrameLog(run_dir)
        self.dt = dt
        self.budget_ms = budget_ms
        self.clock = clock or DisplayClock(dt)
        self.buffer = TickBuffer()
        self.meter = FrameRateMeter()
        self.ticks_unseen = 0
        self.source: str | None = None
        self._lock = threading.Lock()
        self._closed = False
        self._frame = 0
        self._blend: Blend | None = None  # of the frame being drawn
        self._pending: deque[tuple[int, float]] = deque()  # (tick, input_t) not yet shown
        self._record = _Record()
        self._last_frame: FrameInput | None = None
        self._last_key: tuple[int, int, float] | None = None
        self._clocks: set[str] = set()

    # -- the display's thread ------------------------------------------------------------------
    def _pull(self) -> None:
        newest = self.buffer.newest
        after = newest.tick if newest is not None else -1
        for tick in self._ticks(after):
            prev = self.buffer.newest
            # The ticks already there at the first look were not waiting for this display:
            # input changes count from the ticks computed after it.
            if prev is not None and newest is not None:
                if tick.tick <= prev.tick:
                    continue
                if tick.tick > prev.tick + 1:
                    self.ticks_unseen += tick.tick - prev.tick - 1
                elif (
                    math.isfinite(tick.input_t)
                    and tick.input_t != prev.input_t
                    and not np.array_equal(tick.u, prev.u)
                ):
                    self._pending.append((tick.tick, tick.input_t))
            self.buffer.add(tick)

    def frame_at(self, display_t: float) -> FrameInput | None:
        """The swarm at ``display_t`` (None before the first tick)."""
        with self._lock:
            self._pull()
            newest = self.buffer.newest
            if newest is None:
                self._blend = None
                return None
            shown_t, held = self.clock.shown_time(display_t, newest.t)
            a, b, w = self.buffer.blend_at(shown_t)
            self._blend = Blend(a.tick, b.tick, w, a.t + w * (b.t - a.t), newest.tick, held)
            key = (a.tick, b.tick, w)
            if key != self._last_key or self._last_frame is None:
                self._last_frame = interpolate(a, b, w)
                self._last_key = key
            return self._last_frame

    def frame_shown(self, times: FrameTimes) -> None:
        """Log the frame just submitted (the blend of the last :meth:`frame_at` when it was
        rendered) and the input samples it is the first to show."""
        self.meter.add(times)
        with self._lock:
            if self._closed:
                return
            if self.source is None:
                self.source = times.source
            self._clocks.add(times.display_clock)
            blend = self._blend if times.rendered else None
            self._blend = None
            frame = self._frame
            self._frame += 1
            left, right = times.render_ms
            row = FrameRow(
                frame=frame,
                display_time_ns=times.display_time_ns,
                period_ms=times.period_s * 1e3,
                display_t=times.display_t,
                wait_t=times.wait_t,
                begin_t=times.begin_t,
                end_t=times.end_t,
                render_left_ms=left,
                render_right_ms=right,
                should_render=times.should_render,
                rendered=times.rendered,
            )
            if blend is not None:
                row = dataclasses.replace(
                    row,
                    tick_a=blend.tick_a,
                    tick_b=blend.tick_b,
                    blend=blend.weight,
                    shown_tick=blend.shown_tick,
                    shown_t=blend.shown_t,
                    newest_tick=blend.newest_tick,
                    held=blend.held,
                )
            self.log.frame(row)
            rec = self._record
            rec.period_ms.append(row.period_ms)
            rec.display_t.append(row.display_t)
            rec.rendered.append(row.rendered)
            rec.render_left_ms.append(left)
            rec.render_right_ms.append(right)
            rec.held.append(row.held)
            if blend is None:
                return
            pending = self._pending
            while pending and pending[0][0] <= blend.shown_tick:
                tick, input_t = pending.popleft()
                lat = LatencyRow(tick, input_t, frame, times.display_t)
                self.log.latency(lat)
                rec.latency_ms.append(lat.latency_ms)

    # -- any thread ----------------------------------------------------------------------------
    def live(self) -> LiveFrames:
        return self.meter.snapshot()

    def close(self) -> dict[str, Any] | None:
        """End the log (idempotent); the ``frames`` quality block, None when no frame was
        logged (no display showed this run). The feed keeps answering :meth:`frame_at`."""
        with self._lock:
            if self._closed:
                return None
            self._closed = True
            rec = self._record
            source = self.source
        self.log.close()
        if source is None:
            return None
        q = frame_quality(
            {
                "period_ms": rec.period_ms,
                "display_t": rec.display_t,
                "rendered": rec.rendered,
                "render_left_ms": rec.render_left_ms,
                "render_right_ms": rec.render_right_ms,
                "held": rec.held,
            },
            rec.latency_ms,
            display=source,
            budget_ms=self.budget_ms,
        )
        q["display_clock"] = ", ".join(sorted(self._clocks))
        q["ticks_unseen"] = self.ticks_unseen
        q["inputs_not_shown"] = len(self._pending)
        if self.log.error is not None:
            q["log_error"] = self.log.error
        return q
