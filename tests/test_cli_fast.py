"""The CLI imports a command's module only when that command runs (issue 10, part 5).

What is imported is checked in a fresh interpreter (this one has numpy and more loaded already);
how long it takes is a benchmark (``benchmarks/bench_cli.py``), never a test.
"""

from __future__ import annotations

import json
import subprocess
import sys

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
