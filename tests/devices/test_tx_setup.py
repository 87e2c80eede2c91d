"""The transmitter set-up model, driven by a scripted experimenter on simulated radios whose
reports go through the real driver as bytes (issue 12: a RETA radio flies like an AETR one)."""

from __future__ import annotations

import json
import random
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest
from devices_fakes import FakeClock, FakeHid

from core.errors import ConfigError
from devices.body.mapping import TransmitterMapping
from devices.common.base import TransmitterSample
from devices.model.channels import CONTROLS, Sticks
from devices.transmitter.hid_descriptor import JoystickLayout
from devices.transmitter.setup import REST, TxSetup
from devices.transmitter.taranis import OPENTX_2_3_DESCRIPTOR, TaranisTransmitter

DT = 0.01

# EdgeTX 2.10 advanced mode, 32 buttons first then 8 axes X..Dial (see test_hid_descriptor.py)
EDGETX_210_ADVANCED = bytes.fromhex(
    "05 01 09 04 a1 01 a1 00 05 09 19 01 29 08 15 00 25 01 95 20 75 01 81 02"
    " 05 01 09 30 09 31 09 32 09 33 09 34 09 35 09 36 09 37"
    " 16 00 00 26 ff 07 75 10 95 08 81 02 c0 c0"
)


@dataclass
class Radio:
    """A simulated Taranis: which axis (and sign) each physical control drives; ``knob`` None
    when S2 is mixed onto no channel. Reports are the bytes of ``layout``."""

    order: dict[str, tuple[int, int] | None]
    descriptor: bytes = EDGETX_210_ADVANCED

    @property
    def layout(self) -> JoystickLayout:
        return JoystickLayout.from_descriptor(self.descriptor)

    def report(self, pose: dict[str, float]) -> bytes:
        axes = [0.0] * 8
        for name, v in pose.items():
            where = self.order.get(name)
            if where is not None:
                axes[where[0]] = where[1] * v
        return self._layout.encode(axes)

    def __post_init__(self) -> None:
        self._layout = self.layout


RETA = {"yaw": (0, 1), "forward": (1, 1), "throttle": (2, 1), "lateral": (3, 1), "knob": (4, 1)}
AETR = {"lateral": (0, 1), "forward": (1, 1), "throttle": (2, 1), "yaw": (3, 1), "knob": (4, 1)}


class Experimenter:
    """Does what each step asks: holds still for the rest pose, then moves the asked control
    fully and holds it until the step ends, then lets go (the throttle stays where it was put)."""

    def __init__(self, setup: TxSetup, radio: Radio, sink: Callable[[bytes], None]) -> None:
        self.setup, self.radio, self.sink = setup, radio, sink
        self.pose = {name: 0.0 for name in CONTROLS}
        self.t = 0.0
        self.moves: dict[str, float] = {"forward": 1.0, "lateral": 1.0, "throttle": 1.0}
        self.moves.update({"yaw": 1.0, "knob": 1.0})
        self.extra: dict[str, dict[str, float]] = {}  # a control that drags another along

    def send(self, seconds: float) -> None:
        for _ in range(round(seconds / DT)):
            self.t += DT
            self.sink(self.radio.report(self.pose))

    def run(self, max_s: float = 120.0) -> None:
        while not self.setup.done and not self.setup.failed and self.t < max_s:
            step = self.setup.step
            assert step is not None
            if step.control == REST:
                self.send(0.1)
                continue
            for name in ("forward", "lateral", "yaw", "knob"):
                self.pose[name] = 0.0  # self-centring sticks; the knob is turned back
            target = self.moves[step.control]
            for k in range(1, 11):  # a 0.1 s movement
                self.pose[step.control] = target * k / 10
                for other, amount in self.extra.get(step.control, {}).items():
                    self.pose[other] = amount * k / 10
                self.send(DT)
            while self.setup.step is step and not self.setup.failed and self.t < max_s:
                self.send(0.05)


def through_driver(radio: Radio, setup: TxSetup) -> tuple[Experimenter, TaranisTransmitter]:
    """Reports as bytes through a TaranisTransmitter (descriptor read from the fake device)."""
    clock = FakeClock(t=0.0)

    class Described(FakeHid):
        def get_report_descriptor(self) -> list[int]:
            return list(radio.descriptor)

    dev = Described()
    tx = TaranisTransmitter(dev, clock=clock, read_timeout_ms=0)

    def sink(report: bytes) -> None:
        clock.t = exp.t
        dev.reports.append(list(report))
        for s in tx.poll():
            setup.feed(s.t, s.axes)

    exp = Experimenter(setup, radio, sink)
    return exp, tx


def run_setup(order: dict[str, tuple[int, int] | None], **kw: object) -> TxSetup:
    setup = TxSetup(**kw)  # type: ignore[arg-type]
    radio = Radio(order)
    exp, tx = through_driver(radio, setup)
    exp.run()
    assert tx.stats.dropped == 0 and tx.stats.layout.startswith("descriptor")
    return setup


