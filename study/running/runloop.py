"""The run loop (docs/design.md section 3): input source -> mapping -> :meth:`study.running.runs.Run.step`.

Each tick reads the newest sample of the input source, maps it to the command vector and steps
the run (:class:`study.running.runs.Run`), which ticks the simulation and appends one log row. The loop is a plain object with a start-up, a step
and a shutdown that always runs (docs/design.md, "Style"); the console runs it on a worker thread.

* **Pacing.** Paced to wall-clock time with a drift-free schedule (tick ``k`` is due at
  ``t0 + k dt``; the wait is computed from that deadline each time, never accumulated), or
  free-running for synthetic runs, tests and the demo. A paced loop that falls more than
  ``max_lag_s`` behind (the machine stalled) restarts its schedule instead of racing to catch up.
* **Faults.** When the newest sample is older than ``stale_after_s`` (the source stopped
  delivering), is missing, or cannot be mapped, the delivered command has zero velocities and
  yaw rate (the spacing holds), and a ``fault`` event is logged once. ``stale_after_s`` is at
  most 90 ms, so the swarm stops within 100 ms of the last sample. When samples come back the
  mapping restarts from the delivered command (no jump) and the interval is recorded in the
  run's ``meta.json`` (``input_faults``).
* **Logs.** The delivered command goes to ``u_*``; the raw device signals and the command the
  mapping produced (before the fault gate) go to the ``raw_*`` columns: create the run logger
  with ``raw_columns=RunLoop.raw_columns(mapping)``.
* **Threads.** :meth:`RunLoop.request_stop` (or the ``threading.Event`` passed in) stops the
  loop at the next tick. :meth:`RunLoop.snapshot` returns the newest immutable
  :class:`Snapshot` from any thread without blocking the loop.
* **Timing quality.** Every run's ``meta.json`` gets a ``quality`` block: tick lateness
  p50/p99/max and the share of late ticks (paced runs), the input faults and their total length,
  and the sample rate of each input device over the run (measured on the devices' own sample
  times), flagged ``low`` below ``LOW_RATE_FRACTION`` of the device's nominal rate.
  :func:`study.records.validity.quality_flags` turns it into the flags the console, replay and report
  show.
* **Lab streaming layer.** Optional pylsl outlets (off by default, :mod:`study.recording.lsl`): every
  samples.csv row (commands, raw signals, swarm) stamped ``lsl.clock_at_t0 + t``, the input
  devices' samples and the markers (run start/stop, every event). ``meta.json`` gets the ``lsl``
  block (the clock at ``t = 0`` and at the end, the offset, the streams); a
  :class:`study.recording.lsl.StreamRecorder` (LabRecorder, :mod:`study.recording.labrecorder`) is started once the
  outlets exist and stopped before they close, and its ``xdf`` block goes into ``meta.json``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from core.config import from_table
from core.errors import ConfigError
from core.kinds import COMMAND_COLUMNS
from devices.common.sources import InputSource, Timestamped
from sim.config import command_unit
from sim.events import Event
from sim.progress import RunProgress
from sim.simulation import RunSummary
from sim.swarm import SwarmState
from study.recording.lsl import (
    LslClock,
    LslConfig,
    LslOutlets,
    MarkerOutlet,
    StreamContext,
    StreamRecorder,
    device_parts,
    lsl_clock,
    marker_text,
    run_marker,
)

if TYPE_CHECKING:
    from devices.body.mapping import Mapping
    from study.running.runs import Run

__all__ = ["LslConfig", "LslOutlets", "RunLoop", "RunLoopConfig", "Snapshot", "marker_text"]

log = logging.getLogger(__name__)

STALE_LIMIT_S = 0.09  # stale_after_s + one 10 ms tick stays within the 100 ms bar
RECENT_SNAPSHOTS = 128  # the newest snapshots kept for the display (1.28 s at 100 Hz)
_LATENESS_RING = 1 << 16
LOW_RATE_FRACTION = 0.9  # a device delivering below this share of its nominal rate is "low"


class _RateMeter:
    """Counts the distinct samples of one device and the span of their own times."""

    __slots__ = ("first_t", "last", "last_t", "n", "nominal_hz", "source")

    def __init__(self, source: InputSource[Timestamped]) -> None:
        self.source = source
        nominal = getattr(source, "nominal_hz", None)
        self.nominal_hz = float(nominal) if nominal else None
        self.last: Timestamped | None = None
        self.n = 0
        self.first_t = math.nan
        self.last_t = math.nan

    def poll(self) -> None:
        self.see(self.source.latest())

    def see(self, s: Timestamped | None) -> None:
        if s is None or s is self.last:
            return
        self.last = s
        if self.n == 0:
            self.first_t = s.t
        self.last_t = s.t
        self.n += 1

    def as_dict(self) -> dict[str, Any]:
        span = self.last_t - self.first_t if self.n > 1 else 0.0
        rate = (self.n - 1) / span if span > 0 else 0.0
        d: dict[str, Any] = {"samples": self.n, "rate_hz": round(rate, 2)}
        if self.nominal_hz:
            d["nominal_hz"] = self.nominal_hz
            d["low"] = bool(self.n > 1 and rate < LOW_RATE_FRACTION * self.nominal_hz)
        return d


@dataclass(frozen=True)
class RunLoopConfig:
    paced: bool = True  # False: free-running (as fast as possible)
    stale_after_s: float = 0.08  # a sample older than this is no sample
    max_lag_s: float = 0.25  # paced: restart the schedule when this far behind
    # paced: the last part of each wait is spent spinning. Sleep overshoots by up to ~1.5 ms on
    # a loaded machine; spinning the last 2 ms keeps the tick jitter p99 far below 1 ms at the
    # cost of about a fifth of a core (benchmarks/bench_runloop.py).
    spin_s: float = 0.002
    startup_timeout_s: float = 2.0  # paced: wait this long for a first fresh sample
    lsl: LslConfig = field(default_factory=LslConfig)

    def __post_init__(self) -> None:
        if not 0.0 < self.stale_after_s <= STALE_LIMIT_S:
            raise ConfigError(
                "runloop.stale_after_s",
                f"must be in (0, {STALE_LIMIT_S}] s so the swarm stops within 100 ms, "
                f"got {self.stale_after_s!r}",
            )
        for name in ("max_lag_s", "spin_s", "startup_timeout_s"):
            v = getattr(self, name)
            if not v >= 0:
                raise ConfigError(f"runloop.{name}", f"must be a number >= 0, got {v!r}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunLoopConfig:
        return from_table(cls, data, "runloop")


@dataclass(frozen=True)
class Snapshot:
    """The newest tick, for views on other threads. Never mutated after creation."""

    tick: int
    t: float
    state: SwarmState
    u: np.ndarray  # delivered command
    q: np.ndarray  # delivered command normalised to [0, 1]
    u_mapped: np.ndarray | None  # what the mapping produced (None during a fault)
    fault: bool
    source_age_s: float
    events: tuple[Event, ...]
    late_ticks: int
    done: bool
    progress: RunProgress  # the simulation's cumulative progress after this tick
    wall: float  # time.monotonic() when the tick's work ended
    # own time of the input sample the command came from (the newest of a body sample's parts,
    # on the loop's clock); nan when there was none (no sample, a fault)
    input_t: float = math.nan


@dataclass
class LoopStats:
    ticks: int = 0
    paced_ticks: int = 0
    faults: int = 0
    fault_ticks: int = 0
    late_ticks: int = 0  # paced ticks that started more than 1 ms after their deadline
    resyncs: int = 0  # schedule restarts after falling more than max_lag_s behind
    lateness: np.ndarray = field(default_factory=lambda: np.zeros(_LATENESS_RING))

    def lateness_values(self) -> np.ndarray:
        """Start time minus deadline of the paced ticks (s), oldest first (the last 65536)."""
        n = self.paced_ticks
        if n <= _LATENESS_RING:
            return self.lateness[:n].copy()
        k = n % _LATENESS_RING
        return np.concatenate([self.lateness[k:], self.lateness[:k]])

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "ticks": self.ticks,
            "faults": self.faults,
            "fault_ticks": self.fault_ticks,
            "late_ticks": self.late_ticks,
            "resyncs": self.resyncs,
        }
        lat = self.lateness_values()
        if len(lat):
            d["lateness_p50_ms"] = round(float(np.percentile(lat, 50)) * 1e3, 3)
            d["lateness_p99_ms"] = round(float(np.percentile(lat, 99)) * 1e3, 3)
            d["lateness_max_ms"] = round(float(lat.max()) * 1e3, 3)
        return d


class _FreeClock:
    """The free-running loop's time: advances one tick per step."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


