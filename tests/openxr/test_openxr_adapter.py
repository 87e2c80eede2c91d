"""PyOpenXrAdapter's translation between pyopenxr's ctypes structures and the session's types.

No runtime exists here, so the OpenXR entry points the adapter calls are replaced by recorders
that take and return the real pyopenxr structures: what the adapter builds (the projection layer,
the swapchain create infos) and how it reads what a runtime returns (events, views, space
locations) is checked field by field.
"""

from __future__ import annotations

import ctypes
import logging
import math
import threading
from typing import Any

import pytest
import xr

from devices.headset.openxr import (
    CONTROLLER_PROFILES,
    GL_RGBA8,
    GL_SRGB8_ALPHA8,
    KHR_OPENGL_ENABLE,
    MNDX_EGL_ENABLE,
    TOUCH_PROFILE,
    EyeView,
    HeadsetUnavailable,
    Pose,
    PyOpenXrAdapter,
    XrEvent,
)
from sim.camera import EyeFov, EyePose


@pytest.fixture
def adapter() -> PyOpenXrAdapter:
    a = PyOpenXrAdapter()
    a._xr = xr
    a.session = object()
    a.instance = object()
    a.system = 7
    a._base_space, a._view_space = xr.Space(), xr.Space()
    a._gl_get_error = lambda: 0  # no GL context here
    return a


def _buffer(struct: ctypes.Structure) -> Any:
    buf = xr.EventDataBuffer()
    ctypes.memmove(ctypes.byref(buf), ctypes.byref(struct), ctypes.sizeof(struct))
    return buf


def test_poll_events_reads_state_changes_and_instance_loss(
    adapter: PyOpenXrAdapter, monkeypatch: pytest.MonkeyPatch
) -> None:
    queue = [
        _buffer(xr.EventDataSessionStateChanged(state=xr.SessionState.READY)),
        _buffer(xr.EventDataSessionStateChanged(state=xr.SessionState.FOCUSED)),
        _buffer(xr.EventDataInstanceLossPending()),
        _buffer(xr.EventDataEventsLost()),
    ]

    def poll_event(instance: Any) -> Any:
        assert instance is adapter.instance
        if not queue:
            raise xr.EventUnavailable()
        return queue.pop(0)

    monkeypatch.setattr(xr, "poll_event", poll_event)
    assert adapter.poll_events() == [
        XrEvent("session_state", "READY"),
        XrEvent("session_state", "FOCUSED"),
        XrEvent("instance_loss_pending"),
        XrEvent("other", "EVENT_DATA_EVENTS_LOST"),
    ]
    assert adapter.poll_events() == []


def test_locate_views_returns_eye_poses_and_fovs_only_when_valid(
    adapter: PyOpenXrAdapter, monkeypatch: pytest.MonkeyPatch
) -> None:
    views = (xr.View * 2)()
    for i, x in enumerate((-0.031, 0.032)):
        views[i].pose = xr.Posef(xr.Quaternionf(0, 0, 0, 1), xr.Vector3f(x, 0.001, 0.0))
        views[i].fov = xr.Fovf(-0.9 - 0.1 * i, 0.8, 0.75, -0.85)
    flags = {"v": xr.VIEW_STATE_POSITION_VALID_BIT | xr.VIEW_STATE_ORIENTATION_VALID_BIT}
    seen = {}

    def locate_views(session: Any, view_locate_info: Any) -> Any:
        seen["time"] = view_locate_info.display_time
        return xr.ViewState(view_state_flags=flags["v"]), views

    monkeypatch.setattr(xr, "locate_views", locate_views)
    out = adapter.locate_views(123_456)
    assert seen["time"] == 123_456
    assert len(out) == 2
    assert out[0].pose.position == pytest.approx((-0.031, 0.001, 0.0))
    assert out[1].pose.orientation == (0.0, 0.0, 0.0, 1.0)
    assert out[1].fov.angle_left == pytest.approx(-1.0)
    assert out[0].fov.angle_down == pytest.approx(-0.85)
    flags["v"] = xr.VIEW_STATE_ORIENTATION_VALID_BIT
    assert adapter.locate_views(1) is None


