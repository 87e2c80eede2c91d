"""Synthetic pilot: flies any course from its geometry, producing the command vector u_t.

The pilot knows the gates (centres, normals, openings) and the finish plane, never a hard-coded
path. From them it builds a 3-D guide path: the start, for every gate an approach point on the
gate's axis in front of it, the opening centre and an exit point behind it, the intersection of
consecutive gate axes where the course turns (the corner), and the finish. Every tick it

* follows the guide path with the centroid of the connected swarm (pure pursuit: it aims at the
  point a look-ahead distance further along the path than the centroid's projection);
* turns the FPV heading towards the direction of the path at that point (yaw-rate command);
* sets the spacing so that the swarm fits the next opening, shrinking before the gate and
  opening up again after it;
* converts the wanted world velocity into the focal frame (forward, lateral) and world vertical.

Optional human-like imperfections: Gaussian command noise (``noise``, as a fraction of each
command's range) and a reaction lag (``lag_s``: the command acts on what the pilot saw that long
ago). Seeded, so a synthetic run is reproducible.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from sim.config import (
    COMMAND_LOWER,
    COMMAND_UPPER,
    RHO_MAX,
    RHO_MIN,
    V_MAX,
    YAW_RATE_MAX,
)
from sim.course import Course, Gate, turn_corner
from sim.jit import jit
from sim.swarm import SwarmState

# How wide 15 agents spread, per metre of target spacing (measured in open space; see
# tests/test_pilot.py). The pilot sizes the spacing with it.
SPREAD_PER_RHO = 2.2


@dataclass(frozen=True)
class PilotSettings:
    cruise_speed: float = 6.0  # m/s along the path in the open
    gate_speed: float = 4.0  # m/s when passing a gate
    corner_speed: float = 3.5  # m/s through a turn
    lookahead: float = 5.0  # m, pure-pursuit look-ahead
    approach: float = 8.0  # m in front of a gate where the swarm is lined up
    exit: float = 3.0  # m behind a gate
    clearance: float = 1.0  # m kept between the swarm's edge and the opening's edge
    cruise_rho: float = 3.0  # m, spacing between gates
    shrink_distance: float = 16.0  # m before a gate at which the spacing starts to shrink
    yaw_gain: float = 2.0  # deg/s of yaw rate per degree of heading error
    z_gain: float = 1.2  # 1/s, vertical tracking
    cross_gain: float = 0.8  # 1/s, lateral tracking of the path
    # Where the pilot aims in each gate: (horizontal, vertical) offsets in m of the aim point
    # from the opening centre, in the gate plane (Gate.in_plane_offset's axes), one pair per
    # gate in course order; empty: every gate at its centre. A person's gate precision
    # (devices.twins.operators.OperatorModel.gate_aim_sd_m).
    gate_offsets: tuple[tuple[float, float], ...] = ()
    # Metres earlier than ``exit + 1`` past a gate at which the spacing opens up again: a
    # formation reopened before its tail has left the opening spreads into the frame.
    reopen_early: float = 0.0
    # Fraction of the shrink before a gate done as one step where the shrink starts (0: the
    # linear ramp alone). The target spacing then falls faster than the agents close up, and
    # the interaction radius, which follows the target, drops links: disconnections.
    shrink_snap: float = 0.0


def _gate_rho(width: float, height: float, s: PilotSettings, n_agents: int) -> float:
    spread = SPREAD_PER_RHO * (n_agents / 15.0) ** (1 / 3)
    free = min(width, height) - 2.0 * s.clearance
    return float(min(max(free / spread, RHO_MIN), RHO_MAX))


_NOISE_SCALE = np.array([V_MAX, V_MAX, V_MAX, YAW_RATE_MAX, (RHO_MAX - RHO_MIN) / 2])


@jit
def _locate(cum: np.ndarray, seg_len: np.ndarray, s: float) -> tuple[int, float]:
    """Segment index and fraction of arc length ``s`` (clamped to the path)."""
    s = min(max(s, 0.0), cum[-1])
    k = int(np.searchsorted(cum, s, side="right")) - 1
    k = min(max(k, 0), seg_len.shape[0] - 1)
    return k, (s - cum[k]) / seg_len[k]


@jit
def _wanted_rho(s: float, gate_s: np.ndarray, gate_rho: np.ndarray, prm: np.ndarray) -> float:
    cruise, shrink, exit_, reopen_early, snap = prm[4], prm[5], prm[6], prm[7], prm[8]
    rho = cruise
    for i in range(gate_s.shape[0]):
        ahead = gate_s[i] - s
        if -exit_ - 1.0 + reopen_early <= ahead <= shrink:
            # Full shrink from half the shrink distance on; linear before that (a step of
            # ``snap`` of it where the shrink starts).
            w = min(max((shrink - ahead) / (shrink / 2.0), snap, 0.0), 1.0)
            rho = min(rho, cruise + w * (gate_rho[i] - cruise))
    return min(max(rho, RHO_MIN), RHO_MAX)


@jit
def _guide(
    c: np.ndarray,
    heading_deg: float,
    progress: float,
    path: np.ndarray,
    seg: np.ndarray,
    seg_len: np.ndarray,
    cum: np.ndarray,
    inv_len2: np.ndarray,
    dirs: np.ndarray,
    speed: np.ndarray,
    gate_s: np.ndarray,
    gate_rho: np.ndarray,
    prm: np.ndarray,
) -> tuple[np.ndarray, float]:
    """One pure-pursuit step; returns the command and the new progress along the path."""
    lookahead, cross_gain, z_gain, yaw_gain = prm[0], prm[1], prm[2], prm[3]
    # Project the centroid on the path within a window around the progress so far, so that a
    # path passing near itself (as at a corner) is never short-cut.
    lo = max(0, int(np.searchsorted(cum, progress - 2.0)) - 1)
    hi = min(seg.shape[0], int(np.searchsorted(cum, progress + 40.0)) + 1)
    best_d, best_s = np.inf, progress
    for k in range(lo, hi):
        a = 0.0
        for j in range(3):
            a += (c[j] - path[k, j]) * seg[k, j]
        a = min(max(a * inv_len2[k], 0.0), 1.0)
        d2 = 0.0
        for j in range(3):
            e = c[j] - (path[k, j] + a * seg[k, j])
            d2 += e * e
        if d2 < best_d:
            best_d, best_s = d2, cum[k] + a * seg_len[k]
    progress = max(best_s, progress - 2.0)
    kt, at = _locate(cum, seg_len, progress + lookahead)
    kh, ah = _locate(cum, seg_len, progress)
    v = min(speed[kh + 1], speed[kt + 1])
    tx = path[kt, 0] + at * seg[kt, 0] - c[0]
    ty = path[kt, 1] + at * seg[kt, 1] - c[1]
    tz = path[kt, 2] + at * seg[kt, 2] - c[2]
    dist = math.sqrt(tx * tx + ty * ty)
    if dist > 1e-6:
        vx, vy = tx / dist * v, ty / dist * v
    else:
        vx, vy = dirs[kh, 0] * v, dirs[kh, 1] * v
    # Cross-track correction towards the path, so the swarm lines up before a gate.
    hx = path[kh, 0] + ah * seg[kh, 0] - c[0]
    hy = path[kh, 1] + ah * seg[kh, 1] - c[1]
    hz = path[kh, 2] + ah * seg[kh, 2] - c[2]
    along = hx * dirs[kh, 0] + hy * dirs[kh, 1] + hz * dirs[kh, 2]
    vx += cross_gain * (hx - along * dirs[kh, 0])
    vy += cross_gain * (hy - along * dirs[kh, 1])
    vz = z_gain * tz
    # Heading towards the path direction at the look-ahead point.
    want = math.degrees(math.atan2(dirs[kt, 1], dirs[kt, 0]))
    err = (heading_deg - want + 180.0) % 360.0 - 180.0
    yaw = min(max(yaw_gain * err, -YAW_RATE_MAX), YAW_RATE_MAX)
    h = math.radians(heading_deg)
    fx, fy = math.cos(h), math.sin(h)
    u = np.empty(5)
    u[0] = min(max(vx * fx + vy * fy, -V_MAX), V_MAX)
    u[1] = min(max(vx * fy - vy * fx, -V_MAX), V_MAX)
    u[2] = min(max(vz, -V_MAX), V_MAX)
    u[3] = yaw
    u[4] = _wanted_rho(progress, gate_s, gate_rho, prm)
    return u, progress


class AutoPilot:
    """Pure-pursuit autopilot; ``command(state)`` returns u = [fwd, lat, vert, yaw, rho]."""

    def __init__(
        self,
        course: Course,
        seed: int = 0,
        noise: float = 0.0,
        lag_s: float = 0.0,
        settings: PilotSettings | None = None,
        n_agents: int = 15,
        dt: float = 0.01,
    ) -> None:
        self.course = course
        self.settings = settings or PilotSettings()
        self.noise = float(noise)
        self.lag_ticks = max(0, round(lag_s / dt))
        self.dt = dt
        self.n_agents = n_agents
        self.seed = seed
        self._build_path()
        self.reset()

    # ------------------------------------------------------------------------------------------
    def _build_path(self) -> None:
        s = self.settings
        c = self.course
        if s.gate_offsets and len(s.gate_offsets) != len(c.gates):
            raise ValueError(
                f"gate_offsets: {len(s.gate_offsets)} pairs for a course of {len(c.gates)} gates"
            )
        pts: list[np.ndarray] = [np.asarray(c.start_position, float)]
        speed: list[float] = [s.cruise_speed]
        gate_of: list[int] = [-1]  # the gate a path vertex belongs to
        prev: Gate | None = None
        for g in c.gates:
            centre = np.asarray(g.center, float)
            if s.gate_offsets:
                dh, dv = s.gate_offsets[g.index]
                centre = centre + np.asarray(g.lateral, float) * dh + np.array([0.0, 0.0, dv])
            n = np.asarray(g.normal, float)
            if prev is not None:
                corner = turn_corner(prev, g)
                if corner is not None:
                    pts.append(corner)
                    speed.append(s.corner_speed)
                    gate_of.append(-1)
            for p, v in (
                (centre - n * s.approach, s.gate_speed),
                (centre, s.gate_speed),
                (centre + n * s.exit, s.gate_speed),
            ):
                pts.append(p)
                speed.append(v)
                gate_of.append(g.index)
            prev = g
        fn = np.asarray(c.finish_normal, float)
        last = pts[-1]
        beyond = float((np.asarray(c.finish_point) - last) @ fn) + 6.0
        pts.append(last + fn * max(beyond, 6.0))
        speed.append(s.cruise_speed)
        gate_of.append(-1)
        self.path = np.array(pts)
        self.path_speed = np.array(speed)
        self.path_gate = np.array(gate_of)
        seg = np.diff(self.path, axis=0)
        self._seg = seg
        self._seg_len = np.linalg.norm(seg, axis=1)
        self._cum = np.concatenate([[0.0], np.cumsum(self._seg_len)])
        self._inv_len2 = 1.0 / self._seg_len**2
        self._dir = seg / self._seg_len[:, None]
        self._gate_rho = np.array([_gate_rho(g.width, g.height, s, self.n_agents) for g in c.gates])
        self._gate_s = np.array(
            [float(self._cum[np.flatnonzero(self.path_gate == g.index)[1]]) for g in c.gates]
        )
        self._params = np.array(
            [s.lookahead, s.cross_gain, s.z_gain, s.yaw_gain, s.cruise_rho, s.shrink_distance,
             s.exit, s.reopen_early, s.shrink_snap],
            dtype=float,
        )  # fmt: skip

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._progress = 0.0  # arc length of the centroid's projection on the path
        self._history: deque[np.ndarray] = deque(maxlen=self.lag_ticks + 1)

    # ------------------------------------------------------------------------------------------
    def point_at(self, s: float) -> tuple[np.ndarray, np.ndarray, float]:
        """Path point, unit direction and speed at arc length ``s``."""
        k, a = _locate(self._cum, self._seg_len, s)
        return self.path[k] + a * self._seg[k], self._dir[k], float(self.path_speed[k + 1])

    def gate_distance(self) -> float:
        """Arc length from the swarm's progress to the nearest gate, ahead or behind (m)."""
        if not len(self._gate_s):
            return math.inf
        return float(np.min(np.abs(self._gate_s - self._progress)))

    def wanted_rho(self, s: float) -> float:
        """Spacing for arc length ``s``: shrink towards each gate's fit, reopen after it."""
        return _wanted_rho(s, self._gate_s, self._gate_rho, self._params)

    def ideal_command(self, state: SwarmState) -> np.ndarray:
        """The noise- and lag-free command for ``state``."""
        c = state.centroid()
        if np.isnan(c).any():
            return np.array([0.0, 0.0, 0.0, 0.0, state.rho])
        u, self._progress = _guide(
            c, state.heading_deg, self._progress, self.path, self._seg, self._seg_len,
            self._cum, self._inv_len2, self._dir, self.path_speed, self._gate_s,
            self._gate_rho, self._params,
        )  # fmt: skip
        return u

    def command(self, state: SwarmState | None) -> np.ndarray:
        """The command for this tick, with lag and noise applied; with no swarm to fly
        (``None``: a simulated participant stepped between runs) it holds still."""
        if state is None:
            return np.array([0.0, 0.0, 0.0, 0.0, self.settings.cruise_rho])
        self._history.append(self.ideal_command(state))
        u = self._history[0].copy()
        if self.noise > 0:
            u += self._rng.normal(0.0, self.noise, 5) * _NOISE_SCALE
            np.clip(u, COMMAND_LOWER, COMMAND_UPPER, out=u)
        return u

    @property
    def path_length(self) -> float:
        return float(self._cum[-1])
