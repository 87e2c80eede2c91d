"""``swarm-study power --participants 8,10,14,20 --studies 200 --out DIR``: a power analysis.

Simulates (or reuses) a pool of synthetic participants, resamples studies of each size from it
and writes ``power.csv``, ``power.png``/``.pdf`` and ``power.json`` to DIR (study.synthetic.power says
how, and how the pool size bounds the estimate).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from app.commands.argtypes import integer, number, seed
from app.commands.progress import ProgressBar

HELP = "estimate the power of the study's tests from a pool of synthetic participants"


def sizes(text: str) -> tuple[int, ...]:
    """A comma-separated list of sample sizes, each 2..999 (``8,10,14,20``)."""
    parse = integer(2, 999)
    parts = [t for t in text.split(",") if t.strip()]
    if not parts:
        raise argparse.ArgumentTypeError(f"expected sizes such as 8,10,14,20, got {text!r}")
    return tuple(sorted(set(parse(t) for t in parts)))


def courses(text: str) -> tuple[str, str]:
    parts = tuple(t.strip() for t in text.split(","))
    if len(parts) != 2 or not all(parts):
        raise argparse.ArgumentTypeError(f"expected two course ids A,B, got {text!r}")
    return parts[0], parts[1]


def scheduler(text: str) -> str:
    """A dask scheduler address (``tcp://host:8786``)."""
    from core.errors import ConfigError
    from study.synthetic.cluster import check_scheduler

    try:
        return check_scheduler(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(exc.message) from None


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "power",
        help=HELP,
        description=(
            "Simulates a pool of synthetic participants once (cached in --pool), then resamples "
            "studies of each size from it (without replacement) and runs the exact Wilcoxon + "
            "Holm pipeline on each: per outcome and size, the fraction of studies that detect "
            "the planted effect and the 95 % interval the pool size allows. The studies share "
            "the pool's participants, so they are worth at most 1/(1/S + N/P) independent "
            "studies (Hoeffding's bound for a U-statistic of degree N over P participants): "
            "that interval is the Wilson interval with this count, much wider than the Monte "
            "Carlo interval over the S studies (also in power.csv), and only a larger pool "
            "narrows it. Sizes N >= the pool size are left out (every study would be the same "
            "participants); a pool smaller than 5x the largest N is warned about. "
            "docs/design.md section 13 gives the method."
        ),
    )
    p.add_argument(
        "--participants", type=sizes, default=(8, 10, 14, 20),
        help="study sizes, comma-separated (default 8,10,14,20)",
    )  # fmt: skip
    p.add_argument("--studies", type=integer(1, 100_000), default=200,
                   help="studies per size (default 200)")  # fmt: skip
    p.add_argument(
        "--pool-size", type=integer(2, 999), default=None,
        help="synthetic participants in the pool (default 5x the largest study size)",
    )  # fmt: skip
    p.add_argument(
        "--pool", type=Path, help="pool folder, reused when it matches (default OUT/pool)"
    )
    p.add_argument("--seed", type=seed, default=0, help="random seed, 0..2**32-1 (default 0)")
    p.add_argument("--alpha", type=number(0, 1, lo_open=True, hi_open=True), default=0.05,
                   help="significance level of the Holm-adjusted p (default 0.05)")  # fmt: skip
    p.add_argument(
        "--effects", help="planted effects: paper, none or FILE.toml (study.synthetic.effects)"
    )
    p.add_argument("--courses", type=courses, default=("course1", "course2"),
                   help="the two recorded courses (default course1,course2)")  # fmt: skip
    p.add_argument(
        "--practice-course", default="practice", help="practice course (default practice)"
    )
    p.add_argument("--workers", type=integer(0, 256), default=0,
                   help="worker processes for the pool (default: CPUs)")  # fmt: skip
    p.add_argument("--verify", type=integer(0, 1000), default=1,
                   help="studies per size also checked against the report's statistics (default 1)")  # fmt: skip
    p.add_argument(
        "--scheduler", type=scheduler, metavar="tcp://HOST:PORT",
        help="simulate the pool on this dask.distributed cluster (default: worker processes "
        "here); the workers need this swarm-study installed",
    )  # fmt: skip
    p.add_argument("--keep-runs", action="store_true", help="keep the pool's run folders (large)")
    p.add_argument("--out", required=True, type=Path, help="output folder (created)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # Imported here: `swarm-study power --help` must not pay for the simulation and pandas.
    from core.fsio import dumps_json, staged_dir
    from study.synthetic import power

    progress = None if args.quiet else ProgressBar()
    pool_dir = args.pool if args.pool is not None else args.out / "pool"
    pool_size = args.pool_size or power.POOL_FACTOR * max(args.participants)
    study_sizes, left_out = power.usable_sizes(args.participants, pool_size)
    if left_out:
        shown = ", ".join(f"N={n}" for n in left_out)
        print(f"warning: {shown} left out: a pool of {pool_size} cannot estimate studies of "
              "its size or larger (every study would be the same participants)",
              file=sys.stderr)  # fmt: skip
    if not study_sizes:
        print(f"swarm-study power: error: no study size below the pool size {pool_size}; "
              "give a larger --pool-size", file=sys.stderr)  # fmt: skip
        return 2
    small = power.pool_warning(pool_size, study_sizes)
    if small:
        print(f"warning: {small}", file=sys.stderr)
    pool_settings = power.PoolSettings(
        size=pool_size, seed=args.seed, recorded_courses=args.courses,
        practice_course=args.practice_course, effects=args.effects, workers=args.workers,
    )  # fmt: skip
    settings = power.PowerSettings(
        sizes=study_sizes, studies=args.studies, seed=args.seed, alpha=args.alpha,
        verify=args.verify,
    )  # fmt: skip
    t0 = time.perf_counter()
    pool = power.ensure_pool(
        pool_dir, pool_settings, progress, keep_runs=args.keep_runs, scheduler=args.scheduler
    )
    if pool.folder is not None and pool.folder != pool_dir:
        # the pool in --pool did not validate (logged with the reason): it was left as it was
        print(f"power: {pool_dir} holds a pool that does not validate; built a new pool in "
              f"{pool.folder}", file=sys.stderr)  # fmt: skip
        pool_dir = pool.folder
    t1 = time.perf_counter()
    planted, source = power.planted_from_effects(args.effects)
    draws = power.effects_draws(args.effects)
    per_draw = None
    if draws:
        # A fitted pilot's parameter draws: each study is run in one draw's world.
        result, per_draw = power.estimate_power_draws(
            pool.table, draws, settings, planted, source, progress=progress
        )
    else:
        result = power.estimate_power(pool.table, settings, planted, source, progress=progress)
    t2 = time.perf_counter()
    title = f"{args.studies} studies per size from a pool of {pool.size} synthetic participants"
    with staged_dir(args.out) as stage:
        (stage / "power.csv").write_text(
            result.to_csv(index=False, lineterminator="\n"), encoding="utf-8"
        )
        if per_draw is not None:
            (stage / "power_draws.csv").write_text(
                per_draw.to_csv(index=False, lineterminator="\n"), encoding="utf-8"
            )
        power.figure_power(result, stage / "power.png", title)
        doc = {
            "synthetic": True,
            "pool": str(pool_dir),
            "pool_manifest": pool.manifest,
            "settings": {
                "sizes": list(settings.sizes),
                "studies": settings.studies,
                "seed": settings.seed,
                "alpha": settings.alpha,
                "verify": settings.verify,
                "left_out": list(left_out),
            },
            "pool_s": round(t1 - t0, 3),
            "power_s": round(t2 - t1, 3),
            "caveat": power.caveat(result),
            "warnings": [w for w in (small,) if w],
            "draws": draws,
        }
        (stage / "power.json").write_text(dumps_json(doc, "power.json", indent=2) + "\n", "utf-8")
    first = result.drop_duplicates("outcome").set_index("outcome")
    cells = {
        (r.outcome, r.participants): f"{r.power:.2f} [{r.pool_ci_low:.2f},{r.pool_ci_high:.2f}]"
        for r in result.itertuples()
    }
    print(
        f"power: studies detecting the planted effect (Holm within family, alpha {args.alpha:g}) "
        f"[the 95 % interval a pool of {pool.size} allows]; planted + body higher, - lower, "
        "0 none (then the rejection rate)"
    )
    print(
        f"{'outcome':24s} {'planted':13s}" + "".join(f"{'N=' + str(n):>18s}" for n in study_sizes)
    )
    for key in dict.fromkeys(result["outcome"]):
        sign = {1: "+", -1: "-", 0: "0"}[int(first.loc[key, "planted"])]
        what = f"{sign} {first.loc[key, 'planted_source']}"
        print(f"{key:24s} {what:13s}" + "".join(f"{cells[key, n]:>18s}" for n in study_sizes))
    if draws:
        print(
            f"The effects carry {draws} parameter draws (a pilot's bootstrap): each study is "
            "run under one draw; the table is the mean over the draws, power.csv gives the "
            "10-90 % of the draws' powers (draw_power_p10, _p90) and power_draws.csv each draw."
        )
        spread = result.pivot(index="outcome", columns="participants",
                              values=["draw_power_p10", "draw_power_p90"])  # fmt: skip
        spread = spread.reindex(list(dict.fromkeys(result["outcome"])))
        print(
            f"{'10-90 % over the draws':38s}"
            + "".join(f"{'N=' + str(n):>13s}" for n in study_sizes)
        )
        for key in spread.index:
            span = "".join(
                f"{spread.loc[key, ('draw_power_p10', n)]:6.2f}-{spread.loc[key, ('draw_power_p90', n)]:<6.2f}"
                for n in study_sizes
            )
            print(f"{key:38s} {span}")
    print(power.caveat(result))
    built = f"built in {t1 - t0:.1f} s" if pool.built else "reused from its cache"
    print(f"pool: {pool_dir} ({pool.size} participants; {built}); "
          f"{args.studies} studies x {len(settings.sizes)} sizes in {t2 - t1:.1f} s")  # fmt: skip
    names = ["power.csv", "power.png", "power.pdf", "power.json"]
    if per_draw is not None:
        names.insert(1, "power_draws.csv")
    for name in names:
        print(f"  {args.out / name}")
    return 0
