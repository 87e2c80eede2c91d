"""The LSL outlets (study/recording/lsl.py): clock mapping, metadata, device layouts, markers, settings.

Streams are read back through real pylsl inlets on this machine; each test uses its own
``source_prefix`` so streams of other tests (or other processes) are never picked up.
"""

from __future__ import annotations

import math
import threading
import uuid
from typing import Any

import numpy as np
import pytest

from core.errors import ConfigError
from devices.body.mapping import TransmitterMapping
from devices.common.base import ControllerSample, HeadSample, ImuSample, TransmitterSample
from devices.model.channels import ChannelMap, Sticks
from sim.config import SimConfig
from sim.course import load_course
from sim.logger import read_meta
from sim.simulation import Simulation
from study import labsettings
from study.recording.lsl import (
    LslClock,
    LslConfig,
    LslOutlets,
    MarkerOutlet,
    StreamContext,
    device_parts,
    device_values,
    run_marker,
    submission_marker,
)
from study.running.runloop import RunLoop, RunLoopConfig
from study.running.runs import Run

COURSE = load_course("practice")


def _config(**kw: Any) -> LslConfig:
    return LslConfig(enabled=True, source_prefix=f"ss-test-{uuid.uuid4().hex[:10]}", **kw)


def _inlet(pylsl: Any, source_id: str) -> Any:
    found = pylsl.resolve_byprop("source_id", source_id, 1, 15.0)
    assert len(found) == 1, source_id
    inlet = pylsl.StreamInlet(found[0], max_buflen=60)
    inlet.open_stream(timeout=15.0)
    return inlet


def _pull(inlet: Any, n: int) -> tuple[list[Any], list[float]]:
    got, stamps = [], []
    while len(got) < n:
        sample, ts = inlet.pull_sample(timeout=15.0)
        assert sample is not None, f"only {len(got)} of {n} samples arrived"
        got.append(sample)
        stamps.append(ts)
    return got, stamps


class SteppedClock:
    """A paced loop's clock and sleep: time moves only when the loop sleeps (or a stall is
    injected), so the schedule is exact and the test has no timing in it."""

    def __init__(self, stall_at: float | None = None, stall_s: float = 0.0) -> None:
        self.t = 1000.0
        self.stall_at, self.stall_s = stall_at, stall_s

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += max(s, 0.0) + 0.002  # overshoot past the spin
        if self.stall_at is not None and self.t >= self.stall_at:
            self.t += self.stall_s
            self.stall_at = None


class Sticker:
    """A transmitter whose sample is always fresh on ``clock``."""

    name = "stub-transmitter"

    def __init__(self, clock: SteppedClock) -> None:
        self.clock = clock

    def latest(self) -> TransmitterSample:
        return TransmitterSample(self.clock(), ChannelMap().axes(Sticks(0.5, 0.0, 0.0, 0.0, 0.0)))


# ---- the clock mapping ----------------------------------------------------------------------
def test_the_clock_offset_is_measured_between_two_lsl_reads() -> None:
    reads = iter([10.0, 10.5, 20.0, 20.1, 30.0, 30.9])  # the middle bracket is the tightest
    loop = iter([5.0, 15.0, 25.0])
    clock = LslClock.measure(lambda: next(loop), lambda: next(reads))
    assert clock.offset == pytest.approx(20.05 - 15.0)
    assert not clock.anchored
    clock.anchor(0.0, 2.0)
    assert clock.clock_at_t0 == pytest.approx(7.05) and clock.of_sim(1.5) == pytest.approx(8.55)
    clock.anchor(3.0, 6.0)  # a restarted schedule: 1 s more wall than sim
    assert clock.of_sim(3.5) == pytest.approx(11.05 + 0.5)
    meta = clock.as_meta()
    assert meta["clock_at_t0"] == pytest.approx(7.05)
    assert meta["rebases"] == [{"after_t": 3.0, "clock_at_t0": pytest.approx(8.05)}]


