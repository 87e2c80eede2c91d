"""Compile what a run compiles before the first Start, in the background.

The simulation's kernels (:mod:`sim.jit`) are compiled on their first call and cached on disk.
After an install the cache is empty, and the first call of each kernel compiles it: about 20 s on
a 2-core lab PC. Without this module that happened inside the experimenter's first Start, with
the GUI frozen for seconds and the run's first ticks late (README, "The first Start after an install").

:func:`start` flies a short headless run in a temporary folder (the practice course, a zero
command and then a small one, every kernel of the run pipeline: the swarm step, the events,
the logger's rows) on one process-wide worker thread, once per process. A later call returns the
same :class:`Warmup`. With a warm disk cache it only loads the kernels (well under a second);
with an empty one it compiles them, and the console says so in its status bar meanwhile. The
worker holds no lock the GUI waits on: the GUI polls :attr:`Warmup.done`.

Qt-free: the console polls it on a timer; benchmarks and tests call :meth:`Warmup.wait`.
"""

from __future__ import annotations

import logging
import tempfile
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

WARMUP_COURSE = "practice"
WARMUP_TICKS = 12

_lock = threading.Lock()
_current: Warmup | None = None
_executor: ThreadPoolExecutor | None = None


class Warmup:
    """One background preparation of the run pipeline; see the module docstring."""

    def __init__(self, future: Future[float]) -> None:
        self._future = future

    @property
    def done(self) -> bool:
        return self._future.done()

    @property
    def error(self) -> str | None:
        """Why the preparation failed (the first run then compiles what is missing)."""
        if not self._future.done():
            return None
        exc = self._future.exception()
        return None if exc is None else f"{type(exc).__name__}: {exc}"

    @property
    def seconds(self) -> float | None:
        """How long the preparation took (None while it goes on or when it failed)."""
        if not self._future.done() or self._future.exception() is not None:
            return None
        return self._future.result()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until done (True) or ``timeout_s`` has passed (False)."""
        try:
            self._future.exception(timeout=timeout_s)
        except TimeoutError:
            return False
        return True


def fly_warmup_run(folder: Path, *, pilot: bool = True) -> None:
    """A short headless run into ``folder``: every kernel a console run calls, called once.

    ``pilot`` also calls the autopilot's kernels (the synthetic participant's)."""
    from sim.config import SimConfig
    from sim.course import load_course
    from sim.pilot import AutoPilot
    from study.running.runs import Run

    course = load_course(WARMUP_COURSE)
    config = SimConfig()
    autopilot = AutoPilot(course, n_agents=config.n_agents, dt=config.dt) if pilot else None
    meta = {"run_id": folder.name, "recorded": False, "synthetic": True, "warmup": True}
    with Run.open(folder, course, config, 0, meta, raw_columns=("raw_warmup",)) as run:
        u = np.array([0.0, 0.0, 0.0, 0.0, config.start_spacing])
        for i in range(WARMUP_TICKS):
            if autopilot is not None and i % 2:
                cmd = autopilot.command(run.state)
            else:
                cmd = u
            run.step(cmd, raw=[float(i)])
        run.abort("warm-up over")


def _prepare(pilot: bool) -> float:
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="swarm-study-warmup-") as tmp:
        fly_warmup_run(Path(tmp) / "warmup", pilot=pilot)
    seconds = time.perf_counter() - t0
    log.info("the run pipeline is prepared (%.1f s)", seconds)
    return seconds


def start(*, pilot: bool = True) -> Warmup:
    """The process's preparation, started now if it has not been (see the module docstring).

    A failed preparation is logged and not retried: the first run then compiles what it needs,
    as it would without this module."""
    global _current, _executor
    with _lock:
        if _current is not None:
            return _current
        if _executor is None:
            # A process-wide worker (its thread lives as long as the process, like any
            # executor's); the preparation holds the GIL only as long as compiling does.
            _executor = ThreadPoolExecutor(1, thread_name_prefix="ThreadPoolExecutor-warmup")
        future = _executor.submit(_prepare, pilot)
        future.add_done_callback(_log_failure)
        _current = Warmup(future)
        return _current


def _log_failure(future: Future[float]) -> None:
    exc = future.exception()
    if exc is not None:
        log.error("preparing the run pipeline failed (the first run compiles instead): %s", exc)


def current() -> Warmup | None:
    """The process's preparation, if one was started."""
    return _current
