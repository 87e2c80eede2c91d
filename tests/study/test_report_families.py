"""The Holm families (issue 13): membership, sizes, adjustment within each family, and the
paper's adjusted p-values rebuilt from constructed differences whose exact raw p the paper's
numbers imply (study/analysis/stats.py states the check)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from study.analysis.metrics import CO_CHANGE_COLUMNS
from study.analysis.stats import FAMILIES, FAMILY_LABELS, MEASURES, compare, holm

N = 14


def _members(fam: str) -> list[str]:
    return [m.key for m in MEASURES if m.family == fam]


def test_family_membership_and_sizes():
    assert FAMILIES == (
        "traversal",
        "trajectory",
        "command",
        "co_change",
        "task",
        "subjective",
        "tlx_subscales",
    )
    assert _members("traversal") == ["completion_time_s", "path_length_m", "mean_speed_mps"]
    assert _members("trajectory") == ["path_directness", "excess_horizontal_m", "excess_vertical_m"]
    assert _members("command") == ["command_variation", "multi_dof_pct"]
    assert _members("co_change") == list(CO_CHANGE_COLUMNS.values())
    assert _members("task") == ["gate_error_m", "collection_yield", "crashes", "disconnections"]
    assert _members("subjective") == ["tlx_weighted", "sus"]
    assert _members("tlx_subscales") == [
        "tlx_mental",
        "tlx_physical",
        "tlx_temporal",
        "tlx_performance",
        "tlx_effort",
        "tlx_frustration",
    ]
    assert sorted(FAMILY_LABELS) == sorted(FAMILIES)
    assert {m.family for m in MEASURES} == set(FAMILIES)


def _signed_ranks(w_minus: int) -> np.ndarray:
    """Differences with ranks 1..14 (no ties) whose negative ranks sum to ``w_minus``."""
    neg, rem = set(), w_minus
    for r in range(N, 0, -1):
        if r <= rem:
            neg.add(r)
            rem -= r
    assert rem == 0
    return np.array([-r if r in neg else r for r in range(1, N + 1)], float)


# A tied SUS pattern (multiples of 2.5 points, three zeros) whose exact p is 0.4912.
SUS_D = [-12.5, -12.5, -10.0, -10.0, -10.0, -10.0, -2.5, 0.0, 0.0, 0.0, 7.5, 7.5, 12.5, 15.0]


def _paper_table() -> pd.DataFrame:
    """14 participants whose differences give the raw p-values the paper's adjusted ones imply;
    every other measure has no difference (p = 1)."""
    d: dict[str, np.ndarray] = {m.key: np.zeros(N) for m in MEASURES}
    d["completion_time_s"] = _signed_ranks(103)  # W = 2: p 0.00037
    d["mean_speed_mps"] = -_signed_ranks(103)
    d["path_length_m"] = _signed_ranks(92)  # W = 13: p 0.01074
    d["path_directness"] = -_signed_ranks(92)  # W = 13
    d["excess_horizontal_m"] = _signed_ranks(76)  # W = 29: p 0.15308
    d["excess_vertical_m"] = _signed_ranks(88)  # W = 17: p 0.02454
    d["command_variation"] = -np.arange(1.0, N + 1)  # W = 0: p 0.000122
    d["multi_dof_pct"] = np.arange(1.0, N + 1)
    for pair in ("fwd-vert", "fwd-rho", "vert-rho", "lat-rho"):
        d[CO_CHANGE_COLUMNS[pair]] = np.arange(1.0, N + 1)
    for pair in ("fwd-yaw", "lat-yaw", "vert-yaw"):
        d[CO_CHANGE_COLUMNS[pair]] = _signed_ranks(30)
    d["tlx_weighted"] = _signed_ranks(33)  # W = 33: p 0.24121
    d["sus"] = np.array(SUS_D)
    d["tlx_physical"] = np.arange(1.0, N + 1) * 5  # all 14 higher
    rows = []
    for i in range(N):
        pid = f"P{i + 1:02d}"
        base = {m.key: 50.0 for m in MEASURES}
        base["collection_yield"] = 0.5
        rows.append({"participant": pid, "interface": "transmitter", **base})
        rows.append(
            {
                "participant": pid,
                "interface": "body",
                **{k: v + d[k][i] for k, v in base.items()},
            }
        )
    return pd.DataFrame(rows)


def test_the_families_reproduce_the_papers_adjusted_p_values():
    stats = compare(_paper_table()).set_index("outcome")
    holm3 = stats["p_holm"].round(3)
    # Traversal: T 0.001, L 0.011, mean speed 0.001 (m = 3).
    assert holm3["completion_time_s"] == 0.001
    assert holm3["path_length_m"] == 0.011
    assert holm3["mean_speed_mps"] == 0.001
    # Trajectory: D_path 0.032, V_exc 0.049, H_exc 0.153 (m = 3).
    assert holm3["path_directness"] == 0.032
    assert holm3["excess_vertical_m"] == 0.049
    assert holm3["excess_horizontal_m"] == 0.153
    # Command: both < 0.001 (m = 2; with the co-change pairs in the family they would be 0.0015).
    assert stats.loc["command_variation", "p_holm"] < 0.001
    assert stats.loc["multi_dof_pct", "p_holm"] < 0.001
    # Co-change: the largest pairs "p = 0.001 each" (m = 10).
    for pair in ("fwd-vert", "fwd-rho", "vert-rho"):
        assert holm3[CO_CHANGE_COLUMNS[pair]] == 0.001
    # Task: all four 1.000.
    for key in _members("task"):
        assert stats.loc[key, "p_holm"] == 1.0
    # Subjective: raw 0.241 and 0.491 -> 0.482 and 0.491 (m = 2).
    assert stats.loc["tlx_weighted", "p"] == pytest.approx(0.2412, abs=1e-4)
    assert stats.loc["sus", "p"] == pytest.approx(0.4912, abs=1e-4)
    assert holm3["tlx_weighted"] == 0.482
    assert holm3["sus"] == 0.491
    # TLX subscales: physical demand < 0.001 (m = 6).
    assert stats.loc["tlx_physical", "p_holm"] == pytest.approx(6 * 2 / 2**14)


def test_holm_is_computed_within_each_family_and_its_size_is_recorded():
    stats = compare(_paper_table())
    sizes = {"traversal": 3, "trajectory": 3, "command": 2, "co_change": 10, "task": 4}
    sizes |= {"subjective": 2, "tlx_subscales": 6}
    for fam, m in sizes.items():
        sel = stats[stats["family"] == fam]
        assert len(sel) == m
        assert (sel["family_m"] == m).all()
        assert (sel["family_label"] == FAMILY_LABELS[fam]).all()
        np.testing.assert_allclose(sel["p_holm"], holm(sel["p"].to_numpy()))
    # The families are separate: pooling trajectory with traversal changes D_path's value.
    pooled = stats[stats["family"].isin(["traversal", "trajectory"])]
    pooled_holm = dict(zip(pooled["outcome"], holm(pooled["p"].to_numpy()), strict=True))
    assert round(pooled_holm["path_directness"], 3) != 0.032


def test_a_family_with_an_untested_outcome_counts_only_the_tested_ones():
    table = _paper_table().drop(columns=["mean_speed_mps"])
    stats = compare(table)
    trav = stats[stats["family"] == "traversal"]
    assert list(trav["outcome"]) == ["completion_time_s", "path_length_m"]
    assert (trav["family_m"] == 2).all()