def test_locate_head_and_controllers(
    adapter: PyOpenXrAdapter, monkeypatch: pytest.MonkeyPatch
) -> None:
    valid = xr.SPACE_LOCATION_POSITION_VALID_BIT | xr.SPACE_LOCATION_ORIENTATION_VALID_BIT
    left_space, right_space = xr.Space(), xr.Space()
    poses = [
        (adapter._view_space, valid, (0.1, 1.2, -0.3)),
        (left_space, valid, (-0.2, 0.9, -0.4)),
        (right_space, xr.SPACE_LOCATION_ORIENTATION_VALID_BIT, (0.0, 0.0, 0.0)),
    ]

    def locate_space(space: Any, base_space: Any, time: int) -> Any:
        assert base_space is adapter._base_space
        f, p = next((f, p) for s, f, p in poses if s is space)
        return xr.SpaceLocation(
            location_flags=f,
            pose=xr.Posef(xr.Quaternionf(0, math.sin(0.2), 0, math.cos(0.2)), xr.Vector3f(*p)),
        )

    synced = []
    monkeypatch.setattr(xr, "locate_space", locate_space)
    monkeypatch.setattr(xr, "sync_actions", lambda session, sync_info: synced.append(sync_info))
    adapter._hand_spaces = [left_space, right_space]
    adapter._action_set = xr.ActionSet()
    head = adapter.locate_head(5)
    assert isinstance(head, Pose)
    assert head.position == pytest.approx((0.1, 1.2, -0.3))
    assert head.orientation[1] == pytest.approx(math.sin(0.2))
    left, right = adapter.locate_controllers(5)
    assert left is not None and left.position == pytest.approx((-0.2, 0.9, -0.4))
    assert right is None  # position not valid
    assert len(synced) == 1 and synced[0].count_active_action_sets == 1

    def not_focused(session: Any, sync_info: Any) -> None:
        raise xr.SessionNotFocused()

    monkeypatch.setattr(xr, "sync_actions", not_focused)
    assert adapter.locate_controllers(6) == (None, None)


def test_end_frame_submits_a_projection_layer_in_view_space(
    adapter: PyOpenXrAdapter, monkeypatch: pytest.MonkeyPatch
) -> None:
    adapter._swapchains = [xr.Swapchain(), xr.Swapchain()]
    adapter._sizes = [(1832, 1920), (1830, 1918)]
    adapter._view_space = xr.Space()
    got: dict[str, Any] = {}

    def end_frame(session: Any, frame_end_info: Any) -> None:
        got["time"] = frame_end_info.display_time
        got["blend"] = frame_end_info.environment_blend_mode
        got["count"] = frame_end_info.layer_count
        if frame_end_info.layer_count:
            layer = ctypes.cast(
                frame_end_info._layers[0], ctypes.POINTER(xr.CompositionLayerProjection)
            ).contents
            got["type"] = layer.type
            got["space"] = layer.space
            got["view_types"] = [(v.type, v.next) for v in layer.views[: layer.view_count]]
            got["views"] = [
                (
                    (v.pose.position.x, v.pose.position.y, v.pose.position.z),
                    (v.fov.angle_left, v.fov.angle_right, v.fov.angle_up, v.fov.angle_down),
                    (v.sub_image.image_rect.offset.x, v.sub_image.image_rect.offset.y),
                    (v.sub_image.image_rect.extent.width, v.sub_image.image_rect.extent.height),
                    v.sub_image.image_array_index,
                )
                for v in layer.views[: layer.view_count]
            ]

    monkeypatch.setattr(xr, "end_frame", end_frame)
    fov = EyeFov(-0.9, 0.8, 0.75, -0.85)
    views = [EyeView(EyePose.offset(-0.032), fov), EyeView(EyePose.offset(0.032), fov)]
    adapter.end_frame(987_654_321, views)
    assert got["time"] == 987_654_321 and got["count"] == 1
    assert got["blend"] == xr.EnvironmentBlendMode.OPAQUE
    assert got["type"] == xr.StructureType.COMPOSITION_LAYER_PROJECTION
    # every view is a typed XrCompositionLayerProjectionView (a zeroed ctypes array left the
    # type 0: VUID-XrCompositionLayerProjectionView-type-type), with no next chain
    assert got["view_types"] == [(xr.StructureType.COMPOSITION_LAYER_PROJECTION_VIEW, None)] * 2
    assert len(got["views"]) == 2
    for (pos, angles, offset, extent, index), size, x in zip(
        got["views"], adapter._sizes, (-0.032, 0.032), strict=True
    ):
        assert pos == pytest.approx((x, 0.0, 0.0))
        assert angles == pytest.approx((-0.9, 0.8, 0.75, -0.85))
        assert offset == (0, 0) and extent == size and index == 0
    adapter.end_frame(5, None)
    assert got["count"] == 0  # no layer when nothing was rendered


