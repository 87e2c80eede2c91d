"""The console's devices: hardware drivers or their simulated twins, one place that owns them.

:class:`DeviceRig` is Qt-free. It builds the input devices a session needs from a
:class:`DeviceConfig`, keeps a short history of every device's samples (for the calibration
plots and the status bar), and hands each run the input source and mapping of its interface.

Modes
-----
``hardware``   LPMS-B2 on a serial port (torso), the OpenXR headset (head yaw and the two
               controllers) and the Taranis over USB. A device that cannot be opened falls back
               to its simulated twin, with a note the console shows.
``simulated``  laptop mode: the keyboard sets :class:`~devices.simulated.VirtualSticks`; the
               transmitter block flies with them directly, and the body block flies a simulated
               person (:class:`~devices.simulated.SyntheticBodyParticipant`) whose postures follow
               the sticks, so the body block still goes device samples -> calibrated body
               mapping -> swarm. During calibration the simulated person holds each pose the
               wizard asks for.
``synthetic``  as ``simulated``, but the synthetic autopilot (:class:`sim.pilot.AutoPilot`) flies
               through the simulated person or the simulated transmitter: a whole session without
               anybody at the keyboard. With ``free_running`` the runs go as fast as the machine
               allows and the simulated devices' clock runs ``time_scale`` times real time
               outside runs (tests, demonstrations).

Threads
-------
One device thread per rig: it steps the simulated person (outside runs; during a run the run
loop steps it after every tick) and copies each device's newest sample into a
:class:`SampleHistory`. Hardware drivers run their own reader threads. ``close()`` stops all of
them and always runs.
"""

from __future__ import annotations

import bisect
import dataclasses
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from core.config import config_from_dict
from core.errors import ConfigError
from devices.base import DeviceError, DeviceUnavailable
from devices.calibration import CalibrationRanges
from devices.lpms import parse_axis
from devices.mapping import (
    BodyMapping,
    BodyMappingConfig,
    Mapping,
    TransmitterMapping,
)
from devices.samples import BodySampleAssembler
from devices.simulated import (
    SyntheticBodyParticipant,
    SyntheticTransmitterParticipant,
    VirtualClock,
    VirtualSticks,
    synthetic_ranges,
)
from sim.config import RHO_MAX, RHO_MIN, V_MAX, YAW_RATE_MAX
from sim.course import Course
from sim.pilot import AutoPilot

log = logging.getLogger(__name__)

MODES = ("hardware", "simulated", "synthetic")
MODE_LABELS = {
    "hardware": "Hardware (LPMS-B2, Quest over OpenXR, Taranis)",
    "simulated": "Simulated devices, keyboard flies (laptop mode)",
    "synthetic": "Synthetic participant (autopilot flies)",
}
DEVICE_KEYS = ("imu", "head", "hands", "transmitter")
DEVICE_LABELS = {
    "imu": "IMU",
    "head": "Headset",
    "hands": "Controllers",
    "transmitter": "Transmitter",
}
HISTORY_S = 12.0  # seconds of samples kept per device
DEGRADED_RATE = 0.9  # a device below this share of its nominal rate shows amber
DEVICE_STEP_S = 0.01  # the simulated devices' sample period (100 Hz)
HARDWARE_POLL_S = 0.004  # the history poller's period with real devices (250 Hz)
REST_SPACING_M = 3.0


