"""Run-loop tick jitter in a console session (docs/design.md section 11).

Bar: tick jitter p99 under 1 ms at 100 Hz while the GUI updates its live plots.

The console itself runs a recorded run paced at 100 Hz (a synthetic participant on the
transmitter, the run loop on its QThread worker), while the GUI thread redraws the experimenter
monitor (top view, counters, command bars) from the newest snapshot at 30 Hz and the device bar
at 5 Hz: what the console does during a run; the bar is checked on this case. A second case adds
a pyqtgraph scrolling plot of the last six seconds of two commands redrawn at 30 Hz (the
calibration wizard's kind of plot, which the console does not show during runs), to show what a
pyqtgraph redraw costs the loop. Jitter is the lateness of each tick's start after its deadline
(the run loop's own record). The GUI runs a Qt event loop, as the console does. For comparison the same paced run without any GUI (the job on a
plain thread) is measured first. A last case shows the desktop FPV mirror (rendered on the GUI
thread with this machine's OpenGL; with a headset the FPV renders on the headset thread). The
machine's other load shows in every case.

``BENCH_LOOP_S`` sets the seconds measured per case (default 20).
"""

from __future__ import annotations

import os
import tempfile
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np

from benchmarks.results import Figure

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

BAR_P99_S = 0.001


def _prepare(root: Path) -> str:
    """A synthetic participant whose next step is a recorded transmitter run."""
    from devices.rig import DeviceConfig, DeviceRig
    from study.records.participants import ResultsRoot
    from study.records.protocol import RECORDED_RUN
    from study.records.questionnaires import Demographics
    from study.running.runjob import RunJob

    p = ResultsRoot(root).register("P01", seed=5, synthetic=True)  # seed 5: transmitter first
    p.submit_consent("benchmark", "bench", "EX", True)
    p.submit_demographics(
        Demographics(
            30,
            {
                "gender": "prefer not to say",
                "handedness": "right",
                "vr_experience": "none",
                "drone_experience": "none",
                "gaming_experience": "none",
            },
        )
    )
    with DeviceRig(DeviceConfig(mode="synthetic", free_running=True, time_scale=10.0)) as rig:
        while (step := p.next_step()) is not None and step.kind != RECORDED_RUN:
            job = RunJob(p, rig)
            job.run(practice_s=1.0)
            job.finish()
    return p.id


def _stats(lateness: np.ndarray) -> dict[str, float]:
    return {
        "ticks": float(len(lateness)),
        "p50_ms": float(np.percentile(lateness, 50)) * 1e3,
        "p99_ms": float(np.percentile(lateness, 99)) * 1e3,
        "max_ms": float(lateness.max()) * 1e3,
        "late_frac": float((lateness > 0.001).mean()),
    }


def measure_headless(root: Path, pid: str, seconds: float) -> dict[str, float]:
    from devices.rig import DeviceConfig, DeviceRig
    from study.records.participants import ResultsRoot
    from study.running.runjob import RunJob

    p = ResultsRoot(root).open(pid)
    with DeviceRig(DeviceConfig(mode="synthetic")) as rig:
        job = RunJob(p, rig)
        worker = threading.Thread(target=job.run, name="bench-run")
        worker.start()
        time.sleep(seconds)
        job.request_stop("benchmark over")
        worker.join(30)
        job.finish()
    return _stats(job.loop.stats.lateness_values())


