"""The exact signed-rank test against brute-force enumeration (ties and zeros), Holm against a
hand computation, and the study-level comparison table."""

from __future__ import annotations

import itertools
import math
from fractions import Fraction

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import PermutationMethod, wilcoxon

from study.analysis.stats import (
    MEASURE_BY_KEY,
    MEASURES,
    compare,
    exact_value,
    holm,
    min_attainable_p,
    paired_differences,
    pairs_needed,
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
    from study.analysis import stats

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
    # Holm within the traversal family: only completion time present -> unchanged.
    assert row["p_holm"] == pytest.approx(row["p"])
    assert row["significance"] == "***"
    crash = table.set_index("outcome").loc["crashes"]
    assert crash["p"] == 1.0 and crash["n_equal"] == 14
    task = table[table.family == "task"]
    np.testing.assert_allclose(task["p_holm"], holm(task["p"].to_numpy()))


def test_outcome_families_cover_the_paper():
    fams = {o.family for o in MEASURES}
    assert fams == {
        "traversal",
        "trajectory",
        "command",
        "co_change",
        "task",
        "subjective",
        "tlx_subscales",
    }
    assert sum(o.family == "co_change" for o in MEASURES) == 10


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


# ----------------------------------------------------------------------------------------------
# Ties and zeros formed exactly (issue 9): brute force over all 2^n sign flips, and scipy's
# permutation version of the test (zero_method "wilcox", the project's: zeros are dropped)


def all_sign_flips(d):
    """W+ and the two-sided p of ``d`` (exact numbers) by flipping the signs of all n
    differences, zeros included (a flipped zero stays zero and keeps no rank), with its own
    average ranking of the nonzero |d| on exact values: independent of the implementation."""
    d = [Fraction(v) for v in d]
    nz = [abs(v) for v in d if v != 0]
    rank_of = {}
    pos = 1
    for mag in sorted(set(nz)):
        k = nz.count(mag)
        rank_of[mag] = Fraction(2 * pos + k - 1, 2)  # the mean of ranks pos .. pos + k - 1
        pos += k
    ranks = [rank_of[abs(v)] if v != 0 else Fraction(0) for v in d]  # fixed under sign flips
    m = len(nz)
    centre = Fraction(m * (m + 1), 4)
    w_obs = sum((r for r, v in zip(ranks, d, strict=True) if v > 0), Fraction(0))
    hits = 0
    for signs in itertools.product((1, -1), repeat=len(d)):
        w = sum((r for r, s, v in zip(ranks, signs, d, strict=True) if s * v > 0), Fraction(0))
        hits += abs(w - centre) >= abs(w_obs - centre)
    return w_obs, Fraction(hits, 2 ** len(d))


def scipy_permutation_p(d):
    """scipy's signed-rank p over all 2^n sign flips (``n_resamples=inf``); the differences are
    exact numbers made floats, so equal ones are equal bits."""
    x = np.array([float(v) for v in d])
    res = wilcoxon(x, zero_method="wilcox", method=PermutationMethod(n_resamples=np.inf))
    return float(res.pvalue)


F = Fraction
TIE_CASES = [
    [F(1, 2), F(-1, 2), F(1, 2), F(1), 0, 0, F(3, 2), F(-1), F(1, 2), 2, -2, F(1, 2)],
    [F(45, 316), F(-45, 316), F(45, 316), 0, F(2, 316), F(-2, 316), F(1, 632), 0, F(45, 316)],
    [F(7, 15), F(7, 15), F(-7, 15), F(14, 15), 0, F(-1, 3), F(1, 3), F(1, 3)],
    [3, 3, 3, 3, 3, -3, 0],
    [0, 0, 0, 0, F(1, 10)],
]


@pytest.mark.parametrize("d", TIE_CASES)
def test_ties_and_zeros_match_all_sign_flips_and_scipy(d):
    res = signed_rank_test(d)
    w, p = all_sign_flips(d)
    assert res.w_plus == float(w)
    assert res.p == float(p)
    assert res.p == pytest.approx(scipy_permutation_p(d), abs=1e-12)
    assert res.n == len(d) and res.n_nonzero == sum(1 for v in d if v != 0)


def test_all_zero_differences_are_handled_explicitly():
    d = [F(0)] * 10 + [0.0, -0.0]
    res = signed_rank_test(d)
    assert (res.p, res.n, res.n_nonzero, res.w_plus, res.statistic) == (1.0, 12, 0, 0.0, 0.0)
    assert all_sign_flips(d[:8]) == (0, 1)  # every sign flip is as extreme as the data
    table = pd.DataFrame(
        [
            {"participant": f"P{i:02d}", "interface": iface, "crashes": float(i % 3)}
            for i in range(1, 9)
            for iface in ("transmitter", "body")
        ]
    )
    row = compare(table, [MEASURE_BY_KEY["crashes"]]).iloc[0]
    assert row["p"] == 1.0 and row["n_equal"] == 8 and row["W_plus"] == 0.0


def test_exact_value_snaps_to_the_grid_or_rounds():
    two_ways = (44 / 316 + 46 / 316) / 2
    assert two_ways != 45 / 316  # float noise: the same yield reached two ways
    assert exact_value(two_ways, 12 * 316) == exact_value(45 / 316, 12 * 316) == F(45, 316)
    assert exact_value(sum([7, 9, 4]) / 15.0, 15) == F(4, 3)
    assert exact_value(0.1 + 0.2) == F(3, 10)  # no grid: 12 significant digits
    assert exact_value(123456.7890123456) == F("123456.789012")
    assert exact_value(math.pi, 316) == F("3.14159265359")  # off the grid: rounded instead
    assert exact_value(-0.0, 2) == 0
    with pytest.raises(ValueError):
        exact_value(math.nan)


def _yield_runs(tx_stars, body_stars):
    """runs.csv-like rows: the collection yield of each run as compute_metrics gives it
    (stars collected / 316), two recorded runs per interface."""
    rows = []
    for i, (tx, body) in enumerate(zip(tx_stars, body_stars, strict=True), start=1):
        for iface, counts in (("transmitter", tx), ("body", body)):
            for run, n in enumerate(counts, start=1):
                rows.append(
                    {
                        "participant": f"P{i:02d}",
                        "interface": iface,
                        "run_number": run,
                        "used": True,
                        "collection_yield": n / 316,
                    }
                )
    return pd.DataFrame(rows)


# Stars per run (transmitter, body) for 14 participants. Their mean yields differ by equal
# fractions of 316 that float arithmetic splits into distinct numbers: W+ 48, p 0.795 from the
# float differences, W+ 49.5, p 0.865 with the ties kept (the case of issue 9).
YIELD_TX = [[46, 49], [42, 41], [42, 49], [47, 42], [43, 41], [42, 44], [48, 46]]
YIELD_TX += [[47, 48], [43, 44], [43, 47], [46, 48], [42, 46], [47, 46], [41, 46]]
YIELD_BODY = [[45, 42], [48, 40], [47, 45], [45, 40], [47, 46], [42, 42], [42, 47]]
YIELD_BODY += [[46, 46], [48, 43], [49, 47], [42, 46], [43, 47], [42, 48], [49, 40]]


def test_collection_yield_ties_are_kept():
    means = participant_means(_yield_runs(YIELD_TX, YIELD_BODY), ["collection_yield"])
    wide = means.pivot(index="participant", columns="interface", values="collection_yield")
    float_d = (wide["body"] - wide["transmitter"]).to_numpy()
    exact_d = [F(sum(b) - sum(t), 632) for t, b in zip(YIELD_TX, YIELD_BODY, strict=True)]
    # The trap: the float differences split ties (fewer distinct magnitudes exactly).
    assert len({abs(v) for v in float_d}) > len({abs(v) for v in exact_d})
    assert signed_rank_test(float_d).w_plus == 48.0
    assert signed_rank_test(float_d).p == pytest.approx(0.795, abs=5e-4)
    row = compare(means, [MEASURE_BY_KEY["collection_yield"]]).iloc[0]
    w, p = all_sign_flips(exact_d)
    assert row["W_plus"] == float(w) == 49.5
    assert row["p"] == float(p) == pytest.approx(0.865, abs=5e-4)
    assert row["p"] == pytest.approx(scipy_permutation_p(exact_d), abs=1e-12)
    assert row["n_nonzero"] == sum(1 for v in exact_d if v != 0)
    assert paired_differences(wide["transmitter"], wide["body"], 12 * 316) == exact_d


def test_a_float_noise_difference_is_a_zero():
    # P01: 45 and 45 stars under one interface, 44 and 46 under the other: the same mean.
    tx = [[44, 46], [40, 41], [50, 52], [43, 45]]
    body = [[45, 45], [44, 47], [47, 49], [49, 46]]
    means = participant_means(_yield_runs(tx, body), ["collection_yield"])
    row = compare(means, [MEASURE_BY_KEY["collection_yield"]]).iloc[0]
    assert row["n_nonzero"] == 3 and row["n_equal"] == 1
    exact_d = [F(sum(b) - sum(t), 632) for t, b in zip(tx, body, strict=True)]
    assert row["p"] == float(all_sign_flips(exact_d)[1])


# Weighted TLX sums (sum of rating x weight) per participant; the score is sum / 15 as
# TLXResponse.score computes it. Float differences give W+ 57, the exact ones 56.5.
TLX_TX = [400, 680, 805, 480, 880, 455, 645, 865, 725, 350, 650, 975, 800, 785]
TLX_BODY = [320, 725, 575, 650, 935, 605, 890, 995, 910, 435, 455, 655, 855, 635]


def test_weighted_tlx_ties_are_kept():
    table = pd.DataFrame(
        [
            {"participant": f"P{i:02d}", "interface": iface, "tlx_weighted": total / 15.0}
            for i, (tx, body) in enumerate(zip(TLX_TX, TLX_BODY, strict=True), start=1)
            for iface, total in (("transmitter", tx), ("body", body))
        ]
    )
    wide = table.pivot(index="participant", columns="interface", values="tlx_weighted")
    assert signed_rank_test((wide["body"] - wide["transmitter"]).to_numpy()).w_plus == 57.0
    exact_d = [F(b - t, 15) for t, b in zip(TLX_TX, TLX_BODY, strict=True)]
    row = compare(table, [MEASURE_BY_KEY["tlx_weighted"]]).iloc[0]
    w, p = all_sign_flips(exact_d)
    assert row["W_plus"] == float(w) == 56.5
    assert row["p"] == float(p)
    assert row["p"] == pytest.approx(scipy_permutation_p(exact_d), abs=1e-12)


def test_continuous_outcomes_tie_at_12_significant_digits():
    # Completion times whose differences are equal in decimal but not in binary arithmetic.
    tx = [100.1, 80.3, 95.7, 110.2, 70.9, 88.8]
    body = [90.0, 70.2, 85.6, 100.1, 75.0, 80.0]
    float_d = np.array(body) - np.array(tx)
    assert len({abs(v) for v in float_d}) > 3  # 10.1 four times, split by float noise
    d = paired_differences(tx, body)
    assert d[:4] == [F("-10.1")] * 4
    w, p = all_sign_flips(d)
    res = signed_rank_test(d)
    assert (res.w_plus, res.p) == (float(w), float(p))
    assert res.p == pytest.approx(scipy_permutation_p(d), abs=1e-12)


def test_grids_of_the_count_and_fraction_outcomes():
    grids = {o.key: o.grid for o in MEASURES if o.grid is not None}
    assert grids["collection_yield"] % 316 == 0 and grids["collection_yield"] % 2 == 0
    assert grids["crashes"] % 2 == 0 and grids["disconnections"] % 2 == 0
    assert grids["tlx_weighted"] == 15 and grids["sus"] == 2
    assert MEASURE_BY_KEY["completion_time_s"].grid is None
    assert MEASURE_BY_KEY["multi_dof_pct"].grid is None


def test_random_tied_samples_match_all_sign_flips():
    rng = np.random.default_rng(9)
    for n in (6, 9, 12):
        d = [F(int(k), 316) for k in rng.integers(-4, 5, size=n)]
        w, p = all_sign_flips(d)
        res = signed_rank_test(d)
        assert (res.w_plus, res.p) == (float(w), float(p))


@pytest.mark.parametrize("n", range(1, 11))
def test_the_smallest_attainable_p_is_two_over_two_to_the_n(n):
    """The floor is the p of every difference on one side, with distinct or tied ranks, and
    no sample of n nonzero differences gives a smaller p (brute force over a few patterns)."""
    assert min_attainable_p(n) == min(1.0, 2 / 2**n)
    assert signed_rank_test(list(range(1, n + 1))).p == pytest.approx(min_attainable_p(n))
    assert signed_rank_test([-2.5] * n).p == pytest.approx(min_attainable_p(n))
    for signs in itertools.islice(itertools.product((1, -1), repeat=n), 64):
        d = [s * (k + 1) for k, s in enumerate(signs)]
        assert brute_force_p(d) >= min_attainable_p(n) - 1e-15


def test_pairs_needed_to_reach_alpha():
    assert min_attainable_p(0) == 1.0 and min_attainable_p(5) == 0.0625
    assert pairs_needed() == 6  # 2/64 = 0.031 < 0.05; 2/32 = 0.0625 is not
    assert pairs_needed(0.05, 2) == 7  # Holm over two: 2 x 2/128 = 0.031
    assert pairs_needed(0.05, 6) == 8  # 6 x 2/256 = 0.047
    assert pairs_needed(0.01) == 8
    with pytest.raises(ValueError):
        min_attainable_p(-1)
    with pytest.raises(ValueError):
        pairs_needed(0.0)


def test_compare_reports_each_outcomes_floor_from_its_nonzero_differences():
    rows = []
    for i in range(5):
        for iface, t, c in (
            ("body", 10.0 + i, 1.0 if i < 2 else 0.0),
            ("transmitter", 12.0 + i, 0.0),
        ):
            rows.append(
                {"participant": f"P{i}", "interface": iface, "completion_time_s": t, "crashes": c}
            )
    out = compare(pd.DataFrame(rows)).set_index("outcome")
    assert out.loc["completion_time_s", "p_min"] == 2 / 2**5
    assert out.loc["completion_time_s", "p"] == 2 / 2**5  # all five faster: the floor itself
    assert out.loc["crashes", "p_min"] == 2 / 2**2  # two nonzero differences of five
