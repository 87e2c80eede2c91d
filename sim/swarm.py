"""Swarm state and its step: command -> flocking -> double integrator -> crashes -> graph -> focal.

The state is a typed, immutable snapshot; :meth:`Swarm.step` maps ``(state, u)`` to a new state
plus the events of that tick, so the same seed, course and inputs give the same trajectory.

Command vector ``u = [v_fwd, v_lat, v_vert, yaw_rate, rho*]`` (DESIGN.md section 4): forward and
lateral velocity in the focal frame (the horizontal FPV heading), vertical velocity in the world
frame, FPV yaw rate in deg/s (positive turns the view to the right, i.e. clockwise seen from
above, so the heading, counter-clockwise from +x, decreases) and the target spacing in m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from sim import flocking
from sim.config import RHO_MAX, RHO_MIN, V_MAX, YAW_RATE_MAX, SimConfig
from sim.course import Course
from sim.events import Event
from sim.world import BulletWorld, ObstacleContacts

CONNECTED, DISCONNECTED, CRASHED = 0, 1, 2
_DENSE_LIMIT = 64  # up to this many agents, all pairs; beyond, a k-d tree finds neighbours


def clip_command(u: np.ndarray) -> np.ndarray:
    """Clip a command vector to the limits of the shared command space."""
    u = np.asarray(u, dtype=float)
    if u.shape != (5,):
        raise ValueError(f"command vector must have 5 components, got shape {u.shape}")
    if not np.all(np.isfinite(u)):
        raise ValueError(f"command vector must be finite, got {u.tolist()}")
    return np.array(
        [
            min(max(u[0], -V_MAX), V_MAX),
            min(max(u[1], -V_MAX), V_MAX),
            min(max(u[2], -V_MAX), V_MAX),
            min(max(u[3], -YAW_RATE_MAX), YAW_RATE_MAX),
            min(max(u[4], RHO_MIN), RHO_MAX),
        ]
    )


def heading_vectors(heading_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit forward and right vectors of a horizontal heading."""
    h = math.radians(heading_deg)
    c, s = math.cos(h), math.sin(h)
    return np.array([c, s, 0.0]), np.array([s, -c, 0.0])


def wrap_deg(a: float) -> float:
    """Wrap an angle to [-180, 180)."""
    return (a + 180.0) % 360.0 - 180.0


@dataclass(frozen=True)
class SwarmState:
    """One tick of the swarm. Arrays are owned by the state and never mutated after creation."""

    tick: int
    t: float
    pos: np.ndarray  # (N, 3) m
    vel: np.ndarray  # (N, 3) m/s
    status: np.ndarray  # (N,) int8: 0 connected, 1 disconnected, 2 crashed
    heading_deg: float  # FPV heading, counter-clockwise from +x
    rho: float  # applied target spacing (m)
    focal: int  # index of the focal agent (-1 when no agent is connected)
    behind_ticks: np.ndarray  # (N,) ticks each agent has stayed >= margin behind the focal agent
    u: np.ndarray  # (5,) command delivered this tick
    obstacles: ObstacleContacts  # obstacle surfaces within range of each agent at ``pos``

    @property
    def n(self) -> int:
        return len(self.pos)

    @property
    def alive(self) -> np.ndarray:
        return self.status != CRASHED

    @property
    def connected(self) -> np.ndarray:
        return self.status == CONNECTED

    def centroid(self) -> np.ndarray:
        """Centroid of the connected swarm (NaN when no agent is connected)."""
        m = self.connected
        if not m.any():
            return np.full(3, np.nan)
        return self.pos[m].mean(axis=0)

    @property
    def forward(self) -> np.ndarray:
        return heading_vectors(self.heading_deg)[0]


@dataclass
class StepTimings:
    """Accumulated wall time of the parts of a step (filled only when profiling)."""

    controller: float = 0.0
    obstacles: float = 0.0
    graph: float = 0.0
    ticks: int = 0


