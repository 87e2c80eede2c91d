"""Course model, TOML loader and validator (docs/design.md section 6).

World frame: z up, x-y horizontal. Headings are degrees counter-clockwise from +x. A course holds
the start pose, the finish plane, bounding walls (boxes), gates (a wall panel with a rectangular
opening) and stars (trigger spheres, mostly laid out as a grid across each gate opening).

Every problem in a course file raises :class:`~core.errors.CourseError` naming the file and the
field, for example ``course1.toml: gates[2].opening: expected 2 numbers, got 1``.

The shipped courses are package data in ``courses/`` (found through
:mod:`importlib.resources`, so an installed wheel has them too); a lab's own course is any file
passed by path.

The course ``id`` is a name, never a path (it names run folders and stored copies): ASCII
letters, digits, ``-``, ``_`` and ``.``, not leading with ``.``, no ``..``, at most 64 characters.
Every count and size has an upper bound (``MAX_*`` below), far above any real course and far below
what would exhaust memory or numpy: a course file is input, and input is checked.
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from core.document import DocumentError, parse_toml
from core.errors import CourseError, LogError
from core.resources import shipped_dir

log = logging.getLogger(__name__)

# The shipped courses (package data, docs/design.md section 6): a bare id like ``course1`` and the
# stored copies of edited courses (``archive/``) are looked up here.
COURSES_DIR: Path = shipped_dir("courses")

# Upper bounds of a course file: generous for any lab, small enough to be harmless.
MAX_COORD_M = 10_000.0  # |x|, |y|, |z| of every position
MAX_SIZE_M = 10_000.0  # every extent: wall sizes, gate openings and panels, star insets
MAX_RADIUS_M = 50.0  # star radii and gate thickness
MAX_ANGLE_DEG = 360.0  # |heading|, |yaw|
MAX_GATES = 100
MAX_WALLS = 500
MAX_GRID = 100  # star grid columns, and rows, per gate
MAX_STARS = 10_000  # all stars of a course
MAX_VERSION = 1_000_000
MAX_TEXT = 200  # characters of a name
COURSE_ID_RE = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]{0,63}")


def valid_course_id(cid: str) -> bool:
    """A course id is a name (see the module docstring), safe as a folder name."""
    return bool(COURSE_ID_RE.fullmatch(cid)) and ".." not in cid


@dataclass(frozen=True)
class Box:
    """A static box obstacle: centre, half extents along its local axes, yaw about +z."""

    name: str
    center: tuple[float, float, float]
    half_extents: tuple[float, float, float]
    yaw_deg: float = 0.0

    def rotation(self) -> np.ndarray:
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def contains(self, point: np.ndarray, margin: float = 0.0) -> bool:
        local = self.rotation().T @ (np.asarray(point, float) - np.asarray(self.center))
        return bool(np.all(np.abs(local) <= np.asarray(self.half_extents) + margin))

    def footprint(self, closed: bool = False) -> np.ndarray:
        """The box seen from above: its four corners in x, y (4, 2), counter-clockwise from
        the local (-x, -y) corner; with ``closed`` the first corner again at the end (5, 2), a
        closed polyline. The monitor's top view and the report's course figures draw this."""
        hx, hy, _hz = self.half_extents
        corners = np.array([[-hx, -hy, 0.0], [hx, -hy, 0.0], [hx, hy, 0.0], [-hx, hy, 0.0]])
        xy = (corners @ self.rotation().T + np.asarray(self.center))[:, :2]
        return np.vstack([xy, xy[:1]]) if closed else xy


TURN_COS = 0.7  # consecutive gates whose normals' cosine is below this (about 45 deg) are a turn


def turn_corner(a: Gate, b: Gate) -> np.ndarray | None:
    """The corner of the turn from gate ``a`` to gate ``b``: where the horizontal line out of
    ``a`` along its normal meets the line into ``b`` along its own (height: the mean of the two
    centres). None when the two are no turn (``TURN_COS``) or the lines are parallel. The
    autopilot flies through it and Fig. 3's route is drawn through it."""
    n1, n2 = np.asarray(a.normal, float), np.asarray(b.normal, float)
    if float(n1 @ n2) >= TURN_COS:
        return None
    p1, p2 = np.asarray(a.center, float), np.asarray(b.center, float)
    m = np.array([[n1[0], -n2[0]], [n1[1], -n2[1]]])
    if abs(np.linalg.det(m)) < 1e-6:
        return None
    s, _ = np.linalg.solve(m, (p2 - p1)[:2])
    x = p1 + s * n1
    return np.array([x[0], x[1], 0.5 * (p1[2] + p2[2])])


