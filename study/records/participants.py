"""Participant records: the results root, the ledger, sessions and everything written per
participant (docs/design.md section 7).

Layout under the results root (default ``participants/``)::

    ledger.csv                 append-only, one row per registration
    withdrawals.csv            append-only, one row per withdrawal
    bids-labels.json           the pseudonymous sub- label of each participant (study.export.bids)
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
* Every row of a CSV ledger is one line. A row torn by a writer killed mid-row never counts:
  readers skip it, and the next append first moves its bytes to ``<ledger>.torn`` (kept as
  they were), so a row cut inside a quoted field cannot swallow the row after it. A
  withdrawal is read back before it is reported; text that cannot be stored as UTF-8 or that
  holds control characters is refused naming the field.
* ``session.json`` is replaced atomically after every step; every other record is created once
  (``write_new_json``) and never overwritten: a repeated questionnaire or calibration gets a new
  file name, a repeated run a new run id. The session manifest (:mod:`study.records.manifest`,
  typed; :attr:`Participant.manifest`) says which file or run completed each step, so analysis
  uses exactly those. A lost one is rebuilt from the records (:mod:`study.records.rebuild`).
* A run completes its step only when it is valid (:mod:`study.records.validity`); an invalid one is
  recorded as an attempt and the step is repeated, unless the experimenter keeps it as recorded
  with a reason (:meth:`Participant.keep_run`). Any completed step but consent can be redone with
  a reason (:meth:`Participant.redo_step`): its completion entry stays in ``session.json``,
  marked ``superseded``, and the step's next completion is the one that counts.
* Every file written for a participant carries ``"synthetic": true/false``.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import io
import json
import logging
import os
import re
import secrets
import socket
import sys
import threading
import unicodedata
import weakref
from collections.abc import Iterator, Mapping
from dataclasses import astuple, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from core.errors import ConfigError, LogError, SwarmStudyError
from core.fsio import (
    NEW_FILE_MODE,
    fsync_dir,
    new_unique_dir,
    write_new_json,
)
from core.kinds import Interface, RunOutcome, other_interface
from sim.logger import mark_interrupted, utc_now
from sim.provenance import software_info
from study.records.files import RecordError, read_json
from study.records.manifest import (
    SCHEMA_VERSION,
    SESSION_NAME,
    Assignment,
    Attempt,
    AttemptStatus,
    Completion,
    SessionManifest,
    keep_original,
    known_outcome,
    read_manifest_file,
    write_manifest,
)
from study.records.protocol import (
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
from study.records.questionnaires import Demographics, FinalResponse, SUSResponse, TLXResponse
from study.records.rebuild import rebuild_manifest
from study.records.validity import checked_meta_validity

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
LOCK_NAME = ".writer.lock"
WITHDRAWALS_NAME = "withdrawals.csv"  # appended beside the ledger; the ledger itself never changes
WITHDRAWAL_COLUMNS = ("participant", "withdrawn_at", "reason", "experimenter")
_ID_RE = re.compile(r"P[0-9]{1,6}")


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
    fd = os.open(path, os.O_RDWR | os.O_CREAT, NEW_FILE_MODE)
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


# ---- the single writer per participant -----------------------------------------------------
# The OS lock sits on one byte far past the holder's JSON, so that on Windows (where a locked
# range cannot be read by others) the holder can still be named; on POSIX flock locks the file.
_WIN_LOCK_OFFSET = 1 << 20


def _try_os_lock(fd: int) -> bool:
    """Take the OS lock on ``fd`` without waiting; False when another open file holds it."""
    if sys.platform == "win32":
        import msvcrt

        os.lseek(fd, _WIN_LOCK_OFFSET, os.SEEK_SET)
        try:
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
        except OSError:
            return False
        return True
    import fcntl

    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


def _os_unlock(fd: int) -> None:
    if sys.platform == "win32":
        import msvcrt

        os.lseek(fd, _WIN_LOCK_OFFSET, os.SEEK_SET)
        msvcrt.locking(fd, msvcrt.LK_UNLCK, 1)
    else:
        import fcntl

        fcntl.flock(fd, fcntl.LOCK_UN)


def _describe_holder(text: str) -> str:
    """'host H, pid N, since T' from a lock file's JSON (or what the file holds instead)."""
    try:
        h = json.loads(text)
    except ValueError:
        h = None
    if not isinstance(h, dict):
        return (
            "an unknown holder (the lock file has no holder yet)"
            if not text.strip()
            else (f"an unknown holder (the lock file holds {text[:80]!r})")
        )
    return f"host {h.get('host', '?')}, pid {h.get('pid', '?')}, since {h.get('since', '?')}"


class _WriterLock:
    """The OS lock on one participant's lock file, held by this process. Participants opened
    twice in one process share it (counted); the last release unlocks. A forked child never
    inherits it (see ``_forget_locks_in_child``)."""

    def __init__(self, key: str, path: Path, fd: int) -> None:
        self.key = key
        self.path = path
        self.fd = fd
        self.owner = os.getpid()
        self.refs = 1

    @property
    def held(self) -> bool:
        return self.owner == os.getpid() and self.fd >= 0


