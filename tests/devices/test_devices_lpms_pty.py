"""The real pyserial driver against the LPMS-B2 emulator on a pseudo-terminal: the connect
sequence, streaming in both data modes, sensor-id discovery, the int16 scale picked from the
firmware version, junk mid-stream, and reconnection after the radio link goes silent. Waits poll
for a condition with a generous limit; nothing asserts on timing."""

from __future__ import annotations

import itertools
import subprocess
import sys
import time
from collections.abc import Callable

import pytest
import serial

from devices.common.base import ProtocolError
from devices.imu.emulator import LpmsDevice, PtyEmulator, ScriptedMotion, SineMotion
from devices.imu.lpbus import Command, FirmwareVersion
from devices.imu.lpms import LpmsB2
from devices.model.orientation import TorsoInclination

NEUTRAL = (0.5, 0.5, -0.5, 0.5)
SEQUENCE = [
    Command.GOTO_COMMAND_MODE,
    Command.GET_FIRMWARE_VERSION,
    Command.SET_LPBUS_DATA_MODE,
    Command.SET_TRANSMIT_DATA,
    Command.SET_STREAM_FREQ,
    Command.GET_CONFIG,
    Command.GOTO_STREAM_MODE,
]


def wait_for(cond: Callable[[], bool], limit_s: float = 10.0) -> bool:
    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def collect(dev: LpmsB2, n: int, limit_s: float = 10.0) -> list:
    out: list = []
    end = time.monotonic() + limit_s
    while len(out) < n and time.monotonic() < end:
        out += dev.poll()
    return out


@pytest.mark.parametrize("int16", [False, True])
def test_connect_and_stream_over_a_pty(int16: bool) -> None:
    device = LpmsDevice(SineMotion(), neutral_wxyz=NEUTRAL)
    with PtyEmulator(device) as emu:
        dev = LpmsB2(emu.port_name, int16=int16)
        try:
            dev.connect()
            assert isinstance(dev._port, serial.SerialBase)  # the real pyserial port
            assert device.commands == SEQUENCE
            assert device.int16 is int16 and device.stream_hz == 100 and device.streaming
            samples = collect(dev, 50)
        finally:
            dev.close()
        assert wait_for(
            lambda: device.commands[-1] == Command.GOTO_COMMAND_MODE
        )  # left stream mode
    assert len(samples) >= 50
    incl = TorsoInclination(NEUTRAL)
    tol = 0.05 if int16 else 1e-3
    for s in samples:
        want = device.motion(s.sensor_time_s)  # the emulator's pose at the sample's timestamp
        assert incl.of_sample(s) == pytest.approx(want, abs=tol)
    times = [s.sensor_time_s for s in samples]
    assert all(b > a for a, b in itertools.pairwise(times))
    assert dev.stats.bad_frames == 0


def check_inclinations(device: LpmsDevice, samples: list, tol: float) -> None:
    incl = TorsoInclination(NEUTRAL)
    for s in samples:
        assert incl.of_sample(s) == pytest.approx(device.motion(s.sensor_time_s), abs=tol)


@pytest.mark.parametrize("firmware", ["2.0.4", "2.0.5"])
def test_discovers_the_sensor_id_and_the_int16_scale_over_a_pty(firmware: str) -> None:
    """A sensor with id 7 and either firmware: the default driver finds both on its own and
    reads the right angles (an int16 scale off by ten would leave no unit quaternion)."""
    device = LpmsDevice(SineMotion(), sensor_id=7, firmware=firmware, neutral_wxyz=NEUTRAL)
    with PtyEmulator(device) as emu:
        dev = LpmsB2(emu.port_name, int16=True)
        try:
            dev.connect()
            assert dev.active_id == 7 and dev.firmware == FirmwareVersion.parse(firmware)
            assert dev.int16_scale == (1000 if firmware == "2.0.4" else 10000)
            samples = collect(dev, 30)
        finally:
            dev.close()
        # close() writes its last command and returns; the emulator's thread reads it soon
        # after (a loaded machine may stop the emulator first if the test does not wait).
        wait_for(lambda: device.commands[-1:] == [Command.GOTO_COMMAND_MODE], 5.0)
    assert device.commands == [*SEQUENCE, Command.GOTO_COMMAND_MODE]
    assert len(samples) >= 30 and dev.stats.dropped == 0 and dev.stats.foreign_frames == 0
    check_inclinations(device, samples, 0.5 if firmware == "2.0.4" else 0.05)


