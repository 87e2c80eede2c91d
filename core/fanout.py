"""Tasks on a process pool that ends with its parent: the one fan-out of the project.

:func:`map_tasks` runs ``fn(*args)`` for each argument tuple of a list of tasks (each task
carries its own seed, so a result depends on its task alone, never on the worker or the
order the pool ran it in) and returns the results in task order. It is used for the run
metrics of an analysis (:func:`study.analysis.report.collect`), the participants of a demo
and the participants of a power pool (docs/design.md section 12). What it guarantees:

* **Task order.** ``results[i]`` is ``fn(*tasks[i])``, whatever the workers and their timing.
* **The first error, named.** The first task to fail ends the map: its exception is raised
  again in the caller, with its type kept and a note naming the task (``exc.__notes__``,
  shown in a traceback and by the CLI's error line); a worker that died (killed, crashed)
  is a :class:`concurrent.futures.process.BrokenProcessPool` named the same way.
* **Nothing left running.** On an error, a ``KeyboardInterrupt`` or any other exit the tasks
  not yet started are cancelled and the workers still running are terminated before the
  exception leaves :func:`map_tasks`. Workers ignore SIGINT: a Ctrl+C in a terminal reaches
  the whole process group, and the parent, not each worker, decides what stops.
* **Workers die with the parent.** A parent killed outright (``kill -9``, a crash) runs no
  clean-up, so each worker watches it (:func:`watch_parent`) and exits within
  :data:`PARENT_POLL_S` when it is gone: no worker goes on writing participants into a results
  root nobody reads. On Linux the kernel also kills the worker at once (``PR_SET_PDEATHSIG``);
  the watch itself needs no Linux: a forked worker (POSIX only) notices its re-parenting
  (``os.getppid()`` changes), a spawned or forkserver worker (every system; the only kind on
  Windows) waits on multiprocessing's sentinel of its parent (the read end of a pipe whose
  write end only the parent holds on POSIX, a handle on the parent process on Windows), which
  is signalled when the parent ends.
* **Progress.** ``progress(done, total)`` after each finished task, in the caller's thread.

``workers <= 1`` (or a single task) runs the tasks in this process, with the same order, error
and progress behaviour. ``executor`` runs them on an executor the caller owns instead (for
instance a dask.distributed cluster's, see :mod:`study.synthetic.cluster`): the same order,
errors and progress; its workers are the executor's to manage.

Only the standard library: the layer below everything may not import numpy and the like.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import logging
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any, TypeVar

log = logging.getLogger(__name__)

R = TypeVar("R")
Progress = Callable[[int, int], None]

PARENT_POLL_S = 0.25  # how often a worker checks that the process that started it is there
ORPHAN_EXIT_CODE = 70  # a worker's exit status when its parent was gone (EX_SOFTWARE)
TERMINATE_WAIT_S = 5.0  # how long terminated workers get to end before they are killed
_PR_SET_PDEATHSIG = 1  # linux/prctl.h
# Linux's parent-death signal as well as the watch; the tests turn it off in the parent (it
# travels to the workers with the pool's initializer arguments) to check the watch alone.
PARENT_DEATH_SIGNAL = True

__all__ = [
    "ORPHAN_EXIT_CODE",
    "PARENT_POLL_S",
    "Progress",
    "default_start_method",
    "map_tasks",
    "task_note",
    "watch_parent",
]


def default_start_method() -> str:
    """``fork`` where it is cheap and safe (Linux, and this process runs a single thread: the
    workers inherit the imported modules instead of importing them again), ``spawn``
    otherwise (forking a process with threads may copy a lock some thread holds)."""
    if sys.platform.startswith("linux") and threading.active_count() == 1:
        return "fork"
    return "spawn"


def task_note(label: str, index: int, total: int) -> str:
    """The note an error of task ``index`` (0-based) gets: which task failed."""
    return f"in task {index + 1} of {total} ({label})"


def map_tasks(
    fn: Callable[..., R],
    tasks: Iterable[Sequence[Any]],
    *,
    workers: int,
    progress: Progress | None = None,
    names: Sequence[str] | None = None,
    start_method: str | None = None,
    executor: cf.Executor | None = None,
) -> list[R]:
    """``[fn(*args) for args in tasks]`` on ``workers`` processes (module docstring).

    ``fn`` must be a module-level function and the arguments and results picklable (they
    cross to the workers). ``names`` labels the tasks in error notes (default ``task i``);
    ``start_method`` is multiprocessing's (default :func:`default_start_method`)."""
    todo = [tuple(args) for args in tasks]
    labels = list(names) if names is not None else [f"task {i + 1}" for i in range(len(todo))]
    if len(labels) != len(todo):
        raise ValueError(f"{len(labels)} names for {len(todo)} tasks")
    if executor is not None:
        return _on_executor(fn, todo, labels, progress, executor, owned=False)
    if workers <= 1 or len(todo) <= 1:
        return _in_process(fn, todo, labels, progress)
    method = start_method or default_start_method()
    ctx = multiprocessing.get_context(method)
    pool = cf.ProcessPoolExecutor(
        max_workers=min(workers, len(todo)),
        mp_context=ctx,
        initializer=_worker_start,
        initargs=(os.getpid(), method, PARENT_DEATH_SIGNAL),
    )
    return _on_executor(
        fn, todo, labels, progress, pool, owned=True, window=min(workers, len(todo))
    )


