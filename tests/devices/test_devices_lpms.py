"""The LPMS-B2 driver through a scripted port: the connect sequence byte for byte, streaming,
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
from devices import lpbus
from devices.base import ProtocolError
from devices.lpbus import Command, encode_frame, layout_for
from devices.lpms import LpmsB2, TorsoInclination, euler_xyz, rotation_from_wxyz, wxyz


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
CONFIG_REPLY = h("3A 0100 0400 0400 00000700 1000 0D0A")  # config word 0x00070000
CONFIG_REPLY_I16 = h("3A 0100 0400 0400 00004700 5000 0D0A")
GOTO_STREAM = h("3A 0100 0700 0000 0800 0D0A")

SEQUENCE = [
    (GOTO_COMMAND, ACK),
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
    return LpmsB2(port, clock=clock, **kw)  # type: ignore[arg-type]


def test_connect_sequence_byte_for_byte() -> None:
    clock = FakeClock()
    port = ScriptedPort(SEQUENCE, clock)
    dev = driver(port, clock)
    dev.connect()
    port.assert_consumed()
    assert dev.connected and dev.status == "streaming"
    assert dev.config_word == 0x00070000
    assert dev.layout is not None and dev.layout.mask == MASK


def test_connect_sequence_in_int16_mode() -> None:
    clock = FakeClock()
    seq = [
        (GOTO_COMMAND, ACK),
        (SET_MODE_I16, ACK),
        (SET_TRANSMIT_I16, ACK),
        (SET_FREQ_100, ACK),
        (GET_CONFIG, CONFIG_REPLY_I16),
        (GOTO_STREAM, ACK),
    ]
    port = ScriptedPort(seq, clock)
    dev = driver(port, clock, int16=True)
    dev.connect()
    port.assert_consumed()
    port.feed(sample_frame(800, (0.7071, 0.0, 0.7071, 0.0), int16=True))
    (s,) = dev.poll()
    assert s.sensor_time_s == 2.0
    assert s.quat_wxyz == pytest.approx((0.7071, 0.0, 0.7071, 0.0))
    assert s.gyro == pytest.approx((0.1, 0.2, 0.3))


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
    port = ScriptedPort([(GOTO_COMMAND, ACK), (SET_MODE_F32, NACK)], clock)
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
    seq = [*SEQUENCE[:4], (GET_CONFIG, gyro_only)]
    port = ScriptedPort(seq, clock)
    with pytest.raises(ProtocolError, match="neither quaternion nor Euler"):
        driver(port, clock).connect()
    port.assert_consumed()


def test_layout_follows_the_sensors_config_word() -> None:
    """The sensor reports quaternion only: the driver decodes what it really sends."""
    clock = FakeClock()
    quat_only = encode_frame(Command.GET_CONFIG, lpbus.uint32(lpbus.BIT_QUATERNION))
    port = ScriptedPort([*SEQUENCE[:4], (GET_CONFIG, quat_only), SEQUENCE[5]], clock)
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
    with pytest.raises(ConfigError, match=r"imu.outputs"):
        LpmsB2(port, outputs=lpbus.BIT_ANGULAR_VELOCITY)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"imu.ack_timeout_s"):
        LpmsB2(port, ack_timeout_s=0)  # type: ignore[arg-type]


def test_unopenable_port_name_is_device_unavailable() -> None:
    from devices.base import DeviceUnavailable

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
    from devices.base import ImuSample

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
