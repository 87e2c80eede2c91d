"""Device-layer data types and interfaces shared by drivers, simulated twins and mappings.

Every sample carries ``t``: the host's ``time.monotonic()`` when the sample was received (or
synthesised), so the run loop can tell how old the newest sample of each source is. Positions are
in the project's z-up world frame (OpenXR's y-up frame converts as ``(x, -z, y)``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.errors import SwarmStudyError
from devices.common.sources import InputSource

__all__ = [
    "BodySample",
    "ControllerSample",
    "DeviceError",
    "DeviceSample",
    "DeviceUnavailable",
    "HeadSample",
    "ImuSample",
    "InputSource",  # defined in devices.common.sources, with the holder and the reader thread
    "ProtocolError",
    "TransmitterSample",
]


class DeviceError(SwarmStudyError):
    """A device misbehaved or cannot be reached; the message names the device and the problem."""


class DeviceUnavailable(DeviceError):
    """The device (or its runtime) is not present; the console falls back to a simulated twin."""


class ProtocolError(DeviceError):
    """The device answered, but not as its protocol says (NACK, time-out, wrong length...)."""


@dataclass(frozen=True)
class ImuSample:
    t: float  # host monotonic time (s)
    sensor_time_s: float  # the sensor's own timestamp (s)
    quat_wxyz: tuple[float, float, float, float] | None = None
    euler_rad: tuple[float, float, float] | None = None  # sensor Euler x, y, z (rad)
    gyro: tuple[float, float, float] | None = None  # angular velocity (as the sensor sends it)


@dataclass(frozen=True)
class HeadSample:
    t: float
    yaw_deg: float  # headset yaw in the tracking space, counter-clockwise seen from above
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ControllerSample:
    t: float
    left: tuple[float, float, float]  # grip positions, z-up world frame (m)
    right: tuple[float, float, float]
    left_valid: bool = True
    right_valid: bool = True


@dataclass(frozen=True)
class TransmitterSample:
    t: float
    axes: tuple[float, ...]  # the 8 HID axes normalised to [-1, 1] (0 = centre)
    buttons: int = 0
    raw: tuple[int, ...] = field(default=())  # raw axis counts as received


@dataclass(frozen=True)
class BodySample:
    """The body signals of paper section II-B at one instant, each with its own timestamp."""

    t: float
    theta_deg: float  # sagittal torso inclination relative to neutral (+ forward)
    phi_deg: float  # lateral torso inclination relative to neutral (+ right)
    psi_deg: float  # headset yaw (tracking space, + counter-clockwise from above)
    h_m: float  # mean controller height
    s_m: float  # controller separation
    t_imu: float = 0.0
    t_head: float = 0.0
    t_hands: float = 0.0

    def as_array(self) -> np.ndarray:
        return np.array([self.theta_deg, self.phi_deg, self.psi_deg, self.h_m, self.s_m])

    @property
    def t_newest(self) -> float:
        """The newest of the three devices' sample times (the freshest data in this sample)."""
        return max(self.t, self.t_imu, self.t_head, self.t_hands)


DeviceSample = ImuSample | HeadSample | ControllerSample | TransmitterSample
"""What one input device delivers (a :class:`BodySample` is assembled from three of them)."""
