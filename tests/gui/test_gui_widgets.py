"""The console's widgets one by one: questionnaires cannot be submitted incomplete, the
calibration wizard captures only steady windows and validates, the monitor and the replay show
what the logs say, the device bar turns red, the outline follows the record."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import pytest
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QPushButton

from core.angles import wrap_deg
from devices.body.calibration import POSE_IDS, POSES, Calibration
from devices.common.base import ControllerSample, HeadSample, ImuSample
from devices.common.status import DeviceStatus
from devices.model.orientation import wxyz
from devices.twins.simulated import synthetic_ranges
from sim.course import load_course
from sim.progress import RunProgress
from sim.runfolder import read_events
from study.records.participants import ResultsRoot
from study.records.questionnaires import TLX_KEYS, TLX_PAIRS
from widgets import style
from widgets.calibration import CalibrationWizard
from widgets.devicebar import DeviceStatusBar, age_text
from widgets.models import CURRENT, DONE, TODO, SessionModel, Signal
from widgets.monitor import MonitorFrame, MonitorView, command_bars
from widgets.outline import SessionOutline
from widgets.questionnaires import ConsentPage, DemographicsPage, FinalPage, SUSPage, TLXPage
from widgets.replay import ReplayModel, ReplayView
from widgets.start import StartPage, next_free_id

pytestmark = pytest.mark.gui


# ---- questionnaires ---------------------------------------------------------------------------


def test_consent_needs_the_checkbox_and_the_initials(qtbot) -> None:
    page = ConsentPage("# Info\n\ntext", "consent_v9", "ab" * 32)
    qtbot.addWidget(page)
    assert not page.accept_button.isEnabled()
    page.check.setChecked(True)
    assert not page.accept_button.isEnabled()
    page.initials.setText("  ")
    assert not page.accept_button.isEnabled()
    page.initials.setText("JD")
    assert page.accept_button.isEnabled()
    with qtbot.waitSignal(page.accepted) as blocker:
        page.accept_button.click()
    assert blocker.args == ["JD"]
    page.initials.setText("")
    with qtbot.assertNotEmitted(page.declined):
        page.decline_button.click()
    assert not page.error.isHidden() and "initials" in page.error.text()


def test_demographics_cannot_be_submitted_incomplete(qtbot) -> None:
    page = DemographicsPage()
    qtbot.addWidget(page)
    assert not page.submit_button.isEnabled()
    answers = {
        "gender": "man",
        "handedness": "left",
        "vr_experience": "none",
        "drone_experience": "regular",
    }
    page.fill(24, answers)
    assert not page.submit_button.isEnabled()  # gaming experience missing
    page.fill(24, {"gaming_experience": "occasional"})
    assert page.submit_button.isEnabled()
    with qtbot.waitSignal(page.submitted) as blocker:
        page.submit_button.click()
    rec = blocker.args[0].to_record()
    assert rec["age"] == 24 and rec["handedness"] == "left"


def test_the_age_typed_into_the_dash_replaces_it(qtbot) -> None:
    """The age box shows "–" before an answer; a participant who clicks or tabs into it and types
    digits gets that age (the digits used to join the dash and be refused), and typing again
    replaces an earlier answer."""
    page = DemographicsPage()
    qtbot.addWidget(page)
    page.show()
    qtbot.waitExposed(page)
    page.activateWindow()
    page.age.setFocus(Qt.FocusReason.TabFocusReason)
    qtbot.waitUntil(lambda: page.age.lineEdit().selectedText() == "–")
    qtbot.keyClicks(page.age, "27")
    assert page.age.value() == 27
    page.choices["gender"].setFocus(Qt.FocusReason.TabFocusReason)
    page.age.setFocus(Qt.FocusReason.MouseFocusReason)
    qtbot.waitUntil(lambda: page.age.lineEdit().selectedText() == "27")
    qtbot.keyClicks(page.age, "31")
    assert page.age.value() == 31


def test_tlx_has_six_scales_then_the_fifteen_pairs_in_random_order(qtbot) -> None:
    a = TLXPage("Body motion", np.random.default_rng(1))
    b = TLXPage("Body motion", np.random.default_rng(2))
    qtbot.addWidget(a)
    qtbot.addWidget(b)
    assert {frozenset(p) for p in a.pairs} == {frozenset(p) for p in TLX_PAIRS}
    assert a.pairs != b.pairs
    assert all(s.value() is None for s in a.scales.values())  # nothing preselected
    assert not a.next_button.isEnabled() and not a.submit_button.isEnabled()
    for i, key in enumerate(TLX_KEYS):
        a.scales[key].set_value(5 * (i + 1))
        assert a.next_button.isEnabled() == (i == len(TLX_KEYS) - 1)
    a.next_button.click()
    assert a.stack.currentIndex() == 1
    for i, (x, _y) in enumerate(a.pairs[:-1]):
        a.choose_pair(i, x)
    assert not a.submit_button.isEnabled()
    a.choose_pair(14, a.pairs[14][1])
    assert a.submit_button.isEnabled()
    with qtbot.waitSignal(a.submitted) as blocker:
        a.submit_button.click()
    resp = blocker.args[0]
    score = resp.score()
    assert sum(score.weights.values()) == 15
    assert resp.pairs_shown == [tuple(p) for p in a.pairs]
    assert resp.ratings == {k: 5 * (i + 1) for i, k in enumerate(TLX_KEYS)}
    with pytest.raises(ValueError):
        a.scales["mental"].set_value(7)  # not one of the 21 marks


def test_sus_and_final_need_every_required_answer(qtbot) -> None:
    sus = SUSPage("Transmitter")
    qtbot.addWidget(sus)
    for i in range(9):
        sus.answer(i, 1 + i % 5)
    assert not sus.submit_button.isEnabled()
    sus.answer(9, 5)
    with qtbot.waitSignal(sus.submitted) as blocker:
        sus.submit_button.click()
    assert blocker.args[0].answers == [1, 2, 3, 4, 5, 1, 2, 3, 4, 5]

    final = FinalPage()
    qtbot.addWidget(final)
    final.preference.choose("body")
    assert not final.submit_button.isEnabled()
    final.sickness.choose("neutral")
    assert final.submit_button.isEnabled()  # comments are optional
    with qtbot.waitSignal(final.submitted) as blocker:
        final.submit_button.click()
    assert blocker.args[0].to_record()["more_sickness"] == "neutral"


# ---- calibration ------------------------------------------------------------------------------


@dataclass
class FakeBody:
    """A participant whose pose the test sets; samples generated at 100 Hz up to now."""

    shaky: bool = False

    def __post_init__(self) -> None:
        self.ranges = synthetic_ranges(3)
        self.incl = self.ranges.inclination()
        self.pose = "torso_neutral"
        self.rng = np.random.default_rng(0)
        self.requests = 0

    def values(self, t: float) -> tuple[float, float, float, float, float]:
        r = self.ranges
        theta = phi = dpsi = 0.0
        h, s = r.h0, 0.5 * (r.s_min + r.s_max)
        p = self.pose
        theta = {"torso_forward": r.theta_plus, "torso_backward": r.theta_minus}.get(p, 0.0)
        phi = {"torso_left": r.phi_minus, "torso_right": r.phi_plus}.get(p, 0.0)
        dpsi = {"head_left": r.psi_left, "head_right": r.psi_right}.get(p, 0.0)
        s = {"separation_min": r.s_min, "separation_max": r.s_max}.get(p, s)
        h = {"height_min": r.h_min, "height_max": r.h_max}.get(p, h)
        if self.shaky:
            w = 12.0 * math.sin(2 * math.pi * 1.5 * t)
            theta, phi, dpsi, h, s = theta + w, phi + w, dpsi + w, h + w / 100, s + w / 100
        return theta, phi, dpsi, h, s

    def samples(self, signal: str, seconds: float) -> list:
        self.requests += 1
        now = time.monotonic()
        ts = np.arange(math.floor((now - seconds) * 100), math.floor(now * 100) + 1) / 100.0
        out = []
        for t in ts:
            theta, phi, dpsi, h, s = self.values(float(t))
            if signal == "torso":
                q = wxyz(self.incl.orientation(theta, phi))
                out.append(ImuSample(float(t), float(t), quat_wxyz=q))
            elif signal == "head":
                out.append(HeadSample(float(t), wrap_deg(self.ranges.psi0 - dpsi)))
            else:
                out.append(ControllerSample(float(t), (0.3, s / 2, h), (0.3, -s / 2, h)))
        return out


def test_the_calibration_wizard_captures_steady_poses_and_validates(qtbot) -> None:
    body = FakeBody()
    cal = Calibration(forward_axis="+z")
    wizard = CalibrationWizard(cal, body, capture_timeout_s=1.5)
    qtbot.addWidget(wizard)
    shown = []
    wizard.pose_shown.connect(shown.append)
    wizard.show()
    wizard.resize(1200, 800)
    assert wizard.current_pose == "torso_neutral"

    # Unsteady: Capture keeps trying and gives up with the reason; nothing is recorded.
    body.shaky = True
    page = wizard.pages["torso_neutral"]
    page.capture_button.click()
    qtbot.waitUntil(lambda: page.capture_button.isEnabled(), timeout=10_000)
    assert "torso_neutral" not in cal.captures
    assert "not steady" in page.status.text()

    # Steady: every pose in the paper's order, the wizard moving on after each capture.
    body.shaky = False
    for i, pose in enumerate(POSE_IDS):
        assert wizard.current_pose == pose
        body.pose = pose
        qtbot.wait(120)  # a few frames of the live plot
        plot = wizard.pages[pose].plot
        name = next(iter(plot.curves))
        x, _y = plot.curve_data(name)
        assert len(x) > 10 and x.max() == 0.0 and x.min() >= -plot.window_s
        wizard.pages[pose].capture_button.click()
        qtbot.waitUntil(lambda pose=pose: pose in cal.captures, timeout=5000)
        assert len(cal.captures) == i + 1
        if pose == "torso_backward":
            # The forward and backward limits captured so far are drawn on the torso plots.
            qtbot.waitUntil(
                lambda: wizard.pages["torso_left"].plot.line_value("torso_forward") is not None
            )
            assert wizard.pages["torso_left"].plot.line_value("torso_forward") == pytest.approx(
                body.ranges.theta_plus, abs=0.5
            )
    assert wizard.current_pose == "" and shown[-1] == ""
    assert wizard.summary.save_button.isEnabled()
    spans = wizard.summary.table.item(0, 1).text()
    assert float(spans.split()[0]) == pytest.approx(
        body.ranges.theta_plus - body.ranges.theta_minus, abs=0.5
    )

    # Redo a pose badly (a forward lean inside the deadzone): the summary names it, no save.
    wizard.show_pose("torso_forward")
    body.pose = "torso_neutral"
    wizard.pages["torso_forward"].redo_button.click()
    qtbot.waitUntil(lambda: wizard.current_pose == "", timeout=5000)
    assert not wizard.summary.save_button.isEnabled()
    assert "torso_forward" in wizard.summary.error.text()
    assert wizard.summary.redo_button.isVisible()
    wizard.summary.redo_button.click()
    assert wizard.current_pose == "torso_forward"
    body.pose = "torso_forward"
    wizard.pages["torso_forward"].redo_button.click()
    qtbot.waitUntil(lambda: wizard.current_pose == "", timeout=5000)
    assert wizard.summary.save_button.isEnabled()
    with qtbot.waitSignal(wizard.saved) as blocker:
        wizard.summary.save_button.click()
    data = blocker.args[0]
    assert [p["pose"] for p in data["poses"]] == [p.id for p in POSES]
    assert data["ranges"]["theta_plus"] == pytest.approx(body.ranges.theta_plus, abs=0.5)


# ---- monitor and replay -----------------------------------------------------------------------


def _frame(**kw: object) -> MonitorFrame:
    base = dict(
        t=12.5,
        pos=np.array([[1.0, 2.0, 5.0], [3.0, -1.0, 5.0], [5.0, 0.0, 4.0]]),
        status=np.array([0, 1, 2]),
        focal=0,
        heading_deg=90.0,
        centroid=np.array([2.0, 0.5, 5.0]),
        u=np.array([5.0, -10.0, 0.0, 24.0, 5.0]),
    )
    counts = dict(
        gates_passed=2, gates_total=7, stars_collected=3, stars_total=316, crashes=1,
        disconnections=4,
    )  # fmt: skip
    for key in ("collected", "faults"):
        if key in kw:
            counts[key] = kw.pop(key)
    base.update(kw)
    return MonitorFrame(**base, progress=RunProgress(**counts))  # type: ignore[arg-type]


def test_the_monitor_draws_agents_counters_trail_and_commands(qtbot) -> None:
    course = load_course("course1")
    view = MonitorView(course)
    qtbot.addWidget(view)
    collected = np.zeros(len(course.stars), dtype=bool)
    collected[:3] = True
    view.show_frame(_frame(collected=collected))
    x, y = view.agents_shown()
    assert list(x) == [1.0, 3.0, 5.0] and list(y) == [2.0, -1.0, 0.0]
    assert view.counter("gates") == "2/7" and view.counter("stars") == "3/316"
    assert view.counter("crashes") == "1" and view.counter("disconnections") == "4"
    assert view.counter("agents") == "1/3" and view.counter("time") == "0:12.5"
    assert view.view.focal == 0 and view.view.heading_deg == 90.0
    assert view.stars_shown() == (len(course.stars) - 3, 3)
    view.resize(900, 600)
    img = view.view.grab().toImage()  # the agents are painted in their state colours
    p = view.view.to_px(1.0, 2.0)  # the focal agent: its heading line goes up from the centre
    assert img.pixelColor(int(p.x()) + 2, int(p.y()) + 2).name() == style.AGENT_COLORS[0]
    p = view.view.to_px(3.0, -1.0)
    assert img.pixelColor(int(p.x()), int(p.y())).name() == style.AGENT_COLORS[1]
    assert np.allclose(view.bars.values, [0.5, -1.0, 0.0, 0.5, 1.0])
    view.bars.grab()  # paints
    assert np.allclose(command_bars(np.array([20, 0, -3, -96, 0.0])), [1, 0, -0.3, -1, 0])
    view.show_frame(_frame(t=12.6, centroid=np.array([2.1, 0.5, 5.0])))
    assert len(view.trail_points()) == 1  # points closer than TRAIL_STEP_M are not kept
    view.show_frame(_frame(t=12.7, centroid=np.array([2.5, 0.5, 5.0])))
    assert len(view.trail_points()) == 2
    view.show_frame(_frame(t=0.0))  # a new run starts: the trail restarts
    assert len(view.trail_points()) == 1
    assert not view.fault_banner.isVisible()
    view.show_frame(_frame(fault=True, faults=1))
    assert view.fault_banner.isVisibleTo(view)


def test_the_replay_model_reconstructs_counts_from_the_events(logged_run) -> None:
    model = ReplayModel(logged_run)
    events, _ = read_events(logged_run)
    assert len(model) > 1000 and model.outcome == "aborted"
    for i in (0, len(model) // 3, len(model) - 1):
        f = model.frame(i)
        upto = events[events["t"] <= f.t + 1e-9]
        pr = f.progress
        assert pr.stars_collected == (upto["event"] == "star").sum() == int(f.collected.sum())
        assert pr.gates_passed == (upto["event"] == "gate").sum()
        assert pr.crashes == (upto["event"] == "crash").sum()
        assert f.pos.shape == (15, 3)
    assert model.frame(len(model) - 1).progress.gates_passed >= 1
    assert model.index_at(5.0) == int(np.searchsorted(model.t, 5.0, side="right")) - 1


def test_the_replay_view_scrubs_and_plays(qtbot, logged_run) -> None:
    view = ReplayView()
    qtbot.addWidget(view)
    frames = []
    view.frame_changed.connect(frames.append)
    model = view.open(logged_run)
    assert "aborted" in view.info.text()
    view.slider.setValue(len(model) // 2)
    assert frames[-1].t == pytest.approx(model.t[len(model) // 2])
    assert len(view.monitor.trail_points()) == len(model) // 2 + 1
    view.seek(2.0)
    start = view.slider.value()
    view.speed.setCurrentIndex(view.speed.count() - 1)  # 8x
    view.play()
    qtbot.waitUntil(lambda: view.slider.value() > start + 100, timeout=5000)
    view.stop()
    assert not view.timer.isActive()


# ---- status bar, outline, start page ----------------------------------------------------------


def test_the_device_bar_shows_rate_age_and_turns_red_when_stale(qtbot) -> None:
    state = {"stale": False}

    def provider() -> list[DeviceStatus]:
        return [
            DeviceStatus("imu", "IMU", False, 100.0, 0.004, False),
            DeviceStatus(
                "head",
                "Headset",
                False,
                0.0 if state["stale"] else 90.0,
                2.5 if state["stale"] else 0.01,
                state["stale"],
            ),
        ]

    bar = DeviceStatusBar(provider)
    qtbot.addWidget(bar)
    bar.refresh()
    assert bar.texts() == {"imu": "IMU: 100 Hz, 4 ms", "head": "Headset: 90 Hz, 10 ms"}
    assert bar.stale_keys() == []
    state["stale"] = True
    qtbot.waitUntil(lambda: bar.stale_keys() == ["head"], timeout=2000)  # its own 5 Hz timer
    assert "2.5 s" in bar.texts()["head"]
    assert style.FAULT_COLOR in bar.labels["head"].styleSheet()
    assert age_text(math.inf) == "no sample"


def test_the_outline_follows_the_record(qtbot, tmp_path) -> None:
    root = ResultsRoot(tmp_path)
    p = root.register("P03", seed=1, synthetic=True)
    model = SessionModel()
    outline = SessionOutline(model)
    qtbot.addWidget(outline)
    assert outline.states() == {}
    model.set_participant(p)
    states = outline.states()
    assert list(states) == [s.id for s in p.protocol.steps]
    assert states["consent"] == CURRENT and states["final"] == TODO
    p.submit_consent("text", "v1", "EX", True)
    model.refresh()
    assert outline.states()["consent"] == DONE and outline.states()["demographics"] == CURRENT
    assert "1/" in outline.progress.text()
    sig = Signal()
    got = []
    sig.connect(got.append)
    sig.connect(got.append)  # connecting twice is once
    sig.emit(1)
    assert got == [1] and len(sig) == 1


def test_the_start_page_suggests_the_next_id_and_shows_the_assignment(qtbot, tmp_path) -> None:
    root = ResultsRoot(tmp_path / "root")
    page = StartPage(root)
    qtbot.addWidget(page)
    assert page.id_edit.text() == "P01"
    assert "drawn at random, seed" in page.assignment_label.text()
    seed = page.assignment[2]
    page.experimenter_edit.setText("EX")
    with qtbot.waitSignal(page.register_requested) as blocker:
        page.register_button.click()
    assert blocker.args == ["P01", "EX", seed]
    # Registering with the previewed seed gives the previewed interface.
    p = root.register("P01", seed=seed, synthetic=True)
    assert page.assignment[0] == p.condition_order[0]
    (tmp_path / "root" / "P07").mkdir()  # a stray folder also takes its number
    page.refresh()
    assert page.id_edit.text() == next_free_id(root) == "P08"
    other = "transmitter" if p.condition_order[0] == "body" else "body"
    assert page.assignment[0] == other and "alternating: P01" in page.assignment_label.text()
    assert page.table.rowCount() == 1 and page.table.item(0, 3).text() == f"0/{len(p.protocol)}"
    page.select("P01")
    assert page.resume_button.isEnabled() and not page.replay_button.isEnabled()
    page.id_edit.setText("P01/../x")
    with qtbot.assertNotEmitted(page.register_requested):
        page.register_button.click()
    assert "path separator" in page.register_error.text()
    assert isinstance(page.resume_button, QPushButton)


def test_the_whole_run_timing_line_wraps_within_its_fixed_height(qtbot) -> None:
    """The line after a run holds the loop's, the inputs' and the display's figures: at the
    run page's width it wraps onto its second line instead of being cut off (found by hand:
    "input to photon 50 r" at the right edge), and its height never changes with the text."""
    from PySide6.QtCore import QRect

    from widgets.runpage import RunPage

    page = RunPage()
    qtbot.addWidget(page)
    page.resize(1100, 800)
    page.show()
    qtbot.waitExposed(page)
    height = page.timing.height()
    text = (
        "whole run: late ticks 509 (33.5%) · input faults 0 · mirror 20.4 of 30 Hz, 133 missed "
        "(30.1%), input to photon 50 ms (p99 82 ms)"
    )
    page.set_timing(text, True)
    qtbot.wait(10)
    fm = page.timing.fontMetrics()
    need = fm.boundingRect(
        QRect(0, 0, page.timing.width(), 10_000), int(Qt.TextFlag.TextWordWrap), text
    )
    assert page.timing.wordWrap()
    assert need.height() <= page.timing.height(), (need, page.timing.height())
    assert page.timing.height() == height
