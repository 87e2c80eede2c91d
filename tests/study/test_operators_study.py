"""The known truth of the synthetic study, through the real statistics (issue 13, Must show).

SLOW (about 15 s each on two idle cores): every test flies a 14-participant study on the real
course 1 with :func:`study.demo.quick_outcomes` (one recorded run per interface and
participant, counterbalanced, no records or report) and compares the interfaces with
:func:`study.stats.compare` (exact Wilcoxon, Holm within families).

* ``paper`` effects, one fixed seed: the planted directions come out, significant after Holm
  where the paper's were, and the paper's nulls stay non-significant.
* ``none`` effects (both interfaces share one operator), two seeds: no outcome is
  Holm-significant. Two seeds is the fewest that shows this is not one lucky draw; each family's
  Holm adjustment holds its false-positive rate at 5 %, so a seed could in principle show one
  significant outcome by chance; these seeds are fixed, not searched for.
"""

from __future__ import annotations

import pandas as pd
import pytest

from study.demo import quick_outcomes
from study.effects import load
from study.stats import compare

pytestmark = pytest.mark.slow


def _stats(seed: int, effects: str) -> pd.DataFrame:
    table = quick_outcomes(seed, load(effects), participants=14, runs=1, workers=2)
    assert len(table) == 28 and set(table["interface"]) == {"body", "transmitter"}
    return compare(table).set_index("outcome")


def test_the_paper_effects_plant_the_papers_directions_on_14_participants() -> None:
    st = _stats(1, "paper")
    significant = st["p_holm"] < 0.05
    lower = {"completion_time_s", "path_length_m", "excess_vertical_m", "command_variation"}
    higher = {
        "mean_speed_mps",
        "path_directness",
        "multi_dof_pct",
        "co_fwd_vert",
        "co_fwd_rho",
        "co_vert_rho",
        "co_lat_rho",
        "tlx_physical",
    }
    for key in lower:
        assert st.loc[key, "difference"] < 0 and significant[key], st.loc[key]
    for key in higher:
        assert st.loc[key, "difference"] > 0 and significant[key], st.loc[key]
    # Rough magnitudes (paper: -19.4 %, -7.0 %, +0.052, -88.8 %, +22.5 pp).
    assert -35 < st.loc["completion_time_s", "percent_change"] < -10
    assert -15 < st.loc["path_length_m", "percent_change"] < -2
    assert 0.02 < st.loc["path_directness", "difference"] < 0.12
    assert st.loc["command_variation", "percent_change"] < -70
    assert 10 < st.loc["multi_dof_pct", "difference"] < 40
    # The paper's nulls.
    for key in ("gate_error_m", "collection_yield", "crashes", "disconnections", "tlx_weighted",
                "sus"):  # fmt: skip
        assert not significant[key], st.loc[key]


@pytest.mark.parametrize("seed", [1, 2])
def test_with_no_effects_no_outcome_is_holm_significant(seed: int) -> None:
    st = _stats(seed, "none")
    assert len(st) >= 25  # every family was tested
    sig = st[st["p_holm"] < 0.05]
    assert sig.empty, sig[["mean_transmitter", "mean_body", "p", "p_holm"]]
