"""Orientation maths shared by the IMU driver, the body model, the twins and the calibration plots.

Quaternions travel as ``(w, x, y, z)`` tuples (the LPMS order) and are turned into
:class:`scipy.spatial.transform.Rotation` here; :class:`TorsoInclination` turns a sensor
orientation into the sagittal and lateral torso inclinations of paper section II-B, relative to
the upright reference taken in calibration (docs/design.md section 5).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from core.errors import ConfigError
from devices.common.base import ImuSample

# ------------------------------------------------------------------------------------------------
# Torso inclination

_AXES = {"x": 0, "y": 1, "z": 2}
AXIS_NAMES = ("+x", "-x", "+y", "-y", "+z", "-z")  # the sensor axes an axis setting may name


def parse_axis(
    spec: str | tuple[float, float, float], field: str = "imu.forward_axis"
) -> np.ndarray:
    """``"+x"``, ``"-z"`` ... or a vector, as a unit vector in the sensor frame."""
    if isinstance(spec, str):
        s = spec.strip().lower()
        if len(s) != 2 or s[0] not in "+-" or s[1] not in _AXES:
            raise ConfigError(field, f"expected one of {', '.join(AXIS_NAMES)}, got {spec!r}")
        v = np.zeros(3)
        v[_AXES[s[1]]] = 1.0 if s[0] == "+" else -1.0
        return v
    v = np.asarray(spec, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) < 1e-9:
        raise ConfigError(field, f"expected a non-zero 3-vector, got {spec!r}")
    return v / np.linalg.norm(v)


def rotation_from_wxyz(q: tuple[float, float, float, float] | np.ndarray) -> Rotation:
    w, x, y, z = (float(v) for v in q)
    if not math.isfinite(w + x + y + z) or w * w + x * x + y * y + z * z < 1e-12:
        raise ValueError(f"not a usable quaternion: {tuple(q)}")
    return Rotation.from_quat([x, y, z, w])


def wxyz(rot: Rotation) -> tuple[float, float, float, float]:
    x, y, z, w = rot.as_quat()
    return (float(w), float(x), float(y), float(z))


def euler_xyz(rot: Rotation) -> tuple[float, float, float]:
    """Extrinsic x-y-z Euler angles (rad) of ``rot``, without scipy's gimbal-lock warning: at
    +-90 deg about y the first angle is set to zero (any split gives the same rotation)."""
    m = rot.as_matrix()
    s = -float(m[2, 0])
    if abs(s) > 1.0 - 1e-12:
        return 0.0, math.copysign(math.pi / 2, s), math.atan2(-float(m[0, 1]), float(m[1, 1]))
    return (
        math.atan2(float(m[2, 1]), float(m[2, 2])),
        math.asin(s),
        math.atan2(float(m[1, 0]), float(m[0, 0])),
    )


def sample_rotation(sample: ImuSample) -> Rotation:
    """The sensor-to-world rotation of a sample (quaternion, else Euler x-y-z extrinsic)."""
    if sample.quat_wxyz is not None:
        return rotation_from_wxyz(sample.quat_wxyz)
    if sample.euler_rad is not None:
        return Rotation.from_euler("xyz", sample.euler_rad)
    raise ValueError("IMU sample carries no orientation")


class TorsoInclination:
    """Sagittal (theta, + forward) and lateral (phi, + right) torso inclination in degrees.

    At the neutral orientation the torso is upright: the spine direction in the sensor frame is
    the world's up axis seen from the sensor. ``forward_axis`` is the sensor axis that points out
    of the chest (default ``+z``: an LPMS-B2 strapped flat on the sternum, label outwards); its
    part perpendicular to the spine gives the forward direction, and right = forward x up. For a
    sensor orientation R the spine is ``u = R u_s`` in the world frame and

        theta = atan2(u . f0, u . z),  phi = atan2(u . r0, u . z)

    with ``f0``, ``r0`` the horizontal forward and right directions at neutral (the chair stays
    fixed, paper section II-C). :meth:`orientation` is the exact inverse for |angles| < 90 deg.
    """

    def __init__(
        self,
        neutral: Rotation | tuple[float, float, float, float],
        forward_axis: str | tuple[float, float, float] = "+z",
    ) -> None:
        rn = neutral if isinstance(neutral, Rotation) else rotation_from_wxyz(neutral)
        self.neutral = rn
        self.forward_axis = forward_axis
        up_s = rn.inv().apply([0.0, 0.0, 1.0])
        f_s = parse_axis(forward_axis)
        f_s = f_s - (f_s @ up_s) * up_s
        norm = float(np.linalg.norm(f_s))
        if norm < 0.3:
            raise ConfigError(
                "imu.forward_axis",
                f"{forward_axis!r} is nearly vertical at the neutral pose; name the sensor axis "
                "that points out of the chest",
            )
        f_s /= norm
        self._up_s = up_s
        f0 = rn.apply(f_s)
        f0[2] = 0.0  # already horizontal up to rounding
        self._f0 = f0 / np.linalg.norm(f0)
        self._z = np.array([0.0, 0.0, 1.0])
        self._r0 = np.cross(self._f0, self._z)
        self._neutral_wxyz = wxyz(rn)
        # The same vectors as plain floats for the per-sample paths (arithmetic on numpy
        # scalars is several times slower than on floats, and gives the same bits).
        self._up_t = tuple(float(v) for v in up_s)
        self._f0_t = tuple(float(v) for v in self._f0)
        self._r0_t = tuple(float(v) for v in self._r0)

    def __call__(self, rot: Rotation | tuple[float, float, float, float]) -> tuple[float, float]:
        if isinstance(rot, Rotation):
            ux, uy, uz = (float(v) for v in rot.apply(self._up_s))
        else:
            # The per-sample path (100 Hz): rotate the spine axis by the quaternion directly,
            # the same result as Rotation.apply without building a Rotation object.
            ux, uy, uz = _qrotate(rot, self._up_t)
        f0, r0 = self._f0_t, self._r0_t
        theta = math.degrees(math.atan2(ux * f0[0] + uy * f0[1] + uz * f0[2], uz))
        phi = math.degrees(math.atan2(ux * r0[0] + uy * r0[1] + uz * r0[2], uz))
        return theta, phi

    def of_sample(self, sample: ImuSample) -> tuple[float, float]:
        if sample.quat_wxyz is not None:
            return self(sample.quat_wxyz)
        return self(sample_rotation(sample))

    def orientation_wxyz(
        self, theta_deg: float, phi_deg: float, twist_deg: float = 0.0
    ) -> tuple[float, float, float, float]:
        """The quaternion (w, x, y, z) of :meth:`orientation`, computed without building
        Rotation objects (synthetic participants call it every tick)."""
        if not (abs(theta_deg) < 89.0 and abs(phi_deg) < 89.0):
            raise ValueError("inclinations must be within +-89 degrees")
        tt, tp = math.tan(math.radians(theta_deg)), math.tan(math.radians(phi_deg))
        f0, r0 = self._f0_t, self._r0_t
        ux, uy = tt * f0[0] + tp * r0[0], tt * f0[1] + tp * r0[1]  # f0, r0 are horizontal
        norm = math.sqrt(ux * ux + uy * uy + 1.0)
        ux, uy = ux / norm, uy / norm
        s = math.hypot(ux, uy)  # |z x u| = sin(tilt); the axis z x u = (-uy, ux, 0) / s
        if s < 1e-12:
            tilt = (1.0, 0.0, 0.0, 0.0)
        else:
            half = 0.5 * math.asin(min(1.0, s))
            k = math.sin(half) / s
            tilt = (math.cos(half), -uy * k, ux * k, 0.0)
        half_twist = 0.5 * math.radians(twist_deg)
        twist = (math.cos(half_twist), 0.0, 0.0, math.sin(half_twist))
        return _qmul(_qmul(tilt, twist), self._neutral_wxyz)

    def orientation(self, theta_deg: float, phi_deg: float, twist_deg: float = 0.0) -> Rotation:
        """A sensor orientation with these inclinations (``twist`` turns about the spine)."""
        return rotation_from_wxyz(self.orientation_wxyz(theta_deg, phi_deg, twist_deg))


def _qrotate(
    q: tuple[float, float, float, float] | np.ndarray, v: np.ndarray | tuple[float, ...]
) -> tuple[float, float, float]:
    """Rotate vector ``v`` by the (w, x, y, z) quaternion ``q`` (normalised here)."""
    w, x, y, z = (float(c) for c in q)
    n2 = w * w + x * x + y * y + z * z
    if not math.isfinite(n2) or n2 < 1e-12:
        raise ValueError(f"not a usable quaternion: {tuple(q)}")
    inv = 1.0 / math.sqrt(n2)
    w, x, y, z = w * inv, x * inv, y * inv, z * inv
    vx, vy, vz = float(v[0]), float(v[1]), float(v[2])
    # v' = v + w t + q_vec x t, with t = 2 q_vec x v
    tx, ty, tz = 2.0 * (y * vz - z * vy), 2.0 * (z * vx - x * vz), 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def _qmul(
    a: tuple[float, float, float, float], b: tuple[float, float, float, float]
) -> tuple[float, float, float, float]:
    """Hamilton product of two (w, x, y, z) quaternions: the rotation ``a`` after ``b``."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )
