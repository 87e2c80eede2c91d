"""FPV camera geometry: eye field-of-view angles, eye poses, projection and view matrices.

Pure numpy, no OpenGL, so the headset adapter and the tests share it with the renderer.

Conventions
-----------
* World frame: z up, x-y horizontal, headings in degrees counter-clockwise from +x.
* The *head* frame of the FPV camera follows OpenXR's VIEW space: x right, y up, z backwards (the
  camera looks along -z). It sits at the focal agent with -z along the FPV heading and y along
  world +z, so :func:`head_to_world` maps head x to ``heading_vectors(h)[1]`` (right), head y to
  world +z and head -z to ``heading_vectors(h)[0]`` (forward).
* An :class:`EyePose` is an eye's pose in the head frame, exactly what ``xrLocateViews`` returns
  in VIEW space (position in metres, orientation quaternion x, y, z, w).
* An :class:`EyeFov` holds OpenXR's four angles in radians: ``angle_left`` and ``angle_down``
  are negative for a view centred on the optical axis; the projection may be asymmetric.
* Matrices are 4x4 float64 numpy arrays acting on column vectors; OpenGL wants the transpose
  (column-major) when uploaded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.errors import ConfigError

_HALF_PI = math.pi / 2


@dataclass(frozen=True)
class EyeFov:
    """Field-of-view angles of one eye (radians), as ``XrFovf`` gives them."""

    angle_left: float
    angle_right: float
    angle_up: float
    angle_down: float

    def __post_init__(self) -> None:
        for name in ("angle_left", "angle_right", "angle_up", "angle_down"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"fov.{name}", f"must be a finite number of radians, got {v!r}")
            if not -_HALF_PI < v < _HALF_PI:
                raise ConfigError(f"fov.{name}", f"must lie in (-pi/2, pi/2), got {v!r}")
        if not self.angle_left < self.angle_right:
            raise ConfigError("fov.angle_left", "must be smaller than angle_right")
        if not self.angle_down < self.angle_up:
            raise ConfigError("fov.angle_down", "must be smaller than angle_up")

    @classmethod
    def symmetric(cls, horizontal_deg: float, aspect: float) -> EyeFov:
        """A centred view ``horizontal_deg`` wide; the vertical angle follows from ``aspect``
        (width / height) so that pixels are square."""
        if not 1.0 <= horizontal_deg <= 170.0:
            raise ConfigError("fov_h_deg", f"must be in [1, 170] degrees, got {horizontal_deg!r}")
        if not aspect > 0:
            raise ConfigError("aspect", f"must be > 0, got {aspect!r}")
        th = math.tan(math.radians(horizontal_deg) / 2)
        av = math.atan(th / aspect)
        ah = math.radians(horizontal_deg) / 2
        return cls(-ah, ah, av, -av)

    @property
    def tangents(self) -> tuple[float, float, float, float]:
        """tan of (left, right, up, down)."""
        return (
            math.tan(self.angle_left),
            math.tan(self.angle_right),
            math.tan(self.angle_up),
            math.tan(self.angle_down),
        )


@dataclass(frozen=True)
class EyePose:
    """One eye's pose in the head frame (OpenXR VIEW space: x right, y up, z back)."""

    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)  # x, y, z, w

    @classmethod
    def offset(cls, x_m: float) -> EyePose:
        """An eye displaced ``x_m`` to the right of the head centre, looking straight ahead."""
        return cls(position=(float(x_m), 0.0, 0.0))

    def matrix(self) -> np.ndarray:
        """Eye-to-head transform."""
        m = np.eye(4)
        m[:3, :3] = quat_to_matrix(self.orientation)
        m[:3, 3] = self.position
        return m


def quat_to_matrix(q: tuple[float, float, float, float]) -> np.ndarray:
    """Rotation matrix of a quaternion given as (x, y, z, w); normalises it first."""
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n < 1e-12:
        return np.eye(3)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def projection_matrix(fov: EyeFov, near: float, far: float) -> np.ndarray:
    """OpenGL clip-space projection (depth -1..1) of an asymmetric frustum."""
    if not 0 < near < far:
        raise ConfigError("near_m", f"need 0 < near < far, got near={near!r}, far={far!r}")
    tl, tr, tu, td = fov.tangents
    w, h = tr - tl, tu - td
    m = np.zeros((4, 4))
    m[0, 0] = 2.0 / w
    m[0, 2] = (tr + tl) / w
    m[1, 1] = 2.0 / h
    m[1, 2] = (tu + td) / h
    m[2, 2] = -(far + near) / (far - near)
    m[2, 3] = -2.0 * far * near / (far - near)
    m[3, 2] = -1.0
    return m


def head_to_world(position: np.ndarray, heading_deg: float) -> np.ndarray:
    """Head-to-world transform of the FPV camera at ``position`` looking along ``heading_deg``."""
    h = math.radians(heading_deg)
    c, s = math.cos(h), math.sin(h)
    forward = np.array([c, s, 0.0])
    right = np.array([s, -c, 0.0])
    up = np.array([0.0, 0.0, 1.0])
    m = np.eye(4)
    m[:3, 0] = right
    m[:3, 1] = up
    m[:3, 2] = -forward
    m[:3, 3] = np.asarray(position, dtype=float)
    return m


def rigid_inverse(m: np.ndarray) -> np.ndarray:
    """Inverse of a rotation + translation transform."""
    r = m[:3, :3]
    out = np.eye(4)
    out[:3, :3] = r.T
    out[:3, 3] = -r.T @ m[:3, 3]
    return out
