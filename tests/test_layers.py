"""The layering rules of docs/design.md section 2: import-linter's contracts (one ``layers``
contract with the order core < sim < devices < study < widgets < app, one inside each of study
and devices, no import cycles inside any package, Qt only above study, nothing heavy in core),
and what the linter cannot check: what an import costs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_import_contracts_hold() -> None:
    exe = Path(sys.executable).with_name("lint-imports")
    result = subprocess.run(
        [str(exe), "--no-cache"], cwd=ROOT, capture_output=True, text=True, check=False
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "broken" not in result.stdout.lower().replace("0 broken", "")
    out = " ".join(result.stdout.split())  # the report wraps long contract names
    assert "Layers: app > widgets > study > devices > sim > core KEPT" in out
    assert (
        "study: labsettings > synthetic > analysis | export | running > recording | records KEPT"
        in out
    )
    assert (
        "devices: check > rig > runinput > twins > body > imu | transmitter | headset > model > common KEPT"
        in out
    )
    assert "No import cycles between the modules or sub-packages of any package KEPT" in out


HEAVY = ("numba", "pybullet", "PySide6", "pandas")


def _loaded_after(module: str) -> dict[str, bool]:
    code = (
        "import json, sys\n"
        f"import {module}\n"
        f"print(json.dumps({{m: m in sys.modules for m in {list(HEAVY)!r}}}))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize(
    "module",
    ["core.kinds", "core.config", "core.fsio", "devices.body.mapping", "devices.body.calibration"],
)
def test_importing_does_not_load_the_simulation_or_qt(module: str) -> None:
    loaded = _loaded_after(module)
    assert not any(loaded.values()), (
        f"importing {module} loads {[m for m, v in loaded.items() if v]}"
    )