class Swarm:
    """The swarm dynamics for one course: owns the pybullet world and the step function."""

    def __init__(self, course: Course, config: SimConfig) -> None:
        self.course = course
        self.config = config
        self.world = BulletWorld(course, config.n_agents, config.flocking.beta_range)
        n = config.n_agents
        self._dense = n <= _DENSE_LIMIT
        if self._dense:
            self._pi, self._pj = (a.astype(np.int64) for a in np.triu_indices(n, 1))
        self._hold_ticks = max(1, round(config.focal_hold / config.dt))
        self.timings: StepTimings | None = None

    def close(self) -> None:
        self.world.close()

    # ------------------------------------------------------------------------------------------
    def initial_state(self, seed: int) -> SwarmState:
        """Agents on a jittered lattice behind the start position, facing the start heading."""
        cfg = self.config
        rng = np.random.default_rng(seed)
        n = cfg.n_agents
        side = math.ceil(n ** (1 / 3))
        layer = side * side
        idx = np.arange(n)
        grid = np.column_stack([idx // layer, (idx % layer) // side, idx % side]).astype(float)
        grid -= grid.mean(axis=0)
        # Spread the lattice a little less than the target spacing so the swarm settles outwards.
        local = grid * cfg.start_spacing * 0.9
        local += rng.normal(0.0, cfg.start_jitter, size=local.shape)
        fwd, right = heading_vectors(cfg_heading := self.course.start_heading_deg)
        up = np.array([0.0, 0.0, 1.0])
        pos = (
            np.asarray(self.course.start_position)
            + local[:, 0:1] * fwd
            + local[:, 1:2] * right
            + local[:, 2:3] * up
        )
        status = np.zeros(n, dtype=np.int8)
        state = SwarmState(
            tick=0,
            t=0.0,
            pos=pos,
            vel=np.zeros((n, 3)),
            status=status,
            heading_deg=wrap_deg(cfg_heading),
            rho=cfg.start_spacing,
            focal=-1,
            behind_ticks=np.zeros(n, dtype=np.int64),
            u=np.array([0.0, 0.0, 0.0, 0.0, cfg.start_spacing]),
            obstacles=self.world.query(pos, status != CRASHED),
        )
        pairs = self._neighbour_pairs(pos, status != CRASHED, state.rho)[:2]
        status, _ = self._classify(pos, status, pairs, state.rho, -1)
        focal = self._rearmost(pos, status == CONNECTED, fwd)
        return replace(state, status=status, focal=focal)

    # ------------------------------------------------------------------------------------------
    def _neighbour_pairs(
        self, pos: np.ndarray, alive: np.ndarray, rho: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Undirected pairs (i < j) of alive agents closer than R_t, with diff and squared dist."""
        radius = flocking.interaction_radius(rho)
        if self._dense:
            pi, pj = self._pi, self._pj
            diff = pos[pj] - pos[pi]
            dist2 = np.einsum("ij,ij->i", diff, diff)
            keep = (dist2 < radius * radius) & alive[pi] & alive[pj]
            return pi[keep], pj[keep], diff[keep], dist2[keep]
        idx = np.flatnonzero(alive)
        if len(idx) < 2:
            z = np.zeros(0, dtype=np.int64)
            return z, z, np.zeros((0, 3)), np.zeros(0)
        pairs = cKDTree(pos[idx]).query_pairs(radius, output_type="ndarray")
        pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
        pi, pj = idx[pairs[:, 0]], idx[pairs[:, 1]]
        diff = pos[pj] - pos[pi]
        return pi, pj, diff, np.einsum("ij,ij->i", diff, diff)

    def _classify(
        self,
        pos: np.ndarray,
        status: np.ndarray,
        pairs: tuple[np.ndarray, np.ndarray],
        rho: float,
        focal: int,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Connected / disconnected from the largest connected component of the alive agents."""
        n = len(pos)
        alive = status != CRASHED
        pi, pj = pairs
        graph = coo_matrix((np.ones(len(pi)), (pi, pj)), shape=(n, n))
        _, labels = connected_components(graph, directed=False)
        alive_labels = labels[alive]
        new = np.full(n, CRASHED, dtype=np.int8)
        if len(alive_labels) == 0:
            return new, labels
        counts = np.bincount(alive_labels, minlength=labels.max() + 1)
        best = counts.max()
        winners = np.flatnonzero(counts == best)
        if len(winners) > 1 and focal >= 0 and alive[focal] and labels[focal] in winners:
            main = labels[focal]  # a tie keeps the component that holds the view
        else:
            main = winners[0]
        new[alive] = np.where(labels[alive] == main, CONNECTED, DISCONNECTED)
        return new, labels

    @staticmethod
    def _rearmost(pos: np.ndarray, connected: np.ndarray, fwd: np.ndarray) -> int:
        idx = np.flatnonzero(connected)
        if len(idx) == 0:
            return -1
        return int(idx[np.argmin(pos[idx] @ fwd)])

    # ------------------------------------------------------------------------------------------
    def step(self, state: SwarmState, u: np.ndarray) -> tuple[SwarmState, list[Event]]:
        """Advance one tick under command ``u`` (clipped to the limits)."""
        timing = self.timings
        if timing is not None:
            import time as _time

            t0 = _time.perf_counter()
        cfg = self.config
        fp = cfg.flocking
        dt = cfg.dt
        u = clip_command(u)
        t = (state.tick + 1) * dt
        tick = state.tick + 1
        heading = wrap_deg(state.heading_deg - u[3] * dt)
        fwd, right = heading_vectors(heading)
        rho = float(u[4])
        v_ref = u[0] * fwd + u[1] * right + np.array([0.0, 0.0, u[2]])

        pos, vel, status = state.pos, state.vel, state.status
        alive = status != CRASHED
        radius = flocking.interaction_radius(rho)
        pi, pj, diff, dist2 = self._neighbour_pairs(pos, alive, rho)
        acc = flocking.alpha_term(pos, vel, pi, pj, diff, dist2, rho, radius, fp)
        acc += flocking.gamma_term(vel, v_ref, fp)
        ob = state.obstacles
        acc += flocking.beta_term(pos, vel, ob.agent, ob.surface, ob.normal, fp)
        if timing is not None:
            t1 = _time.perf_counter()

        # Double integrator with acceleration and speed limits (semi-implicit Euler).
        amag = np.linalg.norm(acc, axis=1)
        over = amag > cfg.max_accel
        if over.any():
            acc[over] *= (cfg.max_accel / amag[over])[:, None]
        new_vel = vel + acc * dt
        vmag = np.linalg.norm(new_vel, axis=1)
        over = vmag > cfg.max_speed
        if over.any():
            new_vel[over] *= (cfg.max_speed / vmag[over])[:, None]
        new_vel[~alive] = 0.0
        new_pos = pos + new_vel * dt
        new_pos[~alive] = pos[~alive]

        events: list[Event] = []
        status = status.copy()
        # Crashes: wall contact within the drone radius, or two drones touching. The same query
        # gives the beta-agents of the next tick.
        after = self.world.query(new_pos, alive)
        if timing is not None:
            t2 = _time.perf_counter()
        hit_wall = np.unique(after.agent[after.distance < cfg.agent_radius])
        npi, npj, _, ndist2 = self._neighbour_pairs(new_pos, alive, rho)
        touch = ndist2 < (2.0 * cfg.agent_radius) ** 2
        hit_agent = np.unique(np.concatenate([npi[touch], npj[touch]]))
        crashed = np.union1d(hit_wall, hit_agent).astype(np.int64)
        for i in crashed.tolist():
            status[i] = CRASHED
            new_vel[i] = 0.0
            self.world.remove_agent(i)
            x, y, z = new_pos[i]
            events.append(Event(t, "crash", agent=i, x=x, y=y, z=z))
        if len(crashed):
            keep = ~(np.isin(npi, crashed) | np.isin(npj, crashed))
            npi, npj = npi[keep], npj[keep]

        # Interaction graph after the move: the largest component is the connected swarm.
        new_status, _ = self._classify(new_pos, status, (npi, npj), rho, state.focal)
        for i in np.flatnonzero((state.status == CONNECTED) & (new_status == DISCONNECTED)):
            events.append(Event(t, "disconnect", agent=int(i), x=new_pos[i, 0], y=new_pos[i, 1], z=new_pos[i, 2]))
        for i in np.flatnonzero((state.status == DISCONNECTED) & (new_status == CONNECTED)):
            events.append(Event(t, "reconnect", agent=int(i), x=new_pos[i, 0], y=new_pos[i, 1], z=new_pos[i, 2]))

        focal, behind = self._focal(state, new_pos, new_status, fwd)
        if focal != state.focal and focal >= 0:
            events.append(Event(t, "focal", agent=focal, x=new_pos[focal, 0], y=new_pos[focal, 1], z=new_pos[focal, 2]))

        if timing is not None:
            t3 = _time.perf_counter()
            timing.controller += t1 - t0
            timing.obstacles += t2 - t1
            timing.graph += t3 - t2
            timing.ticks += 1
        new_state = SwarmState(
            tick=tick,
            t=t,
            pos=new_pos,
            vel=new_vel,
            status=new_status,
            heading_deg=heading,
            rho=rho,
            focal=focal,
            behind_ticks=behind,
            u=u,
            obstacles=after,
        )
        return new_state, events

    def _focal(
        self, state: SwarmState, pos: np.ndarray, status: np.ndarray, fwd: np.ndarray
    ) -> tuple[int, np.ndarray]:
        """The rear-focal rule: transfer when an agent has stayed >= margin behind for >= hold.

        The view moves at once to the rearmost connected agent when the focal agent crashes or
        disconnects. Otherwise each connected agent counts the consecutive ticks it has spent at
        least ``focal_margin`` behind the focal agent along the view direction; the rearmost of
        those that reach ``focal_hold`` takes over.
        """
        cfg = self.config
        connected = status == CONNECTED
        focal = state.focal
        zero = np.zeros(len(pos), dtype=np.int64)
        if focal < 0 or not connected[focal]:
            return self._rearmost(pos, connected, fwd), zero
        along = pos @ fwd
        behind = connected & (along <= along[focal] - cfg.focal_margin)
        ticks = np.where(behind, state.behind_ticks + 1, 0)
        ready = np.flatnonzero(ticks >= self._hold_ticks)
        if len(ready):
            new = int(ready[np.argmin(along[ready])])
            return new, zero
        return focal, ticks