@dataclass(frozen=True)
class DeviceConfig:
    """Which devices the console uses. Validated on construction (ConfigError names the field)."""

    mode: str = "simulated"
    imu_port: str = ""  # hardware: the LPMS-B2's serial port (e.g. /dev/rfcomm0 or COM5)
    imu_forward_axis: str = "+z"  # the sensor axis out of the chest
    imu_stream_hz: int = 100
    headset: bool = True  # hardware: track head and hands (and show the FPV) with OpenXR
    person_seed: int = 0  # simulated/synthetic: the simulated person's body (Table I draw)
    pilot_noise: float = 0.02  # synthetic: autopilot command noise (fraction of each range)
    free_running: bool = False  # synthetic: runs as fast as possible
    time_scale: float = 1.0  # free_running: device clock speed outside runs (x real time)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(
                "devices.mode", f"must be one of {', '.join(MODES)}, got {self.mode!r}"
            )
        if not isinstance(self.imu_port, str):
            raise ConfigError("devices.imu_port", "must be text")
        parse_axis(self.imu_forward_axis, "devices.imu_forward_axis")
        if isinstance(self.imu_stream_hz, bool) or not isinstance(self.imu_stream_hz, int):
            raise ConfigError("devices.imu_stream_hz", "must be a whole number of Hz")
        if not 5 <= self.imu_stream_hz <= 400:
            raise ConfigError("devices.imu_stream_hz", "must be in [5, 400] Hz")
        for name in ("headset", "free_running"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"devices.{name}", "must be true or false")
        if isinstance(self.person_seed, bool) or not isinstance(self.person_seed, int):
            raise ConfigError("devices.person_seed", "must be a whole number")
        if not 0.0 <= self.pilot_noise <= 0.5:
            raise ConfigError("devices.pilot_noise", "must be in [0, 0.5]")
        if self.free_running and self.mode != "synthetic":
            raise ConfigError(
                "devices.free_running", "only a synthetic participant can fly faster than real time"
            )
        if not 0.0 < self.time_scale <= 1000.0:
            raise ConfigError("devices.time_scale", "must be in (0, 1000]")
        if self.time_scale != 1.0 and not self.free_running:
            raise ConfigError(
                "devices.time_scale", "needs free_running (real devices run in real time)"
            )

    @property
    def simulated(self) -> bool:
        return self.mode != "hardware"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DeviceConfig:
        return config_from_dict(cls, data, "devices")

    def replace(self, **changes: Any) -> DeviceConfig:
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class DeviceStatus:
    """One device as the status bar shows it."""

    key: str
    label: str
    simulated: bool
    rate_hz: float
    age_s: float  # seconds since the newest sample (inf: none yet)
    stale: bool
    detail: str = ""
    paused: bool = False  # a simulated twin the device thread does not step (a fast run)
    nominal_hz: float | None = None  # the rate the device should deliver (None: not known)
    degraded: bool = False  # below DEGRADED_RATE of nominal, or older than two sample periods


MOTION_NAMES = ("forward", "lateral", "vertical", "yaw rate")


@dataclass(frozen=True)
class InputPreview:
    """What the input of an interface would deliver if a run started now: the RC-style
    "throttle warning" a run start is checked against.

    ``u`` is the command (unsmoothed, deadzones applied) or None when there is no usable sample;
    ``signals`` the raw values it comes from, for the page to show.
    """

    interface: str
    source: str
    u: np.ndarray | None
    signals: dict[str, float]
    problem: str = ""

    @property
    def moving(self) -> list[str]:
        """The motion commands (velocities, yaw rate) that are not zero."""
        if self.u is None:
            return []
        return [n for n, v in zip(MOTION_NAMES, self.u[:4], strict=True) if v != 0.0]

    @property
    def blocking(self) -> str:
        """Why a run must not start on this input now ("" when it may)."""
        if self.problem:
            return self.problem
        if self.moving:
            return (
                f"the {self.interface} input is not neutral ({', '.join(self.moving)} non-zero): "
                "centre the sticks and throttle, or have the participant sit in the neutral posture"
            )
        return ""


