"""Opt-in tests against real devices and runtimes (``make test-hardware``).

Every test here is marked ``hardware``: the root conftest skips it unless pytest runs with
``--hardware``. The OpenXR test also needs ``XR_RUNTIME_JSON`` to name an existing runtime
manifest (Monado on a development machine, the Oculus or SteamVR manifest on the lab PC; see
docs/openxr-runtime.md), and runs with the Khronos core validation layer, whose log it reads
back. Each skip says what is missing.

What the tests measured is printed after the run (``pytest_terminal_summary``), so the figures
reach the console without a print in a test.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import pytest

VALIDATION_LAYER = "XR_APILAYER_LUNARG_core_validation"
NO_VALIDATION_ENV = "SWARM_STUDY_XR_NO_VALIDATION"  # "1": run without the layer
REPORT_KEY = pytest.StashKey[list[str]]()


@pytest.fixture
def hardware_report(request: pytest.FixtureRequest) -> Callable[[str], None]:
    """Add a line to the "hardware measurements" summary printed at the end of the run."""
    return request.config.stash.setdefault(REPORT_KEY, []).append


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    lines = terminalreporter.config.stash.get(REPORT_KEY, [])
    if lines:
        terminalreporter.section("hardware measurements")
        for line in lines:
            terminalreporter.write_line(line)


@pytest.fixture
def xr_runtime_manifest() -> Path:
    """The runtime manifest XR_RUNTIME_JSON names; skips when it is unset or missing."""
    value = os.environ.get("XR_RUNTIME_JSON", "")
    if not value:
        pytest.skip(
            "XR_RUNTIME_JSON is not set: point it at an OpenXR runtime manifest "
            "(docs/openxr-runtime.md: Monado here, Quest Link or SteamVR on the lab PC)"
        )
    path = Path(value)
    if not path.is_file():
        pytest.skip(f"XR_RUNTIME_JSON names {path}, which does not exist")
    return path


@pytest.fixture
def xr_validation_log(
    xr_runtime_manifest: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> Path | None:
    """Turn the core validation layer on, writing its text log to a file; the path, or None
    when ``SWARM_STUDY_XR_NO_VALIDATION=1`` runs without it. Skips when the layer is not
    installed (Debian: openxr-layer-corevalidation; Windows: the OpenXR SDK's layer with
    XR_API_LAYER_PATH set to its folder)."""
    if os.environ.get(NO_VALIDATION_ENV) == "1":
        return None
    import xr

    layers = {p.layer_name.decode() for p in xr.enumerate_api_layer_properties()}
    if VALIDATION_LAYER not in layers:
        pytest.skip(
            f"the OpenXR validation layer {VALIDATION_LAYER} is not installed (found: "
            f"{', '.join(sorted(layers)) or 'none'}); install it, or set {NO_VALIDATION_ENV}=1"
        )
    enabled = [n for n in os.environ.get("XR_ENABLE_API_LAYERS", "").split(os.pathsep) if n]
    if VALIDATION_LAYER not in enabled:
        enabled.append(VALIDATION_LAYER)
    log = tmp_path / "xr-core-validation.txt"
    monkeypatch.setenv("XR_ENABLE_API_LAYERS", os.pathsep.join(enabled))
    monkeypatch.setenv("XR_CORE_VALIDATION_EXPORT_TYPE", "text")
    monkeypatch.setenv("XR_CORE_VALIDATION_FILE_NAME", str(log))
    return log
