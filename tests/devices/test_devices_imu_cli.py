"""``swarm-study devices imu`` with the sensor-id, rate and int16-divisor options, against the
pty emulator: discovery of another id, the firmware's int16 scale, a configured id for a sensor
that answers only its own, and the usage errors for a rate or id the sensor cannot have."""

from __future__ import annotations

import argparse
import itertools
import json
import statistics

import pytest

from app.cli import main
from app.commands.devices_imu import int16_divisor, sensor_id
from devices.imu.emulator import LpmsDevice, PtyEmulator, ScriptedMotion
from devices.imu.lpbus import Command

NEUTRAL = (0.5, 0.5, -0.5, 0.5)
# 0.833 deg/s forward, no lateral lean: every row's sagittal angle is known
MOTION = ScriptedMotion([(0.0, 0.0, 0.0), (100.0, 1000.0 / 12, 0.0)], loop=False)


def test_option_parsers() -> None:
    assert sensor_id("auto") == "auto" and sensor_id(" AUTO ") == "auto"
    assert sensor_id("7") == 7 and sensor_id("0") == 0 and sensor_id("65535") == 65535
    for bad in ("-1", "65536", "seven", "1.0", ""):
        with pytest.raises(argparse.ArgumentTypeError, match="'auto' or a sensor id"):
            sensor_id(bad)
    assert int16_divisor("auto") is None
    assert int16_divisor("1000") == 1000 and int16_divisor("10000") == 10000
    with pytest.raises(argparse.ArgumentTypeError, match="auto, 1000 or 10000"):
        int16_divisor("100")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--rate", "120"], "argument --rate: invalid choice: 120"),
        (["--rate", "800"], "argument --rate: invalid choice: 800"),
        (["--sensor-id", "x"], "argument --sensor-id: must be 'auto' or a sensor id"),
        (["--int16-divisor", "1"], "argument --int16-divisor: must be auto, 1000 or 10000"),
        (["--forward-axis", "up"], "argument --forward-axis: expected one of +x, -x, +y"),
    ],
)
def test_a_value_the_sensor_cannot_take_is_a_usage_error(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["devices", "imu", "--port", "/dev/no-such-rfcomm", *argv])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_discovers_another_id_and_the_old_firmware_scale(
    capsys: pytest.CaptureFixture[str],
) -> None:
    device = LpmsDevice(MOTION, sensor_id=7, firmware="2.0.4", neutral_wxyz=NEUTRAL)
    with PtyEmulator(device) as emu:
        rc = main(
            ["devices", "imu", "--port", emu.port_name, "--seconds", "0.5", "--json", "--int16"]
        )
    captured = capsys.readouterr()
    assert rc == 0
    assert "imu: sensor id 7 (discovered), firmware 2.0.4, int16 / 1000, 100 Hz" in captured.err
    rows = [json.loads(line) for line in captured.out.splitlines()]
    assert len(rows) >= 15
    first = MOTION(rows[0]["sensor_t"])[0]
    for r in rows:  # int16 at 1/1000: about 0.1 deg of quantisation
        assert r["sagittal_deg"] == pytest.approx(MOTION(r["sensor_t"])[0] - first, abs=0.3)
        assert r["lateral_deg"] == pytest.approx(0.0, abs=0.3)
    stats = json.loads(captured.err.strip().splitlines()[-1].split(": ", 1)[1])
    assert stats["dropped"] == 0 and stats["samples"] >= 15


def test_a_configured_id_and_rate_reach_a_sensor_that_answers_only_its_own_id(
    capsys: pytest.CaptureFixture[str],
) -> None:
    device = LpmsDevice(MOTION, sensor_id=12, answers_id_zero=False, neutral_wxyz=NEUTRAL)
    with PtyEmulator(device) as emu:
        argv = ["devices", "imu", "--port", emu.port_name, "--seconds", "0.4", "--json"]
        rc = main([*argv, "--sensor-id", "12", "--rate", "200"])
    captured = capsys.readouterr()
    assert rc == 0
    assert "imu: sensor id 12 (configured), firmware 2.0.5, float32, 200 Hz" in captured.err
    assert device.stream_hz == 200
    assert Command.SET_STREAM_FREQ in device.commands
    rows = [json.loads(line) for line in captured.out.splitlines()]
    assert len(rows) >= 30  # 200 Hz for 0.4 s, less the connect
    ticks = [round(r["sensor_t"] * 400) for r in rows]  # the sensor's 400 Hz clock
    steps = [b - a for a, b in itertools.pairwise(ticks)]
    assert statistics.mode(steps) == 2  # 2 ticks a sample is 200 Hz (100 Hz would be 4)


def test_the_settings_file_gives_the_port_id_and_rate(
    tmp_path, capsys: pytest.CaptureFixture[str]
) -> None:
    device = LpmsDevice(MOTION, sensor_id=12, answers_id_zero=False, neutral_wxyz=NEUTRAL)
    with PtyEmulator(device) as emu:
        lab = tmp_path / "lab.toml"
        lab.write_text(
            f'[devices.imu]\nport = "{emu.port_name}"\nsensor_id = 12\nstream_hz = 200\n',
            encoding="utf-8",
        )
        rc = main(["devices", "imu", "--settings", str(lab), "--seconds", "0.3", "--json"])
    assert rc == 0
    assert (
        "imu: sensor id 12 (configured), firmware 2.0.5, float32, 200 Hz" in capsys.readouterr().err
    )
    assert device.stream_hz == 200


def test_no_port_anywhere_is_one_error_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["devices", "imu", "--seconds", "0.1"]) == 1
    assert "--port: no port given and none in the settings' devices.imu.port" in (
        capsys.readouterr().err
    )


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["gui", "--imu-port", "rfcomm0"], "argument --imu-port: 'rfcomm0' is not a serial port"),
        (["gui", "--imu-axis", "up"], "argument --imu-axis: expected one of +x, -x, +y"),
        (["devices", "check", "--imu-port", "COM0"], "argument --imu-port: 'COM0' is not a"),
    ],
)
def test_the_consoles_imu_options_are_checked_as_the_settings_are(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
