"""The console's Qt-free parts: device configuration, the device rig with its simulated twins,
the sample history, and the run job (abort, repeat, records)."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from tests_gui_helpers import wait_for

from core.errors import ConfigError
from devices.body.calibration import POSES, Calibration, CalibrationError
from devices.common.base import DeviceUnavailable, HeadSample
from devices.common.history import SampleHistory
from devices.imu.config import ImuConfig
from devices.rig import DeviceConfig, DeviceRig
from devices.twins.pilots import PosePilot
from sim.course import load_course
from sim.logger import read_meta
from study.records.consent import latest_consent_file, load_consent
from study.records.participants import RecordError
from study.records.protocol import RECORDED_RUN
from study.running.runjob import RunJob, participant_ranges


def test_device_config_is_validated_naming_the_field() -> None:
    with pytest.raises(ConfigError, match=r"devices\.mode"):
        DeviceConfig(mode="wizard")
    with pytest.raises(ConfigError, match=r"^imu\.forward_axis"):
        DeviceConfig(imu=ImuConfig(forward_axis="+w"))
    with pytest.raises(ConfigError, match=r"^devices\.imu\.forward_axis"):
        DeviceConfig.from_dict({"imu": {"forward_axis": "+w"}})
    with pytest.raises(ConfigError, match=r"devices\.free_running"):
        DeviceConfig(mode="simulated", free_running=True)
    with pytest.raises(ConfigError, match=r"devices\.time_scale"):
        DeviceConfig(mode="synthetic", time_scale=3.0)
    with pytest.raises(ConfigError, match=r"^devices\.imu\.stream_hz: must be one of 5, 10"):
        DeviceConfig.from_dict({"imu": {"stream_hz": 1000}})
    with pytest.raises(ConfigError, match=r"^devices\.imu\.port: .* is not a serial port name"):
        DeviceConfig.from_dict({"imu": {"port": "rfcomm0"}})
    with pytest.raises(ConfigError, match=r"devices\.bogus"):
        DeviceConfig.from_dict({"bogus": 1})
    cfg = DeviceConfig(mode="synthetic", free_running=True, time_scale=4.0)
    assert DeviceConfig.from_dict(cfg.to_dict()) == cfg
    cfg = DeviceConfig(mode="hardware", imu=ImuConfig(port="COM5", sensor_id=7, stream_hz=200))
    assert DeviceConfig.from_dict(cfg.to_dict()) == cfg


def test_sample_history_keeps_a_window_and_measures_the_rate() -> None:
    h = SampleHistory(seconds=2.0)
    for k in range(500):
        h.append(HeadSample(t=k * 0.01, yaw_deg=float(k)))
    samples = h.samples()
    assert samples[0].t >= samples[-1].t - 2.0 and samples[-1].t == pytest.approx(4.99)
    w = h.window(1.0)
    assert w[0].t == pytest.approx(3.99) and w[-1] is samples[-1]
    assert h.rate_hz(now=4.99) == pytest.approx(100.0, abs=1.0)
    assert h.rate_hz(now=10.0) == 0.0


def test_the_simulated_person_takes_each_calibration_pose() -> None:
    rig = DeviceRig(DeviceConfig(mode="synthetic", free_running=True, time_scale=20.0))
    true = rig.person_ranges
    assert true is not None
    cal = Calibration()
    keys = {"torso": "imu", "head": "head", "separation": "hands", "height": "hands"}
    with rig:
        for pose, _cmd in PosePilot.COMMANDS.items():
            rig.assume_pose(pose)
            signal = next(p.signal for p in POSES if p.id == pose)
            t_start = rig.clock()

            def steady(pose=pose, signal=signal, t_start=t_start) -> bool:
                window = rig.history(keys[signal]).window(1.0)
                if not window or window[0].t < t_start + 0.5:  # after the move
                    return False
                try:
                    cal.capture(pose, window)
                except CalibrationError:
                    return False
                return True

            wait_for(steady, 20, f"a steady {pose}")
    measured = cal.validate()
    # The calibration measures the simulated person's true ranges (noise: a degree or so).
    assert measured.theta_plus == pytest.approx(true.theta_plus, abs=2.0)
    assert measured.theta_minus == pytest.approx(true.theta_minus, abs=2.0)
    assert measured.phi_minus == pytest.approx(true.phi_minus, abs=2.0)
    assert measured.phi_plus == pytest.approx(true.phi_plus, abs=2.0)
    assert measured.psi_left == pytest.approx(true.psi_left, abs=3.0)
    assert measured.psi_right == pytest.approx(true.psi_right, abs=3.0)
    assert measured.s_min == pytest.approx(true.s_min, abs=0.02)
    assert measured.s_max == pytest.approx(true.s_max, abs=0.02)
    assert measured.h_max == pytest.approx(true.h_max, abs=0.02)
    assert measured.h_min == pytest.approx(true.h_min, abs=0.05)  # leaning couples into h


def test_a_device_that_stops_delivering_goes_stale() -> None:
    rig = DeviceRig(DeviceConfig(mode="synthetic", free_running=True, time_scale=10.0))
    with rig:
        wait_for(lambda: all(not s.stale for s in rig.status()), 10, "fresh devices")
        st = {s.key: s for s in rig.status()}
        assert set(st) == {"imu", "head", "hands", "transmitter"}
        assert all(s.simulated and math.isfinite(s.age_s) for s in st.values())
    # The device thread has stopped: time goes on (the virtual clock), nothing arrives.
    rig.clock.advance(0.5)  # type: ignore[attr-defined]
    st = {s.key: s for s in rig.status()}
    # (clock + 0.5) - t can come out one ulp below 0.5 when a sample is stamped at the clock.
    assert all(s.stale and s.age_s >= 0.5 - 1e-9 for s in st.values()), st


def test_hardware_mode_falls_back_to_simulated_twins_with_notes() -> None:
    def no_headset(course: object) -> object:
        raise DeviceUnavailable("no OpenXR runtime (test)")

    rig = DeviceRig(
        DeviceConfig(mode="hardware", imu=ImuConfig(port="/dev/does-not-exist")),
        headset_factory=no_headset,
    )
    try:
        labels = {s.key: s.label for s in rig.status()}
        assert labels["imu"] == "IMU (simulated)" and labels["head"] == "Headset (simulated)"
        assert labels["transmitter"] in ("Transmitter (keyboard)", "Transmitter (Taranis)")
        text = " ".join(rig.notes)
        assert "headset unavailable" in text and "no OpenXR runtime (test)" in text
        assert rig.body_simulated and rig.uses_keyboard
    finally:
        rig.close()


def test_an_aborted_run_keeps_its_log_and_the_step_is_repeated(prepared) -> None:
    p = prepared(lambda step: step.kind == RECORDED_RUN)
    p = p.results.open(p.id)  # prepared() released the writer lock; this test writes itself
    step = p.next_step()
    with DeviceRig(DeviceConfig(mode="synthetic", free_running=True, time_scale=10.0)) as rig:
        job = RunJob(p, rig)
        assert rig.in_run
        worker = threading.Thread(target=job.run)
        worker.start()
        wait_for(lambda: (s := job.snapshot()) is not None and s.t > 2.0, 30, "two seconds")
        # In a fast run only the run's twin is stepped; the others show as paused, not stale.
        st = {s.key: s for s in rig.status()}
        assert not st["transmitter"].paused
        assert all(st[k].paused and not st[k].stale for k in ("imu", "head", "hands"))
        job.request_stop("tracking lost: headset fell off")
        worker.join(30)
        assert not worker.is_alive() and not rig.in_run
        assert job.result is not None and job.result.outcome == "aborted"
        assert job.finish() is False
        meta = read_meta(job.run_dir)
        assert meta["outcome"] == "aborted"
        assert meta["abort_reason"] == "tracking lost: headset fell off"
        assert meta["summary"]["duration_s"] > 2.0
        assert p.next_step().id == step.id
        again = RunJob(p, rig)
        assert again.run_id != job.run_id and again.seed != job.seed
        again.run()
        assert again.finish() is True
    assert p.step_record(step.id).run_id == again.run_id
    attempts = [(a.status, a.outcome) for a in p.attempts_of(step.id)]
    assert attempts == [("started", None), ("invalid", "aborted"), ("started", None)]
    progress = again.snapshot().progress
    assert progress.gates_passed == progress.gates_total == 7
    assert progress.stars_collected == int(progress.collected.sum()) > 0


def test_the_body_block_needs_the_calibration(prepared) -> None:
    p = prepared(lambda step: step.kind == "calibration", seed=1)  # body first
    p = p.results.open(p.id)  # prepared() released the writer lock; this test writes itself
    assert p.condition_order[0] == "body"
    with pytest.raises(RecordError, match="no completed calibration"):
        participant_ranges(p)
    rig = DeviceRig(DeviceConfig(mode="synthetic", free_running=True, time_scale=10.0))
    with pytest.raises(ConfigError, match="calibration"):
        rig.run_input("body", load_course("practice"))
    assert not rig.in_run


def test_consent_files_are_versioned_by_name(tmp_path) -> None:
    (tmp_path / "consent_v1.md").write_text("first text", encoding="utf-8")
    (tmp_path / "consent_v12.md").write_text("twelfth text", encoding="utf-8")
    (tmp_path / "consent_vX.md").write_text("ignored", encoding="utf-8")
    assert latest_consent_file(tmp_path).name == "consent_v12.md"
    c = load_consent(tmp_path / "consent_v1.md")
    assert c.version == "consent_v1" and len(c.sha256) == 64
    (tmp_path / "empty.md").write_text("  \n", encoding="utf-8")
    with pytest.raises(ConfigError, match="empty"):
        load_consent(tmp_path / "empty.md")
    shipped = load_consent()
    assert shipped.version.startswith("consent_v") and "consent" in shipped.text.lower()


def test_pose_commands_cover_the_thirteen_poses() -> None:
    from devices.body.calibration import POSE_IDS

    assert set(PosePilot.COMMANDS) == set(POSE_IDS)
    pilot = PosePilot()
    assert np.allclose(pilot.command(None), [0, 0, 0, 0, 3.0])
    pilot.pose = "head_right"
    assert pilot.command(None)[3] > 0  # a right head turn is a positive yaw-rate command


class _FakeHeadset:
    """A headset session's surface as the rig uses it: two tracking publishers and stop()."""

    def __init__(self, course: object) -> None:
        from devices.common.base import ControllerSample

        self.course = course
        self.stopped = False
        now = time.monotonic()
        self.head = _Latest(HeadSample(now, 90.0))
        self.controllers = _Latest(ControllerSample(now, (0.3, 0.2, 1.0), (0.3, -0.2, 1.0)))

    def stop(self) -> None:
        self.stopped = True


