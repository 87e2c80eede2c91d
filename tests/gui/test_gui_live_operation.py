"""Live operation on a study day: typing never steers, the FPV mirror never takes the keyboard
or covers the run controls, the first Start answers at once, participant keys never answer the
experimenter's questions, and the participant answers questionnaires in a view of their own.

Laptop mode (simulated devices, the keyboard flies) in real time: runs are short and ended by
the test; the participant is brought to the step under test headless first.
"""

from __future__ import annotations

import errno
import os
import time
from concurrent.futures import Future

import pytest
from PySide6.QtCore import QRect, Qt, QTimer
from PySide6.QtGui import QGuiApplication
from PySide6.QtTest import QTest
from PySide6.QtWidgets import (
    QAbstractSpinBox,
    QApplication,
    QDockWidget,
    QLineEdit,
    QMenuBar,
    QWidget,
)

from app import main_window, session
from app.scripted import ScriptedSession, pump, wait_until
from devices.rig import DeviceConfig
from study.running import warmup
from widgets import runpage, style
from widgets.dialogs import QuestionDialog
from widgets.fpv_mirror import FpvMirrorWindow
from widgets.questionnaires import SUSPage, TLXPage
from widgets.runpage import ENDED, READY, RUNNING, STARTING, RunPage

pytestmark = pytest.mark.gui
LAPTOP = DeviceConfig(mode="simulated")
ASK_BEFORE_CLOSING = main_window.confirm_close_during_run  # (the console fixture answers yes)


def _open_at(make_console, prepared, step_id: str, **settings):
    p = prepared(lambda s: s.id == step_id)  # seed 5: the transmitter block comes first
    window = make_console(p.results.root, devices=LAPTOP, **settings)
    ScriptedSession(window).resume(p.id)
    assert window.session.step.id == step_id
    wait_until(window.isActiveWindow, 5, "the console to be the active window")
    return window, window.current_page()


def _neutral(sticks) -> bool:
    s = sticks.sticks()
    return sticks.held == frozenset() and (s.forward, s.lateral, s.yaw, s.throttle) == (0, 0, 0, 0)


def _global_rect(w: QWidget) -> QRect:
    return QRect(w.mapToGlobal(w.rect().topLeft()), w.size())


def _start_and_wait(qtbot, window, page: RunPage) -> None:
    qtbot.waitUntil(lambda: not page.start_blocked, timeout=5000)
    page.start_button.click()
    runs = window.session.runs
    qtbot.waitUntil(lambda: runs.running and runs.job.snapshot() is not None, timeout=30_000)


def _stop(qtbot, window, page: RunPage) -> None:
    window.session.runs.stop("test over")
    qtbot.waitUntil(lambda: page.state == ENDED, timeout=20_000)


# ---- 1. stick keys never steal typing -----------------------------------------------------------
def test_typing_in_every_lab_settings_field_keeps_the_text_and_leaves_the_sticks_alone(
    make_console, prepared, qtbot
) -> None:
    window, page = _open_at(make_console, prepared, "transmitter.free_practice")
    assert isinstance(page, RunPage) and window.flying_page_shown
    sticks = window.rig.sticks
    knob = sticks.sticks().knob
    dialog = window.edit_lab_settings()
    qtbot.waitUntil(dialog.isActiveWindow, timeout=5000)
    edits = [
        e
        for e in dialog.findChildren(QLineEdit)
        if not e.isReadOnly() and not isinstance(e.parent(), QAbstractSpinBox)
    ]
    assert len(edits) >= 10, "the lab settings page has text fields on every tab"
    for edit in edits:
        for i in range(dialog.tabs.count()):  # the field's tab on top, as a click would do
            if dialog.tabs.widget(i).isAncestorOf(edit):
                dialog.tabs.setCurrentIndex(i)
        assert edit.isVisibleTo(dialog)
        edit.setFocus()
        qtbot.waitUntil(edit.hasFocus, timeout=2000)
        edit.clear()
        QTest.keyClicks(edit, "wasdqe")
        assert edit.text() == "wasdqe", edit.objectName() or edit.placeholderText()
        assert not window.keys_fly()
        assert _neutral(sticks) and sticks.sticks().knob == knob
    # A path typed into a field of the main window's own pages is not flown either.
    dialog.close()
    window.activateWindow()  # the experimenter clicks back on the console
    qtbot.waitUntil(window.isActiveWindow, timeout=5000)
    assert window.keys_fly()  # back on the run page, the keys fly again
    QTest.keyPress(window, Qt.Key.Key_W)
    assert "W" in sticks.held
    QTest.keyRelease(window, Qt.Key.Key_W)
    qtbot.waitUntil(lambda: _neutral(sticks), timeout=5000)  # the stick springs back


