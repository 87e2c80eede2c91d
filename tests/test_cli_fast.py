"""The CLI imports a command's module only when that command runs (issue 10, part 5).

What is imported is checked in a fresh interpreter (this one has numpy and more loaded already);
how long it takes is a benchmark (``benchmarks/bench_cli.py``), never a test.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from app.cli import build_parser, main
from app.commands import COMMANDS

HEAVY = ("numpy", "scipy", "pandas", "numba", "pybullet", "PySide6", "matplotlib", "moderngl")

_PROBE = """
import contextlib, io, json, sys
from app.cli import main
out = io.StringIO()
with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
    try:
        code = main(sys.argv[1:])
    except SystemExit as exc:
        code = exc.code
print(json.dumps({"code": code, "modules": sorted(sys.modules)}))
"""


def _modules_after(*argv: str) -> tuple[int, set[str]]:
    """Exit code and the modules imported by ``swarm-study ARGV`` in a fresh interpreter."""
    res = subprocess.run(
        [sys.executable, "-c", _PROBE, *argv], capture_output=True, text=True, timeout=120
    )
    assert res.returncode == 0, res.stderr
    got = json.loads(res.stdout.strip().splitlines()[-1])
    return got["code"], set(got["modules"])


def _heavy(modules: set[str]) -> list[str]:
    return sorted(m for m in modules if m.split(".")[0] in HEAVY)


@pytest.mark.parametrize("argv", [["--help"], [], ["-v"], ["no-such-command"]])
def test_top_level_imports_nothing_heavy(argv: list[str]) -> None:
    code, modules = _modules_after(*argv)
    assert code in (0, 2)
    assert _heavy(modules) == []
    commands = {c.module for c in COMMANDS}
    assert sorted(commands & modules) == []


def test_a_command_imports_only_its_own_module() -> None:
    code, modules = _modules_after("course", "--help")
    assert code == 0
    loaded = {c.module for c in COMMANDS} & modules
    assert loaded == {"app.commands.course"}


@pytest.mark.parametrize("name", ["simulate", "analyze", "demo", "metrics"])
def test_the_help_of_a_command_that_imports_its_work_late_is_light(name: str) -> None:
    """These commands import the simulation or the statistics in their ``run``."""
    code, modules = _modules_after(name, "--help")
    assert code == 0
    assert _heavy(modules) == []


VALIDATION = ("pydantic", "pydantic_core", "core.schema")


def test_help_and_simulate_without_settings_never_import_the_validation_library(
    tmp_path: Path,
) -> None:
    """The strict document checks (pydantic) load with the first settings file or record read;
    ``--help`` and ``simulate`` without ``--settings`` read none (the shipped course is checked
    by the course loader alone)."""
    for argv in (
        ["--help"],
        ["simulate", "--help"],
        ["simulate", "--course", "practice", "--max-duration", "1", "--out", str(tmp_path)],
    ):
        code, modules = _modules_after(*argv)
        assert code in (0, 3), argv  # 3: the 1 s run ends as a timeout
        assert sorted(m for m in modules if m.split(".")[0] in VALIDATION[:2]) == [], argv
        assert "core.schema" not in modules, argv
    assert list(tmp_path.glob("*/meta.json"))  # the run was flown


def test_a_settings_file_is_read_through_the_validation_library(tmp_path: Path) -> None:
    lab = tmp_path / "lab.toml"
    lab.write_text("[sim]\nmax_speed = true\n", encoding="utf-8")
    res = subprocess.run(
        [sys.executable, "-m", "app.cli", "simulate", "--course", "practice"]
        + ["--settings", str(lab), "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode != 0
    assert "lab.toml: sim.max_speed: must be a number, got True" in res.stderr
    assert "Traceback" not in res.stderr


def test_the_table_agrees_with_every_register() -> None:
    """The stub listing (from the table) and the full one (from each ``register``) are equal."""
    assert build_parser(()).format_help() == build_parser().format_help()


def test_each_command_parses_its_own_arguments() -> None:
    args = build_parser(["simulate"]).parse_args(["simulate", "--course", "course1", "--out", "x"])
    assert (args.command, args.course, args.pilot) == ("simulate", "course1", "auto")
    assert args.agents == 15
    assert callable(args.func)


def test_no_arguments_prints_help_and_returns_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    out = capsys.readouterr().out
    assert out.startswith("usage: swarm-study")
    for cmd in COMMANDS:
        assert cmd.name in out


def test_unknown_command_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["no-such-command"])
    assert exc.value.code == 2
    assert "invalid choice: 'no-such-command'" in capsys.readouterr().err


def test_a_missing_required_argument_is_reported_by_the_command(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["simulate"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: swarm-study simulate")
    assert "--course" in err


_CACHE_PROBE = """
import contextlib, io, json, sys
from numba.core.registry import CPUDispatcher
from app.cli import main
with contextlib.redirect_stdout(io.StringIO()):
    main(["simulate", "--course", "course1", "--max-duration", "1", "--out", sys.argv[1]])
