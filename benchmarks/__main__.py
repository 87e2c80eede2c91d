"""``python -m benchmarks [NAME ...]``: run every benchmark module (or the named ones).

Each module in ``BENCHES`` exposes ``main() -> None`` that prints its figures and, where
DESIGN.md section 11 sets a bar, the measured value as a ratio of that bar.
"""

from __future__ import annotations

import importlib
import sys
import time

BENCHES = ["bench_sim", "bench_render", "bench_demo", "bench_runloop", "bench_loop"]


def main(argv: list[str]) -> int:
    names = argv or BENCHES
    for name in names:
        mod = importlib.import_module(f"benchmarks.{name}")
        print(f"== {name} ==", flush=True)
        t0 = time.perf_counter()
        mod.main()
        print(f"-- {name}: {time.perf_counter() - t0:.1f} s\n", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
