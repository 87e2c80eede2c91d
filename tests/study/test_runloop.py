"""The run loop: mapping and logging of raw and delivered commands, the fault gate, the
drift-free pacing (driven by a fake clock, never by wall time), stopping and snapshots from
another thread, and the optional lab-streaming-layer outlets."""

from __future__ import annotations

import csv
import json
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from core.errors import ConfigError
from devices.body.mapping import BodyMapping, TransmitterMapping
from devices.common.base import TransmitterSample
from devices.model.channels import ChannelMap, Sticks
from devices.twins.simulated import (
    SyntheticBodyParticipant,
    SyntheticTransmitterParticipant,
    VirtualClock,
    synthetic_ranges,
)
from sim.config import SimConfig
from sim.course import load_course
from sim.logger import RunLogger
from sim.simulation import Simulation
from study.running.runloop import COMMAND_COLUMNS, LslConfig, RunLoop, RunLoopConfig, marker_text
from study.running.runs import Run
from tests.devices.test_devices_mapping import RANGES

COURSE = load_course("practice")
FREE = RunLoopConfig(paced=False)


class StickSource:
    """A transmitter that delivers fresh samples until ``stop_at`` ticks, then goes silent."""

    name = "stub-transmitter"

    def __init__(self, clock, sticks: Sticks, stop_at: int | None = None) -> None:
        self.clock, self.sticks, self.stop_at = clock, sticks, stop_at
        self.calls = 0
        self._last: TransmitterSample | None = None

    def latest(self) -> TransmitterSample | None:
        self.calls += 1
        if self.stop_at is None or self.calls <= self.stop_at:
            self._last = TransmitterSample(self.clock(), ChannelMap().axes(self.sticks))
        return self._last


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def logged_sim(tmp_path: Path, mapping, seed: int = 0) -> Simulation:
    cfg = SimConfig()
    logger = RunLogger(
        tmp_path / "run", cfg.n_agents, {"run_id": "t"}, raw_columns=RunLoop.raw_columns(mapping)
    )
    return Run(Simulation(COURSE, cfg, seed=seed), logger)


def test_free_running_logs_raw_and_delivered_commands(tmp_path: Path) -> None:
    mapping = TransmitterMapping()
    sim = logged_sim(tmp_path, mapping)
    clock = VirtualClock()
    src = StickSource(clock, Sticks(forward=1.0, lateral=0.0, throttle=0.3, yaw=-0.5, knob=0.5))
    loop = RunLoop(sim, src, mapping, FREE, clock=clock)
    summary = loop.run(max_ticks=40)
    sim.close()
    assert summary.outcome == "running" and loop.stats.ticks == 40 and loop.stats.faults == 0
    rows = read_csv(tmp_path / "run" / "samples.csv")
    assert len(rows) == 41  # the initial row and one per tick
    cols = list(rows[0])
    assert cols[-10:] == [
        "raw_fwd",
        "raw_lat",
        "raw_thr",
        "raw_yaw",
        "raw_knob",
        *(f"raw_{c}" for c in COMMAND_COLUMNS),
    ]
    last = rows[-1]
    want = mapping.map(src.latest(), 0.01).u  # type: ignore[arg-type]
    for col, v in zip(COMMAND_COLUMNS, want, strict=True):
        assert float(last[col]) == pytest.approx(v, abs=1e-4)
        assert float(last["raw_" + col]) == pytest.approx(v, abs=1e-4)
    assert float(last["raw_fwd"]) == pytest.approx(1.0) and float(last["raw_yaw"]) == pytest.approx(
        -0.5
    )
    assert clock() == pytest.approx(0.40)  # the shared virtual clock advanced a tick per step


