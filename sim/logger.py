"""Run logger: ``samples.csv``, ``events.csv`` and ``meta.json`` of one run (docs/design.md section 7).

Rows are appended as the run goes: every tick is written and flushed to the OS, and both files
are fsynced at least once a second of wall time, so a killed process loses at most the last
second. ``meta.json`` is written when the run opens (outcome ``running``) and replaced
atomically when it closes. Numbers are written with fixed precision so that the same run gives
the same bytes.

A write that fails (``OSError``: disk full, read-only, I/O error) raises :class:`LogWriteError`
naming the file and the reason, and the logger is dead from then on: it writes no further row,
and closing it records the outcome ``fault`` with the reason (``fault``) in ``meta.json`` when
that can still be written; when even that fails, the reason is logged and ``close`` raises. The
meta is refused before any file is created when it holds a value JSON cannot carry (NaN,
infinity: :func:`core.fsio.check_json`).
"""

from __future__ import annotations

import contextlib
import csv
import io
import logging
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from core.errors import LogError
from core.fsio import atomic_write_json, check_json
from core.kinds import COMMAND_COLUMNS, OUTCOMES, RunOutcome
from sim.csvfast import format_sample
from sim.events import EVENT_COLUMNS, Event

SAMPLE_HEAD = (
    "t",
    *COMMAND_COLUMNS,
    "heading",
    "focal",
    "cx",
    "cy",
    "cz",
)
FSYNC_INTERVAL_S = 1.0

log = logging.getLogger(__name__)


class LogWriteError(LogError):
    """The run's logs could not be written (a full or read-only disk, an I/O error).

    The logger that raised it is dead: it refuses every further row, and :meth:`RunLogger.close`
    records the run as ``fault`` with this reason in ``meta.json`` (``fault``) if that file can
    still be written."""


def sample_columns(n_agents: int, raw_columns: Sequence[str] = ()) -> list[str]:
    cols = list(SAMPLE_HEAD)
    for i in range(n_agents):
        cols += [f"x{i}", f"y{i}", f"z{i}", f"s{i}"]
    cols += [c if c.startswith("raw_") else f"raw_{c}" for c in raw_columns]
    return cols


def utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _fmt_float(v: float, digits: int) -> str:
    if v != v:  # NaN
        return ""
    return f"{round(v, digits) + 0.0:.{digits}f}"  # + 0.0 turns -0.0 into 0.0