@dataclass(frozen=True)
class Gate:
    """A wall panel across the course with a rectangular opening.

    ``center`` is the opening centre; ``normal`` the horizontal traversal direction; the opening
    is ``width`` (horizontal) by ``height``; the panel spans ``panel_width`` by ``panel_height``
    around ``panel_center`` (in the same plane) and is ``thickness`` deep.
    """

    index: int
    center: tuple[float, float, float]
    normal: tuple[float, float, float]
    width: float
    height: float
    panel_center: tuple[float, float, float]
    panel_width: float
    panel_height: float
    thickness: float

    @property
    def lateral(self) -> np.ndarray:
        """Horizontal unit vector in the gate plane, to the left of the traversal direction."""
        n = np.asarray(self.normal)
        return np.array([-n[1], n[0], 0.0])

    @property
    def yaw_deg(self) -> float:
        return math.degrees(math.atan2(self.normal[1], self.normal[0]))

    def in_plane_offset(self, point: np.ndarray) -> tuple[float, float]:
        """(horizontal, vertical) offset of ``point`` from the opening centre, in the gate plane."""
        d = np.asarray(point, float) - np.asarray(self.center)
        return float(d @ self.lateral), float(d[2])

    def signed_distance(self, point: np.ndarray) -> float:
        """Distance of ``point`` along the normal from the gate plane (positive = past it)."""
        return float((np.asarray(point, float) - np.asarray(self.center)) @ np.asarray(self.normal))

    def panel_boxes(self) -> list[Box]:
        """The panel as up to four boxes around the opening (left, right, below, above)."""
        c = np.asarray(self.center)
        lat = self.lateral
        pl, pz = self.in_plane_offset(np.asarray(self.panel_center))
        p_lo, p_hi = pl - self.panel_width / 2, pl + self.panel_width / 2
        pz_lo, pz_hi = pz - self.panel_height / 2, pz + self.panel_height / 2
        o_lo, o_hi = -self.width / 2, self.width / 2
        oz_lo, oz_hi = -self.height / 2, self.height / 2
        pieces = [
            ("left", (o_hi, p_hi), (pz_lo, pz_hi)),
            ("right", (p_lo, o_lo), (pz_lo, pz_hi)),
            ("below", (o_lo, o_hi), (pz_lo, oz_lo)),
            ("above", (o_lo, o_hi), (oz_hi, pz_hi)),
        ]
        boxes = []
        for name, (l0, l1), (z0, z1) in pieces:
            if l1 - l0 <= 1e-6 or z1 - z0 <= 1e-6:
                continue
            centre = c + lat * (l0 + l1) / 2 + np.array([0.0, 0.0, (z0 + z1) / 2])
            boxes.append(
                Box(
                    name=f"gate{self.index + 1}.{name}",
                    center=(float(centre[0]), float(centre[1]), float(centre[2])),
                    half_extents=(self.thickness / 2, (l1 - l0) / 2, (z1 - z0) / 2),
                    yaw_deg=self.yaw_deg,
                )
            )
        return boxes

    def star_grid(self, columns: int, rows: int, inset: float) -> np.ndarray:
        """Star centres on a ``columns`` x ``rows`` grid across the opening, ``inset`` from its edge."""
        c = np.asarray(self.center)
        w = max(self.width - 2 * inset, 0.0)
        h = max(self.height - 2 * inset, 0.0)
        ls = np.linspace(-w / 2, w / 2, columns) if columns > 1 else np.zeros(1)
        zs = np.linspace(-h / 2, h / 2, rows) if rows > 1 else np.zeros(1)
        pts = [c + self.lateral * lv + np.array([0.0, 0.0, zv]) for zv in zs for lv in ls]
        return np.array(pts, dtype=float)