def measure_gui(
    root: Path, pid: str, seconds: float, extra_plot: bool, mirror: bool = False
) -> dict[str, float]:
    from PySide6.QtCore import QEventLoop, QTimer
    from PySide6.QtWidgets import QApplication

    from app.commands.gui import close_window
    from app.gui_runtime import GuiRuntime
    from app.main_window import MainWindow
    from app.scripted import ScriptedSession, wait_until
    from app.session import ConsoleSettings
    from devices.rig import DeviceConfig
    from widgets.liveplot import ScrollingPlot

    app = QApplication.instance() or QApplication([])
    runtime = GuiRuntime()  # the console's process settings, as `swarm-study gui` has them
    runtime.install()
    window = MainWindow(
        ConsoleSettings(root=root, fpv_mirror=mirror), DeviceConfig(mode="synthetic")
    )
    window.session.run_active_changed.connect(runtime.set_run_active)
    window.resize(1400, 900)
    window.show()
    plot = ScrollingPlot([("fwd", "#1b6ac9"), ("yaw", "#c93c1b")], window_s=6.0)
    plot.resize(800, 300)
    if extra_plot:
        plot.show()
    try:
        ScriptedSession(window).resume(pid)
        page = window.current_page()
        page.start_button.click()
        runs = window.session.runs
        job = runs.job
        wait_until(lambda: job.snapshot() is not None, 20, "the first tick")
        hist_t: deque[float] = deque(maxlen=600)
        hist_u: deque[np.ndarray] = deque(maxlen=600)
        redraws = [0]

        def redraw() -> None:
            snap = job.snapshot()
            if snap is None:
                return
            hist_t.append(snap.t)
            hist_u.append(snap.u)
            u = np.asarray(hist_u)
            plot.set_data(np.asarray(hist_t), {"fwd": u[:, 0], "yaw": u[:, 3]})
            redraws[0] += 1

        timer = QTimer()
        timer.setInterval(33)
        timer.timeout.connect(redraw)
        if extra_plot:
            timer.start()
        # A Qt event loop, as in a session (app.quit would ask the window to close), for the
        # measured seconds.
        loop = QEventLoop()
        QTimer.singleShot(int(seconds * 1000), loop.quit)
        loop.exec()
        timer.stop()
        runs.stop("benchmark over")
        wait_until(lambda: not runs.running, 30, "the run to stop")
        out = _stats(job.loop.stats.lateness_values())
        out["monitor_frames"] = float(page.monitor.frames_shown)
        mw = window.mirror.window
        out["mirror_frames"] = float(mw.mirror.frames_shown) if mw is not None else 0.0
        out["plot_redraws"] = float(redraws[0])
        out["resyncs"] = float(job.loop.stats.resyncs)
        return out
    finally:
        plot.close()
        window.close()
        close_window(window)
        del window
        runtime.uninstall()
        del app


def _line(name: str, s: dict[str, float]) -> str:
    return (
        f"{name:<28} ticks {s['ticks']:6.0f}  p50 {s['p50_ms']:6.3f} ms  "
        f"p99 {s['p99_ms']:6.3f} ms  max {s['max_ms']:7.3f} ms  "
        f"late(>1 ms) {100 * s['late_frac']:5.2f} %"
    )


def main() -> list[Figure]:
    seconds = float(os.environ.get("BENCH_LOOP_S", "20"))
    with tempfile.TemporaryDirectory(prefix="bench-loop-") as tmp:
        root = Path(tmp) / "participants"
        pid = _prepare(root)
        headless = measure_headless(root, pid, seconds)
        print(_line("paced loop, no GUI", headless))
        gui = measure_gui(root, pid, seconds, extra_plot=False)
        print(_line("paced loop + console GUI", gui))
        print(
            f"  {gui['monitor_frames']:.0f} monitor frames in {seconds:g} s; "
            f"schedule restarts {gui['resyncs']:.0f}"
        )
        extra = measure_gui(root, pid, seconds, extra_plot=True)
        print(_line("  ... + a pyqtgraph plot", extra))
        print(
            f"  {extra['monitor_frames']:.0f} monitor frames, {extra['plot_redraws']:.0f} "
            f"pyqtgraph redraws in {seconds:g} s; schedule restarts {extra['resyncs']:.0f}"
        )
        fpv = measure_gui(root, pid, seconds, extra_plot=False, mirror=True)
        print(_line("  ... + the FPV mirror", fpv))
        print(
            f"  {fpv['monitor_frames']:.0f} monitor frames, {fpv['mirror_frames']:.0f} FPV "
            f"frames rendered on the GUI thread in {seconds:g} s (this machine's OpenGL)"
        )
        ratio = gui["p99_ms"] / (BAR_P99_S * 1e3)
        print(
            f"tick jitter p99 with the GUI: {gui['p99_ms']:.3f} ms; bar < 1 ms: "
            f"{ratio:.2f} of the bar ({'meets' if ratio < 1 else 'MISSES'} it)"
        )
    return [
        Figure("loop.jitter_p99_gui_ms", gui["p99_ms"], "ms", BAR_P99_S * 1e3, "lower"),
        Figure("loop.jitter_p99_headless_ms", headless["p99_ms"], "ms"),
        Figure("loop.jitter_p99_gui_plot_ms", extra["p99_ms"], "ms"),
        Figure("loop.jitter_p99_gui_mirror_ms", fpv["p99_ms"], "ms"),
    ]


if __name__ == "__main__":
    main()
