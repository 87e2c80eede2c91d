"""The power analysis (study.synthetic.power, ``swarm-study power``; issue 13 part 3).

Most tests run on participant tables constructed here (known effects, ties, zeros, missing
values), where the right answer is known; one runs the whole command on a small simulated pool.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from sprint import SPRINT

from app.cli import main
from app.commands.power import sizes
from app.commands.progress import ProgressBar
from core.errors import ConfigError
from study.analysis.stats import MEASURES, Measure, compare, paired_differences, signed_rank_test
from study.synthetic import power


def constructed_table(
    n: int,
    shifts: dict[str, float] | None = None,
    seed: int = 0,
    measures: tuple[Measure, ...] = MEASURES,
    missing: float = 0.0,
) -> pd.DataFrame:
    """Two rows (transmitter, body) per participant. Continuous measures: a person level plus
    noise, body shifted by ``shifts[key]`` (in SDs of the paired difference). Grid measures:
    counts on their grid, so ties and zero differences are common. ``missing``: fraction of
    values left NaN (a timed-out run)."""
    shifts = shifts or {}
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        tx: dict[str, float] = {}
        body: dict[str, float] = {}
        for o in measures:
            if o.grid is not None and o.grid <= 30:
                tx[o.key] = float(rng.integers(0, 4))
                body[o.key] = float(rng.integers(0, 4)) + shifts.get(o.key, 0.0)
            elif o.grid is not None:
                tx[o.key] = int(rng.integers(40, 60)) / 316
                body[o.key] = int(rng.integers(40, 60)) / 316 + shifts.get(o.key, 0.0) / 316
            else:
                level = rng.normal(10, 3)
                tx[o.key] = level + rng.normal(0, 1 / math.sqrt(2))
                body[o.key] = level + rng.normal(0, 1 / math.sqrt(2)) + shifts.get(o.key, 0.0)
            for d in (tx, body):
                if missing and rng.random() < missing:
                    d[o.key] = math.nan
        rows.append({"participant": f"P{i:03d}", "interface": "transmitter", **tx})
        rows.append({"participant": f"P{i:03d}", "interface": "body", **body})
    return pd.DataFrame(rows)


# Measures of our own: two in one Holm family, a null alone in another.
STRONG = Measure("strong", "Strong", "", "fam_a", None)
MODERATE = Measure("moderate", "Moderate", "", "fam_a", None)
NULL = Measure("null", "Null", "", "fam_null", None)
OWN = (STRONG, MODERATE, NULL)


# ----------------------------------------------------------------------------------------------
# Intervals and the pool bound


def test_wilson_interval_matches_the_textbook_values() -> None:
    # Wilson (1927) score interval, z = 1.96: 5 of 10 -> [0.2366, 0.7634]; 0 of 10 -> upper
    # 0.2775; 10 of 10 -> lower 0.7225 (e.g. Newcombe 1998, Table I).
    lo, hi = power.wilson(5, 10)
    assert (round(lo, 4), round(hi, 4)) == (0.2366, 0.7634)
    assert power.wilson(0, 10)[0] == 0.0 and round(power.wilson(0, 10)[1], 4) == 0.2775
    assert round(power.wilson(10, 10)[0], 4) == 0.7225 and power.wilson(10, 10)[1] == 1.0
    # Fewer (effective) trials: a wider interval around the same estimate.
    wide, narrow = power.wilson(0.8 * 2.5, 2.5), power.wilson(160, 200)
    assert wide[0] < narrow[0] < 0.8 < narrow[1] < wide[1]
    assert all(math.isnan(v) for v in power.wilson(0, 0))


def test_effective_studies_are_bounded_by_the_pool() -> None:
    assert power.effective_studies(200, 8, 20) == pytest.approx(1 / (1 / 200 + 8 / 20))
    for s in (10, 200, 10_000):
        for n in (4, 8, 20):
            assert power.effective_studies(s, n, 20) < min(s, 20 / n)
    # A bigger pool, not more studies, is what narrows it.
    assert power.effective_studies(10_000, 8, 20) < 2.5 < power.effective_studies(200, 8, 400)


# ----------------------------------------------------------------------------------------------
# The fast test is the study's test


def test_resampled_tests_equal_signed_rank_test_and_compare() -> None:
    table = constructed_table(30, {"completion_time_s": 0.8, "crashes": 1.0}, seed=3, missing=0.05)
    pool = power.PairedPool(table)
    rng = np.random.default_rng(11)
    for trial in range(12):
        n = int(rng.integers(3, 40))
        idx = rng.choice(pool.size, n, replace=n > pool.size or trial % 3 == 0)
        p, p_holm, direction, pairs = pool.test(idx)
        for j, md in enumerate(pool.measures):
            chosen = [i for i in idx.tolist() if md.diffs[i] is not None]
            assert pairs[j] == len(chosen)
            if not chosen:
                assert math.isnan(p[j])
                continue
            ref = signed_rank_test([md.diffs[i] for i in chosen])
            assert p[j] == ref.p
            assert direction[j] == np.sign(ref.w_plus - ref.w_minus)
        pool.verify(
            idx
        )  # p and Holm p equal to study.analysis.stats.compare on the resampled table
        assert np.isfinite(p_holm[np.isfinite(p)]).all()


def test_large_studies_fall_back_to_signed_rank_test() -> None:
    """Beyond FAST_M_LIMIT nonzero differences the int64 null could overflow: the study's own
    test is used, and the answer is still the report's."""
    table = constructed_table(power.FAST_M_LIMIT + 10, {"strong": 0.3}, seed=8, measures=OWN)
    pool = power.PairedPool(table, OWN)
    idx = np.arange(pool.size)
    p, _, direction, pairs = pool.test(idx)
    assert (pairs == pool.size).all()
    for j, md in enumerate(pool.measures):
        ref = signed_rank_test(md.diffs)
        assert p[j] == ref.p and direction[j] == np.sign(ref.w_plus - ref.w_minus)
    pool.verify(idx)