@dataclass(frozen=True)
class Course:
    """A validated course. Arrays are read-only numpy arrays."""

    id: str
    version: int
    name: str
    source: str
    start_position: tuple[float, float, float]
    start_heading_deg: float
    finish_point: tuple[float, float, float]
    finish_normal: tuple[float, float, float]
    walls: tuple[Box, ...]
    gates: tuple[Gate, ...]
    stars: np.ndarray = field(repr=False)  # (M, 3)
    star_radius: np.ndarray = field(repr=False)  # (M,)
    star_gate: np.ndarray = field(repr=False)  # (M,) gate index, -1 for free stars
    sha256: str = ""

    def obstacles(self) -> list[Box]:
        """Every static box: the bounding walls and the gate panels."""
        boxes = list(self.walls)
        for g in self.gates:
            boxes.extend(g.panel_boxes())
        return boxes

    def waypoints(self) -> np.ndarray:
        """Start, gate centres and the finish point projected in front of the last gate."""
        pts = [np.asarray(self.start_position)]
        pts += [np.asarray(g.center) for g in self.gates]
        last = pts[-1]
        n = np.asarray(self.finish_normal)
        dist = float((np.asarray(self.finish_point) - last) @ n)
        pts.append(last + n * dist)
        return np.array(pts)

    @property
    def length_m(self) -> float:
        """Length of the polyline start -> gate centres -> finish plane."""
        w = self.waypoints()
        return float(np.linalg.norm(np.diff(w, axis=0), axis=1).sum())

    @property
    def turn(self) -> str | None:
        """'left', 'right' or None: the net turn from the start heading to the last gate normal."""
        h0 = math.radians(self.start_heading_deg)
        f0 = np.array([math.cos(h0), math.sin(h0)])
        total = 0.0
        prev = f0
        for g in self.gates:
            cur = np.asarray(g.normal[:2])
            total += math.degrees(math.atan2(prev[0] * cur[1] - prev[1] * cur[0], prev @ cur))
            prev = cur
        if total > 45:
            return "left"
        if total < -45:
            return "right"
        return None

    def summary(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "version": self.version,
            "name": self.name,
            "file": self.source,
            "sha256": self.sha256,
            "gates": len(self.gates),
            "stars": len(self.stars),
            "walls": len(self.walls),
            "obstacle_boxes": len(self.obstacles()),
            "turn": self.turn,
            "length_m": round(self.length_m, 2),
            "openings_m": [[g.width, g.height] for g in self.gates],
            "gate_heights_m": [g.center[2] for g in self.gates],
        }


# ----------------------------------------------------------------------------------------------
# Loading and validation