def test_a_paced_run_stamps_each_row_at_clock_at_t0_plus_t_and_rebases_after_a_stall() -> None:
    pylsl = pytest.importorskip("pylsl")
    clock = SteppedClock(stall_at=1000.105, stall_s=0.5)  # past max_lag_s: a schedule restart
    cfg = _config()
    run = Run(Simulation(COURSE, SimConfig()))
    loop = RunLoop(
        run,
        Sticker(clock),
        TransmitterMapping(),
        RunLoopConfig(paced=True, lsl=cfg, spin_s=0.0),
        clock=clock,
        sleep=clock.sleep,
    )
    loop.start()
    inlet = _inlet(pylsl, cfg.source_id("commands"))
    # The loop runs beside the reader: its shutdown lingers until the inlet has let go, so the
    # last rows arrive however late the inlet's thread is scheduled (liblsl has no flush).
    summary: list[Any] = []
    runner = threading.Thread(target=lambda: summary.append(loop.run(max_ticks=30)))
    runner.start()
    try:
        rows, stamps = _pull(inlet, 31)  # the t = 0 row and 30 ticks
    finally:
        inlet.close_stream()
        runner.join(30.0)
    try:
        assert not runner.is_alive() and summary, "the run loop did not end"
        final_u = run.state.u.tolist()
    finally:
        run.close()
    lsl = loop._lsl_meta["lsl"]
    assert loop.stats.resyncs == 1 and len(lsl["rebases"]) == 1
    t = np.arange(31) * 0.01
    (rebase,) = lsl["rebases"]
    base = np.where(t <= rebase["after_t"] + 1e-9, lsl["clock_at_t0"], rebase["clock_at_t0"])
    assert np.max(np.abs(np.array(stamps) - (base + t))) < 1e-6
    # The restart moved the mapping by the stall (the sim did not fly while the loop stood).
    assert rebase["clock_at_t0"] - lsl["clock_at_t0"] == pytest.approx(0.5, abs=0.02)
    assert lsl["clock_at_t0"] == pytest.approx(1000.0 + lsl["clock_offset"])
    assert rows[-1] == pytest.approx(final_u) and final_u[0] > 4.0  # half stick forward


def test_closing_outlets_waits_for_a_connected_consumer_and_not_for_a_gone_one() -> None:
    """liblsl has no flush: the close lingers while a consumer holds on (up to linger_s), so it
    can take the last rows; a consumer that has let go costs nothing."""
    pylsl = pytest.importorskip("pylsl")
    cfg = _config(linger_s=0.3)
    outlets = LslOutlets(cfg, 100.0, 15)
    inlet = _inlet(pylsl, cfg.source_id("commands"))
    assert outlets.linger(0.3) >= 0.3  # held: the whole linger
    inlet.close_stream()
    assert outlets.linger(10.0) < 10.0  # let go: it returns before its deadline
    outlets.close()
    assert outlets.commands is None and outlets.markers.outlet is None
    # The console's own marker outlet outlives the run: its consumer does not hold the run.
    shared = MarkerOutlet(cfg, StreamContext())
    marker_inlet = _inlet(pylsl, cfg.source_id("markers"))
    run_outlets = LslOutlets(cfg, 100.0, 15, markers=shared)
    try:
        assert run_outlets.linger(10.0) < 10.0
        run_outlets.close()
        assert shared.outlet is not None
    finally:
        marker_inlet.close_stream()
        shared.close()
    assert shared.outlet is None


