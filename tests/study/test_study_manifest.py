"""The typed session manifest (study/records/manifest.py): what the writer writes reads back as
the same manifest, the schema-1 files the earlier code wrote (``data/manifest_v1``) migrate to
the same meaning, and a bad file is one RecordError naming the file and the field."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import shutil
from pathlib import Path
from typing import Any

import pytest
from test_study_records import _fly, drive

from core.kinds import RunOutcome
from study.analysis.report import redone_steps, run_verdicts
from study.records.files import RecordError
from study.records.manifest import (
    SCHEMA_VERSION,
    SESSION_NAME,
    Attempt,
    AttemptStatus,
    Completion,
    RecordRef,
    SessionManifest,
    from_document,
    original_name,
    read_manifest,
    to_document,
    write_manifest,
)
from study.records.participants import Participant, ResultsRoot
from study.records.questionnaires import FinalResponse
from widgets.models import SessionModel

V1 = Path(__file__).parent / "data" / "manifest_v1"


def _v1_root(tmp_path: Path) -> Path:
    """A copy of the schema-1 results root (tests may write to it)."""
    root = tmp_path / "v1"
    shutil.copytree(V1 / "root", root)
    return root


def _expected() -> dict[str, Any]:
    return json.loads((V1 / "expected.json").read_text(encoding="utf-8"))


def _what_is_read(p: Participant) -> dict[str, Any]:
    """What the schema-1 code read from a participant (data/manifest_v1/make_v1.py), read
    through the typed manifest: the progress, the report's verdicts, the outline's counts."""
    model = SessionModel(p)
    steps = p.protocol.steps
    return {
        "completed_steps": p.completed_steps,
        "next_step": getattr(p.next_step(), "id", None),
        "run_verdicts": run_verdicts(p),
        "redone_steps": redone_steps(p),
        "failed_attempts": {st.id: len(model.failed_attempts(st.id)) for st in steps},
        "redos": {st.id: len(model.redos(st.id)) for st in steps},
    }


def _make_v1() -> Any:
    spec = importlib.util.spec_from_file_location("make_v1", V1 / "make_v1.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# ---- schema 1, as the earlier code wrote it ---------------------------------------------------
@pytest.mark.parametrize("pid", ["P01", "P02", "P03"])
def test_schema_1_files_written_by_the_earlier_code_mean_the_same_after_migration(
    tmp_path: Path, pid: str
) -> None:
    root = ResultsRoot(_v1_root(tmp_path))
    assert json.loads((root.root / pid / SESSION_NAME).read_text())["schema"] == 1
    p = root.open(pid, write=False)
    assert p.manifest.schema == SCHEMA_VERSION
    assert _what_is_read(p) == _expected()[pid]


def test_schema_1_attempts_get_their_status_and_the_runs_outcome(tmp_path: Path) -> None:
    m = read_manifest(_v1_root(tmp_path) / "P01" / SESSION_NAME, "P01")
    got = [(a.status, a.outcome) for a in m.attempts]
    s, i = AttemptStatus, RunOutcome
    assert got == [
        (s.DECLINED, None),
        (s.STARTED, None),  # transmitter free practice
        (s.STARTED, None),  # practice run
        (s.STARTED, None),
        (s.INVALID, i.ALL_CRASHED),  # run 1: all crashed
        (s.STARTED, None),
        (s.INVALID, i.TIMEOUT),  # then a timeout, kept as recorded
        (s.STARTED, None),  # run 2: credited on recovery
        (s.REDO, None),  # the TLX redone
        (s.STARTED, None),
        (s.INTERRUPTED, i.INTERRUPTED),  # body free practice: killed
        (s.STARTED, None),
        (s.STARTED, None),
        (s.STARTED, None),
        (s.REDO, None),  # body run 1 redone
        (s.STARTED, None),
        (s.INVALID, i.ABORTED),
        (s.STARTED, None),
        (s.STARTED, None),
    ]
    redos = [a for a in m.attempts if a.status is s.REDO]
    assert redos[0].supersedes == RecordRef(file="questionnaires/transmitter_tlx.json")
    assert redos[1].supersedes is not None and redos[1].supersedes.run_id.endswith("_body_run1")
    assert redos[1].reason == "the participant was not ready"
    kept = m.completion("transmitter.run1")
    assert kept is not None and kept.kept_invalid and kept.outcome is i.TIMEOUT
    assert kept.keep_reason == "course blocked by a bug; counted as flown"
    recovered = m.completion("transmitter.run2")
    assert recovered is not None and recovered.recovered and recovered.outcome is i.FINISHED
    lab = m.lab_settings()
    assert lab is not None and lab.sha256 == "ab" * 32 and lab.resolved == {"sim": {"dt": 0.01}}


def test_a_schema_1_file_without_the_schema_key_reads_as_schema_1(tmp_path: Path) -> None:
    with_key = read_manifest(_v1_root(tmp_path) / "P01" / SESSION_NAME)
    without = read_manifest(V1 / "session-without-schema.json")
    assert without == with_key


def test_the_rebuilt_and_the_ledger_manifests_of_schema_1_keep_their_marks(tmp_path: Path) -> None:
    root = _v1_root(tmp_path)
    p2 = read_manifest(root / "P02" / SESSION_NAME, "P02")
    assert p2.rebuilt_from_disk is not None and "body.practice_run" in p2.rebuilt_from_disk.steps
    # Schema 1's rebuild marked a run left running as an invalid run: it stays one.
    assert [a.status for a in p2.attempts] == [AttemptStatus.INVALID, AttemptStatus.INVALID]
    assert p2.attempts[1].outcome is RunOutcome.INTERRUPTED and p2.attempts[1].at == ""
    p3 = read_manifest(root / "P03" / SESSION_NAME, "P03")
    assert p3.recovered_from_ledger and p3.steps_completed == () and p3.attempts == ()


def test_a_migrated_participant_goes_on_and_keeps_its_schema_1_file(tmp_path: Path) -> None:
    root = ResultsRoot(_v1_root(tmp_path))
    path = root.root / "P02" / SESSION_NAME
    before = path.read_bytes()
    p = root.resume("P02")  # nothing to recover: the lost run was already closed in schema 1
    assert p.next_step().id.endswith(".run1")
    assert not (root.root / "P02" / original_name(1)).exists()  # nothing written yet
    drive(p, until="final")
    p.close()
    kept = root.root / "P02" / original_name(1)
    assert kept.read_bytes() == before  # the file as the earlier code wrote it
    doc = json.loads(path.read_text())
    assert doc["schema"] == SCHEMA_VERSION
    assert all("status" in a and "valid" not in a for a in doc["attempts"])
    again = root.open("P02", write=False)
    assert again.next_step().id == "final"
    assert again.manifest.attempts[:2] == read_manifest(kept).attempts[:2]
    # A second migration never overwrites the copy; a rebuild does not take it for a record.
    p = root.open("P02")
    p.submit_final(FinalResponse("body", "neutral"))
    p.close()
    assert kept.read_bytes() == before
    path.unlink()
    rebuilt = root.open("P02", write=False)
    assert rebuilt.done and rebuilt.manifest.rebuilt_from_disk is not None
    assert original_name(1) not in rebuilt.manifest.rebuilt_from_disk.records


# ---- the current writer ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The scenario of data/manifest_v1 (every kind of entry), written by the current code."""
    out = tmp_path_factory.mktemp("manifest") / "root"
    _make_v1().main(out, expected=False)
    return out


