"""The LPMS-B2 driver through a scripted port: the connect sequence byte for byte (with a fixed
sensor id, and discovering it), the firmware version and the int16 scale it picks, streaming,
bad-frame counters, NACKs, time-outs and reconnection; and the torso inclination."""

from __future__ import annotations

import math

import numpy as np
import pytest
import serial
from devices_fakes import FakeClock, ScriptedPort
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from core.errors import ConfigError
from devices.common.base import ProtocolError
from devices.imu import lpbus
from devices.imu.lpbus import Command, encode_frame, layout_for
from devices.imu.lpms import LpmsB2
from devices.model.orientation import TorsoInclination, euler_xyz, rotation_from_wxyz, wxyz


def h(text: str) -> bytes:
    return bytes.fromhex(text)


ACK = h("3A 0100 0000 0000 0100 0D0A")
NACK = h("3A 0100 0100 0000 0200 0D0A")
GOTO_COMMAND = h("3A 0100 0600 0000 0700 0D0A")
SET_MODE_F32 = h("3A 0100 4B00 0400 00000000 5000 0D0A")
SET_MODE_I16 = h("3A 0100 4B00 0400 01000000 5100 0D0A")
# angular velocity | Euler | quaternion = 0x00070000; LRC = 1 + 10 + 4 + 7 = 22
SET_TRANSMIT = h("3A 0100 0A00 0400 00000700 1600 0D0A")
# ... | int16 bit 22 = 0x00470000; LRC = 1 + 10 + 4 + 7 + 0x40 = 86
SET_TRANSMIT_I16 = h("3A 0100 0A00 0400 00004700 5600 0D0A")
SET_FREQ_100 = h("3A 0100 0B00 0400 64000000 7400 0D0A")
GET_CONFIG = h("3A 0100 0400 0000 0500 0D0A")
# config word 0x00070004: the three outputs, rate code 4 (100 Hz); LRC = 1 + 4 + 4 + 4 + 7 = 20
CONFIG_REPLY = h("3A 0100 0400 0400 04000700 1400 0D0A")
# ... with the int16 bit: 0x00470004; LRC = 1 + 4 + 4 + 4 + 0x47 = 84
CONFIG_REPLY_I16 = h("3A 0100 0400 0400 04004700 5400 0D0A")
GOTO_STREAM = h("3A 0100 0700 0000 0800 0D0A")
# GET_FIRMWARE_VERSION = 47; LRC = 1 + 47 = 48
GET_FIRMWARE = h("3A 0100 2F00 0000 3000 0D0A")
# uint32 patch, minor, major: 2.0.5 (LRC = 1 + 47 + 12 + 5 + 2 = 67) and 2.0.4 (66)
FIRMWARE_2_0_5 = h("3A 0100 2F00 0C00 05000000 00000000 02000000 4300 0D0A")
FIRMWARE_2_0_4 = h("3A 0100 2F00 0C00 04000000 00000000 02000000 4200 0D0A")

SEQUENCE = [
    (GOTO_COMMAND, ACK),
    (GET_FIRMWARE, FIRMWARE_2_0_5),
    (SET_MODE_F32, ACK),
    (SET_TRANSMIT, ACK),
    (SET_FREQ_100, ACK),
    (GET_CONFIG, CONFIG_REPLY),
    (GOTO_STREAM, ACK),
]
MASK = lpbus.BIT_ANGULAR_VELOCITY | lpbus.BIT_QUATERNION | lpbus.BIT_EULER


def sample_frame(ticks: int, q: tuple[float, float, float, float], int16: bool = False) -> bytes:
    layout = layout_for(MASK | (lpbus.BIT_INT16 if int16 else 0))
    values = {"angular_velocity": (0.1, 0.2, 0.3), "quaternion": q, "euler": (0.0, 0.0, 0.5)}
    return encode_frame(Command.GET_SENSOR_DATA, layout.encode(ticks, values))


def driver(port: ScriptedPort, clock: FakeClock, **kw: object) -> LpmsB2:
    """A driver with the sensor id fixed at 1 unless ``sensor_id`` is given (None: discover)."""
    kw.setdefault("sensor_id", 1)
    return LpmsB2(port, clock=clock, **kw)  # type: ignore[arg-type]


