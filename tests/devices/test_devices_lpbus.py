"""LPBUS frames byte for byte: golden frames written out by hand from the frame format
(``3A | id | cmd | len | data | LRC | 0D 0A``, little-endian, LRC = id + cmd + len + data bytes)."""

from __future__ import annotations

import math
import struct

import pytest

from devices.imu import lpbus
from devices.imu.lpbus import Command, FrameDecoder, encode_frame, layout_for


def h(text: str) -> bytes:
    return bytes.fromhex(text)


ACK = h("3A 0100 0000 0000 0100 0D0A")
GOTO_COMMAND = h("3A 0100 0600 0000 0700 0D0A")
GOTO_STREAM = h("3A 0100 0700 0000 0800 0D0A")
GET_CONFIG = h("3A 0100 0400 0000 0500 0D0A")
# 100 Hz: data 64 00 00 00; LRC = 1 + 11 + 4 + 100 = 116 = 0x74
SET_FREQ_100 = h("3A 0100 0B00 0400 64000000 7400 0D0A")
# quaternion | Euler = 0x00060000; LRC = 1 + 10 + 4 + 6 = 21
SET_TRANSMIT_QE = h("3A 0100 0A00 0400 00000600 1500 0D0A")
# int16 data mode: command 75 = 0x4B, data 1; LRC = 1 + 75 + 4 + 1 = 81 = 0x51
SET_MODE_INT16 = h("3A 0100 4B00 0400 01000000 5100 0D0A")
# Sensor data, float32, quaternion only: timestamp 400 ticks (1 s), q = (1, 0, 0, 0).
# LRC = 1 + 9 + 20 + (0x90 + 0x01 + 0x80 + 0x3F) = 366 = 0x016E
DATA_F32 = h("3A 0100 0900 1400 90010000 0000803F 00000000 00000000 00000000 6E01 0D0A")
# Sensor data, int16, quaternion + Euler: timestamp 8 ticks, q = (0.7071, 0, 0.7071, 0),
# Euler = (0, 1.5708, 0) rad; 7071 = 0x1B9F, 15708 = 0x3D5C. LRC = 1 + 9 + 18 + 533 = 561.
DATA_I16 = h("3A 0100 0900 1200 08000000 9F1B 0000 9F1B 0000 0000 5C3D 0000 3102 0D0A")


@pytest.mark.parametrize(
    ("command", "data", "golden"),
    [
        (Command.ACK, b"", ACK),
        (Command.GOTO_COMMAND_MODE, b"", GOTO_COMMAND),
        (Command.GOTO_STREAM_MODE, b"", GOTO_STREAM),
        (Command.GET_CONFIG, b"", GET_CONFIG),
        (Command.SET_STREAM_FREQ, lpbus.uint32(100), SET_FREQ_100),
        (
            Command.SET_TRANSMIT_DATA,
            lpbus.uint32(lpbus.BIT_QUATERNION | lpbus.BIT_EULER),
            SET_TRANSMIT_QE,
        ),
        (Command.SET_LPBUS_DATA_MODE, lpbus.uint32(lpbus.DataMode.INT16), SET_MODE_INT16),
    ],
)
def test_encode_matches_golden_bytes(command: int, data: bytes, golden: bytes) -> None:
    assert encode_frame(command, data) == golden
    frames = FrameDecoder().feed(golden)
    assert [(f.sensor_id, f.command, f.data) for f in frames] == [(1, command, data)]


def test_lrc_is_a_16_bit_sum_of_the_values_and_data_bytes() -> None:
    assert lpbus.lrc(1, 9, bytes([0xFF] * 300)) == (1 + 9 + 300 + 255 * 300) & 0xFFFF
    assert lpbus.lrc(0x0102, 0x0304, b"") == 0x0102 + 0x0304


def test_decode_golden_float32_sensor_frame() -> None:
    (frame,) = FrameDecoder().feed(DATA_F32)
    assert frame.command == Command.GET_SENSOR_DATA
    data = layout_for(lpbus.BIT_QUATERNION).decode(frame.data)
    assert data.timestamp == 400 and data.time_s == 1.0
    assert data.quaternion == (1.0, 0.0, 0.0, 0.0)
    assert data.euler is None


def test_decode_golden_int16_sensor_frame() -> None:
    (frame,) = FrameDecoder().feed(DATA_I16)
    mask = lpbus.BIT_QUATERNION | lpbus.BIT_EULER | lpbus.BIT_INT16
    data = layout_for(mask).decode(frame.data)
    assert data.timestamp == 8
    assert data.quaternion == pytest.approx((0.7071, 0.0, 0.7071, 0.0), abs=1e-12)
    assert data.euler == pytest.approx((0.0, 1.5708, 0.0), abs=1e-12)
    # and the emulator's encoder writes exactly those bytes
    payload = layout_for(mask).encode(
        8, {"quaternion": (0.7071, 0, 0.7071, 0), "euler": (0, 1.5708, 0)}
    )
    assert encode_frame(Command.GET_SENSOR_DATA, payload) == DATA_I16


