"""Tasks for tests/test_fanout.py (a module of their own: spawned workers import it by name),
and a small program whose workers write files until it is killed (``python fanout_tasks.py
OUT METHOD [no-pdeathsig]``)."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path


def square(x: int, delay: float = 0.0) -> tuple[int, int]:
    """``x * x`` and the worker's pid, after ``delay`` seconds."""
    time.sleep(delay)
    return x * x, os.getpid()


def fail_on(x: int, bad: int, delay: float = 0.0) -> int:
    time.sleep(delay)
    if x == bad:
        raise ValueError(f"bad value {x}")
    return x


def die(code: int) -> int:
    os._exit(code)


def write_until_stopped(folder: str, x: int, seconds: float) -> int:
    """Append a line to ``folder/<x>.txt`` every 50 ms for ``seconds`` (a participant being
    written), then return ``x``."""
    path = Path(folder) / f"{x}.{os.getpid()}.txt"
    end = time.monotonic() + seconds
    with path.open("a", encoding="utf-8") as f:
        while time.monotonic() < end:
            f.write(f"{time.monotonic()}\n")
            f.flush()
            time.sleep(0.05)
    return x


def main(argv: list[str]) -> int:
    """Write from 2 workers until killed; the workers' pids go to OUT/pids.txt first."""
    from core import fanout

    out, method = Path(argv[0]), argv[1]
    if "no-pdeathsig" in argv[2:]:
        fanout.PARENT_DEATH_SIGNAL = False  # the portable watch alone
    out.mkdir(parents=True, exist_ok=True)
    fanout.map_tasks(
        write_until_stopped,
        [(str(out), i, 600.0) for i in range(4)],
        workers=2,
        start_method=method,
    )
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.exit(main(sys.argv[1:]))
