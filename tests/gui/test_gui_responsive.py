"""The GUI thread never blocks the run loop: the loop runs on its worker thread, the GUI only
polls the newest snapshot on a timer and gets one signal per run (its end). The tick jitter
while the GUI redraws is measured by ``benchmarks/bench_loop.py``, not asserted here. And in
laptop mode the keyboard flies the swarm through the virtual sticks."""

from __future__ import annotations

import threading

import pytest
from PySide6.QtCore import Qt, QTimer
from PySide6.QtTest import QTest

from app.scripted import ScriptedSession
from devices.rig import DeviceConfig
from study.records.protocol import RECORDED_RUN
from widgets import runpage
from widgets.runpage import ENDED

pytestmark = pytest.mark.gui


def test_the_loop_ticks_on_its_worker_while_the_gui_polls(
    make_console, prepared, qtbot, monkeypatch
):
    p = prepared(lambda step: step.kind == RECORDED_RUN)
    window = make_console(p.results.root, DeviceConfig(mode="synthetic"))  # paced, 100 Hz
    ScriptedSession(window).resume(p.id)
    page = window.current_page()
    beats = []
    heartbeat = QTimer()
    heartbeat.setInterval(10)
    heartbeat.timeout.connect(lambda: beats.append(threading.get_ident()))
    heartbeat.start()
    page.start_button.click()
    runs = window.session.runs
    job = runs.job
    tick_threads: set[int] = set()
    job.input.on_tick = lambda state: tick_threads.add(threading.get_ident())
    ends = []
    runs.run_thread.finished.connect(lambda result: ends.append(result))
    qtbot.waitUntil(lambda: job.snapshot() is not None and job.snapshot().t > 1.5, timeout=20_000)
    monkeypatch.setattr(runpage, "ask_abort_reason", lambda parent: "test over")
    qtbot.waitUntil(page.abort_button.isEnabled, timeout=5000)  # armed 1 s after it appears
    page.abort_button.click()
    qtbot.waitUntil(lambda: page.state == ENDED, timeout=20_000)
    heartbeat.stop()

    gui = threading.get_ident()
    assert tick_threads and gui not in tick_threads  # every tick ran on the worker thread
    assert set(beats) == {gui} and len(beats) > 10  # the GUI thread kept serving its timers
    assert len(ends) == 1  # one signal per run, none per tick
    stats = job.loop.stats
    assert stats.paced_ticks > 150
    # The monitor showed distinct snapshots only, at the poll rate, not per tick.
    assert 0 < runs.frames_polled < stats.paced_ticks
    assert page.monitor.frames_shown == runs.frames_polled


def test_in_laptop_mode_the_keyboard_flies_the_swarm(make_console, prepared, qtbot, monkeypatch):
    p = prepared(lambda step: step.kind == RECORDED_RUN)
    assert p.next_step().interface == "transmitter"
    window = make_console(p.results.root, DeviceConfig(mode="simulated"))
    ScriptedSession(window).resume(p.id)
    page = window.current_page()
    assert page.keyboard_help.isVisibleTo(page)
    qtbot.waitUntil(window.isActiveWindow, timeout=5000)  # keys fly in the active console
    page.start_button.click()
    job = window.session.runs.job
    sticks = window.rig.sticks
    qtbot.waitUntil(lambda: job.snapshot() is not None, timeout=10_000)
    QTest.keyPress(window, Qt.Key.Key_W)
    qtbot.waitUntil(lambda: sticks.sticks().forward > 0.9, timeout=5000)
    qtbot.waitUntil(lambda: job.snapshot().u[0] > 5.0, timeout=5000)  # forward at > 5 m/s
    QTest.keyRelease(window, Qt.Key.Key_W)
    qtbot.waitUntil(lambda: sticks.sticks().forward == 0.0, timeout=5000)  # springs back
    QTest.keyPress(window, Qt.Key.Key_E)  # the knob: more spacing, and it stays
    qtbot.waitUntil(lambda: sticks.sticks().knob > 0.3, timeout=5000)
    QTest.keyRelease(window, Qt.Key.Key_E)
    knob = sticks.sticks().knob
    qtbot.wait(100)
    assert sticks.sticks().knob == pytest.approx(knob)
    monkeypatch.setattr(runpage, "ask_abort_reason", lambda parent: "test over")
    qtbot.waitUntil(page.abort_button.isEnabled, timeout=5000)  # armed 1 s after it appears
    page.abort_button.click()
    qtbot.waitUntil(lambda: page.state == ENDED, timeout=20_000)
