"""kill -9 of ``swarm-study demo``: its worker processes die with it (issue 11, finding 4).

The demo runs in a subprocess; once its worker processes are flying participants, the parent is
killed with SIGKILL. Every worker must be gone within a few seconds and nothing more may be
written into the results root after that.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux") or not Path("/proc/self/stat").exists(),
    reason="reads the process table from /proc",
)

REPO = Path(__file__).resolve().parents[2]


def _ppid(pid: int) -> int | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # The command name (field 2) is in parentheses and may hold spaces.
    fields = stat[stat.rindex(")") + 2 :].split()
    return int(fields[1]) if fields[0] != "Z" else None


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and _ppid(int(entry.name)) == pid:
            out.append(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


def _snapshot(root: Path) -> dict[str, tuple[int, int]]:
    out = {}
    for f in root.rglob("*"):
        try:
            st = f.stat()
        except OSError:
            continue
        out[str(f)] = (st.st_size, st.st_mtime_ns)
    return out


# The Linux parent-death signal, and the portable watch thread alone (what other systems get).
NO_PDEATHSIG = "import study.synthetic.demo as d; d._set_parent_death_signal = lambda: False; "


@pytest.mark.parametrize("patch", ["", NO_PDEATHSIG], ids=["pdeathsig", "watch-thread"])
def test_kill_9_of_the_demo_takes_its_workers_with_it(tmp_path, patch):
    out = tmp_path / "demo"
    code = (
        "import sys; from app.cli import main; "
        + patch
        + "sys.exit(main(['demo', '--participants', '4', '--workers', '2', '--out', sys.argv[1], "
        "'-q']))"
    )
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen(
        [sys.executable, "-c", code, str(out)],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        workers: list[int] = []
        deadline = time.monotonic() + 120
        runs = out / "participants"
        # Wait until the workers fly: both started and at least one run folder written.
        while time.monotonic() < deadline:
            assert proc.poll() is None, "the demo ended before its workers ran"
            workers = _children(proc.pid)
            if len(workers) >= 2 and any(runs.glob("P*/runs/*/samples.csv")):
                break
            time.sleep(0.1)
        else:
            pytest.fail("the demo's workers did not start in time")
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.05)
        survivors = [w for w in workers if _alive(w)]
        assert not survivors, f"worker processes {survivors} outlived the killed demo"
        before = _snapshot(runs)
        time.sleep(1.5)
        assert _snapshot(runs) == before, "something still writes into the results root"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for w in _children(proc.pid) + locals().get("workers", []):
            if _alive(w):
                os.kill(w, signal.SIGKILL)
