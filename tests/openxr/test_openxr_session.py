"""The headset session's state machine and frame loop against a scripted fake OpenXR adapter."""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from devices.common.base import ControllerSample, DeviceUnavailable, HeadSample, InputSource
from devices.headset.openxr import (
    EyeView,
    FrameTiming,
    HeadsetSession,
    HeadsetUnavailable,
    Pose,
    RuntimeInfo,
    XrEvent,
    head_yaw_deg,
    xr_to_world,
)
from sim.camera import EyeFov, EyePose

SIZE = (64, 48)
HEAD = Pose((0.0, 1.2, 0.0))
FOV = EyeFov(-0.9, 0.8, 0.75, -0.85)


def state(name: str) -> XrEvent:
    return XrEvent("session_state", name)


class FakeXr:
    """Records every call in ``calls``; ``script`` holds one event batch per poll."""

    def __init__(
        self,
        script: list[list[XrEvent]],
        *,
        should_render: Callable[[int], bool] = lambda frame: True,
        views_valid: Callable[[int], bool] = lambda frame: True,
        head: Pose | None = HEAD,
        controllers: Callable[[int], tuple[Pose | None, Pose | None]] | None = None,
        answer_exit: bool = True,
        images: int = 3,
        open_error: Exception | None = None,
    ) -> None:
        self.calls: list[tuple[Any, ...]] = []
        self.script = deque(script)
        self.should_render = should_render
        self.views_valid = views_valid
        self.head = head
        self.controllers = controllers or (
            lambda frame: (Pose((-0.2, 0.9, -0.4)), Pose((0.2, 0.9, -0.4)))
        )
        self.answer_exit = answer_exit
        self.images = [[100 * (eye + 1) + k for k in range(images)] for eye in range(2)]
        self._next = [0, 0]
        self.frame = 0
        self.open_error = open_error

    def log(self, *call: Any) -> None:
        self.calls.append(call)

    def names(self) -> list[str]:
        return [c[0] for c in self.calls]

    # -- XrAdapter --
    def open(self, app_name: str) -> RuntimeInfo:
        self.log("open", app_name)
        if self.open_error is not None:
            raise self.open_error
        return RuntimeInfo("FakeXR 1.0.0", "Fake Headset", (SIZE, SIZE))

    def make_current(self) -> None:
        self.log("make_current")

    def create_session(self, reference_space: str) -> list[tuple[int, int]]:
        self.log("create_session", reference_space)
        return [SIZE, SIZE]

    def swapchain_images(self, eye: int) -> list[int]:
        return list(self.images[eye])

    def poll_events(self) -> list[XrEvent]:
        batch = self.script.popleft() if self.script else []
        self.log("poll", tuple(e.state or e.kind for e in batch))
        return batch

    def begin_session(self) -> None:
        self.log("begin_session")

    def end_session(self) -> None:
        self.log("end_session")

    def request_exit(self) -> None:
        self.log("request_exit")
        if self.answer_exit:
            self.script = deque([[state("STOPPING")], [state("IDLE"), state("EXITING")]])

    def wait_frame(self) -> FrameTiming:
        self.frame += 1
        self.log("wait_frame", self.frame)
        time.sleep(0.001)
        return FrameTiming(self.frame * 11_111_111, 11_111_111, self.should_render(self.frame))

    def begin_frame(self) -> None:
        self.log("begin_frame")

    def locate_views(self, display_time: int) -> list[EyeView] | None:
        self.log("locate_views", display_time)
        if not self.views_valid(self.frame):
            return None
        return [EyeView(EyePose.offset(-0.032), FOV), EyeView(EyePose.offset(0.032), FOV)]

    def locate_head(self, display_time: int) -> Pose | None:
        self.log("locate_head", display_time)
        return self.head

    def locate_controllers(self, display_time: int) -> tuple[Pose | None, Pose | None]:
        self.log("locate_controllers", display_time)
        return self.controllers(self.frame)

    def acquire_image(self, eye: int) -> int:
        idx = self._next[eye]
        self._next[eye] = (idx + 1) % len(self.images[eye])
        self.log("acquire", eye, idx)
        return idx

    def wait_image(self, eye: int) -> None:
        self.log("wait_image", eye)

    def release_image(self, eye: int) -> None:
        self.log("release", eye)

    def end_frame(self, display_time: int, views: Any) -> None:
        self.log("end_frame", display_time, None if views is None else len(views))

    def now_ns(self) -> int | None:
        return None  # no clock conversion: the session estimates the display times

    def destroy_session(self) -> None:
        self.log("destroy_session")

    def close(self) -> None:
        self.log("close")


