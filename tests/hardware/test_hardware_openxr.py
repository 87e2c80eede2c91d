"""The headset session against a real OpenXR runtime: 300 frames of a course, poses, clean close.

The same test runs on a development machine against Monado and on the lab PC against Quest Link
or SteamVR: it takes whatever runtime ``XR_RUNTIME_JSON`` names, with the Khronos core
validation layer on (its log must hold no error or warning), and skips with the reason when
either is missing (see ``conftest.py``). Opt-in: ``make test-hardware`` (pytest ``--hardware``).

Monado built here (docs/openxr-runtime.md has the build): in-process, no ``monado-service``,
the null compositor on Mesa's lavapipe, the "remote" driver for a head and two controllers, and
the OpenGL client through EGL (``XR_MNDX_egl_enable``) on llvmpipe, which imports the
compositor's Vulkan images with ``GL_EXT_memory_object_fd``::

    mkdir -p /tmp/monado-config/monado
    echo '{"active": "remote", "remote": {"port": 4242}}' \\
        > /tmp/monado-config/monado/config_v0.json
    XR_RUNTIME_JSON=/opt/monado/share/openxr/1/openxr_monado.json XRT_COMPOSITOR_NULL=1 \\
        XDG_CONFIG_HOME=/tmp/monado-config make test-hardware

What is checked: the session walks READY -> FOCUSED and, after a stop, STOPPING -> EXITING
with no error; at least 300 frames are rendered into the runtime's swapchains, with a course
swap (course 1 -> course 2) half-way, as between two runs; head and both controller poses are
published with finite values, and both controllers are tracked (valid) when the runtime provides
controllers (``conftest.py``: ``SWARM_STUDY_XR_CONTROLLERS``, Monado's remote driver); the frames
are drawn from a run's display feed (:class:`sim.frames.RecordedFeed`, ticks scripted at 100 Hz
on the wall clock), so the test writes a real frame log: one row per submitted frame, display
times strictly increasing and on the runtime's period, each gap a whole number of periods, and
its quality block agrees with the runtime's period (display rate, missed periods, longest gap).
The frame interval and each frame's own work are measured and reported, never asserted against
a number.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pytest

from devices.headset.openxr import (
    SESSION_STATES,
    EyeView,
    PyOpenXrAdapter,
    open_headset,
    runtime_status,
)
from sim.course import Course, load_course
from sim.frames import RecordedFeed, Tick
from sim.runfolder import read_frame_log

pytestmark = pytest.mark.hardware

FRAMES = 300
SWAP_AT = FRAMES // 2
TIME_LIMIT_S = 180.0  # generous: llvmpipe renders slowly; a stuck loop fails, not hangs


class FlyThrough:
    """A 15-agent formation flying down a course from its start, as a run loop's ticks at
    100 Hz on the wall clock (tick k at ``t0 + k * DT``); ``course`` may change (the swap).
    The command changes every seventh tick (70 ms: out of step with the common display periods,
    so the input-to-photon figures spread over a period), with an input sample 3 ms before its
    tick."""

    DT = 0.01

    def __init__(self, course: Course) -> None:
        self.course = course
        self.t0 = time.monotonic()
        self.calls: list[float] = []
        self._grid = np.array([(i % 5 - 2.0, i // 5 - 1.0, 0.0) for i in range(15)]) * 1.5

    def tick(self, k: int) -> Tick:
        t = k * self.DT
        heading = math.radians(self.course.start_heading_deg)
        step = 2.0 * t * np.array([math.cos(heading), math.sin(heading), 0.0])
        pos = self._grid + np.asarray(self.course.start_position, dtype=float) + step
        return Tick(
            k, t, pos, np.zeros(15, np.int8), 12, self.course.start_heading_deg,
            np.zeros(len(self.course.stars), bool), np.array([k // 7, 0.0, 0.0, 0.0, 2.0]),
            self.t0 + t - 0.003,
        )  # fmt: skip

    def __call__(self, after: int) -> list[Tick]:
        self.calls.append(time.perf_counter())
        newest = int((time.monotonic() - self.t0) / self.DT)
        return [self.tick(k) for k in range(max(after + 1, newest - 127, 0), newest + 1)]


class TimedAdapter(PyOpenXrAdapter):
    """The production adapter, timing each frame's own work: from xrBeginFrame to the return
    of xrEndFrame (tracking, both eyes rendered, the layer submitted), which the runtime's
    pacing (xrWaitFrame) does not include."""

    def __init__(self) -> None:
        super().__init__()
        self.work_ms: list[float] = []
        self._began = 0.0

    def begin_frame(self) -> None:
        super().begin_frame()
        self._began = time.perf_counter()

    def end_frame(self, display_time: int, views: Sequence[EyeView] | None) -> None:
        super().end_frame(display_time, views)
        self.work_ms.append((time.perf_counter() - self._began) * 1e3)


def _summary(ms: np.ndarray) -> str:
    return (
        f"mean {float(np.mean(ms)):.2f} ms, median {statistics.median(ms.tolist()):.2f} ms, "
        f"p95 {float(np.percentile(ms, 95)):.2f} ms, max {float(np.max(ms)):.2f} ms (n={len(ms)})"
    )


def _finite(values: tuple[float, ...]) -> bool:
    return all(math.isfinite(v) for v in values)


def test_headset_session_renders_a_course_tracks_and_closes(
    xr_runtime_manifest: Path,
    xr_validation_log: Path | None,
    xr_controllers_expected: bool,
    hardware_report: Callable[[str], None],
    tmp_path: Path,
) -> None:
    status = runtime_status()
    assert status.startswith("runtime: "), status
    course1, course2 = load_course("course1"), load_course("course2")
    # courses 1 and 2 have as many stars: the ticks of either fit either renderer
    assert len(course1.stars) == len(course2.stars)
    frames = FlyThrough(course1)
    feed = RecordedFeed(frames, tmp_path, FlyThrough.DT)
    t0 = time.perf_counter()
    adapter = TimedAdapter()
    session = open_headset(course1, feed, adapter=adapter)
    swapped_at: int | None = None
    head = controllers = None
    try:
        deadline = time.monotonic() + TIME_LIMIT_S
        while session.alive and session.frames_rendered < FRAMES and time.monotonic() < deadline:
            if swapped_at is None and session.frames_rendered >= SWAP_AT:
                frames.course = course2
                session.set_course(course2)
                swapped_at = session.frames_rendered
            time.sleep(0.01)
        rendered = session.frames_rendered
        head = session.head.latest()
        controllers = session.controllers.latest()
    finally:
        stopped = session.stop(timeout_s=15.0)
        quality = feed.close()
    wall_s = time.perf_counter() - t0
    assert stopped, "the frame loop did not end within 15 s of the stop"
    assert session.error is None, f"the frame loop failed: {session.error!r}"
    assert not session.lost
    assert rendered >= FRAMES, f"only {rendered} frames in {TIME_LIMIT_S} s"
    assert swapped_at is not None and session.snapshot_errors == 0
    seen = session.states_seen
    assert all(s in SESSION_STATES for s in seen)
    for state in ("READY", "FOCUSED", "STOPPING", "EXITING"):
        assert state in seen, f"session states {seen}"
    assert seen.index("READY") < seen.index("FOCUSED") < seen.index("STOPPING")
    assert seen[-1] == "EXITING"  # a clean close: the runtime ended the session
    assert session.status.endswith(": exiting")

    assert head is not None, "no head pose"
    assert _finite((head.yaw_deg, *head.position))
    assert controllers is not None, "no controller sample (the session never had focus?)"
    assert _finite((*controllers.left, *controllers.right))
    if xr_controllers_expected:
        assert controllers.left_valid and controllers.right_valid, (
            f"the runtime provides controllers, but left valid {controllers.left_valid}, right "
            f"valid {controllers.right_valid} at {controllers.left} / {controllers.right} "
            "(set SWARM_STUDY_XR_CONTROLLERS=0 for a runtime without them)"
        )
        assert controllers.left != (0.0, 0.0, 0.0) and controllers.right != (0.0, 0.0, 0.0)

    # The frame log: one row per submitted frame, on the runtime's period.
    log = read_frame_log(tmp_path)
    assert log is not None and quality is not None
    f = log.frames
    assert len(f) == session.frames_submitted
    assert list(f["frame"]) == list(range(len(f)))
    display_t = f["display_t"].to_numpy()
    assert np.all(np.diff(display_t) > 0), "predicted display times must strictly increase"
    assert np.all(np.diff(f["display_time_ns"].to_numpy()) > 0)
    period_ms = float(np.median(f["period_ms"]))
    assert period_ms > 0
    gaps = np.diff(display_t) * 1e3 / period_ms
    # From the second frame on the runtime's pacing is locked: whole periods apart. The first
    # prediction is the runtime's guess before its compositor has shown a frame (Monado's null
    # compositor puts frame 1 3.5 periods after it).
    assert np.all(np.abs(gaps[1:] - np.rint(gaps[1:])) < 0.05), (
        "display times off the runtime's period: " + str(gaps[:10])
    )
    assert quality["display_hz"] == pytest.approx(1e3 / period_ms, rel=1e-3)
    assert quality["frames"] == len(f) and quality["rendered"] == int(f["rendered"].sum())
    shown = display_t[f["rendered"].to_numpy() > 0]
    want_missed = int((np.maximum(np.rint(np.diff(shown) * 1e3 / period_ms), 1) - 1).sum())
    assert quality["missed"] == want_missed
    # the quality block rounds to 0.01 ms
    assert quality["longest_gap_ms"] == pytest.approx(np.diff(shown).max() * 1e3, abs=0.006)
    assert quality["frame_rate_hz"] <= quality["display_hz"] * 1.001
    assert quality["display_clock"] == ("runtime" if adapter.time_extension else "estimated")
    shown_rows = f[f["rendered"] > 0]
    assert shown_rows["shown_tick"].notna().all()
    assert np.all(shown_rows["shown_tick"] <= shown_rows["newest_tick"])
    assert quality["latency_n"] == len(log.latency) > 0
    # A change is shown no earlier than its sample and, at this pace, within two display periods
    # plus the interpolation's tick and margin and the runtime's own lead (a second at most).
    latency = log.latency["latency_ms"].to_numpy()
    assert np.all(latency > 0) and np.all(latency < 2 * period_ms + 1000.0)
    assert latency.max() - latency.min() > 0.25 * period_ms, "changes out of step with frames"

    intervals_ms = np.diff(np.asarray(frames.calls)) * 1e3  # one call a rendered frame
    assert len(intervals_ms) >= FRAMES - 1
    assert np.all(intervals_ms > 0)

    if xr_validation_log is not None:
        text = xr_validation_log.read_text(errors="replace") if xr_validation_log.exists() else ""
        assert "VUID-CoreValidation-Initialize" in text, "the validation layer did not run"
        problems = [ln for ln in text.splitlines() if "VALID_ERROR" in ln or "VALID_WARNING" in ln]
        assert not problems, "OpenXR validation:\n" + "\n".join(problems[:20])

    info = session.info
    assert info is not None
    hardware_report(
        f"OpenXR runtime: {info.runtime}; headset: {info.system}; eyes {info.eye_sizes}; "
        f"OpenGL through {adapter.graphics.upper()}"
    )
    hardware_report(
        f"frames: {rendered} rendered, {session.frames_submitted} submitted in {wall_s:.1f} s "
        f"(course swap at frame {swapped_at}); validation layer "
        + ("on, clean" if xr_validation_log is not None else "off")
    )
    hardware_report("frame interval (runtime-paced): " + _summary(intervals_ms))
    hardware_report("frame work (begin to end frame): " + _summary(np.asarray(adapter.work_ms)))
    hardware_report(f"GL errors cleared after xrEndFrame: {adapter.gl_errors_cleared}")
    hardware_report(
        f"frame log: {quality['frames']} rows, display {quality['display_hz']:.2f} Hz "
        f"(period {period_ms:.3f} ms, clock {quality['display_clock']}), rendered at "
        f"{quality['frame_rate_hz']:.2f} Hz, {quality['missed']} missed periods "
        f"({quality['missed_share']:.2%}), longest gap {quality['longest_gap_ms']:.1f} ms, "
        f"render p50/p99 {quality['render_p50_ms']:.2f}/{quality['render_p99_ms']:.2f} ms, "
        f"input to photon p50/p99/max {quality['latency_p50_ms']:.1f}/"
        f"{quality['latency_p99_ms']:.1f}/{quality['latency_max_ms']:.1f} ms "
        f"(n={quality['latency_n']}), held frames {quality['held']}"
    )
    hardware_report(
        f"head yaw {head.yaw_deg:.1f} deg at {tuple(round(v, 3) for v in head.position)}; "
        f"controllers left {tuple(round(v, 3) for v in controllers.left)} "
        f"(valid {controllers.left_valid}), right {tuple(round(v, 3) for v in controllers.right)} "
        f"(valid {controllers.right_valid})"
    )
