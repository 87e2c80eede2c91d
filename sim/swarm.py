"""Swarm state and its step: command -> flocking -> double integrator -> crashes -> graph -> focal.

The state is a typed, immutable snapshot; :meth:`Swarm.step` maps ``(state, u)`` to a new state
plus the events of that tick, so the same seed, course and inputs give the same trajectory.

Command vector ``u = [v_fwd, v_lat, v_vert, yaw_rate, rho*]`` (docs/design.md section 4): forward and
lateral velocity in the focal frame (the horizontal FPV heading), vertical velocity in the world
frame, FPV yaw rate in deg/s (positive turns the view to the right, i.e. clockwise seen from
above, so the heading, counter-clockwise from +x, decreases) and the target spacing in m.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from core.angles import wrap_deg
from core.kinds import AgentStatus
from sim import flocking
from sim.config import COMMAND_LOWER, COMMAND_UPPER, SimConfig
from sim.course import Course
from sim.events import Event
from sim.world import BulletWorld, ObstacleContacts

CONNECTED, DISCONNECTED, CRASHED = (
    AgentStatus.CONNECTED,
    AgentStatus.DISCONNECTED,
    AgentStatus.CRASHED,
)
_TRANSITIONS = {
    (CONNECTED, DISCONNECTED): "disconnect",
    (DISCONNECTED, CONNECTED): "reconnect",
    (CONNECTED, CRASHED): "crash",
    (DISCONNECTED, CRASHED): "crash",
}


def clip_command(u: np.ndarray) -> np.ndarray:
    """Clip a command vector to the limits of the shared command space."""
    arr = np.asarray(u, dtype=np.float64)
    if arr.shape != (5,):
        raise ValueError(f"command vector must have 5 components, got shape {arr.shape}")
    out = flocking.clip_command(arr, COMMAND_LOWER, COMMAND_UPPER)
    if len(out) != 5:
        raise ValueError(f"command vector must be finite, got {arr.tolist()}")
    return out


def heading_vectors(heading_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit forward and right vectors of a horizontal heading."""
    h = math.radians(heading_deg)
    c, s = math.cos(h), math.sin(h)
    return np.array([c, s, 0.0]), np.array([s, -c, 0.0])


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
        return flocking.connected_centroid(self.pos, self.status)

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
        self._gains = flocking.gains(config.flocking)
        self._hold_ticks = max(1, round(config.focal_hold / config.dt))
        self.timings: StepTimings | None = None

    def close(self) -> None:
        self.world.close()

    # ------------------------------------------------------------------------------------------
    def initial_state(self, seed: int) -> SwarmState:
        """Agents on a jittered lattice around the start position, facing the start heading."""
        cfg = self.config
        rng = np.random.default_rng(seed)
        n = cfg.n_agents
        side = math.ceil(n ** (1 / 3))
        layer = side * side
        idx = np.arange(n)
        grid = np.column_stack([idx // layer, (idx % layer) // side, idx % side]).astype(float)
        grid -= grid.mean(axis=0)
        # A little tighter than the target spacing, so the swarm settles outwards; the jitter is
        # bounded so that no two agents start closer than 0.65 spacings.
        jitter = np.clip(rng.normal(0.0, cfg.start_jitter, size=grid.shape), -0.15, 0.15)
        local = (grid * 0.95 + jitter) * cfg.start_spacing
        heading = wrap_deg(self.course.start_heading_deg)
        fwd, right = heading_vectors(heading)
        up = np.array([0.0, 0.0, 1.0])
        pos = np.asarray(self.course.start_position) + np.outer(local[:, 0], fwd)
        pos += np.outer(local[:, 1], right) + np.outer(local[:, 2], up)
        alive = np.ones(n, dtype=bool)
        radius = flocking.interaction_radius(cfg.start_spacing)
        labels, _ = flocking.graph(pos, alive, radius, 2.0 * cfg.agent_radius)
        status = flocking.classify(labels, -1)
        return SwarmState(
            tick=0,
            t=0.0,
            pos=pos,
            vel=np.zeros((n, 3)),
            status=status,
            heading_deg=heading,
            rho=cfg.start_spacing,
            focal=flocking.rearmost(pos, status, fwd[0], fwd[1]),
            behind_ticks=np.zeros(n, dtype=np.int64),
            u=np.array([0.0, 0.0, 0.0, 0.0, cfg.start_spacing]),
            obstacles=self.world.query(pos),
        )

    # ------------------------------------------------------------------------------------------
    def step(self, state: SwarmState, u: np.ndarray) -> tuple[SwarmState, list[Event]]:
        """Advance one tick under command ``u`` (clipped to the limits)."""
        timing = self.timings
        if timing is not None:
            t0 = time.perf_counter()
        cfg = self.config
        u = clip_command(u)
        u_fwd, u_lat, u_vert, u_yaw, rho = u.tolist()
        tick = state.tick + 1
        t = tick * cfg.dt
        heading = wrap_deg(state.heading_deg - u_yaw * cfg.dt)
        h = math.radians(heading)
        fx, fy = math.cos(h), math.sin(h)
        # Forward (fx, fy) and right (fy, -fx) in the horizontal plane; vertical is world z.
        v_ref = np.array([u_fwd * fx + u_lat * fy, u_fwd * fy - u_lat * fx, u_vert])
        radius = flocking.interaction_radius(rho)
        ob = state.obstacles
        pos, vel = flocking.advance(
            state.pos, state.vel, state.status, v_ref, rho, radius, self._gains,
            ob.agent, ob.surface, ob.normal, cfg.dt, cfg.max_accel, cfg.max_speed,
        )  # fmt: skip
        if timing is not None:
            t1 = time.perf_counter()
        # The obstacle query at the new positions finds wall crashes now and gives the
        # beta-agents of the next tick.
        obstacles = self.world.query(pos)
        if timing is not None:
            t2 = time.perf_counter()
        status, focal, behind, changed = flocking.assess(
            pos, vel, state.status, obstacles.agent, obstacles.distance, radius,
            cfg.agent_radius, state.focal, state.behind_ticks, fx, fy, cfg.focal_margin,
            self._hold_ticks,
        )  # fmt: skip
        events: list[Event] = []
        if len(changed):
            was = state.status
            for i in changed.tolist():
                kind = _TRANSITIONS.get((AgentStatus(int(was[i])), AgentStatus(int(status[i]))))
                if kind == "crash":
                    self.world.remove_agent(i)
                if kind:
                    events.append(Event(t, kind, agent=i, x=pos[i, 0], y=pos[i, 1], z=pos[i, 2]))
        if focal != state.focal and focal >= 0:
            x, y, z = pos[focal]
            events.append(Event(t, "focal", agent=focal, x=x, y=y, z=z))
        if timing is not None:
            t3 = time.perf_counter()
            timing.controller += t1 - t0
            timing.obstacles += t2 - t1
            timing.graph += t3 - t2
            timing.ticks += 1
        new_state = SwarmState(
            tick=tick,
            t=t,
            pos=pos,
            vel=vel,
            status=status,
            heading_deg=heading,
            rho=rho,
            focal=focal,
            behind_ticks=behind,
            u=u,
            obstacles=obstacles,
        )
        return new_state, events