class _Reader:
    """Typed access to a TOML table that raises CourseError naming the field."""

    def __init__(self, path: str, table: dict[str, Any], prefix: str = "") -> None:
        self.path, self.table, self.prefix = path, table, prefix
        self.used: set[str] = set()

    def _name(self, key: str) -> str:
        return f"{self.prefix}{key}"

    def error(self, key: str, message: str) -> CourseError:
        return CourseError(self.path, self._name(key), message)

    def raw(self, key: str, default: Any = ...) -> Any:
        self.used.add(key)
        if key not in self.table:
            if default is ...:
                raise self.error(key, "missing required field")
            return default
        return self.table[key]

    def number(
        self, key: str, default: Any = ..., positive: bool = False, maximum: float = MAX_COORD_M
    ) -> float:
        """A finite number with ``|v| <= maximum`` (``positive``: > 0 too)."""
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.error(key, f"expected a number, got {v!r}")
        if positive and v <= 0:
            raise self.error(key, f"must be > 0, got {v!r}")
        if abs(v) > maximum:
            raise self.error(key, f"must be within ±{maximum:g}, got {v!r}")
        return float(v)

    def integer(
        self, key: str, default: Any = ..., minimum: int | None = None, maximum: int = MAX_VERSION
    ) -> int:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(key, f"expected an integer, got {v!r}")
        if minimum is not None and v < minimum:
            raise self.error(key, f"must be >= {minimum}, got {v!r}")
        if v > maximum:
            raise self.error(key, f"must be <= {maximum}, got {v!r}")
        return v

    def string(self, key: str, default: Any = ...) -> str:
        v = self.raw(key, default)
        if not isinstance(v, str) or not v.strip():
            raise self.error(key, f"expected a non-empty string, got {v!r}")
        if len(v) > MAX_TEXT:
            raise self.error(key, f"at most {MAX_TEXT} characters, got {len(v)}")
        return v

    def vector(
        self, key: str, n: int, default: Any = ..., maximum: float = MAX_COORD_M
    ) -> tuple[float, ...]:
        """``n`` finite numbers, each with ``|x| <= maximum``."""
        v = self.raw(key, default)
        if not isinstance(v, list) or len(v) != n:
            got = len(v) if isinstance(v, list) else type(v).__name__
            raise self.error(key, f"expected {n} numbers, got {got}")
        out = []
        for i, x in enumerate(v):
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                raise self.error(f"{key}[{i}]", f"expected a number, got {x!r}")
            if abs(x) > maximum:
                raise self.error(key, f"every number must be within ±{maximum:g}, got {x!r}")
            out.append(float(x))
        return tuple(out)

    def point(self, key: str, maximum: float = MAX_COORD_M) -> tuple[float, float, float]:
        """A 3-vector (a position or a size)."""
        x, y, z = self.vector(key, 3, maximum=maximum)
        return (x, y, z)

    def table_list(self, key: str, maximum: int, required: bool = True) -> list[_Reader]:
        v = self.raw(key, ... if required else [])
        if not isinstance(v, list) or not all(isinstance(t, dict) for t in v):
            raise self.error(key, "expected an array of tables ([[...]])")
        if len(v) > maximum:
            raise self.error(key, f"at most {maximum} entries, got {len(v)}")
        return [_Reader(self.path, t, f"{self._name(key)}[{i}].") for i, t in enumerate(v)]

    def sub(self, key: str, required: bool = True) -> _Reader:
        v = self.raw(key, ... if required else {})
        if not isinstance(v, dict):
            raise self.error(key, "expected a table")
        return _Reader(self.path, v, f"{self._name(key)}.")

    def finish(self) -> None:
        unknown = sorted(set(self.table) - self.used)
        if unknown:
            raise self.error(unknown[0], "unknown field (typo?)")


def _horizontal_unit(r: _Reader, key: str) -> tuple[float, float, float]:
    v = r.vector(key, 2)
    norm = math.hypot(*v)
    if norm < 1e-9:
        raise r.error(key, "must be a non-zero horizontal direction")
    return (v[0] / norm, v[1] / norm, 0.0)


