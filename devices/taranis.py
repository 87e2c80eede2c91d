"""FrSky Taranis X9D Plus as a USB joystick (OpenTX / EdgeTX), read with ``hidapi``.

Reports carry no report id: 3 bytes of buttons (24 buttons, little-endian bit order) and then the
8 axes X, Y, Z, Rx, Ry, Rz, Slider, Dial (DESIGN.md section 10):

* 19 bytes: axes as uint16 little-endian 0..2047, centre 1024 (OpenTX >= 2.3, EdgeTX);
* 20 bytes: the same and one trailing byte (battery on some EdgeTX builds), ignored;
* 11 bytes: axes as int8 -127..127 (OpenTX 2.2).

Any other length, or an axis beyond what the radio sends (0..2047, or -127..127), makes the report
a dropped sample: counted with its reason (``stats.dropped``, ``stats.last_drop``), never raised. The radio outputs its mixer channels, so
with OpenTX's default AETR order the axes carry aileron, elevator, throttle, rudder, then whatever
the model's mixer puts on channels 5-8. :class:`ChannelMap` assigns axes to the paper's controls
(section II-D, mode 2: right stick planar velocity, left stick horizontal yaw rate, throttle
vertical velocity, right knob spacing); the defaults assume the knob (S2) is mixed to channel 5.

The driver takes a device object with ``read(n, timeout_ms) -> list[int]`` (``hid.device``
opened on the radio, or a test double).
"""

from __future__ import annotations

import logging
import struct
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from core.errors import ConfigError
from devices.base import DeviceUnavailable, TransmitterSample
from devices.drops import Drops
from devices.sources import Latest, ReaderThread

log = logging.getLogger(__name__)

TARANIS_IDS: tuple[tuple[int, int], ...] = ((0x0483, 0x5710), (0x1209, 0x4F54))
AXIS_NAMES = ("X", "Y", "Z", "Rx", "Ry", "Rz", "Slider", "Dial")
REPORT_LENGTHS = (11, 19, 20)
READ_SIZE = 64
MAX_REPORTS_PER_POLL = 64
_AXES16 = struct.Struct("<8H")
_AXES8 = struct.Struct("<8b")


def ids_text() -> str:
    return ", ".join(f"{v:04x}:{p:04x}" for v, p in TARANIS_IDS)


class HidDevice(Protocol):
    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]: ...


@dataclass(frozen=True)
class Report:
    buttons: int
    raw: tuple[int, ...]  # axis values as sent
    axes: tuple[float, ...]  # normalised to [-1, 1]


AXIS16_MAX = 2047
AXIS8_MAX = 127


def report_problem(data: bytes | Sequence[int]) -> str | None:
    """Why a report cannot be used (None when it can): a length this radio never sends, or an
    axis value outside the range it sends."""
    b = bytes(data)
    n = len(b)
    if n not in REPORT_LENGTHS:
        return f"{n}-byte report (expected 11, 19 or 20)"
    if n == 11:
        for name, v in zip(AXIS_NAMES, _AXES8.unpack_from(b, 3), strict=True):
            if not -AXIS8_MAX <= v <= AXIS8_MAX:
                return f"axis {name} is {v}, beyond -{AXIS8_MAX}..{AXIS8_MAX}"
        return None
    for name, v in zip(AXIS_NAMES, _AXES16.unpack_from(b, 3), strict=True):
        if v > AXIS16_MAX:
            return f"axis {name} is {v}, beyond 0..{AXIS16_MAX}"
    return None


def decode_report(data: bytes | Sequence[int]) -> Report | None:
    """Decode one joystick report; None for a length this radio never sends."""
    b = bytes(data)
    n = len(b)
    if n not in REPORT_LENGTHS:
        return None
    buttons = b[0] | (b[1] << 8) | (b[2] << 16)
    if n == 11:
        raw = _AXES8.unpack_from(b, 3)
        axes = tuple(max(-1.0, min(1.0, v / 127.0)) for v in raw)
    else:
        raw = _AXES16.unpack_from(b, 3)
        axes = tuple(max(-1.0, min(1.0, (v - 1024) / 1024.0)) for v in raw)
    return Report(buttons, tuple(raw), axes)


def encode_report(axes: Sequence[float], buttons: int = 0, length: int = 19) -> bytes:
    """The report the radio sends for normalised ``axes`` (for simulated transmitters and tests)."""
    if len(axes) != 8:
        raise ValueError("a report has 8 axes")
    head = bytes([buttons & 0xFF, (buttons >> 8) & 0xFF, (buttons >> 16) & 0xFF])
    if length == 11:
        return head + _AXES8.pack(*(max(-127, min(127, round(a * 127))) for a in axes))
    if length not in (19, 20):
        raise ValueError(f"report length must be 11, 19 or 20, got {length}")
    body = _AXES16.pack(*(max(0, min(2047, round(a * 1024 + 1024))) for a in axes))
    return head + body + (b"\x00" if length == 20 else b"")


