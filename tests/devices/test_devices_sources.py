"""The newest-sample holder and the reader-thread base every driver and twin is built on."""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from collections.abc import Callable

import pytest

from devices.common.base import HeadSample
from devices.common.sources import InputSource, Latest, ReaderThread


def test_latest_holds_the_newest_sample_and_counts_what_was_put() -> None:
    holder: Latest[HeadSample] = Latest("head")
    assert holder.latest() is None and holder.count == 0
    first, second = HeadSample(1.0, 10.0), HeadSample(2.0, 20.0)
    holder.put(first)
    holder.put(second)
    assert holder.latest() is second and holder.count == 2
    holder.clear()
    assert holder.latest() is None and holder.count == 2  # the count is of everything put
    assert isinstance(holder, InputSource) and holder.name == "head"


def test_latest_is_safe_with_several_writers_and_a_reader() -> None:
    holder: Latest[HeadSample] = Latest("head")
    writers, per_writer = 4, 2000
    put: set[int] = set()
    samples = [
        [HeadSample(float(w * per_writer + k), 0.0) for k in range(per_writer)]
        for w in range(writers)
    ]
    for batch in samples:
        put.update(id(s) for s in batch)
    seen_bad: list[object] = []
    done = threading.Event()

    def write(batch: list[HeadSample]) -> None:
        for s in batch:
            holder.put(s)

    def read() -> None:
        while not done.is_set():
            s = holder.latest()
            if s is not None and id(s) not in put:
                seen_bad.append(s)

    reader = threading.Thread(target=read)
    reader.start()
    threads = [threading.Thread(target=write, args=(b,)) for b in samples]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    done.set()
    reader.join()
    assert holder.count == writers * per_writer  # no lost increments
    assert seen_bad == []
    assert holder.latest() in [b[-1] for b in samples]  # the last put of some writer


class _Counter(ReaderThread):
    """Counts its steps; each step blocks on a queue read with a time-out, as a driver's
    serial or HID read does."""

    def __init__(self, read_timeout_s: float = 0.05) -> None:
        super().__init__("test-reader", join_timeout_s=2.0)
        self.read_timeout_s = read_timeout_s
        self.inbox: queue.Queue[int] = queue.Queue()
        self.steps = 0
        self.setups = 0
        self.teardowns = 0
        self.thread_names: set[str] = set()
        self.daemon: bool | None = None

    def setup(self) -> None:
        self.setups += 1
        self.daemon = threading.current_thread().daemon

    def run_once(self) -> None:
        self.thread_names.add(threading.current_thread().name)
        self.steps += 1
        with contextlib.suppress(queue.Empty):
            self.inbox.get(timeout=self.read_timeout_s)

    def teardown(self) -> None:
        self.teardowns += 1


def _wait(cond: Callable[[], bool], timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.002)


def test_start_and_stop_are_idempotent_and_the_thread_is_a_named_daemon() -> None:
    r = _Counter()
    assert r.stop() and r.join(0.1) and not r.alive and not r.started  # never started
    r.start()
    thread = r._thread
    r.start()  # already running: nothing happens
    assert r._thread is thread
    _wait(lambda: r.steps > 2)
    assert r.stop() and r.stop()
    assert not r.alive and r.started
    assert r.setups == 1 and r.teardowns == 1
    assert r.thread_names == {"test-reader"} and r.daemon is True
    r.start()  # a stopped reader starts a fresh thread
    _wait(lambda: r.setups == 2)
    assert r.stop() and r.teardowns == 2


def test_stop_returns_while_the_step_is_blocked_in_a_read() -> None:
    r = _Counter(read_timeout_s=0.2)
    r.start()
    _wait(lambda: r.steps >= 1)  # now blocked in a 0.2 s read
    t0 = time.monotonic()
    assert r.stop()
    assert time.monotonic() - t0 < 1.0 and not r.alive and r.error is None


def test_a_step_that_blocks_past_the_join_time_out_is_reported(caplog) -> None:
    release = threading.Event()

    class Stuck(ReaderThread):
        def run_once(self) -> None:
            release.wait(5.0)

    r = Stuck("stuck-reader", join_timeout_s=0.05)
    r.start()
    with caplog.at_level(logging.ERROR, logger="devices.common.sources"):
        assert r.stop() is False
    assert r.alive and "stuck-reader did not stop" in caplog.text
    r.start()  # still running: no second thread beside it
    release.set()
    assert r.stop(2.0) and not r.alive


def test_an_exception_in_the_step_is_kept_and_logged_and_teardown_runs(caplog) -> None:
    class Broken(_Counter):
        def run_once(self) -> None:
            super().run_once()
            if self.steps == 3:
                raise ValueError("bad frame")

    r = Broken(read_timeout_s=0.001)
    with caplog.at_level(logging.ERROR, logger="devices.common.sources"):
        r.start()
        assert r.join(5.0)
    assert isinstance(r.error, ValueError) and str(r.error) == "bad frame"
    assert r.steps == 3 and r.teardowns == 1 and not r.alive
    assert "test-reader failed" in caplog.text and "bad frame" in caplog.text
    r.start()  # a restart begins without the old error
    assert r.error is None
    r.stop()


def test_a_failing_teardown_is_reported_too(caplog) -> None:
    class Leaky(_Counter):
        def teardown(self) -> None:
            raise OSError("close failed")

    r = Leaky(read_timeout_s=0.001)
    r.start()
    with caplog.at_level(logging.ERROR, logger="devices.common.sources"):
        assert r.stop()
    assert isinstance(r.error, OSError) and "teardown failed" in caplog.text


def test_a_loop_that_winds_down_runs_until_its_step_says_so() -> None:
    class Session(ReaderThread):
        ends_on_stop = False

        def __init__(self) -> None:
            super().__init__("winding-down")
            self.after_stop = 0

        def run_once(self) -> bool:
            if self.stopping:
                self.after_stop += 1
                return self.after_stop < 3  # three more steps to end the session
            self.sleep(0.01)
            return True

    r = Session()
    r.start()
    time.sleep(0.03)
    assert r.stop() and r.after_stop == 3 and r.error is None


def test_sleep_wakes_up_on_stop() -> None:
    class Sleeper(ReaderThread):
        woke: bool | None = None

        def run_once(self) -> bool:
            self.woke = self.sleep(10.0)
            return False

    r = Sleeper("sleeper")
    r.start()
    _wait(lambda: r.alive)
    t0 = time.monotonic()
    assert r.stop() and time.monotonic() - t0 < 1.0
    assert r.woke is True


@pytest.mark.parametrize("calls", [1, 3])
def test_join_from_inside_the_step_does_not_deadlock(calls: int) -> None:
    results: list[bool] = []

    class SelfStopping(ReaderThread):
        def run_once(self) -> bool:
            results.extend(self.join(0.01) for _ in range(calls))
            self.request_stop()
            return True

    r = SelfStopping("self-stopping")
    r.start()
    assert r.join(2.0) and results == [False] * calls