def test_fault_stops_the_swarm_within_100_ms_and_recovers(tmp_path: Path) -> None:
    mapping = TransmitterMapping()
    sim = logged_sim(tmp_path, mapping)
    clock = VirtualClock()
    src = StickSource(clock, Sticks(1.0, 0.5, 0.0, 0.0, 0.0), stop_at=30)
    loop = RunLoop(sim, src, mapping, FREE, clock=clock)
    loop.run(max_ticks=60)
    last_sample_t = src._last.t  # type: ignore[union-attr]
    src.stop_at = None  # the device comes back
    loop.run(max_ticks=20)  # a run can be resumed: the fault interval closes now
    sim.close()
    rows = read_csv(tmp_path / "run" / "samples.csv")
    t = np.array([float(r["t"]) for r in rows])
    fwd = np.array([float(r["u_fwd"]) for r in rows])
    rho = np.array([float(r["u_rho"]) for r in rows])
    stopped = np.flatnonzero((fwd == 0.0) & (t > 0.05))
    assert stopped[0] > 0
    # the loop clock and sim time run together here; the first zeroed tick is within 100 ms
    assert t[stopped[0]] - (last_sample_t + 0.01) <= 0.100 + 1e-9
    assert np.all(fwd[stopped[0] : 61] == 0.0)
    assert np.all(rho[stopped[0] : 61] == pytest.approx(3.0))  # the spacing holds
    assert fwd[-1] == pytest.approx(10.0)  # restored
    raw_u = [r["raw_u_fwd"] for r in rows[stopped[0] : 61]]
    assert all(v == "" for v in raw_u)  # nothing mapped during the fault
    events = read_csv(tmp_path / "run" / "events.csv")
    faults = [e for e in events if e["event"] == "fault"]
    assert len(faults) == 1 and float(faults[0]["t"]) == pytest.approx(t[stopped[0]])
    resumes = [e for e in events if e["event"] == "resume"]
    (resume,) = resumes
    assert float(resume["t"]) > float(faults[0]["t"])
    assert fwd[np.flatnonzero(t == float(resume["t"]))[0]] != 0.0  # moving again from then on
    meta = json.loads((tmp_path / "run" / "meta.json").read_text())
    (interval,) = meta["input_faults"]
    assert (
        interval["start"] == pytest.approx(t[stopped[0]])
        and interval["ended_by"] == "input restored"
    )
    assert "stub-transmitter: no sample for" in meta["notes"][0]["detail"]
    assert loop.stats.faults == 1


def test_no_sample_at_all_is_a_fault_from_the_first_tick() -> None:
    sim = Run(Simulation(COURSE, SimConfig()))

    class Silent:
        name = "nothing"

        def latest(self) -> None:
            return None

    loop = RunLoop(sim, Silent(), TransmitterMapping(), FREE)
    loop.run(max_ticks=5)
    assert loop.stats.faults == 1 and loop.stats.fault_ticks == 5
    assert sim.state.u.tolist() == [0.0, 0.0, 0.0, 0.0, 3.0]
    snap = loop.snapshot()
    assert (
        snap is not None and snap.fault and snap.u_mapped is None and snap.source_age_s == math.inf
    )
    sim.close()


def test_a_source_wired_to_the_wrong_mapping_is_a_fault_not_a_flight() -> None:
    clock = VirtualClock()
    sim = Run(Simulation(COURSE, SimConfig()))

    class Transmitter:
        name = "transmitter"

        def latest(self) -> TransmitterSample:
            return TransmitterSample(clock(), ChannelMap().axes(Sticks(1.0, 0, 0, 0, 0)))

    loop = RunLoop(sim, Transmitter(), BodyMapping(RANGES), FREE, clock=clock)
    loop.run(max_ticks=1)
    snap = loop.snapshot()
    assert snap is not None
    (fault,) = [e for e in snap.events if e.event == "fault"]
    assert "unusable sample: expected a BodySample, got a TransmitterSample" in fault.detail
    loop.run(max_ticks=4)
    assert loop.stats.faults == 1 and loop.stats.fault_ticks == 5
    assert sim.state.u[:4].tolist() == [0.0, 0.0, 0.0, 0.0]
    sim.close()


def test_body_mapping_restarts_from_the_delivered_command_after_a_fault() -> None:
    ranges = synthetic_ranges(2)
    clock = VirtualClock()

    class Pilot:
        def command(self, state: object) -> np.ndarray:
            return np.array([8.0, 0.0, 0.0, 0.0, 3.0])

        def reset(self) -> None:
            pass

    p = SyntheticBodyParticipant(
        Pilot(), ranges, noise=0.0, lag_s=0.0, motor_tau_s=0.0, clock=clock
    )
    sim = Run(Simulation(COURSE, SimConfig()))
    loop = RunLoop(sim, p, BodyMapping(ranges), FREE, clock=clock)
    loop.run(max_ticks=200)
    assert sim.state.u[0] == pytest.approx(8.0, abs=0.01)
    p.imu.paused = True
    loop.run(max_ticks=20)
    assert sim.state.u[0] == 0.0
    p.imu.paused = False
    loop.run(max_ticks=1)  # the participant publishes a fresh IMU sample after this tick
    assert sim.state.u[0] == 0.0
    loop.run(max_ticks=1)
    # first tick back: one filter step from zero, not a jump to the held-over 8 m/s
    assert sim.state.u[0] == pytest.approx(8.0 * (1 - math.exp(-0.01 / 0.25)), rel=1e-6)
    sim.close()


