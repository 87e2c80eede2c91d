"""The mappings: paper eq. 2 on its properties, then the body and transmitter mappings."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from core.errors import ConfigError
from devices.body.calibration import CalibrationError, CalibrationRanges
from devices.body.mapping import (
    BodyMapping,
    BodyMappingConfig,
    TransmitterMapping,
    TransmitterMappingConfig,
    command_unit,
    denormalize,
    normalize,
    torso_hand_drop,
)
from devices.common.base import BodySample, TransmitterSample
from devices.model.channels import ChannelMap, Sticks

finite = st.floats(-1e3, 1e3, allow_nan=False)


@st.composite
def params(draw: st.DrawFn) -> tuple[float, float, float, float]:
    """(lower, neutral, upper, deadzone) with lower < neutral - d and upper > neutral + d."""
    neutral = draw(st.floats(-100, 100))
    d = draw(st.floats(0, 20))
    below = draw(st.floats(0.01, 100))
    above = draw(st.floats(0.01, 100))
    return neutral - d - below, neutral, neutral + d + above, d


@given(p=params(), q=finite)
def test_range(p: tuple, q: float) -> None:
    assert -1.0 <= normalize(q, *p) <= 1.0


@given(p=params(), a=finite, b=finite)
def test_monotonic(p: tuple, a: float, b: float) -> None:
    lo, hi = min(a, b), max(a, b)
    assert normalize(lo, *p) <= normalize(hi, *p)


@given(p=params(), x=st.floats(-1, 1))
def test_zero_in_the_deadzone(p: tuple, x: float) -> None:
    _lower, neutral, _upper, d = p
    assert normalize(neutral + x * d, *p) == 0.0


@given(p=params(), eps=st.floats(1e-9, 1e-3))
def test_continuous_at_the_deadzone_edges(p: tuple, eps: float) -> None:
    lower, neutral, upper, d = p
    q_u, q_l = neutral + d, neutral - d
    above, below = q_u + eps, q_l - eps
    # the output leaves zero at the slope of its side: no jump at the edge
    assert 0.0 <= normalize(above, *p) <= (above - q_u) / (upper - q_u) * (1 + 1e-12)
    assert 0.0 >= normalize(below, *p) >= (below - q_l) / (q_l - lower) * (1 + 1e-12)
    assert normalize(q_u, *p) == 0.0 and normalize(q_l, *p) == 0.0


@given(p=params(), other=st.floats(0.01, 100), q=finite)
def test_each_side_scales_separately(p: tuple, other: float, q: float) -> None:
    lower, neutral, upper, d = p
    # changing the lower extreme never changes the upper side, and vice versa
    if q > neutral:
        assert normalize(q, neutral - d - other, neutral, upper, d) == normalize(q, *p)
    else:
        assert normalize(q, lower, neutral, neutral + d + other, d) == normalize(q, *p)


@given(p=params(), q=finite)
def test_exactly_equation_2(p: tuple, q: float) -> None:
    lower, neutral, upper, d = p
    q_l, q_u = neutral - d, neutral + d
    if q < q_l:
        want = max(-1.0, (q - q_l) / (q_l - lower))
    elif q > q_u:
        want = min(1.0, (q - q_u) / (upper - q_u))
    else:
        want = 0.0
    assert normalize(q, *p) == want


@given(p=params())
def test_extremes_map_to_one(p: tuple) -> None:
    lower, _neutral, upper, _d = p
    assert normalize(upper, *p) == pytest.approx(1.0)
    assert normalize(lower, *p) == pytest.approx(-1.0)


@given(p=params(), c=st.floats(-1, 1))
def test_denormalize_inverts_normalize(p: tuple, c: float) -> None:
    _lower, _neutral, _upper, _d = p
    assume(abs(c) > 1e-6 or c == 0.0)
    assert normalize(denormalize(c, *p), *p) == pytest.approx(c, abs=1e-9)


@pytest.mark.parametrize(
    "args",
    [(0.0, -1.0, 0.0, 1.0, -0.1), (0.0, -0.05, 0.0, 1.0, 0.1), (0.0, -1.0, 0.0, 0.1, 0.1)],
)
def test_unusable_parameters_raise(args: tuple) -> None:
    with pytest.raises(ValueError):
        normalize(*args)


def test_nan_is_not_silently_zero() -> None:
    with pytest.raises(ValueError, match="NaN"):
        normalize(math.nan, -1.0, 0.0, 1.0, 0.1)


# ------------------------------------------------------------------------------------------------
RANGES = CalibrationRanges(
    theta_minus=-20.0,
    theta_plus=35.0,
    phi_minus=-25.0,
    phi_plus=22.0,
    psi0=170.0,
    psi_left=-55.0,
    psi_right=60.0,
    s_min=0.3,
    s_max=1.3,
    h_min=0.7,
    h0=1.0,
    h_max=1.4,
)


def body(
    theta: float = 0.0, phi: float = 0.0, psi: float = 170.0, h: float = 1.0, s: float = 0.8
) -> BodySample:
    return BodySample(0.0, theta, phi, psi, h, s)


def instant(**kw: object) -> BodyMapping:
    return BodyMapping(RANGES, BodyMappingConfig(smoothing_tau_s=0.0, **kw))  # type: ignore[arg-type]


def test_body_gains_and_extremes() -> None:
    m = instant()
    assert m.map(body(theta=35.0), 0.01).u[0] == pytest.approx(10.0)
    assert m.map(body(theta=-20.0), 0.01).u[0] == pytest.approx(-10.0)
    assert m.map(body(phi=22.0), 0.01).u[1] == pytest.approx(10.0)
    assert m.map(body(h=1.4), 0.01).u[2] == pytest.approx(10.0)
    assert m.map(body(h=0.7), 0.01).u[2] == pytest.approx(-10.0)
    # half-way between the deadzone edge and the extreme: half the gain
    assert m.map(body(theta=5 + 15.0), 0.01).u[0] == pytest.approx(5.0)


def test_body_deadzones() -> None:
    m = instant()
    u = m.map(body(theta=4.9, phi=-4.9, psi=170 - 9.9, h=1.049, s=0.8), 0.01).u
    assert u[:4].tolist() == [0.0, 0.0, 0.0, 0.0]


def test_body_spacing_is_linear_then_clipped() -> None:
    m = instant()
    assert m.map(body(s=0.3), 0.01).u[4] == pytest.approx(1.0)
    assert m.map(body(s=0.8), 0.01).u[4] == pytest.approx(3.0)
    assert m.map(body(s=1.3), 0.01).u[4] == pytest.approx(5.0)
    assert m.map(body(s=2.0), 0.01).u[4] == 5.0
    assert m.map(body(s=0.0), 0.01).u[4] == 1.0


def test_head_yaw_turning_right_turns_the_view_right_across_the_wrap() -> None:
    m = instant()
    # psi counts counter-clockwise: turning right from 170 deg by 40 deg reads 130 deg
    assert m.map(body(psi=130.0), 0.01).u[3] > 0
    # psi0 = 170: turning left by 40 deg crosses +180 and reads -150 deg
    assert m.head_deviation(-150.0) == pytest.approx(-40.0)
    left = m.map(body(psi=-150.0), 0.01).u[3]
    assert left == pytest.approx(48.0 * (-40.0 + 10.0) / (-10.0 + 55.0))
    assert m.head_deviation(170.0 + 181.0) == pytest.approx(179.0)


def test_smoothing_is_first_order_with_the_configured_time_constant() -> None:
    m = BodyMapping(RANGES)  # tau 0.25 s
    m.map(body(), 0.01)
    for _ in range(25):  # one time constant of a full forward lean
        u = m.map(body(theta=35.0), 0.01).u
    assert u[0] == pytest.approx(10.0 * (1 - math.exp(-1)), rel=1e-9)
    m.reset()
    assert m.map(body(theta=35.0), 0.01).u[0] == pytest.approx(10.0)  # no state after reset
    m.reset(np.array([0.0, 0.0, 0.0, 0.0, 3.0]))
    assert m.map(body(theta=35.0), 0.01).u[0] == pytest.approx(10.0 * (1 - math.exp(-0.04)))


def test_smoothing_starts_from_the_first_unsmoothed_command() -> None:
    """The filter state is initialised to the first command, not to zero: a steady posture
    gives a steady command from the first tick (no ramp up from rest)."""
    m = BodyMapping(RANGES)  # tau 0.25 s
    lean = body(theta=20.0, phi=-12.0, psi=150.0, h=1.2, s=1.1)
    first = m.raw_command(lean)
    assert first[0] == pytest.approx(5.0) and first[3] > 0  # far from zero on every axis
    for _ in range(30):
        assert m.map(lean, 0.01).u.tolist() == first
    # From the first command the filter moves first-order towards a new posture.
    a = 1 - math.exp(-0.01 / 0.25)
    target = m.raw_command(body())
    u = m.map(body(), 0.01).u
    np.testing.assert_allclose(u, [f + a * (t - f) for f, t in zip(first, target, strict=True)])
    m.reset()
    assert m.map(lean, 0.01).u.tolist() == first  # and again after a reset


@given(
    theta=st.floats(-30, 40),
    phi=st.floats(-30, 30),
    psi=st.floats(100, 240),
    h=st.floats(0.6, 1.5),
    s=st.floats(0.2, 1.5),
)
def test_first_smoothed_command_is_the_unsmoothed_one(
    theta: float, phi: float, psi: float, h: float, s: float
) -> None:
    sample = body(theta=theta, phi=phi, psi=psi, h=h, s=s)
    assert (
        BodyMapping(RANGES).map(sample, 0.01).u.tolist() == instant().map(sample, 0.01).u.tolist()
    )


def test_normalised_form() -> None:
    q = command_unit(np.array([-10.0, 0.0, 10.0, 48.0, 1.0]))
    assert q.tolist() == [0.0, 0.5, 1.0, 1.0, 0.0]
    assert command_unit(np.array([20.0, -20.0, 0.0, -48.0, 5.0])).tolist() == [
        1.0,
        0.0,
        0.5,
        0.0,
        1.0,
    ]
    out = instant().map(body(theta=35.0, s=1.3), 0.01)
    assert out.q.tolist() == pytest.approx([1.0, 0.5, 0.5, 0.5, 1.0])


def test_leaning_forward_lowers_the_hands_unless_height_is_relative_to_the_torso() -> None:
    drop = torso_hand_drop(30.0, 0.0, 0.5)
    assert drop == pytest.approx(0.5 * (1 - math.cos(math.radians(30))))
    lean = body(theta=30.0, h=1.0 - drop)
    assert instant().map(lean, 0.01).u[2] < 0  # the paper's coupling: an unintended descent
    rel = instant(hand_height_relative_to_torso=True)
    assert rel.map(lean, 0.01).u[2] == 0.0
    assert rel.describe()["config"]["hand_height_relative_to_torso"] is True


def test_an_unusable_calibration_is_refused_at_construction() -> None:
    bad = CalibrationRanges(**{**RANGES.to_dict(), "theta_plus": 5.5, "neutral_wxyz": (1, 0, 0, 0)})
    with pytest.raises(CalibrationError) as err:
        BodyMapping(bad)
    assert err.value.pose == "torso_forward"


def test_body_config_is_validated() -> None:
    with pytest.raises(ConfigError, match=r"body_mapping\.smoothing_tau_s"):
        BodyMappingConfig(smoothing_tau_s=-1)
    with pytest.raises(ConfigError, match=r"body_mapping\.gainz"):
        BodyMappingConfig.from_dict({"gainz": 1})
    assert BodyMappingConfig.from_dict(BodyMappingConfig().to_dict()) == BodyMappingConfig()


# ------------------------------------------------------------------------------------------------
def tx_sample(
    forward: float = 0.0,
    lateral: float = 0.0,
    throttle: float = 0.0,
    yaw: float = 0.0,
    knob: float = 0.0,
) -> TransmitterSample:
    return TransmitterSample(0.0, ChannelMap().axes(Sticks(forward, lateral, throttle, yaw, knob)))


def test_transmitter_gains_deadzones_throttle_centre_and_knob() -> None:
    m = TransmitterMapping()
    u = m.map(tx_sample(forward=1.0, lateral=-1.0, throttle=0.0, yaw=1.0, knob=-1.0), 0.01).u
    assert u.tolist() == pytest.approx([10.0, -10.0, 0.0, 48.0, 1.0])
    assert m.map(tx_sample(forward=0.04, lateral=-0.04, throttle=0.049, yaw=0.05), 0.01).u[
        :4
    ].tolist() == [0, 0, 0, 0]
    assert m.map(tx_sample(knob=0.0), 0.01).u[4] == pytest.approx(3.0)
    assert m.map(tx_sample(knob=1.0), 0.01).u[4] == pytest.approx(5.0)
    half = m.map(tx_sample(forward=0.525, throttle=-0.525), 0.01).u
    assert half[0] == pytest.approx(5.0) and half[2] == pytest.approx(-5.0)


def test_transmitter_has_no_smoothing() -> None:
    m = TransmitterMapping()
    m.map(tx_sample(), 0.01)
    assert m.map(tx_sample(forward=1.0), 0.01).u[0] == 10.0


def test_transmitter_deadzone_is_symmetric() -> None:
    m = TransmitterMapping(TransmitterMappingConfig(deadzone=0.1))
    for x in np.linspace(0, 1, 21):
        a = m.map(tx_sample(lateral=float(x)), 0.01).u[1]
        b = m.map(tx_sample(lateral=-float(x)), 0.01).u[1]
        assert a == pytest.approx(-b)


def test_transmitter_signals_and_inversion() -> None:
    cm = ChannelMap(invert=("yaw",))
    m = TransmitterMapping(channels=cm)
    axes = cm.axes(Sticks(0.0, 0.0, 0.0, 1.0, 0.0))
    assert axes[cm.yaw] == -1.0  # a radio whose rudder axis runs the other way
    out = m.map(TransmitterSample(0.0, axes), 0.01)
    assert out.u[3] == pytest.approx(48.0)
    assert out.signals == pytest.approx((0.0, 0.0, 0.0, 1.0, 0.0))
    assert m.describe()["channels"]["invert"] == ["yaw"]
    with pytest.raises(ConfigError, match=r"transmitter_mapping\.deadzone"):
        TransmitterMappingConfig(deadzone=0.7)


def test_a_mapping_refuses_a_sample_of_another_kind() -> None:
    """The run loop is typed once for both interfaces; a source wired to the wrong mapping is a
    TypeError naming both kinds (the loop makes it an input fault), never a command."""
    body = BodyMapping(RANGES)
    tx = TransmitterMapping()
    tx_sample = TransmitterSample(0.0, ChannelMap().axes(Sticks(0.5, 0, 0, 0, 0)))
    body_sample = BodySample(0.0, 10.0, 0.0, 170.0, 1.0, 0.8)
    with pytest.raises(TypeError, match="expected a BodySample, got a TransmitterSample"):
        body.map(tx_sample, 0.01)
    with pytest.raises(TypeError, match="expected a TransmitterSample, got a BodySample"):
        tx.signals(body_sample)
    assert tx.map(tx_sample, 0.01).u[0] > 0.0 and body.signals(body_sample)[0] == 10.0
