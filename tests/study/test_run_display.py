"""A paced run shown on a headset: the real run job and loop on their thread, the real headset
session on its own (a fake runtime pacing at 72 Hz on the wall clock), the frame log in the
run folder and ``quality.frames`` in its meta.json, read back by the one run-folder reader."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from devices.headset.openxr import FrameTiming, HeadsetSession
from devices.rig import DeviceConfig, DeviceRig
from sim.framelog import FRAMES_NAME, DisplaySettings
from sim.runfolder import read_run
from study.records.participants import ResultsRoot
from study.records.protocol import RECORDED_RUN
from study.records.questionnaires import Demographics
from study.records.validity import quality_flags
from study.running.runjob import RunJob
from tests.openxr.test_openxr_session import FakeRenderer, FakeXr, state

PERIOD_NS = round(1e9 / 72)


class WallClockRuntime(FakeXr):
    """xrWaitFrame sleeps to the next 72 Hz vsync of the wall clock; XrTime is monotonic ns."""

    def __init__(self) -> None:
        super().__init__([[state("READY")], [state("FOCUSED")]])

    def wait_frame(self) -> FrameTiming:
        self.frame += 1
        now = time.monotonic_ns()
        k = now // PERIOD_NS + 1
        time.sleep(max(0.0, (k * PERIOD_NS - time.monotonic_ns()) * 1e-9))
        return FrameTiming((k + 1) * PERIOD_NS, PERIOD_NS, True)

    def now_ns(self) -> int | None:
        return time.monotonic_ns()


def _participant_at_a_recorded_run(root: Path):  # type: ignore[no-untyped-def]
    p = ResultsRoot(root).register("P01", seed=5, synthetic=True)  # seed 5: transmitter first
    p.submit_consent("test", "test", "EX", True)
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
    return p


@pytest.mark.slow
def test_a_paced_run_on_the_headset_has_a_frame_log_and_frame_quality(tmp_path: Path) -> None:
    p = _participant_at_a_recorded_run(tmp_path / "root")
    with DeviceRig(DeviceConfig(mode="synthetic")) as rig:
        job = RunJob(p, rig, display=DisplaySettings(latency_budget_ms=80.0))
        assert job.display is not None  # a paced run has a display feed
        xr = WallClockRuntime()
        session = HeadsetSession(xr, job.display, lambda: FakeRenderer(xr))
        session.start()
        worker = threading.Thread(target=job.run, name="test-run")
        worker.start()
        time.sleep(2.0)
        job.request_stop("test over")
        worker.join(30)
        session.stop()
        assert not worker.is_alive() and session.error is None
        job.finish()
    meta = json.loads((job.run_dir / "meta.json").read_text(encoding="utf-8"))
    q = meta["quality"]["frames"]
    assert q["display"] == "headset" and q["display_clock"] == "runtime"
    assert q["latency_budget_ms"] == 80.0
    assert q["display_hz"] == pytest.approx(72.0, abs=0.01)
    assert q["frames"] >= 72  # two seconds at 72 Hz, however loaded the machine
    assert q["latency_n"] > 0 and q["latency_p50_ms"] > 0
    assert isinstance(quality_flags(meta), list)
    # the loop's own quality figures are still there
    assert meta["quality"]["ticks"] == meta["runloop"]["ticks"] > 0
    run = read_run(job.run_dir)
    log = run.frame_log()
    assert log is not None
    frames = log.frames
    assert len(frames) == q["frames"]  # every frame logged up to the run's end
    assert list(frames["frame"]) == list(range(len(frames)))
    assert np.all(np.diff(frames["display_t"]) > 0)
    shown = frames[frames["rendered"] > 0].dropna(subset=["shown_tick"])
    assert len(shown) > 0.9 * len(frames)
    assert np.all(shown["shown_tick"] <= shown["newest_tick"])
    # the ticks shown exist in samples.csv, and the shown time lies between the blended ticks
    t = run.t
    assert shown["tick_b"].max() < len(t)
    ta = t[shown["tick_a"].astype(int)]
    tb = t[shown["tick_b"].astype(int)]
    assert np.all((shown["shown_t"] >= ta - 1e-6) & (shown["shown_t"] <= tb + 1e-6))
    lat = log.latency
    assert len(lat) == q["latency_n"]
    assert np.all(lat["latency_ms"] > 0)
    # frames after the run's end are not logged; the display keeps showing the last tick
    assert frames["display_t"].iloc[-1] <= time.monotonic()
    assert (job.run_dir / FRAMES_NAME).stat().st_size > 0


def test_a_free_running_run_has_no_display_feed(tmp_path: Path) -> None:
    p = _participant_at_a_recorded_run(tmp_path / "root")
    with DeviceRig(DeviceConfig(mode="synthetic", free_running=True, time_scale=10.0)) as rig:
        job = RunJob(p, rig)
        assert job.display is None
        job.run()
        job.finish()
    meta = json.loads((job.run_dir / "meta.json").read_text(encoding="utf-8"))
    assert "frames" not in meta["quality"]
    assert read_run(job.run_dir).frame_log() is None
