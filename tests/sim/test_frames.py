"""The display's side of a run (sim.frames, sim.framelog, the reader in sim.runfolder): the
display clock, interpolation, the frame log on disk and the frame-quality figures."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from core.errors import ConfigError, LogError
from sim.framelog import (
    FRAMES_NAME,
    LATENCY_NAME,
    DisplaySettings,
    FrameLog,
    FrameRow,
    LatencyRow,
    frame_quality,
)
from sim.frames import (
    HOLD_MARGIN_S,
    CallableFeed,
    DisplayClock,
    ForwardingFeed,
    FrameRateMeter,
    FrameTimes,
    RecordedFeed,
    Tick,
    TickBuffer,
    as_display_feed,
    interpolate,
)
from sim.runfolder import read_frame_log


def tick(k: int, x: float = 0.0, heading: float = 0.0, focal: int = 0, u0: float = 0.0) -> Tick:
    pos = np.array([[x, 0.0, 1.0], [x + 1.0, 0.0, 1.0]])
    u = np.array([u0, 0, 0, 0, 2.0])
    return Tick(
        k, k * 0.01, pos, np.zeros(2, np.int8), focal, heading, np.zeros(2, bool), u, k * 0.01
    )


def times(display_t: float, period: float = 0.0125, rendered: bool = True) -> FrameTimes:
    return FrameTimes(
        "headset", display_t, period, display_t - 0.02, display_t - 0.02, display_t - 0.01,
        (1.0, 1.5), rendered, rendered,
    )  # fmt: skip


def test_the_display_clock_starts_a_tick_behind_holds_and_drains_slowly() -> None:
    clock = DisplayClock(0.01)
    t, held = clock.shown_time(1.025, newest_t=1.0)
    assert not held and t == pytest.approx(1.0 - 0.01 - HOLD_MARGIN_S)
    # steady: the offset stays put, the shown time advances with the display time
    t2, _ = clock.shown_time(1.0375, newest_t=1.01)
    assert t2 - t == pytest.approx(0.0125)
    # the loop stalls: the frame holds at the newest tick, never beyond it
    t3, held = clock.shown_time(1.2, newest_t=1.02)
    assert held and t3 == pytest.approx(1.02)
    # the loop is back; over the next second the slack stays (the stall is in the window),
    # then drains at no more than 2 % of the display time
    shown = []
    d = 1.2
    for _ in range(400):
        d += 0.0125
        newest = math.floor((d - 0.025) / 0.01) * 0.01
        s, held = clock.shown_time(d, newest)
        assert not held and s <= newest + 1e-12
        shown.append(s)
    steps = np.diff(shown) / 0.0125
    assert steps.max() <= 1.02 + 1e-9 and steps.min() >= 1.0 - 1e-9
    assert steps[:70].max() == pytest.approx(1.0)  # the first second after the stall: no drain


def test_interpolation_blends_positions_and_heading_the_short_way() -> None:
    a, b = tick(1, 0.0, heading=170.0, focal=0), tick(2, 1.0, heading=-170.0, focal=1)
    mid = interpolate(a, b, 0.25)
    assert mid.pos[0, 0] == pytest.approx(0.25)
    assert mid.heading_deg == pytest.approx(175.0)  # 170 -> 190 (= -170), not through 0
    assert mid.focal == 0  # the nearer tick's focal agent, states and stars
    assert interpolate(a, b, 0.75).focal == 1
    assert interpolate(a, b, 0.0).pos is a.pos and interpolate(a, b, 1.0).pos is b.pos


def test_the_buffer_never_extrapolates() -> None:
    buf = TickBuffer()
    for k in range(5):
        buf.add(tick(k, x=float(k)))
    a, b, w = buf.blend_at(0.025)
    assert (a.tick, b.tick) == (2, 3) and w == pytest.approx(0.5)
    assert buf.blend_at(1.0)[:2] == (buf.ticks[-1], buf.ticks[-1])  # past the newest: the newest
    assert buf.blend_at(-1.0)[2] == 0.0


def test_feeds_from_callables_and_forwarding() -> None:
    frame = object()
    feed = as_display_feed(lambda: frame)
    assert isinstance(feed, CallableFeed) and feed.frame_at(1.0) is frame
    target: list[object] = [lambda: frame]
    fwd = ForwardingFeed(lambda: target[0])
    assert fwd.frame_at(0.0) is frame
    rec = RecordedFeed(lambda after: [], Path("/nonexistent"), 0.01)
    target[0] = rec
    assert fwd.frame_at(0.0) is None  # no tick yet
    assert as_display_feed(rec) is rec
    with pytest.raises(TypeError):
        as_display_feed(3)


def test_the_meter_counts_rate_and_missed_periods() -> None:
    m = FrameRateMeter(window_s=1.0)
    d = 0.0
    for i in range(200):
        d += 0.0125 * (3 if i == 20 else 1)  # one frame two periods late
        m.add(times(d))
    m.add(times(d + 0.0125, rendered=False))  # not rendered: not a new frame
    live = m.snapshot()
    assert live.frames == 200 and live.missed == 2
    assert live.display_hz == pytest.approx(80.0)
    assert live.rate_hz == pytest.approx(80.0, rel=1e-6)
    assert live.missed_recent == 0  # the late frame is more than a second ago
    assert live.missed_share == pytest.approx(2 / 202)


def test_frame_quality_counts_periods_without_a_new_frame() -> None:
    p = 12.5
    d = np.cumsum([p] * 10 + [3 * p] + [p] * 9) / 1e3  # one gap of three periods: 2 missed
    rendered = np.ones(len(d), bool)
    rendered[5] = False  # a frame the runtime said not to render: one more period missed
    q = frame_quality(
        {
            "period_ms": [p] * len(d),
            "display_t": d,
            "rendered": rendered,
            "render_left_ms": [2.0] * len(d),
            "render_right_ms": [3.0] * len(d),
            "held": [0] * len(d),
        },
        [30.0, 40.0, 50.0],
        display="mirror",
        budget_ms=45.0,
    )
    assert q["display"] == "mirror" and q["frames"] == 20 and q["rendered"] == 19
    assert q["missed"] == 3
    assert q["missed_share"] == pytest.approx(3 / 22, abs=1e-5)
    assert q["longest_gap_ms"] == pytest.approx(37.5)
    assert q["display_hz"] == pytest.approx(80.0)
    assert q["render_p50_ms"] == 5.0
    assert (q["latency_p50_ms"], q["latency_max_ms"], q["latency_n"]) == (40.0, 50.0, 3)
    empty = frame_quality(
        {
            k: []
            for k in ("period_ms", "display_t", "rendered", "render_left_ms", "render_right_ms")
        },
        [],
        display="headset",
    )
    assert empty["frames"] == 0 and empty["latency_p99_ms"] is None and empty["missed"] == 0


def test_the_frame_log_is_written_as_the_run_goes_and_read_back(tmp_path: Path) -> None:
    log = FrameLog(tmp_path)
    log.frame(
        FrameRow(
            0,
            123,
            13.9,
            1.0,
            0.98,
            0.981,
            0.99,
            1.5,
            1.6,
            True,
            True,
            3,
            4,
            0.25,
            4,
            0.0325,
            5,
            False,
        )
    )
    log.latency(LatencyRow(4, 0.970, 0, 1.0))
    deadline = time.monotonic() + 5
    while (
        not (tmp_path / FRAMES_NAME).exists()
        or len((tmp_path / FRAMES_NAME).read_text().splitlines()) < 2
    ):
        assert time.monotonic() < deadline, "the writer thread wrote nothing"
        time.sleep(0.02)
    log.frame(FrameRow(1, -1, 13.9, 1.0139, 1.0, 1.0, 1.0, math.nan, math.nan, False, False))
    log.close()
    log.close()  # idempotent
    log.frame(FrameRow(2, -1, 13.9, 2.0, 2, 2, 2, 1, 1, True, True))  # after the close: dropped
    tables = read_frame_log(tmp_path)
    assert tables is not None
    f = tables.frames
    assert list(f["frame"]) == [0, 1] and f["display_time_ns"].iloc[0] == 123
    assert math.isnan(f["display_time_ns"].iloc[1]) and math.isnan(f["tick_a"].iloc[1])
    assert f["blend"].iloc[0] == 0.25 and len(tables.rendered) == 1
    assert tables.latency["latency_ms"].iloc[0] == pytest.approx(30.0)
    # a second log in the same folder never overwrites the first
    again = FrameLog(tmp_path)
    again.frame(FrameRow(0, 1, 1, 1, 1, 1, 1, 1, 1, True, True))
    again.close()
    assert again.error is not None and "frame log could not be written" in again.error
    assert len(read_frame_log(tmp_path).frames) == 2  # type: ignore[union-attr]


def test_a_torn_frame_log_line_is_dropped_and_a_missing_partner_is_an_error(tmp_path: Path) -> None:
    assert read_frame_log(tmp_path) is None
    log = FrameLog(tmp_path)
    log.frame(FrameRow(0, 1, 13.9, 1.0, 1, 1, 1, 1, 1, True, True))
    log.close()
    with open(tmp_path / FRAMES_NAME, "a", encoding="utf-8") as f:
        f.write("1,2,13.9")  # killed mid-line
    tables = read_frame_log(tmp_path)
    assert tables is not None and len(tables.frames) == 1 and tables.torn == (FRAMES_NAME,)
    (tmp_path / LATENCY_NAME).unlink()
    with pytest.raises(LogError, match=r"input_latency\.csv: missing"):
        read_frame_log(tmp_path)


def test_recorded_feed_logs_frames_and_follows_command_changes(tmp_path: Path) -> None:
    ticks: list[Tick] = [tick(k, x=0.01 * k) for k in range(3)]
    feed = RecordedFeed(lambda after: [t for t in ticks if t.tick > after], tmp_path, 0.01)
    assert feed.close.__self__ is feed
    frame = feed.frame_at(0.05)  # the first look: ticks 0-2 are the baseline
    assert frame is not None
    feed.frame_shown(times(0.05))
    ticks += [tick(3, 0.03), tick(4, 0.04, u0=1.0)]  # tick 4: a new sample changed the command
    feed.frame_at(0.0625)
    feed.frame_shown(times(0.0625))
    for k, d in ((5, 0.075), (6, 0.0875), (7, 0.1)):
        ticks.append(tick(k, 0.01 * k, u0=1.0))  # new samples, the same command: not counted
        feed.frame_at(d)
        feed.frame_shown(times(d))
    q = feed.close()
    assert feed.close() is None
    assert q is not None and q["frames"] == 5 and q["display_clock"] == "runtime"
    lat = read_frame_log(tmp_path).latency  # type: ignore[union-attr]
    assert list(lat["tick"]) == [4]
    frames = read_frame_log(tmp_path).frames  # type: ignore[union-attr]
    first = int(frames[frames["shown_tick"] >= 4]["frame"].iloc[0])
    assert int(lat["frame"].iloc[0]) == first
    d = float(frames["display_t"].iloc[first])
    assert lat["latency_ms"].iloc[0] == pytest.approx((d - 0.04) * 1e3, abs=1e-3)
    assert q["latency_n"] == 1


def test_a_feed_no_display_used_writes_nothing(tmp_path: Path) -> None:
    feed = RecordedFeed(lambda after: [], tmp_path, 0.01)
    assert feed.close() is None
    assert not (tmp_path / FRAMES_NAME).exists()


def test_display_settings_are_checked() -> None:
    assert DisplaySettings().latency_budget_ms == 50.0
    assert DisplaySettings.from_dict({"latency_budget_ms": 30}).latency_budget_ms == 30
    with pytest.raises(ConfigError, match=r"display\.latency_budget_ms"):
        DisplaySettings.from_dict({"latency_budget_ms": 0.5})
    with pytest.raises(ConfigError, match="display"):
        DisplaySettings.from_dict({"budget": 30})


def test_the_shown_time_never_runs_backwards_when_display_times_jitter() -> None:
    clock = DisplayClock(0.01)
    shown = []
    for d in (1.0, 1.05, 1.03, 1.08, 1.07, 1.11):  # a display whose predictions jitter back
        s, _ = clock.shown_time(d, newest_t=math.floor((d - 0.02) / 0.01) * 0.01)
        shown.append(s)
    assert np.all(np.diff(shown) >= 0)
    assert shown[2] == shown[1] and shown[4] == shown[3]  # held, not run backwards