class SampleHistory:
    """The recent samples of one device, oldest first; appended by one thread, read by others."""

    def __init__(self, seconds: float = HISTORY_S, maxlen: int = 8192) -> None:
        self.seconds = seconds
        self._samples: deque[Any] = deque(maxlen=maxlen)
        self._lock = threading.Lock()
        self.count = 0

    def append(self, sample: Any) -> None:
        with self._lock:
            self._samples.append(sample)
            self.count += 1
            cutoff = sample.t - self.seconds
            while self._samples and self._samples[0].t < cutoff:
                self._samples.popleft()

    def clear(self) -> None:
        with self._lock:
            self._samples.clear()

    def samples(self) -> list[Any]:
        with self._lock:
            return list(self._samples)

    def window(self, seconds: float) -> list[Any]:
        """The samples of the last ``seconds`` before the newest one."""
        with self._lock:
            items = list(self._samples)
        if not items:
            return []
        times = [s.t for s in items]
        start = bisect.bisect_left(times, times[-1] - seconds)
        return items[start:]

    def newest(self) -> Any:
        with self._lock:
            return self._samples[-1] if self._samples else None

    def span_s(self) -> float:
        """Seconds between the oldest and the newest sample held."""
        with self._lock:
            if len(self._samples) < 2:
                return 0.0
            return float(self._samples[-1].t - self._samples[0].t)

    def rate_hz(self, now: float, span_s: float = 1.0) -> float:
        """Samples per second over the last ``span_s`` seconds before ``now``."""
        with self._lock:
            n = 0
            for s in reversed(self._samples):
                if s.t < now - span_s:
                    break
                n += 1
        return n / span_s


class PosePilot:
    """The command whose inverse body mapping is a calibration pose: the simulated person leans,
    turns or moves the hands to the extreme the pose asks for (``None``: sit relaxed)."""

    COMMANDS: ClassVar[dict[str, tuple[float, float, float, float, float]]] = {
        "torso_neutral": (0.0, 0.0, 0.0, 0.0, REST_SPACING_M),
        "torso_forward": (V_MAX, 0.0, 0.0, 0.0, REST_SPACING_M),
        "torso_backward": (-V_MAX, 0.0, 0.0, 0.0, REST_SPACING_M),
        "torso_left": (0.0, -V_MAX, 0.0, 0.0, REST_SPACING_M),
        "torso_right": (0.0, V_MAX, 0.0, 0.0, REST_SPACING_M),
        "head_neutral": (0.0, 0.0, 0.0, 0.0, REST_SPACING_M),
        "head_left": (0.0, 0.0, 0.0, -YAW_RATE_MAX, REST_SPACING_M),
        "head_right": (0.0, 0.0, 0.0, YAW_RATE_MAX, REST_SPACING_M),
        "separation_min": (0.0, 0.0, 0.0, 0.0, RHO_MIN),
        "separation_max": (0.0, 0.0, 0.0, 0.0, RHO_MAX),
        "height_min": (0.0, 0.0, -V_MAX, 0.0, REST_SPACING_M),
        "height_neutral": (0.0, 0.0, 0.0, 0.0, REST_SPACING_M),
        "height_max": (0.0, 0.0, V_MAX, 0.0, REST_SPACING_M),
    }

    def __init__(self) -> None:
        self.pose: str | None = None

    def command(self, state: Any) -> np.ndarray:
        if self.pose is None:
            return np.array([0.0, 0.0, 0.0, 0.0, REST_SPACING_M])
        return np.array(self.COMMANDS[self.pose])

    def reset(self) -> None:
        """Nothing to forget: the pose is what the wizard shows."""


class SticksPilot:
    """What a person at the keyboard wants: the virtual sticks through the transmitter mapping.

    The simulated person of the body block turns this command into postures, so the keyboard
    flies the body interface through the calibrated body mapping.
    """

    def __init__(self, sticks: VirtualSticks, mapping: TransmitterMapping | None = None) -> None:
        self.sticks = sticks
        self.mapping = mapping or TransmitterMapping(channels=sticks.channels)

    def command(self, state: Any) -> np.ndarray:
        return self.mapping.map(self.sticks.latest(), DEVICE_STEP_S).u

    def reset(self) -> None:
        self.mapping.reset()


