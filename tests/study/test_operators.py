"""Synthetic operators (devices.twins.operators) through the real device twins and mappings: the
transmitter's thumbs leave idle controls alone, the body's lean lowers the hands past the
height deadzone at the paper's lean angles, and one shared operator delivers the same commands
through both interfaces (the ``none`` effects)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from core.errors import ConfigError
from devices.body.mapping import BodyMapping, BodyMappingConfig, TransmitterMapping, normalize
from devices.model.channels import ChannelMap
from devices.twins.operators import Operator, OperatorModel
from devices.twins.simulated import (
    HUMAN_DEADBAND,
    FilteredTransmitterMapping,
    SyntheticBodyParticipant,
    SyntheticTransmitterParticipant,
    VirtualClock,
    device_value,
    lean_hand_drop,
    synthetic_ranges,
)
from study.analysis.metrics import co_change, normalise_commands
from study.synthetic.effects import DEFAULT_TRANSMITTER

DT = 0.01


class ScriptedPlanner:
    """A planner whose wish is a function of the clock's time (no swarm is simulated here)."""

    def __init__(self, wish, clock: VirtualClock) -> None:  # wish(t) -> [fwd, lat, vert, yaw, rho]
        self.wish = wish
        self.clock = clock

    def command(self, state: object) -> np.ndarray:
        return np.array(self.wish(self.clock()), dtype=float)

    def reset(self) -> None:
        pass


def _tx(wish, model: OperatorModel = DEFAULT_TRANSMITTER, **kw):
    clock = VirtualClock()
    planner = ScriptedPlanner(wish, clock)
    op = Operator(model, planner, seed=3, dt=DT)
    tx = SyntheticTransmitterParticipant(planner, clock=clock, dt=DT, operator=op, **kw)
    return tx, op, clock


def _fly(source, clock, ticks: int) -> list:
    out = []
    for _ in range(ticks):
        source.observe(None)
        out.append(source.latest())
        clock.advance(DT)
    return out


def test_the_transmitter_operators_idle_knob_and_throttle_never_move() -> None:
    # The wish changes speed and heading all the time but never the height or the spacing.
    def wish(t: float) -> list[float]:
        return [4.0 + 3.0 * math.sin(t), 2.0 * math.cos(0.7 * t), 0.0, 20 * math.sin(0.5 * t), 3.0]

    tx, op, clock = _tx(wish)
    samples = _fly(tx, clock, 3000)
    ch = ChannelMap()
    raw_throttle = {s.raw[ch.throttle] for s in samples}
    raw_knob = {s.raw[ch.knob] for s in samples}
    assert len(raw_throttle) == 1 and len(raw_knob) == 1  # the same HID counts in 3000 reports
    assert len({s.raw[ch.forward] for s in samples}) > 20  # while the right thumb works
    assert op.corrections > 10 and op.switches == 0


def test_the_thumb_holds_a_set_throttle_and_the_knob_releases_the_right_stick() -> None:
    # Climb for 2 s, then hold the height; at 6 s the spacing must shrink.
    def wish(t: float) -> list[float]:
        return [5.0, 0.0, 3.0 if t < 2.0 else 0.0, 0.0, 3.0 if t < 6.0 else 1.5]

    tx, op, clock = _tx(wish)
    samples = _fly(tx, clock, 1000)
    mapping = TransmitterMapping()
    u = np.array([mapping.map(s, DT).u for s in samples])
    ch = ChannelMap()
    throttle = [s.raw[ch.throttle] for s in samples]
    # Bursts, then holding: after the thumb put the throttle back, its counts stay put.
    settled = next(i for i in range(300, 1000) if len(set(throttle[i : i + 50])) == 1)
    assert len(set(throttle[settled:])) == 1
    assert abs(u[settled:, 2]).max() < 1.0  # near level, held
    # The knob turned (spacing reached ~1.5 m) after 6 s; while the right thumb was away the
    # forward stick sprang back to centre, and it never moved together with the knob.
    assert u[-1, 4] == pytest.approx(1.5, abs=0.7)
    t_knob = np.flatnonzero(np.abs(np.diff(u[:, 4])) > 0)
    assert t_knob.size and t_knob[0] > 600
    window = u[600 : t_knob[-1] + 1, 0]
    assert window.min() == 0.0  # forward released during the knob turn
    assert op.switches >= 1


def test_the_integral_operator_moves_every_command_at_once() -> None:
    model = OperatorModel(noise=0.0)

    def wish(t: float) -> list[float]:
        return [
            3 + 2 * math.sin(t),
            2 * math.sin(1.3 * t),
            4 * math.cos(t),
            10 * math.sin(t),
            3 + math.sin(t),
        ]

    clock = VirtualClock()
    op = Operator(model, ScriptedPlanner(wish, clock), seed=1, dt=DT)
    cs = []
    for _ in range(600):
        cs.append(list(op.step(None)))
        clock.advance(DT)
    cs = np.array(cs)
    rates = np.abs(np.diff(cs, axis=0)) / DT
    assert (rates[100:] > 0.05).all(axis=1).mean() > 0.6  # all five change together
    assert op.switches == 0