def parse_course(data: dict[str, Any], source: str = "<memory>", sha256: str = "") -> Course:
    """Validate a parsed TOML document and build the :class:`Course`."""
    r = _Reader(source, data)
    cid = r.string("id")
    if not valid_course_id(cid):
        raise r.error(
            "id",
            f"must be a name (letters, digits, '-', '_', '.' not first; no '/', no '..'), "
            f"got {cid!r}",
        )
    version = r.integer("version", minimum=1, maximum=MAX_VERSION)
    name = r.string("name", cid)
    defaults = r.sub("defaults", required=False)
    star_radius = defaults.number("star_radius", 0.5, positive=True, maximum=MAX_RADIUS_M)
    thickness = defaults.number("gate_thickness", 0.3, positive=True, maximum=MAX_RADIUS_M)
    inset = defaults.number("star_inset", 0.6, maximum=MAX_SIZE_M)
    defaults.finish()

    start = r.sub("start")
    start_pos = start.point("position")
    heading = start.number("heading_deg", maximum=MAX_ANGLE_DEG)
    start.finish()

    finish = r.sub("finish")
    finish_point = finish.point("point")
    finish_normal = _horizontal_unit(finish, "normal")
    finish.finish()

    walls: list[Box] = []
    for w in r.table_list("walls", MAX_WALLS):
        size = w.point("size", maximum=MAX_SIZE_M)
        if min(size) <= 0:
            raise w.error("size", "every extent must be > 0")
        walls.append(
            Box(
                name=w.string("name", f"wall{len(walls) + 1}"),
                center=w.point("center"),
                half_extents=(size[0] / 2, size[1] / 2, size[2] / 2),
                yaw_deg=w.number("yaw_deg", 0.0, maximum=MAX_ANGLE_DEG),
            )
        )
        w.finish()

    gates: list[Gate] = []
    star_pts: list[np.ndarray] = []
    star_rad: list[float] = []
    star_gate: list[int] = []
    gate_tables = r.table_list("gates", MAX_GATES)
    if not gate_tables:
        raise r.error("gates", "a course needs at least one gate")
    for i, g in enumerate(gate_tables):
        opening = g.vector("opening", 2, maximum=MAX_SIZE_M)
        if min(opening) <= 0:
            raise g.error("opening", "width and height must be > 0")
        panel_size = g.vector("panel_size", 2, maximum=MAX_SIZE_M)
        gate = Gate(
            index=i,
            center=g.point("center"),
            normal=_horizontal_unit(g, "normal"),
            width=opening[0],
            height=opening[1],
            panel_center=g.point("panel_center"),
            panel_width=panel_size[0],
            panel_height=panel_size[1],
            thickness=g.number("thickness", thickness, positive=True, maximum=MAX_RADIUS_M),
        )
        pl, pz = gate.in_plane_offset(np.asarray(gate.panel_center))
        if (
            abs(pl) + gate.width / 2 > gate.panel_width / 2 + 1e-9
            or abs(pz) + gate.height / 2 > gate.panel_height / 2 + 1e-9
        ):
            raise g.error("opening", "the opening must lie inside the panel")
        if abs(gate.signed_distance(np.asarray(gate.panel_center))) > 1e-6:
            raise g.error("panel_center", "must lie in the gate plane through the opening centre")
        if gate.center[2] - gate.height / 2 < 0:
            raise g.error("center", "the opening reaches below the ground (z < 0)")
        grid = g.raw("stars", None)
        if grid is not None:
            sg = g.sub("stars")
            cols = sg.integer("columns", minimum=1, maximum=MAX_GRID)
            rows = sg.integer("rows", minimum=1, maximum=MAX_GRID)
            g_inset = sg.number("inset", inset, maximum=MAX_SIZE_M)
            rad = sg.number("radius", star_radius, positive=True, maximum=MAX_RADIUS_M)
            sg.finish()
            if len(star_pts) + cols * rows > MAX_STARS:
                raise g.error("stars", f"a course holds at most {MAX_STARS} stars")
            pts = gate.star_grid(cols, rows, g_inset)
            star_pts.extend(pts)
            star_rad.extend([rad] * len(pts))
            star_gate.extend([i] * len(pts))
        g.finish()
        gates.append(gate)

    listed = r.table_list("stars", MAX_STARS, required=False)
    if len(star_pts) + len(listed) > MAX_STARS:
        raise r.error("stars", f"a course holds at most {MAX_STARS} stars")
    for s in listed:
        star_pts.append(np.asarray(s.point("position")))
        star_rad.append(s.number("radius", star_radius, positive=True, maximum=MAX_RADIUS_M))
        gi = s.integer("gate", 0, minimum=0) - 1 if "gate" in s.table else -1
        if gi >= len(gates):
            raise s.error("gate", f"no gate {gi + 1} in this course")
        star_gate.append(gi)
        s.finish()
    r.finish()

    stars = np.array(star_pts, dtype=float).reshape(-1, 3)
    radii = np.array(star_rad, dtype=float)
    sgate = np.array(star_gate, dtype=np.int16)
    for a in (stars, radii, sgate):
        a.setflags(write=False)
    return Course(
        id=cid,
        version=version,
        name=name,
        source=source,
        start_position=start_pos,
        start_heading_deg=heading,
        finish_point=finish_point,
        finish_normal=finish_normal,
        walls=tuple(walls),
        gates=tuple(gates),
        stars=stars,
        star_radius=radii,
        star_gate=sgate,
        sha256=sha256,
    )