def _in_process(
    fn: Callable[..., R],
    todo: list[tuple[Any, ...]],
    labels: list[str],
    progress: Progress | None,
) -> list[R]:
    results: list[R] = []
    for i, args in enumerate(todo):
        try:
            results.append(fn(*args))
        except Exception as exc:
            exc.add_note(task_note(labels[i], i, len(todo)))
            raise
        if progress is not None:
            progress(i + 1, len(todo))
    return results


def _on_executor(
    fn: Callable[..., R],
    todo: list[tuple[Any, ...]],
    labels: list[str],
    progress: Progress | None,
    executor: cf.Executor,
    owned: bool,
    window: int | None = None,
) -> list[R]:
    """Submit the tasks, collect the results in task order; on any exit before all are in,
    cancel what has not started and (for a pool of our own) end the workers.

    With ``window`` at most that many tasks are submitted at a time, a new one as one ends:
    a process pool hands submitted tasks to its workers ahead of time, and a worker that had
    taken one would start it in the moment between a failure and the pool's end. Without it
    (a cluster's executor) every task is submitted at once, for its scheduler to place."""
    n = len(todo)
    results: list[Any] = [None] * n
    index: dict[cf.Future[R], int] = {}
    finished = False
    queued = iter(enumerate(todo))

    def submit_next() -> bool:
        nxt = next(queued, None)
        if nxt is None:
            return False
        index[executor.submit(fn, *nxt[1])] = nxt[0]
        return True

    try:
        for _ in range(n if window is None else window):
            submit_next()
        pending = set(index)
        done = 0
        while pending:
            ready, pending = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
            for fut in sorted(ready, key=index.__getitem__):  # the lowest task first
                i = index[fut]
                exc = fut.exception()
                if exc is not None:
                    exc.add_note(task_note(labels[i], i, n))
                    raise exc
                results[i] = fut.result()
                done += 1
                if progress is not None:
                    progress(done, n)
            while len(pending) < (n if window is None else window) and submit_next():
                pending.add(next(reversed(index)))
        finished = True
    finally:
        if not finished:
            for fut in index:
                fut.cancel()
            if owned:
                _abandon(executor)
        elif owned:
            executor.shutdown(wait=True)
    return results


def _abandon(pool: cf.Executor) -> None:
    """End a process pool now: queued tasks cancelled, running workers terminated (then
    killed if they do not end), the pool's own thread joined."""
    # The worker processes, taken before shutdown() lets go of them. ProcessPoolExecutor
    # has no public way to stop a running task before Python 3.14 (terminate_workers).
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        with contextlib.suppress(OSError, ValueError):
            proc.terminate()
    deadline = time.monotonic() + TERMINATE_WAIT_S
    for proc in procs:
        with contextlib.suppress(OSError, ValueError, AssertionError):
            proc.join(max(0.0, deadline - time.monotonic()))
            if proc.is_alive():
                proc.kill()
                proc.join(1.0)
    pool.shutdown(wait=True)


# ----------------------------------------------------------------------------------------------
# Workers die with their parent


def _worker_start(parent_pid: int, method: str, death_signal: bool) -> None:
    """Pool initializer: ignore Ctrl+C (the parent stops the pool) and watch the parent."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    watch_parent(parent_pid, method, death_signal=death_signal)


def set_parent_death_signal() -> bool:
    """Ask Linux to SIGKILL this process when its parent dies (prctl PR_SET_PDEATHSIG); False
    where that is not available (other systems, no libc)."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return bool(libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0)
    except (OSError, AttributeError):
        return False


def parent_gone_check(parent_pid: int, method: str) -> Callable[[], bool]:
    """A function telling whether the process ``parent_pid`` that started this worker (with
    the start method ``method``) has ended (module docstring).

    A forked worker compares ``os.getppid()`` with ``parent_pid`` (an orphan is re-parented);
    its sentinel pipe is no use, as every sibling forked after it holds a copy of the write
    end. A spawned or forkserver worker's OS parent may be another process (the fork server),
    so it asks multiprocessing's sentinel of its parent instead, which no sibling holds."""
    if method == "fork":
        return lambda: os.getppid() != parent_pid
    parent = multiprocessing.parent_process()
    if parent is None:  # not started by multiprocessing: re-parenting is what tells
        return lambda: os.getppid() != parent_pid
    return lambda: not parent.is_alive()


def watch_parent(
    parent_pid: int, method: str, poll_s: float = PARENT_POLL_S, death_signal: bool | None = None
) -> None:
    """End this worker (exit status :data:`ORPHAN_EXIT_CODE`) as soon as its parent is gone:
    at once if it already is, else from a daemon thread polling every ``poll_s``; on Linux
    also by the kernel's parent-death signal (which a parent dying before the prctl call
    escapes: the first check covers that) unless ``death_signal`` is False (None:
    :data:`PARENT_DEATH_SIGNAL`)."""
    if PARENT_DEATH_SIGNAL if death_signal is None else death_signal:
        set_parent_death_signal()
    gone = parent_gone_check(parent_pid, method)

    def watch() -> None:
        while True:
            if gone():
                log.warning("worker %d: its parent (pid %d) is gone; exiting", os.getpid(),
                            parent_pid)  # fmt: skip
                os._exit(ORPHAN_EXIT_CODE)
            time.sleep(poll_s)

    if gone():
        os._exit(ORPHAN_EXIT_CODE)
    threading.Thread(target=watch, name="watch-parent", daemon=True).start()
