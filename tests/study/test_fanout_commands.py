"""kill -9 of each command that fans out (core.fanout): ``analyze``, ``demo`` and ``power``.

Each command runs in a subprocess; once its worker processes are at work it is killed with
SIGKILL. Every process it started must be gone within a few seconds and nothing more may be
written after that: no participant of the demo or of the pool, no figure of the analysis. Each
runs with Linux's parent-death signal and with the portable watch alone (what other systems
get); tests/test_fanout_kill.py does the same for every start method."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from proctable import REPO, kill_and_check

from study.synthetic.demo import DemoResult

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux") or not Path("/proc/self/stat").exists(),
    reason="reads the process table from /proc",
)

# The portable watch alone: no parent-death signal (it travels to the workers with the pool).
NO_PDEATHSIG = "import core.fanout as f; f.PARENT_DEATH_SIGNAL = False; "
VARIANTS = pytest.mark.parametrize("patch", ["", NO_PDEATHSIG], ids=["pdeathsig", "watch-only"])


def _start(argv: list[str], patch: str) -> subprocess.Popen[bytes]:
    code = f"import sys; from app.cli import main; {patch}sys.exit(main({argv!r}))"
    return subprocess.Popen(
        [sys.executable, "-c", code],
        cwd=REPO,
        env=dict(os.environ, PYTHONPATH=str(REPO)),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


@VARIANTS
def test_kill_9_of_the_demo_takes_its_workers_with_it(tmp_path: Path, patch: str) -> None:
    out = tmp_path / "demo"
    proc = _start(["demo", "--participants", "4", "--workers", "2", "--out", str(out), "-q"], patch)
    runs = out / "participants"

    def flying(procs: list[int]) -> bool:  # both workers started, a run folder written
        return len(procs) >= 2 and any(runs.glob("P*/runs/*/samples.csv"))

    kill_and_check(proc, flying, out)


@VARIANTS
def test_kill_9_of_power_takes_its_pool_workers_with_it(tmp_path: Path, patch: str) -> None:
    out = tmp_path / "power"
    argv = ["power", "--participants", "2", "--pool-size", "4", "--studies", "5",
            "--workers", "2", "--out", str(out), "-q"]  # fmt: skip
    proc = _start(argv, patch)

    def flying(procs: list[int]) -> bool:  # pool participants being written in the build folder
        return len(procs) >= 2 and any(out.glob("pool/.build-*/P*/P*/runs/*/samples.csv"))

    kill_and_check(proc, flying, out)


@VARIANTS
def test_kill_9_of_analyze_takes_its_workers_with_it(
    tmp_path: Path, patch: str, small_demo: DemoResult
) -> None:
    """The metrics workers and the figure-drawing children both end with the analysis."""
    out = tmp_path / "a" / "report"
    out.parent.mkdir()
    argv = ["analyze", str(small_demo.root), "--workers", "2", "--out", str(out), "-q"]
    proc = _start(argv, patch)
    kill_and_check(proc, lambda procs: len(procs) >= 2, out.parent)
