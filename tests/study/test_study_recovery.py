"""Recovery after a crash and reading damaged participant folders (issue 11, findings 1, 3, 10):
a finished run is credited from its own ``meta.json`` whatever the moment of the crash, a lost
``session.json`` is rebuilt from the records on disk (or refused, saying what is there), and a
malformed record is one clear RecordError naming the file, while listing goes on for the others.
"""

from __future__ import annotations

import json
import logging
import shutil

import numpy as np
import pytest
from test_study_records import _fly, drive

from core.errors import LogError
from sim.logger import RunLogger, mark_interrupted
from study.records.participants import SESSION_NAME, RecordError, ResultsRoot


def _crash_after_the_log_closed(p, outcome):
    """Begin the next run, fly it to ``outcome`` (meta.json closed) and 'crash' before the
    session is updated: the attempt stays ``started``."""
    slot = p.begin_run()
    _fly(slot, outcome=outcome)
    p.close()
    return slot


# ---- finding 1: a finished run is credited on resume --------------------------------------------
def test_a_finished_run_is_credited_after_a_crash_before_the_session_update(tmp_path, caplog):
    root = ResultsRoot(tmp_path)
    p = root.register("P01", seed=0)
    step_id = f"{p.condition_order[0]}.run1"
    drive(p, until=step_id)
    slot = _crash_after_the_log_closed(p, "finished")
    resumed = root.open("P01")
    with caplog.at_level(logging.WARNING, logger="study.records.participants"):
        assert resumed.recover() == []  # nothing was lost
    rec = resumed.step_record(step_id)
    assert rec is not None and rec.run_id == slot.run_id and rec.outcome == "finished"
    assert rec.recovered is True
    assert resumed.next_step().id != step_id
    assert slot.run_id in caplog.text
    # Idempotent, and saved: a second open sees the same.
    assert resumed.recover() == []
    resumed.close()
    again = root.open("P01")
    assert again.step_record(step_id).run_id == slot.run_id
    again.close()


def test_an_invalid_finished_run_is_recorded_as_an_invalid_attempt_after_a_crash(tmp_path):
    root = ResultsRoot(tmp_path)
    p = root.register("P01", seed=0)
    step_id = f"{p.condition_order[0]}.run1"
    drive(p, until=step_id)
    slot = _crash_after_the_log_closed(p, "all_crashed")
    resumed = root.open("P01")
    assert resumed.recover() == []
    assert resumed.next_step().id == step_id
    att = [a for a in resumed.attempts_of(step_id) if a.run_id == slot.run_id]
    assert [(a.status, a.outcome) for a in att] == [("started", None), ("invalid", "all_crashed")]
    assert att[1].reason == "every agent crashed" and att[1].recovered is True
    # The invalid run can still be kept as recorded by the experimenter.
    resumed.keep_run(slot.run_id, "kept for the test")
    assert resumed.step_record(step_id).kept_invalid is True
    resumed.close()


def test_a_still_running_meta_is_interrupted_as_before(tmp_path):
    root = ResultsRoot(tmp_path)
    p = root.register("P01", seed=0)
    drive(p, until=f"{p.condition_order[0]}.run1")
    slot = p.begin_run()  # the logger never closed
    (slot.path).mkdir(parents=True, exist_ok=True)
    (slot.path / "meta.json").write_text(json.dumps({**slot.meta, "outcome": "running"}))
    p.close()
    resumed = root.open("P01")
    assert resumed.recover() == [slot.run_id]
    resumed.close()


