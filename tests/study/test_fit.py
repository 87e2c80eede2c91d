"""The fit of the synthetic participants (study.synthetic.fit, ``swarm-study fit-effects``): the
evaluator's tables are the pool's, blocks are flown again only when what they depend on
changed, targets measure what they say, a small fit converges, and what it writes reads back."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd
import pytest

from app.cli import main
from core.errors import ConfigError
from study.analysis.stats import MEASURES
from study.records.protocol import ProtocolSettings
from study.synthetic import fit, power
from study.synthetic.effects import defaults, load

SHORT = ProtocolSettings(recorded_courses=("practice", "practice"))


def test_the_evaluators_table_is_the_pools(tmp_path) -> None:
    """Participants 1 and 2 of the pool with seed 3, once through swarm-study power's pool (the
    whole protocol with its records, analysed) and once through the evaluator: every measure
    of the study the same number, bit for bit."""
    settings = power.PoolSettings(
        size=2, seed=3, workers=2, effects="paper", recorded_courses=SHORT.recorded_courses
    )
    pool = power.build_pool(tmp_path / "pool", settings)
    ev = fit.Evaluator(fit.RunSettings(protocol=SHORT), workers=2)
    table = ev.table(load("paper"), [fit.Cohort(3, 2)])
    ref = pool.table.copy()
    ref["participant"] = [fit.participant_label(3, int(p[1:])) for p in ref["participant"]]
    ref = ref.set_index(["participant", "interface"]).sort_index()
    mine = table.set_index(["participant", "interface"]).sort_index()
    assert list(mine.index) == list(ref.index)
    for o in MEASURES:
        a, b = ref[o.key].to_numpy(float), mine[o.key].to_numpy(float)
        assert np.array_equal(a, b, equal_nan=True), (o.key, a, b)
    assert (mine["block"] == ref["block"]).all()


def test_blocks_are_flown_again_only_when_what_they_depend_on_changes() -> None:
    ev = fit.Evaluator(fit.RunSettings(protocol=SHORT), workers=1)
    cohort = [fit.Cohort(5, 2)]
    base = defaults()
    first = ev.table(base, cohort)
    assert ev.flown_blocks == 4  # two participants, two blocks each
    # the responder's parameters: nothing is flown, only the questionnaires change
    tired = dataclasses.replace(
        base, responder=dataclasses.replace(base.responder, physical_per_fatigue=5.0)
    )
    second = ev.table(tired, cohort)
    assert ev.flown_blocks == 4
    assert (second["tlx_physical"] >= first["tlx_physical"]).all()
    assert second["completion_time_s"].equals(first["completion_time_s"])
    # a transmitter parameter: only the transmitter blocks are flown again
    fast = fit.apply_levers(base, [fit.Lever("transmitter.pace", 0.2, 4.0, 0.1)], [1.4])
    third = ev.table(fast, cohort)
    assert ev.flown_blocks == 6
    body = third["interface"] == "body"
    assert third.loc[body, "completion_time_s"].equals(first.loc[body, "completion_time_s"])
    tx_before = first.loc[~body, "completion_time_s"].to_numpy()
    assert (third.loc[~body, "completion_time_s"].to_numpy() < tx_before).all()


def _table(body: list[float], tx: list[float], key: str = "crashes") -> pd.DataFrame:
    rows = []
    for i, (b, t) in enumerate(zip(body, tx, strict=True)):
        rows += [
            {"participant": f"P{i:02d}", "interface": "body", key: b},
            {"participant": f"P{i:02d}", "interface": "transmitter", key: t},
        ]
    return pd.DataFrame(rows)


def test_targets_measure_what_they_say() -> None:
    table = _table([1.0, 2.0, 3.0, 6.0], [2.0, 2.0, 2.0, 2.0])
    # differences body - transmitter: -1, 0, 1, 4 (mean 1, sd 2.160)
    assert fit.achieved(table, "crashes", "difference") == pytest.approx(1.0)
    assert fit.achieved(table, "crashes", "percent") == pytest.approx(50.0)
    assert fit.achieved(table, "crashes", "null") == pytest.approx(
        1.0 / np.std([-1, 0, 1, 4], ddof=1)
    )
    assert fit.achieved(table, "crashes", "level", "body") == pytest.approx(3.0)
    same = _table([1.0, 1.0], [1.0, 1.0])
    assert fit.achieved(same, "crashes", "null") == 0.0
    t = fit.Target("crashes", "difference", 0.5, 0.25)
    assert t.achieved(table) == pytest.approx(1.0) and t.claim == "effect" and t.direction == 1
    assert fit.Target("crashes", "null").claim == "null"
    assert fit.Target("crashes", "level", 1.0, 0.1, "body").label == "crashes@body"


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: fit.Lever("bodyy.speed", 0, 1, 0.1), "table"),
        (lambda: fit.Lever("body.sped", 0, 1, 0.1), "no numeric parameter"),
        (lambda: fit.Lever("body.style", 0, 1, 0.1), "no numeric parameter"),
        (lambda: fit.Lever("body.speed", 1, 1, 0.1), "lo < hi"),
        (lambda: fit.Lever("body.speed", 0, 1, 2.0), "step"),
        (lambda: fit.Target("nope", "null"), "not an outcome"),
        (lambda: fit.Target("crashes", "ratio"), "kind"),
        (lambda: fit.Target("crashes", "level", 1.0, 0.1), "names its interface"),
        (lambda: fit.Target("crashes", "null", 0.0, 0.0), "tolerance"),
        (lambda: fit.Cohort.parse("11"), "SEED:PARTICIPANTS"),
    ],
)
def test_bad_levers_targets_and_cohorts_are_refused(make, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        make()


def test_training_and_held_out_seeds_must_differ() -> None:
    with pytest.raises(ConfigError, match="both training and held out"):
        dataclasses.replace(fit.PAPER_SPEC, held_out=(fit.Cohort(11, 70),))


def test_a_targets_file_names_the_file_in_its_errors(tmp_path) -> None:
    f = tmp_path / "t.toml"
    f.write_text(
        'base = "paper"\ntraining = ["7:3"]\nheld_out = ["8:5"]\nnone_held_out = "9:5"\n'
        '[protocol]\nrecorded_courses = ["practice", "practice"]\n'
        '[[lever]]\nkey = "transmitter.reopen_early_m"\nlo = 0.0\nhi = 4.0\nstep = 1.0\n'
        '[[target]]\noutcome = "crashes"\nkind = "difference"\nvalue = -0.5\ntolerance = 0.1\n'
    )
    spec = fit.load_spec(f)
    assert spec.name == "t" and spec.training == (fit.Cohort(7, 3),)
    assert spec.protocol.recorded_courses == ("practice", "practice")
    assert spec.targets[0].claim == "effect" and spec.levers[0].key.endswith("reopen_early_m")
    f.write_text('[[lever]]\nkey = "transmitter.sped"\nlo = 0.0\nhi = 1.0\nstep = 0.1\n')
    with pytest.raises(ConfigError) as err:
        fit.load_spec(f)
    assert str(f) in str(err.value) and "sped" in str(err.value)


def test_the_held_out_criterion_on_tables_with_a_known_effect() -> None:
    rng = np.random.default_rng(1)
    n = 40
    rows = []
    for i in range(n):
        base = rng.normal(10, 1)
        for iface, shift in (("body", -2.0), ("transmitter", 0.0)):
            row = {"participant": f"P{i + 1:02d}", "interface": iface}
            for o in MEASURES:
                row[o.key] = float(base + rng.normal(0, 0.5))
            row["completion_time_s"] += shift  # a large planted effect
            rows.append(row)
    table = pd.DataFrame(rows)
    targets = (
        fit.Target("completion_time_s", "percent", -20.0, 2.0),
        fit.Target("gate_error_m", "null"),
    )
    got = {r["outcome"]: r for r in fit.check_tables(table, table, targets, studies=50)}
    assert got["completion_time_s"]["claim"] == "effect" and got["completion_time_s"]["rate"] > 0.95
    assert got["gate_error_m"]["claim"] == "null" and got["gate_error_m"]["ok"]
    # under "none" the same table carries the planted effect: that outcome fails there
    assert got["completion_time_s"]["rate_none"] > 0.95 and not got["completion_time_s"]["ok"]
    assert got["path_length_m"]["claim"] == "" and got["path_length_m"]["ok"]


@pytest.mark.slow
def test_a_small_fit_converges_and_writes_an_effects_file_that_reads_back(tmp_path) -> None:
    """Two levers, two targets, three participants on the practice course: the transmitter's
    pace for a completion-time difference and the responder's physical demand per unit of
    fatigue for a TLX difference. The fit meets both within tolerance; the file it writes
    holds exactly the fitted values and its provenance."""
    spec = fit.FitSpec(
        name="small",
        base="defaults",
        levers=(
            fit.Lever("transmitter.pace", 0.5, 2.0, 0.1),
            fit.Lever("responder.physical_per_fatigue", 0.0, 10.0, 0.5),
        ),
        targets=(
            fit.Target("completion_time_s", "percent", -10.0, 2.0),
            fit.Target("tlx_physical", "difference", 30.0, 4.0),
        ),
        training=(fit.Cohort(31, 3),),
        max_evaluations=12,
        protocol=SHORT,
    )
    ev = fit.Evaluator(fit.RunSettings(protocol=SHORT), workers=2)
    result = fit.run_fit(spec, ev)
    assert result.converged, result.summary_rows()
    assert abs(result.residuals["completion_time_s"]) <= 1.0
    assert abs(result.residuals["tlx_physical"]) <= 1.0
    assert result.values["transmitter.pace"] != result.start["transmitter.pace"]
    # the table the fit ended on is what the fitted effects give
    again = fit.Evaluator(fit.RunSettings(protocol=SHORT), workers=2).table(
        result.effects, spec.training
    )
    assert fit.achieved(again, "completion_time_s", "percent") == pytest.approx(
        result.achieved["completion_time_s"]
    )
    info = fit.fit_info(result, targets_name="small")
    out = fit.write_effects(
        tmp_path / "small.toml", fit.effects_document(result.effects, "small", info)
    )
    back = load(out)
    assert back.transmitter.pace == result.values["transmitter.pace"]
    assert back.responder.physical_per_fatigue == result.values["responder.physical_per_fatigue"]
    assert back.parameters() == dataclasses.replace(result.effects, name="small").parameters()
    assert back.fit["training"] == [{"seed": 31, "participants": 3}]
    assert {t["target"] for t in back.fit["target"]} == {"completion_time_s", "tlx_physical"}
    assert all(math.isfinite(t["achieved"]) for t in back.fit["target"])


def test_fit_effects_refuses_to_replace_a_file_and_bad_cohorts(tmp_path, capsys) -> None:
    out = tmp_path / "f.toml"
    out.write_text("")
    assert main(["fit-effects", "--out", str(out), "-q"]) == 1
    assert "exists" in capsys.readouterr().err
    with pytest.raises(SystemExit) as usage:
        main(["fit-effects", "--out", str(tmp_path / "g.toml"), "--training", "x", "-q"])
    assert usage.value.code == 2 and "SEED:N" in capsys.readouterr().err
    assert main(["fit-effects", "--out", str(tmp_path / "g.txt"), "-q"]) == 1
    assert main(["fit-effects", "--out", str(tmp_path / "g.toml"), "--levers", "speed"]) == 1
    assert "--levers" in capsys.readouterr().err
    assert not (tmp_path / "g.toml").exists()
