"""Stereo first-person-view renderer of a course and the swarm (OpenGL 3.3 core, moderngl).

What it draws: the course obstacles (the ``floor`` box as grid-lined ground, the other walls,
the ``ceiling``, gate panels around their openings: every box of :meth:`Course.obstacles`), the
stars that have not been collected, every agent that has not crashed except the focal agent, the
finish (a chequered band on the floor and under the ceiling with a faint translucent curtain
between them, across the corridor at the finish plane: :func:`finish_span`), and a sky with a
ground plane behind everything. No timer, score or status overlay (paper II-C: the
participants saw only the FPV). The camera sits at the focal agent and looks along the FPV
heading, z up (:mod:`sim.camera`).

Draw calls per eye are constant (``DRAW_CALLS_PER_EYE``): one instanced call for all boxes, one for
all stars (a per-instance visibility flag hides collected ones), one for all agents (a flag hides
the crashed and the focal one), one full-screen call for sky and ground, and one for the finish
(static geometry, drawn last with blending because its curtain is translucent). ``stats`` counts the
calls actually issued.

Public API
----------
``RenderSettings``   validated resolution, frame rate, IPD, field of view, fog...
``FrameInput``       one snapshot: pos (N, 3), status (N,), focal, heading_deg,
                     collected (M,) bool -- plain arrays, so threads can hand over a copy
                     (defined in :mod:`sim.frames`, which interpolates them between ticks).
``FpvRenderer(course, settings, ctx=None)``
    ``ctx=None`` creates and owns an offscreen context (EGL on Linux, Mesa llvmpipe works);
    :meth:`FpvRenderer.attach_current` uses the context current in this thread (Qt, headset).
    ``render_stereo(frame) -> (left, right)``: two (H, W, 3) uint8 RGB images, top row first.
    ``render_side_by_side(frame)``, ``render_eye_image(frame, eye)``.
    ``begin_frame(frame)`` then ``render_to_texture(texture_id, size, fov, pose)`` per eye (or
    ``render_eye(fbo, fov, pose)``): draw into swapchain images.
    ``release()`` frees the GL objects (and the context when owned).
    ``activate()``: ``with renderer.activate():`` makes an owned context current (re-entrant).

A renderer and its context belong to the thread that created them (an owned context may move to
another thread: it is made current around every call).
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import sys
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from importlib import resources
from typing import Any, cast

import moderngl
import numpy as np

from core.config import from_table
from core.errors import ConfigError
from core.kinds import AgentStatus
from sim.camera import EyeFov, EyePose, head_to_world, projection_matrix, rigid_inverse
from sim.course import Box, Course
from sim.frames import FrameInput

log = logging.getLogger(__name__)

DRAW_CALLS_PER_EYE = 5  # boxes, stars, agents, background, finish

# Colours (sRGB, as displayed). Hues are far apart so tests can tell the classes apart.
SKY_ZENITH = (0.36, 0.56, 0.86)
SKY_HORIZON = (0.78, 0.86, 0.95)
GROUND = (0.42, 0.52, 0.38)
WALL = (0.62, 0.62, 0.66)
CEILING = (0.80, 0.85, 0.92)
GATE = (0.90, 0.36, 0.10)
STAR = (1.00, 0.84, 0.15)
AGENT = (0.15, 0.55, 1.00)
FINISH_LIGHT = (0.96, 0.96, 0.96)  # the chequer of the finish: grey-free, unlike walls and sky
FINISH_DARK = (0.08, 0.08, 0.08)
FINISH_CELL_M = 0.75  # chequer square
FINISH_BAND_M = 1.5  # depth of the floor band, height of the band under the ceiling
FINISH_CURTAIN_ALPHA = 0.16  # the curtain across the corridor: seen, but not hiding what is behind
FINISH_FALLBACK_HALF_WIDTH_M = 10.0  # no wall beside the finish point (test courses)
FINISH_FALLBACK_HEIGHT_M = 12.0  # no ceiling above it


# ----------------------------------------------------------------------------------------------
# Settings and per-frame input


@dataclass(frozen=True)
class RenderSettings:
    """Per-eye resolution, frame rate and the look of the FPV. Validated on construction."""

    width: int = 640  # px per eye (offscreen images and the mirror; a headset uses its own)
    height: int = 480
    fps: float = 30.0  # target rate of the desktop output; a headset is paced by its runtime
    ipd_m: float = 0.063  # interpupillary distance without a headset (a headset reports its own)
    fov_h_deg: float = 90.0  # horizontal field of view of the symmetric default projection
    near_m: float = 0.05
    far_m: float = 600.0
    samples: int = 0  # MSAA samples of the offscreen targets: 0, 2, 4 or 8
    fog_density: float = 0.004  # 1/m, exponential distance fog towards the horizon colour
    grid_m: float = 2.0  # spacing of the grid lines on the ground and the walls
    agent_radius_m: float = 0.15  # drawn radius of a drone
    star_scale: float = 0.7  # drawn star radius as a fraction of its trigger radius

    def __post_init__(self) -> None:
        def number(name: str) -> float:
            return float(getattr(self, name))

        for name in ("width", "height"):
            v = getattr(self, name)
            if not 16 <= v <= 8192:
                raise ConfigError(f"render.{name}", f"must be an integer in [16, 8192], got {v!r}")
        if not 1.0 <= number("fps") <= 240.0:
            raise ConfigError("render.fps", f"must be in [1, 240] Hz, got {self.fps!r}")
        if not 0.0 <= number("ipd_m") <= 0.1:
            raise ConfigError("render.ipd_m", f"must be in [0, 0.1] m, got {self.ipd_m!r}")
        if not 10.0 <= number("fov_h_deg") <= 170.0:
            raise ConfigError("render.fov_h_deg", f"must be in [10, 170], got {self.fov_h_deg!r}")
        if not 0.0 < number("near_m") < number("far_m"):
            raise ConfigError("render.near_m", "need 0 < near_m < far_m")
        if self.samples not in (0, 2, 4, 8):
            raise ConfigError("render.samples", f"must be 0, 2, 4 or 8, got {self.samples!r}")
        if not number("fog_density") >= 0.0:
            raise ConfigError("render.fog_density", "must be >= 0")
        for name in ("grid_m", "agent_radius_m", "star_scale"):
            if not number(name) > 0.0:
                raise ConfigError(f"render.{name}", f"must be > 0, got {getattr(self, name)!r}")

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> RenderSettings:
        """Build from a config table; unknown keys raise ConfigError naming them."""
        return from_table(cls, dict(data), "render")

    @property
    def size(self) -> tuple[int, int]:
        return self.width, self.height

    def default_fov(self) -> EyeFov:
        """The symmetric per-eye field of view used without a headset."""
        return EyeFov.symmetric(self.fov_h_deg, self.width / self.height)

    def default_eyes(self) -> tuple[EyePose, EyePose]:
        """Left and right eye, ``ipd_m`` apart, looking straight ahead."""
        return EyePose.offset(-self.ipd_m / 2), EyePose.offset(self.ipd_m / 2)


@dataclass
class RenderStats:
    """Counts of the last frame (``begin_frame`` resets them)."""

    draw_calls: int = 0  # GL draw calls issued since begin_frame
    eyes: int = 0
    agents_drawn: int = 0
    stars_drawn: int = 0

    @property
    def draw_calls_per_eye(self) -> float:
        return self.draw_calls / self.eyes if self.eyes else 0.0


# ----------------------------------------------------------------------------------------------
# The finish


def _ray_to_box(origin: np.ndarray, direction: np.ndarray, box: Box) -> float | None:
    """Distance along ``direction`` (unit) from ``origin`` to ``box`` (slab test in the box's
    axes); None when the ray misses it or starts inside it."""
    rot = box.rotation()
    o = rot.T @ (origin - np.asarray(box.center, dtype=float))
    d = rot.T @ direction
    h = np.asarray(box.half_extents, dtype=float)
    t_near, t_far = -math.inf, math.inf
    for k in range(3):
        if abs(d[k]) < 1e-12:
            if abs(o[k]) > h[k]:
                return None
            continue
        t1, t2 = (-h[k] - o[k]) / d[k], (h[k] - o[k]) / d[k]
        t_near, t_far = max(t_near, min(t1, t2)), min(t_far, max(t1, t2))
    if t_far < t_near or t_near <= 0.0:
        return None
    return float(t_near)


def _nearest_wall(course: Course, origin: np.ndarray, direction: np.ndarray) -> float | None:
    hits = [t for b in course.walls if (t := _ray_to_box(origin, direction, b)) is not None]
    return min(hits) if hits else None


def finish_span(course: Course) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Where the finish plane crosses the corridor: the horizontal segment ``(a, b)`` (x, y of
    each end) between the nearest walls either side of the finish point, and the heights
    ``(z0, z1)`` of the floor and the ceiling above it. The course file gives only a point and a
    normal (an infinite plane); the monitor and the FPV draw this finite piece of it."""
    p = np.asarray(course.finish_point, dtype=float)
    n = np.asarray(course.finish_normal, dtype=float)
    lateral = np.array([-n[1], n[0], 0.0])
    lateral /= max(float(np.linalg.norm(lateral)), 1e-12)
    ends = []
    for sign in (1.0, -1.0):
        t = _nearest_wall(course, p, sign * lateral)
        ends.append(p + sign * lateral * (FINISH_FALLBACK_HALF_WIDTH_M if t is None else t))
    down = _nearest_wall(course, p, np.array([0.0, 0.0, -1.0]))
    z0 = float(p[2] - down) if down is not None else 0.0
    up = _nearest_wall(course, p, np.array([0.0, 0.0, 1.0]))
    z1 = float(p[2] + up) if up is not None else z0 + FINISH_FALLBACK_HEIGHT_M
    return ends[0][:2].copy(), ends[1][:2].copy(), z0, z1


