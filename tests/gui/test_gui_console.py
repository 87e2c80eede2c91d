"""Console behaviour around the session: declined consent, changing devices and the results
root, registration errors."""

from __future__ import annotations

import json

import pytest

from app.scripted import ScriptedSession
from study.records.participants import ResultsRoot
from widgets.questionnaires import ConsentPage
from widgets.start import StartPage

pytestmark = pytest.mark.gui


def test_declined_consent_is_recorded_and_the_session_does_not_go_on(make_console, tmp_path):
    window = make_console(tmp_path / "root")
    ScriptedSession(window).register("P04")
    page = window.current_page()
    assert isinstance(page, ConsentPage) and not page.accept_button.isEnabled()
    page.initials.setText("EX")
    page.decline_button.click()
    assert isinstance(window.current_page(), StartPage)
    p = ResultsRoot(tmp_path / "root").open("P04")
    assert p.next_step().id == "consent"
    record = json.loads((p.folder / "consent.json").read_text())
    assert record["accepted"] is False and record["experimenter"] == "EX"
    assert p.manifest.attempts[-1].status == "declined"
    # Resuming asks for consent again; a second record gets a new file, the first stays.
    ScriptedSession(window).resume("P04")
    ScriptedSession(window).do_step()
    p.reload()
    assert p.step_record("consent").file == "consent-2.json"
    assert json.loads((p.folder / "consent.json").read_text())["accepted"] is False


def test_devices_and_root_can_be_changed_on_the_start_screen(make_console, tmp_path):
    window = make_console(tmp_path / "a")
    old = window.rig
    window._devices_requested({"mode": "simulated"})  # what the device dialog returns
    assert window.rig is not old and window.rig.config.mode == "simulated"
    assert "keyboard" in window.start_page.devices_label.text()
    assert {s.key for s in window.rig.status()} == {"imu", "head", "hands", "transmitter"}
    window._devices_requested({"mode": "no-such-mode"})  # refused with a message, rig kept
    assert window.rig.config.mode == "simulated"
    assert "devices.mode" in window.start_page.table_error.text()
    window.set_root(tmp_path / "b")
    assert window.start_page.root.root == tmp_path / "b"
    ScriptedSession(window).register()
    assert (tmp_path / "b" / "P01" / "session.json").exists()
    window.show_start()
    sp = window.start_page
    sp.id_edit.setText("P1")  # the same number as P01
    sp.experimenter_edit.setText("EX")
    sp.register_button.click()
    assert "same number" in sp.register_error.text()


@pytest.mark.gl
def test_the_fpv_mirror_shows_the_run_and_the_replay(make_console, prepared, qtbot):
    p = prepared(lambda step: step.kind == "recorded_run")
    step_id = p.next_step().id
    window = make_console(p.results.root, fpv_mirror=True)
    script = ScriptedSession(window)
    script.resume(p.id)
    host = window.mirror
    assert host.visible and host.docked  # shown with the run page, docked on one screen
    mirror = host.mirror
    qtbot.waitUntil(lambda: mirror.frames_shown >= 1, timeout=20_000)  # the start pose
    before = mirror.frames_shown
    script.do_step()  # the recorded run, flown fast; the mirror follows the monitor's polls
    assert mirror.frames_shown > before and mirror.error is None
    # The next run's page (course 2) shows its start pose in the same mirror.
    assert window.session.step.course != p.protocol.step(step_id).course
    qtbot.waitUntil(lambda: mirror.last_image is not None, timeout=20_000)
    assert (
        mirror.last_image.shape == (480, 640, 3) and mirror.course.id == window.session.step.course
    )
    run_dir = p.folder / "runs" / window.model.participant.step_record(step_id).run_id
    window.show_start()
    assert not host.visible  # the start screen puts the mirror away
    window.open_replay(run_dir)
    assert host.visible and host.mirror is mirror  # one mirror for the session
    qtbot.waitUntil(lambda: mirror.frames_shown >= 1, timeout=20_000)
    shown = mirror.frames_shown
    window.replay.seek(20.0)
    qtbot.waitUntil(lambda: mirror.frames_shown > shown, timeout=10_000)
