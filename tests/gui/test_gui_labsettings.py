"""The lab settings page: a round trip changes nothing, a bad value is named and never written,
saved settings apply to the console and go into the next participant's session.json."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from PySide6.QtWidgets import QLineEdit

from app.cli import build_parser
from app.commands import gui
from app.scripted import ScriptedSession
from app.session import ConsoleSettings
from devices.rig import DeviceConfig
from study.labsettings import LabSettings, load
from widgets.labsettings import LabSettingsDialog
from widgets.start import DeviceDialog

pytestmark = pytest.mark.gui

LAB = """results_root = "data"
[devices.imu]
port = "COM5"
sensor_id = 3
stream_hz = 200
[body_mapping]
smoothing_tau_s = 0.3
[sim]
focal_hold = 0.75
"""


def _lab(tmp_path: Path) -> Path:
    p = tmp_path / "lab.toml"
    p.write_text(LAB, encoding="utf-8")
    return p


def _edit(dialog: LabSettingsDialog, key: str) -> QLineEdit:
    w = dialog.fields[key].widget
    assert isinstance(w, QLineEdit)
    return w


def test_save_from_the_page_and_load_again_is_identical(qtbot, tmp_path) -> None:
    first = load(_lab(tmp_path))
    dialog = LabSettingsDialog(first, tmp_path / "copy.toml")
    qtbot.addWidget(dialog)
    assert dialog.tabs.count() == 10  # results + 9 tables (display among them)
    assert _edit(dialog, "sim.flocking.c2_alpha").text() == repr(2.0 * 3.0**0.5)
    saved = []
    dialog.saved.connect(saved.append)
    assert dialog.save_to(tmp_path / "copy.toml")
    again = load(tmp_path / "copy.toml")
    assert again.to_dict() == first.to_dict() and saved[0].to_dict() == first.to_dict()
    assert again.devices.imu.sensor_id == 3 and again.sim.focal_hold == 0.75


def test_a_bad_value_is_named_and_nothing_is_written(qtbot, tmp_path) -> None:
    dialog = LabSettingsDialog(LabSettings(), tmp_path / "lab.toml")
    qtbot.addWidget(dialog)
    _edit(dialog, "body_mapping.deadzone_height_m").setText("five cm")
    assert not dialog.save_to(tmp_path / "lab.toml")
    assert "body_mapping.deadzone_height_m" in dialog.error.text()
    _edit(dialog, "body_mapping.deadzone_height_m").setText("-1")
    assert not dialog.save_to(tmp_path / "lab.toml")
    assert "body_mapping.deadzone_height_m: must be >= 0" in dialog.error.text()
    _edit(dialog, "devices.imu.stream_hz").setText("120")
    _edit(dialog, "body_mapping.deadzone_height_m").setText("0.05")
    assert not dialog.save_to(tmp_path / "lab.toml")
    assert "devices.imu.stream_hz" in dialog.error.text()
    assert not (tmp_path / "lab.toml").exists()


def test_saved_settings_apply_to_the_console_and_are_recorded(make_console, tmp_path) -> None:
    lab = load(_lab(tmp_path))
    window = make_console(
        tmp_path / "data", devices=DeviceConfig(mode="simulated"), lab=lab, sim=lab.sim
    )
    dialog = window.edit_lab_settings()
    _edit(dialog, "devices.imu.port").setText("/dev/rfcomm1")
    _edit(dialog, "body_mapping.deadzone_torso_deg").setText("6.0")
    assert dialog.save_to(tmp_path / "lab.toml")
    dialog.close()
    assert window.rig.config.imu.port == "/dev/rfcomm1" and window.rig.config.mode == "simulated"
    assert window.settings.body_mapping.deadzone_torso_deg == 6.0
    assert window.rig.body_mapping.deadzone_torso_deg == 6.0
    ScriptedSession(window).register("P01")
    session = json.loads((tmp_path / "data" / "P01" / "session.json").read_text())
    recorded = session["config"]["lab_settings"]
    assert recorded["sha256"] == load(tmp_path / "lab.toml").sha256
    assert recorded["resolved"]["devices"]["imu"]["port"] == "/dev/rfcomm1"


def test_gui_command_reads_the_settings_file(tmp_path, monkeypatch) -> None:
    path = _lab(tmp_path)
    args = build_parser().parse_args(["gui", "--settings", str(path), "--simulated"])
    lab = load(args.settings)
    settings = ConsoleSettings.from_lab(lab)
    assert settings.root == tmp_path / "data" and settings.sim.focal_hold == 0.75
    assert lab.device_config("simulated").imu == lab.devices.imu  # the same ImuConfig
    assert lab.device_config("simulated").imu.port == "COM5"
    flag = lab.devices.imu.replace(port="COM9")
    assert lab.device_config("hardware", imu=flag).imu.port == "COM9"  # the flag wins
    monkeypatch.setattr(gui, "hardware_found", lambda port: port == "COM5")
    assert gui.choose_mode(build_parser().parse_args(["gui"]), "COM5") == "hardware"


def test_the_questionnaire_language_comes_from_the_settings(make_console, tmp_path) -> None:
    from core.errors import ConfigError
    from study.records import questionnaire_texts as qt

    texts = tmp_path / "texts"
    texts.mkdir()
    for short in ("tlx", "sus", "final", "demographics"):
        text = (qt.TEXTS_DIR / f"{short}_en_v1.toml").read_text(encoding="utf-8")
        text = text.replace('language = "en"', 'language = "de"')
        if short == "tlx":
            text = text.replace('title = "Mental Demand"', 'title = "Geistige Anforderung"')
        (texts / f"{short}_de_v1.toml").write_text(text, encoding="utf-8")
    path = tmp_path / "lab.toml"
    path.write_text('[questionnaires]\nlanguage = "de"\nfolder = "texts"\n', encoding="utf-8")
    lab = load(path)
    window = make_console(tmp_path / "root", lab=lab)
    assert window.session.texts().tlx.subscales[0].title == "Geistige Anforderung"
    assert window.session.texts().tlx.ref.name == "tlx_de_v1"
    path.write_text('[questionnaires]\nlanguage = "fr"\n', encoding="utf-8")
    with pytest.raises(ConfigError, match="tlx_fr_v"):
        ConsoleSettings.from_lab(load(path))


def test_the_device_dialog_changes_the_imu_port_and_axis_and_keeps_its_id_and_rate(
    make_console, tmp_path
) -> None:
    lab = load(_lab(tmp_path))
    window = make_console(
        tmp_path / "data", devices=lab.device_config("simulated"), lab=lab, sim=lab.sim
    )
    page = window.start_page
    dialog = DeviceDialog(page.device_modes, page.device_values, window)
    assert dialog.imu_port.text() == "COM5" and dialog.forward_axis.currentText() == "+z"
    dialog.imu_port.setText("/dev/rfcomm2")
    dialog.forward_axis.setCurrentText("-x")
    page.devices_change_requested.emit(dialog.values())
    imu = window.rig.config.imu
    assert (imu.port, imu.forward_axis, imu.sensor_id, imu.stream_hz) == (
        "/dev/rfcomm2",
        "-x",
        3,
        200,
    )
    assert window.rig.config.mode == "simulated"
    assert page.device_values["imu"]["port"] == "/dev/rfcomm2"  # the next dialog shows it
    rig = window.rig
    dialog.imu_port.setText("rfcomm2")  # not a serial port name: nothing changes, it is named
    page.devices_change_requested.emit(dialog.values())
    assert window.rig is rig and window.rig.config.imu.port == "/dev/rfcomm2"
    assert "imu.port" in page.table_error.text() and "not a serial port name" in (
        page.table_error.text()
    )
    dialog.close()
