"""Participant records: ids, the ledger and counterbalancing, the session manifest, consent and
questionnaire files, run ids, and resuming at the right step after a crash."""

from __future__ import annotations

import csv
import hashlib
import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sim.logger import RunLogger
from study.records.participants import (
    LEDGER_COLUMNS,
    LOCK_NAME,
    RecordError,
    ResultsRoot,
    validate_participant_id,
)
from study.records.protocol import Protocol, ProtocolSettings
from study.records.questionnaires import (
    TLX_KEYS,
    Demographics,
    FinalResponse,
    SUSResponse,
    TLXResponse,
    tlx_pair_order,
)

DEMO = Demographics(
    30,
    {
        "gender": "man",
        "handedness": "left",
        "vr_experience": "occasional",
        "drone_experience": "none",
        "gaming_experience": "regular",
    },
)


@pytest.mark.parametrize("pid", ["P01", "P1", "P123456"])
def test_valid_ids(pid):
    assert validate_participant_id(pid) == pid


@pytest.mark.parametrize(
    "pid",
    [
        "",
        "P",
        "p01",
        "P01 ",
        " P01",
        "P0a",
        "P01/..",
        "../P01",
        "P01\\x",
        "Q01",
        "P1234567",
        "P٣",
        "P01\n",
        None,
        7,
    ],
)
def test_invalid_ids(pid):
    with pytest.raises(RecordError):
        validate_participant_id(pid)


def test_counterbalancing_from_the_ledger(tmp_path):
    root = ResultsRoot(tmp_path)
    first = root.register("P01", seed=1234)
    expected_first = ("body", "transmitter")[int(np.random.default_rng(1234).integers(0, 2))]
    assert first.condition_order[0] == expected_first
    starts = [first.condition_order[0]]
    for i in range(2, 15):
        starts.append(root.register(f"P{i:02d}").condition_order[0])
    assert all(a != b for a, b in itertools.pairwise(starts))
    assert starts.count("body") == 7 and starts.count("transmitter") == 7
    rows = list(csv.reader((tmp_path / "ledger.csv").read_text().splitlines()))
    assert tuple(rows[0]) == LEDGER_COLUMNS
    assert rows[1][3:5] == ["random", "1234"]
    assert all(r[3] == "alternate" and r[4] == "" for r in rows[2:])
    # Folders do not decide: an extra folder does not change the next assignment.
    (tmp_path / "P99").mkdir()
    assert root.next_assignment()[0] != starts[-1]
    # A fresh random seed is drawn and recorded when none is given.
    other = ResultsRoot(tmp_path / "other")
    p = other.register("P01")
    assert isinstance(p.manifest.assignment.seed, int)


def test_second_registration_refused(tmp_path):
    root = ResultsRoot(tmp_path)
    root.register("P01", seed=0)
    with pytest.raises(RecordError, match="registered already"):
        root.register("P01")
    with pytest.raises(RecordError, match="same number"):
        root.register("P1")
    (tmp_path / "P05").mkdir()
    with pytest.raises(RecordError, match="exists"):
        root.register("P05")
    assert root.participant_ids() == ["P01"]


def test_session_manifest(tmp_path):
    root = ResultsRoot(tmp_path)
    p = root.register("P01", seed=3, config={"sim": {"dt": 0.01}}, experimenter="E1")
    s = json.loads((tmp_path / "P01" / "session.json").read_text())
    assert s["participant"] == "P01"
    assert s["software"]["version"]
    assert "git_sha" in s["software"]
    assert s["config"] == {"sim": {"dt": 0.01}}
    assert s["condition_order"] == p.condition_order
    assert s["steps_completed"] == []
    assert s["synthetic"] is False


def test_torn_ledger_row(tmp_path):
    root = ResultsRoot(tmp_path)
    root.register("P01", seed=0)
    with open(tmp_path / "ledger.csv", "a", encoding="utf-8") as f:
        f.write("P02,2025-01-01T00:00")  # a writer killed mid-row
    assert root.participant_ids() == ["P01"]
    root.register("P03")
    assert root.participant_ids() == ["P01", "P03"]
    text = (tmp_path / "ledger.csv").read_text()
    assert "P02" not in text and text.endswith("\n")  # never merged into the next row
    # The torn bytes are kept beside the ledger, as they were.
    assert (tmp_path / "ledger.csv.torn").read_text() == "P02,2025-01-01T00:00\n"


