"""The headset over OpenXR (pyopenxr): one session for the stereo FPV display and for tracking.

docs/design.md section 10: head yaw comes from the VIEW space located in the STAGE (or LOCAL) space,
the two controllers' grip poses from an action set bound to
``/interaction_profiles/oculus/touch_controller``; the display uses one swapchain per eye with the
OpenGL binding. Without a runtime, :class:`HeadsetUnavailable` says so and the console falls back
to the desktop mirror (``widgets.fpv_mirror``) and simulated inputs.

Layers
------
``XrAdapter``        the OpenXR calls the session needs, in plain Python types (a protocol), so
                     tests drive the session with a fake. ``PyOpenXrAdapter`` implements it on
                     pyopenxr (``import xr``) with a hidden GLFW window as the OpenGL context.
``HeadsetSession``   the frame loop in its own thread (a :class:`~devices.common.sources.ReaderThread`
                     that winds the session down before it ends) and the session state machine:
                     READY -> ``xrBeginSession``; STOPPING -> ``xrEndSession``; EXITING,
                     LOSS_PENDING or an instance-loss event -> teardown. Each frame: wait, begin,
                     publish head and controller poses, locate the eyes, render both eyes into the
                     acquired swapchain images (acquire, wait, render, release per eye), end the
                     frame with a projection layer in VIEW space (the FPV is head-locked: the head
                     yaw steers the swarm, it does not turn the picture).
Frame timing    each frame's predicted display time is converted to the console's clock (the
                     clock of the input samples) through the runtime's time conversion
                     (``XR_KHR_convert_timespec_time`` on Linux,
                     ``XR_KHR_win32_convert_performance_counter_time`` on Windows; without one it
                     is estimated as one period after xrWaitFrame returned). The frame source is
                     a :class:`sim.frames.DisplayFeed` (or a plain callable): it gets the display
                     time to draw the swarm at, and after xrEndFrame the frame's
                     :class:`sim.frames.FrameTimes` (waited, begun, ended, each eye's render
                     time), which a run's feed writes to the run's frame log.
                     ``session.meter`` holds the live frame rate and the missed display periods;
                     the head source's nominal rate is the display's, so the device bar shows the
                     headset amber below it or with missed frames (``head.problem()``).
``session.head``, ``session.controllers``
                     :class:`~devices.common.sources.Latest` holders: ``latest()`` returns the newest
                     :class:`~devices.common.base.HeadSample` / :class:`~devices.common.base.ControllerSample`;
                     a controller that loses tracking keeps its last position with
                     ``*_valid = False``.
``open_headset(course, frames, settings)``  the production wiring with the FPV renderer;
                     ``session.set_course(course)`` shows another course from the next frame.
``runtime_status()`` one human line about the OpenXR runtime (for ``swarm-study devices``).

Frames: positions convert from OpenXR's y-up frame to the project's z-up frame as ``(x, -z, y)``.
Head yaw is measured in that z-up frame, counter-clockwise seen from above, so looking along the
tracking space's initial forward direction (OpenXR -z, our +y) is 90 degrees; only deviations from
the calibrated neutral matter to the mapping.

Threads: ``open()``/``start()``/``stop()`` are called from the owner (GUI) thread, which also owns
the GLFW window; everything else runs in the frame-loop thread. ``stop()`` always tears down.
"""

from __future__ import annotations

import ctypes
import logging
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Collection, Mapping, MutableMapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from devices.common.base import ControllerSample, DeviceError, DeviceUnavailable, HeadSample
from devices.common.drops import Drops, all_finite, quaternion_problem
from devices.common.sources import Latest, ReaderThread
from sim.camera import EyeFov, EyePose
from sim.framelog import MISSED_FRAMES_LIMIT
from sim.frames import DisplayFeed, FrameRateMeter, FrameTimes, as_display_feed

if TYPE_CHECKING:
    from sim.course import Course
    from sim.render import RenderSettings

log = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # x, y, z, w

SESSION_STATES = (
    "UNKNOWN",
    "IDLE",
    "READY",
    "SYNCHRONIZED",
    "VISIBLE",
    "FOCUSED",
    "STOPPING",
    "LOSS_PENDING",
    "EXITING",
)
_RUNNING_STATES = ("READY", "SYNCHRONIZED", "VISIBLE", "FOCUSED")
TOUCH_PROFILE = "/interaction_profiles/oculus/touch_controller"
# The grip pose is also suggested for these, so that controllers a runtime presents under another
# profile (Index controllers through SteamVR, Monado's simulated ones) are tracked too; the study's
# Quest controllers are Touch controllers under Quest Link, WiVRn and ALVR.
CONTROLLER_PROFILES = (
    TOUCH_PROFILE,
    "/interaction_profiles/valve/index_controller",
    "/interaction_profiles/khr/simple_controller",
)


class HeadsetUnavailable(DeviceUnavailable):
    """No OpenXR runtime, no headset, or the runtime lacks what the study needs."""


# ----------------------------------------------------------------------------------------------
# Plain data exchanged with an adapter


