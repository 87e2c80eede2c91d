"""The start screen's pre-session check: click, wait the window, read the table; the report
goes with the next participant registered or resumed."""

from __future__ import annotations

import json

import pytest
from PySide6.QtCore import Qt

from app.scripted import ScriptedSession
from study.records.participants import ResultsRoot

pytestmark = pytest.mark.gui


def test_the_check_runs_from_the_start_screen_and_is_saved_with_the_participant(
    make_console, tmp_path, qtbot
):
    # The fast synthetic rig: its twins' rates are judged on their virtual clock, so a loaded
    # machine cannot fail a rate row (no timing test).
    window = make_console(tmp_path / "root")
    panel = window.start_page.device_check
    panel.duration_s = 0.6
    reports = []
    panel.checked.connect(reports.append)
    qtbot.mouseClick(panel.button, Qt.MouseButton.LeftButton)
    assert panel.running and not panel.button.isEnabled()
    qtbot.waitUntil(lambda: bool(reports), timeout=15_000)
    report = reports[0]
    assert report.passed, report.table_text()
    assert panel.table.rowCount() == len(report.items) and not panel.table.isHidden()
    assert panel.table.item(1, 1).text() == "rate" and panel.table.item(1, 4).text() == "pass"
    assert "passed" in panel.verdict.text()
    ScriptedSession(window).register("P01")
    p = ResultsRoot(tmp_path / "root").open("P01")
    saved = json.loads((p.folder / "checks" / "device-check.json").read_text())
    assert saved["passed"] is True and saved["mode"] == "synthetic"
    assert saved["devices"]["config"]["mode"] == "synthetic"
    # Resuming the same participant with the same check adds nothing; a new check does.
    window.show_start()
    ScriptedSession(window).resume("P01")
    assert not (p.folder / "checks" / "device-check-2.json").exists()


def test_a_failed_row_is_shown_in_the_verdict(make_console, tmp_path):
    from devices.check import CheckItem, CheckReport

    window = make_console(tmp_path / "root")
    panel = window.start_page.device_check
    bad = CheckItem("IMU (LPMS-B2)", "rate", "41.0 Hz", ">= 90 Hz (nominal 100)", False)
    panel.show_report(CheckReport("2026-12-16T09:00:00+00:00", 3.0, "hardware", (bad,)))
    assert "1 check(s) failed" in panel.verdict.text() and "41.0 Hz" in panel.verdict.text()
    assert panel.table.item(0, 4).text() == "FAIL"


def _report(n: int):
    from devices.check import CheckItem, CheckReport

    items = tuple(
        CheckItem(f"Device {i // 4}", f"check {i}", f"{i}.0", f">= {i}", i != 5) for i in range(n)
    )
    return CheckReport("2026-12-16T09:00:00+00:00", 3.0, "simulated", items)


def test_every_row_of_a_full_check_is_in_view_at_the_consoles_default_size(
    make_console, tmp_path, qtbot
):
    """Seventeen rows (the simulated rig's full check): at the console's default window size
    the table shows every one of them at once, without scrolling."""
    window = make_console(tmp_path / "root")
    qtbot.waitExposed(window)
    panel = window.start_page.device_check
    panel.show_report(_report(17))
    qtbot.waitUntil(lambda: panel.table.isVisible())
    window.resize(1400, 900)  # MainWindow's default size
    qtbot.wait(50)
    table = panel.table
    view = table.viewport().rect()
    for r in range(table.rowCount()):
        rect = table.visualRect(table.model().index(r, 0))
        assert view.contains(rect), (r, rect, view)
    assert table.verticalScrollBar().maximum() == 0  # nothing to scroll to
    assert window.height() == 900  # the page fits: its minimum did not push the window taller


def test_the_table_fits_its_rows_but_never_grows_past_the_screen(qtbot):
    from widgets.devicecheck import DeviceCheckPanel

    panel = DeviceCheckPanel()
    qtbot.addWidget(panel)
    panel.show_report(_report(3))
    small = panel.table.minimumHeight()
    panel.show_report(_report(17))
    assert panel.table.minimumHeight() > small
    panel.show_report(_report(400))  # far more than a screen: capped, the rest scrolls
    screen = panel.screen().availableGeometry().height()
    assert panel.table.minimumHeight() <= screen // 2
