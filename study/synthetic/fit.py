"""Fitting the synthetic participants to target outcomes (``swarm-study fit-effects``).

The synthetic participants' parameters (study.synthetic.effects) set mechanisms, not outcomes.
This module finds the parameter values that make the synthetic study show given outcome
differences between the interfaces, or a lab's own pilot participants, and checks the result
on participants it never saw (docs/design.md section 14 says why it is built this way).

**Cohorts and their table.** A *cohort* is participants 1..n of a synthetic pool seed: the same
people, seeds and condition orders as ``swarm-study power``'s pool of that seed (and the demo of
that seed). :class:`Evaluator` computes a cohort's participant table (participants.csv: the
mean of the used recorded runs per interface, the TLX and SUS scores) *without* the records:
each block of runs (free practice, the practice traversal, the recorded runs, with the same
seeds, learning, fatigue and repeats of invalid runs as :func:`study.synthetic.demo.
run_participant`) is flown through the full device -> mapping -> sim pipeline into a temporary
folder, measured with :func:`study.analysis.metrics.compute_metrics` and deleted; the responder
then answers from what the blocks went through. The table equals the pool's for the same seed
(``tests/study/test_fit.py`` checks it against :func:`study.synthetic.power.build_pool`).
Blocks are cached by what they depend on (the interface's operator, the participant model, the
pipeline, the seeds), so a change to the transmitter's parameters flies only transmitter
blocks again, and a change to the responder's flies nothing.

**Levers and targets.** A :class:`Lever` is one numeric parameter of one table (``transmitter.
speed``, ``body.gate_aim_sd_m``, ``responder.physical_per_fatigue``) with bounds. A
:class:`Target` is what one outcome should show: a percent change or a difference (body minus
transmitter) for an effect, a standardized mean difference of 0 for a null, or a level (one
interface's mean) for a pilot. Each target has a tolerance; ``hard`` targets decide
convergence. :data:`PAPER_TARGETS` are the paper's Table/Fig. 4 values and nulls.

**The fit.** Levenberg-Marquardt on the scaled residuals ``(achieved - value) / tolerance``
over the training cohorts, in lever coordinates scaled to [0, 1], with *common random numbers*
(every evaluation flies the same people with the same seeds, so a change of the residuals is
the parameters' doing, not a new draw). The Jacobian is estimated by forward differences (one
evaluation per lever, each lever's own step; responder levers cost nothing) and kept up to date
by Broyden's rank-one update after every evaluation; a spec may first fit *stages*, small
groups of levers for the outcomes they are for, with the rest held, before the fit of every
lever for every target. A step moves no lever by more than a trust
radius (in units of the lever's step: it grows after a good step, shrinks after a bad one) and
is tried at full length and shorter along its direction; when none of those helps, the fit
moves to the best point the Jacobian's differences found and estimates the Jacobian there. It
stops when every hard target is within its tolerance or the evaluation budget is spent.

**The held-out check** (:func:`held_out_check`): cohorts of seeds the fit never saw, 200 studies
of 14 resampled from each (:func:`study.synthetic.power.estimate_power`, the study's exact
Wilcoxon + Holm): every outcome the targets call an effect must be detected in at least 80 % of
the studies, every null rejected in at most 15 %, and under ``none`` every outcome rejected in
at most 15 %.

**A pilot** (:func:`fit_pilot`): the targets are the pilot's per-interface levels of the pilot
levers' outcomes (:data:`PILOT_LEVERS`), read through :func:`study.analysis.report.collect`;
the fit runs on cohorts flown with the pilot's protocol. Then each of ``draws`` bootstrap
resamples of the pilot's participants gives its own targets, and the fit is re-solved for them
by one Gauss-Newton step from the central fit with its Jacobian (the fit is locally linear over
the resamples' spread; a full re-fit per resample would cost ``draws`` fits). The written
effects file carries the draws (``[[draws]]``), and ``swarm-study power --effects`` then
reports the power of each (study.synthetic.power.estimate_power_draws).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import shutil
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from core.errors import ConfigError, SwarmStudyError
from core.kinds import INTERFACES, Interface
from sim.config import SimConfig
from study.analysis.stats import CHANGE_KEYS, MEASURE_BY_KEY, RUN_MEASURE_KEYS, paired
from study.records.protocol import ProtocolSettings, build_steps
from study.synthetic.effects import TABLES, Effects

log = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]

FIRST_BLOCK_RUNS = 4  # free practice, practice traversal, two recorded runs
POOL_FREE_PRACTICE_S = 1.0  # the pool's free practice (study.synthetic.power.PoolSettings)


class FitError(SwarmStudyError):
    """A fit that cannot be set up or run (bad levers, targets, pilot data)."""


# ----------------------------------------------------------------------------------------------
# Cohorts and their participant table


@dataclass(frozen=True)
class Cohort:
    """Participants 1..``participants`` of the synthetic pool with ``seed``."""

    seed: int
    participants: int

    def __post_init__(self) -> None:
        if not isinstance(self.seed, int) or not 0 <= self.seed < 2**32:
            raise ConfigError("seed", f"must be 0..2**32-1, got {self.seed!r}")
        if not isinstance(self.participants, int) or not 1 <= self.participants <= 999:
            raise ConfigError("participants", f"must be 1..999, got {self.participants!r}")

    def to_dict(self) -> dict[str, int]:
        return {"seed": self.seed, "participants": self.participants}

    @classmethod
    def parse(cls, text: str) -> Cohort:
        """``SEED:N`` (``11:14``)."""
        seed, _, n = text.partition(":")
        try:
            return cls(int(seed), int(n))
        except ValueError:
            raise ConfigError(
                "cohort", f"expected SEED:PARTICIPANTS such as 11:14, got {text!r}"
            ) from None


def participant_label(seed: int, number: int) -> str:
    """The participant id of participant ``number`` of the cohort with ``seed`` in a table that
    may join several cohorts."""
    return f"S{seed}P{number:03d}"


def condition_order(seed: int, number: int) -> tuple[str, str]:
    """The condition order that participant ``number`` of the pool with ``seed`` gets from the
    ledger (study.records.participants.ResultsRoot.next_assignment: the first drawn from the
    seed, then alternating, nobody withdrawn)."""
    first = INTERFACES[int(np.random.default_rng(seed).integers(0, 2))]
    other = INTERFACES[1 - INTERFACES.index(first)]
    return (first, other) if number % 2 == 1 else (other, first)


@dataclass(frozen=True)
class RunSettings:
    """How the cohort's participants fly: the protocol and the demo's constants. The defaults
    are those of ``swarm-study power``'s pool."""

    protocol: ProtocolSettings = field(default_factory=ProtocolSettings)
    free_practice_s: float = POOL_FREE_PRACTICE_S
    max_duration_s: float = 300.0
    dt: float = 0.01
    sim: SimConfig = field(default_factory=SimConfig)

    def identity(self) -> dict[str, Any]:
        return {
            "protocol": self.protocol.to_dict(),
            "free_practice_s": self.free_practice_s,
            "max_duration_s": self.max_duration_s,
            "dt": self.dt,
            "sim": self.sim.to_dict(),
        }


