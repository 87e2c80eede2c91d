"""The run pipeline, Qt-free: open a run, step it, close it.

Every run goes through :class:`Run`, whoever flies it: the headless ``simulate`` command, the
synthetic study (``demo``) and the console (:class:`study.running.runjob.RunJob`). A :class:`Run` is an
open run: its :class:`~sim.simulation.Simulation` and the :class:`~sim.logger.RunLogger` of its
folder. :meth:`Run.open` writes ``meta.json`` (course, its version and sha256, seed, settings and
whatever the caller adds); :meth:`Run.step` ticks the simulation and appends the tick's events
and sample; :meth:`Run.close` closes the logger with the outcome and the summary and releases
pybullet, whatever happened before. After each step :attr:`Run.progress` is the simulation's frozen
:class:`~sim.progress.RunProgress`.

A log that cannot be written (disk full, read-only, I/O error) ends the run as a ``fault``:
:meth:`Run.step` raises the logger's :class:`~sim.logger.LogWriteError` and the run is
:attr:`~Run.done` from then on (it refuses further steps, so no loop flies on a dead logger),
:attr:`Run.fault` holds the reason, and :meth:`Run.close` records outcome ``fault`` with the
reason in ``meta.json`` if it can still be written (and raises when it cannot).

This module imports no device and no participant record, so the headless command starts fast.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from core.kinds import RunOutcome
from sim.config import SimConfig
from sim.course import Course
from sim.events import Event
from sim.logger import LogWriteError, RunLogger
from sim.progress import RunProgress
from sim.simulation import RunSummary, Simulation
from sim.swarm import SwarmState
from study.records.protocol import FREE_PRACTICE

log = logging.getLogger(__name__)

FREE_PRACTICE_END = "free practice ended by the experimenter"


def course_meta(course: Course) -> dict[str, Any]:
    """The course block of a run's ``meta.json``: which course file, exactly, was flown."""
    return {
        "course": course.id,
        "course_file": str(Path(course.source).resolve()),
        "course_version": course.version,
        "course_sha256": course.sha256,
    }


