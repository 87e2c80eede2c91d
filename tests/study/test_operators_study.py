"""The known truth of the synthetic study, checked as rejection rates on cached pools.

The pools (``tests/study/data/known_truth/``, written by ``tools/make_known_truth_pools.py``)
are participants 1..70 of the synthetic pool of seed 1002 under ``none`` and of seed 1001 under
``paper``: the held-out cohorts of the ``paper`` preset's fit, seeds it never saw. From each,
studies of 14 participants are resampled and tested with the study's own exact Wilcoxon and
Holm (study.synthetic.power), so the tests take seconds. ``test_the_cached_pools_are_what_the_
code_makes_now`` re-simulates two participants of each and finds them unchanged, so a change
to the synthetic participants cannot leave the cached pools behind unnoticed.

Why rates, and which bound. Holm holds each family's familywise error at alpha when nothing is
planted; with seven families a null study shows *some* significant outcome far more often than
alpha (up to 1 - 0.95^7 = 30 %), so "nothing significant at a fixed seed" is the wrong
criterion. Under ``none`` the right one is per family: the share of resampled studies with at
least one Holm rejection in the family is at most alpha plus what chance allows, and chance has
two parts: the Monte Carlo error of S studies, and the pool itself, a sample of 70 from a
population that has no effect. By Hoeffding's bound for the U-statistic the studies form (the
bound study.synthetic.power uses for its pool interval) the rate's variance is at most
``alpha (1 - alpha) (1/S + N/P)``; the test allows ``Z`` = 2.33 of its square root (99 %, one
sided): 0.05 + 0.23 for S = 400, N = 14, P = 70. Per outcome, the issue's criterion for the held
out check: every outcome rejected in at most 15 % of 200 studies under ``none``, and under
``paper`` every effect the paper reports detected in at least 80 %, every null rejected in at
most 15 % (study.synthetic.fit.check_tables).
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from study.analysis.stats import ALPHA, FAMILIES, MEASURES
from study.synthetic import fit, power
from study.synthetic.effects import load

DATA = Path(__file__).parent / "data" / "known_truth"
STUDIES = 400
N = 14
Z = 2.33  # one-sided 99 %


def _pool(name: str) -> tuple[pd.DataFrame, dict]:
    meta = json.loads((DATA / f"{name}.json").read_text("utf-8"))
    raw = (DATA / meta["csv"]).read_bytes()
    assert hashlib.sha256(raw).hexdigest() == meta["csv_sha256"], f"{name}.csv was edited"
    table = power.read_pool_table(DATA / meta["csv"])
    return table, meta


@pytest.fixture(scope="module")
def none_pool() -> tuple[pd.DataFrame, dict]:
    return _pool("none")


@pytest.fixture(scope="module")
def paper_pool() -> tuple[pd.DataFrame, dict]:
    return _pool("paper")


def familywise_bound(studies: int, n: int, pool: int, alpha: float = ALPHA) -> float:
    """alpha plus Z standard deviations of the Monte Carlo and pool error (module docstring)."""
    return alpha + Z * math.sqrt(alpha * (1 - alpha) * (1 / studies + n / pool))


def familywise_rates(table: pd.DataFrame, studies: int, n: int, seed: int) -> dict[str, float]:
    """Per family: the share of resampled studies with at least one Holm rejection in it."""
    pool = power.PairedPool(table)
    idx = power.study_indices(pool.size, n, studies, seed)
    hits = dict.fromkeys(pool.family_index, 0)
    for s in range(studies):
        _, p_holm, _, _ = pool.test(idx[s])
        sig = np.nan_to_num(p_holm, nan=1.0) < ALPHA
        for fam, members in pool.family_index.items():
            hits[fam] += bool(sig[members].any())
    return {fam: h / studies for fam, h in hits.items()}


def test_the_cached_pools_match_the_presets_they_claim(none_pool, paper_pool) -> None:
    for (table, meta), name, seed in ((none_pool, "none", 1002), (paper_pool, "paper", 1001)):
        assert meta["effects"] == name and meta["seed"] == seed and meta["synthetic"] is True
        assert meta["parameters"] == load(name).to_dict(), (
            f"the {name} preset changed since its pool was cached: "
            "run python tools/make_known_truth_pools.py"
        )
        assert table["participant"].nunique() == meta["participants"] == 70
        assert set(table["interface"]) == {"body", "transmitter"}


@pytest.mark.slow
def test_the_cached_pools_are_what_the_code_makes_now(none_pool, paper_pool) -> None:
    """Participants 1 and 2 of each pool flown again: the same numbers, bit for bit."""
    ev = fit.Evaluator(workers=2)
    for (table, meta), name in ((none_pool, "none"), (paper_pool, "paper")):
        again = ev.table(load(name), [fit.Cohort(meta["seed"], 2)])
        cached = table[table["participant"].isin(set(again["participant"]))]
        a = cached.set_index(["participant", "interface"]).sort_index()
        b = again.set_index(["participant", "interface"]).sort_index()
        assert list(a.index) == list(b.index)
        for o in MEASURES:
            x, y = a[o.key].to_numpy(float), b[o.key].to_numpy(float)
            assert np.array_equal(x, y, equal_nan=True), (
                f"{name}: {o.key} is no longer what the cached pool holds ({x} vs {y}): "
                "run python tools/make_known_truth_pools.py"
            )


def test_with_no_effects_each_familys_error_rate_is_alpha_up_to_chance(none_pool) -> None:
    table, _ = none_pool
    rates = familywise_rates(table, STUDIES, N, seed=7)
    bound = familywise_bound(STUDIES, N, table["participant"].nunique())
    assert set(rates) == set(FAMILIES)
    for fam, rate in rates.items():
        assert rate <= bound, f"{fam}: {rate:.3f} of null studies reject (bound {bound:.3f})"


def test_with_no_effects_no_outcome_is_rejected_in_more_than_15_percent(none_pool) -> None:
    table, _ = none_pool
    rows = fit.check_tables(table, None, (), studies=200, participants=N)
    # with no targets every outcome's rate is its rejection rate in either direction
    over = {r["outcome"]: r["rejected"] for r in rows if r["rejected"] > fit.REJECT_AT_MOST}
    assert not over, over


# No fitted paper preset has been shipped yet (study/synthetic/presets/paper.toml is the
# hand-tuned defaults): the defaults detect every effect the paper reports but reject several of
# its nulls (excess horizontal travel and the translation-yaw co-changes in 86-100 % of held-out
# studies, collection yield 54 %, gate error 32 %, SUS 16 %). Strict: these fail until a fit
# that meets the criterion is shipped, and then the marks must go.
NO_FIT_YET = pytest.mark.xfail(
    strict=True, reason="the shipped paper preset is not yet the output of fit-effects"
)


@NO_FIT_YET
def test_the_paper_preset_meets_the_held_out_criterion(paper_pool, none_pool) -> None:
    """Every effect the paper reports detected in >= 80 % of 200 studies of 14, every null
    rejected in <= 15 %, every outcome under none in <= 15 %."""
    rows = fit.check_tables(paper_pool[0], none_pool[0], fit.PAPER_TARGETS, studies=200)
    claimed = {r["outcome"] for r in rows if r["claim"]}
    assert claimed == {t.outcome for t in fit.PAPER_TARGETS}
    misses = {
        r["outcome"]: (r["claim"], r["rate"], r.get("rate_none")) for r in rows if not r["ok"]
    }
    assert not misses, misses


@NO_FIT_YET
def test_the_paper_preset_records_its_seeds() -> None:
    fitted = load("paper").fit
    training = {c["seed"] for c in fitted["training"]}
    held = {c["seed"] for c in fitted["held_out"]} | {fitted["none_held_out"]["seed"]}
    assert held == {1001, 1002} and not training & held
    assert fitted["check"]["cohorts"] == [{"seed": 1001, "participants": 70}]
