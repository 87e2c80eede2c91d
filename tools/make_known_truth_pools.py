"""Regenerate the cached pools of the known-truth tests (``tests/study/data/known_truth/``; a
developer tool, not used at run time).

Each pool is participants 1..70 of the synthetic pool of one seed (the held-out cohorts of the
shipped ``paper`` preset's fit: seed 1001 under ``paper``, seed 1002 under ``none``), computed
with :class:`study.synthetic.fit.Evaluator`, whose tables equal ``swarm-study power``'s pools
(tests/study/test_fit.py). The files hold the participant table's study measures
(``<name>.csv``) and what made them (``<name>.json``: seed, size, the effects' parameters, the
software and the table's SHA-256). ``tests/study/test_operators_study.py`` reads them, and
re-simulates two participants of each to show they are still what the code makes; when that
test says a pool is stale (the synthetic participants or a preset changed), run::

    python tools/make_known_truth_pools.py [--cache DIR] [--workers N]

(about 140 participants: ten minutes on two idle cores, more on a busy machine).
"""

from __future__ import annotations

import argparse
import hashlib
import logging
from datetime import UTC, datetime
from pathlib import Path

OUT = Path(__file__).resolve().parents[1] / "tests" / "study" / "data" / "known_truth"
POOLS = {"paper": (1001, 70), "none": (1002, 70)}
KEEP = ("participant", "interface", "block")

log = logging.getLogger("make_known_truth_pools")


def write_pool(name: str, seed: int, size: int, evaluator, out: Path = OUT) -> Path:  # type: ignore[no-untyped-def]
    from core.fsio import atomic_write_json, atomic_write_text
    from sim.provenance import software_info
    from study.analysis.stats import MEASURES
    from study.synthetic import fit
    from study.synthetic.effects import load

    effects = load(name)
    table = evaluator.table(effects, [fit.Cohort(seed, size)])
    table = table[[*KEEP, *(o.key for o in MEASURES)]]
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / f"{name}.csv"
    text = table.to_csv(index=False, lineterminator="\n")
    atomic_write_text(csv_path, text)
    atomic_write_json(
        out / f"{name}.json",
        {
            "kind": "swarm-study known-truth pool",
            "synthetic": True,
            "effects": name,
            "seed": seed,
            "participants": size,
            "parameters": effects.to_dict(),
            "software": software_info(),
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "csv": csv_path.name,
            "csv_sha256": hashlib.sha256(text.encode()).hexdigest(),
        },
    )
    return csv_path


def main(argv: list[str] | None = None) -> int:
    from study.synthetic import fit

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache", type=Path, help="the fit's block cache to reuse")
    parser.add_argument("--workers", type=int, default=0, help="worker processes (default CPUs)")
    parser.add_argument("--only", choices=sorted(POOLS), help="one pool only")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    evaluator = fit.Evaluator(workers=args.workers, cache_dir=args.cache)
    for name, (seed, size) in POOLS.items():
        if args.only and name != args.only:
            continue
        path = write_pool(name, seed, size, evaluator)
        log.info("%s: %d participants of seed %d -> %s", name, size, seed, path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