_HELD: dict[str, _WriterLock] = {}
_HELD_GUARD = threading.Lock()


def _acquire_writer_lock(folder: Path, pid: str) -> _WriterLock:
    """Take ``folder``'s writer lock for this process or raise RecordError naming the holder."""
    path = folder / LOCK_NAME
    key = os.path.realpath(path)
    with _HELD_GUARD:
        lk = _HELD.get(key)
        if lk is not None and lk.held:
            lk.refs += 1
            return lk
        fd = os.open(path, os.O_RDWR | os.O_CREAT, NEW_FILE_MODE)
        try:
            if not _try_os_lock(fd):
                holder = _describe_holder(_read_lock_text(path))
                raise RecordError(
                    f"{pid} is open for writing by another process ({holder}); close it there "
                    f"first (lock {path})"
                )
            old = _read_lock_text(path)
            if old.strip():
                # A clean release empties the file: a holder named here died holding it.
                log.warning(
                    "%s: stale writer lock of %s (its holder is gone); taken over",
                    path,
                    _describe_holder(old),
                )
            me = {"host": socket.gethostname(), "pid": os.getpid(), "since": utc_now()}
            data = (json.dumps(me) + "\n").encode("utf-8")
            os.ftruncate(fd, 0)
            os.lseek(fd, 0, os.SEEK_SET)
            os.write(fd, data)
            os.fsync(fd)
        except BaseException:
            os.close(fd)
            raise
        lk = _WriterLock(key, path, fd)
        _HELD[key] = lk
        return lk


def _read_lock_text(path: Path) -> str:
    try:
        return path.read_bytes().decode("utf-8", errors="replace")
    except OSError:
        return ""


def _release_writer_lock(lk: _WriterLock) -> None:
    with _HELD_GUARD:
        if not lk.held:
            return
        lk.refs -= 1
        if lk.refs > 0:
            return
        try:
            os.ftruncate(lk.fd, 0)  # empty: released cleanly, not stale
        except OSError as exc:
            log.warning("%s: could not empty the lock file (%s)", lk.path, exc)
        try:
            _os_unlock(lk.fd)
        finally:
            os.close(lk.fd)
            lk.fd = -1
            if _HELD.get(lk.key) is lk:
                del _HELD[lk.key]


def _forget_locks_in_child() -> None:
    # A forked child shares the parent's open lock files; closing its copies leaves the
    # parent's locks in place, and the child holds none (it must open for itself).
    global _HELD_GUARD
    _HELD_GUARD = threading.Lock()
    for lk in _HELD.values():
        with contextlib.suppress(OSError):
            os.close(lk.fd)
        lk.fd = -1
    _HELD.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_locks_in_child)


@dataclass(frozen=True)
class LedgerEntry:
    participant: str
    registered_at: str
    starting_interface: str
    assignment: str  # "random" (the first participant) or "alternate"
    seed: int | None
    synthetic: bool


@dataclass(frozen=True)
class Withdrawal:
    """A participant who left the study (or was excluded): kept, never deleted, and left out of
    the analysis and of the counterbalancing."""

    participant: str
    withdrawn_at: str
    reason: str
    experimenter: str = ""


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
        and method in ("random", "alternate", "balance")
        and (seed.isdigit() if method == "random" else seed == "")
        and synth in ("true", "false")
        and at.endswith("Z")
    )


TORN_SUFFIX = ".torn"  # beside a CSV ledger: the torn tails set aside before an append


def _set_aside_torn_tail(f: Any, path: Path) -> None:
    """Move a torn tail of the CSV ledger open as ``f`` (``r+b``) out of its way.

    Every row the ledgers are written with is one line (no field holds a line break), so the
    bytes after the last newline are a row whose writer was killed mid-write. Ending them with
    a newline would not do: a cut inside a quoted field (``P02,...Z,"felt sick, ``) leaves the
    quote open, and the reader would take the next row into that field. So the tail is first
    appended, byte for byte and durably, to ``<name>.torn`` beside the ledger (nothing is
    lost), and only then cut from the ledger, which again ends with a whole row."""
    f.seek(0, os.SEEK_END)
    size = f.tell()
    if size == 0:
        return
    f.seek(max(0, size - 65536))
    chunk = f.read()
    cut = chunk.rfind(b"\n")
    if cut == len(chunk) - 1:
        return
    if cut < 0 and size > len(chunk):
        raise RecordError(f"{path}: the last 64 KiB hold no line break; not a ledger")
    start = size - len(chunk) + cut + 1
    tail = chunk[cut + 1 :]
    aside = path.with_name(path.name + TORN_SUFFIX)
    with open(aside, "ab") as g:
        g.write(tail + b"\n")
        g.flush()
        os.fsync(g.fileno())
    fsync_dir(path.parent)
    f.truncate(start)
    f.flush()
    os.fsync(f.fileno())
    log.warning(
        "%s: set aside a torn last row (%d bytes, kept in %s) before appending",
        path,
        len(tail),
        aside.name,
    )


