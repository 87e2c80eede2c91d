"""The headset's frames in the record: a scripted frame timeline through the real session.

A fake runtime paces frames on a virtual clock like an OpenXR compositor (xrWaitFrame returns at
the next vsync of a 13.9 ms display and predicts display one period later; a frame whose work
overruns a period misses the next vsync), a scripted run loop puts a tick there every 10 ms,
and the real :class:`~devices.headset.openxr.HeadsetSession` draws from the real run feed
(:class:`sim.frames.RecordedFeed`), which writes the frame log and the quality block. Everything
runs in the test's thread (``setup`` / ``run_once``), so the timeline is exact and the expected
figures are worked out from the script alone: the missed frames and the longest gap from the
vsync rule, the latency of each command change from the frame it first appears in.
"""

from __future__ import annotations

import math
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from devices.headset.openxr import FrameTiming, HeadsetSession
from sim.framelog import FRAME_COLUMNS, FRAMES_NAME, LATENCY_NAME
from sim.frames import HOLD_MARGIN_S, RecordedFeed, Tick
from study.records.validity import quality_flags
from tests.openxr.test_openxr_session import FakeRenderer, FakeXr, state

DT = 0.01  # the simulation's tick
LOOP_WORK_S = 0.001  # tick k is there at k * DT + this
INPUT_AGE_S = 0.003  # the sample tick k used was this old at the tick's time
CHANGE_EVERY = (
    5  # the command changes at every fifth tick (the other ticks: a new sample, same command)
)
SPEED = 2.0  # m/s along x
EYE_S = 0.002  # an eye's draw calls take this long
SLOW_EYE_S = 0.010  # ... on the slow frames: 20 ms a frame, more than a 13.9 ms period
START_S = 0.2  # the virtual clock when the session starts (ticks 0..19 are there)


class Clock:
    def __init__(self, t: float) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


class Runtime(FakeXr):
    """Paces frames on ``clock``: xrWaitFrame waits for the next vsync and predicts display
    one period after it; XrTime is the virtual clock in ns."""

    def __init__(self, clock: Clock, period_ns: int, frames: int) -> None:
        script = [[state("READY")], [state("FOCUSED")]] + [[] for _ in range(frames)]
        super().__init__(script)
        self.clock = clock
        self.period_ns = period_ns
        self.vsyncs: list[float] = []  # the vsync each frame started at

    def wait_frame(self) -> FrameTiming:
        self.frame += 1
        p = self.period_ns * 1e-9
        k = math.ceil(self.clock.t / p - 1e-9)
        self.clock.t = k * p
        self.vsyncs.append(self.clock.t)
        return FrameTiming(round((k + 1) * self.period_ns), self.period_ns, True)

    def now_ns(self) -> int | None:
        return round(self.clock.t * 1e9)


class Renderer(FakeRenderer):
    """Advances the virtual clock by each eye's draw time; frames in ``slow`` take longer."""

    def __init__(self, xr: Runtime, slow: set[int]) -> None:
        super().__init__(xr)
        self.slow = slow
        self.runtime = xr

    def render_to_texture(self, texture: int, size: Any, fov: Any, eye: Any) -> None:
        self.runtime.clock.t += SLOW_EYE_S if self.runtime.frame in self.slow else EYE_S


