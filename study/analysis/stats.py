"""Study statistics (paper section IV, docs/design.md section 8).

* Per participant and interface, each outcome is the mean of the two recorded runs.
* Interfaces are compared with the two-sided Wilcoxon signed-rank test on the paired differences
  ``d = body - transmitter``, computed **exactly** also with ties and zeros: zero differences are
  dropped (Wilcoxon's convention, scipy's ``zero_method="wilcox"``), the absolute nonzero
  differences are ranked with average ranks for ties, and the null distribution of ``W+`` (sum
  of the ranks of positive differences) is obtained by enumerating all ``2^m`` sign assignments
  of the ``m`` nonzero ranks (vectorised; m = 14 is 16 384 assignments). For m > 20 an
  equivalent exact count over the doubled (integer) ranks is used. Ranks are handled as doubled
  integers throughout, so no comparison needs a tolerance. The p-value is
  ``P(|W+ - m(m+1)/4| >= |w+ - m(m+1)/4|)``. All-zero differences (or none at all) give p = 1
  (no evidence of a difference) without enumerating. scipy's ``method="exact"`` is not used:
  it is not exact with ties or zeros.
* **How the differences are formed.** Ties and zeros only work if equal differences are equal
  numbers: float noise (45/316 is 0.14240506329113925, the mean of 44/316 and 46/316 is
  ...922) splits a tie into two ranks, or turns a zero into a tiny nonzero difference, and
  silently changes W+ and p (seen once: collection yield W+ 48, p 0.795 instead of 49.5, 0.865).
  So each participant value is first turned into an exact rational (:func:`exact_value`) and the
  difference is taken in :class:`fractions.Fraction` arithmetic:

  - outcomes that are counts or fractions of fixed totals declare a ``grid``: their participant
    values are multiples of ``1 / grid`` (collection yield: stars / 316 averaged over up to 12
    runs; crash and disconnection counts averaged over runs; weighted TLX sum(rating x weight)
    / 15; SUS sum x 2.5; TLX ratings). The float is snapped to the nearest fraction with a
    denominator of at most ``grid``, which recovers the exact value because float noise
    (~1e-16) is far below the spacing of such fractions (>= 1 / grid^2). A value the snap does
    not reproduce to ``SNAP_TOLERANCE`` (relative) is not on the grid (say a course with
    another star total) and falls back to the rounding below;
  - every other outcome (times, lengths, E_cmd, the multi-DOF and co-change percentages, whose
    denominators are the run's tick counts) is rounded to ``SIGNIFICANT_DIGITS`` = 12
    significant digits of the participant value (relative to its own magnitude, so a small
    difference of large values keeps its digits) and the rounded decimals are subtracted
    exactly. Values equal to 12 digits tie; measurement precision is far coarser than that.
* Holm's step-down adjustment within each outcome family (:data:`FAMILIES`). The families are
  the ones the paper's adjusted p-values imply; checked against every number the paper gives
  (n = 14 without ties, the exact two-sided p of W = min(W+, W-) is P(W) below):

  - *trajectory* (D_path, H_exc, V_exc; m = 3): D_path's Holm p 0.032 = 3 x P(13) = 3 x 0.01074,
    V_exc's 0.049 = 2 x P(17) = 2 x 0.02454, H_exc's 0.153 = 1 x P(29) = 0.15308: the three
    reported values are exactly the step-down of one family of three.
  - *subjective* (weighted TLX, SUS; m = 2): raw 0.241 = P(33) and 0.491 give the reported
    0.482 (2 x 0.241) and 0.491 (max(0.482, 1 x 0.491)), as docs/design.md section 8 says.
  - *tlx_subscales* (the six ratings; m = 6): physical demand, all 14 higher, P(0) = 0.000122;
    6 x 0.000122 = 0.00073, the reported "< 0.001". The paper gives no other subscale p, so
    one family of eight (TLX, SUS and the subscales) is not ruled out by its numbers alone (it
    would need all six subscale p below 0.241 to leave TLX at 0.482); the subscales are the
    components of the weighted score, so they are tested as their own family, as the issue and
    docs/design.md say.
  - *command* (E_cmd, multi-DOF; m = 2): both "< 0.001" with every participant in the same
    direction: 2 x 0.000122 = 0.00024. With the 10 co-change pairs in the same family (m = 12)
    they would be 0.0015, reported as 0.001, not "< 0.001"; so the pairs are a family of their own.
  - *co_change* (the 10 pairs; m = 10): vertical-forward, forward-spacing and vertical-spacing
    "p = 0.001 each": 10 x 0.000122 = 0.00122 for the smallest, and the step-down keeps the
    next two at that value.
  - *traversal* (T, L, mean speed; m = 3): T 0.001 (13 of 14 faster: 3 x P(2) = 0.0011),
    L 0.011 = 1 x P(13) (the largest of the three), mean speed 0.001 (2 x P(2) = 0.0007).
  - *task* (gate error, yield, crashes, disconnections; m = 4): all four 1.000.

  ``tests/study/test_report_families.py`` rebuilds these numbers from constructed differences.
* The smallest p the test can give: with ``m`` nonzero differences the most extreme outcome
  (every sign the same) has probability ``2 / 2^m`` two-sided (:func:`min_attainable_p`), so with
  fewer than 6 pairs (2 / 32 = 0.0625) no outcome can reach p < :data:`ALPHA` = 0.05, and
  Holm's adjustment over ``k`` outcomes multiplies that floor by ``k``. ``stats.csv`` carries the
  floor of each outcome (``p_min``) and the report says so next to a family that cannot reach
  ``ALPHA``, instead of showing p = 1.000 without comment.
* Effect size: the matched-pairs rank-biserial correlation ``(W+ - W-) / (W+ + W-)`` (positive
  when body motion gives larger values).
* Descriptives as the paper reports them: means per interface, the mean difference, percent
  change relative to the transmitter, and how many participants improved (counted from the exact
  differences, so a float-noise difference is not a participant who changed).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np
import pandas as pd

from core.kinds import Interface
from study.analysis.metrics import CO_CHANGE_METRICS, COMMANDS, DEFAULT_STARS, METRIC_BY_KEY
from study.records.questionnaires import TLX_SUBSCALES

log = logging.getLogger(__name__)

ALPHA = 0.05  # the significance level of the report's stars and its attainability note
ENUMERATION_LIMIT = 20  # up to this many nonzero differences, enumerate the sign flips
SIGNIFICANT_DIGITS = 12  # rounding of participant values that have no exact grid
SNAP_TOLERANCE = 1e-12  # relative: how close a float must be to its snapped grid fraction
# Participant values are means of the recorded runs (two; the grids allow 1 to 4 runs).
RUN_MEANS = 12  # lcm(1, 2, 3, 4)


@dataclass(frozen=True)
class Measure:
    """One measure the study compares between the interfaces (a row of ``stats.csv``, whose
    ``outcome`` column holds its key). Not :class:`core.kinds.RunOutcome`, how a run ended."""

    key: str  # column of participants.csv
    label: str
    unit: str
    family: str
    better: str | None  # "lower", "higher" or None (no direction is "better")
    # Participant values are exact multiples of 1 / grid (counts, fractions of fixed totals);
    # None for continuous measures. See "How the differences are formed" above.
    grid: int | None = None

    @classmethod
    def of(cls, key: str, family: str, better: str | None, grid: int | None = None) -> Measure:
        """The measure of the per-run metric ``key``, under the metric's own label and unit
        (:data:`study.analysis.metrics.METRICS`: one label per metric everywhere)."""
        m = METRIC_BY_KEY[key]
        return cls(m.key, m.label, m.unit, family, better, grid)


FAMILIES = (
    "traversal",
    "trajectory",
    "command",
    "co_change",
    "task",
    "subjective",
    "tlx_subscales",
)
"""The Holm families, in the order of the paper's results section (see the module docstring for
the check against the paper's adjusted p-values). ``stats.csv``'s ``family`` column holds these
names and ``report.md`` heads each table with the family's name and label."""
FAMILY_LABELS = {
    "traversal": "Traversal efficiency",
    "trajectory": "Trajectory characteristics",
    "command": "Delivered-command behaviour",
    "co_change": "Pairwise command co-change",
    "task": "Task performance and swarm integrity",
    "subjective": "Subjective experience",
    "tlx_subscales": "NASA-TLX subscales",
}

