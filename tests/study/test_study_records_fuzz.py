"""Fuzz of the records reader (issue 11, "Must show"): whatever one file of a participant's folder
holds, reading the results root raises nothing but the project's own errors.

One real participant is built once (registered, consent, demographics, a synthetic 13-pose
calibration, the first block's runs and questionnaires, then a run of the second block begun and
flown but "crashed" before the session update), and copied for each example. One of its files
(the ledger, ``session.json``, a record, a questionnaire, a run's ``meta.json``, ``samples.csv``
or ``events.csv``) is then replaced by arbitrary bytes, an arbitrary JSON value, the real
document with one field replaced or deleted, a truncated prefix, or removed. Every reader path
must then either work or raise a :class:`~core.errors.SwarmStudyError`: listing, opening
read-only and for writing (with the lock released after), resuming and recovering, reading each
completed record back, and the analysis (:func:`study.analysis.report.collect`), which reports problems
and raises only when the ledger itself cannot be read.
"""

from __future__ import annotations

import atexit
import csv
import functools
import io
import json
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_study_records import _fly, drive

from core.errors import SwarmStudyError
from devices.twins.simulated import synthetic_calibration, synthetic_ranges
from study.analysis.report import collect
from study.records import participants as records
from study.records.participants import LEDGER_NAME, SESSION_NAME, Participant, ResultsRoot
from tests.test_course import _paths

PID = "P01"


# ---- the participant, built once --------------------------------------------------------------
@functools.cache
def _template() -> Path:
    """A results root holding one participant half-way through the session (see the module
    docstring); built once per test process, copied for each example."""
    base = Path(tempfile.mkdtemp(prefix="records-fuzz-"))
    atexit.register(shutil.rmtree, base, ignore_errors=True)
    root = base / "root"
    p = ResultsRoot(root).register(PID, seed=5, synthetic=True)
    cal = synthetic_calibration(synthetic_ranges(5), seed=5).to_dict()
    drive(p, until=f"{p.condition_order[1]}.free_practice", calibration=cal)
    slot = p.begin_run()  # flown to its end, then a crash before the session update
    _fly(slot, outcome="ended")
    p.close()
    assert (root / PID / "calibration.json").is_file()
    return root


@functools.cache
def _targets() -> list[str]:
    """Every file of the template a corruption may hit, relative to the results root (the lock
    files aside: they hold no data)."""
    root = _template()
    return sorted(
        f.relative_to(root).as_posix()
        for f in root.rglob("*")
        if f.is_file() and not f.name.startswith(".")
    )


# Keys a run's meta.json may hold that the template's short runs do not write.
_EXTRA_KEYS = ("quality", "faults", "fault_s", "late_share", "lateness_p99_ms", "sources")


@functools.cache
def _schema_keys() -> list[str]:
    """Every key any JSON document of the template uses, at any depth, and ``_EXTRA_KEYS``."""
    keys: set[str] = set(_EXTRA_KEYS)

    def walk(v: Any) -> None:
        if isinstance(v, dict):
            keys.update(v)
            for x in v.values():
                walk(x)
        elif isinstance(v, list):
            for x in v:
                walk(x)

    for rel in _targets():
        if rel.endswith(".json"):
            walk(json.loads((_template() / rel).read_text(encoding="utf-8")))
    return sorted(keys)


# ---- what a file may hold instead -------------------------------------------------------------
# Words of the real schema, so that a replaced field often holds something nearly right.
_WORDS = st.sampled_from(
    [
        "",
        "P01",
        "P02",
        "P1",
        "../x",
        "/abs",
        "body",
        "transmitter",
        "consent",
        "demographics",
        "calibration",
        "body.run1",
        "transmitter.free_practice",
        "final",
        "finished",
        "ended",
        "running",
        "started",
        "interrupted",
        "all_crashed",
        "recorded_run",
        "free_practice",
        "random",
        "alternate",
        "true",
        "false",
    ]
)
_KEYS = st.deferred(lambda: st.sampled_from(_schema_keys())) | st.text(max_size=8)
_LEAF = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
    _WORDS,
)
_VALUE = st.recursive(
    _LEAF,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(_KEYS, inner, max_size=5),
    max_leaves=12,
)
_TARGET = st.deferred(lambda: st.sampled_from(_targets()))
_FUZZ = settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


def _one_field_changed(raw: bytes, rel: str, data: st.DataObject) -> bytes:
    """The real file with one field replaced by an arbitrary value or deleted: a JSON document's
    field at any depth, or one cell or row of a CSV file."""
    text = raw.decode("utf-8")
    if rel.endswith(".json"):
        doc = json.loads(text)
        path = data.draw(st.sampled_from([p for p in _paths(doc) if p]), label="field")
        node = doc
        for k in path[:-1]:
            node = node[k]
        if data.draw(st.booleans(), label="delete"):
            del node[path[-1]]
        else:
            node[path[-1]] = data.draw(_VALUE, label="value")
        return json.dumps(doc).encode("utf-8")
    rows = list(csv.reader(io.StringIO(text)))
    n = data.draw(st.integers(0, len(rows) - 1), label="row")
    how = data.draw(st.sampled_from(["cell", "delete row", "repeat row"]), label="how")
    if how == "delete row":
        del rows[n]
    elif how == "repeat row":
        rows.insert(n, list(rows[n]))
    elif rows[n]:
        c = data.draw(st.integers(0, len(rows[n]) - 1), label="column")
        rows[n][c] = data.draw(_WORDS | st.text(max_size=12), label="cell")
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerows(rows)
    return out.getvalue().encode("utf-8")


