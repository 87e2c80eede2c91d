"""Every numeric CLI argument is finite and in range (issue 11, finding 12): a bad value is a
usage error (exit 2) naming the option, and nothing is written; JSON is written with NaN refused."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from app.cli import main
from core.errors import SwarmStudyError
from core.fsio import NonFiniteJSONError, atomic_write_json

BAD = [
    ("simulate", "--seed", "-1"),
    ("simulate", "--seed", "1e3"),
    ("simulate", "--lag", "inf"),
    ("simulate", "--lag", "-3"),
    ("simulate", "--noise", "nan"),
    ("simulate", "--noise", "-1"),
    ("simulate", "--noise", "5"),
    ("simulate", "--agents", "0"),
    ("simulate", "--agents", "100000"),
    ("simulate", "--max-duration", "nan"),
    ("simulate", "--max-duration", "0"),
    ("demo", "--participants", "0"),
    ("demo", "--seed", "-1"),
    ("demo", "--workers", "-1"),
    ("analyze", "--workers", "0"),
    ("analyze", "--workers", "nan"),
    ("render", "--width", "0"),
    ("render", "--height", "100000"),
    ("render", "--fov", "nan"),
    ("render", "--fov", "180"),
    ("render", "--ipd", "inf"),
    ("render", "--ipd", "-0.1"),
    ("render", "--t", "nan"),
    ("render", "--t", "-1"),
    ("render", "--seed", "-1"),
]

REQUIRED = {
    "simulate": ["--course", "practice"],
    "demo": [],
    "analyze": ["ROOT"],
    "render": ["--course", "practice"],
}


@pytest.mark.parametrize(("command", "option", "value"), BAD)
def test_a_bad_number_is_a_usage_error_and_writes_nothing(
    command: str, option: str, value: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    argv = [command, *REQUIRED[command], "--out", str(out / "x.png"), f"{option}={value}"]
    if command == "analyze":
        argv[1] = str(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"usage: swarm-study {command}")
    assert option in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize(
    "argv",
    [
        [
            "simulate",
            "--course",
            "practice",
            "--seed",
            "4294967295",
            "--noise",
            "0.5",
            "--lag",
            "0",
        ],
        ["demo", "--participants", "1", "--workers", "0", "--seed", "0"],
        ["render", "--course", "practice", "--fov", "110", "--ipd", "0.07", "--width", "64"],
    ],
)
def test_good_numbers_parse(argv: list[str]) -> None:
    from app.cli import build_parser

    args = build_parser([argv[0]]).parse_args([*argv, "--out", "x"])
    assert args.command == argv[0]


def test_json_is_written_with_nan_refused_naming_the_field(tmp_path: Path) -> None:
    path = tmp_path / "m.json"
    with pytest.raises(NonFiniteJSONError) as info:
        atomic_write_json(path, {"pilot": {"noise": math.nan}, "ok": 1})
    assert isinstance(info.value, SwarmStudyError)
    assert info.value.field == "pilot.noise" and "m.json" in str(info.value)
    assert not path.exists()
    with pytest.raises(NonFiniteJSONError, match=r"runs\[1\]"):
        atomic_write_json(path, {"runs": [1.0, math.inf]})
    atomic_write_json(path, {"t": None, "x": 1.5})
    assert json.loads(path.read_text()) == {"t": None, "x": 1.5}


def test_the_run_logger_refuses_a_nan_meta_before_writing_anything(tmp_path: Path) -> None:
    from sim.logger import RunLogger

    with pytest.raises(NonFiniteJSONError, match=r"pilot\.lag_s"):
        RunLogger(tmp_path / "run", 3, {"pilot": {"lag_s": math.nan}})
    assert not (tmp_path / "run").exists()