MEASURES: tuple[Measure, ...] = (
    Measure.of("completion_time_s", "traversal", "lower"),
    Measure.of("path_length_m", "traversal", "lower"),
    Measure.of("mean_speed_mps", "traversal", "higher"),
    Measure.of("path_directness", "trajectory", "higher"),
    Measure.of("excess_horizontal_m", "trajectory", "lower"),
    Measure.of("excess_vertical_m", "trajectory", "lower"),
    Measure.of("command_variation", "command", "lower"),
    Measure.of("multi_dof_pct", "command", "higher"),
    *(Measure.of(m.key, "co_change", None) for m in CO_CHANGE_METRICS),
    Measure.of("gate_error_m", "task", "lower"),
    Measure.of("collection_yield", "task", "higher", RUN_MEANS * DEFAULT_STARS),
    Measure.of("crashes", "task", "lower", RUN_MEANS),
    Measure.of("disconnections", "task", "lower", RUN_MEANS),
    Measure("tlx_weighted", "NASA-TLX (weighted)", "", "subjective", "lower", 15),
    Measure("sus", "SUS", "", "subjective", "higher", 2),
    *(
        Measure(f"tlx_{s.key}", f"TLX {s.title}", "", "tlx_subscales", "lower", 1)
        for s in TLX_SUBSCALES
    ),
)
MEASURE_BY_KEY = {o.key: o for o in MEASURES}
RUN_MEASURE_KEYS = tuple(o.key for o in MEASURES if o.family not in ("subjective", "tlx_subscales"))
CHANGE_KEYS = tuple(f"change_{c}" for c in COMMANDS)