def _finish_mesh(course: Course) -> np.ndarray:
    """The finish as a triangle list (position 3f, chequer uv 2f, alpha 1f): an opaque band on
    the floor across the corridor, one under the ceiling, and a translucent curtain between."""
    a2, b2, z0, z1 = finish_span(course)
    n = np.asarray(course.finish_normal, dtype=float)
    n = n / max(float(np.linalg.norm(n)), 1e-12)
    a, b = np.array([*a2, 0.0]), np.array([*b2, 0.0])
    lat = b - a
    width = float(np.linalg.norm(lat))
    lat = lat / max(width, 1e-12)
    up = np.array([0.0, 0.0, 1.0])
    band = min(FINISH_BAND_M, 0.25 * max(z1 - z0, 0.0))
    lift = 0.02  # above the floor and below the ceiling: no depth fighting with them

    def quad(origin: np.ndarray, du: np.ndarray, dv: np.ndarray, alpha: float) -> list[list[float]]:
        lu, lv = float(np.linalg.norm(du)), float(np.linalg.norm(dv))
        corners = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
        return [[*(origin + u * du + v * dv), u * lu, v * lv, alpha] for u, v in corners]

    along = n * band
    tris = quad(a + up * (z0 + lift) - along / 2, lat * width, along, 1.0)  # floor band
    tris += quad(a + up * (z1 - lift - band), lat * width, up * band, 1.0)  # under the ceiling
    tris += quad(
        a + up * (z0 + lift), lat * width, up * (z1 - z0 - band - 2 * lift), FINISH_CURTAIN_ALPHA
    )
    return np.array(tris, dtype="f4")