class Run:
    """An open run: a simulation and (optionally) the logger of its run folder.

    Use :meth:`open` to create the folder's logger; a :class:`Run` built on a bare simulation
    (``logger=None``) steps the same way without writing anything (tests, benchmarks)."""

    def __init__(self, sim: Simulation, logger: RunLogger | None = None) -> None:
        self.sim = sim
        self.logger = logger
        self.fault: str | None = None  # why the run's log could not be written
        self._nan_raw = [float("nan")] * (logger.n_raw if logger is not None else 0)
        self._log(sim.state, None)

    @classmethod
    def open(
        cls,
        run_dir: Path,
        course: Course,
        config: SimConfig,
        seed: int,
        meta: dict[str, Any],
        *,
        kind: str | None = None,
        raw_columns: Sequence[str] = (),
    ) -> Run:
        """Create ``run_dir``'s logger (``meta.json`` with the course, seed and settings, then
        ``meta``) and the simulation. ``kind`` is the protocol step kind: free practice flies
        on past the finish (a protocol run is judged later, by the participant record's
        :meth:`~study.records.participants.Participant.finish_run` with the one rule of
        :mod:`study.records.validity`)."""
        full = {**course_meta(course), "seed": seed, "config": config.to_dict(), **meta}
        logger = RunLogger(run_dir, config.n_agents, full, raw_columns=raw_columns)
        try:
            sim = Simulation(course, config, seed=seed, free=kind == FREE_PRACTICE)
        except BaseException:
            logger.close(RunOutcome.INTERRUPTED, error="the simulation could not start")
            raise
        return cls(sim, logger)

    # ---- the run's state --------------------------------------------------------------------
    @property
    def course(self) -> Course:
        return self.sim.course

    @property
    def config(self) -> SimConfig:
        return self.sim.config

    @property
    def state(self) -> SwarmState:
        return self.sim.state

    @property
    def t(self) -> float:
        return self.sim.state.t

    @property
    def done(self) -> bool:
        return self.sim.done or self.fault is not None

    @property
    def outcome(self) -> RunOutcome | None:
        return RunOutcome.FAULT if self.fault is not None else self.sim.outcome

    @property
    def progress(self) -> RunProgress:
        return self.sim.progress

    @property
    def events(self) -> list[Event]:
        """The events of the newest tick."""
        return self.sim.events

    @property
    def n_raw(self) -> int:
        """How many ``raw_*`` columns the log has (0 without a logger)."""
        return len(self._nan_raw)

    # ---- stepping ---------------------------------------------------------------------------
    def step(
        self,
        u: np.ndarray,
        raw: Sequence[float] | None = None,
        extra_events: list[Event] | None = None,
    ) -> SwarmState:
        """One tick under command ``u``; logs its events and its sample (``raw``: the
        ``raw_*`` values, NaN when None). Raises :class:`~sim.logger.LogWriteError` when the
        log cannot be written (the run is then a ``fault``), and refuses to go on after that."""
        if self.fault is not None:
            raise LogWriteError(self.fault)
        state = self.sim.tick(u, extra_events)
        self._log(state, raw)
        return state

    def _log(self, state: SwarmState, raw: Sequence[float] | None) -> None:
        logger = self.logger
        if logger is None:
            return
        try:
            if self.sim.events:
                logger.write_events(self.sim.events)
            logger.write_sample(
                state.t,
                state.u,
                state.heading_deg,
                state.focal,
                self.sim.centroid,
                state.pos,
                state.status,
                raw if raw is not None else self._nan_raw,
            )
        except LogWriteError as exc:
            self._fail(exc)
            raise

    def _fail(self, exc: LogWriteError) -> None:
        if self.fault is None:
            self.fault = str(exc)
            log.error("run log failed, the run ends as a fault: %s", exc)

    def end(self, reason: str = FREE_PRACTICE_END) -> None:
        """Free practice's normal end (outcome ``ended``)."""
        if not self.done:
            self.sim.end(reason)
            self._log_events()

    def abort(self, reason: str) -> None:
        """End the run early (outcome ``aborted``)."""
        if not self.done:
            self.sim.abort(reason)
            self._log_events()

    def _log_events(self) -> None:
        if self.logger is not None and self.sim.events and self.fault is None:
            try:
                self.logger.write_events(self.sim.events)
            except LogWriteError as exc:
                self._fail(exc)
                raise

    def update_meta(self, **fields: Any) -> None:
        """Merge ``fields`` into ``meta.json``. A write that fails makes the run a ``fault``
        (:attr:`fault`) without raising: the fields are kept for :meth:`close`."""
        if self.logger is not None and not self.logger.closed:
            try:
                self.logger.update_meta(**fields)
            except LogWriteError as exc:
                self._fail(exc)

    # ---- the end ----------------------------------------------------------------------------
    def summary(self) -> RunSummary:
        summary = self.sim.summary()
        if self.fault is not None:
            summary = dataclasses.replace(summary, outcome=RunOutcome.FAULT)
        return summary

    def close(self, **meta: Any) -> RunSummary:
        """Close the logger with the outcome (``interrupted`` while still running; ``fault``
        when the log could not be written), the summary and ``meta``; release pybullet. Safe to
        call twice. Raises :class:`~sim.logger.LogWriteError` when ``meta.json`` cannot be
        written (pybullet is released all the same)."""
        summary = self.summary()
        logger = self.logger
        try:
            if logger is not None and not logger.closed:
                try:
                    logger.close(
                        RunOutcome.closed(summary.outcome), summary=summary.as_meta(), **meta
                    )
                finally:
                    if logger.error is not None and self.fault is None:
                        self.fault = logger.error  # the last flush at the close failed
        finally:
            self.sim.close()
        return self.summary()

    def __enter__(self) -> Run:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close(**({"error": f"{type(exc).__name__}: {exc}"} if exc is not None else {}))
