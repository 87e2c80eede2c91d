"""``python -m app.screenshots [DIR]``: a PNG of each main page of the console (for the README).

Runs a whole scripted session (:mod:`app.scripted`) of a synthetic participant in a temporary
results root, with the runs free-running, and grabs the window at each main page: the start
screen, consent, demographics, a calibration pose with its live plot, the calibration summary, a
run in the monitor, the questionnaires, the final page, a replay, and the desktop FPV mirror.
Works under ``QT_QPA_PLATFORM=offscreen`` (``make screenshots``).
"""

from __future__ import annotations

import logging
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from PySide6.QtWidgets import QApplication, QWidget

from app.main_window import MainWindow
from app.scripted import ScriptedSession, pump, wait_until
from app.session import ConsoleSettings
from devices.common.base import TransmitterSample
from devices.rig import DeviceConfig
from widgets.questionnaires import FinalPage, SUSPage, TLXPage

log = logging.getLogger(__name__)
SIZE = (1400, 900)

# (file name, the scripted event or step that shows it, a caption for the README)
SHOTS = {
    "start": "Start screen: results root, devices, register (the ledger assigns the starting "
    "interface) or resume with each participant's progress",
    "device_check": "The pre-session device check: found, rate, sample age and values of every "
    "device, the OpenXR runtime",
    "tx_setup": "Transmitter set-up: the prompt, a live bar per channel, the controls found",
    "lab_settings": "Lab settings: every table of the settings file, validated before it is saved",
    "consent": "Consent: the versioned text, the checkbox and the experimenter's initials",
    "demographics": "Demographics (participant-facing, large type)",
    "calibration_pose": "Calibration: one of the 13 poses with its live plot, the deadzone "
    "and the limits captured so far",
    "calibration_summary": "Calibration summary: this participant's spans next to the paper's "
    "Table I",
    "run_monitor": "A recorded run in the experimenter monitor: top view, counters, commands",
    "tlx_ratings": "NASA-TLX: six ratings on 21-mark scales with their definitions",
    "tlx_pairs": "NASA-TLX: the 15 pairwise comparisons in random order",
    "sus": "SUS: ten items",
    "final": "After both blocks: preference, motion sickness, comments",
    "done": "The end of the session",
    "replay": "Replay: scrub through any recorded run",
    "fpv_mirror": "The participant's FPV in the desktop mirror window",
}


class _StillRadio:
    """A transmitter at rest, its sticks centred (the set-up page's first step passes)."""

    def latest(self) -> TransmitterSample:
        return TransmitterSample(time.monotonic(), (0.0,) * 8)


class Shooter:
    def __init__(self, window: MainWindow, out: Path) -> None:
        self.window = window
        self.out = out
        self.taken: list[Path] = []

    def grab(self, name: str, widget: QWidget | None = None) -> None:
        pump(0.25)
        view = self.window.participant_view
        # A questionnaire is in the participant's own view, not in the console window.
        w = widget or (view if view.showing else self.window)
        if w is view and view.isFullScreen():  # the picture at the console's size
            view.showNormal()
            view.resize(*SIZE)
            pump(0.25)
        path = self.out / f"{name}.png"
        if not w.grab().save(str(path)):
            raise OSError(f"could not write {path}")
        self.taken.append(path)
        log.info("wrote %s", path)

    def on_step(self, step_id: str, page: QWidget) -> None:
        if step_id in ("consent", "demographics"):
            self.grab(step_id)
        elif step_id == "final":
            final = self.window.current_page()
            assert isinstance(final, FinalPage), type(final)
            final.preference.choose("body")
            final.sickness.choose("neutral")
            self.grab("final")
        elif step_id.endswith(".sus") and "sus" not in [p.stem for p in self.taken]:
            assert isinstance(page, SUSPage), type(page)
            page.answer(0, 4)
            page.answer(1, 2)
            self.grab("sus")
        elif step_id.endswith(".tlx") and "tlx_ratings" not in [p.stem for p in self.taken]:
            assert isinstance(page, TLXPage), type(page)
            for key, v in zip(page.scales, (55, 80, 40, 25, 65, 30), strict=True):
                page.scales[key].set_value(v)
            self.grab("tlx_ratings")

    def on_event(self, name: str, page: Any) -> None:
        taken = [p.stem for p in self.taken]
        if name == "pose:torso_right" and "calibration_pose" not in taken:
            pump(2.5)  # a few seconds of the scrolling plot
            self.grab("calibration_pose")
        elif name == "calibration-summary":
            self.grab("calibration_summary")
        elif name == "tlx-pairs" and "tlx_pairs" not in taken:
            self.grab("tlx_pairs")
        elif name == "run-mid" and self.window.session.step is not None:
            step = self.window.session.step
            if step.recorded and "run_monitor" not in taken:
                self.grab("run_monitor")
                runs = self.window.session.runs
                assert runs is not None and runs.job is not None  # the middle of a run
                host = self.window.mirror
                host.enabled = True  # the FPV mirror for this run only (GL on the GUI thread)
                host.show(runs.job.course, runs.fpv_frame)
                mirror = host.mirror
                wait_until(lambda: mirror.frames_shown > 3, 30, "the FPV mirror")
                self.grab("fpv_mirror", host.window or host.dock)
                host.close()
                host.enabled = False


def main(argv: list[str]) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    out = Path(argv[0]) if argv else Path("docs/screenshots")
    out.mkdir(parents=True, exist_ok=True)
    app = QApplication.instance() or QApplication(sys.argv[:1])
    with tempfile.TemporaryDirectory(prefix="swarm-study-shots-") as tmp:
        window = MainWindow(
            ConsoleSettings(root=Path(tmp) / "participants", fpv_mirror=False),
            DeviceConfig(mode="synthetic", free_running=True, time_scale=10.0),
        )
        window.resize(*SIZE)
        window.show()
        shooter = Shooter(window, out)
        script = ScriptedSession(window, seed=4)
        script.before_step = shooter.on_step
        script.on_event = shooter.on_event
        try:
            panel = window.start_page.device_check
            panel.duration_s = 1.0
            panel.start()
            wait_until(lambda: panel.report is not None, 30, "the device check")
            shooter.grab("device_check")
            dialog = window.open_transmitter_setup()
            dialog.resize(760, 560)
            page = window.tx_setup_page
            assert page is not None
            page.source = _StillRadio()  # the synthetic twin flies at 10x: show a radio at rest
            page.restart()
            pump(1.5)  # the rest pose is held: the page asks for the first control
            shooter.grab("tx_setup", dialog)
            dialog.reject()
            settings = window.edit_lab_settings()
            settings.tabs.setCurrentIndex(1)
            shooter.grab("lab_settings", settings)
            settings.close()
            script.register("P01")
            script.run_to_end()
            shooter.grab("done")
            participant = window.model.participant
            assert participant is not None
            run_dir = participant.completed_run(participant.protocol.recorded_steps()[-1].id)
            window.show_start()
            window.start_page.experimenter_edit.setText("EX")
            shooter.grab("start")
            assert run_dir is not None
            window.open_replay(run_dir)
            window.replay.seek(30.0)
            shooter.grab("replay")
        finally:
            window.close()
            window.shutdown()
    del app
    for name in SHOTS:
        if not (out / f"{name}.png").exists():
            log.error("missing screenshot %s", name)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
