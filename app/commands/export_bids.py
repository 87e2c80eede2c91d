"""``swarm-study export-bids ROOT --out DIR``: the results root as a BIDS dataset."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export-bids",
        help="export a results root as a BIDS dataset (beh, motion, phenotype)",
        description="Writes a BIDS dataset (pseudonymous sub-01... labels; the sidecars are the "
        "data dictionary) from the results root. Withdrawn participants are left out; the "
        "results root is only read, but for bids-labels.json, which keeps each participant's "
        "sub- label across exports.",
    )
    p.add_argument("root", type=Path, help="results root (the folder with ledger.csv)")
    p.add_argument("--out", required=True, type=Path, help="output folder (new or empty)")
    p.add_argument(
        "--practice",
        action="store_true",
        help="also export each block's free practice and practice traversal",
    )
    p.add_argument(
        "--comments",
        action="store_true",
        help="also export the final free-text comments (they may identify a person)",
    )
    p.add_argument(
        "--key",
        type=Path,
        help="write the participant-id -> sub label key to this CSV (outside --out; new file)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # Imported here: `swarm-study --help` must not pay for pandas.
    from app.commands.progress import ProgressBar
    from study.export.bids import check_key_path, export_bids, write_key

    if args.key is not None:
        check_key_path(args.out, args.key)
    t0 = time.perf_counter()
    res = export_bids(
        args.root,
        args.out,
        include_practice=args.practice,
        include_comments=args.comments,
        progress=None if args.quiet else ProgressBar(),
    )
    if args.key is not None:
        write_key(res, args.key)
    print(
        f"{len(res.subjects)} participants, {len(res.runs)} runs, {len(res.files)} files "
        f"exported to {args.out} in {time.perf_counter() - t0:.1f} s"
    )
    if args.key is not None:
        print(f"key: {args.key}")
    for problem in res.problems:
        print(f"warning: {problem}", file=sys.stderr)
    return 0
