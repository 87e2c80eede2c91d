"""Parameter recovery: a synthetic pilot made from known parameters, run through the whole
protocol with its records (``swarm-study demo``'s path), is fitted back by ``swarm-study
fit-effects --pilot`` within a stated tolerance, and the file carries bootstrap draws around
the fitted values.

The known parameters are the pace of each interface (the levers of completion time), on top
of a base the fit is told (the rest of the known truth). The fit's training cohort is the
pilot's own synthetic people (seed 41, four participants), flown by the evaluator without
records: the only error left is the fit's, so the test pins the machinery (the pilot read
through the analysis, its protocol's courses, the levels, the fit, the written file) rather
than the sampling of people. The tolerance, 3 %, is the fit's own tolerance on completion time
(one second of 55-65 s on the practice course, at most 1.8 %; completion time is about
inversely proportional to pace) with a margin, and far below the difference between the two
planted paces (0.85 against 1.25). How far the pace of *other* people lands (sampling error)
is what the bootstrap draws are for; docs/design.md section 14 reports a recovery with
different people."""

from __future__ import annotations

import pytest

from app.cli import main
from study.records.protocol import ProtocolSettings
from study.synthetic.demo import DemoSettings, run_demo
from study.synthetic.effects import load

pytestmark = pytest.mark.slow

TRUTH = {"body": 0.85, "transmitter": 1.25}
TOLERANCE = 0.03  # relative
PERSON = "[participant]\nskill_sd = 0.02\nrun_sd = 0.01\n"


def test_a_synthetic_pilot_is_fitted_back_to_its_known_parameters(tmp_path, capsys) -> None:
    known = tmp_path / "known.toml"
    known.write_text(
        f'base = "defaults"\n{PERSON}[body]\npace = {TRUTH["body"]}\n'
        f"[transmitter]\npace = {TRUTH['transmitter']}\n"
    )
    start = tmp_path / "start.toml"
    start.write_text(f'base = "defaults"\n{PERSON}')
    protocol = ProtocolSettings(recorded_courses=("practice", "practice"))
    pilot = run_demo(
        tmp_path / "pilot",
        DemoSettings(
            participants=4, seed=41, workers=2, effects=load(known), protocol=protocol,
            free_practice_s=1.0, figures=(),
        ),
    )  # fmt: skip
    fitted = tmp_path / "fitted.toml"
    code = main(
        [
            "fit-effects", "--pilot", str(pilot.root), "--base", str(start), "--levers",
            "pace", "--training", "41:4", "--draws", "8", "--workers", "2", "--out",
            str(fitted), "-q",
        ]
    )  # fmt: skip
    out = capsys.readouterr().out
    assert code == 0, out
    got = load(fitted)
    for iface, truth in TRUTH.items():
        value = got.operator(iface).pace
        assert abs(value - truth) <= TOLERANCE * truth, (iface, value, truth, out)
    # the rest of the person is the base's, untouched
    assert got.participant.skill_sd == 0.02 and got.body.speed == load("defaults").body.speed
    # the pilot's uncertainty: eight draws, spread around the fitted values, each a whole set
    assert len(got.draws) == 8
    for iface in TRUTH:
        paces = sorted(d.operator(iface).pace for d in got.draws)
        assert paces[0] < paces[-1]
        assert paces[0] - 0.1 < got.operator(iface).pace < paces[-1] + 0.1
    assert got.fit["pilot"]["participants"] == ["P01", "P02", "P03", "P04"]
    assert got.fit["pilot"]["protocol"]["recorded_courses"] == ["practice", "practice"]
    assert got.fit["training"] == [{"seed": 41, "participants": 4}]
    assert "held-out check" not in out  # a pilot fit has no held-out cohorts
