"""Simulated devices: virtual sticks for a person on a laptop, and synthetic participants.

* :class:`VirtualSticks` is a transmitter twin whose controls the GUI sets from the keyboard and
  the mouse. It produces :class:`~devices.common.base.TransmitterSample` through the same channel map as
  the Taranis, so the transmitter mapping applies unchanged.
* :class:`SyntheticBodyParticipant` and :class:`SyntheticTransmitterParticipant` turn the command
  a pilot wants (``pilot.command(state)``, e.g. :class:`sim.pilot.AutoPilot`) into raw device
  signals through the inverse of the mapping: postures (an IMU orientation, a head yaw, two
  controller positions) for the body, stick positions packed into HID reports for the
  transmitter. They add what a person adds: a reaction delay (``lag_s``), a first-order motor
  response (``motor_tau_s``), slowly wandering noise, and, for the body, the coupling the paper
  reports (section V): leaning forward lowers the hands, partly uncorrected (``coupling``). A
  synthetic run therefore goes through the full device -> mapping -> sim pipeline.
  Given an ``operator`` (:mod:`devices.twins.operators`: the study's synthetic people, integral body
  motion or separable thumbs), a twin takes the controls from it instead, in command space,
  and inverts the device pipeline with :func:`device_value`; the body twin's coupling is then
  :func:`lean_hand_drop` (hands held in front of the hip pivot), large enough at the paper's
  lean angles to pass the hand-height deadzone.
* :func:`synthetic_ranges` draws a participant's calibration from the spans of the paper's
  Table I; :func:`synthetic_calibration` captures the 13 poses from synthetic sample windows.

Synthetic participants observe the swarm like a person watching the FPV: the run loop calls
``observe(state)`` after every tick.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from scipy.spatial.transform import Rotation

from core.angles import wrap_deg
from core.errors import ConfigError
from core.fsio import atomic_write_json
from core.kinds import INTERFACES, Interface
from devices.body.calibration import TABLE_I, Calibration, CalibrationRanges
from devices.body.mapping import (
    BodyMapping,
    BodyMappingConfig,
    MappedCommand,
    TransmitterMapping,
    TransmitterMappingConfig,
    denormalize,
    first_order,
    torso_hand_drop,
)
from devices.body.samples import BodySampleAssembler
from devices.common.base import (
    BodySample,
    ControllerSample,
    HeadSample,
    ImuSample,
    TransmitterSample,
)
from devices.common.sources import Latest, SampleT, Timestamped
from devices.model.channels import ChannelMap, Sticks
from devices.model.orientation import rotation_from_wxyz, wxyz
from devices.transmitter.taranis import decode_report, encode_report
from devices.twins.operators import Operator
from sim.config import RHO_MAX, RHO_MIN

if TYPE_CHECKING:
    from sim.swarm import SwarmState

# The default IMU mounting of synthetic participants: sensor +x along the spine, +z out of the
# chest (facing -y of the tracking space at neutral).
DEFAULT_NEUTRAL_WXYZ = (0.5, 0.5, -0.5, 0.5)

log = logging.getLogger(__name__)


class VirtualClock:
    """A clock that the free-running run loop advances by one tick at a time."""

    def __init__(self, t0: float = 0.0) -> None:
        self.t = t0

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


class CommandPilot(Protocol):
    def command(self, state: SwarmState | None) -> np.ndarray: ...

    def reset(self) -> None: ...


# ------------------------------------------------------------------------------------------------
# Virtual sticks


@dataclass(frozen=True)
class KeyBindings:
    """Keyboard keys (names as the GUI reports them) for each control direction."""

    forward: tuple[str, str] = ("W", "S")  # +, -
    lateral: tuple[str, str] = ("D", "A")
    yaw: tuple[str, str] = ("Right", "Left")
    throttle: tuple[str, str] = ("Up", "Down")
    knob: tuple[str, str] = ("E", "Q")
    centre_throttle: str = "Space"

    @property
    def keys(self) -> frozenset[str]:
        """Every key bound to a control."""
        pairs = (self.forward, self.lateral, self.yaw, self.throttle, self.knob)
        return frozenset({k for pair in pairs for k in pair} | {self.centre_throttle})

    def lines(self) -> list[str]:
        """The bindings as text, one control a line, in mode 2's words (the transmitter set-up
        page and the run page show them): ``right stick forward / back: W / S``."""
        return [
            f"right stick forward / back: {self.forward[0]} / {self.forward[1]}",
            f"right stick right / left: {self.lateral[0]} / {self.lateral[1]}",
            f"left stick right / left (yaw): {self.yaw[0]} / {self.yaw[1]}",
            f"throttle up / down: {self.throttle[0]} / {self.throttle[1]} "
            f"({self.centre_throttle}: centre)",
            f"knob S2 clockwise / anticlockwise: {self.knob[0]} / {self.knob[1]}",
        ]


CONTROL_NAMES = ("forward", "lateral", "throttle", "yaw", "knob")
RESTING_CONTROLS = ("throttle", "knob")  # non-self-centering: they stay where they are left
STICKS_STATE_NAME = "virtual_sticks.json"  # the console-level state file's usual name


class VirtualSticks:
    """Transmitter controls set by keyboard and mouse; thread-safe, never blocks.

    Self-centering controls (forward, lateral, yaw) move towards full deflection at
    ``stick_rate`` per second while a key is held (a ramp: a key press is a thumb pushing the
    stick, not a full-scale step) and spring back to centre at ``return_rate`` when released; the
    throttle and the knob are non-self-centering and move at their own rates while held. The
    mouse (or a GUI widget) sets controls directly with :meth:`set`. :meth:`neutral` lets go of
    everything: the console calls it at every run start and end and when its window loses the
    keyboard, so a key still down then (its release never arrives) cannot fly the next run.

    **The knob and the throttle survive a restart** (``state_file``). A radio's knob and throttle
    stay where the hand left them when the console restarts; the twin must behave the same, or
    a restart inside the transmitter block changes the participant's condition (the knob back
    at its middle turned a 1 m spacing into 3 m). So with a ``state_file`` (one per console,
    usually :data:`STICKS_STATE_NAME` in the results root) the two non-self-centering controls
    start where the file says, and the file is replaced atomically (:mod:`core.fsio`) whenever
    they come to rest somewhere new: a knob or throttle key released, :meth:`set`,
    :meth:`restore`, :meth:`neutral` (run start and end) and :meth:`save`. A kill while a knob
    key is held loses only that press. A file that cannot be read or holds no valid position is
    logged and the controls start at rest (:attr:`restored` is then None). Without a
    ``state_file`` nothing is written and the controls start at rest. The self-centering sticks
    always start centred.
    """

    name = "virtual-sticks"

    def __init__(
        self,
        channels: ChannelMap | None = None,
        bindings: KeyBindings | None = None,
        stick_rate: float = 1.25,
        throttle_rate: float = 0.6,
        knob_rate: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
        return_rate: float = 4.0,
        state_file: Path | str | None = None,
    ) -> None:
        self.channels = channels or ChannelMap()
        self.bindings = bindings or KeyBindings()
        self.stick_rate, self.throttle_rate, self.knob_rate = stick_rate, throttle_rate, knob_rate
        self.return_rate = return_rate
        self._clock = clock
        self._lock = threading.Lock()
        self._values = dict.fromkeys(CONTROL_NAMES, 0.0)
        self._held: set[str] = set()
        self._mouse: set[str] = set()  # controls the mouse holds (no spring-back)
        self._t_last = clock()
        self.state_file = Path(state_file) if state_file is not None else None
        self._save_lock = threading.Lock()  # one writer of the state file at a time
        self._saved: dict[str, float] | None = None  # what the state file holds
        #: The knob and throttle positions read from ``state_file`` (None: started at rest).
        self.restored: dict[str, float] | None = None
        if self.state_file is not None:
            self.restored = _read_sticks_state(self.state_file)
            if self.restored is not None:
                self._values.update(self.restored)
                self._saved = dict(self.restored)

    def set(self, **controls: float) -> None:
        """Set controls directly, e.g. ``set(forward=0.5, lateral=-0.2)``; values clip to [-1, 1].
        A self-centering control set this way stays put until :meth:`release` is called."""
        with self._lock:
            self._integrate(self._clock())
            for name, v in controls.items():
                if name not in self._values:
                    raise ValueError(f"unknown control {name!r}")
                self._values[name] = max(-1.0, min(1.0, float(v)))
                self._mouse.add(name)
        if any(name in RESTING_CONTROLS for name in controls):
            self.save()

    def release(self, *controls: str) -> None:
        with self._lock:
            self._mouse.difference_update(controls or tuple(self._values))

    def neutral(self) -> None:
        """Release every key and mouse hold; sticks and throttle back to centre (the knob, a
        spacing setting rather than a motion, stays where it is, and is saved)."""
        with self._lock:
            self._integrate(self._clock())
            self._held.clear()
            self._mouse.clear()
            for name in ("forward", "lateral", "yaw", "throttle"):
                self._values[name] = 0.0
        self.save()

    def positions(self) -> dict[str, float]:
        """Every control's position now (``forward``, ``lateral``, ``throttle``, ``yaw``,
        ``knob``, each in [-1, 1]): what :meth:`restore` puts back."""
        with self._lock:
            self._integrate(self._clock())
            return dict(self._values)

    def restore(self, positions: dict[str, float]) -> None:
        """Put the controls back where :meth:`positions` found them, letting go of every key and
        mouse hold (a self-centering stick put back off centre springs back from there); the
        knob and throttle are saved. Unknown controls raise ValueError."""
        unknown = set(positions) - set(CONTROL_NAMES)
        if unknown:
            raise ValueError(f"unknown control(s) {', '.join(sorted(unknown))}")
        with self._lock:
            self._integrate(self._clock())
            self._held.clear()
            self._mouse.clear()
            for name, v in positions.items():
                self._values[name] = max(-1.0, min(1.0, float(v)))
        self.save()

    def save(self) -> None:
        """Write the knob and throttle positions to ``state_file`` (atomically) if they are not
        what it holds already; nothing without a ``state_file``. A write that fails is logged
        (the run goes on; the next save tries again)."""
        if self.state_file is None:
            return
        with self._save_lock:
            with self._lock:
                self._integrate(self._clock())
                now = {name: round(self._values[name], 6) for name in RESTING_CONTROLS}
            if now == self._saved:
                return
            try:
                atomic_write_json(
                    self.state_file, {"schema": 1, "saved_at": _utc_now(), "controls": now}
                )
            except OSError as exc:
                log.warning("virtual sticks: cannot save %s: %s", self.state_file, exc)
                return
            self._saved = now

    @property
    def held(self) -> frozenset[str]:
        """The keys held down now."""
        with self._lock:
            return frozenset(self._held)

    def key_down(self, key: str) -> None:
        with self._lock:
            self._integrate(self._clock())
            centre = key == self.bindings.centre_throttle
            if centre:
                self._values["throttle"] = 0.0
            else:
                self._held.add(key)
        if centre:
            self.save()

    def key_up(self, key: str) -> None:
        with self._lock:
            self._integrate(self._clock())
            self._held.discard(key)
        if key in (*self.bindings.throttle, *self.bindings.knob):
            self.save()

    def _direction(self, name: str) -> int:
        plus, minus = getattr(self.bindings, name)
        return (plus in self._held) - (minus in self._held)

    def _integrate(self, now: float) -> None:
        dt = max(0.0, now - self._t_last)
        self._t_last = now
        if dt == 0.0:
            return
        v = self._values
        for name in ("forward", "lateral", "yaw"):
            d = self._direction(name)
            if d:
                v[name] = max(-1.0, min(1.0, v[name] + d * self.stick_rate * dt))
            elif name not in self._mouse:  # spring back to centre
                step = self.return_rate * dt
                v[name] = 0.0 if abs(v[name]) <= step else v[name] - math.copysign(step, v[name])
        for name, rate in (("throttle", self.throttle_rate), ("knob", self.knob_rate)):
            d = self._direction(name)
            if d:
                v[name] = max(-1.0, min(1.0, v[name] + d * rate * dt))

    def sticks(self) -> Sticks:
        with self._lock:
            self._integrate(self._clock())
            v = self._values
            return Sticks(v["forward"], v["lateral"], v["throttle"], v["yaw"], v["knob"])

    def latest(self) -> TransmitterSample:
        s = self.sticks()
        return TransmitterSample(self._clock(), self.channels.axes(s))


def _utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _read_sticks_state(path: Path) -> dict[str, float] | None:
    """The knob and throttle positions of a :class:`VirtualSticks` state file; None (logged)
    when there is none yet, or it cannot be read, or a position is not a number in [-1, 1]."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        log.warning("%s: cannot be read (%s); the knob and throttle start at rest", path, exc)
        return None
    controls = data.get("controls") if isinstance(data, dict) else None
    out: dict[str, float] = {}
    for name in RESTING_CONTROLS:
        v = controls.get(name) if isinstance(controls, dict) else None
        if isinstance(v, bool) or not isinstance(v, int | float) or not -1.0 <= v <= 1.0:
            log.warning(
                "%s: controls.%s is %r, not a position in [-1, 1]; the knob and throttle start "
                "at rest",
                path,
                name,
                v,
            )
            return None
        out[name] = float(v)
    return out