class FakeRenderer:
    def __init__(self, xr: FakeXr, fail_on: int | None = None) -> None:
        self.xr = xr
        self.fail_on = fail_on
        self.frames: list[Any] = []

    def begin_frame(self, frame: Any) -> None:
        self.frames.append(frame)
        self.xr.log("render_begin", frame)

    def render_to_texture(
        self, texture: int, size: tuple[int, int], fov: EyeFov, eye: EyePose
    ) -> None:
        if self.fail_on is not None and len(self.frames) >= self.fail_on:
            raise RuntimeError("GL exploded")
        self.xr.log("render", texture, size, fov, eye)

    def release(self) -> None:
        self.xr.log("renderer_release")


def make_session(xr: FakeXr, **kwargs: Any) -> tuple[HeadsetSession, FakeRenderer, list[int]]:
    renderer = FakeRenderer(xr, kwargs.pop("fail_on", None))
    counter = [0]

    def frames() -> Any:
        counter[0] += 1
        return ("snapshot", counter[0])

    session = HeadsetSession(xr, frames, lambda: renderer, **kwargs)
    return session, renderer, counter


def wait_until(cond: Callable[[], bool], timeout: float = 5.0) -> None:
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.005)


FULL_LIFE = [
    [state("IDLE")],
    [state("READY")],
    [state("SYNCHRONIZED")],
    [],
    [state("VISIBLE")],
    [state("FOCUSED")],
    [],
    [],
    [state("STOPPING")],
    [state("IDLE")],
    [state("EXITING")],
]


def test_ready_running_stopping_exiting_lifecycle() -> None:
    xr = FakeXr([list(b) for b in FULL_LIFE])
    session, _, _ = make_session(xr)
    session.start()
    assert session.wait(5.0), "EXITING must end the frame loop by itself"
    session.stop()
    assert session.error is None
    assert session.states_seen == [
        "IDLE", "READY", "SYNCHRONIZED", "VISIBLE", "FOCUSED", "STOPPING", "IDLE", "EXITING"
    ]  # fmt: skip
    names = xr.names()
    # set-up before the loop, teardown after it, close from the owner thread at the end
    assert names[:3] == ["open", "make_current", "create_session"]
    assert names[-3:] == ["renderer_release", "destroy_session", "close"]
    assert names.count("begin_session") == 1 and names.count("end_session") == 1
    begin, end = names.index("begin_session"), names.index("end_session")
    waits = [i for i, n in enumerate(names) if n == "wait_frame"]
    # frames only while the session runs: from READY to STOPPING
    assert waits and begin < waits[0] and waits[-1] < end
    assert session.frames_submitted == 7 == len(waits)
    assert session.frames_rendered == 7
    assert names.count("end_frame") == 7
    assert not session.alive and not session.session_running


def test_swapchain_images_are_acquired_waited_rendered_released_per_eye() -> None:
    xr = FakeXr([list(b) for b in FULL_LIFE])
    session, renderer, counter = make_session(xr)
    session.start()
    assert session.wait(5.0)
    session.stop()
    calls = xr.calls
    frames = [i for i, c in enumerate(calls) if c[0] == "wait_frame"]
    assert len(frames) == 7
    expected_index = [0, 0]
    for start in frames:
        seq = []
        i = start
        while calls[i][0] != "end_frame":
            seq.append(calls[i])
            i += 1
        kinds = [c[0] for c in seq if c[0] not in ("locate_head", "locate_controllers")]
        assert kinds == [
            "wait_frame", "begin_frame", "locate_views", "render_begin",
            "acquire", "wait_image", "render", "release",
            "acquire", "wait_image", "render", "release",
        ]  # fmt: skip
        assert calls[i][2] == 2  # a projection layer with both views
        eye_calls = [c for c in seq if c[0] in ("acquire", "wait_image", "render", "release")]
        for eye in (0, 1):
            acq, wait, render, rel = eye_calls[4 * eye : 4 * eye + 4]
            assert acq[1] == wait[1] == rel[1] == eye
            assert acq[2] == expected_index[eye]
            assert render[1] == xr.images[eye][acq[2]]  # the image just acquired
            assert render[2] == SIZE
            assert render[3] == FOV
            assert render[4].position[0] == pytest.approx(-0.032 if eye == 0 else 0.032)
            expected_index[eye] = (expected_index[eye] + 1) % 3
        # the display time of wait_frame goes to locate_views and end_frame
        t = next(c[1] for c in seq if c[0] == "locate_views")
        assert calls[i][1] == t
    # one snapshot per rendered frame, handed to the renderer
    assert counter[0] == 7
    assert renderer.frames == [("snapshot", k) for k in range(1, 8)]


