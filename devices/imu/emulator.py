"""An LPMS-B2 emulator: the sensor's side of LPBUS, served on a pseudo-terminal.

Tests run the real pyserial driver against it; people without the sensor run it by hand::

    python -m devices.imu.emulator                 # prints the pty path, streams a sine sway
    python -m devices.imu.emulator --motion FILE   # a scripted motion (CSV: t,theta,phi)
    swarm-study devices imu --port /dev/pts/7       # in another terminal

:class:`LpmsDevice` is the protocol state machine (command mode / stream mode, the output mask,
the data mode, the stream frequency) and produces sensor-data payloads for a torso motion given
as sagittal and lateral inclination over time. :class:`PtyEmulator` serves a device on a pty with
a drift-free streaming schedule. Fault injection for tests: ``silent`` (the radio link is gone:
no replies, no stream), ``nack`` (commands to refuse) and :meth:`PtyEmulator.inject` (raw bytes).

Its sensor id and firmware version are settings, so tests exercise the driver's id discovery and
its firmware-dependent int16 scale through a real pty: replies and streamed frames carry the
device's own id; it answers frames addressed to that id and, unless ``answers_id_zero`` is off,
to id 0 (OpenZen addresses every command to a legacy sensor with id 0 and drives the B2 that way,
``src/communication/ConnectionNegotiator.cpp``, witted-research/openzen; whether a real B2 answers
id 0 because it ignores the id or because 0 is special is not documented). ``GET_FIRMWARE_VERSION``
answers ``patch, minor, major`` as uint32 and ``GET_IMU_ID`` the id as a uint32 (LpSensor
``LpmsIoInterface.cpp``, xkh500/openmat); int16 quaternion and Euler values are scaled by 10000 or,
before firmware 2.0.5, by 1000 (:func:`devices.imu.lpbus.precise_int16`). A stream rate outside the
sensor's set is refused with a NACK (OpenZen rounds such a request up before sending it, so what
a real sensor does with one is not known).
"""

from __future__ import annotations

import argparse
import csv
import logging
import math
import os
import select
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from devices.common.sources import ReaderThread
from devices.imu import lpbus
from devices.imu.lpbus import Command
from devices.model.orientation import TorsoInclination, euler_xyz, wxyz

log = logging.getLogger(__name__)

Motion = Callable[[float], tuple[float, float]]  # t (s) -> (theta_deg, phi_deg)
DEFAULT_FIRMWARE = lpbus.FirmwareVersion(2, 0, 5)  # the first B2 firmware with 10000 scaling


@dataclass(frozen=True)
class SineMotion:
    """A slow sway: forward/backward and left/right inclination as two sines."""

    theta_amp_deg: float = 20.0
    theta_period_s: float = 6.0
    phi_amp_deg: float = 15.0
    phi_period_s: float = 9.0

    def __call__(self, t: float) -> tuple[float, float]:
        return (
            self.theta_amp_deg * math.sin(2 * math.pi * t / self.theta_period_s),
            self.phi_amp_deg * math.sin(2 * math.pi * t / self.phi_period_s),
        )