import sim.csvfast, sim.flocking, sim.pilot
used = {}
for mod in (sim.csvfast, sim.flocking, sim.pilot):
    for name, obj in vars(mod).items():
        if isinstance(obj, CPUDispatcher) and obj.signatures:
            used[f"{mod.__name__}.{name}"] = sum(obj.stats.cache_misses.values())
print(json.dumps(used))
"""


def test_the_kernels_load_from_the_cache_in_a_fresh_process(tmp_path: Path) -> None:
    """A second process compiles nothing: every kernel a run uses is cached on disk (the first
    process compiles what changed since the cache was written)."""
    for attempt in ("first", "second"):
        res = subprocess.run(
            [sys.executable, "-c", _CACHE_PROBE, str(tmp_path / attempt)],
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert res.returncode == 0, res.stderr
    misses = json.loads(res.stdout.strip().splitlines()[-1])
    assert len(misses) >= 10  # the run used the flocking, pilot and CSV kernels
    assert {name: n for name, n in misses.items() if n} == {}


def test_an_unwritable_cache_falls_back_to_the_temp_folder(tmp_path: Path) -> None:
    """A read-only install whose user has no writable cache folder either still caches."""
    not_a_dir = tmp_path / "cache-home-is-a-file"
    not_a_dir.write_text("")
    env = {
        **os.environ,
        # numba's own locators minus the one next to the source, which is writable here
        "NUMBA_CACHE_LOCATOR_CLASSES": "UserProvidedCacheLocator,UserWideCacheLocator",
        "XDG_CACHE_HOME": str(not_a_dir),
        "TMPDIR": str(tmp_path),
    }
    env.pop("NUMBA_CACHE_DIR", None)
    code = (
        "import numpy as np, sim.csvfast as c;"
        "print(c.format_line(np.array([1.25, -2.0]), np.array([2, 0])))"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=600, env=env
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "1.25,-2"
    assert "no writable numba cache folder" in res.stderr
    (fallback,) = tmp_path.glob("swarm-study-numba*")
    assert list(fallback.rglob("*.nbi"))


_ENTRY_PROBE = """
import json, sys
import app.cli
sys.argv = ["swarm-study", *sys.argv[1:]]
try:
    app.cli.entry()
except SystemExit as exc:
    code = exc.code
import gc
print(json.dumps({"code": code, "scipy_linalg": "scipy.linalg" in sys.modules,
                  "frozen": gc.get_freeze_count()}))
"""


def test_the_console_script_runs_simulate_without_scipy_linalg_and_logs_the_same_run(
    tmp_path: Path,
) -> None:
    """The console script's own process skips numba's BLAS probe (scipy.linalg, 0.15 s) and
    freezes its start-up for the collector; the run it logs is the one ``main`` logs in this
    process, byte for byte."""
    argv = ["simulate", "--course", "practice", "--pilot", "auto", "--seed", "3"]
    res = subprocess.run(
        [sys.executable, "-c", _ENTRY_PROBE, *argv, "--out", str(tmp_path / "entry")],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr
    got = json.loads(res.stdout.strip().splitlines()[-1])
    assert got["code"] == 0 and got["scipy_linalg"] is False and got["frozen"] > 10_000
    assert main([*argv, "--out", str(tmp_path / "main")]) == 0
    (a,) = (tmp_path / "entry").glob("*/samples.csv")
    (b,) = (tmp_path / "main").glob("*/samples.csv")
    assert a.read_bytes() == b.read_bytes()
    (a,) = (tmp_path / "entry").glob("*/events.csv")
    (b,) = (tmp_path / "main").glob("*/events.csv")
    assert a.read_bytes() == b.read_bytes()


def test_a_test_process_is_never_frozen_by_main(tmp_path: Path) -> None:
    """``main`` (what tests call) leaves the collector alone: only the console script's own
    process may freeze it."""
    import gc

    before = gc.get_freeze_count()
    assert (
        main(["simulate", "--course", "practice", "--pilot", "auto"] + ["--out", str(tmp_path)])
        == 0
    )
    assert gc.get_freeze_count() == before
