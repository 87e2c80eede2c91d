"""The transmitter set-up page: prompts, live bars, the map found, saving it to the lab settings,
a knob that never moves, a step that times out, a save that fails."""

from __future__ import annotations

from pathlib import Path

import pytest

from devices.base import TransmitterSample
from devices.taranis import CONTROLS, ChannelMap
from devices.tx_setup import TxSetup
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