def test_a_sensor_that_answers_only_its_own_id_needs_it_configured() -> None:
    device = LpmsDevice(sensor_id=7, answers_id_zero=False, neutral_wxyz=NEUTRAL)
    with PtyEmulator(device) as emu:
        auto = LpmsB2(emu.port_name, ack_timeout_s=0.2, retries=1)
        try:
            with pytest.raises(ProtocolError, match=r"sent to id 0 and 1: .*--sensor-id"):
                auto.connect()
        finally:
            auto.close()
        assert device.commands == []  # it never heard a frame for itself
        dev = LpmsB2(emu.port_name, sensor_id=7, stream_hz=200)
        try:
            dev.connect()
            assert dev.reported_hz == 200 and device.stream_hz == 200
            samples = collect(dev, 20)
        finally:
            dev.close()
    assert len(samples) >= 20
    check_inclinations(device, samples, 1e-3)


def test_a_ready_pyserial_port_object_works_too() -> None:
    with PtyEmulator(LpmsDevice(neutral_wxyz=NEUTRAL)) as emu:
        port = serial.Serial(emu.port_name, timeout=0.02)
        try:
            dev = LpmsB2(port)
            dev.connect()
            assert len(collect(dev, 10)) >= 10
            dev.close()
            assert port.is_open  # handed in, so not ours to close
        finally:
            port.close()


def test_junk_in_the_stream_is_counted_and_streaming_goes_on() -> None:
    with PtyEmulator(LpmsDevice(neutral_wxyz=NEUTRAL)) as emu:
        dev = LpmsB2(emu.port_name)
        try:
            dev.connect()
            collect(dev, 5)
            emu.inject(b"\x3a\x01\x00\x09\x00\x02\x00\xff\xff\x00\x00\r\n" + b"\x00\x3a" * 8)
            after = collect(dev, 30)
        finally:
            dev.close()
    assert len(after) >= 30
    assert dev.stats.bad_frames >= 1


def test_reader_thread_reconnects_after_the_link_goes_silent() -> None:
    device = LpmsDevice(neutral_wxyz=NEUTRAL)
    with PtyEmulator(device) as emu:
        dev = LpmsB2(
            emu.port_name,
            stale_timeout_s=0.5,
            ack_timeout_s=0.3,
            retries=0,
            reconnect_interval_s=0.05,
        )
        dev.start()
        try:
            assert wait_for(lambda: dev.stats.samples >= 20)
            device.silent = True  # out of radio range: no replies, no stream
            assert wait_for(lambda: dev.stats.link_drops >= 1)
            assert dev.status in ("reconnecting", "connecting")
            before = dev.stats.samples
            device.silent = False
            assert wait_for(lambda: dev.stats.reconnects >= 1 and dev.stats.samples > before + 20)
            assert dev.status == "streaming"
            assert dev.latest() is not None
        finally:
            dev.close()
    # the connect sequence ran in full again after the drop
    n = len(SEQUENCE)
    starts = [i for i in range(len(device.commands)) if device.commands[i : i + n] == SEQUENCE]
    assert len(starts) >= 2


def test_scripted_motion_interpolates_and_loops() -> None:
    m = ScriptedMotion([(0.0, 0.0, 0.0), (1.0, 10.0, -4.0), (2.0, 0.0, 0.0)])
    assert m(0.5) == pytest.approx((5.0, -2.0))
    assert m(2.5) == pytest.approx((5.0, -2.0))  # loops every 2 s
    with pytest.raises(ValueError, match="increase"):
        ScriptedMotion([(1.0, 0, 0), (0.5, 0, 0)])


def test_emulator_runs_as_a_program_and_prints_its_port() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "devices.imu.emulator", "--seconds", "0.3"],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("/dev/pts/")
    assert "streamed" in lines[-1]