def test_connect_sequence_byte_for_byte() -> None:
    clock = FakeClock()
    port = ScriptedPort(SEQUENCE, clock)
    dev = driver(port, clock)
    dev.connect()
    port.assert_consumed()
    assert dev.connected and dev.status == "streaming"
    assert dev.config_word == 0x00070004 and dev.reported_hz == 100
    assert dev.layout is not None and dev.layout.mask == MASK
    assert dev.firmware == lpbus.FirmwareVersion(2, 0, 5) and dev.active_id == 1


def test_connect_sequence_in_int16_mode() -> None:
    clock = FakeClock()
    port = ScriptedPort(int16_sequence(FIRMWARE_2_0_5), clock)
    dev = driver(port, clock, int16=True)
    dev.connect()
    port.assert_consumed()
    assert dev.int16_scale == 10000
    port.feed(sample_frame(800, (0.7071, 0.0, 0.7071, 0.0), int16=True))
    (s,) = dev.poll()
    assert s.sensor_time_s == 2.0
    assert s.quat_wxyz == pytest.approx((0.7071, 0.0, 0.7071, 0.0))
    assert s.gyro == pytest.approx((0.1, 0.2, 0.3))


def int16_sequence(firmware_reply: bytes | None) -> list[tuple[bytes, bytes]]:
    """The int16 connect sequence; ``firmware_reply`` None: the sensor NACKs the version."""
    return [
        (GOTO_COMMAND, ACK),
        (GET_FIRMWARE, NACK if firmware_reply is None else firmware_reply),
        (SET_MODE_I16, ACK),
        (SET_TRANSMIT_I16, ACK),
        (SET_FREQ_100, ACK),
        (GET_CONFIG, CONFIG_REPLY_I16),
        (GOTO_STREAM, ACK),
    ]


# int16 quaternion (0.7071, 0, 0.7071, 0) as firmware before 2.0.5 sends it: 707 = 0x02C3, and
# Euler (0, 0, 0.5) rad as 500 = 0x01F4; angular velocity (0.1, 0.2, 0.3) rad/s as 100, 200, 300.
# Payload: ticks 800 = 0x320, then w, q, Euler: 4 + 10 x 2 = 24 bytes; their byte sum is 1019,
# so LRC = 1 + 9 + 24 + 1019 = 1053 = 0x041D.
OLD_FW_SAMPLE = h(
    "3A 0100 0900 1800 20030000 6400 C800 2C01 C302 0000 C302 0000 0000 0000 F401 1D04 0D0A"
)


def test_firmware_before_2_0_5_reads_int16_orientation_divided_by_1000() -> None:
    clock = FakeClock()
    port = ScriptedPort(int16_sequence(FIRMWARE_2_0_4), clock)
    dev = driver(port, clock, int16=True)
    dev.connect()
    port.assert_consumed()
    assert dev.firmware == lpbus.FirmwareVersion(2, 0, 4) and dev.int16_scale == 1000
    assert dev.link_info()["int16_divisor"] == 1000
    port.feed(OLD_FW_SAMPLE)
    (s,) = dev.poll()
    assert s.sensor_time_s == 2.0
    assert s.quat_wxyz == pytest.approx((0.707, 0.0, 0.707, 0.0), abs=1e-12)
    assert s.euler_rad == pytest.approx((0.0, 0.0, 0.5), abs=1e-12)
    assert s.gyro == pytest.approx((0.1, 0.2, 0.3), abs=1e-12)  # the gyro scale is the same


def test_the_same_old_firmware_bytes_with_the_new_scale_are_no_unit_quaternion() -> None:
    """Forcing the 10000 divisor on 2.0.4 bytes gives |q| = 0.1: every sample is dropped, which is
    what reading the scale from the firmware version prevents."""
    clock = FakeClock()
    port = ScriptedPort(int16_sequence(FIRMWARE_2_0_4), clock)
    dev = driver(port, clock, int16=True, int16_divisor=10000)
    dev.connect()
    assert dev.int16_scale == 10000
    port.feed(OLD_FW_SAMPLE)
    assert dev.poll() == [] and dev.stats.dropped == 1


