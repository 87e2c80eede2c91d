"""The participant's display during a run: the run loop's ticks as the display's feed.

:func:`run_feed` builds the :class:`sim.frames.RecordedFeed` of a paced run: the display (the
headset's frame thread, or the desktop mirror when it is the participant's display) draws each
frame from it at the frame's display time, interpolated between the run loop's newest ticks
(:meth:`study.running.runloop.RunLoop.recent`), and the feed writes the run's frame log
(``frames.csv``, ``input_latency.csv``: :mod:`sim.framelog`). The run loop itself writes nothing
of it and does nothing per frame: it keeps its newest snapshots, the display's thread reads them.
:class:`study.running.runjob.RunJob` closes the feed when the run ends and puts its figures into
the run's ``quality`` block (``quality.frames``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from sim.framelog import DisplaySettings
from sim.frames import RecordedFeed, Tick
from study.running.runloop import Snapshot


def tick_of(snap: Snapshot) -> Tick:
    """A run-loop snapshot as the display's :class:`~sim.frames.Tick` (no copy: a snapshot's
    arrays are never mutated)."""
    state = snap.state
    return Tick(
        tick=snap.tick,
        t=snap.t,
        pos=state.pos,
        status=state.status,
        focal=state.focal,
        heading_deg=state.heading_deg,
        collected=snap.progress.collected,
        u=snap.u,
        input_t=snap.input_t,
    )


def ticks_after(recent: Callable[[], Sequence[Snapshot]]) -> Callable[[int], list[Tick]]:
    """``ticks(after)`` over a run loop's :meth:`~study.running.runloop.RunLoop.recent`."""

    def ticks(after: int) -> list[Tick]:
        return [tick_of(s) for s in recent() if s.tick > after]

    return ticks


def run_feed(
    recent: Callable[[], Sequence[Snapshot]],
    run_dir: Path,
    dt: float,
    settings: DisplaySettings | None = None,
) -> RecordedFeed:
    """The display feed of one run, logging into ``run_dir``."""
    settings = settings or DisplaySettings()
    return RecordedFeed(
        ticks_after(recent), run_dir, dt, budget_ms=float(settings.latency_budget_ms)
    )
