"""``swarm-study gui``: the experimenter console.

swarm-study gui                  # hardware when any is found, else laptop mode
swarm-study gui --simulated      # laptop mode: simulated devices, the keyboard flies
swarm-study gui --synthetic      # a synthetic participant (autopilot) flies every run
swarm-study gui --root DIR       # results root (default participants/)
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path
from typing import Any

from sim.config import SimConfig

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
    p.add_argument("--root", type=Path, default=Path("participants"), help="results root")
    p.add_argument("--imu-port", default="", help="LPMS-B2 serial port (hardware)")
    p.add_argument("--imu-axis", default="+z", help="IMU axis out of the chest (default +z)")
    p.add_argument("--no-headset", action="store_true", help="do not use the OpenXR headset")
    p.add_argument("--no-mirror", action="store_true", help="no desktop FPV mirror window")
    p.add_argument("--consent", type=Path, help="consent text file (default: newest shipped)")
    p.add_argument(
        "--fast",
        action="store_true",
        help="with --synthetic: runs as fast as possible (a quick look at a whole session)",
    )
    p.set_defaults(func=run)


def hardware_found(imu_port: str) -> bool:
    """Whether any study hardware is present: an IMU port that exists, a Taranis, a runtime."""
    if imu_port and Path(imu_port).exists():
        return True
    from devices.taranis import enumerate_taranis

    if enumerate_taranis():
        return True
    from devices.openxr import runtime_status

    return runtime_status().startswith("runtime:")


def choose_mode(args: argparse.Namespace) -> str:
    if args.simulated:
        return "simulated"
    if args.synthetic:
        return "synthetic"
    if args.hardware:
        return "hardware"
    if hardware_found(args.imu_port):
        return "hardware"
    print("no study hardware found: starting in laptop mode (simulated devices)", file=sys.stderr)
    return "simulated"


def run(args: argparse.Namespace) -> int:
    from PySide6.QtWidgets import QApplication

    from app.gui_runtime import GuiRuntime
    from app.main_window import MainWindow
    from app.session import ConsoleSettings
    from devices.rig import DeviceConfig

    mode = choose_mode(args)
    if args.fast and mode != "synthetic":
        print("swarm-study gui: --fast needs --synthetic", file=sys.stderr)
        return 2
    devices = DeviceConfig(
        mode=mode,
        imu_port=args.imu_port,
        imu_forward_axis=args.imu_axis,
        headset=not args.no_headset,
        free_running=bool(args.fast),
        time_scale=5.0 if args.fast else 1.0,
    )
    settings = ConsoleSettings(
        root=args.root,
        sim=SimConfig(),
        consent_file=args.consent,
        fpv_mirror=not args.no_mirror,
    )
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
