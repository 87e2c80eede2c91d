"""The real pyopenxr loader without a runtime: a clear HeadsetUnavailable, never a traceback.

The pyopenxr wheel bundles the OpenXR loader but no runtime. ``XR_RUNTIME_JSON`` points the
loader at a runtime manifest that does not exist, so the path is the same on a machine that does
have a runtime installed.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

import pytest

from devices.common.base import DeviceUnavailable
from devices.headset.openxr import (
    HeadsetSession,
    HeadsetUnavailable,
    PyOpenXrAdapter,
    call_bounded,
    open_headset,
    runtime_hint,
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
    # the loader fails at the first call, the extension enumeration that picks the GL binding
    assert msg.startswith("no OpenXR runtime (xrEnumerateInstanceExtensionProperties: ")
    assert "unable to find or load a runtime" in msg
    assert "desktop mirror" in msg
    assert runtime_hint() in msg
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
    assert status.endswith(runtime_hint())
    assert "\n" not in status


def test_hints_name_the_lab_runtimes() -> None:
    windows, linux = runtime_hint("win32"), runtime_hint("linux")
    assert "Meta Quest Link" in windows and "active OpenXR runtime" in windows
    for name in ("WiVRn", "ALVR", "SteamVR", "Monado", "active_runtime.json", "XR_RUNTIME_JSON"):
        assert name in linux
    assert "Quest Link" not in linux


def _release_probe(release: threading.Event) -> None:
    release.set()
    for t in threading.enumerate():
        if t.name == "openxr-runtime-probe":
            t.join(5)


def test_runtime_status_does_not_hang_with_a_runtime_that_hangs() -> None:
    """A probe stuck in the runtime (xrCreateInstance of a half-started runtime) costs the
    time limit, and the line says what happened."""
    release, entered = threading.Event(), threading.Event()

    def hangs(report: object) -> None:
        entered.set()
        release.wait(10)

    try:
        status = runtime_status(0.05, probe=hangs)
        assert entered.is_set()
        assert status.startswith("OpenXR runtime not answering (no reply within 0.05 s)")
        assert runtime_hint() in status
    finally:
        _release_probe(release)


def test_runtime_status_answers_before_a_hanging_xr_destroy_instance() -> None:
    """SteamVR on Linux can hang in xrDestroyInstance: the line is reported before it."""
    release = threading.Event()

    def reports_then_hangs(report: Callable[[str], None]) -> None:
        report("runtime: SteamVR/OpenXR 2.5.1; headset: Quest 3S")
        release.wait(10)  # "xrDestroyInstance"

    try:
        status = runtime_status(0.1, probe=reports_then_hangs)
        assert status == "runtime: SteamVR/OpenXR 2.5.1; headset: Quest 3S"
    finally:
        _release_probe(release)


def test_runtime_status_waits_for_the_probe_teardown_within_its_limit() -> None:
    """A teardown that returns is awaited: the caller never creates its instance while the
    probe's is still being destroyed."""
    events: list[str] = []

    def reports_then_tears_down(report: Callable[[str], None]) -> None:
        report("runtime: Monado 21.0.0; headset: Simulated HMD")
        threading.Event().wait(0.05)
        events.append("destroyed")

    assert runtime_status(5.0, probe=reports_then_tears_down).startswith("runtime: Monado")
    assert events == ["destroyed"]


def test_runtime_status_turns_a_failing_probe_into_a_line() -> None:
    def fails(report: Callable[[str], None]) -> None:
        raise OSError("libopenxr_loader.so: cannot open shared object file")

    status = runtime_status(5.0, probe=fails)
    assert status == (
        "OpenXR runtime probe failed (OSError: libopenxr_loader.so: cannot open shared object file)"
    )
    assert runtime_status(5.0, probe=lambda report: None) == (
        "OpenXR runtime probe ended without an answer"
    )


def test_call_bounded() -> None:
    release = threading.Event()
    try:
        assert call_bounded(lambda: release.wait(10) and None, 0.05, "stuck") is False
    finally:
        release.set()
        for t in threading.enumerate():
            if t.name == "openxr-stuck":
                t.join(5)
    assert call_bounded(lambda: None, 5.0, "quick") is True
    # an exception is logged, not raised: teardown goes on
    assert call_bounded(lambda: 1 / 0 and None, 5.0, "failing") is True


def test_loader_chatter_is_silenced_on_stderr(
    capfd: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("XR_LOADER_DEBUG", raising=False)
    runtime_status()
    assert "OpenXR-Loader" not in capfd.readouterr().err
