"""Course progress: star collection, gate-plane crossings of the centroid, the finish plane."""

from __future__ import annotations

import numpy as np

from sim.course import Course
from sim.events import Event

_STAR_WINDOW = 12.0  # m: stars of gates whose plane is farther than this from the centroid are skipped


class CourseProgress:
    """Tracks what a run has achieved on a course. Mutable; one per run."""

    def __init__(self, course: Course) -> None:
        self.course = course
        self.collected = np.zeros(len(course.stars), dtype=bool)
        self.gate_passed = np.zeros(len(course.gates), dtype=bool)
        self.gate_points: list[np.ndarray | None] = [None] * len(course.gates)
        self.finished = False
        self._centres = np.array([g.center for g in course.gates])
        self._normals = np.array([g.normal for g in course.gates])
        self._stars_of_gate = [np.flatnonzero(course.star_gate == i) for i in range(len(course.gates))]
        self._free_stars = np.flatnonzero(course.star_gate < 0)
        self._r2 = course.star_radius**2
        self._finish_p = np.asarray(course.finish_point)
        self._finish_n = np.asarray(course.finish_normal)

    @property
    def stars_collected(self) -> int:
        return int(self.collected.sum())

    @property
    def gates_passed(self) -> int:
        return int(self.gate_passed.sum())

    def _candidate_stars(self, centroid: np.ndarray) -> np.ndarray:
        if np.isnan(centroid).any():
            near = range(len(self._stars_of_gate))
        else:
            d = np.abs(np.einsum("ij,ij->i", centroid - self._centres, self._normals))
            near = np.flatnonzero(d < _STAR_WINDOW).tolist()
        parts = [self._stars_of_gate[i] for i in near]
        parts.append(self._free_stars)
        idx = np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)
        return idx[~self.collected[idx]]

    def update(
        self,
        t_prev: float,
        t: float,
        pos: np.ndarray,
        alive: np.ndarray,
        prev_c: np.ndarray,
        c: np.ndarray,
    ) -> list[Event]:
        """Events of the tick from ``t_prev`` to ``t``: stars entered by any alive agent, and
        gate and finish crossings of the centroid (time and point linearly interpolated)."""
        events: list[Event] = []
        stars = self.course.stars
        cand = self._candidate_stars(c)
        if len(cand):
            p = pos[alive]
            d = p[:, None, :] - stars[cand][None, :, :]
            inside = np.einsum("ijk,ijk->ij", d, d) < self._r2[cand][None, :]
            hit = inside.any(axis=0)
            for k in np.flatnonzero(hit).tolist():
                s = int(cand[k])
                self.collected[s] = True
                agent = int(np.flatnonzero(alive)[np.argmax(inside[:, k])])
                x, y, z = stars[s]
                g = int(self.course.star_gate[s])
                events.append(Event(t, "star", agent=agent, gate=g + 1 if g >= 0 else -1, star=s, x=x, y=y, z=z))
        if np.isnan(prev_c).any() or np.isnan(c).any():
            return events
        for i, gate in enumerate(self.course.gates):
            if self.gate_passed[i]:
                continue
            d0, d1 = gate.signed_distance(prev_c), gate.signed_distance(c)
            if d0 < 0.0 <= d1:
                a = d0 / (d0 - d1)
                x = prev_c + a * (c - prev_c)
                lat, vert = gate.in_plane_offset(x)
                pl, pz = gate.in_plane_offset(np.asarray(gate.panel_center))
                if abs(lat - pl) <= gate.panel_width / 2 and abs(vert - pz) <= gate.panel_height / 2:
                    self.gate_passed[i] = True
                    self.gate_points[i] = x
                    tc = t_prev + a * (t - t_prev)
                    events.append(Event(tc, "gate", gate=i + 1, x=x[0], y=x[1], z=x[2]))
        if not self.finished:
            f0 = float((prev_c - self._finish_p) @ self._finish_n)
            f1 = float((c - self._finish_p) @ self._finish_n)
            if f0 < 0.0 <= f1:
                a = f0 / (f0 - f1)
                x = prev_c + a * (c - prev_c)
                self.finished = True
                tc = t_prev + a * (t - t_prev)
                events.append(Event(tc, "finish", x=x[0], y=x[1], z=x[2]))
        return events
