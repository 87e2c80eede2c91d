"""``swarm-study demo [--participants 14] [--seed S] [--effects paper|none|FILE.toml] --out DIR``:
a whole synthetic study whose known truth is the effects (study.synthetic.effects)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from app.commands.argtypes import integer, seed
from app.commands.progress import ProgressBar


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="run the whole protocol with synthetic participants, then analyse it",
        description=(
            "Registers synthetic participants in DIR/participants, runs the whole protocol "
            "through the synthetic body and transmitter participants (calibration, practice, "
            "recorded runs, questionnaires; every file marked synthetic) and writes the "
            "analysis to DIR/report."
        ),
    )
    p.add_argument("--participants", type=integer(1, 999), default=14, help="how many (default 14)")
    p.add_argument("--seed", type=seed, default=0, help="random seed, 0..2**32-1 (default 0)")
    p.add_argument(
        "--workers", type=integer(0, 256), default=0, help="worker processes (default: CPUs)"
    )
    p.add_argument(
        "--effects",
        default="paper",
        metavar="paper|none|FILE.toml",
        help=(
            "the known truth: 'paper' (default: the operator models that reproduce the "
            "paper's effects and nulls), 'none' (both interfaces share one operator: no "
            "difference is planted) or a TOML file of parameters (see study/synthetic/effects.py)"
        ),
    )
    p.add_argument(
        "--settings",
        type=Path,
        help="lab settings file: its [protocol] courses and [sim] constants fly the study",
    )
    p.add_argument("--out", required=True, type=Path, help="output folder (new or empty)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # Imported here: `swarm-study demo --help` must not pay for the study and its analysis.
    from core.errors import ConfigError
    from study.synthetic.demo import DemoSettings, run_demo
    from study.synthetic.effects import load

    try:
        effects = load(args.effects)
    except ConfigError as exc:
        print(f"swarm-study demo: --effects: {exc}", file=sys.stderr)
        return 2
    settings = DemoSettings(
        participants=args.participants, seed=args.seed, workers=args.workers, effects=effects
    )
    if args.settings is not None:
        from study.labsettings import load as load_settings

        s = load_settings(args.settings)  # a bad key: one error line (app.cli), nothing written
        settings = dataclasses.replace(
            settings, protocol=s.protocol, sim=s.sim, lab_settings=s.provenance()
        )
    res = run_demo(args.out, settings, progress=None if args.quiet else ProgressBar())
    outcomes = ", ".join(f"{k} {v}" for k, v in sorted(res.run_outcomes.items()))
    print(
        f"{len(res.participants)} synthetic participants, {res.runs} runs ({outcomes}) in "
        f"{res.study_s:.1f} s; analysis {res.analysis_s:.1f} s; total {res.wall_s:.1f} s"
    )
    print(f"effects:      {effects.name}")
    print(f"results root: {res.root}")
    print(f"report:       {res.report.files['report']}")
    return 0