def test_a_reta_radio_flies_the_same_as_an_aetr_one_after_set_up() -> None:
    maps = {}
    for name, order in (("reta", RETA), ("aetr", AETR)):
        setup = run_setup(order)
        assert setup.done and not setup.failed
        result = setup.result()
        assert result.knob_moved and result.problems == ()
        maps[name] = result.channels
    assert maps["reta"].to_dict()["yaw"] == "X" and maps["reta"].to_dict()["lateral"] == "Rx"
    assert maps["aetr"].to_dict()["yaw"] == "Rx" and maps["aetr"].to_dict()["lateral"] == "X"
    lay = JoystickLayout.from_descriptor(EDGETX_210_ADVANCED)
    radios = {"reta": Radio(RETA), "aetr": Radio(AETR)}
    rng = random.Random(12)
    for _ in range(50):
        pose = {name: rng.uniform(-1.0, 1.0) for name in CONTROLS}
        u = {}
        for name, radio in radios.items():
            decoded = lay.decode(radio.report(pose))
            assert decoded is not None
            sticks = maps[name].sticks(decoded.axes)
            assert sticks.as_tuple() == pytest.approx(Sticks(**pose).as_tuple(), abs=1 / 1024)
            mapping = TransmitterMapping(channels=maps[name])
            u[name] = mapping.map(TransmitterSample(0.0, decoded.axes), DT).u
        np.testing.assert_allclose(u["reta"], u["aetr"], atol=1e-9)


def test_a_reversed_channel_is_found_and_inverted() -> None:
    order = dict(RETA, forward=(1, -1), knob=(7, -1))  # elevator reversed, knob on Dial, reversed
    result = run_setup(order).result()
    assert result.channels.invert == ("forward", "knob")
    assert result.detections["forward"].axis_name == "Y"
    assert result.channels.to_dict()["knob"] == "Dial"


def test_a_knob_that_never_moves_is_named() -> None:
    setup = run_setup(dict(RETA, knob=None), timeout_s=2.0)
    assert setup.done
    result = setup.result()
    assert not result.knob_moved and setup.knob_missing
    (problem,) = result.problems
    assert "knob (S2) never moved" in problem and "Ry (channel 5)" in problem
    assert result.channels.knob == 4 and "knob" not in result.detections
    assert any("never moved" in line for line in result.lines())


def test_a_diagonal_movement_is_asked_again_never_guessed() -> None:
    setup = TxSetup(timeout_s=3.0)
    radio = Radio(RETA, OPENTX_2_3_DESCRIPTOR)  # a classic 19-byte radio
    exp, _ = through_driver(radio, setup)
    exp.extra = {"forward": {"lateral": 0.9}}  # the right stick pushed up and right
    exp.run()
    assert setup.failed and setup.step is not None and setup.step.control == "forward"
    assert "forward" not in setup.detections
    setup.retry()
    exp.extra = {}
    exp.run()
    assert setup.done and setup.result().detections["forward"].axis_name == "Y"


def test_a_diagonal_movement_says_which_channels_moved_together() -> None:
    setup = TxSetup()
    setup.feed(0.0, [0.0] * 8)
    setup.feed(1.0, [0.0] * 8)
    assert setup.step is not None and setup.step.control == "forward"
    setup.feed(1.1, [0.0, 0.9, 0.0, 0.8, 0, 0, 0, 0])
    assert "Two channels moved together (Y and Rx)" in setup.message


def test_a_control_that_never_moves_fails_its_step_and_retry_starts_it_again() -> None:
    setup = TxSetup(timeout_s=1.0)
    for k in range(100):  # rest, then nothing moves
        setup.feed(k * DT, [0.0] * 8)
    assert setup.step is not None and setup.step.control == "forward" and not setup.failed
    setup.check_timeout(5.0)  # no samples came: the clock alone ends the step
    assert setup.failed and "No channel moved" in setup.message
    with pytest.raises(ConfigError, match="forward: not detected"):
        setup.result()
    setup.feed(6.0, [0.0, 1.0] + [0.0] * 6)  # ignored while failed
    assert "forward" not in setup.detections
    setup.retry()
    for k in range(40):
        setup.feed(6.0 + k * DT, [0.0, 1.0] + [0.0] * 6)
    assert setup.detections["forward"].axis == 1


def test_the_rest_pose_needs_stillness() -> None:
    setup = TxSetup(timeout_s=2.0)
    for k in range(180):
        setup.feed(k * DT, [0.1 * (k % 2)] + [0.0] * 7)  # a stick jittering by 0.1
    assert setup.rest is None and setup.step is not None and setup.step.control == REST
    for k in range(30):
        setup.feed(1.8 + k * DT, [0.2] + [0.0] * 7)
    assert setup.failed and "never held still" in setup.message  # 2 s without 0.5 s still...
    setup.retry()
    for k in range(60):
        setup.feed(3.0 + k * DT, [0.2] + [0.0] * 7)
    assert setup.rest == pytest.approx((0.2,) + (0.0,) * 7)  # ... and now it held still


