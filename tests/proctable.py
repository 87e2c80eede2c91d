"""The process table of a Linux test: which processes a process started, whether they live,
and a kill -9 check (tests/test_fanout_kill.py, tests/study/test_fanout_commands.py)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux") or not Path("/proc/self/stat").exists(),
    reason="reads the process table from /proc",
)

REPO = Path(__file__).resolve().parents[1]


def _ppid(pid: int) -> int | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2 :].split()  # the command name may hold spaces
    return int(fields[1]) if fields[0] != "Z" else None


def descendants(pid: int) -> list[int]:
    """Every living process below ``pid`` (a forkserver's workers are its grandchildren)."""
    parents = {int(e.name): _ppid(int(e.name)) for e in Path("/proc").iterdir() if e.name.isdigit()}
    out: list[int] = []
    frontier = [pid]
    while frontier:
        kids = [c for c, p in parents.items() if p in frontier and c not in out]
        out += kids
        frontier = kids
    return out


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


def snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    out = {}
    for f in folder.rglob("*"):
        with contextlib.suppress(OSError):
            st = f.stat()
            out[str(f)] = (st.st_size, st.st_mtime_ns)
    return out


def kill_and_check(
    proc: subprocess.Popen[bytes],
    ready: Callable[[list[int]], bool],
    written: Path,
    timeout: float = 120.0,
) -> None:
    """Wait for ``ready()`` (workers at work), SIGKILL ``proc``; then no process it started
    may live on after 5 s, and nothing more may be written under ``written``."""
    deadline = time.monotonic() + timeout
    workers: list[int] = []
    try:
        while time.monotonic() < deadline:
            assert proc.poll() is None, "the parent ended before its workers ran"
            workers = descendants(proc.pid)
            if ready(workers):
                break
            time.sleep(0.1)
        else:
            pytest.fail("the workers did not start in time")
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and any(alive(w) for w in workers):
            time.sleep(0.05)
        survivors = [w for w in workers if alive(w)]
        assert not survivors, f"processes {survivors} outlived their killed parent"
        before = snapshot(written)
        time.sleep(1.5)
        assert snapshot(written) == before, "something still writes after the kill"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for w in workers:
            if alive(w):
                os.kill(w, signal.SIGKILL)