@dataclass(frozen=True)
class Sticks:
    """The transmitter controls of paper section II-D, each in [-1, 1]."""

    forward: float  # right stick vertical (+ = pushed away)
    lateral: float  # right stick horizontal (+ = right)
    throttle: float  # left stick vertical, non-self-centering (+ = up; centre = 0)
    yaw: float  # left stick horizontal (+ = right)
    knob: float  # right rotary knob (-1 fully anticlockwise .. +1)

    def as_tuple(self) -> tuple[float, float, float, float, float]:
        return (self.forward, self.lateral, self.throttle, self.yaw, self.knob)


CONTROLS = ("forward", "lateral", "throttle", "yaw", "knob")


@dataclass(frozen=True)
class ChannelMap:
    """Which HID axis (0-7 or its name) drives each control, and which are inverted."""

    forward: int = 1  # Y  = channel 2, elevator
    lateral: int = 0  # X  = channel 1, aileron
    throttle: int = 2  # Z  = channel 3, throttle
    yaw: int = 3  # Rx = channel 4, rudder
    knob: int = 4  # Ry = channel 5, S2 mixed there
    invert: tuple[str, ...] = ()
    mode: int = 2  # stick mode, recorded with the run; the channel outputs follow the mixer

    def __post_init__(self) -> None:
        for name in CONTROLS:
            v = getattr(self, name)
            if isinstance(v, str):
                if v not in AXIS_NAMES:
                    raise ConfigError(f"transmitter.channels.{name}", f"unknown axis {v!r}")
                object.__setattr__(self, name, AXIS_NAMES.index(v))
            elif not isinstance(v, int) or not 0 <= v < 8:
                raise ConfigError(f"transmitter.channels.{name}", f"must be an axis 0-7, got {v!r}")
        used = [getattr(self, n) for n in CONTROLS]
        if len(set(used)) != len(used):
            raise ConfigError("transmitter.channels", f"two controls share an axis: {used}")
        for name in self.invert:
            if name not in CONTROLS:
                raise ConfigError("transmitter.channels.invert", f"unknown control {name!r}")
        if self.mode not in (1, 2, 3, 4):
            raise ConfigError("transmitter.channels.mode", f"must be 1-4, got {self.mode!r}")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ChannelMap:
        known = {*CONTROLS, "invert", "mode"}
        bad = set(data) - known
        if bad:
            raise ConfigError(f"transmitter.channels.{sorted(bad)[0]}", "unknown setting")
        data = dict(data)
        if "invert" in data:
            data["invert"] = tuple(data["invert"])
        return cls(**data)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {n: AXIS_NAMES[getattr(self, n)] for n in CONTROLS}
        d["invert"] = list(self.invert)
        d["mode"] = self.mode
        return d

    def sticks(self, axes: Sequence[float]) -> Sticks:
        vals = []
        for name in CONTROLS:
            v = axes[getattr(self, name)]
            vals.append(-v if name in self.invert else v)
        return Sticks(*vals)

    def axes(self, sticks: Sticks) -> tuple[float, ...]:
        """The inverse of :meth:`sticks`: the 8 axes that produce ``sticks`` (others 0)."""
        out = [0.0] * 8
        for name, v in zip(CONTROLS, sticks.as_tuple(), strict=True):
            out[getattr(self, name)] = -v if name in self.invert else v
        return tuple(out)


@dataclass
class TaranisStats:
    reports: int = 0
    rejected: int = 0  # reports of a length the radio never sends
    rejected_lengths: dict[int, int] = field(default_factory=dict)
    out_of_range: int = 0  # reports with an axis beyond what the radio sends
    read_errors: int = 0
    reopens: int = 0
    last_error: str = ""  # the last read error
    last_open_error: str = ""  # the last failed reopen after it
    drops: Drops = field(default_factory=lambda: Drops("Taranis"))

    @property
    def dropped(self) -> int:
        """Reports not delivered: a wrong length or an axis out of range."""
        return self.drops.count

    @property
    def last_drop(self) -> str:
        return self.drops.last_reason

    def as_dict(self) -> dict[str, Any]:
        return {
            "reports": self.reports,
            "dropped": self.dropped,
            "last_drop": self.last_drop,
            "rejected": self.rejected,
            "rejected_lengths": dict(self.rejected_lengths),
            "out_of_range": self.out_of_range,
            "read_errors": self.read_errors,
            "reopens": self.reopens,
        }


def enumerate_taranis() -> list[dict[str, Any]]:
    """HID devices with a Taranis VID:PID (empty when hidapi or the radio is absent)."""
    try:
        import hid
    except ImportError as exc:
        log.info("hidapi not importable: %s", exc)
        return []
    found = []
    for vid, pid in TARANIS_IDS:
        found.extend(hid.enumerate(vid, pid))
    return found