def test_int16_without_a_firmware_version_fails_unless_the_divisor_is_set() -> None:
    clock = FakeClock()
    port = ScriptedPort(int16_sequence(None)[:2], clock)
    with pytest.raises(ProtocolError, match="int16 divisor"):
        driver(port, clock, int16=True).connect()
    port.assert_consumed()
    port = ScriptedPort(int16_sequence(None), clock)
    dev = driver(port, clock, int16=True, int16_divisor=1000)
    dev.connect()
    port.assert_consumed()
    assert dev.firmware is None and dev.int16_scale == 1000


def test_float32_mode_goes_on_without_a_firmware_version() -> None:
    clock = FakeClock()
    port = ScriptedPort([SEQUENCE[0], (GET_FIRMWARE, NACK), *SEQUENCE[2:]], clock)
    dev = driver(port, clock)
    dev.connect()
    port.assert_consumed()
    assert dev.connected and dev.firmware is None


# Discovery: GOTO_COMMAND_MODE to id 0 (LRC = 0 + 6 = 6), to id 1 on the retry; the ACK of a
# sensor with id 7 (LRC = 7); then every command goes to id 7.
GOTO_COMMAND_ID0 = h("3A 0000 0600 0000 0600 0D0A")
ACK_ID7 = h("3A 0700 0000 0000 0700 0D0A")
GET_FIRMWARE_ID7 = h("3A 0700 2F00 0000 3600 0D0A")


def id7_sequence(first: list[tuple[bytes, bytes]]) -> list[tuple[bytes, bytes]]:
    ack = ACK_ID7
    fw = encode_frame(Command.GET_FIRMWARE_VERSION, lpbus.FirmwareVersion(2, 0, 5).payload(), 7)
    config = encode_frame(Command.GET_CONFIG, lpbus.uint32(0x00070004), 7)
    return [
        *first,
        (GET_FIRMWARE_ID7, fw),
        (encode_frame(Command.SET_LPBUS_DATA_MODE, lpbus.uint32(0), 7), ack),
        (encode_frame(Command.SET_TRANSMIT_DATA, lpbus.uint32(MASK), 7), ack),
        (encode_frame(Command.SET_STREAM_FREQ, lpbus.uint32(100), 7), ack),
        (encode_frame(Command.GET_CONFIG, b"", 7), config),
        (encode_frame(Command.GOTO_STREAM_MODE, b"", 7), ack),
    ]


def test_discovery_takes_the_id_of_the_first_reply() -> None:
    clock = FakeClock()
    port = ScriptedPort(id7_sequence([(GOTO_COMMAND_ID0, ACK_ID7)]), clock)
    dev = driver(port, clock, sensor_id="auto")
    dev.connect()
    port.assert_consumed()
    assert dev.active_id == 7 and dev.sensor_id == "auto"
    assert dev.link_info()["sensor_id"] == 7 and dev.link_info()["sensor_id_configured"] == "auto"
    port.feed(
        sample_frame(4, (1, 0, 0, 0)) + encode_frame(9, sample_frame(4, (1, 0, 0, 0))[7:-4], 7)
    )
    samples = dev.poll()
    assert len(samples) == 1 and dev.stats.foreign_frames == 1  # id 1 is foreign now


def test_discovery_retries_with_id_1_when_id_0_gets_no_answer() -> None:
    clock = FakeClock()
    first = [(GOTO_COMMAND_ID0, b""), (GOTO_COMMAND, ACK_ID7)]
    port = ScriptedPort(id7_sequence(first), clock)
    dev = driver(port, clock, sensor_id="auto", ack_timeout_s=0.2)
    dev.connect()
    port.assert_consumed()
    assert dev.active_id == 7


def test_discovery_that_finds_nothing_says_how_to_set_the_id() -> None:
    clock = FakeClock()
    seq = [(GOTO_COMMAND_ID0, b""), (GOTO_COMMAND, b""), (GOTO_COMMAND_ID0, b"")]
    port = ScriptedPort(seq, clock)
    with pytest.raises(ProtocolError, match=r"3 attempts\); sent to id 0 and 1: .*--sensor-id"):
        driver(port, clock, sensor_id="auto", ack_timeout_s=0.1).connect()
    port.assert_consumed()


