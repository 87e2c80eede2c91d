"""``python -m benchmarks [NAME ...]``: run every benchmark module (or the named ones).

Each module in ``BENCHES`` exposes ``main() -> list[Figure]``: it prints its figures as it always
has and returns them as data (:mod:`benchmarks.results`). This writes them to ``--out``
(``bench-results.json``), prints them as a table, and exits 1 when a figure misses its bar or a
benchmark fails. With ``--baseline`` it also compares each ratio with the stored one and exits 1
when one got worse by more than ``--tolerance`` (``make bench-check``); ``--compare RESULTS``
does only that for an earlier run's results, and ``--write-baseline`` stores this run's ratios.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path

from benchmarks.results import (
    DEFAULT_TOLERANCE,
    BenchError,
    Figure,
    baseline_of,
    compare,
    comparison_table,
    failures,
    figures_table,
    read_figures,
    write_results,
)

BENCHES = [
    "bench_cli",
    "bench_first_start",
    "bench_sim",
    "bench_render",
    "bench_demo",
    "bench_synthetic",
    "bench_runloop",
    "bench_loop",
    "bench_memory",
    "bench_power",
]


def run_benches(
    names: Sequence[str], load: Callable[[str], object] = importlib.import_module
) -> tuple[list[Figure], list[BenchError]]:
    """Run the named modules in turn; one that raises is recorded and the others still run."""
    figures: list[Figure] = []
    errors: list[BenchError] = []
    for name in names:
        print(f"== {name} ==", flush=True)
        t0 = time.perf_counter()
        try:
            mod = load(f"benchmarks.{name}")
            got = mod.main()  # type: ignore[attr-defined]
            if not isinstance(got, list) or not all(isinstance(f, Figure) for f in got):
                raise TypeError(f"{name}.main() must return a list of Figure, got {got!r}")
            figures.extend(got)
        except Exception as exc:  # noqa: BLE001 - a broken benchmark fails the run; the rest go on
            traceback.print_exc()
            errors.append(BenchError(name, f"{type(exc).__name__}: {exc}"))
        print(f"-- {name}: {time.perf_counter() - t0:.1f} s\n", flush=True)
    return figures, errors


def write_baseline(path: Path, figures: Sequence[Figure]) -> None:
    """Store the ratios of ``figures`` in ``path``, keeping those of benchmarks not run now,
    each entry's own tolerance and the file's notes."""
    doc = baseline_of(figures)
    if path.exists():
        old = json.loads(path.read_text(encoding="utf-8"))
        ratios = old.get("ratios", {})
        for name, entry in doc["ratios"].items():
            if "tolerance" in ratios.get(name, {}):
                entry["tolerance"] = ratios[name]["tolerance"]
        doc["ratios"] = {**ratios, **doc["ratios"]}
        if "notes" in old:
            doc["notes"] = old["notes"]
    path.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n", encoding="utf-8")


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.split("\n")[0])
    p.add_argument("names", nargs="*", metavar="NAME", help=f"benchmarks (default: {BENCHES})")
    p.add_argument(
        "--out", type=Path, default=Path("bench-results.json"), help="results JSON to write"
    )
    p.add_argument("--baseline", type=Path, help="baseline JSON of ratios to compare with")
    p.add_argument(
        "--tolerance",
        type=float,
        default=DEFAULT_TOLERANCE,
        help=f"how much worse than the baseline a ratio may get (default {DEFAULT_TOLERANCE})",
    )
    p.add_argument(
        "--compare", type=Path, metavar="RESULTS", help="run nothing; check this results JSON"
    )
    p.add_argument("--write-baseline", type=Path, metavar="PATH", help="store this run's ratios")
    args = p.parse_args(argv)
    unknown = sorted(set(args.names) - set(BENCHES))
    if unknown:
        p.error(f"unknown benchmark(s) {unknown}; choose from {BENCHES}")
    if args.compare and not args.baseline:
        p.error("--compare needs --baseline")
    return args


def verdict(
    figures: Sequence[Figure],
    errors: Sequence[BenchError],
    baseline: dict[str, object] | None,
    tolerance: float,
) -> int:
    """Print the figures (and the comparison) and return the exit code: 0 only if all is well."""
    print(figures_table(figures))
    code = 0
    for e in errors:
        print(f"benchmark {e.bench} failed: {e.error}")
        code = 1
    missed = failures(figures)
    if missed:
        print(f"{len(missed)} figure(s) miss their bar: {', '.join(f.name for f in missed)}")
        code = 1
    if baseline is not None:
        comparisons = compare(figures, baseline, tolerance)
        print(f"\ncompared with the baseline (tolerance {100 * tolerance:.0f}%):")
        print(comparison_table(comparisons))
        worse = [c.name for c in comparisons if c.regressed]
        if worse:
            print(f"{len(worse)} ratio(s) worse than the baseline: {', '.join(worse)}")
            code = 1
    print("bench: ok" if code == 0 else "bench: FAILED")
    return code


def main(argv: Sequence[str]) -> int:
    args = parse_args(argv)
    baseline = None
    if args.baseline is not None:
        baseline = json.loads(args.baseline.read_text(encoding="utf-8"))
    if args.compare is not None:
        return verdict(read_figures(args.compare), [], baseline, args.tolerance)
    figures, errors = run_benches(args.names or BENCHES)
    write_results(args.out, figures, errors)
    print(f"results: {args.out}")
    if args.write_baseline is not None:
        write_baseline(args.write_baseline, figures)
        print(f"baseline written: {args.write_baseline}")
    return verdict(figures, errors, baseline, args.tolerance)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
