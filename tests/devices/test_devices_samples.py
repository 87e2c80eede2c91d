"""Body sample assembly: theta, phi, psi, h, s with the times and ages of their sources."""

from __future__ import annotations

import math

import pytest
from devices_fakes import FakeClock

from devices.body.samples import BodySampleAssembler, hand_signals
from devices.common.base import ControllerSample, HeadSample, ImuSample
from devices.model.orientation import TorsoInclination, wxyz

NEUTRAL = (0.5, 0.5, -0.5, 0.5)


class Holder:
    def __init__(self, name: str, sample: object = None) -> None:
        self.name, self.sample = name, sample

    def latest(self) -> object:
        return self.sample


def test_hand_signals_are_mean_height_and_separation() -> None:
    h, s = hand_signals(ControllerSample(0.0, (0.1, 0.3, 0.9), (0.1, -0.3, 1.1)))
    assert h == pytest.approx(1.0)
    assert s == pytest.approx(math.hypot(0.6, 0.2))


def make() -> tuple[BodySampleAssembler, Holder, Holder, Holder, FakeClock]:
    clock = FakeClock(t=10.0)
    incl = TorsoInclination(NEUTRAL)
    imu = Holder("imu", ImuSample(9.99, 1.0, quat_wxyz=wxyz(incl.orientation(12.0, -3.0))))
    head = Holder("head", HeadSample(9.98, 45.0))
    hands = Holder("hands", ControllerSample(9.97, (0, 0.4, 1.0), (0, -0.4, 1.2)))
    return BodySampleAssembler(imu, head, hands, incl, clock), imu, head, hands, clock


def test_assembled_sample_carries_every_signal_and_the_oldest_time() -> None:
    asm, *_ = make()
    s = asm.latest()
    assert s is not None
    assert (s.theta_deg, s.phi_deg) == pytest.approx((12.0, -3.0))
    assert (
        s.psi_deg == 45.0
        and s.h_m == pytest.approx(1.1)
        and s.s_m == pytest.approx(math.hypot(0.8, 0.2))
    )
    assert (s.t_imu, s.t_head, s.t_hands) == (9.99, 9.98, 9.97)
    assert s.t == 9.97  # a stalled source makes the whole sample old
    assert asm.ages() == pytest.approx({"imu": 0.01, "head": 0.02, "hands": 0.03})


def test_nothing_until_every_source_has_delivered() -> None:
    asm, _imu, head, _hands, _ = make()
    head.sample = None
    assert asm.latest() is None
    assert asm.ages()["head"] == math.inf


def test_lost_tracking_holds_the_last_tracked_hands_with_their_old_time() -> None:
    asm, _imu, _head, hands, _ = make()
    asm.latest()
    hands.sample = ControllerSample(10.5, (0, 0, 0), (0, 0, 0), right_valid=False)
    s = asm.latest()
    assert s is not None and s.h_m == pytest.approx(1.1) and s.t == 9.97
