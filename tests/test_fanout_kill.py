"""kill -9 of a process running core.fanout.map_tasks: its workers end with it, for every start
method, with Linux's parent-death signal and with the portable watch alone (the commands that
use it: tests/study/test_fanout_commands.py)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from proctable import REPO, kill_and_check

from core import fanout

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux") or not Path("/proc/self/stat").exists(),
    reason="reads the process table from /proc",
)
METHODS = [
    m
    for m in ("fork", "forkserver", "spawn")
    if m in fanout.multiprocessing.get_all_start_methods()
]


@pytest.mark.parametrize("pdeathsig", [True, False], ids=["pdeathsig", "watch-only"])
@pytest.mark.parametrize("method", METHODS)
def test_kill_9_of_the_parent_ends_its_workers(
    tmp_path: Path, method: str, pdeathsig: bool
) -> None:
    out = tmp_path / "out"
    argv = [sys.executable, str(REPO / "tests" / "fanout_tasks.py"), str(out), method]
    proc = subprocess.Popen(
        [*argv, *([] if pdeathsig else ["no-pdeathsig"])],
        cwd=REPO,
        env=dict(os.environ, PYTHONPATH=str(REPO)),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )

    def writing(procs: list[int]) -> bool:  # two workers, each with its file begun
        files = list(out.glob("*.txt")) if out.exists() else []
        return len({f.name.split(".")[1] for f in files}) >= 2

    kill_and_check(proc, writing, out)
