"""The transmitter set-up page: prompts, live bars, the map found, saving it to the lab settings,
a knob that never moves, a step that times out, a save that fails."""

from __future__ import annotations

from pathlib import Path

import pytest
from PySide6.QtWidgets import QDialog, QVBoxLayout

from devices.body.mapping import TransmitterMapping
from devices.common.base import TransmitterSample
from devices.model.channels import CONTROLS, ChannelMap
from devices.transmitter.setup import TxSetup
from devices.twins.simulated import KeyBindings, VirtualSticks
from study.labsettings import load
from widgets.tx_setup import TxSetupPage

pytestmark = pytest.mark.gui

DT = 0.01
# an AETR radio with its elevator reversed: X aileron, Y -elevator, Z throttle, Rx rudder,
# and the knob mixed onto CH6 (Rz)
AETR = {"lateral": (0, 1), "forward": (1, -1), "throttle": (2, 1), "yaw": (3, 1), "knob": (5, 1)}


class Feed:
    """A transmitter source whose newest sample the test sets."""

    def __init__(self) -> None:
        self.sample: TransmitterSample | None = None
        self.t = 0.0

    def latest(self) -> TransmitterSample | None:
        return self.sample

    def pose(self, order: dict[str, tuple[int, int] | None], **pose: float) -> None:
        axes = [0.0] * 8
        for name, v in pose.items():
            where = order.get(name)
            if where is not None:
                axes[where[0]] = where[1] * v
        self.t += DT
        self.sample = TransmitterSample(self.t, tuple(axes))


def drive(page: TxSetupPage, feed: Feed, order: dict, seconds: float, **pose: float) -> None:
    for _ in range(round(seconds / DT)):
        feed.pose(order, **pose)
        page.poll()


def walk(page: TxSetupPage, feed: Feed, order: dict) -> list[str]:
    """Follow the prompts like an experimenter; returns the prompts seen."""
    prompts = []
    throttle = 0.0
    while page.setup.step is not None and not page.setup.failed and feed.t < 60:
        control = page.setup.step.control
        prompts.append(page.prompt.text())
        pose = {"throttle": throttle}
        if control != "rest":
            pose[control] = 1.0
        if control == "throttle":
            throttle = 1.0
        while page.setup.step is not None and page.setup.step.control == control:
            if page.setup.failed or feed.t >= 60:
                break
            drive(page, feed, order, 0.05, **pose)
    return prompts


def make(qtbot, feed: Feed, **kw: object) -> TxSetupPage:
    page = TxSetupPage(feed, **kw)  # type: ignore[arg-type]
    qtbot.addWidget(page)
    return page


def test_the_page_walks_the_steps_shows_the_bars_and_saves_the_map(qtbot, tmp_path: Path) -> None:
    lab = tmp_path / "lab.toml"
    lab.write_text('results_root = "data"\n')
    feed = Feed()
    page = make(qtbot, feed, settings_path=lab, clock=lambda: feed.t)
    assert page.step_label.text() == "Step 1 of 6" and not page.save_button.isEnabled()
    assert page.save_button.text() == "Save to lab settings"
    drive(page, feed, AETR, 0.1, lateral=0.5)  # live bars follow the axes
    assert page.bars[0].value() == 50 and page.bars[1].value() == 0
    prompts = walk(page, feed, AETR)
    assert prompts[1].startswith("Push the right stick fully forward")
    assert prompts[2].startswith("Move the right stick fully right")
    assert prompts[5].startswith("Turn the right knob")
    assert page.step_label.text() == "Done: 6 of 6" and page.save_button.isEnabled()
    assert page.assigned[1].text() == "forward (inverted)" and page.assigned[5].text() == "knob"
    assert "lateral   axis X" in page.result_label.text()
    with qtbot.waitSignal(page.finished, timeout=2000) as got:
        page.save_button.click()
    channels = got.args[0]
    assert isinstance(channels, ChannelMap)
    want = {"forward": "Y", "lateral": "X", "throttle": "Z", "yaw": "Rx", "knob": "Rz"}
    assert {n: channels.to_dict()[n] for n in CONTROLS} == want
    assert channels.invert == ("forward",)
    saved = load(lab)
    assert saved.devices.transmitter.channels == channels and saved.results_root == "data"


