"""``swarm-study devices check``: the pre-session check as a pass/fail table.

Opens the devices a session would use (``--mode hardware`` by default, the lab settings' ports
with ``--settings lab.toml``), watches them for ``--seconds`` (3 by default) and prints one row
per device and check (found, rate against nominal, sample age, value sanity) and the OpenXR
runtime with its extensions (:mod:`devices.check`). Exit status 0 when every row passes, 1
otherwise; ``--json`` prints the report as JSON and ``--save FILE`` writes it (atomically) for
the session's records.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from app.commands.argtypes import number, serial_port

log = logging.getLogger(__name__)


def register(dsub: argparse._SubParsersAction) -> None:
    p = dsub.add_parser(
        "check", help="pre-session check: every device found, its rate, sample age and values"
    )
    p.add_argument(
        "--mode",
        choices=("hardware", "simulated"),
        default="hardware",
        help="check the hardware (default) or the simulated twins",
    )
    p.add_argument("--settings", type=Path, help="lab settings file (devices.imu.port ...)")
    p.add_argument(
        "--imu-port", type=serial_port, help="the LPMS-B2's serial port (overrides the settings)"
    )
    p.add_argument(
        "--seconds", type=number(0.5, 60.0), default=3.0, help="how long to watch (default 3)"
    )
    p.add_argument("--no-headset", action="store_true", help="leave the OpenXR headset out")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--save", type=Path, help="also write the report as JSON to this file")
    p.set_defaults(func=run_check_command)


def run_check_command(args: argparse.Namespace) -> int:
    from core.fsio import atomic_write_json
    from devices.check import XrProber, run_check
    from devices.rig import DeviceRig
    from study.labsettings import load_or_default

    lab = load_or_default(args.settings)
    headset = lab.devices.headset.enabled and not args.no_headset
    imu = lab.devices.imu.replace(port=args.imu_port) if args.imu_port else lab.devices.imu
    config = lab.device_config(args.mode, imu=imu, headset=headset)
    rig = DeviceRig(config)
    try:
        rig.start()
        report = run_check(rig, args.seconds, probe=XrProber if headset else None)
    finally:
        rig.close()
    for note in rig.notes:
        log.info("devices: %s", note)
    data = report.to_dict() | {"notes": list(rig.notes)}
    if args.save is not None:
        atomic_write_json(args.save, data)
    if args.json:
        print(json.dumps(data, indent=2))
    else:
        for note in rig.notes:
            print(f"note: {note}")
        print(report.table_text())
    return 0 if report.passed else 1