# ---- metadata, markers, devices ------------------------------------------------------------
def test_stream_metadata_names_participant_run_interface_course_and_software(tmp_path) -> None:
    pylsl = pytest.importorskip("pylsl")
    meta = {
        "participant": "P03",
        "run_id": "20260101T000000Z_body_run1",
        "step": "transmitter.run1",
        "interface": "transmitter",
        "course_id": "course1",
        "software": {"version": "9.9.9", "git_sha": "abc123"},
    }
    assert StreamContext.from_meta(meta).course == "course1"
    cfg = _config()
    clock = SteppedClock()
    mapping = TransmitterMapping()
    run = Run.open(
        tmp_path / "r", COURSE, SimConfig(), 0, meta, raw_columns=RunLoop.raw_columns(mapping)
    )
    loop = RunLoop(run, Sticker(clock), mapping, RunLoopConfig(paced=False, lsl=cfg), clock=clock)
    loop.start()
    try:
        info = _inlet(pylsl, cfg.source_id("transmitter")).info()
        assert info.name() == "SwarmStudyTransmitter" and info.channel_count() == 8
        desc = info.desc()
        assert desc.child_value("participant") == "P03"
        assert desc.child_value("run") == meta["run_id"]
        assert desc.child_value("step") == "transmitter.run1"
        assert desc.child_value("interface") == "transmitter"
        assert desc.child_value("course") == "course1"
        assert desc.child("software").child_value("version") == "9.9.9"
        assert desc.child("software").child_value("git_sha") == "abc123"
        ch = desc.child("channels").child("channel")
        assert ch.child_value("label") == "X" and ch.child_value("unit") == "normalized"
        assert loop._lsl is not None
        assert set(loop._lsl.streams().values()) == {
            cfg.source_id(s) for s in ("commands", "swarm", "signals", "transmitter", "markers")
        }
    finally:
        loop.shutdown()
        run.close()
    lsl = read_meta(tmp_path / "r")["lsl"]
    assert lsl["device_samples"] == {"transmitter": 0} and lsl["clock_at_t0"] is None


def test_markers_carry_the_run_id_events_and_submissions_on_the_sessions_stream(tmp_path) -> None:
    pylsl = pytest.importorskip("pylsl")
    cfg = _config()
    session_markers = MarkerOutlet(cfg, StreamContext(participant="P05"))
    inlet = _inlet(pylsl, cfg.source_id("markers"))
    try:
        session_markers.submitted("tlx", "body.tlx")
        session_markers.submitted("calibration", "calibration")
        clock = SteppedClock()
        meta = {"participant": "P05", "run_id": "r9", "step": "transmitter.run1"}
        run = Run.open(tmp_path / "r", COURSE, SimConfig(), 0, {**meta, "course_id": "course1"})
        loop = RunLoop(
            run,
            Sticker(clock),
            TransmitterMapping(),
            RunLoopConfig(paced=False, lsl=cfg),
            clock=clock,
            markers=session_markers,
        )
        loop.stop_event.set()
        loop.run()  # stopped at once: run_start, start, abort, run_stop
        run.close()
        assert session_markers.outlet is not None  # the run leaves the session's stream open
        session_markers.submitted("sus", "body.sus")
        texts = [s[0] for s in _pull(inlet, 7)[0]]
    finally:
        inlet.close_stream()
        session_markers.close()
    assert texts[:2] == ["questionnaire:tlx;step=body.tlx", "step:calibration;step=calibration"]
    assert texts[2] == "run_start:run=r9;participant=P05;step=transmitter.run1;course=course1"
    assert texts[3] == "start" and texts[4] == "abort:stop requested"
    assert (
        texts[5]
        == "run_stop:run=r9;participant=P05;step=transmitter.run1;course=course1;outcome=aborted"
    )
    assert texts[6] == "questionnaire:sus;step=body.sus"


def test_marker_texts() -> None:
    ctx = StreamContext(participant="P01", run_id="r1", interface="body")
    assert run_marker("run_start", ctx) == "run_start:run=r1;participant=P01;interface=body"
    assert (
        run_marker("run_stop", ctx, outcome=None)
        == "run_stop:run=r1;participant=P01;interface=body"
    )
    assert submission_marker("final", "final") == "questionnaire:final;step=final"
    assert submission_marker("demographics", "demographics").startswith("questionnaire:")