@pytest.mark.parametrize("pid", ["P01", "P02", "P03"])
def test_what_the_writer_writes_reads_back_as_the_same_manifest(written: Path, pid: str) -> None:
    path = written / pid / SESSION_NAME
    doc = json.loads(path.read_text(encoding="utf-8"))
    m = read_manifest(path, pid)
    assert doc["schema"] == SCHEMA_VERSION
    assert to_document(m) == doc  # the file is what the writer makes of the manifest
    assert from_document(to_document(m)) == m
    copy = path.with_name("copy.json")
    write_manifest(copy, m, new=True)
    assert read_manifest(copy) == m and copy.read_bytes() == path.read_bytes()
    with pytest.raises(FileExistsError):
        write_manifest(copy, m, new=True)
    copy.unlink()


@pytest.mark.parametrize("pid", ["P01", "P03"])
def test_the_current_code_reads_its_own_files_as_the_earlier_code_read_its_own(
    written: Path, pid: str
) -> None:
    """Run ids and times differ between the two runs of the scenario; the meaning does not."""
    got = _what_is_read(ResultsRoot(written).open(pid, write=False))
    want = _expected()[pid]
    assert {k: got[k] for k in ("completed_steps", "next_step", "failed_attempts", "redos")} == {
        k: want[k] for k in ("completed_steps", "next_step", "failed_attempts", "redos")
    }
    statuses = sorted((v["status"], v["status_reason"]) for v in got["run_verdicts"].values())
    assert statuses == sorted(
        (v["status"], v["status_reason"]) for v in want["run_verdicts"].values()
    )
    assert len(got["redone_steps"]) == len(want["redone_steps"])


