"""Serial port names (devices/common/portnames.py, ``--port`` through app/commands/argtypes.py): the
Windows, Linux and macOS forms are accepted on every system, a malformed one is refused naming
the accepted forms."""

from __future__ import annotations

import argparse

import pytest

from app.commands.argtypes import serial_port
from core.errors import ConfigError
from devices.common.portnames import serial_port_name

ACCEPTED = {
    "COM5": "COM5",
    "com5": "COM5",
    " COM12 ": "COM12",
    "COM256": "COM256",
    "\\\\.\\COM12": "\\\\.\\COM12",
    "\\\\.\\com3": "\\\\.\\COM3",
    "/dev/rfcomm0": "/dev/rfcomm0",
    "/dev/ttyUSB0": "/dev/ttyUSB0",
    "/dev/ttyACM1": "/dev/ttyACM1",
    "/dev/pts/7": "/dev/pts/7",
    "/dev/tty.LPMS-B2-1234": "/dev/tty.LPMS-B2-1234",
    "/dev/cu.usbserial-A1": "/dev/cu.usbserial-A1",
    "/dev/serial/by-id/usb-FTDI_FT232R-if00-port0": "/dev/serial/by-id/usb-FTDI_FT232R-if00-port0",
    "loop://": "loop://",
    "socket://127.0.0.1:7777": "socket://127.0.0.1:7777",
    "rfc2217://lab-pc:2217": "rfc2217://lab-pc:2217",
}
REFUSED = ["", " ", "COM", "COM0", "COM05", "COM257", "COM5x", "COM 5", "5", "rfcomm0",
           "dev/rfcomm0", "/dev/", "/dev/../etc/passwd", "/tmp/pty", "/dev/tty USB0",
           "\\\\?\\COM5", "\\\\.\\", "http://x", "'COM5'", "COM5;rm"]  # fmt: skip


@pytest.mark.parametrize(("text", "name"), ACCEPTED.items())
def test_accepted_forms(text: str, name: str) -> None:
    assert serial_port_name(text) == name
    assert serial_port(text) == name


@pytest.mark.parametrize("text", REFUSED)
def test_refused_forms_name_the_field_and_the_forms(text: str) -> None:
    with pytest.raises(ConfigError, match=r"^devices\.imu_port: .* is not a serial port name"):
        serial_port_name(text, "devices.imu_port")
    with pytest.raises(argparse.ArgumentTypeError, match=r"expected COM5, .*/dev/rfcomm0"):
        serial_port(text)


def test_a_usage_error_through_argparse(capsys: pytest.CaptureFixture[str]) -> None:
    p = argparse.ArgumentParser(prog="imu")
    p.add_argument("--port", type=serial_port)
    assert p.parse_args(["--port", "com7"]).port == "COM7"
    with pytest.raises(SystemExit) as exc:
        p.parse_args(["--port", "rfcomm0"])
    assert exc.value.code == 2
    assert "argument --port: 'rfcomm0' is not a serial port name" in capsys.readouterr().err