# ------------------------------------------------------------------------------------------------
# Synthetic calibration


def _draw_span(rng: np.random.Generator, key: str) -> float:
    mean, sd, lo, hi = TABLE_I[key]
    for _ in range(100):
        v = float(rng.normal(mean, sd))
        if lo <= v <= hi:
            return v
    return float(np.clip(mean, lo, hi))


def synthetic_ranges(seed: int | np.random.Generator = 0) -> CalibrationRanges:
    """A plausible participant: each span of Table I drawn from a normal with the paper's mean
    and SD truncated to its range, split asymmetrically around the neutral."""
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    sag = _draw_span(rng, "sagittal_torso_deg")
    lat = _draw_span(rng, "lateral_torso_deg")
    head = _draw_span(rng, "head_yaw_deg")
    sep = _draw_span(rng, "controller_separation_m")
    hgt = _draw_span(rng, "controller_height_m")
    f_fwd = float(rng.uniform(0.5, 0.7))  # seated people lean further forward than back
    f_left = float(rng.uniform(0.4, 0.6))
    f_hl = float(rng.uniform(0.4, 0.6))
    f_down = float(rng.uniform(0.35, 0.6))
    h0 = float(rng.uniform(0.9, 1.1))
    s_min = float(rng.uniform(0.15, 0.35))
    yaw0 = float(rng.uniform(-180.0, 180.0))
    neutral = Rotation.from_rotvec([0.0, 0.0, math.radians(yaw0)]) * rotation_from_wxyz(
        DEFAULT_NEUTRAL_WXYZ
    )
    return CalibrationRanges(
        theta_minus=-(1 - f_fwd) * sag,
        theta_plus=f_fwd * sag,
        phi_minus=-f_left * lat,
        phi_plus=(1 - f_left) * lat,
        psi0=yaw0,
        psi_left=-f_hl * head,
        psi_right=(1 - f_hl) * head,
        s_min=s_min,
        s_max=s_min + sep,
        h_min=h0 - f_down * hgt,
        h0=h0,
        h_max=h0 + (1 - f_down) * hgt,
        neutral_wxyz=wxyz(neutral),
        forward_axis="+z",
    )


