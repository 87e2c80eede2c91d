"""``swarm-study devices``: the listing, the IMU against the pty emulator, the transmitter
against an injected HID device."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from types import SimpleNamespace

import pytest
from devices_fakes import FakeHid

import devices.transmitter.taranis
from app.cli import main
from app.commands import devices as devices_cmd
from devices.imu.emulator import LpmsDevice, PtyEmulator, ScriptedMotion
from devices.transmitter.taranis import encode_report


def test_listing_shows_ports_radios_and_the_openxr_status(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from serial.tools import list_ports

    fake = [SimpleNamespace(device="/dev/rfcomm0", description="LPMS-B2", hwid="BT")]
    monkeypatch.setattr(list_ports, "comports", lambda: fake)
    radio = {
        "path": b"1-2:1.0",
        "vendor_id": 0x1209,
        "product_id": 0x4F54,
        "product_string": "EdgeTX",
        "manufacturer_string": "FrSky",
    }
    monkeypatch.setattr(devices_cmd, "enumerate_taranis", lambda: [radio])
    monkeypatch.setattr(devices_cmd, "_openxr_status", lambda: "no OpenXR runtime (test)")
    assert main(["devices"]) == 0
    out = capsys.readouterr().out
    assert "/dev/rfcomm0" in out and "LPMS-B2" in out
    assert "1209:4f54  FrSky EdgeTX  1-2:1.0" in out
    assert "OpenXR: no OpenXR runtime (test)" in out
    assert main(["devices", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert (
        data["taranis"][0]["vid_pid"] == "1209:4f54"
        and data["serial_ports"][0]["device"] == "/dev/rfcomm0"
    )


def test_openxr_status_comes_from_the_adapter() -> None:
    status = devices_cmd._openxr_status()
    assert isinstance(status, str) and status


def test_imu_prints_one_line_per_sample_relative_to_the_first(
    capsys: pytest.CaptureFixture[str],
) -> None:
    motion = ScriptedMotion(
        [(0.0, 0.0, 0.0), (100.0, 1000.0 / 12, 0.0)], loop=False
    )  # 0.833 deg/s forward
    device = LpmsDevice(motion, neutral_wxyz=(0.5, 0.5, -0.5, 0.5))
    with PtyEmulator(device) as emu:
        rc = main(["devices", "imu", "--port", emu.port_name, "--seconds", "0.6", "--json"])
    captured = capsys.readouterr()
    assert rc == 0
    rows = [json.loads(line) for line in captured.out.splitlines()]
    assert len(rows) >= 20
    assert rows[0]["sagittal_deg"] == 0.0 and rows[0]["lateral_deg"] == 0.0
    for r in rows:
        want = motion(r["sensor_t"])[0] - motion(rows[0]["sensor_t"])[0]
        assert r["sagittal_deg"] == pytest.approx(want, abs=0.01)
        assert r["lateral_deg"] == pytest.approx(0.0, abs=0.01)
    assert '"samples"' in captured.err


def test_imu_text_output(capsys: pytest.CaptureFixture[str]) -> None:
    with PtyEmulator(LpmsDevice(neutral_wxyz=(0.5, 0.5, -0.5, 0.5))) as emu:
        assert main(["devices", "imu", "--port", emu.port_name, "--seconds", "0.3", "--int16"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines and "sagittal" in lines[0] and "lateral" in lines[0]


def test_imu_on_a_missing_port_is_a_clear_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["devices", "imu", "--port", "/dev/no-such-rfcomm", "--seconds", "0.1"]) == 1
    assert "cannot open /dev/no-such-rfcomm" in capsys.readouterr().err


def test_transmitter_prints_sticks_and_knob(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    axes = [
        0.0,
        1.0,
        -0.5,
        0.25,
        0.75,
        0.0,
        0.0,
        0.0,
    ]  # RETA: X yaw, Y forward, Z throttle, Rx lateral, Ry knob
    hid = FakeHid([encode_report(axes, buttons=3), bytes(7)])
    monkeypatch.setattr(devices.transmitter.taranis, "open_taranis", lambda: hid)
    assert main(["devices", "transmitter", "--seconds", "0.1", "--json"]) == 0
    captured = capsys.readouterr()
    (row,) = [json.loads(line) for line in captured.out.splitlines()]
    assert row["forward"] == pytest.approx(1023 / 1024, abs=1e-4) and row["lateral"] == 0.25
    assert row["throttle"] == -0.5 and row["yaw"] == 0.0 and row["knob"] == 0.75
    assert row["buttons"] == 3
    assert '"rejected": 1' in captured.err  # the 7-byte report
    assert hid.closed


def test_no_transmitter_is_a_clear_error(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from devices.common.base import DeviceUnavailable

    def none() -> None:
        raise DeviceUnavailable("no Taranis transmitter found (looked for 0483:5710, 1209:4f54)")

    monkeypatch.setattr(devices.transmitter.taranis, "open_taranis", none)
    assert main(["devices", "transmitter", "--seconds", "0.1"]) == 1
    assert "0483:5710, 1209:4f54" in capsys.readouterr().err


# ---- drops, link drops and a device gone for good (issue 11, finding 8) -----------------------


def _zero_quaternion_frame(device: LpmsDevice) -> bytes:
    from devices.imu import lpbus
    from devices.imu.lpbus import Command

    values = device.sample_values(0.0)
    values["quaternion"] = (0.0, 0.0, 0.0, 0.0)
    payload = lpbus.layout_for(device.config_word).encode(40_000, values)
    return lpbus.encode_frame(Command.GET_SENSOR_DATA, payload, device.sensor_id)


def _when(condition: Callable[[], bool], action: Callable[[], None]) -> threading.Thread:
    """A thread that runs ``action`` once ``condition`` holds (polled; gives up after 60 s)."""

    def wait() -> None:
        deadline = time.monotonic() + 60.0
        while not condition():
            if time.monotonic() > deadline:
                return
            time.sleep(0.005)
        action()

    thread = threading.Thread(target=wait, daemon=True)
    thread.start()
    return thread


def test_imu_reports_a_zero_quaternion_frame_as_a_drop_and_streams_on(
    capsys: pytest.CaptureFixture[str],
) -> None:
    device = LpmsDevice(neutral_wxyz=(0.5, 0.5, -0.5, 0.5))
    with PtyEmulator(device) as emu:
        # The bad frame goes in once the sensor streams (not at a fixed time: on a loaded machine
        # the connect's handshake can take longer than any fixed delay).
        injector = _when(
            lambda: emu.frames_streamed >= 10,
            lambda: emu.inject(_zero_quaternion_frame(device)),
        )
        try:
            rc = main(["devices", "imu", "--port", emu.port_name, "--seconds", "0.8", "--json"])
        finally:
            injector.join()
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "Traceback" not in captured.err
    rows = [json.loads(line) for line in captured.out.splitlines()]
    assert len(rows) >= 40
    assert all(r["sensor_t"] != 100.0 for r in rows)  # 40000 ticks: the bad frame
    assert rows[-1]["sensor_t"] > 0.5  # samples after the bad one were printed
    (drop,) = [line for line in captured.err.splitlines() if line.startswith("imu: dropped")]
    assert "quaternion is zero" in drop
    assert '"dropped": 1' in captured.err


def test_imu_reports_a_link_drop_and_ends_with_one_error_when_the_port_is_gone(
    capsys: pytest.CaptureFixture[str],
) -> None:
    emu = PtyEmulator(LpmsDevice(neutral_wxyz=(0.5, 0.5, -0.5, 0.5)))
    emu.start()
    # The other end of the pty goes away mid-stream: once 30 frames have streamed (not at a
    # fixed time, which a slow connect on a loaded machine could outlast).
    closer = _when(lambda: emu.frames_streamed >= 30, emu.close)
    try:
        t0 = time.monotonic()
        rc = main(
            ["devices", "imu", "--port", emu.port_name, "--seconds", "20", "--reconnect-s", "0.8"]
        )
        took = time.monotonic() - t0
    finally:
        closer.join()
    captured = capsys.readouterr()
    assert rc == 1
    assert "Traceback" not in captured.err
    assert len(captured.out.splitlines()) >= 10  # it streamed before the drop
    err = captured.err.splitlines()
    lost = [line for line in err if line.startswith("imu: link lost")]
    # One loss, the close; a machine loaded enough to starve the reader for the watchdog's 1 s
    # adds a loss (and a reconnect) before it, which is the command reporting it rightly.
    assert lost and all("reconnecting" in line for line in lost), lost
    errors = [line for line in err if "error:" in line]
    assert len(errors) == 1 and "gone" in errors[0] and emu.port_name in errors[0]
    assert took < 10.0


def test_transmitter_reports_read_errors_and_ends_with_one_error_when_gone(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from devices.common.base import DeviceUnavailable

    hid = FakeHid([encode_report([0.5, 0, 0, 0, 0, 0, 0, 0])])
    opened = []

    def opener() -> FakeHid:
        if opened:
            raise DeviceUnavailable("no Taranis transmitter found (unplugged)")
        opened.append(hid)
        return hid

    monkeypatch.setattr(devices.transmitter.taranis, "open_taranis", opener)

    def unplug() -> None:
        hid.error = OSError("read error")

    # Unplugged once its one report was read (not at a fixed time, which the start-up on a
    # loaded machine could outlast).
    unplugger = _when(lambda: not hid.reports, unplug)
    try:
        rc = main(["devices", "transmitter", "--seconds", "20", "--reconnect-s", "0.6"])
    finally:
        unplugger.join()
    captured = capsys.readouterr()
    assert rc == 1
    assert "Traceback" not in captured.err
    assert len(captured.out.splitlines()) == 1  # the one report
    err = captured.err.splitlines()
    lost = [line for line in err if line.startswith("transmitter: read error")]
    assert lost and "reconnecting" in lost[0]
    errors = [line for line in err if "error:" in line and not line.startswith("transmitter:")]
    assert len(errors) == 1 and "gone" in errors[0] and "unplugged" in errors[0]


def test_transmitter_reports_dropped_reports(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    good = encode_report([0.5, 0, 0, 0, 0, 0, 0, 0])
    beyond = good[:3] + bytes([0xFF, 0xFF]) + good[5:]  # X = 65535
    monkeypatch.setattr(
        devices.transmitter.taranis, "open_taranis", lambda: FakeHid([beyond, good])
    )
    assert main(["devices", "transmitter", "--seconds", "0.1"]) == 0
    captured = capsys.readouterr()
    assert len(captured.out.splitlines()) == 1
    (drop,) = [
        line for line in captured.err.splitlines() if line.startswith("transmitter: dropped")
    ]
    assert "axis X is 65535" in drop
