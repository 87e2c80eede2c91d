"""A study day at the console (issue 9): participant keys never fly a run they should not or
press a button; an invalid run is offered Repeat or Keep; any step can be redone with a reason;
degraded timing is visible on the page, in the run's record and in the status bar.

Laptop mode (simulated devices, the keyboard flies) runs in real time, so these runs are short
and ended by the test; the participant is brought to the step under test headless first.
"""

from __future__ import annotations

import json
import time

import pytest
from PySide6.QtCore import QEvent, Qt
from PySide6.QtTest import QTest
from PySide6.QtWidgets import QApplication

from app import main_window
from app.scripted import ScriptedSession, pump, wait_until
from devices.common.base import ImuSample
from devices.imu.config import ImuConfig
from devices.rig import DeviceConfig, DeviceRig
from sim.logger import read_meta
from study.running.runloop import RunLoop
from widgets import runpage, style
from widgets.devicebar import DeviceStatusBar
from widgets.questionnaires import TLXPage
from widgets.runpage import ENDED, READY, RunPage

pytestmark = pytest.mark.gui
LAPTOP = DeviceConfig(mode="simulated")


def _open_at(make_console, prepared, step_id: str, devices: DeviceConfig = LAPTOP):
    p = prepared(lambda s: s.id == step_id)  # seed 5: the transmitter block comes first
    window = make_console(p.results.root, devices=devices)
    ScriptedSession(window).resume(p.id)
    page = window.current_page()
    assert window.session.step.id == step_id
    # Keys fly only while the console is the active window (offscreen activates it a moment
    # after the show).
    wait_until(window.isActiveWindow, 5, "the console to be the active window")
    return window, page


def _buttons(page: RunPage) -> list:
    return [
        page.start_button,
        page.end_button,
        page.abort_button,
        page.continue_button,
        page.repeat_button,
        page.keep_button,
    ]


def _wait_ended(qtbot, page: RunPage, timeout: int = 20_000) -> None:
    qtbot.waitUntil(lambda: page.state == ENDED, timeout=timeout)


def test_participant_keys_never_press_a_button_and_start_waits_for_neutral_input(
    make_console, prepared, qtbot
) -> None:
    window, page = _open_at(make_console, prepared, "transmitter.free_practice")
    runs = window.session.runs
    assert isinstance(page, RunPage) and page.state == READY
    for b in _buttons(page):
        assert b.focusPolicy() == Qt.FocusPolicy.NoFocus
        assert not b.autoDefault() and not b.isDefault()

    # Space (centre throttle), Return and Enter with no run active: nothing starts.
    for key in (Qt.Key.Key_Space, Qt.Key.Key_Return, Qt.Key.Key_Enter):
        QTest.keyClick(window, key)
        QTest.keyClick(page.start_button, key)
    pump(0.3)
    assert not runs.running and page.state == READY and runs.job is None

    # The live input before Start, and the throttle warning: the throttle is left up.
    qtbot.waitUntil(lambda: "Would deliver" in page.inputs.text(), timeout=3000)
    QTest.keyPress(window, Qt.Key.Key_Up)
    pump(0.5)
    QTest.keyRelease(window, Qt.Key.Key_Up)  # the throttle stays where it was left
    qtbot.waitUntil(lambda: "vertical" in page.start_blocked, timeout=3000)
    assert "vertical +" in page.inputs.text()
    assert page.blocked.isVisible() and "Start is blocked" in page.blocked.text()
    assert not page.start_button.isEnabled()
    page.start_button.click()  # disabled
    page.primary_action()  # the experimenter's shortcut finds nothing to press
    runs.start()  # and the controller refuses too
    assert not runs.running and "Cannot start the run" in page.result.text()
    QTest.keyClick(window, Qt.Key.Key_Space)  # centres the throttle
    qtbot.waitUntil(lambda: page.start_blocked == "", timeout=3000)
    assert page.start_button.isEnabled()

    # The experimenter's shortcut starts it.
    QTest.keyClick(window, Qt.Key.Key_Return, Qt.KeyboardModifier.ControlModifier)
    qtbot.waitUntil(lambda: runs.running, timeout=5000)
    runs.stop("test over")
    _wait_ended(qtbot, page)


