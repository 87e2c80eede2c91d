"""``swarm-study devices``: what is attached, and live readings from the IMU and the transmitter.

* ``swarm-study devices`` lists serial ports, HID devices with a Taranis VID:PID and the OpenXR
  runtime status;
* ``swarm-study devices imu --port PORT [--sensor-id N|auto] [--rate HZ] [--seconds N] [--json]``
  connects to an LPMS-B2 (:mod:`app.commands.devices_imu`) and prints one line per sample: time,
  sagittal and lateral inclination in degrees, relative to the orientation of the first sample
  (sit upright when it starts);
* ``swarm-study devices transmitter [--seconds N] [--json]`` prints the decoded sticks and knob;
  ``--setup`` finds the radio's channel map (:mod:`app.commands.devices_transmitter`);
* ``swarm-study devices check`` is the pre-session check (:mod:`app.commands.devices_check`);
* ``swarm-study devices udev`` prints the Linux udev rules (:mod:`app.commands.devices_udev`).

``--seconds 0`` (the default for the live readings) runs until Ctrl-C.

The live readings never end in a traceback. What the driver drops (an unusable sample: a zero
quaternion, a NaN, an axis out of range, a report of the wrong length) is reported on stderr as
``imu: dropped N bad sample(s) ...`` at most once a second; a link that drops as
``imu: link lost: ...; reconnecting`` and ``imu: reconnected``, the driver reconnecting on its own.
A device that stays away for ``--reconnect-s`` seconds (10 by default) ends the command with one
``error:`` line and exit status 1, as a device that cannot be opened at all does
(:mod:`app.commands.devices_live`, shared by the readings).
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from app.commands import devices_check, devices_imu, devices_transmitter, devices_udev
from devices.transmitter.taranis import TARANIS_IDS, enumerate_taranis


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("devices", help="list attached devices; live IMU and transmitter readings")
    p.add_argument("--json", action="store_true", help="print the listing as JSON")
    p.set_defaults(func=run_list)
    dsub = p.add_subparsers(dest="devices_command", metavar="DEVICE")

    devices_imu.register(dsub)
    devices_transmitter.register(dsub)
    devices_udev.register(dsub)
    devices_check.register(dsub)


def _serial_ports() -> list[dict[str, str]]:
    from serial.tools import list_ports

    return [
        {"device": p.device, "description": p.description or "", "hwid": p.hwid or ""}
        for p in sorted(list_ports.comports(), key=lambda p: p.device)
    ]


def _openxr_status() -> str:
    try:
        from devices.headset.openxr import runtime_status
    except ImportError as exc:
        return f"unknown: the OpenXR adapter is not available in this build ({exc})"
    return runtime_status()


def _text(v: Any) -> str:
    return v.decode(errors="replace") if isinstance(v, bytes) else str(v or "")


def run_list(args: argparse.Namespace) -> int:
    ports = _serial_ports()
    hids = [
        {
            "path": _text(h.get("path")),
            "vid_pid": f"{h.get('vendor_id', 0):04x}:{h.get('product_id', 0):04x}",
            "product": h.get("product_string") or "",
            "manufacturer": h.get("manufacturer_string") or "",
        }
        for h in enumerate_taranis()
    ]
    openxr = _openxr_status()
    if args.json:
        print(json.dumps({"serial_ports": ports, "taranis": hids, "openxr": openxr}, indent=2))
        return 0
    print("Serial ports (an LPMS-B2 pairs as /dev/rfcommN or a COM port):")
    for p in ports:
        print(f"  {p['device']:<20} {p['description']}  [{p['hwid']}]")
    if not ports:
        print("  (none)")
    ids = ", ".join(f"{v:04x}:{p:04x}" for v, p in TARANIS_IDS)
    print(f"Taranis transmitters (HID {ids}):")
    for h in hids:
        print(f"  {h['vid_pid']}  {h['manufacturer']} {h['product']}  {h['path']}")
    if not hids:
        print("  (none found)")
    print(f"OpenXR: {openxr}")
    return 0