def _append_csv_row(path: Path, header: tuple[str, ...], row: list[Any]) -> None:
    """Append one row (and the header to a new file), durably. A torn last row left by a
    killed writer is set aside first (:func:`_set_aside_torn_tail`), so the new row stays a row
    of its own. Call it under the root's ledger lock (one writer at a time)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(row)
    data = buf.getvalue().encode("utf-8")
    created = not path.exists()
    # Not "a+b": a file opened for appending cannot be cut on every system.
    fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_BINARY", 0), NEW_FILE_MODE)
    with os.fdopen(fd, "r+b") as f:
        _set_aside_torn_tail(f, path)
        f.seek(0, os.SEEK_END)
        if f.tell() == 0:
            hb = io.StringIO()
            csv.writer(hb, lineterminator="\n").writerow(header)
            data = hb.getvalue().encode("utf-8") + data
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    if created:
        fsync_dir(path.parent)


def _check_text(where: str, value: Any, *, one_line: bool) -> str:
    """``value`` as text that can be stored as UTF-8 in a CSV ledger; RecordError naming
    ``where`` when it cannot. A byte that was not UTF-8 (a command line's argument is decoded
    with surrogate escapes) is refused, not written as something else. ``one_line``: tabs and
    line breaks become single spaces and the ends are stripped; without it any control
    character is refused (a name of ``"\\r"`` must not read back as an empty one)."""
    text = str(value)
    try:
        text.encode("utf-8")
    except UnicodeEncodeError as exc:
        bad = text[exc.start]
        raw = f"0x{ord(bad) - 0xDC00:02x}" if 0xDC80 <= ord(bad) <= 0xDCFF else f"{ord(bad):#x}"
        raise RecordError(
            f"{where}: not valid text (byte {raw} at character {exc.start + 1} is not UTF-8); "
            "retype it"
        ) from None
    if one_line:
        text = " ".join(text.split())
    for ch in text:
        if unicodedata.category(ch) == "Cc":
            raise RecordError(f"{where}: holds the control character U+{ord(ch):04X}; not recorded")
    return text


def _read_csv_ledger(path: Path) -> list[list[str]]:
    """The rows of a CSV ledger (``[]`` when it does not exist), row ``i`` from line ``i + 1``.

    Each line is parsed on its own: every row is written as one line, so a row torn inside a
    quoted field (``P02,...Z,"felt sick, ``) is one short row and cannot take the rows after
    it into its open quote. A torn last line (no newline yet) is left out with a warning."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return []
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise RecordError(f"{path}: not UTF-8 text (offset {exc.start})") from exc
    lines = text.split("\n")
    if lines[-1]:
        log.warning("%s: ignoring an incomplete last row %r", path, lines[-1])
    return [next(csv.reader([line]), []) for line in lines[:-1]]


class ResultsRoot:
    """The folder that holds the ledger and one folder per participant."""

    def __init__(self, root: Path | str = DEFAULT_ROOT) -> None:
        self.root = Path(root)

    @property
    def ledger_path(self) -> Path:
        return self.root / LEDGER_NAME

    def __repr__(self) -> str:
        return f"ResultsRoot({str(self.root)!r})"

    @contextlib.contextmanager
    def locked(self) -> Iterator[None]:
        """The root's writer lock (across processes): hold it to change a file the whole root
        shares (the ledgers, the export labels), one writer at a time."""
        with _exclusive_lock(self.root / ".ledger.lock"):
            yield

    # ---- ledger ---------------------------------------------------------------------------
    def ledger(self) -> list[LedgerEntry]:
        """The ledger's rows in order. A torn last row (a writer killed mid-line) is skipped with
        a warning; any other malformed row raises RecordError."""
        path = self.ledger_path
        rows = _read_csv_ledger(path)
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
        """The ledger's participants in order (a duplicated row's id once)."""
        return list(dict.fromkeys(e.participant for e in self.ledger()))

    def ledger_problems(self, entries: list[LedgerEntry] | None = None) -> dict[str, str]:
        """What is wrong with each participant's ledger rows ({} when nothing is): an id
        registered twice cannot say which registration counts."""
        entries = self.ledger() if entries is None else entries
        count: dict[str, int] = {}
        for e in entries:
            count[e.participant] = count.get(e.participant, 0) + 1
        return {
            pid: f"{self.ledger_path}: {pid} has {n} rows (registered at "
            + ", ".join(e.registered_at for e in entries if e.participant == pid)
            + "); which registration counts is unknown, fix the ledger by hand"
            for pid, n in count.items()
            if n > 1
        }

    def next_assignment(self, seed: int | None = None) -> tuple[str, str, int | None]:
        """(starting interface, method, seed) for the next registration.

        The first participant's order is drawn at random; after that the orders alternate. A
        withdrawn participant does not count: the next registration takes the order that is
        short among the participants who stay (``"balance"``), so one dropout does not shift
        the alternation for everyone after it and the two sequences stay balanced."""
        entries = self.ledger()
        gone = set(self.withdrawals())
        staying = [e for e in entries if e.participant not in gone]
        if staying:
            counts = {i: 0 for i in INTERFACES}
            for e in staying:
                counts[e.starting_interface] += 1
            alternate = other_interface(staying[-1].starting_interface)
            short = min(INTERFACES, key=lambda i: (counts[i], i != alternate))
            plain = other_interface(entries[-1].starting_interface)
            return short, "alternate" if short == plain else "balance", None
        if entries:  # every participant so far withdrew: start the sequence again, alternating
            return other_interface(entries[-1].starting_interface), "balance", None
        if seed is None:
            seed = secrets.randbits(32)
        first = INTERFACES[int(np.random.default_rng(seed).integers(0, 2))]
        return first, "random", int(seed)

    def _append_ledger(self, entry: LedgerEntry) -> None:
        row = [
            entry.participant,
            entry.registered_at,
            entry.starting_interface,
            entry.assignment,
            "" if entry.seed is None else entry.seed,
            "true" if entry.synthetic else "false",
        ]
        _append_csv_row(self.ledger_path, LEDGER_COLUMNS, row)

    # ---- withdrawals ----------------------------------------------------------------------
    @property
    def withdrawals_path(self) -> Path:
        return self.root / WITHDRAWALS_NAME

    def withdrawals(self) -> dict[str, Withdrawal]:
        """The withdrawn participants (the first withdrawal of each counts)."""
        path = self.withdrawals_path
        rows = _read_csv_ledger(path)
        if not rows:
            return {}
        if tuple(rows[0]) != WITHDRAWAL_COLUMNS:
            raise RecordError(f"{path}: unexpected header {rows[0]!r}")
        out: dict[str, Withdrawal] = {}
        for n, row in enumerate(rows[1:], start=2):
            if len(row) > len(WITHDRAWAL_COLUMNS):
                raise RecordError(f"{path}: line {n} has {len(row)} fields, expected 4")
            if len(row) < len(WITHDRAWAL_COLUMNS) or not row[1].endswith("Z"):
                # Only appends happen: a short row is a withdrawal whose writer died mid-row.
                log.warning("%s: line %d is an incomplete withdrawal %r; ignored", path, n, row)
                continue
            try:
                validate_participant_id(row[0])
            except RecordError as exc:
                raise RecordError(f"{path}: line {n}: {exc}") from exc
            out.setdefault(row[0], Withdrawal(*row))
        return out

    def withdraw(self, pid: str, reason: str, experimenter: str = "") -> Withdrawal:
        """Record that ``pid`` withdrew (or was excluded) and why. Nothing is deleted: the
        participant's folder stays as it is, and resuming it is refused. The withdrawal is
        read back from ``withdrawals.csv`` before it is reported as recorded."""
        validate_participant_id(pid)
        where = f"{self.withdrawals_path}: {pid}"
        reason = _check_text(f"{where}: reason", reason, one_line=True)
        if not reason:
            raise RecordError(f"{pid}: a withdrawal needs a reason")
        experimenter = _check_text(f"{where}: experimenter", experimenter, one_line=False)
        if not self.ledger_path.exists():
            raise RecordError(f"{self.ledger_path}: missing; {self.root} is not a results root")
        with _exclusive_lock(self.root / ".ledger.lock"):
            if pid not in self.participant_ids():
                raise RecordError(f"{pid} is not registered in {self.ledger_path}")
            done = self.withdrawals().get(pid)
            if done is not None:
                raise RecordError(f"{pid} withdrew already ({done.withdrawn_at}: {done.reason})")
            entry = Withdrawal(pid, utc_now(), reason, experimenter)
            _append_csv_row(self.withdrawals_path, WITHDRAWAL_COLUMNS, list(astuple(entry)))
            back = self.withdrawals().get(pid)
        if back != entry:
            raise RecordError(
                f"{where}: the withdrawal does not read back as written (read {back!r}); "
                "check the file by hand"
            )
        log.info("withdrew %s: %s", pid, reason)
        return entry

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
            lock = _acquire_writer_lock(folder, pid)
            manifest = dataclasses.replace(
                _ledger_manifest(entry, settings),
                software=software_info(),
                experimenter=experimenter,
                config=dict(config or {}),
            )
            try:
                write_manifest(folder / SESSION_NAME, manifest, new=True)
                fsync_dir(self.root)
            except BaseException:
                _release_writer_lock(lock)
                raise
        log.info("registered %s starting with %s (%s)", pid, start, method)
        return Participant(self, pid, manifest, lock=lock)

    def open(
        self, pid: str, *, write: bool = True, check_records: bool | None = None
    ) -> Participant:
        """Open a registered participant to resume the session (``write=True``: takes the
        participant's writer lock, held until :meth:`Participant.close`; another process holding
        it is a RecordError naming it) or only to read it (``write=False``: no lock, and the
        participant refuses every write). A lost ``session.json`` is rebuilt from the records on
        disk (written back only when writing) or refused when they are inconsistent.

        ``check_records`` (default: when writing) also reads every file and run folder that
        completed a step (:meth:`Participant.check_records`), so that a resume refuses a bad
        record up front; the analysis reads records one by one and reports each bad one."""
        validate_participant_id(pid)
        entries = self.ledger()
        entry = next((e for e in entries if e.participant == pid), None)
        folder = self.root / pid
        path = folder / SESSION_NAME
        if entry is None:
            if path.exists():
                raise RecordError(f"{pid} has a folder but no ledger row in {self.ledger_path}")
            raise RecordError(f"{pid} is not registered in {self.root}")
        problem = self.ledger_problems(entries).get(pid)
        if problem is not None:
            raise RecordError(problem)
        if write:
            gone = self.withdrawals().get(pid)
            if gone is not None:
                raise RecordError(
                    f"{pid} withdrew ({gone.withdrawn_at}: {gone.reason}); the data are kept, "
                    "the session cannot be resumed"
                )
        lock = None
        if write:
            folder.mkdir(exist_ok=True)  # a registration interrupted before the folder
            lock = _acquire_writer_lock(folder, pid)
        p: Participant | None = None
        try:
            try:
                manifest, version = read_manifest_file(path, pid)
            except FileNotFoundError:
                manifest, version = self._rebuild(pid, entry), SCHEMA_VERSION
                if write:
                    write_manifest(path, manifest, new=True)
                    log.warning("%s: written (rebuilt)", path)
            p = Participant(self, pid, manifest, lock=lock, read_only=not write, schema=version)
            lock = None  # the participant holds it now
            p.check()
            if write if check_records is None else check_records:
                p.check_records()
            if p.condition_order[0] != entry.starting_interface:
                raise RecordError(
                    f"{pid}: session.json starts with {p.condition_order[0]}, the ledger with "
                    f"{entry.starting_interface}"
                )
        except BaseException:
            if p is not None:
                p.close()
            elif lock is not None:
                _release_writer_lock(lock)
            raise
        return p

    def resume(self, pid: str) -> Participant:
        """:meth:`open` for writing, then :meth:`Participant.recover` (the console's resume)."""
        p = self.open(pid)
        try:
            p.recover()
        except BaseException:
            p.close()
            raise
        return p

    def listing(self) -> list[ParticipantListing]:
        """Every participant of the ledger, in ledger order, opened read-only, each with the
        problem that keeps it from being opened (None when there is none): one bad participant
        is marked, never stops the others. A ledger that cannot be read at all raises."""
        entries = self.ledger()
        problems = self.ledger_problems(entries)
        gone = self.withdrawals()
        out: list[ParticipantListing] = []
        seen: set[str] = set()
        for e in entries:
            pid = e.participant
            if pid in seen:
                continue
            seen.add(pid)
            w = gone.get(pid)
            if pid in problems:
                out.append(ParticipantListing(pid, e, None, problems[pid], w))
                continue
            try:
                p = self.open(pid, write=False, check_records=True)
            except (SwarmStudyError, OSError) as exc:
                log.warning("%s: cannot be opened: %s", pid, exc)
                out.append(ParticipantListing(pid, e, None, str(exc), w))
            else:
                out.append(ParticipantListing(pid, e, p, None, w))
        return out

    def balance(self) -> dict[str, dict[str, int]]:
        """Per starting interface: how many participants registered with it, withdrew, stay,
        and completed the session among those who stay (the counterbalancing's state)."""
        gone = self.withdrawals()
        out = {
            i: {"registered": 0, "withdrawn": 0, "staying": 0, "completed": 0} for i in INTERFACES
        }
        for row in self.listing():
            counts = out[row.entry.starting_interface]
            counts["registered"] += 1
            if row.pid in gone:
                counts["withdrawn"] += 1
                continue
            counts["staying"] += 1
            if row.participant is not None and row.participant.done:
                counts["completed"] += 1
        return out

    def participants(self) -> list[Participant]:
        """Every participant of the ledger that can be opened, read-only, in ledger order (those
        that cannot are logged and left out; :meth:`listing` names their problems)."""
        return [e.participant for e in self.listing() if e.participant is not None]

    # ---- a lost session.json ----------------------------------------------------------------
    def _rebuild(self, pid: str, entry: LedgerEntry) -> SessionManifest:
        """The manifest of a participant whose ``session.json`` is gone, from the ledger row and
        the records on disk (:func:`study.records.rebuild.rebuild_manifest`)."""
        return rebuild_manifest(self.root / pid, _ledger_manifest(entry), utc_now())


def _ledger_manifest(
    entry: LedgerEntry, settings: ProtocolSettings | None = None
) -> SessionManifest:
    """The manifest a registration starts with, from its ledger row: no step done yet."""
    start = Interface(entry.starting_interface)
    return SessionManifest(
        participant=entry.participant,
        condition_order=(start, other_interface(start)),
        steps_completed=(),
        attempts=(),
        created_at=entry.registered_at,
        updated_at=entry.registered_at,
        synthetic=entry.synthetic,
        software=software_info(),
        experimenter="",
        # the ledger's method is one of the three (its rows are checked when read)
        assignment=Assignment(entry.assignment, entry.seed),  # type: ignore[arg-type]
        protocol=settings or ProtocolSettings(),
    )


@dataclass(frozen=True)
class ParticipantListing:
    """One row of :meth:`ResultsRoot.listing`: the participant opened read-only, or None with
    the problem that keeps it from being opened."""

    pid: str
    entry: LedgerEntry
    participant: Participant | None
    problem: str | None
    withdrawal: Withdrawal | None = None


def _close_interrupted(run_dir: Path, pid: str, rid: str, at: str) -> None:
    """Write the outcome ``interrupted`` into the ``meta.json`` of a run a crash left
    ``running`` (:func:`sim.logger.mark_interrupted`: atomically, every other field kept, the
    logs untouched), so the run folder says what ``session.json`` says. A meta that cannot be
    written is logged and left as it is: ``running`` still reads as interrupted everywhere."""
    try:
        mark_interrupted(run_dir, at=at)
    except (OSError, LogError) as exc:
        log.warning("%s: %s stays 'running' in its meta.json (%s)", pid, rid, exc)


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


class Participant:
    """One participant's folder and session. Drive a session with :meth:`next_step` and the
    ``submit_*`` / :meth:`begin_run` + :meth:`finish_run` methods; each completes its step and
    replaces ``session.json`` atomically."""

    def __init__(
        self,
        root: ResultsRoot,
        pid: str,
        manifest: SessionManifest,
        *,
        lock: _WriterLock | None = None,
        read_only: bool = False,
        schema: int = SCHEMA_VERSION,
    ) -> None:
        # A failure here leaves ``lock`` to the caller; from the end of __init__ on, the
        # participant releases it (close(), or when it is garbage-collected).
        path = root.root / pid / SESSION_NAME
        if manifest.participant != pid:
            raise RecordError(f"{path}: participant: is {manifest.participant!r}, not {pid}")
        self.results = root
        self.id = pid
        self.manifest = manifest
        self.protocol = Protocol(manifest.condition_order, manifest.protocol)
        self._schema = schema  # of the file read; an older one is kept when first replaced
        self.read_only = read_only
        self._lock = lock
        self._closed = False
        self._finalizer = weakref.finalize(self, _release_writer_lock, lock) if lock else None

    # ---- the writer lock -------------------------------------------------------------------
    def close(self) -> None:
        """Release the participant's writer lock (idempotent); later writes are refused."""
        self._closed = True
        if self._finalizer is not None:
            self._finalizer()

    def __enter__(self) -> Participant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _check_writable(self) -> None:
        if self.read_only:
            raise RecordError(f"{self.id} was opened read-only; open it for writing to change it")
        if self._closed:
            raise RecordError(f"{self.id} is closed; open it again to change it")
        if self._lock is not None and not self._lock.held:
            raise RecordError(f"{self.id}: this process does not hold its writer lock")

    def __repr__(self) -> str:
        return f"Participant({self.id!r}, next={getattr(self.next_step(), 'id', None)!r})"

    @property
    def folder(self) -> Path:
        return self.results.root / self.id

    @property
    def synthetic(self) -> bool:
        return self.manifest.synthetic

    @property
    def condition_order(self) -> list[str]:
        return [str(i) for i in self.manifest.condition_order]

    @property
    def completed_steps(self) -> list[str]:
        """The steps that count as done (a redone step's superseded completion does not)."""
        return self.manifest.completed_steps()

    def check(self) -> None:
        """The manifest is this participant's and consistent with the protocol."""
        path = self.folder / SESSION_NAME
        if self.manifest.participant != self.id:
            raise RecordError(
                f"{path}: participant: is {self.manifest.participant!r}, not {self.id}"
            )
        try:
            self.protocol.check_progress(self.completed_steps)
        except ProtocolError as exc:
            raise RecordError(f"{path}: {exc}") from exc

    def check_records(self) -> None:
        """Every file and run folder that completed a step is there and a readable JSON object
        of this participant (RecordError naming the first one that is not)."""
        for c in self.manifest.steps_completed:
            if not c.counts:
                continue
            if c.file:
                self.read_record(c.file)
            if c.run_id:
                meta = self.folder / "runs" / c.run_id / "meta.json"
                try:
                    read_json(meta)
                except FileNotFoundError as exc:
                    raise RecordError(
                        f"{meta}: missing, but {SESSION_NAME} says run {c.run_id} "
                        f"completed {c.step}"
                    ) from exc

    def reload(self) -> None:
        path = self.folder / SESSION_NAME
        try:
            manifest, schema = read_manifest_file(path, self.id)
        except FileNotFoundError as exc:
            raise RecordError(f"{path}: missing") from exc
        self.manifest, self._schema = manifest, schema
        self.protocol = Protocol(manifest.condition_order, manifest.protocol)
        self.check()

    def step_record(self, step_id: str) -> Completion | None:
        """The completion entry of ``step_id`` that counts (with the file or run that completed
        it); None while the step is not done."""
        return self.manifest.completion(step_id)

    def attempts_of(self, step_id: str) -> list[Attempt]:
        """Every attempt entry of ``step_id`` (runs started, invalid runs, redos), oldest first."""
        return self.manifest.attempts_of(step_id)

    def next_step(self) -> Step | None:
        """Where to resume: the first step not yet completed (None when the session is done)."""
        return self.protocol.next_step(self.completed_steps)

    @property
    def done(self) -> bool:
        return self.next_step() is None

    def _commit(self, manifest: SessionManifest) -> None:
        """Write ``manifest`` (atomically) and make it this participant's. A manifest read from
        an older schema is first kept as it was (:func:`study.records.manifest.keep_original`)."""
        self._check_writable()
        manifest = manifest.touched(utc_now())
        path = self.folder / SESSION_NAME
        if self._schema < SCHEMA_VERSION and path.exists():
            keep_original(path, self._schema)
        write_manifest(path, manifest)
        self.manifest, self._schema = manifest, SCHEMA_VERSION

    def complete_step(self, step_id: str, **detail: Any) -> None:
        """Mark ``step_id`` complete (``detail``: the :class:`Completion`'s fields, its file or
        run first); it must be the next step."""
        try:
            self.protocol.check_can_complete(self.completed_steps, step_id)
            completion = Completion(step_id, utc_now(), **detail)
        except ProtocolError as exc:
            raise RecordError(f"{self.id}: {exc}") from exc
        except ConfigError as exc:
            raise RecordError(f"{self.id}: {step_id}: {exc}") from exc
        self._commit(self.manifest.completing(completion))
        log.info("%s: completed %s", self.id, step_id)

    def record_attempt(self, step_id: str, status: AttemptStatus, **detail: Any) -> None:
        """Record an attempt at ``step_id`` (``detail``: the :class:`Attempt`'s other fields)."""
        try:
            attempt = Attempt(step_id, utc_now(), status, **detail)
        except ConfigError as exc:
            raise RecordError(f"{self.id}: {step_id}: {exc}") from exc
        self._commit(self.manifest.attempting(attempt))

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
        self._check_writable()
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
        try:
            data = read_json(target)
        except FileNotFoundError as exc:
            raise RecordError(f"{target}: missing, but {SESSION_NAME} names it") from exc
        if data.get("participant") not in (None, self.id):
            raise RecordError(f"{target}: belongs to {data.get('participant')!r}, not {self.id}")
        return data

    def _expect(self, kind: str, step_id: str | None = None) -> Step:
        self._check_writable()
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
            self.record_attempt(step.id, AttemptStatus.DECLINED, file=rel)
        return rel

    def submit_demographics(self, response: Demographics) -> str:
        step = self._expect(DEMOGRAPHICS)
        rel = self.write_record(
            "demographics.json", {**self._envelope(step.id), **response.to_record()}
        )
        self.complete_step(step.id, file=rel)
        return rel

    def submit_calibration(self, data: Mapping[str, Any]) -> str:
        """Store a calibration (the dict from devices.body.calibration) and complete the step."""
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
        self._check_writable()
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
        self.record_attempt(step.id, AttemptStatus.STARTED, run_id=run_id)
        return RunSlot(step, run_id, path, meta)

    def _pending_run_meta(self, run_id: str) -> tuple[Step, dict[str, Any]]:
        step = self.next_step()
        if step is None or not step.is_run:
            raise RecordError(f"{self.id}: no run step is pending")
        try:
            meta = read_json(self.folder / "runs" / run_id / "meta.json")
        except FileNotFoundError as exc:
            raise RecordError(f"{run_id}: no meta.json; not a run folder") from exc
        if meta.get("step") != step.id:
            raise RecordError(f"{run_id} belongs to step {meta.get('step')!r}, not {step.id!r}")
        return step, meta

    def finish_run(self, run_id: str) -> bool:
        """Read the run's outcome from its ``meta.json``; complete the step if the run is valid
        (:mod:`study.records.validity`), otherwise record the invalid attempt with its reason (the step
        is then repeated, or the run kept with :meth:`keep_run`). Returns whether the step was
        completed."""
        step, meta = self._pending_run_meta(run_id)
        v = checked_meta_validity(self.folder / "runs" / run_id / "meta.json", meta)
        if v.valid:
            self.complete_step(step.id, run_id=run_id, outcome=known_outcome(v.outcome))
            return True
        self._record_invalid(step.id, run_id, v.outcome, v.reason)
        log.warning("%s: %s is not valid (%s)", self.id, run_id, v.reason)
        return False

    def _record_invalid(self, step_id: str, run_id: str, outcome: str, reason: str) -> None:
        self.record_attempt(
            step_id,
            AttemptStatus.INVALID,
            run_id=run_id,
            outcome=known_outcome(outcome),
            reason=reason,
        )

    def keep_run(self, run_id: str, reason: str) -> None:
        """Complete the pending run step with an invalid run, kept as recorded for ``reason``
        (the experimenter's; required). The analysis uses it and the report lists it."""
        reason = reason.strip()
        if not reason:
            raise RecordError("keeping an invalid run as recorded needs the experimenter's reason")
        step, meta = self._pending_run_meta(run_id)
        v = checked_meta_validity(self.folder / "runs" / run_id / "meta.json", meta)
        if v.valid:
            raise RecordError(f"{run_id} is valid; it completes {step.id} by itself")
        if not any(
            a.run_id == run_id and a.status is AttemptStatus.INVALID
            for a in self.attempts_of(step.id)
        ):
            self._record_invalid(step.id, run_id, v.outcome, v.reason)
        self.complete_step(
            step.id,
            run_id=run_id,
            outcome=known_outcome(v.outcome),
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
        if self.step_record(step_id) is None:
            raise RecordError(f"{self.id}: {step_id} is not completed; there is nothing to redo")
        self._commit(self.manifest.redoing(step_id, utc_now(), reason))
        log.info("%s: %s is to be redone (%s)", self.id, step_id, reason)

    def redoable_steps(self) -> list[Step]:
        """The completed steps that :meth:`redo_step` accepts, in protocol order."""
        done = set(self.completed_steps)
        return [s for s in self.protocol.steps if s.id in done and s.kind != CONSENT]

    def recover(self) -> list[str]:
        """After a crash, credit every run attempt that was started but never finished from its
        own ``meta.json``: a run whose log still says ``running`` (or has no readable meta) is
        recorded as interrupted; a closed one goes through the validity rule as
        :meth:`finish_run` does, so a valid run completes its pending step whatever the moment
        of the crash, and an invalid one is recorded as an invalid attempt. An interrupted run's
        ``meta.json`` then says ``interrupted`` too (:func:`sim.logger.mark_interrupted`: with
        ``interrupted_at``, the complete ``samples`` and ``last_t``, every other field kept);
        its logs and every other file are kept as they are. Returns the interrupted run ids."""
        self._check_writable()
        m = self.manifest
        lost: list[str] = []
        for started in _unfinished_runs(m):
            m, interrupted = self._recover_run(m, started)
            if interrupted:
                lost.append(started.run_id)
        if m is not self.manifest:
            self._commit(m)
        if lost:
            log.warning("%s: runs interrupted by a crash: %s", self.id, ", ".join(lost))
        return lost

    def _recover_run(self, m: SessionManifest, started: Attempt) -> tuple[SessionManifest, bool]:
        """``m`` with the end of the run ``started`` began (:meth:`recover`), and whether the
        run was interrupted."""
        rid, step_id, at = started.run_id, started.step, utc_now()
        meta_path = self.folder / "runs" / rid / "meta.json"
        meta: dict[str, Any] | None
        try:
            meta = read_json(meta_path)
            v = checked_meta_validity(meta_path, meta)
        except (FileNotFoundError, RecordError) as exc:
            log.warning("%s: %s has no readable meta.json (%s)", self.id, rid, exc)
            meta = None
        if meta is None or meta.get("outcome") == RunOutcome.RUNNING:
            if meta is not None:
                _close_interrupted(meta_path.parent, self.id, rid, at)
            lost = Attempt(
                step_id, at, AttemptStatus.INTERRUPTED, run_id=rid, outcome=RunOutcome.INTERRUPTED
            )
            return m.attempting(lost), True
        nxt = self.protocol.next_step(m.completed_steps())
        outcome = known_outcome(v.outcome)
        if meta.get("step") != step_id:
            reason = f"its meta.json names step {meta.get('step')!r}, not {step_id!r}"
            log.warning("%s: %s not credited: %s", self.id, rid, reason)
        elif v.valid and nxt is not None and nxt.id == step_id:
            log.warning(
                "%s: %s ended %s before a crash; credited to %s", self.id, rid, v.outcome, step_id
            )
            done = Completion(step_id, at, run_id=rid, outcome=outcome, recovered=True)
            return m.completing(done), False
        else:
            reason = v.reason or f"{step_id} is not the pending step"
            log.warning("%s: %s ended %s before a crash (%s)", self.id, rid, v.outcome, reason)
        invalid = Attempt(
            step_id,
            at,
            AttemptStatus.INVALID,
            run_id=rid,
            outcome=outcome,
            reason=reason,
            recovered=True,
        )
        return m.attempting(invalid), False

    # ---- reading back ----------------------------------------------------------------------
    def run_dirs(self) -> list[Path]:
        runs = self.folder / "runs"
        if not runs.is_dir():
            return []
        return sorted(p for p in runs.iterdir() if p.is_dir())

    def completed_run(self, step_id: str) -> Path | None:
        rec = self.step_record(step_id)
        if rec is None or not rec.run_id:
            return None
        return self.folder / "runs" / rec.run_id

    def completed_file(self, step_id: str) -> dict[str, Any] | None:
        rec = self.step_record(step_id)
        if rec is None or not rec.file:
            return None
        return self.read_record(rec.file)


def _unfinished_runs(m: SessionManifest) -> list[Attempt]:
    """The ``started`` attempts whose run has no later entry (no end, no completion), once each."""
    ended = {a.run_id for a in m.attempts if a.run_id and a.status is not AttemptStatus.STARTED}
    ended |= {c.run_id for c in m.steps_completed if c.run_id}
    out: list[Attempt] = []
    for a in m.attempts:
        if a.status is AttemptStatus.STARTED and a.run_id not in ended:
            ended.add(a.run_id)
            out.append(a)
    return out