def test_recovery_writes_interrupted_into_the_killed_runs_meta_and_keeps_the_logs(tmp_path):
    """A kill mid-run leaves meta.json ``running`` and a samples.csv whose last row may be cut
    short; recovery records ``interrupted`` there too (so the folder, session.json and the
    report agree), keeps every other field, and leaves samples.csv and events.csv as they were."""
    root = ResultsRoot(tmp_path)
    p = root.register("P01", seed=0)
    step_id = f"{p.condition_order[0]}.run1"
    drive(p, until=step_id)
    slot = p.begin_run()
    log = RunLogger(slot.path, 2, slot.meta)
    for i in range(30):
        log.write_sample(i * 0.01, np.zeros(5), 0, 0, np.zeros(3), np.zeros((2, 3)), np.zeros(2))
    running_meta = (slot.path / "meta.json").read_bytes()  # what a kill leaves on disk
    log.close("finished")
    (slot.path / "meta.json").write_bytes(running_meta)
    with open(slot.path / "samples.csv", "ab") as f:
        f.write(b"0.300,0.0")  # a row the kill cut short
    samples = (slot.path / "samples.csv").read_bytes()
    events = (slot.path / "events.csv").read_bytes()
    before = json.loads(running_meta)
    assert before["outcome"] == "running"
    p.close()

    resumed = root.open("P01")
    assert resumed.recover() == [slot.run_id]
    meta = json.loads((slot.path / "meta.json").read_text())
    assert meta["outcome"] == "interrupted"
    assert meta["samples"] == 30 and meta["last_t"] == pytest.approx(0.29)
    assert meta["closed_at"] is None  # the logger never closed it
    assert meta["interrupted_at"] == resumed.attempts_of(step_id)[-1].at
    for key, value in before.items():
        if key not in ("outcome", "samples"):
            assert meta[key] == value, key
    assert (slot.path / "samples.csv").read_bytes() == samples
    assert (slot.path / "events.csv").read_bytes() == events
    assert [a.status for a in resumed.attempts_of(step_id)] == ["started", "interrupted"]
    # A second recovery finds nothing to do and does not rewrite the meta.
    stamp = (slot.path / "meta.json").read_bytes()
    assert resumed.recover() == []
    assert (slot.path / "meta.json").read_bytes() == stamp
    resumed.close()
    assert not list(slot.path.glob("*.tmp*"))


def test_mark_interrupted_leaves_a_closed_run_as_it_is(tmp_path):
    run = tmp_path / "r1"
    with RunLogger(run, 2, {"kind": "recorded_run"}) as log:
        log.write_sample(0.0, np.zeros(5), 0, 0, np.zeros(3), np.zeros((2, 3)), np.zeros(2))
    stamp = (run / "meta.json").read_bytes()
    assert mark_interrupted(run)["outcome"] == "finished"
    assert (run / "meta.json").read_bytes() == stamp
    with pytest.raises(LogError, match=r"meta\.json: missing"):
        mark_interrupted(tmp_path / "nothing")


# ---- finding 3: a lost session.json is rebuilt --------------------------------------------------
def _session_without_manifest(tmp_path, until):
    root = ResultsRoot(tmp_path)
    p = root.register("P01", seed=0, experimenter="E1")
    drive(p, until=until)
    expected = list(p.completed_steps)
    order = p.condition_order
    p.close()
    (tmp_path / "P01" / SESSION_NAME).unlink()
    return root, expected, order


def test_a_lost_session_json_is_rebuilt_from_the_records(tmp_path, caplog):
    root, expected, order = _session_without_manifest(tmp_path, "transmitter.sus")
    assert len(expected) > 6
    with caplog.at_level(logging.WARNING, logger="study.records.participants"):
        p = root.open("P01")
    assert p.completed_steps == expected
    assert p.condition_order == order
    assert p.next_step().id == "transmitter.sus"
    assert "rebuilt" in caplog.text
    assert list(p.manifest.rebuilt_from_disk.steps) == expected
    assert (tmp_path / "P01" / SESSION_NAME).exists()  # written back
    for s in p.manifest.steps_completed:
        assert s.file or s.run_id
    p.close()
    # Read-only access (the analysis) sees the rebuilt participant too.
    ro = root.open("P01", write=False)
    assert ro.completed_steps == expected


def test_a_lost_session_json_rebuilt_read_only_is_not_written(tmp_path):
    root, expected, _ = _session_without_manifest(tmp_path, "body.tlx")
    ro = root.open("P01", write=False)
    assert ro.completed_steps == expected
    assert not (tmp_path / "P01" / SESSION_NAME).exists()


def test_an_inconsistent_folder_without_session_json_is_refused_saying_what_is_there(tmp_path):
    root, _done, _ = _session_without_manifest(tmp_path, "transmitter.sus")
    (tmp_path / "P01" / "demographics.json").unlink()  # a gap: consent, then calibration...
    with pytest.raises(RecordError) as err:
        root.open("P01")
    msg = str(err.value)
    assert "session.json" in msg and "demographics" in msg and "consent.json" in msg
    assert not (tmp_path / "P01" / SESSION_NAME).exists()


