"""One run on one course: the swarm, the course progress and the run's outcome.

:class:`Simulation` is the tick every run shares. It never sleeps, reads devices or writes
files: the run pipeline (:mod:`study.running.runs`) owns the run's logger and logs each tick's sample
and events, and the run loop (:mod:`study.running.runloop`) paces it and feeds it commands. After each
tick :attr:`Simulation.progress` is one frozen :class:`~sim.progress.RunProgress` that the loop,
the monitor and the summary all read.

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

from core.kinds import RunOutcome
from sim.config import SimConfig
from sim.course import Course
from sim.events import Event
from sim.progress import CourseProgress, RunProgress
from sim.swarm import CONNECTED, CRASHED, Swarm, SwarmState

FREE_PRACTICE_LIMIT_S = 3600.0  # free practice that nobody ends stops here (as a timeout)


@dataclass(frozen=True)
class RunSummary:
    """How a run ended, as ``meta.json``'s ``summary`` block records it."""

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

    def as_meta(self) -> dict[str, Any]:
        """The fields written to ``meta.json`` (all but ``extra``)."""
        return {k: v for k, v in dataclasses.asdict(self).items() if k != "extra"}


class Simulation:
    """A run in progress. Call :meth:`tick` until :attr:`done`; then :meth:`close`."""

    def __init__(
        self,
        course: Course,
        config: SimConfig | None = None,
        seed: int = 0,
        *,
        free: bool = False,
    ) -> None:
        self.course = course
        self.free = free
        self.config = config or SimConfig()
        self.seed = seed
        self.swarm = Swarm(course, self.config)
        self.state: SwarmState = self.swarm.initial_state(seed)
        self._course_progress = CourseProgress(course)
        self.progress: RunProgress = RunProgress.of_course(course)
        self.outcome: RunOutcome | None = None
        self.centroid = self.state.centroid()
        start = self.centroid
        # Events of the most recent tick (the start event before the first one).
        self.events: list[Event] = [
            Event(0.0, "start", agent=self.state.focal, x=start[0], y=start[1], z=start[2])
        ]

    @property
    def done(self) -> bool:
        return self.outcome is not None

    @property
    def t(self) -> float:
        return self.state.t

    def tick(self, u: np.ndarray, extra_events: list[Event] | None = None) -> SwarmState:
        """Advance one tick under command ``u``. ``extra_events`` (the run loop's ``fault`` and
        ``resume``) come first in the tick's :attr:`events` and count in :attr:`progress`."""
        if self.done:
            raise RuntimeError("the run has ended")
        prev = self.state
        state, events = self.swarm.step(prev, u)
        c = state.centroid()
        events += self._course_progress.update(
            prev.t, state.t, state.pos, state.status, self.centroid, c
        )
        if extra_events:
            events = list(extra_events) + events
        self.centroid = c
        self.state = state
        all_crashed = state.focal < 0 and not (state.status != CRASHED).any()
        if self.free:
            if all_crashed:
                state = self._respawn(state)
                events.append(Event(state.t, "respawn", agent=state.focal))
            elif state.t >= FREE_PRACTICE_LIMIT_S - 1e-9:
                self.outcome = RunOutcome.TIMEOUT
                events.append(Event(state.t, "timeout"))
        elif self._course_progress.finished:
            self.outcome = RunOutcome.FINISHED
        elif all_crashed:
            self.outcome = RunOutcome.ALL_CRASHED
        elif state.t >= self.config.max_duration - 1e-9:
            self.outcome = RunOutcome.TIMEOUT
            events.append(Event(state.t, "timeout"))
        self.events = events
        self.progress = self.progress.after(events, self._course_progress)
        return state

    def _respawn(self, crashed: SwarmState) -> SwarmState:
        """Free practice: a fresh swarm at the start pose, the clock going on."""
        fresh = self.swarm.initial_state(self.seed + self.progress.respawns + 1)
        state = dataclasses.replace(fresh, tick=crashed.tick, t=crashed.t)
        self._course_progress = CourseProgress(self.course)
        self.centroid = state.centroid()
        self.state = state
        return state

    def end(self, reason: str) -> None:
        """The normal end of free practice: the experimenter ends it (outcome ``ended``)."""
        if self.done:
            return
        self.events = [Event(self.state.t, "end", detail=reason)]
        self.outcome = RunOutcome.ENDED

    def abort(self, reason: str) -> None:
        """End the run early (experimenter abort, a fault that cannot be recovered)."""
        if self.done:
            return
        self.events = [Event(self.state.t, "abort", detail=reason)]
        self.outcome = RunOutcome.ABORTED

    def summary(self) -> RunSummary:
        st, pr = self.state, self.progress
        return RunSummary(
            outcome=self.outcome or RunOutcome.RUNNING,
            completion_time_s=pr.finish_time,
            duration_s=st.t,
            crashes=pr.crashes,
            survivors=int((st.status != CRASHED).sum()),
            connected=int((st.status == CONNECTED).sum()),
            gates_passed=pr.gates_passed,
            gates_total=pr.gates_total,
            stars=pr.stars_collected,
            stars_total=pr.stars_total,
            disconnections=pr.disconnections,
        )

    def close(self) -> RunSummary:
        """Release pybullet; the summary of how the run stands."""
        summary = self.summary()
        self.swarm.close()
        return summary
