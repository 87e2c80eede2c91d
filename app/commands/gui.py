"""``swarm-study gui``: the experimenter console.

swarm-study gui                  # hardware when any is found, else laptop mode
swarm-study gui --simulated      # laptop mode: simulated devices, the keyboard flies
swarm-study gui --synthetic      # a synthetic participant (autopilot) flies every run
swarm-study gui --root DIR       # results root (default participants/)
swarm-study gui --settings lab.toml   # the lab's devices, results root and protocol constants
swarm-study gui --lsl            # LSL outlets on (lsl.enabled); --labrecorder bundled|remote
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import sys
from pathlib import Path
from typing import Any

from app.commands.argtypes import forward_axis, serial_port

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("gui", help="the experimenter console")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument(
        "--simulated",
        action="store_true",
        help="simulated devices; the keyboard flies through virtual sticks (laptop mode)",
    )
    mode.add_argument(
        "--synthetic", action="store_true", help="a synthetic participant (autopilot) flies"
    )
    mode.add_argument("--hardware", action="store_true", help="real devices (fall back per device)")
    p.add_argument(
        "--settings",
        type=Path,
        help="lab settings file (TOML: devices, results root, LSL, protocol constants)",
    )
    p.add_argument(
        "--root", type=Path, help="results root (default: the settings' or participants/)"
    )
    p.add_argument(
        "--imu-port",
        type=serial_port,
        help="LPMS-B2 serial port (hardware; overrides the settings)",
    )
    p.add_argument(
        "--imu-axis",
        type=forward_axis,
        help="IMU axis out of the chest (default: the settings' or +z)",
    )
    p.add_argument("--no-headset", action="store_true", help="do not use the OpenXR headset")
    p.add_argument("--no-mirror", action="store_true", help="no desktop FPV mirror window")
    p.add_argument("--consent", type=Path, help="consent text file (default: newest shipped)")
    p.add_argument(
        "--lsl", action="store_true", help="lab streaming layer outlets on (overrides lsl.enabled)"
    )
    p.add_argument(
        "--labrecorder",
        choices=["off", "bundled", "remote"],
        help="an XDF recording per run: the bundled LabRecorderCLI or the lab's LabRecorder "
        "through its remote-control socket (overrides labrecorder.mode; turns LSL on)",
    )
    p.add_argument(
        "--fast",
        action="store_true",
        help="with --synthetic: runs as fast as possible (a quick look at a whole session)",
    )
    p.set_defaults(func=run)


def port_present(name: str) -> bool:
    """Whether a serial port exists: a COM port is listed by pyserial (it is no file on
    Windows), a device node is a path."""
    from devices.common.portnames import WIN_DEVICE_PREFIX

    bare = name.removeprefix(WIN_DEVICE_PREFIX).upper()
    if bare.startswith("COM") and bare[3:].isdigit():
        from serial.tools import list_ports

        return any(
            p.device.upper().removeprefix(WIN_DEVICE_PREFIX) == bare for p in list_ports.comports()
        )
    return Path(name).exists()


def hardware_found(imu_port: str) -> bool:
    """Whether any study hardware is present: an IMU port that exists, a Taranis, a runtime."""
    if imu_port and port_present(imu_port):
        return True
    from devices.transmitter.taranis import enumerate_taranis

    if enumerate_taranis():
        return True
    from devices.headset.openxr import runtime_status

    return runtime_status().startswith("runtime:")


def choose_mode(args: argparse.Namespace, imu_port: str = "") -> str:
    if args.simulated:
        return "simulated"
    if args.synthetic:
        return "synthetic"
    if args.hardware:
        return "hardware"
    if hardware_found(imu_port):
        return "hardware"
    print("no study hardware found: starting in laptop mode (simulated devices)", file=sys.stderr)
    return "simulated"


def run(args: argparse.Namespace) -> int:
    from PySide6.QtWidgets import QApplication

    from app.gui_runtime import GuiRuntime
    from app.main_window import MainWindow
    from app.session import ConsoleSettings
    from study.labsettings import load_or_default

    lab = load_or_default(args.settings)
    imu_flags = {"port": args.imu_port, "forward_axis": args.imu_axis}
    imu = lab.devices.imu.replace(**{k: v for k, v in imu_flags.items() if v is not None})
    flags: dict[str, Any] = {"imu": imu}
    if args.no_headset:
        flags["headset"] = False
    mode = choose_mode(args, imu.port)
    if args.fast and mode != "synthetic":
        print("swarm-study gui: --fast needs --synthetic", file=sys.stderr)
        return 2
    devices = lab.device_config(
        mode, free_running=bool(args.fast), time_scale=5.0 if args.fast else 1.0, **flags
    )
    console: dict[str, Any] = {"consent_file": args.consent, "fpv_mirror": not args.no_mirror}
    if args.root is not None:
        console["root"] = args.root
    if args.lsl or args.labrecorder in ("bundled", "remote"):
        from study.running.runloop import RunLoopConfig

        console["runloop"] = RunLoopConfig(lsl=dataclasses.replace(lab.lsl, enabled=True))
    if args.labrecorder is not None:
        console["labrecorder"] = dataclasses.replace(lab.labrecorder, mode=args.labrecorder)
    settings = ConsoleSettings.from_lab(lab, **console)
    app = QApplication.instance() or QApplication(sys.argv[:1])
    app.setApplicationName("swarm-study")
    runtime = GuiRuntime()
    runtime.install()
    try:
        window = MainWindow(settings, devices)
        window.session.run_active_changed.connect(runtime.set_run_active)
        window.show()
        if os.environ.get("QT_QPA_PLATFORM") == "offscreen":
            log.info("offscreen platform: the console runs without a visible window")
        code = app.exec()
        close_window(window)
        del window
    finally:
        runtime.uninstall()
    return int(code)


def close_window(window: Any) -> None:
    """Release and delete the window now, on this thread: its widget tree is destroyed here,
    not later by whichever garbage collection finds its reference cycles."""
    from PySide6.QtCore import QCoreApplication, QEvent

    window.shutdown()
    window.deleteLater()
    QCoreApplication.sendPostedEvents(None, QEvent.Type.DeferredDelete)
    QCoreApplication.processEvents()