class _SwitchPilot:
    """The simulated person's current intention; the rig switches it between pose, sticks and
    autopilot."""

    def __init__(self, pilot: Any) -> None:
        self.pilot = pilot

    def command(self, state: Any) -> np.ndarray:
        return self.pilot.command(state)

    def reset(self) -> None:
        self.pilot.reset()


class RunInput:
    """What the run loop polls during one run, and the mapping to apply.

    ``latest()`` delegates to the source; ``observe(state)``, called by the run loop after every
    tick, lets the simulated person react to the swarm (under the rig's device lock, so the
    device thread never steps it at the same time) and then calls ``on_tick``.
    """

    def __init__(
        self,
        source: Any,
        mapping: Mapping,
        *,
        react: Callable[[Any], None] | None,
        lock: threading.Lock,
        clock: Callable[[], float] | None,
        paced: bool,
        describe: dict[str, Any],
    ) -> None:
        self.source = source
        self.name = str(getattr(source, "name", "input"))
        self.mapping = mapping
        self.clock = clock
        self.paced = paced
        self.on_tick: Callable[[Any], None] | None = None
        self._react = react
        self._lock = lock
        self._describe = describe

    def latest(self) -> Any:
        return self.source.latest()

    def parts(self) -> dict[str, Any]:
        """The devices behind the source, by name (one for the transmitter, three for the body)."""
        parts = getattr(self.source, "parts", None)
        return parts() if callable(parts) else {self.name: self.source}

    def observe(self, state: Any) -> None:
        if self._react is not None:
            with self._lock:
                self._react(state)
        if self.on_tick is not None:
            self.on_tick(state)

    def describe(self) -> dict[str, Any]:
        return dict(self._describe)


class _Device:
    def __init__(
        self, key: str, label: str, source: Any, simulated: bool, detail: str = ""
    ) -> None:
        self.key = key
        self.label = label
        self.source = source
        self.simulated = simulated
        self.detail = detail
        self.history = SampleHistory()
        self.last: Any = None


