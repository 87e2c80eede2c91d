"""A demo worker ends when the demo is gone, also where ``os.getppid()`` cannot tell (Windows
keeps a dead parent's pid): there the worker asks multiprocessing's sentinel of its parent.
The Windows branch runs here with ``sys.platform`` set for study.synthetic.demo only and a stand-in
parent process; the POSIX path, with real processes killed, is tests/study/test_demo_children.py.
"""

from __future__ import annotations

import contextlib
import os
import threading
import types

import pytest

from study.synthetic import demo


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

    monkeypatch.setattr(demo.os, "_exit", _exit)
    monkeypatch.setattr(demo, "_set_parent_death_signal", lambda: False)  # not on pytest itself
    monkeypatch.setattr(demo, "sys", types.SimpleNamespace(platform="win32"))
    return codes


def test_a_dead_parent_with_the_same_pid_ends_the_worker_at_once(
    exits: list[int], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(demo.multiprocessing, "parent_process", lambda: FakeParent([False]))
    with pytest.raises(SystemExit):
        demo._watch_parent(os.getppid())
    assert exits == [70]


def test_the_watch_thread_ends_the_worker_when_the_parent_dies(
    exits: list[int], monkeypatch: pytest.MonkeyPatch
) -> None:
    parent = FakeParent([True, True, False])  # alive at start-up and once more, then gone
    monkeypatch.setattr(demo.multiprocessing, "parent_process", lambda: parent)
    monkeypatch.setattr(demo, "threading", types.SimpleNamespace(Thread=QuietThread))
    demo._watch_parent(os.getppid(), poll_s=0.01)
    (watch,) = [t for t in threading.enumerate() if t.name == "watch-demo-parent"]
    watch.join(10)
    assert not watch.is_alive() and exits == [70]


def test_on_posix_the_sentinel_is_not_asked(
    exits: list[int], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Elsewhere the worker's re-parenting tells (the sentinel of a forked worker may be shared
    with its siblings, and is not needed)."""
    monkeypatch.setattr(demo, "sys", types.SimpleNamespace(platform="linux"))

    def never() -> None:
        raise AssertionError("parent_process asked on POSIX")

    monkeypatch.setattr(demo.multiprocessing, "parent_process", never)
    with pytest.raises(SystemExit):
        demo._watch_parent(os.getppid() + 1)  # not our parent: gone
    assert exits == [70]
