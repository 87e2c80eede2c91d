"""The recent samples of one device, for the calibration plots, the capture windows and the
status bar's rate.

The rig's device thread appends each new sample; the GUI thread reads windows of it at its own
pace. The history is kept by time (``seconds``) rather than by count, because the devices run at
different rates and the plots and the calibration ask for seconds.
"""

from __future__ import annotations

import bisect
import threading
from collections import deque
from typing import Generic

from devices.common.sources import SampleT

HISTORY_S = 12.0  # seconds of samples kept per device


class SampleHistory(Generic[SampleT]):
    """The recent samples of one device, oldest first; appended by one thread, read by others."""

    def __init__(self, seconds: float = HISTORY_S, maxlen: int = 8192) -> None:
        self.seconds = seconds
        self._samples: deque[SampleT] = deque(maxlen=maxlen)
        self._lock = threading.Lock()
        self.count = 0

    def append(self, sample: SampleT) -> None:
        with self._lock:
            self._samples.append(sample)
            self.count += 1
            cutoff = sample.t - self.seconds
            while self._samples and self._samples[0].t < cutoff:
                self._samples.popleft()

    def clear(self) -> None:
        with self._lock:
            self._samples.clear()

    def samples(self) -> list[SampleT]:
        with self._lock:
            return list(self._samples)

    def window(self, seconds: float) -> list[SampleT]:
        """The samples of the last ``seconds`` before the newest one."""
        with self._lock:
            items = list(self._samples)
        if not items:
            return []
        times = [s.t for s in items]
        start = bisect.bisect_left(times, times[-1] - seconds)
        return items[start:]

    def newest(self) -> SampleT | None:
        with self._lock:
            return self._samples[-1] if self._samples else None

    def span_s(self) -> float:
        """Seconds between the oldest and the newest sample held."""
        with self._lock:
            if len(self._samples) < 2:
                return 0.0
            return float(self._samples[-1].t - self._samples[0].t)

    def rate_hz(self, now: float, span_s: float = 1.0) -> float:
        """Samples per second over the last ``span_s`` seconds before ``now``."""
        with self._lock:
            n = 0
            for s in reversed(self._samples):
                if s.t < now - span_s:
                    break
                n += 1
        return n / span_s