def test_a_key_held_across_the_run_end_does_not_fly_the_next_run(
    make_console, prepared, qtbot
) -> None:
    window, page = _open_at(make_console, prepared, "transmitter.free_practice")
    runs = window.session.runs
    sticks = window.rig.sticks
    qtbot.waitUntil(lambda: page.start_button.isEnabled(), timeout=3000)
    page.start_button.click()
    qtbot.waitUntil(lambda: runs.running and runs.job.snapshot() is not None, timeout=5000)
    QTest.keyPress(window, Qt.Key.Key_W)  # held down; its release never comes
    QTest.keyPress(window, Qt.Key.Key_Right)
    qtbot.waitUntil(lambda: runs.job.snapshot().u[0] > 2.0, timeout=5000)
    job = runs.job
    qtbot.waitUntil(page.end_button.isEnabled, timeout=5000)  # armed 1 s after it appears
    page.end_button.click()  # the normal end of free practice
    _wait_ended(qtbot, page)
    assert read_meta(job.run_dir)["outcome"] == "ended"
    assert page.continue_button.isVisible()  # free practice ended by the experimenter is valid
    assert sticks.held == frozenset()
    s = sticks.sticks()
    assert (s.forward, s.yaw, s.throttle) == (0.0, 0.0, 0.0)

    page.continue_button.click()
    nxt = window.current_page()
    assert isinstance(nxt, RunPage) and window.session.step.id == "transmitter.practice_run"
    qtbot.waitUntil(lambda: nxt.start_button.isEnabled(), timeout=3000)
    nxt.start_button.click()
    runs = window.session.runs
    qtbot.waitUntil(lambda: runs.running and runs.job.snapshot() is not None, timeout=5000)
    qtbot.waitUntil(lambda: runs.job.snapshot().t > 0.3, timeout=5000)
    snap = runs.job.snapshot()
    assert list(snap.u[:4]) == [0.0, 0.0, 0.0, 0.0]  # no key is down for this run
    QTest.keyRelease(window, Qt.Key.Key_W)  # the late release changes nothing
    QTest.keyRelease(window, Qt.Key.Key_Right)
    # Losing the keyboard lets go of every key too.
    QTest.keyPress(window, Qt.Key.Key_S)
    qtbot.waitUntil(lambda: "S" in sticks.held, timeout=2000)
    QApplication.sendEvent(QApplication.instance(), QEvent(QEvent.Type.ApplicationDeactivate))
    assert sticks.held == frozenset()
    runs.stop("test over")
    _wait_ended(qtbot, nxt)


def test_an_all_crashed_recorded_run_is_offered_repeat_or_keep(
    make_console, prepared, qtbot, monkeypatch
) -> None:
    window, page = _open_at(make_console, prepared, "transmitter.run1")
    runs = window.session.runs
    run_ids = []
    for attempt in (1, 2):
        qtbot.waitUntil(lambda: not page.start_blocked, timeout=3000)
        (page.start_button if attempt == 1 else page.repeat_button).click()
        qtbot.waitUntil(lambda: runs.running, timeout=5000)
        run_ids.append(runs.job.run_id)
        QTest.keyPress(window, Qt.Key.Key_Down)  # full descent into the floor
        _wait_ended(qtbot, page, timeout=30_000)
        QTest.keyRelease(window, Qt.Key.Key_Down)
        assert read_meta(runs.job.run_dir)["outcome"] == "all_crashed"
        assert "Not valid (every agent crashed)" in page.result.text()
        assert page.repeat_button.isVisible() and page.keep_button.isVisible()
        assert not page.continue_button.isVisible()
        assert window.outline.states()["transmitter.run1"] == "current"
    p = window.model.participant
    invalid = [a for a in p.attempts_of("transmitter.run1") if a.status == "invalid"]
    assert [a.run_id for a in invalid] == run_ids

    monkeypatch.setattr(runpage, "ask_keep_reason", lambda _parent, _why: None)
    page.keep_button.click()  # cancelled: nothing kept
    assert p.next_step().id == "transmitter.run1"
    monkeypatch.setattr(
        runpage, "ask_keep_reason", lambda _parent, why: f"kept for the test ({why})"
    )
    page.keep_button.click()
    assert page.continue_button.isVisible() and not page.keep_button.isVisible()
    rec = p.step_record("transmitter.run1")
    assert rec.run_id == run_ids[1] and rec.kept_invalid is True
    assert rec.keep_reason == "kept for the test (every agent crashed)"
    page.continue_button.click()
    assert window.session.step.id == "transmitter.run2"


