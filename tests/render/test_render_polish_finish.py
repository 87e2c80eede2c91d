"""The finish is drawn in the FPV: a chequered band across the corridor at the finish plane (on
the floor and under the ceiling) with a translucent curtain between, in one extra draw call."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from sim.course import load_course, parse_course
from sim.render import (
    DRAW_CALLS_PER_EYE,
    FINISH_BAND_M,
    FINISH_DARK,
    FINISH_LIGHT,
    FpvRenderer,
    FrameInput,
    RenderSettings,
    finish_span,
)

pytestmark = pytest.mark.gl

W, H = 640, 480
F_PX = W / 2  # focal length in pixels of the 90-degree default field of view


def corridor(finish_x: float) -> Any:
    """A straight corridor along +x, 12 m wide (side walls at y = +-6), finish at ``finish_x``."""
    walls = [
        {"name": "left", "center": [20, 6.25, 6], "size": [40, 0.5, 12]},
        {"name": "right", "center": [20, -6.25, 6], "size": [40, 0.5, 12]},
    ]
    return parse_course(
        {
            "id": "corridor",
            "version": 1,
            "start": {"position": [0, 0, 5], "heading_deg": 0},
            "finish": {"point": [finish_x, 0, 5], "normal": [1, 0]},
            "walls": walls,
            "gates": [
                {
                    "center": [60, 0, 5],
                    "normal": [1, 0],
                    "opening": [4, 4],
                    "panel_center": [60, 0, 5],
                    "panel_size": [8, 8],
                }
            ],
            "stars": [{"position": [5, 0, 5]}],  # behind the camera: every call is issued
        }
    )


def view(course: Any) -> np.ndarray:
    pos = np.array([[10.0, 0.0, 5.0]])
    frame = FrameInput(pos, np.zeros(1, np.int8), 0, 0.0, np.zeros(len(course.stars), bool))
    with FpvRenderer(course, RenderSettings(width=W, height=H, fog_density=0.0)) as r:
        img = r.render_eye_image(frame, eye=0)
        assert r.stats.draw_calls == DRAW_CALLS_PER_EYE
    return img


def test_finish_span_runs_from_wall_to_wall() -> None:
    a, b, z0, z1 = finish_span(load_course("course1"))  # finish at (128, 62), normal +y
    assert sorted([a[0], b[0]]) == pytest.approx([120.0, 136.0])  # inner-b, outer-b faces
    assert a[1] == b[1] == pytest.approx(62.0)
    assert (z0, z1) == pytest.approx((0.0, 12.0))  # floor top, ceiling bottom
    a, b, _z0, _z1 = finish_span(corridor(20.0))
    assert sorted([a[1], b[1]]) == pytest.approx([-6.0, 6.0])


def test_the_finish_is_drawn_across_the_corridor() -> None:
    ahead = view(corridor(20.0))  # the finish 10 m in front of the camera
    behind = view(corridor(-100.0))  # the same corridor, its finish out of view
    differs = np.any(ahead != behind, axis=2)
    # Between the walls (+-6 m at 10 m: columns W/2 +- 192) the finish covers the view, from
    # the ceiling band (z = 12: row H/2 - 224) down to the floor band (z = 0: row H/2 + 160).
    half = round(F_PX * 6 / 10)
    cols = slice(W // 2 - half + 8, W // 2 + half - 8)
    assert differs[H // 2 - 200 : H // 2 + 150, cols].mean() > 0.95
    # Outside it (the side walls nearer than the finish) nothing changes: the finish is not an
    # overlay, it is depth-tested like the rest of the scene. (The floor band reaches 0.75 m
    # nearer, so it is a little wider on screen.)
    near = math.ceil(F_PX * 6 / (10 - FINISH_BAND_M / 2)) + 2
    assert not differs[:, : W // 2 - near].any()
    assert not differs[:, W // 2 + near :].any()
    # The band under the ceiling is a chequer of the two finish colours.
    band = ahead[H // 2 - 215 : H // 2 - 185, cols].reshape(-1, 3).astype(int)
    light = np.all(np.abs(band - np.array(FINISH_LIGHT) * 255) < 12, axis=1)
    dark = np.all(np.abs(band - np.array(FINISH_DARK) * 255) < 12, axis=1)
    assert light.mean() > 0.3 and dark.mean() > 0.3
    # The curtain between the bands is translucent: the far wall shows through, only tinted.
    mid_ahead = ahead[H // 2 - 40 : H // 2 + 40, cols].astype(int)
    mid_behind = behind[H // 2 - 40 : H // 2 + 40, cols].astype(int)
    tint = np.abs(mid_ahead - mid_behind).max(axis=2)
    assert 0 < np.median(tint) < 90