def load_course(path: str | Path) -> Course:
    """Load and validate a course file; a bare name like ``course1`` is a shipped course
    (:data:`COURSES_DIR`) unless a file of that name exists."""
    import hashlib

    p = Path(path)
    if not p.exists() and not p.suffix and (COURSES_DIR / f"{p.name}.toml").exists():
        p = COURSES_DIR / f"{p.name}.toml"
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise CourseError(str(p), "<file>", f"cannot read: {exc.strerror or exc}") from exc
    try:
        data = parse_toml(raw)
    except DocumentError as exc:
        raise CourseError(str(p), "<toml>", str(exc)) from exc
    return parse_course(data, source=str(p), sha256=hashlib.sha256(raw).hexdigest())


# ----------------------------------------------------------------------------------------------
# The course a recorded run was flown on


class RunCourseError(LogError):
    """The course of a recorded run cannot be used: not found, another course, or changed."""


class RunCourseNotFound(RunCourseError):
    """No course file named by the run's ``meta.json`` can be read."""


class RunCourseChanged(RunCourseError):
    """The course file differs from the one the run was flown on (another sha256)."""

    def __init__(self, message: str, path: str, recorded_sha256: str, found_sha256: str) -> None:
        self.path = path
        self.recorded_sha256 = recorded_sha256
        self.found_sha256 = found_sha256
        super().__init__(message)


def _meta_text(value: object) -> str | None:
    return value if isinstance(value, str) and value else None


def recorded_course(meta: Mapping[str, object]) -> tuple[str | None, str | None, list[str]]:
    """What ``meta.json`` says about a run's course: its id, its sha256 and where to look for it
    (files first, then ids). ``course`` is the id (``study.running.runs``, ``simulate``, ``demo``) or,
    in older folders, a summary dict (``file``/``path``/``id``/``sha256``); ``course_file``,
    ``course_path``, ``course_id`` and ``course_sha256`` sit beside it."""
    ref = meta.get("course")
    ref_d: Mapping[str, object] = ref if isinstance(ref, Mapping) else {}
    ref_s = _meta_text(ref)
    cid = _meta_text(ref_d.get("id")) or ref_s or _meta_text(meta.get("course_id"))
    sha = _meta_text(ref_d.get("sha256")) or _meta_text(meta.get("course_sha256"))
    files = [ref_d.get("file"), ref_d.get("path"), meta.get("course_file"), meta.get("course_path")]
    ids = [ref_d.get("id"), ref_s, meta.get("course_id")]
    where: list[str] = []
    for c in (*files, *ids):
        text = _meta_text(c)
        if text is not None and text not in where:
            where.append(text)
    return cid, sha, where


def _candidate_paths(where: str, run_dir: Path | None) -> list[str]:
    paths = [where]
    p = Path(where)
    if not p.is_absolute():
        # Relative names are relative to the checkout: ``courses/course1.toml`` (subfolders
        # kept), the layout now and before the courses first moved into the package, and
        # ``courses/course1.toml`` in folders recorded while they lived in ``sim``; last, the
        # bare file name among the shipped courses.
        paths.append(str(COURSES_DIR.parent / p))
        if len(p.parts) > 1 and p.parts[0] == "courses":
            paths.append(str(COURSES_DIR.joinpath(*p.parts[1:])))
        if len(p.parts) > 2 and p.parts[:2] == ("sim", "courses"):
            paths.append(str(COURSES_DIR.joinpath(*p.parts[2:])))
        paths.append(str(COURSES_DIR / p.name))
        if run_dir is not None:
            paths.append(str(Path(run_dir) / p))
    return paths


def _stored_copy(course_id: str | None, sha256: str) -> Course | None:
    """A shipped course file (:data:`COURSES_DIR`, subfolders included, say ``archive/``) whose
    sha256 is ``sha256`` and whose id is ``course_id``."""
    import hashlib

    for path in sorted(COURSES_DIR.rglob("*.toml")):
        try:
            if hashlib.sha256(path.read_bytes()).hexdigest() != sha256:
                continue
            course = load_course(path)
        except (CourseError, OSError):
            continue
        if course_id is None or course.id == course_id:
            return course
    return None