class _Latest:
    def __init__(self, sample: object) -> None:
        self.sample = sample

    def latest(self) -> object:
        return self.sample


def test_hardware_headset_follows_the_course_of_each_run(tmp_path) -> None:
    opened: list[_FakeHeadset] = []

    def factory(course: object) -> _FakeHeadset:
        opened.append(_FakeHeadset(course))
        return opened[-1]

    imu = ImuConfig(port="/dev/swarm-study-no-such-port")
    rig = DeviceRig(DeviceConfig(mode="hardware", imu=imu), headset_factory=factory)
    try:
        assert [h.course.id for h in opened] == ["practice"]
        labels = {s.key: s.label for s in rig.status()}
        assert labels["imu"] == "IMU (LPMS-B2)" and labels["head"] == "Headset (OpenXR)"
        assert not rig.body_simulated
        rig.prepare_course(load_course("practice"))  # the same course: nothing reopened
        assert len(opened) == 1
        rig.prepare_course(load_course("course2"))
        assert [h.course.id for h in opened] == ["practice", "course2"] and opened[0].stopped
        assert rig.source("head") is opened[1].head
        assert rig.source("hands") is opened[1].controllers
        # The IMU port does not exist: the IMU is configured but stale.
        st = {s.key: s for s in rig.status()}
        assert st["imu"].stale and not st["imu"].simulated
    finally:
        rig.close()
    assert opened[-1].stopped