# ---- every reader path ------------------------------------------------------------------------
def _ok(fn: Callable[[], Any]) -> Any:
    """``fn()``, or None when it raised one of the project's errors; anything else escapes and
    fails the example."""
    try:
        return fn()
    except SwarmStudyError:
        return None


def _read_back(p: Participant) -> None:
    """What the console and the analysis read from an opened participant."""
    repr(p)
    _ok(p.next_step)
    _ok(lambda: p.done)
    _ok(lambda: p.completed_steps)
    _ok(p.redoable_steps)
    _ok(p.run_dirs)
    _ok(p.check_records)
    for step in p.protocol.steps:
        _ok(lambda s=step: p.step_record(s.id))
        _ok(lambda s=step: p.attempts_of(s.id))
        _ok(lambda s=step: p.completed_file(s.id))
        _ok(lambda s=step: p.completed_run(s.id))


def _analyse(root: Path) -> None:
    """The analysis reports problems; it raises (a project error) only when the ledger cannot
    be read at all."""
    try:
        collect(root)
    except SwarmStudyError:
        ledger_ok = _ok(ResultsRoot(root).ledger) is not None
        assert not ledger_ok, "collect raised although the ledger reads"


def _no_lock_held(root: Path) -> None:
    folder = os.path.realpath(root / PID)
    held = [k for k in records._HELD if k.startswith(folder + os.sep)]
    assert not held, f"writer lock left held: {held}"


def _read_everything(root: Path) -> None:
    results = ResultsRoot(root)
    _ok(results.ledger)
    _ok(results.participant_ids)
    _ok(results.ledger_problems)
    for row in _ok(results.listing) or []:
        if row.participant is not None:
            _read_back(row.participant)
    _ok(results.participants)
    ro = _ok(lambda: results.open(PID, write=False))
    if ro is not None:
        _read_back(ro)
        assert _ok(ro.recover) is None  # read-only: refused
    _analyse(root)
    # For writing: the lock is taken, and released by close() or by a failed open.
    p = _ok(lambda: results.open(PID))
    if p is not None:
        try:
            _read_back(p)
            _ok(p.recover)
            _read_back(p)
        finally:
            p.close()
    _no_lock_held(root)
    p = _ok(lambda: results.resume(PID))
    if p is not None:
        try:
            _read_back(p)
        finally:
            p.close()
    _no_lock_held(root)
    _analyse(root)  # after a recovery may have rewritten session.json


def _corrupted(rel: str, change: Callable[[bytes], bytes | None]) -> None:
    """Copy the template, give file ``rel`` what ``change`` makes of its bytes (None: remove
    it), and read everything."""
    with tempfile.TemporaryDirectory(prefix="records-fuzz-") as tmp:
        root = Path(tmp) / "root"
        shutil.copytree(_template(), root)
        path = root / rel
        new = change(path.read_bytes())
        if new is None:
            path.unlink()
        else:
            path.write_bytes(new)
        _read_everything(root)


# ---- the properties -----------------------------------------------------------------------------
def test_the_template_reads_cleanly() -> None:
    """The uncorrupted participant opens, resumes (crediting the crashed run) and analyses with
    only the expected problems, so the fuzz starts from a sound folder."""
    assert SESSION_NAME in {Path(t).name for t in _targets()}
    assert LEDGER_NAME in _targets()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "root"
        shutil.copytree(_template(), root)
        [row] = ResultsRoot(root).listing()
        assert row.problem is None
        p = ResultsRoot(root).resume(PID)
        try:
            assert p.next_step().id == f"{p.condition_order[1]}.practice_run"
        finally:
            p.close()
        data = collect(root)
        assert len(data.runs) == 5 and not data.calibration.empty


@_FUZZ
@given(rel=_TARGET, raw=st.binary(max_size=400))
def test_arbitrary_bytes(rel: str, raw: bytes) -> None:
    _corrupted(rel, lambda _old: raw)


@_FUZZ
@given(rel=_TARGET, value=_VALUE)
def test_arbitrary_json_values(rel: str, value: Any) -> None:
    _corrupted(rel, lambda _old: json.dumps(value).encode("utf-8"))


@_FUZZ
@given(rel=_TARGET, data=st.data())
def test_one_field_replaced_or_deleted(rel: str, data: st.DataObject) -> None:
    _corrupted(rel, lambda old: _one_field_changed(old, rel, data))


@_FUZZ
@given(rel=_TARGET, data=st.data())
def test_truncated_or_removed(rel: str, data: st.DataObject) -> None:
    def cut(old: bytes) -> bytes | None:
        n = data.draw(st.none() | st.integers(0, len(old) - 1), label="keep bytes")
        return None if n is None else old[:n]

    _corrupted(rel, cut)


@pytest.mark.parametrize("field", ["interface", "step", "kind", "outcome"])
def test_a_run_meta_whose_identity_is_not_text_is_a_problem_not_a_crash(field: str) -> None:
    """Found by the fuzz in a test-repeat pass: ``"interface": []`` in a run's meta.json made the
    analysis's group-by raise TypeError (unhashable list)."""
    rel = next(t for t in _targets() if t.endswith("_run2/meta.json"))  # a recorded run, used

    def change(raw: bytes) -> bytes:
        meta = json.loads(raw)
        meta[field] = []
        return json.dumps(meta).encode()

    _corrupted(rel, change)
