"""A bad device sample is a dropped sample, never an exception (issue 11, finding 8).

Each driver is driven through its transport, byte for byte: the LPMS-B2 through the emulator on a
pseudo-terminal, the Taranis through an injected HID device object, the headset through a scripted
OpenXR adapter. A well-formed frame or report that carries an unusable value (an all-zero or NaN
quaternion, an axis beyond what the radio sends, a non-finite pose) is dropped and counted, and
the next good one is delivered. The body sample assembly gives no sample for a part it cannot
use, so the run loop turns it into the fault gate (fault, then resume) instead of dying.
"""

from __future__ import annotations

import dataclasses
import math
import struct
import time

import pytest
from devices_fakes import FakeHid

from devices.body.mapping import BodyMapping
from devices.body.samples import BodySampleAssembler
from devices.common.base import ControllerSample, HeadSample, ImuSample
from devices.headset.openxr import Pose
from devices.imu import lpbus
from devices.imu.emulator import LpmsDevice, PtyEmulator
from devices.imu.lpbus import Command
from devices.imu.lpms import LpmsB2
from devices.model.orientation import TorsoInclination, wxyz
from devices.transmitter.taranis import TaranisTransmitter, encode_report
from devices.twins.simulated import VirtualClock
from sim.config import SimConfig
from sim.course import load_course
from sim.simulation import Simulation
from study.running.runloop import RunLoop, RunLoopConfig
from study.running.runs import Run
from tests.devices.test_devices_mapping import RANGES
from tests.openxr.test_openxr_session import FakeXr, make_session, state

NEUTRAL = (0.5, 0.5, -0.5, 0.5)
NAN = math.nan
BAD_TICKS = 123_456  # the sensor timestamp of the injected frame: 308.64 s


def sensor_frame(device: LpmsDevice, **override: tuple[float, ...]) -> bytes:
    """A well-formed GET_SENSOR_DATA frame in the emulator's current layout, with some
    fields replaced."""
    values = device.sample_values(0.0)
    values.update(override)
    payload = lpbus.layout_for(device.config_word).encode(BAD_TICKS, values)
    return lpbus.encode_frame(Command.GET_SENSOR_DATA, payload, device.sensor_id)


def collect_until(dev: LpmsB2, cond, limit_s: float = 10.0) -> list[ImuSample]:
    out: list[ImuSample] = []
    end = time.monotonic() + limit_s
    while not cond(out) and time.monotonic() < end:
        out += dev.poll()
    return out


@pytest.mark.parametrize(
    ("override", "reason"),
    [
        ({"quaternion": (0.0, 0.0, 0.0, 0.0)}, "quaternion is zero"),
        ({"quaternion": (NAN, 0.0, 0.0, 1.0)}, "not finite"),
        ({"quaternion": (2.0, 0.0, 0.0, 0.0)}, "norm is 2"),
        ({"euler": (0.1, NAN, 0.0)}, "euler"),
        ({"angular_velocity": (math.inf, 0.0, 0.0)}, "angular_velocity"),
    ],
)
def test_an_unusable_lpbus_sample_is_dropped_and_the_next_good_one_delivered(
    override: dict[str, tuple[float, ...]], reason: str
) -> None:
    device = LpmsDevice(neutral_wxyz=NEUTRAL)
    with PtyEmulator(device) as emu:
        dev = LpmsB2(emu.port_name)
        try:
            dev.connect()
            before = collect_until(dev, lambda out: len(out) >= 5)
            emu.inject(sensor_frame(device, **override))
            after = collect_until(dev, lambda out: dev.stats.dropped >= 1 and len(out) >= 20)
        finally:
            dev.close()
    assert len(before) >= 5 and len(after) >= 20
    assert dev.stats.dropped == 1
    assert reason in dev.stats.last_drop
    assert dev.stats.as_dict()["dropped"] == 1
    assert all(s.sensor_time_s != BAD_TICKS / lpbus.TICKS_PER_SECOND for s in before + after)
    incl = TorsoInclination(NEUTRAL)
    for s in after:
        assert all(math.isfinite(v) for v in incl.of_sample(s))
    newest = dev.latest()
    assert newest is not None and newest.sensor_time_s != BAD_TICKS / lpbus.TICKS_PER_SECOND
    assert dev.stats.bad_frames == 0  # the frame itself was well formed