def test_a_rebuilt_run_left_running_is_an_interrupted_attempt(written: Path) -> None:
    """Schema 1's rebuild meant to record a run its meta.json calls ``running`` as interrupted
    (not invalid), as recovery does; it recorded it as invalid (a check that could never hold).
    Now it is interrupted, so the report says not counted, interrupted."""
    p = ResultsRoot(written).open("P02", write=False)
    last = p.manifest.attempts[-1]
    assert (last.status, last.outcome) == (AttemptStatus.INTERRUPTED, RunOutcome.INTERRUPTED)
    assert run_verdicts(p)[last.run_id] == {"status": "not_counted", "status_reason": "interrupted"}


# ---- bad files ---------------------------------------------------------------------------------
def _registered(tmp_path: Path) -> tuple[ResultsRoot, Path, dict[str, Any]]:
    root = ResultsRoot(tmp_path)
    p = root.register("P01", seed=1, synthetic=True)
    drive(p, until=f"{p.condition_order[0]}.run1")
    slot = p.begin_run()
    _fly(slot, outcome="all_crashed")
    p.finish_run(slot.run_id)
    p.redo_step("demographics", "typo in the age")
    p.close()
    path = tmp_path / "P01" / SESSION_NAME
    return root, path, json.loads(path.read_text(encoding="utf-8"))


def _attempt(doc: dict[str, Any], status: str) -> dict[str, Any]:
    return next(a for a in doc["attempts"] if a["status"] == status)