@dataclass(frozen=True)
class BlockTask:
    """One interface's block of one participant: every run step of it, in order."""

    seed: int
    number: int
    interface: str
    block: int
    runs_before: int  # runs flown before the block (the learning effect)
    effects: Effects
    run: RunSettings

    def steps(self) -> list[tuple[int, str, str, bool]]:
        """(step index, kind, course, recorded) of the block's run steps."""
        order = condition_order(self.seed, self.number)
        steps = build_steps(order, self.run.protocol)
        return [
            (k, s.kind, s.course_of(), s.recorded)
            for k, s in enumerate(steps)
            if s.is_run and s.interface == self.interface
        ]

    def key(self) -> str:
        """What the block's flights depend on, hashed (the cache key)."""
        from dataclasses import asdict

        from sim.provenance import version

        e = self.effects
        ident = {
            "seed": self.seed,
            "number": self.number,
            "interface": self.interface,
            "runs_before": self.runs_before,
            "operator": e.operator(self.interface).identity(),
            "participant": asdict(e.participant),
            "pipeline": asdict(e.pipeline) if self.interface == Interface.TRANSMITTER else {},
            "run": self.run.identity(),
            "steps": self.steps(),
            "version": version(),
        }
        text = json.dumps(ident, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:32]


@dataclass
class BlockResult:
    """What a block's flights gave: the recorded runs' metrics (runs.csv rows, numeric
    columns), what the responder reads of each, and how many runs were flown."""

    recorded: list[dict[str, Any]]
    responder: list[dict[str, float]]
    runs: int
    outcomes: dict[str, int]

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def fly_block(task: BlockTask) -> BlockResult:
    """Fly one block as :func:`study.synthetic.demo.run_participant` does (same seeds, learning,
    fatigue, repeats of an invalid run), without the records."""
    from devices.body.calibration import Calibration
    from devices.twins.simulated import synthetic_calibration
    from sim.course import load_course
    from study.analysis.metrics import compute_metrics
    from study.records.validity import run_validity
    from study.synthetic.demo import (
        MAX_INVALID_ATTEMPTS,
        draw_traits,
        fly_synthetic_run,
        participant_ranges,
        run_seed_of,
    )

    effects = task.effects
    traits = draw_traits(task.seed, task.number, effects)
    true = participant_ranges(traits)
    captured = None
    if task.interface == Interface.BODY:
        # The record is written as JSON and read back (Participant.submit_calibration).
        cal = synthetic_calibration(true, seed=traits.seed)
        captured = Calibration.from_dict(json.loads(json.dumps(cal.to_dict()))).validate()
    courses: dict[str, Any] = {}
    runs = task.runs_before
    fatigue = 0.0
    recorded: list[dict[str, Any]] = []
    responder: list[dict[str, float]] = []
    outcomes: dict[str, int] = {}
    with tempfile.TemporaryDirectory(prefix="swarm-fit-") as tmp:
        for k, kind, course_id, is_recorded in task.steps():
            course = courses.get(course_id) or load_course(course_id)
            courses[course_id] = course
            attempts = 0
            while True:
                run_dir = Path(tmp) / f"step{k}-{attempts}"
                flown = fly_synthetic_run(
                    run_dir, course, task.interface, traits, seed=run_seed_of(traits, k),
                    effects=effects, kind=kind, runs_before=runs, fatigue=fatigue,
                    true_ranges=true, captured=captured, max_duration_s=task.run.max_duration_s,
                    free_practice_s=task.run.free_practice_s, dt=task.run.dt, sim=task.run.sim,
                )  # fmt: skip
                fatigue = flown.fatigue_end
                runs += 1
                outcomes[flown.outcome] = outcomes.get(flown.outcome, 0) + 1
                if not run_validity(kind, flown.outcome).valid:
                    attempts += 1
                    if attempts < MAX_INVALID_ATTEMPTS:
                        shutil.rmtree(run_dir, ignore_errors=True)
                        continue
                break
            if is_recorded:
                flat = compute_metrics(run_dir, course).flat()
                row = {
                    k2: float(v)
                    for k2, v in flat.items()
                    if k2 in _RUN_KEYS and isinstance(v, int | float) and not isinstance(v, bool)
                }
                row.update({k2: math.nan for k2 in _RUN_KEYS if flat.get(k2) is None})
                row["implausible"] = bool(flat.get("implausible"))
                recorded.append(row)
                responder.append(flown.responder_summary())
            shutil.rmtree(run_dir, ignore_errors=True)
    return BlockResult(recorded, responder, runs, outcomes)


_RUN_KEYS = (*RUN_MEASURE_KEYS, *CHANGE_KEYS)


def participant_rows(
    seed: int, number: int, effects: Effects, blocks: Mapping[str, BlockResult]
) -> list[dict[str, Any]]:
    """The participant table rows of one participant from its two blocks: the means of the
    used recorded runs (study.analysis.stats.participant_means: a log the analysis would find
    implausible is left out) and the responder's TLX and SUS, asked in the block order."""
    from study.analysis.stats import participant_means
    from study.records.questionnaires import TLX_KEYS
    from study.synthetic.demo import SyntheticResponder, draw_traits

    traits = draw_traits(seed, number, effects)
    responder = SyntheticResponder(traits, effects.responder)
    pid = participant_label(seed, number)
    rows = []
    for block, iface in enumerate(condition_order(seed, number), start=1):
        res = blocks[iface]
        for summary in res.responder:
            responder.note_run(iface, summary)
        tlx = responder.tlx(iface).score()
        sus = responder.sus(iface).score()
        runs = pd.DataFrame([{"participant": pid, "interface": iface, **r} for r in res.recorded])
        row: dict[str, Any] = {"participant": pid, "interface": iface, "block": block}
        used = runs[~runs["implausible"].astype(bool)] if len(runs) else runs
        if len(used):
            means = participant_means(used, _RUN_KEYS).iloc[0].to_dict()
            row.update({k: v for k, v in means.items() if k not in ("participant", "interface")})
        else:
            row["n_runs"] = 0
        row.update({"tlx_weighted": tlx.weighted, "tlx_raw": tlx.raw, "sus": sus})
        for k in TLX_KEYS:
            row[f"tlx_{k}"] = float(tlx.ratings[k])
            row[f"tlx_weight_{k}"] = float(tlx.weights[k])
        rows.append(row)
    return rows


def map_tasks(
    fn: Callable[[Any], Any],
    tasks: Sequence[Any],
    *,
    workers: int,
    progress: Callable[[int, int], None] | None = None,
) -> list[Any]:
    """``fn`` over ``tasks`` in ``workers`` processes, results in task order (the one place
    this module fans out; the tasks are independent and seeded, so the results do not depend
    on the workers)."""
    import multiprocessing
    import os
    from concurrent.futures import ProcessPoolExecutor

    from study.analysis.report import mp_start_method

    n = len(tasks)
    workers = max(1, min(workers or (os.cpu_count() or 1), n))
    out: list[Any] = []
    if workers == 1 or n <= 1:
        for i, t in enumerate(tasks, start=1):
            out.append(fn(t))
            if progress is not None:
                progress(i, n)
        return out
    ctx = multiprocessing.get_context(mp_start_method())
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        for i, res in enumerate(pool.map(fn, tasks), start=1):
            out.append(res)
            if progress is not None:
                progress(i, n)
    return out