def test_keys_do_not_fly_while_another_window_is_active(make_console, prepared, qtbot) -> None:
    window, _page = _open_at(make_console, prepared, "transmitter.free_practice")
    other = QWidget()
    qtbot.addWidget(other)
    other.show()
    other.activateWindow()
    qtbot.waitUntil(other.isActiveWindow, timeout=5000)
    assert not window.keys_fly()
    QTest.keyPress(other, Qt.Key.Key_W)
    assert _neutral(window.rig.sticks)
    QTest.keyRelease(other, Qt.Key.Key_W)


# ---- 2. the FPV mirror --------------------------------------------------------------------------
def test_one_screen_the_mirror_is_docked_beside_the_run_controls_and_never_takes_focus(
    make_console, prepared, qtbot
) -> None:
    window, page = _open_at(make_console, prepared, "transmitter.free_practice", fpv_mirror=True)
    host = window.mirror
    assert host.docked and host.window is None
    mirror = host.mirror
    qtbot.waitUntil(lambda: mirror.frames_shown >= 1, timeout=30_000)  # the start pose
    assert mirror.focusPolicy() == Qt.FocusPolicy.NoFocus
    assert window.isActiveWindow() and QApplication.focusWidget() is not mirror
    dock = window.findChild(QDockWidget, "fpv-mirror")
    assert dock is not None and dock.isVisible()
    for control in (page.start_button, page.inputs, page.monitor):
        assert not _global_rect(dock).intersects(_global_rect(control))
    # Ctrl+Return with the keyboard "on" the mirror (a click on it) starts the run.
    qtbot.mouseClick(mirror, Qt.MouseButton.LeftButton)
    QTest.keyClick(mirror, Qt.Key.Key_Return, Qt.KeyboardModifier.ControlModifier)
    runs = window.session.runs
    qtbot.waitUntil(lambda: runs.running, timeout=30_000)
    run_dir = runs.job.run_dir
    qtbot.waitUntil(lambda: (run_dir / "samples.csv").exists(), timeout=5000)
    _stop(qtbot, window, page)
    window.show_start()
    assert not host.visible and host.mirror is mirror  # put away, not destroyed


def test_on_a_second_screen_the_mirror_window_hands_the_keyboard_back(
    make_console, prepared, qtbot, monkeypatch
) -> None:
    real = QGuiApplication.screens()
    monkeypatch.setattr(session.QGuiApplication, "screens", lambda: [*real, *real])
    window, page = _open_at(make_console, prepared, "transmitter.free_practice", fpv_mirror=True)
    host = window.mirror
    assert isinstance(host.window, FpvMirrorWindow) and not host.docked
    mw = host.window
    assert mw.testAttribute(Qt.WidgetAttribute.WA_ShowWithoutActivating)
    assert mw.windowFlags() & Qt.WindowType.WindowDoesNotAcceptFocus
    mw.activateWindow()  # the offscreen platform activates it: the console takes it back
    qtbot.waitUntil(window.isActiveWindow, timeout=5000)
    # Ctrl+Return delivered to the mirror window starts the run (application shortcut).
    QTest.keyClick(mw, Qt.Key.Key_Return, Qt.KeyboardModifier.ControlModifier)
    runs = window.session.runs
    qtbot.waitUntil(lambda: runs.running, timeout=30_000)
    # Stick keys reach the sticks, not the mirror.
    QTest.keyPress(window, Qt.Key.Key_W)
    assert "W" in window.rig.sticks.held
    QTest.keyRelease(window, Qt.Key.Key_W)
    _stop(qtbot, window, page)
    before = mw
    page.continue_button.click()
    nxt = window.current_page()
    assert isinstance(nxt, RunPage)
    assert host.window is before  # the same window for the next run