def test_stop_requests_exit_and_waits_for_the_runtime() -> None:
    xr = FakeXr([[state("READY")], [state("SYNCHRONIZED")], [state("VISIBLE")], [state("FOCUSED")]])
    session, _, _ = make_session(xr)
    session.start()
    wait_until(lambda: session.frames_submitted >= 5)
    assert session.state == "FOCUSED" and session.alive
    session.stop()
    assert not session.alive
    names = xr.names()
    assert names.count("request_exit") == 1
    assert names.index("request_exit") < names.index("end_session") < names.index("destroy_session")
    assert session.states_seen[-3:] == ["STOPPING", "IDLE", "EXITING"]
    assert names[-1] == "close"
    # no frame after the runtime said STOPPING
    assert "wait_frame" not in names[names.index("end_session") :]


def test_stop_tears_down_when_the_runtime_never_ends_the_session(
    caplog: pytest.LogCaptureFixture,
) -> None:
    xr = FakeXr([[state("READY")]], answer_exit=False)
    session, _, _ = make_session(xr, exit_timeout_s=0.2)
    session.start()
    wait_until(lambda: session.frames_submitted >= 2)
    session.stop()
    assert not session.alive
    names = xr.names()
    assert "end_session" not in names
    assert names[-2:] == ["destroy_session", "close"]
    assert "did not end the session" in caplog.text


def test_stop_before_ready_needs_no_exit_request() -> None:
    xr = FakeXr([[state("IDLE")]])
    session, _, _ = make_session(xr)
    session.start()
    wait_until(lambda: "IDLE" in session.states_seen)
    session.stop()
    names = xr.names()
    assert "request_exit" not in names and "wait_frame" not in names
    assert names[-2:] == ["destroy_session", "close"]


@pytest.mark.parametrize(
    "loss", [state("LOSS_PENDING"), XrEvent("instance_loss_pending")], ids=["session", "instance"]
)
def test_loss_pending_tears_the_session_down(loss: XrEvent) -> None:
    xr = FakeXr([[state("READY")], [state("FOCUSED")], [], [loss]])
    session, _, _ = make_session(xr)
    session.start()
    assert session.wait(5.0)
    assert session.lost
    assert "lost" in session.status
    names = xr.names()
    assert "end_session" not in names  # a lost session is destroyed, not ended
    assert names[-2:] == ["renderer_release", "destroy_session"]
    assert session.frames_submitted == 3
    session.stop()
    assert xr.names()[-1] == "close"


def test_frames_that_should_not_render_end_without_layers() -> None:
    xr = FakeXr(
        [[state("READY")], [state("FOCUSED")], [], [], [state("STOPPING")], [state("EXITING")]],
        should_render=lambda frame: frame % 2 == 0,
        views_valid=lambda frame: frame != 4,
    )
    session, _, _ = make_session(xr)
    session.start()
    assert session.wait(5.0)
    session.stop()
    ends = [c for c in xr.calls if c[0] == "end_frame"]
    # frames 1 and 3: should_render False; frame 4: no valid view poses; frame 2 renders
    assert [e[2] for e in ends] == [None, 2, None, None]
    assert xr.names().count("locate_views") == 2
    assert xr.names().count("acquire") == 2
    assert session.frames_rendered == 1 and session.frames_submitted == 4


