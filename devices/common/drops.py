"""Validation of device samples at the driver boundary, and the count of the samples dropped.

A sample the program cannot use (an all-zero quaternion, a NaN, an axis beyond what the radio can
send, a report of the wrong length) is a *dropped* sample: the driver does not publish it, counts
it in a :class:`Drops` with the reason, and logs at most once a second. The newest good sample
then ages, so a run of bad samples is what the run loop's staleness check makes a ``fault``
(zero velocity), and the next good sample a ``resume``. Nothing here raises into a caller.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterable

log = logging.getLogger(__name__)

QUAT_NORM_TOLERANCE = 0.05  # |norm - 1| beyond this is not an orientation (int16 rounding: 2e-4)
LOG_INTERVAL_S = 1.0


def all_finite(values: Iterable[float]) -> bool:
    return all(math.isfinite(v) for v in values)


def quaternion_problem(q: Iterable[float]) -> str | None:
    """Why ``q`` is not a unit quaternion (None when it is one, within the tolerance)."""
    q = tuple(float(v) for v in q)
    if len(q) != 4:
        return f"quaternion has {len(q)} components"
    if not all_finite(q):
        return f"quaternion is not finite: {q}"
    norm = math.sqrt(sum(v * v for v in q))
    if norm < 1e-6:
        return "quaternion is zero"
    if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
        hint = ""
        if abs(norm - 0.1) < 0.01:
            hint = " (int16 quaternions scaled by 1000: LPMS-B2 firmware before 2.0.5?)"
        return f"quaternion norm is {norm:.4g}, not 1{hint}"
    return None


class Drops:
    """How many samples one device dropped, and the newest reason.

    :meth:`drop` may be called at any rate; the warning it logs appears at most once every
    ``log_interval_s`` and says how many were dropped since the previous one.
    """

    def __init__(
        self,
        device: str,
        *,
        log_interval_s: float = LOG_INTERVAL_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.device = device
        self.log_interval_s = log_interval_s
        self._clock = clock
        self.count = 0
        self.last_reason = ""
        self._lock = threading.Lock()
        self._last_log = -math.inf
        self._unlogged = 0

    def drop(self, reason: str) -> None:
        with self._lock:
            self.count += 1
            self.last_reason = reason
            self._unlogged += 1
            now = self._clock()
            if now - self._last_log < self.log_interval_s:
                return
            n, self._unlogged, self._last_log = self._unlogged, 0, now
        log.warning(
            "%s: dropped %d bad sample(s) (%d in all): %s", self.device, n, self.count, reason
        )
