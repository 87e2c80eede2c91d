"""Calibration wizard polish: a head yaw near +-180 deg is plotted as a continuous trace, the
steadiness hint says "not steady" once, and the screen writes degrees as "°"."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from core.angles import wrap_deg
from devices.body.calibration import Calibration, CalibrationError, PoseCapture, capture_pose
from devices.common.base import HeadSample
from widgets.calibration import (
    SIGNAL_UNITS,
    CalibrationWizard,
    capture_message,
    steadiness_hint,
    summary_grid,
    ui_text,
)

pytestmark = pytest.mark.gui


class HeadFeed:
    """A headset whose yaw swings ``amplitude`` degrees around ``centre`` (wrapped, as a real
    headset reports it), sampled at 100 Hz up to now."""

    def __init__(self, centre: float, amplitude: float, hz: float = 0.8) -> None:
        self.centre, self.amplitude, self.hz = centre, amplitude, hz

    def samples(self, signal: str, seconds: float) -> list:
        now = time.monotonic()
        ts = np.arange(math.floor((now - seconds) * 100), math.floor(now * 100) + 1) / 100.0
        yaw = self.centre + self.amplitude * np.sin(2 * math.pi * self.hz * ts)
        return [HeadSample(float(t), wrap_deg(float(y))) for t, y in zip(ts, yaw, strict=True)]


def _head_page(qtbot, feed: HeadFeed, cal: Calibration | None = None):
    wizard = CalibrationWizard(cal or Calibration(forward_axis="+z"), feed, capture_timeout_s=1.6)
    qtbot.addWidget(wizard)
    wizard.show()
    wizard.resize(1100, 750)
    wizard.show_pose("head_neutral")
    return wizard, wizard.pages["head_neutral"]


def test_head_yaw_near_180_is_plotted_without_wrapping(qtbot) -> None:
    feed = HeadFeed(centre=179.0, amplitude=6.0)  # crosses +180 -> -180 and back
    _wizard, page = _head_page(qtbot, feed)
    name = next(iter(page.plot.curves))

    qtbot.waitUntil(lambda: len(page.plot.curve_data(name)[1]) > 300, timeout=5000)
    _x, y = page.plot.curve_data(name)
    assert np.abs(np.diff(y)).max() < 2.0  # continuous: no 358-degree jumps
    assert 10.0 < np.ptp(y) < 13.0  # the whole +-6 degree swing, across +180 / -180
    assert abs(wrap_deg(float(np.mean(y)) - 179.0)) < 3.0

    # With the neutral captured the deviation is unwrapped too (psi0 = 179: deviations near 0
    # here, but a neutral of -179 and a head at +179 must not jump either).
    cal = Calibration(forward_axis="+z")
    cal.captures["head_neutral"] = PoseCapture("head_neutral", -175.0, 0.5, 100, 0.0, 1.0)
    feed2 = HeadFeed(centre=5.0, amplitude=4.0)  # deviation = -175 - yaw: around +-180
    _wizard2, page2 = _head_page(qtbot, feed2, cal)
    name2 = next(iter(page2.plot.curves))
    qtbot.waitUntil(lambda: len(page2.plot.curve_data(name2)[1]) > 100, timeout=5000)
    _x, y2 = page2.plot.curve_data(name2)
    assert np.abs(np.diff(y2)).max() < 2.0


def test_the_hint_says_not_steady_once_and_in_degrees(qtbot) -> None:
    feed = HeadFeed(centre=20.0, amplitude=15.0, hz=1.5)
    _wizard, page = _head_page(qtbot, feed)
    qtbot.waitUntil(lambda: page.hint.text().startswith("not steady"), timeout=5000)
    hint = page.hint.text()
    assert hint.count("not steady") == 1, hint
    assert "deg" not in hint and "°" in hint
    # A capture that gives up says why, without the pose id and without "deg".
    page.capture_button.click()
    qtbot.waitUntil(page.capture_button.isEnabled, timeout=5000)
    status = page.status.text()
    assert status.count("not steady") == 1 and "deg" not in status and "°" in status
    assert "head_neutral:" not in status
    assert SIGNAL_UNITS["head"] == "°" and SIGNAL_UNITS["torso"] == "°"
    assert "deg" not in page.plot.plot.getAxis("left").labelText


def test_calibration_messages_use_the_degree_sign() -> None:
    samples = [HeadSample(i / 100, 10.0 * math.sin(i / 5)) for i in range(101)]
    with pytest.raises(CalibrationError) as err:
        capture_pose("head_left", samples)
    assert str(err.value).startswith("head_left: not steady")  # the model's ASCII message
    assert steadiness_hint(err.value).startswith("not steady: spread ")
    assert steadiness_hint(err.value).count("not steady") == 1
    assert "deg" not in capture_message(err.value)
    short = CalibrationError("head_left", "only 3 samples in the window (need 20)")
    assert steadiness_hint(short) == "not steady: only 3 samples in the window (need 20)"
    assert (
        ui_text("the lean measures +1.0 deg from neutral; beyond the 5 deg deadzone by 2 deg")
        == "the lean measures +1.0° from neutral; beyond the 5° deadzone by 2°"
    )
    assert ui_text("a degree of freedom") == "a degree of freedom"
    grid = summary_grid({"head_yaw_deg": 101.25, "controller_height_m": 0.5})
    texts = [grid.itemAtPosition(r, 1).widget().text() for r in range(grid.rowCount())]
    assert "101.25°" in texts and "0.50 m" in texts
