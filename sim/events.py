"""Events of a run (docs/design.md section 7): one row each in ``events.csv``."""

from __future__ import annotations

import math
from dataclasses import dataclass

EVENT_KINDS = (
    "start",
    "finish",
    "gate",
    "star",
    "crash",
    "disconnect",
    "reconnect",
    "focal",
    "fault",
    "resume",
    "timeout",
    "abort",
    "end",
    "respawn",
)
EVENT_COLUMNS = ("t", "event", "agent", "gate", "star", "x", "y", "z")


@dataclass(frozen=True)
class Event:
    """``agent`` and ``star`` are 0-based indices, ``gate`` the 1-based gate number (G1 = 1);
    -1 where not applicable. ``x, y, z`` locate the event (NaN where not applicable)."""

    t: float
    event: str
    agent: int = -1
    gate: int = -1
    star: int = -1
    x: float = math.nan
    y: float = math.nan
    z: float = math.nan
    detail: str = ""  # free text for fault/abort events; not a CSV column

    def __post_init__(self) -> None:
        if self.event not in EVENT_KINDS:
            raise ValueError(f"unknown event kind {self.event!r}")
