"""A lost ``session.json`` rebuilt from the records on disk (docs/design.md section 7).

Every record names its step, every run folder's ``meta.json`` its step, course and outcome; the
rule of :mod:`study.records.validity` says which runs completed their step. From those and the
ledger row, :func:`rebuild_manifest` makes the manifest again, or refuses, saying what is on
disk, when the records do not make one session:

* a record file completes its step (a declined consent is an attempt);
* a valid run completes its step; an invalid one is an attempt (``invalid``, or
  ``interrupted`` for a run whose ``meta.json`` still says ``running``) and, if the step has no
  other completion but later steps are done, the run that was kept as recorded (the
  experimenter's reason was in the lost file);
* of several completions of one step the last counts, the others are marked superseded;
* every step up to the last one with a record must be completed.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from core.errors import ConfigError
from core.kinds import RunOutcome
from study.records.files import RecordError, read_json
from study.records.manifest import (
    SESSION_NAME,
    Attempt,
    AttemptStatus,
    Completion,
    Rebuilt,
    SessionManifest,
    Superseded,
    is_manifest_name,
    known_outcome,
)
from study.records.protocol import (
    CONSENT,
    FREE_PRACTICE,
    PRACTICE_RUN,
    RECORDED_RUN,
    Protocol,
    ProtocolSettings,
    Step,
)
from study.records.validity import checked_meta_validity

log = logging.getLogger(__name__)

KEPT_REASON = (
    "rebuilt from disk: a later step is done, so this run was kept (the experimenter's reason "
    "was in the lost session.json)"
)
SUPERSEDED_REASON = "rebuilt from disk: a later record of this step exists"


@dataclass(frozen=True)
class Found:
    """A record file (``name`` relative to the folder) or a run folder (``name`` its id, ``data``
    its ``meta.json``) found on disk."""

    kind: Literal["file", "run"]
    name: str
    data: dict[str, Any]

    @property
    def step(self) -> str:
        return str(self.data.get("step"))

    @property
    def at(self) -> str:
        d = self.data
        return str(d.get("written_at") or d.get("closed_at") or d.get("started_at") or "")

    def describe(self) -> str:
        if self.kind == "file":
            return f"{self.name} ({self.data.get('step')!r})"
        return f"runs/{self.name} ({self.data.get('step')!r}, {self.data.get('outcome')!r})"


class _Refusal:
    """The RecordError of records that do not make one session, saying what is on disk."""

    def __init__(self, path: Path, found: Sequence[Found]) -> None:
        self.path = path
        self.on_disk = "; ".join(f.describe() for f in found)

    def __call__(self, what: str) -> RecordError:
        return RecordError(
            f"{self.path} is missing and the records on disk do not make one session ({what}); "
            f"on disk: {self.on_disk}. Restore session.json from a backup or repair it by hand"
        )


@dataclass
class _StepPlan:
    """What the records on disk say of one step."""

    step: Step
    done: list[Completion] = field(default_factory=list)  # oldest first: the last counts
    kept: Completion | None = None  # an invalid run that may have been kept as recorded
    attempts: list[Attempt] = field(default_factory=list)
    experimenter: str | None = None  # from an accepted consent record
    software: dict[str, Any] | None = None  # from the last run's meta.json


def rebuild_manifest(folder: Path, base: SessionManifest, now: str) -> SessionManifest:
    """The manifest of the participant folder ``folder`` from the records in it, on top of
    ``base`` (the manifest the ledger row gives: no step done). Raises RecordError saying what
    is there when the records do not make one session (module docstring)."""
    path = folder / SESSION_NAME
    records, runs = scan(folder)
    if not records and not runs:
        # The registration was interrupted after the ledger row was written.
        log.warning("%s: missing; recreating the manifest from the ledger row", path)
        return dataclasses.replace(base, recovered_from_ledger=True, updated_at=now)
    refuse = _Refusal(path, [*records, *runs])
    settings = settings_from_runs(runs)
    protocol = Protocol(base.condition_order, settings)
    by_step = _by_step([*records, *runs], protocol, base.participant, refuse)
    plans = [_plan_step(st, by_step.get(st.id, []), folder, refuse) for st in protocol.steps]
    completions, rebuilt = _completions(plans, now, refuse)
    experimenter = next((p.experimenter for p in plans if p.experimenter is not None), "")
    software = next((p.software for p in reversed(plans) if p.software is not None), None)
    log.warning(
        "%s: missing; rebuilt from %d record(s) and %d run folder(s): completed %s",
        path,
        len(records),
        len(runs),
        ", ".join(rebuilt) or "nothing",
    )
    return dataclasses.replace(
        base,
        updated_at=now,
        protocol=settings,
        experimenter=experimenter,
        software=software if software is not None else base.software,
        steps_completed=tuple(completions),
        attempts=tuple(a for p in plans for a in p.attempts),
        rebuilt_from_disk=Rebuilt(
            now, tuple(rebuilt), tuple(r.name for r in records), tuple(r.name for r in runs)
        ),
    )


def scan(folder: Path) -> tuple[list[Found], list[Found]]:
    """The record files (the folder's and ``questionnaires/``'s JSON files but the manifest) and
    the run folders with a ``meta.json`` in ``folder``, each sorted by name."""
    records: list[Found] = []
    runs: list[Found] = []
    if not folder.is_dir():
        return records, runs
    files = sorted(folder.glob("*.json")) + sorted((folder / "questionnaires").glob("*.json"))
    for f in files:
        if not is_manifest_name(f.name) and f.is_file():
            records.append(Found("file", f.relative_to(folder).as_posix(), read_json(f)))
    runs_dir = folder / "runs"
    if runs_dir.is_dir():
        for run_dir in sorted(q for q in runs_dir.iterdir() if q.is_dir()):
            try:
                runs.append(Found("run", run_dir.name, read_json(run_dir / "meta.json")))
            except FileNotFoundError:
                log.warning("%s: no meta.json (the run never opened); ignored", run_dir)
    return records, runs


def settings_from_runs(runs: Sequence[Found]) -> ProtocolSettings:
    """The protocol settings the run folders show (their course ids), defaults for the rest."""
    d = ProtocolSettings()
    practice = d.practice_course
    recorded = list(d.recorded_courses)
    for run in runs:
        m = run.data
        course = m.get("course_id")
        if not isinstance(course, str) or not course:
            continue
        if m.get("kind") in (PRACTICE_RUN, FREE_PRACTICE):
            practice = course
        elif m.get("kind") == RECORDED_RUN and m.get("run_number") in (1, 2):
            recorded[int(m["run_number"]) - 1] = course
    try:
        return ProtocolSettings(practice, (recorded[0], recorded[1]), d.free_practice_s)
    except ConfigError:
        return d


def _by_step(
    found: Sequence[Found], protocol: Protocol, pid: str, refuse: _Refusal
) -> dict[str, list[Found]]:
    """``found`` by the step each names; a step that is not the protocol's, or a record of
    another participant, is refused."""
    by_step: dict[str, list[Found]] = {}
    for f in found:
        by_step.setdefault(f.step, []).append(f)
    ids = {st.id for st in protocol.steps}
    for sid, items in by_step.items():
        if sid not in ids:
            raise refuse(f"{items[0].name} names step {sid!r}, not a step of this protocol")
        for f in items:
            if f.data.get("participant") not in (None, pid):
                raise refuse(f"{f.name} belongs to {f.data.get('participant')!r}")
    return by_step


def _plan_step(step: Step, items: Sequence[Found], folder: Path, refuse: _Refusal) -> _StepPlan:
    plan = _StepPlan(step)
    for item in items:
        if item.kind == "file":
            _plan_file(plan, item)
        else:
            _plan_run(plan, item, folder, refuse)
    return plan


def _plan_file(plan: _StepPlan, item: Found) -> None:
    st = plan.step
    if st.kind == CONSENT and item.data.get("accepted") is not True:
        plan.attempts.append(Attempt(st.id, item.at, AttemptStatus.DECLINED, file=item.name))
        return
    if st.kind == CONSENT:
        plan.experimenter = str(item.data.get("experimenter", ""))
    plan.done.append(Completion(st.id, item.at, file=item.name))


def _plan_run(plan: _StepPlan, item: Found, folder: Path, refuse: _Refusal) -> None:
    st, meta = plan.step, item.data
    if isinstance(meta.get("software"), dict):
        plan.software = meta["software"]
    try:
        v = checked_meta_validity(folder / "runs" / item.name / "meta.json", meta)
    except RecordError as exc:
        raise refuse(str(exc)) from exc
    outcome = known_outcome(v.outcome)
    if v.valid:
        plan.done.append(Completion(st.id, item.at, run_id=item.name, outcome=outcome))
        return
    running = meta.get("outcome") == RunOutcome.RUNNING
    status = AttemptStatus.INTERRUPTED if running else AttemptStatus.INVALID
    plan.attempts.append(
        Attempt(st.id, item.at, status, run_id=item.name, outcome=outcome, reason=v.reason)
    )
    plan.kept = Completion(
        st.id,
        item.at,
        run_id=item.name,
        outcome=outcome,
        kept_invalid=True,
        invalid_reason=v.reason,
        keep_reason=KEPT_REASON,
    )


def _completions(
    plans: Sequence[_StepPlan], now: str, refuse: _Refusal
) -> tuple[list[Completion], list[str]]:
    """The completions of every step up to the last one with a record, and those steps' ids;
    a step with no completion before it is refused."""
    last = max((i for i, p in enumerate(plans) if p.done), default=-1)
    out: list[Completion] = []
    steps: list[str] = []
    for plan in plans[: last + 1]:
        done = plan.done or ([plan.kept] if plan.kept is not None else [])
        if not done:
            raise refuse(f"no record completes {plan.step.id} but later steps have records")
        mark = Superseded(now, SUPERSEDED_REASON)
        out += [dataclasses.replace(c, superseded=mark) for c in done[:-1]] + [done[-1]]
        steps.append(plan.step.id)
    return out, steps
