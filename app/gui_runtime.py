"""Process-wide settings of a console process, owned by the command that starts the GUI.

Two interpreter settings matter to a Qt console with worker threads, and both are the process's,
not a window's, so :func:`app.commands.gui.run` (and the benchmarks that measure a console) own
them through :class:`GuiRuntime`:

* **Garbage is collected on the GUI thread only.** Windows, pages and their plot items live in
  reference cycles (signal lambdas, children that point at their parent). Python's cyclic
  collector runs in whichever thread happens to allocate when a generation fills up: the run
  loop, the device thread, or the GUI thread in the middle of dispatching an event. Destroying a
  Qt widget tree from there runs C++ destructors that send events to filters written in Python
  while the collector is half-way through the cycle: the fatal "during garbage collection"
  crashes seen on study days. Automatic collection is therefore switched off, and a GUI-thread timer
  collects the generations that are due, the way pyqtgraph's ``GarbageCollector`` does.
* **During a run** a full (oldest-generation) pass over the console's heap holds the GIL for tens
  of milliseconds, which would push the run loop off its tick deadlines. What exists at the
  start of a run is moved out of the collector's reach (``gc.freeze``) and given back at the end;
  the young generations are still collected while the run goes. The interpreter also hands the
  GIL over after 0.5 ms instead of 5 ms, so the run-loop thread waking at a deadline gets it back
  promptly while the GUI thread redraws.

Everything is restored by :meth:`GuiRuntime.uninstall` (idempotent).
"""

from __future__ import annotations

import gc
import logging
import sys

from PySide6.QtCore import QObject, QTimer, Slot

log = logging.getLogger(__name__)

GIL_SWITCH_INTERVAL_S = 0.0005
COLLECT_INTERVAL_MS = 250


class GuiThreadCollector(QObject):
    """Automatic garbage collection off; a GUI-thread timer collects what is due instead.

    A generation is collected when its count passes the interpreter's own threshold, so the
    amount of work per pass is what the automatic collector would have done, only on this
    thread and between events. ``full=False`` (during a run) leaves the oldest generation alone.
    """

    def __init__(self, interval_ms: int = COLLECT_INTERVAL_MS, parent: QObject | None = None):
        super().__init__(parent)
        self.interval_ms = interval_ms
        self.full = True
        self.collections = [0, 0, 0]
        self._was_enabled = False
        self._installed = False
        self.timer = QTimer(self)
        self.timer.setInterval(interval_ms)
        self.timer.timeout.connect(self.check)

    @property
    def installed(self) -> bool:
        return self._installed

    def install(self) -> None:
        if self._installed:
            return
        self._was_enabled = gc.isenabled()
        gc.disable()
        self._installed = True
        self.timer.start()

    def uninstall(self) -> None:
        if not self._installed:
            return
        self.timer.stop()
        self._installed = False
        gc.collect()
        if self._was_enabled:
            gc.enable()

    @Slot()
    def check(self) -> None:
        """Collect the oldest generation whose count is over its threshold (if any)."""
        t0, t1, t2 = gc.get_threshold()
        c0, c1, c2 = gc.get_count()
        gen = -1
        if c0 > t0:
            gen = 0
            if c1 > t1:
                gen = 1
                if c2 > t2 and self.full:
                    gen = 2
        if gen >= 0:
            gc.collect(gen)
            self.collections[gen] += 1


class GuiRuntime:
    """The console process's interpreter settings (see the module docstring)."""

    def __init__(self, collect_interval_ms: int = COLLECT_INTERVAL_MS) -> None:
        self.collector = GuiThreadCollector(collect_interval_ms)
        self._switch_interval: float | None = None
        self._frozen = False

    def install(self) -> None:
        if self._switch_interval is None:
            self._switch_interval = sys.getswitchinterval()
            sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
        self.collector.install()

    def set_run_active(self, active: bool) -> None:
        """A run started (freeze the heap, young generations only) or ended (thaw it)."""
        if active and not self._frozen:
            gc.collect()  # what is garbage now is not carried through the run
            gc.freeze()
            self._frozen = True
            self.collector.full = False
        elif not active and self._frozen:
            gc.unfreeze()
            self._frozen = False
            self.collector.full = True

    def uninstall(self) -> None:
        self.set_run_active(False)
        self.collector.uninstall()
        self.collector.timer.deleteLater()
        if self._switch_interval is not None:
            sys.setswitchinterval(self._switch_interval)
            self._switch_interval = None