# ----------------------------------------------------------------------------------------------
# The exact signed-rank test


Number = float | int | Fraction


def exact_value(x: float, grid: int | None = None) -> Fraction:
    """The participant value ``x`` as an exact rational: snapped to the nearest fraction with a
    denominator of at most ``grid`` when that reproduces ``x`` (counts and fractions of fixed
    totals), otherwise ``x`` rounded to ``SIGNIFICANT_DIGITS`` significant digits."""
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"not a finite value: {x!r}")
    if grid is not None:
        snapped = Fraction(x).limit_denominator(grid)
        if abs(float(snapped) - x) <= SNAP_TOLERANCE * max(1.0, abs(x)):
            return snapped
        log.debug("%r is not a multiple of 1/%d; rounded instead", x, grid)
    return Fraction(f"{x:.{SIGNIFICANT_DIGITS - 1}e}")


def paired_differences(
    transmitter: Sequence[float], body: Sequence[float], grid: int | None = None
) -> list[Fraction]:
    """``body - transmitter`` per participant, exactly (see "How the differences are formed")."""
    if len(transmitter) != len(body):
        raise ValueError("transmitter and body need one value per participant each")
    return [
        exact_value(b, grid) - exact_value(t, grid) for t, b in zip(transmitter, body, strict=True)
    ]


@dataclass(frozen=True)
class SignedRankResult:
    n: int  # pairs
    n_nonzero: int
    w_plus: float
    w_minus: float
    statistic: float  # min(W+, W-), the usual two-sided W
    p: float
    rank_biserial: float


def doubled_average_ranks(values: Sequence[Fraction]) -> list[int]:
    """Twice the average rank (1-based, ties share the mean of their positions) of each value:
    integers, so that sums and comparisons of ranks are exact."""
    order = sorted(range(len(values)), key=values.__getitem__)
    out = [0] * len(values)
    i = 0
    while i < len(order):
        j = i
        while j + 1 < len(order) and values[order[j + 1]] == values[order[i]]:
            j += 1
        for k in range(i, j + 1):
            out[order[k]] = i + j + 2  # 2 x mean of the ranks i+1 .. j+1
        i = j + 1
    return out


def _null_enumerated(r2: np.ndarray) -> np.ndarray:
    """2 W+ of every one of the 2^m sign assignments of the doubled ranks ``r2`` (vectorised in
    blocks: the low 14 ranks as a table, each assignment of the others added to it)."""
    m = len(r2)
    lo = min(m, 14)
    low_codes = np.arange(2**lo, dtype=np.int64)[:, None]
    low = ((low_codes >> np.arange(lo, dtype=np.int64)) & 1) @ r2[:lo]
    high_codes = np.arange(2 ** (m - lo), dtype=np.int64)[:, None]
    high = ((high_codes >> np.arange(m - lo, dtype=np.int64)) & 1) @ r2[lo:]
    return (high[:, None] + low[None, :]).ravel()


def _null_counts(r2: np.ndarray) -> list[int]:
    """Exact null distribution of 2 W+ over the doubled ranks: ``counts[s]`` assignments give
    2 W+ = s (Python ints: exact for any m)."""
    total = int(r2.sum())
    counts = [0] * (total + 1)
    counts[0] = 1
    reach = 0
    for wi in r2.tolist():
        for s in range(reach, -1, -1):
            if counts[s]:
                counts[s + wi] += counts[s]
        reach += wi
    return counts


