"""Scripted transports for device tests (pymeasure's ``expected_protocol`` idea): every write
must be the next scripted one, its reply is queued for reading, and the test checks at the end
that every scripted exchange was consumed."""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence


class FakeClock:
    """Monotonic time that moves only when told to (or by ``step`` per call when set)."""

    def __init__(self, t: float = 100.0, step: float = 0.0) -> None:
        self.t = t
        self.step = step

    def __call__(self) -> float:
        self.t += self.step
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


class ScriptedPort:
    """A serial port double: ``exchanges`` is a list of (expected write, reply bytes)."""

    def __init__(
        self,
        exchanges: Sequence[tuple[bytes, bytes]] = (),
        clock: FakeClock | None = None,
        read_timeout: float = 0.02,
    ) -> None:
        self.exchanges = deque(exchanges)
        self.rx = bytearray()
        self.written: list[bytes] = []
        self.clock = clock
        self.timeout = read_timeout
        self.read_error: Exception | None = None
        self.closed = False

    def write(self, data: bytes) -> int:
        assert self.exchanges, f"unexpected write {data.hex(' ')}"
        expected, reply = self.exchanges.popleft()
        assert data == expected, f"wrote {data.hex(' ')}, expected {expected.hex(' ')}"
        self.written.append(data)
        self.rx += reply
        return len(data)

    def feed(self, data: bytes) -> None:
        """Bytes the device sends unasked (streamed samples, junk)."""
        self.rx += data

    @property
    def in_waiting(self) -> int:
        return len(self.rx)

    def read(self, size: int = 1) -> bytes:
        if self.read_error is not None:
            raise self.read_error
        if not self.rx:
            if self.clock is not None:
                self.clock.advance(self.timeout or 0.0)  # a read that times out takes time
            return b""
        out = bytes(self.rx[:size])
        del self.rx[:size]
        return out

    def reset_input_buffer(self) -> None:
        self.rx.clear()

    def close(self) -> None:
        self.closed = True

    def assert_consumed(self) -> None:
        assert not self.exchanges, f"{len(self.exchanges)} scripted exchanges never happened"


class FakeHid:
    """A hidapi device double: ``read`` returns the scripted reports, then nothing."""

    def __init__(self, reports: Sequence[bytes | list[int]] = ()) -> None:
        self.reports = deque(list(r) for r in reports)
        self.reads: list[tuple[int, int]] = []
        self.error: Exception | None = None
        self.closed = False

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]:
        self.reads.append((max_length, timeout_ms))
        if self.error is not None:
            raise self.error
        return self.reports.popleft() if self.reports else []

    def close(self) -> None:
        self.closed = True

    def assert_consumed(self) -> None:
        assert not self.reports, f"{len(self.reports)} scripted reports never read"
