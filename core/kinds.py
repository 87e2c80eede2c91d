"""The project's vocabulary: one definition each of a run's outcome, the two interfaces and an
agent's status. String enums compare equal to (and are written as) their values, so the file
formats (``meta.json``, ``runs.csv``, ``samples.csv``) keep the plain strings and numbers."""

from __future__ import annotations

from enum import IntEnum, StrEnum


class RunOutcome(StrEnum):
    """How a run ended (``meta.json``'s ``outcome``)."""

    RUNNING = "running"  # written at the start; still there after a crash of the program
    FINISHED = "finished"  # the centroid crossed the finish plane
    TIMEOUT = "timeout"  # the run reached its time limit
    ALL_CRASHED = "all_crashed"  # every agent crashed
    ABORTED = "aborted"  # stopped early: the experimenter, or a fault that cannot recover
    ENDED = "ended"  # free practice ended by the experimenter (its normal end)
    FAULT = "fault"  # stopped by a fault: the input failed, or the log could not be written
    INTERRUPTED = "interrupted"  # the program stopped before the run was closed

    @classmethod
    def closed(cls, outcome: str) -> RunOutcome:
        """The outcome a run is closed with: a run still ``running`` was ``interrupted``."""
        o = cls(outcome)
        return cls.INTERRUPTED if o is cls.RUNNING else o


OUTCOMES: tuple[str, ...] = tuple(o.value for o in RunOutcome)


class Interface(StrEnum):
    """How the participant steers the swarm (paper sections II-B and II-D)."""

    BODY = "body"
    TRANSMITTER = "transmitter"


INTERFACES: tuple[str, ...] = tuple(i.value for i in Interface)


def other_interface(interface: str) -> Interface:
    """The interface of the other block (the within-subject design has two)."""
    return Interface.TRANSMITTER if Interface(interface) is Interface.BODY else Interface.BODY


class AgentStatus(IntEnum):
    """An agent's status code (``samples.csv``'s ``s{i}`` columns)."""

    CONNECTED = 0  # in the focal agent's network
    DISCONNECTED = 1  # flying, but out of the network
    CRASHED = 2  # hit an obstacle or another agent; stays where it hit


COMMAND_COLUMNS: tuple[str, ...] = ("u_fwd", "u_lat", "u_vert", "u_yaw", "u_rho")
"""The command vector's columns in ``samples.csv`` (paper section II: forward, lateral and
vertical velocity, yaw rate, spacing rho)."""
