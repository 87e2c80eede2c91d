"""Calibration: the 13 poses in the paper's order, steady capture, derived ranges, validation
naming the pose, Table I spans, and the JSON round trip."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from core.errors import ConfigError
from devices.body.calibration import (
    POSE_IDS,
    POSES,
    TABLE_I,
    Calibration,
    CalibrationError,
    CalibrationRanges,
    CaptureSettings,
    capture_pose,
)
from devices.common.base import ControllerSample, HeadSample, ImuSample
from devices.model.orientation import TorsoInclination, wxyz
from devices.twins.simulated import synthetic_calibration, synthetic_ranges

NEUTRAL = (0.5, 0.5, -0.5, 0.5)


def test_thirteen_poses_in_the_papers_order() -> None:
    assert POSE_IDS == (
        "torso_neutral",
        "torso_forward",
        "torso_backward",
        "torso_left",
        "torso_right",
        "head_neutral",
        "head_left",
        "head_right",
        "separation_min",
        "separation_max",
        "height_min",
        "height_neutral",
        "height_max",
    )
    assert [p.signal for p in POSES].count("torso") == 5
    assert all(p.instruction for p in POSES)


def imu_window(theta: float, phi: float, wobble_deg: float = 0.0, n: int = 50) -> list[ImuSample]:
    incl = TorsoInclination(NEUTRAL)
    return [
        ImuSample(
            i / 45, i / 45, quat_wxyz=wxyz(incl.orientation(theta + wobble_deg * math.sin(i), phi))
        )
        for i in range(n)
    ]


def test_a_steady_torso_capture_is_accepted_and_summarised() -> None:
    cap = capture_pose("torso_forward", imu_window(30.0, 0.0, wobble_deg=0.5))
    assert cap.n == 50 and cap.spread < 1.0 and len(cap.value) == 4  # type: ignore[arg-type]
    assert TorsoInclination(NEUTRAL)(cap.value)[0] == pytest.approx(30.0, abs=0.1)  # type: ignore[arg-type]


def test_an_unsteady_capture_is_rejected_naming_the_pose() -> None:
    with pytest.raises(CalibrationError, match="not steady") as err:
        capture_pose("torso_left", imu_window(0.0, -20.0, wobble_deg=4.0))
    assert err.value.pose == "torso_left"


def test_too_short_windows_are_rejected() -> None:
    with pytest.raises(CalibrationError, match="only 5 samples"):
        capture_pose("torso_neutral", imu_window(0, 0, n=5))
    fast = [HeadSample(i * 0.001, 10.0) for i in range(100)]
    with pytest.raises(CalibrationError, match=r"covers 0\.10 s"):
        capture_pose("head_neutral", fast)


def test_head_yaw_capture_across_the_wrap() -> None:
    samples = [HeadSample(i / 50, 179.0 + (2.0 if i % 2 else 0.0)) for i in range(60)]  # 179 / -179
    cap = capture_pose("head_left", samples)
    assert cap.spread == pytest.approx(2.0)
    assert abs(cap.value) == pytest.approx(180.0)  # type: ignore[arg-type]


def test_hand_captures_need_both_controllers_tracked() -> None:
    ok = [ControllerSample(i / 50, (0, 0.2, 1.0), (0, -0.2, 1.0)) for i in range(60)]
    assert capture_pose("separation_min", ok).value == pytest.approx(0.4)
    assert capture_pose("height_neutral", ok).value == pytest.approx(1.0)
    lost = [*ok[:30], ControllerSample(0.61, (0, 0, 0), (0, 0, 0), left_valid=False), *ok[31:]]
    with pytest.raises(CalibrationError, match="lost tracking"):
        capture_pose("height_max", lost)
    with pytest.raises(CalibrationError, match="needs controller samples"):
        capture_pose("height_max", imu_window(0, 0))


@pytest.mark.parametrize("seed", range(5))
def test_synthetic_calibration_recovers_the_drawn_ranges(seed: int) -> None:
    drawn = synthetic_ranges(seed)
    cal = synthetic_calibration(drawn, seed=seed)
    assert cal.complete and cal.next_pose() is None
    got = cal.validate()
    for name in ("theta_minus", "theta_plus", "phi_minus", "phi_plus", "psi_left", "psi_right"):
        assert getattr(got, name) == pytest.approx(getattr(drawn, name), abs=0.5), name
    for name in ("s_min", "s_max", "h_min", "h0", "h_max"):
        assert getattr(got, name) == pytest.approx(getattr(drawn, name), abs=0.005), name
    for key, span in got.spans().items():
        assert span == pytest.approx(drawn.spans()[key], rel=0.02)


def test_drawn_spans_stay_within_table_i() -> None:
    spans = np.array([list(synthetic_ranges(s).spans().values()) for s in range(300)])
    for col, (key, (mean, sd, lo, hi)) in enumerate(TABLE_I.items()):
        assert spans[:, col].min() >= lo and spans[:, col].max() <= hi, key
        assert abs(spans[:, col].mean() - mean) < sd, key


def test_spans_combine_opposing_excursions() -> None:
    r = synthetic_ranges(1)
    s = r.spans()
    assert s["sagittal_torso_deg"] == pytest.approx(r.theta_plus - r.theta_minus)
    assert s["head_yaw_deg"] == pytest.approx(abs(r.psi_left) + abs(r.psi_right))
    assert s["controller_height_m"] == pytest.approx(r.h_max - r.h_min)


GOOD = synthetic_ranges(3)


@pytest.mark.parametrize(
    ("change", "pose"),
    [
        ({"theta_plus": 5.5}, "torso_forward"),
        ({"theta_minus": -3.0}, "torso_backward"),
        ({"phi_minus": 2.0}, "torso_left"),
        ({"phi_plus": 4.0}, "torso_right"),
        ({"psi_left": -8.0}, "head_left"),
        ({"psi_right": 11.0}, "head_right"),
        ({"h_max": GOOD.h0 + 0.05}, "height_max"),
        ({"h_min": GOOD.h0 - 0.04}, "height_min"),
        ({"s_max": GOOD.s_min + 0.01}, "separation_max"),
        ({"theta_plus": math.nan}, "torso_forward"),
    ],
)
def test_validation_names_the_pose(change: dict, pose: str) -> None:
    bad = CalibrationRanges(**{**GOOD.to_dict(), "neutral_wxyz": GOOD.neutral_wxyz, **change})
    with pytest.raises(CalibrationError) as err:
        bad.check()
    assert err.value.pose == pose
    assert str(err.value).startswith(pose + ":")


def test_a_sensor_mounted_the_other_way_round_is_caught_at_the_forward_pose() -> None:
    cal = synthetic_calibration(GOOD)
    cal.forward_axis = "-z"  # the participant wears the IMU facing inwards
    with pytest.raises(CalibrationError, match="check the IMU mounting") as err:
        cal.validate()
    assert err.value.pose == "torso_forward"


def test_missing_poses_are_named_in_order() -> None:
    cal = synthetic_calibration(GOOD)
    del cal.captures["head_right"], cal.captures["separation_min"]
    assert cal.missing == ["head_right", "separation_min"]
    assert cal.next_pose() is not None and cal.next_pose().id == "head_right"  # type: ignore[union-attr]
    with pytest.raises(CalibrationError, match="not captured") as err:
        cal.ranges()
    assert err.value.pose == "head_right"


def test_json_round_trip(tmp_path: Path) -> None:
    cal = synthetic_calibration(GOOD, seed=7)
    path = tmp_path / "P01" / "calibration.json"
    cal.save(path)
    data = json.loads(path.read_text())
    assert [p["pose"] for p in data["poses"]] == list(POSE_IDS)
    assert data["spans"] == pytest.approx(cal.ranges().spans())
    back = Calibration.load(path)
    assert back.captures == cal.captures
    assert back.ranges() == cal.ranges()
    assert CalibrationRanges.from_dict(data["ranges"]) == cal.ranges()


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d.update(schema=9), "schema"),
        (lambda d: d["poses"][0].pop("value"), "poses[0].value"),
        (lambda d: d["poses"][0].update(value=[1, 0, 0]), "poses[0].value"),
        (lambda d: d["poses"][6].update(value="left"), "poses[6].value"),
        (lambda d: d["poses"][2].update(pose="torso_sideways"), "poses[2].pose"),
        (lambda d: d["poses"].append(dict(d["poses"][0])), "poses[13].pose"),
        (lambda d: d["settings"].update(window=2), "settings.window"),
    ],
)
def test_malformed_json_names_the_field(mutate, field: str) -> None:
    data = json.loads(json.dumps(synthetic_calibration(GOOD).to_dict()))
    mutate(data)
    with pytest.raises(ConfigError) as err:
        Calibration.from_dict(data)
    assert err.value.field == field


def test_capture_settings_are_validated() -> None:
    with pytest.raises(ConfigError, match=r"calibration\.window_s"):
        CaptureSettings(window_s=0)


# ---- capture from the press on (issue 11, finding 5) -------------------------------------------


def _heights(t0: float, t1: float, height) -> list[ControllerSample]:
    ts = np.arange(round(t0 * 100), round(t1 * 100) + 1) / 100.0
    return [ControllerSample(float(t), (0.3, 0.2, height(t)), (0.3, -0.2, height(t))) for t in ts]


def test_a_capture_attempt_takes_the_first_steady_window_after_the_press() -> None:
    from devices.body.calibration import CaptureAttempt

    def height(t: float) -> float:  # held at 1.0 m, pressed at 10.0, lowered from 10.3 to 10.6
        return 1.0 if t < 10.3 else max(0.6, 1.0 - (t - 10.3) * (0.4 / 0.3))

    history = _heights(8.0, 12.5, height)
    # The window before the press is steady and would be the old posture.
    assert capture_pose("height_min", [s for s in history if 9.0 <= s.t <= 10.0]).value == 1.0
    attempt = CaptureAttempt("height_min", since=10.0)
    assert attempt.offer([s for s in history if s.t <= 10.5]) is None  # window not complete
    assert attempt.progress_s == pytest.approx(0.5) and attempt.last_error is None
    cap = attempt.offer(history)
    assert cap is not None
    assert cap.value == pytest.approx(0.6)  # the new posture
    assert cap.t_start >= 10.6 - 1e-9 and cap.t_end - cap.t_start == pytest.approx(1.0)
    assert attempt.windows > 1 and attempt.last_error is not None  # earlier windows moved


def test_a_capture_attempt_that_never_steadies_keeps_the_reason() -> None:
    from devices.body.calibration import CaptureAttempt

    history = _heights(0.0, 5.0, lambda t: 1.0 + 0.1 * math.sin(2 * math.pi * t))
    attempt = CaptureAttempt("height_min", since=1.0)
    assert attempt.offer(history) is None
    assert attempt.last_error is not None and "not steady" in str(attempt.last_error)
    assert attempt.offer([]) is None and attempt.progress_s == 0.0
    with pytest.raises(CalibrationError, match="unknown pose"):
        CaptureAttempt("elbow", since=0.0)