def test_swapchains_prefer_srgb_and_use_the_recommended_size(
    adapter: PyOpenXrAdapter, monkeypatch: pytest.MonkeyPatch
) -> None:
    created: list[Any] = []
    views = (xr.ViewConfigurationView * 2)(
        xr.ViewConfigurationView(
            recommended_image_rect_width=1832, recommended_image_rect_height=1920
        ),
        xr.ViewConfigurationView(
            recommended_image_rect_width=1832, recommended_image_rect_height=1920
        ),
    )
    formats = {"f": [GL_RGBA8, 0x881A, GL_SRGB8_ALPHA8]}
    monkeypatch.setattr(xr, "enumerate_swapchain_formats", lambda session: formats["f"])
    monkeypatch.setattr(xr, "enumerate_view_configuration_views", lambda *a: views)

    def create_swapchain(session: Any, create_info: Any) -> Any:
        created.append(create_info)
        return xr.Swapchain()

    def images(swapchain: Any, element_type: Any) -> Any:
        assert element_type is xr.SwapchainImageOpenGLKHR
        base = 10 * len(created)
        return (element_type * 3)(*(element_type(image=base + k) for k in range(3)))

    monkeypatch.setattr(xr, "create_swapchain", create_swapchain)
    monkeypatch.setattr(xr, "enumerate_swapchain_images", images)
    adapter._create_swapchains()
    assert [c.format for c in created] == [GL_SRGB8_ALPHA8, GL_SRGB8_ALPHA8]
    assert all(
        (c.width, c.height, c.sample_count, c.array_size) == (1832, 1920, 1, 1) for c in created
    )
    usage = int(created[0].usage_flags)
    assert usage & int(xr.SwapchainUsageFlags.COLOR_ATTACHMENT_BIT)
    assert adapter.swapchain_images(0) == [10, 11, 12]
    assert adapter.swapchain_images(1) == [20, 21, 22]
    assert adapter._sizes == [(1832, 1920), (1832, 1920)]
    # a runtime with only linear RGBA8 is accepted; one without 8-bit RGBA is refused
    adapter._swapchains, adapter._sizes, adapter._images, created[:] = [], [], [], []
    formats["f"] = [GL_RGBA8]
    adapter._create_swapchains()
    assert created[0].format == GL_RGBA8
    formats["f"] = [0x881A]
    with pytest.raises(Exception, match="no 8-bit RGBA swapchain format"):
        adapter._create_swapchains()