def synthetic_calibration(
    ranges: CalibrationRanges, seed: int = 0, rate_hz: float = 90.0, noise: float = 1.0
) -> Calibration:
    """Capture all 13 poses from synthetic one-second windows of a participant with ``ranges``."""
    rng = np.random.default_rng(seed)
    incl = ranges.inclination()
    cal = Calibration(forward_axis=ranges.forward_axis)
    n = round(cal.settings.window_s * rate_hz) + 1
    ts = np.arange(n) / rate_hz
    r = ranges
    torso = {
        "torso_neutral": (0.0, 0.0),
        "torso_forward": (r.theta_plus, 0.0),
        "torso_backward": (r.theta_minus, 0.0),
        "torso_left": (0.0, r.phi_minus),
        "torso_right": (0.0, r.phi_plus),
    }
    head = {
        "head_neutral": r.psi0,
        "head_left": wrap_deg(r.psi0 - r.psi_left),
        "head_right": wrap_deg(r.psi0 - r.psi_right),
    }
    for pose, (th, ph) in torso.items():
        samples = [
            ImuSample(
                t=float(t),
                sensor_time_s=float(t),
                quat_wxyz=wxyz(
                    incl.orientation(
                        th + noise * rng.normal(0, 0.3), ph + noise * rng.normal(0, 0.3)
                    )
                ),
            )
            for t in ts
        ]
        cal.capture(pose, samples)
    for pose, yaw in head.items():
        cal.capture(pose, [HeadSample(float(t), yaw + noise * rng.normal(0, 0.4)) for t in ts])

    def hands(h: float, s: float) -> list[ControllerSample]:
        out = []
        for t in ts:
            hh = h + noise * rng.normal(0, 0.002)
            ss = s + noise * rng.normal(0, 0.002)
            out.append(ControllerSample(float(t), (0.3, ss / 2, hh), (0.3, -ss / 2, hh)))
        return out

    s_mid = 0.5 * (r.s_min + r.s_max)
    cal.capture("separation_min", hands(r.h0, r.s_min))
    cal.capture("separation_max", hands(r.h0, r.s_max))
    cal.capture("height_min", hands(r.h_min, s_mid))
    cal.capture("height_neutral", hands(r.h0, s_mid))
    cal.capture("height_max", hands(r.h_max, s_mid))
    return cal