def test_head_and_controller_poses_are_published_in_the_z_up_frame() -> None:
    a = math.radians(30)
    head = Pose((0.1, 1.2, -0.3), (0.0, math.sin(a / 2), 0.0, math.cos(a / 2)))

    def hands(frame: int) -> tuple[Pose | None, Pose | None]:
        right = Pose((0.25, 0.8, -0.35)) if frame < 4 else None  # right hand lost from frame 4
        return Pose((-0.2, 0.9, -0.4)), right

    xr = FakeXr(
        [[state("READY")], [], [state("FOCUSED")], [], [], [state("STOPPING")], [state("EXITING")]],
        head=head,
        controllers=hands,
    )
    session, _, _ = make_session(xr)
    assert session.head.latest() is None and session.controllers.latest() is None
    session.start()
    assert session.wait(5.0)
    session.stop()
    h = session.head.latest()
    assert isinstance(h, HeadSample)
    assert h.yaw_deg == pytest.approx(120.0)  # 90 (looking along -z) + 30 turned left
    assert h.position == pytest.approx((0.1, 0.3, 1.2))
    assert session.head.count == 5  # every frame
    c = session.controllers.latest()
    assert isinstance(c, ControllerSample)
    assert session.controllers.count == 3  # only while FOCUSED (frames 3, 4, 5)
    assert c.left == pytest.approx((-0.2, 0.4, 0.9)) and c.left_valid
    assert c.right == pytest.approx((0.25, 0.35, 0.8))  # the last valid position is kept
    assert not c.right_valid
    assert session.head.name == "headset-head" and session.controllers.name == "headset-controllers"
    assert isinstance(session.head, InputSource) and isinstance(session.controllers, InputSource)
    assert "locate_controllers" not in xr.names()[: xr.names().index("poll", 3)]


def test_a_failing_renderer_is_recorded_and_torn_down() -> None:
    xr = FakeXr([[state("READY")], [state("FOCUSED")]])
    session, _, _ = make_session(xr, fail_on=3)
    session.start()
    assert session.wait(5.0)
    assert isinstance(session.error, RuntimeError)
    assert "GL exploded" in session.status
    names = xr.names()
    # the image being rendered is still released before the teardown
    last_acquire = len(names) - 1 - names[::-1].index("acquire")
    assert "release" in names[last_acquire:]
    assert names[-2:] == ["renderer_release", "destroy_session"]
    session.stop()


def test_start_raises_headset_unavailable_from_open() -> None:
    xr = FakeXr([], open_error=HeadsetUnavailable("no OpenXR runtime (fake)"))
    session, _, _ = make_session(xr)
    with pytest.raises(DeviceUnavailable, match="no OpenXR runtime"):
        session.start()
    assert not session.alive
    session.stop()  # nothing was opened: nothing to close
    assert xr.names() == ["open"]


def test_bad_reference_space_is_rejected() -> None:
    with pytest.raises(ValueError, match="reference_space"):
        HeadsetSession(FakeXr([]), lambda: None, lambda: None, reference_space="floor")


@pytest.mark.parametrize("pitch_deg", [-60.0, -10.0, 0.0, 25.0, 70.0])
@pytest.mark.parametrize("yaw_deg", [-170.0, -90.0, 0.0, 45.0, 135.0])
def test_head_yaw_ignores_pitch(yaw_deg: float, pitch_deg: float) -> None:
    from scipy.spatial.transform import Rotation

    q = (
        Rotation.from_euler("y", yaw_deg, degrees=True)
        * Rotation.from_euler("x", pitch_deg, degrees=True)
    ).as_quat()
    expected = (90.0 + yaw_deg + 180.0) % 360.0 - 180.0
    assert head_yaw_deg(tuple(q)) == pytest.approx(expected, abs=1e-9)


def test_xr_to_world_is_a_proper_rotation() -> None:
    m = np.array([xr_to_world(e) for e in np.eye(3)]).T
    assert np.allclose(m @ m.T, np.eye(3)) and np.linalg.det(m) == pytest.approx(1.0)
    assert xr_to_world((0.0, 1.0, 0.0)) == (0.0, 0.0, 1.0)  # OpenXR up is our up
    assert xr_to_world((0.0, 0.0, -1.0)) == (0.0, 1.0, 0.0)  # OpenXR forward is our +y


# ----------------------------------------------------------------------------------------------
# The real renderer drawing into "swapchain" textures of a fake runtime.


