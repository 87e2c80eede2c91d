"""Power analysis (``swarm-study power``): how often would a study of N participants detect the
effect the synthetic participants carry, with the study's own exact Wilcoxon + Holm pipeline?

Why a pool. Simulating a whole study per replicate (200 studies x 4 sizes x 14 participants x 8
runs) would take hours. Instead a **pool** of ``P`` synthetic participants is simulated once
(:func:`build_pool`): each walks the whole protocol as in ``swarm-study demo``
(:func:`study.synthetic.demo.run_participant`: the same device -> mapping -> sim pipeline, the recorded
runs of both interfaces on the recorded courses, and the synthetic responder's NASA-TLX and
SUS), and the analysis's per-participant table
(``participants.csv``: the mean of the two recorded runs per interface, and the questionnaire
scores) is cached on disk as ``pool.csv`` beside a ``manifest.json`` (seed, effects, pool size,
protocol, software version). Each study replicate then **resamples** N of the P participants
(without replacement; only N < P: a study of the whole pool is the same participants every
time, its power 0 or 1), runs the exact signed-rank test
of every measure and Holm's adjustment within each family, and counts a *detection* when the
Holm-adjusted p is below ``alpha`` and the effect points in the planted direction. The unit of
resampling is the participant (both interfaces, both courses together), because the test is
paired: the body and transmitter values of one person belong together.

The test is the study's, exactly. Each measure's per-participant difference is made exact once
for the whole pool with :func:`study.analysis.stats.paired_differences` (the same snapping as
:func:`study.analysis.stats.compare`); a replicate then only needs the doubled average ranks of the
chosen differences and the exact null distribution of ``2 W+`` for that rank pattern, which
depends only on the sizes of the tie groups and is cached (a replicate without ties shares one
distribution per N). The p-value is the same integer count over ``2^m`` as
:func:`study.analysis.stats.signed_rank_test`, and Holm is :func:`study.analysis.stats.holm` over the same
families as :func:`study.analysis.stats.compare`. The first ``verify`` replicates of each size are also
run through :func:`study.analysis.stats.compare` on the resampled participant table, and any difference
in p or Holm p stops the analysis (:class:`PowerCheckError`): a change in the statistics cannot
silently leave this fast path behind.

What a planted effect is. With a planted direction per measure (+1: body larger, -1: body
smaller, 0: none), power is the fraction of studies that detect it; for a planted null it is the
fraction that reject in either direction (the familywise-adjusted type I error, at most
``alpha`` when the synthetic participants really carry no effect there). The ``paper`` effects
(study.synthetic.effects) are built to reproduce the paper's results, so they plant the paper's
directions and nulls (:data:`PAPER_DIRECTIONS`); ``none`` plants no effect anywhere. The effects
are mechanisms, not outcome offsets, so a planted null that is rejected often says the
synthetic participants differ where the paper found no difference. Where nothing is planted (an
effects file, the measures the paper gives no direction for), the planted direction is the one
the pool itself shows (the sign of W+ - W- over all P participants): the pool is the
population the replicates are drawn from, so that is the effect they can detect.

How the pool size bounds the estimate. The studies overlap (they share pool participants), so
200 studies are not 200 independent studies of the participant population. The Wilson interval
over the ``S`` studies (``ci_low``, ``ci_high``) is the Monte Carlo uncertainty *given this
pool*. Seen as an estimate for the population the pool was drawn from, the estimate is an
incomplete U-statistic of degree N over P participants, and Hoeffding's (1948) bound
``Var(U) <= (N / P) Var(h)`` with ``Var(h) = power (1 - power)`` gives::

    Var(estimate) <= power (1 - power) (1 / S + N / P)

so it is worth at most ``n_eff = 1 / (1 / S + N / P)`` independent studies (``n_eff`` <= P / N:
a pool of 20 supports at most 2.5 independent studies of 8 participants and 1 of 20). The
``pool_ci_low``/``pool_ci_high`` columns are the Wilson interval with ``n_eff`` in place of S.
Only a bigger pool narrows this interval; more studies do not. This
pool interval is the one the table and the figure show (the Monte Carlo one beside it); the
default pool is :data:`POOL_FACTOR` times the largest N (at 5x, ``n_eff`` <= 5: an interval
about +-0.2 wide at a power of 0.8), and :func:`pool_warning` says so when a pool is smaller.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from core.config import from_table
from core.document import DocumentError, parse_json
from core.errors import ConfigError, SwarmStudyError
from core.fsio import atomic_write_json, atomic_write_text
from core.kinds import Interface
from study.analysis.stats import (
    FAMILY_LABELS,
    MEASURES,
    Measure,
    compare,
    holm,
    paired,
    paired_differences,
    signed_rank_test,
)

log = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]

POOL_CSV = "pool.csv"
MANIFEST = "manifest.json"
POOL_FORMAT = 1
WILSON_Z = 1.959963984540054  # two-sided 95 %
POOL_FACTOR = 5  # the default pool: this many times the largest study size
FAST_M_LIMIT = 60  # nonzero differences up to which the int64 null distribution cannot overflow
POWER_COLUMNS = (
    "outcome",
    "label",
    "family",
    "participants",
    "studies",
    "pool_size",
    "alpha",
    "planted",
    "planted_source",
    "detections",
    "rejections",
    "wrong_direction",
    "power",
    "ci_low",
    "ci_high",
    "n_eff",
    "pool_ci_low",
    "pool_ci_high",
    "median_pairs",
)
"""The columns of ``power.csv``, one row per measure and sample size."""


class PowerCheckError(SwarmStudyError):
    """The fast resampling test disagrees with :func:`study.analysis.stats.compare` on a replicate."""


# ----------------------------------------------------------------------------------------------
# The pool


@dataclass(frozen=True)
class PoolSettings:
    """What a pool is simulated with; the cache is reused only when all of it matches."""

    size: int = 100  # POOL_FACTOR x the default largest study (20)
    seed: int = 0
    recorded_courses: tuple[str, str] = ("course1", "course2")
    practice_course: str = "practice"
    free_practice_s: float = 1.0  # free practice is not analysed; kept short
    effects: str | None = (
        None  # study.synthetic.effects preset name or file (None: the demo's models)
    )
    workers: int = 0  # not part of the identity: results do not depend on it

    def __post_init__(self) -> None:
        if not isinstance(self.size, int) or not 2 <= self.size <= 999:
            raise ConfigError("pool_size", f"must be 2..999, got {self.size!r}")
        if not isinstance(self.seed, int) or not 0 <= self.seed < 2**32:
            raise ConfigError("seed", f"must be 0..2**32-1, got {self.seed!r}")

    def identity(self) -> dict[str, Any]:
        """The fields a cached pool must match (``workers`` does not change the data). The
        effects are compared by their resolved parameters, so an edited effects file (or a
        changed preset) is a different pool."""
        _, params = resolve_effects(self.effects)
        return {
            "size": self.size,
            "seed": self.seed,
            "recorded_courses": list(self.recorded_courses),
            "practice_course": self.practice_course,
            "free_practice_s": self.free_practice_s,
            "effects": params,
            "demo": demo_constants(),
        }


@dataclass(frozen=True)
class PoolManifest:
    """The shape of a pool's ``manifest.json`` (:func:`build_pool` writes it; checked strictly
    when a pool is read back)."""

    format: int
    kind: str
    synthetic: bool
    settings: dict[str, Any]
    version: str
    software: dict[str, Any]
    created: str
    participants: int
    rows: int
    csv: str
    csv_sha256: str
    build_s: float
    # The simulation's summary (simulate_pool_table).
    runs: int = 0
    run_outcomes: dict[str, int] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    simulate_s: float = 0.0
    participant_cpu_s: float = 0.0
    collect_s: float = 0.0
    workers: int = 0
    scheduler: str = ""  # the dask scheduler it was simulated on ("": worker processes here)


@dataclass
class Pool:
    """A cached pool: the per-participant table (two rows per participant) and its manifest."""

    table: pd.DataFrame
    manifest: dict[str, Any]
    folder: Path | None = None
    built: bool = False  # simulated by this call (False: read from the cache)

    @property
    def size(self) -> int:
        return int(self.table["participant"].nunique())


# The adapter to the synthetic participants (study.synthetic.demo, study.synthetic.effects): the only code here
# that knows how they are made.


def resolve_effects(spec: str | None) -> tuple[Any, dict[str, Any] | None]:
    """The demo's effects object for ``spec`` (``paper``, ``none``, an effects file; None: the
    demo's default) and its parameters as data, or (None, None) when the synthetic
    participants of this version take no effects."""
    from study.synthetic.demo import DemoSettings

    if "effects" not in DemoSettings.__dataclass_fields__:
        if spec is not None:
            raise ConfigError("effects", "this version's synthetic participants take no effects")
        return None, None
    from study.synthetic import effects as fx

    eff = fx.load(spec) if spec is not None else DemoSettings().effects
    return eff, eff.to_dict()


def demo_constants() -> dict[str, Any]:
    """The demo's own settings a pool is simulated with (its tick, the run time-out): part of
    the pool's identity, so a pool flown at another tick is not reused."""
    from study.synthetic.demo import DemoSettings

    defaults = DemoSettings()
    return {k: getattr(defaults, k) for k in ("dt", "max_duration_s") if hasattr(defaults, k)}


