"""Reading a run folder: the other half of :mod:`sim.logger` (docs/design.md section 7).

One reader for every consumer of a recorded run (``swarm-study render``, the console's replay,
the per-run metrics and the study report), so they agree on what a run folder holds and on what
is wrong with a broken one. :func:`read_run` returns a frozen :class:`RunFolder`: ``meta.json``
as a mapping, ``samples.csv`` and ``events.csv`` as DataFrames, and the course the run was flown
on through :meth:`RunFolder.course` (the one rule of :func:`sim.course.find_run_course`).

What is wrong is a :class:`~core.errors.LogError` naming the file and the problem: a missing
file, a file that is empty or cannot be parsed, a missing column, a sample log with no rows. A
writer killed mid-line (a crash of the program, a power cut) leaves a torn last line in
``samples.csv`` or ``events.csv``: that one line is dropped with a warning naming the file, and
:attr:`RunFolder.torn` says which files had one (the rows before it were flushed tick by tick
and are whole), so a crashed run can still be replayed and measured.

The participant's display's frame log (``frames.csv`` and ``input_latency.csv``, written by
the display's side: :mod:`sim.framelog`) is read by :func:`read_frame_log` (or
:meth:`RunFolder.frame_log`), with the same rules; a run shown by no display has none.

The sample log is parsed by pandas' C reader (every column as float64; an empty cell is NaN),
which reads a 10-minute, 15-agent run (60 000 rows, 71 columns) in well under a second; the
numba formatter of :mod:`sim.csvfast` is the write side only.
"""

from __future__ import annotations

import io
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import pandas as pd

from core.errors import LogError
from core.kinds import COMMAND_COLUMNS
from sim.course import Course, find_run_course
from sim.events import EVENT_COLUMNS
from sim.framelog import FRAME_COLUMNS, FRAMES_NAME, LATENCY_COLUMNS, LATENCY_NAME
from sim.logger import SAMPLE_HEAD, read_meta

log = logging.getLogger(__name__)

SAMPLES_NAME = "samples.csv"
EVENTS_NAME = "events.csv"
CENTROID_COLUMNS: tuple[str, ...] = ("cx", "cy", "cz")


def _read_complete_lines(path: Path) -> tuple[str, bool]:
    """The file's text up to its last newline, and whether a torn last line was dropped."""
    try:
        data = path.read_bytes()
    except FileNotFoundError as exc:
        raise LogError(f"{path}: missing") from exc
    except OSError as exc:
        raise LogError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    cut = data.rfind(b"\n")
    truncated = cut != len(data) - 1
    if truncated:
        log.warning("%s: dropping a torn last line (%d bytes)", path, len(data) - cut - 1)
    try:
        return data[: cut + 1].decode("utf-8", errors="strict"), truncated
    except UnicodeDecodeError as exc:
        raise LogError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from exc


def _header(path: Path, text: str) -> list[str]:
    if not text.strip():
        raise LogError(f"{path}: empty")
    return text[: text.find("\n")].strip().split(",")


def _missing(path: Path, missing: Sequence[str]) -> LogError:
    names = ", ".join(repr(c) for c in missing)
    return LogError(f"{path}: no column{'s' if len(missing) > 1 else ''} {names}")


def agent_count(columns: Sequence[str]) -> int:
    """How many agents a ``samples.csv`` header holds (``x0, y0, z0, s0, x1, ...``)."""
    present = set(columns)
    n = 0
    while f"x{n}" in present:
        n += 1
    return n


def agent_columns(n_agents: int) -> list[str]:
    return [f"{a}{i}" for i in range(n_agents) for a in ("x", "y", "z", "s")]


def read_samples(
    run_dir: Path | str, columns: Sequence[str] | None = None
) -> tuple[pd.DataFrame, bool]:
    """``samples.csv`` of ``run_dir`` as float64 columns (empty cells NaN), and whether a torn
    last line was dropped. With ``columns``, only those are parsed (each must be there); without,
    every column, and the header must hold the data contract's head (``t``, the commands,
    ``heading``, ``focal``, the centroid) and all four columns of every agent."""
    path = Path(run_dir) / SAMPLES_NAME
    text, truncated = _read_complete_lines(path)
    header = _header(path, text)
    present = set(header)
    if columns is not None:
        missing = [c for c in columns if c not in present]
    else:
        n = agent_count(header)
        missing = [c for c in (*SAMPLE_HEAD, *agent_columns(n)) if c not in present]
        if not missing and n == 0:
            raise LogError(f"{path}: no agent columns (x0, y0, z0, s0, ...)")
    if missing:
        raise _missing(path, missing)
    try:
        df = pd.read_csv(
            io.StringIO(text),
            usecols=list(columns) if columns is not None else None,
            dtype=np.float64,
        )
    except (pd.errors.ParserError, ValueError) as exc:
        raise LogError(f"{path}: cannot be parsed ({exc})") from exc
    if df.empty:
        raise LogError(f"{path}: holds no samples (only the header)")
    return df, truncated


