"""``swarm-study metrics RUN_DIR [--json]``: the per-run metrics of one run folder."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("metrics", help="print the per-run metrics of a run folder")
    p.add_argument(
        "run_dir", type=Path, help="run folder (with meta.json, samples.csv, events.csv)"
    )
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=run)


def _fmt(v: object, digits: int) -> str:
    if v is None:
        return "n/a"
    if digits == 0:
        return str(v)
    return f"{float(v):.{digits}f}"  # type: ignore[arg-type]


def run(args: argparse.Namespace) -> int:
    # Imported here: `swarm-study metrics --help` must not pay for pandas.
    from study.analysis.metrics import COMMANDS, METRICS, compute_metrics

    m = compute_metrics(args.run_dir)
    if args.json:
        print(json.dumps(m.to_dict(), indent=2))
        return 0
    info = m.run
    print(
        f"{args.run_dir}: {info.get('interface')} on {info.get('course')}, "
        f"outcome {info.get('outcome')}, {info.get('gates_crossed')} gates, "
        f"{info.get('stars_collected')}/{info.get('stars_total')} stars"
    )
    for metric in METRICS:
        value = _fmt(getattr(m, metric.key), metric.digits)
        print(f"  {metric.label:28s} {value} {metric.unit}".rstrip())
    names = {"fwd": "fwd", "lat": "lat", "vert": "vert", "yaw": "yaw", "rho": "rho"}
    print("  Co-change (% of active control time):")
    for key, v in m.co_change_pct.items():
        print(f"    {key:10s} {_fmt(v, 1)}")
    print(
        "  Single-command activity (%): "
        + ", ".join(f"{names[c]} {_fmt(m.change_pct.get(c), 1)}" for c in COMMANDS)
    )
    if info.get("truncated"):
        print("  note: a torn last line was dropped (the writer was killed)")
    return 0
