"""A calibration feed without a clock (``samples()`` but no ``now()``, which the wizard's feed
contract allows): the press is placed after the newest sample the feed holds, over the span the
capture reads, so only samples that arrive after the click count. A feed silent for longer than
a window at the click used to give no press time at all, and the capture took a steady window
from seconds before the click: the participant's earlier lean recorded as neutral."""

from __future__ import annotations

import math
import time

import pytest

from devices.body.calibration import CaptureAttempt, press_after
from devices.common.base import HeadSample
from devices.model.orientation import TorsoInclination
from tests.gui.test_gui_calibration_capture import NEUTRAL, Person, _wizard

pytestmark = pytest.mark.gui


class ClocklessGap(Person):
    """The Person's torso IMU with no ``now()`` whose samples from ``gap_from`` to
    ``gap_until`` never arrive (a link that went quiet)."""

    def __init__(self, theta_deg: float) -> None:
        super().__init__(theta_deg)
        self.gap_from = self.gap_until = math.inf

    def samples(self, signal: str, seconds: float) -> list:
        return [
            s for s in super().samples(signal, seconds) if not self.gap_from <= s.t < self.gap_until
        ]


def test_a_clockless_feed_silent_at_the_click_captures_only_later_samples(qtbot) -> None:
    person = ClocklessGap(theta_deg=20.0)  # leaning forward, steady, for many seconds
    assert not hasattr(person, "now")
    wizard = _wizard(qtbot, person, timeout_s=8.0)
    page = wizard.pages["torso_neutral"]
    person.gap_from = time.monotonic()
    qtbot.wait(1500)  # silent for 1.5 s, longer than a capture window
    page.capture_button.clicked.connect(lambda: person.lean_to(0.0, after_s=0.3))
    pressed = time.monotonic()
    person.gap_until = pressed + 0.2  # samples arrive again just after the click
    page.capture_button.click()
    assert "Capturing" in page.status.text()
    qtbot.waitUntil(lambda: "torso_neutral" in wizard.calibration.captures, timeout=8000)
    cap = wizard.calibration.captures["torso_neutral"]
    theta, phi = TorsoInclination(NEUTRAL)(cap.value)
    assert theta == pytest.approx(0.0, abs=0.5), theta  # the new posture, not the 20° lean
    assert phi == pytest.approx(0.0, abs=0.5)
    assert cap.t_start >= pressed  # every sample of the window came after the click


def test_press_after_is_just_past_the_newest_held_sample() -> None:
    held = [HeadSample(t, 0.0) for t in (1.0, 3.0, 2.0)]
    t = press_after(held)
    assert t > 3.0 and math.nextafter(3.0, math.inf) == t
    assert press_after([]) == -math.inf
    # An attempt from that press ignores every sample held at the press, however steady.
    attempt = CaptureAttempt("head_neutral", t)
    steady_old = [HeadSample(1.0 + i / 100, 5.0) for i in range(201)]
    assert attempt.offer(steady_old) is None and not attempt.seen
    new = [HeadSample(3.01 + i / 100, -7.0) for i in range(150)]
    cap = attempt.offer(steady_old + new)
    assert cap is not None and cap.t_start >= 3.01 and cap.value == pytest.approx(-7.0)
