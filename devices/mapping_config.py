"""The mappings' settings (paper sections II-B and II-D), apart from the mappings themselves so
that the calibration can check itself against them without importing the mapping."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from core.config import check_number, config_from_dict
from core.errors import ConfigError
from sim.config import V_MAX, YAW_RATE_MAX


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
        for name in ("gain_velocity", "gain_yaw", "torso_length_m"):
            check_number(f"{p}.{name}", getattr(self, name), positive=True)
        for name in (
            "deadzone_torso_deg",
            "deadzone_height_m",
            "deadzone_yaw_deg",
            "smoothing_tau_s",
        ):
            check_number(f"{p}.{name}", getattr(self, name), nonneg=True)
        if not isinstance(self.hand_height_relative_to_torso, bool):
            raise ConfigError(f"{p}.hand_height_relative_to_torso", "must be true or false")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> BodyMappingConfig:
        return config_from_dict(cls, data, "body_mapping")


@dataclass(frozen=True)
class TransmitterMappingConfig:
    gain_velocity: float = V_MAX
    gain_yaw: float = YAW_RATE_MAX
    deadzone: float = 0.05  # half-width on the [-1, 1] stick axes
    throttle_deadzone: float = 0.05

    def __post_init__(self) -> None:
        p = "transmitter_mapping"
        for name in ("gain_velocity", "gain_yaw"):
            check_number(f"{p}.{name}", getattr(self, name), positive=True)
        for name in ("deadzone", "throttle_deadzone"):
            check_number(f"{p}.{name}", getattr(self, name), nonneg=True)
            if getattr(self, name) >= 0.5:
                raise ConfigError(f"{p}.{name}", "must be < 0.5 of the half travel")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TransmitterMappingConfig:
        return config_from_dict(cls, data, "transmitter_mapping")