def test_the_differences_are_the_reports_exact_ones() -> None:
    """Yield values k/316 whose float means differ in the last bit still tie and cancel."""
    table = constructed_table(6, seed=1)
    table.loc[table.interface == "body", "collection_yield"] = (44 / 316 + 46 / 316) / 2
    table.loc[table.interface == "transmitter", "collection_yield"] = 45 / 316
    pool = power.PairedPool(table)
    j = pool.keys.index("collection_yield")
    assert (pool.measures[j].sign == 0).all()
    p, _, direction, _ = pool.test(np.arange(6))
    assert p[j] == 1.0 and direction[j] == 0
    tx = table[table.interface == "transmitter"]["collection_yield"].to_numpy()
    body = table[table.interface == "body"]["collection_yield"].to_numpy()
    assert paired_differences(tx, body, 12 * 316) == [0] * 6


def test_verify_catches_a_test_that_drifted_from_the_statistics() -> None:
    table = constructed_table(12, {"completion_time_s": 1.0}, seed=2)
    pool = power.PairedPool(table)
    pool.verify(np.arange(12))
    j = pool.keys.index("completion_time_s")
    pool.measures[j].sign[:6] *= -1  # the fast path now sees other differences than compare
    with pytest.raises(power.PowerCheckError, match="completion_time_s"):
        pool.verify(np.arange(12))


def test_families_are_the_ones_compare_uses() -> None:
    table = constructed_table(5, seed=0)
    pool = power.PairedPool(table)
    ref = compare(table).set_index("outcome")["family"]
    assert pool.families == [ref[k] for k in pool.keys]


# ----------------------------------------------------------------------------------------------
# Power on constructed pools


def test_power_of_planted_effects_and_of_a_planted_null() -> None:
    table = constructed_table(300, {"strong": 2.0, "moderate": 0.6}, seed=5, measures=OWN)
    settings = power.PowerSettings(sizes=(8, 14, 20), studies=400, seed=1, alpha=0.05)
    res = power.estimate_power(
        table, settings, {"strong": 1, "moderate": 1, "null": 0}, "test", measures=OWN
    )
    assert list(res.columns) == list(power.POWER_COLUMNS)
    by = res.set_index(["outcome", "participants"])
    assert by.loc[("strong", 14), "power"] >= 0.95
    moderate = [by.loc[("moderate", n), "power"] for n in (8, 14, 20)]
    assert moderate[0] < moderate[1] < moderate[2] < 0.95
    # A null alone in its family: Holm p = p, so the rejection rate is the exact test's size
    # (at most alpha; 0.039 and 0.049 attainable at n = 8 and 20), within sampling error.
    for n in (8, 14, 20):
        row = by.loc[("null", n)]
        assert row["planted"] == 0 and row["planted_source"] == "test"
        assert row["power"] == row["rejections"] / 400
        assert 0.01 <= row["power"] <= 0.09
        assert row["ci_low"] <= 0.05 <= row["ci_high"]
    assert (res["wrong_direction"][res.outcome == "strong"] == 0).all()