def test_a_questionnaire_and_a_run_are_redone_with_a_reason(
    make_console, prepared, qtbot, monkeypatch
) -> None:
    window, _page = _open_at(
        make_console,
        prepared,
        "body.free_practice",
        devices=DeviceConfig(mode="synthetic", free_running=True, time_scale=10.0),
    )
    p = window.model.participant
    old_tlx = p.step_record("transmitter.tlx").file
    old_run = p.step_record("transmitter.run2").run_id
    script = ScriptedSession(window, seed=2)

    monkeypatch.setattr(main_window, "ask_redo", lambda _w, steps: None)
    window.redo_action.trigger()  # cancelled
    assert window.session.step.id == "body.free_practice"
    offered: list[list[str]] = []

    def choose(step_id: str, reason: str):
        def ask(_w, steps):
            offered.append([sid for sid, _title in steps])
            return step_id, reason

        return ask

    monkeypatch.setattr(main_window, "ask_redo", choose("transmitter.tlx", "misread the scale"))
    window.redo_action.trigger()
    assert "consent" not in offered[0] and "transmitter.tlx" in offered[0]
    assert window.session.step.id == "transmitter.tlx"
    assert isinstance(window.current_page(), TLXPage)
    assert window.outline.states()["transmitter.tlx"] == "current"
    script.do_step()
    assert window.session.step.id == "body.free_practice"  # back where the session was
    texts = [window.outline.list.item(i).text() for i in range(window.outline.list.count())]
    assert any("NASA-TLX  (redone)" in t for t in texts if "Transmitter" in t), texts
    new_tlx = p.step_record("transmitter.tlx").file
    assert new_tlx != old_tlx and (p.folder / old_tlx).exists()

    monkeypatch.setattr(main_window, "ask_redo", choose("transmitter.run2", "headset slipped"))
    window.redo_action.trigger()
    assert window.session.step.id == "transmitter.run2"
    script.do_step()
    assert window.session.step.id == "body.free_practice"
    new_run = p.step_record("transmitter.run2").run_id
    assert new_run != old_run and (p.folder / "runs" / old_run / "meta.json").exists()

    session = json.loads((p.folder / "session.json").read_text())
    redos = [a for a in session["attempts"] if a["status"] == "redo"]
    assert [(a["step"], a["reason"]) for a in redos] == [
        ("transmitter.tlx", "misread the scale"),
        ("transmitter.run2", "headset slipped"),
    ]
    assert redos[1]["supersedes"] == {"run_id": old_run}
    superseded = {s["step"] for s in session["steps_completed"] if "superseded" in s}
    assert superseded == {"transmitter.tlx", "transmitter.run2"}