def test_device_values_follow_each_layout() -> None:
    imu = ImuSample(1.0, 0.5, quat_wxyz=(1.0, 0.0, 0.0, 0.0), euler_rad=(0.1, 0.2, 0.3))
    assert device_values("imu", imu) == [1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3]
    bare = device_values("imu", ImuSample(1.0, 0.5))
    assert bare is not None and all(math.isnan(v) for v in bare)
    assert device_values("head", HeadSample(1.0, 12.5, (0.1, 0.2, 1.7))) == [12.5, 0.1, 0.2, 1.7]
    hands = ControllerSample(1.0, (0.1, 0.2, 1.0), (0.3, 0.4, 1.1), right_valid=False)
    assert device_values("hands", hands) == [0.1, 0.2, 1.0, 0.3, 0.4, 1.1, 1.0, 0.0]
    tx = device_values("transmitter", TransmitterSample(1.0, (0.5, -0.5, 0.0, 1.0)))
    assert tx is not None and tx[:4] == [0.5, -0.5, 0.0, 1.0] and all(math.isnan(v) for v in tx[4:])
    assert device_values("head", imu) is None  # a sample of another device is not pushed


def test_device_parts_of_the_body_and_of_a_transmitter() -> None:
    class Part:
        def latest(self) -> None:
            return None

    class Assembler:
        def parts(self) -> dict[str, Any]:
            return {"imu": Part(), "head": Part(), "hands": Part()}

    class Synthetic:
        name = "synthetic-body"
        body = Assembler()

    body_cols = ("theta", "phi", "psi", "h", "s")
    assert {k: v[0] for k, v in device_parts(Assembler(), body_cols).items()} == {
        "imu": "imu",
        "head": "head",
        "hands": "hands",
    }
    assert set(device_parts(Synthetic(), body_cols)) == {"imu", "head", "hands"}
    tx = Part()
    parts = device_parts(tx, TransmitterMapping.signal_columns)
    assert list(parts) == ["transmitter"] and parts["transmitter"][1] is tx
    assert device_parts(Part(), body_cols) == {}


# ---- settings --------------------------------------------------------------------------------
def test_lsl_and_labrecorder_tables_in_the_lab_settings(tmp_path) -> None:
    p = tmp_path / "lab.toml"
    p.write_text(
        '[lsl]\nenabled = true\nsource_prefix = "lab-7"\ndevices = false\n'
        '[labrecorder]\nmode = "remote"\nhost = "10.0.0.5"\nfolder = "D:/xdf"\n',
        encoding="utf-8",
    )
    s = labsettings.load(p)
    assert s.lsl == LslConfig(enabled=True, source_prefix="lab-7", devices=False)
    assert s.labrecorder.mode == "remote" and s.labrecorder.port == 22345
    assert s.to_dict()["labrecorder"]["host"] == "10.0.0.5"
    assert labsettings.settings_from_dict(s.to_dict()).labrecorder == s.labrecorder
    for text, field in [
        ("[lsl]\ndevices = 1\n", "lsl.devices"),
        ("[lsl]\nport = 1\n", "lsl.port"),
        ('[labrecorder]\nmode = "auto"\n', "labrecorder.mode"),
        ("[labrecorder]\nport = 70000\n", "labrecorder.port"),
        ('[labrecorder]\ntemplate = "sub-{subject}.xdf"\n', "labrecorder.template"),
        ("[labrecorder]\ndrain_s = -1.0\n", "labrecorder.drain_s"),
        ('[lsl]\nlinger_s = "1"\n', "lsl.linger_s"),
        ("[lsl]\nlinger_s = -0.5\n", "lsl.linger_s"),
    ]:
        p.write_text(text, encoding="utf-8")
        with pytest.raises(ConfigError) as err:
            labsettings.load(p)
        assert err.value.field == f"lab.toml: {field}", text


def test_console_settings_take_lsl_and_the_recorder_from_the_lab_settings() -> None:
    pytest.importorskip("PySide6")
    from app.session import ConsoleSettings
    from study.recording.labrecorder import LabRecorderSettings

    lab = labsettings.LabSettings(
        lsl=LslConfig(enabled=True), labrecorder=LabRecorderSettings(mode="bundled")
    )
    s = ConsoleSettings.from_lab(lab)
    assert s.runloop.lsl.enabled and s.labrecorder.mode == "bundled"
    with pytest.raises(ConfigError, match=r"lsl\.name_prefix"):
        LslConfig(name_prefix=" ")