class DeviceRig:
    """The devices of one console session (see the module docstring)."""

    def __init__(
        self,
        config: DeviceConfig | None = None,
        *,
        body_mapping: BodyMappingConfig | None = None,
        stale_after_s: float = 0.08,
        headset_factory: Callable[[Any], Any] | None = None,
    ) -> None:
        self.config = config or DeviceConfig()
        self.body_mapping = body_mapping or BodyMappingConfig()
        self.stale_after_s = stale_after_s
        self.notes: list[str] = []
        self._lock = threading.Lock()  # steps of the simulated person
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._in_run = False
        self._run_twin: Any = None  # the simulated person the run loop steps
        self._devices: dict[str, _Device] = {}
        self._closers: list[Callable[[], None]] = []
        self.sticks: VirtualSticks | None = None
        self.person: SyntheticBodyParticipant | None = None
        self.transmitter_twin: SyntheticTransmitterParticipant | None = None
        self.person_ranges: CalibrationRanges | None = None
        self._pose_pilot = PosePilot()
        self._body_pilot: _SwitchPilot | None = None
        self._tx_pilot: _SwitchPilot | None = None
        self.headset: Any = None
        self._headset_course: str | None = None
        self._headset_factory = headset_factory
        self.frames: Callable[[], Any] = lambda: None  # the FPV frame source (set by the app)
        cfg = self.config
        if cfg.free_running:
            self.clock: Callable[[], float] = VirtualClock(0.0)
        else:
            self.clock = time.monotonic
        if cfg.mode == "hardware":
            self._build_hardware()
        else:
            self._build_simulated()

    # ---- construction --------------------------------------------------------------------
    def _build_simulated(self) -> None:
        cfg = self.config
        self.sticks = VirtualSticks(clock=self.clock)
        self.person_ranges = synthetic_ranges(cfg.person_seed)
        self._body_pilot = _SwitchPilot(self._pose_pilot)
        self.person = SyntheticBodyParticipant(
            self._body_pilot,
            self.person_ranges,
            mapping=self.body_mapping,
            seed=cfg.person_seed,
            clock=self.clock,
        )
        p = self.person
        label = "simulated" if cfg.mode == "simulated" else "synthetic"
        self._add("imu", f"IMU ({label})", p.imu, True)
        self._add("head", f"Headset ({label})", p.head, True)
        self._add("hands", f"Controllers ({label})", p.hands, True)
        if cfg.mode == "synthetic":
            self._tx_pilot = _SwitchPilot(PosePilot())
            self.transmitter_twin = SyntheticTransmitterParticipant(
                self._tx_pilot, seed=cfg.person_seed, clock=self.clock
            )
            self._add("transmitter", "Transmitter (synthetic)", self.transmitter_twin, True)
        else:
            self._add("transmitter", "Transmitter (keyboard)", self.sticks, True)

    def _build_hardware(self) -> None:
        from devices.lpms import LpmsB2
        from devices.taranis import TaranisTransmitter

        cfg = self.config
        body_ok = True
        if cfg.imu_port:
            imu = LpmsB2(cfg.imu_port, stream_hz=cfg.imu_stream_hz, clock=self.clock)
            imu.start()
            self._closers.append(imu.close)
            self._add("imu", "IMU (LPMS-B2)", imu, False, detail=cfg.imu_port)
        else:
            body_ok = False
            self.notes.append("no IMU port configured: the body block uses the simulated person")
        if cfg.headset and body_ok:
            from sim.course import load_course

            practice = load_course("practice")
            try:
                self.headset = self._open_headset(practice)
                self._headset_course = practice.sha256
            except DeviceUnavailable as exc:
                body_ok = False
                self.notes.append(
                    f"headset unavailable ({exc}): the body block uses the simulated person; FPV on the desktop mirror"
                )
        elif body_ok:
            body_ok = False
            self.notes.append("headset disabled: the body block uses the simulated person")
        if self.headset is not None:
            self._add("head", "Headset (OpenXR)", self.headset.head, False)
            self._add("hands", "Controllers (OpenXR)", self.headset.controllers, False)
        try:
            tx = TaranisTransmitter()
            tx.open()
        except (DeviceUnavailable, OSError) as exc:
            self.notes.append(f"{exc}: the keyboard flies the transmitter block")
            self.sticks = VirtualSticks(clock=self.clock)
            self._add("transmitter", "Transmitter (keyboard)", self.sticks, True)
        else:
            tx.start()
            self._closers.append(tx.close)
            self._add("transmitter", "Transmitter (Taranis)", tx, False)
        if not body_ok:
            # The body block falls back to the simulated person, steered by the keyboard.
            if self.sticks is None:
                self.sticks = VirtualSticks(clock=self.clock)
            imu_dev = self._devices.pop("imu", None)
            if imu_dev is not None:
                self.notes.append("the configured IMU is not used without the headset")
            self.person_ranges = synthetic_ranges(self.config.person_seed)
            self._body_pilot = _SwitchPilot(self._pose_pilot)
            self.person = SyntheticBodyParticipant(
                self._body_pilot,
                self.person_ranges,
                mapping=self.body_mapping,
                seed=self.config.person_seed,
                clock=self.clock,
            )
            self._add("imu", "IMU (simulated)", self.person.imu, True)
            self._add("head", "Headset (simulated)", self.person.head, True)
            self._add("hands", "Controllers (simulated)", self.person.hands, True)
        for note in self.notes:
            log.warning("devices: %s", note)

    def _open_headset(self, course: Course) -> Any:
        if self._headset_factory is not None:
            return self._headset_factory(course)
        from devices.openxr import open_headset

        return open_headset(course, lambda: self.frames())

    def prepare_course(self, course: Course) -> None:
        """Hardware: the headset shows ``course`` (its session is reopened for a new course,
        between runs; the tracking space, and so the calibration, stays the same)."""
        if self.headset is None or self._in_run:
            return
        if self._headset_course == course.sha256:
            return
        try:
            self.headset.stop()
        except DeviceError as exc:
            log.warning("headset stop: %s", exc)
        try:
            self.headset = self._open_headset(course)
        except DeviceUnavailable as exc:
            self.headset = None
            self.notes.append(f"headset lost when switching to {course.id}: {exc}")
            log.error("headset unavailable: %s", exc)
            return
        self._headset_course = course.sha256
        self._devices["head"].source = self.headset.head
        self._devices["hands"].source = self.headset.controllers

    def _add(self, key: str, label: str, source: Any, simulated: bool, detail: str = "") -> None:
        self._devices[key] = _Device(key, label, source, simulated, detail)

    # ---- life cycle ----------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="device-rig", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the device thread and every driver (always safe to call again)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            if self._thread.is_alive():
                log.error("the device thread did not stop")
            self._thread = None
        if self.headset is not None:
            try:
                self.headset.stop()
            except DeviceError as exc:
                log.warning("headset stop: %s", exc)
            self.headset = None
        while self._closers:
            closer = self._closers.pop()
            try:
                closer()
            except (DeviceError, OSError) as exc:
                log.warning("closing a device: %s", exc)

    def __enter__(self) -> DeviceRig:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _twins(self) -> list[Any]:
        return [p for p in (self.person, self.transmitter_twin) if p is not None]

    def _run(self) -> None:
        twins = self._twins()
        step = DEVICE_STEP_S if twins else HARDWARE_POLL_S
        period = step / self.config.time_scale if self.config.free_running else step
        advance = getattr(self.clock, "advance", None) if self.config.free_running else None
        next_t = time.monotonic()
        while not self._stop.is_set():
            fast_run = advance is not None and self._in_run
            if twins and not fast_run:
                # A free-running run owns the virtual clock; the idle twins wait for its end.
                with self._lock:
                    if not self._in_run and advance is not None:
                        advance(DEVICE_STEP_S)
                    for twin in twins:
                        if twin is not self._run_twin:
                            twin.observe(None)
            self._collect()
            next_t += DEVICE_STEP_S if fast_run else period
            wait = next_t - time.monotonic()
            if wait < -0.25:  # stalled (a slow machine): restart the schedule
                next_t = time.monotonic()
                wait = 0.0
            if wait > 0:
                self._stop.wait(wait)

    def _collect(self) -> None:
        for dev in self._devices.values():
            s = dev.source.latest()
            if s is not None and s is not dev.last:
                dev.last = s
                dev.history.append(s)

    # ---- what the console reads ---------------------------------------------------------------
    @property
    def keys(self) -> list[str]:
        return [k for k in DEVICE_KEYS if k in self._devices]

    def history(self, key: str) -> SampleHistory:
        return self._devices[key].history

    def source(self, key: str) -> Any:
        """The device (driver or twin) behind ``key``."""
        return self._devices[key].source

    def label(self, key: str) -> str:
        return self._devices[key].label

    def status(self) -> list[DeviceStatus]:
        now = self.clock()
        out = []
        fast_run = self.config.free_running and self._in_run
        run_sources = self._run_sources()
        for key in self.keys:
            dev = self._devices[key]
            paused = fast_run and dev.simulated and dev.source not in run_sources
            newest = dev.source.latest()
            age = math.inf if newest is None else max(0.0, now - newest.t)
            detail = dev.detail
            st = getattr(dev.source, "status", None)
            if isinstance(st, str) and st:
                detail = f"{detail} {st}".strip()
            nominal = self._nominal_hz(dev)
            rate = dev.history.rate_hz(now)
            stale = age > self.stale_after_s and not paused
            degraded = False
            # A free-running run steps the devices on a virtual clock: no rate to judge then.
            judged = nominal and not paused and not stale and not fast_run
            if judged and dev.history.span_s() >= 1.0:
                degraded = rate < DEGRADED_RATE * nominal or age > 2.0 / nominal
            if degraded:
                detail = f"{detail} below its nominal {nominal:.0f} Hz".strip()
            out.append(
                DeviceStatus(
                    key=key,
                    label=dev.label,
                    simulated=dev.simulated,
                    rate_hz=rate,
                    age_s=age,
                    stale=stale,
                    detail=detail,
                    paused=paused,
                    nominal_hz=nominal,
                    degraded=degraded,
                )
            )
        return out

    def _nominal_hz(self, dev: _Device) -> float | None:
        """The rate ``dev`` should show in its history: a driver's own nominal rate, else the
        device thread's sampling rate for the simulated twins."""
        nominal = getattr(dev.source, "nominal_hz", None)
        if nominal:
            return float(nominal)
        return 1.0 / DEVICE_STEP_S if dev.simulated else None

    def _run_sources(self) -> list[Any]:
        """The device sources the current run reads (the twin the run loop steps)."""
        twin = self._run_twin
        if twin is None:
            return []
        if twin is self.person:
            return [twin.imu, twin.head, twin.hands]
        return [twin]

    def describe(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "config": self.config.to_dict(),
            "devices": {k: self._devices[k].label for k in self.keys},
            "notes": list(self.notes),
        }
        if self.person_ranges is not None:
            d["simulated_person"] = {
                "ranges": self.person_ranges.to_dict(),
                "seed": self.config.person_seed,
            }
        return d

    @property
    def body_simulated(self) -> bool:
        return self.person is not None

    @property
    def uses_keyboard(self) -> bool:
        """True when the keyboard steers a run (laptop mode or a missing transmitter)."""
        return self.sticks is not None and self.config.mode != "synthetic"

    def assume_pose(self, pose: str | None) -> None:
        """Calibration: the simulated person takes ``pose`` (no effect on a real participant)."""
        if pose is not None and pose not in PosePilot.COMMANDS:
            raise ValueError(f"unknown pose {pose!r}")
        self._pose_pilot.pose = pose

    # ---- runs ----------------------------------------------------------------------------
    def run_input(
        self,
        interface: str,
        course: Course,
        *,
        ranges: CalibrationRanges | None = None,
        seed: int = 0,
        n_agents: int = 15,
    ) -> RunInput:
        """The input source and mapping of a run of ``interface`` on ``course``; the rig is then
        in a run until :meth:`end_run`."""
        if self._in_run:
            raise RuntimeError("a run is in progress")
        cfg = self.config
        paced = not cfg.free_running
        react = None
        describe: dict[str, Any] = {"devices": self.describe()}
        if interface == "body":
            if ranges is None:
                raise ConfigError(
                    "calibration", "the body interface needs the participant's calibration"
                )
            mapping: Mapping = BodyMapping(ranges, self.body_mapping)
            if self.person is not None:
                p = self.person
                pilot: Any
                if cfg.mode == "synthetic":
                    pilot = AutoPilot(course, seed=seed, noise=cfg.pilot_noise, n_agents=n_agents)
                    describe["pilot"] = {"kind": "auto", "seed": seed, "noise": cfg.pilot_noise}
                else:
                    assert self.sticks is not None
                    pilot = SticksPilot(self.sticks)
                    describe["pilot"] = {"kind": "keyboard"}
                assert self._body_pilot is not None
                with self._lock:
                    self._run_twin = p
                    self._body_pilot.pilot = pilot
                    p.reset()
                source: Any = BodySampleAssembler(
                    p.imu, p.head, p.hands, ranges.inclination(), self.clock
                )
                source.name = "body (simulated)"
                react = p.observe
                describe["person"] = p.describe()
            else:
                source = self._body_assembler(ranges)
        elif interface == "transmitter":
            tx_dev = self._devices["transmitter"]
            mapping = TransmitterMapping(channels=getattr(tx_dev.source, "channels", None))
            if self.transmitter_twin is not None:
                pilot = AutoPilot(course, seed=seed, noise=cfg.pilot_noise, n_agents=n_agents)
                assert self._tx_pilot is not None
                with self._lock:
                    self._run_twin = self.transmitter_twin
                    self._tx_pilot.pilot = pilot
                    self.transmitter_twin.reset()
                react = self.transmitter_twin.observe
                describe["pilot"] = {"kind": "auto", "seed": seed, "noise": cfg.pilot_noise}
                describe["person"] = self.transmitter_twin.describe()
            source = tx_dev.source
        else:
            raise ConfigError("interface", f"unknown interface {interface!r}")
        self._in_run = True
        return RunInput(
            source,
            mapping,
            react=react,
            lock=self._lock,
            clock=self.clock,
            paced=paced,
            describe=describe,
        )

    def _body_assembler(self, ranges: CalibrationRanges) -> BodySampleAssembler:
        """The body sample of the rig's IMU, headset and controllers (hardware)."""
        dev = self._devices
        return BodySampleAssembler(
            dev["imu"].source,
            dev["head"].source,
            dev["hands"].source,
            ranges.inclination(),
            self.clock,
        )

    def neutral_inputs(self) -> None:
        """Let go of every keyboard control (run start and end, focus lost): see
        :meth:`devices.simulated.VirtualSticks.neutral`."""
        if self.sticks is not None:
            self.sticks.neutral()

    def preview(self, interface: str, ranges: CalibrationRanges | None = None) -> InputPreview:
        """What a run of ``interface`` would be given now (see :class:`InputPreview`)."""
        if interface == "transmitter":
            dev = self._devices["transmitter"]
            sample = dev.source.latest()
            if sample is None:
                return InputPreview(interface, dev.label, None, {}, f"{dev.label}: no sample yet")
            tx = TransmitterMapping(channels=getattr(dev.source, "channels", None))
            u = tx.map(sample, DEVICE_STEP_S).u
            signals = dict(zip(tx.signal_columns, tx.signals(sample), strict=True))
            return InputPreview(interface, dev.label, np.asarray(u, dtype=float), signals)
        if interface != "body":
            raise ConfigError("interface", f"unknown interface {interface!r}")
        if self.person is not None and self.uses_keyboard and self.sticks is not None:
            # Laptop mode: the simulated person will do what the keyboard says.
            sticks = SticksPilot(self.sticks)
            u = sticks.command(None)
            names = ("forward", "lateral", "throttle", "yaw", "knob")
            signals = dict(zip(names, self.sticks.sticks().as_tuple(), strict=True))
            return InputPreview(interface, "keyboard (simulated person)", u, signals)
        if ranges is None:
            return InputPreview(interface, "body", None, {}, "no calibration yet")
        sample = self._body_assembler(ranges).latest()
        if sample is None:
            return InputPreview(
                interface, "body", None, {}, "body: no sample from every device yet"
            )
        body = BodyMapping(ranges, self.body_mapping)
        try:
            u = np.asarray(body.raw_command(sample), dtype=float)
            signals = dict(zip(body.signal_columns, body.signals(sample), strict=True))
        except (ValueError, TypeError) as exc:
            return InputPreview(interface, "body", None, {}, f"body: unusable sample ({exc})")
        if not np.all(np.isfinite(u)):
            return InputPreview(interface, "body", None, signals, "body: non-finite command")
        return InputPreview(interface, "body", u, signals)

    def end_run(self) -> None:
        """Back to calibration/idle behaviour: the simulated people sit relaxed."""
        with self._lock:
            if self._body_pilot is not None:
                self._body_pilot.pilot = self._pose_pilot
            if self._tx_pilot is not None:
                self._tx_pilot.pilot = PosePilot()
            self._pose_pilot.pose = None
            self._in_run = False
            self._run_twin = None

    @property
    def in_run(self) -> bool:
        return self._in_run