def test_image_acquire_wait_release_pass_the_right_swapchain(
    adapter: PyOpenXrAdapter, monkeypatch: pytest.MonkeyPatch
) -> None:
    chains = [xr.Swapchain(), xr.Swapchain()]
    adapter._swapchains = chains
    log: list[tuple[str, Any, Any]] = []
    monkeypatch.setattr(
        xr, "acquire_swapchain_image", lambda sc, info: log.append(("acquire", sc, info)) or 2
    )
    monkeypatch.setattr(xr, "wait_swapchain_image", lambda sc, info: log.append(("wait", sc, info)))
    monkeypatch.setattr(
        xr, "release_swapchain_image", lambda sc, info: log.append(("release", sc, info))
    )
    assert adapter.acquire_image(1) == 2
    adapter.wait_image(1)
    adapter.release_image(1)
    assert [(k, sc is chains[1]) for k, sc, _ in log] == [
        ("acquire", True),
        ("wait", True),
        ("release", True),
    ]
    assert log[1][2].timeout == xr.INFINITE_DURATION


def test_controller_actions_bind_the_touch_grip_poses(
    adapter: PyOpenXrAdapter, monkeypatch: pytest.MonkeyPatch
) -> None:
    paths: dict[str, int] = {}
    got: dict[str, Any] = {"spaces": []}

    def string_to_path(instance: Any, path_string: str) -> int:
        return paths.setdefault(path_string, len(paths) + 1)

    def create_action(action_set: Any, create_info: Any) -> Any:
        got["action"] = create_info
        got["subactions"] = list(create_info.subaction_paths[: create_info.count_subaction_paths])
        return xr.Action()

    def suggest(instance: Any, suggested_bindings: Any) -> None:
        b = suggested_bindings
        got.setdefault("profiles", []).append(b.interaction_profile)
        got.setdefault("bindings", []).append(
            [b.suggested_bindings[i].binding for i in range(b.count_suggested_bindings)]
        )
        if b.interaction_profile == paths.get(refused["profile"]):
            raise xr.PathUnsupportedError()

    refused = {"profile": ""}

    def action_space(session: Any, create_info: Any) -> Any:
        got["spaces"].append(create_info.subaction_path)
        return xr.Space()

    def attach(session: Any, attach_info: Any) -> None:
        got["attached"] = attach_info.count_action_sets

    monkeypatch.setattr(xr, "string_to_path", string_to_path)
    monkeypatch.setattr(xr, "create_action_set", lambda instance, create_info: xr.ActionSet())
    monkeypatch.setattr(xr, "create_action", create_action)
    monkeypatch.setattr(xr, "suggest_interaction_profile_bindings", suggest)
    monkeypatch.setattr(xr, "create_action_space", action_space)
    monkeypatch.setattr(xr, "attach_session_action_sets", attach)
    adapter._create_actions()
    assert got["action"].action_type == xr.ActionType.POSE_INPUT
    left, right = paths["/user/hand/left"], paths["/user/hand/right"]
    assert got["subactions"] == [left, right]
    # the Touch profile first, then the fallbacks, each with both grip poses
    assert got["profiles"] == [paths[p] for p in CONTROLLER_PROFILES]
    assert CONTROLLER_PROFILES[0] == "/interaction_profiles/oculus/touch_controller"
    grips = [paths["/user/hand/left/input/grip/pose"], paths["/user/hand/right/input/grip/pose"]]
    assert got["bindings"] == [grips] * len(CONTROLLER_PROFILES)
    assert got["spaces"] == [left, right]  # one action space per hand, left first
    assert got["attached"] == 1
    assert len(adapter._hand_spaces) == 2

    # a runtime that refuses a fallback profile is fine; one that refuses Touch is not
    refused["profile"] = "/interaction_profiles/khr/simple_controller"
    got.clear()
    got["spaces"] = []
    adapter._create_actions()
    assert len(got["profiles"]) == len(CONTROLLER_PROFILES)
    refused["profile"] = TOUCH_PROFILE
    with pytest.raises(xr.PathUnsupportedError):
        adapter._create_actions()


