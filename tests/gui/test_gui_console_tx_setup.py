"""The transmitter set-up from the console's start screen: the map found is saved into the lab
settings file and the rig flies with it from then on."""

from __future__ import annotations

import pytest
from PySide6.QtCore import Qt
from test_gui_tx_setup import AETR, Feed, walk

from devices.model.channels import ChannelMap
from devices.rig import DeviceConfig
from study.labsettings import load

pytestmark = pytest.mark.gui


def test_set_up_from_the_start_screen_saves_and_applies_the_map(make_console, tmp_path, qtbot):
    path = tmp_path / "lab.toml"
    path.write_text('results_root = "data"\n[devices.imu]\nport = "COM5"\n', encoding="utf-8")
    window = make_console(tmp_path / "data", devices=DeviceConfig(mode="simulated"), lab=load(path))
    qtbot.mouseClick(window.start_page.transmitter_button, Qt.MouseButton.LeftButton)
    page = window.tx_setup_page
    assert page is not None and page.settings_path == path
    assert page.source is window.rig.source("transmitter")
    feed = Feed()
    page.source = feed  # an AETR radio with a reversed elevator and the knob on CH6
    page._clock = lambda: feed.t
    walk(page, feed, AETR)
    assert page.save_button.isEnabled()
    qtbot.mouseClick(page.save_button, Qt.MouseButton.LeftButton)
    expected = ChannelMap(lateral=0, forward=1, throttle=2, yaw=3, knob=5, invert=("forward",))
    saved = load(path)
    assert saved.devices.transmitter.channels == expected
    assert saved.devices.imu.port == "COM5"  # the rest of the file is kept
    assert window.settings.lab.devices.transmitter.channels == expected
    assert window.rig.config.channel_map() == expected  # the rig was rebuilt with the map


def test_the_keyboard_is_the_radio_while_the_set_up_is_shown(make_console, tmp_path, qtbot):
    from PySide6.QtTest import QTest

    window = make_console(tmp_path / "data", devices=DeviceConfig(mode="simulated"))
    assert not window.keys_fly()  # the start screen: keys type, they do not fly
    dialog = window.open_transmitter_setup()
    page = window.tx_setup_page
    qtbot.waitUntil(page.isVisible, timeout=5000)
    qtbot.waitUntil(lambda: dialog.isActiveWindow(), timeout=5000)
    assert window.keys_fly()
    QTest.keyPress(page, Qt.Key.Key_W)
    assert "W" in window.rig.sticks.held
    QTest.keyRelease(page, Qt.Key.Key_W)
    assert "W" not in window.rig.sticks.held
    dialog.reject()
    qtbot.waitUntil(lambda: not page.isVisible(), timeout=5000)
    assert not window.keys_fly()
