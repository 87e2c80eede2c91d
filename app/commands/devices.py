"""``swarm-study devices``: what is attached, and live readings from the IMU and the transmitter.

* ``swarm-study devices`` lists serial ports, HID devices with a Taranis VID:PID and the OpenXR
  runtime status;
* ``swarm-study devices imu --port PORT [--seconds N] [--json]`` connects to an LPMS-B2 and
  prints one line per sample: time, sagittal and lateral inclination in degrees, relative to the
  orientation of the first sample (sit upright when it starts);
* ``swarm-study devices transmitter [--seconds N] [--json]`` prints the decoded sticks and knob.

``--seconds 0`` (the default for the live readings) runs until Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

from devices.lpms import LpmsB2, TorsoInclination, sample_rotation
from devices.taranis import CONTROLS, TARANIS_IDS, ChannelMap, TaranisTransmitter, enumerate_taranis


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("devices", help="list attached devices; live IMU and transmitter readings")
    p.add_argument("--json", action="store_true", help="print the listing as JSON")
    p.set_defaults(func=run_list)
    dsub = p.add_subparsers(dest="devices_command", metavar="DEVICE")

    imu = dsub.add_parser("imu", help="stream an LPMS-B2: time, sagittal and lateral inclination")
    imu.add_argument("--port", required=True, help="serial port (/dev/rfcomm0, COM5, a pty...)")
    imu.add_argument("--seconds", type=float, default=0.0, help="stop after N s (0: Ctrl-C)")
    imu.add_argument("--json", action="store_true", help="one JSON object per line")
    imu.add_argument("--int16", action="store_true", help="use the sensor's 16-bit data mode")
    imu.add_argument("--rate", type=int, default=100, help="stream frequency in Hz (default 100)")
    imu.add_argument(
        "--forward-axis", default="+z", help="sensor axis out of the chest (default +z)"
    )
    imu.set_defaults(func=run_imu)

    tx = dsub.add_parser("transmitter", help="read the Taranis: sticks and knob")
    tx.add_argument("--seconds", type=float, default=0.0, help="stop after N s (0: Ctrl-C)")
    tx.add_argument("--json", action="store_true", help="one JSON object per line")
    tx.set_defaults(func=run_transmitter)


def _serial_ports() -> list[dict[str, str]]:
    from serial.tools import list_ports

    return [
        {"device": p.device, "description": p.description or "", "hwid": p.hwid or ""}
        for p in sorted(list_ports.comports(), key=lambda p: p.device)
    ]


def _openxr_status() -> str:
    try:
        from devices.openxr import runtime_status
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


def _until(seconds: float) -> float:
    return time.monotonic() + seconds if seconds > 0 else math.inf


def run_imu(args: argparse.Namespace) -> int:
    dev = LpmsB2(args.port, int16=args.int16, stream_hz=args.rate)
    incl: TorsoInclination | None = None
    t0 = time.monotonic()
    end = _until(args.seconds)
    try:
        dev.connect()
        while time.monotonic() < end:
            for s in dev.poll():
                rot = sample_rotation(s)
                if incl is None:
                    incl = TorsoInclination(rot, args.forward_axis)
                theta, phi = incl(rot)
                t = s.t - t0
                if args.json:
                    row = {
                        "t": round(t, 4),
                        "sensor_t": round(s.sensor_time_s, 4),
                        "sagittal_deg": round(theta, 3),
                        "lateral_deg": round(phi, 3),
                    }
                    print(json.dumps(row), flush=True)
                else:
                    print(f"{t:9.3f}  sagittal {theta:+7.2f}  lateral {phi:+7.2f}", flush=True)
    finally:  # also after Ctrl-C, the way a reading without --seconds ends
        dev.close()
        print(f"LPMS-B2 {args.port}: {json.dumps(dev.stats.as_dict())}", file=sys.stderr)
    return 0


def _sticks_row(t: float, tx: TaranisTransmitter, sample: Any) -> dict[str, Any]:
    sticks = tx.sticks(sample)
    row: dict[str, Any] = {"t": round(t, 4)}
    row.update({name: round(v, 4) for name, v in zip(CONTROLS, sticks.as_tuple(), strict=True)})
    row["buttons"] = sample.buttons
    return row


def run_transmitter(args: argparse.Namespace) -> int:
    tx = TaranisTransmitter(channels=ChannelMap())
    t0 = time.monotonic()
    end = _until(args.seconds)
    try:
        tx.open()
        while time.monotonic() < end:
            for s in tx.poll():
                row = _sticks_row(s.t - t0, tx, s)
                if args.json:
                    print(json.dumps(row), flush=True)
                else:
                    text = "  ".join(f"{k} {row[k]:+.3f}" for k in CONTROLS)
                    print(f"{row['t']:9.3f}  {text}  buttons 0x{row['buttons']:06x}", flush=True)
    finally:  # also after Ctrl-C, the way a reading without --seconds ends
        tx.close()
        print(f"Taranis: {json.dumps(tx.stats.as_dict())}", file=sys.stderr)
    return 0
