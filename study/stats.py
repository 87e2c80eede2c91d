"""Study statistics (paper section IV, DESIGN.md section 8).

* Per participant and interface, each outcome is the mean of the two recorded runs.
* Interfaces are compared with the two-sided Wilcoxon signed-rank test on the paired differences
  ``d = body - transmitter``, computed **exactly** also with ties and zeros: zero differences are
  dropped (Wilcoxon's convention), the absolute nonzero differences are ranked with average ranks
  for ties, and the null distribution of ``W+`` (sum of the ranks of positive differences) is
  obtained by enumerating all ``2^m`` sign assignments of the ``m`` nonzero ranks (vectorised;
  m = 14 is 16 384 assignments). For m > 20 an equivalent exact count over the doubled
  (integer) ranks is used. The p-value is ``P(|W+ - m(m+1)/4| >= |w+ - m(m+1)/4|)``. All-zero
  differences give p = 1 (no evidence of a difference). scipy's ``method="exact"`` is not used:
  it is not exact with ties or zeros.
* Holm's step-down adjustment within each outcome family.
* Effect size: the matched-pairs rank-biserial correlation ``(W+ - W-) / (W+ + W-)`` (positive
  when body motion gives larger values).
* Descriptives as the paper reports them: means per interface, the mean difference, percent
  change relative to the transmitter, and how many participants improved.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.stats import rankdata

from study.metrics import COMMANDS, PAIR_KEYS
from study.questionnaires import TLX_SUBSCALES

ENUMERATION_LIMIT = 20  # up to this many nonzero differences, enumerate the sign flips


@dataclass(frozen=True)
class Outcome:
    key: str  # column of participants.csv
    label: str
    unit: str
    family: str
    better: str | None  # "lower", "higher" or None (no direction is "better")


FAMILIES = ("efficiency", "trajectory", "command", "co_change", "task", "subjective")
FAMILY_LABELS = {
    "efficiency": "Traversal efficiency",
    "trajectory": "Trajectory characteristics",
    "command": "Delivered-command behaviour",
    "co_change": "Pairwise command co-change",
    "task": "Task performance and swarm integrity",
    "subjective": "Subjective experience",
}
COMMAND_LABELS = {
    "fwd": "Forward",
    "lat": "Lateral",
    "vert": "Vertical",
    "yaw": "Yaw",
    "rho": "Spacing",
}

OUTCOMES: tuple[Outcome, ...] = (
    Outcome("completion_time_s", "Completion time", "s", "efficiency", "lower"),
    Outcome("path_length_m", "Centroid path length", "m", "efficiency", "lower"),
    Outcome("mean_speed_mps", "Mean speed", "m/s", "efficiency", "higher"),
    Outcome("path_directness", "Path directness", "", "trajectory", "higher"),
    Outcome("excess_horizontal_m", "Excess horizontal travel", "m", "trajectory", "lower"),
    Outcome("excess_vertical_m", "Excess vertical travel", "m", "trajectory", "lower"),
    Outcome("command_variation", "Command variation E_cmd", "", "command", "lower"),
    Outcome("multi_dof_pct", "Multi-DOF coordination", "%", "command", "higher"),
    *(
        Outcome(
            "co_" + k.replace("-", "_"),
            f"Co-change {COMMAND_LABELS[k.split('-')[0]]}-{COMMAND_LABELS[k.split('-')[1]]}",
            "%",
            "co_change",
            None,
        )
        for k in PAIR_KEYS
    ),
    Outcome("gate_error_m", "Gate-centering error", "m", "task", "lower"),
    Outcome("collection_yield", "Collection yield", "", "task", "higher"),
    Outcome("crashes", "Crash count", "", "task", "lower"),
    Outcome("disconnections", "Disconnection events", "", "task", "lower"),
    Outcome("tlx_weighted", "NASA-TLX (weighted)", "", "subjective", "lower"),
    Outcome("sus", "SUS", "", "subjective", "higher"),
    *(Outcome(f"tlx_{s.key}", f"TLX {s.title}", "", "subjective", "lower") for s in TLX_SUBSCALES),
)
OUTCOME_BY_KEY = {o.key: o for o in OUTCOMES}
RUN_OUTCOME_KEYS = tuple(o.key for o in OUTCOMES if o.family not in ("subjective",))
CHANGE_KEYS = tuple(f"change_{c}" for c in COMMANDS)


# ----------------------------------------------------------------------------------------------
# The exact signed-rank test


@dataclass(frozen=True)
class SignedRankResult:
    n: int  # pairs
    n_nonzero: int
    w_plus: float
    w_minus: float
    statistic: float  # min(W+, W-), the usual two-sided W
    p: float
    rank_biserial: float


def _null_wplus_enumerated(ranks: np.ndarray) -> np.ndarray:
    """W+ of every one of the 2^m sign assignments (vectorised)."""
    m = len(ranks)
    codes = np.arange(2**m, dtype=np.int64)[:, None]
    bits = (codes >> np.arange(m, dtype=np.int64)) & 1
    return bits @ ranks


def _null_counts_doubled(ranks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact null distribution of 2 W+ over the doubled ranks (integers): (values, counts)."""
    w = np.rint(2 * ranks).astype(np.int64)
    total = int(w.sum())
    counts = [0] * (total + 1)  # Python ints: exact for any m
    counts[0] = 1
    reach = 0
    for wi in w.tolist():
        for s in range(reach, -1, -1):
            if counts[s]:
                counts[s + wi] += counts[s]
        reach += wi
    values = np.arange(total + 1)
    return values, np.array(counts, dtype=object)


