"""One console process for :mod:`benchmarks.bench_first_start` (run as ``python -m``).

The scenario of a study day after a fresh install: the console opens on simulated devices in
real time (laptop mode) with an empty compiled-code cache (the caller points ``NUMBA_CACHE_DIR``
at a new folder), stays on the start screen for ``--wait`` seconds, a participant is registered,
consents, answers the demographics and is calibrated, and the experimenter clicks Start on the
first run page. Printed as one JSON line: how long the click took to return, when the page left
its ready state, when the swarm's first tick came (all from the click), and the input faults the
run logged in its first second.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from PySide6.QtWidgets import QApplication


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--root", type=Path, required=True)
    parser.add_argument("--wait", type=float, default=60.0)
    args = parser.parse_args(argv)

    from app.gui_runtime import GuiRuntime
    from app.main_window import MainWindow
    from app.scripted import ScriptedSession, pump, wait_until
    from app.session import ConsoleSettings
    from devices.rig import DeviceConfig
    from study.records.protocol import RUN_KINDS
    from widgets.runpage import READY

    app = QApplication.instance() or QApplication(sys.argv[:1])  # noqa: F841 - kept alive
    runtime = GuiRuntime()
    runtime.install()
    t_open = time.perf_counter()
    window = MainWindow(
        ConsoleSettings(root=args.root, fpv_mirror=False), DeviceConfig(mode="simulated")
    )
    window.show()
    pump(args.wait)
    script = ScriptedSession(window)
    script.register("P01")
    while script.current_step() is not None and script.current_step().kind not in RUN_KINDS:
        script.do_step()
    page = script.page
    ctrl = window.session.runs
    wait_until(lambda: not page.start_blocked, 10, "neutral input")
    t0 = time.perf_counter()
    page.start_button.click()
    returned = time.perf_counter() - t0
    reacted = returned if page.state != READY else float("nan")
    first_tick = float("nan")
    deadline = t0 + 60.0
    while time.perf_counter() < deadline:
        if reacted != reacted and page.state != READY:
            reacted = time.perf_counter() - t0
        job = ctrl.job
        snap = job.snapshot() if job is not None else None
        if snap is not None and snap.tick >= 1:
            first_tick = time.perf_counter() - t0
            break
        pump(0.002)
    pump(1.0)
    job = ctrl.job
    faults = 0 if job is None else int(job.snapshot().progress.faults)
    window.session.runs.stop("benchmark over")
    wait_until(lambda: not window.session.run_active, 20, "the run to stop")
    window.shutdown()
    runtime.uninstall()
    print(
        json.dumps(
            {
                "opened_s": round(t0 - t_open, 2),
                "click_returned_s": returned,
                "page_reacted_s": reacted,
                "first_tick_s": first_tick,
                "faults_first_s": faults,
                "warmup": getattr(window, "warmup_state", lambda: "n/a")(),
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
