"""The calibration wizard's reference lines: once the neutral is captured the plot is drawn about
it, so the deadzone lines stand at equal distances above and below the neutral on screen from
the first frame of the next pose on, while the participant is still moving into it; and the
legend never covers a reference line's label."""

from __future__ import annotations

import math
import time

import pytest
from PySide6.QtCore import QPointF
from test_gui_calibration_capture import NEUTRAL, Person

from devices.body.calibration import Calibration, PoseCapture
from devices.model.orientation import TorsoInclination, wxyz
from widgets.calibration import CalibrationWizard, symmetric_half_range

pytestmark = pytest.mark.gui


def _scene_y(page, value: float) -> float:
    vb = page.plot.plot.getViewBox()
    return vb.mapViewToScene(QPointF(0.0, value)).y()


def _line_scene_y(page, key: str) -> float:
    line = page.plot._lines[key]
    vb = page.plot.plot.getViewBox()
    vb.updateMatrix()  # what the next paint does: the view's transform for the current range
    return line.mapToScene(QPointF(0.0, 0.0)).y()


def test_after_the_neutral_the_deadzone_lines_are_symmetric_about_it_on_pose_2(qtbot) -> None:
    """The page opens with the participant still leaning (the provisional reference is that
    posture), the neutral is captured upright, and the participant at once leans forward into
    pose 2: on every frame of pose 2 the +5 and -5 lines are as far above as below the
    neutral, and the trace at the neutral posture reads 0 (relative to the captured neutral)."""
    person = Person(theta_deg=12.0)
    wizard = CalibrationWizard(Calibration(forward_axis="+z"), person, capture_timeout_s=6.0)
    qtbot.addWidget(wizard)
    wizard.show()
    wizard.resize(1100, 750)
    qtbot.waitExposed(wizard)
    qtbot.wait(300)
    person.lean_to(0.0, after_s=0.0)
    wizard.pages["torso_neutral"].capture_button.click()
    qtbot.waitUntil(lambda: wizard.current_pose == "torso_forward", timeout=6000)
    page = wizard.pages["torso_forward"]
    person.lean_to(30.0, after_s=0.3)
    frames = 0
    deadline = time.monotonic() + 1.5
    while time.monotonic() < deadline:
        qtbot.wait(33)
        if page.plot.line_value("dz+") is None:
            continue
        frames += 1
        assert page.plot.line_value("dz+") == 5.0 and page.plot.line_value("dz-") == -5.0
        lo, hi = page.plot.plot.getViewBox().viewRange()[1]
        assert lo == pytest.approx(-hi), (lo, hi)
        zero = _scene_y(page, 0.0)
        above = zero - _line_scene_y(page, "dz+")
        below = _line_scene_y(page, "dz-") - zero
        assert above > 0 and below > 0
        assert above == pytest.approx(below, abs=1.0), (above, below, lo, hi)
    assert frames >= 5
    # The trace is relative to the captured (upright) neutral, not to the leaning posture the
    # page opened with: the upright part reads 0, the old lean 12 and the new one 30.
    _x, y = page.plot.curve_data("θ sagittal (+ forward)")
    assert min(abs(float(v)) for v in y) < 0.5
    assert float(y[-1]) == pytest.approx(30.0, abs=0.5)
    assert page.plot.plot.getViewBox().viewRange()[1][1] >= 30.0  # the lean stays in view


def test_the_legend_does_not_cover_the_theta_label_on_pose_5(qtbot) -> None:
    incl = TorsoInclination(NEUTRAL)
    cal = Calibration(forward_axis="+z")
    for pose, theta, phi in (
        ("torso_neutral", 0.0, 0.0),
        ("torso_forward", 31.0, 0.0),
        ("torso_backward", -14.0, 0.0),
        ("torso_left", 0.0, -24.0),
    ):
        cal.captures[pose] = PoseCapture(
            pose, wxyz(incl.orientation(theta, phi)), 0.2, 100, 0.0, 1.0
        )
    person = Person(theta_deg=0.0)
    wizard = CalibrationWizard(cal, person)
    qtbot.addWidget(wizard)
    wizard.show()
    wizard.resize(1100, 750)
    assert wizard.current_pose == "torso_right"  # pose 5
    page = wizard.pages["torso_right"]
    qtbot.waitUntil(lambda: page.plot.line_value("torso_forward") is not None, timeout=5000)
    qtbot.wait(100)
    theta = page.plot._lines["torso_forward"]
    assert theta.label.format.startswith("θ+ +31.0°")
    legend = page.plot.legend.sceneBoundingRect()
    assert not legend.isEmpty()
    for key, line in page.plot._lines.items():
        if line.isVisible() and line.label is not None and line.label.format:
            label = line.label.sceneBoundingRect()
            assert not label.intersects(legend), (key, label, legend)
    # Every label is inside the plot area, so none is clipped away instead of covered.
    area = page.plot.plot.getViewBox().sceneBoundingRect()
    assert area.contains(theta.label.sceneBoundingRect())


@pytest.mark.parametrize(
    ("extent", "minimum", "half"),
    [
        (30.0, 5.0, 40.0),
        (0.0, 5.0, 6.0),
        (4.0, 10.0, 15.0),
        (0.04, 0.05, 0.06),
        (86.0, 5, 100.0),
        (87.0, 5, 150.0),
    ],
)
def test_the_half_range_is_a_round_number_with_headroom(extent, minimum, half) -> None:
    got = symmetric_half_range(extent, minimum)
    assert got == pytest.approx(half)
    assert got >= 1.15 * max(extent, minimum) - 1e-12
    assert symmetric_half_range(math.nan, 0.0) == 1.0