def test_synthetic_participants_observe_every_state() -> None:
    clock = VirtualClock()

    class Pilot:
        def __init__(self) -> None:
            self.seen: list[int] = []

        def command(self, state) -> np.ndarray:
            self.seen.append(state.tick)
            return np.array([0.0, 0.0, 0.0, 0.0, 3.0])

        def reset(self) -> None:
            self.seen.clear()

    pilot = Pilot()
    p = SyntheticTransmitterParticipant(pilot, clock=clock)
    sim = Run(Simulation(COURSE, SimConfig()))
    RunLoop(sim, p, TransmitterMapping(), FREE, clock=clock).run(max_ticks=10)
    assert pilot.seen == list(range(11))  # the start state, then every tick
    sim.close()


class FakeTime:
    """A clock that moves 1 us per read and by exactly the requested amount per sleep."""

    def __init__(self) -> None:
        self.t = 1000.0
        self.sleeps: list[float] = []

    def clock(self) -> float:
        self.t += 1e-6
        return self.t

    def sleep(self, d: float) -> None:
        self.sleeps.append(d)
        self.t += d


def test_paced_schedule_is_drift_free() -> None:
    ft = FakeTime()
    rng = np.random.default_rng(0)
    starts: list[float] = []

    class Worky(StickSource):
        def latest(self) -> TransmitterSample | None:
            starts.append(ft.t)
            ft.t += float(rng.uniform(0.0, 0.006))  # the tick's own work takes up to 6 ms
            return super().latest()

    sim = Run(Simulation(COURSE, SimConfig()))
    src = Worky(ft.clock, Sticks(0.5, 0, 0, 0, 0))
    cfg = RunLoopConfig(paced=True, startup_timeout_s=0.0, spin_s=0.0005)
    loop = RunLoop(sim, src, TransmitterMapping(), cfg, clock=ft.clock, sleep=ft.sleep)
    loop.run(max_ticks=1000)
    sim.close()
    s = np.array(starts)
    k = np.arange(len(s))
    lateness = s - (s[0] + k * 0.01)
    assert len(s) == 1000
    assert lateness.min() >= -5e-6 and lateness.max() < 2e-4  # each tick starts on its deadline
    assert loop.stats.late_ticks == 0 and loop.stats.resyncs == 0
    assert loop.stats.lateness_values().max() < 2e-4
    assert all(d <= 0.01 for d in ft.sleeps)  # waits are computed, never accumulated


def test_a_stall_restarts_the_schedule_instead_of_racing() -> None:
    ft = FakeTime()
    n = [0]

    class Staller(StickSource):
        def latest(self) -> TransmitterSample | None:
            n[0] += 1
            if n[0] == 50:
                ft.t += 0.6  # the machine froze for 600 ms
            return super().latest()

    sim = Run(Simulation(COURSE, SimConfig()))
    cfg = RunLoopConfig(paced=True, startup_timeout_s=0.0, stale_after_s=0.08)
    loop = RunLoop(
        sim,
        Staller(ft.clock, Sticks(0, 0, 0, 0, 0)),
        TransmitterMapping(),
        cfg,
        clock=ft.clock,
        sleep=ft.sleep,
    )
    loop.run(max_ticks=200)
    sim.close()
    assert loop.stats.resyncs == 1 and loop.stats.late_ticks == 1


def test_stop_from_another_thread_and_snapshots_while_running(tmp_path: Path) -> None:
    mapping = TransmitterMapping()
    sim = logged_sim(tmp_path, mapping)
    src = StickSource(time.monotonic, Sticks(0.3, 0, 0, 0, 0))
    stop = threading.Event()
    loop = RunLoop(sim, src, mapping, RunLoopConfig(paced=True), stop=stop)
    result: dict = {}
    worker = threading.Thread(target=lambda: result.update(summary=loop.run()))
    worker.start()
    ticks = []
    deadline = time.monotonic() + 20
    while len(ticks) < 5 and time.monotonic() < deadline:
        snap = loop.snapshot()
        if snap is not None and (not ticks or snap.tick > ticks[-1]):
            ticks.append(snap.tick)
        time.sleep(0.02)
    stop.set()
    worker.join(timeout=20)
    assert not worker.is_alive()
    assert ticks == sorted(ticks) and len(ticks) == 5
    assert result["summary"].outcome == "aborted"
    sim.close()
    meta = json.loads((tmp_path / "run" / "meta.json").read_text())
    assert meta["outcome"] == "aborted" and meta["runloop"]["ticks"] >= 5
    assert any(n["detail"] == "stop requested" for n in meta["notes"])