class ScriptedLoop:
    """The run loop's ticks as the feed reads them: tick k (sim time k * DT) is there from
    k * DT + LOOP_WORK_S; the swarm flies along x at SPEED; the focal agent is agent 0."""

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self.collected = np.zeros(3, bool)

    def tick(self, k: int) -> Tick:
        t = k * DT
        pos = np.array([[SPEED * t, 0.0, 1.0], [SPEED * t - 2.0, 1.0, 1.0]])
        u = np.array([float(k // CHANGE_EVERY), 0.0, 0.0, 0.0, 2.0])
        return Tick(k, t, pos, np.zeros(2, np.int8), 0, 90.0, self.collected, u, t - INPUT_AGE_S)

    def newest(self, now: float) -> int:
        return math.floor((now - LOOP_WORK_S) / DT + 1e-9)

    def ticks(self, after: int) -> list[Tick]:
        newest = self.newest(self.clock.t)
        return [self.tick(k) for k in range(max(after + 1, newest - 127, 0), newest + 1)]


def run_session(tmp_path: Path, period_ns: int, frames: int, slow: set[int]) -> dict[str, Any]:
    clock = Clock(START_S)
    xr = Runtime(clock, period_ns, frames)
    loop = ScriptedLoop(clock)
    feed = RecordedFeed(loop.ticks, tmp_path, DT)
    renderer = Renderer(xr, slow)
    session = HeadsetSession(xr, feed, lambda: renderer, clock=clock)
    session.open()
    session.setup()
    while session.frames_submitted < frames:
        assert session.run_once()
    session.teardown()
    q = feed.close()
    assert q is not None
    return {"xr": xr, "loop": loop, "renderer": renderer, "session": session, "quality": q}


def expected(period_ns: int, frames: int, slow: set[int]) -> dict[str, Any]:
    """The figures the script implies, worked out without the session or the feed."""
    p = period_ns * 1e-9
    t = START_S
    starts, displays = [], []
    for i in range(1, frames + 1):
        k = math.ceil(t / p - 1e-9)
        t = k * p
        starts.append(t)
        displays.append((k + 1) * p)
        t += 2 * (SLOW_EYE_S if i in slow else EYE_S)
    starts_a, displays_a = np.array(starts), np.array(displays)
    newest = np.floor((starts_a - LOOP_WORK_S) / DT + 1e-9)
    # the display's clock starts one tick and the margin behind the first frame's newest tick,
    # and stays there: the ticks come evenly, so no frame ever needs to hold
    offset = displays_a[0] - newest[0] * DT + DT + HOLD_MARGIN_S
    assert np.all(displays_a - newest * DT <= offset)
    shown_t = displays_a - offset
    shown_tick = np.ceil(shown_t / DT - 1e-6).astype(int)
    gaps = np.diff(displays_a)
    missed = int((np.rint(gaps / p) - 1).sum())
    latencies = []
    # changes count from the ticks computed after the display's first look
    for k in range(int(newest[0]) + 1, int(shown_tick[-1]) + 1):
        if k % CHANGE_EVERY:
            continue
        i = int(np.argmax(shown_tick >= k))
        latencies.append((displays_a[i] - (k * DT - INPUT_AGE_S)) * 1e3)
    lat = np.array(latencies)
    return {
        "display_t": displays_a,
        "shown_t": shown_t,
        "shown_tick": shown_tick,
        "missed": missed,
        "longest_gap_ms": float(gaps.max() * 1e3),
        "latency": lat,
    }


PERIOD_13_9 = 13_900_000
FRAMES = 200
SLOW = {60, 61, 62, 63, 64}  # five frames of 20 ms work: each overruns its period once


def _frames_csv(tmp_path: Path) -> pd.DataFrame:
    return pd.read_csv(tmp_path / FRAMES_NAME)


def test_a_slow_renderer_gives_the_exact_missed_frames_gap_and_latency_and_flags_the_run(
    tmp_path: Path,
) -> None:
    got = run_session(tmp_path, PERIOD_13_9, FRAMES, SLOW)
    want = expected(PERIOD_13_9, FRAMES, SLOW)
    q = got["quality"]
    assert want["missed"] == 5  # the script: one vsync lost per slow frame
    assert q["display"] == "headset" and q["display_clock"] == "runtime"
    assert q["frames"] == q["rendered"] == FRAMES
    assert q["display_hz"] == pytest.approx(1e9 / PERIOD_13_9, abs=1e-3)
    assert q["missed"] == 5
    assert q["missed_share"] == pytest.approx(5 / (FRAMES + 5), abs=1e-5)
    assert q["longest_gap_ms"] == pytest.approx(27.8, abs=1e-3)
    assert q["longest_gap_ms"] == pytest.approx(want["longest_gap_ms"], abs=1e-3)
    lat = want["latency"]
    assert q["latency_n"] == len(lat) > 30
    assert q["latency_p50_ms"] == pytest.approx(np.percentile(lat, 50), abs=1e-3)
    assert q["latency_p99_ms"] == pytest.approx(np.percentile(lat, 99), abs=1e-3)
    assert q["latency_max_ms"] == pytest.approx(lat.max(), abs=1e-3)
    # the render time of a frame is both eyes' draw calls: 4 ms, 20 ms on the slow ones
    assert q["render_p50_ms"] == pytest.approx(4.0, abs=1e-6)
    assert q["render_p99_ms"] == pytest.approx(np.percentile([4.0] * 195 + [20.0] * 5, 99))
    assert q["held"] == 0 and q["ticks_unseen"] == 0
    flags = quality_flags({"quality": {"frames": q}})
    assert len(flags) == 1 and "headset: 5 missed frames" in flags[0]
    assert "longest gap 27.8 ms" in flags[0]

    # the frame log: one row per submitted frame, display times strictly increasing, the
    # ticks blended and the latency of every command change
    frames = _frames_csv(tmp_path)
    assert tuple(frames.columns) == FRAME_COLUMNS
    assert len(frames) == FRAMES and list(frames["frame"]) == list(range(FRAMES))
    assert np.all(np.diff(frames["display_t"]) > 0)
    assert np.allclose(frames["display_t"], want["display_t"], atol=1e-6)
    assert np.allclose(frames["display_time_ns"] * 1e-9, want["display_t"], atol=1e-9)
    assert np.allclose(frames["shown_t"], want["shown_t"], atol=1e-6)
    assert list(frames["shown_tick"]) == list(want["shown_tick"])
    assert np.all(frames["tick_b"] - frames["tick_a"] == 1)
    eye_ms = [1e3 * (SLOW_EYE_S if i + 1 in SLOW else EYE_S) for i in range(FRAMES)]
    assert np.allclose(frames["render_left_ms"], eye_ms)
    assert np.allclose(frames["render_right_ms"], eye_ms)
    latency = pd.read_csv(tmp_path / LATENCY_NAME)
    assert np.allclose(np.sort(latency["latency_ms"]), np.sort(lat), atol=1e-3)
    assert np.all(latency["tick"] % CHANGE_EVERY == 0)
    # each change is attributed to the first frame showing its tick
    shown_of = dict(zip(frames["frame"], frames["shown_tick"], strict=True))
    for r in latency.itertuples():
        assert shown_of[r.frame] >= r.tick
        assert r.frame == 0 or shown_of[r.frame - 1] < r.tick


def test_a_run_at_full_rate_stays_unflagged(tmp_path: Path) -> None:
    got = run_session(tmp_path, PERIOD_13_9, FRAMES, set())
    want = expected(PERIOD_13_9, FRAMES, set())
    q = got["quality"]
    assert q["missed"] == want["missed"] == 0 and q["missed_share"] == 0.0
    assert q["longest_gap_ms"] == pytest.approx(13.9, abs=1e-3)
    assert q["frame_rate_hz"] == pytest.approx(1e9 / PERIOD_13_9, abs=1e-3)
    assert q["latency_max_ms"] == pytest.approx(want["latency"].max(), abs=1e-3)
    assert q["latency_p99_ms"] < q["latency_budget_ms"] == 50.0
    assert quality_flags({"quality": {"frames": q}}) == []
    live = got["session"].meter.snapshot()
    assert live.missed == 0 and live.rate_hz == pytest.approx(1e9 / PERIOD_13_9, rel=1e-6)
    assert got["session"].head.problem() == ""


def test_a_latency_above_the_budget_flags_the_run(tmp_path: Path) -> None:
    got = run_session(tmp_path, PERIOD_13_9, 60, set())
    q = got["quality"]
    assert quality_flags({"quality": {"frames": q}}) == []
    tight = {**q, "latency_budget_ms": q["latency_p99_ms"] - 1.0}
    (flag,) = quality_flags({"quality": {"frames": tight}})
    assert f"input-to-photon p99 {q['latency_p99_ms']:.0f} ms" in flag


def test_at_72_hz_and_100_hz_ticks_the_swarm_advances_evenly(tmp_path: Path) -> None:
    """Every frame moves the swarm (and the camera at the focal agent) by one display period
    of motion: never a repeated tick, never a skipped one, never past the newest tick."""
    period_ns = round(1e9 / 72)
    got = run_session(tmp_path, period_ns, 144, set())
    drawn = [f for f in got["renderer"].frames if f is not None]
    assert len(drawn) == 144
    x = np.array([f.pos[f.focal, 0] for f in drawn])
    step = np.diff(x)
    assert np.allclose(step, SPEED * period_ns * 1e-9, rtol=0, atol=1e-9)
    frames = _frames_csv(tmp_path)
    # a tick's worth of motion is 20 mm here: whole ticks would step 20 or 40 mm, unevenly
    assert np.all(frames["newest_tick"] >= frames["shown_tick"])
    assert np.all(frames["shown_t"] <= frames["newest_tick"] * DT + 1e-9)
    assert set(np.diff(frames["tick_a"])) == {1, 2}  # the blends walk over every tick
    assert not frames["held"].any()


def test_a_stalled_loop_holds_the_newest_tick_and_catches_up(tmp_path: Path) -> None:
    clock = Clock(START_S)
    period_ns = round(1e9 / 72)
    xr = Runtime(clock, period_ns, 288)
    loop = ScriptedLoop(clock)
    stall = (0.8, 0.9)  # no tick is computed between these times; then the loop catches up

    def ticks(after: int) -> list[Tick]:
        now = clock.t
        if stall[0] <= now < stall[1]:
            newest = loop.newest(stall[0])
        else:
            newest = loop.newest(now)
        return [loop.tick(k) for k in range(max(after + 1, newest - 127, 0), newest + 1)]

    feed = RecordedFeed(ticks, tmp_path, DT)
    renderer = Renderer(xr, set())
    session = HeadsetSession(xr, feed, lambda: renderer, clock=clock)
    session.open()
    session.setup()
    while session.frames_submitted < 288:
        assert session.run_once()
    session.teardown()
    q = feed.close()
    assert q is not None and q["held"] > 0
    frames = _frames_csv(tmp_path)
    assert np.all(frames["shown_t"] <= frames["newest_tick"] * DT + 1e-9)  # never extrapolated
    assert np.all(np.diff(frames["shown_t"]) >= -1e-12)  # never backwards
    step = np.diff(frames["shown_t"]) / (period_ns * 1e-9)
    late = frames["display_t"].to_numpy()[1:] > 2.5  # a second and more after the stall
    # after the stall the extra delay drains at 2 % of the display time: never faster (the
    # log's times are to the microsecond: 1e-4 of a period)
    assert np.all(step[late] <= 1.02 + 1e-4)
    assert np.any(step[late] > 1.02 - 1e-4)  # ... and it does drain
    held = frames[frames["held"] == 1]
    assert held["display_t"].min() > stall[0] and held["display_t"].max() < stall[1] + 0.2
    assert deque(frames["held"]).count(1) == q["held"]
