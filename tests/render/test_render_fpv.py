"""Offscreen FPV rendering (EGL, Mesa llvmpipe): geometry, stereo, stars, agents, draw calls."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from core.errors import ConfigError
from sim.camera import EyeFov, EyePose
from sim.course import load_course, parse_course
from sim.render import (
    DRAW_CALLS_PER_EYE,
    FpvRenderer,
    FrameInput,
    RenderSettings,
    encode_png,
)

pytestmark = pytest.mark.gl

W, H = 640, 480
F_PX = (W / 2) / math.tan(math.radians(45))  # focal length in pixels of the 90-degree default


def make_course(gates: list[dict[str, Any]], stars: list[dict[str, Any]] = (), walls=()) -> Any:
    data = {
        "id": "test",
        "version": 1,
        "start": {"position": [0, 0, 5], "heading_deg": 0},
        "finish": {"point": [200, 0, 5], "normal": [1, 0]},
        "walls": list(walls),
        "gates": gates,
        "stars": list(stars),
    }
    return parse_course(data)


def gate(center, normal, opening=(9.0, 7.0), panel=(16.0, 12.0)) -> dict[str, Any]:
    return {
        "center": list(center),
        "normal": list(normal),
        "opening": list(opening),
        "panel_center": list(center),
        "panel_size": list(panel),
    }


def frame(positions, focal=0, heading=0.0, status=None, n_stars=0, collected=None) -> FrameInput:
    pos = np.asarray(positions, dtype=float).reshape(-1, 3)
    return FrameInput(
        pos=pos,
        status=np.zeros(len(pos), np.int8) if status is None else np.asarray(status, np.int8),
        focal=focal,
        heading_deg=heading,
        collected=np.zeros(n_stars, bool) if collected is None else np.asarray(collected, bool),
    )


# Colour classes (see the palette in sim.render): hue ratios survive shading and grid lines.
def f(img: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x = img.astype(float) + 1.0
    return x[..., 0], x[..., 1], x[..., 2]


def gate_mask(img: np.ndarray) -> np.ndarray:
    r, g, b = f(img)
    return (r > 90) & (g / r > 0.28) & (g / r < 0.55) & (b / r < 0.25)


def star_mask(img: np.ndarray) -> np.ndarray:
    r, g, b = f(img)
    return (r > 120) & (g / r > 0.7) & (g / r < 0.95) & (b / r < 0.35)


def agent_mask(img: np.ndarray) -> np.ndarray:
    r, g, b = f(img)
    return (b > 80) & (b / r > 3.0) & (b / g > 1.5)


def opening_run(mask_line: np.ndarray, centre: int) -> tuple[int, int]:
    """First and last index of the run of non-gate pixels that contains ``centre``."""
    assert not mask_line[centre], "the centre pixel is gate-coloured"
    lo = centre
    while lo > 0 and not mask_line[lo - 1]:
        lo -= 1
    hi = centre
    while hi < len(mask_line) - 1 and not mask_line[hi + 1]:
        hi += 1
    assert lo > 0 and hi < len(mask_line) - 1, "the opening is not framed by the gate panel"
    return lo, hi


@pytest.fixture
def settings() -> RenderSettings:
    return RenderSettings(width=W, height=H, fog_density=0.0)


def test_gate_straight_ahead_is_centred_in_both_eyes(settings: RenderSettings) -> None:
    course = make_course([gate((20, 0, 5), (1, 0))])
    with FpvRenderer(course, settings) as r:
        left, right = r.render_stereo(frame([[10, 0, 5]]))
    # The opening seen from 10 m: its far edges (the panel is 0.3 m thick) bound the view.
    d = 10.0 + 0.15
    half_w, half_h = F_PX * 4.5 / d, F_PX * 3.5 / d
    for img in (left, right):
        m = gate_mask(img)
        assert m.sum() > 0.2 * W * H  # the panel fills a good part of the view
        lo, hi = opening_run(m[H // 2], W // 2)
        top, bottom = opening_run(m[:, W // 2], H // 2)
        assert (lo + hi) / 2 == pytest.approx(W / 2, abs=2.5)
        assert (top + bottom) / 2 == pytest.approx(H / 2, abs=2.0)
        assert (hi - lo + 1) / 2 == pytest.approx(half_w, abs=2.0)
        assert (bottom - top + 1) / 2 == pytest.approx(half_h, abs=2.0)


def test_heading_turns_the_camera_counter_clockwise(settings: RenderSettings) -> None:
    # A gate along +y is straight ahead at heading 90 and out of view at heading 0.
    course = make_course([gate((0, 20, 5), (0, 1))])
    with FpvRenderer(course, settings) as r:
        ahead = r.render_eye_image(frame([[0, 10, 5]], heading=90.0), eye=0)
        away = r.render_eye_image(frame([[0, 10, 5]], heading=0.0), eye=0)
    lo, hi = opening_run(gate_mask(ahead)[H // 2], W // 2)
    assert (lo + hi) / 2 == pytest.approx(W / 2, abs=2.5)
    assert gate_mask(away).sum() < 0.01 * W * H


def test_asymmetric_fov_moves_the_optical_axis(settings: RenderSettings) -> None:
    course = make_course([gate((20, 0, 5), (1, 0), opening=(3.0, 3.0))])
    fov = EyeFov(math.radians(-50), math.radians(35), math.radians(40), math.radians(-30))
    tl, tr, tu, td = fov.tangents
    col = W * (0 - tl) / (tr - tl)  # where the optical axis lands
    row = H * (tu - 0) / (tu - td)
    with FpvRenderer(course, settings) as r:
        img = r.render_eye_image(frame([[10, 0, 5]]), eye=0, fov=fov, pose=EyePose())
    m = gate_mask(img)
    lo, hi = opening_run(m[round(row)], round(col))
    top, bottom = opening_run(m[:, round(col)], round(row))
    assert (lo + hi) / 2 == pytest.approx(col, abs=2.0)
    assert (top + bottom) / 2 == pytest.approx(row, abs=2.0)
    assert col > W / 2 + 50  # a wider left half puts the axis right of centre


def test_near_object_has_crossed_disparity_of_the_right_size(settings: RenderSettings) -> None:
    course = make_course([gate((80, 0, 5), (1, 0))])
    dist = 2.0
    with FpvRenderer(course, settings) as r:
        left, right = r.render_stereo(frame([[0, 0, 5], [dist, 0, 5]]))
    cols = []
    for img in (left, right):
        m = agent_mask(img)
        assert m.sum() > 50
        cols.append(np.nonzero(m)[1].mean())
    disparity = cols[0] - cols[1]  # left-eye image shows a near object further right
    assert disparity > 0
    assert disparity == pytest.approx(F_PX * settings.ipd_m / dist, rel=0.1)


def test_zero_ipd_gives_identical_eyes() -> None:
    course = make_course([gate((20, 0, 5), (1, 0))])
    with FpvRenderer(course, RenderSettings(width=W, height=H, ipd_m=0.0)) as r:
        left, right = r.render_stereo(frame([[0, 0, 5], [3, 0.4, 5.2]]))
    assert np.array_equal(left, right)


def test_collected_star_is_no_longer_drawn(settings: RenderSettings) -> None:
    stars = [{"position": [10, 1, 5]}, {"position": [10, -1, 5]}]
    course = make_course([gate((60, 0, 5), (1, 0))], stars=stars)
    # star 0 is 1 m to the left (+y) at 10 m: column W/2 - F_PX / 10
    c0, c1 = round(W / 2 - F_PX / 10), round(W / 2 + F_PX / 10)

    def stars_near(img: np.ndarray, col: int) -> int:
        return int(star_mask(img)[H // 2 - 12 : H // 2 + 12, col - 12 : col + 12].sum())

    with FpvRenderer(course, settings) as r:
        both = r.render_eye_image(frame([[0, 0, 5]], n_stars=2), eye=0)
        one = r.render_eye_image(frame([[0, 0, 5]], collected=[True, False]), eye=0)
        none = r.render_eye_image(frame([[0, 0, 5]], collected=[True, True]), eye=0)
        assert r.stats.stars_drawn == 0
    assert stars_near(both, c0) > 20 and stars_near(both, c1) > 20
    assert stars_near(one, c0) == 0
    assert stars_near(one, c1) == stars_near(both, c1)
    assert star_mask(none).sum() == 0


def test_focal_agent_is_not_drawn_in_its_own_view(settings: RenderSettings) -> None:
    course = make_course([gate((40, 0, 5), (1, 0))])
    same = [[0, 0, 5], [0, 0, 5]]  # two agents at the camera position
    with FpvRenderer(course, settings) as r:
        # Another agent at the camera surrounds it: the whole view is agent-coloured ...
        full = r.render_eye_image(frame(same, focal=0), eye=0)
        assert agent_mask(full).mean() > 0.95
        # ... while the focal agent itself, at the same place, leaves the view clear.
        alone = r.render_eye_image(frame(same, focal=0, status=[0, 2]), eye=0)
        assert agent_mask(alone).sum() == 0
        swapped = r.render_eye_image(frame(same, focal=1, status=[2, 0]), eye=0)
        assert agent_mask(swapped).sum() == 0


def test_crashed_agents_are_not_drawn_disconnected_ones_are(settings: RenderSettings) -> None:
    course = make_course([gate((40, 0, 5), (1, 0))])
    pos = [[0, 0, 5], [4, 0, 5]]
    with FpvRenderer(course, settings) as r:
        seen = {
            s: agent_mask(r.render_eye_image(frame(pos, status=[0, s]), eye=0)).sum()
            for s in (0, 1, 2)
        }
    assert seen[0] > 100 and seen[1] == seen[0]
    assert seen[2] == 0


def swarm_ahead(n: int) -> np.ndarray:
    """The camera agent first, then n - 1 agents on a lattice 5-25 m ahead."""
    rng = np.random.default_rng(1)
    pts = [[0.0, 0.0, 5.0]]
    while len(pts) < n:
        pts.append([rng.uniform(5, 25), rng.uniform(-6, 6), rng.uniform(1, 10)])
    return np.array(pts)


def test_draw_calls_do_not_grow_with_agents_or_stars() -> None:
    small = make_course([gate((60, 0, 5), (1, 0))], stars=[{"position": [10, 0, 5]}])
    big = load_course("course1")
    assert len(big.stars) == 316
    calls, agent_pixels = {}, {}
    for name, course in (("small", small), ("big", big)):
        with FpvRenderer(course, RenderSettings(width=320, height=240)) as r:
            for n in (15, 500):
                img, _ = r.render_stereo(frame(swarm_ahead(n), n_stars=len(course.stars)))
                calls[name, n] = r.stats.draw_calls
                assert r.stats.eyes == 2
                assert r.stats.agents_drawn == n - 1
                assert r.stats.stars_drawn == len(course.stars)
                agent_pixels[name, n] = agent_mask(img).sum()
    assert set(calls.values()) == {2 * DRAW_CALLS_PER_EYE}
    assert agent_pixels["small", 500] > 3 * agent_pixels["small", 15] > 0


def test_render_to_texture_matches_offscreen_image(settings: RenderSettings) -> None:
    course = load_course("course1")
    fr = frame(swarm_ahead(15), n_stars=len(course.stars))
    fov, pose = settings.default_fov(), settings.default_eyes()[1]
    with FpvRenderer(course, settings) as r:
        expected = r.render_eye_image(fr, eye=1)
        with r.activate():
            tex = r.ctx.texture((W, H), 4)
            r.begin_frame(fr)
            r.render_to_texture(tex.glo, (W, H), fov, pose)
            assert r.stats.draw_calls == DRAW_CALLS_PER_EYE
            rgba = np.frombuffer(tex.read(), np.uint8).reshape(H, W, 4)[::-1]
            tex.release()
    assert np.array_equal(rgba[..., :3], expected)


def test_multisampled_targets_render_the_same_scene() -> None:
    course = make_course([gate((20, 0, 5), (1, 0))])
    s = RenderSettings(width=W, height=H, samples=4, fog_density=0.0)
    with FpvRenderer(course, s) as r:
        img = r.render_eye_image(frame([[10, 0, 5]]), eye=0)
    lo, hi = opening_run(gate_mask(img)[H // 2], W // 2)
    assert (lo + hi) / 2 == pytest.approx(W / 2, abs=2.5)


def test_course_start_view_shows_the_first_gate_and_its_stars() -> None:
    from sim.config import SimConfig
    from sim.swarm import Swarm

    course = load_course("course1")
    swarm = Swarm(course, SimConfig())
    try:
        state = swarm.initial_state(0)
    finally:
        swarm.close()
    with FpvRenderer(course, RenderSettings(width=W, height=H)) as r:
        sbs = r.render_side_by_side(FrameInput.from_state(state, np.zeros(316, bool)))
        assert r.stats.agents_drawn == 14
    assert sbs.shape == (H, 2 * W, 3)
    assert gate_mask(sbs).mean() > 0.05
    assert star_mask(sbs).sum() > 500


def test_focal_minus_one_keeps_the_previous_camera(settings: RenderSettings) -> None:
    course = make_course([gate((20, 0, 5), (1, 0))])
    with FpvRenderer(course, settings) as r:
        a = r.render_eye_image(frame([[10, 0, 5], [12, 3, 5]]), eye=0)
        b = r.render_eye_image(frame([[10, 0, 5], [12, 3, 5]], focal=-1, status=[2, 0]), eye=0)
        assert r.camera_position.tolist() == [10, 0, 5]
    assert np.array_equal(gate_mask(a), gate_mask(b))


def test_frame_input_is_validated(settings: RenderSettings) -> None:
    course = make_course([gate((20, 0, 5), (1, 0))], stars=[{"position": [10, 0, 5]}])
    with FpvRenderer(course, settings) as r:
        with pytest.raises(ValueError, match=r"pos must have shape \(N, 3\)"):
            r.begin_frame(FrameInput(np.zeros((3, 2)), np.zeros(3), 0, 0.0, np.zeros(1, bool)))
        with pytest.raises(ValueError, match="status must have shape"):
            r.begin_frame(FrameInput(np.zeros((3, 3)), np.zeros(2), 0, 0.0, np.zeros(1, bool)))
        with pytest.raises(ValueError, match=r"collected must have shape \(1,\)"):
            r.begin_frame(frame(np.zeros((3, 3)), n_stars=5))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"width": 8}, "render.width"),
        ({"height": 640.0}, "render.height"),
        ({"fps": 0}, "render.fps"),
        ({"ipd_m": 0.5}, "render.ipd_m"),
        ({"fov_h_deg": 179}, "render.fov_h_deg"),
        ({"near_m": 10.0, "far_m": 5.0}, "render.near_m"),
        ({"samples": 3}, "render.samples"),
        ({"fog_density": -1}, "render.fog_density"),
        ({"grid_m": float("nan")}, "render.grid_m"),
    ],
)
def test_settings_are_validated(kwargs: dict[str, Any], field: str) -> None:
    """Through the settings table (strict: ``640.0`` is no pixel count, NaN no size)."""
    with pytest.raises(ConfigError) as err:
        RenderSettings.from_mapping(kwargs)
    assert err.value.field == field


def test_settings_from_mapping_rejects_unknown_keys() -> None:
    assert RenderSettings.from_mapping({"width": 800, "height": 600}).size == (800, 600)
    with pytest.raises(ConfigError, match=r"render\.widht: unknown setting"):
        RenderSettings.from_mapping({"widht": 800})


def test_png_encoding_round_trips() -> None:
    import struct
    import zlib

    img = np.random.default_rng(0).integers(0, 256, size=(7, 5, 3), dtype=np.uint8)
    png = encode_png(img)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    w, h = struct.unpack(">II", png[16:24])
    assert (w, h) == (5, 7)
    idat_len = struct.unpack(">I", png[33:37])[0]
    assert png[37:41] == b"IDAT"
    raw = np.frombuffer(zlib.decompress(png[41 : 41 + idat_len]), np.uint8).reshape(7, 16)
    assert np.all(raw[:, 0] == 0)
    assert np.array_equal(raw[:, 1:].reshape(7, 5, 3), img)


def test_no_snapshot_yet_shows_the_course_from_its_start() -> None:
    course = load_course("course1")
    with FpvRenderer(course, RenderSettings(width=W, height=H)) as r:
        img = r.render_eye_image(None, eye=0)
        assert r.camera_position.tolist() == list(course.start_position)
        assert r.stats.agents_drawn == 0 and r.stats.stars_drawn == 316
        r.render_eye_image(frame(swarm_ahead(15), n_stars=316), eye=0)
        r.render_eye_image(None, eye=0)  # the previous snapshot stays on screen
        assert r.stats.agents_drawn == 14 and r.stats.draw_calls == DRAW_CALLS_PER_EYE
    assert gate_mask(img).mean() > 0.05
    assert star_mask(img).sum() > 200  # every star is still up
