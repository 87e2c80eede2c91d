"""The one process-pool fan-out (core/fanout.py): task order, the first error named, the rest
cancelled, progress; the parent watch of each start method, its Windows branch with a
stand-in parent. Killed parents: tests/test_fanout_kill.py."""

from __future__ import annotations

import contextlib
import os
import threading
import time
import types
from concurrent.futures.process import BrokenProcessPool

import fanout_tasks as tasks
import pytest

from core import fanout

METHODS = [
    m
    for m in ("fork", "forkserver", "spawn")
    if m in fanout.multiprocessing.get_all_start_methods()
]


@pytest.mark.parametrize("workers", [1, 2])
def test_results_come_in_task_order_whatever_finishes_first(workers: int) -> None:
    # The first tasks take longest: in a pool they finish last.
    args = [(i, 0.3 if i < 2 else 0.0) for i in range(8)]
    seen: list[tuple[int, int]] = []
    res = fanout.map_tasks(
        tasks.square, args, workers=workers, progress=lambda i, n: seen.append((i, n))
    )
    assert [r[0] for r in res] == [i * i for i in range(8)]
    assert seen == [(i, 8) for i in range(1, 9)]  # every task reported, in the caller
    pids = {r[1] for r in res}
    if workers == 1:
        assert pids == {os.getpid()}
    else:
        assert os.getpid() not in pids and 1 <= len(pids) <= 2


@pytest.mark.parametrize("method", METHODS)
def test_each_start_method_gives_the_same_results(method: str) -> None:
    res = fanout.map_tasks(tasks.square, [(i,) for i in range(5)], workers=2, start_method=method)
    assert [r[0] for r in res] == [0, 1, 4, 9, 16]


@pytest.mark.parametrize("workers", [1, 2])
def test_the_first_error_is_raised_with_its_task_named(workers: int) -> None:
    names = [f"P{i:02d}" for i in range(1, 7)]
    with pytest.raises(ValueError, match="bad value 3") as info:
        fanout.map_tasks(tasks.fail_on, [(i, 3) for i in range(6)], workers=workers, names=names)
    assert info.value.__notes__ == ["in task 4 of 6 (P04)"]


def test_an_error_cancels_the_tasks_not_started_and_ends_the_running_ones(tmp_path) -> None:  # type: ignore[no-untyped-def]
    # Task 0 fails at once; task 1 would write for 30 s; tasks 2.. never start.
    args = [(str(tmp_path), 0, 0.0)] + [(str(tmp_path), i, 30.0) for i in range(1, 6)]
    t0 = time.monotonic()
    with pytest.raises(ValueError) as info:
        fanout.map_tasks(_fail_first_write_rest, args, workers=2)
    assert time.monotonic() - t0 < 20, "the running task was waited for"
    assert "in task 1 of 6" in info.value.__notes__[0]
    written = sorted(p.name.split(".")[0] for p in tmp_path.iterdir())
    assert set(written) <= {"1"}, f"tasks that should have been cancelled ran: {written}"
    sizes = {p: p.stat().st_size for p in tmp_path.iterdir()}
    time.sleep(0.5)
    assert {p: p.stat().st_size for p in tmp_path.iterdir()} == sizes, "a worker still writes"


def _fail_first_write_rest(folder: str, x: int, seconds: float) -> int:
    if x == 0:
        time.sleep(0.5)  # the other worker has started task 1 by now
        raise ValueError("first task fails")
    return tasks.write_until_stopped(folder, x, seconds)


def test_a_keyboard_interrupt_ends_the_pool(tmp_path) -> None:  # type: ignore[no-untyped-def]
    def interrupt(i: int, n: int) -> None:
        raise KeyboardInterrupt

    args = [(str(tmp_path), 0, 0.2)] + [(str(tmp_path), i, 30.0) for i in range(1, 4)]
    before = set(threading.enumerate())
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        fanout.map_tasks(tasks.write_until_stopped, args, workers=2, progress=interrupt)
    assert time.monotonic() - t0 < 20
    sizes = {p: p.stat().st_size for p in tmp_path.iterdir()}
    time.sleep(0.5)
    assert {p: p.stat().st_size for p in tmp_path.iterdir()} == sizes, "a worker still writes"
    assert set(threading.enumerate()) <= before  # the pool's own thread was joined