class Evaluator:
    """Participant tables of cohorts under given effects, with the blocks cached in memory and,
    with ``cache_dir``, on disk (one JSON file per block, named by its key)."""

    def __init__(
        self,
        run: RunSettings | None = None,
        *,
        workers: int = 0,
        cache_dir: Path | str | None = None,
        progress: Progress | None = None,
    ) -> None:
        self.run = run or RunSettings()
        self.workers = workers
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        if self.cache_dir is not None:
            self.cache_dir.mkdir(parents=True, exist_ok=True)
        self.progress = progress
        self._memory: dict[str, BlockResult] = {}
        self.flown_blocks = 0  # blocks flown (not found in a cache) by this evaluator
        self.flight_s = 0.0

    def _cached(self, key: str) -> BlockResult | None:
        if key in self._memory:
            return self._memory[key]
        if self.cache_dir is not None:
            path = self.cache_dir / f"{key}.json"
            if path.is_file():
                try:
                    res = BlockResult(**json.loads(path.read_text("utf-8")))
                except (OSError, ValueError, TypeError) as exc:
                    log.warning("fit cache: %s unreadable (%s); flown again", path, exc)
                    return None
                self._memory[key] = res
                return res
        return None

    def _store(self, key: str, res: BlockResult) -> None:
        self._memory[key] = res
        if self.cache_dir is not None:
            from core.fsio import atomic_write_text

            atomic_write_text(self.cache_dir / f"{key}.json", json.dumps(res.to_dict()))

    def blocks(self, tasks: Sequence[BlockTask], what: str = "blocks") -> list[BlockResult]:
        keys = [t.key() for t in tasks]
        todo: dict[str, BlockTask] = {}
        for k, t in zip(keys, tasks, strict=True):
            if self._cached(k) is None:
                todo.setdefault(k, t)
        if todo:
            t0 = time.perf_counter()
            relay = None
            if self.progress is not None:
                progress = self.progress

                def relay(i: int, n: int) -> None:
                    progress(what, i, n)

            results = map_tasks(fly_block, list(todo.values()), workers=self.workers,
                                progress=relay)  # fmt: skip
            for k, res in zip(todo, results, strict=True):
                self._store(k, res)
            self.flown_blocks += len(todo)
            self.flight_s += time.perf_counter() - t0
        out = []
        for k in keys:
            res = self._cached(k)
            assert res is not None
            out.append(res)
        return out

    def table(self, effects: Effects, cohorts: Iterable[Cohort]) -> pd.DataFrame:
        """The participant table of ``cohorts`` under ``effects`` (a draw-less Effects; for an
        effects file with draws, each participant takes its draw)."""
        people = [(c.seed, k) for c in cohorts for k in range(1, c.participants + 1)]

        def task(seed: int, k: int, iface: str, runs_before: int) -> BlockTask:
            eff = effects.for_participant(k)
            block = condition_order(seed, k).index(iface) + 1
            return BlockTask(seed, k, iface, block, runs_before, eff, self.run)

        first = [task(s, k, condition_order(s, k)[0], 0) for s, k in people]
        second = [task(s, k, condition_order(s, k)[1], FIRST_BLOCK_RUNS) for s, k in people]
        res1 = self.blocks(first + second)
        done1, done2 = res1[: len(people)], res1[len(people) :]
        # A first block that repeated an invalid run moves the second block's learning on:
        # fly that one again from where the first ended (rare).
        redo = [i for i, r in enumerate(done1) if r.runs != FIRST_BLOCK_RUNS]
        if redo:
            again = self.blocks(
                [task(*people[i], condition_order(*people[i])[1], done1[i].runs) for i in redo]
            )
            for i, r in zip(redo, again, strict=True):
                done2[i] = r
        rows: list[dict[str, Any]] = []
        for (s, k), b1, b2 in zip(people, done1, done2, strict=True):
            order = condition_order(s, k)
            rows += participant_rows(s, k, effects.for_participant(k), {order[0]: b1, order[1]: b2})
        table = pd.DataFrame(rows)
        return table.sort_values(["participant", "interface"]).reset_index(drop=True)


# ----------------------------------------------------------------------------------------------
# Levers and targets


@dataclass(frozen=True)
class Lever:
    """One numeric parameter the fit moves, ``table.name`` (``transmitter.speed``), within
    [``lo``, ``hi``]; ``step`` is its finite-difference step."""

    key: str
    lo: float
    hi: float
    step: float

    def __post_init__(self) -> None:
        table, _, name = self.key.partition(".")
        if table not in TABLES:
            raise ConfigError(f"lever {self.key}", f"the table must be one of {', '.join(TABLES)}")
        fields_ = {f.name: f for f in dataclasses.fields(TABLES[table])}
        if name not in fields_ or not isinstance(getattr(TABLES[table](), name), float):
            raise ConfigError(f"lever {self.key}", f"{table} has no numeric parameter {name!r}")
        if not (math.isfinite(self.lo) and math.isfinite(self.hi) and self.lo < self.hi):
            raise ConfigError(f"lever {self.key}", f"needs lo < hi, got {self.lo}, {self.hi}")
        if not 0 < self.step <= self.hi - self.lo:
            raise ConfigError(f"lever {self.key}", f"step must be in (0, hi - lo], got {self.step}")

    @property
    def table(self) -> str:
        return self.key.partition(".")[0]

    @property
    def name(self) -> str:
        return self.key.partition(".")[2]

    def get(self, effects: Effects) -> float:
        return float(getattr(getattr(effects, self.table), self.name))

    def to_dict(self) -> dict[str, Any]:
        return {"key": self.key, "lo": self.lo, "hi": self.hi, "step": self.step}


def apply_levers(
    effects: Effects, levers: Sequence[Lever], values: Sequence[float] | np.ndarray
) -> Effects:
    """``effects`` with each lever set to its value (checked by the table's model)."""
    changes: dict[str, dict[str, float]] = {}
    for lever, v in zip(levers, values, strict=True):
        changes.setdefault(lever.table, {})[lever.name] = float(v)
    parts = {t: dataclasses.replace(getattr(effects, t), **c) for t, c in changes.items()}
    return dataclasses.replace(effects, **parts)


def round_value(v: float, digits: int = 4) -> float:
    """``v`` to ``digits`` significant digits (what a written effects file holds)."""
    if v == 0 or not math.isfinite(v):
        return float(v)
    return float(f"{v:.{digits - 1}e}")


TARGET_KINDS = ("percent", "difference", "standardized", "null", "level")


@dataclass(frozen=True)
class Target:
    """What one outcome should show (study.analysis.stats.MEASURES key ``outcome``), over the
    participants with a value under both interfaces:

    * ``percent``: the mean difference (body - transmitter) in percent of the transmitter mean;
    * ``difference``: the mean difference, in the outcome's unit;
    * ``standardized``: the standardized mean difference (mean / SD of the differences) is
      ``value`` (an effect the study should detect, when its size in the outcome's units is
      not what matters);
    * ``null``: the standardized mean difference is ``value``, normally 0: no effect;
    * ``level``: the mean of ``interface`` (a pilot's level).

    The residual is ``(achieved - value) / tolerance`` (with ``at_least``, only a shortfall
    counts: 0 at or above ``value``); ``hard`` targets decide convergence, the others weigh
    :data:`SOFT_WEIGHT` as much. ``source`` says where the value comes from.
    """

    outcome: str
    kind: str
    value: float = 0.0
    tolerance: float = 0.15
    interface: str = ""
    hard: bool = True
    source: str = ""
    at_least: bool = False

    def __post_init__(self) -> None:
        if self.outcome not in MEASURE_BY_KEY:
            raise ConfigError(f"target {self.outcome}", "is not an outcome of the study")
        if self.kind not in TARGET_KINDS:
            raise ConfigError(
                f"target {self.outcome}", f"kind must be one of {', '.join(TARGET_KINDS)}"
            )
        if not (math.isfinite(self.tolerance) and self.tolerance > 0):
            raise ConfigError(f"target {self.outcome}", "tolerance must be > 0")
        if not math.isfinite(self.value):
            raise ConfigError(f"target {self.outcome}", "value must be a finite number")
        if (self.kind == "level") != (self.interface in INTERFACES):
            raise ConfigError(
                f"target {self.outcome}", "a level target names its interface (and only it)"
            )

    @property
    def label(self) -> str:
        return f"{self.outcome}@{self.interface}" if self.kind == "level" else self.outcome

    @property
    def claim(self) -> str:
        """``effect`` (a difference the study should detect), ``null`` or ``level``."""
        if self.kind == "null":
            return "null"
        if self.kind == "level":
            return "level"
        return "effect" if self.value != 0 else "null"

    @property
    def direction(self) -> int:
        """The planted direction (+1 body higher, -1 lower, 0 none) the target implies."""
        if self.kind in ("percent", "difference", "standardized"):
            return int(np.sign(self.value))
        return 0

    def achieved(self, table: pd.DataFrame) -> float:
        return achieved(table, self.outcome, self.kind, self.interface)

    def residual(self, got: float) -> float:
        """The scaled residual of the achieved value ``got`` (NaN when there is none)."""
        r = (got - self.value) / self.tolerance
        return min(r, 0.0) if self.at_least else r

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        return {k: v for k, v in out.items() if v != "" or k in ("outcome", "kind")}