def test_registration_interrupted_before_the_folder(tmp_path):
    root = ResultsRoot(tmp_path)
    p = root.register("P01", seed=0)
    p.close()
    (p.folder / "session.json").unlink()
    (p.folder / LOCK_NAME).unlink()
    p.folder.rmdir()
    again = root.open("P01")  # recreated from the ledger row
    assert again.condition_order == p.condition_order
    assert again.manifest.recovered_from_ledger is True


def _tlx(seed=0):
    pairs = tlx_pair_order(np.random.default_rng(seed))
    return TLXResponse(dict.fromkeys(TLX_KEYS, 50), pairs, [a for a, _ in pairs])


def _fly(slot, outcome="finished", seconds=0.2):
    """Write a small run into the slot's folder through the real logger."""
    with RunLogger(slot.path, 2, slot.meta) as log:
        for i in range(round(seconds / 0.01)):
            log.write_sample(
                i * 0.01, np.zeros(5), 0, 0, np.zeros(3), np.zeros((2, 3)), np.zeros(2)
            )
        log.close(outcome)


def drive(p, until=None, calibration=None):
    """Drive a participant through the protocol like the console does (``calibration``: the
    record to submit; a minimal placeholder by default)."""
    while (step := p.next_step()) is not None and step.id != until:
        if step.kind == "consent":
            p.submit_consent("I agree.", "v1", "E1", True)
        elif step.kind == "demographics":
            p.submit_demographics(DEMO)
        elif step.kind == "calibration":
            p.submit_calibration(calibration or {"poses": [], "spans": {"head_yaw_deg": 100.0}})
        elif step.is_run:
            slot = p.begin_run()
            _fly(slot, outcome="ended" if step.kind == "free_practice" else "finished")
            assert p.finish_run(slot.run_id)
        elif step.kind == "tlx":
            p.submit_tlx(_tlx())
        elif step.kind == "sus":
            p.submit_sus(SUSResponse([4, 2] * 5))
        elif step.kind == "final":
            p.submit_final(FinalResponse("body", "neutral"))


def test_full_session_and_files(tmp_path):
    root = ResultsRoot(tmp_path)
    p = root.register("P01", seed=0)
    drive(p)
    assert p.done
    assert p.completed_steps == [s.id for s in p.protocol.steps]
    f = p.folder
    consent = json.loads((f / "consent.json").read_text())
    assert consent["text_sha256"] == hashlib.sha256(b"I agree.").hexdigest()
    assert consent["accepted"] is True and consent["experimenter"] == "E1"
    for name in (
        "demographics.json",
        "calibration.json",
        "questionnaires/final.json",
        "questionnaires/body_tlx.json",
        "questionnaires/transmitter_sus.json",
    ):
        data = json.loads((f / name).read_text())
        assert data["synthetic"] is False and data["participant"] == "P01"
    tlx = json.loads((f / "questionnaires/body_tlx.json").read_text())
    assert len(tlx["pairs_shown"]) == 15 and tlx["scores"]["weighted"] == pytest.approx(50.0)
    runs = p.run_dirs()
    assert len(runs) == 2 * 4 and len({r.name for r in runs}) == 8
    meta = json.loads((p.completed_run("body.run2") / "meta.json").read_text())
    assert meta["recorded"] is True and meta["course_id"] == "course2"
    assert meta["interface"] == "body" and meta["step"] == "body.run2"
    practice = json.loads((p.completed_run("body.practice_run") / "meta.json").read_text())
    assert practice["recorded"] is False and practice["course_id"] == "practice"
    with pytest.raises(RecordError, match="complete"):
        p.submit_final(FinalResponse("body", "body"))


def test_steps_cannot_be_skipped_or_repeated(tmp_path):
    p = ResultsRoot(tmp_path).register("P01", seed=0)
    with pytest.raises(RecordError, match="next step is 'consent'"):
        p.submit_demographics(DEMO)
    with pytest.raises(RecordError):
        p.complete_step("final")
    p.submit_consent("text", "v1", "E", False)  # declined: recorded, not completed
    assert p.next_step().id == "consent"
    p.submit_consent("text", "v1", "E", True)
    assert (p.folder / "consent.json").exists() and (p.folder / "consent-2.json").exists()
    with pytest.raises(RecordError):
        p.complete_step("consent")


