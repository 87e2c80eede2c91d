"""The architecture's promises that the import linter cannot check: what an import costs."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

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
    "module", ["core.kinds", "core.config", "core.fsio", "devices.mapping", "devices.calibration"]
)
def test_importing_does_not_load_the_simulation_or_qt(module: str) -> None:
    loaded = _loaded_after(module)
    assert not any(loaded.values()), (
        f"importing {module} loads {[m for m, v in loaded.items() if v]}"
    )