# ------------------------------------------------------------------------------------------------
# Synthetic participants


class TwinSource(Latest[SampleT]):
    """A simulated device: the newest sample its simulated person published. ``paused`` freezes
    it (the device went silent: its newest sample then ages, as a real dropped link does)."""

    def __init__(self, name: str, nominal_hz: float | None = None) -> None:
        super().__init__(name)
        self.nominal_hz = nominal_hz  # one sample per step of the simulated person
        self.paused = False

    def put(self, sample: SampleT) -> None:
        if not self.paused:
            super().put(sample)


class _Wander:
    """Gauss-Markov noise: a slowly wandering offset with standard deviation ``sd``."""

    def __init__(self, rng: np.random.Generator, n: int, sd: np.ndarray, tau_s: float) -> None:
        self._rng, self._sd, self._tau = rng, np.asarray(sd, float), tau_s
        self.x = np.zeros(n)

    def step(self, dt: float) -> np.ndarray:
        a = math.exp(-dt / self._tau)
        self.x = a * self.x + math.sqrt(1 - a * a) * self._sd * self._rng.normal(size=len(self.x))
        return self.x


class _Human:
    """Reaction delay and first-order motor response shared by both participants."""

    def __init__(self, lag_s: float, motor_tau_s: float, dt: float) -> None:
        if lag_s < 0 or motor_tau_s < 0:
            raise ConfigError("participant.lag_s", "lag and motor time constant must be >= 0")
        self.lag_ticks = max(0, round(lag_s / dt))
        self.motor_tau_s = motor_tau_s
        self.reset()

    def reset(self) -> None:
        self._queue: deque[np.ndarray] = deque(maxlen=self.lag_ticks + 1)
        self._y: np.ndarray | None = None

    def step(self, target: np.ndarray, dt: float) -> np.ndarray:
        self._queue.append(np.asarray(target, float))
        x = self._queue[0]
        if self._y is None or self.motor_tau_s <= 0:
            self._y = x.copy()
        else:
            self._y = self._y + (1.0 - math.exp(-dt / self.motor_tau_s)) * (x - self._y)
        return self._y


