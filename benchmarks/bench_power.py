"""``swarm-study power`` (docs/design.md section 11): 200 synthetic studies at each of 4 sample sizes
in under 60 s, on a pool of 20 synthetic participants.

The pool is simulated first (both interfaces, courses 1 and 2, the whole protocol) and timed on
its own: it is built once and cached, so the bar is on the resampling and the exact tests. The
power step includes the check of the first study of each size against study.analysis.stats.compare.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from benchmarks.results import Figure

BAR_S = 60.0
SIZES = (8, 10, 14, 20)
STUDIES = 200
POOL = 20


def main() -> list[Figure]:
    from study.synthetic import power

    cpus = os.cpu_count() or 1
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"cpus {cpus}, load average before {load:.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        pool = power.build_pool(Path(tmp) / "pool", power.PoolSettings(size=POOL, seed=0))
        pool_s = time.perf_counter() - t0
        cpu = pool.manifest.get("participant_cpu_s", float("nan"))
        print(
            f"pool: {pool.size} participants, {pool.manifest.get('runs')} runs in {pool_s:.1f} s "
            f"({cpu:.1f} s CPU in the participants' walks)"
        )
        t1 = time.perf_counter()
        res = power.estimate_power(
            pool.table, power.PowerSettings(sizes=SIZES, studies=STUDIES, seed=0)
        )
        power_s = time.perf_counter() - t1
    sizes = ",".join(map(str, SIZES))
    print(
        f"power: {STUDIES} studies x sizes {sizes}, {res['outcome'].nunique()} outcomes, "
        f"in {power_s:.2f} s   bar {BAR_S:.0f} s   ratio {power_s / BAR_S:.3f}"
    )
    return [
        Figure("power.studies_s", power_s, "s", BAR_S, "lower"),
        Figure("power.pool_s", pool_s, "s"),
    ]


if __name__ == "__main__":
    main()