def find_run_course(
    meta: Mapping[str, object],
    run_dir: Path | str | None = None,
    *,
    course: str | Path | None = None,
    allow_changed: bool = False,
) -> Course:
    """The course a recorded run was flown on, by the one rule every reader of a run follows
    (render, replay, metrics, the report).

    ``course`` is a course the caller names explicitly (``render --course``); otherwise the
    files and ids in ``meta.json`` are tried (:func:`recorded_course`), files first. A course
    with another id than the recorded one is never used. When ``meta.json`` records a sha256
    (every run since the field was added does):

    * a file with that sha256 is the course, wherever it was found;
    * if the file found has changed since the run (another sha256), a copy among the shipped
      courses (``courses/``, subfolders included) with the recorded sha256 and id is used
      instead (keep the old version there, say in ``courses/archive/``, when a course is
      edited);
    * otherwise :class:`RunCourseChanged` is raised, naming the file and both hashes: metrics,
      gate errors and replays of a run must not silently use geometry it was not flown on.
      ``allow_changed`` (``render --allow-changed-course``, the replay's override, for an
      exploratory look only; the metrics never pass it) uses the changed file with a warning.

    A run whose ``meta.json`` records no sha256 gets the first course found. Raises
    :class:`RunCourseNotFound` when no course can be read, and :class:`RunCourseError` when the
    explicit ``course`` is another course than the run's."""
    rd = Path(run_dir) if run_dir is not None else None
    where_run = str(rd) if rd is not None else "the run"
    cid, sha, where = recorded_course(meta)
    if course is not None:
        found = load_course(course)  # an explicit course that cannot be read is its own error
        if cid is not None and found.id != cid:
            raise RunCourseError(
                f"{where_run}: the run was flown on course {cid!r}, not {found.id!r}"
            )
    else:
        found = _recorded_course_file(where, rd, cid, sha, where_run)
    if _same_version(found, sha):
        return found
    return _flown_version(found, cid or found.id, sha or "", where_run, allow_changed)


def _same_version(course: Course, sha: str | None) -> bool:
    """``course`` is the version the run was flown on (or either sha256 is unknown)."""
    return not sha or not course.sha256 or course.sha256 == sha


def _recorded_course_file(
    where: Sequence[str], rd: Path | None, cid: str | None, sha: str | None, where_run: str
) -> Course:
    """The course the names in ``meta.json`` lead to (:func:`find_run_course`): the first one
    of the flown version, else the first of the right id (a changed file); RunCourseNotFound
    when none can be read."""
    tried: list[str] = []
    changed: Course | None = None
    for name in where:
        found = _resolve_name(name, rd, cid, tried)
        if found is None:
            continue
        if _same_version(found, sha):
            return found
        changed = changed or found
    if changed is None:
        looked = ", ".join(where) if where else "meta.json names no course"
        other = f"; other courses: {', '.join(tried)}" if tried else ""
        raise RunCourseNotFound(f"{where_run}: the run's course cannot be found ({looked}){other}")
    return changed


def _resolve_name(name: str, rd: Path | None, cid: str | None, tried: list[str]) -> Course | None:
    """The first readable course file ``name`` leads to whose id is ``cid`` (any id when that is
    None); a readable one of another id is noted in ``tried``."""
    for path in _candidate_paths(name, rd):
        try:
            found = load_course(path)
        except (CourseError, OSError):
            continue
        if cid is not None and found.id != cid:
            tried.append(f"{found.source} (course {found.id!r})")
            continue
        return found
    return None


def _flown_version(
    changed: Course, cid: str, sha: str, where_run: str, allow_changed: bool
) -> Course:
    """For a course file that changed since the run: the shipped copy with the recorded sha256,
    else ``changed`` itself with ``allow_changed`` (a warning), else RunCourseChanged."""
    stored = _stored_copy(cid, sha)
    if stored is not None:
        log.info(
            "%s: using %s, the copy of the course the run was flown on", where_run, stored.source
        )
        return stored
    message = (
        f"{where_run}: course file {changed.source} has changed since the run was flown "
        f"(sha256 now {changed.sha256}, recorded {sha}) and {COURSES_DIR} holds no copy with the "
        "recorded sha256"
    )
    if not allow_changed:
        raise RunCourseChanged(message, changed.source, sha, changed.sha256)
    log.warning("%s; using it anyway (allow_changed), for a look only", message)
    return changed