# Wishes smaller than this (in command units) a person does not act on: inside it the posture
# or stick moves only within the device's deadzone, from neutral to the deadzone's edge, and the
# delivered command rises from 0 at HUMAN_DEADBAND to the wish at twice it. The law is in command
# space, so one operator delivers the same command through every device pipeline.
HUMAN_DEADBAND = 0.04


def human_command(c: float) -> float:
    """The command a person's posture or stick delivers for the wish ``c`` (see
    :data:`HUMAN_DEADBAND`): 0 up to the deadband, then a ramp of slope 2 that joins ``c``."""
    a = abs(c)
    if a <= HUMAN_DEADBAND:
        return 0.0
    return math.copysign(min(1.0, 2.0 * (a - HUMAN_DEADBAND) if a < 2 * HUMAN_DEADBAND else a), c)


def device_value(c: float, lower: float, neutral: float, upper: float, deadzone: float) -> float:
    """The raw device value (a posture or a stick position) a person holds for command ``c``
    (in [-1, 1]) given the device's calibrated ``lower``/``neutral``/``upper`` and deadzone:
    continuous in ``c``, and :func:`~devices.body.mapping.normalize` of it is 0 for
    ``|c| <= HUMAN_DEADBAND``, ``2 (|c| - HUMAN_DEADBAND)`` up to twice that, and ``c`` beyond."""
    if abs(c) <= HUMAN_DEADBAND:
        return neutral + (c / HUMAN_DEADBAND) * deadzone
    return denormalize(human_command(c), lower, neutral, upper, deadzone)


def lean_hand_drop(theta_deg: float, phi_deg: float, reach_m: float, torso_m: float) -> float:
    """How far a lean lowers hands held ``reach_m`` in front of the hip pivot: the forward
    lean swings them down by ``reach sin(theta)`` (leaning back raises them) and the shoulders
    drop ``torso (1 - cos tilt)`` (:func:`~devices.body.mapping.torso_hand_drop`). At the paper's
    lean angles (tens of degrees) this is several centimetres to decimetres: past the 0.05 m
    deadzone of the hand-height command, the coupling the paper's participants reported."""
    t = math.radians(max(-89.0, min(89.0, theta_deg)))
    return reach_m * math.sin(t) + torso_hand_drop(theta_deg, phi_deg, torso_m)


