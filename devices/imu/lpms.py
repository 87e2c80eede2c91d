"""LPMS-B2 torso IMU: the LPBUS driver over a serial port, and torso inclination from its pose.

The driver takes a transport (docs/design.md, "Style"): a port name or URL that it opens with pyserial
(``/dev/rfcomm0``, ``COM5``, a pty path, ``loop://``), or a ready port object with ``read(n)``,
``write(data)`` and optionally ``in_waiting`` and ``close()``. :meth:`LpmsB2.connect` runs the
connect sequence, each step waiting for the sensor's reply with a time-out:

1. ``GOTO_COMMAND_MODE`` -> ACK, then ``settle_s`` of discarding what still arrives
2. ``GET_FIRMWARE_VERSION`` -> patch, minor, major (fixes the int16 scale)
3. ``SET_LPBUS_DATA_MODE`` (float32 or int16) -> ACK
4. ``SET_TRANSMIT_DATA`` (the output mask) -> ACK
5. ``SET_STREAM_FREQ`` (100 Hz by default; 5, 10, 25, 50, 100, 200 or 400) -> ACK
6. ``GET_CONFIG`` -> the configuration word, whose output bits fix the payload layout
7. ``GOTO_STREAM_MODE`` -> ACK

The sensor id. With ``sensor_id="auto"`` (the default) the driver discovers it: the first
``GOTO_COMMAND_MODE`` goes to id 0, as OpenZen addresses every command to a legacy sensor
(``src/communication/ConnectionNegotiator.cpp``, repository witted-research/openzen), a retry to
id 1 (LpSensor's starting ``imuId``, ``LpSensor/LpmsIoInterface.cpp``, repository
xkh500/openmat), alternately; the reply is taken from whatever id it carries, and from then on
the driver addresses that id and ignores frames from any other (counted as ``foreign_frames``).
Discovery runs again on every reconnect. With ``sensor_id=N`` it addresses and accepts only N.

The int16 scale. In the 16-bit data mode quaternion and Euler arrive divided by 10000 on firmware
with LP-Research's precision fix and by 1000 before it (:func:`devices.imu.lpbus.precise_int16`:
2.0.5 and later, and 1.3.5-1.x); the firmware version read in step 2 picks it, or
``int16_divisor`` (1000 or 10000) forces it. In the float32 mode a firmware version that cannot
be read is only a warning; in the int16 mode without ``int16_divisor`` it fails the connect,
since guessing would scale every angle by ten.

Then :meth:`LpmsB2.poll` decodes the streamed ``GET_SENSOR_DATA`` frames into
:class:`~devices.common.base.ImuSample`. :meth:`LpmsB2.start` runs a reader thread
(:class:`~devices.common.sources.ReaderThread`) that keeps :meth:`LpmsB2.latest` fresh and reconnects (reopens the port when it can, then runs the connect
sequence again) when the link drops: a read error, or no sample for ``stale_timeout_s``.

:class:`TorsoInclination` turns the sensor orientation into the sagittal and lateral torso
inclinations of paper section II-B, relative to a neutral orientation.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from core.errors import ConfigError
from devices.common.base import DeviceError, DeviceUnavailable, ImuSample, ProtocolError
from devices.common.drops import Drops, all_finite, quaternion_problem
from devices.common.sources import Latest, ReaderThread
from devices.imu import lpbus
from devices.imu.config import SENSOR_ID_AUTO, SensorId, check_sensor_id, check_stream_hz
from devices.imu.lpbus import Command

log = logging.getLogger(__name__)

DEFAULT_OUTPUTS = lpbus.BIT_QUATERNION | lpbus.BIT_EULER | lpbus.BIT_ANGULAR_VELOCITY
# Ids tried, in turn, while the sensor id is unknown: 0 as OpenZen sends to every legacy sensor,
# 1 as LpSensor starts with (and the factory default).
DISCOVERY_IDS: tuple[int, ...] = (0, lpbus.DEFAULT_SENSOR_ID)
INT16_DIVISORS: tuple[int | None, ...] = (None, 1000, 10000)


class SerialLike(Protocol):
    """What the driver needs from a port (a ``serial.Serial`` has all of it)."""

    def read(self, size: int = 1) -> bytes: ...

    def write(self, data: bytes) -> int | None: ...


@dataclass
class LpmsStats:
    frames: int = 0  # good LPBUS frames
    samples: int = 0  # decoded sensor samples
    bad_payloads: int = 0  # sensor-data frames whose length does not match the layout
    foreign_frames: int = 0  # good frames from another sensor id
    ignored_frames: int = 0  # good frames that answer nothing we asked
    reconnects: int = 0  # completed connect sequences after the first
    link_drops: int = 0
    decoder: lpbus.DecoderStats | None = None
    drops: Drops | None = None  # well-formed samples with an unusable value, never published
    last_link_error: str = ""  # why the link last dropped

    @property
    def dropped(self) -> int:
        return self.drops.count if self.drops is not None else 0

    @property
    def last_drop(self) -> str:
        return self.drops.last_reason if self.drops is not None else ""

    @property
    def bad_frames(self) -> int:
        dec = self.decoder.bad_frames if self.decoder is not None else 0
        return dec + self.bad_payloads

    def as_dict(self) -> dict[str, int | str]:
        dec = self.decoder or lpbus.DecoderStats()
        return {
            "frames": self.frames,
            "samples": self.samples,
            "dropped": self.dropped,
            "last_drop": self.last_drop,
            "bad_frames": self.bad_frames,
            "bad_lrc": dec.bad_lrc,
            "bad_end": dec.bad_end,
            "bad_length": dec.bad_length,
            "bad_payloads": self.bad_payloads,
            "junk_bytes": dec.junk_bytes,
            "foreign_frames": self.foreign_frames,
            "ignored_frames": self.ignored_frames,
            "reconnects": self.reconnects,
            "link_drops": self.link_drops,
        }


class LpmsB2(ReaderThread):
    """LPMS-B2 over LPBUS. ``name`` labels it in the console and in ``fault`` events.

    A port object handed in is used as it is, except that its ``timeout`` (when it has one) is
    set to ``read_timeout_s`` so reads return often enough to keep the reply deadlines; it is
    never closed here.
    """

    name = "imu"

    def __init__(
        self,
        port: str | SerialLike,
        *,
        sensor_id: SensorId = SENSOR_ID_AUTO,
        stream_hz: int = 100,
        int16: bool = False,
        int16_divisor: int | None = None,
        outputs: int = DEFAULT_OUTPUTS,
        baudrate: int = 115200,
        ack_timeout_s: float = 1.0,
        retries: int = 2,
        read_timeout_s: float = 0.02,
        stale_timeout_s: float = 1.0,
        reconnect_interval_s: float = 1.0,
        settle_s: float = 0.05,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__("lpms-b2")
        check_stream_hz(stream_hz)
        check_sensor_id(sensor_id)
        if int16_divisor not in INT16_DIVISORS:
            raise ConfigError(
                "imu.int16_divisor",
                f"must be None (from the firmware version), 1000 or 10000, got {int16_divisor!r}",
            )
        if not outputs & (lpbus.BIT_QUATERNION | lpbus.BIT_EULER):
            raise ConfigError("imu.outputs", "must enable the quaternion or the Euler output")
        if outputs & ~lpbus.OUTPUT_BITS:
            raise ConfigError(
                "imu.outputs", f"unknown output bits 0x{outputs & ~lpbus.OUTPUT_BITS:x}"
            )
        for fname, value in (
            ("imu.ack_timeout_s", ack_timeout_s),
            ("imu.read_timeout_s", read_timeout_s),
            ("imu.stale_timeout_s", stale_timeout_s),
            ("imu.reconnect_interval_s", reconnect_interval_s),
        ):
            if not value > 0:
                raise ConfigError(fname, f"must be > 0, got {value!r}")
        if retries < 0:
            raise ConfigError("imu.retries", "must be >= 0")
        self.sensor_id = sensor_id  # as configured: "auto" discovers it on every connect
        self.active_id = self._configured_id()  # the id addressed and accepted now (None: unknown)
        self.stream_hz = stream_hz
        self.nominal_hz = float(stream_hz)  # the rate the run loop's quality block expects
        self.int16 = int16
        self.int16_divisor = int16_divisor
        self.firmware: lpbus.FirmwareVersion | None = None  # read on connect
        self.precise_int16 = True  # the int16 scale in use (see lpbus.precise_int16)
        self.reported_hz: int | None = None  # the stream rate of the last GET_CONFIG word
        self.outputs = outputs
        self.baudrate = baudrate
        self.ack_timeout_s = ack_timeout_s
        self.retries = retries
        self.read_timeout_s = read_timeout_s
        self.stale_timeout_s = stale_timeout_s
        self.reconnect_interval_s = reconnect_interval_s
        self.settle_s = settle_s
        self._clock = clock
        if isinstance(port, str):
            self.port_name: str | None = port
            self._port: Any = None
        else:
            self.port_name = None
            self._port = port
        self.decoder = lpbus.FrameDecoder()
        self.stats = LpmsStats(decoder=self.decoder.stats, drops=Drops("LPMS-B2", clock=clock))
        self.layout: lpbus.PayloadLayout | None = None
        self.config_word: int | None = None
        self.connected = False
        self._connects = 0
        self._newest: Latest[ImuSample] = Latest(self.name)
        self._last_sample_t: float | None = None
        self.last_connect_error = ""
        self.status = "idle"

    # ------------------------------------------------------------------------------------------
    # transport
    def _open(self) -> None:
        if self._port is not None:  # a port object handed in is never closed here: reuse it
            return
        import serial  # pyserial; imported here so the module loads without it

        try:
            self._port = serial.serial_for_url(
                self.port_name, baudrate=self.baudrate, timeout=self.read_timeout_s
            )
        except (OSError, ValueError) as exc:
            raise DeviceUnavailable(f"LPMS-B2: cannot open {self.port_name}: {exc}") from exc

    def _close_port(self) -> None:
        port, owned = self._port, self.port_name is not None
        if port is None or not owned:
            return  # a port object the caller handed in stays the caller's to close
        self._port = None
        try:
            port.close()
        except OSError as exc:
            log.debug("closing %s: %s", self.port_name, exc)

    def _read_chunk(self) -> bytes:
        port = self._port
        waiting = getattr(port, "in_waiting", 0) or 0
        return port.read(max(1, min(waiting, 4096)))

    def _frames(self) -> list[lpbus.Frame]:
        chunk = self._read_chunk()
        if not chunk:
            return []
        frames = []
        active = self.active_id
        for frame in self.decoder.feed(chunk):
            self.stats.frames += 1
            if active is not None and frame.sensor_id != active:
                self.stats.foreign_frames += 1
                continue
            frames.append(frame)
        return frames

    @property
    def int16_scale(self) -> float:
        """The divisor of int16 quaternion and Euler values in use (10000 or 1000)."""
        return 10000.0 if self.precise_int16 else 1000.0

    def _configured_id(self) -> int | None:
        """The id to address before any reply: the configured one, None while discovering."""
        return None if self.sensor_id == SENSOR_ID_AUTO else self.sensor_id

    def link_info(self) -> dict[str, int | str | None]:
        """What the last connect learnt, for the console and a run's metadata."""
        return {
            "sensor_id": self.active_id,
            "sensor_id_configured": self.sensor_id,
            "firmware": None if self.firmware is None else str(self.firmware),
            "data_mode": "int16" if self.int16 else "float32",
            "int16_divisor": int(self.int16_scale) if self.int16 else None,
            "stream_hz": self.stream_hz,
            "reported_hz": self.reported_hz,
        }

    # ------------------------------------------------------------------------------------------
    # commands
    def command(
        self, cmd: Command, data: bytes = b"", expect: Command = Command.ACK
    ) -> lpbus.Frame:
        """Send ``cmd`` and wait for the ``expect`` reply; a NACK or a time-out raises.

        While the sensor id is unknown (``active_id`` None) the attempts go to the ids of
        :data:`DISCOVERY_IDS` in turn and the first reply, from any id, fixes ``active_id``."""
        if self._port is None:
            raise DeviceError("LPMS-B2: not open")
        attempts = self.retries + 1
        discovering = self.active_id is None
        for attempt in range(attempts):
            target = self.active_id
            if target is None:
                target = DISCOVERY_IDS[attempt % len(DISCOVERY_IDS)]
            self._port.write(lpbus.encode_frame(cmd, data, target))
            deadline = self._clock() + self.ack_timeout_s
            while self._clock() < deadline:
                for frame in self._frames():
                    if frame.command not in (Command.NACK, expect):
                        self.stats.ignored_frames += 1  # streamed data while switching modes
                        continue
                    if self.active_id is None:
                        self.active_id = frame.sensor_id
                        log.info(
                            "LPMS-B2: sensor id %d (answered %s sent to id %d)",
                            frame.sensor_id,
                            cmd.name,
                            target,
                        )
                    if frame.command == Command.NACK:
                        raise ProtocolError(f"LPMS-B2 refused {cmd.name} (NACK)")
                    return frame
            log.info(
                "LPMS-B2: no %s for %s (attempt %d/%d, id %d)",
                expect.name,
                cmd.name,
                attempt + 1,
                attempts,
                target,
            )
        hint = ""
        if discovering:
            ids = " and ".join(str(i) for i in DISCOVERY_IDS[:attempts])
            hint = (
                f"; sent to id {ids}: if the sensor has another id, set it "
                "(--sensor-id, devices.imu.sensor_id)"
            )
        raise ProtocolError(
            f"LPMS-B2: no {expect.name} for {cmd.name} within {self.ack_timeout_s:g} s "
            f"({attempts} attempts){hint}"
        )

    def _read_firmware(self) -> lpbus.FirmwareVersion | None:
        """Step 2 of the connect sequence: the firmware version, or None where the sensor does
        not give it and the data mode does not need it."""
        try:
            reply = self.command(Command.GET_FIRMWARE_VERSION, expect=Command.GET_FIRMWARE_VERSION)
            return lpbus.FirmwareVersion.from_payload(reply.data)
        except (ProtocolError, ValueError) as exc:
            if self.int16 and self.int16_divisor is None:
                raise ProtocolError(
                    f"LPMS-B2: cannot read the firmware version ({exc}); it fixes the int16 "
                    "scale, so set the int16 divisor (1000 before firmware 2.0.5, else 10000) "
                    "or use the float32 data mode"
                ) from exc
            log.warning("LPMS-B2: firmware version unknown (%s)", exc)
            return None

    def _pick_int16_scale(self) -> bool:
        """Whether int16 values use the 10000 scale: forced by ``int16_divisor``, else from the
        firmware version."""
        fw = self.firmware
        by_firmware = None if fw is None else lpbus.precise_int16(fw)
        if self.int16_divisor is not None:
            forced = self.int16_divisor == 10000
            if self.int16 and by_firmware is not None and by_firmware != forced:
                log.warning(
                    "LPMS-B2: int16 divisor %d forced; firmware %s implies %d",
                    self.int16_divisor,
                    fw,
                    10000 if by_firmware else 1000,
                )
            return forced
        return True if by_firmware is None else by_firmware

    def _drain(self, seconds: float) -> None:
        """Discard what arrives for ``seconds``: stream frames still in flight and any late
        reply to an earlier attempt, which would otherwise be taken for the next ACK."""
        deadline = self._clock() + seconds
        while self._clock() < deadline:
            self.stats.ignored_frames += len(self._frames())
        self.decoder.reset()

    def connect(self) -> None:
        """Open the port (if given by name) and run the connect sequence."""
        self._open()
        self.connected = False
        self.status = "connecting"
        port = self._port
        if self.port_name is None and hasattr(port, "timeout"):
            port.timeout = self.read_timeout_s
        reset = getattr(port, "reset_input_buffer", None)
        if reset is not None:
            reset()
        self.decoder.reset()
        self.active_id = self._configured_id()  # rediscovered on every connect: it may differ
        mask = self.outputs | (lpbus.BIT_INT16 if self.int16 else 0)
        mode = lpbus.DataMode.INT16 if self.int16 else lpbus.DataMode.FLOAT32
        self.command(Command.GOTO_COMMAND_MODE)
        self._drain(self.settle_s)
        self.firmware = self._read_firmware()
        self.precise_int16 = self._pick_int16_scale()
        self.command(Command.SET_LPBUS_DATA_MODE, lpbus.uint32(mode))
        self.command(Command.SET_TRANSMIT_DATA, lpbus.uint32(mask))
        self.command(Command.SET_STREAM_FREQ, lpbus.uint32(self.stream_hz))
        reply = self.command(Command.GET_CONFIG, expect=Command.GET_CONFIG)
        try:
            config = reply.as_uint32()
        except ValueError as exc:
            raise ProtocolError(f"LPMS-B2: GET_CONFIG reply: {exc}") from exc
        enabled = config & lpbus.OUTPUT_BITS
        if not enabled & (lpbus.BIT_QUATERNION | lpbus.BIT_EULER):
            raise ProtocolError(
                f"LPMS-B2: configuration 0x{config:08x} enables neither quaternion nor Euler output"
            )
        if enabled != self.outputs:
            log.warning(
                "LPMS-B2: asked for outputs 0x%08x, the sensor reports 0x%08x; decoding what it sends",
                self.outputs,
                enabled,
            )
        if bool(config & lpbus.BIT_INT16) != self.int16:
            log.warning(
                "LPMS-B2: configuration word disagrees on the 16-bit data mode; using the mode set"
            )
        self.reported_hz = lpbus.config_stream_hz(config)
        if self.reported_hz != self.stream_hz:
            log.warning(
                "LPMS-B2: asked for %d Hz, the configuration word reports %d Hz",
                self.stream_hz,
                self.reported_hz,
            )
        self.config_word = config
        self.layout = lpbus.layout_for(
            enabled | (lpbus.BIT_INT16 if self.int16 else 0), self.precise_int16
        )
        self.command(Command.GOTO_STREAM_MODE)
        self.connected = True
        self.status = "streaming"
        self._last_sample_t = self._clock()
        if self._connects:
            self.stats.reconnects += 1
        self._connects += 1
        log.info(
            "LPMS-B2 id %s, firmware %s, streaming at %d Hz (%s)",
            self.active_id,
            self.firmware or "unknown",
            self.stream_hz,
            f"int16 / {self.int16_scale:g}" if self.int16 else "float32",
        )

    # ------------------------------------------------------------------------------------------
    # streaming
    def poll(self) -> list[ImuSample]:
        """Read what the port holds and return the samples decoded from it (never blocks long)."""
        if not self.connected or self.layout is None:
            raise DeviceError("LPMS-B2: not streaming; call connect() first")
        out: list[ImuSample] = []
        for frame in self._frames():
            if frame.command != Command.GET_SENSOR_DATA:
                self.stats.ignored_frames += 1
                continue
            try:
                data = self.layout.decode(frame.data)
            except ValueError as exc:
                self.stats.bad_payloads += 1
                log.debug("LPMS-B2: %s", exc)
                continue
            problem = sample_problem(data)
            if problem is not None:
                assert self.stats.drops is not None
                self.stats.drops.drop(problem)
                continue
            now = self._clock()
            sample = ImuSample(
                t=now,
                sensor_time_s=data.time_s,
                quat_wxyz=data.quaternion,
                euler_rad=data.euler,
                gyro=data.angular_velocity,
            )
            out.append(sample)
            self.stats.samples += 1
            self._newest.put(sample)
            self._last_sample_t = now
        return out

    def latest(self) -> ImuSample | None:
        return self._newest.latest()

    def link_stale(self) -> bool:
        last = self._last_sample_t
        return last is None or self._clock() - last > self.stale_timeout_s

    def _drop(self, reason: str) -> None:
        log.warning("LPMS-B2 link lost: %s", reason)
        self.stats.link_drops += 1
        self.stats.last_link_error = reason
        self.connected = False
        self.status = "reconnecting"
        self._close_port()

    def step(self) -> list[ImuSample]:
        """One step of the reader loop, returning the samples it decoded: (re)connect when
        needed, else poll. Never raises device or link errors: they are logged and counted
        (``stats.link_drops``, ``stats.reconnects``, ``last_connect_error``) and the link is
        retried every ``reconnect_interval_s``. ``swarm-study devices imu`` calls it directly
        to print every sample; the reader thread (:meth:`run_once`) keeps only the newest."""
        if not self.connected:
            try:
                self.connect()
            except (DeviceError, OSError) as exc:
                log.warning("LPMS-B2 connect failed: %s", exc)
                self.last_connect_error = str(exc)
                self.connected = False
                self.status = "reconnecting"
                self._close_port()
                self.sleep(self.reconnect_interval_s)
            return []
        try:
            samples = self.poll()
        except OSError as exc:  # pyserial's SerialException is an OSError
            self._drop(str(exc))
            return []
        if self.link_stale():
            self._drop(f"no sample for {self.stale_timeout_s:g} s")
        return samples

    def run_once(self) -> None:
        """One step of the reader thread (:meth:`step`)."""
        self.step()

    def teardown(self) -> None:
        """The reader thread has ended (``start()`` runs it, connecting first)."""
        self.status = "stopped"

    def close(self) -> None:
        """Stop streaming (best effort), stop the thread and close a port opened by name."""
        self.stop()
        if self._port is not None and self.connected:
            try:
                target = DISCOVERY_IDS[0] if self.active_id is None else self.active_id
                self._port.write(lpbus.encode_frame(Command.GOTO_COMMAND_MODE, b"", target))
            except OSError as exc:
                log.debug("LPMS-B2: could not leave stream mode: %s", exc)
        self.connected = False
        self._close_port()
        self.status = "closed"

    def __enter__(self) -> LpmsB2:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def sample_problem(data: lpbus.SensorData) -> str | None:
    """Why a decoded sample cannot be used (None when it can): a quaternion that is not a
    unit quaternion, or a non-finite value in any field."""
    q = data.quaternion
    if q is not None:
        problem = quaternion_problem(q)
        if problem is not None:
            return problem
    for name, values in data.values.items():
        if not all_finite(values):
            return f"{name} is not finite: {values}"
    return None