def read_events(run_dir: Path | str) -> tuple[pd.DataFrame, bool]:
    """``events.csv`` of ``run_dir`` (``event`` as text, the rest numbers; empty cells NaN) and
    whether a torn last line was dropped. The columns must be exactly ``EVENT_COLUMNS``."""
    path = Path(run_dir) / EVENTS_NAME
    text, truncated = _read_complete_lines(path)
    header = _header(path, text)
    if tuple(header) != EVENT_COLUMNS:
        missing = [c for c in EVENT_COLUMNS if c not in header]
        if missing:
            raise _missing(path, missing)
        raise LogError(f"{path}: unexpected columns {header}")
    try:
        df = pd.read_csv(io.StringIO(text), dtype={"event": str})
    except (pd.errors.ParserError, ValueError) as exc:
        raise LogError(f"{path}: cannot be parsed ({exc})") from exc
    if tuple(df.columns) != EVENT_COLUMNS:
        raise LogError(f"{path}: unexpected columns {list(df.columns)}")
    return df, truncated


@dataclass(frozen=True)
class FrameLogTables:
    """A run's frame log: one row per displayed frame, one per input change shown."""

    frames: pd.DataFrame  # FRAME_COLUMNS, numbers (empty cells NaN)
    latency: pd.DataFrame  # LATENCY_COLUMNS
    torn: tuple[str, ...] = ()

    @property
    def rendered(self) -> pd.DataFrame:
        return self.frames[self.frames["rendered"] > 0]


def _read_table(path: Path, columns: Sequence[str]) -> tuple[pd.DataFrame, bool]:
    text, truncated = _read_complete_lines(path)
    header = _header(path, text)
    if tuple(header) != tuple(columns):
        missing = [c for c in columns if c not in header]
        if missing:
            raise _missing(path, missing)
        raise LogError(f"{path}: unexpected columns {header}")
    try:
        df = pd.read_csv(io.StringIO(text), dtype=np.float64)
    except (pd.errors.ParserError, ValueError) as exc:
        raise LogError(f"{path}: cannot be parsed ({exc})") from exc
    return df, truncated


def read_frame_log(run_dir: Path | str) -> FrameLogTables | None:
    """The frame log of ``run_dir`` (:mod:`sim.framelog`); None when the run has none (no
    display showed it, a free-running run). A torn last line is dropped as for the other logs;
    ``input_latency.csv`` missing beside ``frames.csv`` is an error."""
    path = Path(run_dir)
    if not (path / FRAMES_NAME).exists():
        return None
    frames, torn_f = _read_table(path / FRAMES_NAME, FRAME_COLUMNS)
    latency, torn_l = _read_table(path / LATENCY_NAME, LATENCY_COLUMNS)
    torn = tuple(n for n, t in ((FRAMES_NAME, torn_f), (LATENCY_NAME, torn_l)) if t)
    return FrameLogTables(frames, latency, torn)