class RunLogger:
    """Appends one run's logs to ``run_dir``. Use as a context manager or call :meth:`close`."""

    def __init__(
        self,
        run_dir: Path,
        n_agents: int,
        meta: dict[str, Any],
        raw_columns: Sequence[str] = (),
        clock: Any = time.monotonic,
    ) -> None:
        self.run_dir = Path(run_dir)
        self.n_agents = n_agents
        self.columns = sample_columns(n_agents, raw_columns)
        self.n_raw = len(raw_columns)
        self.meta: dict[str, Any] = {
            "schema": 1,
            "opened_at": utc_now(),
            "closed_at": None,
            "outcome": "running",
            "n_agents": n_agents,
            "sample_columns": len(self.columns),
            **meta,
        }
        check_json(self.meta, "meta.json")  # before any file exists
        self.run_dir.mkdir(parents=True, exist_ok=True)
        samples = self.run_dir / "samples.csv"
        events = self.run_dir / "events.csv"
        if samples.exists() or events.exists():
            raise LogError(f"{self.run_dir} already holds a run; logs are never overwritten")
        self._clock = clock
        # Decimals per column: t in ms, commands and positions to 0.1 mm, integers as such.
        decimals = [3, 4, 4, 4, 4, 4, 3, 0, 4, 4, 4] + [4, 4, 4, 0] * n_agents + [5] * self.n_raw
        self._decimals = np.array(decimals, dtype=np.int64)
        self._row = np.zeros(len(self.columns))
        self._no_raw = np.zeros(0)
        self._buf = np.empty(len(self.columns) * 24 + 1, dtype=np.uint8)
        self._ev_buf = io.StringIO()
        self._ev_writer = csv.writer(self._ev_buf, lineterminator="\n")
        self.notes: list[dict[str, Any]] = []
        self.rows = 0
        self.closed = False
        self.error: str | None = None  # why the logs could not be written (the logger is dead)
        try:
            self._samples = open(samples, "xb", buffering=0)  # noqa: SIM115
            self._samples_fd = self._samples.fileno()
            self._events = open(events, "x", encoding="utf-8", newline="")  # noqa: SIM115
            self._samples.write((",".join(self.columns) + "\n").encode("ascii"))
            self._events.write(",".join(EVENT_COLUMNS) + "\n")
            atomic_write_json(self.run_dir / "meta.json", self.meta)
            self._sync_all()
        except BaseException as exc:
            for f in (getattr(self, "_samples", None), getattr(self, "_events", None)):
                if f is not None:
                    with contextlib.suppress(OSError):
                        f.close()
            self.closed = True
            if isinstance(exc, OSError):
                raise LogWriteError(
                    f"{self.run_dir}: cannot create the run log: {_reason(exc)}"
                ) from exc
            raise

    # ------------------------------------------------------------------------------------------
    def _failed(self, name: str, exc: OSError) -> LogWriteError:
        """The logger is dead from now on; the error to raise (the first reason is kept)."""
        reason = f"cannot write {name} in {self.run_dir}: {_reason(exc)}"
        if self.error is None:
            self.error = reason
        return LogWriteError(reason)

    def _refuse_if_dead(self) -> None:
        if self.closed:
            raise LogError("the run log is closed")
        if self.error is not None:
            raise LogWriteError(self.error)

    def _sync_all(self) -> None:
        for name, f in (("samples.csv", self._samples), ("events.csv", self._events)):
            try:
                f.flush()
                os.fsync(f.fileno())
            except OSError as exc:
                raise self._failed(name, exc) from exc
        self._last_sync = self._clock()

    def _maybe_sync(self) -> None:
        if self._clock() - self._last_sync >= FSYNC_INTERVAL_S:
            self._sync_all()

    def write_sample(
        self,
        t: float,
        u: np.ndarray,
        heading: float,
        focal: int,
        centroid: np.ndarray,
        pos: np.ndarray,
        status: np.ndarray,
        raw: Sequence[float] = (),
    ) -> None:
        """Append one tick. ``u`` is the command delivered to the swarm."""
        self._refuse_if_dead()
        if len(raw) != self.n_raw:
            raise LogError(f"expected {self.n_raw} raw values, got {len(raw)}")
        raw_arr = np.asarray(raw, dtype=np.float64) if self.n_raw else self._no_raw
        n = format_sample(
            self._row, t, u, heading, focal, centroid, pos, status, raw_arr, self._decimals,
            self._buf,
        )  # fmt: skip
        # One write(2) per tick straight to the file: the row is with the OS at once.
        data = self._buf[:n].tobytes()
        try:
            done = os.write(self._samples_fd, data)
            while done < len(data):  # a short write (rare on regular files): write the rest
                done += os.write(self._samples_fd, data[done:])
        except OSError as exc:
            raise self._failed("samples.csv", exc) from exc
        self.rows += 1
        self._maybe_sync()

    def write_events(self, events: Sequence[Event]) -> None:
        if not events:
            return
        self._refuse_if_dead()
        w = self._ev_writer
        for e in events:
            w.writerow(
                [
                    _fmt_float(e.t, 3),
                    e.event,
                    e.agent,
                    e.gate,
                    e.star,
                    *(_fmt_float(v, 4) if not math.isnan(v) else "" for v in (e.x, e.y, e.z)),
                ]
            )
            if e.detail:
                self.notes.append({"t": round(e.t, 3), "event": e.event, "detail": e.detail})
        text = self._ev_buf.getvalue()
        self._ev_buf.seek(0)
        self._ev_buf.truncate()
        try:
            self._events.write(text)
            self._events.flush()
        except OSError as exc:
            raise self._failed("events.csv", exc) from exc
        self._maybe_sync()

    def update_meta(self, **fields: Any) -> None:
        """Merge ``fields`` into ``meta.json`` (a dead logger only keeps them for :meth:`close`)."""
        check_json(fields, "meta.json")
        self.meta.update(fields)
        if self.error is not None:
            return
        try:
            atomic_write_json(self.run_dir / "meta.json", self.meta)
        except OSError as exc:
            raise self._failed("meta.json", exc) from exc

    def close(self, outcome: str, **fields: Any) -> None:
        """Fsync the logs and record the outcome in ``meta.json``. Idempotent.

        A logger that could not write (:attr:`error`) closes as ``fault`` with the reason in
        ``fault``; the files are closed whatever happens. Raises :class:`LogWriteError` when
        ``meta.json`` cannot be written (the reason is logged too)."""
        if self.closed:
            return
        if outcome not in OUTCOMES:
            raise LogError(f"unknown outcome {outcome!r}")
        if self.error is None:
            with contextlib.suppress(LogWriteError):  # recorded in self.error
                self._sync_all()
        for f in (self._samples, self._events):
            with contextlib.suppress(OSError):  # a failed last flush: self.error says why
                f.close()
        self.closed = True
        self.meta.update(fields)
        if self.error is not None:
            outcome = RunOutcome.FAULT
            self.meta["fault"] = self.error
        self.meta.update(outcome=outcome, closed_at=utc_now(), samples=self.rows, notes=self.notes)
        try:
            atomic_write_json(self.run_dir / "meta.json", self.meta)
        except OSError as exc:
            why = f"cannot write meta.json in {self.run_dir}: {_reason(exc)}"
            log.error("%s; the run's outcome %r is not recorded (%s)", why, outcome, self.error)
            if self.error is None:
                self.error = why
            raise LogWriteError(why) from exc

    def __enter__(self) -> RunLogger:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if not self.closed:
            self.close("interrupted" if exc_type else "finished")