def pool_demo_settings(settings: PoolSettings) -> Any:
    """The demo settings a pool's participants walk the protocol with (the demo's own, with
    the pool's courses, free practice and effects)."""
    from study.records.protocol import ProtocolSettings
    from study.synthetic.demo import DemoSettings

    protocol = ProtocolSettings(
        practice_course=settings.practice_course, recorded_courses=settings.recorded_courses
    )
    effects, _ = resolve_effects(settings.effects)
    kwargs: dict[str, Any] = {} if effects is None else {"effects": effects}
    return DemoSettings(
        participants=settings.size,
        seed=settings.seed,
        workers=settings.workers,
        free_practice_s=settings.free_practice_s,
        protocol=protocol,
        **kwargs,
    )


@dataclass(frozen=True)
class PoolPart:
    """What one pool participant's task returns (:func:`pool_participant`)."""

    participant: str
    table: pd.DataFrame  # the participant's rows of the analysis's participant table
    runs: int
    run_outcomes: dict[str, int]
    problems: list[str]
    cpu_s: float


def pool_participant(
    number: int, settings: PoolSettings, work: str | None, software: str
) -> PoolPart:
    """Pool participant ``number``: demo participant ``number`` of ``settings.seed``, walked
    through the whole protocol (:func:`study.synthetic.demo.run_participant`) in a results root
    of its own, and its rows of the analysis's participant table
    (:func:`study.analysis.report.collect`). A task of its own, complete in itself: it needs
    nothing from the process that asked for it but its arguments, so it runs on any worker
    (a cluster's included), and running it again gives the same rows.

    The root is ``work`` (kept: ``--keep-runs``) or a temporary folder on the worker (removed).
    The ledger alternates the condition order from the first participant's draw, so
    participant ``number`` of a study gets its order from the registrations before it: the one
    or two before it are registered in this root first (never walked), which gives it the
    order, the assignment and the session of participant ``number`` of the study.
    ``software`` is the asking process's version: a worker running another refuses."""
    from sim.provenance import version
    from study.analysis.report import collect
    from study.records.participants import ResultsRoot
    from study.synthetic.demo import run_participant

    if version() != software:
        raise ConfigError(
            "scheduler", f"a worker runs swarm-study {version()}, this process {software}"
        )
    demo = pool_demo_settings(settings)
    # A temporary root is named after the worker process (a killed worker's is left behind).
    root = (
        Path(work)
        if work is not None
        else Path(tempfile.mkdtemp(prefix=f"swarm-pool-{os.getpid()}-{number}-"))
    )
    try:
        results = ResultsRoot(root)
        config = {"power_pool": settings.identity()}
        pid = f"P{number:02d}"
        before = [number - 1] if number % 2 == 0 else [n for n in (number - 2, number - 1) if n > 0]
        for k in [*before, number]:  # each closed at once: the walk resumes it (writer lock)
            results.register(
                f"P{k:02d}", config=config, protocol=demo.protocol, seed=settings.seed,
                synthetic=True, experimenter="swarm-study power",
            ).close()  # fmt: skip
        done = run_participant(str(root), pid, settings.seed, number, demo)
        data = collect(root)
        table = data.participants[data.participants["participant"] == pid]
        outcomes = {str(getattr(k, "value", k)): int(v) for k, v in done["outcomes"].items()}
        problems = [m for m in data.problems if m.startswith(f"{pid}:") or f" {pid} " in m]
        return PoolPart(
            pid, table.reset_index(drop=True), int(done["runs"]), outcomes, problems,
            float(done["cpu_s"]),
        )  # fmt: skip
    finally:
        if work is None:
            shutil.rmtree(root, ignore_errors=True)


