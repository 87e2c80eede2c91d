"""``swarm-study analyze ROOT --out DIR``: the study's tables, figures and report."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from app.commands.argtypes import integer
from app.commands.progress import ProgressBar


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "analyze",
        help="turn a results root into runs.csv, participants.csv, stats.csv, figures, report.md",
    )
    p.add_argument("root", type=Path, help="results root (the folder with ledger.csv)")
    p.add_argument("--out", required=True, type=Path, help="output folder (created)")
    p.add_argument(
        "--course",
        default="course2",
        help="course of the turn and trajectory figures (default course2, as in the paper)",
    )
    p.add_argument(
        "--participant",
        help="participant of the turn and trajectory figures (default: the representative "
        "one, closest to the median completion-time difference)",
    )
    p.add_argument(
        "--workers",
        type=integer(1, 256),
        default=1,
        help="processes computing run metrics (default 1)",
    )
    p.add_argument(
        "--no-figures",
        action="store_true",
        help="tables and report.md only (the figures are most of the time of a small study)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # Imported here: `swarm-study analyze --help` must not pay for scipy, pandas and matplotlib.
    from core.fsio import staged_dir
    from study.analysis import report

    t0 = time.perf_counter()
    # Written into a staging folder beside --out and moved in file by file (os.replace) when
    # all is written: a full disk or a crash leaves no half-written table looking complete.
    with staged_dir(args.out, last=("report.md",)) as stage:
        rep = report.analyze(
            args.root,
            stage,
            progress=None if args.quiet else ProgressBar(),
            trajectory_course=args.course,
            trajectory_participant=args.participant,
            workers=args.workers,
            figures=() if args.no_figures else None,
        )
        files = {name: args.out / Path(path).relative_to(stage) for name, path in rep.files.items()}
    n = len(rep.data.sessions)
    print(
        f"{n} participants, {len(rep.data.runs)} runs analysed in {time.perf_counter() - t0:.1f} s"
    )
    for note in rep.data.notes:
        print(f"  {note}")
    for problem in rep.data.problems:
        print(f"warning: {problem}", file=sys.stderr)
    for name, path in files.items():
        print(f"  {name:24s} {path}")
    return 0