def test_a_knob_that_never_moves_is_named_and_the_map_can_still_be_used(qtbot) -> None:
    feed = Feed()
    setup = TxSetup(timeout_s=1.0)
    page = make(qtbot, feed, setup=setup, clock=lambda: feed.t)
    assert page.save_button.text() == "Use this map"
    walk(page, feed, dict(AETR, knob=None))
    assert "knob (S2) never moved" in page.result_label.text()
    assert page.assigned[4].text() == "knob (never moved)"  # Ry: the first axis left over
    with qtbot.waitSignal(page.finished, timeout=2000) as got:
        page.save_button.click()
    assert got.args[0].knob == 4


def test_a_step_that_times_out_can_be_tried_again(qtbot) -> None:
    feed = Feed()
    page = make(qtbot, feed, setup=TxSetup(timeout_s=0.5), clock=lambda: feed.t)
    drive(page, feed, AETR, 0.7)  # rest
    assert page.setup.step is not None and page.setup.step.control == "forward"
    assert not page.retry_button.isEnabled()
    drive(page, feed, AETR, 0.6)  # nothing moves
    assert page.retry_button.isEnabled() and "No channel moved" in page.status.text()
    page.retry_button.click()
    assert not page.retry_button.isEnabled()
    drive(page, feed, AETR, 0.4, forward=1.0)
    assert page.setup.step is not None and page.setup.step.control == "lateral"
    page.restart_button.click()
    assert page.step_label.text() == "Step 1 of 6" and page.assigned[1].text() == ""


def test_a_save_that_fails_is_shown_and_emits_nothing(qtbot, tmp_path: Path) -> None:
    feed = Feed()
    bad = tmp_path / "lab.toml"
    bad.mkdir()  # a folder where the file should be
    page = make(qtbot, feed, settings_path=bad, clock=lambda: feed.t)
    walk(page, feed, AETR)
    emitted = []
    page.finished.connect(emitted.append)
    page.save_button.click()
    assert emitted == [] and page.error.text().startswith("Not saved:")
    page.settings_path = tmp_path / "ok.toml"
    page.save_button.click()
    assert len(emitted) == 1 and load(tmp_path / "ok.toml").devices.transmitter.channels


def test_cancel_emits_cancelled(qtbot) -> None:
    page = make(qtbot, Feed())
    with qtbot.waitSignal(page.cancelled, timeout=2000):
        page.cancel_button.click()


# ---- the step count, laptop mode's keys, the bars' labels, putting the controls back ----------
class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def keyboard_page(qtbot, before=None, **kw: object) -> tuple[TxSetupPage, VirtualSticks, Clock]:
    """A page on the keyboard's sticks, set to ``before`` (controls) when the page opens."""
    clock = Clock()
    sticks = VirtualSticks(clock=clock, **kw)  # type: ignore[arg-type]
    if before:
        sticks.set(**before)
        sticks.release()
    page = make(qtbot, sticks, clock=clock)  # type: ignore[arg-type]
    return page, sticks, clock


def hold(page: TxSetupPage, clock: Clock, seconds: float) -> None:
    for _ in range(round(seconds / DT)):
        clock.t += DT
        page.poll()


def test_the_step_count_says_that_the_rest_pose_was_recorded_by_itself(qtbot) -> None:
    feed = Feed()
    page = make(qtbot, feed, clock=lambda: feed.t)
    assert page.steps_label.text().splitlines()[0] == "1. rest pose: now"
    drive(page, feed, AETR, 0.7)  # nobody touches anything: the rest pose is recorded
    assert page.step_label.text() == "Step 2 of 6 (1 done, see below)"
    lines = page.steps_label.text().splitlines()
    assert lines[0] == (
        "1. rest pose: done, recorded by itself once every channel held still for 0.5 s; "
        "every movement is measured from it"
    )
    assert lines[1] == "2. forward: now" and len(lines) == 6
    drive(page, feed, AETR, 0.4, forward=1.0)
    assert page.steps_label.text().splitlines()[1] == "2. forward: done, found on Y (inverted)"