def test_a_registration_interrupted_before_any_record_still_recovers_from_the_ledger(tmp_path):
    root = ResultsRoot(tmp_path)
    p = root.register("P01", seed=0)
    p.close()
    (tmp_path / "P01" / SESSION_NAME).unlink()
    again = root.open("P01")
    assert again.manifest.recovered_from_ledger is True
    assert again.next_step().id == "consent"
    again.close()


# ---- finding 10: malformed records -------------------------------------------------------------
def _done_participant(tmp_path, pid="P01", until="final"):
    root = ResultsRoot(tmp_path)
    p = root.register(pid, seed=0)
    drive(p, until=until)
    p.close()
    return root


@pytest.mark.parametrize(
    ("name", "damage", "what"),
    [
        (SESSION_NAME, b"[1, 2, 3]", "not a JSON object"),
        (
            SESSION_NAME,
            b'{"participant": "P01", "condition_order": ["body", "transmitter"], '
            b'"steps_completed": 7}',
            "steps_completed",
        ),
        (SESSION_NAME, b'{"participant": "P01", "condition_order": ["a", "b"]}', "condition_order"),
        (SESSION_NAME, b'{"participant": "P\xff01"}', "UTF-8"),
        ("demographics.json", b'["not", "an", "object"]', "not a JSON object"),
        ("demographics.json", b"\xff\xfe\x00", "UTF-8"),
        ("demographics.json", None, "missing"),
    ],
)
def test_a_malformed_record_is_one_clear_error_and_listing_goes_on(tmp_path, name, damage, what):
    root = _done_participant(tmp_path, "P01")
    p2 = root.register("P02")
    drive(p2, until="calibration")
    p2.close()
    path = tmp_path / "P01" / name
    if damage is None:
        path.unlink()
    else:
        path.write_bytes(damage)
    with pytest.raises(RecordError) as err:
        root.open("P01")
    assert name in str(err.value) and what in str(err.value)
    listing = root.listing()
    assert [e.pid for e in listing] == ["P01", "P02"]
    assert listing[0].participant is None and name in listing[0].problem
    assert listing[1].problem is None and listing[1].participant.next_step().id == "calibration"
    assert [q.id for q in root.participants()] == ["P02"]  # the bad one is left out


def test_a_duplicated_ledger_row_refuses_that_participant_only(tmp_path):
    root = _done_participant(tmp_path, "P01", until="calibration")
    root.register("P02").close()
    ledger = tmp_path / "ledger.csv"
    lines = ledger.read_text().splitlines(keepends=True)
    ledger.write_text("".join([*lines, lines[1]]))  # P01's row again
    with pytest.raises(RecordError, match=r"ledger\.csv.*P01.*2 rows"):
        root.open("P01")
    listing = root.listing()
    assert [e.pid for e in listing] == ["P01", "P02"]
    assert "2 rows" in listing[0].problem and listing[1].problem is None
    root.open("P02").close()
    # Registering others goes on.
    root.register("P03").close()


def test_a_run_folder_named_by_the_session_that_is_gone_is_a_clear_error(tmp_path):
    root = _done_participant(tmp_path, "P01", until="body.tlx")
    p = root.open("P01", write=False)
    run_dir = p.completed_run("body.run2")
    shutil.rmtree(run_dir)
    with pytest.raises(RecordError, match=run_dir.name):
        root.open("P01")
    assert root.listing()[0].problem is not None


@pytest.mark.parametrize("field, value", [("run_id", "../P02/runs/x"), ("run_id", "/abs"),
                                          ("file", "../../etc/passwd"), ("file", "/abs.json")])  # fmt: skip
def test_a_session_naming_a_file_outside_the_folder_is_refused(tmp_path, field, value) -> None:
    """A session.json whose record or run id leads out of the participant's folder is one error
    naming the field, never a read elsewhere (found by the records fuzz)."""
    results = ResultsRoot(tmp_path)
    p = results.register("P01", seed=5, synthetic=True)
    p.close()
    path = tmp_path / "P01" / "session.json"
    session = json.loads(path.read_text())
    status = "started" if field == "run_id" else "declined"
    session["attempts"].append(
        {"step": "consent", "at": "2026-01-01T00:00:00Z", "status": status, field: value}
    )
    path.write_text(json.dumps(session))
    with pytest.raises(RecordError, match=rf"attempts\[0\]\.{field}: must name a file in the fo"):
        results.open("P01", write=False)
