"""Fixtures of the console tests: a console on a temporary results root with synthetic devices,
and a headless fast-forward of a participant's session (records API and run jobs, no Qt)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from devices.rig import DeviceConfig, DeviceRig
from devices.twins.simulated import synthetic_calibration
from sim.config import SimConfig
from sim.course import load_course
from sim.logger import RunLogger
from sim.pilot import AutoPilot
from sim.simulation import Simulation
from study.records.participants import Participant, ResultsRoot
from study.records.protocol import CALIBRATION, CONSENT, DEMOGRAPHICS, FINAL, SUS, TLX
from study.records.questionnaires import (
    TLX_KEYS,
    Demographics,
    FinalResponse,
    SUSResponse,
    TLXResponse,
    tlx_pair_order,
)
from study.running.runjob import RunJob
from study.running.runs import Run

FAST = DeviceConfig(mode="synthetic", free_running=True, time_scale=10.0)


@pytest.fixture(scope="session", autouse=True)
def gui_thread_gc(qapp) -> Iterator[object]:
    """The console tests collect garbage as the console does: on the GUI thread only
    (app.gui_runtime), never in a run or device thread that happens to allocate."""
    from app.gui_runtime import GuiThreadCollector

    collector = GuiThreadCollector()
    collector.install()
    yield collector
    collector.uninstall()


@pytest.fixture
def make_console(qtbot, monkeypatch) -> Iterator[Callable[..., object]]:
    """``make_console(root, devices=FAST)`` -> a shown MainWindow; closed (runs stopped, threads
    joined, devices closed) at teardown."""
    from app import main_window
    from app.main_window import MainWindow
    from app.session import ConsoleSettings

    windows = []
    # Closing a console with a run going asks first; a test's teardown (pytest-qt closes its
    # widgets before the fixtures end) answers yes instead of waiting on the question.
    monkeypatch.setattr(main_window, "confirm_close_during_run", lambda parent: True)

    def make(root: Path, devices: DeviceConfig = FAST, **settings: object) -> MainWindow:
        s = ConsoleSettings(root=Path(root), **{"fpv_mirror": False, **settings})
        w = MainWindow(s, devices)
        qtbot.addWidget(w)
        w.show()
        windows.append(w)
        return w

    yield make
    for w in windows:
        w.close()
        w.shutdown()
        runs = w.session.runs
        assert runs is None or not runs.running, "a run thread outlived its window"


DEMO = Demographics(
    27,
    {
        "gender": "woman",
        "handedness": "right",
        "vr_experience": "occasional",
        "drone_experience": "none",
        "gaming_experience": "regular",
    },
)


def fast_forward(p: Participant, rig: DeviceRig, until: Callable[[object], bool]) -> None:
    """Complete the participant's steps headless (records API, run jobs on this thread) until
    ``until(step)`` holds for the next step."""
    rng = np.random.default_rng(0)
    while (step := p.next_step()) is not None and not until(step):
        if step.kind == CONSENT:
            p.submit_consent("test consent text", "consent_test", "EX", True)
        elif step.kind == DEMOGRAPHICS:
            p.submit_demographics(DEMO)
        elif step.kind == CALIBRATION:
            assert rig.person_ranges is not None
            p.submit_calibration(synthetic_calibration(rig.person_ranges, seed=1).to_dict())
        elif step.is_run:
            job = RunJob(p, rig)
            job.run(practice_s=1.0)
            assert job.finish(), f"{step.id} did not complete"
        elif step.kind == TLX:
            pairs = tlx_pair_order(rng)
            p.submit_tlx(TLXResponse({k: 50 for k in TLX_KEYS}, pairs, [a for a, _b in pairs]))
        elif step.kind == SUS:
            p.submit_sus(SUSResponse([3] * 10))
        elif step.kind == FINAL:
            p.submit_final(FinalResponse("neutral", "neutral", ""))


@pytest.fixture
def prepared(tmp_path: Path) -> Callable[..., Participant]:
    """``prepared(until)`` registers P01 on ``tmp_path/"root"`` and fast-forwards it."""

    def make(until: Callable[[object], bool], seed: int = 5) -> Participant:
        root = ResultsRoot(tmp_path / "root")
        p = root.register("P01", seed=seed, synthetic=True)
        with DeviceRig(FAST) as rig:
            fast_forward(p, rig, until)
        p.close()  # release the writer lock: the test's console or child process resumes it
        return p

    return make


@pytest.fixture(scope="module")
def logged_run(tmp_path_factory) -> Path:
    """A 12 s autopilot run on the practice course, logged, ended by an abort."""
    course = load_course("practice")
    run_dir = tmp_path_factory.mktemp("run") / "r1"
    logger = RunLogger(
        run_dir,
        15,
        {
            "course": course.id,
            "course_file": course.source,
            "course_sha256": course.sha256,
            "recorded": True,
        },
    )
    sim = Run(Simulation(course, SimConfig(), seed=2), logger)
    pilot = AutoPilot(course, seed=2)
    while not sim.done and sim.t < 12.0:
        sim.step(pilot.command(sim.state))
    sim.abort("test")
    sim.close(abort_reason="test")
    return run_dir