# ---- 3. the first Start -------------------------------------------------------------------------
class _Pending:
    """A preparation that is not done until the test says so."""

    def __init__(self) -> None:
        self.future: Future[float] = Future()

    def finish(self) -> None:
        self.future.set_result(0.0)


def test_a_start_during_the_preparation_says_preparing_and_starts_when_ready(
    make_console, prepared, qtbot, monkeypatch
) -> None:
    window, page = _open_at(make_console, prepared, "transmitter.free_practice")
    pending = _Pending()
    prep = warmup.Warmup(pending.future)
    monkeypatch.setattr(warmup, "current", lambda: prep)
    qtbot.waitUntil(lambda: not page.start_blocked, timeout=5000)
    t0 = time.monotonic()
    page.start_button.click()
    assert time.monotonic() - t0 < 5.0  # the click returns (not a timing bar: a hang check)
    assert page.state == STARTING and "Preparing" in page.result.text()
    assert not page.start_button.isVisible() and not page.end_button.isVisible()
    page.start_button.click()  # a second click finds nothing
    QTest.keyClick(window, Qt.Key.Key_Return, Qt.KeyboardModifier.ControlModifier)
    pump(0.3)
    runs = window.session.runs
    assert not runs.running and runs.job is None and page.state == STARTING
    pending.finish()
    qtbot.waitUntil(lambda: runs.running, timeout=30_000)
    assert page.state == RUNNING
    _stop(qtbot, window, page)
    assert len(window.model.participant.run_dirs()) == 1  # one run, not two


def test_the_console_prepares_the_run_pipeline_when_it_opens(make_console, tmp_path) -> None:
    window = make_console(tmp_path / "root", devices=LAPTOP)
    prep = window.warmup
    assert prep is not None and prep is warmup.current()
    assert prep.wait(120)
    assert prep.error is None and prep.seconds is not None
    wait_until(lambda: not window.warmup_timer.isActive(), 5, "the status bar to say ready")
    assert window.warmup_state().startswith("done in")


def test_the_status_bar_says_while_the_simulation_is_prepared(
    make_console, tmp_path, monkeypatch
) -> None:
    pending = _Pending()
    monkeypatch.setattr(warmup, "start", lambda **_: warmup.Warmup(pending.future))
    window = make_console(tmp_path / "root", devices=LAPTOP)
    assert "Preparing the simulation" in window.prep_label.text()
    assert window.prep_label.isVisible() and window.prep_label.width() > 100
    pending.finish()
    wait_until(lambda: "ready" in window.prep_label.text(), 5, "the status bar to say ready")


def test_end_and_abort_sit_away_from_start_and_ignore_clicks_in_their_first_second(
    make_console, prepared, qtbot
) -> None:
    window, page = _open_at(make_console, prepared, "transmitter.free_practice")
    start_rect = _global_rect(page.start_button)
    _start_and_wait(qtbot, window, page)
    for b in (page.end_button, page.abort_button):
        assert b.isVisible() and not _global_rect(b).intersects(start_rect)
    clicked_at = time.monotonic()
    page.end_button.click()  # within its first second: ignored
    QTest.keyClick(window, Qt.Key.Key_Period, Qt.KeyboardModifier.ControlModifier)
    asked = []
    saved = runpage.ask_abort_reason
    runpage.ask_abort_reason = lambda parent: asked.append(1) or "no"
    try:
        page.abort_button.click()
    finally:
        runpage.ask_abort_reason = saved
    if time.monotonic() - clicked_at < runpage.ARM_DELAY_S:  # (a stalled machine: skip this)
        pump(0.05)
        assert page.state == RUNNING and not asked
        assert not page.end_button.isEnabled()
    qtbot.waitUntil(page.end_button.isEnabled, timeout=5000)
    page.end_button.click()
    qtbot.waitUntil(lambda: page.state == ENDED, timeout=20_000)
    assert page.continue_button.isVisible()


