"""The pre-session device check judges rate, age and values by the same rules for every rig."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from devices import check
from devices.check import CheckReport, XrProber, run_check, sanity_problem
from devices.common.base import ControllerSample, ImuSample, TransmitterSample
from devices.common.history import SampleHistory
from devices.common.status import DeviceStatus
from devices.rig import DeviceConfig, DeviceRig


class FakeRig:
    """A rig's public face with crafted histories (a rate, an age, bad values)."""

    stale_after_s = 0.08

    def __init__(self, mode: str = "hardware") -> None:
        self.config = DeviceConfig(mode=mode) if mode != "hardware" else _Hw()
        self.now = 100.0
        self.histories: dict[str, SampleHistory] = {}
        self.statuses: list[DeviceStatus] = []

    def clock(self) -> float:
        return self.now

    @property
    def keys(self) -> list[str]:
        return [s.key for s in self.statuses]

    def history(self, key: str) -> SampleHistory:
        return self.histories[key]

    def status(self) -> list[DeviceStatus]:
        return self.statuses

    def add(self, key: str, samples: list, *, simulated: bool = False, nominal: float = 100.0):
        h: SampleHistory = SampleHistory(seconds=60.0)
        for s in samples:
            h.append(s)
        self.histories[key] = h
        age = self.now - samples[-1].t if samples else float("inf")
        self.statuses.append(
            DeviceStatus(key, key.upper(), simulated, 0.0, age, False, nominal_hz=nominal)
        )


class _Hw:
    mode = "hardware"


def _imu(t: float, q=(1.0, 0.0, 0.0, 0.0)) -> ImuSample:
    return ImuSample(t=t, sensor_time_s=t, quat_wxyz=q)


def _judge(rig: FakeRig, t0: float) -> CheckReport:
    now = rig.now
    rig.now = t0

    def sleep(_s: float) -> None:
        rig.now = now

    return run_check(rig, 3.0, sleep=sleep, probe=None)  # type: ignore[arg-type]


def _row(report: CheckReport, device: str, item: str):
    return next(i for i in report.items if i.device == device and i.item == item)


def test_a_healthy_hardware_imu_passes_every_row() -> None:
    rig = FakeRig()
    rig.add("imu", [_imu(97.0 + k / 100) for k in range(300)])
    report = _judge(rig, 97.0)
    assert report.passed, report.table_text()
    assert _row(report, "IMU", "rate").value == "100.0 Hz"
    assert _row(report, "IMU", "found").ok is True


def test_slow_stale_and_bad_samples_fail_with_what_is_wrong() -> None:
    rig = FakeRig()
    rig.add("imu", [_imu(97.0 + k / 40, q=(0.5, 0.0, 0.0, 0.0)) for k in range(100)])
    rig.add(
        "transmitter", [TransmitterSample(97.0 + k / 100, (0.0,) * 7 + (1.5,)) for k in range(200)]
    )
    report = _judge(rig, 97.0)
    assert not report.passed
    assert _row(report, "IMU", "rate").ok is False  # 40 Hz against >= 90
    assert _row(report, "IMU", "sample age").ok is False  # the newest is 0.5 s old
    assert "norm 0.500" in _row(report, "IMU", "values").value
    assert "axis 7 is 1.5" in _row(report, "TRANSMITTER", "values").value
    assert "FAILED" in report.table_text()


def test_a_twin_in_a_hardware_session_fails_as_missing_but_is_information_when_simulated() -> None:
    rig = FakeRig()
    rig.add("imu", [_imu(97.0 + k / 100) for k in range(300)], simulated=True)
    row = _row(_judge(rig, 97.0), "IMU", "found")
    assert row.ok is False and "MISSING" in row.value
    sim = FakeRig(mode="simulated")
    sim.add("imu", [_imu(97.0 + k / 100) for k in range(300)], simulated=True)
    assert _row(_judge(sim, 97.0), "IMU", "found").ok is None


