"""Course progress: star collection, gate-plane crossings of the centroid, the finish plane.

:class:`CourseProgress` is the simulation's own mutable tracker. :class:`RunProgress` is what
everyone else reads: one frozen value that the simulation publishes after every tick and
replaces only when something changed, so the run loop, the monitor, the run summary and a
replay all read the same fields under the same names.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from sim.course import Course
from sim.events import Event
from sim.flocking import course_events


def _no_stars() -> np.ndarray:
    a = np.zeros(0, dtype=bool)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class RunProgress:
    """What a run has achieved so far (cumulative). Never mutated: a changed run publishes a new
    value, and an unchanged one shares the old (readers on other threads need no lock)."""

    gates_passed: int = 0
    gates_total: int = 0
    stars_collected: int = 0
    stars_total: int = 0
    crashes: int = 0
    disconnections: int = 0
    faults: int = 0  # input faults (the run loop's ``fault`` events)
    respawns: int = 0  # free practice: swarms put back at the start
    finish_time: float | None = None  # when the centroid crossed the finish plane
    collected: np.ndarray = field(default_factory=_no_stars)  # (n_stars,) read-only mask

    @classmethod
    def of_course(cls, course: Course) -> RunProgress:
        mask = np.zeros(len(course.stars), dtype=bool)
        mask.setflags(write=False)
        return cls(gates_total=len(course.gates), stars_total=len(course.stars), collected=mask)

    def after(self, events: list[Event], course: CourseProgress | None = None) -> RunProgress:
        """The progress after a tick's ``events`` (``self`` itself when none counts); the star
        mask and gate count come from the simulation's tracker ``course``."""
        counts = {"crash": 0, "disconnect": 0, "fault": 0, "respawn": 0}
        finish = self.finish_time
        changed = False
        for e in events:
            if e.event in counts:
                counts[e.event] += 1
                changed = True
            elif e.event == "finish":
                finish = e.t
                changed = True
            elif e.event in ("star", "gate"):
                changed = True
        if not changed:
            return self
        collected, gates, stars = self.collected, self.gates_passed, self.stars_collected
        if course is not None:
            gates, stars = course.gates_passed, course.stars_collected
            if stars != self.stars_collected:
                collected = course.collected.copy()
                collected.setflags(write=False)
        return dataclasses.replace(
            self,
            gates_passed=gates,
            stars_collected=stars,
            crashes=self.crashes + counts["crash"],
            disconnections=self.disconnections + counts["disconnect"],
            faults=self.faults + counts["fault"],
            respawns=self.respawns + counts["respawn"],
            finish_time=finish,
            collected=collected,
        )


class CourseProgress:
    """Tracks what a run has achieved on a course. Mutable; one per run."""

    def __init__(self, course: Course) -> None:
        self.course = course
        self.collected = np.zeros(len(course.stars), dtype=bool)
        self.gate_passed = np.zeros(len(course.gates), dtype=bool)
        self.gate_points: list[np.ndarray | None] = [None] * len(course.gates)
        self.finished = False
        # The gate planes, then the finish plane as the last row.
        n_gates = len(course.gates)
        self._centres = np.array([*(g.center for g in course.gates), course.finish_point], float)
        self._normals = np.array([*(g.normal for g in course.gates), course.finish_normal], float)
        self._done = np.zeros(n_gates + 1, dtype=bool)  # gates passed, finish crossed
        self._r2 = np.ascontiguousarray(course.star_radius**2)
        self._stars = np.ascontiguousarray(course.stars)

    @property
    def stars_collected(self) -> int:
        return int(self.collected.sum())

    @property
    def gates_passed(self) -> int:
        return int(self.gate_passed.sum())

    def update(
        self,
        t_prev: float,
        t: float,
        pos: np.ndarray,
        status: np.ndarray,
        prev_c: np.ndarray,
        c: np.ndarray,
    ) -> list[Event]:
        """Events of the tick from ``t_prev`` to ``t``: stars entered by any alive agent, and
        gate and finish crossings of the centroid (time and point linearly interpolated)."""
        stars, agents, planes, fracs = course_events(
            pos, status, self._stars, self._r2, self.collected, prev_c, c, self._centres,
            self._normals, self._done,
        )  # fmt: skip
        if not (len(stars) or len(planes)):
            return []
        events: list[Event] = []
        for s, agent in zip(stars.tolist(), agents.tolist(), strict=True):
            self.collected[s] = True
            x, y, z = self._stars[s]
            g = int(self.course.star_gate[s])
            events.append(
                Event(t, "star", agent=agent, gate=g + 1 if g >= 0 else -1, star=s, x=x, y=y, z=z)
            )
        n_gates = len(self.course.gates)
        for i, a in zip(planes.tolist(), fracs.tolist(), strict=True):
            x = prev_c + a * (c - prev_c)
            tc = t_prev + a * (t - t_prev)
            if i == n_gates:
                self._done[i] = self.finished = True
                events.append(Event(tc, "finish", x=x[0], y=x[1], z=x[2]))
                continue
            gate = self.course.gates[i]
            lat, vert = gate.in_plane_offset(x)
            pl, pz = gate.in_plane_offset(np.asarray(gate.panel_center))
            if abs(lat - pl) <= gate.panel_width / 2 and abs(vert - pz) <= gate.panel_height / 2:
                self._done[i] = self.gate_passed[i] = True
                self.gate_points[i] = x
                events.append(Event(tc, "gate", gate=i + 1, x=x[0], y=x[1], z=x[2]))
        return events