class SyntheticBodyParticipant:
    """A synthetic participant wearing the IMU, the headset and the two controllers.

    Each :meth:`observe` asks the pilot for the wanted command, inverts the body mapping into
    the wanted signals (theta, phi, head-yaw deviation, hand height, hand separation), passes
    them through the human model and publishes device samples: an IMU orientation (a quaternion
    that the real :class:`~devices.model.orientation.TorsoInclination` turns back into inclinations), a head
    yaw and two controller positions. :meth:`latest` assembles them with the real
    :class:`~devices.body.samples.BodySampleAssembler`.
    """

    name = "synthetic-body"

    def __init__(
        self,
        pilot: CommandPilot,
        ranges: CalibrationRanges,
        *,
        mapping: BodyMappingConfig | None = None,
        seed: int = 0,
        noise: float = 1.0,
        lag_s: float = 0.15,
        motor_tau_s: float = 0.1,
        coupling: float = 0.5,
        dt: float = 0.01,
        clock: Callable[[], float] = time.monotonic,
        operator: Operator | None = None,
    ) -> None:
        if not 0.0 <= coupling <= 1.0:
            raise ConfigError("participant.coupling", f"must be in [0, 1], got {coupling!r}")
        if noise < 0:
            raise ConfigError("participant.noise", "must be >= 0")
        self.pilot = pilot
        self.ranges = ranges
        self.mapping = mapping or BodyMappingConfig()
        ranges.check(self.mapping)
        self.seed, self.noise, self.coupling, self.dt = seed, noise, coupling, dt
        self.lag_s, self.motor_tau_s = lag_s, motor_tau_s
        self._clock = clock
        self.incl = ranges.inclination()
        self.imu: TwinSource[ImuSample] = TwinSource("imu", 1.0 / dt)
        self.head: TwinSource[HeadSample] = TwinSource("head", 1.0 / dt)
        self.hands: TwinSource[ControllerSample] = TwinSource("hands", 1.0 / dt)
        self.body = BodySampleAssembler(self.imu, self.head, self.hands, self.incl, clock)
        self._human = _Human(lag_s, motor_tau_s, dt)
        self.operator = operator
        if operator is not None:
            self.coupling = operator.model.coupling
        self.reset()

    def reset(self) -> None:
        if self.operator is not None:
            self.operator.reset()
        else:
            self.pilot.reset()
        self._human.reset()
        rng = np.random.default_rng(self.seed)
        # theta, phi (deg), head deviation (deg), hand height, separation (m)
        self._noise = _Wander(rng, 5, np.array([0.6, 0.6, 1.0, 0.006, 0.006]) * self.noise, 0.6)

    def describe(self) -> dict[str, Any]:
        if self.operator is not None:
            return {
                "kind": self.name,
                "operator": self.operator.describe(),
                "ranges": self.ranges.to_dict(),
            }
        return {
            "kind": self.name,
            "seed": self.seed,
            "noise": self.noise,
            "lag_s": self.lag_s,
            "motor_tau_s": self.motor_tau_s,
            "coupling": self.coupling,
            "ranges": self.ranges.to_dict(),
        }

    def signals_from_command(self, c: list[float]) -> tuple[float, float, float, float, float]:
        """The postures a person holds for command-space ``c`` (devices.twins.operators): theta,
        phi, head-yaw deviation, hand height (before the lean coupling) and separation."""
        r, m = self.ranges, self.mapping
        dz = m.deadzone_torso_deg
        theta = device_value(c[0], r.theta_minus, 0.0, r.theta_plus, dz)
        phi = device_value(c[1], r.phi_minus, 0.0, r.phi_plus, dz)
        h = device_value(c[2], r.h_min, r.h0, r.h_max, m.deadzone_height_m)
        dpsi = device_value(c[3], r.psi_left, 0.0, r.psi_right, m.deadzone_yaw_deg)
        x = min(1.0, max(0.0, c[4]))
        return theta, phi, dpsi, h, r.s_min + x * (r.s_max - r.s_min)

    def _observe_operator(self, op: Operator, state: SwarmState | None) -> None:
        c = op.step(state)
        w = op.wander
        theta, phi, dpsi, h, s = self.signals_from_command(
            [c[0] + w[0], c[1] + w[1], c[2] + w[2], c[3] + w[3], c[4] + 0.5 * w[4]]
        )
        theta = min(85.0, max(-85.0, theta))
        phi = min(85.0, max(-85.0, phi))
        if self.mapping.hand_height_relative_to_torso:
            h -= torso_hand_drop(theta, phi, self.mapping.torso_length_m)
        else:
            drop = lean_hand_drop(theta, phi, op.model.hand_reach_m, self.mapping.torso_length_m)
            h -= self.coupling * drop
        t = self._clock()
        self.imu.put(ImuSample(t, t, quat_wxyz=self.incl.orientation_wxyz(theta, phi)))
        self.head.put(HeadSample(t, wrap_deg(self.ranges.psi0 - dpsi)))
        self.hands.put(ControllerSample(t, (0.3, s / 2, h), (0.3, -s / 2, h)))

    def wanted_signals(self, u: np.ndarray) -> np.ndarray:
        """The inverse of the body mapping (before smoothing) for command ``u``."""
        r, m = self.ranges, self.mapping
        g, gy = m.gain_velocity, m.gain_yaw
        dz = m.deadzone_torso_deg
        theta = denormalize(float(u[0]) / g, r.theta_minus, 0.0, r.theta_plus, dz)
        phi = denormalize(float(u[1]) / g, r.phi_minus, 0.0, r.phi_plus, dz)
        h = denormalize(float(u[2]) / g, r.h_min, r.h0, r.h_max, m.deadzone_height_m)
        dpsi = denormalize(float(u[3]) / gy, r.psi_left, 0.0, r.psi_right, m.deadzone_yaw_deg)
        x = (min(RHO_MAX, max(RHO_MIN, float(u[4]))) - RHO_MIN) / (RHO_MAX - RHO_MIN)
        s = r.s_min + x * (r.s_max - r.s_min)
        return np.array([theta, phi, dpsi, h, s])

    def observe(self, state: SwarmState | None) -> None:
        if self.operator is not None:
            self._observe_operator(self.operator, state)
            return
        u = self.pilot.command(state)
        sig = self._human.step(self.wanted_signals(u), self.dt) + self._noise.step(self.dt)
        theta = float(np.clip(sig[0], -85.0, 85.0))
        phi = float(np.clip(sig[1], -85.0, 85.0))
        dpsi, h, s = float(sig[2]), float(sig[3]), max(0.0, float(sig[4]))
        drop = torso_hand_drop(theta, phi, self.mapping.torso_length_m)
        if self.mapping.hand_height_relative_to_torso:
            h -= drop  # the arms follow the torso; the mapping adds the drop back
        else:
            h -= self.coupling * drop  # leaning lowers the hands, partly uncorrected
        t = self._clock()
        self.imu.put(ImuSample(t, t, quat_wxyz=self.incl.orientation_wxyz(theta, phi)))
        self.head.put(HeadSample(t, wrap_deg(self.ranges.psi0 - dpsi)))
        self.hands.put(ControllerSample(t, (0.3, s / 2, h), (0.3, -s / 2, h)))

    def latest(self) -> BodySample | None:
        return self.body.latest()


