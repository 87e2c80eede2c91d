"""``swarm-study devices udev``: the Linux udev rules that let a lab account open the devices.

Without them a Linux PC opens the Taranis only as root: ``hid.device().open`` fails with
"open failed", and ``swarm-study devices`` lists the radio but the console cannot read it. The
rules are printed, never installed (that needs root, and a lab PC's administrator decides), with
the commands that install them on stdout as comments, so the output is itself the rules file:

    swarm-study devices udev | sudo tee /etc/udev/rules.d/70-swarm-study.rules

Why each rule is there:

* the Taranis (every VID:PID in :data:`devices.transmitter.taranis.TARANIS_IDS`) twice: the ``usb`` device
  node, which the ``hid`` module of the hidapi wheel opens (it is built on libusb), and the
  ``hidraw`` node, which hidapi's hidraw backend opens (a distribution's hidapi, the ``hidraw``
  module). Both get ``MODE="0660", GROUP="plugdev"`` (any member of plugdev, also over ssh) and
  ``TAG+="uaccess"`` (the user at the seat, through logind, without any group);
* the LPMS-B2 is a Bluetooth serial port, ``/dev/rfcommN``, bound with ``rfcomm``: the rule gives
  it to group ``dialout`` (Debian's default for serial ports, which pyserial opens), so the
  experimenter joins ``dialout`` instead of running the console as root.

The file must sort before ``73-seat-late.rules``, which turns the ``uaccess`` tag into an ACL:
hence ``70-``. This module imports only the id table, so that it runs on any system (on Windows
and macOS no rule is needed; the text says so in its first line).
"""

from __future__ import annotations

import argparse

from devices.transmitter.taranis import TARANIS_IDS

RULES_FILE = "/etc/udev/rules.d/70-swarm-study.rules"
ACCESS = 'MODE="0660", GROUP="plugdev", TAG+="uaccess"'


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "udev",
        help="print the Linux udev rules for the Taranis and the LPMS-B2 (install as root)",
        description=(
            "Prints a udev rules file that lets a non-root account open the Taranis (USB and "
            f"hidraw nodes) and the LPMS-B2's /dev/rfcommN. Install: swarm-study devices udev "
            f"| sudo tee {RULES_FILE}; then sudo udevadm control --reload-rules && sudo udevadm "
            "trigger, and re-plug the radio."
        ),
    )
    p.set_defaults(func=run_udev)


def udev_rules() -> str:
    """The rules file, comments included (they are the install instructions)."""
    lines = [
        "# swarm-study: udev rules for the study devices (Linux only; Windows and macOS need none).",
        "# Install as root, then reload and re-plug the transmitter:",
        f"#   swarm-study devices udev | sudo tee {RULES_FILE}",
        "#   sudo udevadm control --reload-rules && sudo udevadm trigger",
        "#   sudo usermod -aG plugdev,dialout $USER   # then log out and in again",
        "# Check: swarm-study devices (lists the radio), swarm-study devices transmitter.",
        "# The name sorts before 73-seat-late.rules, which applies the uaccess tag.",
        "",
        "# FrSky Taranis X9D Plus as a USB joystick (OpenTX, EdgeTX): the USB device node, opened",
        "# by the hidapi wheel's libusb backend, and the hidraw node of the hidraw backend.",
    ]
    for vid, pid in TARANIS_IDS:
        v, p = f"{vid:04x}", f"{pid:04x}"
        lines += [
            f'SUBSYSTEM=="usb", ATTR{{idVendor}}=="{v}", ATTR{{idProduct}}=="{p}", {ACCESS}',
            f'KERNEL=="hidraw*", SUBSYSTEM=="hidraw", ATTRS{{idVendor}}=="{v}", '
            f'ATTRS{{idProduct}}=="{p}", {ACCESS}',
        ]
    lines += [
        "",
        "# LP-Research LPMS-B2 over Bluetooth SPP: pair it (bluetoothctl), bind it to a serial",
        "# port (sudo rfcomm bind 0 <MAC> 1) and open /dev/rfcomm0; members of dialout may.",
        'KERNEL=="rfcomm[0-9]*", SUBSYSTEM=="tty", MODE="0660", GROUP="dialout"',
        "",
    ]
    return "\n".join(lines)


def run_udev(args: argparse.Namespace) -> int:
    print(udev_rules(), end="")
    return 0
