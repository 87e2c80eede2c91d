"""Simulation settings as validated data with defaults (docs/design.md sections 3-5)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.config import from_table
from core.errors import ConfigError

# Command limits of the shared command space (docs/design.md section 4).
V_MAX = 10.0  # m/s per axis
YAW_RATE_MAX = 48.0  # deg/s
RHO_MIN = 1.0  # m
RHO_MAX = 5.0  # m
COMMAND_LOWER = np.array([-V_MAX, -V_MAX, -V_MAX, -YAW_RATE_MAX, RHO_MIN])
COMMAND_UPPER = np.array([V_MAX, V_MAX, V_MAX, YAW_RATE_MAX, RHO_MAX])
COMMAND_LOWER.setflags(write=False)
COMMAND_UPPER.setflags(write=False)


def command_unit(u: np.ndarray) -> np.ndarray:
    """The [0, 1] form of command vectors over the limits (clipped first); ``u`` is (..., 5)
    in the order fwd, lat, vert, yaw, rho. Used for E_cmd and co-change (paper III-C)."""
    u = np.clip(np.asarray(u, dtype=float), COMMAND_LOWER, COMMAND_UPPER)
    return (u - COMMAND_LOWER) / (COMMAND_UPPER - COMMAND_LOWER)


@dataclass(frozen=True)
class FlockingParams:
    """Gains of Olfati-Saber (2006) Algorithm 3 and the obstacle (beta) terms."""

    epsilon: float = 0.1  # sigma-norm parameter
    h_alpha: float = 0.2  # bump plateau of the alpha (agent-agent) terms
    h_beta: float = 0.9  # bump plateau of the beta (agent-obstacle) terms
    # Action function phi(z) parameters, 0 < a <= b. Olfati-Saber's examples use a = b; with
    # the wide interaction radius R_t = max(2 rho*, rho* + 2) every agent has second-ring
    # neighbours whose pull then compresses the lattice until agents touch. A weaker pull (a)
    # than push (b) keeps the nearest-neighbour distance at rho*.
    a: float = 1.0
    b: float = 5.0
    c1_alpha: float = 3.0  # gradient (spacing) gain
    c2_alpha: float = 2.0 * 3.0**0.5  # consensus (velocity alignment) gain, 2 sqrt(c1)
    c1_beta: float = 12.0  # obstacle repulsion gain
    c2_beta: float = 2.0 * 12.0**0.5  # obstacle damping gain
    c2_gamma: float = 2.5  # reference-velocity tracking gain
    beta_range: float = 1.2  # m, obstacle interaction range d' (beta agents inside it)
    lattice_scale: float = 7.0  # m, alpha terms are evaluated as if rho* were this (0: off)

    def validate(self) -> None:
        if not self.epsilon > 0:
            raise ConfigError("flocking.epsilon", "must be > 0")
        for name in ("h_alpha", "h_beta"):
            if not 0 <= getattr(self, name) < 1:
                raise ConfigError(f"flocking.{name}", "must be in [0, 1)")
        if not 0 < self.a <= self.b:
            raise ConfigError("flocking.a", "need 0 < a <= b")
        gains = ("c1_alpha", "c2_alpha", "c1_beta", "c2_beta", "c2_gamma")
        for name in (*gains, "beta_range", "lattice_scale"):
            if getattr(self, name) < 0:
                raise ConfigError(f"flocking.{name}", "must be >= 0")


@dataclass(frozen=True)
class SimConfig:
    """Everything that determines a run besides the course, the inputs and the seed."""

    n_agents: int = 15
    dt: float = 0.01  # s, fixed tick (100 Hz)
    max_speed: float = 14.0  # m/s, per-agent speed limit (norm)
    max_accel: float = 25.0  # m/s^2, per-agent acceleration limit (norm)
    agent_radius: float = 0.15  # m, collision radius of one drone
    start_spacing: float = 3.0  # m, initial target spacing rho*
    start_jitter: float = 0.06  # seeded jitter of the initial lattice, as a fraction of spacing
    focal_margin: float = 0.5  # m, a new focal agent must be this far behind the current one
    focal_hold: float = 0.5  # s, ... for at least this long
    max_duration: float = 600.0  # s, a run that has not finished by then ends as a timeout
    flocking: FlockingParams = field(default_factory=FlockingParams)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        if not 1 <= self.n_agents <= 5000:
            raise ConfigError("n_agents", f"must be an integer in [1, 5000], got {self.n_agents!r}")
        if not 0.0005 <= self.dt <= 0.1:
            raise ConfigError("dt", f"must be in [0.0005, 0.1] s, got {self.dt!r}")
        for name in ("max_speed", "max_accel", "agent_radius", "start_spacing", "max_duration"):
            if not getattr(self, name) > 0:
                raise ConfigError(name, f"must be > 0, got {getattr(self, name)!r}")
        if not RHO_MIN <= self.start_spacing <= RHO_MAX:
            raise ConfigError("start_spacing", f"must be in [{RHO_MIN}, {RHO_MAX}] m")
        for name in ("start_jitter", "focal_margin", "focal_hold"):
            if getattr(self, name) < 0:
                raise ConfigError(name, "must be >= 0")
        if self.start_jitter > 0.15:
            raise ConfigError("start_jitter", "must be <= 0.15 (agents could start touching)")
        self.flocking.validate()

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.dt

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SimConfig:
        return from_table(cls, data)