def test_the_arming_delay_follows_the_pages_clock(qtbot) -> None:
    page = RunPage()
    qtbot.addWidget(page)
    now = [100.0]
    page.clock = lambda: now[0]
    page.set_state(RUNNING)
    assert not page.ending_armed and not page.abort_button.isEnabled()
    now[0] += runpage.ARM_DELAY_S - 0.01
    page._arm()
    assert not page.abort_button.isEnabled()
    now[0] += 0.02
    page._arm()
    assert page.ending_armed and page.abort_button.isEnabled()
    page.set_state(ENDED)
    page.set_state(RUNNING)  # a new run: disarmed again
    assert not page.ending_armed


# ---- 4. participant keys never answer the experimenter's dialogs ----------------------------------
def test_participant_keys_do_not_answer_the_close_question_during_a_run(
    make_console, prepared, qtbot
) -> None:
    window, page = _open_at(make_console, prepared, "transmitter.run1")
    _start_and_wait(qtbot, window, page)
    sticks = window.rig.sticks
    seen: dict[str, object] = {}

    def press_keys() -> None:
        dialog = QApplication.activeModalWidget()
        seen["dialog"] = dialog
        assert isinstance(dialog, QuestionDialog)
        for b in (dialog.accept_button, dialog.reject_button):
            seen.setdefault("policies", []).append(
                (b.focusPolicy(), b.isDefault(), b.autoDefault())
            )
        for key in (Qt.Key.Key_Space, Qt.Key.Key_Return, Qt.Key.Key_Enter, Qt.Key.Key_Escape):
            QTest.keyClick(dialog, key)
        seen["open_after_keys"] = dialog.isVisible()
        QTest.keyPress(dialog, Qt.Key.Key_W)  # a stick key still flies the swarm
        seen["w_held"] = "W" in sticks.held
        QTest.keyRelease(dialog, Qt.Key.Key_W)
        QTest.keyClick(dialog, Qt.Key.Key_N, Qt.KeyboardModifier.ControlModifier)

    QTimer.singleShot(300, press_keys)
    answer_yes = main_window.confirm_close_during_run
    main_window.confirm_close_during_run = ASK_BEFORE_CLOSING
    try:
        window.close()  # asks: a run is in progress
    finally:
        main_window.confirm_close_during_run = answer_yes
    assert seen["open_after_keys"] is True
    assert seen["w_held"] is True
    assert all(
        p == (Qt.FocusPolicy.NoFocus, False, False)
        for p in seen["policies"]  # type: ignore[union-attr]
    )
    assert window.isVisible() and window.session.runs.running  # Ctrl+N: the run goes on
    _stop(qtbot, window, page)


def test_the_question_is_answered_by_its_modified_shortcut(qtbot) -> None:
    parent = QWidget()
    qtbot.addWidget(parent)
    answers = []

    def answer() -> None:
        dialog = QApplication.activeModalWidget()
        QTest.keyClick(dialog, Qt.Key.Key_Space)
        QTest.keyClick(dialog, Qt.Key.Key_Y, Qt.KeyboardModifier.ControlModifier)

    QTimer.singleShot(200, answer)
    answers.append(ASK_BEFORE_CLOSING(parent))
    assert answers == [True]


