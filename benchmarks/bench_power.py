"""``swarm-study power`` (docs/design.md section 11): a pool of 70 synthetic participants (5x the
study size of 14) in under 90 s on the 2-core machine, and 200 synthetic studies at each of 4
sample sizes from it in under 60 s.

The pool is simulated first (each participant the whole protocol, both interfaces, courses 1
and 2, in worker processes, one per CPU) and timed on its own (wall time, and the CPU time of
the participants' walks); the power step includes the check of the first study of each size
against study.analysis.stats.compare.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from benchmarks.results import Figure

BAR_S = 60.0
POOL_BAR_S = 90.0
SIZES = (8, 10, 14, 20)
STUDIES = 200
POOL = 70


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
            f"({cpu:.1f} s CPU in the participants' walks, {cpu / pool.size:.2f} s each; "
            f"{pool.manifest.get('workers')} workers)   bar {POOL_BAR_S:.0f} s   "
            f"ratio {pool_s / POOL_BAR_S:.2f}"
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
        Figure("power.pool_s", pool_s, "s", POOL_BAR_S, "lower"),
        Figure("power.pool_cpu_per_participant_s", cpu / pool.size, "s"),
    ]


if __name__ == "__main__":
    main()