def achieved(table: pd.DataFrame, outcome: str, kind: str, interface: str = "") -> float:
    """What ``table`` shows for ``outcome`` in the terms of a target of ``kind``."""
    if kind == "level":
        v = table.loc[table["interface"] == interface, outcome].astype(float).dropna()
        return float(v.mean()) if len(v) else math.nan
    pr = paired(table, outcome)
    if not len(pr):
        return math.nan
    d = pr[Interface.BODY] - pr[Interface.TRANSMITTER]
    if kind == "percent":
        base = float(pr[Interface.TRANSMITTER].mean())
        return 100.0 * float(d.mean()) / base if base else math.nan
    if kind == "difference":
        return float(d.mean())
    # standardized, null
    sd = float(d.std(ddof=1)) if len(d) > 1 else 0.0
    mean = float(d.mean())
    if sd > 0:
        return mean / sd
    return 0.0 if mean == 0 else math.copysign(math.inf, mean)


# The fit's step limit: a lever moves at most this many of its finite-difference steps at once.
TRUST_START, TRUST_MIN, TRUST_MAX = 2.0, 0.25, 8.0
LINE_SEARCH = (1.0, 0.4, 0.15)  # fractions of the step tried along it
SOFT_WEIGHT = 0.1  # the weight of a soft target's squared residual, relative to a hard one
MISSING_RESIDUAL = 10.0  # a target the table cannot show (no pairs) counts as this far off

# The paper's results (section V; body motion relative to the transmitter). Significant
# outcomes are effects at the paper's magnitude; the outcomes the paper found no difference in
# are nulls (a standardized mean difference of 0: at the paper's own observed differences a
# 14-participant study would reject several of them far more often than the 15 % the held-out
# check allows, because the synthetic participants differ less from each other than the
# paper's did). Excess horizontal travel (-14.2 %, p = 0.153) and the overall TLX (+7.2, p =
# 0.482) and SUS (+1.6, p = 0.491) are therefore nulls here. The co-change pairs the paper
# finds higher with the body are standardized effects (1.5 SD: detected in a 14-participant
# study): the synthetic body's co-change levels are far below the paper's (vertical-forward
# about 1 % against 19.3 %), so the size in percentage points is not a target the levers can
# reach without breaking others. Path length, mean speed and directness follow from the
# completion time and the excess travel and are soft targets.
PAPER_TARGETS: tuple[Target, ...] = (
    Target("completion_time_s", "percent", -19.4, 2.0, source="-19.4 %, p = 0.001"),
    Target("path_length_m", "percent", -7.0, 2.5, hard=False, source="-7.0 %, p = 0.011"),
    Target("mean_speed_mps", "percent", 12.5, 4.0, hard=False, source="+12.5 %, p = 0.001"),
    Target("path_directness", "difference", 0.052, 0.015, hard=False, source="+0.052, p = 0.032"),
    Target("excess_horizontal_m", "null", 0.0, 0.2, source="-14.2 %, p = 0.153 (n.s.)"),
    Target("excess_vertical_m", "percent", -44.0, 8.0, source="-44.0 %, p = 0.049"),
    Target("command_variation", "percent", -88.8, 2.0, source="-88.8 %, p < 0.001"),
    Target("multi_dof_pct", "difference", 22.5, 3.0, source="+22.5 pp, p < 0.001"),
    Target(
        "co_fwd_vert", "standardized", 1.5, 0.5, source="19.3 vs 5.5 %, p = 0.001", at_least=True
    ),
    Target(
        "co_fwd_rho", "standardized", 1.5, 0.5, source="10.5 vs 0.3 %, p = 0.001", at_least=True
    ),
    Target(
        "co_vert_rho", "standardized", 1.5, 0.5, source="10.0 vs 0.1 %, p = 0.001", at_least=True
    ),
    Target("co_lat_rho", "standardized", 1.5, 0.5, source="8.1 vs 0.5 %, higher", at_least=True),
    Target("co_fwd_yaw", "null", 0.0, 0.2, source="no difference after Holm"),
    Target("co_lat_yaw", "null", 0.0, 0.2, source="no difference after Holm"),
    Target("co_vert_yaw", "null", 0.0, 0.2, source="no difference after Holm"),
    Target("gate_error_m", "null", 0.0, 0.2, source="Holm p = 1.000"),
    Target("collection_yield", "null", 0.0, 0.2, source="Holm p = 1.000"),
    Target("crashes", "null", 0.0, 0.2, source="Holm p = 1.000"),
    Target("disconnections", "null", 0.0, 0.2, source="Holm p = 1.000"),
    Target("tlx_weighted", "null", 0.0, 0.2, source="+7.2, p = 0.482 (n.s.)"),
    Target("sus", "null", 0.0, 0.2, source="+1.6, p = 0.491 (n.s.)"),
    Target("tlx_physical", "difference", 40.7, 5.0, source="+40.7, all 14 higher, p < 0.001"),
)

# The levers of the paper fit and the outcome each is there for (docs/design.md section 14).
PAPER_LEVERS: tuple[Lever, ...] = (
    Lever("transmitter.pace", 0.5, 2.0, 0.05),  # completion time
    Lever("body.drift_lat", 0.0, 0.4, 0.05),  # excess horizontal travel
    Lever("body.drift_vert", 0.0, 0.3, 0.03),  # excess vertical travel
    Lever("transmitter.burst_s", 0.08, 0.6, 0.04),  # E_cmd
    Lever("body.tremor", 0.0, 0.06, 0.01),  # multi-DOF
    Lever("transmitter.bimanual", 0.0, 1.0, 0.15),  # translation-yaw co-change
    Lever("transmitter.tolerance", 0.02, 0.15, 0.01),  # ... and the thumbs' co-change at all
    Lever("transmitter.axis_isolation", 0.0, 1.0, 0.2),  # vertical-yaw co-change
    Lever("body.yaw_gain", 0.3, 1.5, 0.1),  # translation-yaw co-change
    Lever("body.noise_yaw", 0.0, 3.0, 0.3),  # vertical-yaw co-change
    Lever("body.coupling", 0.0, 1.0, 0.15),  # forward-vertical co-change
    Lever("body.synergy", 0.0, 1.0, 0.3),  # spacing co-change
    Lever("body.gate_aim_sd_m", 0.0, 1.5, 0.4),  # gate-centering error
    Lever("body.gate_margin_m", 0.5, 2.0, 0.15),  # collection yield
    Lever("transmitter.reopen_early_m", 0.0, 4.0, 2.0),  # crashes
    Lever("responder.physical_per_fatigue", 0.0, 10.0, 0.3),  # TLX physical demand
    Lever("responder.effort_per_fatigue", 0.0, 5.0, 0.3),  # overall TLX
    Lever("responder.sus_per_fatigue", 0.0, 0.05, 0.002),  # SUS
)


