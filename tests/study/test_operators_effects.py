"""Effects files (study.synthetic.effects): the presets, TOML overrides, and errors that name the file,
the table and the key; and ``swarm-study demo --effects`` refusing a bad file."""

from __future__ import annotations

import dataclasses

import pytest

from app.cli import main
from core.errors import ConfigError
from study.synthetic.effects import Effects, load, preset


def test_presets_paper_and_none() -> None:
    paper, none = load("paper"), load("none")
    assert paper == preset("paper") == Effects()
    assert paper.body.style == "integral" and paper.transmitter.style == "separable"
    assert paper.body != paper.transmitter
    # none: one operator for both interfaces, without the body-only lean coupling
    assert none.body == none.transmitter and none.body.coupling == 0.0
    assert none.responder == paper.responder and none.participant == paper.participant
    assert paper.to_dict()["transmitter"]["knob_thumb"] == "right"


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
