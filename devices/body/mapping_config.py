"""The mappings' settings (paper sections II-B and II-D), apart from the mappings themselves so
that the calibration can check itself against them without importing the mapping."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from core.config import from_table
from core.errors import ConfigError
from sim.config import V_MAX, YAW_RATE_MAX


def _positive(prefix: str, obj: object, names: tuple[str, ...]) -> None:
    for name in names:
        if not getattr(obj, name) > 0:
            raise ConfigError(f"{prefix}.{name}", f"must be > 0, got {getattr(obj, name)!r}")


def _nonneg(prefix: str, obj: object, names: tuple[str, ...]) -> None:
    for name in names:
        if not getattr(obj, name) >= 0:
            raise ConfigError(f"{prefix}.{name}", f"must be >= 0, got {getattr(obj, name)!r}")


@dataclass(frozen=True)
class BodyMappingConfig:
    gain_velocity: float = V_MAX  # m/s for a normalised command of 1
    gain_yaw: float = YAW_RATE_MAX  # deg/s
    deadzone_torso_deg: float = 5.0
    deadzone_height_m: float = 0.05
    deadzone_yaw_deg: float = 10.0
    smoothing_tau_s: float = 0.25  # first-order time constant; 0 = no smoothing
    hand_height_relative_to_torso: bool = False
    torso_length_m: float = 0.5  # hip-to-shoulder, for the relative-height variant

    def __post_init__(self) -> None:
        p = "body_mapping"
        _positive(p, self, ("gain_velocity", "gain_yaw", "torso_length_m"))
        _nonneg(
            p,
            self,
            ("deadzone_torso_deg", "deadzone_height_m", "deadzone_yaw_deg", "smoothing_tau_s"),
        )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> BodyMappingConfig:
        return from_table(cls, data, "body_mapping")


@dataclass(frozen=True)
class TransmitterMappingConfig:
    gain_velocity: float = V_MAX
    gain_yaw: float = YAW_RATE_MAX
    deadzone: float = 0.05  # half-width on the [-1, 1] stick axes
    throttle_deadzone: float = 0.05

    def __post_init__(self) -> None:
        p = "transmitter_mapping"
        _positive(p, self, ("gain_velocity", "gain_yaw"))
        _nonneg(p, self, ("deadzone", "throttle_deadzone"))
        for name in ("deadzone", "throttle_deadzone"):
            if getattr(self, name) >= 0.5:
                raise ConfigError(f"{p}.{name}", "must be < 0.5 of the half travel")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TransmitterMappingConfig:
        return from_table(cls, data, "transmitter_mapping")