def test_a_worker_that_dies_is_an_error_naming_its_task() -> None:
    with pytest.raises(BrokenProcessPool) as info:
        fanout.map_tasks(tasks.die, [(3,), (3,)], workers=2, names=["A", "B"])
    assert info.value.__notes__[0].startswith("in task ")


def test_names_must_match_the_tasks() -> None:
    with pytest.raises(ValueError, match="2 names for 3 tasks"):
        fanout.map_tasks(tasks.square, [(1,), (2,), (3,)], workers=1, names=["a", "b"])


def test_an_executor_of_the_caller_is_used_and_left_open() -> None:
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(2) as ex:
        res = fanout.map_tasks(tasks.square, [(i,) for i in range(4)], workers=0, executor=ex)
        assert [r[0] for r in res] == [0, 1, 4, 9]
        assert ex.submit(tasks.square, 5).result()[0] == 25  # still open
        with pytest.raises(ValueError) as info:
            fanout.map_tasks(tasks.fail_on, [(1, 1)], workers=0, executor=ex, names=["one"])
        assert info.value.__notes__ == ["in task 1 of 1 (one)"]


# ----------------------------------------------------------------------------------------------
# The watch where the pid cannot tell (Windows keeps a dead parent's pid): the sentinel


class FakeParent:
    def __init__(self, alive: list[bool]) -> None:
        self.alive = alive

    def is_alive(self) -> bool:
        return self.alive.pop(0) if len(self.alive) > 1 else self.alive[0]


class QuietThread(threading.Thread):
    """The watch thread, ended by the recorded os._exit (a SystemExit) without a report."""

    def run(self) -> None:
        with contextlib.suppress(SystemExit):
            super().run()


@pytest.fixture
def exits(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    codes: list[int] = []

    def _exit(code: int) -> None:
        codes.append(code)
        raise SystemExit(code)  # recorded instead of ending pytest; a thread ends quietly

    monkeypatch.setattr(fanout.os, "_exit", _exit)
    return codes


def test_a_spawned_worker_asks_the_parent_sentinel_not_the_pid(
    exits: list[int], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Spawned (Windows' only way): the pid is that of a parent still, but its sentinel says
    it is gone: the worker ends at once."""
    monkeypatch.setattr(fanout.multiprocessing, "parent_process", lambda: FakeParent([False]))
    with pytest.raises(SystemExit):
        fanout.watch_parent(os.getppid(), "spawn", death_signal=False)
    assert exits == [fanout.ORPHAN_EXIT_CODE]


def test_the_watch_thread_ends_the_worker_when_the_parent_dies(
    exits: list[int], monkeypatch: pytest.MonkeyPatch
) -> None:
    parent = FakeParent([True, True, False])  # alive at start-up and once more, then gone
    monkeypatch.setattr(fanout.multiprocessing, "parent_process", lambda: parent)
    monkeypatch.setattr(fanout, "threading", types.SimpleNamespace(Thread=QuietThread))
    fanout.watch_parent(os.getppid(), "forkserver", poll_s=0.01, death_signal=False)
    (watch,) = [t for t in threading.enumerate() if t.name == "watch-parent"]
    watch.join(10)
    assert not watch.is_alive() and exits == [fanout.ORPHAN_EXIT_CODE]


def test_a_forked_worker_asks_the_pid_not_the_sentinel(
    exits: list[int], monkeypatch: pytest.MonkeyPatch
) -> None:
    """A forked worker's sentinel may be held by its siblings: its re-parenting tells."""

    def never() -> None:
        raise AssertionError("parent_process asked for a forked worker")

    monkeypatch.setattr(fanout.multiprocessing, "parent_process", never)
    with pytest.raises(SystemExit):
        fanout.watch_parent(os.getppid() + 1, "fork", death_signal=False)  # not our parent: gone
    assert exits == [fanout.ORPHAN_EXIT_CODE]
