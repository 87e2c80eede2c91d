"""``swarm-study fit-effects --out FILE.toml``: fit the synthetic participants' parameters.

Without ``--pilot``: to target outcome differences (``--targets paper``, the default, or a
targets file) on training cohorts, then the held-out check on cohorts the fit never saw. With
``--pilot RESULTS_ROOT``: to a lab's pilot participants' per-interface levels, with parameter
draws from bootstrap resamples of the pilot for ``swarm-study power --effects FILE.toml``.
study.synthetic.fit says how (docs/design.md section 14).

Exit status 0: written, the held-out check passed (or was not asked for); 3: written, but the
held-out check missed (the file's ``[fit.check]`` and the printout say where).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from app.commands.argtypes import integer, seed

HELP = "fit the synthetic participants' parameters to target outcomes or to a pilot"
CHECK_MISSED = 3


def cohorts(text: str) -> tuple[str, ...]:
    """Comma-separated ``SEED:N`` cohorts (``11:14,12:14``)."""
    parts = tuple(t.strip() for t in text.split(",") if t.strip())
    for part in parts:
        seed_text, sep, n = part.partition(":")
        if not sep or not seed_text.isdigit() or not n.isdigit():
            raise argparse.ArgumentTypeError(f"expected SEED:N cohorts such as 11:14, got {text!r}")
    if not parts:
        raise argparse.ArgumentTypeError("expected at least one SEED:N cohort")
    return parts


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "fit-effects",
        help=HELP,
        description=(
            "Tunes the operator and responder parameters of each interface (the levers) until "
            "synthetic training cohorts show the targets: the paper's results (default), a "
            "targets file, or the per-interface levels of a lab's pilot (--pilot). Then checks "
            "the fit on held-out cohorts (resampled 14-participant studies with the study's "
            "own tests) and writes an effects file for demo and power."
        ),
    )
    p.add_argument("--out", required=True, type=Path, help="the effects file to write (.toml)")
    p.add_argument(
        "--targets", default="paper", metavar="paper|FILE.toml",
        help="what to fit: the paper's results (default) or a targets file",
    )  # fmt: skip
    p.add_argument(
        "--pilot", type=Path, metavar="RESULTS_ROOT",
        help="fit to the pilot participants of this results root instead of --targets",
    )  # fmt: skip
    p.add_argument(
        "--base", help="effects the levers start from (default: the targets' base; with "
        "--pilot: paper)",
    )  # fmt: skip
    p.add_argument(
        "--levers", help="with --pilot: comma-separated pilot levers (default all: pace, "
        "gate_aim_sd_m, drift_lat, drift_vert, exertion)",
    )  # fmt: skip
    p.add_argument("--draws", type=integer(0, 1000), default=20,
                   help="with --pilot: bootstrap parameter draws (default 20)")  # fmt: skip
    p.add_argument("--training", type=cohorts,
                   help="training cohorts SEED:N,... (default: the targets'; pilot 11:14)")  # fmt: skip
    p.add_argument(
        "--held-out", type=cohorts, help="held-out cohorts SEED:N,... (default: the targets')"
    )
    p.add_argument("--none-held-out", type=cohorts,
                   help="the held-out cohort under 'none' (default: the targets')")  # fmt: skip
    p.add_argument("--no-check", action="store_true", help="skip the held-out check")
    p.add_argument("--studies", type=integer(10, 100_000), default=200,
                   help="studies of the held-out check (default 200)")  # fmt: skip
    p.add_argument("--max-evaluations", type=integer(1, 1000),
                   help="evaluations that fly participants, at most (default: the targets')")  # fmt: skip
    p.add_argument("--seed", type=seed, default=0, help="seed of resampling and bootstrap")
    p.add_argument("--workers", type=integer(0, 256), default=0,
                   help="worker processes (default: CPUs)")  # fmt: skip
    p.add_argument(
        "--cache", type=Path,
        help="folder that keeps flown blocks between runs (default: none kept)",
    )  # fmt: skip
    p.add_argument("--force", action="store_true", help="replace an existing --out file")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=run)


def _progress(quiet: bool):
    if quiet:
        return None
    from app.commands.power import ProgressBar

    return ProgressBar()


def run(args: argparse.Namespace) -> int:
    # Imported here: `swarm-study fit-effects --help` must not pay for the simulation.
    import dataclasses

    from core.errors import ConfigError
    from study.synthetic import fit

    out: Path = args.out
    if out.suffix != ".toml":
        raise ConfigError("--out", f"the effects file must end in .toml, got {out}")
    if out.exists() and not args.force:
        raise ConfigError("--out", f"{out} exists; choose another file or pass --force")
    if not out.parent.is_dir():
        raise ConfigError("--out", f"{out.parent} is not a folder")
    say = (lambda line: None) if args.quiet else (lambda line: print(line, file=sys.stderr))
    if args.pilot is not None:
        spec = fit.pilot_spec(
            fit.pilot_levers(args.levers.split(",") if args.levers else None),
            args.base or "paper",
            [fit.Cohort.parse(c) for c in (args.training or ("11:14",))],
        )
    else:
        if args.levers:
            raise ConfigError("--levers", "only with --pilot (a targets file lists its levers)")
        spec = fit.load_spec(args.targets)
        if args.base:
            spec = dataclasses.replace(spec, base=args.base)
    changes: dict[str, object] = {}
    if args.training and args.pilot is None:
        changes["training"] = tuple(fit.Cohort.parse(c) for c in args.training)
    if args.held_out:
        changes["held_out"] = tuple(fit.Cohort.parse(c) for c in args.held_out)
    if args.none_held_out:
        changes["none_held_out"] = fit.Cohort.parse(args.none_held_out[0])
    if args.max_evaluations:
        changes["max_evaluations"] = args.max_evaluations
    if changes:
        spec = dataclasses.replace(spec, **changes)  # type: ignore[arg-type]
    t0 = time.perf_counter()
    pilot = None
    run_settings = fit.RunSettings(protocol=spec.protocol)
    if args.pilot is not None:
        pilot = fit.read_pilot(args.pilot)
        run_settings = fit.RunSettings(protocol=pilot.protocol)
        for problem in pilot.problems:
            say(f"fit-effects: pilot: {problem}")
    evaluator = fit.Evaluator(
        run_settings, workers=args.workers, cache_dir=args.cache, progress=_progress(args.quiet)
    )
    base = fit.resolve_base(spec.base)
    targets = None
    levers = None
    if pilot is not None:
        levers = fit.pilot_levers(args.levers.split(",") if args.levers else None)
        targets = fit.level_targets(pilot.table, levers)
    result = fit.run_fit(spec, evaluator, base, targets, report=say)
    draws: list = []
    if pilot is not None and levers is not None and args.draws:
        draws, _ = fit.bootstrap_draws(result, pilot.table, levers, args.draws, args.seed)
    check = None
    if not args.no_check and spec.held_out:
        say("fit-effects: held-out check")
        check = fit.held_out_check(
            result.effects, spec, evaluator, targets=result.targets, studies=args.studies,
            seed=args.seed,
        )  # fmt: skip
    info = fit.fit_info(
        result, targets_name=str(args.pilot or args.targets), check=check, pilot=pilot,
        draws=len(draws),
    )  # fmt: skip
    name = out.stem
    doc = fit.effects_document(result.effects, name, info, draws)
    what = f"pilot {args.pilot}" if pilot is not None else f"targets {args.targets}"
    header = (
        f"Written by `swarm-study fit-effects` ({what}).\n"
        "The [fit] table records how: the training and held-out cohorts, the levers, the targets."
    )
    fit.write_effects(out, doc, header)
    print_result(result, check, draws, time.perf_counter() - t0)
    print(f"effects: {out}")
    if check is not None and not check.passed:
        return CHECK_MISSED
    return 0


def print_result(result, check, draws, wall_s: float) -> None:
    from study.synthetic import fit

    flag = "converged" if result.converged else "NOT converged"
    print(
        f"fit-effects: {flag} after {result.evaluations} evaluations that flew participants "
        f"({len(result.history)} in all), {wall_s:.0f} s; training "
        + ", ".join(f"seed {c.seed} x {c.participants}" for c in result.spec.training)
    )
    print(f"{'target':24s} {'kind':10s} {'value':>9s} {'achieved':>9s} {'resid':>6s}")
    for row in result.summary_rows():
        mark = "" if row["hard"] else " (soft)"
        print(
            f"{row['target']:24s} {row['kind']:10s} {row['value']:9.3f} {row['achieved']:9.3f} "
            f"{row['residual']:+6.2f}{mark}"
        )
    print(f"{'lever':34s} {'start':>9s} {'fitted':>9s}")
    for key, v in result.values.items():
        print(f"{key:34s} {result.start[key]:9.4g} {v:9.4g}")
    if draws:
        import numpy as np

        print(f"parameter draws: {len(draws)} (bootstrap of the pilot); 10-90 % of each lever:")
        for lv in result.spec.levers:
            vals = np.array([lv.get(d) for d in draws])
            print(f"  {lv.key:32s} {np.quantile(vals, 0.1):9.4g} .. {np.quantile(vals, 0.9):9.4g}")
    if check is not None:
        none = f", none: seed {check.none_cohort['seed']}" if check.none_cohort else ""
        print(
            f"held-out check: {check.studies} studies of {check.participants} from "
            + ", ".join(f"seed {c['seed']} x {c['participants']}" for c in check.cohorts)
            + f"{none}; effects detected in >= {fit.DETECT_AT_LEAST:.0%}, nulls and every "
            f"outcome under none rejected in <= {fit.REJECT_AT_MOST:.0%}"
        )
        print(f"{'outcome':24s} {'claim':7s} {'rate':>6s} {'none':>6s}  ok")
        for r in check.rows:
            none_rate = r.get("rate_none")
            print(
                f"{r['outcome']:24s} {r['claim'] or '-':7s} {r['rate']:6.3f} "
                f"{'' if none_rate is None else f'{none_rate:6.3f}':>6s}  {'yes' if r['ok'] else 'NO'}"
            )
        print("held-out check: " + ("passed" if check.passed else f"{len(check.misses)} missed"))
