"""The run worker: a QObject moved to a QThread that runs one :class:`study.running.runjob.RunJob`.

The worker is the thin Qt adapter of docs/design.md, "Style": the job is a plain object (start-up, run,
shutdown that always runs); the worker only calls it on its thread and turns the end into a
``finished`` signal (queued to the GUI thread). Nothing is signalled per tick: the GUI polls
``job.snapshot()`` (the loop's newest snapshot with the run's progress) on a timer. Stopping goes through the job's
``threading.Event`` (:meth:`RunThread.request_stop`), never through a queued signal, so it works
even while the worker's thread is busy in the loop.
"""

from __future__ import annotations

import logging
import weakref

from PySide6.QtCore import QObject, QThread, Signal, Slot

from study.running.runjob import RunJob, RunResult

log = logging.getLogger(__name__)

_LIVE: weakref.WeakSet[RunThread] = weakref.WeakSet()


def live_run_threads() -> list[RunThread]:
    """The run threads that exist now (the tests' leak check asks this)."""
    return list(_LIVE)


class RunWorker(QObject):
    """Runs ``job.run()`` on the thread it was moved to."""

    finished = Signal(object)  # RunResult, or None when the job failed unexpectedly

    def __init__(self, job: RunJob) -> None:
        super().__init__()
        self.job = job

    @Slot()
    def run(self) -> None:
        result: RunResult | None = None
        try:
            result = self.job.run()
        except Exception:
            # RunJob.run has closed the simulation and its log; report the end anyway.
            log.exception("the run worker failed")
        finally:
            self.finished.emit(result)


class RunThread:
    """One job on one QThread: ``start()``, ``request_stop(reason)``, ``wait()``.

    Connect ``finished`` to a slot of a GUI-thread QObject (a queued connection). The thread
    quits when the worker has finished; ``wait`` joins it.
    """

    def __init__(self, job: RunJob) -> None:
        self.job = job
        self.thread = QThread()
        self.thread.setObjectName(f"run-{job.run_id}")
        self.worker = RunWorker(job)
        self.worker.moveToThread(self.thread)
        self.thread.started.connect(self.worker.run)
        self.worker.finished.connect(self.thread.quit)
        self.finished = self.worker.finished
        _LIVE.add(self)

    @property
    def name(self) -> str:
        return self.thread.objectName()

    def start(self) -> None:
        self.thread.start()

    def request_stop(self, reason: str) -> None:
        self.job.request_stop(reason)

    def is_running(self) -> bool:
        return self.thread.isRunning()

    def wait(self, timeout_ms: int = 10_000) -> bool:
        """Join the thread; True when it has ended."""
        if not self.thread.isRunning():
            return True
        return bool(self.thread.wait(timeout_ms))
