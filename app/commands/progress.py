"""The commands' progress on stderr: one bar for every long command (analyze, demo, power,
export-bids), fed by the ``progress(phase, done, total)`` callbacks of the study code."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class ProgressBar:
    """A progress bar on stderr, one per phase: redrawn in place on a terminal (at most every
    0.1 s), otherwise a line every 2 s and at the end of the phase (logs stay readable)."""

    WIDTH = 30

    def __init__(self, stream: TextIO | None = None) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.phase = ""
        self.mark = self.t0 = time.monotonic()  # when the last phase ended
        self.last = 0.0

    def __call__(self, phase: str, i: int, n: int) -> None:
        now = time.monotonic()
        if phase != self.phase:
            if self.phase and self.tty:
                self.stream.write("\n")
            # A phase announced with 0 done starts now; one first heard of when its first
            # item is done started when the previous phase ended.
            self.phase, self.t0, self.last = phase, now if i == 0 else self.mark, 0.0
        if i < n and now - self.last < (0.1 if self.tty else 2.0):
            return
        self.last = now
        frac = i / n if n else 1.0
        fill = round(self.WIDTH * frac)
        line = (
            f"{phase:>22s} [{'#' * fill}{'.' * (self.WIDTH - fill)}] {i}/{n} {now - self.t0:.1f} s"
        )
        self.stream.write(("\r" + line) if self.tty else (line + "\n"))
        if i >= n:
            if self.tty:
                self.stream.write("\n")
            self.phase, self.mark = "", now
        self.stream.flush()
