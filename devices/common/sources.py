"""What every device is to the rest of the program: a source of timestamped samples.

Three pieces, shared by every driver, simulated twin and the rig:

* :class:`InputSource` is the protocol the run loop and the rig poll: a ``name`` and
  ``latest()``, the newest sample or None, never blocking. A source is generic in its sample type,
  so ``InputSource[ImuSample]`` says what ``latest()`` returns.
* :class:`Latest` holds the newest sample of one source. A reader thread (or the simulated
  person's step) puts, any thread reads; the count says how many samples were put, so a test or
  a status line can tell a source that delivers from one that repeats itself.
* :class:`ReaderThread` runs a device's ``run_once()`` step in a named daemon thread until it is
  stopped. The step reads with a time-out, so a stop is seen within one read; an exception the
  step does not handle ends the thread and is kept in ``error`` (and logged) instead of vanishing
  with the thread. ``start``, ``stop`` and ``join`` may be called any number of times.

Before this module each driver kept its own newest-sample slot and its own thread with its own
start/stop, and each got the corner cases (a second start, a stop during a blocking read, an
unexpected exception) a little differently.
"""

from __future__ import annotations

import logging
import threading
from typing import ClassVar, Generic, Protocol, TypeVar, runtime_checkable

log = logging.getLogger(__name__)


class Timestamped(Protocol):
    """A sample: ``t`` is the host's ``time.monotonic()`` (or the virtual clock) at arrival."""

    @property
    def t(self) -> float: ...


SampleT = TypeVar("SampleT", bound=Timestamped)
SampleT_co = TypeVar("SampleT_co", bound=Timestamped, covariant=True)


@runtime_checkable
class InputSource(Protocol[SampleT_co]):
    """Anything the run loop can poll: a driver, a simulated twin, a synthetic participant.

    ``latest()`` returns the newest sample or None when nothing has arrived yet; it never blocks.
    ``name`` labels the source in the status bar and in ``fault`` events.
    """

    name: str

    def latest(self) -> SampleT_co | None: ...


class Latest(Generic[SampleT]):
    """The newest sample of one source; :meth:`put` from one or more writers, :meth:`latest`
    from any thread without blocking.

    ``put`` takes a lock so that the sample and :attr:`count` always agree; ``latest`` reads one
    reference, which is atomic, so the run loop's hot path (several reads per tick) takes no lock.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self._sample: SampleT | None = None
        self._count = 0
        self._lock = threading.Lock()

    def put(self, sample: SampleT) -> None:
        """Publish ``sample`` as the newest one."""
        with self._lock:
            self._sample = sample
            self._count += 1

    def latest(self) -> SampleT | None:
        return self._sample

    def clear(self) -> None:
        """Forget the newest sample (the count stays: it counts what was ever put)."""
        with self._lock:
            self._sample = None

    @property
    def count(self) -> int:
        """How many samples have been put."""
        return self._count


class ReaderThread:
    """A device's reader loop in a named daemon thread: override :meth:`run_once`.

    The loop calls :meth:`setup` once, then :meth:`run_once` until :meth:`stop` is called or
    ``run_once`` returns False, then :meth:`teardown`, which always runs. ``run_once`` must not
    block for long (read with a time-out, wait with :meth:`sleep`): a stop is honoured between
    two steps. An exception from a hook ends the loop; it is logged and kept in :attr:`error`
    (the status bar shows it) rather than lost with the thread.

    ``start`` on a running thread does nothing, and once the thread has ended it starts a fresh
    one; ``stop`` and ``join`` on a thread that never started or has ended return at once.

    A loop that must wind something down before it ends (the headset asks its runtime to end the
    session) sets :attr:`ends_on_stop` to False: it then runs until ``run_once`` returns False,
    reading :attr:`stopping` to know that it should.
    """

    ends_on_stop: ClassVar[bool] = True

    def __init__(self, thread_name: str, *, join_timeout_s: float = 2.0) -> None:
        self.thread_name = thread_name
        self.join_timeout_s = join_timeout_s
        self.error: Exception | None = None  # what ended the loop, if it did not end cleanly
        self._stop_requested = threading.Event()
        self._thread: threading.Thread | None = None

    # -- hooks, run in the thread ------------------------------------------------------------
    def setup(self) -> None:
        """Before the first step (open what belongs to the thread)."""

    def run_once(self) -> bool | None:
        """One step of the loop; return False to end it."""
        raise NotImplementedError

    def teardown(self) -> None:
        """After the last step, however the loop ended."""

    # -- owner side ----------------------------------------------------------------------------
    @property
    def started(self) -> bool:
        """True once :meth:`start` has run a thread (even if it has ended since)."""
        return self._thread is not None

    @property
    def alive(self) -> bool:
        """True while the thread runs."""
        return self._thread is not None and self._thread.is_alive()

    @property
    def stopping(self) -> bool:
        """True once a stop has been asked for (the step may end early)."""
        return self._stop_requested.is_set()

    def sleep(self, seconds: float) -> bool:
        """Wait ``seconds``, or less when a stop is asked for; True when it was."""
        return self._stop_requested.wait(seconds)

    def start(self) -> None:
        """Run the loop in its thread (nothing happens while it already runs)."""
        if self.alive:
            return
        self._stop_requested.clear()
        self.error = None
        self._thread = threading.Thread(target=self._main, name=self.thread_name, daemon=True)
        self._thread.start()

    def request_stop(self) -> None:
        """Ask the loop to end after its current step, without waiting for it."""
        self._stop_requested.set()

    def stop(self, timeout_s: float | None = None) -> bool:
        """Ask the loop to end and wait for it (``join_timeout_s`` by default); True when the
        thread has ended (or never ran). A thread that does not end in time is logged."""
        self._stop_requested.set()
        timeout = self.join_timeout_s if timeout_s is None else timeout_s
        if self.join(timeout):
            return True
        log.error("%s did not stop within %.1f s", self.thread_name, timeout)
        return False

    def join(self, timeout_s: float | None = None) -> bool:
        """Wait for the loop to end (by a stop or by itself); True when it has."""
        thread = self._thread
        if thread is None:
            return True
        if thread is threading.current_thread():
            return False  # a step stopping its own loop: it ends when the step returns
        thread.join(timeout_s)
        return not thread.is_alive()

    def _main(self) -> None:
        try:
            self.setup()
            while not (self.ends_on_stop and self._stop_requested.is_set()):
                if self.run_once() is False:
                    break
        except Exception as exc:
            self.error = exc
            log.exception("%s failed", self.thread_name)
        finally:
            try:
                self.teardown()
            except Exception as exc:
                if self.error is None:
                    self.error = exc
                log.exception("%s: teardown failed", self.thread_name)