class SyntheticTransmitterParticipant:
    """A synthetic participant holding the transmitter: sticks and knob from the wanted command
    through the inverse of the transmitter mapping, sent as HID reports and decoded again."""

    name = "synthetic-transmitter"

    def __init__(
        self,
        pilot: CommandPilot,
        *,
        mapping: TransmitterMappingConfig | None = None,
        channels: ChannelMap | None = None,
        seed: int = 0,
        noise: float = 1.0,
        lag_s: float = 0.2,
        motor_tau_s: float = 0.08,
        report_length: int = 19,
        dt: float = 0.01,
        clock: Callable[[], float] = time.monotonic,
        operator: Operator | None = None,
    ) -> None:
        if noise < 0:
            raise ConfigError("participant.noise", "must be >= 0")
        self.pilot = pilot
        self.operator = operator
        self.mapping = mapping or TransmitterMappingConfig()
        self.channels = channels or ChannelMap()
        self.seed, self.noise, self.dt = seed, noise, dt
        self.lag_s, self.motor_tau_s = lag_s, motor_tau_s
        self.report_length = report_length
        encode_report([0.0] * 8, length=report_length)  # validates the length
        self._clock = clock
        self._human = _Human(lag_s, motor_tau_s, dt)
        self.reports = 0
        self._newest: TwinSource[TransmitterSample] = TwinSource(self.name)
        self.reset()

    def reset(self) -> None:
        if self.operator is not None:
            self.operator.reset()
        else:
            self.pilot.reset()
        self._human.reset()
        rng = np.random.default_rng(self.seed)
        self._noise = _Wander(rng, 5, np.full(5, 0.01 * self.noise), 0.3)
        self._last_sticks: Sticks | None = None
        self._last_report: Any = None

    @property
    def paused(self) -> bool:
        """True while the transmitter is silent (its newest sample ages)."""
        return self._newest.paused

    @paused.setter
    def paused(self, value: bool) -> None:
        self._newest.paused = value

    def describe(self) -> dict[str, Any]:
        if self.operator is not None:
            return {
                "kind": self.name,
                "operator": self.operator.describe(),
                "report_length": self.report_length,
                "channels": self.channels.to_dict(),
            }
        return {
            "kind": self.name,
            "seed": self.seed,
            "noise": self.noise,
            "lag_s": self.lag_s,
            "motor_tau_s": self.motor_tau_s,
            "report_length": self.report_length,
            "channels": self.channels.to_dict(),
        }

    def sticks_from_command(self, c: list[float]) -> Sticks:
        """The stick and knob positions a person holds for command-space ``c``
        (devices.twins.operators): forward, lateral, throttle, yaw, knob."""
        m = self.mapping
        d = m.deadzone
        return Sticks(
            device_value(c[0], -1.0, 0.0, 1.0, d),
            device_value(c[1], -1.0, 0.0, 1.0, d),
            device_value(c[2], -1.0, 0.0, 1.0, m.throttle_deadzone),
            device_value(c[3], -1.0, 0.0, 1.0, d),
            2.0 * min(1.0, max(0.0, c[4])) - 1.0,
        )

    def _operator_sticks(self, op: Operator, state: SwarmState | None) -> Sticks:
        c = op.step(state)
        w = op.wander
        want = [c[0] + w[0], c[1] + w[1], c[2] + w[2], c[3] + w[3], c[4] + 0.5 * w[4]]
        return self.sticks_from_command(want)

    def wanted_sticks(self, u: np.ndarray) -> np.ndarray:
        m = self.mapping
        g, gy, d = m.gain_velocity, m.gain_yaw, m.deadzone
        x = (min(RHO_MAX, max(RHO_MIN, float(u[4]))) - RHO_MIN) / (RHO_MAX - RHO_MIN)
        return np.array(
            [
                denormalize(float(u[0]) / g, -1.0, 0.0, 1.0, d),
                denormalize(float(u[1]) / g, -1.0, 0.0, 1.0, d),
                denormalize(float(u[2]) / g, -1.0, 0.0, 1.0, m.throttle_deadzone),
                denormalize(float(u[3]) / gy, -1.0, 0.0, 1.0, d),
                2.0 * x - 1.0,
            ]
        )

    def observe(self, state: SwarmState | None) -> None:
        if self.operator is not None:
            sticks = self._operator_sticks(self.operator, state)
        else:
            u = self.pilot.command(state)
            st = self._human.step(self.wanted_sticks(u), self.dt) + self._noise.step(self.dt)
            st = np.clip(st, -1.0, 1.0)
            sticks = Sticks(*(float(v) for v in st))
        if sticks != self._last_sticks:
            report = encode_report(self.channels.axes(sticks), length=self.report_length)
            decoded = decode_report(report)
            assert decoded is not None  # encode_report only makes lengths the decoder accepts
            self._last_report = decoded
            self._last_sticks = sticks
        decoded = self._last_report
        # Held controls (a thumb between corrections) send the same report again: it is
        # encoded once and its decoded counts reused, as the same bytes would decode.
        self.reports += 1
        self._newest.put(
            TransmitterSample(self._clock(), decoded.axes, decoded.buttons, decoded.raw)
        )

    def latest(self) -> TransmitterSample | None:
        return self._newest.latest()