class RunLoop:
    """Drives one open run (:class:`study.running.runs.Run`) from one input source through a mapping.

    ``clock``: where sample ages are measured; defaults to ``time.monotonic`` when paced and to
    an internal tick clock when free-running. A clock with an ``advance(dt)`` method (e.g.
    :class:`devices.twins.simulated.VirtualClock`, shared with a synthetic participant) is advanced by
    one tick per step in free-running mode.
    """

    def __init__(
        self,
        run: Run,
        source: InputSource[Timestamped],
        mapping: Mapping,
        config: RunLoopConfig | None = None,
        *,
        clock: Callable[[], float] | None = None,
        sleep: Callable[[float], None] = time.sleep,
        stop: threading.Event | None = None,
        markers: MarkerOutlet | None = None,
        recorder: StreamRecorder | None = None,
    ) -> None:
        self.sim_run = run
        self.source = source
        self.mapping = mapping
        self.config = config or RunLoopConfig()
        self.dt = run.config.dt
        if clock is None:
            clock = time.monotonic if self.config.paced else _FreeClock()
        self._clock = clock
        self._advance = None if self.config.paced else getattr(clock, "advance", None)
        self._sleep = sleep
        self.stop_event = stop or threading.Event()
        self.stats = LoopStats()
        self.fault_intervals: list[dict[str, Any]] = []
        self._faulted = False
        self._started = False
        self._fault_start: float | None = None
        self._observe = getattr(source, "observe", None)
        # The newest tick's parts; snapshot() makes the Snapshot from them when a view asks
        # (a free-running synthetic run is never asked, and builds none).
        self._tick_parts: tuple[Any, ...] | None = None
        self._snapshot: tuple[tuple[Any, ...], Snapshot] | None = None  # (parts, built from)
        # The newest snapshots for the participant's display (paced runs only: nobody watches a
        # free-running one, and keeping them costs a free run's ticks a few microseconds).
        self._recent: deque[Snapshot] | None = (
            deque(maxlen=RECENT_SNAPSHOTS) if self.config.paced else None
        )
        self._lsl: LslOutlets | None = None
        self._lsl_context = StreamContext()
        self._lsl_markers = markers  # the console's marker outlet (it outlives the run)
        self.recorder = recorder
        self._lsl_meta: dict[str, Any] = {}
        self._lsl_row0 = False  # the t = 0 row (written by Run.open) has been pushed
        n_cols = len(self.raw_columns(mapping))
        self._log_raw = run.n_raw > 0
        if run.n_raw not in (0, n_cols):
            raise ConfigError(
                "runloop.raw_columns",
                f"the run logger has {run.n_raw} raw columns; this mapping logs {n_cols}: "
                f"{', '.join(self.raw_columns(mapping))}",
            )
        self._nan_u = [math.nan] * 5
        self._nan_signals = [math.nan] * len(mapping.signal_columns)
        parts = getattr(source, "parts", None)
        named = parts() if callable(parts) else {str(getattr(source, "name", "input")): source}
        self._meters = {name: _RateMeter(src) for name, src in named.items()}
        # One device: its sample is the one the tick reads (no second latest() call).
        self._only_meter = (
            next(iter(self._meters.values()))
            if len(self._meters) == 1 and next(iter(named.values())) is source
            else None
        )
        # Free practice: a stop with a reason set here ends the run normally (outcome
        # ``ended``) instead of aborting it.
        self.end_reason: str | None = None

    @staticmethod
    def raw_columns(mapping: Mapping) -> list[str]:
        """The ``raw_*`` columns this loop logs for ``mapping`` (give them to the RunLogger)."""
        return [f"raw_{c}" for c in (*mapping.signal_columns, *COMMAND_COLUMNS)]

    # ------------------------------------------------------------------------------------------
    def snapshot(self) -> Snapshot | None:
        """The newest tick as an immutable :class:`Snapshot` (None before the first); safe
        from any thread: the loop replaces one tuple of the tick's parts per tick (one atomic
        reference) and this builds the snapshot of the tuple it read, once."""
        parts = self._tick_parts
        cached = self._snapshot
        if parts is None:
            return None
        if cached is not None and cached[0] is parts:
            return cached[1]
        state = parts[2]
        snap = Snapshot(parts[0], parts[1], state, state.u, command_unit(state.u), *parts[3:])
        self._snapshot = (parts, snap)
        return snap

    def recent(self) -> tuple[Snapshot, ...]:
        """The newest snapshots (at most ``RECENT_SNAPSHOTS``), oldest first, from any thread:
        the display interpolates between them (:mod:`sim.frames`). A free-running loop keeps
        only the newest."""
        if self._recent is None:
            snap = self.snapshot()
            return () if snap is None else (snap,)
        return tuple(self._recent)

    def request_stop(self) -> None:
        self.stop_event.set()

    def start(self) -> None:
        """Start-up: LSL outlets; the first time also the mapping's state and a first look at
        the swarm (a run stopped by ``max_ticks`` resumes where it was)."""
        if self.config.lsl.enabled and self._lsl is None:
            self._start_lsl()
        elif self.recorder is not None and not self.config.lsl.enabled:
            log.warning("a LabRecorder recording needs lsl.enabled; this run is not recorded")
            self.recorder = None
        if not self._started:
            self._started = True
            self.mapping.reset()
            if self._observe is not None:
                self._observe(self.sim_run.state)

    def shutdown(self) -> None:
        """Always runs: closes the outlets and records the input faults in the run's meta
        (a fault still open at the end is recorded with ``end`` null)."""
        lsl_fields = self._stop_lsl()
        faults = list(self.fault_intervals)
        if self._faulted:
            faults.append({"start": round(self._fault_start or 0.0, 3), "end": None})
        self.sim_run.update_meta(
            input_faults=faults, runloop=self.stats.as_dict(), quality=self.quality(), **lsl_fields
        )

    # ---- lab streaming layer ----------------------------------------------------------------
    def _start_lsl(self) -> None:
        """The run's outlets, then the recorder (which must see them before the first row)."""
        run = self.sim_run
        meta = run.logger.meta if run.logger is not None else {}
        context = StreamContext.from_meta(meta)
        self._lsl_context = context
        mapping_columns = tuple(self.mapping.signal_columns)
        self._lsl = LslOutlets(
            self.config.lsl,
            1.0 / self.dt,
            run.config.n_agents,
            context=context,
            signal_columns=mapping_columns,
            devices=device_parts(self.source, mapping_columns),
            markers=self._lsl_markers,
            clock=LslClock.measure(self._clock),
        )
        if self.recorder is not None:
            self.recorder.start(self._lsl)

    def _lsl_anchor(self, loop_t: float) -> None:
        """The schedule (re)starts: the simulation's current time is loop time ``loop_t``."""
        if self._lsl is None:
            return
        self._lsl.clock.anchor(self.sim_run.t, loop_t)
        if not self._lsl_row0 and self.sim_run.t == 0.0:
            # The row Run.open logged at t = 0, its start event and the run_start marker.
            self._lsl_row0 = True
            lsl = self._lsl
            lsl.push_marker(run_marker("run_start", self._lsl_context), 0.0)
            lsl.push_row(self.sim_run.state, None, None)  # its raw_* are empty
            lsl.push_events(self.sim_run.events)

    def _stop_lsl(self) -> dict[str, Any]:
        """Close the outlets (after the run_stop marker and the recorder's stop); the ``lsl``
        and ``xdf`` blocks of meta.json."""
        lsl = self._lsl
        if lsl is None:
            return self._lsl_meta
        self._lsl = None
        run = self.sim_run
        try:
            if lsl.clock.anchored:
                outcome = str(run.outcome) if run.outcome is not None else None
                lsl.push_marker(run_marker("run_stop", self._lsl_context, outcome=outcome), run.t)
            if self.recorder is not None:
                self.recorder.stop()
        finally:
            lsl.close()
        self._lsl_meta = {"lsl": {**lsl.describe(), "clock_at_end": lsl_clock()}}
        if self.recorder is not None:
            self._lsl_meta["xdf"] = self.recorder.describe()
        return self._lsl_meta

    def quality(self) -> dict[str, Any]:
        """The run's timing-quality block (see the module docstring)."""
        st = self.stats
        return {
            "paced": self.config.paced,
            **st.as_dict(),  # ticks, faults, late ticks, resyncs, lateness p50/p99/max
            "late_share": round(st.late_ticks / st.paced_ticks, 4) if st.paced_ticks else 0.0,
            "fault_s": round(st.fault_ticks * self.dt, 3),
            "sources": {name: m.as_dict() for name, m in self._meters.items()},
        }

    def _end_fault(self, t: float, how: str) -> None:
        self.fault_intervals.append(
            {"start": round(self._fault_start or 0.0, 3), "end": round(t, 3), "ended_by": how}
        )
        self._fault_start = None

    def step(self) -> SwarmState:
        """One tick: newest sample -> mapping (or the fault gate) -> sim -> observers."""
        run = self.sim_run
        now = self._clock()
        sample = self.source.latest()
        if self._only_meter is not None:
            self._only_meter.see(sample)
        else:
            for meter in self._meters.values():
                meter.poll()
        age = math.inf if sample is None else now - sample.t
        mapped = None
        problem = ""
        if sample is None:
            problem = "no sample yet"
        elif age > self.config.stale_after_s:
            problem = f"no sample for {age * 1000:.0f} ms"
        else:
            try:
                mapped = self.mapping.map(sample, self.dt)
            except (ValueError, TypeError) as exc:
                problem = f"unusable sample: {exc}"
            else:
                u_list = mapped.u.tolist()
                if not all(map(math.isfinite, u_list)):
                    problem, mapped = "mapping gave a non-finite command", None
        t_next = run.t + self.dt
        events: list[Event] = []
        if mapped is not None:
            u = mapped.u
            if self._faulted:
                self._faulted = False
                self._end_fault(t_next, "input restored")
                events.append(Event(t_next, "resume", detail=f"{self.source.name}: input restored"))
                log.info("%s: input restored at t=%.2f s", self.source.name, t_next)
            raw = [*mapped.signals, *u_list] if self._log_raw else None
        else:
            u = np.array([0.0, 0.0, 0.0, 0.0, run.state.rho])
            self.stats.fault_ticks += 1
            if not self._faulted:
                self._faulted = True
                self._fault_start = t_next
                self.stats.faults += 1
                detail = f"{self.source.name}: {problem}"
                events.append(Event(t_next, "fault", detail=detail))
                log.warning("input fault at t=%.2f s: %s", t_next, detail)
                # Restart the mapping's filter from the delivered command: no jump on recovery.
                self.mapping.reset(u)
            raw = None
            if self._log_raw:
                sig = list(mapped.signals) if mapped is not None else self._signals_of(sample)
                raw = [*sig, *self._nan_u]
        state = run.step(u, raw=raw, extra_events=events or None)
        if self._observe is not None and not run.done:
            self._observe(state)
        tick_events = run.events
        lsl = self._lsl
        if lsl is not None:
            if not lsl.clock.anchored:  # stepped without run(): the schedule starts now
                lsl.clock.anchor(run.t - self.dt, now)
            lsl.poll_devices()
            signals = raw[: len(raw) - 5] if raw is not None else None
            if signals is None:
                signals = list(mapped.signals) if mapped is not None else self._signals_of(sample)
            lsl.push_row(state, signals, run.progress)
            lsl.push_events(tick_events)
        self.stats.ticks += 1
        # Snapshot's fields in order, less u and q (snapshot() takes them from the state).
        self._tick_parts = (
            state.tick, state.t, state, None if mapped is None else mapped.u, self._faulted,
            age, tuple(tick_events), self.stats.late_ticks, run.done, run.progress,
            time.monotonic(),
            math.nan if mapped is None or sample is None else getattr(sample, "t_newest", sample.t),
        )  # fmt: skip
        if self._recent is not None:
            snap = self.snapshot()  # a paced run's display reads every tick
            if snap is not None:
                self._recent.append(snap)
        if self._advance is not None:
            self._advance(self.dt)
        return state

    def _signals_of(self, sample: Timestamped | None) -> list[float]:
        """Raw signals of a sample the loop did not map (stale): still worth logging."""
        if sample is None:
            return self._nan_signals
        try:
            return list(self.mapping.signals(sample))
        except (ValueError, TypeError):
            return self._nan_signals

    # ------------------------------------------------------------------------------------------
    def _wait_for_source(self) -> None:
        """Paced start-up: give a real device up to ``startup_timeout_s`` to deliver."""
        deadline = self._clock() + self.config.startup_timeout_s
        while not self.stop_event.is_set() and self._clock() < deadline:
            s = self.source.latest()
            if s is not None and self._clock() - s.t <= self.config.stale_after_s:
                return
            self._sleep(0.005)
        log.warning("%s delivered nothing fresh before the run started", self.source.name)

    def _wait_until(self, deadline: float) -> None:
        clock = self._clock
        remaining = deadline - clock() - self.config.spin_s
        if remaining > 0:
            self._sleep(remaining)
        while clock() < deadline:
            pass

    def run(self, max_ticks: int | None = None) -> RunSummary:
        """Run until the simulation is done, a stop is requested or ``max_ticks`` have run.

        A requested stop aborts the run (``aborted``, reason ``stop requested``). The run stays
        open: the caller closes it (and so its logger) afterwards.
        """
        try:
            self.start()  # inside: a recorder that fails to start still gets its shutdown
            if self.config.paced:
                self._wait_for_source()
            clock, dt, cfg, stats = self._clock, self.dt, self.config, self.stats
            t0 = clock()
            self._lsl_anchor(t0)
            k = 0  # the schedule's tick index (a resync restarts it)
            n = 0  # ticks run by this call
            run = self.sim_run
            while not run.done and not self.stop_event.is_set():
                if max_ticks is not None and n >= max_ticks:
                    break
                if cfg.paced:
                    deadline = t0 + k * dt
                    self._wait_until(deadline)
                    late = clock() - deadline
                    stats.lateness[stats.paced_ticks % _LATENESS_RING] = late
                    stats.paced_ticks += 1
                    if late > 0.001:
                        stats.late_ticks += 1
                    if late > cfg.max_lag_s:
                        stats.resyncs += 1
                        log.warning("run loop %.0f ms behind; restarting the schedule", late * 1e3)
                        t0, k = clock(), 0
                        self._lsl_anchor(t0)
                self.step()
                k += 1
                n += 1
            if self.stop_event.is_set() and not run.done:
                if self.end_reason is not None:
                    run.end(self.end_reason)
                else:
                    run.abort("stop requested")
                if self._lsl is not None:
                    self._lsl.push_events(run.events)
        finally:
            self.shutdown()
        return self.sim_run.summary()