def signed_rank_test(d: Sequence[Number]) -> SignedRankResult:
    """Exact two-sided Wilcoxon signed-rank test of the paired differences ``d``.

    ``d`` may hold floats (taken at their exact binary value: equal bits tie), ints or
    :class:`~fractions.Fraction` (from :func:`paired_differences`); non-finite floats are left
    out. Zeros are dropped (``zero_method="wilcox"``)."""
    if isinstance(d, np.ndarray) and d.ndim != 1:
        raise ValueError("expected a 1-D sequence of differences")
    exact: list[Fraction] = []
    for v in d:
        if isinstance(v, Fraction | int | np.integer):
            exact.append(Fraction(v))
        elif isinstance(v, float | np.floating):
            if math.isfinite(v):
                exact.append(Fraction(float(v)))
        else:
            raise ValueError(f"expected a 1-D sequence of numbers, got {type(v).__name__}")
    n = len(exact)
    nz = [v for v in exact if v != 0]
    m = len(nz)
    if m == 0:
        return SignedRankResult(n, 0, 0.0, 0.0, 0.0, 1.0, 0.0)
    r2 = np.array(doubled_average_ranks([abs(v) for v in nz]), dtype=np.int64)
    positive = np.array([v > 0 for v in nz])
    s_plus = int(r2[positive].sum())  # 2 W+
    s_minus = int(r2[~positive].sum())
    centre2 = m * (m + 1) // 2  # 2 x E[W+] = m(m+1)/2, an integer
    dev2 = abs(s_plus - centre2)
    if m <= ENUMERATION_LIMIT:
        null = _null_enumerated(r2)
        extreme = int(np.count_nonzero(np.abs(null - centre2) >= dev2))
    else:
        counts = _null_counts(r2)
        extreme = sum(c for s, c in enumerate(counts) if c and abs(s - centre2) >= dev2)
    p = min(1.0, extreme / 2**m)
    w_plus, w_minus = s_plus / 2, s_minus / 2
    rbc = (s_plus - s_minus) / (s_plus + s_minus)
    return SignedRankResult(n, m, w_plus, w_minus, min(w_plus, w_minus), p, rbc)


def min_attainable_p(n: int) -> float:
    """The smallest two-sided p of the exact signed-rank test with ``n`` nonzero differences:
    ``2 / 2^n`` (the two all-same-sign outcomes of the ``2^n`` sign flips), 1 for ``n <= 1``.
    Ties do not lower it: the all-same-sign outcome stays one of the two most extreme."""
    if n < 0:
        raise ValueError(f"a number of pairs cannot be negative, got {n}")
    return min(1.0, 2.0 / 2**n)


def pairs_needed(alpha: float = ALPHA, adjusted_over: int = 1) -> int:
    """The fewest nonzero pairs with which ``adjusted_over x min_attainable_p(n) < alpha``:
    6 for 0.05 alone (2/64 = 0.031), 7 for a Holm family of two, 8 for one of six."""
    if not 0 < alpha <= 1 or adjusted_over < 1:
        raise ValueError(
            f"need 0 < alpha <= 1 and adjusted_over >= 1, got {alpha}, {adjusted_over}"
        )
    n = 1
    while adjusted_over * min_attainable_p(n) >= alpha:
        n += 1
    return n


def holm(pvalues: Sequence[float]) -> np.ndarray:
    """Holm step-down adjusted p-values; NaN entries stay NaN and do not count in the family."""
    p = np.asarray(pvalues, dtype=float)
    out = np.full_like(p, np.nan)
    ok = np.flatnonzero(np.isfinite(p))
    k = len(ok)
    if k == 0:
        return out
    order = ok[np.argsort(p[ok], kind="stable")]
    running = 0.0
    for i, idx in enumerate(order):
        running = max(running, min(1.0, (k - i) * p[idx]))
        out[idx] = running
    return out


def stars(p: float | None) -> str:
    if p is None or not math.isfinite(p):
        return ""
    if p < 0.001:
        return "***"
    if p < 0.01:
        return "**"
    if p < ALPHA:
        return "*"
    return ""


# ----------------------------------------------------------------------------------------------
# Study-level comparison


def participant_means(runs: pd.DataFrame, keys: Sequence[str] = RUN_MEASURE_KEYS) -> pd.DataFrame:
    """Mean of the recorded runs per participant and interface. ``runs`` needs ``participant``,
    ``interface`` and the outcome columns; only rows with ``used`` true are averaged (all rows
    if there is no ``used`` column). A run without a value (a run that timed out has no
    completion time) makes that participant's mean missing rather than the mean of the other
    run, so the participant drops out of that one comparison (its ``n`` says so)."""
    df = runs
    if "used" in df.columns:
        df = df[df["used"].astype(bool)]
    cols = [k for k in keys if k in df.columns]
    grouped = df.groupby(["participant", "interface"], sort=True)
    means = grouped[cols].agg(lambda v: v.astype(float).mean(skipna=False)).astype(float)
    means["n_runs"] = grouped.size()
    return means.reset_index()