def test_end_frame_clears_gl_errors_the_runtime_left(
    adapter: PyOpenXrAdapter, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SteamVR on Linux leaves GL errors in the app's context during xrEndFrame: they are read
    off after every frame (and counted), so the renderer's own error checks do not trip."""
    order: list[str] = []
    pending = [0x0502, 0x0500]

    def get_error() -> int:
        order.append("glGetError")
        return pending.pop(0) if pending else 0

    monkeypatch.setattr(xr, "end_frame", lambda session, frame_end_info: order.append("end"))
    adapter._gl_get_error = get_error
    adapter.end_frame(1, None)
    assert order == ["end", "glGetError", "glGetError", "glGetError"]
    assert adapter.gl_errors_cleared == 2
    order.clear()
    adapter.end_frame(2, None)
    assert order == ["end", "glGetError"]  # nothing pending: one read
    # a context that reports an error forever (none current) costs a bounded number of reads
    adapter._gl_get_error = lambda: 0x0502
    assert adapter.clear_gl_errors(limit=5) == [0x0502] * 5


def test_close_does_not_hang_in_xr_destroy_instance(
    adapter: PyOpenXrAdapter, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """xrDestroyInstance that never returns (SteamVR on Linux) is left behind after the time
    limit; the GL context is then kept (the runtime may still use it)."""
    release = threading.Event()
    entered = threading.Event()

    def destroy_instance(instance: Any) -> None:
        entered.set()
        release.wait(10)

    class Gl:
        destroyed = 0

        def destroy(self) -> None:
            Gl.destroyed += 1

    monkeypatch.setattr(xr, "destroy_instance", destroy_instance)
    adapter.destroy_timeout_s = 0.05
    adapter._gl = Gl()  # type: ignore[assignment]
    try:
        with caplog.at_level(logging.WARNING, logger="devices.headset.openxr"):
            adapter.close()
        assert entered.is_set()
        assert adapter.instance is None and adapter._gl is None
        assert Gl.destroyed == 0
        assert "xrDestroyInstance did not return within 0.05 s" in caplog.text
    finally:
        release.set()
        _join("openxr-xrDestroyInstance")
    # a destroy that returns: the GL context goes too; a second close does nothing
    monkeypatch.setattr(xr, "destroy_instance", lambda instance: None)
    adapter.instance, adapter._gl = object(), Gl()  # type: ignore[assignment]
    adapter.close()
    adapter.close()
    assert Gl.destroyed == 1


def _join(name: str) -> None:
    for t in threading.enumerate():
        if t.name == name:
            t.join(5)


@pytest.mark.parametrize(
    ("offered", "graphics", "enabled"),
    [
        ([KHR_OPENGL_ENABLE, MNDX_EGL_ENABLE], "egl", [KHR_OPENGL_ENABLE, MNDX_EGL_ENABLE]),
        ([KHR_OPENGL_ENABLE, "XR_KHR_vulkan_enable"], "glx", [KHR_OPENGL_ENABLE]),
    ],
)
def test_open_enables_the_egl_extension_only_when_it_binds_with_egl(
    monkeypatch: pytest.MonkeyPatch, offered: list[str], graphics: str, enabled: list[str]
) -> None:
    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.delenv("SWARM_STUDY_XR_GL", raising=False)
    monkeypatch.setattr(
        xr,
        "enumerate_instance_extension_properties",
        lambda: [xr.ExtensionProperties(extension_name=n) for n in offered],
    )
    seen: dict[str, Any] = {}

    def create_instance(create_info: Any) -> Any:
        n = create_info.enabled_extension_count
        seen["ext"] = [create_info.enabled_extension_names[i].decode() for i in range(n)]
        raise xr.RuntimeFailureError("stop here")

    monkeypatch.setattr(xr, "create_instance", create_instance)
    a = PyOpenXrAdapter()
    with pytest.raises(HeadsetUnavailable, match="xrCreateInstance"):
        a.open("test")
    assert a.graphics == graphics
    assert seen["ext"] == enabled


def test_open_without_opengl_support_is_unavailable(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(
        xr,
        "enumerate_instance_extension_properties",
        lambda: [xr.ExtensionProperties(extension_name="XR_KHR_vulkan_enable2")],
    )
    with pytest.raises(HeadsetUnavailable, match="no OpenGL support"):
        PyOpenXrAdapter().open("test")
