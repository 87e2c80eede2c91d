"""Capture from the click on (issue 11, finding 5): the experimenter presses Capture as the pose is
asked for, the participant is still in the previous posture for a moment and then moves; the
captured value is the new posture, from the first steady window whose samples all come after the
press, and the page says it is capturing until then (or gives up with the reason)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from devices.body.calibration import Calibration
from devices.common.base import ImuSample
from devices.model.orientation import TorsoInclination, wxyz
from widgets.calibration import CalibrationWizard

pytestmark = pytest.mark.gui

NEUTRAL = (0.5, 0.5, -0.5, 0.5)
HZ = 100.0


class Person:
    """A simulated participant's torso on an IMU at 100 Hz, with a history: the posture at each
    sample time follows a schedule, so a change now does not rewrite the past."""

    def __init__(self, theta_deg: float) -> None:
        self.incl = TorsoInclination(NEUTRAL)
        self.schedule: list[tuple[float, float]] = [(-math.inf, theta_deg)]  # (from t, theta)
        self.move_s = 0.3
        self.shaky = False

    def lean_to(self, theta_deg: float, after_s: float) -> None:
        """Start moving to ``theta_deg`` ``after_s`` from now (a human's reaction time)."""
        self.schedule.append((time.monotonic() + after_s, theta_deg))

    def theta(self, t: float) -> float:
        prev = self.schedule[0][1]
        value = prev
        for start, target in self.schedule[1:]:
            if t < start:
                break
            f = min(1.0, (t - start) / self.move_s)
            value = prev + f * (target - prev)
            prev = target
        if self.shaky:
            value += 8.0 * math.sin(2 * math.pi * 1.3 * t)
        return value

    def samples(self, signal: str, seconds: float) -> list:
        assert signal == "torso"
        now = time.monotonic()
        ts = np.arange(math.floor((now - seconds) * HZ), math.floor(now * HZ) + 1) / HZ
        return [
            ImuSample(float(t), float(t), quat_wxyz=wxyz(self.incl.orientation(self.theta(t), 0)))
            for t in ts
        ]


def _wizard(qtbot, person: Person, timeout_s: float) -> CalibrationWizard:
    cal = Calibration(forward_axis="+z")
    wizard = CalibrationWizard(cal, person, capture_timeout_s=timeout_s)
    qtbot.addWidget(wizard)
    wizard.show()
    wizard.resize(1100, 750)
    assert wizard.current_pose == "torso_neutral"
    return wizard


def test_capture_records_the_posture_taken_after_the_click_not_the_one_before(qtbot) -> None:
    person = Person(theta_deg=20.0)  # still leaning forward from before, and steady
    wizard = _wizard(qtbot, person, timeout_s=6.0)
    page = wizard.pages["torso_neutral"]
    qtbot.wait(1300)  # more than a window of the old, steady posture on screen
    page.capture_button.clicked.connect(lambda: person.lean_to(0.0, after_s=0.3))
    pressed = time.monotonic()
    page.capture_button.click()
    assert "Capturing" in page.status.text()
    qtbot.wait(400)
    assert "torso_neutral" not in wizard.calibration.captures  # a window needs 1 s
    assert "Capturing" in page.status.text() and "of 1 s" in page.status.text()
    qtbot.waitUntil(lambda: "torso_neutral" in wizard.calibration.captures, timeout=6000)
    cap = wizard.calibration.captures["torso_neutral"]
    assert isinstance(cap.value, tuple)
    theta, phi = TorsoInclination(NEUTRAL)(cap.value)
    assert theta == pytest.approx(0.0, abs=0.5) and phi == pytest.approx(0.0, abs=0.5)
    assert cap.t_start >= pressed  # every sample of the window came after the press
    assert cap.t_end - cap.t_start >= 0.8 * wizard.calibration.settings.window_s
    assert wizard.current_pose == "torso_forward"  # on to the next pose


def test_a_pose_that_never_steadies_times_out_with_the_reason(qtbot) -> None:
    person = Person(theta_deg=0.0)
    person.shaky = True
    wizard = _wizard(qtbot, person, timeout_s=1.8)
    page = wizard.pages["torso_neutral"]
    page.capture_button.click()
    assert not page.capture_button.isEnabled()
    qtbot.waitUntil(page.capture_button.isEnabled, timeout=6000)
    status = page.status.text()
    assert status.startswith("No steady window in 1.8 s after Capture"), status
    assert "not steady" in status and "°" in status
    assert "torso_neutral" not in wizard.calibration.captures


def test_a_device_that_delivers_nothing_after_the_click_times_out(qtbot) -> None:
    class Silent(Person):
        def __init__(self) -> None:
            super().__init__(0.0)
            self.stop_at = math.inf

        def samples(self, signal: str, seconds: float) -> list:
            return [s for s in super().samples(signal, seconds) if s.t < self.stop_at]

    person = Silent()
    wizard = _wizard(qtbot, person, timeout_s=1.0)
    qtbot.wait(300)
    page = wizard.pages["torso_neutral"]
    person.stop_at = time.monotonic()
    page.capture_button.click()
    qtbot.waitUntil(page.capture_button.isEnabled, timeout=6000)
    assert "no samples since Capture was pressed" in page.status.text()
    assert "torso_neutral" not in wizard.calibration.captures