def test_bad_lrc_is_rejected_and_counted_and_the_next_frame_survives() -> None:
    bad = bytearray(ACK)
    bad[7] ^= 0x01  # checksum low byte
    dec = FrameDecoder()
    frames = dec.feed(bytes(bad) + GOTO_COMMAND)
    assert [f.command for f in frames] == [Command.GOTO_COMMAND_MODE]
    assert dec.stats.bad_lrc == 1 and dec.stats.frames == 1


def test_corrupted_data_byte_fails_the_checksum() -> None:
    bad = bytearray(DATA_F32)
    bad[12] ^= 0x40
    dec = FrameDecoder()
    assert dec.feed(bytes(bad)) == []
    assert dec.stats.bad_lrc == 1


def test_bad_end_bytes_rejected() -> None:
    bad = ACK[:-2] + b"\r\r"
    dec = FrameDecoder()
    assert dec.feed(bad + ACK) and dec.stats.bad_end == 1 and dec.stats.frames == 1


def test_junk_before_a_frame_is_skipped_even_when_it_holds_start_bytes() -> None:
    junk = h("00 FF 3A 3A 01 00 3A 99 0D 0A 3A")
    dec = FrameDecoder()
    frames = dec.feed(junk + SET_FREQ_100 + h("55 AA") + ACK)
    assert [f.command for f in frames] == [Command.SET_STREAM_FREQ, Command.ACK]
    assert frames[0].as_uint32() == 100
    assert dec.stats.junk_bytes >= 3
    assert dec.pending == 0


def test_length_over_the_limit_resyncs() -> None:
    fake = h("3A 0100 0900 FFFF")  # claims 65535 data bytes
    dec = FrameDecoder(max_data=256)
    frames = dec.feed(fake + ACK)
    assert [f.command for f in frames] == [Command.ACK]
    assert dec.stats.bad_length == 1


@pytest.mark.parametrize("golden", [ACK, SET_FREQ_100, DATA_F32, DATA_I16])
def test_frame_split_across_reads_at_every_point(golden: bytes) -> None:
    for cut in range(1, len(golden)):
        dec = FrameDecoder()
        assert dec.feed(golden[:cut]) == []
        assert dec.pending == cut  # held back, not thrown away
        (frame,) = dec.feed(golden[cut:])
        assert frame.encode() == golden


def test_byte_by_byte_stream_of_many_frames() -> None:
    stream = (ACK + DATA_F32 + DATA_I16) * 5
    dec = FrameDecoder()
    out = []
    for b in stream:
        out += dec.feed(bytes([b]))
    assert b"".join(f.encode() for f in out) == stream
    assert dec.stats.bad_frames == 0


@pytest.mark.parametrize("int16", [False, True])
def test_every_field_round_trips_through_a_layout(int16: bool) -> None:
    mask = lpbus.OUTPUT_BITS | (lpbus.BIT_INT16 if int16 else 0)
    layout = layout_for(mask)
    values = {f.name: tuple(0.5 + 0.25 * i for i in range(f.count)) for f in lpbus.FIELDS}
    data = layout.decode(layout.encode(12345, values))
    assert data.timestamp == 12345
    for f in lpbus.FIELDS:
        tol = 0.5 / f.int16_divisor if int16 else 1e-7
        assert data.values[f.name] == pytest.approx(values[f.name], abs=tol)
    assert layout.size == 4 + 26 * (2 if int16 else 4)  # timestamp + 26 values


def test_payload_order_follows_the_sensor() -> None:
    """Angular velocity precedes the quaternion, which precedes Euler (OpenZen's order)."""
    mask = lpbus.BIT_ANGULAR_VELOCITY | lpbus.BIT_QUATERNION | lpbus.BIT_EULER
    floats = [1.0, 2.0, 3.0, 0.1, 0.2, 0.3, 0.4, -1.0, -2.0, -3.0]
    payload = struct.pack("<I10f", 7, *floats)
    data = layout_for(mask).decode(payload)
    assert data.angular_velocity == pytest.approx((1, 2, 3))
    assert data.quaternion == pytest.approx((0.1, 0.2, 0.3, 0.4))
    assert data.euler == pytest.approx((-1, -2, -3))


def test_payload_of_the_wrong_length_is_refused() -> None:
    layout = layout_for(lpbus.BIT_QUATERNION)
    with pytest.raises(ValueError, match="implies 20"):
        layout.decode(b"\x00" * 19)