def test_restart_forgets_everything() -> None:
    setup = run_setup(RETA)
    setup.restart()
    assert setup.index == 0 and setup.rest is None and setup.detections == {}


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"threshold": 0.0}, "transmitter.setup.threshold"),
        ({"threshold": 1.5}, "transmitter.setup.threshold"),
        ({"hold_s": float("nan")}, "transmitter.setup.hold_s"),
        ({"ambiguity": 1.0}, "transmitter.setup.ambiguity"),
        ({"timeout_s": -1}, "transmitter.setup.timeout_s"),
    ],
)
def test_bad_parameters_name_the_field(kw: dict, field: str) -> None:
    with pytest.raises(ConfigError) as err:
        TxSetup(**kw)
    assert err.value.field == field


def test_a_sample_must_have_8_axes() -> None:
    with pytest.raises(ValueError, match="8 axes"):
        TxSetup().feed(0.0, [0.0] * 5)


class TimedRadio(FakeHid):
    """A radio whose controls follow a script in time (a FakeClock the CLI reads): one second
    of rest, then each control of ``order`` moved in turn for a second; every report read
    advances the clock by 10 ms, and every other read is empty (so each poll ends)."""

    def __init__(
        self,
        clock: FakeClock,
        order: dict[str, tuple[int, int] | None],
        script: tuple[str, ...] = CONTROLS,
    ) -> None:
        super().__init__()
        self.clock = clock
        self.radio = Radio(order)
        self.script = script
        self.flip = False

    def get_report_descriptor(self) -> list[int]:
        return list(self.radio.descriptor)

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]:
        self.flip = not self.flip
        if self.flip:
            return []
        self.clock.advance(DT)
        phase = int(self.clock.t)  # 0 rest, then one control of the script a second
        pose = {name: 0.0 for name in CONTROLS}
        done = self.script[: max(0, phase - 1)]
        if "throttle" in done:
            pose["throttle"] = 1.0  # stays up
        if 1 <= phase <= len(self.script):
            pose[self.script[phase - 1]] = 1.0
        return list(self.radio.report(pose))


def test_cli_setup_prints_the_map_and_saves_it_keeping_the_rest_of_the_file(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path
) -> None:
    import devices.transmitter.taranis
    from app.cli import main
    from app.commands import devices_transmitter
    from study.labsettings import load

    clock = FakeClock(t=0.0)
    monkeypatch.setattr(devices_transmitter, "_now", clock)
    monkeypatch.setattr(
        devices.transmitter.taranis, "open_taranis", lambda: TimedRadio(clock, RETA)
    )
    lab = tmp_path / "lab.toml"
    lab.write_text('results_root = "data"\n\n[devices.imu]\nport = "COM5"\n')
    assert main(["devices", "transmitter", "--setup", "--save", str(lab)]) == 0
    out, err = capsys.readouterr()
    assert "[2/6] Push the right stick fully forward" in out
    assert "-> Y (channel 2), normal" in out and "-> X (channel 1), normal" in out
    assert "yaw       axis X      (channel 1)" in out
    assert "descriptor: 20 bytes, 32 buttons" in err and "saved to" in err
    settings = load(lab)
    assert settings.devices.transmitter.channels.to_dict() == {
        "forward": "Y",
        "lateral": "Rx",
        "throttle": "Z",
        "yaw": "X",
        "knob": "Ry",
        "invert": [],
        "mode": 2,
    }
    assert settings.results_root == "data" and settings.devices.imu.port == "COM5"
    # a reading through the saved map: the RETA radio's right stick pushed right
    pose = dict.fromkeys(CONTROLS, 0.0)
    pose["lateral"] = 0.5
    report = Radio(RETA, OPENTX_2_3_DESCRIPTOR).report(pose)
    monkeypatch.setattr(devices.transmitter.taranis, "open_taranis", lambda: FakeHid([report]))
    argv = ["devices", "transmitter", "--settings", str(lab), "--seconds", "0.05", "--json"]
    assert main(argv) == 0
    (row,) = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert (row["lateral"], row["yaw"], row["forward"]) == (0.5, 0.0, 0.0)


def test_cli_setup_names_a_knob_that_never_moves_and_fails_on_a_dead_stick(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path
) -> None:
    import devices.transmitter.taranis
    from app.cli import main
    from app.commands import devices_transmitter

    clock = FakeClock(t=0.0)
    monkeypatch.setattr(devices_transmitter, "_now", clock)
    monkeypatch.setattr(
        devices.transmitter.taranis,
        "open_taranis",
        lambda: TimedRadio(clock, dict(RETA, knob=None)),
    )
    args = ["devices", "transmitter", "--setup", "--step-timeout", "2", "--json"]
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert doc["knob_moved"] is False and "knob (S2) never moved" in doc["problems"][0]
    clock.t = 0.0
    monkeypatch.setattr(  # the experimenter pushes forward, then nothing more
        devices.transmitter.taranis, "open_taranis", lambda: TimedRadio(clock, RETA, ("forward",))
    )
    lab = tmp_path / "lab.toml"
    assert main([*args, "--save", str(lab)]) == 1
    err = capsys.readouterr().err
    assert "error: transmitter set-up, lateral: No channel moved" in err
    assert not lab.exists()  # nothing saved
    assert main(["devices", "transmitter", "--save", str(lab)]) == 1
    assert "--save needs --setup" in capsys.readouterr().err