def test_a_transmitter_report_out_of_range_or_of_the_wrong_length_is_dropped() -> None:
    good = encode_report([0.5, 0, 0, 0, 0, 0, 0, 0])
    beyond = good[:3] + struct.pack("<8H", 4000, *([1024] * 7))  # 16-bit axes stop at 2047
    nxt = encode_report([-0.25, 0, 0, 0, 0, 0, 0, 0])
    hid = FakeHid([good, beyond, bytes(7), nxt])
    tx = TaranisTransmitter(hid)
    samples = tx.poll()
    assert [s.axes[0] for s in samples] == [0.5, -0.25]
    assert tx.stats.dropped == 2
    assert tx.stats.rejected == 1  # the 7-byte report, as before
    assert "7-byte" in tx.stats.last_drop
    stats = tx.stats.as_dict()
    assert stats["dropped"] == 2 and "out_of_range" in stats
    latest = tx.latest()
    assert latest is not None and latest.axes[0] == -0.25


def test_a_transmitter_of_only_bad_reports_delivers_nothing() -> None:
    good = encode_report([0.0] * 8)
    beyond = good[:3] + struct.pack("<8H", 1024, 1024, 65535, *([1024] * 5))
    tx = TaranisTransmitter(FakeHid([beyond, beyond]))
    assert tx.poll() == []
    assert tx.latest() is None and tx.stats.dropped == 2
    assert "axis Z" in tx.stats.last_drop


def test_a_non_finite_headset_pose_is_dropped_and_a_lost_controller_marked_invalid() -> None:
    def hands(frame: int) -> tuple[Pose | None, Pose | None]:
        left = Pose((NAN, 0.9, -0.4)) if frame == 4 else Pose((-0.2, 0.9, -0.4))
        return left, Pose((0.2, 0.9, -0.4))

    frames = {"n": 0}
    good_head = Pose((0.1, 1.2, -0.3))
    bad_head = Pose((0.1, 1.2, -0.3), (0.0, 0.0, 0.0, 0.0))  # a zero orientation

    class Xr(FakeXr):
        def locate_head(self, display_time: int) -> Pose | None:
            frames["n"] += 1
            return bad_head if self.frame in (2, 3) else good_head

    xr = Xr(
        [[state("READY")], [state("FOCUSED")], [], [], [], [state("STOPPING")], [state("EXITING")]],
        controllers=hands,
    )
    session, _, _ = make_session(xr)
    session.start()
    assert session.wait(5.0)
    session.stop()
    assert frames["n"] == 5
    assert session.head.count == 3  # frames 1, 4, 5: the two bad ones dropped
    assert session.drops.count == 3  # two heads, one controller
    h = session.head.latest()
    assert isinstance(h, HeadSample) and all(math.isfinite(v) for v in h.position)
    c = session.controllers.latest()
    assert isinstance(c, ControllerSample) and c.left_valid  # frame 5 is good again
    assert all(math.isfinite(v) for v in c.left)


class Holder:
    def __init__(self, name: str, sample: object = None) -> None:
        self.name, self.sample = name, sample

    def latest(self) -> object:
        return self.sample


