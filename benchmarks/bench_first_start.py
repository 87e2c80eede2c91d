"""The console's first Start after a fresh install (README, "The first Start after an install").

One console process (:mod:`benchmarks.first_start_target`) with an empty compiled-code cache
(``NUMBA_CACHE_DIR`` a new folder), simulated devices in real time, ``BENCH_FIRST_START_WAIT``
seconds (default 60) on the start screen, a participant registered, consented and calibrated,
then Start on the first run page. Bars: the page reacts within 0.3 s and the first tick comes
within 1.0 s of the click, with no input fault in the run's first second.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks.results import Figure

REACT_BAR_S = 0.3
FIRST_TICK_BAR_S = 1.0


def measure(wait_s: float) -> dict[str, float | str]:
    with tempfile.TemporaryDirectory(prefix="bench-first-start-") as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=str(Path(tmp) / "numba-cache"))
        env.setdefault("QT_QPA_PLATFORM", "offscreen")
        out = subprocess.run(
            [
                sys.executable,
                "-m",
                "benchmarks.first_start_target",
                "--root",
                str(Path(tmp) / "root"),
                "--wait",
                str(wait_s),
            ],
            env=env,
            capture_output=True,
            text=True,
            timeout=wait_s + 600,
            check=False,
        )
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
    if out.returncode != 0 or not lines:
        raise RuntimeError(f"the console process failed ({out.returncode}): {out.stderr[-2000:]}")
    return json.loads(lines[-1])


def main() -> list[Figure]:
    wait_s = float(os.environ.get("BENCH_FIRST_START_WAIT", "60"))
    r = measure(wait_s)
    print(
        f"first Start after {wait_s:g} s on the start screen, empty compiled-code cache: the click "
        f"returned in {r['click_returned_s']:.3f} s, the page reacted in {r['page_reacted_s']:.3f} s "
        f"(bar {REACT_BAR_S:g} s), the first tick came {r['first_tick_s']:.3f} s after the click "
        f"(bar {FIRST_TICK_BAR_S:g} s), input faults in the first second {r['faults_first_s']}; "
        f"preparation {r['warmup']}"
    )
    if int(r["faults_first_s"]):
        raise RuntimeError(f"the first Start logged {r['faults_first_s']} input fault(s)")
    return [
        Figure("first_start.page_react_s", float(r["page_reacted_s"]), "s", REACT_BAR_S, "lower"),
        Figure(
            "first_start.first_tick_s", float(r["first_tick_s"]), "s", FIRST_TICK_BAR_S, "lower"
        ),
        # no bar (a ratio to 0 is undefined); main() fails the benchmark on a fault instead
        Figure("first_start.input_faults", float(r["faults_first_s"]), "faults"),
    ]


if __name__ == "__main__":
    main()
