"""``--settings lab.toml`` on the commands: the run uses the file's constants and records them;
a bad key is one error line naming file, table and key, before any folder is made."""

from __future__ import annotations

import json
from pathlib import Path

from app.cli import main


def test_simulate_runs_with_the_settings_and_records_them(tmp_path: Path, capsys) -> None:
    lab = tmp_path / "lab.toml"
    lab.write_text("[sim]\nfocal_hold = 0.75\nfocal_margin = 0.4\n", encoding="utf-8")
    out = tmp_path / "out"
    code = main(["simulate", "--course", "practice", "--settings", str(lab), "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    (run,) = out.iterdir()
    meta = json.loads((run / "meta.json").read_text())
    assert meta["config"]["focal_hold"] == 0.75 and meta["config"]["focal_margin"] == 0.4
    assert meta["lab_settings"]["file"] == str(lab) and len(meta["lab_settings"]["sha256"]) == 64


def test_a_bad_settings_key_is_named_and_nothing_is_written(tmp_path: Path, capsys) -> None:
    lab = tmp_path / "lab.toml"
    lab.write_text("[body_mapping]\ndeadzone_torso = 5\n", encoding="utf-8")
    out = tmp_path / "out"
    code = main(["simulate", "--course", "practice", "--settings", str(lab), "--out", str(out)])
    assert code == 1
    assert "lab.toml: body_mapping.deadzone_torso: unknown setting" in capsys.readouterr().err
    assert not out.exists()
    code = main(["devices", "check", "--mode", "simulated", "--settings", str(lab)])
    assert code == 1 and "body_mapping.deadzone_torso" in capsys.readouterr().err


def test_demo_refuses_a_bad_settings_file_before_anything_is_written(tmp_path: Path, capsys):
    lab = tmp_path / "lab.toml"
    lab.write_text("[sim]\nfocal_hold = -1\n", encoding="utf-8")
    out = tmp_path / "demo"
    assert main(["demo", "--participants", "1", "--settings", str(lab), "--out", str(out)]) == 1
    assert "lab.toml: sim.focal_hold" in capsys.readouterr().err
    assert not out.exists()


def test_a_demo_run_flies_with_the_settings_sim_constants(tmp_path: Path) -> None:
    from sim.config import SimConfig
    from sim.course import load_course
    from study.synthetic.demo import draw_traits, fly_synthetic_run

    traits = draw_traits(0, 1)
    run = tmp_path / "run"
    flown = fly_synthetic_run(
        run, load_course("practice"), "transmitter", traits, seed=3,
        sim=SimConfig(focal_hold=0.75, focal_margin=0.4), max_duration_s=30.0,
    )  # fmt: skip
    meta = json.loads((flown.run_dir / "meta.json").read_text())
    assert meta["config"]["focal_hold"] == 0.75 and meta["config"]["dt"] == 0.01