def test_device_value_is_continuous_and_the_mapping_reads_the_same_command() -> None:
    lo, mid, hi, dz = -20.0, 0.0, 30.0, 5.0
    cs = np.linspace(-1, 1, 4001)
    q = np.array([device_value(c, lo, mid, hi, dz) for c in cs])
    assert np.abs(np.diff(q)).max() < 0.1  # no jump across the deadzone
    out = np.array([normalize(v, lo, mid, hi, dz) for v in q])
    small = np.abs(cs) <= HUMAN_DEADBAND
    assert (out[small] == 0).all()
    big = np.abs(cs) >= 2 * HUMAN_DEADBAND
    np.testing.assert_allclose(out[big], cs[big], atol=1e-9)


@pytest.mark.parametrize("lean_deg", [15.0, 20.0, 25.0])
def test_the_lean_moves_the_vertical_command_past_its_deadzone(lean_deg: float) -> None:
    """Table I's sagittal span is 56.4 deg on average, more than half of it forward: for this
    participant (38 deg forward, a typical one) leans of 15-25 deg are cruising postures. Held
    with level hands wanted, the coupling lowers the hands past the 0.05 m deadzone and the
    body mapping delivers a descent; without the coupling, or with hand height measured
    relative to the torso, it does not."""
    ranges = synthetic_ranges(7)
    dz = BodyMappingConfig().deadzone_torso_deg
    c_fwd = (lean_deg - dz) / (ranges.theta_plus - dz)
    assert 0 < c_fwd < 1
    drops = []
    for coupling, relative in ((0.4, False), (0.0, False), (0.4, True)):
        model = OperatorModel(noise=0.0, coupling=coupling)
        clock = VirtualClock()
        planner = ScriptedPlanner(lambda t: [10.0 * c_fwd, 0.0, 0.0, 0.0, 3.0], clock)
        cfg = BodyMappingConfig(hand_height_relative_to_torso=relative)
        op = Operator(model, planner, seed=0, dt=DT)
        body = SyntheticBodyParticipant(
            planner, ranges, mapping=cfg, clock=clock, dt=DT, operator=op
        )
        mapping = BodyMapping(ranges, cfg)
        out = [mapping.map(s, DT) for s in _fly(body, clock, 300)]
        u = out[-1].u
        assert u[0] == pytest.approx(10.0 * c_fwd, rel=0.02)
        drops.append(u[2])
    coupled, uncoupled, relative = drops
    assert coupled < -0.05  # a descent, past the height deadzone
    assert uncoupled == 0.0 and relative == 0.0
    hand_drop = 0.4 * lean_hand_drop(lean_deg, 0.0, OperatorModel().hand_reach_m, 0.5)
    assert hand_drop > BodyMappingConfig().deadzone_height_m


def test_one_shared_operator_delivers_the_same_commands_through_both_interfaces() -> None:
    """The ``none`` effects: the same integral operator (same seed, same wish) on the body
    (postures, the body mapping's filter) and on the transmitter (sticks, HID reports, read
    through the same filter) delivers the same commands, up to the sticks' 11-bit counts."""
    ranges = synthetic_ranges(2)
    model = dataclasses.replace(OperatorModel(), coupling=0.0)

    def wish(t: float) -> list[float]:
        return [4 + 3 * math.sin(0.8 * t), 3 * math.sin(0.5 * t), 2 * math.cos(0.3 * t),
                15 * math.sin(0.4 * t), 3 + 1.5 * math.sin(0.2 * t)]  # fmt: skip

    clock_b, clock_t = VirtualClock(), VirtualClock()
    pb, pt = ScriptedPlanner(wish, clock_b), ScriptedPlanner(wish, clock_t)
    body = SyntheticBodyParticipant(
        pb, ranges, clock=clock_b, dt=DT, operator=Operator(model, pb, seed=9, dt=DT)
    )
    tx = SyntheticTransmitterParticipant(
        pt, clock=clock_t, dt=DT, operator=Operator(model, pt, seed=9, dt=DT)
    )
    bm = BodyMapping(ranges)
    tm = FilteredTransmitterMapping(BodyMappingConfig().smoothing_tau_s)
    ub = np.array([bm.map(s, DT).u for s in _fly(body, clock_b, 2000)])
    ut = np.array([tm.map(s, DT).u for s in _fly(tx, clock_t, 2000)])
    scale = np.array([10.0, 10.0, 10.0, 48.0, 4.0])
    err = np.abs(ub - ut)[50:] / scale
    assert np.median(err) < 0.002 and err.max() < 0.01
    assert np.abs(ub[50:, :4]).max(axis=0).min() > 0.5  # and the commands did move
    # ... and so the same command measures (the co-change threshold is a rate).
    t = np.arange(len(ub)) * DT
    cb, ct = co_change(t, normalise_commands(ub)), co_change(t, normalise_commands(ut))
    for key, v in cb.change_pct.items():
        assert v == pytest.approx(ct.change_pct[key], abs=1.5), key
    assert cb.multi_dof_pct == pytest.approx(ct.multi_dof_pct, abs=1.5)


