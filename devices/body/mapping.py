"""The two command mappings of paper section II: body motion and transmitter -> ``u_t``.

Both produce the command vector ``u = [v_fwd, v_lat, v_vert, yaw_rate, rho*]`` in physical units
(m/s, deg/s, m; ``yaw_rate`` positive turns the view right) and its normalised form ``q`` in
[0, 1]^5 (each command over its limits: velocities and yaw rate from [-max, max], rho from
[RHO_MIN, RHO_MAX]), the form the command metrics use.

* :func:`normalize` is the paper's equation 2: a deadzone of half-width ``d`` around the neutral
  value and separate linear scaling to [-1, 1] on either side.
* :class:`BodyMapping` (section II-B): torso inclinations to planar velocity, mean hand height to
  vertical velocity, head-yaw deviation (wrapped to [-180, 180)) to yaw rate, hand separation
  linearly from [s_min, s_max] to [1, 5] m then clipped; every command smoothed by a first-order
  filter (time constant 0.25 s by default) whose state is initialised to the first unsmoothed
  command after construction or :meth:`BodyMapping.reset`: a filter started at zero would ramp
  every run up from rest over the first second, a transient that no participant commanded and
  that adds to every body run's E_cmd. The option ``hand_height_relative_to_torso`` (off by
  default, the decoupling the paper's discussion proposes) adds back the hand drop that a torso
  inclination causes: ``L (1 - cos tilt)`` for a torso of length ``L``.
* :class:`TransmitterMapping` (section II-D): symmetric deadzones, fixed gains, the throttle's
  centre is zero, the knob linear to [1, 5] m, no smoothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

import numpy as np

from core.angles import wrap_deg
from core.kinds import Interface
from devices.body.calibration import CalibrationRanges
from devices.body.mapping_config import BodyMappingConfig, TransmitterMappingConfig
from devices.common.base import BodySample, TransmitterSample
from devices.common.sources import Timestamped
from devices.model.channels import ChannelMap
from sim.config import RHO_MAX, RHO_MIN, command_unit


def normalize(q: float, lower: float, neutral: float, upper: float, deadzone: float) -> float:
    """Paper eq. 2: D(q; q-, q0, q+, d) in [-1, 1], zero on [q0 - d, q0 + d]."""
    q_l = neutral - deadzone
    q_u = neutral + deadzone
    if not (deadzone >= 0.0 and lower < q_l and upper > q_u):
        raise ValueError(
            f"need lower < neutral - deadzone and upper > neutral + deadzone and deadzone >= 0, "
            f"got lower={lower}, neutral={neutral}, upper={upper}, deadzone={deadzone}"
        )
    if q != q:
        raise ValueError("normalize: q is NaN")
    if q < q_l:
        return max(-1.0, (q - q_l) / (q_l - lower))
    if q > q_u:
        return min(1.0, (q - q_u) / (upper - q_u))
    return 0.0


def denormalize(c: float, lower: float, neutral: float, upper: float, deadzone: float) -> float:
    """A raw value that :func:`normalize` maps to ``c`` (the neutral value for ``c == 0``)."""
    c = max(-1.0, min(1.0, c))
    if c > 0.0:
        q_u = neutral + deadzone
        return q_u + c * (upper - q_u)
    if c < 0.0:
        q_l = neutral - deadzone
        return q_l + c * (q_l - lower)
    return neutral


def first_order(y: list[float] | None, x: list[float], dt: float, tau_s: float) -> list[float]:
    """One step of the mappings' first-order smoothing filter: the filter state ``y`` moved
    towards the input ``x`` by ``1 - exp(-dt / tau_s)`` of the way (the exact discretisation of
    a first-order lag held over ``dt``). With no state yet (``y`` None) or no time constant
    (``tau_s <= 0``) the output is ``x`` itself, so a filter starts at the first command, never
    at zero. Plain floats: it runs once a tick per mapping on the 100 Hz path."""
    if y is None or tau_s <= 0.0:
        return x
    a = 1.0 - math.exp(-dt / tau_s)
    return [yi + a * (xi - yi) for yi, xi in zip(y, x, strict=True)]


def spacing_from_unit(x: float) -> float:
    """Map x in [0, 1] linearly to [RHO_MIN, RHO_MAX], clipped."""
    return min(RHO_MAX, max(RHO_MIN, RHO_MIN + (RHO_MAX - RHO_MIN) * x))


@dataclass(frozen=True)
class MappedCommand:
    """One mapping output: ``u`` physical and the input signals used; :attr:`q` is ``u`` in
    [0, 1] (computed when asked: the run loop does not need it every tick)."""

    u: np.ndarray
    signals: tuple[float, ...]

    @property
    def q(self) -> np.ndarray:
        return command_unit(self.u)


_S = TypeVar("_S")


def _sample_of(kind: type[_S], sample: object) -> _S:
    """``sample`` as a ``kind``; a ``TypeError`` naming both when it is another kind."""
    if not isinstance(sample, kind):
        raise TypeError(f"expected a {kind.__name__}, got a {type(sample).__name__}")
    return sample


class Mapping(Protocol):
    """What the run loop needs from a mapping.

    A mapping takes any sample and refuses (``TypeError``, which the run loop turns into an
    input fault) one of a kind it does not map: the run loop is typed once for every interface,
    and a source wired to the wrong mapping stops the swarm instead of flying it on garbage.
    """

    @property
    def signal_columns(self) -> tuple[str, ...]:
        """The names of :meth:`signals`' values (read-only: a mapping's are fixed)."""
        ...

    def map(self, sample: Timestamped, dt: float) -> MappedCommand: ...

    def signals(self, sample: Timestamped) -> tuple[float, ...]: ...

    def reset(self, u: np.ndarray | None = None) -> None: ...

    def describe(self) -> dict[str, Any]: ...


# ------------------------------------------------------------------------------------------------
# Body


def torso_hand_drop(theta_deg: float, phi_deg: float, torso_length_m: float) -> float:
    """How far a torso inclination lowers the shoulders (and so the hands): L (1 - cos tilt)."""
    t = math.radians(max(-89.0, min(89.0, theta_deg)))
    p = math.radians(max(-89.0, min(89.0, phi_deg)))
    cos_tilt = 1.0 / math.sqrt(1.0 + math.tan(t) ** 2 + math.tan(p) ** 2)
    return torso_length_m * (1.0 - cos_tilt)


class BodyMapping:
    """Body signals (a :class:`~devices.common.base.BodySample`) -> command, per paper section II-B."""

    signal_columns = ("theta", "phi", "psi", "h", "s")

    def __init__(self, ranges: CalibrationRanges, config: BodyMappingConfig | None = None) -> None:
        self.ranges = ranges
        self.config = config or BodyMappingConfig()
        ranges.check(self.config)  # raises CalibrationError naming the pose
        self._y: list[float] | None = None

    def reset(self, u: np.ndarray | None = None) -> None:
        """Forget the filter state: the next command is the unsmoothed one (the filter starts
        there, not at zero). With ``u`` the filter restarts from that command instead (the run
        loop passes the delivered command after an input fault, so recovery has no jump)."""
        self._y = None if u is None else [float(v) for v in u]

    def describe(self) -> dict[str, Any]:
        return {
            "kind": Interface.BODY,
            "config": self.config.to_dict(),
            "ranges": self.ranges.to_dict(),
        }

    def raw_command(self, sample: BodySample) -> list[float]:
        """The unsmoothed command for one sample."""
        r, c = self.ranges, self.config
        dz = c.deadzone_torso_deg
        c_fwd = normalize(sample.theta_deg, r.theta_minus, 0.0, r.theta_plus, dz)
        c_lat = normalize(sample.phi_deg, r.phi_minus, 0.0, r.phi_plus, dz)
        h = sample.h_m
        if c.hand_height_relative_to_torso:
            h += torso_hand_drop(sample.theta_deg, sample.phi_deg, c.torso_length_m)
        c_vert = normalize(h, r.h_min, r.h0, r.h_max, c.deadzone_height_m)
        dpsi = self.head_deviation(sample.psi_deg)
        c_yaw = normalize(dpsi, r.psi_left, 0.0, r.psi_right, c.deadzone_yaw_deg)
        rho = spacing_from_unit((sample.s_m - r.s_min) / (r.s_max - r.s_min))
        g = c.gain_velocity
        return [g * c_fwd, g * c_lat, g * c_vert, c.gain_yaw * c_yaw, rho]

    def head_deviation(self, psi_deg: float) -> float:
        """Head-yaw deviation from neutral, positive to the right, wrapped to [-180, 180).

        Headset yaw counts counter-clockwise seen from above, so turning the head right lowers it.
        """
        return wrap_deg(self.ranges.psi0 - psi_deg)

    def map(self, sample: Timestamped, dt: float) -> MappedCommand:
        sample = _sample_of(BodySample, sample)
        y = first_order(self._y, self.raw_command(sample), dt, self.config.smoothing_tau_s)
        self._y = y
        u = np.array(y)
        return MappedCommand(
            u, (sample.theta_deg, sample.phi_deg, sample.psi_deg, sample.h_m, sample.s_m)
        )

    def signals(self, sample: Timestamped) -> tuple[float, ...]:
        """The logged raw signals: theta, phi, psi (deg), h, s (m)."""
        sample = _sample_of(BodySample, sample)
        return (sample.theta_deg, sample.phi_deg, sample.psi_deg, sample.h_m, sample.s_m)


# ------------------------------------------------------------------------------------------------
# Transmitter


class TransmitterMapping:
    """Transmitter axes (a :class:`~devices.common.base.TransmitterSample`) -> command (section II-D)."""

    signal_columns = ("fwd", "lat", "thr", "yaw", "knob")

    def __init__(
        self, config: TransmitterMappingConfig | None = None, channels: ChannelMap | None = None
    ) -> None:
        self.config = config or TransmitterMappingConfig()
        self.channels = channels or ChannelMap()
        self._last: tuple[tuple[float, ...], MappedCommand] | None = None  # axes, their command

    def reset(self, u: np.ndarray | None = None) -> None:
        """Nothing to reset: the transmitter mapping has no state."""

    def describe(self) -> dict[str, Any]:
        return {
            "kind": Interface.TRANSMITTER,
            "config": self.config.to_dict(),
            "channels": self.channels.to_dict(),
        }

    def map(self, sample: Timestamped, dt: float) -> MappedCommand:
        axes = _sample_of(TransmitterSample, sample).axes
        last = self._last
        if last is not None and last[0] == axes:
            # Held controls: the same axes give the same command (the mapping has no state).
            return last[1]
        mapped = self._map_axes(axes)
        self._last = (axes, mapped)
        return mapped

    def _map_axes(self, axes: tuple[float, ...]) -> MappedCommand:
        s = self.channels.sticks(axes)
        c = self.config
        d, dt_ = c.deadzone, c.throttle_deadzone
        g = c.gain_velocity
        u = np.array(
            [
                g * normalize(s.forward, -1.0, 0.0, 1.0, d),
                g * normalize(s.lateral, -1.0, 0.0, 1.0, d),
                g * normalize(s.throttle, -1.0, 0.0, 1.0, dt_),
                c.gain_yaw * normalize(s.yaw, -1.0, 0.0, 1.0, d),
                spacing_from_unit((s.knob + 1.0) / 2.0),
            ]
        )
        u.setflags(write=False)  # it may be handed out again (map's cache)
        return MappedCommand(u, s.as_tuple())

    def signals(self, sample: Timestamped) -> tuple[float, ...]:
        """The logged raw signals: the five controls in [-1, 1]."""
        return self.channels.sticks(_sample_of(TransmitterSample, sample).axes).as_tuple()