@pytest.mark.parametrize(
    ("edit", "says"),
    [
        (lambda d: d.update(synthetic="yes"), "synthetic: must be true or false, got 'yes'"),
        (lambda d: d.update(schema=3), "schema: version 3 is newer than this software reads (2)"),
        (lambda d: d.update(schema="2"), "schema: must be a schema version (1, 2...), got '2'"),
        (lambda d: d.pop("created_at"), "created_at: missing"),
        (lambda d: d.update(participant="P02"), "participant: is 'P02', not P01"),
        (lambda d: d["assignment"].update(method="coin"), "assignment.method: must be one of"),
        (lambda d: _attempt(d, "invalid").update(status="failed"),
         "attempts[3].status: must be one of 'started', 'declined', 'invalid', 'interrupted' or "
         "'redo', got 'failed'"),
        (lambda d: _attempt(d, "invalid").update(outcome="exploded"),
         "attempts[3].outcome: must be one of 'finished', 'timeout', 'all_crashed', 'aborted', "
         "'ended', 'fault' or 'interrupted', got 'exploded'"),
        (lambda d: _attempt(d, "invalid").pop("run_id"), "attempts[3].run_id: missing: an invalid attempt names its run"),
        (lambda d: _attempt(d, "redo").pop("supersedes"), "attempts[4].supersedes: missing"),
        (lambda d: _attempt(d, "started").update(colour="red"), "attempts[0].colour: unknown"),
        (lambda d: d["steps_completed"][0].update(run_id="x"),
         "steps_completed[0].run_id: a completion names either the file or the run"),
        (lambda d: d["steps_completed"][1].pop("at"), "steps_completed[1].at: missing"),
        (lambda d: d["steps_completed"][1].update(superseded={"at": 1, "reason": ""}),
         "steps_completed[1].superseded.at: must be text, got 1"),
    ],
)  # fmt: skip
def test_a_bad_manifest_is_one_error_naming_the_file_and_the_field(
    tmp_path: Path, edit: Any, says: str
) -> None:
    root, path, doc = _registered(tmp_path)
    edit(doc)
    path.write_text(json.dumps(doc), encoding="utf-8")
    with pytest.raises(RecordError) as err:
        root.open("P01", write=False)
    assert str(err.value).startswith(f"{path}: ") and says in str(err.value)
    listing = root.listing()[0]  # the console's list names it and goes on
    assert listing.participant is None and says in str(listing.problem)


@pytest.mark.parametrize(
    ("edit", "says"),
    [
        (lambda a: a.update(outcome="weather"), "attempts[0].outcome: must be started, declined, redo, interrupted, or a run's outcome with valid false (schema 1), got 'weather'"),
        (lambda a: a.pop("outcome"), "attempts[0].outcome: missing (schema 1"),
        (lambda a: a.update(outcome="finished"), "got 'finished'"),  # finished, yet no valid: false
    ],
)  # fmt: skip
def test_a_bad_schema_1_attempt_is_named_as_schema_1_names_it(
    tmp_path: Path, edit: Any, says: str
) -> None:
    path = tmp_path / SESSION_NAME
    doc = json.loads((V1 / "root" / "P01" / SESSION_NAME).read_text(encoding="utf-8"))
    edit(doc["attempts"][0])
    path.write_text(json.dumps(doc), encoding="utf-8")
    with pytest.raises(RecordError) as err:
        read_manifest(path)
    assert says in str(err.value)


def test_a_schema_1_invalid_run_of_an_outcome_this_version_does_not_know_keeps_its_reason(
    tmp_path: Path,
) -> None:
    path = tmp_path / SESSION_NAME
    doc = json.loads((V1 / "root" / "P01" / SESSION_NAME).read_text(encoding="utf-8"))
    doc["attempts"][4].update(outcome="None", reason="the run ended None")  # a meta without one
    path.write_text(json.dumps(doc), encoding="utf-8")
    a = read_manifest(path).attempts[4]
    assert (a.status, a.outcome, a.reason) == (AttemptStatus.INVALID, None, "the run ended None")


def test_the_manifest_types_refuse_what_the_file_could_not_mean() -> None:
    with pytest.raises(Exception, match="either the file or the run"):
        Completion("consent", "t")
    with pytest.raises(Exception, match="must name a file in the folder"):
        Attempt("body.run1", "t", AttemptStatus.STARTED, run_id="../P02/runs/x")
    with pytest.raises(Exception, match="needs the reason"):
        Completion("body.run1", "t", run_id="r", kept_invalid=True)
    m = read_manifest(V1 / "root" / "P03" / SESSION_NAME)
    with pytest.raises(Exception, match="permutation"):
        dataclasses.replace(m, condition_order=("body", "body"))  # type: ignore[arg-type]
    with pytest.raises(RecordError, match="nothing to redo"):
        m.redoing("consent", "t", "why")
    assert isinstance(m, SessionManifest)