def test_a_device_without_samples_fails_its_values() -> None:
    rig = FakeRig()
    rig.add("imu", [])
    report = _judge(rig, 97.0)
    assert _row(report, "IMU", "values").value == "no samples"
    assert _row(report, "IMU", "sample age").value == "none"


def test_sanity_rules() -> None:
    assert sanity_problem(_imu(0.0)) is None
    assert "no quaternion" in (sanity_problem(ImuSample(0.0, 0.0)) or "")
    assert "not finite" in (sanity_problem(_imu(0.0, q=(float("nan"), 0, 0, 0))) or "")
    lost = ControllerSample(0.0, (0, 0, 1), (0, 0, 1), left_valid=False)
    assert sanity_problem(lost) == "left controller not tracked"


def test_a_hanging_runtime_is_reported_within_the_time_limit(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import devices.headset.openxr as openxr

    release = threading.Event()
    monkeypatch.setattr(openxr, "runtime_status", lambda: release.wait(30) and "no runtime")
    t = time.monotonic()
    prober = XrProber(timeout_s=0.3)
    probe = prober.result()
    assert time.monotonic() - t < 5.0
    assert "did not answer" in probe.status and not probe.present
    assert check._xr_items(probe, hardware=True)[0].ok is False
    release.set()  # the runtime answers at last; the worker ends
    prober._worker.join(5.0)


def test_the_probe_lists_the_runtimes_extensions(monkeypatch: pytest.MonkeyPatch) -> None:
    import devices.headset.openxr as openxr

    monkeypatch.setattr(openxr, "runtime_status", lambda: "runtime: Fake 1.0; headset: Fake")
    monkeypatch.setattr(openxr, "instance_extensions", lambda: ("XR_KHR_opengl_enable",))
    probe = XrProber(timeout_s=5.0).result()
    assert probe.present and probe.extensions == ("XR_KHR_opengl_enable",)


def test_runtime_extensions_rows() -> None:
    probe = check.XrProbe(
        "runtime: Monado 21.0.0; headset: Simulated HMD", ("XR_MNDX_egl_enable",), True
    )
    rows = {i.item: i for i in check._xr_items(probe, hardware=True)}
    assert rows["runtime"].ok is True and rows["graphics binding"].ok is True
    assert rows["graphics binding"].value == "XR_MNDX_egl_enable"


def test_a_simulated_rig_passes_over_a_short_window() -> None:
    # Free-running on the twins' virtual clock: the rates are judged on the clock the samples
    # carry, so a loaded machine cannot make the twins look slow (this is no timing test).
    config = DeviceConfig(mode="synthetic", free_running=True, time_scale=5.0)
    with DeviceRig(config) as rig:
        rig.start()
        report = run_check(rig, 0.6, probe=None)
    assert report.passed, report.table_text()
    assert {i.device for i in report.items} >= {"IMU (synthetic)", "Transmitter (synthetic)"}
    assert json.loads(json.dumps(report.to_dict()))["passed"] is True


def test_cli_check_prints_json_saves_and_exits_by_verdict(tmp_path: Path) -> None:
    out = tmp_path / "check.json"
    cmd = [sys.executable, "-m", "app.cli", "devices", "check", "--mode", "simulated"]
    cmd += ["--seconds", "0.6", "--no-headset", "--json", "--save", str(out)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    data = json.loads(res.stdout)
    # The twins run in real time here: on a loaded machine a rate row may fail, so the test
    # checks that the exit status follows the verdict, not the verdict itself.
    assert res.returncode == (0 if data["passed"] else 1), res.stderr
    assert {i["item"] for i in data["items"]} == {"found", "rate", "sample age", "values"}
    assert json.loads(out.read_text()) == data and data["mode"] == "simulated"
    hw = [sys.executable, "-m", "app.cli", "devices", "check", "--seconds", "0.6", "--no-headset"]
    res = subprocess.run(hw, capture_output=True, text=True, timeout=120)
    assert res.returncode == 1 and "MISSING" in res.stdout and "FAILED" in res.stdout