@dataclass(frozen=True)
class FitSpec:
    """A fit: the levers, the targets, the training cohorts and the held-out check's cohorts
    (``held_out`` under the fitted effects, ``none_held_out`` under ``none``)."""

    name: str
    base: str
    levers: tuple[Lever, ...]
    targets: tuple[Target, ...]
    training: tuple[Cohort, ...]
    held_out: tuple[Cohort, ...] = ()
    none_held_out: Cohort | None = None
    max_evaluations: int = 40
    protocol: ProtocolSettings = field(default_factory=ProtocolSettings)  # the cohorts fly it
    # Sub-fits before the fit of every lever: (lever keys, target labels) in order, each fitted
    # with the others held (a lever and the outcomes it is for converge faster alone).
    stages: tuple[tuple[tuple[str, ...], tuple[str, ...]], ...] = ()

    def __post_init__(self) -> None:
        if not self.levers or not self.targets or not self.training:
            raise ConfigError("fit", "needs levers, targets and training cohorts")
        keys = [lv.key for lv in self.levers]
        if len(set(keys)) != len(keys):
            raise ConfigError("fit", "a lever is listed twice")
        labels = [t.label for t in self.targets]
        if len(set(labels)) != len(labels):
            raise ConfigError("fit", "an outcome has two targets")
        train = {c.seed for c in self.training}
        held = {c.seed for c in self.held_out} | (
            {self.none_held_out.seed} if self.none_held_out else set()
        )
        if train & held:
            raise ConfigError("fit", f"seeds {sorted(train & held)} are both training and held out")
        if not 1 <= self.max_evaluations <= 1000:
            raise ConfigError("max_evaluations", "must be 1..1000")

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "base": self.base,
            "training": [c.to_dict() for c in self.training],
            "held_out": [c.to_dict() for c in self.held_out],
            "none_held_out": self.none_held_out.to_dict() if self.none_held_out else {},
            "levers": [lv.to_dict() for lv in self.levers],
            "protocol": self.protocol.to_dict(),
        }


PAPER_SPEC = FitSpec(
    name="paper",
    base="defaults",
    levers=PAPER_LEVERS,
    targets=PAPER_TARGETS,
    training=(Cohort(11, 14), Cohort(12, 14), Cohort(13, 14)),
    held_out=(Cohort(1001, 70),),
    none_held_out=Cohort(1002, 70),
    stages=(
        (
            ("responder.physical_per_fatigue", "responder.effort_per_fatigue",
             "responder.sus_per_fatigue"),
            ("tlx_physical", "tlx_weighted", "sus"),
        ),
        (
            ("transmitter.pace", "body.drift_lat", "body.drift_vert"),
            ("completion_time_s", "excess_horizontal_m", "excess_vertical_m"),
        ),
        (("transmitter.burst_s", "body.tremor"), ("command_variation", "multi_dof_pct")),
        (
            ("transmitter.tolerance", "transmitter.bimanual", "transmitter.axis_isolation",
             "body.yaw_gain", "body.noise_yaw"),
            ("co_fwd_yaw", "co_lat_yaw", "co_vert_yaw", "multi_dof_pct"),
        ),
        (
            ("body.gate_aim_sd_m", "body.gate_margin_m", "transmitter.reopen_early_m",
             "body.coupling", "body.synergy"),
            ("gate_error_m", "collection_yield", "crashes", "co_fwd_vert", "co_fwd_rho",
             "co_vert_rho", "co_lat_rho"),
        ),
    ),
)  # fmt: skip


@dataclass(frozen=True)
class _SpecFile:
    """The shape of a targets file (``fit-effects --targets FILE.toml``)."""

    name: str = ""
    base: str = "paper"
    training: list[str] = field(default_factory=lambda: ["11:14", "12:14", "13:14"])
    held_out: list[str] = field(default_factory=lambda: ["1001:70"])
    none_held_out: str = "1002:70"
    max_evaluations: int = 40
    protocol: dict[str, Any] = field(default_factory=dict)
    lever: list[dict[str, Any]] = field(default_factory=list)
    target: list[dict[str, Any]] = field(default_factory=list)


def load_spec(spec: str | Path) -> FitSpec:
    """``paper`` or a targets file: a base, cohorts (``SEED:N``), the ``[protocol]`` the cohorts
    fly (its courses; default the study's), ``[[lever]]`` tables (key, lo, hi, step) and
    ``[[target]]`` tables (outcome, kind, value, tolerance, hard, source)."""
    from core.config import from_table
    from core.document import DocumentError, parse_toml

    if str(spec) == "paper":
        return PAPER_SPEC
    path = Path(spec)
    try:
        data = parse_toml(path.read_bytes())
    except OSError as exc:
        raise ConfigError(str(path), f"cannot read the targets file: {exc}") from None
    except DocumentError as exc:
        raise ConfigError(str(path), str(exc)) from None
    try:
        doc = from_table(_SpecFile, data)
        levers = tuple(from_table(Lever, d, "lever") for d in doc.lever)
        targets = tuple(from_table(Target, d, "target") for d in doc.target)
        return FitSpec(
            name=doc.name or path.stem,
            base=doc.base,
            levers=levers,
            targets=targets,
            training=tuple(Cohort.parse(c) for c in doc.training),
            held_out=tuple(Cohort.parse(c) for c in doc.held_out),
            none_held_out=Cohort.parse(doc.none_held_out) if doc.none_held_out else None,
            max_evaluations=doc.max_evaluations,
            protocol=ProtocolSettings.from_dict({**ProtocolSettings().to_dict(), **doc.protocol}),
        )
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc.field}", str(exc).split(": ", 1)[-1]) from None


def resolve_base(spec: str) -> Effects:
    from study.synthetic.effects import load

    base = load(spec)
    if base.draws:
        raise FitError(f"the fit's base {spec!r} carries parameter draws; start from one set")
    return base


# ----------------------------------------------------------------------------------------------
# The fit


@dataclass
class Evaluation:
    """One point of the fit: the lever values, the residuals and what the targets achieved."""

    values: list[float]
    residuals: list[float]
    achieved: list[float]
    cost: float
    flew: bool  # some block had to be flown (not all from the cache)


@dataclass
class FitResult:
    spec: FitSpec
    base: Effects
    effects: Effects  # the base with the fitted (rounded) lever values
    values: dict[str, float]
    start: dict[str, float]
    achieved: dict[str, float]
    residuals: dict[str, float]
    converged: bool
    evaluations: int  # evaluations that flew blocks
    history: list[Evaluation]
    jacobian: np.ndarray  # (targets, levers): residual per unit of scaled lever ([0, 1] range)
    table: pd.DataFrame  # the training cohorts' table at the fit
    wall_s: float
    targets: tuple[Target, ...] = ()

    def summary_rows(self) -> list[dict[str, Any]]:
        rows = []
        for t in self.targets or self.spec.targets:
            rows.append(
                {
                    "target": t.label,
                    "kind": t.kind,
                    "value": t.value,
                    "tolerance": t.tolerance,
                    "hard": t.hard,
                    "achieved": self.achieved[t.label],
                    "residual": self.residuals[t.label],
                    "source": t.source,
                }
            )
        return rows