@dataclass(frozen=True)
class Pose:
    """A pose in an OpenXR space (y up): position (m) and orientation quaternion (x, y, z, w)."""

    position: Vec3
    orientation: Quat = (0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class EyeView:
    """One located view, relative to the head (VIEW space), and its field of view."""

    pose: EyePose
    fov: EyeFov


@dataclass(frozen=True)
class FrameTiming:
    display_time: int  # predicted display time (ns, the runtime's clock)
    period_ns: int
    should_render: bool


@dataclass(frozen=True)
class XrEvent:
    """``kind``: ``session_state`` (with ``state``), ``instance_loss_pending`` or ``other``."""

    kind: str
    state: str = ""


@dataclass(frozen=True)
class RuntimeInfo:
    runtime: str  # "<name> <version>"
    system: str  # the headset's name
    eye_sizes: tuple[tuple[int, int], ...]  # recommended swapchain size per eye


class XrAdapter(Protocol):
    """The OpenXR operations of a headset session (see the module docstring for threads).

    Call order: ``open`` (owner thread), then in the frame thread ``make_current``,
    ``create_session`` and the per-frame calls, ``destroy_session``; finally ``close`` (owner).
    """

    def open(self, app_name: str) -> RuntimeInfo:
        """Instance, system, graphics requirements, GL context. Raises HeadsetUnavailable."""
        ...

    def make_current(self) -> None:
        """Make the session's OpenGL context current in the calling thread."""
        ...

    def create_session(self, reference_space: str) -> list[tuple[int, int]]:
        """Session, spaces, controller actions and one swapchain per eye; returns their sizes."""
        ...

    def swapchain_images(self, eye: int) -> list[int]:
        """The GL texture names of an eye's swapchain images."""
        ...

    def poll_events(self) -> list[XrEvent]: ...

    def begin_session(self) -> None: ...

    def end_session(self) -> None: ...

    def request_exit(self) -> None: ...

    def wait_frame(self) -> FrameTiming: ...

    def begin_frame(self) -> None: ...

    def locate_views(self, display_time: int) -> list[EyeView] | None:
        """Eye poses in VIEW space and their fields of view; None while tracking is invalid."""
        ...

    def locate_head(self, display_time: int) -> Pose | None:
        """The VIEW space located in the reference space; None while invalid."""
        ...

    def locate_controllers(self, display_time: int) -> tuple[Pose | None, Pose | None]:
        """Sync the actions and locate both grip poses (left, right); None where invalid."""
        ...

    def acquire_image(self, eye: int) -> int: ...

    def wait_image(self, eye: int) -> None: ...

    def release_image(self, eye: int) -> None: ...

    def end_frame(self, display_time: int, views: Sequence[EyeView] | None) -> None:
        """End the frame: a projection layer of the views, or no layer when ``views`` is None."""
        ...

    def now_ns(self) -> int | None:
        """The runtime's clock now (XrTime, ns), or None when it offers no conversion from the
        system's clock (frame thread, after ``create_session``)."""
        ...

    def destroy_session(self) -> None:
        """Destroy swapchains, spaces, actions and the session (frame thread). Idempotent."""
        ...

    def close(self) -> None:
        """Destroy the instance and the GL context (owner thread). Idempotent."""
        ...


class EyeRenderer(Protocol):
    """What the frame loop renders with (``sim.render.FpvRenderer`` implements it)."""

    def begin_frame(self, frame: Any) -> None: ...

    def render_to_texture(
        self, texture: int, size: tuple[int, int], fov: EyeFov, eye: EyePose
    ) -> None: ...

    def release(self) -> None: ...


# ----------------------------------------------------------------------------------------------
# Frame conversions


def xr_to_world(p: Sequence[float]) -> Vec3:
    """OpenXR (x right, y up, z back) to the project's z-up frame: (x, -z, y)."""
    return (float(p[0]), -float(p[2]), float(p[1]))


def head_yaw_deg(orientation: Quat) -> float:
    """Yaw of a head orientation in the z-up frame, counter-clockwise from +x, in [-180, 180)."""
    x, y, z, w = orientation
    # forward = R @ (0, 0, -1) in OpenXR coordinates
    fx = -(2 * (x * z + y * w))
    fz = -(1 - 2 * (x * x + y * y))
    yaw = math.degrees(math.atan2(-fz, fx))  # z-up: (fx, -fz, fy)
    return (yaw + 180.0) % 360.0 - 180.0


# ----------------------------------------------------------------------------------------------


class HeadSource(Latest[HeadSample]):
    """The head poses, one per frame: their nominal rate is the display's, and
    :meth:`problem` says when the display has been missing frames (the device bar)."""

    def __init__(self, name: str, meter: FrameRateMeter) -> None:
        super().__init__(name)
        self._meter = meter

    @property
    def nominal_hz(self) -> float | None:
        hz = self._meter.snapshot().display_hz
        return hz if math.isfinite(hz) else None

    def problem(self) -> str:
        """ "" while the display shows every frame; else what it misses (the last 2 s)."""
        live = self._meter.snapshot()
        if live.missed_share_recent > MISSED_FRAMES_LIMIT:
            return (
                f"{live.missed_recent} missed frames in the last {self._meter.window_s:g} s "
                f"({live.rate_hz:.0f} of {live.display_hz:.0f} Hz)"
            )
        return ""


class HeadsetSession(ReaderThread):
    """One OpenXR session: the frame-loop thread, the state machine and the tracking sources.

    ``frames`` is a :class:`sim.frames.DisplayFeed` (``frame_at(display_t)`` for the
    :class:`sim.render.FrameInput` to draw, ``frame_shown(times)`` after the frame) or a plain
    callable returning the newest snapshot (or None); it is called once per displayed frame from
    the frame thread. ``renderer_factory`` is called in the frame thread once the session's GL
    context is current. ``clock`` is the console's clock (the input samples' clock), on which
    the frame times are given.

    Unlike a plain reader, the frame loop does not end as soon as a stop is asked for: it asks the
    runtime to end the session and keeps submitting frames until the runtime says EXITING (or
    ``exit_timeout_s`` passes), because a session torn down mid-frame can hang the runtime.
    """

    ends_on_stop = False

    def __init__(
        self,
        adapter: XrAdapter,
        frames: Callable[[], Any] | DisplayFeed,
        renderer_factory: Callable[[], EyeRenderer],
        *,
        reference_space: str = "stage",
        app_name: str = "swarm-study",
        exit_timeout_s: float = 3.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if reference_space not in ("stage", "local"):
            raise ValueError(f"reference_space must be 'stage' or 'local', got {reference_space!r}")
        super().__init__("openxr-frame-loop", join_timeout_s=5.0)
        self._adapter = adapter
        self._feed = as_display_feed(frames)
        self._renderer_factory = renderer_factory
        self._reference_space = reference_space
        self._app_name = app_name
        self._exit_timeout_s = exit_timeout_s
        self._clock = clock
        self.meter = FrameRateMeter()
        self.head: HeadSource = HeadSource("headset-head", self.meter)
        self.controllers: Latest[ControllerSample] = Latest("headset-controllers")
        self.info: RuntimeInfo | None = None
        self.state = "UNKNOWN"
        self.states_seen: list[str] = []
        self.session_running = False
        self.lost = False
        self.frames_rendered = 0
        self.frames_submitted = 0
        self._exit_loop = False
        self._exit_requested_at: float | None = None
        self._renderer: EyeRenderer | None = None
        self._sizes: list[tuple[int, int]] = []
        self._images: list[list[int]] = []
        self._opened = False
        self._closed = False
        self._left: Vec3 = (0.0, 0.0, 0.0)
        self._right: Vec3 = (0.0, 0.0, 0.0)
        self._pending_factory: Callable[[], EyeRenderer] | None = None
        self.snapshot_errors = 0
        self.drops = Drops("headset", clock=clock)  # poses with a non-finite or zero value
        self.display_clock = ""  # "runtime" or "estimated" (FrameTimes.display_clock)

    # -- owner thread --------------------------------------------------------------------------
    def open(self) -> RuntimeInfo:
        """Create the instance and find the headset. Raises :class:`HeadsetUnavailable`."""
        if not self._opened:
            self.info = self._adapter.open(self._app_name)
            self._opened = True
            log.info("OpenXR %s, headset %s", self.info.runtime, self.info.system)
        assert self.info is not None
        return self.info

    def start(self) -> None:
        """Open (if needed) and start the frame loop thread; a session runs once (its adapter
        is closed by :meth:`stop`), so a second start raises."""
        if self.started:
            raise RuntimeError("the headset session has already been started")
        self.open()
        super().start()

    def stop(self, timeout_s: float | None = None) -> bool:
        """Ask the runtime to end the session, wait for the loop (5 s by default), then close.
        Idempotent; False (and nothing closed) when the loop did not end in time."""
        if not super().stop(timeout_s):
            return False
        if self._opened and not self._closed:
            self._closed = True
            self._adapter.close()
        return True

    def set_renderer_factory(self, factory: Callable[[], EyeRenderer]) -> None:
        """Swap the renderer (another course): the frame thread releases the current one and
        calls ``factory`` before its next frame. Safe to call from any thread."""
        self._pending_factory = factory

    def set_course(self, course: Course, settings: RenderSettings | None = None) -> None:
        """Show ``course`` from the next frame on (an FPV renderer for it replaces the current)."""
        from sim.render import FpvRenderer

        self.set_renderer_factory(lambda: FpvRenderer.attach_current(course, settings))

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait for the frame loop to end by itself; True when it has."""
        return self.join(timeout_s)

    @property
    def status(self) -> str:
        """One line for the console's status bar."""
        if self.error is not None:
            return f"headset error: {self.error}"
        if self.lost:
            return "headset lost (runtime session loss)"
        if self.info is None:
            return "headset not opened"
        return f"{self.info.system}: {self.state.lower()}"

    # -- frame thread --------------------------------------------------------------------------
    def setup(self) -> None:
        adapter = self._adapter
        adapter.make_current()
        self._sizes = adapter.create_session(self._reference_space)
        self._images = [adapter.swapchain_images(eye) for eye in range(len(self._sizes))]
        self._renderer = self._renderer_factory()

    def run_once(self) -> bool:
        """One turn of the frame loop: events, the stop handshake, a renderer swap, a frame."""
        adapter = self._adapter
        for event in adapter.poll_events():
            self._handle(event)
        if self._exit_loop:
            return False
        if self.stopping:
            if self._exit_requested_at is None:
                if not self.session_running:
                    return False  # never began: nothing to end
                adapter.request_exit()  # the runtime answers STOPPING, then EXITING
                self._exit_requested_at = self._clock()
            elif self._clock() - self._exit_requested_at > self._exit_timeout_s:
                log.warning("the runtime did not end the session; tearing down")
                return False
        factory, self._pending_factory = self._pending_factory, None
        if factory is not None:
            old, self._renderer = self._renderer, None
            if old is not None:
                old.release()
            self._renderer = factory()
        if self.session_running and self._renderer is not None:
            self._frame(self._renderer, self._sizes, self._images)
        else:
            self.sleep(0.05)  # xrWaitFrame is not called: throttle the polling
        return True

    def teardown(self) -> None:
        self.session_running = False
        renderer, self._renderer = self._renderer, None
        if renderer is not None:
            try:
                renderer.release()
            except Exception:
                log.exception("releasing the headset renderer failed")
        try:
            self._adapter.destroy_session()
        except Exception:
            log.exception("destroying the OpenXR session failed")

    def _handle(self, event: XrEvent) -> None:
        if event.kind == "instance_loss_pending":
            log.warning("OpenXR instance loss pending: the runtime is going away")
            self.lost = True
            self._exit_loop = True
            return
        if event.kind != "session_state":
            return
        state = event.state if event.state in SESSION_STATES else "UNKNOWN"
        self.state = state
        self.states_seen.append(state)
        log.info("OpenXR session state %s", state)
        if state == "READY":
            self._adapter.begin_session()
            self.session_running = True
        elif state == "STOPPING":
            self.session_running = False
            self._adapter.end_session()
        elif state == "LOSS_PENDING":
            self.lost = True
            self._exit_loop = True
        elif state == "EXITING":
            self._exit_loop = True

    def _display_t(self, timing: FrameTiming, waited: float) -> tuple[float, str]:
        """The predicted display time on the console's clock, and how it was found."""
        before = self._clock()
        xr_now = self._adapter.now_ns()
        if xr_now is None:
            return waited + timing.period_ns * 1e-9, "estimated"
        offset = (before + self._clock()) / 2 - xr_now * 1e-9
        return timing.display_time * 1e-9 + offset, "runtime"

    def _frame(
        self, renderer: EyeRenderer, sizes: list[tuple[int, int]], images: list[list[int]]
    ) -> None:
        adapter = self._adapter
        clock = self._clock
        timing = adapter.wait_frame()
        waited = clock()
        display_t, how = self._display_t(timing, waited)
        self.display_clock = how
        adapter.begin_frame()
        begun = clock()
        self._publish_tracking(timing.display_time)
        views: list[EyeView] | None = None
        render_ms = [math.nan, math.nan]
        if timing.should_render:
            views = adapter.locate_views(timing.display_time)
            if views is not None:
                try:
                    renderer.begin_frame(self._feed.frame_at(display_t))
                except ValueError as exc:
                    # a snapshot of another course while the renderer is being swapped: keep
                    # showing the previous scene rather than blanking the participant's view
                    self.snapshot_errors += 1
                    if self.snapshot_errors == 1:
                        log.warning("headset: snapshot not shown (%s)", exc)
                    renderer.begin_frame(None)
                for eye, view in enumerate(views):
                    index = adapter.acquire_image(eye)
                    adapter.wait_image(eye)
                    try:
                        start = clock()
                        renderer.render_to_texture(
                            images[eye][index], sizes[eye], view.fov, view.pose
                        )
                        if eye < 2:
                            render_ms[eye] = (clock() - start) * 1e3
                    finally:
                        adapter.release_image(eye)
                self.frames_rendered += 1
        adapter.end_frame(timing.display_time, views)
        ended = clock()
        self.frames_submitted += 1
        times = FrameTimes(
            source="headset",
            display_t=display_t,
            period_s=timing.period_ns * 1e-9,
            wait_t=waited,
            begin_t=begun,
            end_t=ended,
            render_ms=(render_ms[0], render_ms[1]),
            should_render=timing.should_render,
            rendered=views is not None,
            display_time_ns=timing.display_time,
            display_clock=how,
        )
        self.meter.add(times)
        self._feed.frame_shown(times)

    def _usable(self, pose: Pose | None, what: str) -> Pose | None:
        """``pose`` when its position is finite and its orientation a unit quaternion; else
        None, counted as a dropped sample."""
        if pose is None:
            return None
        if not all_finite(pose.position):
            self.drops.drop(f"{what} position is not finite: {pose.position}")
            return None
        problem = quaternion_problem(pose.orientation)
        if problem is not None:
            self.drops.drop(f"{what} orientation: {problem}")
            return None
        return pose

    def _publish_tracking(self, display_time: int) -> None:
        now = self._clock()
        head = self._usable(self._adapter.locate_head(display_time), "head")
        if head is not None:
            self.head.put(
                HeadSample(
                    t=now,
                    yaw_deg=head_yaw_deg(head.orientation),
                    position=xr_to_world(head.position),
                )
            )
        if self.state != "FOCUSED":
            return  # actions only sync while the session has input focus
        located = self._adapter.locate_controllers(display_time)
        left = self._usable(located[0], "left controller")
        right = self._usable(located[1], "right controller")
        if left is not None:
            self._left = xr_to_world(left.position)
        if right is not None:
            self._right = xr_to_world(right.position)
        self.controllers.put(
            ControllerSample(
                t=now,
                left=self._left,
                right=self._right,
                left_valid=left is not None,
                right_valid=right is not None,
            )
        )


# ----------------------------------------------------------------------------------------------
# pyopenxr


def _import_xr() -> Any:
    os.environ.setdefault("XR_LOADER_DEBUG", "none")  # the loader's stderr chatter; we raise
    try:
        import xr
    except ImportError as exc:
        raise HeadsetUnavailable(f"pyopenxr is not installed ({exc})") from exc
    return xr


def instance_extensions() -> tuple[str, ...]:
    """The instance extensions the active runtime offers (the pre-session check lists them);
    empty without pyopenxr. Goes through :func:`_import_xr`, so the loader's stderr chatter is
    silenced before the loader first initialises its logging (it keeps that setting)."""
    try:
        xr = _import_xr()
    except HeadsetUnavailable:
        return ()
    props = xr.enumerate_instance_extension_properties()
    return tuple(sorted(p.extension_name.decode(errors="replace") for p in props))


def _instance_create_info(xr: Any, extensions: list[str], app_name: str) -> Any:
    return xr.InstanceCreateInfo(
        application_info=xr.ApplicationInfo(
            application_name=app_name,
            application_version=1,
            engine_name="swarm-study",
            engine_version=1,
            api_version=xr.Version(1, 0, xr.XR_VERSION_PATCH),
        ),
        enabled_extension_names=extensions,
    )


def runtime_hint(platform: str | None = None) -> str:
    """What to start so that a headset appears, for the lab's platforms: Meta Quest Link on
    Windows; WiVRn, or ALVR with SteamVR (Monado for a desk test) on Linux."""
    platform = sys.platform if platform is None else platform
    if platform == "win32":
        return (
            "start Meta Quest Link (or SteamVR) and set it as the active OpenXR runtime "
            "(Quest Link: Settings > General > OpenXR Runtime)"
        )
    return (
        "start WiVRn (the Quest over Wi-Fi), or ALVR with SteamVR, or Monado, and make it the "
        "active OpenXR runtime (~/.config/openxr/1/active_runtime.json, or XR_RUNTIME_JSON)"
    )


def _no_runtime_message(step: str, exc: BaseException) -> str:
    return f"no OpenXR runtime ({step}: {exc}); {runtime_hint()}, or use the desktop mirror"


RUNTIME_STATUS_TIMEOUT_S = 5.0
DESTROY_INSTANCE_TIMEOUT_S = 3.0


def runtime_status(
    timeout_s: float = RUNTIME_STATUS_TIMEOUT_S,
    *,
    probe: Callable[[Callable[[str], None]], None] | None = None,
) -> str:
    """A short line about the OpenXR runtime and headset, e.g. ``runtime: Oculus 1.0.34;
    headset: Meta Quest 3S`` or ``no OpenXR runtime (xrCreateInstance: ...)``.

    Bounded in time: the probe runs in a daemon thread and this returns after ``timeout_s`` at
    the latest, because a runtime can hang in any call (SteamVR on Linux in xrDestroyInstance;
    a half-started runtime in xrCreateInstance), and ``swarm-study devices`` and the console's
    start-up must not hang with it. The probe reports its line as soon as it has it, before it
    destroys the instance; that teardown is then awaited within the same limit (so the caller
    does not create its instance while the probe's is being destroyed), and a hang there costs
    the rest of the limit, not the answer. ``probe`` (for tests) takes the ``report`` callback;
    the default is the pyopenxr probe.
    """
    lock = threading.Lock()
    answer: list[str] = []
    answered = threading.Event()

    def report(line: str) -> None:
        with lock:
            if not answer:
                answer.append(line)
                answered.set()

    def work() -> None:
        try:
            (probe or _probe_runtime)(report)
        except Exception as exc:
            log.warning("the OpenXR runtime probe failed", exc_info=True)
            report(f"OpenXR runtime probe failed ({type(exc).__name__}: {exc})")
        report("OpenXR runtime probe ended without an answer")

    deadline = time.monotonic() + timeout_s
    worker = threading.Thread(target=work, name="openxr-runtime-probe", daemon=True)
    worker.start()
    if not answered.wait(timeout_s):
        log.warning("the OpenXR runtime did not answer within %g s", timeout_s)
        return (
            f"OpenXR runtime not answering (no reply within {timeout_s:g} s); restart it: "
            f"{runtime_hint()}"
        )
    # Let the probe destroy its instance before the caller creates one (the console opens the
    # headset right after), unless that is what hangs.
    worker.join(max(0.0, deadline - time.monotonic()))
    if worker.is_alive():
        log.warning("the OpenXR runtime probe is still tearing down (xrDestroyInstance?)")
    return answer[0]


def _probe_runtime(report: Callable[[str], None]) -> None:
    """runtime_status's probe (in its worker thread): instance, properties, system."""
    try:
        xr = _import_xr()
    except HeadsetUnavailable as exc:
        report(str(exc))
        return
    try:
        instance = xr.create_instance(_instance_create_info(xr, [], "swarm-study"))
    except xr.XrException as exc:
        report(f"no OpenXR runtime (xrCreateInstance: {exc}); {runtime_hint()}")
        return
    try:
        props = xr.get_instance_properties(instance)
        runtime = f"{props.runtime_name.decode(errors='replace')} {props.runtime_version}"
        try:
            system = xr.get_system(
                instance, xr.SystemGetInfo(form_factor=xr.FormFactor.HEAD_MOUNTED_DISPLAY)
            )
            sysprops = xr.get_system_properties(instance, system)
            headset = f"headset: {sysprops.system_name.decode(errors='replace')}"
        except xr.FormFactorUnavailableError:
            headset = "no headset connected"
        except xr.XrException as exc:
            headset = f"headset: unknown (xrGetSystem: {exc})"
        report(f"runtime: {runtime}; {headset}")
    except xr.XrException as exc:
        report(f"OpenXR runtime present but failing ({exc})")
    finally:
        try:
            xr.destroy_instance(instance)
        except xr.XrException:
            log.warning("xrDestroyInstance failed", exc_info=True)


def call_bounded(fn: Callable[[], None], timeout_s: float, what: str) -> bool:
    """Run ``fn`` in a daemon thread and wait at most ``timeout_s``; True when it returned.

    For teardown calls that a runtime may never return from (SteamVR on Linux can hang in
    xrDestroyInstance): the caller goes on and the stuck thread is left to the process's exit.
    An exception from ``fn`` is logged, not raised: teardown goes on either way.
    """
    finished = threading.Event()

    def work() -> None:
        try:
            fn()
        except Exception:
            log.exception("%s failed", what)
        finally:
            finished.set()

    threading.Thread(target=work, name=f"openxr-{what}", daemon=True).start()
    if finished.wait(timeout_s):
        return True
    log.warning("%s did not return within %g s; leaving it behind", what, timeout_s)
    return False


# ----------------------------------------------------------------------------------------------
# The OpenGL binding

KHR_OPENGL_ENABLE = "XR_KHR_opengl_enable"
MNDX_EGL_ENABLE = "XR_MNDX_egl_enable"
# The runtime's clock from the system's (the frame log's display times on the console's clock).
TIMESPEC_TIME = "XR_KHR_convert_timespec_time"  # Linux: CLOCK_MONOTONIC, time.monotonic's
WIN32_PERFORMANCE_COUNTER_TIME = "XR_KHR_win32_convert_performance_counter_time"


def time_extension(offered: Collection[str], platform: str | None = None) -> str | None:
    """The extension that converts the system's clock to the runtime's on this platform, when
    the runtime offers it."""
    platform = sys.platform if platform is None else platform
    name = WIN32_PERFORMANCE_COUNTER_TIME if platform == "win32" else TIMESPEC_TIME
    return name if name in set(offered) else None


GRAPHICS_ENV = "SWARM_STUDY_XR_GL"  # "egl" or "glx" overrides the choice (Linux)


def choose_graphics(
    extensions: Collection[str],
    *,
    platform: str | None = None,
    environ: Mapping[str, str] | None = None,
    prefer: str | None = None,
) -> str:
    """The OpenGL binding for this runtime: ``"wgl"`` (Windows), ``"egl"`` or ``"glx"``.

    On Linux EGL is taken whenever the runtime offers ``XR_MNDX_egl_enable`` (Monado, WiVRn):
    it needs no X server, so it works headless and on a Wayland desktop. Otherwise GLX through
    an X11 window (XWayland on a Wayland desktop); without ``DISPLAY`` that cannot work, which
    is said here rather than as NULL handles at xrCreateSession. ``prefer`` (or the
    ``SWARM_STUDY_XR_GL`` variable) forces ``"egl"`` or ``"glx"``.
    """
    platform = sys.platform if platform is None else platform
    environ = os.environ if environ is None else environ
    names = set(extensions)
    if KHR_OPENGL_ENABLE not in names:
        raise HeadsetUnavailable(
            f"the OpenXR runtime has no OpenGL support ({KHR_OPENGL_ENABLE} is not offered)"
        )
    if platform == "win32":
        return "wgl"
    prefer = (prefer or environ.get(GRAPHICS_ENV, "") or "auto").lower()
    if prefer not in ("auto", "egl", "glx"):
        raise HeadsetUnavailable(f"{GRAPHICS_ENV} must be 'egl' or 'glx', not {prefer!r}")
    has_egl = MNDX_EGL_ENABLE in names
    if prefer == "egl" and not has_egl:
        raise HeadsetUnavailable(
            f"EGL was asked for ({GRAPHICS_ENV}=egl) but the OpenXR runtime does not offer "
            f"{MNDX_EGL_ENABLE}"
        )
    if prefer == "egl" or (prefer == "auto" and has_egl):
        return "egl"
    if not environ.get("DISPLAY"):
        raise HeadsetUnavailable(
            "the OpenXR runtime takes only a GLX (X11) OpenGL context and no X display is set "
            "(DISPLAY); run the console in an X11 or XWayland session, or use a runtime with "
            f"{MNDX_EGL_ENABLE} (Monado, WiVRn)"
        )
    return "glx"


GL_SRGB8_ALPHA8 = 0x8C43
GL_RGBA8 = 0x8058


def _is_null(handle: Any) -> bool:
    """True for a NULL handle as PyOpenGL returns them: None, 0, or a NULL ctypes pointer."""
    if handle is None:
        return True
    if isinstance(handle, int):
        return handle == 0
    if isinstance(handle, ctypes.c_void_p):
        return not handle.value
    try:
        return not ctypes.cast(handle, ctypes.c_void_p).value
    except (TypeError, ctypes.ArgumentError):
        return not handle


def prefer_x11_glfw(
    environ: MutableMapping[str, str] | None = None,
    modules: Mapping[str, Any] | None = None,
    platform: str | None = None,
) -> bool:
    """Make pyGLFW load its X11 build on Linux (True when the variable was set or changed).

    pyGLFW picks its Wayland build when ``XDG_SESSION_TYPE`` is ``wayland``; that GLFW has no
    GLX, so glXGetCurrentContext() gives NULL and xrCreateSession gets NULL handles. The X11
    build runs on XWayland. Only effective before glfw's first import; the platform check after
    glfwInit catches a GLFW that was loaded earlier."""
    environ = os.environ if environ is None else environ
    modules = sys.modules if modules is None else modules
    platform = sys.platform if platform is None else platform
    if not platform.startswith("linux") or "glfw" in modules:
        return False
    if environ.get("PYGLFW_LIBRARY_VARIANT", "").lower() == "x11":
        return False
    if environ.get("PYGLFW_LIBRARY_VARIANT"):
        log.info(
            "PYGLFW_LIBRARY_VARIANT=%s replaced by x11 (GLX)", environ["PYGLFW_LIBRARY_VARIANT"]
        )
    environ["PYGLFW_LIBRARY_VARIANT"] = "x11"
    return True


class _GlfwContext:
    """A hidden GLFW window: the OpenGL context handed to the runtime (owner thread creates it;
    the frame thread makes it current). On Linux it is always an X11 window (GLX): the OpenXR
    Xlib binding needs GLX handles, which a Wayland GLFW does not have."""

    def __init__(self, major: int, minor: int) -> None:
        prefer_x11_glfw()
        import glfw

        # Any: glfw's stubs type the window as a non-optional pointer, but GLFW takes and
        # returns NULL (no current context, no window).
        self._glfw: Any = glfw
        linux = sys.platform.startswith("linux")
        if linux and glfw.get_version() >= (3, 4, 0):
            glfw.init_hint(glfw.PLATFORM, glfw.PLATFORM_X11)
        if not glfw.init():
            raise HeadsetUnavailable(
                "cannot initialise GLFW for the headset's OpenGL context"
                + (" (no X11 display: DISPLAY, XWayland)" if linux else "")
            )
        if linux and glfw.get_version() >= (3, 4, 0) and glfw.get_platform() != glfw.PLATFORM_X11:
            glfw.terminate()
            raise HeadsetUnavailable(
                "GLFW is not on X11 (a Wayland GLFW has no GLX context for the OpenXR binding); "
                "set PYGLFW_LIBRARY_VARIANT=x11 before starting the console"
            )
        glfw.window_hint(glfw.VISIBLE, glfw.FALSE)
        glfw.window_hint(glfw.DOUBLEBUFFER, glfw.FALSE)
        glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, major)
        glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, minor)
        glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
        self.window: Any = glfw.create_window(64, 64, "swarm-study headset", None, None)
        if not self.window:
            glfw.terminate()
            raise HeadsetUnavailable(
                f"cannot create an OpenGL {major}.{minor} context for the headset"
            )

    def make_current(self) -> None:
        self._glfw.make_context_current(self.window)

    def done_current(self) -> None:
        self._glfw.make_context_current(None)

    def binding(self, xr: Any) -> Any:
        """The platform's XrGraphicsBindingOpenGL*KHR for the current context; raises
        :class:`HeadsetUnavailable` rather than hand the runtime a NULL handle."""
        if sys.platform == "win32":
            from OpenGL import WGL

            h_dc, h_glrc = WGL.wglGetCurrentDC(), WGL.wglGetCurrentContext()
            if _is_null(h_dc) or _is_null(h_glrc):
                raise HeadsetUnavailable("no current WGL context for the OpenXR binding")
            return xr.GraphicsBindingOpenGLWin32KHR(h_dc=h_dc, h_glrc=h_glrc)
        from OpenGL import GLX

        display = GLX.glXGetCurrentDisplay()
        drawable = GLX.glXGetCurrentDrawable()
        context = GLX.glXGetCurrentContext()
        missing = [
            name
            for name, h in (("display", display), ("drawable", drawable), ("context", context))
            if _is_null(h)
        ]
        if missing:
            raise HeadsetUnavailable(
                f"no current GLX {', '.join(missing)} for the OpenXR binding (a Wayland GLFW or "
                "no X server); run under X11/XWayland or use a runtime with XR_MNDX_egl_enable"
            )
        return xr.GraphicsBindingOpenGLXlibKHR(
            x_display=display, glx_drawable=drawable, glx_context=context
        )

    def destroy(self) -> None:
        if self.window:
            self._glfw.destroy_window(self.window)
            self.window = None
            self._glfw.terminate()