def test_a_fixed_id_ignores_replies_from_another_id() -> None:
    clock = FakeClock()
    seq = [(GOTO_COMMAND, ACK_ID7), (GOTO_COMMAND, ACK_ID7)]
    port = ScriptedPort(seq, clock)
    with pytest.raises(ProtocolError, match=r"no ACK for GOTO_COMMAND_MODE .*\(2 attempts\)$"):
        driver(port, clock, ack_timeout_s=0.1, retries=1).connect()
    port.assert_consumed()
    assert port.written == [GOTO_COMMAND, GOTO_COMMAND]


def test_a_config_word_with_another_rate_is_reported() -> None:
    clock = FakeClock()
    at_50 = encode_frame(Command.GET_CONFIG, lpbus.uint32(0x00070003))
    port = ScriptedPort([*SEQUENCE[:5], (GET_CONFIG, at_50), SEQUENCE[6]], clock)
    dev = driver(port, clock)
    dev.connect()
    assert dev.reported_hz == 50 and dev.link_info()["reported_hz"] == 50


def test_streamed_data_before_the_command_mode_ack_is_ignored() -> None:
    clock = FakeClock()
    stream = sample_frame(1, (1, 0, 0, 0)) * 3
    seq = [(GOTO_COMMAND, stream + ACK), *SEQUENCE[1:]]
    port = ScriptedPort(seq, clock)
    dev = driver(port, clock)
    dev.connect()
    port.assert_consumed()
    assert dev.stats.ignored_frames == 3


def test_streaming_decodes_samples_and_counts_bad_frames() -> None:
    clock = FakeClock()
    port = ScriptedPort(SEQUENCE, clock)
    dev = driver(port, clock)
    dev.connect()
    good = sample_frame(400, (1.0, 0.0, 0.0, 0.0))
    bad_lrc = bytearray(sample_frame(404, (1.0, 0.0, 0.0, 0.0)))
    bad_lrc[-4] ^= 0xFF
    short = encode_frame(Command.GET_SENSOR_DATA, b"\x00" * 10)  # valid frame, wrong payload
    port.feed(b"\x00\x3a junk" + good + bytes(bad_lrc) + short + sample_frame(408, (0, 1, 0, 0)))
    samples = []
    while port.in_waiting:
        samples += dev.poll()
    assert [s.sensor_time_s for s in samples] == [1.0, 1.02]
    assert samples[0].quat_wxyz == (1.0, 0.0, 0.0, 0.0)
    assert samples[0].euler_rad == pytest.approx((0.0, 0.0, 0.5))
    assert samples[1].t == clock.t
    assert dev.latest() is samples[1]
    st_ = dev.stats.as_dict()
    assert st_["bad_lrc"] == 1 and st_["bad_payloads"] == 1 and st_["bad_frames"] >= 2
    assert st_["junk_bytes"] >= 5 and st_["samples"] == 2


def test_a_nack_names_the_command() -> None:
    clock = FakeClock()
    port = ScriptedPort([*SEQUENCE[:2], (SET_MODE_F32, NACK)], clock)
    with pytest.raises(ProtocolError, match="refused SET_LPBUS_DATA_MODE"):
        driver(port, clock).connect()
    port.assert_consumed()


def test_no_ack_times_out_after_the_retries() -> None:
    clock = FakeClock()
    port = ScriptedPort([(GOTO_COMMAND, b"")] * 3, clock)
    dev = driver(port, clock, ack_timeout_s=0.5, retries=2)
    t0 = clock.t
    with pytest.raises(
        ProtocolError, match=r"no ACK for GOTO_COMMAND_MODE within 0.5 s \(3 attempts\)"
    ):
        dev.connect()
    port.assert_consumed()
    assert 1.5 <= clock.t - t0 <= 1.5 + 3 * 0.02  # three waits, each ending on a 20 ms read


def test_a_retry_that_gets_its_ack_goes_on() -> None:
    clock = FakeClock()
    port = ScriptedPort([(GOTO_COMMAND, b""), (GOTO_COMMAND, ACK), *SEQUENCE[1:]], clock)
    driver(port, clock, ack_timeout_s=0.2).connect()
    port.assert_consumed()


