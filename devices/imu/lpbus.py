"""LPBUS, the binary protocol of LP-Research's LPMS sensors (docs/design.md section 10).

A frame is ``3A | id(2) | cmd(2) | len(2) | data(len) | LRC(2) | 0D 0A``, all integers
little-endian; the LRC is the 16-bit sum of the id, command and length values and of every data
byte. Streamed samples arrive as ``GET_SENSOR_DATA`` frames whose payload is a ``uint32``
timestamp (400 Hz ticks) followed by the fields that the transmit-data mask enables, in a fixed
order, as ``float32`` or, in the 16-bit data mode, as ``int16`` scaled by a per-field factor.

Sources checked: LP-Research OpenZen ``src/communication/Modbus.cpp`` (the LP frame format and its
checksum), ``src/components/ImuComponent.cpp`` and ``src/properties/LegacyImuProperties.cpp`` (the
payload order, the int16 scale factors, the output bits), ``src/InternalTypes.h``
(``EDevicePropertyV0``: the command ids), ``src/properties/ImuSensorPropertiesV0.h`` (the stream
rates) (repository witted-research/openzen, a mirror of LP-Research's OpenZen); and OpenMAT's
``LpSensor/LpmsIoInterface.cpp`` and ``LpSensor/LpmsRegisterDefinitions.h`` (repository
xkh500/openmat, a mirror of LP-Research's OpenMAT), for the firmware version reply and the
firmware-dependent int16 scale.

The sensor id. Every frame carries a 16-bit id. OpenZen addresses every command to a legacy
sensor (LPMS-B2, -CU2) with id 0 (``ConnectionNegotiator.cpp``, ``LegacyCoreProperties.cpp``:
``send(0, ...)``) and never looks at the id of a reply (``Sensor::processReceivedData`` ignores
its address argument); LpSensor addresses its ``imuId`` (1 until ``GET_IMU_ID``, command 21,
returns the sensor's id as a uint32) and also parses replies from any id
(``LpmsBBluetooth::parseModbusByte``). Neither source documents a broadcast id as such: id 0 is
what OpenZen, which drives the B2, sends. :mod:`devices.imu.lpms` discovers the id from the first
reply.

The firmware version. ``GET_FIRMWARE_VERSION`` (command 47) answers three uint32, least
significant part first: ``patch, minor, major`` (LpSensor reads ``i0, i1, i2`` and prints
``i2.i1.i0``; OpenZen reverses the int[3] for ``ZenSensorProperty_FirmwareVersion``).

The int16 scale. In the 16-bit data mode OpenZen divides quaternion and Euler by 10000 and heave
by 1000 for every legacy sensor (``ImuComponent::parseSensorData``). LpSensor divides them by
10000 (heave 1000) only when ``quaternionPrecisionFix`` is set, which its ``GET_FIRMWARE_VERSION``
handler sets for firmware 2.0.x with x >= 5 and 1.3.x with x >= 5, and by 1000 (heave 100)
otherwise. Read as version ranges: 10000 from 1.3.5 up to 2.0.0, 1000 on 2.0.0-2.0.4, 10000 from
2.0.5 on (LpSensor's literal test would also give 1000 for 2.1 and later, which OpenZen, its
successor, does not: see :func:`precise_int16`). The other fields keep the same divisor on every
firmware.

:class:`FrameDecoder` takes bytes in chunks of any size, finds frames, checks them and resyncs after
junk or a corrupted frame by rescanning from the byte after the false start, so a good frame that
follows garbage is never lost. It never raises on bad input; it counts what it rejects.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from enum import IntEnum

START = 0x3A
END = b"\r\n"
HEADER_SIZE = 7  # start byte + id + command + length
OVERHEAD = 11  # header + LRC + end bytes
DEFAULT_SENSOR_ID = 1
DEFAULT_MAX_DATA = 256  # bytes; the largest payload this driver ever needs is 108 bytes

TICKS_PER_SECOND = 400.0  # the sensor's timestamp counts 400 Hz ticks


class Command(IntEnum):
    """LPBUS command identifiers used by this driver."""

    ACK = 0
    NACK = 1
    GET_CONFIG = 4
    GOTO_COMMAND_MODE = 6
    GOTO_STREAM_MODE = 7
    GET_SENSOR_DATA = 9  # also the command id of streamed samples
    SET_TRANSMIT_DATA = 10
    SET_STREAM_FREQ = 11
    GET_IMU_ID = 21  # uint32: the sensor's id (LpSensor LpmsRegisterDefinitions.h)
    GET_FIRMWARE_VERSION = 47  # 3 x uint32: patch, minor, major
    SET_LPBUS_DATA_MODE = 75


class DataMode(IntEnum):
    """Payload of ``SET_LPBUS_DATA_MODE``."""

    FLOAT32 = 0
    INT16 = 1


# Bits of the transmit-data mask (and of the GET_CONFIG word).
BIT_PRESSURE = 1 << 9
BIT_RAW_MAG = 1 << 10
BIT_RAW_ACC = 1 << 11
BIT_RAW_GYRO = 1 << 12
BIT_TEMPERATURE = 1 << 13
BIT_HEAVE = 1 << 14
BIT_ANGULAR_VELOCITY = 1 << 16
BIT_EULER = 1 << 17
BIT_QUATERNION = 1 << 18
BIT_ALTITUDE = 1 << 19
BIT_LINEAR_ACC = 1 << 21
BIT_INT16 = 1 << 22

# The stream rates a legacy sensor accepts, in Hz; SET_STREAM_FREQ carries the rate itself as a
# uint32 (OpenZen ImuSensorPropertiesV0.h supportedSamplingRates; LpSensor
# LpmsRegisterDefinitions.h LPMS_STREAM_FREQ_5HZ .. _400HZ). OpenZen rounds any other request up
# to the next of these; this driver refuses it instead, so the configured rate is the real one.
STREAM_RATES_HZ: tuple[int, ...] = (5, 10, 25, 50, 100, 200, 400)
STREAM_FREQ_MIN = STREAM_RATES_HZ[0]
STREAM_FREQ_MAX = STREAM_RATES_HZ[-1]
# Bits 0-2 of the GET_CONFIG word give the rate the sensor runs at (OpenZen
# LegacyImuProperties.cpp getOutputDataSamplingRate; LpSensor LPMS_STREAM_FREQ_MASK): code 0 is
# 5 Hz ... 6 is 400 Hz, 7 is 800 Hz (other LPMS models).
STREAM_FREQ_MASK = 0x7
_RATE_CODES: tuple[int, ...] = (*STREAM_RATES_HZ, 800)


def stream_rate_code(hz: int) -> int:
    """The GET_CONFIG rate code of ``hz`` (a value of :data:`STREAM_RATES_HZ` or 800)."""
    try:
        return _RATE_CODES.index(hz)
    except ValueError:
        raise ValueError(f"{hz} Hz is not an LPMS stream rate") from None


def config_stream_hz(config: int) -> int:
    """The stream rate a GET_CONFIG word reports, in Hz."""
    return _RATE_CODES[config & STREAM_FREQ_MASK]


@dataclass(frozen=True, order=True)
class FirmwareVersion:
    """A sensor firmware version, ``major.minor.patch``."""

    major: int
    minor: int
    patch: int

    def __str__(self) -> str:
        return f"{self.major}.{self.minor}.{self.patch}"

    @classmethod
    def parse(cls, text: str) -> FirmwareVersion:
        """``"2.0.5"`` -> FirmwareVersion(2, 0, 5); ValueError for anything else."""
        parts = text.strip().split(".")
        if len(parts) != 3 or not all(p.isdigit() for p in parts):
            raise ValueError(f"expected a firmware version like 2.0.5, got {text!r}")
        major, minor, patch = (int(p) for p in parts)
        return cls(major, minor, patch)

    @classmethod
    def from_payload(cls, data: bytes) -> FirmwareVersion:
        """Decode a ``GET_FIRMWARE_VERSION`` reply: uint32 patch, minor, major."""
        if len(data) != 12:
            raise ValueError(f"expected a 12-byte firmware version, got {len(data)} bytes")
        patch, minor, major = struct.unpack("<III", data)
        return cls(major, minor, patch)

    def payload(self) -> bytes:
        """The ``GET_FIRMWARE_VERSION`` reply payload (the emulator's side)."""
        return struct.pack("<III", self.patch, self.minor, self.major)


PRECISION_FIX_FROM = FirmwareVersion(2, 0, 5)  # and 1.3.5 .. 1.x on first-generation sensors
_PRECISION_FIX_OLD = (FirmwareVersion(1, 3, 5), FirmwareVersion(2, 0, 0))


def precise_int16(firmware: FirmwareVersion) -> bool:
    """Whether ``firmware`` sends int16 quaternion and Euler values scaled by 10000 (True) or by
    1000 (False), heave by 1000 or 100. LpSensor ``LpmsIoInterface.cpp`` (GET_FIRMWARE_VERSION)
    sets its ``quaternionPrecisionFix`` for 2.0.x, x >= 5, and 1.3.x, x >= 5; versions after
    2.0.x are taken as fixed too, since OpenZen ``ImuComponent.cpp`` uses 10000 for every legacy
    sensor."""
    if firmware >= PRECISION_FIX_FROM:
        return True
    lo, hi = _PRECISION_FIX_OLD
    return lo <= firmware < hi


# int16 divisors that differ on firmware without the precision fix (LpSensor parseSensorData).
LEGACY_INT16_DIVISORS: dict[str, float] = {"quaternion": 1000.0, "euler": 1000.0, "heave": 100.0}


@dataclass(frozen=True)
class _Field:
    name: str
    bit: int
    count: int
    int16_divisor: float


# Payload order after the timestamp (OpenZen ImuComponent::processSensorData).
FIELDS: tuple[_Field, ...] = (
    _Field("raw_gyro", BIT_RAW_GYRO, 3, 1000.0),
    _Field("raw_acc", BIT_RAW_ACC, 3, 1000.0),
    _Field("raw_mag", BIT_RAW_MAG, 3, 100.0),
    _Field("angular_velocity", BIT_ANGULAR_VELOCITY, 3, 1000.0),
    _Field("quaternion", BIT_QUATERNION, 4, 10000.0),  # w, x, y, z
    _Field("euler", BIT_EULER, 3, 10000.0),  # x, y, z in radians
    _Field("linear_acc", BIT_LINEAR_ACC, 3, 1000.0),
    _Field("pressure", BIT_PRESSURE, 1, 100.0),
    _Field("altitude", BIT_ALTITUDE, 1, 10.0),
    _Field("temperature", BIT_TEMPERATURE, 1, 100.0),
    _Field("heave", BIT_HEAVE, 1, 1000.0),
)
OUTPUT_BITS = 0
for _f in FIELDS:
    OUTPUT_BITS |= _f.bit


def lrc(sensor_id: int, command: int, data: bytes) -> int:
    """The LPBUS checksum: 16-bit sum of id, command, length and every data byte."""
    return (sensor_id + command + len(data) + sum(data)) & 0xFFFF


def encode_frame(command: int, data: bytes = b"", sensor_id: int = DEFAULT_SENSOR_ID) -> bytes:
    """One LPBUS frame carrying ``data``."""
    for name, value in (("sensor_id", sensor_id), ("command", command), ("length", len(data))):
        if not 0 <= value <= 0xFFFF:
            raise ValueError(f"LPBUS {name} must fit in 16 bits, got {value}")
    head = struct.pack("<BHHH", START, sensor_id, command, len(data))
    return head + bytes(data) + struct.pack("<H", lrc(sensor_id, command, data)) + END


def uint32(value: int) -> bytes:
    """A uint32 command payload (masks, frequencies, modes)."""
    return struct.pack("<I", value)


@dataclass(frozen=True)
class Frame:
    sensor_id: int
    command: int
    data: bytes

    def encode(self) -> bytes:
        return encode_frame(self.command, self.data, self.sensor_id)

    def as_uint32(self) -> int:
        if len(self.data) != 4:
            raise ValueError(f"expected a 4-byte payload, got {len(self.data)} bytes")
        return struct.unpack("<I", self.data)[0]


@dataclass
class DecoderStats:
    frames: int = 0  # good frames returned
    bad_lrc: int = 0  # a start byte followed by a well-formed frame whose checksum is wrong
    bad_end: int = 0  # the two bytes after the checksum were not CR LF
    bad_length: int = 0  # a length field over the decoder's limit
    junk_bytes: int = 0  # bytes skipped while looking for a start byte

    @property
    def bad_frames(self) -> int:
        return self.bad_lrc + self.bad_end + self.bad_length


class FrameDecoder:
    """Incremental LPBUS frame decoder: feed it bytes, get back the complete good frames."""

    def __init__(self, max_data: int = DEFAULT_MAX_DATA) -> None:
        if max_data < 0:
            raise ValueError("max_data must be >= 0")
        self.max_data = max_data
        self.stats = DecoderStats()
        self._buf = bytearray()

    @property
    def pending(self) -> int:
        """Bytes held back, waiting for the rest of a frame."""
        return len(self._buf)

    def reset(self) -> None:
        self._buf.clear()

    def feed(self, chunk: bytes) -> list[Frame]:
        buf = self._buf
        buf += chunk
        out: list[Frame] = []
        stats = self.stats
        pos = 0
        n = len(buf)
        while True:
            start = buf.find(START, pos)
            if start < 0:
                stats.junk_bytes += n - pos
                pos = n
                break
            stats.junk_bytes += start - pos
            if n - start < HEADER_SIZE:
                pos = start
                break
            sensor_id, command, length = struct.unpack_from("<HHH", buf, start + 1)
            if length > self.max_data:
                stats.bad_length += 1
                pos = start + 1
                continue
            end = start + OVERHEAD + length
            if n < end:
                pos = start
                break
            data_end = start + HEADER_SIZE + length
            if buf[data_end + 2] != 0x0D or buf[data_end + 3] != 0x0A:
                stats.bad_end += 1
                pos = start + 1
                continue
            data = bytes(buf[start + HEADER_SIZE : data_end])
            (check,) = struct.unpack_from("<H", buf, data_end)
            if check != lrc(sensor_id, command, data):
                stats.bad_lrc += 1
                pos = start + 1
                continue
            out.append(Frame(sensor_id, command, data))
            stats.frames += 1
            pos = end
        del buf[:pos]
        return out


# ------------------------------------------------------------------------------------------------
# Sensor data payloads


@dataclass(frozen=True)
class SensorData:
    """One decoded ``GET_SENSOR_DATA`` payload. Fields the mask does not enable are None."""

    timestamp: int  # 400 Hz ticks
    values: dict[str, tuple[float, ...]] = field(default_factory=dict)

    @property
    def time_s(self) -> float:
        return self.timestamp / TICKS_PER_SECOND

    @property
    def quaternion(self) -> tuple[float, float, float, float] | None:
        q = self.values.get("quaternion")
        return None if q is None else (q[0], q[1], q[2], q[3])

    @property
    def euler(self) -> tuple[float, float, float] | None:
        e = self.values.get("euler")
        return None if e is None else (e[0], e[1], e[2])

    @property
    def angular_velocity(self) -> tuple[float, float, float] | None:
        w = self.values.get("angular_velocity")
        return None if w is None else (w[0], w[1], w[2])


class PayloadLayout:
    """The payload layout a transmit-data mask implies (the int16 bit selects the number format).

    ``precise`` picks the int16 divisors of quaternion, Euler and heave: True for firmware with
    LP-Research's precision fix (10000, 10000, 1000), False for older firmware (1000, 1000, 100);
    see :func:`precise_int16`. It does not matter in the float32 mode.
    """

    def __init__(self, mask: int, precise: bool = True) -> None:
        self.mask = mask
        self.int16 = bool(mask & BIT_INT16)
        self.precise = precise
        fields = tuple(f for f in FIELDS if mask & f.bit)
        if not precise:
            fields = tuple(
                _Field(f.name, f.bit, f.count, LEGACY_INT16_DIVISORS[f.name])
                if f.name in LEGACY_INT16_DIVISORS
                else f
                for f in fields
            )
        self.fields = fields
        n = sum(f.count for f in self.fields)
        self._struct = struct.Struct("<I" + ("h" if self.int16 else "f") * n)

    @property
    def size(self) -> int:
        return self._struct.size

    def decode(self, data: bytes) -> SensorData:
        if len(data) != self._struct.size:
            raise ValueError(
                f"sensor data payload is {len(data)} bytes; mask 0x{self.mask:08x} implies "
                f"{self._struct.size}"
            )
        raw = self._struct.unpack(data)
        values: dict[str, tuple[float, ...]] = {}
        i = 1
        for f in self.fields:
            chunk = raw[i : i + f.count]
            i += f.count
            if self.int16:
                values[f.name] = tuple(v / f.int16_divisor for v in chunk)
            else:
                values[f.name] = tuple(float(v) for v in chunk)
        return SensorData(raw[0], values)

    def encode(self, timestamp: int, values: dict[str, tuple[float, ...]]) -> bytes:
        """The payload for ``values`` (the emulator's side). Every enabled field must be given."""
        flat: list[float | int] = [timestamp & 0xFFFFFFFF]
        for f in self.fields:
            v = values.get(f.name)
            if v is None or len(v) != f.count:
                raise ValueError(f"field {f.name} needs {f.count} values")
            if self.int16:
                flat.extend(max(-32768, min(32767, round(x * f.int16_divisor))) for x in v)
            else:
                flat.extend(float(x) for x in v)
        return self._struct.pack(*flat)


_LAYOUTS: dict[tuple[int, bool], PayloadLayout] = {}


def layout_for(mask: int, precise: bool = True) -> PayloadLayout:
    """A cached :class:`PayloadLayout` for the output bits of ``mask`` (``precise``: the int16
    scale of firmware with the precision fix, :func:`precise_int16`)."""
    bits = mask & (OUTPUT_BITS | BIT_INT16)
    key = (bits, precise)
    layout = _LAYOUTS.get(key)
    if layout is None:
        layout = _LAYOUTS[key] = PayloadLayout(bits, precise)
    return layout
