"""Choosing and building the OpenGL binding handed to the OpenXR runtime.

The choice (WGL, EGL through ``XR_MNDX_egl_enable``, GLX) is a pure function of the offered
extensions, the platform and the environment; the GLX binding refuses NULL handles (a Wayland
GLFW has no GLX context) instead of passing them to xrCreateSession; and the EGL context is
built for real on Mesa's surfaceless platform, the path a headless Linux machine takes.
"""

from __future__ import annotations

import ctypes
import sys
from typing import Any

import pytest
import xr

from devices.headset import openxr
from devices.headset.openxr import (
    KHR_OPENGL_ENABLE,
    MNDX_EGL_ENABLE,
    HeadsetUnavailable,
    choose_graphics,
    prefer_x11_glfw,
)

GL_ONLY = [KHR_OPENGL_ENABLE, "XR_KHR_vulkan_enable2"]
GL_EGL = [KHR_OPENGL_ENABLE, MNDX_EGL_ENABLE]


@pytest.mark.parametrize(
    ("platform", "extensions", "environ", "expected"),
    [
        ("win32", GL_EGL, {}, "wgl"),  # Quest Link, SteamVR on Windows
        ("linux", GL_EGL, {}, "egl"),  # Monado / WiVRn headless
        ("linux", GL_EGL, {"DISPLAY": ":0"}, "egl"),  # EGL even with X: no GLX needed
        ("linux", GL_EGL, {"WAYLAND_DISPLAY": "wayland-0", "XDG_SESSION_TYPE": "wayland"}, "egl"),
        ("linux", GL_ONLY, {"DISPLAY": ":0"}, "glx"),  # SteamVR on Linux
        ("linux", GL_ONLY, {"DISPLAY": ":0", "WAYLAND_DISPLAY": "wayland-0"}, "glx"),  # XWayland
        ("linux", GL_EGL, {"DISPLAY": ":0", "SWARM_STUDY_XR_GL": "glx"}, "glx"),
        ("linux", GL_EGL, {"SWARM_STUDY_XR_GL": "EGL"}, "egl"),
    ],
)
def test_choose_graphics(
    platform: str, extensions: list[str], environ: dict[str, str], expected: str
) -> None:
    assert choose_graphics(extensions, platform=platform, environ=environ) == expected


@pytest.mark.parametrize(
    ("extensions", "environ", "prefer", "message"),
    [
        (["XR_KHR_vulkan_enable2"], {"DISPLAY": ":0"}, None, "no OpenGL support"),
        (GL_ONLY, {}, None, "no X display is set"),
        (GL_ONLY, {"WAYLAND_DISPLAY": "wayland-0"}, None, "no X display is set"),
        (GL_ONLY, {"DISPLAY": ":0"}, "egl", "does not offer XR_MNDX_egl_enable"),
        (GL_EGL, {"SWARM_STUDY_XR_GL": "vulkan"}, None, "must be 'egl' or 'glx'"),
    ],
)
def test_choose_graphics_says_why_not(
    extensions: list[str], environ: dict[str, str], prefer: str | None, message: str
) -> None:
    with pytest.raises(HeadsetUnavailable, match=message):
        choose_graphics(extensions, platform="linux", environ=environ, prefer=prefer)


def test_x11_glfw_is_forced_before_glfw_loads() -> None:
    env = {"XDG_SESSION_TYPE": "wayland"}
    assert prefer_x11_glfw(env, modules={}, platform="linux") is True
    assert env["PYGLFW_LIBRARY_VARIANT"] == "x11"
    assert prefer_x11_glfw(env, modules={}, platform="linux") is False  # already x11
    env = {"PYGLFW_LIBRARY_VARIANT": "wayland"}
    assert prefer_x11_glfw(env, modules={}, platform="linux") is True
    assert env["PYGLFW_LIBRARY_VARIANT"] == "x11"
    # too late once glfw is loaded (the platform check after glfwInit reports it); not Linux
    env = {}
    assert prefer_x11_glfw(env, modules={"glfw": object()}, platform="linux") is False
    assert prefer_x11_glfw(env, modules={}, platform="win32") is False
    assert env == {}


@pytest.mark.skipif(sys.platform == "win32", reason="the GLX binding is Linux's")
@pytest.mark.parametrize(
    ("display", "drawable", "context", "missing"),
    [
        (None, 0, None, "display, drawable, context"),  # a Wayland GLFW: no GLX at all
        (ctypes.c_void_p(0x1234), 0, ctypes.c_void_p(0x5678), "drawable"),
        (ctypes.c_void_p(0x1234), 77, ctypes.c_void_p(0), "context"),
    ],
)
def test_glx_binding_refuses_null_handles(
    monkeypatch: pytest.MonkeyPatch, display: Any, drawable: Any, context: Any, missing: str
) -> None:
    from OpenGL import GLX

    monkeypatch.setattr(GLX, "glXGetCurrentDisplay", lambda: display)
    monkeypatch.setattr(GLX, "glXGetCurrentDrawable", lambda: drawable)
    monkeypatch.setattr(GLX, "glXGetCurrentContext", lambda: context)
    gl = openxr._GlfwContext.__new__(openxr._GlfwContext)
    with pytest.raises(HeadsetUnavailable, match=f"no current GLX {missing} for the OpenXR"):
        gl.binding(xr)


