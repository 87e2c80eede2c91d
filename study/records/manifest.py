"""The session manifest, ``session.json`` (docs/design.md section 7): typed data, one reader,
one writer, a schema version and the migration of older files.

Every module reads and changes a participant's manifest through :class:`SessionManifest`; this
is the only module that knows the file's keys. The manifest says who the participant is (id,
condition order, counterbalancing, the software and configuration of the registration), which
record completed each step (:class:`Completion`) and every attempt that did not (or not yet)
complete one (:class:`Attempt`, with its :class:`AttemptStatus`).

Reading (:func:`read_manifest`) is strict: every key and type is checked (:mod:`core.schema`),
a wrong one is a :class:`~study.records.files.RecordError` naming the file and the field
(``P01/session.json: attempts[3].status: must be one of ...``); a file of a newer schema than
this software reads is refused, saying so; an older one is migrated in memory
(:func:`migrate`). Writing (:func:`write_manifest`) replaces the file atomically
(:mod:`core.fsio`); before a manifest of an older schema is first replaced, the file as it was
is kept beside it (:func:`keep_original`, ``session.schema1.json``), never overwritten.

Schema 2 (this version) differs from schema 1 in the attempts only: schema 1 had one
``outcome`` key that was a run's outcome, ``started``, ``declined`` or ``redo``, with
``valid: false`` on an invalid run and the redone record under ``superseded``; schema 2 has the
attempt's ``status`` (:class:`AttemptStatus`), the run's ``outcome`` (a
:class:`~core.kinds.RunOutcome`) where a run ended, and the redone record under
``supersedes``. A file without a ``schema`` key is schema 1.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum, StrEnum
from pathlib import Path
from typing import Any, Literal

from core.config import from_table
from core.errors import ConfigError
from core.fsio import atomic_write_json, atomic_write_text, write_new_json
from core.kinds import INTERFACES, Interface, RunOutcome
from core.schema import describe
from study.records.files import RecordError, read_json
from study.records.protocol import ProtocolSettings

log = logging.getLogger(__name__)

SESSION_NAME = "session.json"
SCHEMA_VERSION = 2
CONFIG_LAB_SETTINGS = "lab_settings"  # the key of the lab settings' provenance in ``config``


class AttemptStatus(StrEnum):
    """What an attempt entry records (``attempts[].status``)."""

    STARTED = "started"  # a run folder was opened for the step (its end is a later entry)
    DECLINED = "declined"  # consent was refused (the record is kept; the step is not done)
    INVALID = "invalid"  # a run ended but is not valid (``outcome``, ``reason``): repeated
    INTERRUPTED = "interrupted"  # the program stopped during the run (found on recovery)
    REDO = "redo"  # the experimenter redid a completed step (``reason``, ``supersedes``)


RUN_STATUSES = frozenset({AttemptStatus.STARTED, AttemptStatus.INVALID, AttemptStatus.INTERRUPTED})
# How a run can have ended: every outcome but ``running`` (a run still running when it is read
# back was interrupted: RunOutcome.closed).
CLOSED_OUTCOMES: tuple[RunOutcome, ...] = tuple(
    o for o in RunOutcome if o is not RunOutcome.RUNNING
)


def _one_of(values: tuple[Enum, ...]) -> Any:
    """The file's type of an enum field: one of its values (``core.schema``'s document_type)."""
    return Literal.__getitem__(tuple(v.value for v in values))


_OUTCOME_DOC = {"document_type": _one_of(CLOSED_OUTCOMES) | None}


def inside_name(name: str, *, subfolders: bool = False) -> bool:
    """``name`` stays inside the participant's folder: a plain name (a run id), or with
    ``subfolders`` a relative path of plain names (``questionnaires/body_tlx.json``); never
    absolute, never ``..``, no backslash or drive colon."""
    if not name or "\\" in name or ":" in name:
        return False
    parts = name.split("/")
    if len(parts) > 1 and not subfolders:
        return False
    return all(part not in ("", ".", "..") for part in parts)


def _check_names(file: str, run_id: str) -> None:
    if file and not inside_name(file, subfolders=True):
        raise ConfigError("file", f"must name a file in the folder, got {file!r}")
    if run_id and not inside_name(run_id):
        raise ConfigError("run_id", f"must name a file in the folder, got {run_id!r}")


def known_outcome(outcome: str | None) -> RunOutcome | None:
    """``outcome`` as a closed :class:`RunOutcome`; None for none, or one this version does not
    know (a run's ``meta.json`` may hold anything; its validity reason says what)."""
    try:
        return RunOutcome.closed(str(outcome)) if outcome is not None else None
    except ValueError:
        return None


@dataclass(frozen=True)
class RecordRef:
    """A record of the participant: a file (relative to the folder) or a run folder's id."""

    file: str = ""
    run_id: str = ""

    def __post_init__(self) -> None:
        _check_names(self.file, self.run_id)


@dataclass(frozen=True)
class Superseded:
    """The mark on a completion whose step was redone: when and why."""

    at: str
    reason: str


@dataclass(frozen=True)
class Completion:
    """One completion of a step (``steps_completed[]``): the file or run that completed it. Only
    a completion that is not ``superseded`` counts."""

    step: str
    at: str
    file: str = ""
    run_id: str = ""
    outcome: RunOutcome | None = field(default=None, metadata=_OUTCOME_DOC)
    kept_invalid: bool = False  # an invalid run the experimenter kept as recorded
    invalid_reason: str = ""  # why that run is invalid
    keep_reason: str = ""  # the experimenter's reason to keep it
    recovered: bool = False  # credited on recovery after a crash
    superseded: Superseded | None = None

    def __post_init__(self) -> None:
        if bool(self.file) == bool(self.run_id):
            raise ConfigError(
                "run_id" if self.file else "file",
                "a completion names either the file or the run (run_id) that completed it",
            )
        _check_names(self.file, self.run_id)
        if self.outcome is not None:
            object.__setattr__(self, "outcome", RunOutcome(self.outcome))
        if self.kept_invalid and not self.keep_reason:
            raise ConfigError("keep_reason", "a run kept as recorded needs the reason")

    @property
    def counts(self) -> bool:
        return self.superseded is None

    @property
    def record(self) -> RecordRef:
        return RecordRef(self.file, self.run_id)


@dataclass(frozen=True)
class Attempt:
    """One attempt at a step that is not a completion (``attempts[]``)."""

    step: str
    at: str
    status: AttemptStatus = field(metadata={"document_type": _one_of(tuple(AttemptStatus))})
    file: str = ""
    run_id: str = ""
    outcome: RunOutcome | None = field(default=None, metadata=_OUTCOME_DOC)  # a run's end
    reason: str = ""  # why the run is invalid, or the experimenter's reason for a redo
    supersedes: RecordRef | None = None  # a redo: the record that completed the step before
    recovered: bool = False  # recorded on recovery after a crash

    def __post_init__(self) -> None:
        status = AttemptStatus(self.status)
        object.__setattr__(self, "status", status)
        if self.outcome is not None:
            object.__setattr__(self, "outcome", RunOutcome(self.outcome))
        _check_names(self.file, self.run_id)
        if status in RUN_STATUSES and not self.run_id:
            article = "an" if status.value[0] in "aeiou" else "a"
            raise ConfigError("run_id", f"missing: {article} {status} attempt names its run")
        if status is AttemptStatus.DECLINED and not self.file:
            raise ConfigError("file", "missing: a declined consent names its record")
        if status is AttemptStatus.REDO and (self.supersedes is None or not self.reason):
            raise ConfigError(
                "supersedes" if self.reason else "reason",
                "missing: a redo names the record it sets aside and the experimenter's reason",
            )


@dataclass(frozen=True)
class Assignment:
    """How the condition order was assigned (the ledger row's method and seed)."""

    method: Literal["random", "alternate", "balance"]
    seed: int | None


@dataclass(frozen=True)
class Rebuilt:
    """A manifest rebuilt from the records on disk after ``session.json`` was lost."""

    at: str
    steps: tuple[str, ...]  # the steps it found completed
    records: tuple[str, ...]  # the record files read
    runs: tuple[str, ...]  # the run folders read


@dataclass(frozen=True)
class LabSettingsRecord:
    """The lab settings a participant was registered under (``config.lab_settings``)."""

    sha256: str  # "" when no settings file was used (the code's defaults)
    file: str  # "" when none
    resolved: Mapping[str, Any]


_INTERFACE_DOC = _one_of(tuple(Interface))
_ORDER_DOC = {"document_type": tuple.__class_getitem__((_INTERFACE_DOC, _INTERFACE_DOC))}


@dataclass(frozen=True)
class SessionManifest:
    """One participant's ``session.json``. Frozen: a change is a new manifest
    (:meth:`completing`, :meth:`attempting`, :meth:`redoing`), written by :func:`write_manifest`."""

    participant: str
    condition_order: tuple[Interface, Interface] = field(metadata=_ORDER_DOC)
    steps_completed: tuple[Completion, ...]
    attempts: tuple[Attempt, ...]
    created_at: str
    updated_at: str
    synthetic: bool
    software: dict[str, Any]
    experimenter: str
    assignment: Assignment
    protocol: ProtocolSettings = field(default_factory=ProtocolSettings)
    config: dict[str, Any] = field(default_factory=dict)
    recovered_from_ledger: bool = False  # recreated from the ledger row (no record was there)
    rebuilt_from_disk: Rebuilt | None = None
    schema: int = SCHEMA_VERSION  # the file's schema version (an older file is migrated)

    def __post_init__(self) -> None:
        if self.schema != SCHEMA_VERSION:
            raise ConfigError("schema", f"must be {SCHEMA_VERSION} (migrate an older manifest)")
        order = tuple(self.condition_order)
        if len(order) != 2 or sorted(order) != sorted(INTERFACES):
            raise ConfigError(
                "condition_order",
                f"must be a permutation of {list(INTERFACES)}, got {[str(i) for i in order]!r}",
            )
        object.__setattr__(self, "condition_order", (Interface(order[0]), Interface(order[1])))

    # ---- reading --------------------------------------------------------------------------
    def completed_steps(self) -> list[str]:
        """The steps that count as done, in the order they were done (a redone step's
        superseded completion does not count)."""
        return [c.step for c in self.steps_completed if c.counts]

    def completion(self, step_id: str) -> Completion | None:
        """The completion of ``step_id`` that counts; None while the step is not done."""
        return next((c for c in self.steps_completed if c.step == step_id and c.counts), None)

    def attempts_of(self, step_id: str) -> list[Attempt]:
        """Every attempt of ``step_id``, oldest first."""
        return [a for a in self.attempts if a.step == step_id]

    def lab_settings(self) -> LabSettingsRecord | None:
        """The lab settings recorded at registration (None when none were: registered before
        settings files, or by another tool)."""
        lab = self.config.get(CONFIG_LAB_SETTINGS)
        if not isinstance(lab, Mapping) or not isinstance(lab.get("resolved"), Mapping):
            return None
        return LabSettingsRecord(
            str(lab.get("sha256") or ""), str(lab.get("file") or ""), lab["resolved"]
        )

    # ---- changing -------------------------------------------------------------------------
    def completing(self, *entries: Completion) -> SessionManifest:
        return dataclasses.replace(self, steps_completed=(*self.steps_completed, *entries))

    def attempting(self, *entries: Attempt) -> SessionManifest:
        return dataclasses.replace(self, attempts=(*self.attempts, *entries))

    def redoing(self, step_id: str, at: str, reason: str) -> SessionManifest:
        """The manifest with the counting completion of ``step_id`` marked superseded and the
        redo recorded as an attempt (its reason, and the record it sets aside)."""
        done = self.completion(step_id)
        if done is None:
            raise RecordError(f"{self.participant}: {step_id} is not completed; nothing to redo")
        marked = dataclasses.replace(done, superseded=Superseded(at, reason))
        steps = tuple(marked if c is done else c for c in self.steps_completed)
        redo = Attempt(step_id, at, AttemptStatus.REDO, reason=reason, supersedes=done.record)
        return dataclasses.replace(self, steps_completed=steps).attempting(redo)

    def touched(self, at: str) -> SessionManifest:
        return dataclasses.replace(self, updated_at=at)


# ---- the file -----------------------------------------------------------------------------
def to_document(m: SessionManifest) -> dict[str, Any]:
    """The JSON document of ``m`` (schema :data:`SCHEMA_VERSION`). Entries leave out the fields
    that have their default value."""
    doc: dict[str, Any] = {
        "schema": m.schema,
        "participant": m.participant,
        "synthetic": m.synthetic,
        "created_at": m.created_at,
        "updated_at": m.updated_at,
        "software": m.software,
        "experimenter": m.experimenter,
        "condition_order": [str(i) for i in m.condition_order],
        "assignment": _plain(m.assignment, omit_defaults=False),
        "protocol": m.protocol.to_dict(),
        "config": m.config,
        "steps_completed": [_plain(c) for c in m.steps_completed],
        "attempts": [_plain(a) for a in m.attempts],
    }
    if m.recovered_from_ledger:
        doc["recovered_from_ledger"] = True
    if m.rebuilt_from_disk is not None:
        doc["rebuilt_from_disk"] = _plain(m.rebuilt_from_disk)
    return doc


def _plain(obj: Any, *, omit_defaults: bool = True) -> dict[str, Any]:
    """A small dataclass as a JSON object (enums as their values, tuples as lists)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if omit_defaults and f.default is not dataclasses.MISSING and value == f.default:
            continue
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            value = _plain(value)
        elif isinstance(value, Enum):
            value = value.value
        elif isinstance(value, tuple):
            value = list(value)
        out[f.name] = value
    return out


def from_document(data: Mapping[str, Any], participant: str | None = None) -> SessionManifest:
    """The manifest of a parsed ``session.json`` of any schema this version reads (an older
    one migrated); ConfigError naming the field when it is not one. ``participant``: the id it
    must belong to."""
    version = schema_version(data)
    manifest = from_table(SessionManifest, migrate(data, version))
    if participant is not None and manifest.participant != participant:
        raise ConfigError(
            "participant", f"is {manifest.participant!r}, not {participant} (another's manifest)"
        )
    return manifest


def read_manifest(path: Path, participant: str | None = None) -> SessionManifest:
    """The manifest in ``path``, validated (and migrated from an older schema). A missing file
    raises FileNotFoundError (the caller says what it means); anything else that is wrong is a
    RecordError naming the file and the field."""
    return read_manifest_file(path, participant)[0]


def read_manifest_file(path: Path, participant: str | None = None) -> tuple[SessionManifest, int]:
    """:func:`read_manifest`, and the schema version the file has (older than
    :data:`SCHEMA_VERSION` when it was migrated)."""
    data = read_json(path)
    try:
        return from_document(data, participant), schema_version(data)
    except ConfigError as exc:
        raise RecordError(f"{path}: {exc}") from None


def write_manifest(path: Path, manifest: SessionManifest, *, new: bool = False) -> None:
    """Replace ``path`` with ``manifest`` atomically (``new``: create it; an existing file is
    never overwritten then)."""
    doc = to_document(manifest)
    if new:
        write_new_json(path, doc)
    else:
        atomic_write_json(path, doc)


def original_name(version: int) -> str:
    """The name of the copy of a schema-``version`` manifest kept when it was migrated."""
    return f"session.schema{version}.json"


def is_manifest_name(name: str) -> bool:
    """``session.json`` or a kept original of it (neither is a step's record)."""
    return name == SESSION_NAME or (name.startswith("session.schema") and name.endswith(".json"))


def keep_original(path: Path, version: int) -> Path | None:
    """Before the schema-``version`` manifest ``path`` is first replaced by the current schema:
    its bytes, as they are, in :func:`original_name` beside it (never overwritten: an existing
    copy is left). Returns the copy written, or None."""
    target = path.with_name(original_name(version))
    if target.exists():
        return None
    atomic_write_text(target, path.read_bytes().decode("utf-8"))
    log.info("%s: schema %d, kept as %s before it is migrated", path, version, target.name)
    return target


# ---- schema versions ----------------------------------------------------------------------
def schema_version(data: Mapping[str, Any]) -> int:
    """The schema of a parsed manifest (1 without the key); ConfigError for one that is not a
    version this software reads."""
    version = data.get("schema", 1)
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise ConfigError("schema", f"must be a schema version (1, 2...), got {describe(version)}")
    if version > SCHEMA_VERSION:
        raise ConfigError(
            "schema",
            f"version {version} is newer than this software reads ({SCHEMA_VERSION}); "
            "open it with the version that wrote it, or update swarm-study",
        )
    return version


def migrate(data: Mapping[str, Any], version: int) -> dict[str, Any]:
    """The manifest document ``data`` of schema ``version`` as the current schema (a copy;
    what is not the old schema's shape is left for the strict reader to name)."""
    doc = dict(data)
    if version < 2:
        doc = _v1_to_v2(doc)
    doc["schema"] = SCHEMA_VERSION
    return doc


_V1_STATUS = {"started": AttemptStatus.STARTED, "declined": AttemptStatus.DECLINED}


def _v1_to_v2(doc: dict[str, Any]) -> dict[str, Any]:
    attempts = doc.get("attempts")
    if isinstance(attempts, list):
        doc["attempts"] = [
            _v1_attempt(i, a) if isinstance(a, dict) else a for i, a in enumerate(attempts)
        ]
    done = doc.get("steps_completed")
    if isinstance(done, list):
        doc["steps_completed"] = [_v1_completion(c) if isinstance(c, dict) else c for c in done]
    return doc


def _v1_attempt(i: int, a: dict[str, Any]) -> dict[str, Any]:
    """A schema-1 attempt (its ``outcome`` a run outcome or ``started``/``declined``/``redo``,
    ``valid: false`` on an invalid run, ``superseded`` on a redo) as schema 2."""
    where = f"attempts[{i}].outcome"
    if "outcome" not in a:
        raise ConfigError(where, "missing (schema 1 gives every attempt an outcome)")
    outcome = a["outcome"]
    out = {k: v for k, v in a.items() if k not in ("outcome", "valid")}
    if outcome in _V1_STATUS:
        return {**out, "status": _V1_STATUS[outcome].value}
    if outcome == "redo":
        out["supersedes"] = out.pop("superseded", None)
        return {**out, "status": AttemptStatus.REDO.value}
    if a.get("valid") is False:  # an invalid run (an outcome this version does not know: none)
        run_end = known_outcome(outcome) if isinstance(outcome, str) else None
        return {**out, "status": AttemptStatus.INVALID.value} | (
            {"outcome": run_end.value} if run_end is not None else {}
        )
    if outcome == RunOutcome.INTERRUPTED:
        return {**out, "status": AttemptStatus.INTERRUPTED.value, "outcome": outcome}
    raise ConfigError(
        where,
        "must be started, declined, redo, interrupted, or a run's outcome with valid false "
        f"(schema 1), got {describe(outcome)}",
    )


def _v1_completion(c: dict[str, Any]) -> dict[str, Any]:
    """A schema-1 completion: the same, but that a kept run's outcome this version does not know
    is left out (its ``invalid_reason`` says what it was)."""
    outcome = c.get("outcome")
    if (
        c.get("kept_invalid") is True
        and isinstance(outcome, str)
        and known_outcome(outcome) is None
    ):
        return {k: v for k, v in c.items() if k != "outcome"}
    return c
