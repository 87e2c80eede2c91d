"""The transmitter's controls as the study names them, and which HID axis carries each.

:class:`Sticks` is one reading of the five controls of paper section II-D; :class:`ChannelMap`
assigns the joystick axes (:data:`AXIS_NAMES`, the HID usages in report order) to them and says
which are inverted. The Taranis driver, the transmitter set-up, the mapping, the lab settings and
the console all share these, so they live apart from the driver (docs/design.md section 5).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from core.config import from_table
from core.errors import ConfigError

# The eight joystick axes in the order a HID report carries them.
AXIS_NAMES = ("X", "Y", "Z", "Rx", "Ry", "Rz", "Slider", "Dial")


@dataclass(frozen=True)
class Sticks:
    """The transmitter controls of paper section II-D, each in [-1, 1]."""

    forward: float  # right stick vertical (+ = pushed away)
    lateral: float  # right stick horizontal (+ = right)
    throttle: float  # left stick vertical, non-self-centering (+ = up; centre = 0)
    yaw: float  # left stick horizontal (+ = right)
    knob: float  # right rotary knob (-1 fully anticlockwise .. +1)

    def as_tuple(self) -> tuple[float, float, float, float, float]:
        return (self.forward, self.lateral, self.throttle, self.yaw, self.knob)


CONTROLS = ("forward", "lateral", "throttle", "yaw", "knob")
_AXIS = {"document_type": int | str}


@dataclass(frozen=True)
class ChannelMap:
    """Which HID axis (0-7 or its name) drives each control, and which are inverted.

    The default is the radio's default model template, RETA (see the module docstring): axis i
    carries channel i + 1. The knob default assumes S2 is mixed onto channel 5."""

    # Each axis is its index or its name in a settings file (AXIS_NAMES; stored as the index).
    forward: int = field(default=1, metadata=_AXIS)  # Y  = channel 2, elevator
    lateral: int = field(default=3, metadata=_AXIS)  # Rx = channel 4, aileron
    throttle: int = field(default=2, metadata=_AXIS)  # Z  = channel 3, throttle
    yaw: int = field(default=0, metadata=_AXIS)  # X  = channel 1, rudder
    knob: int = field(default=4, metadata=_AXIS)  # Ry = channel 5, S2 once the lab mixes it there
    invert: tuple[str, ...] = ()
    mode: int = 2  # stick mode, recorded with the run; the channel outputs follow the mixer

    def __post_init__(self) -> None:
        for name in CONTROLS:
            v = getattr(self, name)
            if isinstance(v, str):
                if v not in AXIS_NAMES:
                    raise ConfigError(f"transmitter.channels.{name}", f"unknown axis {v!r}")
                object.__setattr__(self, name, AXIS_NAMES.index(v))
            elif not 0 <= v < 8:
                raise ConfigError(f"transmitter.channels.{name}", f"must be an axis 0-7, got {v!r}")
        used = [getattr(self, n) for n in CONTROLS]
        if len(set(used)) != len(used):
            raise ConfigError("transmitter.channels", f"two controls share an axis: {used}")
        for name in self.invert:
            if name not in CONTROLS:
                raise ConfigError("transmitter.channels.invert", f"unknown control {name!r}")
        if self.mode not in (1, 2, 3, 4):
            raise ConfigError("transmitter.channels.mode", f"must be 1-4, got {self.mode!r}")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ChannelMap:
        return from_table(cls, data, "transmitter.channels")

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {n: AXIS_NAMES[getattr(self, n)] for n in CONTROLS}
        d["invert"] = list(self.invert)
        d["mode"] = self.mode
        return d

    def sticks(self, axes: Sequence[float]) -> Sticks:
        vals = []
        for name in CONTROLS:
            v = axes[getattr(self, name)]
            vals.append(-v if name in self.invert else v)
        return Sticks(*vals)

    def axes(self, sticks: Sticks) -> tuple[float, ...]:
        """The inverse of :meth:`sticks`: the 8 axes that produce ``sticks`` (others 0)."""
        out = [0.0] * 8
        for name, v in zip(CONTROLS, sticks.as_tuple(), strict=True):
            out[getattr(self, name)] = -v if name in self.invert else v
        return tuple(out)