def _reason(exc: OSError) -> str:
    """``No space left on device (errno 28)``: the OS's words, without the path repeated."""
    if exc.strerror:
        return f"{exc.strerror} (errno {exc.errno})" if exc.errno else exc.strerror
    return str(exc) or type(exc).__name__


@dataclass(frozen=True)
class RunMetaShape:
    """The keys of ``meta.json`` its readers rely on, with their types (checked strictly by
    :mod:`core.schema` when a run is read back; the record stays a dict, and its other keys,
    what a console or synthetic run adds, are its readers': ``course`` is an id or, in a
    test's or an older run's file, the course's summary table)."""

    __schema_open__: ClassVar[bool] = True
    schema: int | None = None
    outcome: str | None = None
    interface: str | None = None
    kind: str | None = None
    step: str | None = None
    abort_reason: str | None = None
    run_id: str | None = None
    n_agents: int | None = None
    recorded: bool | None = None
    synthetic: bool | None = None
    summary: dict[str, Any] | None = None
    quality: dict[str, Any] | None = None


def read_meta(run_dir: Path) -> dict[str, Any]:
    """A run folder's ``meta.json``: an object whose known keys have their types (a byte-order
    mark is skipped, deep nesting refused); anything else is a LogError naming the file."""
    from core.config import from_table
    from core.document import DocumentError, parse_json
    from core.errors import ConfigError

    path = Path(run_dir) / "meta.json"
    try:
        raw = path.read_bytes()
    except FileNotFoundError as exc:
        raise LogError(f"{path}: missing; not a run folder") from exc
    except OSError as exc:
        raise LogError(f"{path}: cannot be read ({exc.strerror or exc})") from exc
    try:
        meta = parse_json(raw)
    except DocumentError as exc:
        raise LogError(f"{path}: {exc}") from exc
    if not isinstance(meta, dict):
        raise LogError(f"{path}: not a JSON object")
    try:
        from_table(RunMetaShape, meta)
    except ConfigError as exc:
        raise LogError(f"{path}: {exc}") from None
    return meta


def _complete_rows(samples: Path) -> tuple[int, float | None]:
    """The number of complete (newline-terminated) data rows of ``samples.csv`` and the ``t`` of
    the last one; a row cut short by a kill is not counted. Reads the file, never writes it."""
    rows = -1  # the header line is not a row
    last = b""
    tail = b""
    try:
        with open(samples, "rb") as f:
            while chunk := f.read(1 << 20):
                rows += chunk.count(b"\n")
                tail = (tail + chunk)[-(1 << 18) :]  # longer than any row
    except FileNotFoundError:
        return 0, None
    lines = tail.split(b"\n")[:-1]  # the piece after the last newline is incomplete
    if rows > 0 and lines:
        last = lines[-1]
    try:
        t = float(last.split(b",", 1)[0]) if last else None
    except ValueError:
        t = None
    return max(rows, 0), t if t is None or math.isfinite(t) else None


def mark_interrupted(run_dir: Path, at: str | None = None) -> dict[str, Any]:
    """Record in ``meta.json`` that a run a killed program left ``running`` was interrupted.

    The outcome becomes ``interrupted``; ``interrupted_at`` says when that was recorded (the
    recovery, ``at`` or now: the kill itself left no time), ``samples`` the complete rows found
    in ``samples.csv`` and ``last_t`` the ``t`` of the last of them (``None`` without one).
    ``closed_at`` stays ``None``: the logger never closed the run. Every other field is kept,
    the file is replaced atomically and the logs are only read. A meta whose outcome is not
    ``running`` is returned as it is, unwritten (so calling this twice changes nothing).
    Raises :class:`LogError` when ``meta.json`` is missing or unreadable."""
    run_dir = Path(run_dir)
    meta = read_meta(run_dir)
    if not isinstance(meta, dict):
        raise LogError(f"{run_dir / 'meta.json'}: not a JSON object")
    if meta.get("outcome") != RunOutcome.RUNNING:
        return meta
    rows, last_t = _complete_rows(run_dir / "samples.csv")
    meta.update(
        outcome=str(RunOutcome.INTERRUPTED),
        interrupted_at=at or utc_now(),
        samples=rows,
        last_t=last_t,
    )
    atomic_write_json(run_dir / "meta.json", meta)
    return meta