def simulate_pool_table(
    settings: PoolSettings,
    work: Path,
    progress: Progress | None = None,
    scheduler: str | None = None,
    keep_runs: bool = False,
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Walk ``settings.size`` synthetic participants through the whole protocol and return the
    analysis's participant table of all of them and a summary.

    Each participant is a task of its own (:func:`pool_participant`), seeded by ``(seed,
    participant number)`` as in ``swarm-study demo``, so pool participant k is demo
    participant k and the data depend neither on the workers nor on where they run: in worker
    processes here (``settings.workers``) or on the dask cluster at ``scheduler``
    (:mod:`study.synthetic.cluster`). Here each participant's results root is
    ``work/P01``...; on a cluster a temporary folder on its worker. The demo's report figures
    are skipped (they would cost more than the simulation of a small pool). Everything about
    how synthetic people behave stays in study.synthetic.demo and study.synthetic.effects."""
    from sim.provenance import version
    from study.synthetic.cluster import map_tasks

    if scheduler is not None and keep_runs:
        raise ConfigError("keep_runs", "with --scheduler the run folders are on the workers")
    t0 = time.perf_counter()
    numbers = range(1, settings.size + 1)
    pids = [f"P{k:02d}" for k in numbers]
    workers = max(1, min(settings.workers or (os.cpu_count() or 1), len(pids)))

    def relay(i: int, n: int) -> None:
        if progress is not None:
            progress("pool participants", i, n)

    work_of = (lambda k: None) if scheduler is not None else (lambda k: str(work / f"P{k:02d}"))
    parts: list[PoolPart] = map_tasks(
        pool_participant,
        [(k, settings, work_of(k), version()) for k in numbers],
        workers=workers,
        scheduler=scheduler,
        progress=relay,
        names=pids,
    )
    table = pd.concat([part.table for part in parts], ignore_index=True)
    table = table.sort_values(["participant", "interface"]).reset_index(drop=True)
    outcomes: dict[str, int] = {}
    for part in parts:
        for k, v in part.run_outcomes.items():
            outcomes[k] = outcomes.get(k, 0) + v
    summary = {
        "runs": sum(part.runs for part in parts),
        "run_outcomes": outcomes,
        "problems": [m for part in parts for m in part.problems],
        "simulate_s": round(time.perf_counter() - t0, 3),
        "participant_cpu_s": round(sum(part.cpu_s for part in parts), 3),
        "collect_s": 0.0,  # each participant is analysed in its own task
        "workers": workers,
        "scheduler": scheduler or "",
    }
    return table, summary


def _differences(have: Any, want: Any, prefix: str = "") -> list[str]:
    """``key had (asked want)`` for every leaf where two JSON values differ."""
    if isinstance(have, dict) and isinstance(want, dict):
        out = []
        for k in sorted(set(have) | set(want), key=str):
            name = f"{prefix}.{k}" if prefix else str(k)
            out += _differences(have.get(k), want.get(k), name)
        return out
    if have == want:
        return []
    return [f"{prefix} {_short(have)} (asked {_short(want)})"]


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def load_pool(folder: Path | str) -> Pool:
    """The pool cached in ``folder``; a missing or inconsistent pool is a ConfigError."""
    folder = Path(folder)
    man_path, csv_path = folder / MANIFEST, folder / POOL_CSV
    if not man_path.is_file() or not csv_path.is_file():
        raise ConfigError("pool", f"{folder} holds no pool ({MANIFEST} and {POOL_CSV})")
    try:
        manifest = parse_json(man_path.read_bytes())
    except (OSError, DocumentError) as exc:
        raise ConfigError("pool", f"{man_path}: not a JSON manifest ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != POOL_FORMAT:
        raise ConfigError("pool", f"{man_path}: not a pool manifest of format {POOL_FORMAT}")
    try:
        from_table(PoolManifest, manifest)
    except ConfigError as exc:
        raise ConfigError("pool", f"{man_path}: {exc}") from None
    if manifest["csv_sha256"] != _sha256(csv_path):
        raise ConfigError("pool", f"{csv_path} does not match its manifest (changed since built)")
    table = read_pool_table(csv_path)
    check_pool_table(table)
    return Pool(table, manifest, folder)


def read_pool_table(csv_path: Path) -> pd.DataFrame:
    """``pool.csv`` as a table: well-formed CSV, one row per participant and interface, every
    measure of :data:`MEASURES` a numeric column (a lost column would drop its outcome from
    ``power.csv`` without a word)."""
    import csv

    try:
        # round_trip: every value reads back as the float that was written (pandas' default
        # parser may miss by an ulp), so the exact differences are those of the simulated pool.
        table = pd.read_csv(
            csv_path, float_precision="round_trip", dtype={"participant": str, "interface": str}
        )
    except (pd.errors.ParserError, pd.errors.EmptyDataError, csv.Error) as exc:
        why = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        raise ConfigError("pool", f"{csv_path}: not a readable CSV table ({why})") from None
    except (UnicodeDecodeError, ValueError) as exc:
        raise ConfigError("pool", f"{csv_path}: not a pool table ({exc})") from None
    for col in ("participant", "interface"):
        if col not in table.columns:
            raise ConfigError("pool", f"{csv_path}: the pool table has no {col!r} column")
    known = {i.value for i in Interface}
    bad = [v for v in table["interface"] if v not in known]
    if bad:
        raise ConfigError(
            "pool", f"{csv_path}: interface {_short(bad[0])} is not one of {', '.join(known)}"
        )
    dup = table.duplicated(["participant", "interface"])
    if dup.any():
        row = table[dup].iloc[0]
        raise ConfigError(
            "pool",
            f"{csv_path}: participant {row['participant']} has two {row['interface']} rows",
        )
    for o in MEASURES:
        if o.key not in table.columns:
            raise ConfigError("pool", f"{csv_path}: the pool table has no {o.key!r} column")
        column = table[o.key]
        if not pd.api.types.is_numeric_dtype(column) or pd.api.types.is_bool_dtype(column):
            value = next((v for v in column if not _is_number(v)), column.iloc[0])
            raise ConfigError("pool", f"{csv_path}: {o.key}: not a number: {_short(value)}")
        if np.isinf(column.to_numpy(dtype=float)).any():
            raise ConfigError("pool", f"{csv_path}: {o.key}: an infinite value")
    return table


def _is_number(value: Any) -> bool:
    try:
        float(value)
    except (TypeError, ValueError):
        return False
    return True


def check_pool_table(table: pd.DataFrame) -> None:
    """A pool table needs ``participant`` and ``interface`` and at least two participants with
    rows for both interfaces."""
    for col in ("participant", "interface"):
        if col not in table.columns:
            raise ConfigError("pool", f"the pool table has no {col!r} column")
    both = table.groupby("participant")["interface"].nunique()
    if int((both == 2).sum()) < 2:
        raise ConfigError("pool", "the pool needs at least 2 participants with both interfaces")


def ensure_pool(
    folder: Path | str,
    settings: PoolSettings,
    progress: Progress | None = None,
    keep_runs: bool = False,
    scheduler: str | None = None,
) -> Pool:
    """The pool in ``folder`` if it was built with ``settings`` and this software version;
    otherwise build it there when ``folder`` is new or empty. A folder holding another pool (or
    anything else) is never overwritten: that is a ConfigError naming what differs."""
    from sim.provenance import version

    folder = Path(folder)
    if (folder / MANIFEST).exists():
        try:
            pool = load_pool(folder)
        except ConfigError as exc:
            # Never overwritten, never used: the pool is reported and built again beside it.
            new = _free_sibling(folder)
            log.warning("power: %s; building a new pool in %s", exc, new)
            return build_pool(new, settings, progress, keep_runs, scheduler)
        # Compared as JSON values (the manifest's tuples came back as lists).
        want = json.loads(json.dumps({**settings.identity(), "version": version()}))
        have = {**pool.manifest.get("settings", {}), "version": pool.manifest.get("version")}
        diff = _differences(have, want)
        if diff:
            shown = "; ".join(diff[:4]) + (f"; and {len(diff) - 4} more" if len(diff) > 4 else "")
            raise ConfigError(
                "pool", f"{folder} holds a pool built with other settings ({shown}); use another "
                "--pool folder (a pool is never overwritten)",
            )  # fmt: skip
        log.info("power: reusing the pool in %s", folder)
        return pool
    if folder.exists() and any(p for p in folder.iterdir() if not p.name.startswith(".build-")):
        raise ConfigError("pool", f"{folder} is not empty and holds no pool; choose a new folder")
    return build_pool(folder, settings, progress, keep_runs, scheduler)


def _free_sibling(folder: Path) -> Path:
    """``pool-2``, ``pool-3``, ... beside ``folder``: the first that does not exist."""
    n = 2
    while (folder.parent / f"{folder.name}-{n}").exists():
        n += 1
    return folder.parent / f"{folder.name}-{n}"


def build_pool(
    folder: Path | str,
    settings: PoolSettings,
    progress: Progress | None = None,
    keep_runs: bool = False,
    scheduler: str | None = None,
) -> Pool:
    """Simulate a pool into ``folder`` (new or empty): ``pool.csv`` first, ``manifest.json``
    last, so a folder with a manifest holds a whole pool. The synthetic participants' run
    folders are built in a hidden folder inside and removed afterwards (kept as ``runs/`` with
    ``keep_runs``: one results root per participant, ``runs/P01``...): they are large and the
    pool needs only their table. ``scheduler``: simulate on that dask cluster
    (:mod:`study.synthetic.cluster`)."""
    from sim.provenance import software_info

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=".build-", dir=folder))
    t0 = time.perf_counter()
    try:
        table, summary = simulate_pool_table(
            settings, work, progress, scheduler=scheduler, keep_runs=keep_runs
        )
        check_pool_table(table)
        build_s = time.perf_counter() - t0
        csv_path = folder / POOL_CSV
        atomic_write_text(csv_path, table.to_csv(index=False, lineterminator="\n"))
        info = software_info()
        manifest = {
            "format": POOL_FORMAT,
            "kind": "swarm-study power pool",
            "synthetic": True,
            "settings": settings.identity(),
            "version": info["version"],
            "software": info,
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "participants": int(table["participant"].nunique()),
            "rows": len(table),
            "csv": POOL_CSV,
            "csv_sha256": _sha256(csv_path),
            "build_s": round(build_s, 3),
            **summary,
        }
        atomic_write_json(folder / MANIFEST, manifest)
        if keep_runs:
            work.rename(folder / "runs")
    finally:
        if work.exists():
            shutil.rmtree(work, ignore_errors=True)
    pool = load_pool(folder)
    pool.built = True
    return pool


# ----------------------------------------------------------------------------------------------
# The exact test on resampled participants


@functools.lru_cache(maxsize=4096)
def _null_tail(groups: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """For the tie-group sizes ``groups`` (in order of magnitude) of ``m`` nonzero differences:
    the distinct values of ``|2 W+ - m(m+1)/2|`` under the null (ascending) and, for each, how
    many of the ``2^m`` sign assignments reach at least that deviation."""
    r2: list[int] = []
    start = 0
    for g in groups:
        r2 += [2 * start + g + 1] * g  # twice the average of the ranks start+1 .. start+g
        start += g
    m = start
    total = m * (m + 1)
    counts = np.zeros(total + 1, dtype=np.int64)
    counts[0] = 1
    for r in r2:
        shifted = np.zeros_like(counts)
        shifted[r:] = counts[:-r]
        counts = counts + shifted
    s = np.flatnonzero(counts)
    dev = np.abs(s - m * (m + 1) // 2)
    order = np.argsort(dev, kind="stable")
    dev_sorted, c_sorted = dev[order], counts[s][order]
    values, first = np.unique(dev_sorted, return_index=True)
    tail = np.cumsum(c_sorted[::-1])[::-1][first]  # assignments with deviation >= value
    return values, tail


@dataclass
class _MeasureData:
    measure: Measure
    ok: np.ndarray  # (P,) participant has the measure under both interfaces
    sign: np.ndarray  # (P,) int8: sign of body - transmitter (exact)
    code: np.ndarray  # (P,) int64: dense rank of |difference| over the pool (0: zero or none)
    diffs: list[Fraction | None] = field(repr=False, default_factory=list)


class PairedPool:
    """A pool's exact paired differences per measure, ready to test any resample of it."""

    def __init__(self, table: pd.DataFrame, measures: Sequence[Measure] = MEASURES) -> None:
        check_pool_table(table)
        self.table = table
        self.participants: list[str] = sorted(str(p) for p in table["participant"].unique())
        self.size = len(self.participants)
        index = {p: i for i, p in enumerate(self.participants)}
        self.measures: list[_MeasureData] = []
        for o in measures:
            if o.key not in table.columns:
                continue
            pr = paired(table, o.key)
            diffs: list[Fraction | None] = [None] * self.size
            tx = pr[Interface.TRANSMITTER].to_numpy()
            body = pr[Interface.BODY].to_numpy()
            for pid, d in zip(pr.index, paired_differences(tx, body, o.grid), strict=True):
                diffs[index[str(pid)]] = d
            magnitudes = sorted({abs(d) for d in diffs if d is not None and d != 0})
            rank = {v: k for k, v in enumerate(magnitudes, start=1)}
            ok = np.array([d is not None for d in diffs])
            sign = np.array([0 if d is None else (d > 0) - (d < 0) for d in diffs], np.int8)
            code = np.array([0 if not d else rank[abs(d)] for d in diffs], np.int64)
            self.measures.append(_MeasureData(o, ok, sign, code, diffs))
        self.families = _families(table, [md.measure for md in self.measures])
        self.family_index: dict[str, np.ndarray] = {}
        for j, fam in enumerate(self.families):
            self.family_index.setdefault(fam, np.empty(0, np.int64))
            self.family_index[fam] = np.append(self.family_index[fam], j)

    @property
    def keys(self) -> list[str]:
        return [md.measure.key for md in self.measures]

    def test(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The study of the pool participants ``idx`` (duplicates allowed): per measure the
        exact two-sided p, the Holm p within its family, the direction (sign of W+ - W-) and
        the number of pairs."""
        k = len(self.measures)
        p = np.full(k, np.nan)
        direction = np.zeros(k, np.int8)
        pairs = np.zeros(k, np.int64)
        for j, md in enumerate(self.measures):
            sel = idx[md.ok[idx]]
            pairs[j] = n = len(sel)
            if n == 0:
                continue
            sg = md.sign[sel]
            nz = sg != 0
            m = int(nz.sum())
            if m == 0:
                p[j] = 1.0
                continue
            if m > FAST_M_LIMIT:
                res = signed_rank_test([md.diffs[i] for i in sel.tolist()])
                p[j] = res.p
                direction[j] = np.sign(res.w_plus - res.w_minus)
                continue
            codes, signs = md.code[sel][nz], sg[nz]
            _, inverse, counts = np.unique(codes, return_inverse=True, return_counts=True)
            starts = np.cumsum(counts) - counts
            r2 = (2 * starts + counts + 1)[inverse]
            s_plus = int(r2[signs > 0].sum())
            s_minus = int(r2[signs < 0].sum())
            values, tail = _null_tail(tuple(counts.tolist()))
            dev2 = abs(s_plus - m * (m + 1) // 2)
            extreme = int(tail[np.searchsorted(values, dev2, side="left")])
            p[j] = min(1.0, extreme / 2**m)
            direction[j] = (s_plus > s_minus) - (s_plus < s_minus)
        p_holm = np.full(k, np.nan)
        for members in self.family_index.values():
            p_holm[members] = holm(p[members])
        return p, p_holm, direction, pairs

    def resample_table(self, idx: np.ndarray) -> pd.DataFrame:
        """The participant table of the study ``idx``: each chosen pool participant's rows under
        a new id (``R001``...), so that a participant drawn twice counts twice."""
        parts = []
        by_pid = {str(pid): rows for pid, rows in self.table.groupby("participant")}
        for j, i in enumerate(idx.tolist(), start=1):
            rows = by_pid[self.participants[i]].copy()
            rows["participant"] = f"R{j:03d}"
            parts.append(rows)
        return pd.concat(parts, ignore_index=True)

    def verify(self, idx: np.ndarray) -> None:
        """Check :meth:`test` against :func:`study.analysis.stats.compare` on the resampled table."""
        p, p_holm, direction, pairs = self.test(idx)
        ref = compare(self.resample_table(idx), [md.measure for md in self.measures])
        ref = ref.set_index("outcome")
        for j, key in enumerate(self.keys):
            row = ref.loc[key]
            mine = (p[j], p_holm[j], int(pairs[j]))
            theirs = (float(row["p"]), float(row["p_holm"]), int(row["n"]))
            same = all(
                (math.isnan(a) and math.isnan(b)) or a == b
                for a, b in zip(mine[:2], theirs[:2], strict=True)
            )
            rbc = float(row["rank_biserial"])
            dir_ok = int(pairs[j]) == 0 or int(np.sign(rbc)) == int(direction[j])
            if not same or mine[2] != theirs[2] or not dir_ok:
                raise PowerCheckError(
                    f"{key}: the resampling test gives p {mine[0]!r}, Holm p {mine[1]!r}, n "
                    f"{mine[2]}, direction {int(direction[j])}; study.analysis.stats.compare gives "
                    f"{theirs[0]!r}, {theirs[1]!r}, {theirs[2]}, rank-biserial {rbc!r}"
                )


def _families(table: pd.DataFrame, measures: Sequence[Measure]) -> list[str]:
    """Each measure's Holm family as :func:`study.analysis.stats.compare` reports it (run on two
    participants: the family does not depend on the data)."""
    pids = sorted(table["participant"].unique())[:2]
    ref = compare(table[table["participant"].isin(pids)], measures).set_index("outcome")
    return [str(ref.loc[o.key, "family"]) for o in measures]


# ----------------------------------------------------------------------------------------------
# Power


def wilson(k: float, n: float, z: float = WILSON_Z) -> tuple[float, float]:
    """Wilson score interval of ``k`` successes in ``n`` trials (``n`` may be an effective,
    non-integer count); (nan, nan) for n <= 0."""
    if n <= 0:
        return math.nan, math.nan
    ph = min(max(k / n, 0.0), 1.0)
    z2 = z * z
    centre = (ph + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(ph * (1 - ph) / n + z2 / (4 * n * n))
    lo = 0.0 if ph == 0.0 else max(0.0, centre - half)  # the ends are exact, not rounded
    hi = 1.0 if ph == 1.0 else min(1.0, centre + half)
    return lo, hi


def effective_studies(studies: int, participants: int, pool_size: int) -> float:
    """How many independent studies ``studies`` resamples of ``participants`` from a pool of
    ``pool_size`` are worth at most (see the module docstring): 1 / (1/S + N/P)."""
    return 1.0 / (1.0 / studies + participants / pool_size)


@dataclass(frozen=True)
class PowerSettings:
    sizes: tuple[int, ...] = (8, 10, 14, 20)
    studies: int = 200
    seed: int = 0
    alpha: float = 0.05
    verify: int = 1  # replicates per size also run through study.analysis.stats.compare

    def __post_init__(self) -> None:
        if not self.sizes or any(not isinstance(n, int) or not 2 <= n <= 999 for n in self.sizes):
            raise ConfigError("participants", f"sizes must be 2..999, got {self.sizes!r}")
        if not isinstance(self.studies, int) or not 1 <= self.studies <= 100_000:
            raise ConfigError("studies", f"must be 1..100000, got {self.studies!r}")
        if not 0 < self.alpha < 1:
            raise ConfigError("alpha", f"must be in (0, 1), got {self.alpha!r}")
        if not isinstance(self.verify, int) or self.verify < 0:
            raise ConfigError("verify", f"must be >= 0, got {self.verify!r}")


def study_indices(pool_size: int, participants: int, studies: int, seed: int) -> np.ndarray:
    """The pool participants of each study, (studies, participants), drawn without
    replacement (``participants`` < ``pool_size``): seeded by ``(seed, participants)`` so one
    size's studies do not depend on which other sizes are asked for."""
    if not 0 < participants < pool_size:
        raise ConfigError(
            "participants",
            f"a study of {participants} needs a pool of more than {participants} "
            f"(the pool has {pool_size})",
        )
    rng = np.random.default_rng(np.random.SeedSequence([seed, participants]))
    return np.stack([rng.choice(pool_size, participants, replace=False) for _ in range(studies)])


def usable_sizes(sizes: Sequence[int], pool_size: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """``sizes`` split into those a pool of ``pool_size`` can estimate (N < P) and those it
    cannot (N >= P: every study would be the same participants, or repeat some)."""
    kept = tuple(n for n in sizes if n < pool_size)
    return kept, tuple(n for n in sizes if n >= pool_size)


def pool_warning(pool_size: int, sizes: Sequence[int]) -> str | None:
    """A warning when the pool is smaller than :data:`POOL_FACTOR` times the largest size
    (None otherwise): its interval for that size spans more than about +-0.2."""
    if not sizes or pool_size >= POOL_FACTOR * max(sizes):
        return None
    n = max(sizes)
    return (
        f"the pool of {pool_size} synthetic participants is small for studies of {n}: it is "
        f"worth at most {pool_size / n:.1f} independent studies of that size, so the power it "
        f"gives is uncertain (see the pool interval); a pool of {POOL_FACTOR * n} or more "
        f"(--pool-size) narrows it"
    )


# The directions the paper reports (body motion relative to the transmitter; paper section V),
# which the ``paper`` effects are built to reproduce (study.synthetic.effects): +1 higher with body
# motion, -1 lower, 0 no difference detected and none planted. Measures the paper gives no
# direction for (three co-change pairs, five TLX subscales) are left to the pool.
PAPER_DIRECTIONS: dict[str, int] = {
    "completion_time_s": -1,  # 19.4 % lower, p = 0.001
    "path_length_m": -1,  # 7.0 % shorter, p = 0.011
    "mean_speed_mps": 1,  # 12.5 % higher, p = 0.001
    "path_directness": 1,  # +0.052, p = 0.032
    "excess_horizontal_m": -1,  # 14.2 % lower, not detected (p = 0.153): a small effect
    "excess_vertical_m": -1,  # 44.0 % lower, p = 0.049
    "command_variation": -1,  # 88.8 % lower, p < 0.001
    "multi_dof_pct": 1,  # +22.5 points, p < 0.001
    "co_fwd_vert": 1,  # 19.3 vs 5.5 %, p = 0.001
    "co_fwd_rho": 1,  # 10.5 vs 0.3 %, p = 0.001
    "co_vert_rho": 1,  # 10.0 vs 0.1 %, p = 0.001
    "co_lat_rho": 1,  # 8.1 vs 0.5 %, "likewise higher"
    "co_fwd_yaw": 0,  # the three translation-yaw pairs "did not differ"
    "co_lat_yaw": 0,
    "co_vert_yaw": 0,
    "gate_error_m": 0,  # task measures: Holm p = 1.000 for all four
    "collection_yield": 0,
    "crashes": 0,
    "disconnections": 0,
    "tlx_weighted": 0,  # p = 0.482, a null of the paper preset
    "sus": 0,  # p = 0.491
    "tlx_physical": 1,  # all 14 higher, p < 0.001
}


def planted_from_effects(effects: str | None) -> tuple[dict[str, int], str]:
    """The planted direction per measure that ``--effects`` implies, and where it comes from.

    ``paper`` (also the demo's default when ``effects`` is None) plants the paper's directions
    (:data:`PAPER_DIRECTIONS`); ``none`` plants no effect anywhere (every measure 0: power is
    then the familywise type I error); an effects file states no directions, so, like the
    measures the paper leaves open, it takes the pool's own (an empty mapping)."""
    eff, _ = resolve_effects(effects)
    name = getattr(eff, "name", None) if effects is None else effects
    if name == "paper":
        return dict(PAPER_DIRECTIONS), "paper"
    if name == "none":
        return {o.key: 0 for o in MEASURES}, "effects none"
    return {}, "pool"


def pool_directions(pool: PairedPool) -> dict[str, int]:
    """The direction each measure has in the whole pool (sign of W+ - W- over all of it)."""
    _, _, direction, _ = pool.test(np.arange(pool.size))
    return {k: int(d) for k, d in zip(pool.keys, direction, strict=True)}


def estimate_power(
    table: pd.DataFrame,
    settings: PowerSettings | None = None,
    planted: Mapping[str, int] | None = None,
    planted_source: str = "given",
    measures: Sequence[Measure] = MEASURES,
    progress: Progress | None = None,
) -> pd.DataFrame:
    """Power per measure and sample size (the :data:`POWER_COLUMNS` of ``power.csv``).

    ``planted`` maps a measure key to its planted direction (+1 body larger, -1 body smaller,
    0 no effect); measures it leaves out, or all of them when it is None, take the pool's own
    direction (``planted_source`` "pool")."""
    settings = settings or PowerSettings()
    pool = PairedPool(table, measures)
    own = pool_directions(pool)
    planted = dict(planted or {})
    for key, v in planted.items():
        if v not in (-1, 0, 1):
            raise ConfigError(f"planted.{key}", f"must be -1, 0 or 1, got {v!r}")
    want = np.array([planted.get(k, own[k]) for k in pool.keys], np.int8)
    source = [planted_source if k in planted else "pool" for k in pool.keys]
    rows = []
    total = settings.studies * len(settings.sizes)
    done = 0
    if progress is not None:
        progress("studies", 0, total)
    for n in settings.sizes:
        idx = study_indices(pool.size, n, settings.studies, settings.seed)
        for s in range(min(settings.verify, settings.studies)):
            pool.verify(idx[s])
        k = len(pool.keys)
        detections = np.zeros(k, np.int64)
        rejections = np.zeros(k, np.int64)
        wrong = np.zeros(k, np.int64)
        pairs = np.zeros((settings.studies, k), np.int64)
        for s in range(settings.studies):
            _, p_holm, direction, pairs[s] = pool.test(idx[s])
            sig = np.nan_to_num(p_holm, nan=1.0) < settings.alpha
            rejections += sig
            hit = sig & (direction == want)
            detections += np.where(want == 0, sig, hit)
            wrong += sig & (want != 0) & (direction != want)
            done += 1
            if progress is not None:
                progress("studies", done, total)
        n_eff = effective_studies(settings.studies, n, pool.size)
        for j, key in enumerate(pool.keys):
            o = pool.measures[j].measure
            power = detections[j] / settings.studies
            lo, hi = wilson(int(detections[j]), settings.studies)
            plo, phi = wilson(power * n_eff, n_eff)
            rows.append(
                {
                    "outcome": key,
                    "label": o.label,
                    "family": pool.families[j],
                    "participants": n,
                    "studies": settings.studies,
                    "pool_size": pool.size,
                    "alpha": settings.alpha,
                    "planted": int(want[j]),
                    "planted_source": source[j],
                    "detections": int(detections[j]),
                    "rejections": int(rejections[j]),
                    "wrong_direction": int(wrong[j]),
                    "power": power,
                    "ci_low": lo,
                    "ci_high": hi,
                    "n_eff": n_eff,
                    "pool_ci_low": plo,
                    "pool_ci_high": phi,
                    "median_pairs": float(np.median(pairs[:, j])),
                }
            )
    return pd.DataFrame(rows, columns=list(POWER_COLUMNS))


# ----------------------------------------------------------------------------------------------
# Outputs


def figure_power(result: pd.DataFrame, path: Path | str, title: str = "") -> list[Path]:
    """Power against the number of participants, one panel per Holm family and one line per
    measure: thin bars the interval the pool size allows (``pool_ci_low``/``pool_ci_high``,
    the module docstring), thick bars the Monte Carlo interval given the pool; dashed: alpha
    and 0.8. Written as ``path`` with suffixes .png and .pdf."""
    from matplotlib.figure import Figure

    path = Path(path)
    families = list(dict.fromkeys(result["family"]))
    cols = min(3, len(families)) or 1
    rows = math.ceil(len(families) / cols) or 1
    fig = Figure(figsize=(4.2 * cols, 3.2 * rows), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    alpha = float(result["alpha"].iloc[0]) if len(result) else 0.05
    sizes = sorted(result["participants"].unique()) if len(result) else []
    step = min(np.diff(sizes)) if len(sizes) > 1 else 1.0
    for ax, fam in zip(axes.ravel(), families, strict=False):
        sub = result[result["family"] == fam]
        keys = list(dict.fromkeys(sub["outcome"]))
        for j, (_key, g) in enumerate(sub.groupby("outcome", sort=False)):
            g = g.sort_values("participants")
            # Side by side within a size, so that the wide pool intervals stay apart.
            x = g["participants"] + (j - (len(keys) - 1) / 2) * 0.5 * step / max(len(keys), 1)
            wide = np.vstack([g["power"] - g["pool_ci_low"], g["pool_ci_high"] - g["power"]])
            mc = np.vstack([g["power"] - g["ci_low"], g["ci_high"] - g["power"]])
            null = (g["planted"] == 0).all()
            line = ax.errorbar(
                x, g["power"], yerr=wide, marker="o", ms=3, capsize=2, lw=1, elinewidth=0.6,
                ls=":" if null else "-", label=str(g["label"].iloc[0]) + (" (null)" if null else ""),
            )  # fmt: skip
            ax.errorbar(
                x, g["power"], yerr=mc, fmt="none", elinewidth=2.2, capsize=0,
                ecolor=line[0].get_color(),
            )  # fmt: skip
        ax.axhline(0.8, color="#9A9A9A", ls="--", lw=0.8)
        ax.axhline(alpha, color="#9A9A9A", ls=":", lw=0.8)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xticks(sizes)
        ax.set_title(FAMILY_LABELS.get(fam, fam), fontsize=9)
        ax.set_xlabel("participants")
        ax.set_ylabel("power (null: rejection rate)", fontsize=8)
        ax.legend(fontsize=6, loc="best")
    for ax in axes.ravel()[len(families) :]:
        ax.set_visible(False)
    pool_size = int(result["pool_size"].iloc[0]) if len(result) else 0
    note = (
        f"thin bars: the 95 % interval a pool of {pool_size} allows (Hoeffding: at most "
        "1/(1/S + N/P) studies' worth); thick: Monte Carlo over the studies, given the pool"
    )
    fig.suptitle(f"{title}\n{note}" if title else note, fontsize=9)
    out = []
    for suffix in (".png", ".pdf"):
        target = path.with_suffix(suffix)
        fig.savefig(target, dpi=120 if suffix == ".png" else None)
        out.append(target)
    return out


def caveat(result: pd.DataFrame) -> str:
    """One paragraph on what the pool size allows, for the printout."""
    if result.empty:
        return ""
    pool_size = int(result["pool_size"].iloc[0])
    studies = int(result["studies"].iloc[0])
    parts = []
    for n in sorted(result["participants"].unique()):
        n_eff = effective_studies(studies, int(n), pool_size)
        parts.append(f"N={n}: <= {n_eff:.1f}")
    return (
        f"The {studies} studies per size are resamples of one pool of {pool_size} synthetic "
        "participants. As an estimate for the participant population they are worth at most "
        f"1/(1/S + N/P) independent studies ({', '.join(parts)}; Hoeffding's bound): the "
        "intervals shown (pool_ci_low/pool_ci_high) are the Wilson interval with that count; "
        "ci_low/ci_high are only the Monte Carlo interval given this pool. Only a larger "
        "pool narrows the pool interval; more studies do not."
    )


# ----------------------------------------------------------------------------------------------
# Effects with parameter draws (a pilot's fit, study.synthetic.fit)

DRAW_COLUMNS = ("draws", "draw_power_p10", "draw_power_p50", "draw_power_p90")
"""The columns :func:`estimate_power_draws` adds to :data:`POWER_COLUMNS`."""


def participant_number(pid: str) -> int:
    """The number of pool participant ``pid`` (``P07`` -> 7)."""
    digits = "".join(ch for ch in str(pid) if ch.isdigit())
    if not digits:
        raise ConfigError("pool", f"participant id {pid!r} has no number")
    return int(digits)


def effects_draws(effects: str | None) -> int:
    """How many parameter draws the effects ``effects`` carry (0: none)."""
    eff, _ = resolve_effects(effects)
    return len(getattr(eff, "draws", ()) or ())


def estimate_power_draws(
    table: pd.DataFrame,
    draws: int,
    settings: PowerSettings | None = None,
    planted: Mapping[str, int] | None = None,
    planted_source: str = "given",
    measures: Sequence[Measure] = MEASURES,
    progress: Progress | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Power under effects with ``draws`` parameter draws (study.synthetic.effects: pool
    participant ``k`` was made of draw ``(k - 1) mod draws``).

    Each draw's participants are a pool of their own: every study of size N resamples one
    draw's participants only (a study is run in one world, whose parameters are uncertain),
    and :func:`estimate_power` gives that draw's power. The summary row of a measure and size
    is the mean power over the draws (the expected power given the pilot's uncertainty), its
    detections and studies summed over the draws, the Monte Carlo interval over all those
    studies and the pool's interval over the draws' summed effective studies; ``draws`` and
    the 10th, 50th and 90th percentiles of the draws' powers (``draw_power_p*``) show how far
    the pilot's uncertainty spreads it. Measures ``planted`` leaves out take the direction of
    the whole pool. Returns (summary, per-draw rows with a ``draw`` column)."""
    settings = settings or PowerSettings()
    if draws < 1:
        raise ConfigError("draws", f"must be >= 1, got {draws!r}")
    from study.synthetic.effects import draw_index

    planted = dict(planted or {})
    own = pool_directions(PairedPool(table, measures))
    planted = {k: planted.get(k, own[k]) for k in own}
    index = table["participant"].map(lambda p: draw_index(participant_number(p), draws))
    per = []
    for d in range(draws):
        sub = table[index == d]
        if sub["participant"].nunique() < 2:
            raise ConfigError(
                "pool", f"draw {d + 1} of {draws} has fewer than 2 pool participants; "
                "use a pool of at least 2 participants per draw",
            )  # fmt: skip
        res = estimate_power(sub, settings, planted, planted_source, measures)
        res.insert(0, "draw", d + 1)
        per.append(res)
        if progress is not None:
            progress("draws", d + 1, draws)
    every = pd.concat(per, ignore_index=True)
    rows = []
    for (_key, _n), g in every.groupby(["outcome", "participants"], sort=False):
        first = g.iloc[0].to_dict()
        studies = int(g["studies"].sum())
        detections = int(g["detections"].sum())
        power = float(g["power"].mean())
        lo, hi = wilson(power * studies, studies)
        n_eff = float(g["n_eff"].sum())
        plo, phi = wilson(power * n_eff, n_eff)
        q = np.quantile(g["power"].to_numpy(float), [0.1, 0.5, 0.9])
        first.update(
            studies=studies,
            pool_size=int(table["participant"].nunique()),
            detections=detections,
            rejections=int(g["rejections"].sum()),
            wrong_direction=int(g["wrong_direction"].sum()),
            power=power,
            ci_low=lo,
            ci_high=hi,
            n_eff=n_eff,
            pool_ci_low=plo,
            pool_ci_high=phi,
            median_pairs=float(g["median_pairs"].median()),
            draws=draws,
            draw_power_p10=float(q[0]),
            draw_power_p50=float(q[1]),
            draw_power_p90=float(q[2]),
        )
        first.pop("draw", None)
        rows.append(first)
    columns = [c for c in every.columns if c != "draw"] + list(DRAW_COLUMNS)
    return pd.DataFrame(rows, columns=columns), every