def _residuals(targets: Sequence[Target], table: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """The scaled residuals (weighted: soft targets by sqrt(SOFT_WEIGHT)) and the achieved
    values of ``targets`` on ``table``."""
    got = np.array([t.achieved(table) for t in targets], float)
    r = np.array([t.residual(a) for a, t in zip(got, targets, strict=True)])
    r = np.where(np.isfinite(r), r, MISSING_RESIDUAL)
    w = np.array([1.0 if t.hard else math.sqrt(SOFT_WEIGHT) for t in targets])
    return r * w, got


def _hard_ok(targets: Sequence[Target], r: np.ndarray) -> bool:
    return all(abs(ri) <= 1.0 for ri, t in zip(r, targets, strict=True) if t.hard)


def run_fit(
    spec: FitSpec,
    evaluator: Evaluator,
    base: Effects | None = None,
    targets: Sequence[Target] | None = None,
    report: Callable[[str], None] | None = None,
) -> FitResult:
    """Fit ``spec``'s levers to its targets (or ``targets``) on its training cohorts (see the
    module docstring). ``report`` gets one line per evaluation."""
    t_start = time.perf_counter()
    targets = tuple(targets if targets is not None else spec.targets)
    base = base if base is not None else resolve_base(spec.base)
    levers = spec.levers
    lo = np.array([lv.lo for lv in levers])
    hi = np.array([lv.hi for lv in levers])
    span = hi - lo
    start = np.array([lv.get(base) for lv in levers])
    history: list[Evaluation] = []
    flown = 0

    def values_at(u: np.ndarray) -> np.ndarray:
        return np.array([round_value(v) for v in lo + np.clip(u, 0.0, 1.0) * span])

    def evaluate(u: np.ndarray) -> tuple[np.ndarray, pd.DataFrame]:
        nonlocal flown
        before = evaluator.flown_blocks
        table = evaluator.table(apply_levers(base, levers, values_at(u)), spec.training)
        r, got = _residuals(targets, table)
        flew = evaluator.flown_blocks > before
        flown += flew
        history.append(Evaluation(values_at(u).tolist(), r.tolist(), got.tolist(),
                                  float(r @ r), flew))  # fmt: skip
        if report is not None:
            worst = int(np.argmax(np.abs(r)))
            report(
                f"evaluation {len(history)} ({flown} flown): cost {r @ r:.2f}, worst "
                f"{targets[worst].label} {r[worst]:+.2f}"
            )
        return r, table

    steps = np.array([lv.step for lv in levers]) / span  # each lever's step, scaled
    n_lev, n_tar = len(levers), len(targets)

    probes: list[tuple[np.ndarray, np.ndarray, pd.DataFrame]] = []  # the last Jacobian's points

    def jacobian_at(u: np.ndarray, r: np.ndarray, cols: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Forward differences of the residuals ``rows`` in the levers ``cols`` at ``u``."""
        jac = np.zeros((len(rows), len(cols)))
        probes.clear()
        for c, j in enumerate(cols):
            h = steps[j] if u[j] + steps[j] <= 1.0 else -steps[j]
            uj = u.copy()
            uj[j] += h
            rj, tj = evaluate(uj)
            probes.append((uj, rj, tj))
            jac[:, c] = (rj[rows] - r[rows]) / h
        return jac

    def solve(
        u: np.ndarray, r: np.ndarray, table: pd.DataFrame, cols: np.ndarray, rows: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, pd.DataFrame, np.ndarray | None]:
        """Levenberg-Marquardt on the levers ``cols`` for the residuals ``rows`` (see the
        module docstring), from ``u``; returns the point it ends at and the Jacobian there
        (None when it did not need one)."""

        def part(x: np.ndarray) -> np.ndarray:
            return x[rows]

        def jacobian(u: np.ndarray, r: np.ndarray) -> np.ndarray:
            return jacobian_at(u, r, cols, rows)

        def cost(x: np.ndarray) -> float:
            return float(part(x) @ part(x))

        def done(x: np.ndarray) -> bool:
            return _hard_ok([targets[i] for i in rows], part(x))

        if done(r) or flown >= spec.max_evaluations:
            return u, r, table, None
        jac = jacobian(u, r)
        lam = 1e-2
        radius = TRUST_START  # the largest move of a lever per step, in units of its step
        while not done(r) and flown < spec.max_evaluations:
            a = jac.T @ jac
            g = jac.T @ part(r)
            delta = np.linalg.lstsq(
                a + lam * (np.diag(np.diag(a)) + 1e-6 * np.eye(len(cols))), -g, rcond=None
            )[0]
            if not np.all(np.isfinite(delta)):
                break
            over = float(np.max(np.abs(delta) / (radius * steps[cols])))
            if over > 1.0:
                delta /= over
            accepted = False
            for shrink in LINE_SEARCH:  # the step, then shorter ones along it
                u_new = u.copy()
                u_new[cols] = np.clip(u[cols] + shrink * delta, 0.0, 1.0)
                du = (u_new - u)[cols]
                if not np.any(np.abs(values_at(u_new) - values_at(u)) > 0):
                    break  # the step rounds away
                r_new, table_new = evaluate(u_new)
                if np.all(np.abs(r_new) < MISSING_RESIDUAL) and np.all(
                    np.abs(r) < MISSING_RESIDUAL
                ):
                    jac = jac + np.outer(part(r_new) - part(r) - jac @ du, du) / float(du @ du)
                if cost(r_new) < cost(r):
                    u, r, table = u_new, r_new, table_new
                    accepted = True
                    break
                if flown >= spec.max_evaluations:
                    break
            if accepted:
                lam = max(lam / 3.0, 1e-4)
                radius = min(radius * 1.5, TRUST_MAX)
                continue
            lam *= 4.0
            radius = max(radius / 2.0, TRUST_MIN)
            # No step along the model helped: move to the best point the Jacobian tried, if it
            # is better than here, and estimate the Jacobian afresh there.
            best = min(probes, key=lambda p: cost(p[1]), default=None)
            if best is not None and cost(best[1]) < cost(r):
                u, r, table = best
                if flown + len(cols) > spec.max_evaluations:
                    break
                jac = jacobian(u, r)
            elif radius <= TRUST_MIN:
                break
        return u, r, table, jac

    u = np.clip((start - lo) / span, 0.0, 1.0)
    if np.any((start < lo) | (start > hi)):
        log.warning("fit: a starting value lies outside its lever's bounds; clipped")
    r, table = evaluate(u)
    keys = [lv.key for lv in levers]
    labels = [t.label for t in targets]
    for stage_levers, stage_targets in spec.stages:
        cols = np.array([keys.index(k) for k in stage_levers if k in keys], int)
        rows = np.array([labels.index(t) for t in stage_targets if t in labels], int)
        if len(cols) and len(rows):
            if report is not None:
                report(f"stage: {', '.join(stage_levers)} for {', '.join(stage_targets)}")
            u, r, table, _ = solve(u, r, table, cols, rows)
    if report is not None and spec.stages:
        report("stage: every lever for every target")
    every, all_targets = np.arange(n_lev), np.arange(n_tar)
    u, r, table, jac = solve(u, r, table, every, all_targets)
    if jac is None:  # within tolerance from the start: the draws still need the Jacobian
        jac = jacobian_at(u, r, every, all_targets)
    values = values_at(u)
    fitted = apply_levers(base, levers, values)
    got = [t.achieved(table) for t in targets]
    raw_r = [t.residual(g) for g, t in zip(got, targets, strict=True)]
    return FitResult(
        spec=spec,
        base=base,
        effects=fitted,
        values={lv.key: float(v) for lv, v in zip(levers, values, strict=True)},
        start={lv.key: float(v) for lv, v in zip(levers, start, strict=True)},
        achieved={t.label: float(g) for t, g in zip(targets, got, strict=True)},
        residuals={t.label: float(x) for t, x in zip(targets, raw_r, strict=True)},
        converged=_hard_ok(targets, np.array(raw_r)),
        evaluations=flown,
        history=history,
        jacobian=jac,
        table=table,
        wall_s=time.perf_counter() - t_start,
        targets=targets,
    )


# ----------------------------------------------------------------------------------------------
# The held-out check

DETECT_AT_LEAST = 0.80  # an effect the targets claim: detected in at least this share
REJECT_AT_MOST = 0.15  # a null, and every outcome under ``none``: rejected in at most this share


@dataclass
class HeldOutCheck:
    """The held-out check (see the module docstring): per outcome the planted direction, the
    share of studies that detect it (a null: that reject in either direction) under the
    fitted effects and under ``none``, and whether the criterion holds."""

    cohorts: list[dict[str, int]]
    none_cohort: dict[str, int]
    studies: int
    participants: int
    alpha: float
    rows: list[dict[str, Any]]
    wall_s: float

    @property
    def passed(self) -> bool:
        return all(r["ok"] for r in self.rows)

    @property
    def misses(self) -> list[dict[str, Any]]:
        return [r for r in self.rows if not r["ok"]]

    def to_dict(self) -> dict[str, Any]:
        return {
            "cohorts": self.cohorts,
            "none_cohort": self.none_cohort,
            "studies": self.studies,
            "participants": self.participants,
            "alpha": self.alpha,
            "detect_at_least": DETECT_AT_LEAST,
            "reject_at_most": REJECT_AT_MOST,
            "passed": self.passed,
            "outcome": self.rows,
        }


def check_tables(
    fitted: pd.DataFrame,
    null: pd.DataFrame | None,
    targets: Sequence[Target],
    *,
    studies: int = 200,
    participants: int = 14,
    alpha: float = 0.05,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """The held-out criterion on two participant tables (the fitted effects' and ``none``'s):
    one row per outcome of the study."""
    from study.analysis.stats import MEASURES
    from study.synthetic.power import PowerSettings, estimate_power

    settings = PowerSettings(
        sizes=(participants,), studies=studies, seed=seed, alpha=alpha, verify=1
    )
    claims = {t.outcome: t for t in targets if t.claim in ("effect", "null")}
    planted = {k: t.direction for k, t in claims.items()}
    res = estimate_power(fitted, settings, planted, "targets").set_index("outcome")
    res_none = None
    if null is not None:
        zero = {o.key: 0 for o in MEASURES}
        res_none = estimate_power(null, settings, zero, "effects none").set_index("outcome")
    rows = []
    for o in MEASURES:
        if o.key not in res.index:
            continue
        t = claims.get(o.key)
        rate = float(res.loc[o.key, "power"])
        rejected = float(res.loc[o.key, "rejections"]) / studies
        claim = t.claim if t is not None else ""
        ok = True
        if claim == "effect":
            ok = rate >= DETECT_AT_LEAST
        elif claim == "null":
            ok = rate <= REJECT_AT_MOST
        row: dict[str, Any] = {
            "outcome": o.key,
            "claim": claim,
            "planted": int(res.loc[o.key, "planted"]),
            "rate": rate,
            "rejected": rejected,
        }
        if res_none is not None and o.key in res_none.index:
            none_rate = float(res_none.loc[o.key, "power"])
            row["rate_none"] = none_rate
            ok = ok and none_rate <= REJECT_AT_MOST
        row["ok"] = bool(ok)
        rows.append(row)
    return rows


def held_out_check(
    effects: Effects,
    spec: FitSpec,
    evaluator: Evaluator,
    *,
    targets: Sequence[Target] | None = None,
    studies: int = 200,
    participants: int = 14,
    alpha: float = 0.05,
    seed: int = 0,
) -> HeldOutCheck:
    """The held-out check of ``effects`` on ``spec``'s held-out cohorts (see the module
    docstring)."""
    from study.synthetic.effects import none

    if not spec.held_out:
        raise FitError(f"the fit {spec.name!r} names no held-out cohorts")
    t0 = time.perf_counter()
    fitted = evaluator.table(effects, spec.held_out)
    null = evaluator.table(none(), [spec.none_held_out]) if spec.none_held_out else None
    rows = check_tables(
        fitted, null, targets if targets is not None else spec.targets, studies=studies,
        participants=participants, alpha=alpha, seed=seed,
    )  # fmt: skip
    return HeldOutCheck(
        cohorts=[c.to_dict() for c in spec.held_out],
        none_cohort=spec.none_held_out.to_dict() if spec.none_held_out else {},
        studies=studies,
        participants=participants,
        alpha=alpha,
        rows=rows,
        wall_s=time.perf_counter() - t0,
    )


# ----------------------------------------------------------------------------------------------
# A lab's pilot

# The levers of a pilot fit: per interface, one lever for each outcome whose level it sets
# (docs/design.md section 14).
PILOT_LEVER_OUTCOMES: dict[str, tuple[str, float, float, float]] = {
    "pace": ("completion_time_s", 0.2, 4.0, 0.08),
    "gate_aim_sd_m": ("gate_error_m", 0.0, 1.5, 0.4),
    "drift_lat": ("excess_horizontal_m", 0.0, 0.4, 0.05),
    "drift_vert": ("excess_vertical_m", 0.0, 0.3, 0.03),
    "exertion": ("tlx_physical", 0.0, 10.0, 0.2),
}
# An absolute floor for a level target's tolerance, per outcome (units of the outcome).
LEVEL_FLOORS: dict[str, float] = {
    "completion_time_s": 1.0,
    "gate_error_m": 0.02,
    "excess_horizontal_m": 0.5,
    "excess_vertical_m": 0.5,
    "tlx_physical": 2.0,
    "collection_yield": 0.005,
    "crashes": 0.1,
    "command_variation": 5.0,
    "multi_dof_pct": 1.0,
}
LEVEL_SE_FRACTION = 0.5  # a level target's tolerance: this share of the pilot mean's SE


def pilot_levers(names: Sequence[str] | None = None) -> tuple[tuple[Lever, str], ...]:
    """The pilot levers (both interfaces) with their outcomes, ``names`` of
    :data:`PILOT_LEVER_OUTCOMES` (default all)."""
    names = list(names) if names else list(PILOT_LEVER_OUTCOMES)
    unknown = [n for n in names if n not in PILOT_LEVER_OUTCOMES]
    if unknown:
        raise ConfigError(
            "levers",
            f"unknown pilot lever {unknown[0]!r}; one of {', '.join(PILOT_LEVER_OUTCOMES)}",
        )
    out = []
    for iface in INTERFACES:
        for n in names:
            outcome, lo, hi, step = PILOT_LEVER_OUTCOMES[n]
            out.append((Lever(f"{iface}.{n}", lo, hi, step), outcome))
    return tuple(out)


def level_targets(
    table: pd.DataFrame, levers: Sequence[tuple[Lever, str]], source: str = "pilot"
) -> tuple[Target, ...]:
    """A level target per lever: the mean of its outcome under its interface in ``table``, with
    a tolerance of :data:`LEVEL_SE_FRACTION` of that mean's standard error (at least the
    outcome's :data:`LEVEL_FLOORS`)."""
    out = []
    for lever, outcome in levers:
        iface = lever.table
        v = table.loc[table["interface"] == iface, outcome].astype(float).dropna()
        if not len(v):
            raise FitError(f"the {source} has no {outcome} under {iface}")
        se = float(v.std(ddof=1)) / math.sqrt(len(v)) if len(v) > 1 else 0.0
        tol = max(LEVEL_SE_FRACTION * se, LEVEL_FLOORS.get(outcome, 1e-6))
        label = f"{source}: mean of {len(v)}"
        out.append(Target(outcome, "level", float(v.mean()), tol, iface, source=label))
    return tuple(out)


@dataclass
class PilotData:
    """A pilot read through :func:`study.analysis.report.collect`: its participant table and
    the protocol its participants were run with."""

    root: Path
    table: pd.DataFrame
    protocol: ProtocolSettings
    participants: list[str]
    problems: list[str]


def read_pilot(root: Path | str) -> PilotData:
    """The pilot participants of the results root ``root`` (those with both interfaces)."""
    from study.analysis.report import collect

    root = Path(root)
    if not (root / "ledger.csv").is_file():
        raise FitError(f"{root} is not a results root (no ledger.csv)")
    data = collect(root)
    table = data.participants
    if table.empty:
        raise FitError(f"{root}: no participant with recorded runs")
    both = table.groupby("participant")["interface"].nunique()
    keep = sorted(str(p) for p in both[both == 2].index)
    if len(keep) < 2:
        raise FitError(f"{root}: a pilot needs at least 2 participants with both interfaces")
    from study.records.participants import ResultsRoot

    protocols: dict[str, ProtocolSettings] = {}
    for item in ResultsRoot(root).listing():
        if item.participant is not None:
            if item.participant.id in keep:
                settings = item.participant.protocol.settings
                protocols[json.dumps(settings.to_dict(), sort_keys=True)] = settings
            item.participant.close()
    if len(protocols) != 1:
        raise FitError(
            f"{root}: the pilot participants were run with {len(protocols)} different protocols"
            " (courses); fit a pilot run with one"
        )
    proto = next(iter(protocols.values()))
    return PilotData(root, table[table["participant"].isin(keep)].copy(), proto, keep,
                     list(data.problems))  # fmt: skip


def bootstrap_draws(
    result: FitResult,
    pilot: pd.DataFrame,
    levers: Sequence[tuple[Lever, str]],
    draws: int,
    seed: int = 0,
) -> tuple[list[Effects], np.ndarray]:
    """``draws`` parameter draws, one per bootstrap resample of the pilot's participants (both
    interfaces of a participant together): the targets of the resample, and the fit re-solved
    for them by one Gauss-Newton step from ``result`` with its Jacobian. Returns the draws and
    their lever values (draws, levers)."""
    if draws < 1:
        return [], np.zeros((0, len(levers)))
    spec = result.spec
    targets = result.targets
    lo = np.array([lv.lo for lv in spec.levers])
    span = np.array([lv.hi - lv.lo for lv in spec.levers])
    u0 = (np.array([result.values[lv.key] for lv in spec.levers]) - lo) / span
    r0 = np.array([result.residuals[t.label] for t in targets])
    jac = result.jacobian
    a = jac.T @ jac
    reg = a + 1e-3 * (np.diag(np.diag(a)) + 1e-6 * np.eye(len(u0)))
    pids = sorted(pilot["participant"].astype(str).unique())
    rng = np.random.default_rng(np.random.SeedSequence([seed, 23]))
    out: list[Effects] = []
    values = np.zeros((draws, len(u0)))
    for b in range(draws):
        chosen = rng.choice(pids, len(pids), replace=True)
        parts = []
        for i, pid in enumerate(chosen):
            rows = pilot[pilot["participant"].astype(str) == pid].copy()
            rows["participant"] = f"B{i:03d}"
            parts.append(rows)
        sample = pd.concat(parts, ignore_index=True)
        new = level_targets(sample, levers)
        # The residuals at the fit against the resample's targets: r0 + (old - new) / tol.
        r = r0 + np.array(
            [(t.value - n.value) / t.tolerance for t, n in zip(targets, new, strict=True)]
        )
        u = np.clip(u0 + np.linalg.solve(reg, -(jac.T @ r)), 0.0, 1.0)
        v = np.array([round_value(x) for x in lo + u * span])
        values[b] = v
        out.append(apply_levers(result.effects, spec.levers, v))
    return out, values


def pilot_spec(
    levers: Sequence[tuple[Lever, str]],
    base: str,
    training: Sequence[Cohort],
    max_evaluations: int = 40,
) -> FitSpec:
    """The fit of a pilot: ``levers`` on ``training`` cohorts (targets come from the pilot)."""
    placeholder = tuple(
        Target(outcome, "level", 0.0, 1.0, lever.table) for lever, outcome in levers
    )
    return FitSpec(
        name="pilot",
        base=base,
        levers=tuple(lv for lv, _ in levers),
        targets=placeholder,
        training=tuple(training),
        max_evaluations=max_evaluations,
    )


# ----------------------------------------------------------------------------------------------
# The effects file a fit writes


def _changed(table: Any, reference: Any) -> dict[str, Any]:
    """The fields of ``table`` that differ from ``reference`` (same dataclass)."""
    out = {}
    for f in dataclasses.fields(table):
        v, ref = getattr(table, f.name), getattr(reference, f.name)
        if v != ref:
            out[f.name] = v
    return out


def effects_document(
    effects: Effects,
    name: str,
    fit_info: Mapping[str, Any],
    draws: Sequence[Effects] = (),
) -> dict[str, Any]:
    """The TOML document of fitted ``effects``: ``base = "defaults"`` and every parameter that
    differs from the defaults (so the file does not change meaning when a preset is refitted),
    the ``draws`` as differences from the file's own tables, and ``[fit]``."""
    from study.synthetic.effects import defaults

    ref = defaults()
    doc: dict[str, Any] = {"base": "defaults", "name": name}
    for table in TABLES:
        changed = _changed(getattr(effects, table), getattr(ref, table))
        if changed:
            doc[table] = changed
    if draws:
        doc["draws"] = []
        for d in draws:
            entry = {}
            for table in TABLES:
                changed = _changed(getattr(d, table), getattr(effects, table))
                if changed:
                    entry[table] = changed
            doc["draws"].append(entry)
    doc["fit"] = _toml_ready(dict(fit_info))
    return doc


def _toml_ready(value: Any) -> Any:
    """``value`` with what TOML cannot hold made plain (NaN as a string, None left out)."""
    if isinstance(value, dict):
        return {str(k): _toml_ready(v) for k, v in value.items() if v is not None}
    if isinstance(value, list | tuple):
        return [_toml_ready(v) for v in value if v is not None]
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return _toml_ready(float(value))
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def write_effects(path: Path | str, doc: Mapping[str, Any], header: str = "") -> Path:
    """Write an effects document (atomically) and check that it reads back."""
    import tomli_w

    from core.fsio import atomic_write_text
    from study.synthetic.effects import from_dict

    path = Path(path)
    text = tomli_w.dumps(dict(doc))
    lines = "".join(f"# {line}\n" if line else "#\n" for line in header.splitlines())
    atomic_write_text(path, lines + text)
    from study.synthetic.effects import load

    back = load(path)
    want = from_dict(dict(doc), str(path))
    if back.parameters() != want.parameters():
        raise FitError(f"{path}: the written effects file does not read back as written")
    return path


def fit_info(
    result: FitResult,
    *,
    targets_name: str,
    check: HeldOutCheck | None = None,
    pilot: PilotData | None = None,
    draws: int = 0,
) -> dict[str, Any]:
    """The ``[fit]`` table: method, software, the training and held-out cohorts, the levers
    (start and fitted value), the targets with what the training cohorts achieved, and the
    held-out check."""
    from datetime import UTC, datetime

    from sim.provenance import software_info

    info = software_info()
    out: dict[str, Any] = {
        "method": "Levenberg-Marquardt with Broyden updates on common random numbers "
        "(study.synthetic.fit)",
        "targets": targets_name,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "software": {k: v for k, v in info.items() if v is not None},
        "converged": result.converged,
        "evaluations": result.evaluations,
        "wall_s": round(result.wall_s, 1),
        "training": [c.to_dict() for c in result.spec.training],
        "held_out": [c.to_dict() for c in result.spec.held_out],
        "none_held_out": result.spec.none_held_out.to_dict() if result.spec.none_held_out else {},
        "lever": [
            {**lv.to_dict(), "start": result.start[lv.key], "value": result.values[lv.key]}
            for lv in result.spec.levers
        ],
        "target": [
            {k: v for k, v in row.items() if k != "source" or v} for row in result.summary_rows()
        ],
    }
    if pilot is not None:
        out["pilot"] = {
            "root": str(pilot.root),
            "participants": pilot.participants,
            "protocol": pilot.protocol.to_dict(),
            "draws": draws,
        }
    if check is not None:
        out["check"] = check.to_dict()
    return out
