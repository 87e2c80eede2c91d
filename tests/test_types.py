"""The layers named in pyproject.toml's ``[tool.mypy] files`` type-check clean (mypy).

The same check ``make lint`` runs; here so that CI, which runs ``make test``, fails on a type
error in core, sim, devices, study, widgets or app the way it fails on a broken layer contract.
"""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_the_checked_layers_type_check(tmp_path: Path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "mypy", "--cache-dir", str(tmp_path / "mypy-cache")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
        timeout=600,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Success: no issues found" in result.stdout, result.stdout


def test_mypy_covers_every_layer_below_app() -> None:
    mypy = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["mypy"]
    assert {"core", "sim", "devices", "study", "widgets"} <= set(mypy["files"])
