"""Effects files (study.synthetic.effects): the presets, TOML overrides, and errors that name the file,
the table and the key; and ``swarm-study demo --effects`` refusing a bad file."""

from __future__ import annotations

import dataclasses

import pytest

from app.cli import main
from core.errors import ConfigError
from study.synthetic.effects import Effects, load, preset


def test_presets_paper_none_and_the_defaults_base() -> None:
    paper, none, defaults = load("paper"), load("none"), load("defaults")
    assert paper == preset("paper") and paper.name == "paper" and defaults == Effects()
    assert paper.body.style == "integral" and paper.transmitter.style == "separable"
    assert paper.body != paper.transmitter
    # none: one operator for both interfaces (the defaults' body without the body-only lean
    # coupling), whatever the paper fit changed
    assert none.body == none.transmitter == dataclasses.replace(defaults.body, coupling=0.0)
    assert none.responder == defaults.responder and none.participant == defaults.participant
    assert paper.to_dict()["transmitter"]["knob_thumb"] == "right"
    # the levers are off in the defaults: each has its documented "off" value
    for side in (defaults.body, defaults.transmitter):
        assert side.gate_aim_sd_m == side.reopen_early_m == side.spacing_snap == 0.0
        assert side.drift_lat == side.drift_vert == side.tremor == side.synergy == 0.0
        assert side.cruise_spacing_m == 3.0 and side.pace == 1.0


def test_a_file_overrides_named_parameters_of_its_base(tmp_path) -> None:
    f = tmp_path / "slow_thumbs.toml"
    f.write_text(
        'base = "paper"\n[transmitter]\nswitch_s = 0.8\nspeed = 0.4\n[participant]\nlearning = 0\n'
    )
    e = load(f)
    assert e.name == "slow_thumbs"
    assert e.transmitter == dataclasses.replace(
        preset("paper").transmitter, switch_s=0.8, speed=0.4
    )
    assert e.participant.learning == 0 and e.body == preset("paper").body
    g = tmp_path / "g.toml"
    g.write_text(
        'base = "none"\nname = "null-but-tired"\n[responder]\nphysical_per_fatigue = 3.0\n'
    )
    e = load(g)
    assert e.name == "null-but-tired" and e.body == e.transmitter
    assert e.responder.physical_per_fatigue == 3.0


@pytest.mark.parametrize(
    ("text", "where"),
    [
        ("[bodyy]\nspeed = 1\n", "[bodyy]"),
        ("[body]\nsped = 1\n", "[body] sped"),
        ("[body]\nspeed = -1\n", "[body] speed"),
        ('[body]\nspeed = "fast"\n', "[body] speed"),
        ('[transmitter]\nstyle = "chorded"\n', "[transmitter] style"),
        ("[responder]\nchoice_consistency = 2\n", "[responder] choice_consistency"),
        ("[participant]\nskill_sd = nan\n", "[participant] skill_sd"),
        ('base = "paperr"\n', "base"),
        ("body = 3\n", "[body]"),
        ("[body\n", "not valid TOML"),
    ],
)
def test_bad_files_name_the_file_table_and_key(tmp_path, text: str, where: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        load(f)
    assert str(f) in str(err.value) and where in str(err.value)


def test_a_missing_file_is_a_config_error(tmp_path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load(tmp_path / "nope.toml")


def test_demo_refuses_a_bad_effects_file_before_writing_anything(tmp_path, capsys) -> None:
    f = tmp_path / "bad.toml"
    f.write_text("[body]\nsped = 1\n")
    out = tmp_path / "out"
    assert main(["demo", "--effects", str(f), "--out", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert "--effects" in err and "[body] sped" in err
    assert not out.exists()


def test_parameter_draws_apply_on_top_of_the_files_tables(tmp_path) -> None:
    f = tmp_path / "pilot.toml"
    f.write_text(
        'base = "defaults"\n[transmitter]\nspeed = 0.9\n'
        "[[draws]]\n[draws.transmitter]\nspeed = 0.8\n"
        "[[draws]]\n[draws.body]\nspeed = 0.7\n[draws.responder]\ntlx_sd = 3.0\n"
        '[fit]\nmethod = "test"\ntraining = [{seed = 1, participants = 2}]\n'
    )
    e = load(f)
    assert e.transmitter.speed == 0.9 and len(e.draws) == 2
    d1, d2 = e.draws
    assert (d1.transmitter.speed, d1.body.speed) == (0.8, preset("defaults").body.speed)
    assert (d2.transmitter.speed, d2.body.speed, d2.responder.tlx_sd) == (0.9, 0.7, 3.0)
    # participant k takes draw (k - 1) mod D, so a pool holds each draw equally often
    assert [e.for_participant(k) for k in (1, 2, 3, 4)] == [d1, d2, d1, d2]
    assert d1.for_participant(5) is d1  # a draw has no draws of its own
    # the pool's identity covers the draws; the fit's provenance is not part of it
    assert e.to_dict()["draws"][1]["body"]["speed"] == 0.7
    assert e.fit["method"] == "test" and "fit" not in e.to_dict()
    g = tmp_path / "pilot2.toml"
    g.write_text(f.read_text().replace('method = "test"', 'method = "other"'))
    other = load(g)
    assert other.parameters() == e.parameters() and other.fit["method"] == "other"
    assert [d.parameters() for d in other.draws] == [d.parameters() for d in e.draws]


@pytest.mark.parametrize(
    ("text", "where"),
    [
        ("[[draws]]\n[draws.bodyy]\nspeed = 1\n", "[[draws]] 1"),
        ("[[draws]]\n[draws.body]\nsped = 1\n", "[draws 1.body] sped"),
        ("[[draws]]\n[draws.body]\nspeed = 0\n", "[draws 1.body] speed"),
        ("draws = 3\n", "[draws]"),
        ("fit = 3\n", "[fit]"),
    ],
)
def test_bad_draws_name_the_draw_and_the_key(tmp_path, text: str, where: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        load(f)
    assert str(f) in str(err.value) and where in str(err.value)
