"""The real pyopenxr loader without a runtime: a clear HeadsetUnavailable, never a traceback.

The pyopenxr wheel bundles the OpenXR loader but no runtime. ``XR_RUNTIME_JSON`` points the
loader at a runtime manifest that does not exist, so the path is the same on a machine that does
have a runtime installed.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from devices.base import DeviceUnavailable
from devices.openxr import (
    HeadsetSession,
    HeadsetUnavailable,
    PyOpenXrAdapter,
    open_headset,
    runtime_status,
)
from sim.course import load_course


@pytest.fixture(autouse=True)
def no_runtime(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("XR_RUNTIME_JSON", str(tmp_path / "no-such-runtime.json"))


def test_real_loader_is_the_bundled_one() -> None:
    import xr

    lib = Path(xr.__file__).parent / "library"
    assert any(lib.rglob("libopenxr_loader*")) or any(lib.rglob("openxr_loader*"))


def test_adapter_open_raises_headset_unavailable_with_a_clear_message() -> None:
    adapter = PyOpenXrAdapter()
    with pytest.raises(HeadsetUnavailable) as err:
        adapter.open("swarm-study-test")
    assert isinstance(err.value, DeviceUnavailable)
    msg = str(err.value)
    assert msg.startswith("no OpenXR runtime (xrCreateInstance: ")
    assert "unable to find or load a runtime" in msg
    assert "desktop mirror" in msg
    assert adapter.instance is None
    adapter.close()  # nothing was created; closing twice is harmless
    adapter.close()


def test_session_start_without_runtime_raises_and_starts_no_thread() -> None:
    session = HeadsetSession(PyOpenXrAdapter(), lambda: None, lambda: None)
    with pytest.raises(HeadsetUnavailable, match="no OpenXR runtime"):
        session.start()
    assert not session.alive
    session.stop()


def test_open_headset_without_runtime() -> None:
    with pytest.raises(HeadsetUnavailable, match="no OpenXR runtime"):
        open_headset(load_course("practice"), lambda: None)


def test_runtime_status_names_the_failing_call() -> None:
    status = runtime_status()
    assert status.startswith("no OpenXR runtime (xrCreateInstance: ")
    assert "\n" not in status


def test_loader_chatter_is_silenced_on_stderr(
    capfd: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("XR_LOADER_DEBUG", raising=False)
    runtime_status()
    assert "OpenXR-Loader" not in capfd.readouterr().err
