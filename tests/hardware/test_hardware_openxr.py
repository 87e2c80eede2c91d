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
published with finite values; the runtime's clock paces the frames (each frame's interval is
measured and reported, never asserted against a number).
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
from sim.render import FrameInput

pytestmark = pytest.mark.hardware

FRAMES = 300
SWAP_AT = FRAMES // 2
TIME_LIMIT_S = 180.0  # generous: llvmpipe renders slowly; a stuck loop fails, not hangs


class FlyThrough:
    """Frame snapshots of a 15-agent formation flying down a course from its start, one per
    displayed frame (called by the frame thread), with the time of each call."""

    def __init__(self, course: Course) -> None:
        self.course = course
        self.calls: list[float] = []
        grid = np.array([(i % 5 - 2.0, i // 5 - 1.0, 0.0) for i in range(15)]) * 1.5
        self._formation = grid + np.asarray(course.start_position, dtype=float)

    def __call__(self) -> FrameInput:
        self.calls.append(time.perf_counter())
        n = len(self.calls)
        heading = math.radians(self.course.start_heading_deg)
        step = 0.05 * n * np.array([math.cos(heading), math.sin(heading), 0.0])
        return FrameInput(
            pos=self._formation + step,
            status=np.zeros(15, np.int8),
            focal=12,
            heading_deg=self.course.start_heading_deg,
            collected=np.zeros(len(self.course.stars), bool),
        )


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
    hardware_report: Callable[[str], None],
) -> None:
    status = runtime_status()
    assert status.startswith("runtime: "), status
    course1, course2 = load_course("course1"), load_course("course2")
    frames = FlyThrough(course1)
    t0 = time.perf_counter()
    adapter = TimedAdapter()
    session = open_headset(course1, frames, adapter=adapter)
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

    intervals_ms = np.diff(np.asarray(frames.calls)) * 1e3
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
        f"head yaw {head.yaw_deg:.1f} deg at {tuple(round(v, 3) for v in head.position)}; "
        f"controllers left {tuple(round(v, 3) for v in controllers.left)} "
        f"(valid {controllers.left_valid}), right {tuple(round(v, 3) for v in controllers.right)} "
        f"(valid {controllers.right_valid})"
    )