def test_the_pool_bound_covers_the_spread_between_pools() -> None:
    """Pools drawn afresh from one population give power estimates that scatter far more
    than the Wilson interval over the studies says, and within the Hoeffding bound that
    pool_ci uses: sd <= sqrt(p (1 - p) (1/S + N/P))."""
    n, studies, pool_size = 8, 50, 20
    estimates = []
    for k in range(20):
        table = constructed_table(pool_size, {"strong": 0.6}, seed=100 + k, measures=OWN)
        settings = power.PowerSettings(sizes=(n,), studies=studies, seed=k, verify=0)
        res = power.estimate_power(table, settings, {"strong": 1}, measures=OWN)
        estimates.append(res.set_index("outcome").loc["strong", "power"])
    p, sd = float(np.mean(estimates)), float(np.std(estimates, ddof=1))
    naive = math.sqrt(p * (1 - p) / studies)
    bound = math.sqrt(p * (1 - p) * (1 / studies + n / pool_size))
    assert 0.05 < p < 0.95
    assert 2 * naive < sd <= bound


def test_detections_count_only_the_planted_direction() -> None:
    table = constructed_table(100, {"strong": 2.0}, seed=6, measures=OWN)
    settings = power.PowerSettings(sizes=(10,), studies=100, seed=0)
    right = power.estimate_power(table, settings, {"strong": 1}, measures=OWN)
    wrong = power.estimate_power(table, settings, {"strong": -1}, measures=OWN)
    r = right.set_index("outcome").loc["strong"]
    w = wrong.set_index("outcome").loc["strong"]
    assert r["detections"] == r["rejections"] == w["rejections"] > 90
    assert w["detections"] == 0 and w["wrong_direction"] == w["rejections"]
    # Without a planted direction, the pool's own direction is the one detected.
    own = power.estimate_power(table, settings, None, measures=OWN).set_index("outcome")
    assert own.loc["strong", "planted"] == 1 and own.loc["strong", "planted_source"] == "pool"
    assert own.loc["strong", "power"] == r["power"]


def test_resampling_is_determined_by_the_seed() -> None:
    table = constructed_table(20, {"completion_time_s": 0.7}, seed=4)
    a = power.estimate_power(table, power.PowerSettings(sizes=(6, 10), studies=30, seed=7))
    b = power.estimate_power(table, power.PowerSettings(sizes=(6, 10), studies=30, seed=7))
    pd.testing.assert_frame_equal(a, b)
    # One size's studies do not depend on the other sizes asked for.
    c = power.estimate_power(table, power.PowerSettings(sizes=(10,), studies=30, seed=7))
    pd.testing.assert_frame_equal(
        a[a.participants == 10].reset_index(drop=True), c.reset_index(drop=True)
    )
    assert not np.array_equal(power.study_indices(20, 6, 30, 7), power.study_indices(20, 6, 30, 8))


def test_studies_resample_without_replacement_and_only_below_the_pool_size() -> None:
    within = power.study_indices(20, 14, 50, 0)
    assert within.shape == (50, 14)
    assert all(len(set(row)) == 14 for row in within.tolist())
    # N >= P: every study would be the whole pool (power 0 or 1) or repeat participants.
    for n in (10, 14):
        with pytest.raises(ConfigError, match="needs a pool of more than"):
            power.study_indices(10, n, 50, 0)
    table = constructed_table(10, seed=0)
    with pytest.raises(ConfigError, match="a study of 10 needs a pool of more than 10"):
        power.estimate_power(table, power.PowerSettings(sizes=(8, 10), studies=5))
    assert power.usable_sizes((4, 8, 10, 14), 10) == ((4, 8), (10, 14))
    assert "with_replacement" not in power.POWER_COLUMNS


def test_a_small_pool_is_warned_about() -> None:
    assert power.pool_warning(100, (8, 10, 14, 20)) is None  # 5x the largest
    text = power.pool_warning(70, (8, 14, 20))
    assert text is not None and "pool of 70" in text and "3.5 independent studies" in text
    assert "100 or more" in text
    # The default pool is 5x the default largest size.
    assert power.PoolSettings().size == power.POOL_FACTOR * 20