@pytest.mark.gl
def test_frame_loop_renders_the_fpv_into_the_swapchain_textures() -> None:
    from sim.course import load_course
    from sim.render import FpvRenderer, FrameInput, RenderSettings, create_offscreen_context

    course = load_course("course1")
    settings = RenderSettings(width=SIZE[0], height=SIZE[1])
    ctx = create_offscreen_context()
    textures = [[ctx.texture(SIZE, 4) for _ in range(2)] for _ in range(2)]
    ctx.__exit__(None, None, None)  # the frame thread makes it current

    class GlFakeXr(FakeXr):
        def make_current(self) -> None:
            super().make_current()
            ctx.__enter__()

        def destroy_session(self) -> None:
            super().destroy_session()
            ctx.__exit__(None, None, None)

    xr = GlFakeXr(
        [[state("READY")], [state("FOCUSED")], [], [state("STOPPING")], [state("EXITING")]]
    )
    xr.images = [[t.glo for t in eye] for eye in textures]
    rng = np.random.default_rng(3)
    pos = np.asarray(course.start_position) + rng.uniform(-2, 2, size=(15, 3)) + [6, 0, 0]
    pos[0] = course.start_position
    snapshot = FrameInput(pos, np.zeros(15, np.int8), 0, 0.0, np.zeros(316, bool))
    session = HeadsetSession(xr, lambda: snapshot, lambda: FpvRenderer(course, settings, ctx=ctx))
    session.start()
    assert session.wait(10.0)
    session.stop()
    assert session.error is None and session.frames_rendered == 3
    # the last frame used image index 0 of each swapchain (3 frames over 2 images)
    with ctx:
        got = [
            np.frombuffer(textures[eye][0].read(), np.uint8).reshape(SIZE[1], SIZE[0], 4)[
                ::-1, :, :3
            ]
            for eye in (0, 1)
        ]
    ref = FpvRenderer(course, settings)
    try:
        want = ref.render_stereo(
            snapshot,
            fovs=(FOV, FOV),
            poses=(EyePose.offset(-0.032), EyePose.offset(0.032)),
        )
    finally:
        ref.release()
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
    assert not np.array_equal(got[0], got[1])
    ctx.release()


def test_renderer_swap_happens_on_the_frame_thread_between_frames() -> None:
    xr = FakeXr([[state("READY")], [state("FOCUSED")]])
    session, first, _ = make_session(xr)
    session.start()
    wait_until(lambda: session.frames_rendered >= 2)
    second = FakeRenderer(xr)
    session.set_renderer_factory(lambda: second)
    wait_until(lambda: len(second.frames) >= 2)
    session.stop()
    names = xr.names()
    swap = names.index("renderer_release")  # the first renderer goes before the second starts
    assert names.count("renderer_release") == 2  # the swapped-out one and, at the end, the new one
    first_frames = len(first.frames)
    assert first_frames >= 2 and len(second.frames) >= 2
    # no frame was rendered half with one renderer and half with the other
    begins = [i for i, c in enumerate(xr.calls) if c[0] == "render_begin"]
    assert swap > begins[first_frames - 1] and swap < begins[first_frames]


def test_a_snapshot_the_renderer_rejects_keeps_the_previous_scene(
    caplog: pytest.LogCaptureFixture,
) -> None:
    xr = FakeXr(
        [[state("READY")], [state("FOCUSED")], [], [], [state("STOPPING")], [state("EXITING")]]
    )

    class Picky(FakeRenderer):
        def begin_frame(self, frame: Any) -> None:
            if frame is not None and frame[1] % 2 == 0:
                raise ValueError("collected must have shape (316,) for course 'course1'")
            super().begin_frame(frame)

    renderer = Picky(xr)
    counter = [0]

    def frames() -> Any:
        counter[0] += 1
        return ("snapshot", counter[0])

    session = HeadsetSession(xr, frames, lambda: renderer)
    session.start()
    assert session.wait(5.0)
    session.stop()
    assert session.error is None and session.frames_rendered == 4
    assert session.snapshot_errors == 2
    assert renderer.frames == [("snapshot", 1), None, ("snapshot", 3), None]
    assert caplog.text.count("snapshot not shown") == 1