# ----------------------------------------------------------------------------------------------
# Meshes


def _cube() -> tuple[np.ndarray, np.ndarray]:
    """Unit cube [-1, 1]^3: 24 vertices (position, normal), 36 indices, outward winding."""
    verts: list[list[float]] = []
    idx: list[int] = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            u = np.zeros(3)
            u[(axis + 1) % 3] = 1.0
            v = np.cross(n, u)
            base = len(verts)
            for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = n + a * u + b * v
                verts.append([*p, *n])
            idx += [base, base + 1, base + 2, base, base + 2, base + 3]
    return np.array(verts, dtype="f4"), np.array(idx, dtype="i4")


def _icosphere(subdivisions: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Unit sphere: vertices (position = normal), triangle indices."""
    t = (1.0 + 5.0**0.5) / 2.0
    pts = [
        (-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0),
        (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
        (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1),
    ]  # fmt: skip
    faces = [
        (0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11),
        (1, 5, 9), (5, 11, 4), (11, 10, 2), (10, 7, 6), (7, 1, 8),
        (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9),
        (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1),
    ]  # fmt: skip
    vs = [np.array(p, float) / np.linalg.norm(p) for p in pts]

    def mid(a: int, b: int, cache: dict[tuple[int, int], int]) -> int:
        key = (min(a, b), max(a, b))
        if key not in cache:
            m = vs[a] + vs[b]
            vs.append(m / np.linalg.norm(m))
            cache[key] = len(vs) - 1
        return cache[key]

    for _ in range(subdivisions):
        cache: dict[tuple[int, int], int] = {}
        new = []
        for a, b, c in faces:
            ab, bc, ca = mid(a, b, cache), mid(b, c, cache), mid(c, a, cache)
            new += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = new
    v = np.array(vs, dtype="f4")
    return np.hstack([v, v]).astype("f4"), np.array(faces, dtype="i4").ravel()


def _star(points: int = 5, inner: float = 0.45) -> np.ndarray:
    """A flat star of radius 1 in the local x-z plane, facing local +y (stars are billboards
    turned towards the camera), as a triangle list (position, normal)."""
    outline = []
    for k in range(2 * points):
        r = 1.0 if k % 2 == 0 else inner
        a = math.pi / 2 + k * math.pi / points
        outline.append((r * math.cos(a), r * math.sin(a)))
    tris: list[list[float]] = []
    m = len(outline)
    for k in range(m):
        (x0, z0), (x1, z1) = outline[k], outline[(k + 1) % m]
        # on screen local x is right and local z up: counter-clockwise in the x-z plane
        tris += [[0, 0, 0, 0, 1, 0], [x0, 0, z0, 0, 1, 0], [x1, 0, z1, 0, 1, 0]]
    return np.array(tris, dtype="f4")


# ----------------------------------------------------------------------------------------------
# Shaders (GLSL 3.30 core): files in sim/shaders, shipped as package data

SHADER_PACKAGE = "sim"
SHADER_FOLDER = "shaders"
SHADER_PROGRAMS = ("box", "star", "agent", "finish", "background")
_INCLUDE = "#include "


def _shader_file(name: str) -> str:
    node = resources.files(SHADER_PACKAGE) / SHADER_FOLDER / name
    try:
        return node.read_text(encoding="utf-8")
    except (FileNotFoundError, NotADirectoryError) as exc:
        raise ConfigError(
            f"{SHADER_PACKAGE}/{SHADER_FOLDER}/{name}",
            "the shader is not installed with the package (check package-data)",
        ) from exc


@functools.cache
def shader_source(name: str) -> str:
    """The GLSL text of ``sim/shaders/<name>`` (read through :mod:`importlib.resources`, so a
    wheel finds it as well as a checkout), with each ``#include "<file>"`` line replaced by that
    file's text (one level: the fragment shaders share ``common.glsl``, which includes nothing).

    Raises :class:`~core.errors.ConfigError` naming the file when it is not installed."""
    lines = []
    for line in _shader_file(name).splitlines(keepends=True):
        if not line.startswith(_INCLUDE):
            lines.append(line)
            continue
        included = line[len(_INCLUDE) :].strip().strip('"')
        text = _shader_file(included)
        if any(x.startswith(_INCLUDE) for x in text.splitlines()):
            raise ConfigError(f"{SHADER_FOLDER}/{included}", "an included shader includes nothing")
        lines.append(text)
    return "".join(lines)


def program_sources(program: str) -> tuple[str, str]:
    """(vertex, fragment) GLSL of one of :data:`SHADER_PROGRAMS`."""
    return shader_source(f"{program}.vert"), shader_source(f"{program}.frag")


# ----------------------------------------------------------------------------------------------


def create_offscreen_context() -> moderngl.Context:
    """A standalone OpenGL >= 3.3 context: EGL first on Linux (works headless with Mesa), the
    platform default elsewhere."""
    errors = []
    backends: list[str | None] = ["egl", None] if sys.platform.startswith("linux") else [None]
    for backend in backends:
        try:
            # Any: moderngl's stubs type each keyword setting as a dict.
            settings: dict[str, Any] = {"backend": backend} if backend else {}
            return moderngl.create_standalone_context(require=330, **settings)
        except Exception as exc:  # noqa: BLE001 - glcontext raises bare Exception types
            errors.append(f"{backend or 'default'}: {exc}")
    raise RuntimeError("cannot create an OpenGL 3.3 context (" + "; ".join(errors) + ")")


def _material(box: Box) -> tuple[tuple[float, float, float], float]:
    name = box.name.lower()
    if name == "floor":
        return GROUND, 0.35
    if name == "ceiling":
        return CEILING, 0.12
    if name.startswith("gate"):
        return GATE, 0.10
    return WALL, 0.22


def _f4(m: np.ndarray) -> bytes:
    """A matrix as column-major float32 bytes (OpenGL's layout)."""
    return np.ascontiguousarray(m.T, dtype="f4").tobytes()


def _uniform(prog: moderngl.Program, name: str) -> moderngl.Uniform:
    """A program's uniform (moderngl's ``prog[name]`` is typed as any of its members)."""
    return cast(moderngl.Uniform, prog[name])


def _set_depth_mask(ctx: moderngl.Context, on: bool) -> None:
    """Depth writes on or off (``Context.depth_mask`` exists since moderngl 5.9 but is missing
    from its type stubs)."""
    ctx.depth_mask = on  # type: ignore[attr-defined]


class FpvRenderer:
    """Renders the FPV of one course; see the module docstring."""

    def __init__(
        self,
        course: Course,
        settings: RenderSettings | None = None,
        ctx: moderngl.Context | None = None,
    ) -> None:
        self.course = course
        self.settings = settings or RenderSettings()
        self._owns_ctx = ctx is None
        self.ctx = ctx if ctx is not None else create_offscreen_context()
        self.stats = RenderStats()
        # Seconds spent in each group of draw calls (boxes, stars, agents, sky and ground,
        # finish), each finished on its own: a benchmark sets it to {} (it costs a glFinish a
        # call); None, the default, times nothing.
        self.profile: dict[str, float] | None = None
        self._camera = np.asarray(course.start_position, dtype=float)
        self._heading = float(course.start_heading_deg)
        self._fbos: dict[tuple[int, int, int], moderngl.Framebuffer] = {}
        self._offscreen: dict[tuple[int, int], tuple[moderngl.Framebuffer, ...]] = {}
        self._released = False
        self._depth = 0
        with self.activate():
            self._build()
            info = self.ctx.info
            #: GL_RENDERER and GL_VERSION of the context, e.g. "llvmpipe (LLVM 15.0.6, 256 bits)"
            self.gl_renderer = str(info.get("GL_RENDERER", "?"))
            self.gl_version = str(info.get("GL_VERSION", "?"))
        self.stats.stars_drawn = self._n_stars  # every star is up until a snapshot says otherwise
        log.debug(
            "FPV renderer on %s (%s): %d boxes, %d stars",
            self.gl_renderer,
            self.gl_version,
            self._n_boxes,
            self._n_stars,
        )

    @classmethod
    def attach_current(cls, course: Course, settings: RenderSettings | None = None) -> FpvRenderer:
        """A renderer on the OpenGL context current in this thread (Qt, an OpenXR session).

        Each call wraps the current context afresh with moderngl's own loader (WGL, EGL or GLX):
        a plain ``create_context()`` returns moderngl's process-wide default context after the
        first call, and on an EGL context (the headset's, Qt on Wayland) falls back to GLX
        detection, which fails ("glXGetCurrentContext: cannot detect OpenGL context")."""
        from _moderngl import DefaultLoader  # type: ignore[import-untyped]

        return cls(
            course, settings, ctx=moderngl.create_context(require=330, context=DefaultLoader())
        )

    # ------------------------------------------------------------------------------------------
    @contextlib.contextmanager
    def activate(self) -> Iterator[None]:
        """Make an owned context current for a ``with`` block (re-entrant: only the outermost
        block switches contexts, because leaving one releases the context). A no-op for a
        context supplied by the caller, which the caller keeps current."""
        if not self._owns_ctx or self._depth:
            self._depth += 1
            try:
                yield
            finally:
                self._depth -= 1
            return
        self._depth = 1
        with self.ctx:
            try:
                yield
            finally:
                self._depth = 0

    def _program(self, name: str) -> moderngl.Program:
        vertex, fragment = program_sources(name)
        return self.ctx.program(vertex_shader=vertex, fragment_shader=fragment)

    def _build(self) -> None:
        ctx = self.ctx
        s = self.settings
        self._box_prog = self._program("box")
        self._star_prog = self._program("star")
        self._agent_prog = self._program("agent")
        self._bg_prog = self._program("background")
        self._finish_prog = self._program("finish")

        # Boxes: static instance data.
        boxes = self.course.obstacles()
        self._n_boxes = len(boxes)
        inst = np.zeros((max(1, len(boxes)), 12), dtype="f4")
        for i, b in enumerate(boxes):
            color, grid = _material(b)
            yaw = math.radians(b.yaw_deg)
            inst[i] = [*b.center, *b.half_extents, math.cos(yaw), math.sin(yaw), *color, grid]
        self._box_data = inst
        self._box_order: np.ndarray | None = None
        cube_v, cube_i = _cube()
        self._cube_vbo = ctx.buffer(cube_v.tobytes())
        self._cube_ibo = ctx.buffer(cube_i.tobytes())
        self._box_inst = ctx.buffer(inst.tobytes())
        self._box_vao = ctx.vertex_array(
            self._box_prog,
            [
                (self._cube_vbo, "3f 3f", "in_pos", "in_normal"),
                (self._box_inst, "3f 3f 2f 4f/i", "i_center", "i_half", "i_rot", "i_color"),
            ],
            index_buffer=self._cube_ibo,
        )

        # Stars: static centres and radii, a per-frame visibility flag.
        self._n_stars = len(self.course.stars)
        m = max(1, self._n_stars)
        star_inst = np.zeros((m, 4), dtype="f4")
        if self._n_stars:
            star_inst[:, :3] = self.course.stars
            star_inst[:, 3] = self.course.star_radius
        self._star_vbo = ctx.buffer(_star().tobytes())
        self._star_inst = ctx.buffer(star_inst.tobytes())
        self._star_vis = ctx.buffer(np.ones(m, dtype="f4").tobytes())  # all up at the start
        self._star_vao = ctx.vertex_array(
            self._star_prog,
            [
                (self._star_vbo, "3f 3f", "in_pos", "in_normal"),
                (self._star_inst, "4f/i", "i_star"),
                (self._star_vis, "1f/i", "i_visible"),
            ],
        )

        # Agents: a per-frame (position, visible) buffer, grown when needed.
        sph_v, sph_i = _icosphere(0)
        self._sphere_vbo = ctx.buffer(sph_v.tobytes())
        self._sphere_ibo = ctx.buffer(sph_i.tobytes())
        self._agent_capacity = 0
        self._agent_inst: moderngl.Buffer | None = None
        self._agent_vao: moderngl.VertexArray | None = None
        self._n_agents = 0
        self._ensure_agent_capacity(16)

        # Background: one full-screen triangle.
        tri = np.array([[-1, -1], [3, -1], [-1, 3]], dtype="f4")
        self._bg_vbo = ctx.buffer(tri.tobytes())
        self._bg_vao = ctx.vertex_array(self._bg_prog, [(self._bg_vbo, "2f", "in_ndc")])

        # Finish: static bands and curtain, one non-instanced call.
        self._finish_vbo = ctx.buffer(_finish_mesh(self.course).tobytes())
        self._finish_vao = ctx.vertex_array(
            self._finish_prog, [(self._finish_vbo, "3f 2f 1f", "in_pos", "in_uv", "in_alpha")]
        )

        sun = np.array([0.35, 0.25, 0.9])
        sun /= np.linalg.norm(sun)
        fog_color = SKY_HORIZON
        for prog in (
            self._box_prog,
            self._star_prog,
            self._agent_prog,
            self._bg_prog,
            self._finish_prog,
        ):
            self._set(prog, "u_sun", tuple(sun))
            self._set(prog, "u_fog_color", fog_color)
            self._set(prog, "u_fog", s.fog_density)
            self._set(prog, "u_grid", s.grid_m)
        self._set(self._star_prog, "u_color", STAR)
        self._set(self._star_prog, "u_scale", s.star_scale)
        self._set(self._agent_prog, "u_color", AGENT)
        self._set(self._agent_prog, "u_radius", s.agent_radius_m)
        self._set(self._bg_prog, "u_zenith", SKY_ZENITH)
        self._set(self._bg_prog, "u_horizon", SKY_HORIZON)
        self._set(self._bg_prog, "u_ground", GROUND)
        self._set(self._finish_prog, "u_light", FINISH_LIGHT)
        self._set(self._finish_prog, "u_dark", FINISH_DARK)
        self._set(self._finish_prog, "u_cell", FINISH_CELL_M)

    @staticmethod
    def _set(prog: moderngl.Program, name: str, value: Any) -> None:
        """Set a uniform if the linker kept it (unused uniforms are optimised away)."""
        if name in prog:
            _uniform(prog, name).value = value

    def _ensure_agent_capacity(self, n: int) -> None:
        if n <= self._agent_capacity:
            return
        cap = max(n, 2 * self._agent_capacity, 16)
        if self._agent_vao is not None:
            self._agent_vao.release()
        if self._agent_inst is not None:
            self._agent_inst.release()
        self._agent_inst = self.ctx.buffer(reserve=cap * 16)
        self._agent_vao = self.ctx.vertex_array(
            self._agent_prog,
            [
                (self._sphere_vbo, "3f 3f", "in_pos", "in_normal"),
                (self._agent_inst, "4f/i", "i_agent"),
            ],
            index_buffer=self._sphere_ibo,
        )
        self._agent_capacity = cap

    # ------------------------------------------------------------------------------------------
    def _validate(self, frame: FrameInput) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pos = np.asarray(frame.pos, dtype=float)
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise ValueError(f"pos must have shape (N, 3), got {pos.shape}")
        status = np.asarray(frame.status)
        if status.shape != (len(pos),):
            raise ValueError(f"status must have shape ({len(pos)},), got {status.shape}")
        collected = np.asarray(frame.collected, dtype=bool)
        if collected.shape != (self._n_stars,):
            raise ValueError(
                f"collected must have shape ({self._n_stars},) for course "
                f"{self.course.id!r}, got {collected.shape}"
            )
        if not math.isfinite(frame.heading_deg):
            raise ValueError(f"heading_deg must be finite, got {frame.heading_deg!r}")
        return pos, status, collected

    def begin_frame(self, frame: FrameInput | None) -> None:
        """Upload one snapshot (once for both eyes) and reset :attr:`stats`.

        ``None`` keeps the scene of the previous frame (or the course start)."""
        prev = self.stats
        self.stats = RenderStats(agents_drawn=prev.agents_drawn, stars_drawn=prev.stars_drawn)
        if frame is None:
            return
        pos, status, collected = self._validate(frame)
        focal = int(frame.focal)
        visible = status != AgentStatus.CRASHED
        if 0 <= focal < len(pos):
            visible = visible.copy()
            visible[focal] = False
            if status[focal] != AgentStatus.CRASHED and np.all(np.isfinite(pos[focal])):
                self._camera = pos[focal].copy()
        self._heading = float(frame.heading_deg)
        visible &= np.all(np.isfinite(pos), axis=1)
        with self.activate():
            n = len(pos)
            self._ensure_agent_capacity(n)
            data = np.zeros((n, 4), dtype="f4")
            data[:, :3] = np.nan_to_num(pos)
            data[:, 3] = visible
            assert self._agent_inst is not None
            self._agent_inst.write(data.tobytes())
            self._n_agents = n
            if self._n_stars:
                self._star_vis.write((~collected).astype("f4").tobytes())
            self._sort_boxes()
        self.stats.agents_drawn = int(visible.sum())
        self.stats.stars_drawn = int((~collected).sum())

    def _sort_boxes(self) -> None:
        """Order the box instances near to far from the camera (distance to the closest point of
        each box), so the depth test rejects hidden fragments before they are shaded."""
        if self._n_boxes < 2:
            return
        d = self._box_data
        rel = self._camera - d[:, 0:3]
        c, s = d[:, 6], d[:, 7]
        local = np.column_stack(
            [c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]]
        )
        outside = np.maximum(np.abs(local) - d[:, 3:6], 0.0)
        order = np.argsort(np.einsum("ij,ij->i", outside, outside), kind="stable")
        if self._box_order is None or not np.array_equal(order, self._box_order):
            self._box_inst.write(np.ascontiguousarray(d[order]).tobytes())
            self._box_order = order

    @property
    def camera_position(self) -> np.ndarray:
        return self._camera.copy()

    def _draw(self, vao: moderngl.VertexArray, instances: int = 1, part: str = "") -> None:
        if instances <= 0:
            return
        profile = self.profile
        if profile is None:
            vao.render(moderngl.TRIANGLES, instances=instances)
        else:  # each call finished on its own, so its time is its own (benchmarks only)
            self.ctx.finish()
            t0 = time.perf_counter()
            vao.render(moderngl.TRIANGLES, instances=instances)
            self.ctx.finish()
            profile[part] = profile.get(part, 0.0) + time.perf_counter() - t0
        self.stats.draw_calls += 1

    def render_eye(self, fbo: moderngl.Framebuffer, fov: EyeFov, eye: EyePose) -> None:
        """Draw the current frame for one eye into ``fbo`` (its whole viewport)."""
        s = self.settings
        ctx = self.ctx
        with self.activate():
            eye_to_world = head_to_world(self._camera, self._heading) @ eye.matrix()
            view = rigid_inverse(eye_to_world)
            proj = projection_matrix(fov, s.near_m, s.far_m)
            viewproj = _f4(proj @ view)
            eye_pos = tuple(float(v) for v in eye_to_world[:3, 3])
            fbo.use()
            ctx.viewport = (0, 0, *fbo.size)
            ctx.disable(moderngl.BLEND)
            ctx.enable(moderngl.DEPTH_TEST)
            ctx.depth_func = "<"
            ctx.clear(0.0, 0.0, 0.0, 1.0, depth=1.0)
            progs = (self._box_prog, self._star_prog, self._agent_prog, self._finish_prog)
            for prog in (*progs, self._bg_prog):
                self._set(prog, "u_eye", eye_pos)
            for prog in progs:
                _uniform(prog, "u_viewproj").write(viewproj)
            self._set(self._star_prog, "u_right", tuple(float(v) for v in eye_to_world[:3, 0]))

            ctx.enable(moderngl.CULL_FACE)
            self._draw(self._box_vao, self._n_boxes, "boxes")
            self._draw(self._star_vao, self._n_stars, "stars")
            ctx.disable(moderngl.CULL_FACE)  # agents are two-sided (a camera inside one sees it)
            assert self._agent_vao is not None
            self._draw(self._agent_vao, self._n_agents, "agents")
            # Sky and ground last, on the far plane: only uncovered pixels are shaded.
            ctx.depth_func = "<="
            _set_depth_mask(ctx, False)
            _uniform(self._bg_prog, "u_tan").value = fov.tangents
            _uniform(self._bg_prog, "u_eye_rot").write(_f4(eye_to_world[:3, :3]))
            self._draw(self._bg_vao, 1, "sky and ground")
            # The finish after the sky: its curtain is blended over whatever is behind it
            # (depth-tested, not depth-written), so what lies beyond must be drawn already.
            ctx.depth_func = "<"
            ctx.enable(moderngl.BLEND)
            ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
            self._draw(self._finish_vao, 1, "finish")
            ctx.disable(moderngl.BLEND)
            _set_depth_mask(ctx, True)
            self.stats.eyes += 1

    def framebuffer_for_texture(self, texture: int, size: tuple[int, int]) -> moderngl.Framebuffer:
        """A framebuffer (with a depth buffer) around an external colour texture, cached."""
        key = (int(texture), int(size[0]), int(size[1]))
        fbo = self._fbos.get(key)
        if fbo is None:
            with self.activate():
                wh = (int(size[0]), int(size[1]))
                tex = self.ctx.external_texture(int(texture), wh, 4, 0, "f1")
                depth = self.ctx.depth_renderbuffer(wh)
                fbo = self.ctx.framebuffer(color_attachments=[tex], depth_attachment=depth)
            self._fbos[key] = fbo
        return fbo

    def render_to_texture(
        self, texture: int, size: tuple[int, int], fov: EyeFov, eye: EyePose
    ) -> None:
        """Draw the current frame for one eye into a GL texture (an OpenXR swapchain image)."""
        self.render_eye(self.framebuffer_for_texture(texture, size), fov, eye)

    # ------------------------------------------------------------------------------------------
    def _targets(self, size: tuple[int, int]) -> tuple[moderngl.Framebuffer, ...]:
        """(draw, read) framebuffers for offscreen rendering at ``size``."""
        t = self._offscreen.get(size)
        if t is None:
            ctx = self.ctx
            samples = self.settings.samples
            if samples:
                resolve = ctx.framebuffer(color_attachments=[ctx.renderbuffer(size, 4)])
                draw = ctx.framebuffer(
                    color_attachments=[ctx.renderbuffer(size, 4, samples=samples)],
                    depth_attachment=ctx.depth_renderbuffer(size, samples=samples),
                )
                t = (draw, resolve)
            else:
                draw = ctx.framebuffer(
                    color_attachments=[ctx.renderbuffer(size, 4)],
                    depth_attachment=ctx.depth_renderbuffer(size),
                )
                t = (draw,)
            self._offscreen[size] = t
        return t

    def _read(self, fbo: moderngl.Framebuffer) -> np.ndarray:
        w, h = fbo.size
        raw = fbo.read(components=3, alignment=1)
        return np.frombuffer(raw, dtype=np.uint8).reshape(h, w, 3)[::-1].copy()

    def render_eye_image(
        self,
        frame: FrameInput | None,
        eye: int = 0,
        fov: EyeFov | None = None,
        pose: EyePose | None = None,
    ) -> np.ndarray:
        """One eye (0 left, 1 right) as an (H, W, 3) uint8 RGB image, top row first."""
        with self.activate():
            self.begin_frame(frame)
            return self._render_image(eye, fov, pose)

    def _render_image(self, eye: int, fov: EyeFov | None, pose: EyePose | None) -> np.ndarray:
        s = self.settings
        targets = self._targets(s.size)
        self.render_eye(targets[0], fov or s.default_fov(), pose or s.default_eyes()[eye])
        if len(targets) == 2:
            self.ctx.copy_framebuffer(targets[1], targets[0])
        return self._read(targets[-1])

    def render_stereo(
        self,
        frame: FrameInput | None,
        fovs: tuple[EyeFov, EyeFov] | None = None,
        poses: tuple[EyePose, EyePose] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Both eyes as (H, W, 3) uint8 RGB images (left, right)."""
        s = self.settings
        fovs = fovs or (s.default_fov(), s.default_fov())
        poses = poses or s.default_eyes()
        with self.activate():
            self.begin_frame(frame)
            left = self._render_image(0, fovs[0], poses[0])
            right = self._render_image(1, fovs[1], poses[1])
        return left, right

    def render_side_by_side(self, frame: FrameInput | None) -> np.ndarray:
        """The stereo pair as one (H, 2W, 3) image, left eye on the left."""
        left, right = self.render_stereo(frame)
        return np.concatenate([left, right], axis=1)

    def release(self) -> None:
        """Free the GL objects (and the context if this renderer created it). Idempotent."""
        if self._released:
            return
        self._released = True
        with self.activate():
            for fbo in self._fbos.values():
                for a in fbo.color_attachments:
                    a.release()
                if fbo.depth_attachment is not None:
                    fbo.depth_attachment.release()
                fbo.release()
            self._fbos.clear()
            for targets in self._offscreen.values():
                for fbo in targets:
                    for a in fbo.color_attachments:
                        a.release()
                    if fbo.depth_attachment is not None:
                        fbo.depth_attachment.release()
                    fbo.release()
            self._offscreen.clear()
            for obj in (
                self._box_vao,
                self._star_vao,
                self._agent_vao,
                self._bg_vao,
                self._finish_vao,
                self._finish_vbo,
                self._cube_vbo,
                self._cube_ibo,
                self._box_inst,
                self._star_vbo,
                self._star_inst,
                self._star_vis,
                self._sphere_vbo,
                self._sphere_ibo,
                self._agent_inst,
                self._bg_vbo,
                self._box_prog,
                self._star_prog,
                self._agent_prog,
                self._bg_prog,
                self._finish_prog,
            ):
                if obj is not None:
                    obj.release()
        if self._owns_ctx:
            self.ctx.release()

    def __enter__(self) -> FpvRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def encode_png(rgb: np.ndarray) -> bytes:
    """An (H, W, 3) uint8 image as PNG bytes (8-bit RGB, no dependencies beyond zlib)."""
    import struct
    import zlib

    img = np.ascontiguousarray(rgb, dtype=np.uint8)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) image, got shape {img.shape}")
    h, w, _ = img.shape
    raw = np.zeros((h, 1 + 3 * w), dtype=np.uint8)  # filter byte 0 (None) per row
    raw[:, 1:] = img.reshape(h, -1)

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(raw.tobytes(), 6))
        + chunk(b"IEND", b"")
    )
