"""Opt-in tests against real devices and runtimes (``make test-hardware``).

Every test here is marked ``hardware``: the root conftest skips it unless pytest runs with
``--hardware``. Asked to test the hardware, a test fails (it does not skip) when what it needs
is missing, and says what: the OpenXR test needs ``XR_RUNTIME_JSON`` to name an existing runtime
manifest (Monado on a development machine, the Oculus or SteamVR manifest on the lab PC; see
docs/openxr-runtime.md), and the Khronos core validation layer, whose log it reads back
(``SWARM_STUDY_XR_NO_VALIDATION=1`` runs without it, on purpose). A run that tested nothing
must not pass.

Whether the runtime provides tracked controllers (the study needs both):
``SWARM_STUDY_XR_CONTROLLERS=1`` or ``=0`` says so; without it they are expected, except from
Monado when its configuration (``$XDG_CONFIG_HOME/monado/config_v0.json``) does not make the
``remote`` driver active (its simulated HMD has no controllers).

What the tests measured is printed after the run (``pytest_terminal_summary``), so the figures
reach the console without a print in a test.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

import pytest

VALIDATION_LAYER = "XR_APILAYER_LUNARG_core_validation"
NO_VALIDATION_ENV = "SWARM_STUDY_XR_NO_VALIDATION"  # "1": run without the layer
CONTROLLERS_ENV = "SWARM_STUDY_XR_CONTROLLERS"  # "1" / "0": the runtime has (no) controllers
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
    """The runtime manifest XR_RUNTIME_JSON names; fails when it is unset or missing."""
    value = os.environ.get("XR_RUNTIME_JSON", "")
    if not value:
        pytest.fail(
            "XR_RUNTIME_JSON is not set, so there is no OpenXR runtime to test: point it at a "
            "runtime manifest (docs/openxr-runtime.md: Monado here, Quest Link or SteamVR on "
            "the lab PC)",
            pytrace=False,
        )
    path = Path(value)
    if not path.is_file():
        pytest.fail(f"XR_RUNTIME_JSON names {path}, which does not exist", pytrace=False)
    return path


def monado_remote_active(environ: dict[str, str] | None = None) -> bool:
    """Whether Monado's configuration makes its ``remote`` driver (head and two controllers)
    the active one."""
    environ = dict(os.environ) if environ is None else environ
    base = environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    path = Path(base) / "monado" / "config_v0.json"
    try:
        config = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(config, dict) and config.get("active") == "remote"


@pytest.fixture
def xr_controllers_expected(xr_runtime_manifest: Path) -> bool:
    """Whether the runtime must report both controllers tracked (see the module docstring)."""
    value = os.environ.get(CONTROLLERS_ENV)
    if value is not None:
        if value not in ("0", "1"):
            pytest.fail(f"{CONTROLLERS_ENV} must be 0 or 1, not {value!r}", pytrace=False)
        return value == "1"
    if "monado" in xr_runtime_manifest.name.lower():
        return monado_remote_active()
    return True


@pytest.fixture
def xr_validation_log(
    xr_runtime_manifest: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> Path | None:
    """Turn the core validation layer on, writing its text log to a file; the path, or None
    when ``SWARM_STUDY_XR_NO_VALIDATION=1`` runs without it. Fails when the layer is not
    installed (Debian: openxr-layer-corevalidation; Windows: the OpenXR SDK's layer with
    XR_API_LAYER_PATH set to its folder)."""
    if os.environ.get(NO_VALIDATION_ENV) == "1":
        return None
    import xr

    layers = {p.layer_name.decode() for p in xr.enumerate_api_layer_properties()}
    if VALIDATION_LAYER not in layers:
        pytest.fail(
            f"the OpenXR validation layer {VALIDATION_LAYER} is not installed (found: "
            f"{', '.join(sorted(layers)) or 'none'}); install it, or set {NO_VALIDATION_ENV}=1 "
            "to test without it",
            pytrace=False,
        )
    enabled = [n for n in os.environ.get("XR_ENABLE_API_LAYERS", "").split(os.pathsep) if n]
    if VALIDATION_LAYER not in enabled:
        enabled.append(VALIDATION_LAYER)
    log = tmp_path / "xr-core-validation.txt"
    monkeypatch.setenv("XR_ENABLE_API_LAYERS", os.pathsep.join(enabled))
    monkeypatch.setenv("XR_CORE_VALIDATION_EXPORT_TYPE", "text")
    monkeypatch.setenv("XR_CORE_VALIDATION_FILE_NAME", str(log))
    return log