# ---- 5. the participant's own view ---------------------------------------------------------------
def test_questionnaires_show_alone_in_the_participants_view_in_large_type(
    make_console, prepared, qtbot
) -> None:
    window, _page = _open_at_questionnaire(make_console, prepared, qtbot)
    view = window.participant_view
    page = view.page
    assert isinstance(page, TLXPage) and view.showing and view.isFullScreen()
    assert window.current_page() is page
    # Nothing of the experimenter's: no outline, no menu, no status bar in the view.
    assert not view.isAncestorOf(window.outline) and not view.findChildren(QMenuBar)
    assert page.window() is view
    items = [w for w in page.findChildren(QWidget) if w.property(style.PARTICIPANT_ITEM)]
    assert len(items) == 6
    for w in items:
        assert w.font().pointSizeF() >= 18, w.text()
    # Participant keys do not leave it: Escape and a close do nothing.
    QTest.keyClick(view, Qt.Key.Key_Escape)
    view.close()
    assert view.showing
    # The experimenter's shortcut does, and the menu gives it back.
    qtbot.waitUntil(view.isActiveWindow, timeout=5000)
    QTest.keyClick(
        view, Qt.Key.Key_E, Qt.KeyboardModifier.ControlModifier | Qt.KeyboardModifier.ShiftModifier
    )
    qtbot.waitUntil(lambda: not view.isVisible(), timeout=3000)
    assert window.current_page() is page and page.window() is window
    window.show_participant_view()
    assert view.showing and view.page is page
    # Answered and submitted in the view: the SUS follows in the view, then the console
    # returns to the experimenter.
    ScriptedSession(window).do_step()
    qtbot.waitUntil(lambda: isinstance(view.page, SUSPage), timeout=5000)
    nxt = window.current_page()
    assert view.page is nxt and view.showing
    for w in (w for w in nxt.findChildren(QWidget) if w.property(style.PARTICIPANT_ITEM)):
        assert w.font().pointSizeF() >= 18
    ScriptedSession(window).do_step()
    qtbot.waitUntil(lambda: view.page is None, timeout=5000)
    assert window.current_page().window() is window
    qtbot.waitUntil(window.isActiveWindow, timeout=5000)


def _open_at_questionnaire(make_console, prepared, qtbot):
    p = prepared(lambda s: s.kind == "tlx")
    window = make_console(p.results.root, devices=LAPTOP)
    ScriptedSession(window).resume(p.id)
    qtbot.waitUntil(lambda: window.participant_view.showing, timeout=5000)
    return window, window.current_page()


def test_the_participant_view_goes_to_the_second_screen(qtbot, monkeypatch) -> None:
    from widgets import participant_view

    primary = QGuiApplication.primaryScreen()
    other = object()
    monkeypatch.setattr(participant_view.QGuiApplication, "screens", lambda: [primary, other])
    console = QWidget()
    qtbot.addWidget(console)
    assert participant_view.participant_screen(console) is other
    monkeypatch.setattr(participant_view.QGuiApplication, "screens", lambda: [primary])
    assert participant_view.participant_screen(console) is primary


def test_the_timing_line_after_a_run_gives_the_whole_runs_figures(
    make_console, prepared, qtbot
) -> None:
    window, page = _open_at(make_console, prepared, "transmitter.free_practice")
    assert "Ctrl+. ends free practice" in page.shortcut_help.text()
    _start_and_wait(qtbot, window, page)
    qtbot.waitUntil(page.end_button.isEnabled, timeout=5000)
    page.end_button.click()
    qtbot.waitUntil(lambda: page.state == ENDED, timeout=20_000)
    assert page.timing.text().startswith("whole run: late ticks")
    page.continue_button.click()
    nxt = window.current_page()
    assert isinstance(nxt, RunPage) and nxt.state == READY
    assert "Ctrl+." not in nxt.shortcut_help.text()  # only free practice is ended that way


