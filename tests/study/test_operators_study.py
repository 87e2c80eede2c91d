"""The known truth of the synthetic study, on the demo's own path (issue 13, Must show).

SLOW (about a minute per study on two idle cores): each fixture runs the real demo protocol
(:func:`study.synthetic.demo.run_demo`: 14 registered participants, free practice, the practice
traversal, the paper's two recorded runs per interface on courses 1 and 2, the questionnaires,
at the console's 100 Hz) and the report's statistics (exact Wilcoxon, Holm within families;
the figures skipped). Each study is run once per module and shared by its assertions.

* ``paper`` effects, one fixed seed: the planted directions come out, significant after Holm
  where the paper's were, and the paper's nulls (gate error, yield, crashes, disconnections,
  overall TLX, SUS) stay non-significant.
* ``none`` effects (both interfaces share one operator), two seeds: no outcome is
  Holm-significant. Two seeds is the fewest that shows this is not one lucky draw; each family's
  Holm adjustment holds its false-positive rate at 5 %, so a seed could in principle show one
  significant outcome by chance; these seeds are fixed, not searched for.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from study.synthetic.demo import DemoSettings, run_demo
from study.synthetic.effects import load

pytestmark = pytest.mark.slow

NULLS = ("gate_error_m", "collection_yield", "crashes", "disconnections", "tlx_weighted", "sus")


def _demo_stats(out: Path, seed: int, effects: str) -> pd.DataFrame:
    result = run_demo(out, DemoSettings(seed=seed, workers=2, effects=load(effects), figures=()))
    assert len(result.participants) == 14
    table = pd.read_csv(result.report.out / "participants.csv")
    assert len(table) == 28 and set(table["interface"]) == {"body", "transmitter"}
    runs = pd.read_csv(result.report.out / "runs.csv")
    recorded = runs[runs["recorded"] & runs["used"]]
    assert len(recorded) == 14 * 4  # two recorded runs per interface, both courses
    assert set(recorded["course"]) == {"course1", "course2"}
    return pd.read_csv(result.report.out / "stats.csv").set_index("outcome")


@pytest.fixture(scope="module")
def paper_stats(tmp_path_factory: pytest.TempPathFactory) -> pd.DataFrame:
    return _demo_stats(tmp_path_factory.mktemp("paper"), 1, "paper")


@pytest.fixture(scope="module", params=[1, 2])
def none_stats(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    return _demo_stats(tmp_path_factory.mktemp(f"none{request.param}"), request.param, "none")


def test_the_paper_effects_plant_the_papers_directions_in_the_demo(paper_stats) -> None:
    st = paper_stats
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
    # Rough magnitudes (paper: -19.4 %, -7.0 %, +0.052, -88.8 %, +22.5 pp; this seed gave
    # -20.3 %, -5.7 %, +0.049, -87.5 %, +17.9 pp when the preset was set, study/synthetic/effects.py).
    assert -28 < st.loc["completion_time_s", "percent_change"] < -13
    assert -15 < st.loc["path_length_m", "percent_change"] < -2
    assert 0.02 < st.loc["path_directness", "difference"] < 0.12
    assert st.loc["command_variation", "percent_change"] < -70
    assert 10 < st.loc["multi_dof_pct", "difference"] < 40


def test_the_paper_effects_keep_the_papers_nulls_in_the_demo(paper_stats) -> None:
    st = paper_stats
    for key in NULLS:
        assert st.loc[key, "p_holm"] >= 0.05, st.loc[key]
    # Equally careful with both: the crash rates are of one size, not merely non-significant.
    crashes = st.loc["crashes"]
    assert crashes["mean_transmitter"] < 2.0 * crashes["mean_body"] + 0.5, crashes


def test_with_no_effects_no_outcome_is_holm_significant_in_the_demo(none_stats) -> None:
    st = none_stats
    assert len(st) >= 25  # every family was tested
    sig = st[st["p_holm"] < 0.05]
    assert sig.empty, sig[["mean_transmitter", "mean_body", "p", "p_holm"]]