class ScriptedMotion:
    """Piecewise-linear inclinations through ``(t, theta_deg, phi_deg)`` points; loops if asked."""

    def __init__(self, points: Sequence[tuple[float, float, float]], loop: bool = True) -> None:
        if len(points) < 1:
            raise ValueError("a scripted motion needs at least one point")
        arr = np.asarray(points, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != 3 or not np.all(np.isfinite(arr)):
            raise ValueError("points must be (t, theta, phi) triples of finite numbers")
        if np.any(np.diff(arr[:, 0]) <= 0):
            raise ValueError("point times must increase")
        self._t, self._theta, self._phi = arr[:, 0], arr[:, 1], arr[:, 2]
        self.loop = loop

    @classmethod
    def from_csv(cls, path: Path, loop: bool = True) -> ScriptedMotion:
        rows: list[tuple[float, float, float]] = []
        with open(path, encoding="utf-8", newline="") as fh:
            for i, row in enumerate(csv.reader(fh)):
                if not row or row[0].strip().startswith("#"):
                    continue
                try:
                    t, theta, phi = (float(v) for v in row[:3])
                    rows.append((t, theta, phi))
                except ValueError:
                    if i == 0:
                        continue  # a header line
                    raise ValueError(f"{path}: line {i + 1}: expected t,theta,phi") from None
        return cls(rows, loop=loop)

    def __call__(self, t: float) -> tuple[float, float]:
        if self.loop and len(self._t) > 1:
            span = self._t[-1] - self._t[0]
            t = self._t[0] + (t - self._t[0]) % span
        return float(np.interp(t, self._t, self._theta)), float(np.interp(t, self._t, self._phi))


class LpmsDevice:
    """The sensor side of LPBUS. Starts in stream mode (as the LPMS-B2 does on power-up)."""

    def __init__(
        self,
        motion: Motion | None = None,
        *,
        sensor_id: int = lpbus.DEFAULT_SENSOR_ID,
        firmware: lpbus.FirmwareVersion | str = DEFAULT_FIRMWARE,
        answers_id_zero: bool = True,
        neutral_wxyz: tuple[float, float, float, float] = (0.5, 0.5, -0.5, 0.5),
        forward_axis: str = "+z",
        noise_deg: float = 0.0,
        seed: int = 0,
    ) -> None:
        self.motion: Motion = motion or SineMotion()
        self.sensor_id = sensor_id
        self.firmware = (
            firmware
            if isinstance(firmware, lpbus.FirmwareVersion)
            else lpbus.FirmwareVersion.parse(firmware)
        )
        self.answers_id_zero = answers_id_zero
        self.incl = TorsoInclination(neutral_wxyz, forward_axis)
        self.noise_deg = noise_deg
        self._rng = np.random.default_rng(seed)
        self.streaming = True
        self.mask = lpbus.BIT_QUATERNION | lpbus.BIT_EULER
        self.stream_hz = 100
        self.int16 = False
        self.silent = False
        self.nack: set[int] = set()
        self.commands: list[int] = []  # every command received, in order

    @property
    def config_word(self) -> int:
        return (
            (self.mask & lpbus.OUTPUT_BITS)
            | (lpbus.BIT_INT16 if self.int16 else 0)
            | lpbus.stream_rate_code(self.stream_hz)
        )

    @property
    def precise_int16(self) -> bool:
        """The int16 scale this firmware sends (10000 when True, else 1000)."""
        return lpbus.precise_int16(self.firmware)

    def addressed(self, frame: lpbus.Frame) -> bool:
        """Whether this device answers ``frame``: its own id, or 0 when it answers id 0."""
        return frame.sensor_id == self.sensor_id or (frame.sensor_id == 0 and self.answers_id_zero)

    def _frame(self, command: int, data: bytes = b"") -> bytes:
        return lpbus.encode_frame(command, data, self.sensor_id)

    def handle(self, frame: lpbus.Frame, t: float) -> bytes:
        """The reply bytes to one received frame (empty when silent or not addressed to us).

        Mode changes are always answered; settings and queries only in command mode, a setting
        with a uint32 payload and a query with none; anything else gets a NACK."""
        if self.silent or not self.addressed(frame):
            return b""
        cmd = frame.command
        self.commands.append(cmd)
        if cmd in self.nack:
            return self._frame(Command.NACK)
        streaming = _MODE_COMMANDS.get(cmd)
        if streaming is not None:
            self.streaming = streaming
            return self._frame(Command.ACK)
        if self.streaming:
            return self._frame(Command.NACK)  # settings need command mode
        if len(frame.data) == 4:
            setter = _SETTERS.get(cmd)
            accepted = setter is not None and setter(self, frame.as_uint32())
            return self._frame(Command.ACK if accepted else Command.NACK)
        if not frame.data and cmd in _QUERIES:
            return _QUERIES[cmd](self, t)
        return self._frame(Command.NACK)

    def _set_mask(self, value: int) -> bool:
        self.mask = value & (lpbus.OUTPUT_BITS | lpbus.BIT_INT16)
        return True

    def _set_stream_hz(self, value: int) -> bool:
        if value not in lpbus.STREAM_RATES_HZ:
            return False
        self.stream_hz = value
        return True

    def _set_data_mode(self, value: int) -> bool:
        if value not in (0, 1):
            return False
        self.int16 = value == lpbus.DataMode.INT16
        return True

    def _config_reply(self, t: float) -> bytes:
        return self._frame(Command.GET_CONFIG, lpbus.uint32(self.config_word))

    def _firmware_reply(self, t: float) -> bytes:
        return self._frame(Command.GET_FIRMWARE_VERSION, self.firmware.payload())

    def _id_reply(self, t: float) -> bytes:
        return self._frame(Command.GET_IMU_ID, lpbus.uint32(self.sensor_id))

    def sample_values(self, t: float) -> dict[str, tuple[float, ...]]:
        theta, phi = self.motion(t)
        if self.noise_deg:
            theta += float(self._rng.normal(0.0, self.noise_deg))
            phi += float(self._rng.normal(0.0, self.noise_deg))
        rot = self.incl.orientation(theta, phi)
        ex, ey, ez = euler_xyz(rot)
        # finite-difference angular velocity in the sensor frame (rad/s)
        later = self.incl.orientation(*self.motion(t + 0.01))
        w = (rot.inv() * later).as_rotvec() / 0.01
        values: dict[str, tuple[float, ...]] = {
            "quaternion": wxyz(rot),
            "euler": (float(ex), float(ey), float(ez)),
            "angular_velocity": (float(w[0]), float(w[1]), float(w[2])),
        }
        for f in lpbus.FIELDS:
            values.setdefault(f.name, (0.0,) * f.count)
        return values

    def sample_frame(self, t: float) -> bytes:
        mask = self.config_word
        layout = lpbus.layout_for(mask, self.precise_int16)
        ticks = round(t * lpbus.TICKS_PER_SECOND)  # the pose at the time the sensor reports
        values = self.sample_values(ticks / lpbus.TICKS_PER_SECOND)
        return self._frame(Command.GET_SENSOR_DATA, layout.encode(ticks, values))


# What LpmsDevice.handle does with each command: the mode changes (the mode they go to), the
# settings (a uint32 payload; False refuses it) and the queries (no payload; the reply frame).
_MODE_COMMANDS: dict[int, bool] = {Command.GOTO_COMMAND_MODE: False, Command.GOTO_STREAM_MODE: True}
_SETTERS: dict[int, Callable[[LpmsDevice, int], bool]] = {
    Command.SET_TRANSMIT_DATA: LpmsDevice._set_mask,
    Command.SET_STREAM_FREQ: LpmsDevice._set_stream_hz,
    Command.SET_LPBUS_DATA_MODE: LpmsDevice._set_data_mode,
}
_QUERIES: dict[int, Callable[[LpmsDevice, float], bytes]] = {
    Command.GET_CONFIG: LpmsDevice._config_reply,
    Command.GET_FIRMWARE_VERSION: LpmsDevice._firmware_reply,
    Command.GET_IMU_ID: LpmsDevice._id_reply,
    Command.GET_SENSOR_DATA: LpmsDevice.sample_frame,
}


class PtyEmulator(ReaderThread):
    """Serves an :class:`LpmsDevice` on a pseudo-terminal; ``port_name`` is the path to open."""

    OUTBOX_LIMIT = 16384  # bytes; stream frames are dropped (never replies) beyond this

    def __init__(self, device: LpmsDevice | None = None) -> None:
        import tty  # POSIX only, like the pseudo-terminal itself (the console never needs it)

        super().__init__("lpms-emulator")
        self.device = device or LpmsDevice()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no line discipline: CR, LF and 0x03 pass unchanged
        os.set_blocking(self._master, False)
        self.port_name = os.ttyname(self._slave)
        self._decoder = lpbus.FrameDecoder()
        self._outbox = bytearray()
        self._lock = threading.Lock()
        self._t0 = time.monotonic()
        self._k = 0  # stream frames scheduled since _t0
        self._next_t = self._t0
        self._sensor_t = 0.0
        self.frames_streamed = 0
        self.frames_dropped = 0

    def inject(self, data: bytes) -> None:
        """Queue raw bytes (junk, corrupted frames) into the stream."""
        with self._lock:
            self._outbox += data

    def _flush(self) -> None:
        with self._lock:
            if not self._outbox:
                return
            try:
                n = os.write(self._master, self._outbox)
            except BlockingIOError:
                return
            except OSError as exc:
                log.debug("emulator write: %s", exc)
                return
            del self._outbox[:n]

    def setup(self) -> None:
        self._t0 = time.monotonic()
        self._k, self._next_t = 0, self._t0

    def run_once(self) -> bool:
        """Serve for at most 50 ms: answer commands, stream the frames that are due."""
        dev = self.device
        now = time.monotonic()
        timeout = max(0.0, min(0.05, self._next_t - now))
        with self._lock:
            want_write = bool(self._outbox)
        try:
            readable, writable, _ = select.select(
                [self._master], [self._master] if want_write else [], [], timeout
            )
        except (OSError, ValueError):
            return False
        if readable:
            try:
                chunk = os.read(self._master, 4096)
            except BlockingIOError:
                chunk = b""
            except OSError:
                chunk = b""  # no client has the slave open
            t = time.monotonic() - self._t0
            for frame in self._decoder.feed(chunk):
                reply = dev.handle(frame, t)
                if reply:
                    with self._lock:
                        self._outbox += reply
        now = time.monotonic()
        if now >= self._next_t:
            sensor_t = self._sensor_t  # the sensor's own clock ticks regularly
            self._sensor_t += 1.0 / dev.stream_hz
            if dev.streaming and not dev.silent:
                data = dev.sample_frame(sensor_t)
                with self._lock:
                    if len(self._outbox) + len(data) <= self.OUTBOX_LIMIT:
                        self._outbox += data
                        self.frames_streamed += 1
                    else:
                        self.frames_dropped += 1
            self._k += 1
            self._next_t = self._t0 + self._k / dev.stream_hz
            if self._next_t < now - 0.5:  # far behind (suspended): restart the schedule
                self._t0, self._k, self._next_t = now, 0, now
        if writable or want_write:
            self._flush()
        return True

    def close(self) -> None:
        self.stop()
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError as exc:
                log.debug("closing pty fd: %s", exc)

    def __enter__(self) -> PtyEmulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _firmware(text: str) -> lpbus.FirmwareVersion:
    try:
        return lpbus.FirmwareVersion.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m devices.imu.emulator",
        description="Emulate an LPMS-B2 on a pseudo-terminal (prints the port path).",
    )
    parser.add_argument("--motion", default="sine", help="'sine' or a CSV file of t,theta,phi")
    parser.add_argument("--noise", type=float, default=0.2, help="inclination noise (deg, SD)")
    parser.add_argument("--seconds", type=float, default=0.0, help="stop after N s (0: never)")
    parser.add_argument("--sensor-id", type=int, default=lpbus.DEFAULT_SENSOR_ID)
    parser.add_argument(
        "--firmware",
        type=_firmware,
        default=DEFAULT_FIRMWARE,
        help=f"firmware version to report (default {DEFAULT_FIRMWARE}; before 2.0.5 int16 "
        "quaternion and Euler are scaled by 1000)",
    )
    parser.add_argument(
        "--own-id-only",
        action="store_true",
        help="answer only frames addressed to --sensor-id, not to id 0",
    )
    args = parser.parse_args(argv)
    motion: Motion = (
        SineMotion() if args.motion == "sine" else ScriptedMotion.from_csv(Path(args.motion))
    )
    device = LpmsDevice(
        motion,
        sensor_id=args.sensor_id,
        firmware=args.firmware,
        answers_id_zero=not args.own_id_only,
        noise_deg=args.noise,
    )
    with PtyEmulator(device) as emu:
        sys.stdout.write(f"{emu.port_name}\n")
        log.info("emulating sensor id %d, firmware %s", device.sensor_id, device.firmware)
        sys.stdout.flush()
        t_end = time.monotonic() + args.seconds if args.seconds > 0 else math.inf
        try:
            while time.monotonic() < t_end:
                time.sleep(min(0.5, max(0.0, t_end - time.monotonic())))
        except KeyboardInterrupt:
            sys.stdout.write("interrupted\n")
        sys.stdout.write(
            f"streamed {emu.frames_streamed} frames, dropped {emu.frames_dropped} "
            f"(no reader); commands received: {len(device.commands)}\n"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