def test_configuration_is_validated() -> None:
    with pytest.raises(ConfigError) as err:
        RunLoopConfig(stale_after_s=0.2)
    assert err.value.field == "runloop.stale_after_s"
    with pytest.raises(ConfigError, match=r"runloop\.lsl\.port"):
        RunLoopConfig.from_dict({"lsl": {"port": 1}})
    cfg = RunLoopConfig.from_dict(
        {"paced": False, "lsl": {"enabled": True, "source_prefix": "lab-a"}}
    )
    assert cfg.lsl.source_id("commands") == "lab-a/commands"
    assert RunLoopConfig.from_dict(cfg.to_dict()) == cfg


def test_a_logger_with_other_raw_columns_is_refused(tmp_path: Path) -> None:
    cfg = SimConfig()
    logger = RunLogger(tmp_path / "r", cfg.n_agents, {}, raw_columns=["a", "b"])
    sim = Run(Simulation(COURSE, cfg), logger)
    with pytest.raises(ConfigError, match="raw_fwd"):
        RunLoop(sim, StickSource(time.monotonic, Sticks(0, 0, 0, 0, 0)), TransmitterMapping(), FREE)
    sim.close()


def test_marker_texts() -> None:
    from sim.events import Event

    assert marker_text(Event(1.0, "gate", gate=3)) == "gate:3"
    assert marker_text(Event(1.0, "crash", agent=4)) == "crash:agent=4"
    assert marker_text(Event(1.0, "fault", detail="imu: no sample")) == "fault:imu: no sample"
    assert marker_text(Event(1.0, "finish")) == "finish"


def test_lsl_outlets_carry_commands_swarm_and_markers_with_stable_ids() -> None:
    pylsl = pytest.importorskip("pylsl")
    clock = VirtualClock()
    src = StickSource(clock, Sticks(1.0, 0.0, 0.0, 0.0, 0.0), stop_at=3)
    sim = Run(Simulation(COURSE, SimConfig()))
    lsl = LslConfig(enabled=True, source_prefix="swarm-study-test-runloop")
    loop = RunLoop(sim, src, TransmitterMapping(), RunLoopConfig(paced=False, lsl=lsl), clock=clock)
    loop.start()
    inlets = {}
    for stream in ("commands", "swarm", "markers"):
        found = pylsl.resolve_byprop("source_id", lsl.source_id(stream), 1, 10.0)
        assert len(found) == 1, stream
        inlets[stream] = pylsl.StreamInlet(found[0])
        inlets[stream].open_stream(timeout=10.0)
    assert inlets["commands"].info().name() == "SwarmStudyCommands"
    assert inlets["commands"].info().channel_count() == 5
    for _ in range(20):
        loop.step()

    def pull(stream: str, n: int) -> list:
        got = []
        while len(got) < n:
            sample, _ = inlets[stream].pull_sample(timeout=10.0)
            assert sample is not None, f"{stream}: nothing arrived"
            got.append(sample)
        return got

    try:
        cmd = pull("commands", 20)
        assert cmd[0] == pytest.approx([10.0, 0.0, 0.0, 0.0, 3.0])
        assert cmd[-1] == pytest.approx([0.0, 0.0, 0.0, 0.0, 3.0])  # zeroed by the fault
        swarm = pull("swarm", 20)
        assert swarm[-1][:3] == pytest.approx(sim.state.centroid().tolist(), abs=1e-3)
        assert swarm[-1][3] == sim.state.focal
        (marker,) = pull("markers", 1)
        assert marker[0].startswith("fault:stub-transmitter")
    finally:
        for inlet in inlets.values():
            inlet.close_stream()
        loop.shutdown()
        sim.close()


def test_progress_counts_what_the_run_achieved() -> None:
    from devices.twins.simulated import synthetic_pipeline
    from sim.pilot import AutoPilot

    clock = VirtualClock()
    source, mapping = synthetic_pipeline("transmitter", AutoPilot(COURSE), clock=clock)
    sim = Run(Simulation(COURSE, SimConfig()))
    loop = RunLoop(sim, source, mapping, FREE, clock=clock)
    assert loop.snapshot() is None
    before = sim.progress
    assert (before.gates_passed, before.stars_collected) == (0, 0)
    assert (before.gates_total, before.stars_total) == (4, len(COURSE.stars))
    loop.run()
    summary = sim.close()
    snap = loop.snapshot()
    after = snap.progress
    assert after is sim.progress  # the loop, the monitor and the summary read one value
    assert summary.outcome == "finished"
    assert snap.t == pytest.approx(sim.t) and snap.wall > 0.0
    assert (after.gates_passed, after.stars_collected, after.crashes, after.disconnections) == (
        summary.gates_passed,
        summary.stars,
        summary.crashes,
        summary.disconnections,
    )
    assert after.stars_collected == int(after.collected.sum()) > 0
    assert not after.collected.flags.writeable
    assert not before.collected.any()  # earlier progress objects are never mutated