def test_failed_run_is_repeated_under_a_new_id(tmp_path):
    p = ResultsRoot(tmp_path).register("P01", seed=0)
    drive(p, until=f"{p.condition_order[0]}.run1")
    slot = p.begin_run()
    _fly(slot, outcome="aborted")
    assert not p.finish_run(slot.run_id)
    assert p.next_step().id == slot.step.id
    slot2 = p.begin_run()
    assert slot2.run_id != slot.run_id and slot.path.exists()
    _fly(slot2)
    assert p.finish_run(slot2.run_id)
    assert p.step_record(slot.step.id).run_id == slot2.run_id


def test_run_ids_never_collide(tmp_path):
    p = ResultsRoot(tmp_path).register("P01", seed=0)
    drive(p, until=f"{p.condition_order[0]}.free_practice")
    ids = {p.begin_run().run_id for _ in range(5)}  # same second, same step
    assert len(ids) == 5


CHILD = r"""
import sys, numpy as np
from sim.logger import RunLogger
from study.records.participants import ResultsRoot
p = ResultsRoot(sys.argv[1]).open("P01")
slot = p.begin_run()
log = RunLogger(slot.path, 2, slot.meta)
i = 0
while True:
    log.write_sample(i * 0.01, np.zeros(5), 0, 0, np.zeros(3), np.zeros((2, 3)), np.zeros(2))
    i += 1
    if i == 300:
        print(slot.run_id, flush=True)
"""


def test_resume_after_a_killed_recorded_run(tmp_path):
    root = ResultsRoot(tmp_path)
    p = root.register("P01", seed=0)
    first = p.condition_order[0]
    drive(p, until=f"{first}.run2")
    p.close()  # the child is the writer now
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(tmp_path)], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        run_id = proc.stdout.readline().strip()
        time.sleep(0.2)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
    assert run_id
    resumed = root.open("P01")
    assert resumed.next_step().id == f"{first}.run2"
    assert resumed.recover() == [run_id]
    assert resumed.recover() == []  # idempotent
    att = [a for a in resumed.manifest.attempts if a.run_id == run_id]
    assert [a.status for a in att] == ["started", "interrupted"]
    assert (tmp_path / "P01" / "runs" / run_id / "samples.csv").exists()  # kept as it is
    # The rest of the session goes on from the interrupted step.
    drive(resumed)
    assert resumed.done
    assert resumed.step_record(f"{first}.run2").run_id != run_id


@pytest.mark.parametrize(
    ("n_done", "expected"),
    [
        (0, "consent"),
        (2, "calibration"),
        (3, "body.free_practice"),
        (8, "body.sus"),
        (9, "transmitter.free_practice"),
        (15, "final"),
    ],
)
def test_resume_picks_the_next_step(tmp_path, n_done, expected):
    root = ResultsRoot(tmp_path)
    p = root.register("P01", seed=0)
    if p.condition_order[0] != "body":
        p = root.register("P02")
    proto = p.protocol
    drive(p, until=proto.steps[n_done].id)
    assert root.open(p.id).next_step().id == expected


def test_protocol_structure():
    proto = Protocol(["transmitter", "body"], ProtocolSettings())
    ids = [s.id for s in proto.steps]
    assert ids[:2] == ["consent", "demographics"]
    assert ids.index("calibration") == ids.index("body.free_practice") - 1
    assert ids.index("calibration") > ids.index("transmitter.sus")
    assert ids[-1] == "final"
    for iface in ("body", "transmitter"):
        block = [s for s in proto.steps if s.interface == iface and s.kind != "calibration"]
        assert [s.kind for s in block] == [
            "free_practice",
            "practice_run",
            "recorded_run",
            "recorded_run",
            "tlx",
            "sus",
        ]
        assert [s.course for s in block[:4]] == ["practice", "practice", "course1", "course2"]
    assert len(proto) == 2 + 1 + 12 + 1
    with pytest.raises(Exception, match="condition_order"):
        Protocol(["body", "body"])
