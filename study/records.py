"""Participant records: the results root, the ledger, sessions and everything written per
participant (DESIGN.md section 7).

Layout under the results root (default ``participants/``)::

    ledger.csv                 append-only, one row per registration
    P01/session.json           the manifest, replaced atomically after every step
    P01/consent.json           P01/demographics.json   P01/calibration.json
    P01/runs/<run-id>/...      one folder per run attempt (sim/logger.py)
    P01/questionnaires/*.json  raw answers

Rules kept here:

* Participant ids are ``P`` followed by ASCII digits (``P01``, ``P7``); anything else, a path
  separator included, is refused. ``P1`` and ``P01`` name the same participant number, so
  registering one when the other exists is refused too.
* Counterbalancing follows the paper: the first participant's starting interface is drawn at
  random with a recorded seed, every later participant starts with the other interface than the
  previous one. The assignment is derived from the ledger (never from counting folders).
* A registration appends to the ledger before the participant's folder is created; a second
  registration of an id is refused. Opening a participant resumes it.
* ``session.json`` is replaced atomically after every step; every other record is created once
  (``write_new_json``) and never overwritten: a repeated questionnaire or calibration gets a new
  file name, a repeated run a new run id. The session manifest says which file or run completed
  each step, so analysis uses exactly those.
* A run completes its step only when it is valid (:mod:`study.validity`); an invalid one is
  recorded as an attempt and the step is repeated, unless the experimenter keeps it as recorded
  with a reason (:meth:`Participant.keep_run`). Any completed step but consent can be redone with
  a reason (:meth:`Participant.redo_step`): its completion entry stays in ``session.json``,
  marked ``superseded``, and the step's next completion is the one that counts.
* Every file written for a participant carries ``"synthetic": true/false``.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import logging
import os
import re
import secrets
import sys
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from core.errors import SwarmStudyError
from core.fsio import atomic_write_json, fsync_dir, new_unique_dir, write_new_json
from core.kinds import RunOutcome, other_interface
from sim.logger import read_meta, utc_now
from sim.provenance import software_info
from study.protocol import (
    CALIBRATION,
    CONSENT,
    DEMOGRAPHICS,
    FINAL,
    INTERFACES,
    SUS,
    TLX,
    Protocol,
    ProtocolError,
    ProtocolSettings,
    Step,
)
from study.questionnaires import Demographics, FinalResponse, SUSResponse, TLXResponse
from study.validity import meta_validity

log = logging.getLogger(__name__)

DEFAULT_ROOT = Path("participants")
LEDGER_NAME = "ledger.csv"
LEDGER_COLUMNS = (
    "participant",
    "registered_at",
    "starting_interface",
    "assignment",
    "seed",
    "synthetic",
)
SESSION_NAME = "session.json"
SESSION_SCHEMA = 1
_ID_RE = re.compile(r"P[0-9]{1,6}")


class RecordError(SwarmStudyError):
    """A participant record cannot be created, read or updated as the data contract says."""


def validate_participant_id(pid: Any) -> str:
    """Return ``pid`` if it is ``P`` followed by 1..6 ASCII digits; raise RecordError if not."""
    if not isinstance(pid, str):
        raise RecordError(f"participant id must be text, got {type(pid).__name__}")
    if "/" in pid or "\\" in pid or os.sep in pid or (os.altsep and os.altsep in pid):
        raise RecordError(f"participant id {pid!r} contains a path separator")
    if not pid.isascii() or not _ID_RE.fullmatch(pid):
        raise RecordError(
            f"participant id {pid!r} is not valid: use P followed by digits, e.g. P01"
        )
    return pid


def _id_number(pid: str) -> int:
    return int(pid[1:])


def _compact_utc() -> str:
    return datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")


@contextlib.contextmanager
def _exclusive_lock(path: Path) -> Iterator[None]:
    """An advisory lock on ``path`` across processes (fcntl on POSIX, msvcrt on Windows)."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        if sys.platform == "win32":
            import msvcrt

            msvcrt.locking(fd, msvcrt.LK_LOCK, 1)
            try:
                yield
            finally:
                os.lseek(fd, 0, os.SEEK_SET)
                msvcrt.locking(fd, msvcrt.LK_UNLCK, 1)
        else:
            import fcntl

            fcntl.flock(fd, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


@dataclass(frozen=True)
class LedgerEntry:
    participant: str
    registered_at: str
    starting_interface: str
    assignment: str  # "random" (the first participant) or "alternate"
    seed: int | None
    synthetic: bool


@dataclass(frozen=True)
class RunSlot:
    """A new run folder for a run step, and the metadata the run logger should record."""

    step: Step
    run_id: str
    path: Path
    meta: dict[str, Any]


def _complete_row(row: list[str]) -> bool:
    _pid, at, start, method, seed, synth = row
    return (
        start in INTERFACES
        and method in ("random", "alternate")
        and (seed.isdigit() if method == "random" else seed == "")
        and synth in ("true", "false")
        and at.endswith("Z")
    )


class ResultsRoot:
    """The folder that holds the ledger and one folder per participant."""

    def __init__(self, root: Path | str = DEFAULT_ROOT) -> None:
        self.root = Path(root)

    @property
    def ledger_path(self) -> Path:
        return self.root / LEDGER_NAME

    def __repr__(self) -> str:
        return f"ResultsRoot({str(self.root)!r})"

    # ---- ledger ---------------------------------------------------------------------------
    def ledger(self) -> list[LedgerEntry]:
        """The ledger's rows in order. A torn last row (a writer killed mid-line) is skipped with
        a warning; any other malformed row raises RecordError."""
        path = self.ledger_path
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return []
        lines = text.split("\n")
        torn = lines[-1] if lines and lines[-1] else None
        if torn is not None:
            log.warning("%s: ignoring an incomplete last row %r", path, torn)
        body = "\n".join(lines[:-1])
        rows = list(csv.reader(io.StringIO(body)))
        if not rows:
            return []
        if tuple(rows[0]) != LEDGER_COLUMNS:
            raise RecordError(f"{path}: unexpected header {rows[0]!r}")
        out = []
        for n, row in enumerate(rows[1:], start=2):
            if len(row) > len(LEDGER_COLUMNS):
                raise RecordError(f"{path}: line {n} has {len(row)} fields, expected 6")
            if len(row) < len(LEDGER_COLUMNS) or not _complete_row(row):
                # Only appends ever happen, so a short or cut-off row is a registration whose
                # writer died mid-row (before the participant's folder was created).
                log.warning("%s: line %d is an incomplete registration %r; ignored", path, n, row)
                continue
            pid, at, start, method, seed, synth = row
            try:
                validate_participant_id(pid)
            except RecordError as exc:
                raise RecordError(f"{path}: line {n}: {exc}") from exc
            out.append(
                LedgerEntry(pid, at, start, method, int(seed) if seed else None, synth == "true")
            )
        return out

    def participant_ids(self) -> list[str]:
        return [e.participant for e in self.ledger()]

    def next_assignment(self, seed: int | None = None) -> tuple[str, str, int | None]:
        """(starting interface, method, seed) for the next registration."""
        entries = self.ledger()
        if entries:
            prev = entries[-1].starting_interface
            return other_interface(prev), "alternate", None
        if seed is None:
            seed = secrets.randbits(32)
        first = INTERFACES[int(np.random.default_rng(seed).integers(0, 2))]
        return first, "random", int(seed)

    def _append_ledger(self, entry: LedgerEntry) -> None:
        path = self.ledger_path
        new = not path.exists() or path.stat().st_size == 0
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        if new:
            w.writerow(LEDGER_COLUMNS)
        w.writerow(
            [
                entry.participant,
                entry.registered_at,
                entry.starting_interface,
                entry.assignment,
                "" if entry.seed is None else entry.seed,
                "true" if entry.synthetic else "false",
            ]
        )
        text = buf.getvalue()
        with open(path, "a+b") as f:
            if not new:
                f.seek(0, os.SEEK_END)
                if f.tell() > 0:
                    f.seek(-1, os.SEEK_END)
                    if f.read(1) != b"\n":
                        # A torn row from a killed writer: end it so the new row stays intact.
                        f.write(b"\n")
            f.write(text.encode("utf-8"))
            f.flush()
            os.fsync(f.fileno())
        if new:
            fsync_dir(path.parent)

    # ---- participants ---------------------------------------------------------------------
    def register(
        self,
        pid: str,
        *,
        config: Mapping[str, Any] | None = None,
        protocol: ProtocolSettings | None = None,
        seed: int | None = None,
        synthetic: bool = False,
        experimenter: str = "",
    ) -> Participant:
        """Register a new participant; refuses an id that exists in any form."""
        validate_participant_id(pid)
        self.root.mkdir(parents=True, exist_ok=True)
        settings = protocol or ProtocolSettings()
        with _exclusive_lock(self.root / ".ledger.lock"):
            entries = self.ledger()
            for e in entries:
                if e.participant == pid:
                    raise RecordError(f"{pid} is registered already ({e.registered_at}); resume it")
                if _id_number(e.participant) == _id_number(pid):
                    raise RecordError(
                        f"{pid} has the same number as the registered {e.participant}"
                    )
            folder = self.root / pid
            if folder.exists():
                raise RecordError(f"{folder} exists although {pid} is not in the ledger; refused")
            for other in self.root.glob("P*"):
                if (
                    other.is_dir()
                    and _ID_RE.fullmatch(other.name)
                    and _id_number(other.name) == _id_number(pid)
                ):
                    raise RecordError(f"{other} has the same number as {pid}; refused")
            start, method, used_seed = self.next_assignment(seed)
            entry = LedgerEntry(pid, utc_now(), start, method, used_seed, synthetic)
            self._append_ledger(entry)
            folder.mkdir()
            order = [start, other_interface(start)]
            session = {
                "schema": SESSION_SCHEMA,
                "participant": pid,
                "synthetic": synthetic,
                "created_at": entry.registered_at,
                "updated_at": entry.registered_at,
                "software": software_info(),
                "experimenter": experimenter,
                "condition_order": order,
                "assignment": {"method": method, "seed": used_seed},
                "protocol": settings.to_dict(),
                "config": dict(config or {}),
                "steps_completed": [],
                "attempts": [],
            }
            write_new_json(folder / SESSION_NAME, session)
            fsync_dir(self.root)
        log.info("registered %s starting with %s (%s)", pid, start, method)
        return Participant(self, pid, session)

    def open(self, pid: str) -> Participant:
        """Open a registered participant to resume (or analyse) the session."""
        validate_participant_id(pid)
        entry = next((e for e in self.ledger() if e.participant == pid), None)
        path = self.root / pid / SESSION_NAME
        if entry is None:
            if path.exists():
                raise RecordError(f"{pid} has a folder but no ledger row in {self.ledger_path}")
            raise RecordError(f"{pid} is not registered in {self.root}")
        try:
            session = _read_json(path)
        except FileNotFoundError:
            # The registration was interrupted after the ledger row was written.
            log.warning("%s: missing; recreating the manifest from the ledger row", path)
            order = [
                entry.starting_interface,
                other_interface(entry.starting_interface),
            ]
            session = {
                "schema": SESSION_SCHEMA,
                "participant": pid,
                "synthetic": entry.synthetic,
                "created_at": entry.registered_at,
                "updated_at": utc_now(),
                "software": software_info(),
                "experimenter": "",
                "condition_order": order,
                "assignment": {"method": entry.assignment, "seed": entry.seed},
                "protocol": ProtocolSettings().to_dict(),
                "config": {},
                "steps_completed": [],
                "attempts": [],
                "recovered_from_ledger": True,
            }
            (self.root / pid).mkdir(exist_ok=True)
            write_new_json(path, session)
        p = Participant(self, pid, session)
        p.check()
        if p.condition_order[0] != entry.starting_interface:
            raise RecordError(
                f"{pid}: session.json starts with {p.condition_order[0]}, the ledger with "
                f"{entry.starting_interface}"
            )
        return p

    def participants(self) -> list[Participant]:
        """Every participant of the ledger that has a session manifest, in ledger order."""
        out = []
        for pid in self.participant_ids():
            if (self.root / pid / SESSION_NAME).exists():
                out.append(self.open(pid))
            else:
                log.warning("%s: in the ledger but has no %s", pid, SESSION_NAME)
        return out


def _read_json(path: Path) -> dict[str, Any]:
    import json

    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise RecordError(f"{path}: not valid JSON ({exc})") from exc


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


class Participant:
    """One participant's folder and session. Drive a session with :meth:`next_step` and the
    ``submit_*`` / :meth:`begin_run` + :meth:`finish_run` methods; each completes its step and
    replaces ``session.json`` atomically."""

    def __init__(self, root: ResultsRoot, pid: str, session: dict[str, Any]) -> None:
        self.results = root
        self.id = pid
        self.session = session
        self.protocol = Protocol(
            session["condition_order"], ProtocolSettings.from_dict(session.get("protocol", {}))
        )

    def __repr__(self) -> str:
        return f"Participant({self.id!r}, next={getattr(self.next_step(), 'id', None)!r})"

    @property
    def folder(self) -> Path:
        return self.results.root / self.id

    @property
    def synthetic(self) -> bool:
        return bool(self.session.get("synthetic", False))

    @property
    def condition_order(self) -> list[str]:
        return list(self.session["condition_order"])

    @property
    def completed_steps(self) -> list[str]:
        """The steps that count as done (a redone step's superseded completion does not)."""
        return [s["step"] for s in self.session["steps_completed"] if "superseded" not in s]

    def check(self) -> None:
        if self.session.get("participant") != self.id:
            raise RecordError(f"{self.folder / SESSION_NAME}: participant field is not {self.id}")
        try:
            self.protocol.check_progress(self.completed_steps)
        except ProtocolError as exc:
            raise RecordError(f"{self.folder / SESSION_NAME}: {exc}") from exc

    def reload(self) -> None:
        self.session = _read_json(self.folder / SESSION_NAME)
        self.check()

    def step_record(self, step_id: str) -> dict[str, Any] | None:
        """The completion entry of ``step_id`` that counts (with the file or run that completed
        it); None while the step is not done."""
        return next(
            (
                s
                for s in self.session["steps_completed"]
                if s["step"] == step_id and "superseded" not in s
            ),
            None,
        )

    def attempts_of(self, step_id: str) -> list[dict[str, Any]]:
        """Every attempt entry of ``step_id`` (runs started, invalid runs, redos), oldest first."""
        return [a for a in self.session["attempts"] if a.get("step") == step_id]

    def next_step(self) -> Step | None:
        """Where to resume: the first step not yet completed (None when the session is done)."""
        return self.protocol.next_step(self.completed_steps)

    @property
    def done(self) -> bool:
        return self.next_step() is None

    def _save(self) -> None:
        self.session["updated_at"] = utc_now()
        atomic_write_json(self.folder / SESSION_NAME, self.session)

    def complete_step(self, step_id: str, **detail: Any) -> None:
        """Mark ``step_id`` complete; it must be the next step."""
        try:
            self.protocol.check_can_complete(self.completed_steps, step_id)
        except ProtocolError as exc:
            raise RecordError(f"{self.id}: {exc}") from exc
        self.session["steps_completed"].append({"step": step_id, "at": utc_now(), **detail})
        self._save()
        log.info("%s: completed %s", self.id, step_id)

    def record_attempt(self, step_id: str, **detail: Any) -> None:
        self.session["attempts"].append({"step": step_id, "at": utc_now(), **detail})
        self._save()

    def _envelope(self, step_id: str) -> dict[str, Any]:
        return {
            "participant": self.id,
            "step": step_id,
            "written_at": utc_now(),
            "synthetic": self.synthetic,
            "software_version": software_info()["version"],
        }

    def write_record(self, relpath: str, data: Mapping[str, Any]) -> str:
        """Create ``relpath`` (or ``name-2.json``... if it exists); never overwrites. Returns the
        relative path written."""
        target = self.folder / relpath
        stem, suffix = target.stem, target.suffix
        n = 1
        while True:
            candidate = target if n == 1 else target.with_name(f"{stem}-{n}{suffix}")
            candidate.parent.mkdir(parents=True, exist_ok=True)
            try:
                write_new_json(candidate, dict(data))
            except FileExistsError:
                n += 1
                continue
            return candidate.relative_to(self.folder).as_posix()

    def read_record(self, relpath: str) -> dict[str, Any]:
        target = (self.folder / relpath).resolve()
        if self.folder.resolve() not in target.parents:
            raise RecordError(f"{relpath!r} is outside {self.folder}")
        return _read_json(target)

    def _expect(self, kind: str, step_id: str | None = None) -> Step:
        step = self.next_step()
        if step is None:
            raise RecordError(f"{self.id}: the session is complete")
        if step.kind != kind or (step_id is not None and step.id != step_id):
            raise RecordError(f"{self.id}: the next step is {step.id!r}, not a {kind} step")
        return step

    # ---- the steps ------------------------------------------------------------------------
    def submit_consent(self, text: str, version: str, experimenter: str, accepted: bool) -> str:
        """Record consent. Refused consent is recorded too, but does not complete the step."""
        step = self._expect(CONSENT)
        if not text.strip() or not version.strip():
            raise RecordError("consent: the consent text and its version are required")
        record = {
            **self._envelope(step.id),
            "text_version": version,
            "text_sha256": sha256_text(text),
            "time": utc_now(),
            "experimenter": experimenter,
            "accepted": bool(accepted),
        }
        rel = self.write_record("consent.json", record)
        if accepted:
            self.complete_step(step.id, file=rel)
        else:
            self.record_attempt(step.id, file=rel, outcome="declined")
        return rel

    def submit_demographics(self, response: Demographics) -> str:
        step = self._expect(DEMOGRAPHICS)
        rel = self.write_record(
            "demographics.json", {**self._envelope(step.id), **response.to_record()}
        )
        self.complete_step(step.id, file=rel)
        return rel

    def submit_calibration(self, data: Mapping[str, Any]) -> str:
        """Store a calibration (the dict from devices.calibration) and complete the step."""
        step = self._expect(CALIBRATION)
        rel = self.write_record("calibration.json", {**self._envelope(step.id), **data})
        self.complete_step(step.id, file=rel)
        return rel

    def submit_tlx(self, response: TLXResponse) -> str:
        step = self._expect(TLX)
        rel = self.write_record(
            f"questionnaires/{step.interface}_tlx.json",
            {**self._envelope(step.id), "interface": step.interface, **response.to_record()},
        )
        self.complete_step(step.id, file=rel)
        return rel

    def submit_sus(self, response: SUSResponse) -> str:
        step = self._expect(SUS)
        rel = self.write_record(
            f"questionnaires/{step.interface}_sus.json",
            {**self._envelope(step.id), "interface": step.interface, **response.to_record()},
        )
        self.complete_step(step.id, file=rel)
        return rel

    def submit_final(self, response: FinalResponse) -> str:
        step = self._expect(FINAL)
        rel = self.write_record(
            "questionnaires/final.json", {**self._envelope(step.id), **response.to_record()}
        )
        self.complete_step(step.id, file=rel)
        return rel

    def begin_run(self, extra_meta: Mapping[str, Any] | None = None) -> RunSlot:
        """A new, never-used run folder for the next step (which must be a run step). The
        identity fields (participant, run id, step, interface, recorded...) always come from the
        protocol; ``extra_meta`` adds the rest (course, seed, configuration, device models)."""
        step = self.next_step()
        if step is None or not step.is_run:
            raise RecordError(
                f"{self.id}: the next step is {getattr(step, 'id', None)!r}, not a run"
            )
        stem = f"{_compact_utc()}_{step.id.replace('.', '_')}"
        path = new_unique_dir(self.folder / "runs", stem)
        run_id = path.name
        meta = {
            **dict(extra_meta or {}),
            "participant": self.id,
            "run_id": run_id,
            "step": step.id,
            "kind": step.kind,
            "interface": step.interface,
            "block": step.block,
            "course_id": step.course,
            "recorded": step.recorded,
            "run_number": step.run,
            "synthetic": self.synthetic,
            "software": software_info(),
        }
        self.record_attempt(step.id, run_id=run_id, outcome="started")
        return RunSlot(step, run_id, path, meta)

    def _pending_run_meta(self, run_id: str) -> tuple[Step, dict[str, Any]]:
        step = self.next_step()
        if step is None or not step.is_run:
            raise RecordError(f"{self.id}: no run step is pending")
        meta = read_meta(self.folder / "runs" / run_id)
        if meta.get("step") != step.id:
            raise RecordError(f"{run_id} belongs to step {meta.get('step')!r}, not {step.id!r}")
        return step, meta

    def finish_run(self, run_id: str) -> bool:
        """Read the run's outcome from its ``meta.json``; complete the step if the run is valid
        (:mod:`study.validity`), otherwise record the invalid attempt with its reason (the step
        is then repeated, or the run kept with :meth:`keep_run`). Returns whether the step was
        completed."""
        step, meta = self._pending_run_meta(run_id)
        v = meta_validity(meta)
        if v.valid:
            self.complete_step(step.id, run_id=run_id, outcome=v.outcome)
            return True
        self.record_attempt(step.id, run_id=run_id, outcome=v.outcome, valid=False, reason=v.reason)
        log.warning("%s: %s is not valid (%s)", self.id, run_id, v.reason)
        return False

    def keep_run(self, run_id: str, reason: str) -> None:
        """Complete the pending run step with an invalid run, kept as recorded for ``reason``
        (the experimenter's; required). The analysis uses it and the report lists it."""
        reason = reason.strip()
        if not reason:
            raise RecordError("keeping an invalid run as recorded needs the experimenter's reason")
        step, meta = self._pending_run_meta(run_id)
        v = meta_validity(meta)
        if v.valid:
            raise RecordError(f"{run_id} is valid; it completes {step.id} by itself")
        if not any(
            a.get("run_id") == run_id and a.get("valid") is False for a in self.attempts_of(step.id)
        ):
            self.record_attempt(
                step.id, run_id=run_id, outcome=v.outcome, valid=False, reason=v.reason
            )
        self.complete_step(
            step.id,
            run_id=run_id,
            outcome=v.outcome,
            kept_invalid=True,
            invalid_reason=v.reason,
            keep_reason=reason,
        )
        log.warning("%s: %s kept as recorded although %s (%s)", self.id, run_id, v.reason, reason)

    def redo_step(self, step_id: str, reason: str) -> None:
        """Do a completed step again (the experimenter's ``reason`` is required). Its completion
        entry is kept, marked superseded, and the step becomes the next one; its earlier file or
        run folder stays where it is. Steps completed after it stay completed."""
        reason = reason.strip()
        if not reason:
            raise RecordError("a redo needs the experimenter's reason")
        step = self.protocol.step(step_id)
        if step.kind == CONSENT:
            raise RecordError("consent is not redone; register the person under a new id instead")
        entry = self.step_record(step_id)
        if entry is None:
            raise RecordError(f"{self.id}: {step_id} is not completed; there is nothing to redo")
        entry["superseded"] = {"at": utc_now(), "reason": reason}
        self.session["attempts"].append(
            {
                "step": step_id,
                "at": utc_now(),
                "outcome": "redo",
                "reason": reason,
                "superseded": {k: entry[k] for k in ("run_id", "file") if k in entry},
            }
        )
        self._save()
        log.info("%s: %s is to be redone (%s)", self.id, step_id, reason)

    def redoable_steps(self) -> list[Step]:
        """The completed steps that :meth:`redo_step` accepts, in protocol order."""
        done = set(self.completed_steps)
        return [s for s in self.protocol.steps if s.id in done and s.kind != CONSENT]

    def recover(self) -> list[str]:
        """After a crash: run attempts that were started but never finished (the logger's
        ``meta.json`` still says ``running``) are recorded as interrupted. Their folders are kept
        as they are. Returns their run ids."""
        finished = {
            a.get("run_id")
            for a in self.session["attempts"]
            if a.get("run_id") and a.get("outcome") != "started"
        }
        finished |= {s.get("run_id") for s in self.session["steps_completed"]}
        lost = []
        for a in list(self.session["attempts"]):
            rid = a.get("run_id")
            if a.get("outcome") != "started" or rid in finished:
                continue
            run_dir = self.folder / "runs" / rid
            try:
                outcome = read_meta(run_dir).get("outcome")
            except SwarmStudyError:
                outcome = RunOutcome.RUNNING
            if outcome == RunOutcome.RUNNING:
                lost.append(rid)
        for rid in lost:
            step = next(a["step"] for a in self.session["attempts"] if a.get("run_id") == rid)
            self.session["attempts"].append(
                {"step": step, "at": utc_now(), "run_id": rid, "outcome": RunOutcome.INTERRUPTED}
            )
            finished.add(rid)
        if lost:
            self._save()
            log.warning("%s: runs interrupted by a crash: %s", self.id, ", ".join(lost))
        return lost

    # ---- reading back ----------------------------------------------------------------------
    def run_dirs(self) -> list[Path]:
        runs = self.folder / "runs"
        if not runs.is_dir():
            return []
        return sorted(p for p in runs.iterdir() if p.is_dir())

    def completed_run(self, step_id: str) -> Path | None:
        rec = self.step_record(step_id)
        if rec is None or "run_id" not in rec:
            return None
        return self.folder / "runs" / rec["run_id"]

    def completed_file(self, step_id: str) -> dict[str, Any] | None:
        rec = self.step_record(step_id)
        if rec is None or "file" not in rec:
            return None
        return self.read_record(rec["file"])