def test_laptop_mode_names_the_keys_from_the_sticks_bindings(qtbot) -> None:
    keys = KeyBindings(forward=("I", "K"), lateral=("L", "J"), knob=("O", "U"))
    page, sticks, clock = keyboard_page(qtbot, bindings=keys)
    assert not page.keys_label.isHidden()
    text = page.keys_label.text()
    assert text.startswith("Laptop mode: the keyboard is the transmitter.")
    for line in keys.lines():
        assert line in text
    assert "W / S" not in text  # the default keys are not what this console uses
    assert "Keyboard: let go of every key (Space centres the throttle)." in page.hint.text()
    hold(page, clock, 0.7)  # the rest pose
    assert page.setup.step is not None and page.setup.step.control == "forward"
    assert "Keyboard: hold I (right stick forward)." in page.hint.text()
    sticks.key_down("I")
    hold(page, clock, 1.5)
    sticks.key_up("I")
    assert page.setup.detections["forward"].axis_name == "Y"
    # A radio has no keys: nothing is said about them.
    radio = make(qtbot, Feed())
    assert radio.keys_label.isHidden() and "Keyboard" not in radio.hint.text()


def test_each_bar_value_is_beside_its_bar_not_on_it(qtbot) -> None:
    feed = Feed()
    page = make(qtbot, feed, clock=lambda: feed.t)
    page.resize(760, 560)  # the console's dialog size
    page.show()
    qtbot.waitExposed(page)
    drive(page, feed, AETR, 0.1, lateral=-0.5, knob=1.0)
    for bar, value in zip(page.bars, page.values, strict=True):
        assert not bar.isTextVisible()
        assert value.text() == str(bar.value())
        assert value.isVisible() and value.width() >= value.sizeHint().width()
        assert not bar.geometry().intersects(value.geometry())
    assert page.values[0].text() == "-50" and page.values[5].text() == "100"


def test_cancel_puts_the_knob_and_every_control_back(qtbot) -> None:
    """The participant's knob was at 1 m; the set-up turns it fully clockwise (5 m) and leaves
    the throttle up; Cancel puts both back, and the held keys are let go."""
    page, sticks, clock = keyboard_page(qtbot, {"knob": -1.0, "throttle": 0.2})
    before = sticks.positions()
    assert before["knob"] == -1.0
    hold(page, clock, 0.7)
    sticks.key_down("E")
    sticks.key_down("Up")
    hold(page, clock, 3.6)  # 0.5 /s: from -1 to +0.8, as the issue saw it
    assert sticks.positions()["knob"] == pytest.approx(0.8)
    with qtbot.waitSignal(page.cancelled, timeout=2000):
        page.cancel_button.click()
    assert sticks.held == frozenset()
    assert sticks.positions() == pytest.approx(before)
    assert TransmitterMapping().map(sticks.latest(), 0.01).u[4] == pytest.approx(1.0)


def test_a_finished_set_up_and_a_closed_dialog_put_the_controls_back_too(qtbot) -> None:
    page, sticks, clock = keyboard_page(qtbot, {"knob": -1.0})
    before = sticks.positions()
    hold(page, clock, 0.7)
    for control in ("forward", "lateral", "throttle", "yaw", "knob"):
        sticks.set(**{control: 1.0})
        hold(page, clock, 0.5)
        if control not in ("throttle", "knob"):  # a stick let go; the others stay
            sticks.set(**{control: 0.0})
    assert page.setup.done, page.describe()
    with qtbot.waitSignal(page.finished, timeout=2000):
        page.save_button.click()
    assert sticks.positions() == pytest.approx(before)

    dialog = QDialog()
    qtbot.addWidget(dialog)
    inside, sticks2, _ = keyboard_page(qtbot, {"knob": -0.5})
    inside.setParent(dialog)
    QVBoxLayout(dialog).addWidget(inside)
    dialog.show()
    qtbot.waitExposed(dialog)
    start = sticks2.positions()
    sticks2.set(knob=0.82)
    dialog.reject()  # Escape or the window's close button: no Cancel click
    assert sticks2.positions() == pytest.approx(start)