def test_config_without_orientation_output_is_refused() -> None:
    clock = FakeClock()
    gyro_only = encode_frame(Command.GET_CONFIG, lpbus.uint32(lpbus.BIT_ANGULAR_VELOCITY))
    seq = [*SEQUENCE[:5], (GET_CONFIG, gyro_only)]
    port = ScriptedPort(seq, clock)
    with pytest.raises(ProtocolError, match="neither quaternion nor Euler"):
        driver(port, clock).connect()
    port.assert_consumed()


def test_layout_follows_the_sensors_config_word() -> None:
    """The sensor reports quaternion only: the driver decodes what it really sends."""
    clock = FakeClock()
    quat_only = encode_frame(Command.GET_CONFIG, lpbus.uint32(lpbus.BIT_QUATERNION))
    port = ScriptedPort([*SEQUENCE[:5], (GET_CONFIG, quat_only), SEQUENCE[6]], clock)
    dev = driver(port, clock)
    dev.connect()
    port.feed(
        encode_frame(9, layout_for(lpbus.BIT_QUATERNION).encode(4, {"quaternion": (1, 0, 0, 0)}))
    )
    (s,) = dev.poll()
    assert s.quat_wxyz == (1, 0, 0, 0) and s.euler_rad is None


def test_frames_from_another_sensor_id_are_ignored() -> None:
    clock = FakeClock()
    port = ScriptedPort(SEQUENCE, clock)
    dev = driver(port, clock)
    dev.connect()
    other = encode_frame(
        9,
        layout_for(MASK).encode(
            4, {"angular_velocity": (0, 0, 0), "quaternion": (1, 0, 0, 0), "euler": (0, 0, 0)}
        ),
        sensor_id=2,
    )
    port.feed(other)
    assert dev.poll() == [] and dev.stats.foreign_frames == 1


def test_read_error_drops_the_link_and_the_next_step_reconnects() -> None:
    clock = FakeClock()
    port = ScriptedPort(SEQUENCE + SEQUENCE, clock)
    dev = driver(port, clock)
    dev.run_once()  # connects
    assert dev.connected and dev.stats.reconnects == 0
    port.read_error = serial.SerialException(
        "device reports readiness to read but returned no data"
    )
    dev.run_once()
    assert not dev.connected and dev.status == "reconnecting" and dev.stats.link_drops == 1
    assert not port.closed  # a port object handed in is the caller's to close
    port.read_error = None
    dev.run_once()
    port.assert_consumed()
    assert dev.connected and dev.stats.reconnects == 1


def test_silence_longer_than_the_stale_timeout_drops_the_link() -> None:
    clock = FakeClock()
    port = ScriptedPort(SEQUENCE + SEQUENCE, clock)
    dev = driver(port, clock, stale_timeout_s=0.5)
    dev.run_once()
    port.feed(sample_frame(1, (1, 0, 0, 0)))
    dev.run_once()
    assert dev.connected and dev.stats.samples == 1
    for _ in range(30):  # each empty read takes 20 ms
        dev.run_once()
    assert dev.stats.link_drops == 1
    dev.run_once()
    port.assert_consumed()
    assert dev.connected and dev.stats.reconnects == 1


def test_a_failed_reconnect_waits_and_retries() -> None:
    clock = FakeClock()
    port = ScriptedPort([(GOTO_COMMAND, NACK), *SEQUENCE], clock)
    dev = driver(port, clock, reconnect_interval_s=0.01)
    dev.run_once()
    assert not dev.connected and dev.status == "reconnecting"
    dev.run_once()
    port.assert_consumed()
    assert dev.connected