EGL_PLATFORM_SURFACELESS_MESA = 0x31DD


class _EglContext:
    """An EGL OpenGL context on a 1x1 pbuffer, for runtimes with ``XR_MNDX_egl_enable``.

    No window and no X server: the display is the desktop's (X11 or Wayland) when one is set,
    else Mesa's surfaceless platform, so the same code runs on a Wayland desktop and headless.
    The owner thread creates it; the frame thread makes it current.
    """

    def __init__(self, major: int, minor: int) -> None:
        from OpenGL import EGL
        from OpenGL.error import Error as GlError

        self._egl: Any = EGL
        self.display: Any = None
        self.surface: Any = None
        self.context: Any = None
        try:
            self.display = self._open_display(EGL)
            attrs = [
                EGL.EGL_RED_SIZE, 8, EGL.EGL_GREEN_SIZE, 8, EGL.EGL_BLUE_SIZE, 8,
                EGL.EGL_ALPHA_SIZE, 8, EGL.EGL_DEPTH_SIZE, 24,
                EGL.EGL_RENDERABLE_TYPE, EGL.EGL_OPENGL_BIT,
                EGL.EGL_SURFACE_TYPE, EGL.EGL_PBUFFER_BIT,
                EGL.EGL_NONE,
            ]  # fmt: skip
            configs = (EGL.EGLConfig * 1)()
            count = EGL.EGLint()
            if not EGL.eglChooseConfig(self.display, attrs, configs, 1, count) or not count.value:
                raise HeadsetUnavailable("EGL has no RGBA8 pbuffer config with OpenGL")
            self.config = configs[0]
            self.surface = EGL.eglCreatePbufferSurface(
                self.display, self.config, [EGL.EGL_WIDTH, 1, EGL.EGL_HEIGHT, 1, EGL.EGL_NONE]
            )
            if not EGL.eglBindAPI(EGL.EGL_OPENGL_API):
                raise HeadsetUnavailable("EGL cannot bind the desktop OpenGL API")
            self.context = EGL.eglCreateContext(
                self.display,
                self.config,
                EGL.EGL_NO_CONTEXT,
                [
                    EGL.EGL_CONTEXT_MAJOR_VERSION, major,
                    EGL.EGL_CONTEXT_MINOR_VERSION, minor,
                    EGL.EGL_CONTEXT_OPENGL_PROFILE_MASK, EGL.EGL_CONTEXT_OPENGL_CORE_PROFILE_BIT,
                    EGL.EGL_NONE,
                ],
            )  # fmt: skip
            if _is_null(self.context):
                raise HeadsetUnavailable(f"EGL cannot create an OpenGL {major}.{minor} context")
        except HeadsetUnavailable:
            self.destroy()
            raise
        except GlError as exc:  # PyOpenGL's EGLError, not a project error
            self.destroy()
            raise HeadsetUnavailable(f"cannot create the headset's EGL context ({exc})") from exc

    @staticmethod
    def _open_display(EGL: Any) -> Any:
        from OpenGL.error import Error as GlError

        tried = []
        if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
            display = EGL.eglGetDisplay(EGL.EGL_DEFAULT_DISPLAY)
            try:
                if not _is_null(display) and EGL.eglInitialize(display, None, None):
                    return display
            except GlError as exc:  # EGL_NOT_INITIALIZED and the like: try the next platform
                tried.append(f"default display: {exc}")
        from OpenGL.EGL.EXT.platform_base import eglGetPlatformDisplayEXT

        display = eglGetPlatformDisplayEXT(
            EGL_PLATFORM_SURFACELESS_MESA, EGL.EGL_DEFAULT_DISPLAY, None
        )
        try:
            if not _is_null(display) and EGL.eglInitialize(display, None, None):
                return display
        except GlError as exc:
            tried.append(f"surfaceless: {exc}")
        raise HeadsetUnavailable("cannot open an EGL display (" + "; ".join(tried) + ")")

    def make_current(self) -> None:
        EGL = self._egl
        if not EGL.eglMakeCurrent(self.display, self.surface, self.surface, self.context):
            raise DeviceError("eglMakeCurrent failed for the headset's context")

    def done_current(self) -> None:
        EGL = self._egl
        EGL.eglMakeCurrent(self.display, EGL.EGL_NO_SURFACE, EGL.EGL_NO_SURFACE, EGL.EGL_NO_CONTEXT)

    def binding(self, xr: Any) -> Any:
        """XrGraphicsBindingEGLMNDX for this context (XR_MNDX_egl_enable)."""
        EGL = self._egl
        return xr.GraphicsBindingEGLMNDX(
            get_proc_address=ctypes.cast(
                EGL.eglGetProcAddress.load(), xr.PFN_xrEglGetProcAddressMNDX
            ),
            display=self.display,  # PyOpenGL's handle types are pyopenxr's too
            config=self.config,
            context=self.context,
        )

    def destroy(self) -> None:
        EGL = self._egl
        if self.display is None:
            return
        try:
            if self.context is not None and not _is_null(self.context):
                EGL.eglDestroyContext(self.display, self.context)
            if self.surface is not None and not _is_null(self.surface):
                EGL.eglDestroySurface(self.display, self.surface)
            EGL.eglTerminate(self.display)
        except Exception:
            log.warning("releasing the headset's EGL context failed", exc_info=True)
        self.display = self.surface = self.context = None