def test_power_settings_and_planted_values_are_checked() -> None:
    with pytest.raises(ConfigError, match="participants"):
        power.PowerSettings(sizes=(1, 8))
    with pytest.raises(ConfigError, match="alpha"):
        power.PowerSettings(alpha=1.0)
    table = constructed_table(6, seed=0)
    with pytest.raises(ConfigError, match=r"planted\.sus"):
        power.estimate_power(table, power.PowerSettings(sizes=(4,), studies=2), {"sus": 2})
    with pytest.raises(ConfigError, match="both interfaces"):
        power.PairedPool(table[table.interface == "body"])


def test_figure_has_a_panel_per_family(tmp_path: Path) -> None:
    table = constructed_table(12, {"completion_time_s": 1.0}, seed=0)
    res = power.estimate_power(table, power.PowerSettings(sizes=(6, 10), studies=10))
    files = power.figure_power(res, tmp_path / "power.png", "t")
    assert [f.name for f in files] == ["power.png", "power.pdf"]
    assert files[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert files[1].read_bytes()[:5] == b"%PDF-"


def test_planted_directions_follow_the_effects(tmp_path: Path) -> None:
    keys = {o.key for o in MEASURES}
    assert set(power.PAPER_DIRECTIONS) <= keys  # no misspelt measure
    planted, source = power.planted_from_effects("paper")
    assert source == "paper" and planted == power.PAPER_DIRECTIONS
    assert planted["completion_time_s"] == -1 and planted["crashes"] == 0
    assert power.planted_from_effects(None) == (planted, "paper")  # the demo's default
    planted, source = power.planted_from_effects("none")
    assert source == "effects none" and set(planted) == keys and set(planted.values()) == {0}
    custom = tmp_path / "slow_thumbs.toml"
    custom.write_text('base = "paper"\n[transmitter]\nspeed = 0.4\n', encoding="utf-8")
    assert power.planted_from_effects(str(custom)) == ({}, "pool")
    # The pool's identity holds the effects' parameters, not just their name.
    paper_id = power.PoolSettings(effects="paper").identity()["effects"]
    custom_id = power.PoolSettings(effects=str(custom)).identity()["effects"]
    assert paper_id["transmitter"]["speed"] != custom_id["transmitter"]["speed"] == 0.4
    with pytest.raises(ConfigError):
        power.PoolSettings(effects=str(tmp_path / "missing.toml")).identity()


# ----------------------------------------------------------------------------------------------
# The pool cache


def _fake_simulation(monkeypatch: pytest.MonkeyPatch) -> list[power.PoolSettings]:
    calls: list[power.PoolSettings] = []

    def simulate(settings, work, progress=None, scheduler=None, keep_runs=False):  # type: ignore[no-untyped-def]
        calls.append(settings)
        (work / "participants").mkdir()
        return constructed_table(settings.size, seed=settings.seed), {"runs": 0}

    monkeypatch.setattr(power, "simulate_pool_table", simulate)
    return calls


def test_the_pool_is_cached_and_never_overwritten(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = _fake_simulation(monkeypatch)
    folder = tmp_path / "pool"
    settings = power.PoolSettings(size=6, seed=3)
    first = power.ensure_pool(folder, settings)
    assert first.built and first.size == 6 and len(calls) == 1
    assert sorted(p.name for p in folder.iterdir()) == ["manifest.json", "pool.csv"]
    manifest = json.loads((folder / "manifest.json").read_text(encoding="utf-8"))
    assert manifest["settings"]["seed"] == 3 and manifest["settings"]["size"] == 6
    assert manifest["synthetic"] is True and manifest["version"]
    again = power.ensure_pool(folder, power.PoolSettings(size=6, seed=3, workers=2))
    assert not again.built and len(calls) == 1
    pd.testing.assert_frame_equal(again.table, first.table)
    # The cached values are the simulated ones, bit for bit.
    simulated = constructed_table(6, seed=3)
    assert simulated.equals(again.table[simulated.columns])
    with pytest.raises(ConfigError, match="seed 3"):
        power.ensure_pool(folder, power.PoolSettings(size=6, seed=4))
    with pytest.raises(ConfigError, match="effects"):
        power.ensure_pool(folder, power.PoolSettings(size=6, seed=3, effects="none"))
    # A changed pool.csv no longer matches its manifest.
    csv = folder / "pool.csv"
    csv.write_text(csv.read_text(encoding="utf-8").replace("P000", "P999"), encoding="utf-8")
    with pytest.raises(ConfigError, match="does not match its manifest"):
        power.load_pool(folder)
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine", encoding="utf-8")
    with pytest.raises(ConfigError, match="not empty"):
        power.ensure_pool(other, settings)
    assert (other / "notes.txt").read_text(encoding="utf-8") == "mine"


# ----------------------------------------------------------------------------------------------
# The command


def test_sizes_argument() -> None:
    assert sizes("20,8, 10,8") == (8, 10, 20)
    import argparse

    for bad in ("", "1,8", "8,x", "1000"):
        with pytest.raises(argparse.ArgumentTypeError):
            sizes(bad)


def test_progress_bar_lines_when_not_a_terminal() -> None:
    out = io.StringIO()
    bar = ProgressBar(out)
    for i in range(0, 6):
        bar("studies", i, 5)
    lines = out.getvalue().splitlines()
    assert lines[0].strip() == "studies [" + "." * ProgressBar.WIDTH + "] 0/5 0.0 s"
    assert "[" + "#" * ProgressBar.WIDTH + "] 5/5" in lines[-1]
    assert len(lines) == 2  # throttled: the first and the last


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_bar_redraws_in_place_on_a_terminal() -> None:
    out = _Terminal()
    bar = ProgressBar(out)
    bar("pool participants", 1, 2)
    bar("pool participants", 2, 2)
    bar("studies", 3, 3)
    text = out.getvalue()
    assert text.startswith("\r") and text.count("\n") == 2  # one line per finished phase
    first, second, _ = text.split("\n")
    assert first.count("\r") == 2  # 1/2 drawn, then redrawn over by 2/2
    assert "[" + "#" * ProgressBar.WIDTH + "] 2/2" in first and "3/3" in second


def test_power_command_on_a_small_simulated_pool(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    """Must show: ``swarm-study power`` on a pool of 4 synthetic participants who walk the
    whole protocol on a short course (both interfaces, questionnaires), then again on the
    cached pool. Sizes at or above the pool size are left out with a warning, and a pool
    this small is warned about; the table shows the interval the pool allows."""
    course = tmp_path / "sprint.toml"
    course.write_text(SPRINT, encoding="utf-8")
    out = tmp_path / "out"
    argv = [
        "power", "--participants", "2,3,4,6", "--studies", "20", "--pool-size", "4",
        "--courses", f"{course},{course}", "--practice-course", str(course), "--workers", "2",
        "--out", str(out), "-q",
    ]  # fmt: skip
    assert main(argv) == 0
    captured = capsys.readouterr()
    printed = captured.out
    assert "N=4, N=6 left out" in captured.err
    assert "pool of 4 synthetic participants is small for studies of 3" in captured.err
    assert "built in" in printed and "at most 1/(1/S + N/P)" in printed
    assert "N=4" not in printed and "N=6" not in printed
    res = pd.read_csv(out / "power.csv")
    assert list(res.columns) == list(power.POWER_COLUMNS)
    assert sorted(res["participants"].unique()) == [2, 3]
    assert set(res["outcome"]) >= {"completion_time_s", "command_variation", "sus", "tlx_weighted"}
    assert (res["pool_size"] == 4).all() and (res["studies"] == 20).all()
    assert res["power"].between(0, 1).all()
    # The printed cells are the point estimate and the pool's interval, as in power.csv.
    row = res[(res.outcome == "completion_time_s") & (res.participants == 3)].iloc[0]
    cell = f"{row.power:.2f} [{row.pool_ci_low:.2f},{row.pool_ci_high:.2f}]"
    line = next(ln for ln in printed.splitlines() if ln.startswith("completion_time_s"))
    assert cell in line
    assert (res["pool_ci_high"] - res["pool_ci_low"] >= res["ci_high"] - res["ci_low"]).all()
    planted = res.drop_duplicates("outcome").set_index("outcome")
    assert planted.loc["completion_time_s", "planted_source"] == "paper"
    assert planted.loc["completion_time_s", "planted"] == -1
    for name in ("power.png", "power.pdf", "power.json"):
        assert (out / name).stat().st_size > 0
    doc = json.loads((out / "power.json").read_text(encoding="utf-8"))
    assert doc["settings"]["left_out"] == [4, 6] and len(doc["warnings"]) == 1
    pool = power.load_pool(out / "pool")
    assert pool.size == 4 and len(pool.table) == 8
    assert pool.table["completion_time_s"].notna().all()
    assert pool.manifest["settings"]["recorded_courses"] == [str(course), str(course)]
    assert pool.manifest["runs"] >= 4 * 8
    assert not any(p.name.startswith(".build-") for p in (out / "pool").iterdir())
    # Again on the cached pool: not simulated again, the same numbers.
    out2 = tmp_path / "out2"
    assert main([*argv[:-3], "--pool", str(out / "pool"), "--out", str(out2), "-q"]) == 0
    assert "reused from its cache" in capsys.readouterr().out
    pd.testing.assert_frame_equal(pd.read_csv(out2 / "power.csv"), res)


def test_power_without_a_size_below_the_pool_size_is_refused(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    assert (
        main(["power", "--participants", "8", "--pool-size", "8", "--out", str(tmp_path / "o")])
        == 2
    )
    assert "no study size below the pool size 8" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_power_help_imports_nothing_heavy() -> None:
    """``swarm-study power --help`` stays fast: the simulation and pandas load in ``run``."""
    import subprocess
    import sys

    probe = (
        "import contextlib, io, sys\n"
        "from app.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    try:\n"
        "        main(['power', '--help'])\n"
        "    except SystemExit:\n"
        "        pass\n"
        "print(','.join(sorted(m for m in sys.modules if m.split('.')[0] in "
        "('numpy', 'pandas', 'scipy', 'numba', 'pybullet', 'matplotlib', 'study'))))\n"
    )
    res = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == ""


@pytest.mark.slow
@pytest.mark.parametrize("seed", [2, 7])
def test_a_pool_participant_is_the_demo_participant_of_the_full_protocol(
    tmp_path: Path, seed: int
) -> None:
    """Pool participant k (its own task and results root, study.synthetic.power.pool_participant)
    has exactly the outcomes of participant k of ``swarm-study demo`` with the same seed, which
    walks the whole protocol in one results root: every value of the participant table, both
    interfaces, odd and even participants (their condition orders alternate)."""
    from dataclasses import replace

    from study.synthetic.demo import run_demo

    course = tmp_path / "sprint.toml"
    course.write_text(SPRINT, encoding="utf-8")
    settings = power.PoolSettings(
        size=3, seed=seed, recorded_courses=(str(course), str(course)),
        practice_course=str(course), workers=2,
    )  # fmt: skip
    pool = power.build_pool(tmp_path / "pool", settings)
    demo = run_demo(tmp_path / "demo", replace(power.pool_demo_settings(settings), figures=()))
    full = demo.report.data.participants
    assert list(pool.table.columns) == list(full.columns)
    assert len(pool.table) == len(full) == 6
    assert (
        set(full["block"]) == {1, 2} and full.groupby("participant")["block"].nunique().eq(2).all()
    )
    for col in full.columns:
        mine, theirs = pool.table[col].tolist(), full[col].tolist()
        same = [
            a == b
            or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))
            for a, b in zip(mine, theirs, strict=True)
        ]
        assert all(same), f"{col}: pool {mine} != full protocol {theirs}"


def test_power_over_parameter_draws_runs_each_study_in_one_draws_world() -> None:
    """Pool participant k is made of draw (k - 1) mod D (study.synthetic.effects). Here draw 1
    (odd numbers) carries a large completion-time effect and draw 2 (even numbers) none: the
    expected power is the mean of the two draws' powers, and the draws' spread shows it."""
    strong = constructed_table(40, {"completion_time_s": -3.0}, seed=4)
    flat = constructed_table(40, seed=5)
    rows = []
    for k in range(1, 81):
        src = strong if k % 2 == 1 else flat
        part = src[src["participant"] == f"P{(k - 1) // 2:03d}"].copy()
        part["participant"] = f"P{k:02d}"
        rows.append(part)
    table = pd.concat(rows, ignore_index=True)
    settings = power.PowerSettings(sizes=(10,), studies=60, verify=1)
    planted = {"completion_time_s": -1}
    summary, per_draw = power.estimate_power_draws(table, 2, settings, planted, "given")
    row = summary.set_index("outcome").loc["completion_time_s"]
    by_draw = per_draw[per_draw["outcome"] == "completion_time_s"].set_index("draw")["power"]
    assert by_draw[1] > 0.9 and by_draw[2] < 0.2
    assert row["power"] == pytest.approx((by_draw[1] + by_draw[2]) / 2)
    assert row["draws"] == 2 and row["studies"] == 120 and row["pool_size"] == 80
    assert row["draw_power_p10"] < 0.3 < 0.8 < row["draw_power_p90"]
    assert set(per_draw["pool_size"]) == {40}  # each draw's studies resample its own 40
    assert list(summary.columns)[: len(power.POWER_COLUMNS)] == list(power.POWER_COLUMNS)
    with pytest.raises(ConfigError, match="fewer than 2"):
        power.estimate_power_draws(table.iloc[:4], 3, settings)