def signed_rank_test(d: Sequence[float]) -> SignedRankResult:
    """Exact two-sided Wilcoxon signed-rank test of the paired differences ``d``."""
    d = np.asarray(d, dtype=float)
    if d.ndim != 1:
        raise ValueError("expected a 1-D sequence of differences")
    d = d[np.isfinite(d)]
    n = len(d)
    nz = d[d != 0]
    m = len(nz)
    if m == 0:
        return SignedRankResult(n, 0, 0.0, 0.0, 0.0, 1.0, 0.0)
    ranks = rankdata(np.abs(nz))  # average ranks for ties
    w_plus = float(ranks[nz > 0].sum())
    w_minus = float(ranks[nz < 0].sum())
    centre = m * (m + 1) / 4.0
    dev = abs(w_plus - centre)
    if m <= ENUMERATION_LIMIT:
        null = _null_wplus_enumerated(ranks)
        extreme = np.abs(null - centre) >= dev - 1e-9
        p = float(extreme.mean())
    else:
        values, counts = _null_counts_doubled(ranks)
        extreme = np.abs(values - 2 * centre) >= 2 * dev - 1e-9
        p = float(sum(counts[extreme].tolist()) / 2**m)
    p = min(1.0, p)
    rbc = (w_plus - w_minus) / (w_plus + w_minus)
    return SignedRankResult(n, m, w_plus, w_minus, min(w_plus, w_minus), p, rbc)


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
    if p < 0.05:
        return "*"
    return ""


# ----------------------------------------------------------------------------------------------
# Study-level comparison


def participant_means(runs: pd.DataFrame, keys: Sequence[str] = RUN_OUTCOME_KEYS) -> pd.DataFrame:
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
    for iface in ("transmitter", "body"):
        if iface not in wide.columns:
            wide[iface] = np.nan
    return wide[["transmitter", "body"]].astype(float).dropna()


def compare(table: pd.DataFrame, outcomes: Sequence[Outcome] = OUTCOMES) -> pd.DataFrame:
    """One row per outcome: family, n, means, SDs, difference (body - transmitter), percent
    change, counts of participants, W, p, Holm-adjusted p within the family, effect size."""
    rows = []
    for o in outcomes:
        if o.key not in table.columns:
            continue
        pr = paired(table, o.key)
        tx, body = pr["transmitter"].to_numpy(), pr["body"].to_numpy()
        d = body - tx
        res = signed_rank_test(d)
        n = len(d)
        mt = float(tx.mean()) if n else math.nan
        mb = float(body.mean()) if n else math.nan
        diff = mb - mt
        pct = 100.0 * diff / mt if n and mt != 0 else math.nan
        lower = int((d < 0).sum())
        higher = int((d > 0).sum())
        improved = lower if o.better == "lower" else higher if o.better == "higher" else None
        rows.append(
            {
                "outcome": o.key,
                "label": o.label,
                "unit": o.unit,
                "family": o.family,
                "n": n,
                "mean_transmitter": mt,
                "mean_body": mb,
                "sd_transmitter": float(tx.std(ddof=1)) if n > 1 else math.nan,
                "sd_body": float(body.std(ddof=1)) if n > 1 else math.nan,
                "difference": diff,
                "percent_change": pct,
                "n_body_lower": lower,
                "n_body_higher": higher,
                "n_equal": n - lower - higher,
                "better": o.better or "",
                "n_improved": improved,
                "W": res.statistic if n else math.nan,
                "W_plus": res.w_plus if n else math.nan,
                "n_nonzero": res.n_nonzero,
                "p": res.p if n else math.nan,
                "rank_biserial": res.rank_biserial if n else math.nan,
            }
        )
    out = pd.DataFrame(rows)
    if out.empty:
        return out
    out["p_holm"] = np.nan
    for fam in out["family"].unique():
        sel = out["family"] == fam
        out.loc[sel, "p_holm"] = holm(out.loc[sel, "p"].to_numpy())
    out["significance"] = [stars(p) for p in out["p_holm"]]
    return out