def test_in_laptop_mode_the_mirror_is_the_participants_display_and_logs_its_frames(
    make_console, prepared, qtbot
) -> None:
    """No headset: the mirror draws the run from the run's feed, so the run folder gets the
    mirror's frame log, the live timing line shows its frame rate and the whole-run line its
    frame quality."""
    import json

    from sim.runfolder import read_frame_log

    window, page = _open_at(make_console, prepared, "transmitter.free_practice", fpv_mirror=True)
    _start_and_wait(qtbot, window, page)
    runs = window.session.runs
    assert runs.display_name == "mirror"
    qtbot.waitUntil(lambda: " · mirror " in page.timing.text(), timeout=20_000)
    run_dir = runs.job.run_dir
    _stop(qtbot, window, page)
    meta = json.loads((run_dir / "meta.json").read_text(encoding="utf-8"))
    q = meta["quality"]["frames"]
    assert q["display"] == "mirror" and q["frames"] > 0 and q["display_hz"] == 30.0
    log = read_frame_log(run_dir)
    assert log is not None and len(log.frames) == q["frames"]
    assert "mirror" in page.timing.text() and page.timing.text().startswith("whole run:")


def test_a_console_restart_keeps_the_keyboard_knob_so_the_spacing_stays(
    make_console, tmp_path, qtbot
) -> None:
    root = tmp_path / "root"
    first = make_console(root, devices=LAPTOP)
    sticks = first.rig.keyboard()
    sticks.set(knob=-1.0, throttle=0.25)  # spacing at its 1 m end, the throttle left up
    first.close()
    first.shutdown()
    second = make_console(root, devices=LAPTOP)
    again = second.rig.keyboard()
    assert again is not sticks
    s = again.sticks()
    assert (s.knob, s.throttle) == (-1.0, 0.25)


def test_participant_pages_keep_their_large_type_once_shown_in_the_console(
    make_console, tmp_path
) -> None:
    """Qt resets the fonts of a style-sheeted page's widgets when it is reparented and first
    shown; the console gives them back (the demographics came out in 9 pt under X11)."""
    from PySide6.QtWidgets import QLabel

    from widgets.questionnaires import DemographicsPage

    window = make_console(tmp_path / "root", devices=LAPTOP)
    script = ScriptedSession(window)
    script.register("P01")
    script.do_step()  # consent
    page = window.current_page()
    assert isinstance(page, DemographicsPage) and page.isVisible()
    pump(0.2)
    sizes = {lab.text(): lab.font().pointSizeF() for lab in page.findChildren(QLabel)}
    assert sizes and all(size >= style.PARTICIPANT_FONT_PT for size in sizes.values()), sizes


# ---- the console on a read-only or full disk -----------------------------------------------------
@pytest.mark.parametrize(
    ("where", "err"),
    [("open", errno.EROFS), ("recover", errno.ENOSPC)],
    ids=["read-only root at the writer lock", "full disk at the recovery"],
)
def test_resume_on_a_read_only_or_full_disk_says_so_on_the_start_screen(
    make_console, prepared, monkeypatch, where, err
) -> None:
    from study.records.participants import Participant, ResultsRoot

    p = prepared(lambda s: s.id == "transmitter.free_practice")
    window = make_console(p.results.root, devices=LAPTOP)
    target = p.folder / (".writer.lock" if where == "open" else "session.json")

    def fail(*_args, **_kwargs):
        raise OSError(err, os.strerror(err), str(target))

    if where == "open":
        monkeypatch.setattr(ResultsRoot, "open", fail)
    else:
        monkeypatch.setattr(Participant, "recover", fail)
    window.resume("P01")  # no exception leaves the console
    text = window.start_page.table_error.text()
    assert text.startswith("Cannot resume P01: ") and str(target) in text
    assert os.strerror(err) in text and "Errno" not in text
    assert window.model.participant is None and window.current_page() is window.start_page
    monkeypatch.undo()
    again = ResultsRoot(p.results.root).open("P01")  # the writer lock was released
    again.close()
