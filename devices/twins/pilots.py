"""Who moves the simulated people: the pose the calibration wizard asks for, the keyboard's
sticks, or the synthetic autopilot.

The simulated person of the body block (and the synthetic transmitter participant) turn a
command into device samples through the inverse of the mapping (``devices.twins.simulated``); the
pilots here decide which command that is. Between runs the person holds the wizard's pose
(:class:`PosePilot`); during a run :func:`run_pilot` picks the keyboard (laptop mode) or the
autopilot (synthetic mode), and :class:`SwitchPilot` lets the rig swap one for the other while
the person keeps running.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from devices.body.mapping import TransmitterMapping
from devices.twins.simulated import CommandPilot, VirtualSticks
from sim.config import RHO_MAX, RHO_MIN, V_MAX, YAW_RATE_MAX
from sim.course import Course

if TYPE_CHECKING:
    from sim.swarm import SwarmState

DEVICE_STEP_S = 0.01  # the simulated devices' sample period (100 Hz)
REST_SPACING_M = 3.0


class PosePilot:
    """The command whose inverse body mapping is a calibration pose: the simulated person leans,
    turns or moves the hands to the extreme the pose asks for (``None``: sit relaxed)."""

    COMMANDS: ClassVar[dict[str, tuple[float, float, float, float, float]]] = {
        "torso_neutral": (0.0, 0.0, 0.0, 0.0, REST_SPACING_M),
        "torso_forward": (V_MAX, 0.0, 0.0, 0.0, REST_SPACING_M),
        "torso_backward": (-V_MAX, 0.0, 0.0, 0.0, REST_SPACING_M),
        "torso_left": (0.0, -V_MAX, 0.0, 0.0, REST_SPACING_M),
        "torso_right": (0.0, V_MAX, 0.0, 0.0, REST_SPACING_M),
        "head_neutral": (0.0, 0.0, 0.0, 0.0, REST_SPACING_M),
        "head_left": (0.0, 0.0, 0.0, -YAW_RATE_MAX, REST_SPACING_M),
        "head_right": (0.0, 0.0, 0.0, YAW_RATE_MAX, REST_SPACING_M),
        "separation_min": (0.0, 0.0, 0.0, 0.0, RHO_MIN),
        "separation_max": (0.0, 0.0, 0.0, 0.0, RHO_MAX),
        "height_min": (0.0, 0.0, -V_MAX, 0.0, REST_SPACING_M),
        "height_neutral": (0.0, 0.0, 0.0, 0.0, REST_SPACING_M),
        "height_max": (0.0, 0.0, V_MAX, 0.0, REST_SPACING_M),
    }

    def __init__(self) -> None:
        self.pose: str | None = None

    def command(self, state: SwarmState | None) -> np.ndarray:
        if self.pose is None:
            return np.array([0.0, 0.0, 0.0, 0.0, REST_SPACING_M])
        return np.array(self.COMMANDS[self.pose])

    def reset(self) -> None:
        """Nothing to forget: the pose is what the wizard shows."""


class SticksPilot:
    """What a person at the keyboard wants: the virtual sticks through the transmitter mapping.

    The simulated person of the body block turns this command into postures, so the keyboard
    flies the body interface through the calibrated body mapping.
    """

    def __init__(self, sticks: VirtualSticks, mapping: TransmitterMapping | None = None) -> None:
        self.sticks = sticks
        self.mapping = mapping or TransmitterMapping(channels=sticks.channels)

    def command(self, state: SwarmState | None) -> np.ndarray:
        return self.mapping.map(self.sticks.latest(), DEVICE_STEP_S).u

    def reset(self) -> None:
        self.mapping.reset()


class SwitchPilot:
    """The simulated person's current intention; the rig switches it between pose, sticks and
    autopilot."""

    def __init__(self, pilot: CommandPilot) -> None:
        self.pilot = pilot

    def command(self, state: SwarmState | None) -> np.ndarray:
        return self.pilot.command(state)

    def reset(self) -> None:
        self.pilot.reset()


def run_pilot(
    autopilot: bool,
    course: Course,
    sticks: VirtualSticks | None,
    *,
    seed: int,
    noise: float,
    n_agents: int,
) -> tuple[CommandPilot, dict[str, Any]]:
    """The pilot of a simulated participant for one run on ``course``, and how the run's
    ``meta.json`` describes it: the synthetic autopilot, or the keyboard's sticks."""
    if autopilot:
        from sim.pilot import AutoPilot  # the swarm model (numba): only when a run needs it

        pilot = AutoPilot(course, seed=seed, noise=noise, n_agents=n_agents)
        return pilot, {"kind": "auto", "seed": seed, "noise": noise}
    if sticks is None:
        raise ValueError("a keyboard pilot needs the virtual sticks")
    return SticksPilot(sticks), {"kind": "keyboard"}
