"""What a run is given by the rig: the input source, its mapping and the simulated person's
reaction (:class:`RunInput`), and what it would be given if it started now
(:class:`InputPreview`, the check a run start makes).

These are what the study layer's run job takes from the rig, kept apart from the rig's device
bookkeeping so that the run pipeline and its tests read them without the drivers.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from devices.body.mapping import Mapping
from devices.common.base import BodySample, DeviceSample
from devices.common.sources import InputSource

if TYPE_CHECKING:
    from sim.swarm import SwarmState

MOTION_NAMES = ("forward", "lateral", "vertical", "yaw rate")


@dataclass(frozen=True)
class InputPreview:
    """What the input of an interface would deliver if a run started now: the RC-style
    "throttle warning" a run start is checked against.

    ``u`` is the command (unsmoothed, deadzones applied) or None when there is no usable sample;
    ``signals`` the raw values it comes from, for the page to show.
    """

    interface: str
    source: str
    u: np.ndarray | None
    signals: dict[str, float]
    problem: str = ""

    @property
    def moving(self) -> list[str]:
        """The motion commands (velocities, yaw rate) that are not zero."""
        if self.u is None:
            return []
        return [n for n, v in zip(MOTION_NAMES, self.u[:4], strict=True) if v != 0.0]

    @property
    def blocking(self) -> str:
        """Why a run must not start on this input now ("" when it may)."""
        if self.problem:
            return self.problem
        if self.moving:
            return (
                f"the {self.interface} input is not neutral ({', '.join(self.moving)} non-zero): "
                "centre the sticks and throttle, or have the participant sit in the neutral posture"
            )
        return ""


class RunInput:
    """What the run loop polls during one run, and the mapping to apply.

    ``latest()`` delegates to the source; ``observe(state)``, called by the run loop after every
    tick, lets the simulated person react to the swarm (under the rig's device lock, so the
    device thread never steps it at the same time) and then calls ``on_tick``.
    """

    def __init__(
        self,
        source: InputSource[BodySample | DeviceSample],
        mapping: Mapping,
        *,
        react: Callable[[Any], None] | None,
        lock: threading.Lock,
        clock: Callable[[], float] | None,
        paced: bool,
        describe: dict[str, Any],
    ) -> None:
        self.source = source
        self.name = str(getattr(source, "name", "input"))
        self.mapping = mapping
        self.clock = clock
        self.paced = paced
        self.on_tick: Callable[[Any], None] | None = None
        self._react = react
        self._lock = lock
        self._describe = describe

    def latest(self) -> BodySample | DeviceSample | None:
        return self.source.latest()

    def parts(self) -> dict[str, Any]:
        """The devices behind the source, by name (one for the transmitter, three for the body)."""
        parts = getattr(self.source, "parts", None)
        return parts() if callable(parts) else {self.name: self.source}

    def observe(self, state: SwarmState | None) -> None:
        if self._react is not None:
            with self._lock:
                self._react(state)
        if self.on_tick is not None:
            self.on_tick(state)

    def describe(self) -> dict[str, Any]:
        return dict(self._describe)
