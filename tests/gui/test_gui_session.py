"""A whole study session through the console's widgets, with a synthetic participant flying
faster than real time; the participant folder checked against DESIGN.md section 7; resume after
the console is killed (SIGKILL) in the middle of a recorded run; closing during a run."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from app import main_window
from app.scripted import ScriptedSession, wait_until
from devices.body.calibration import POSE_IDS, Calibration
from sim.events import EVENT_COLUMNS
from sim.logger import read_meta, sample_columns
from study.records.consent import load_consent
from study.records.participants import LEDGER_COLUMNS, ResultsRoot
from study.records.protocol import RECORDED_RUN, Protocol
from study.records.questionnaires import SUSResponse, TLXResponse
from widgets.models import DONE
from widgets.runpage import ENDED, READY, RunPage

pytestmark = pytest.mark.gui
HERE = Path(__file__).resolve().parent


def _csv_header(path: Path) -> list[str]:
    with open(path, newline="", encoding="utf-8") as f:
        return next(csv.reader(f))


def _rows(path: Path) -> int:
    with open(path, "rb") as f:
        return sum(1 for _ in f) - 1


@pytest.mark.slow
def test_a_whole_session_in_the_console_writes_the_data_contract(make_console, tmp_path):
    root = tmp_path / "participants"
    window = make_console(root)
    script = ScriptedSession(window, seed=3)
    assert window.start_page.id_edit.text() == "P01"
    assignment = window.start_page.assignment_label.text()
    pid = script.register()
    p = window.model.participant
    assert pid == "P01" and p is not None
    first = p.condition_order[0]
    assert assignment.lower().startswith(
        {"body": "body motion", "transmitter": "transmitter"}[first]
    )

    # The outline lists every protocol step; exactly one is current.
    states = window.outline.states()
    assert list(states) == [s.id for s in p.protocol.steps]
    assert list(states.values()).count("current") == 1

    # Walk the session; abort the first recorded run once (it is then repeated).
    aborted_step = None
    while script.current_step() is not None:
        step = script.current_step()
        if step.kind == RECORDED_RUN and aborted_step is None:
            aborted_step = step.id
            script.do_step(abort_reason="participant asked to stop: test")
            page = window.current_page()
            assert isinstance(page, RunPage) and page.state == ENDED
            assert page.repeat_button.isVisible() and not page.continue_button.isVisible()
            assert "Not valid (the run was aborted: participant asked to stop" in page.result.text()
            assert page.keep_button.isVisible()  # or kept as recorded, with a reason
            assert window.outline.states()[step.id] == "current"
            continue
        script.do_step()
    assert aborted_step is not None

    # The final page, and every step done in the outline.
    assert type(window.current_page()).__name__ == "DonePage"
    assert set(window.outline.states().values()) == {DONE}

    # ---- DESIGN.md section 7 ------------------------------------------------------------------
    folder = root / "P01"
    assert _csv_header(root / "ledger.csv") == list(LEDGER_COLUMNS)
    ledger = ResultsRoot(root).ledger()
    assert [e.participant for e in ledger] == ["P01"] and ledger[0].starting_interface == first

    session = json.loads((folder / "session.json").read_text())
    protocol = Protocol(session["condition_order"])
    assert [s["step"] for s in session["steps_completed"]] == [s.id for s in protocol.steps]
    assert session["software"]["version"] and "git_sha" in session["software"]
    assert session["config"]["devices"]["config"]["mode"] == "synthetic"
    assert session["synthetic"] is True

    consent_text = load_consent()
    consent = json.loads((folder / "consent.json").read_text())
    assert consent["accepted"] is True and consent["experimenter"] == "EX"
    assert consent["text_version"] == consent_text.version == "consent_v1"
    assert consent["text_sha256"] == consent_text.sha256

    demo = json.loads((folder / "demographics.json").read_text())
    assert 18 <= demo["age"] <= 99 and demo["gender"]

    cal_data = json.loads((folder / "calibration.json").read_text())
    assert [c["pose"] for c in cal_data["poses"]] == list(POSE_IDS)
    assert set(cal_data["spans"]) == {
        "sagittal_torso_deg",
        "lateral_torso_deg",
        "head_yaw_deg",
        "controller_separation_m",
        "controller_height_m",
    }
    Calibration.from_dict(cal_data).validate()  # the stored poses give a usable calibration

    q = folder / "questionnaires"
    assert sorted(f.name for f in q.iterdir()) == [
        "body_sus.json",
        "body_tlx.json",
        "final.json",
        "transmitter_sus.json",
        "transmitter_tlx.json",
    ]
    for iface in ("body", "transmitter"):
        tlx = json.loads((q / f"{iface}_tlx.json").read_text())
        resp = TLXResponse.from_record(tlx)
        assert len(resp.pairs_shown) == 15 and len(resp.choices) == 15
        SUSResponse.from_record(json.loads((q / f"{iface}_sus.json").read_text()))

    runs = sorted((folder / "runs").iterdir())
    assert len(runs) == 9  # 2 x (free practice, practice run, 2 recorded) + the aborted attempt
    by_step: dict[str, list[dict]] = {}
    for d in runs:
        assert {f.name for f in d.iterdir()} >= {"meta.json", "samples.csv", "events.csv"}
        meta = read_meta(d)
        by_step.setdefault(meta["step"], []).append(meta)
        assert meta["participant"] == "P01" and meta["run_id"] == d.name
        assert meta["course"] == meta["course_id"] and meta["seed"] >= 0
        assert meta["opened_at"] and meta["closed_at"]
        header = _csv_header(d / "samples.csv")
        assert header[: len(sample_columns(15))] == sample_columns(15)
        assert all(c.startswith("raw_") for c in header[len(sample_columns(15)) :])
        assert tuple(_csv_header(d / "events.csv")) == EVENT_COLUMNS
        n = _rows(d / "samples.csv")
        assert n >= 2
        assert meta["summary"]["duration_s"] == pytest.approx((n - 1) * 0.01, abs=0.011)
    for s in protocol.steps:
        if not s.is_run:
            continue
        rec = next(r for r in session["steps_completed"] if r["step"] == s.id)
        done_meta = read_meta(folder / "runs" / rec["run_id"])
        assert done_meta["recorded"] is s.recorded and done_meta["interface"] == s.interface
        # Only valid runs complete a step (study.records.validity), unless kept with a reason.
        if rec.get("kept_invalid"):
            assert rec["keep_reason"] and rec["invalid_reason"]
        elif s.kind == "free_practice":
            assert done_meta["outcome"] == "ended" and done_meta["ended_by"] == "experimenter"
        else:
            assert done_meta["outcome"] == "finished"
    aborted = [m for m in by_step[aborted_step] if m["outcome"] == "aborted"]
    assert len(by_step[aborted_step]) == 2 and len(aborted) == 1
    assert aborted[0]["abort_reason"] == "participant asked to stop: test"
    assert aborted[0]["ended_by"] == "experimenter"
    completed_run = next(r for r in session["steps_completed"] if r["step"] == aborted_step)
    assert completed_run["run_id"] != aborted[0]["run_id"]
    attempts = [a for a in session["attempts"] if a["step"] == aborted_step]
    assert [(a["status"], a.get("outcome")) for a in attempts] == [
        ("started", None),
        ("invalid", "aborted"),
        ("started", None),
    ]

    # A finished participant resumes to the final page; the start screen shows the progress.
    window.show_start()
    sp = window.start_page
    assert sp.id_edit.text() == "P02"
    assert sp.table.item(0, 3).text() == f"{len(protocol)}/{len(protocol)}"
    script.resume("P01")
    assert type(window.current_page()).__name__ == "DonePage"


def test_the_console_resumes_at_a_recorded_run_after_a_kill(make_console, prepared, tmp_path):
    p = prepared(lambda step: step.kind == RECORDED_RUN)
    step_id = p.next_step().id
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen", PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, str(HERE / "gui_kill_target.py"), str(p.results.root), p.id],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=env,
        cwd=HERE.parent.parent,
    )
    run_id, last_tick = None, 0
    try:
        deadline = time.monotonic() + 120
        assert proc.stdout is not None
        for line in proc.stdout:
            parts = line.split()
            if parts and parts[0] == "TICK":
                run_id, last_tick = parts[1], int(parts[2])
                if last_tick >= 150:  # 1.5 s of the recorded run flown, paced
                    break
            assert time.monotonic() < deadline, "the console did not start the run"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
        if proc.stdout is not None:
            proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    assert run_id is not None
    run_dir = p.folder / "runs" / run_id
    # The killed run: its meta still says running; the samples up to the last reported tick
    # (and the start row) are on disk, the events file has its header and the start event.
    assert read_meta(run_dir)["outcome"] == "running"
    assert _rows(run_dir / "samples.csv") >= last_tick + 1
    with open(run_dir / "events.csv", newline="") as f:
        events = list(csv.reader(f))
    assert tuple(events[0]) == EVENT_COLUMNS and events[1][1] == "start"

    # A new console on the same root. The killed run can be replayed as far as it got...
    window = make_console(p.results.root)
    window.open_replay(run_dir)
    assert window.current_page() is window.replay
    model = window.replay.model
    assert model.outcome == "running" and len(model) >= last_tick + 1
    window.replay.seek(1.0)
    assert window.replay.monitor.counter("time") == "0:01.0"
    # ... and resuming shows the interrupted step with the attempt.
    script = ScriptedSession(window)
    script.resume(p.id)
    page = window.current_page()
    assert isinstance(page, RunPage) and page.state == READY
    assert page.info.step_id == step_id and page.info.failed_attempts == 1
    assert "1 earlier attempt" in page.attempts.text()
    resumed = window.model.participant
    assert [a.status for a in resumed.manifest.attempts if a.run_id == run_id] == [
        "started",
        "interrupted",
    ]
    # The killed run's own meta.json now says so too, its samples as the kill left them.
    meta = read_meta(run_dir)
    assert meta["outcome"] == "interrupted" and meta["interrupted_at"]
    assert last_tick + 1 <= meta["samples"] <= _rows(run_dir / "samples.csv")  # complete rows
    # The step is flown again under a new run id and completes; the killed folder stays.
    script.do_step()
    rec = resumed.step_record(step_id)
    assert rec is not None and rec.run_id != run_id
    assert (run_dir / "samples.csv").exists()


def test_closing_during_a_run_asks_then_stops_it_cleanly(make_console, prepared, monkeypatch):
    from devices.rig import DeviceConfig

    p = prepared(lambda step: step.kind == RECORDED_RUN)
    window = make_console(p.results.root, DeviceConfig(mode="synthetic"))  # paced
    script = ScriptedSession(window)
    script.resume(p.id)
    page = window.current_page()
    page.start_button.click()
    runs = window.session.runs
    wait_until(lambda: runs.job is not None and runs.job.snapshot() is not None, 20, "ticks")
    job = runs.job  # the console lets go of it when the window closes (issue 11, finding 13)
    asked = []
    monkeypatch.setattr(
        main_window, "confirm_close_during_run", lambda parent: asked.append(1) or False
    )
    window.close()
    assert asked and window.isVisible() and runs.running  # refused: the run goes on
    monkeypatch.setattr(main_window, "confirm_close_during_run", lambda parent: True)
    window.close()
    assert not window.isVisible() and not runs.running
    meta = read_meta(job.run_dir)
    assert meta["outcome"] == "aborted"
    assert meta["abort_reason"] == "console closed by the experimenter during the run"
    p.reload()
    assert p.next_step().id == job.step.id  # the step is repeated after a restart
    last = p.manifest.attempts[-1]
    assert (last.status, last.outcome, last.reason) == (
        "invalid",
        "aborted",
        "the run was aborted: console closed by the experimenter during the run",
    )