def test_the_body_sample_of_an_unusable_imu_sample_is_no_sample() -> None:
    incl = TorsoInclination(NEUTRAL)
    imu = Holder("imu", ImuSample(9.99, 1.0, quat_wxyz=(0.0, 0.0, 0.0, 0.0)))
    head = Holder("head", HeadSample(9.98, 45.0))
    hands = Holder("hands", ControllerSample(9.97, (0, 0.4, 1.0), (0, -0.4, 1.2)))
    asm = BodySampleAssembler(imu, head, hands, incl, lambda: 10.0)  # type: ignore[arg-type]
    assert asm.latest() is None
    assert asm.latest() is None  # and again (the verdict is cached per sample)
    imu.sample = ImuSample(10.0, 1.01, euler_rad=(NAN, 0.0, 0.0))
    assert asm.latest() is None
    imu.sample = ImuSample(10.0, 1.02)  # no orientation at all
    assert asm.latest() is None
    head.sample = HeadSample(9.98, NAN)
    imu.sample = ImuSample(10.0, 1.03, quat_wxyz=wxyz(incl.orientation(5.0, 0.0)))
    assert asm.latest() is None
    head.sample = HeadSample(9.98, 45.0)
    s = asm.latest()
    assert s is not None and s.theta_deg == pytest.approx(5.0) and s.h_m == pytest.approx(1.1)
    # Non-finite hands count as lost tracking: the last good hands stand in, with their time.
    hands.sample = ControllerSample(10.0, (0, 0.4, NAN), (0, -0.4, 1.2))
    s = asm.latest()
    assert s is not None and s.h_m == pytest.approx(1.1) and s.t_hands == 9.97
    fresh = BodySampleAssembler(imu, head, hands, incl, lambda: 10.0)  # type: ignore[arg-type]
    assert fresh.latest() is None  # no good hands yet at all
    assert asm.unusable == 3


class StreamingPart:
    """One device of the body, delivering a fresh sample per tick; ``bad_ticks`` get ``bad``."""

    def __init__(self, name: str, clock: VirtualClock, make, bad=None, bad_ticks=()) -> None:
        self.name, self.clock, self.make, self.bad, self.bad_ticks = (
            name,
            clock,
            make,
            bad,
            set(bad_ticks),
        )
        self._tick = -1
        self._t = -1.0
        self._sample: object = None

    def latest(self) -> object:
        t = self.clock()
        if t != self._t:  # a new tick: a new sample
            self._t = t
            self._tick += 1
            maker = self.bad if self._tick in self.bad_ticks else self.make
            self._sample = maker(t)
        return self._sample


def test_a_run_loop_on_a_body_source_faults_on_a_bad_imu_sample_and_resumes() -> None:
    clock = VirtualClock(50.0)
    ranges = dataclasses.replace(RANGES, neutral_wxyz=NEUTRAL)
    incl = ranges.inclination()
    q = wxyz(incl.orientation(15.0, 0.0))
    imu = StreamingPart(
        "imu",
        clock,
        lambda t: ImuSample(t, t, quat_wxyz=q),
        bad=lambda t: ImuSample(t, t, quat_wxyz=(0.0, 0.0, 0.0, 0.0)),
        bad_ticks=range(10, 13),
    )
    head = StreamingPart("head", clock, lambda t: HeadSample(t, RANGES.psi0))
    hands = StreamingPart(
        "hands", clock, lambda t: ControllerSample(t, (0.3, 0.4, RANGES.h0), (0.3, -0.4, RANGES.h0))
    )
    body = BodySampleAssembler(imu, head, hands, incl, clock)  # type: ignore[arg-type]
    mapping = BodyMapping(ranges)
    sim = Simulation(load_course("practice"), SimConfig(), seed=0)
    loop = RunLoop(Run(sim), body, mapping, RunLoopConfig(paced=False), clock=clock)
    loop.run(max_ticks=60)  # today: ValueError("not a usable quaternion") out of the loop
    assert loop.stats.ticks == 60
    assert loop.stats.faults == 1
    (interval,) = loop.fault_intervals
    assert interval["ended_by"] == "input restored"
    assert 0.0 < interval["end"] - interval["start"] < 0.1
    assert loop.stats.fault_ticks == 3
