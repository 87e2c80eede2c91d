"""The console's devices: hardware drivers or their simulated twins, one place that owns them.

:class:`DeviceRig` is Qt-free. It builds the input devices a session needs from a
:class:`DeviceConfig` and the table of device kinds (:data:`DEVICE_KINDS`: for each kind its
hardware driver, its simulated twin, its label and its nominal rate, after qudi's hardware and
dummy modules), keeps a short :class:`~devices.common.history.SampleHistory` of every device's samples
(for the calibration plots and the status bar), and hands each run the input source and mapping
of its interface (:class:`~devices.runinput.RunInput`).

Modes
-----
``hardware``   LPMS-B2 on a serial port (torso), the OpenXR headset (head yaw and the two
               controllers) and the Taranis over USB. A device that cannot be opened falls back
               to its simulated twin, with a note the console shows; the three body devices fall
               back together, because the body sample is assembled from all three.
``simulated``  laptop mode: the keyboard sets :class:`~devices.twins.simulated.VirtualSticks`; the
               transmitter block flies with them directly, and the body block flies a simulated
               person (:class:`~devices.twins.simulated.SyntheticBodyParticipant`) whose postures follow
               the sticks, so the body block still goes device samples -> calibrated body
               mapping -> swarm. During calibration the simulated person holds each pose the
               wizard asks for (:mod:`devices.twins.pilots`).
``synthetic``  as ``simulated``, but the synthetic autopilot (:class:`sim.pilot.AutoPilot`) flies
               through the simulated person or the simulated transmitter: a whole session without
               anybody at the keyboard. With ``free_running`` the runs go as fast as the machine
               allows and the simulated devices' clock runs ``time_scale`` times real time
               outside runs (tests, demonstrations).

Threads
-------
One device thread per rig (a :class:`~devices.common.sources.ReaderThread`): it steps the simulated
person (outside runs; during a run the run loop steps it after every tick) and copies each
device's newest sample into its history. Hardware drivers run their own reader threads.
``close()`` stops all of them and always runs.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, cast

import numpy as np

from core.config import from_table
from core.errors import ConfigError
from core.kinds import Interface
from devices.body.calibration import CalibrationRanges
from devices.body.mapping import BodyMapping, BodyMappingConfig, Mapping, TransmitterMapping
from devices.body.samples import BodySampleAssembler
from devices.common.base import (
    BodySample,
    ControllerSample,
    DeviceError,
    DeviceSample,
    DeviceUnavailable,
    HeadSample,
    ImuSample,
    TransmitterSample,
)
from devices.common.history import SampleHistory
from devices.common.sources import InputSource, ReaderThread
from devices.common.status import DEGRADED_RATE, DeviceStatus
from devices.imu.config import ImuConfig
from devices.model.channels import ChannelMap
from devices.runinput import InputPreview, RunInput
from devices.twins.pilots import DEVICE_STEP_S, PosePilot, SticksPilot, SwitchPilot, run_pilot
from devices.twins.simulated import (
    SyntheticBodyParticipant,
    SyntheticTransmitterParticipant,
    VirtualClock,
    VirtualSticks,
    synthetic_ranges,
)
from sim.course import Course

__all__ = [
    "DEVICE_KINDS",
    "MODES",
    "MODE_LABELS",
    "DeviceConfig",
    "DeviceKind",
    "DeviceRig",
    "RunInput",  # the run job's input, built here (defined in devices.runinput)
]

log = logging.getLogger(__name__)

MODES = ("hardware", "simulated", "synthetic")
MODE_LABELS = {
    "hardware": "Hardware (LPMS-B2, Quest over OpenXR, Taranis)",
    "simulated": "Simulated devices, keyboard flies (laptop mode)",
    "synthetic": "Synthetic participant (autopilot flies)",
}
HARDWARE_POLL_S = 0.004  # the history poller's period with real devices (250 Hz)


@dataclass(frozen=True)
class DeviceConfig:
    """Which devices the console uses. Validated on construction (ConfigError names the field)."""

    mode: str = "simulated"
    imu: ImuConfig = field(default_factory=ImuConfig)  # hardware: the LPMS-B2 ([devices.imu])
    transmitter_channels: dict[str, Any] | None = None  # ChannelMap.to_dict() (None: RETA)
    headset: bool = True  # hardware: track head and hands (and show the FPV) with OpenXR
    person_seed: int = 0  # simulated/synthetic: the simulated person's body (Table I draw)
    pilot_noise: float = 0.02  # synthetic: autopilot command noise (fraction of each range)
    free_running: bool = False  # synthetic: runs as fast as possible
    time_scale: float = 1.0  # free_running: device clock speed outside runs (x real time)

    def __post_init__(self) -> None:
        # The IMU's settings check themselves (ImuConfig), the channel map its own.
        if self.mode not in MODES:
            raise ConfigError(
                "devices.mode", f"must be one of {', '.join(MODES)}, got {self.mode!r}"
            )
        if self.transmitter_channels is not None:
            self.channel_map()  # validates
        if not 0.0 <= self.pilot_noise <= 0.5:
            raise ConfigError("devices.pilot_noise", "must be in [0, 0.5]")
        self._check_clock()

    def _check_clock(self) -> None:
        """Only a synthetic participant runs faster than real time, and only free-running."""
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

    def channel_map(self) -> ChannelMap:
        """The transmitter's channel map (the radio's RETA default when none is set)."""
        if self.transmitter_channels is None:
            return ChannelMap()
        return ChannelMap.from_dict(dict(self.transmitter_channels))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DeviceConfig:
        return from_table(cls, data, "devices")

    def replace(self, **changes: Any) -> DeviceConfig:
        return dataclasses.replace(self, **changes)


class Tracking(Protocol):
    """The headset session as the rig uses it (:class:`devices.headset.openxr.HeadsetSession`)."""

    @property
    def head(self) -> InputSource[HeadSample]: ...

    @property
    def controllers(self) -> InputSource[ControllerSample]: ...

    def stop(self) -> object: ...


@dataclass(frozen=True)
class DeviceKind:
    """One kind of input device: its hardware driver and the simulated twin that stands in for
    it, chosen by :attr:`DeviceConfig.mode` (qudi's hardware module and its dummy).

    ``open_driver`` opens the hardware or raises :class:`~devices.common.base.DeviceUnavailable` whose
    message is the console's note; ``twin`` returns the twin, built on first use. Labels read
    ``"<label> (<driver>)"`` for hardware and ``"<label> (<twin_kind>)"`` for a twin, where a
    synthetic session's twins are ``synthetic``. ``nominal_hz`` is the rate the hardware should
    deliver where its driver does not say (None: it varies, e.g. with the headset's display).
    """

    key: str
    label: str
    interface: Interface
    driver: str
    open_driver: Callable[[DeviceRig], InputSource[DeviceSample]]
    twin_kind: str
    twin: Callable[[DeviceRig], InputSource[DeviceSample]]
    nominal_hz: float | None = None


# fmt: off
_BODY, _TX = Interface.BODY, Interface.TRANSMITTER
DEVICE_KINDS: dict[str, DeviceKind] = {k.key: k for k in (
    #          key            label          interface  driver     open the driver
    #          twin_kind      the twin (built on first use)
    DeviceKind("imu",         "IMU",         _BODY,     "LPMS-B2", lambda rig: rig.open_imu(),
               "simulated",   lambda rig: rig.person_twin().imu,
               nominal_hz=100.0),  # the default stream rate; the driver reports the one set
    DeviceKind("head",        "Headset",     _BODY,     "OpenXR",  lambda rig: rig.open_tracking().head,
               "simulated",   lambda rig: rig.person_twin().head),
    DeviceKind("hands",       "Controllers", _BODY,     "OpenXR",  lambda rig: rig.open_tracking().controllers,
               "simulated",   lambda rig: rig.person_twin().hands),
    DeviceKind("transmitter", "Transmitter", _TX,       "Taranis", lambda rig: rig.open_transmitter(),
               "keyboard",    lambda rig: rig.transmitter_stand_in()),
)}
# fmt: on
"""The device kinds, in the order the console lists them."""


class _Device:
    """One device of the rig: the source behind a kind, and what the rig keeps about it."""

    def __init__(
        self,
        kind: DeviceKind,
        label: str,
        source: InputSource[DeviceSample],
        simulated: bool,
        detail: str = "",
    ) -> None:
        self.kind = kind
        self.label = label
        self.source = source
        self.simulated = simulated
        self.detail = detail
        self.history: SampleHistory[DeviceSample] = SampleHistory()
        self.last: DeviceSample | None = None


class _DeviceThread(ReaderThread):
    """The rig's device thread: steps the idle simulated people and fills the histories, on a
    drift-free schedule (DEVICE_STEP_S with twins, HARDWARE_POLL_S with hardware only)."""

    def __init__(self, rig: DeviceRig) -> None:
        super().__init__("device-rig", join_timeout_s=5.0)
        self._rig = rig
        self._next_t = 0.0

    def setup(self) -> None:
        rig = self._rig
        cfg = rig.config
        self._twins = rig._twins()
        step = DEVICE_STEP_S if self._twins else HARDWARE_POLL_S
        self._period = step / cfg.time_scale if cfg.free_running else step
        self._advance = getattr(rig.clock, "advance", None) if cfg.free_running else None
        self._next_t = time.monotonic()

    def run_once(self) -> None:
        rig = self._rig
        fast_run = self._advance is not None and rig.in_run
        if self._twins and not fast_run:
            # A free-running run owns the virtual clock; the idle twins wait for its end.
            with rig._lock:
                if not rig.in_run and self._advance is not None:
                    self._advance(DEVICE_STEP_S)
                for twin in self._twins:
                    if twin is not rig._run_twin:
                        twin.observe(None)
        rig._collect()
        self._next_t += DEVICE_STEP_S if fast_run else self._period
        wait = self._next_t - time.monotonic()
        if wait < -0.25:  # stalled (a slow machine): restart the schedule
            self._next_t = time.monotonic()
            wait = 0.0
        if wait > 0:
            self.sleep(wait)


def _with_source_status(detail: str, source: object) -> str:
    """A device's detail with its driver's own status line, when it has one."""
    st = getattr(source, "status", None)
    if isinstance(st, str) and st:
        return f"{detail} {st}".strip()
    return detail


def _below_nominal(
    history: SampleHistory[DeviceSample], rate: float, age: float, nominal: float | None
) -> bool:
    """Whether a device with a nominal rate and at least a second of history delivers below
    :data:`DEGRADED_RATE` of it or has not sent for two nominal periods."""
    if nominal and history.span_s() >= 1.0:
        return rate < DEGRADED_RATE * nominal or age > 2.0 / nominal
    return False


class DeviceRig:
    """The devices of one console session (see the module docstring)."""

    def __init__(
        self,
        config: DeviceConfig | None = None,
        *,
        body_mapping: BodyMappingConfig | None = None,
        stale_after_s: float = 0.08,
        headset_factory: Callable[[Course], Tracking] | None = None,
        sticks_state: Path | str | None = None,
    ) -> None:
        self.config = config or DeviceConfig()
        # The keyboard sticks' knob and throttle across restarts (VirtualSticks' state_file):
        # the console passes its results root's STICKS_STATE_NAME, so a rebuilt rig or a
        # restarted console keeps the spacing the participant had.
        self.sticks_state = Path(sticks_state) if sticks_state is not None else None
        self.body_mapping = body_mapping or BodyMappingConfig()
        self.stale_after_s = stale_after_s
        self.notes: list[str] = []
        self._lock = threading.Lock()  # steps of the simulated person
        self._thread = _DeviceThread(self)
        self._in_run = False
        self._run_twin: SyntheticBodyParticipant | SyntheticTransmitterParticipant | None = None
        self._devices: dict[str, _Device] = {}
        self._closers: list[Callable[[], None]] = []
        self.sticks: VirtualSticks | None = None
        self.person: SyntheticBodyParticipant | None = None
        self.transmitter_twin: SyntheticTransmitterParticipant | None = None
        self.person_ranges: CalibrationRanges | None = None
        self._pose_pilot = PosePilot()
        self._body_pilot: SwitchPilot | None = None
        self._tx_pilot: SwitchPilot | None = None
        self.headset: Tracking | None = None
        self._headset_course: str | None = None
        self._headset_factory = headset_factory
        # The FPV frame source the headset draws from (set by the app): a callable returning the
        # newest FrameInput, or a run's sim.frames.DisplayFeed (which logs the frames).
        self.frames: Any = lambda: None
        if self.config.free_running:
            self.clock: Callable[[], float] = VirtualClock(0.0)
        else:
            self.clock = time.monotonic
        self._build()

    # ---- construction --------------------------------------------------------------------
    def _build(self) -> None:
        """Each interface's devices from :data:`DEVICE_KINDS`: the hardware drivers in hardware
        mode, falling back to the twins of the whole interface when one cannot be opened."""
        hardware = self.config.mode == "hardware"
        twin_word = "synthetic" if self.config.mode == "synthetic" else None
        for interface in Interface:
            kinds = [k for k in DEVICE_KINDS.values() if k.interface == interface]
            drivers = self._open_drivers(kinds) if hardware else None
            for kind in kinds:
                if drivers is not None:
                    driver = drivers[kind.key]
                    detail = str(getattr(driver, "port_name", None) or "")  # the IMU's port
                    label = f"{kind.label} ({kind.driver})"
                    device = _Device(kind, label, driver, False, detail)
                else:
                    label = f"{kind.label} ({twin_word or kind.twin_kind})"
                    device = _Device(kind, label, kind.twin(self), True)
                self._devices[kind.key] = device
        for note in self.notes:
            log.warning("devices: %s", note)

    def _open_drivers(self, kinds: list[DeviceKind]) -> dict[str, InputSource[DeviceSample]] | None:
        """The drivers of one interface's devices, or None (with notes) when one is missing."""
        opened: dict[str, InputSource[DeviceSample]] = {}
        for kind in kinds:
            try:
                opened[kind.key] = kind.open_driver(self)
            except DeviceUnavailable as exc:
                self.notes.append(str(exc))
                for key in opened:
                    self.notes.append(
                        f"the configured {DEVICE_KINDS[key].label} is not used without the "
                        f"{kind.label.lower()}"
                    )
                return None
        return opened

    def open_imu(self) -> InputSource[DeviceSample]:
        """The LPMS-B2 on the configured port, its reader running (closed by :meth:`close`)."""
        from devices.imu.lpms import LpmsB2

        cfg = self.config.imu
        if not cfg.port:
            raise DeviceUnavailable(
                "no IMU port configured: the body block uses the simulated person"
            )
        imu = LpmsB2(cfg.port, sensor_id=cfg.sensor_id, stream_hz=cfg.stream_hz, clock=self.clock)
        imu.start()
        self._closers.append(imu.close)
        return imu

    def open_tracking(self) -> Tracking:
        """The headset session behind the head and the controllers, opened once (on the practice
        course; :meth:`prepare_course` shows another)."""
        if self.headset is not None:
            return self.headset
        if not self.config.headset:
            raise DeviceUnavailable("headset disabled: the body block uses the simulated person")
        from sim.course import load_course

        practice = load_course("practice")
        try:
            self.headset = self._open_headset(practice)
        except DeviceUnavailable as exc:
            raise DeviceUnavailable(
                f"headset unavailable ({exc}): the body block uses the simulated person; FPV on the desktop mirror"
            ) from exc
        self._headset_course = practice.sha256
        return self.headset

    def open_transmitter(self) -> InputSource[DeviceSample]:
        """The Taranis over USB, its reader running (closed by :meth:`close`)."""
        from devices.transmitter.taranis import TaranisTransmitter

        try:
            tx = TaranisTransmitter(channels=self.config.channel_map())
            tx.open()
        except (DeviceUnavailable, OSError) as exc:
            raise DeviceUnavailable(f"{exc}: the keyboard flies the transmitter block") from exc
        tx.start()
        self._closers.append(tx.close)
        return tx

    def keyboard(self) -> VirtualSticks:
        """The virtual sticks, created with the first twin that needs them (their knob and
        throttle restored from ``sticks_state`` when the rig has one)."""
        if self.sticks is None:
            self.sticks = VirtualSticks(clock=self.clock, state_file=self.sticks_state)
        return self.sticks

    def person_twin(self) -> SyntheticBodyParticipant:
        """The simulated person wearing the three body devices (built once; the keyboard steers
        it outside synthetic sessions)."""
        if self.person is None:
            cfg = self.config
            self.keyboard()
            self.person_ranges = synthetic_ranges(cfg.person_seed)
            self._body_pilot = SwitchPilot(self._pose_pilot)
            self.person = SyntheticBodyParticipant(
                self._body_pilot,
                self.person_ranges,
                mapping=self.body_mapping,
                seed=cfg.person_seed,
                clock=self.clock,
            )
        return self.person

    def transmitter_stand_in(self) -> InputSource[DeviceSample]:
        """What flies the transmitter block without a radio: the synthetic participant in a
        synthetic session, else the keyboard's sticks."""
        if self.config.mode != "synthetic":
            return self.keyboard()
        if self.transmitter_twin is None:
            self._tx_pilot = SwitchPilot(PosePilot())
            self.transmitter_twin = SyntheticTransmitterParticipant(
                self._tx_pilot, seed=self.config.person_seed, clock=self.clock
            )
        return self.transmitter_twin

    def _open_headset(self, course: Course) -> Tracking:
        if self._headset_factory is not None:
            return self._headset_factory(course)
        from devices.headset.openxr import open_headset
        from sim.frames import ForwardingFeed

        return open_headset(course, ForwardingFeed(lambda: self.frames))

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

    # ---- life cycle ----------------------------------------------------------------------
    def start(self) -> None:
        """Run the device thread (nothing happens while it runs)."""
        self._thread.start()

    def close(self) -> None:
        """Stop the device thread and every driver (always safe to call again); the keyboard
        sticks' knob and throttle are saved to ``sticks_state`` first."""
        self._thread.stop()
        if self.sticks is not None:
            self.sticks.save()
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

    def _twins(self) -> list[SyntheticBodyParticipant | SyntheticTransmitterParticipant]:
        return [p for p in (self.person, self.transmitter_twin) if p is not None]

    def _collect(self) -> None:
        for dev in self._devices.values():
            s = dev.source.latest()
            if s is not None and s is not dev.last:
                dev.last = s
                dev.history.append(s)

    # ---- what the console reads ---------------------------------------------------------------
    @property
    def keys(self) -> list[str]:
        return [k for k in DEVICE_KINDS if k in self._devices]

    def history(self, key: str) -> SampleHistory[DeviceSample]:
        return self._devices[key].history

    def source(self, key: str) -> InputSource[DeviceSample]:
        """The device (driver or twin) behind ``key``."""
        return self._devices[key].source

    def transmitter_source(self) -> InputSource[TransmitterSample]:
        """The transmitter (the Taranis or its stand-in), typed as the samples it delivers
        (its kind in :data:`DEVICE_KINDS` says so; :meth:`source` cannot)."""
        return cast("InputSource[TransmitterSample]", self.source("transmitter"))

    def label(self, key: str) -> str:
        return self._devices[key].label

    def status(self) -> list[DeviceStatus]:
        now = self.clock()
        fast_run = self.config.free_running and self._in_run
        run_sources = self._run_sources()
        return [self._device_status(key, now, fast_run, run_sources) for key in self.keys]

    def _device_status(
        self, key: str, now: float, fast_run: bool, run_sources: list[object]
    ) -> DeviceStatus:
        """One device's line: a twin the current free-running run does not step is paused; the
        rate is judged only on the wall clock, for a device neither paused nor stale."""
        dev = self._devices[key]
        paused = fast_run and dev.simulated and dev.source not in run_sources
        newest = dev.source.latest()
        age = math.inf if newest is None else max(0.0, now - newest.t)
        detail = _with_source_status(dev.detail, dev.source)
        nominal = self._nominal_hz(dev)
        rate = dev.history.rate_hz(now)
        stale = age > self.stale_after_s and not paused
        # A free-running run steps the devices on a virtual clock: no rate to judge then.
        judged = not paused and not stale and not fast_run
        degraded = judged and _below_nominal(dev.history, rate, age, nominal)
        if degraded:
            detail = f"{detail} below its nominal {nominal:.0f} Hz".strip()
        # A driver's own word that it delivers badly (the headset: missed display frames).
        problem = getattr(dev.source, "problem", None)
        text = problem() if judged and callable(problem) else ""
        if text:
            degraded = True
            detail = f"{detail} {text}".strip()
        return DeviceStatus(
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

    def _nominal_hz(self, dev: _Device) -> float | None:
        """The rate ``dev`` should show in its history: a driver's own nominal rate, else the
        device thread's sampling rate for the simulated twins, else the kind's."""
        nominal = getattr(dev.source, "nominal_hz", None)
        if nominal:
            return float(nominal)
        return 1.0 / DEVICE_STEP_S if dev.simulated else dev.kind.nominal_hz

    def _run_sources(self) -> list[object]:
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
        in a run until :meth:`end_run`. A simulated participant behind the interface gets the
        run's pilot (:func:`devices.twins.pilots.run_pilot`) and reacts to the swarm every tick."""
        if self._in_run:
            raise RuntimeError("a run is in progress")
        cfg = self.config
        describe: dict[str, Any] = {"devices": self.describe()}
        source: InputSource[BodySample | DeviceSample]
        mapping: Mapping
        twin: SyntheticBodyParticipant | SyntheticTransmitterParticipant | None
        if interface == Interface.BODY:
            if ranges is None:
                raise ConfigError(
                    "calibration", "the body interface needs the participant's calibration"
                )
            mapping = BodyMapping(ranges, self.body_mapping)
            body = self._body_assembler(ranges)
            if self.person is not None:
                body.name = "body (simulated)"
            source, twin, switch = body, self.person, self._body_pilot
        elif interface == Interface.TRANSMITTER:
            tx = self._devices["transmitter"].source
            mapping = TransmitterMapping(channels=getattr(tx, "channels", None))
            source, twin, switch = tx, self.transmitter_twin, self._tx_pilot
        else:
            raise ConfigError("interface", f"unknown interface {interface!r}")
        react = None
        if twin is not None and switch is not None:
            pilot, describe["pilot"] = run_pilot(
                cfg.mode == "synthetic",
                course,
                self.sticks,
                seed=seed,
                noise=cfg.pilot_noise,
                n_agents=n_agents,
            )
            with self._lock:
                self._run_twin = twin
                switch.pilot = pilot
                twin.reset()
            react = twin.observe
            describe["person"] = twin.describe()
        self._in_run = True
        return RunInput(
            source,
            mapping,
            react=react,
            lock=self._lock,
            clock=self.clock,
            paced=not cfg.free_running,
            describe=describe,
        )

    def _body_assembler(self, ranges: CalibrationRanges) -> BodySampleAssembler:
        """The body sample of the rig's IMU, headset and controllers (hardware or twins)."""
        dev = self._devices  # each kind's source delivers that kind's samples (DEVICE_KINDS)
        return BodySampleAssembler(
            cast("InputSource[ImuSample]", dev["imu"].source),
            cast("InputSource[HeadSample]", dev["head"].source),
            cast("InputSource[ControllerSample]", dev["hands"].source),
            ranges.inclination(),
            self.clock,
        )

    def neutral_inputs(self) -> None:
        """Let go of every keyboard control (run start and end, focus lost): see
        :meth:`devices.twins.simulated.VirtualSticks.neutral`."""
        if self.sticks is not None:
            self.sticks.neutral()

    def preview(self, interface: str, ranges: CalibrationRanges | None = None) -> InputPreview:
        """What a run of ``interface`` would be given now (see :class:`InputPreview`)."""
        if interface == Interface.TRANSMITTER:
            dev = self._devices["transmitter"]
            sample = dev.source.latest()
            if not isinstance(sample, TransmitterSample):  # None: nothing has arrived yet
                return InputPreview(interface, dev.label, None, {}, f"{dev.label}: no sample yet")
            tx = TransmitterMapping(channels=getattr(dev.source, "channels", None))
            u = tx.map(sample, DEVICE_STEP_S).u
            signals = dict(zip(tx.signal_columns, tx.signals(sample), strict=True))
            return InputPreview(interface, dev.label, np.asarray(u, dtype=float), signals)
        if interface != Interface.BODY:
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
        body_sample = self._body_assembler(ranges).latest()
        if body_sample is None:
            return InputPreview(
                interface, "body", None, {}, "body: no sample from every device yet"
            )
        body = BodyMapping(ranges, self.body_mapping)
        try:
            u = np.asarray(body.raw_command(body_sample), dtype=float)
            signals = dict(zip(body.signal_columns, body.signals(body_sample), strict=True))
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
