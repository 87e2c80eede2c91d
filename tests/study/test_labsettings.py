"""The lab settings file: every bad key named with file, table and key; round trips exact."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from core.errors import ConfigError
from devices.model.channels import ChannelMap
from study import labsettings
from study.labsettings import LabSettings, load, save, save_section


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "lab.toml"
    p.write_text(text, encoding="utf-8")
    return p


def test_an_empty_file_is_the_papers_defaults(tmp_path: Path) -> None:
    s = load(_write(tmp_path, ""))
    assert s.to_dict() == LabSettings().to_dict()
    assert s.protocol.recorded_courses == ("course1", "course2")
    assert s.body_mapping.deadzone_height_m == 0.05 and s.sim.focal_hold == 0.5
    assert len(s.sha256) == 64 and s.source.endswith("lab.toml")


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("colour = 1\n", "lab.toml: colour"),
        ("[devices.imu]\nsensor_id = 70000\n", "lab.toml: devices.imu.sensor_id"),
        ("[devices.imu]\nstream_hz = 120\n", "lab.toml: devices.imu.stream_hz"),
        ("[devices.imu]\nbaud = 9600\n", "lab.toml: devices.imu.baud"),
        ("[devices.imu]\nforward_axis = 'up'\n", "lab.toml: devices.imu.forward_axis"),
        (
            "[devices.transmitter.channels]\nyaw = 'Q'\n",
            "lab.toml: devices.transmitter.channels.yaw",
        ),
        ("[devices.headset]\nenabled = 'yes'\n", "lab.toml: devices.headset.enabled"),
        ("[body_mapping]\ndeadzone_height_m = -1\n", "lab.toml: body_mapping.deadzone_height_m"),
        ("[sim]\nfocal_margin = -0.5\n", "lab.toml: sim.focal_margin"),
        ("[sim]\nfocal_mragin = 0.5\n", "lab.toml: sim.focal_mragin"),
        ("[protocol]\nrecorded_courses = ['course1']\n", "lab.toml: protocol.recorded_courses"),
        ("devices = 3\n", "lab.toml: devices"),
    ],
)
def test_a_bad_value_names_file_table_and_key(tmp_path: Path, text: str, field: str) -> None:
    with pytest.raises(ConfigError) as err:
        load(_write(tmp_path, text))
    assert err.value.field == field, str(err.value)


def test_not_toml_and_missing_file_are_named(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not valid TOML"):
        load(_write(tmp_path, "[devices\n"))
    with pytest.raises(ConfigError, match="not found"):
        load(tmp_path / "none.toml")


def test_round_trip_is_identical(tmp_path: Path) -> None:
    text = (
        "results_root = 'data'\n[devices.imu]\nport = 'COM5'\nsensor_id = 7\nstream_hz = 200\n"
        "[body_mapping]\nsmoothing_tau_s = 0.3\n"
    )
    first = load(_write(tmp_path, text))
    out = tmp_path / "again.toml"
    save(out, first)
    second = load(out)
    assert second.to_dict() == first.to_dict()
    assert second.devices.imu.port == "COM5" and second.devices.imu.sensor_id == 7
    assert second.results_path() == tmp_path / "data"


# The devices tables as the console's settings page and the transmitter set-up wrote them before
# the IMU's settings were declared once (labsettings.save of that code, verbatim).
TODAYS_DEVICES = """results_root = "participants"

[devices.imu]
port = "{port}"
sensor_id = {sensor_id}
forward_axis = "-x"
stream_hz = 200

[devices.transmitter.channels]
forward = "Y"
lateral = "Rx"
throttle = "Z"
yaw = "X"
knob = "Ry"
invert = []
mode = 2

[devices.headset]
enabled = true
"""


@pytest.mark.parametrize(
    ("port", "sensor_id", "expected_id"),
    [("COM5", "12", 12), ("/dev/rfcomm0", '"auto"', "auto")],
)
def test_a_settings_file_of_todays_format_loads_and_feeds_the_rig_unchanged(
    tmp_path: Path, port: str, sensor_id: str, expected_id: object
) -> None:
    text = TODAYS_DEVICES.format(port=port, sensor_id=sensor_id)
    lab = load(_write(tmp_path, text))
    imu = lab.devices.imu
    assert (imu.port, imu.sensor_id, imu.forward_axis, imu.stream_hz) == (
        port,
        expected_id,
        "-x",
        200,
    )
    assert imu.discovers_id == (expected_id == "auto")
    cfg = lab.device_config("hardware")
    assert cfg.imu is imu  # the rig gets the settings' own ImuConfig: nothing is translated
    out = tmp_path / "again.toml"
    save(out, lab)  # written back in the same format, the devices tables byte for byte
    assert out.read_text(encoding="utf-8").startswith(text)


def test_save_section_keeps_the_other_tables_and_refuses_a_bad_table(tmp_path: Path) -> None:
    p = _write(tmp_path, "[devices.imu]\nport = '/dev/rfcomm0'\n")
    reta = ChannelMap(forward="Y", lateral="Rx", throttle="Z", yaw="X")
    save_section(p, ("devices", "transmitter", "channels"), reta.to_dict())
    s = load(p)
    assert s.devices.transmitter.channels == reta and s.devices.imu.port == "/dev/rfcomm0"
    before = p.read_bytes()
    with pytest.raises(ConfigError, match="channels"):
        save_section(p, ("devices", "transmitter", "channels"), {"yaw": "Q"})
    assert p.read_bytes() == before  # the bad table never landed
    fresh = tmp_path / "sub" / "new.toml"
    save_section(fresh, ("lsl",), {"enabled": True})
    assert tomllib.loads(fresh.read_text(encoding="utf-8")) == {"lsl": {"enabled": True}}


def test_provenance_records_file_hash_and_values(tmp_path: Path) -> None:
    s = load(_write(tmp_path, "[lsl]\nenabled = true\n"))
    prov = s.provenance()
    assert prov["sha256"] == s.sha256 and prov["resolved"]["lsl"]["enabled"] is True
    assert labsettings.load_or_default(None).source == ""


def test_the_device_tables_become_the_rigs_config(tmp_path: Path) -> None:
    text = (
        "[devices.imu]\nport = 'COM5'\nsensor_id = 9\nstream_hz = 50\n"
        "[devices.transmitter.channels]\nforward = 'Y'\nlateral = 'X'\nthrottle = 'Z'\n"
        "yaw = 'Rx'\nknob = 'Ry'\n[devices.headset]\nenabled = false\n"
    )
    cfg = load(_write(tmp_path, text)).device_config("hardware")
    assert (cfg.imu.port, cfg.imu.sensor_id, cfg.imu.stream_hz, cfg.headset) == (
        "COM5",
        9,
        50,
        False,
    )
    aetr = cfg.channel_map()
    assert (aetr.lateral, aetr.yaw) == (0, 3)  # X, Rx: the AETR order the lab set up
    assert LabSettings().device_config("simulated").imu.sensor_id == "auto"
    assert LabSettings().device_config("simulated").imu.discovers_id
    assert cfg.replace(imu=cfg.imu.replace(port="COM9")).imu.port == "COM9"