def test_a_starved_run_loop_is_flagged_live_and_in_the_summary(
    make_console, prepared, qtbot, monkeypatch
) -> None:
    step = RunLoop.step

    def starved(self):  # the machine is overloaded: each tick's work takes 15 ms of its 10
        time.sleep(0.015)
        return step(self)

    monkeypatch.setattr(RunLoop, "step", starved)
    window, page = _open_at(make_console, prepared, "transmitter.free_practice")
    runs = window.session.runs
    qtbot.waitUntil(lambda: page.start_button.isEnabled(), timeout=3000)
    page.start_button.click()
    qtbot.waitUntil(lambda: runs.running, timeout=5000)
    qtbot.waitUntil(lambda: "late ticks" in page.timing.text(), timeout=5000)
    qtbot.waitUntil(lambda: style.FAULT_COLOR in page.timing.styleSheet(), timeout=5000)
    job = runs.job
    qtbot.waitUntil(page.end_button.isEnabled, timeout=5000)
    page.end_button.click()
    _wait_ended(qtbot, page)
    q = read_meta(job.run_dir)["quality"]
    assert q["paced"] and q["lateness_p99_ms"] > 5.0 and q["late_share"] > 0.3
    assert "Timing/input quality:" in page.flags.text()
    assert "tick lateness p99" in page.flags.text()
    # The replay of the run says so too.
    page.continue_button.click()
    window.show_start()
    window.open_replay(job.run_dir)
    assert window.current_page() is window.replay
    assert "tick lateness p99" in window.replay.flags.text()
    assert "· valid" in window.replay.info.text()


def test_a_device_below_its_nominal_rate_shows_amber(qtbot) -> None:
    rig = DeviceRig(DeviceConfig(mode="simulated"))  # not started: the test feeds the history
    try:
        now = rig.clock()
        imu = rig.person.imu
        hist = rig.history("imu")
        for k in range(100):  # 50 Hz over the last 2 s, nominal 100 Hz
            s = ImuSample(now - 2.0 + k * 0.02, 0.0, quat_wxyz=(1.0, 0.0, 0.0, 0.0))
            hist.append(s)
            imu.put(s)
        st = {d.key: d for d in rig.status()}
        assert st["imu"].nominal_hz == 100.0 and 40.0 <= st["imu"].rate_hz <= 60.0
        assert st["imu"].degraded and not st["imu"].stale
        assert "below its nominal 100 Hz" in st["imu"].detail
        assert st["head"].stale and not st["head"].degraded  # no sample: red, not amber
        bar = DeviceStatusBar(rig.status)
        qtbot.addWidget(bar)
        bar.refresh()
        looks = bar.looks()
        assert looks["imu"] == "degraded" and looks["head"] == "stale"
        assert style.DEGRADED_COLOR in bar.labels["imu"].styleSheet()
    finally:
        rig.close()


def test_long_status_lines_wrap_instead_of_widening_the_window(qtbot) -> None:
    page = RunPage()
    qtbot.addWidget(page)
    page.show()

    def width() -> int:
        QApplication.processEvents()
        page.layout().activate()
        return page.minimumSizeHint().width()

    narrow = width()
    long_line = "Input (keyboard) would deliver: forward +0.0 m/s, lateral +0.0 m/s " * 6
    page.set_preview(long_line, "the transmitter input is not neutral " * 5)
    page.set_timing("late ticks 136 (19.3%) · input faults 0 · input age 9 ms " * 4, True)
    page.set_state(READY, flags=["tick lateness p99 13.1 ms > 5 ms " * 5])
    assert width() <= max(narrow, 900)  # unwrapped, the input line alone was ~2900 px


def test_hardware_body_input_without_every_device_blocks_start(tmp_path) -> None:
    """With real devices the preview assembles IMU, headset and controllers: an IMU that has
    sent nothing (its port is missing) blocks Start, with the reason."""
    from devices.twins.simulated import synthetic_ranges
    from tests.gui.test_gui_rig import _FakeHeadset

    rig = DeviceRig(
        DeviceConfig(mode="hardware", imu=ImuConfig(port="/dev/swarm-study-no-such-port")),
        headset_factory=_FakeHeadset,
    )
    try:
        assert not rig.body_simulated
        preview = rig.preview("body", synthetic_ranges(0))
        assert preview.u is None and "no sample from every device" in preview.blocking
        assert rig.preview("body", None).blocking == "no calibration yet"
    finally:
        rig.close()