class PyOpenXrAdapter:
    """:class:`XrAdapter` on pyopenxr with the OpenGL binding (``XR_KHR_opengl_enable``).

    The context is a hidden GLFW window (WGL on Windows, GLX on Linux) or, when the runtime
    offers ``XR_MNDX_egl_enable``, an EGL pbuffer context (see :func:`choose_graphics`;
    ``graphics`` forces ``"egl"`` or ``"glx"``). Two runtime quirks are handled here: GL errors
    a runtime leaves in the application's context during xrEndFrame (SteamVR on Linux) are
    cleared after each frame so the renderer does not take them for its own, and
    xrDestroyInstance runs with a time limit (SteamVR on Linux can hang in it).
    """

    def __init__(
        self,
        graphics: str | None = None,
        *,
        destroy_timeout_s: float = DESTROY_INSTANCE_TIMEOUT_S,
    ) -> None:
        self._xr: Any = None
        self._prefer = graphics
        self.graphics = ""  # "wgl", "glx" or "egl" once open
        self.destroy_timeout_s = destroy_timeout_s
        self.instance: Any = None
        self.system: Any = None
        self._gl: _GlfwContext | _EglContext | None = None
        self.session: Any = None
        self._spaces: list[Any] = []
        self._base_space: Any = None
        self._view_space: Any = None
        self._action_set: Any = None
        self._hand_spaces: list[Any] = []
        self._swapchains: list[Any] = []
        self._sizes: list[tuple[int, int]] = []
        self._images: list[Any] = []  # keep the enumerated image arrays alive
        self._binding: Any = None
        self._gl_get_error: Callable[[], int] | None = None
        self.gl_errors_cleared = 0  # GL errors found (and cleared) after xrEndFrame
        self.time_extension: str | None = None  # the clock conversion enabled, if any
        self._now: Callable[[], int] | None = None

    def open(self, app_name: str) -> RuntimeInfo:
        xr = self._xr = _import_xr()
        try:
            offered = [
                e.extension_name.decode(errors="replace")
                for e in xr.enumerate_instance_extension_properties()
            ]
        except xr.XrException as exc:
            raise HeadsetUnavailable(
                _no_runtime_message("xrEnumerateInstanceExtensionProperties", exc)
            ) from exc
        self.graphics = choose_graphics(offered, prefer=self._prefer)
        extensions = [KHR_OPENGL_ENABLE] + ([MNDX_EGL_ENABLE] if self.graphics == "egl" else [])
        self.time_extension = time_extension(offered)
        if self.time_extension is not None:
            extensions.append(self.time_extension)
        else:
            log.warning(
                "the OpenXR runtime converts no system time to its own: frame display times "
                "are estimated (one period after xrWaitFrame returns)"
            )
        try:
            self.instance = xr.create_instance(_instance_create_info(xr, extensions, app_name))
        except xr.XrException as exc:
            raise HeadsetUnavailable(_no_runtime_message("xrCreateInstance", exc)) from exc
        try:
            props = xr.get_instance_properties(self.instance)
            runtime = f"{props.runtime_name.decode(errors='replace')} {props.runtime_version}"
            try:
                self.system = xr.get_system(
                    self.instance,
                    xr.SystemGetInfo(form_factor=xr.FormFactor.HEAD_MOUNTED_DISPLAY),
                )
            except xr.XrException as exc:
                raise HeadsetUnavailable(
                    f"no headset connected to the OpenXR runtime {runtime} (xrGetSystem: {exc})"
                ) from exc
            sysprops = xr.get_system_properties(self.instance, self.system)
            views = xr.enumerate_view_configuration_views(
                self.instance, self.system, xr.ViewConfigurationType.PRIMARY_STEREO
            )
            sizes = tuple(
                (int(v.recommended_image_rect_width), int(v.recommended_image_rect_height))
                for v in views
            )
            self._now = self._time_converter()
            requirements = self._graphics_requirements()
            major = max(3, requirements[0])
            minor = 3 if major == 3 and requirements[1] <= 3 else requirements[1]
            if self.graphics == "egl":
                self._gl = _EglContext(major, minor)
            else:
                self._gl = _GlfwContext(major, minor)
        except BaseException:
            self.close()
            raise
        log.info("OpenXR runtime %s: OpenGL through %s", runtime, self.graphics.upper())
        return RuntimeInfo(
            runtime=runtime,
            system=sysprops.system_name.decode(errors="replace"),
            eye_sizes=sizes,
        )

    def _time_converter(self) -> Callable[[], int] | None:
        """``now()`` in the runtime's clock through the enabled conversion extension."""
        xr = self._xr
        name = self.time_extension
        if name is None:
            return None
        if name == TIMESPEC_TIME:
            fn = ctypes.cast(
                xr.get_instance_proc_addr(self.instance, "xrConvertTimespecTimeToTimeKHR"),
                xr.PFN_xrConvertTimespecTimeToTimeKHR,
            )

            def now() -> int:
                # time.monotonic_ns() is CLOCK_MONOTONIC on Linux, the clock the runtime takes
                ns = time.monotonic_ns()
                spec = xr.timespec(tv_sec=ns // 1_000_000_000, tv_nsec=ns % 1_000_000_000)
                out = xr.Time()
                result = xr.check_result(
                    xr.Result(fn(self.instance, ctypes.byref(spec), ctypes.byref(out)))
                )
                if result.is_exception():
                    raise result
                return int(out.value)

            return now
        if sys.platform == "win32":
            kernel32 = ctypes.WinDLL("kernel32")  # type: ignore[attr-defined]
            proto = ctypes.CFUNCTYPE(
                ctypes.c_int,
                xr.Instance,
                ctypes.POINTER(ctypes.c_int64),
                ctypes.POINTER(ctypes.c_int64),
            )
            fn = ctypes.cast(
                xr.get_instance_proc_addr(
                    self.instance, "xrConvertWin32PerformanceCounterToTimeKHR"
                ),
                proto,
            )

            def now_win32() -> int:
                counter = ctypes.c_int64()
                kernel32.QueryPerformanceCounter(ctypes.byref(counter))
                out = ctypes.c_int64()
                result = xr.check_result(
                    xr.Result(fn(self.instance, ctypes.byref(counter), ctypes.byref(out)))
                )
                if result.is_exception():
                    raise result
                return int(out.value)

            return now_win32
        return None

    def now_ns(self) -> int | None:
        now = self._now
        if now is None:
            return None
        try:
            return now()
        except self._xr.XrException as exc:
            log.warning("the runtime's time conversion failed (%s); display times estimated", exc)
            self._now = None
            return None

    def _graphics_requirements(self) -> tuple[int, int]:
        """xrGetOpenGLGraphicsRequirementsKHR (mandatory before xrCreateSession)."""
        xr = self._xr
        fn = ctypes.cast(
            xr.get_instance_proc_addr(self.instance, "xrGetOpenGLGraphicsRequirementsKHR"),
            xr.PFN_xrGetOpenGLGraphicsRequirementsKHR,
        )
        req = xr.GraphicsRequirementsOpenGLKHR()
        result = xr.check_result(xr.Result(fn(self.instance, self.system, ctypes.byref(req))))
        if result.is_exception():
            raise result
        v = req.min_api_version_supported
        return int(v.major), int(v.minor)

    def make_current(self) -> None:
        if self._gl is None:
            raise DeviceError("the headset adapter is not open")
        self._gl.make_current()

    def create_session(self, reference_space: str) -> list[tuple[int, int]]:
        xr = self._xr
        assert self._gl is not None
        self._binding = self._gl.binding(xr)
        self.session = xr.create_session(
            self.instance,
            xr.SessionCreateInfo(
                system_id=self.system,
                next=ctypes.cast(ctypes.pointer(self._binding), ctypes.c_void_p),
            ),
        )
        available = list(xr.enumerate_reference_spaces(self.session))
        kind = xr.ReferenceSpaceType.STAGE
        if reference_space == "local" or kind.value not in [
            int(getattr(s, "value", s)) for s in available
        ]:
            if reference_space == "stage":
                log.warning("the runtime has no STAGE space; head poses are in LOCAL space")
            kind = xr.ReferenceSpaceType.LOCAL
        self._base_space = xr.create_reference_space(
            self.session, xr.ReferenceSpaceCreateInfo(reference_space_type=kind)
        )
        self._view_space = xr.create_reference_space(
            self.session,
            xr.ReferenceSpaceCreateInfo(reference_space_type=xr.ReferenceSpaceType.VIEW),
        )
        self._spaces = [self._base_space, self._view_space]
        self._create_actions()
        self._create_swapchains()
        return list(self._sizes)

    def _create_actions(self) -> None:
        xr = self._xr
        inst = self.instance
        self._action_set = xr.create_action_set(
            inst,
            xr.ActionSetCreateInfo(
                action_set_name="swarm_tracking",
                localized_action_set_name="Swarm study tracking",
                priority=0,
            ),
        )
        hands = (xr.Path * 2)(
            xr.string_to_path(inst, "/user/hand/left"), xr.string_to_path(inst, "/user/hand/right")
        )
        grip = xr.create_action(
            self._action_set,
            xr.ActionCreateInfo(
                action_type=xr.ActionType.POSE_INPUT,
                action_name="hand_grip",
                localized_action_name="Hand grip pose",
                count_subaction_paths=2,
                subaction_paths=hands,
            ),
        )
        bindings = (xr.ActionSuggestedBinding * 2)(
            xr.ActionSuggestedBinding(
                grip, xr.string_to_path(inst, "/user/hand/left/input/grip/pose")
            ),
            xr.ActionSuggestedBinding(
                grip, xr.string_to_path(inst, "/user/hand/right/input/grip/pose")
            ),
        )
        for profile in CONTROLLER_PROFILES:
            try:
                xr.suggest_interaction_profile_bindings(
                    inst,
                    xr.InteractionProfileSuggestedBinding(
                        interaction_profile=xr.string_to_path(inst, profile),
                        count_suggested_bindings=2,
                        suggested_bindings=bindings,
                    ),
                )
            except xr.XrException as exc:
                if profile == TOUCH_PROFILE:
                    raise
                log.info("the runtime takes no bindings for %s (%s)", profile, exc)
        self._hand_spaces = [
            xr.create_action_space(
                self.session, xr.ActionSpaceCreateInfo(action=grip, subaction_path=hands[i])
            )
            for i in range(2)
        ]
        xr.attach_session_action_sets(
            self.session, xr.SessionActionSetsAttachInfo(action_sets=[self._action_set])
        )

    def _create_swapchains(self) -> None:
        xr = self._xr
        formats = [int(f) for f in xr.enumerate_swapchain_formats(self.session)]
        fmt = next((f for f in (GL_SRGB8_ALPHA8, GL_RGBA8) if f in formats), None)
        if fmt is None:
            raise DeviceError(f"the runtime offers no 8-bit RGBA swapchain format ({formats})")
        views = xr.enumerate_view_configuration_views(
            self.instance, self.system, xr.ViewConfigurationType.PRIMARY_STEREO
        )
        for v in views:
            w, h = int(v.recommended_image_rect_width), int(v.recommended_image_rect_height)
            sc = xr.create_swapchain(
                self.session,
                xr.SwapchainCreateInfo(
                    usage_flags=xr.SwapchainUsageFlags.SAMPLED_BIT
                    | xr.SwapchainUsageFlags.COLOR_ATTACHMENT_BIT,
                    format=fmt,
                    sample_count=1,
                    width=w,
                    height=h,
                    face_count=1,
                    array_size=1,
                    mip_count=1,
                ),
            )
            self._swapchains.append(sc)
            self._sizes.append((w, h))
            self._images.append(xr.enumerate_swapchain_images(sc, xr.SwapchainImageOpenGLKHR))

    def swapchain_images(self, eye: int) -> list[int]:
        return [int(img.image) for img in self._images[eye]]

    def poll_events(self) -> list[XrEvent]:
        xr = self._xr
        out: list[XrEvent] = []
        while True:
            try:
                buf = xr.poll_event(self.instance)
            except xr.EventUnavailable:
                return out
            kind = xr.StructureType(buf.type)
            if kind == xr.StructureType.EVENT_DATA_SESSION_STATE_CHANGED:
                ev = ctypes.cast(
                    ctypes.byref(buf), ctypes.POINTER(xr.EventDataSessionStateChanged)
                ).contents
                out.append(XrEvent("session_state", xr.SessionState(ev.state).name))
            elif kind == xr.StructureType.EVENT_DATA_INSTANCE_LOSS_PENDING:
                out.append(XrEvent("instance_loss_pending"))
            else:
                out.append(XrEvent("other", kind.name))

    def begin_session(self) -> None:
        xr = self._xr
        xr.begin_session(
            self.session,
            xr.SessionBeginInfo(
                primary_view_configuration_type=xr.ViewConfigurationType.PRIMARY_STEREO
            ),
        )

    def end_session(self) -> None:
        self._xr.end_session(self.session)

    def request_exit(self) -> None:
        xr = self._xr
        try:
            xr.request_exit_session(self.session)
        except xr.SessionNotRunningError:
            log.info("xrRequestExitSession: the session is not running")

    def wait_frame(self) -> FrameTiming:
        fs = self._xr.wait_frame(self.session)
        return FrameTiming(
            int(fs.predicted_display_time), int(fs.predicted_display_period), bool(fs.should_render)
        )

    def begin_frame(self) -> None:
        self._xr.begin_frame(self.session)

    def locate_views(self, display_time: int) -> list[EyeView] | None:
        xr = self._xr
        state, views = xr.locate_views(
            self.session,
            xr.ViewLocateInfo(
                view_configuration_type=xr.ViewConfigurationType.PRIMARY_STEREO,
                display_time=display_time,
                space=self._view_space,
            ),
        )
        need = xr.VIEW_STATE_POSITION_VALID_BIT | xr.VIEW_STATE_ORIENTATION_VALID_BIT
        if int(state.view_state_flags) & int(need) != int(need):
            return None
        out = []
        for v in views:
            p, q, f = v.pose.position, v.pose.orientation, v.fov
            out.append(
                EyeView(
                    EyePose((p.x, p.y, p.z), (q.x, q.y, q.z, q.w)),
                    EyeFov(f.angle_left, f.angle_right, f.angle_up, f.angle_down),
                )
            )
        return out

    def _locate(self, space: Any, display_time: int) -> Pose | None:
        xr = self._xr
        loc = xr.locate_space(space, self._base_space, display_time)
        need = xr.SPACE_LOCATION_POSITION_VALID_BIT | xr.SPACE_LOCATION_ORIENTATION_VALID_BIT
        if int(loc.location_flags) & int(need) != int(need):
            return None
        p, q = loc.pose.position, loc.pose.orientation
        return Pose((p.x, p.y, p.z), (q.x, q.y, q.z, q.w))

    def locate_head(self, display_time: int) -> Pose | None:
        return self._locate(self._view_space, display_time)

    def locate_controllers(self, display_time: int) -> tuple[Pose | None, Pose | None]:
        xr = self._xr
        try:
            xr.sync_actions(
                self.session,
                xr.ActionsSyncInfo(
                    active_action_sets=[xr.ActiveActionSet(self._action_set, xr.NULL_PATH)]
                ),
            )
        except xr.SessionNotFocused:
            return None, None
        left, right = (self._locate(s, display_time) for s in self._hand_spaces)
        return left, right

    def acquire_image(self, eye: int) -> int:
        xr = self._xr
        return int(
            xr.acquire_swapchain_image(self._swapchains[eye], xr.SwapchainImageAcquireInfo())
        )

    def wait_image(self, eye: int) -> None:
        xr = self._xr
        xr.wait_swapchain_image(
            self._swapchains[eye], xr.SwapchainImageWaitInfo(timeout=xr.INFINITE_DURATION)
        )

    def release_image(self, eye: int) -> None:
        xr = self._xr
        xr.release_swapchain_image(self._swapchains[eye], xr.SwapchainImageReleaseInfo())

    def end_frame(self, display_time: int, views: Sequence[EyeView] | None) -> None:
        xr = self._xr
        layers: list[Any] = []
        keep: list[Any] = []
        if views:
            # Each view a real XrCompositionLayerProjectionView (its constructor sets ``type``;
            # a zeroed ctypes array leaves it 0, which the spec forbids and runtimes may reject).
            proj_views = [
                xr.CompositionLayerProjectionView(
                    pose=xr.Posef(
                        orientation=xr.Quaternionf(*v.pose.orientation),
                        position=xr.Vector3f(*v.pose.position),
                    ),
                    fov=xr.Fovf(
                        v.fov.angle_left, v.fov.angle_right, v.fov.angle_up, v.fov.angle_down
                    ),
                    sub_image=xr.SwapchainSubImage(
                        swapchain=self._swapchains[i],
                        image_rect=xr.Rect2Di(
                            offset=xr.Offset2Di(0, 0), extent=xr.Extent2Di(*self._sizes[i])
                        ),
                        image_array_index=0,
                    ),
                )
                for i, v in enumerate(views)
            ]
            layer = xr.CompositionLayerProjection(space=self._view_space, views=proj_views)
            keep += [proj_views, layer]
            layers.append(ctypes.byref(layer))
        xr.end_frame(
            self.session,
            xr.FrameEndInfo(
                display_time=display_time,
                environment_blend_mode=xr.EnvironmentBlendMode.OPAQUE,
                layers=layers,
            ),
        )
        del keep
        self.clear_gl_errors()

    def clear_gl_errors(self, limit: int = 16) -> list[int]:
        """Read and drop pending GL errors (at most ``limit``: a context without a current
        context can report one forever). SteamVR on Linux leaves GL_INVALID_* errors in the
        application's context after xrEndFrame; the renderer checks glGetError after its own
        calls and would fail a frame for them."""
        get_error = self._gl_get_error
        if get_error is None:
            from OpenGL import GL

            get_error = self._gl_get_error = GL.glGetError
        found: list[int] = []
        for _ in range(limit):
            code = int(get_error())
            if code == 0:
                break
            found.append(code)
        if found:
            if not self.gl_errors_cleared:
                log.info(
                    "GL errors after xrEndFrame (the runtime's), cleared: %s",
                    ", ".join(f"0x{c:04x}" for c in found),
                )
            self.gl_errors_cleared += len(found)
        return found

    def destroy_session(self) -> None:
        xr = self._xr
        if xr is None:
            return
        for sc in self._swapchains:
            xr.destroy_swapchain(sc)
        self._swapchains.clear()
        self._images.clear()
        for space in self._hand_spaces + self._spaces:
            xr.destroy_space(space)
        self._hand_spaces.clear()
        self._spaces.clear()
        if self._action_set is not None:
            xr.destroy_action_set(self._action_set)
            self._action_set = None
        if self.session is not None:
            xr.destroy_session(self.session)
            self.session = None
        if self._gl is not None:
            self._gl.done_current()

    def close(self) -> None:
        """Destroy the instance (with a time limit), then the GL context. Idempotent."""
        xr = self._xr
        instance, self.instance = self.instance, None
        destroyed = True
        if instance is not None and xr is not None:
            destroyed = call_bounded(
                lambda: xr.destroy_instance(instance), self.destroy_timeout_s, "xrDestroyInstance"
            )
        if self._gl is not None:
            if destroyed:
                self._gl.destroy()
            else:  # the runtime may still use the context; leave it to the process's exit
                log.warning("the headset's GL context is left alive with the stuck instance")
            self._gl = None


def open_headset(
    course: Any,
    frames: Callable[[], Any] | DisplayFeed,
    settings: Any = None,
    *,
    reference_space: str = "stage",
    adapter: XrAdapter | None = None,
) -> HeadsetSession:
    """Open the headset and start its frame loop with the FPV renderer of ``course``.

    Raises :class:`HeadsetUnavailable` (the console then shows the desktop mirror). The caller
    owns the session and calls ``stop()`` when done.
    """
    from sim.render import FpvRenderer

    session = HeadsetSession(
        adapter or PyOpenXrAdapter(),
        frames,
        lambda: FpvRenderer.attach_current(course, settings),
        reference_space=reference_space,
    )
    session.start()
    return session