class FilteredTransmitterMapping(TransmitterMapping):
    """The transmitter mapping followed by the body mapping's first-order filter (time constant
    ``smoothing_tau_s``, the same discretisation as :class:`~devices.body.mapping.BodyMapping`).

    Not the paper's transmitter (which has no smoothing): the synthetic study's ``none``
    effects read the transmitter through it, so that one shared operator meets the same
    filtering on both interfaces. The filter acts on the commands decoded from the HID
    counts, so the sticks' 11-bit steps are smoothed as the body's postures are."""

    def __init__(
        self,
        smoothing_tau_s: float,
        config: TransmitterMappingConfig | None = None,
        channels: ChannelMap | None = None,
    ) -> None:
        if not (math.isfinite(smoothing_tau_s) and 0.0 <= smoothing_tau_s <= 5.0):
            raise ConfigError("transmitter_smoothing_s", "must be in [0, 5] s")
        super().__init__(config, channels)
        self.smoothing_tau_s = smoothing_tau_s
        self._y: list[float] | None = None

    def reset(self, u: np.ndarray | None = None) -> None:
        """Forget the filter (or restart it from ``u``), as the body mapping does."""
        self._y = None if u is None else [float(v) for v in u]

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "smoothing_tau_s": self.smoothing_tau_s}

    def map(self, sample: Timestamped, dt: float) -> MappedCommand:
        mapped = super().map(sample, dt)
        y = first_order(self._y, [float(v) for v in mapped.u], dt, self.smoothing_tau_s)
        self._y = y
        u = np.array(y)
        return dataclasses.replace(mapped, u=u)


def synthetic_pipeline(
    interface: str,
    pilot: CommandPilot,
    *,
    seed: int = 0,
    clock: Callable[[], float] = time.monotonic,
    dt: float = 0.01,
) -> tuple[
    SyntheticBodyParticipant | SyntheticTransmitterParticipant, BodyMapping | TransmitterMapping
]:
    """A synthetic participant for ``interface`` and the mapping that reads its devices.

    For the body a participant is drawn from Table I (:func:`synthetic_ranges`) and calibrated
    through the 13 captured poses (:func:`synthetic_calibration`); the mapping uses the captured
    ranges, the participant moves within its true ones, as with a person.
    """
    if interface == Interface.BODY:
        true_ranges = synthetic_ranges(seed)
        captured = synthetic_calibration(true_ranges, seed=seed).validate()
        body = SyntheticBodyParticipant(pilot, true_ranges, seed=seed, clock=clock, dt=dt)
        return body, BodyMapping(captured)
    if interface == Interface.TRANSMITTER:
        tx = SyntheticTransmitterParticipant(pilot, seed=seed, clock=clock, dt=dt)
        return tx, TransmitterMapping()
    raise ConfigError("interface", f"must be one of {', '.join(INTERFACES)}, got {interface!r}")
