"""Start-up of the command line (docs/design.md section 11), each run a whole fresh process.

Bars: ``swarm-study --help`` under 0.3 s; ``swarm-study simulate --course course1 --pilot auto``
under 1.0 s wall (import, JIT cache load and all), which for course 1's ~47.7 s flight is about
50x real time. Measured as subprocesses, as a user runs them: the median wall time of
``BENCH_CLI_RUNS`` runs (default 7) after one untimed run that warms the disk cache and, if a
source file changed since, rebuilds numba's cache (reported on its own as the first run). The
run folders go to a temporary folder.
"""

from __future__ import annotations

import json
import math
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.results import Figure

HELP_BAR_S = 0.3
SIMULATE_BAR_S = 1.0
REALTIME_BAR_X = 50.0


def swarm_study() -> list[str]:
    """The installed console script next to this interpreter, else ``python -m app.cli``."""
    script = Path(sys.executable).with_name("swarm-study")
    return [str(script)] if script.exists() else [sys.executable, "-m", "app.cli"]


def timed_run(argv: list[str]) -> tuple[float, str]:
    """Wall seconds of one whole process and its output; a failing command raises."""
    t0 = time.perf_counter()
    res = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} exited {res.returncode}: {res.stderr[-2000:]}")
    return wall, res.stdout


def measure_help(runs: int) -> dict[str, float]:
    cmd = [*swarm_study(), "--help"]
    first, _ = timed_run(cmd)
    walls = [timed_run(cmd)[0] for _ in range(runs)]
    return {"first_s": first, "median_s": statistics.median(walls), "min_s": min(walls)}


def measure_simulate(runs: int, tmp: Path) -> dict[str, float]:
    """Median whole-process wall, and the real-time factor of the median run (whole process,
    and of the loop alone as the command prints it)."""
    base = [*swarm_study(), "simulate", "--course", "course1", "--pilot", "auto", "--out"]
    results: list[tuple[float, float, float]] = []  # (wall, sim seconds, loop x real time)
    for i in range(runs + 1):
        out = tmp / f"simulate-{i}"
        wall, stdout = timed_run([*base, str(out)])
        (meta_path,) = out.glob("*/meta.json")
        sim_s = float(json.loads(meta_path.read_text(encoding="utf-8"))["summary"]["duration_s"])
        m = re.search(r"\[(\d+(?:\.\d+)?)x real time\]", stdout)
        results.append((wall, sim_s, float(m.group(1)) if m else float("nan")))
    first, timed = results[0], sorted(results[1:])
    wall, sim_s, loop_x = timed[len(timed) // 2]
    return {
        "first_s": first[0],
        "median_s": wall,
        "min_s": timed[0][0],
        "sim_s": sim_s,
        "realtime_x": sim_s / wall,
        "loop_realtime_x": loop_x,
        "startup_s": wall - sim_s / loop_x if math.isfinite(loop_x) else float("nan"),
    }


def main() -> list[Figure]:
    runs = int(os.environ.get("BENCH_CLI_RUNS", "7"))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{' '.join(swarm_study())}; {runs} timed runs each; load average {load:.2f}")
    h = measure_help(runs)
    print(
        f"swarm-study --help: median {h['median_s']:.3f} s (min {h['min_s']:.3f} s, first "
        f"{h['first_s']:.3f} s); bar < {HELP_BAR_S:g} s: ratio {h['median_s'] / HELP_BAR_S:.2f}"
    )
    with tempfile.TemporaryDirectory(prefix="bench-cli-") as tmp:
        s = measure_simulate(runs, Path(tmp))
    print(
        f"swarm-study simulate --course course1 --pilot auto: median {s['median_s']:.3f} s "
        f"(min {s['min_s']:.3f} s, first {s['first_s']:.3f} s) for {s['sim_s']:.2f} s of flight "
        f"= {s['realtime_x']:.0f}x real time as a whole process (the loop alone "
        f"{s['loop_realtime_x']:.0f}x; start-up and close {s['startup_s']:.2f} s); bar < "
        f"{SIMULATE_BAR_S:g} s: ratio {s['median_s'] / SIMULATE_BAR_S:.2f}"
    )
    return [
        Figure("cli.help_wall_s", h["median_s"], "s", HELP_BAR_S, "lower"),
        Figure("cli.simulate_wall_s", s["median_s"], "s", SIMULATE_BAR_S, "lower"),
        Figure("cli.simulate_realtime_x", s["realtime_x"], "x", REALTIME_BAR_X, "higher"),
        Figure("cli.simulate_loop_realtime_x", s["loop_realtime_x"], "x"),
        Figure("cli.simulate_startup_s", s["startup_s"], "s"),
    ]


if __name__ == "__main__":
    main()
