"""Body sample assembly (paper section II-B): theta, phi from the IMU, psi from the headset,
h and s from the two controllers, each with the time of its own newest sample.

:class:`BodySampleAssembler` is an :class:`~devices.common.base.InputSource`: it polls the newest
sample of each of its three sources and combines them. The assembled sample's ``t`` is the time
of its *oldest* part, so the run loop's staleness check trips as soon as any one source stops
delivering; :meth:`BodySampleAssembler.ages` tells which one.

A part it cannot use (an IMU sample without a usable orientation, a non-finite yaw) gives no
sample (None), never an exception: the run loop's fault gate then stops the swarm until good
samples return. Non-finite controller positions count as lost tracking.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from devices.common.base import BodySample, ControllerSample, HeadSample, ImuSample, InputSource
from devices.model.orientation import TorsoInclination


def hand_signals(hands: ControllerSample) -> tuple[float, float]:
    """Mean controller height h and controller separation s (z-up world frame, m)."""
    (lx, ly, lz), (rx, ry, rz) = hands.left, hands.right
    h = 0.5 * (lz + rz)
    s = math.sqrt((rx - lx) ** 2 + (ry - ly) ** 2 + (rz - lz) ** 2)
    return h, s


def _finite_hands(hands: ControllerSample) -> bool:
    (lx, ly, lz), (rx, ry, rz) = hands.left, hands.right
    isfinite = math.isfinite
    return (
        isfinite(lx) and isfinite(ly) and isfinite(lz)
        and isfinite(rx) and isfinite(ry) and isfinite(rz)
    )  # fmt: skip


class BodySampleAssembler:
    """Combines IMU, headset and controller sources into :class:`~devices.common.base.BodySample`."""

    name = "body"

    def __init__(
        self,
        imu: InputSource[ImuSample],
        head: InputSource[HeadSample],
        hands: InputSource[ControllerSample],
        inclination: TorsoInclination,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.imu, self.head, self.hands = imu, head, hands
        self.inclination = inclination
        self._clock = clock
        self._cache_imu: ImuSample | None = None
        self._cache_incl: tuple[float, float] | None = None
        self.unusable = 0  # IMU samples whose orientation gave no inclination
        self._last_valid_hands: ControllerSample | None = None

    def parts(self) -> dict[str, InputSource[ImuSample | HeadSample | ControllerSample]]:
        """The three devices this sample is assembled from (the run loop meters each)."""
        return {"imu": self.imu, "head": self.head, "hands": self.hands}

    def latest(self) -> BodySample | None:
        """The newest combined sample; None until every source has delivered once.

        While a controller has lost tracking the last sample with both controllers tracked
        stands in, with its own (ageing) time, so the staleness check decides when to stop.
        """
        imu = self.imu.latest()
        head = self.head.latest()
        hands = self.hands.latest()
        if hands is not None and hands.left_valid and hands.right_valid and _finite_hands(hands):
            self._last_valid_hands = hands
        else:
            hands = self._last_valid_hands
        if imu is None or head is None or hands is None:
            return None
        if imu is not self._cache_imu:  # the IMU runs at 100 Hz: compute once per sample
            self._cache_incl = self._inclination_of(imu)
            self._cache_imu = imu
        if self._cache_incl is None or not math.isfinite(head.yaw_deg):
            return None
        theta, phi = self._cache_incl
        h, s = hand_signals(hands)
        return BodySample(
            t=min(imu.t, head.t, hands.t),
            theta_deg=theta,
            phi_deg=phi,
            psi_deg=head.yaw_deg,
            h_m=h,
            s_m=s,
            t_imu=imu.t,
            t_head=head.t,
            t_hands=hands.t,
        )

    def _inclination_of(self, imu: ImuSample) -> tuple[float, float] | None:
        try:
            theta, phi = self.inclination.of_sample(imu)
        except ValueError:  # no orientation, or a zero or non-finite quaternion
            theta = phi = math.nan
        if math.isfinite(theta) and math.isfinite(phi):
            return theta, phi
        self.unusable += 1
        return None

    def ages(self, now: float | None = None) -> dict[str, float]:
        """Seconds since the newest sample of each source (inf where none has arrived)."""
        now = self._clock() if now is None else now
        out = {}
        for key, src in self.parts().items():
            s = src.latest()
            out[key] = math.inf if s is None else now - s.t
        return out