@pytest.mark.gl
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Mesa's surfaceless EGL")
def test_egl_context_and_its_binding(monkeypatch: pytest.MonkeyPatch) -> None:
    """A real EGL pbuffer context on Mesa (headless: the surfaceless platform), current in this
    thread, rendered into with moderngl, and its XrGraphicsBindingEGLMNDX."""
    import moderngl
    from OpenGL import EGL

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    try:
        gl = openxr._EglContext(3, 3)
    except HeadsetUnavailable as exc:
        pytest.skip(f"no EGL OpenGL here: {exc}")
    try:
        gl.make_current()
        assert ctypes.cast(EGL.eglGetCurrentContext(), ctypes.c_void_p).value == (
            ctypes.cast(gl.context, ctypes.c_void_p).value
        )
        from _moderngl import DefaultLoader  # type: ignore[import-untyped]

        ctx = moderngl.create_context(require=330, context=DefaultLoader())
        fbo = ctx.simple_framebuffer((4, 4))
        fbo.use()
        ctx.clear(0.0, 1.0, 0.0, 1.0)
        assert fbo.read(components=4)[:4] == b"\x00\xff\x00\xff"
        b = gl.binding(xr)
        assert b.type == xr.StructureType.GRAPHICS_BINDING_EGL_MNDX
        for handle in (b.display, b.config, b.context):
            assert ctypes.cast(handle, ctypes.c_void_p).value
        assert ctypes.cast(b.context, ctypes.c_void_p).value == (
            ctypes.cast(gl.context, ctypes.c_void_p).value
        )
        assert ctypes.cast(b.get_proc_address, ctypes.c_void_p).value  # eglGetProcAddress
        ctx.release()
        gl.done_current()
        assert not ctypes.cast(EGL.eglGetCurrentContext(), ctypes.c_void_p).value
    finally:
        gl.destroy()
    gl.destroy()  # idempotent
    assert gl.display is None


@pytest.mark.gl
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Mesa's surfaceless EGL")
def test_renderer_swap_on_the_headsets_egl_context(monkeypatch: pytest.MonkeyPatch) -> None:
    """set_course builds a second renderer on the headset's context: on EGL the second
    ``attach_current`` used to fall back to GLX detection and fail."""
    from sim.course import load_course
    from sim.render import FpvRenderer

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    try:
        gl = openxr._EglContext(3, 3)
    except HeadsetUnavailable as exc:
        pytest.skip(f"no EGL OpenGL here: {exc}")
    course = load_course("practice")
    try:
        gl.make_current()
        first = FpvRenderer.attach_current(course)
        first.release()
        second = FpvRenderer.attach_current(course)
        assert second.ctx is not first.ctx
        assert second.gl_renderer == first.gl_renderer != "?"
        second.release()
        gl.done_current()
    finally:
        gl.destroy()


class FakeGlfw:
    """The few GLFW calls _GlfwContext makes before its window, recorded."""

    PLATFORM, PLATFORM_X11, PLATFORM_WAYLAND = 0x50003, 0x60004, 0x60003

    def __init__(self, platform: int) -> None:
        self.platform = platform
        self.calls: list[tuple[str, Any]] = []

    def get_version(self) -> tuple[int, int, int]:
        return (3, 4, 0)

    def init_hint(self, hint: int, value: int) -> None:
        self.calls.append(("init_hint", (hint, value)))

    def init(self) -> bool:
        self.calls.append(("init", None))
        return True

    def get_platform(self) -> int:
        return self.platform

    def terminate(self) -> None:
        self.calls.append(("terminate", None))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="X11 is forced on Linux")
def test_glfw_is_asked_for_x11_and_a_wayland_glfw_is_refused(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    fake = FakeGlfw(FakeGlfw.PLATFORM_WAYLAND)
    monkeypatch.setitem(sys.modules, "glfw", fake)
    with pytest.raises(HeadsetUnavailable, match="GLFW is not on X11"):
        openxr._GlfwContext(3, 3)
    assert fake.calls == [
        ("init_hint", (FakeGlfw.PLATFORM, FakeGlfw.PLATFORM_X11)),  # before glfwInit
        ("init", None),
        ("terminate", None),
    ]


def test_the_clock_conversion_extension_follows_the_platform() -> None:
    offered = [openxr.TIMESPEC_TIME, openxr.WIN32_PERFORMANCE_COUNTER_TIME, "XR_KHR_opengl_enable"]
    assert openxr.time_extension(offered, "linux") == openxr.TIMESPEC_TIME
    assert openxr.time_extension(offered, "win32") == openxr.WIN32_PERFORMANCE_COUNTER_TIME
    assert openxr.time_extension(["XR_KHR_opengl_enable"], "linux") is None


def test_without_a_clock_conversion_display_times_are_estimated_one_period_on() -> None:
    """A runtime without the conversion extension: the display time is taken as one period
    after xrWaitFrame returned, and the frame times say it was estimated."""
    from sim.frames import FrameTimes
    from tests.openxr.test_openxr_session import FakeRenderer, FakeXr, state

    got: list[FrameTimes] = []

    class Feed:
        def frame_at(self, display_t: float) -> None:
            return None

        def frame_shown(self, times: FrameTimes) -> None:
            got.append(times)

    xr = FakeXr([[state("READY")], [state("FOCUSED")], [], [state("STOPPING")], [state("EXITING")]])
    now = [100.0]
    session = openxr.HeadsetSession(xr, Feed(), lambda: FakeRenderer(xr), clock=lambda: now[0])
    session.start()
    assert session.wait(5.0)
    session.stop()
    assert len(got) == 3 and all(t.display_clock == "estimated" for t in got)
    assert all(t.display_t == pytest.approx(t.wait_t + 11_111_111e-9) for t in got)
    assert session.display_clock == "estimated"
