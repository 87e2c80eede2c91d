"""Synthetic operators: how a person turns what they want the swarm to do into control movements.

A synthetic participant has two parts. The *planner* (:class:`sim.pilot.AutoPilot`, flown at the
person's speed) says what the swarm should do now: a command ``u = [fwd, lat, vert, yaw, rho]``.
The *operator* (this module) is the person's hands and body: it turns that wish into the
controls actually held, in command space ``c = [c_fwd, c_lat, c_vert, c_yaw, x_rho]`` (rate
commands normalised to [-1, 1] by their gains, the spacing as x in [0, 1] over [1, 5] m). The
device twins in :mod:`devices.twins.simulated` then invert the real device pipeline from ``c`` into
postures or stick positions, so every synthetic run still goes device -> mapping -> sim.

Two control styles, after the integral/separable distinction the paper's discussion cites:

* ``integral`` (body motion): all five commands are adjusted together and continuously. The
  wish, seen ``reaction_s`` ago, drives a first-order motor response (``motor_tau_s``); a slowly
  wandering error (``noise`` as a fraction of each command's half range, correlation time
  ``noise_tau_s``) rides on top. The body twin adds the lean-lowers-hands coupling.
* ``separable`` (two thumbs and a finger on a transmitter): the right thumb holds the planar
  stick (fwd, lat), the left thumb the yaw axis and the non-self-centering throttle, and the
  knob needs a thumb taken off its stick (``knob_thumb``; the self-centering axes of that stick
  spring back to centre while it is away, the throttle stays where it was left). The operator
  looks, decides and corrects in bursts: at each decision it picks the control group with the
  largest error above ``tolerance``, moves it there in ``burst_s`` after ``reaction_s`` (plus
  ``switch_s`` when the thumb must move to another control), lands with an error of sd
  ``noise``, then dwells ``dwell_s`` before the next look. With probability ``bimanual`` the
  other thumb corrects in the same burst. A control nobody touches holds its value exactly.
  A thumb on the knob goes back to its stick at the first look that finds the spacing set, and
  pushes both of the stick's axes to the wish (its self-centering axes sprang to centre).

Both styles accumulate *fatigue* from the deflections they hold (``exertion`` per unit of mean
deflection and second, recovering with ``recovery_s``) and count their *corrections* (decision
epochs that changed something) and *switches* (a thumb moved to another control): the synthetic
questionnaire answers are built from these (study.synthetic.demo).

Everything is seeded; a model is plain data (:class:`OperatorModel`), validated on construction
with a :class:`~core.errors.ConfigError` naming the field.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from core.errors import ConfigError
from sim.config import RHO_MAX, RHO_MIN, V_MAX, YAW_RATE_MAX

if TYPE_CHECKING:
    from sim.swarm import SwarmState

STYLES = ("integral", "separable")
THUMBS = ("right", "left")

# Command-space channel indices.
FWD, LAT, VERT, YAW, RHO = range(5)
# The control groups a separable operator corrects at once: right stick, left stick, knob.
GROUPS: tuple[tuple[int, ...], ...] = ((FWD, LAT), (VERT, YAW), (RHO,))
KNOB = 2  # the knob's group
HOME = {"right": 0, "left": 1}  # the stick group each thumb rests on
SPRING_S = 0.08  # how long a released self-centering stick takes to return to centre
PERCEPTION_HZ = 50.0  # how often an integral operator updates what it wants (the planner runs)
NOISE_BLOCK = 1024  # standard-normal draws made at once (same stream, fewer calls)
TREMOR_TAU_S = 0.05  # correlation time of the tremor lever
# The drift lever fades out near a gate: none within DRIFT_NEAR_M of one (arc length), in full
# from DRIFT_NEAR_M + DRIFT_SPAN_M on.
DRIFT_NEAR_M = 4.0
DRIFT_SPAN_M = 8.0
LEVER_STREAM = 0x1E7E5  # the levers draw from their own stream: off, they change nothing
SHARED = (FWD, LAT, VERT, RHO)  # the commands the synergy lever couples (not the head's yaw)


class Planner(Protocol):
    def command(self, state: SwarmState | None) -> np.ndarray: ...

    def reset(self) -> None: ...


def _gate_distance(planner: Planner) -> float:
    """How far (arc length) the planner's swarm is from the nearest gate; infinite for a
    planner that does not say (sim.pilot.AutoPilot.gate_distance)."""
    f = getattr(planner, "gate_distance", None)
    return float(f()) if f is not None else math.inf


# The levers' "off" values (the defaults): at these a lever changes nothing, bit for bit
# (tests/study/test_levers.py), so what depends on an operator (a fit's cache of flown blocks)
# may leave a lever at its off value out of the operator's identity.
LEVER_OFF: dict[str, float] = {
    "pace": 1.0,
    "gate_aim_sd_m": 0.0,
    "reopen_early_m": 0.0,
    "spacing_snap": 0.0,
    "cruise_spacing_m": 3.0,
    "drift_lat": 0.0,
    "drift_vert": 0.0,
    "drift_tau_s": 3.0,
    "tremor": 0.0,
    "synergy": 0.0,
    "axis_isolation": 0.0,
    "yaw_gain": 1.0,
}


@dataclass(frozen=True)
class OperatorModel:
    """The named, documented parameters of one interface's operator (an ``[body]`` or
    ``[transmitter]`` table of an effects file, study.synthetic.effects). Defaults: the body operator of
    the paper preset."""

    style: str = "integral"  # "integral" or "separable" (see the module docstring)
    speed: float = 0.5  # factor on the planner's cruise and corner speeds
    # Pace -> completion time (a lever, docs/design.md section 14): a factor on every speed the
    # person flies at, cruise, corners and gates alike (``speed`` alone leaves the gates).
    pace: float = 1.0
    # Factor on the planner's gate speed: how fast the person dares to pass a gate. The paper's
    # operators were equally careful with both interfaces (no difference in gate error, yield
    # or crashes), so a control that corrects in bursts must pass gates slower than it cruises:
    # at the separable operator's cruise factor its swarm reaches the gates too fast to centre
    # between looks and hits the frames about three times as often as the body's.
    gate_speed: float = 0.5
    # Metres the person keeps between the swarm's edge and the opening's edge when lining up
    # for a gate (the planner's clearance; its spacing at the gate follows from it). A person
    # who knows the control corrects only in bursts keeps a wider margin.
    gate_margin_m: float = 1.0
    gain: float = 0.8  # factor on the planner's yaw, vertical and cross-track loop gains: a
    # person with a delay of tenths of a second flies with lower gains than the autopilot, or
    # the loop oscillates (McRuer's crossover model)
    reaction_s: float = 0.25  # from seeing the swarm to moving a control
    noise: float = 0.04  # integral: sd of the wandering error; separable: landing error (c units)
    noise_tau_s: float = 0.3  # correlation time of the integral style's wandering error
    # Factors on ``noise`` per command: a seated torso sways fore and aft more than sideways,
    # the arms hold height and separation fairly well, the head is held steady on the view.
    noise_fwd: float = 1.2
    noise_lat: float = 1.0
    noise_vert: float = 0.6
    noise_yaw: float = 0.35
    noise_rho: float = 1.0
    motor_tau_s: float = 0.2  # integral: first-order response of torso, head and arms
    exertion: float = 1.0  # fatigue per second at full mean deflection (torso/arms 1, thumbs ~0.1)
    recovery_s: float = 600.0  # time constant of the recovery from fatigue
    # separable (thumbs)
    dwell_s: float = 0.35  # mean time from the end of one correction to the next look
    burst_s: float = 0.18  # duration of one thumb movement
    switch_s: float = 0.35  # moving a thumb to another control (stick <-> knob)
    tolerance: float = 0.1  # stick error (c units) below which a stick axis is left alone
    knob_tolerance: float = 0.12  # spacing error (x units, 0.48 m) before the knob is turned
    bimanual: float = 0.25  # probability that the other thumb corrects in the same burst
    knob_thumb: str = "right"  # which thumb leaves its stick to turn the spacing knob
    # body device (ignored on the transmitter)
    coupling: float = 0.4  # fraction of the lean-induced hand drop the person does not correct
    hand_reach_m: float = 0.5  # hands in front of the hip pivot: a lean drops them reach sin(theta)
    # ---- The levers (docs/design.md section 14): one mechanism per outcome family, off (0) by
    # default. Each moves its own outcome most; the fit (study.synthetic.fit) sets them.
    # Gate precision -> gate-centering error: the person aims each gate at a point off its
    # centre, (horizontal, vertical) offsets drawn N(0, sd^2) per gate and run (m).
    gate_aim_sd_m: float = 0.0
    # Crash propensity -> crash count: metres earlier than usual after a gate at which the
    # person opens the formation again, before its tail has left the opening.
    reopen_early_m: float = 0.0
    # Disconnection propensity -> disconnection events: the fraction of each shrink before a
    # gate made as one abrupt step (hands snapped together, knob flicked). The interaction
    # radius follows the target spacing at once, the agents take seconds to close up: links
    # drop. How many depends on how open the formation was (``cruise_spacing_m``).
    spacing_snap: float = 0.0
    cruise_spacing_m: float = 3.0  # the spacing the person flies with between gates (m)
    # Meandering -> excess horizontal / vertical travel: a slow wandering error in where the
    # person thinks the path is, as a lateral / vertical command (sd in c units, correlation
    # time ``drift_tau_s``), fading out within the approach to a gate (concentration there).
    drift_lat: float = 0.0
    drift_vert: float = 0.0
    drift_tau_s: float = 3.0
    # Command economy -> E_cmd: a fast tremor on every held control (sd in c units, 50 ms
    # correlation), mostly below the co-change threshold once delivered; a stick in its
    # deadzone does not pass it on.
    tremor: float = 0.0
    # Co-change style -> pairwise co-change and multi-DOF (integral style): the fraction of the
    # wandering error that torso and arms share (forward, lateral, vertical, spacing; the head's
    # yaw is held on the view). Each command's own error keeps its size; they move together.
    synergy: float = 0.0
    # Co-change style (separable style): the probability that a thumb correcting its stick moves
    # only the axis that is further off (forward or lateral; throttle or yaw), not both.
    axis_isolation: float = 0.0
    # Co-change with the view's yaw: a factor on how briskly the person turns the view (the
    # planner's yaw gain, on top of ``gain``); gentler turning changes the yaw command less often
    # together with the others.
    yaw_gain: float = 1.0

    def __post_init__(self) -> None:
        if self.style not in STYLES:
            raise ConfigError("style", f"must be one of {', '.join(STYLES)}, got {self.style!r}")
        if self.knob_thumb not in THUMBS:
            raise ConfigError("knob_thumb", f"must be one of {', '.join(THUMBS)}")
        bounds = {
            "speed": (0.05, 3.0),
            "pace": (0.1, 5.0),
            "gate_speed": (0.05, 3.0),
            "gate_margin_m": (0.0, 3.0),
            "gain": (0.05, 2.0),
            "reaction_s": (0.0, 2.0),
            "noise": (0.0, 1.0),
            "noise_tau_s": (0.01, 60.0),
            "noise_fwd": (0.0, 10.0),
            "noise_lat": (0.0, 10.0),
            "noise_vert": (0.0, 10.0),
            "noise_yaw": (0.0, 10.0),
            "noise_rho": (0.0, 10.0),
            "motor_tau_s": (0.0, 5.0),
            "exertion": (0.0, 10.0),
            "recovery_s": (1.0, 1e6),
            "dwell_s": (0.0, 10.0),
            "burst_s": (0.01, 5.0),
            "switch_s": (0.0, 5.0),
            "tolerance": (0.0, 1.0),
            "knob_tolerance": (0.0, 1.0),
            "bimanual": (0.0, 1.0),
            "coupling": (0.0, 1.0),
            "hand_reach_m": (0.0, 1.0),
            "gate_aim_sd_m": (0.0, 2.0),
            "reopen_early_m": (0.0, 4.0),
            "spacing_snap": (0.0, 1.0),
            "cruise_spacing_m": (1.0, 5.0),
            "drift_lat": (0.0, 1.0),
            "drift_vert": (0.0, 1.0),
            "drift_tau_s": (0.1, 60.0),
            "tremor": (0.0, 0.5),
            "synergy": (0.0, 1.0),
            "axis_isolation": (0.0, 1.0),
            "yaw_gain": (0.05, 5.0),
        }
        for name, (lo, hi) in bounds.items():
            v = getattr(self, name)
            if not lo <= v <= hi:
                raise ConfigError(name, f"must be in [{lo}, {hi}], got {v!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def identity(self) -> dict[str, Any]:
        """:meth:`to_dict` without the levers at their off values (:data:`LEVER_OFF`)."""
        return {k: v for k, v in asdict(self).items() if LEVER_OFF.get(k, object()) != v}


def command_to_c(u: np.ndarray) -> list[float]:
    """Physical command -> command space (rates / gains clipped to [-1, 1], spacing x)."""
    f, lat, v, y, rho = u.tolist() if isinstance(u, np.ndarray) else (float(x) for x in u)
    x = (min(RHO_MAX, max(RHO_MIN, rho)) - RHO_MIN) / (RHO_MAX - RHO_MIN)
    return [
        max(-1.0, min(1.0, f / V_MAX)),
        max(-1.0, min(1.0, lat / V_MAX)),
        max(-1.0, min(1.0, v / V_MAX)),
        max(-1.0, min(1.0, y / YAW_RATE_MAX)),
        x,
    ]


class Operator:
    """One person's hands on one interface for one run (see the module docstring).

    ``step(state)`` is called once per tick (``dt``) and returns the controls held now, in
    command space. ``wander`` is the integral style's current wandering error (the twins add it
    in device units, so the same error means the same command outside every deadzone).
    """

    def __init__(
        self,
        model: OperatorModel,
        planner: Planner,
        *,
        seed: int,
        dt: float,
        initial_fatigue: float = 0.0,
    ) -> None:
        if not dt > 0:
            raise ConfigError("dt", "must be > 0")
        if not (math.isfinite(initial_fatigue) and initial_fatigue >= 0):
            raise ConfigError("initial_fatigue", "must be a finite number >= 0")
        self.model, self.planner, self.seed, self.dt = model, planner, seed, dt
        self.initial_fatigue = initial_fatigue  # carried over from the block's earlier runs
        self.reset()

    def reset(self) -> None:
        m = self.model
        self.planner.reset()
        self._rng = np.random.default_rng(self.seed)
        self.t = 0.0
        self.c = [0.0, 0.0, 0.0, 0.0, 0.5]
        self._started = False
        self.wander = [0.0] * 5
        self._wander_a = math.exp(-self.dt / m.noise_tau_s)
        b = math.sqrt(1.0 - self._wander_a**2)
        self._noise_sd = [
            m.noise * f for f in (m.noise_fwd, m.noise_lat, m.noise_vert, m.noise_yaw, m.noise_rho)
        ]
        self._wander_b = [b * sd for sd in self._noise_sd]
        self._motor_a = 1.0 - math.exp(-self.dt / m.motor_tau_s) if m.motor_tau_s > 0 else 1.0
        self._look_every = max(1, round(1.0 / (PERCEPTION_HZ * self.dt)))
        lag = round(m.reaction_s / (self.dt * self._look_every))
        self._delay: deque[list[float]] = deque(maxlen=max(0, lag) + 1)
        self._z = np.empty((0, 5))
        self._zi = 0
        self._fatigue_a = math.exp(-self.dt / m.recovery_s)
        self.fatigue = self.initial_fatigue
        self.fatigue_sum = 0.0
        self.ticks = 0
        self.corrections = 0
        self.switches = 0
        # separable state
        self._next_look = 0.0
        self._actions: list[tuple[float, float, int, float, float]] = []  # t0, t1, idx, a, b
        self._thumb_at = dict(HOME)  # group index each thumb is on now
        self._last_look_c: list[float] | None = None
        # the levers (their own random stream; nothing is drawn while they are off)
        self._own = self.wander
        self._levers = (
            m.drift_lat > 0 or m.drift_vert > 0 or m.tremor > 0 or m.synergy > 0
            or m.axis_isolation > 0
        )  # fmt: skip
        if self._levers:
            self._lrng = np.random.default_rng(np.random.SeedSequence([self.seed, LEVER_STREAM]))
            self._lz: list[list[float]] = []
            self._lzi = 0
            self.drift = [0.0, 0.0]  # lateral, vertical (c units, before the fade near gates)
            self._drift_a = math.exp(-self.dt / m.drift_tau_s)
            db = math.sqrt(1.0 - self._drift_a**2)
            self._drift_b = (db * m.drift_lat, db * m.drift_vert)
            self._tremor = [0.0] * 5
            self._tremor_a = math.exp(-self.dt / TREMOR_TAU_S)
            self._tremor_b = math.sqrt(1.0 - self._tremor_a**2) * m.tremor
            self._common = 0.0  # unit-variance wandering error shared by torso and arms
            self._common_b = math.sqrt(1.0 - self._wander_a**2)
            self._own_scale = math.sqrt(1.0 - m.synergy**2)

    def describe(self) -> dict[str, Any]:
        return {"seed": self.seed, **self.model.to_dict()}

    # ------------------------------------------------------------------------------------------
    def step(self, state: SwarmState | None) -> list[float]:
        if self._levers:
            self._step_levers()
        if self.model.style == "integral":
            self._integral(state)
        else:
            self._separable(state)
        if self._levers:
            self.wander = self._lever_wander()
        else:
            self.wander = self._own
        self.t += self.dt
        self.ticks += 1
        c = self.c
        load = (abs(c[0]) + abs(c[1]) + abs(c[2]) + abs(c[3]) + abs(2.0 * c[4] - 1.0)) / 5.0
        self.fatigue = self._fatigue_a * self.fatigue + self.model.exertion * load * self.dt
        self.fatigue_sum += self.fatigue
        return c

    def _step_levers(self) -> None:
        """Advance the levers' random processes by one tick (drift, tremor, the shared error)."""
        if self._lzi >= len(self._lz):
            self._lz = self._lrng.standard_normal((NOISE_BLOCK, 8)).tolist()
            self._lzi = 0
        z = self._lz[self._lzi]
        self._lzi += 1
        a, (bl, bv) = self._drift_a, self._drift_b
        self.drift = [a * self.drift[0] + bl * z[0], a * self.drift[1] + bv * z[1]]
        ta, tb, tr = self._tremor_a, self._tremor_b, self._tremor
        self._tremor = [ta * tr[k] + tb * z[2 + k] for k in range(5)]
        self._common = self._wander_a * self._common + self._common_b * z[7]

    def _lever_wander(self) -> list[float]:
        """The wandering error the twins add: the style's own (with the synergy's shared part
        for the integral style) plus the tremor."""
        w = list(self._own)
        m = self.model
        if m.synergy > 0 and m.style == "integral":
            sd = self._noise_sd
            for k in SHARED:
                w[k] = self._own_scale * w[k] + m.synergy * sd[k] * self._common
        tr = self._tremor
        return [w[k] + tr[k] for k in range(5)]

    def _drifted(self, wish: list[float]) -> list[float]:
        """``wish`` with the drift lever's error on the lateral and vertical commands, faded
        out near a gate."""
        if not self._levers or (self.model.drift_lat <= 0 and self.model.drift_vert <= 0):
            return wish
        fade = min(1.0, max(0.0, (_gate_distance(self.planner) - DRIFT_NEAR_M) / DRIFT_SPAN_M))
        if fade <= 0.0:
            return wish
        out = list(wish)
        out[LAT] = max(-1.0, min(1.0, out[LAT] + fade * self.drift[0]))
        out[VERT] = max(-1.0, min(1.0, out[VERT] + fade * self.drift[1]))
        return out

    @property
    def mean_fatigue(self) -> float:
        return self.fatigue_sum / self.ticks if self.ticks else 0.0

    def activity(self) -> dict[str, float]:
        """What the questionnaire model reads: mean fatigue, corrections and switches per
        minute, and the time flown."""
        minutes = max(self.t / 60.0, 1e-9)
        return {
            "fatigue": self.mean_fatigue,
            "corrections_per_min": self.corrections / minutes,
            "switches_per_min": self.switches / minutes,
            "flown_s": self.t,
        }

    # ------------------------------------------------------------------------------------------
    def _integral(self, state: SwarmState | None) -> None:
        # The person looks at the swarm at PERCEPTION_HZ (the planner runs then); the motor
        # response and the wandering error move every tick.
        if self.ticks % self._look_every == 0 or not self._delay:
            self._delay.append(command_to_c(self.planner.command(state)))
        seen = self._drifted(self._delay[0])
        if not self._started:
            self.c = list(seen)
            self._started = True
        a = self._motor_a
        c = self.c
        for k in range(5):
            c[k] += a * (seen[k] - c[k])
        # A correction epoch: the wish moved by more than the tolerance since the last one.
        if self.ticks % max(1, round(0.5 / self.dt)) == 0:
            last = self._last_look_c
            if last is not None and max(abs(seen[k] - last[k]) for k in range(5)) > (
                self.model.tolerance
            ):
                self.corrections += 1
            self._last_look_c = list(seen)
        if self.model.noise > 0:
            if self._zi >= len(self._z):
                self._z = self._rng.standard_normal((NOISE_BLOCK, 5)).tolist()
                self._zi = 0
            z = self._z[self._zi]
            self._zi += 1
            aw, bw, w = self._wander_a, self._wander_b, self._own
            self._own = [aw * w[k] + bw[k] * z[k] for k in range(5)]

    def _separable(self, state: SwarmState | None) -> None:
        m = self.model
        t = self.t
        if not self._actions and t >= self._next_look:
            self._look(state)
        if self._actions:
            c = self.c
            remaining = []
            for t0, t1, k, a, b in self._actions:
                if t < t0:
                    remaining.append((t0, t1, k, a, b))
                    continue
                w = 1.0 if t1 <= t0 else min(1.0, (t - t0) / (t1 - t0))
                w = w * w * (3.0 - 2.0 * w)  # a smooth thumb movement (smoothstep)
                c[k] = a + w * (b - a)
                if t < t1:
                    remaining.append((t0, t1, k, a, b))
            self._actions = remaining
            if not remaining:
                self._next_look = t + m.dwell_s * float(self._rng.uniform(0.5, 1.5))

    def _look(self, state: SwarmState | None) -> None:
        m = self.model
        wish = self._drifted(command_to_c(self.planner.command(state)))
        c = self.c
        # Errors relative to each control's tolerance: > 1 is worth a correction.
        err = [abs(wish[k] - c[k]) / max(self._tol(k), 1e-9) for k in range(5)]
        size = [max(err[k] for k in g) for g in GROUPS]
        order = sorted(range(3), key=lambda g: -size[g])
        first = order[0]
        for thumb, at in self._thumb_at.items():
            if at == KNOB and size[KNOB] <= 1.0:
                # The spacing is set: the thumb goes back to its stick and pushes it to the wish
                # whatever the tolerance (it left the stick centred; a careful person does not
                # let the swarm stall because the wish is small).
                self.corrections += 1
                self._plan(HOME[thumb], wish, self.t + m.reaction_s, every_axis=True)
                return
        if size[first] <= 1.0:
            self._next_look = self.t + m.dwell_s * float(self._rng.uniform(0.5, 1.5))
            return
        self.corrections += 1
        groups = [first]
        if self._rng.random() < m.bimanual:
            other = next((g for g in order[1:] if size[g] > 1.0), None)
            if other is not None and self._thumb_for(other) != self._thumb_for(first):
                groups.append(other)
        start = self.t + m.reaction_s
        for g in groups:
            self._plan(g, wish, start)

    def _tol(self, k: int) -> float:
        return self.model.knob_tolerance if k == RHO else self.model.tolerance

    def _thumb_for(self, group: int) -> str:
        if group == 0:
            return "right"
        if group == 1:
            return "left"
        return self.model.knob_thumb

    def _plan(
        self, group: int, wish: list[float], start: float, *, every_axis: bool = False
    ) -> None:
        m = self.model
        thumb = self._thumb_for(group)
        t0 = start
        if self._thumb_at[thumb] != group:
            # The thumb leaves the control it was on: the self-centering axes of a stick spring
            # back (the throttle stays), then it travels to the other control.
            left = self._thumb_at[thumb]
            if left in (0, 1):
                for k in GROUPS[left]:
                    if k != VERT:
                        self._actions.append((t0, t0 + SPRING_S, k, self.c[k], 0.0))
            t0 += m.switch_s
            self._thumb_at[thumb] = group
            self.switches += 1
        only = -1  # axis isolation: the one axis of the stick this correction moves
        axes = GROUPS[group]
        isolate = m.axis_isolation > 0 and not every_axis and len(axes) == 2
        if isolate and self._lrng.random() < m.axis_isolation:
            off = [abs(wish[k] - self.c[k]) / max(self._tol(k), 1e-9) for k in axes]
            only = axes[1] if off[1] > off[0] else axes[0]
        for k in axes:
            sd = self._noise_sd[k]
            target = wish[k] + (float(self._rng.normal(0.0, sd)) if sd > 0 else 0.0)
            target = min(1.0, max(0.0, target)) if k == RHO else min(1.0, max(-1.0, target))
            if not (every_axis and k == FWD) and abs(wish[k] - self.c[k]) <= self._tol(k):
                continue  # this axis of the group is close enough: the thumb leaves it alone
            if only >= 0 and k != only:
                continue
            a = self._value_at(k, t0)
            self._actions.append((t0, t0 + m.burst_s, k, a, target))

    def _value_at(self, k: int, t: float) -> float:
        """The value control ``k`` will have at ``t`` given the actions already planned."""
        v = self.c[k]
        for _t0, t1, kk, _a, b in self._actions:
            if kk == k and t1 <= t + 1e-12:
                v = b
        return v
