"""Simulated devices: virtual sticks, and synthetic participants whose device signals map back
through the real mappings to the command they wanted."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from devices_fakes import FakeClock

from core.errors import ConfigError
from devices.body.mapping import BodyMapping, BodyMappingConfig, TransmitterMapping
from devices.model.channels import ChannelMap
from devices.twins.simulated import (
    STICKS_STATE_NAME,
    SyntheticBodyParticipant,
    SyntheticTransmitterParticipant,
    VirtualSticks,
    synthetic_ranges,
)


class ConstantPilot:
    def __init__(self, u: list[float]) -> None:
        self.u = np.array(u, dtype=float)
        self.resets = 0

    def command(self, state: object) -> np.ndarray:
        return self.u.copy()

    def reset(self) -> None:
        self.resets += 1


def test_held_keys_deflect_sticks_that_spring_back_when_released() -> None:
    clock = FakeClock(t=0.0)
    vs = VirtualSticks(clock=clock)
    vs.key_down("W")
    vs.key_down("A")
    # A ramp, not a step: 0.4 s to half deflection, 0.8 s to full.
    clock.advance(0.05)
    assert vs.sticks().forward == pytest.approx(0.0625)
    clock.advance(0.35)
    assert vs.sticks().forward == pytest.approx(0.5) and vs.sticks().lateral == pytest.approx(-0.5)
    clock.advance(1.0)
    assert vs.sticks().forward == 1.0
    vs.key_up("W")
    clock.advance(0.1)
    assert vs.sticks().forward == pytest.approx(0.6)  # springs back at 4 /s
    clock.advance(1.0)
    assert vs.sticks().forward == 0.0


def test_neutral_lets_go_of_every_key_and_centres_sticks_and_throttle() -> None:
    clock = FakeClock(t=0.0)
    vs = VirtualSticks(clock=clock)
    for key in ("W", "Right", "Up", "E"):
        vs.key_down(key)
    clock.advance(2.0)
    before = vs.sticks()
    assert before.forward == 1.0 and before.throttle == 1.0 and before.yaw == 1.0
    vs.neutral()
    assert vs.held == frozenset()
    clock.advance(1.0)  # the keys' releases never arrive: nothing moves any more
    s = vs.sticks()
    assert (s.forward, s.lateral, s.throttle, s.yaw) == (0.0, 0.0, 0.0, 0.0)
    assert s.knob == before.knob  # a spacing setting, not a motion: it stays


def test_throttle_and_knob_do_not_self_centre() -> None:
    clock = FakeClock(t=0.0)
    vs = VirtualSticks(clock=clock)
    vs.key_down("Up")
    vs.key_down("E")
    clock.advance(0.5)
    vs.key_up("Up")
    vs.key_up("E")
    clock.advance(5.0)
    s = vs.sticks()
    assert s.throttle == pytest.approx(0.3) and s.knob == pytest.approx(0.25)
    vs.key_down("Space")
    assert vs.sticks().throttle == 0.0


def test_mouse_set_controls_feed_the_transmitter_mapping() -> None:
    vs = VirtualSticks(channels=ChannelMap(forward="Rz"), clock=FakeClock())
    vs.set(forward=1.0, yaw=-1.0, knob=1.0)
    m = TransmitterMapping(channels=ChannelMap(forward="Rz"))
    u = m.map(vs.latest(), 0.01).u
    assert u.tolist() == pytest.approx([10.0, 0.0, 0.0, -48.0, 5.0])
    vs.release("forward")
    with pytest.raises(ValueError, match="unknown control"):
        vs.set(pitch=1.0)


WANTED = [
    [6.0, -2.5, 1.5, 20.0, 2.2],
    [-4.0, 3.0, -7.0, -40.0, 4.6],
    [0.0, 0.0, 0.0, 0.0, 3.0],
    [10.0, 10.0, -10.0, 48.0, 1.0],
]


@pytest.mark.parametrize("u", WANTED)
def test_synthetic_body_signals_map_back_to_the_wanted_command(u: list[float]) -> None:
    ranges = synthetic_ranges(4)
    cfg = BodyMappingConfig(smoothing_tau_s=0.0)
    p = SyntheticBodyParticipant(
        ConstantPilot(u), ranges, mapping=cfg, noise=0.0, lag_s=0.0, motor_tau_s=0.0,
        coupling=0.0, clock=FakeClock(),
    )  # fmt: skip
    p.observe(None)
    sample = p.latest()
    assert sample is not None
    got = BodyMapping(ranges, cfg).map(sample, 0.01).u
    assert got == pytest.approx(u, abs=1e-6)


@pytest.mark.parametrize("u", WANTED)
def test_synthetic_transmitter_sticks_map_back_to_the_wanted_command(u: list[float]) -> None:
    p = SyntheticTransmitterParticipant(
        ConstantPilot(u), noise=0.0, lag_s=0.0, motor_tau_s=0.0, clock=FakeClock()
    )
    p.observe(None)
    sample = p.latest()
    assert sample is not None and len(sample.raw) == 8  # decoded from a 19-byte HID report
    got = TransmitterMapping().map(sample, 0.01).u
    # 11-bit axes: one count is 1/1024 of half travel
    tol = np.array([10, 10, 10, 48, 2]) * (1 / 1024) / 0.95 * 1.01
    assert np.all(np.abs(got - np.array(u)) <= tol)


def test_leaning_forward_lowers_the_hands_by_the_coupling() -> None:
    ranges = dataclasses.replace(synthetic_ranges(4), theta_plus=40.0)
    cfg = BodyMappingConfig(smoothing_tau_s=0.0)
    lean = [10.0, 0.0, 0.0, 0.0, 3.0]  # a full forward lean: 40 deg drops the hands 0.117 m

    def vertical(coupling: float, config: BodyMappingConfig) -> float:
        p = SyntheticBodyParticipant(
            ConstantPilot(lean), ranges, mapping=config, noise=0.0, lag_s=0.0,
            motor_tau_s=0.0, coupling=coupling, clock=FakeClock(),
        )  # fmt: skip
        p.observe(None)
        return float(BodyMapping(ranges, config).map(p.latest(), 0.01).u[2])

    assert vertical(0.0, cfg) == 0.0
    assert vertical(1.0, cfg) < vertical(0.5, cfg) < 0.0  # an unintended descent
    relative = BodyMappingConfig(smoothing_tau_s=0.0, hand_height_relative_to_torso=True)
    assert vertical(1.0, relative) == pytest.approx(0.0, abs=1e-9)


def test_lag_delays_the_command_by_whole_ticks() -> None:
    pilot = ConstantPilot([0.0, 0.0, 0.0, 0.0, 3.0])
    p = SyntheticTransmitterParticipant(
        pilot, noise=0.0, lag_s=0.05, motor_tau_s=0.0, clock=FakeClock()
    )
    m = TransmitterMapping()
    p.observe(None)
    pilot.u = np.array([10.0, 0.0, 0.0, 0.0, 3.0])
    seen = []
    for _ in range(7):
        p.observe(None)
        seen.append(m.map(p.latest(), 0.01).u[0])
    assert seen[:5] == [0.0] * 5 and seen[5] == pytest.approx(10.0, abs=0.02)


def test_noise_wanders_but_stays_small_and_is_seeded() -> None:
    def run(seed: int) -> np.ndarray:
        p = SyntheticTransmitterParticipant(
            ConstantPilot([5.0, 0, 0, 0, 3.0]), seed=seed, clock=FakeClock()
        )
        out = []
        for _ in range(300):
            p.observe(None)
            out.append(p.latest().axes[1])  # type: ignore[union-attr]
        return np.array(out)

    a, b, c = run(1), run(1), run(2)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert 0.0 < a.std() < 0.05


def test_a_paused_device_stops_refreshing_its_sample() -> None:
    clock = FakeClock(t=0.0)
    p = SyntheticBodyParticipant(ConstantPilot([0, 0, 0, 0, 3.0]), synthetic_ranges(0), clock=clock)
    p.observe(None)
    p.imu.paused = True
    clock.advance(0.5)
    p.observe(None)
    s = p.latest()
    assert s is not None and s.t_imu == 0.0 and s.t_head == 0.5 and s.t == 0.0


def test_participant_settings_are_validated() -> None:
    with pytest.raises(ConfigError, match=r"participant\.coupling"):
        SyntheticBodyParticipant(ConstantPilot([0, 0, 0, 0, 3]), synthetic_ranges(0), coupling=2.0)
    with pytest.raises(ValueError, match="report length"):
        SyntheticTransmitterParticipant(ConstantPilot([0, 0, 0, 0, 3]), report_length=12)


def test_filtered_transmitter_mapping_smooths_the_decoded_commands_like_the_body() -> None:
    from devices.common.base import TransmitterSample
    from devices.model.channels import Sticks
    from devices.transmitter.taranis import decode_report, encode_report
    from devices.twins.simulated import FilteredTransmitterMapping

    ch = ChannelMap()

    def sample(fwd: float) -> TransmitterSample:
        rep = decode_report(encode_report(ch.axes(Sticks(fwd, 0.0, 0.0, 0.0, 0.0)), length=19))
        assert rep is not None
        return TransmitterSample(0.0, rep.axes, rep.buttons, rep.raw)

    plain = TransmitterMapping()
    same = FilteredTransmitterMapping(0.0)
    for v in (0.0, 0.5, -0.3):
        np.testing.assert_array_equal(same.map(sample(v), 0.01).u, plain.map(sample(v), 0.01).u)
    f = FilteredTransmitterMapping(0.25)
    assert f.map(sample(0.0), 0.01).u[0] == 0.0  # starts at the first command
    target = plain.map(sample(1.0), 0.01).u[0]
    out = [f.map(sample(1.0), 0.01) for _ in range(25)]
    assert out[-1].u[0] == pytest.approx(target * (1 - np.exp(-1.0)), rel=1e-9)  # one tau
    assert out[-1].q[0] == pytest.approx(0.5 + out[-1].u[0] / 20.0)
    f.reset(np.array([2.0, 0, 0, 0, 3.0]))
    assert f.map(sample(0.0), 0.01).u[0] == pytest.approx(2.0 * np.exp(-0.04))
    assert f.describe()["smoothing_tau_s"] == 0.25
    with pytest.raises(ConfigError, match="transmitter_smoothing_s"):
        FilteredTransmitterMapping(-1.0)


# ---- the knob and throttle survive a restart ----------------------------------------------------
def _spacing(vs: VirtualSticks) -> float:
    """The target spacing (m) the transmitter mapping makes of the sticks now."""
    return float(TransmitterMapping().map(vs.latest(), 0.01).u[4])


def test_the_knob_and_throttle_are_where_they_were_after_a_restart(tmp_path) -> None:
    """The participant turned the knob to 1 m and left the throttle up; the console restarts
    (a new VirtualSticks on the same state file): the spacing is still 1 m, not the middle's
    3 m, and the throttle is where it was; the self-centering sticks start centred."""
    state = tmp_path / STICKS_STATE_NAME
    clock = FakeClock(t=0.0)
    vs = VirtualSticks(clock=clock, state_file=state)
    assert vs.restored is None and _spacing(vs) == pytest.approx(3.0)
    vs.key_down("Q")  # knob anticlockwise
    vs.key_down("Up")
    vs.key_down("W")
    clock.advance(2.5)
    vs.key_up("Q")
    vs.key_up("Up")
    assert _spacing(vs) == pytest.approx(1.0)
    throttle = vs.sticks().throttle
    assert throttle == pytest.approx(1.0)
    saved = json.loads(state.read_text())
    assert saved["controls"] == {"throttle": 1.0, "knob": -1.0}
    assert not [p for p in tmp_path.iterdir() if p.name != STICKS_STATE_NAME]  # no temp files

    again = VirtualSticks(clock=FakeClock(t=100.0), state_file=state)  # the restart
    assert again.restored == {"throttle": 1.0, "knob": -1.0}
    assert _spacing(again) == pytest.approx(1.0)
    s = again.sticks()
    assert s.throttle == pytest.approx(throttle) and (s.forward, s.lateral, s.yaw) == (0, 0, 0)


def test_a_run_start_saves_the_knob_and_centres_the_throttle_for_the_next_start(tmp_path):
    state = tmp_path / "console" / STICKS_STATE_NAME  # the folder is made when needed
    clock = FakeClock(t=0.0)
    vs = VirtualSticks(clock=clock, state_file=state)
    vs.key_down("E")
    vs.key_down("Up")
    clock.advance(1.0)
    vs.neutral()  # run start: the keys' releases never arrive
    knob = vs.sticks().knob
    assert knob == pytest.approx(0.5)
    restarted = VirtualSticks(clock=FakeClock(), state_file=state)
    assert restarted.sticks().knob == pytest.approx(knob)
    assert restarted.sticks().throttle == 0.0
    # The mouse and restore() are saved too; a position the file holds is not written again.
    restarted.set(knob=-0.25)
    assert VirtualSticks(clock=FakeClock(), state_file=state).sticks().knob == -0.25
    stamp = state.read_bytes()
    restarted.save()
    assert state.read_bytes() == stamp


def test_a_knob_press_cut_short_by_a_kill_restarts_from_the_last_rest(tmp_path) -> None:
    state = tmp_path / STICKS_STATE_NAME
    clock = FakeClock(t=0.0)
    vs = VirtualSticks(clock=clock, state_file=state)
    vs.set(knob=-1.0)
    vs.key_down("E")
    clock.advance(1.0)
    assert vs.sticks().knob == pytest.approx(-0.5)  # held when the process dies
    assert VirtualSticks(clock=FakeClock(), state_file=state).sticks().knob == -1.0


@pytest.mark.parametrize(
    "content",
    ['{"controls": {"knob": 3.0, "throttle": 0.0}}', '{"controls": {"knob": "x"}}', "{not json"],
)
def test_a_state_file_without_a_valid_position_is_logged_and_the_sticks_start_at_rest(
    tmp_path, caplog, content
) -> None:
    state = tmp_path / STICKS_STATE_NAME
    state.write_text(content)
    with caplog.at_level("WARNING", logger="devices.twins.simulated"):
        vs = VirtualSticks(clock=FakeClock(), state_file=state)
    assert vs.restored is None and vs.sticks().knob == 0.0
    assert str(state) in caplog.text and "start at rest" in caplog.text


def test_without_a_state_file_nothing_is_written(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    vs = VirtualSticks(clock=FakeClock())
    vs.set(knob=0.5)
    vs.neutral()
    vs.save()
    assert list(tmp_path.iterdir()) == []


def test_positions_and_restore_put_every_control_back() -> None:
    clock = FakeClock(t=0.0)
    vs = VirtualSticks(clock=clock)
    vs.set(knob=0.2, throttle=-0.4)
    vs.release()
    before = vs.positions()
    vs.key_down("E")
    vs.key_down("W")
    clock.advance(2.0)
    assert vs.positions()["knob"] == 1.0
    vs.restore(before)
    assert vs.held == frozenset()
    clock.advance(1.0)
    assert vs.positions() == before
    with pytest.raises(ValueError, match="unknown control"):
        vs.restore({"pitch": 0.0})
