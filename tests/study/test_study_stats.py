"""The exact signed-rank test against brute-force enumeration (ties and zeros), Holm against a
hand computation, and the study-level comparison table."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import wilcoxon

from study.stats import (
    OUTCOMES,
    compare,
    holm,
    participant_means,
    signed_rank_test,
    stars,
)


def brute_force_p(d):
    """Two-sided exact p by looping over every sign assignment with itertools (independent of
    the implementation: own ranking with average ranks, own loop)."""
    nz = [x for x in d if x != 0]
    m = len(nz)
    if m == 0:
        return 1.0
    absd = sorted(abs(x) for x in nz)
    ranks = {}
    i = 0
    while i < m:
        j = i
        while j + 1 < m and absd[j + 1] == absd[i]:
            j += 1
        ranks[absd[i]] = (i + j + 2) / 2  # average of ranks i+1 .. j+1
        i = j + 1
    r = [ranks[abs(x)] for x in nz]
    w_obs = sum(ri for ri, x in zip(r, nz, strict=True) if x > 0)
    centre = m * (m + 1) / 4
    hits = 0
    for signs in itertools.product((0, 1), repeat=m):
        w = sum(ri for ri, s in zip(r, signs, strict=True) if s)
        if abs(w - centre) >= abs(w_obs - centre) - 1e-9:
            hits += 1
    return hits / 2**m


CASES = [
    [1.5, -2, 3, 3, 0, 0, 4, -1.5, 2, 5, -6, 7, 0.5, 8],  # ties and zeros, n=14
    [1, 1, 1, 1, -1, 1, 1, 1],  # all tied
    [0, 0, 0, 2, -2, 2],  # zeros and ties
    [3, 0, 0, 0],
    [-1, -2, -3, -4, -5, -6, -7, -8, -9, -10, -11, -12, -13, -14],  # every participant one way
    [2.0, -2.0],
]


@pytest.mark.parametrize("d", CASES)
def test_matches_brute_force(d):
    res = signed_rank_test(d)
    assert res.p == pytest.approx(brute_force_p(d), abs=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(-4, 4), min_size=1, max_size=11).map(lambda xs: [x / 2 for x in xs]))
def test_matches_brute_force_property(d):
    assert signed_rank_test(d).p == pytest.approx(brute_force_p(d), abs=1e-12)


def test_no_ties_matches_scipy_exact():
    rng = np.random.default_rng(3)
    for n in (5, 9, 14):
        d = rng.normal(0.3, 1.0, size=n)
        assert signed_rank_test(d).p == pytest.approx(wilcoxon(d, method="exact").pvalue)


def test_all_zero_differences():
    res = signed_rank_test([0.0] * 14)
    assert res.p == 1.0 and res.n == 14 and res.n_nonzero == 0 and res.rank_biserial == 0.0


def test_known_small_values():
    # 14 positive differences, no ties: only the two extreme assignments reach |W+ - 52.5|.
    res = signed_rank_test(np.arange(1, 15, dtype=float))
    assert res.p == pytest.approx(2 / 2**14)
    assert res.statistic == 0 and res.w_plus == 105 and res.rank_biserial == 1.0


def test_large_n_uses_exact_counting():
    rng = np.random.default_rng(5)
    d = np.round(rng.normal(0.4, 1, size=24), 1)  # ties from rounding, m > 20
    d[:3] = 0.0
    res = signed_rank_test(d)
    # Same ranks through the enumeration on a subset size where both paths apply.
    from study import stats

    sub = d[np.flatnonzero(d)[:18]]
    old = stats.ENUMERATION_LIMIT
    try:
        stats.ENUMERATION_LIMIT = 0
        p_count = signed_rank_test(sub).p
    finally:
        stats.ENUMERATION_LIMIT = old
    assert p_count == pytest.approx(signed_rank_test(sub).p, abs=1e-12)
    assert 0 < res.p <= 1


def test_holm_hand_computed():
    p = [0.01, 0.04, 0.03, 0.005]
    # sorted: 0.005*4=0.02, 0.01*3=0.03, 0.03*2=0.06, 0.04*1=0.04 -> max(0.06, 0.04) = 0.06
    np.testing.assert_allclose(holm(p), [0.03, 0.06, 0.06, 0.02])
    np.testing.assert_allclose(holm([0.5, 0.9]), [1.0, 1.0])
    out = holm([0.02, math.nan, 0.01])
    assert math.isnan(out[1])
    np.testing.assert_allclose(out[[0, 2]], [0.02, 0.02])
    assert holm([]).size == 0


def test_stars():
    assert [stars(p) for p in (0.0005, 0.005, 0.03, 0.2, math.nan)] == ["***", "**", "*", "", ""]


def _table(n=14, seed=0):
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        base = rng.normal(110, 10)
        for iface, factor in (("transmitter", 1.0), ("body", 0.8)):
            for run in (1, 2):
                rows.append(
                    {
                        "participant": f"P{i + 1:02d}",
                        "interface": iface,
                        "run_number": run,
                        "used": True,
                        "completion_time_s": base * factor + rng.normal(0, 1),
                        "crashes": 0,
                        "gate_error_m": 0.5 + rng.normal(0, 0.1),
                    }
                )
        rows.append(
            {"participant": f"P{i + 1:02d}", "interface": "body", "used": False, "crashes": 99}
        )
    return pd.DataFrame(rows)


def test_participant_means_and_compare():
    runs = _table()
    means = participant_means(runs)
    assert len(means) == 28
    assert (means["n_runs"] == 2).all()
    assert (means["crashes"] == 0).all()  # the unused row is not averaged
    p1 = runs[(runs.participant == "P01") & (runs.interface == "body") & runs.used]
    assert means.loc[
        (means.participant == "P01") & (means.interface == "body"), "completion_time_s"
    ].item() == pytest.approx(p1.completion_time_s.mean())
    table = compare(means)
    row = table.set_index("outcome").loc["completion_time_s"]
    assert row["n"] == 14 and row["n_improved"] == 14 and row["n_body_lower"] == 14
    assert row["percent_change"] == pytest.approx(-20, abs=3)
    assert row["p"] == pytest.approx(2 / 2**14)
    # Holm within the efficiency family: only completion time present -> unchanged.
    assert row["p_holm"] == pytest.approx(row["p"])
    assert row["significance"] == "***"
    crash = table.set_index("outcome").loc["crashes"]
    assert crash["p"] == 1.0 and crash["n_equal"] == 14
    task = table[table.family == "task"]
    np.testing.assert_allclose(task["p_holm"], holm(task["p"].to_numpy()))


def test_outcome_families_cover_the_paper():
    fams = {o.family for o in OUTCOMES}
    assert fams == {"efficiency", "trajectory", "command", "co_change", "task", "subjective"}
    assert sum(o.family == "co_change" for o in OUTCOMES) == 10


def test_a_missing_run_value_makes_the_participant_mean_missing():
    runs = _table(n=3)
    sel = (runs.participant == "P02") & (runs.interface == "body") & runs.used
    runs.loc[runs.index[sel][0], "completion_time_s"] = np.nan  # a run that timed out
    means = participant_means(runs)
    row = means[(means.participant == "P02") & (means.interface == "body")]
    assert np.isnan(row["completion_time_s"].item())
    assert row["gate_error_m"].notna().item()
    table = compare(means)
    assert table.set_index("outcome").loc["completion_time_s", "n"] == 2
