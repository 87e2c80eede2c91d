"""One device as the console's status bar shows it.

Defined here, beside the rig that fills it in, so that the status bar (``widgets.devicebar``) and
its tests read the one definition; this module imports nothing but the standard library, so a
widget can use it without pulling in the drivers.
"""

from __future__ import annotations

from dataclasses import dataclass

DEGRADED_RATE = 0.9  # a device below this share of its nominal rate shows amber


@dataclass(frozen=True)
class DeviceStatus:
    """One device as the status bar shows it."""

    key: str
    label: str
    simulated: bool
    rate_hz: float
    age_s: float  # seconds since the newest sample (inf: none yet)
    stale: bool
    detail: str = ""
    paused: bool = False  # a simulated twin the device thread does not step (a fast run)
    nominal_hz: float | None = None  # the rate the device should deliver (None: not known)
    degraded: bool = False  # below DEGRADED_RATE of nominal, or older than two sample periods