def test_int16_values_saturate_instead_of_wrapping() -> None:
    layout = layout_for(lpbus.BIT_EULER | lpbus.BIT_INT16)
    data = layout.decode(layout.encode(0, {"euler": (math.pi * 2, -10.0, 0.0)}))
    assert data.euler == pytest.approx((3.2767, -3.2768, 0.0))


def test_encode_refuses_out_of_range_fields() -> None:
    with pytest.raises(ValueError, match="sensor_id"):
        encode_frame(1, b"", sensor_id=70000)


# ------------------------------------------------------------------------------------------------
# Firmware version, int16 scale by firmware, stream rates

# GET_FIRMWARE_VERSION (47 = 0x2F), empty request: LRC = 1 + 47 = 48 = 0x30
GET_FIRMWARE = h("3A 0100 2F00 0000 3000 0D0A")
# its reply for firmware 2.0.5: uint32 patch 5, minor 0, major 2; LRC = 1 + 47 + 12 + 7 = 67
FIRMWARE_2_0_5 = h("3A 0100 2F00 0C00 05000000 00000000 02000000 4300 0D0A")


def test_firmware_version_request_and_reply_golden_bytes() -> None:
    assert encode_frame(Command.GET_FIRMWARE_VERSION) == GET_FIRMWARE
    (frame,) = FrameDecoder().feed(FIRMWARE_2_0_5)
    assert frame.command == Command.GET_FIRMWARE_VERSION == 47
    fw = lpbus.FirmwareVersion.from_payload(frame.data)
    assert fw == lpbus.FirmwareVersion(2, 0, 5) and str(fw) == "2.0.5"
    assert encode_frame(Command.GET_FIRMWARE_VERSION, fw.payload()) == FIRMWARE_2_0_5
    with pytest.raises(ValueError, match="12-byte"):
        lpbus.FirmwareVersion.from_payload(b"\x00" * 4)


@pytest.mark.parametrize(
    ("version", "precise"),
    [
        ("1.3.4", False),
        ("1.3.5", True),  # LpSensor: 1.3.x, x >= 5
        ("1.3.9", True),
        ("2.0.0", False),
        ("2.0.4", False),
        ("2.0.5", True),  # LpSensor: 2.0.x, x >= 5
        ("2.0.12", True),
        ("2.1.0", True),  # after 2.0.x: OpenZen's 10000
        ("0.9.0", False),
    ],
)
def test_int16_precision_by_firmware_version(version: str, precise: bool) -> None:
    assert lpbus.precise_int16(lpbus.FirmwareVersion.parse(version)) is precise


def test_firmware_version_text_is_checked() -> None:
    for bad in ("2.0", "2.0.x", "", "2.0.5.1", "-1.0.0"):
        with pytest.raises(ValueError, match="firmware version"):
            lpbus.FirmwareVersion.parse(bad)


def test_old_firmware_divides_quaternion_euler_and_heave_by_less() -> None:
    """The same int16 bytes read with the pre-2.0.5 scale are ten times larger (heave too); the
    other fields keep their divisor."""
    (frame,) = FrameDecoder().feed(DATA_I16)
    mask = lpbus.BIT_QUATERNION | lpbus.BIT_EULER | lpbus.BIT_INT16
    old = layout_for(mask, precise=False).decode(frame.data)
    assert old.quaternion == pytest.approx((7.071, 0.0, 7.071, 0.0), abs=1e-12)
    assert old.euler == pytest.approx((0.0, 15.708, 0.0), abs=1e-12)
    full = lpbus.OUTPUT_BITS | lpbus.BIT_INT16
    by_name = {f.name: f.int16_divisor for f in layout_for(full, precise=False).fields}
    new = {f.name: f.int16_divisor for f in layout_for(full).fields}
    changed = {k for k in new if new[k] != by_name[k]}
    assert changed == {"quaternion", "euler", "heave"}
    assert (by_name["quaternion"], by_name["euler"], by_name["heave"]) == (1000, 1000, 100)
    assert layout_for(mask, precise=False) is layout_for(mask, precise=False)  # cached
    assert layout_for(mask, precise=False) is not layout_for(mask)


def test_stream_rates_and_their_config_codes() -> None:
    assert lpbus.STREAM_RATES_HZ == (5, 10, 25, 50, 100, 200, 400)
    assert [lpbus.stream_rate_code(hz) for hz in lpbus.STREAM_RATES_HZ] == list(range(7))
    # GET_CONFIG bits 0-2 carry the rate; the output bits above do not disturb it
    assert lpbus.config_stream_hz(0x00070004) == 100
    assert lpbus.config_stream_hz(lpbus.BIT_INT16 | 6) == 400
    assert lpbus.config_stream_hz(7) == 800
    with pytest.raises(ValueError, match="120 Hz"):
        lpbus.stream_rate_code(120)