@dataclass(frozen=True)
class RunFolder:
    """One recorded run as read from its folder. Treat it as a value: the arrays it hands out
    are views of its DataFrames."""

    path: Path
    meta: Mapping[str, object]
    samples: pd.DataFrame  # float64 columns of samples.csv (all, or those asked for)
    events: pd.DataFrame  # events.csv: t, event, agent, gate, star, x, y, z
    torn: tuple[str, ...] = ()  # the files whose torn last line was dropped

    @property
    def truncated(self) -> bool:
        """Whether a torn last line was dropped (the writer was killed)."""
        return bool(self.torn)

    # ---- meta.json ---------------------------------------------------------------------------
    def _meta_str(self, key: str) -> str | None:
        v = self.meta.get(key)
        return v if isinstance(v, str) else None

    @property
    def outcome(self) -> str | None:
        """``meta.json``'s outcome (a :class:`~core.kinds.RunOutcome` value), if any."""
        return self._meta_str("outcome")

    @property
    def interface(self) -> str | None:
        return self._meta_str("interface")

    @cached_property
    def n_agents(self) -> int:
        """Agents in the run: ``meta.json``'s ``n_agents``, else counted from the header."""
        n = self.meta.get("n_agents")
        if isinstance(n, int) and not isinstance(n, bool) and n > 0:
            return n
        return agent_count(list(self.samples.columns))

    # ---- samples.csv -------------------------------------------------------------------------
    def column(self, name: str) -> np.ndarray:
        """One sample column as a float array (M,)."""
        if name not in self.samples.columns:
            raise _missing(self.path / SAMPLES_NAME, [name])
        return self.samples[name].to_numpy(np.float64)

    def columns(self, names: Sequence[str]) -> np.ndarray:
        """Sample columns as a float array (M, len(names))."""
        missing = [c for c in names if c not in self.samples.columns]
        if missing:
            raise _missing(self.path / SAMPLES_NAME, missing)
        return self.samples[list(names)].to_numpy(np.float64)

    @cached_property
    def t(self) -> np.ndarray:
        """Sample times (M,), s since the run's start event."""
        return self.column("t")

    @cached_property
    def u(self) -> np.ndarray:
        """The delivered commands (M, 5): ``COMMAND_COLUMNS``."""
        return self.columns(COMMAND_COLUMNS)

    @cached_property
    def centroid(self) -> np.ndarray:
        """The connected swarm's centroid (M, 3); NaN where no agent was connected."""
        return self.columns(CENTROID_COLUMNS)

    @cached_property
    def heading(self) -> np.ndarray:
        return self.column("heading")

    @cached_property
    def focal(self) -> np.ndarray:
        """The focal agent per sample (M,) as ints; -1 where the log has none."""
        return np.nan_to_num(self.column("focal"), nan=-1).astype(int)

    @cached_property
    def pos(self) -> np.ndarray:
        """Agent positions (M, n_agents, 3)."""
        n = self.n_agents
        cols = [f"{a}{i}" for i in range(n) for a in ("x", "y", "z")]
        return self.columns(cols).reshape(len(self.samples), n, 3)

    @cached_property
    def status(self) -> np.ndarray:
        """Agent status codes (M, n_agents) as ints (:class:`~core.kinds.AgentStatus`)."""
        cols = [f"s{i}" for i in range(self.n_agents)]
        return np.nan_to_num(self.columns(cols)).astype(int)

    def index_at(self, t: float, tolerance: float = 1e-9) -> int | None:
        """The index of the sample at or just before ``t``; None if ``t`` is before the first."""
        i = int(np.searchsorted(self.t, t + tolerance, side="right")) - 1
        return i if i >= 0 else None

    # ---- events.csv --------------------------------------------------------------------------
    def events_of(self, kind: str) -> pd.DataFrame:
        return self.events[self.events["event"] == kind]

    def event_times(self, kind: str) -> np.ndarray:
        """The times of every ``kind`` event, sorted."""
        return np.sort(self.events_of(kind)["t"].to_numpy(np.float64))

    def star_events(self, n_stars: int) -> tuple[np.ndarray, np.ndarray]:
        """The ``star`` events as (times, star indices), sorted by time; a star index that a
        course of ``n_stars`` stars does not have is a :class:`LogError` (the log and the course
        do not belong together)."""
        stars = self.events_of("star")
        t = stars["t"].to_numpy(np.float64)
        idx = stars["star"].to_numpy(np.float64)
        bad = idx[~((idx >= 0) & (idx < n_stars))]
        if len(bad):
            raise LogError(
                f"{self.path / EVENTS_NAME}: star {bad[0]:g} does not exist on a course of "
                f"{n_stars} stars"
            )
        order = np.argsort(t, kind="stable")
        return t[order], idx[order].astype(int)

    def collected_at(self, t: float, n_stars: int, tolerance: float = 1e-9) -> np.ndarray:
        """The mask of the ``n_stars`` course stars collected by time ``t``."""
        times, idx = self.star_events(n_stars)
        collected = np.zeros(n_stars, dtype=bool)
        collected[idx[times <= t + tolerance]] = True
        return collected

    # ---- the course --------------------------------------------------------------------------
    def frame_log(self) -> FrameLogTables | None:
        """The participant's display's frame log (:func:`read_frame_log`), None without one."""
        return read_frame_log(self.path)

    def course(self, course: str | Path | None = None, allow_changed: bool = False) -> Course:
        """The course the run was flown on (see :func:`sim.course.find_run_course` for the rule
        on a course file that changed since)."""
        return find_run_course(self.meta, self.path, course=course, allow_changed=allow_changed)


def read_run(run_dir: Path | str, columns: Sequence[str] | None = None) -> RunFolder:
    """Read the run folder ``run_dir``: ``meta.json``, ``samples.csv`` (all columns, or only
    ``columns``) and ``events.csv``. Every file must be there."""
    path = Path(run_dir)
    meta = read_meta(path)
    if not isinstance(meta, dict):
        raise LogError(f"{path / 'meta.json'}: not a JSON object")
    samples, torn_s = read_samples(path, columns)
    events, torn_e = read_events(path)
    torn = tuple(name for name, t in ((SAMPLES_NAME, torn_s), (EVENTS_NAME, torn_e)) if t)
    return RunFolder(path=path, meta=meta, samples=samples, events=events, torn=torn)
