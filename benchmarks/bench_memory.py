"""A study day in one console: resident memory across synthetic participants.

Bar: the console's RSS stays within 50 MB from the end of the first participant to the end of
the last of 14, walked through the whole protocol in one window (the scripted experimenter of
:mod:`app.scripted` at the console's own widgets, the runs flown free-running by the rig's
synthetic participant).

Between two participants control returns to the Qt event loop, as it does in the console
between any two clicks: the benchmark delivers the deferred deletions there, at its top level
where no widget code is on the stack. Within a participant nothing is flushed: the run pages,
run loops and simulations must be given back by the console itself (``release``), not by Qt's
deferred deletion, which a nested wait never reaches. RSS is read from ``/proc/self/statm``
(Linux; elsewhere the benchmark reports nothing). ``BENCH_MEMORY_PARTICIPANTS`` (default 14).
"""

from __future__ import annotations

import gc
import os
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.results import Figure

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

BAR_GROWTH_MB = 50.0


def rss_mb() -> float:
    with open("/proc/self/statm", encoding="ascii") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def main() -> list[Figure]:
    if not sys.platform.startswith("linux"):
        print("bench_memory: RSS is read from /proc (Linux only); skipped")
        return []
    from PySide6.QtCore import QCoreApplication, QEvent
    from PySide6.QtWidgets import QApplication

    from app.gui_runtime import GuiRuntime
    from app.main_window import MainWindow
    from app.scripted import ScriptedSession
    from app.session import ConsoleSettings
    from devices.rig import DeviceConfig

    n = int(os.environ.get("BENCH_MEMORY_PARTICIPANTS", "14"))
    app = QApplication.instance() or QApplication([])
    runtime = GuiRuntime()
    runtime.install()
    rss: list[float] = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            window = MainWindow(
                ConsoleSettings(root=Path(tmp) / "participants", fpv_mirror=False),
                DeviceConfig(mode="synthetic", free_running=True, time_scale=10.0),
            )
            window.show()
            script = ScriptedSession(window, seed=4)
            start = rss_mb()
            for i in range(n):
                t0 = time.monotonic()
                script.register()
                script.run_to_end()
                window.show_start()
                # Back in the event loop between participants: deferred deletions happen.
                for _ in range(3):
                    app.processEvents()
                    QCoreApplication.sendPostedEvents(None, QEvent.Type.DeferredDelete.value)
                gc.collect()
                rss.append(rss_mb())
                print(
                    f"participant {i + 1:2d}/{n}: RSS {rss[-1]:6.0f} MB "
                    f"({time.monotonic() - t0:.0f} s)",
                    flush=True,
                )
            window.shutdown()
            window.close()
            window.deleteLater()
            QCoreApplication.sendPostedEvents(None, QEvent.Type.DeferredDelete.value)
    finally:
        runtime.uninstall()
    growth = rss[-1] - rss[0] if len(rss) > 1 else 0.0
    print(
        f"RSS {start:.0f} MB at start, {rss[0]:.0f} MB after the first participant, "
        f"{rss[-1]:.0f} MB after {n} (peak {max(rss):.0f} MB): growth {growth:+.0f} MB; "
        f"bar <= {BAR_GROWTH_MB:g} MB"
    )
    return [
        Figure("memory.rss_growth_mb", growth, "MB", BAR_GROWTH_MB, better="lower"),
        Figure("memory.rss_after_first_mb", rss[0], "MB"),
        Figure("memory.participants", float(n), ""),
    ]


if __name__ == "__main__":
    main()