def test_driver_configuration_is_validated() -> None:
    port = ScriptedPort()
    with pytest.raises(ConfigError, match=r"imu.stream_hz"):
        LpmsB2(port, stream_hz=1000)  # type: ignore[arg-type]
    for hz in (120, 30, 800, 0):  # inside the old [5, 400] range too: only the sensor's rates
        with pytest.raises(ConfigError, match=r"imu.stream_hz: must be one of 5, 10, 25, 50, 100"):
            LpmsB2(port, stream_hz=hz)  # type: ignore[arg-type]
    for hz in (5, 10, 25, 50, 100, 200, 400):
        assert LpmsB2(port, stream_hz=hz).stream_hz == hz  # type: ignore[arg-type]
    for bad_id in (-1, 70000, True, "7"):
        with pytest.raises(ConfigError, match=r"imu.sensor_id"):
            LpmsB2(port, sensor_id=bad_id)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"imu.int16_divisor"):
        LpmsB2(port, int16_divisor=100)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"imu.outputs"):
        LpmsB2(port, outputs=lpbus.BIT_ANGULAR_VELOCITY)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"imu.ack_timeout_s"):
        LpmsB2(port, ack_timeout_s=0)  # type: ignore[arg-type]


def test_unopenable_port_name_is_device_unavailable() -> None:
    from devices.common.base import DeviceUnavailable

    with pytest.raises(DeviceUnavailable, match="/dev/nonexistent-rfcomm"):
        LpmsB2("/dev/nonexistent-rfcomm").connect()


# ------------------------------------------------------------------------------------------------
# Torso inclination

NEUTRAL = (0.5, 0.5, -0.5, 0.5)  # sensor +x up the spine, +z out of the chest


def test_pure_leans_are_rotations_about_the_body_axes() -> None:
    incl = TorsoInclination(NEUTRAL, "+z")
    rn = rotation_from_wxyz(NEUTRAL)
    forward = rn.apply([0.0, 0.0, 1.0])  # out of the chest at neutral, horizontal
    right = np.cross(forward, [0.0, 0.0, 1.0])
    assert forward[2] == pytest.approx(0.0, abs=1e-12)
    lean_fwd = Rotation.from_rotvec(-right * math.radians(30)) * rn
    assert incl(lean_fwd) == pytest.approx((30.0, 0.0), abs=1e-9)
    lean_right = Rotation.from_rotvec(forward * math.radians(20)) * rn
    assert incl(lean_right) == pytest.approx((0.0, 20.0), abs=1e-9)
    assert incl(rn) == pytest.approx((0.0, 0.0), abs=1e-9)


def test_twisting_about_the_spine_changes_neither_inclination() -> None:
    incl = TorsoInclination(NEUTRAL)
    assert incl(incl.orientation(12.0, -7.0, twist_deg=35.0)) == pytest.approx((12.0, -7.0))


@settings(max_examples=200, deadline=None)
@given(
    theta=st.floats(-80, 80),
    phi=st.floats(-80, 80),
    twist=st.floats(-180, 180),
    yaw=st.floats(-180, 180),
)
def test_orientation_is_the_inverse_of_inclination(
    theta: float, phi: float, twist: float, yaw: float
) -> None:
    neutral = Rotation.from_rotvec([0, 0, math.radians(yaw)]) * rotation_from_wxyz(NEUTRAL)
    incl = TorsoInclination(wxyz(neutral), "+z")
    assert incl(incl.orientation(theta, phi, twist)) == pytest.approx((theta, phi), abs=1e-6)


def test_a_vertical_forward_axis_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"imu\.forward_axis"):
        TorsoInclination(NEUTRAL, "+x")  # +x runs up the spine
    with pytest.raises(ConfigError, match=r"imu\.forward_axis"):
        TorsoInclination(NEUTRAL, "forward")


def test_euler_only_samples_give_the_same_inclination() -> None:
    from devices.common.base import ImuSample

    incl = TorsoInclination(NEUTRAL)
    rot = incl.orientation(15.0, 5.0)
    q = ImuSample(0.0, 0.0, quat_wxyz=wxyz(rot))
    e = ImuSample(0.0, 0.0, euler_rad=euler_xyz(rot))
    assert incl.of_sample(e) == pytest.approx(incl.of_sample(q))


@pytest.mark.parametrize("seed", range(20))
def test_euler_xyz_reconstructs_the_rotation_even_at_gimbal_lock(seed: int) -> None:
    rots = [Rotation.random(random_state=seed), rotation_from_wxyz(NEUTRAL)]
    rots.append(Rotation.from_euler("xyz", [0.3, -math.pi / 2, 0.7]))
    for rot in rots:
        back = Rotation.from_euler("xyz", euler_xyz(rot))
        assert (back * rot.inv()).magnitude() < 1e-9