def paired(table: pd.DataFrame, key: str) -> pd.DataFrame:
    """Participants with a finite value of ``key`` under both interfaces: columns transmitter,
    body (indexed by participant)."""
    wide = table.pivot(index="participant", columns="interface", values=key)
    pair = [Interface.TRANSMITTER.value, Interface.BODY.value]
    for iface in pair:
        if iface not in wide.columns:
            wide[iface] = np.nan
    return wide[pair].astype(float).dropna()


def _sd(values: np.ndarray, n: int) -> float:
    return float(values.std(ddof=1)) if n > 1 else math.nan


def _means_columns(tx: np.ndarray, body: np.ndarray, n: int) -> dict[str, float]:
    """Means and SDs per interface, the difference (body - transmitter) and the percent change
    (NaN without pairs, and the change NaN when the transmitter mean is 0)."""
    mt = float(tx.mean()) if n else math.nan
    mb = float(body.mean()) if n else math.nan
    diff = mb - mt
    return {
        "mean_transmitter": mt,
        "mean_body": mb,
        "sd_transmitter": _sd(tx, n),
        "sd_body": _sd(body, n),
        "difference": diff,
        "percent_change": 100.0 * diff / mt if n and mt != 0 else math.nan,
    }


def _direction_columns(d: Sequence[Fraction], better: str | None) -> dict[str, Any]:
    """How many participants were lower, higher and equal with body motion, and (for a measure
    with a better direction) how many improved."""
    lower = sum(1 for v in d if v < 0)
    higher = sum(1 for v in d if v > 0)
    return {
        "n_body_lower": lower,
        "n_body_higher": higher,
        "n_equal": len(d) - lower - higher,
        "better": better or "",
        "n_improved": {"lower": lower, "higher": higher}.get(better or ""),
    }


def _test_columns(res: SignedRankResult, n: int) -> dict[str, float | int]:
    """The signed-rank test's columns; all NaN but ``n_nonzero`` without pairs."""
    if not n:
        nan = math.nan
        return {"W": nan, "W_plus": nan, "n_nonzero": res.n_nonzero, "p": nan, "p_min": nan}
    return {
        "W": res.statistic,
        "W_plus": res.w_plus,
        "n_nonzero": res.n_nonzero,
        "p": res.p,
        "p_min": min_attainable_p(res.n_nonzero),
    }


def _compare_one(table: pd.DataFrame, o: Measure) -> dict[str, Any]:
    """One measure's row of :func:`compare` (before the family columns)."""
    pr = paired(table, o.key)
    tx, body = pr[Interface.TRANSMITTER].to_numpy(), pr[Interface.BODY].to_numpy()
    d = paired_differences(tx, body, o.grid)  # exact: equal differences tie
    res = signed_rank_test(d)
    n = len(d)
    return {
        "outcome": o.key,
        "label": o.label,
        "unit": o.unit,
        "family": o.family,
        "n": n,
        **_means_columns(tx, body, n),
        **_direction_columns(d, o.better),
        **_test_columns(res, n),
        "rank_biserial": res.rank_biserial if n else math.nan,
    }


def _add_family_columns(out: pd.DataFrame) -> None:
    """The family's label and Holm's m after ``family``; the Holm-adjusted p within each family
    and its stars at the end."""
    out.insert(out.columns.get_loc("family") + 1, "family_label", out["family"].map(FAMILY_LABELS))
    out.insert(out.columns.get_loc("family") + 2, "family_m", 0)
    out["p_holm"] = np.nan
    for fam in out["family"].unique():
        sel = out["family"] == fam
        p = out.loc[sel, "p"].to_numpy()
        out.loc[sel, "p_holm"] = holm(p)
        out.loc[sel, "family_m"] = int(np.isfinite(p).sum())  # Holm's m: the tested outcomes
    out["significance"] = [stars(p) for p in out["p_holm"]]


def compare(table: pd.DataFrame, measures: Sequence[Measure] = MEASURES) -> pd.DataFrame:
    """One row per measure (``stats.csv``; its ``outcome`` column holds the measure's key):
    family (its name, label and Holm's m: the outcomes of the family with a p), n, means, SDs, difference (body - transmitter), percent change, counts of
    participants, W, p, ``p_min`` (the smallest p the test can give with this outcome's nonzero
    differences, :func:`min_attainable_p`), Holm-adjusted p within the family, effect size.
    A measure without a column in ``table`` has no row."""
    out = pd.DataFrame([_compare_one(table, o) for o in measures if o.key in table.columns])
    if not out.empty:
        _add_family_columns(out)
    return out
