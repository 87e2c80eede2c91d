"""Helper process of test_gui_session: a console that resumes a participant, starts the pending
run (paced, synthetic participant) and reports its ticks until the test kills it with SIGKILL.

    python tests/gui/gui_kill_target.py ROOT PID
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from PySide6.QtWidgets import QApplication

from app.main_window import MainWindow
from app.scripted import ScriptedSession, pump, wait_until
from app.session import ConsoleSettings
from devices.rig import DeviceConfig


def main(root: str, pid: str) -> None:
    app = QApplication(sys.argv[:1])
    window = MainWindow(
        ConsoleSettings(root=Path(root), fpv_mirror=False), DeviceConfig(mode="synthetic")
    )
    window.show()
    script = ScriptedSession(window)
    script.resume(pid)
    window.current_page().start_button.click()
    runs = window.session.runs
    wait_until(lambda: runs.job is not None and runs.job.snapshot() is not None, 30, "ticks")
    while True:  # until killed
        snap = runs.job.snapshot()
        print(f"TICK {runs.job.run_id} {snap.tick}", flush=True)
        pump(0.1)
        time.sleep(0.0)
    del app


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
