"""One run on one course: the swarm, the course progress and (optionally) the run logger.

:class:`Simulation` is the tick the run loops share: the headless ``simulate`` command, the
study's paced run loop and the synthetic study all call :meth:`Simulation.tick` with the command
vector of that tick. It never sleeps and never reads devices.

A traversal ends by itself (``finished``, ``all_crashed``, ``timeout``). Free practice
(``free=True``) does not: crossing the finish plane is logged and the swarm flies on, and when
every agent has crashed the swarm is put back at the start pose (a ``respawn`` event) so the
participant keeps practising; only the experimenter ends it (:meth:`Simulation.end`, outcome
``ended``), or the safety limit ``FREE_PRACTICE_LIMIT_S``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sim.config import SimConfig
from sim.course import Course
from sim.events import Event
from sim.logger import RunLogger
from sim.progress import CourseProgress
from sim.swarm import CONNECTED, CRASHED, Swarm, SwarmState

FREE_PRACTICE_LIMIT_S = 3600.0  # free practice that nobody ends stops here (as a timeout)


@dataclass
class RunSummary:
    outcome: str
    completion_time_s: float | None
    duration_s: float
    crashes: int
    survivors: int
    connected: int
    gates_passed: int
    gates_total: int
    stars: int
    stars_total: int
    disconnections: int
    extra: dict[str, Any] = field(default_factory=dict)

    def line(self) -> str:
        ct = f"{self.completion_time_s:.2f} s" if self.completion_time_s is not None else "n/a"
        return (
            f"{self.outcome}: completion {ct}, crashes {self.crashes}, "
            f"stars {self.stars}/{self.stars_total}, gates {self.gates_passed}/{self.gates_total}, "
            f"survivors {self.survivors} ({self.connected} connected), "
            f"disconnections {self.disconnections}"
        )


class Simulation:
    """A run in progress. Call :meth:`tick` until :attr:`done`; then :meth:`close`."""

    def __init__(
        self,
        course: Course,
        config: SimConfig | None = None,
        seed: int = 0,
        logger: RunLogger | None = None,
        *,
        free: bool = False,
    ) -> None:
        self.course = course
        self.free = free
        self.respawns = 0
        self.config = config or SimConfig()
        self.seed = seed
        self.swarm = Swarm(course, self.config)
        self.state: SwarmState = self.swarm.initial_state(seed)
        self.progress = CourseProgress(course)
        self.logger = logger
        self.outcome: str | None = None
        self.finish_time: float | None = None
        self.crashes = 0
        self.disconnections = 0
        self.events: list[Event] = []  # events of the most recent tick
        self._centroid = self.state.centroid()
        start = self.state.centroid()
        self._emit(
            [Event(0.0, "start", agent=self.state.focal, x=start[0], y=start[1], z=start[2])]
        )
        self._log_sample(self.state, raw=None)

    @property
    def done(self) -> bool:
        return self.outcome is not None

    @property
    def t(self) -> float:
        return self.state.t

    def _emit(self, events: list[Event]) -> None:
        self.events = events
        if self.logger is not None and events:
            self.logger.write_events(events)

    def _log_sample(self, state: SwarmState, raw: Any) -> None:
        if self.logger is None:
            return
        self.logger.write_sample(
            state.t,
            state.u,
            state.heading_deg,
            state.focal,
            self._centroid,
            state.pos,
            state.status,
            raw if raw is not None else [float("nan")] * self.logger.n_raw,
        )

    def tick(
        self, u: np.ndarray, raw: Any = None, extra_events: list[Event] | None = None
    ) -> SwarmState:
        """Advance one tick under command ``u``; ``raw`` device values go to the ``raw_*`` columns."""
        if self.done:
            raise RuntimeError("the run has ended")
        prev = self.state
        state, events = self.swarm.step(prev, u)
        c = state.centroid()
        events += self.progress.update(prev.t, state.t, state.pos, state.status, self._centroid, c)
        if extra_events:
            events = list(extra_events) + events
        self._centroid = c
        self.state = state
        for e in events:
            if e.event == "crash":
                self.crashes += 1
            elif e.event == "disconnect":
                self.disconnections += 1
            elif e.event == "finish":
                self.finish_time = e.t
        all_crashed = state.focal < 0 and not (state.status != CRASHED).any()
        if self.free:
            if all_crashed:
                state = self._respawn(state)
                events.append(Event(state.t, "respawn", agent=state.focal))
            elif state.t >= FREE_PRACTICE_LIMIT_S - 1e-9:
                self.outcome = "timeout"
                events.append(Event(state.t, "timeout"))
        elif self.progress.finished:
            self.outcome = "finished"
        elif all_crashed:
            self.outcome = "all_crashed"
        elif state.t >= self.config.max_duration - 1e-9:
            self.outcome = "timeout"
            events.append(Event(state.t, "timeout"))
        self._emit(events)
        self._log_sample(state, raw)
        return state

    def _respawn(self, crashed: SwarmState) -> SwarmState:
        """Free practice: a fresh swarm at the start pose, the clock going on."""
        self.respawns += 1
        fresh = self.swarm.initial_state(self.seed + self.respawns)
        state = dataclasses.replace(fresh, tick=crashed.tick, t=crashed.t)
        self.progress = CourseProgress(self.course)
        self._centroid = state.centroid()
        self.state = state
        return state

    def end(self, reason: str) -> None:
        """The normal end of free practice: the experimenter ends it (outcome ``ended``)."""
        if self.done:
            return
        self._emit([Event(self.state.t, "end", detail=reason)])
        self.outcome = "ended"

    def abort(self, reason: str) -> None:
        """End the run early (experimenter abort, a fault that cannot be recovered)."""
        if self.done:
            return
        self._emit([Event(self.state.t, "abort", detail=reason)])
        self.outcome = "aborted"

    def summary(self) -> RunSummary:
        st = self.state
        return RunSummary(
            outcome=self.outcome or "running",
            completion_time_s=self.finish_time,
            duration_s=st.t,
            crashes=self.crashes,
            survivors=int((st.status != CRASHED).sum()),
            connected=int((st.status == CONNECTED).sum()),
            gates_passed=self.progress.gates_passed,
            gates_total=len(self.course.gates),
            stars=self.progress.stars_collected,
            stars_total=len(self.course.stars),
            disconnections=self.disconnections,
        )

    def close(self, **meta: Any) -> RunSummary:
        """Close the logger (if any) with the outcome and the summary; release pybullet."""
        summary = self.summary()
        if self.logger is not None and not self.logger.closed:
            self.logger.close(
                summary.outcome if summary.outcome != "running" else "interrupted",
                summary={k: v for k, v in summary.__dict__.items() if k != "extra"},
                **meta,
            )
        self.swarm.close()
        return summary
