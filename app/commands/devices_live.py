"""What the live readings (``swarm-study devices imu`` and ``devices transmitter``) share: the
``--reconnect-s`` option, the lines they write on stderr and the watch that turns a driver's
counters into those lines.

A reading says what happens to its device as ``<device>: <text>`` on stderr: bad samples dropped
(``imu: dropped N bad sample(s) ...``, at most once every :data:`DROP_REPORT_S`), a link lost
(``...; reconnecting``) and back (``reconnected after N s``); :meth:`Watch.gone` says when the
device has stayed away for ``--reconnect-s``, which ends the reading (see
:mod:`app.commands.devices`).
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from app.commands.argtypes import positive_seconds

__all__ = ["DROP_REPORT_S", "RETRY_S", "Watch", "add_reconnect_option", "say", "until"]

RETRY_S = 0.25  # how often a live reading retries a lost device
DROP_REPORT_S = 1.0  # at most one "dropped" line a second


def add_reconnect_option(p: argparse.ArgumentParser) -> None:
    """``--reconnect-s S``: how long a device may stay away before the reading gives up."""
    p.add_argument(
        "--reconnect-s",
        type=positive_seconds,
        default=10.0,
        metavar="S",
        help="give up when the device stays away this long after a drop (default 10)",
    )


def say(device: str, text: str) -> None:
    """One line about ``device`` on stderr (the readings themselves go to stdout)."""
    print(f"{device}: {text}", file=sys.stderr, flush=True)


def until(seconds: float) -> float:
    """The monotonic time a reading of ``seconds`` ends (0: never, it runs until Ctrl-C)."""
    return time.monotonic() + seconds if seconds > 0 else math.inf


class Watch:
    """Turns a driver's counters into lines on stderr: drops (at most once a second), link
    losses and recoveries, and the time the device has been away."""

    def __init__(self, device: str, reconnect_s: float) -> None:
        self.device = device
        self.reconnect_s = reconnect_s
        self._dropped = 0
        self._drop_said = -math.inf
        self._away_since: float | None = None

    def drops(self, count: int, reason: str) -> None:
        now = time.monotonic()
        if count > self._dropped and now - self._drop_said >= DROP_REPORT_S:
            say(
                self.device,
                f"dropped {count - self._dropped} bad sample(s) ({count} in all): {reason}",
            )
            self._dropped, self._drop_said = count, now

    def lost(self, reason: str) -> None:
        say(self.device, f"{reason}; reconnecting")
        if self._away_since is None:
            self._away_since = time.monotonic()

    def back(self) -> None:
        if self._away_since is not None:
            say(self.device, f"reconnected after {time.monotonic() - self._away_since:.1f} s")
            self._away_since = None

    @property
    def away(self) -> bool:
        return self._away_since is not None

    def gone(self) -> bool:
        """True when the device has been away for ``reconnect_s``."""
        away = self._away_since
        return away is not None and time.monotonic() - away >= self.reconnect_s