def open_taranis() -> Any:
    """Open the first Taranis found, as a ``hid.device``; DeviceUnavailable if there is none."""
    try:
        import hid
    except ImportError as exc:
        raise DeviceUnavailable(f"Taranis: the hidapi package cannot be imported ({exc})") from exc
    errors = []
    for vid, pid in TARANIS_IDS:
        dev = hid.device()
        try:
            dev.open(vid, pid)
        except OSError as exc:
            errors.append(f"{vid:04x}:{pid:04x}: {exc}")
            continue
        return dev
    raise DeviceUnavailable(
        f"no Taranis transmitter found (looked for {ids_text()}): " + "; ".join(errors)
    )


class TaranisTransmitter(ReaderThread):
    """Reads reports from a HID device object; ``latest()`` is the newest decoded sample.

    HID reports may arrive only when a control moves, so a read that times out without an error
    still proves the radio is attached: the newest sample is then re-stamped with the time of
    that read, and the run loop's staleness check sees a live device. :meth:`start` runs
    :meth:`run_once` in a reader thread (:class:`~devices.sources.ReaderThread`).
    """

    name = "transmitter"

    def __init__(
        self,
        device: HidDevice | None = None,
        *,
        channels: ChannelMap | None = None,
        opener: Callable[[], HidDevice] | None = None,
        read_timeout_ms: int = 10,
        reopen_interval_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__("taranis")
        self.channels = channels or ChannelMap()
        self._opener = opener if opener is not None else (open_taranis if device is None else None)
        self._device: Any = device
        self.read_timeout_ms = read_timeout_ms
        self.reopen_interval_s = reopen_interval_s
        self._clock = clock
        self.stats = TaranisStats(drops=Drops("Taranis", clock=clock))
        self._newest: Latest[TransmitterSample] = Latest(self.name)
        self.status = "idle"

    def open(self) -> None:
        if self._device is None:
            if self._opener is None:
                raise DeviceUnavailable("Taranis: no device and no way to open one")
            self._device = self._opener()
            self.status = "open"

    def poll(self) -> list[TransmitterSample]:
        """Read the reports available now (waits at most ``read_timeout_ms`` for the first)."""
        self.open()
        out: list[TransmitterSample] = []
        timeout = self.read_timeout_ms
        for _ in range(MAX_REPORTS_PER_POLL):
            data = self._device.read(READ_SIZE, timeout)
            now = self._clock()
            if not data:
                prev = self._newest.latest()
                if prev is not None and not out:
                    self._newest.put(TransmitterSample(now, prev.axes, prev.buttons, prev.raw))
                return out
            problem = report_problem(data)
            report = None if problem is not None else decode_report(data)
            if report is None:
                n = len(data)
                if n in REPORT_LENGTHS:
                    self.stats.out_of_range += 1
                else:
                    self.stats.rejected += 1
                    self.stats.rejected_lengths[n] = self.stats.rejected_lengths.get(n, 0) + 1
                self.stats.drops.drop(problem or f"{n}-byte report")
            else:
                self.stats.reports += 1
                sample = TransmitterSample(now, report.axes, report.buttons, report.raw)
                self._newest.put(sample)
                out.append(sample)
            timeout = 0
        return out

    def latest(self) -> TransmitterSample | None:
        return self._newest.latest()

    def sticks(self, sample: TransmitterSample) -> Sticks:
        return self.channels.sticks(sample.axes)

    def step(self) -> list[TransmitterSample]:
        """One reader-loop step, returning the samples read: poll, or after a read error close
        the device, wait ``reopen_interval_s`` and try to open it again. Never raises a read or
        open error: it is counted (``stats.read_errors``, ``stats.reopens``) and kept in
        ``stats.last_error`` (``stats.last_open_error`` for a failed reopen). ``swarm-study devices transmitter`` calls it directly to print
        every report; the reader thread (:meth:`run_once`) keeps only the newest."""
        try:
            samples = self.poll()
            self.status = "streaming"
            return samples
        except (OSError, DeviceUnavailable) as exc:
            self.stats.read_errors += 1
            self.stats.last_error = str(exc)
            log.warning("Taranis: %s", exc)
            self.status = "reconnecting"
            if self._opener is not None:
                self._close_device()
            self.sleep(self.reopen_interval_s)
            if self._opener is not None:
                try:
                    self.open()
                    self.stats.reopens += 1
                except (OSError, DeviceUnavailable) as exc2:
                    self.stats.last_open_error = str(exc2)
                    log.info("Taranis: reopen failed: %s", exc2)
            return []

    def run_once(self) -> None:
        """One reader-thread step (:meth:`step`)."""
        self.step()

    def _close_device(self) -> None:
        dev, self._device = self._device, None
        close = getattr(dev, "close", None)
        if close is not None:
            try:
                close()
            except OSError as exc:
                log.debug("Taranis close: %s", exc)

    def close(self) -> None:
        self.stop()
        if self._opener is not None:
            self._close_device()
        self.status = "closed"

    def __enter__(self) -> TaranisTransmitter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