def test_operator_models_are_validated_naming_the_field() -> None:
    with pytest.raises(ConfigError, match="style"):
        OperatorModel(style="telepathic")
    with pytest.raises(ConfigError, match="reaction_s"):
        OperatorModel(reaction_s=-0.1)
    with pytest.raises(ConfigError, match="coupling"):
        OperatorModel(coupling=1.5)
    with pytest.raises(ConfigError, match="speed"):
        OperatorModel(speed=float("nan"))
    with pytest.raises(ConfigError, match="knob_thumb"):
        OperatorModel(knob_thumb="nose")
    with pytest.raises(ConfigError, match="gate_speed"):
        OperatorModel(gate_speed=0.0)


def test_the_thumb_returns_from_the_knob_and_pushes_even_a_small_forward_wish() -> None:
    # A forward wish below the stick tolerance (0.8 m/s < 0.09 x 10 m/s): the thumb leaves it
    # alone until the spacing must change; the stick springs back while the thumb turns the
    # knob, and once the spacing is set the thumb goes back and pushes forward again, so the
    # swarm does not stall at a small wish (as before a gate).
    def wish(t: float) -> list[float]:
        return [0.8 if t < 1.0 else 1.5 if t < 3.0 else 0.8, 0.0, 0.0, 0.0, 3.0 if t < 3 else 1.5]

    # Exact landings (noise 0): the test is about where the thumb goes, not its aim.
    tx, op, clock = _tx(wish, dataclasses.replace(DEFAULT_TRANSMITTER, noise=0.0))
    samples = _fly(tx, clock, 800)
    mapping = TransmitterMapping()
    u = np.array([mapping.map(s, DT).u for s in samples])
    t_knob = np.flatnonzero(np.abs(np.diff(u[:, 4])) > 0)
    assert t_knob.size and t_knob[0] > 300
    assert u[t_knob[0], 0] == 0.0  # forward released while the thumb is on the knob
    after = u[t_knob[-1] + 1 :, 0]
    assert after[-1] > 0.1  # pushed again at the small wish
    assert u[-1, 4] == pytest.approx(1.5, abs=0.7)
    assert op.switches >= 2  # stick -> knob -> stick


def test_the_gate_speed_is_the_planners_gate_speed_factor(tmp_path) -> None:
    import json

    from sim.course import load_course
    from study.synthetic.demo import draw_traits, fly_synthetic_run
    from study.synthetic.effects import paper

    fx = paper()
    fx = dataclasses.replace(
        fx, transmitter=dataclasses.replace(fx.transmitter, gate_speed=0.3, gate_margin_m=1.7)
    )
    flown = fly_synthetic_run(
        tmp_path / "r", load_course("practice"), "transmitter", draw_traits(1, 1, fx), seed=4,
        effects=fx, kind="free_practice", free_practice_s=0.5,
    )  # fmt: skip
    pilot = json.loads((flown.run_dir / "meta.json").read_text())["pilot"]
    cruise = fx.transmitter.speed
    assert pilot["gate_speed_factor"] == pytest.approx(pilot["speed_factor"] * 0.3 / cruise)
    assert pilot["gate_margin_m"] == 1.7  # the planner's clearance at the gates


def test_a_wider_gate_margin_plans_a_tighter_swarm_through_the_gate() -> None:
    """The margin is the planner's clearance: the spacing it plans at a gate shrinks with it
    (a person who keeps more room squeezes the formation more), down to the spacing's floor."""
    from sim.config import RHO_MIN
    from sim.pilot import PilotSettings, _gate_rho

    rhos = [_gate_rho(4.0, 4.0, PilotSettings(clearance=m), 15) for m in (0.5, 1.0, 1.4, 1.8)]
    assert rhos == sorted(rhos, reverse=True) and rhos[0] > rhos[-1]
    assert _gate_rho(2.0, 2.0, PilotSettings(clearance=1.0), 15) == RHO_MIN
    with pytest.raises(ConfigError, match="gate_margin_m"):
        OperatorModel(gate_margin_m=-0.1)
