"""``swarm-study gui``: the command starts the console and returns when the window closes."""

from __future__ import annotations

import argparse

import pytest
from PySide6.QtCore import QTimer
from PySide6.QtWidgets import QApplication

from app.cli import build_parser
from app.commands import gui
from app.main_window import MainWindow

pytestmark = pytest.mark.gui


def test_gui_is_a_subcommand_and_defaults_to_laptop_mode_without_hardware(monkeypatch) -> None:
    args = build_parser().parse_args(["gui", "--root", "somewhere"])
    assert args.func is gui.run and str(args.root) == "somewhere"
    monkeypatch.setattr(gui, "hardware_found", lambda port: False)
    assert gui.choose_mode(args) == "simulated"
    monkeypatch.setattr(gui, "hardware_found", lambda port: True)
    assert gui.choose_mode(args) == "hardware"
    assert gui.choose_mode(build_parser().parse_args(["gui", "--synthetic"])) == "synthetic"
    assert gui.choose_mode(build_parser().parse_args(["gui", "--simulated"])) == "simulated"


def test_the_console_starts_and_closes_cleanly(qapp, tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(gui, "hardware_found", lambda port: False)
    seen: list[MainWindow] = []

    def close_it() -> None:
        windows = [w for w in QApplication.topLevelWidgets() if isinstance(w, MainWindow)]
        seen.extend(windows)
        for w in windows:
            assert w.start_page.root.root == tmp_path / "root"
            assert w.rig.config.mode == "simulated" and w.rig.uses_keyboard
            w.close()

    QTimer.singleShot(300, close_it)
    args = argparse.Namespace(
        simulated=False,
        synthetic=False,
        hardware=False,
        settings=None,
        root=tmp_path / "root",
        imu_port="",
        imu_axis="+z",
        no_headset=True,
        no_mirror=True,
        consent=None,
        lsl=False,
        labrecorder=None,
        fast=False,
    )
    assert gui.run(args) == 0
    assert len(seen) == 1 and seen[0]._closed  # devices and threads released


def test_a_com_port_is_present_when_pyserial_lists_it(monkeypatch, tmp_path) -> None:
    from types import SimpleNamespace

    from serial.tools import list_ports

    monkeypatch.setattr(list_ports, "comports", lambda: [SimpleNamespace(device="COM5")])
    assert gui.port_present("COM5") and gui.port_present("com5")
    assert gui.port_present("\\\\.\\COM5") and not gui.port_present("COM6")
    node = tmp_path / "rfcomm0"
    assert not gui.port_present(str(node))
    node.touch()
    assert gui.port_present(str(node))
