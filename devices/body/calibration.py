"""Participant-specific calibration (paper section II-C): 13 poses, captured steady, and the
ranges the body mapping uses.

The poses, in the paper's order: five torso poses (neutral, maximum forward, backward, left,
right), three head-yaw poses (neutral, maximum left, right), two controller-separation poses
(minimum, maximum) and three controller-height poses (minimum, neutral, maximum).

Capturing a pose takes a window of device samples and accepts it only when it is steady: the
spread of the captured signal over the window stays below a threshold (the angle of each torso
orientation from the window's mean orientation; the peak-to-peak head yaw, separation or
height). A capture runs from the press of Capture on (:class:`CaptureAttempt`): the first steady
window whose samples all come at or after the press, so a pose asked for and captured at once
is the new posture, not the one held before it. The press is a time on the samples' clock; for
a feed without a clock :func:`press_after` takes it from what the feed held at the press, so
only samples that arrive after it count. The neutral torso pose defines the IMU orientation offset, the neutral head pose the
yaw reference psi0. :meth:`Calibration.ranges` derives the extremes and neutrals,
:meth:`CalibrationRanges.check` rejects an unusable calibration with a message naming the pose,
and :meth:`CalibrationRanges.spans` gives the spans of the paper's Table I. A calibration goes
to and from JSON (``P01/calibration.json``).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from core.angles import wrap_deg
from core.config import from_table
from core.errors import ConfigError, SwarmStudyError
from core.fsio import atomic_write_json
from devices.body.mapping_config import BodyMappingConfig
from devices.common.base import ControllerSample, HeadSample, ImuSample
from devices.model.orientation import (
    TorsoInclination,
    parse_axis,
    rotation_from_wxyz,
    sample_rotation,
    wxyz,
)

SCHEMA = 1

PoseSample = ImuSample | HeadSample | ControllerSample  # what a pose is captured from


class CalibrationError(SwarmStudyError):
    """A pose capture or a whole calibration is unusable; ``pose`` names the pose to redo."""

    def __init__(self, pose: str, message: str) -> None:
        self.pose = pose
        super().__init__(f"{pose}: {message}")


@dataclass(frozen=True)
class Pose:
    id: str
    signal: str  # "torso", "head", "separation" or "height"
    instruction: str


POSES: tuple[Pose, ...] = (
    Pose("torso_neutral", "torso", "Sit upright and relaxed: your neutral torso posture."),
    Pose("torso_forward", "torso", "Lean forward as far as is comfortable and hold."),
    Pose("torso_backward", "torso", "Lean backward as far as is comfortable and hold."),
    Pose("torso_left", "torso", "Lean to the left as far as is comfortable and hold."),
    Pose("torso_right", "torso", "Lean to the right as far as is comfortable and hold."),
    Pose("head_neutral", "head", "Look straight ahead: your neutral head orientation."),
    Pose("head_left", "head", "Turn your head to the left as far as is comfortable and hold."),
    Pose("head_right", "head", "Turn your head to the right as far as is comfortable and hold."),
    Pose("separation_min", "separation", "Bring the two controllers as close as is comfortable."),
    Pose("separation_max", "separation", "Spread the two controllers as wide as is comfortable."),
    Pose("height_min", "height", "Lower both controllers as far as is comfortable."),
    Pose("height_neutral", "height", "Hold both controllers at a relaxed, neutral height."),
    Pose("height_max", "height", "Raise both controllers as high as is comfortable."),
)
POSE_IDS: tuple[str, ...] = tuple(p.id for p in POSES)
_POSE_BY_ID = {p.id: p for p in POSES}

# Table I of the paper: calibrated spans across participants (N = 14): mean, SD, min, max.
TABLE_I: dict[str, tuple[float, float, float, float]] = {
    "sagittal_torso_deg": (56.4, 18.4, 34.2, 98.1),
    "lateral_torso_deg": (52.0, 18.0, 26.2, 81.2),
    "head_yaw_deg": (117.5, 24.7, 65.6, 138.0),
    "controller_separation_m": (1.10, 0.33, 0.70, 1.51),
    "controller_height_m": (0.77, 0.22, 0.43, 1.22),
}

# How far beyond the deadzone edge an extreme must lie; closer makes the control hypersensitive.
MARGIN_TORSO_DEG = 1.0
MARGIN_YAW_DEG = 2.0
MARGIN_HEIGHT_M = 0.01
MIN_SEPARATION_SPAN_M = 0.05


@dataclass(frozen=True)
class CaptureSettings:
    window_s: float = 1.0  # length of a capture window
    min_samples: int = 20
    max_spread_torso_deg: float = 3.0
    max_spread_head_deg: float = 4.0
    max_spread_separation_m: float = 0.03
    max_spread_height_m: float = 0.03

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not v > 0:
                raise ConfigError(f"calibration.{f.name}", f"must be a positive number, got {v!r}")

    def max_spread(self, signal: str) -> float:
        return {
            "torso": self.max_spread_torso_deg,
            "head": self.max_spread_head_deg,
            "separation": self.max_spread_separation_m,
            "height": self.max_spread_height_m,
        }[signal]


@dataclass(frozen=True)
class PoseCapture:
    """The summary of one accepted capture window."""

    pose: str
    value: float | tuple[float, float, float, float]  # quaternion (w, x, y, z) for torso poses
    spread: float  # deg for torso and head poses, m otherwise
    n: int
    t_start: float
    t_end: float

    def to_dict(self) -> dict[str, Any]:
        v = list(self.value) if isinstance(self.value, tuple) else self.value
        return {
            "pose": self.pose,
            "value": v,
            "spread": self.spread,
            "n": self.n,
            "t_start": self.t_start,
            "t_end": self.t_end,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str) -> PoseCapture:
        cap = from_table(cls, data, where)
        pose, value = cap.pose, cap.value
        if pose not in _POSE_BY_ID:
            raise ConfigError(f"{where}.pose", f"unknown pose {pose!r}")
        if (_POSE_BY_ID[pose].signal == "torso") != isinstance(value, tuple):
            raise ConfigError(
                f"{where}.value",
                "a torso pose holds a quaternion [w, x, y, z], any other one number",
            )
        if isinstance(value, tuple):
            try:
                rotation_from_wxyz(value)
            except ValueError as exc:
                raise ConfigError(f"{where}.value", str(exc)) from None
        return cap


def _rotations(samples: Sequence[ImuSample], pose: str) -> list[Any]:
    try:
        return [sample_rotation(s) for s in samples]
    except ValueError as exc:
        raise CalibrationError(pose, str(exc)) from None


def _yaws(samples: Sequence[HeadSample], pose: str) -> list[Any]:
    return [float(s.yaw_deg) for s in samples]


def _tracked(samples: Sequence[ControllerSample], pose: str) -> list[ControllerSample]:
    valid = [s for s in samples if s.left_valid and s.right_valid]
    if len(valid) < len(samples):
        raise CalibrationError(pose, "a controller lost tracking during the capture; capture again")
    return valid


def _separations(samples: Sequence[ControllerSample], pose: str) -> list[Any]:
    return [float(np.linalg.norm(np.subtract(s.right, s.left))) for s in _tracked(samples, pose)]


def _heights(samples: Sequence[ControllerSample], pose: str) -> list[Any]:
    return [0.5 * (s.left[2] + s.right[2]) for s in _tracked(samples, pose)]


@dataclass(frozen=True)
class _SignalSource:
    """The samples a pose's signal is read from (``needs``: the error when others come) and how
    the window's values are read from them."""

    kind: type
    needs: str
    values: Callable[[Sequence[Any], str], list[Any]]


_SIGNAL_SOURCES = {
    "torso": _SignalSource(ImuSample, "needs IMU samples", _rotations),
    "head": _SignalSource(HeadSample, "needs headset samples", _yaws),
    "separation": _SignalSource(ControllerSample, "needs controller samples", _separations),
    "height": _SignalSource(ControllerSample, "needs controller samples", _heights),
}


def _signal_values(signal: str, samples: Sequence[Any], pose: str) -> list[Any]:
    source = _SIGNAL_SOURCES.get(signal, _SIGNAL_SOURCES["height"])
    if not all(isinstance(s, source.kind) for s in samples):
        raise CalibrationError(pose, source.needs)
    return source.values(samples, pose)


def capture_pose(
    pose: str, samples: Sequence[PoseSample], settings: CaptureSettings | None = None
) -> PoseCapture:
    """Summarise one capture window; CalibrationError when it is too short or not steady."""
    settings = settings or CaptureSettings()
    if pose not in _POSE_BY_ID:
        raise CalibrationError(pose, "unknown pose")
    signal = _POSE_BY_ID[pose].signal
    n = len(samples)
    if n < settings.min_samples:
        raise CalibrationError(
            pose, f"only {n} samples in the window (need {settings.min_samples})"
        )
    t0, t1 = float(samples[0].t), float(samples[-1].t)
    if t1 - t0 < 0.8 * settings.window_s:
        raise CalibrationError(
            pose, f"the window covers {t1 - t0:.2f} s; hold the pose for {settings.window_s:g} s"
        )
    values = _signal_values(signal, samples, pose)
    unit = "deg" if signal in ("torso", "head") else "m"
    value: float | tuple[float, float, float, float]
    if signal == "torso":
        rots = Rotation.concatenate(values)
        mean = rots.mean()
        spread = float(np.degrees(np.max((rots * mean.inv()).magnitude())))
        value = wxyz(mean)
    elif signal == "head":
        unwrapped = np.degrees(np.unwrap(np.radians(values)))
        spread = float(np.ptp(unwrapped))
        value = wrap_deg(float(np.mean(unwrapped)))
    else:
        arr = np.asarray(values)
        spread = float(np.ptp(arr))
        value = float(arr.mean())
    limit = settings.max_spread(signal)
    if not spread <= limit:
        raise CalibrationError(
            pose,
            f"not steady: spread {spread:.3g} {unit} > {limit:g} {unit}; hold still and capture again",
        )
    return PoseCapture(pose, value, spread, n, t0, t1)


WINDOW_SLIDE_S = 0.1  # a window that is not steady: the next one starts this much later
MAX_WINDOWS_PER_OFFER = 40  # bounds the work of one offer (a backlog is worked off in turns)


def press_after(held: Sequence[PoseSample]) -> float:
    """The press of Capture on the samples' clock for a feed that has no clock: just after the
    newest sample it held at the press, so only samples that arrive after the press count
    (``-inf`` when it held none: every sample offered later arrived after the press).

    ``held`` must span at least as far back as the samples a :class:`CaptureAttempt` is then
    offered: a sample older than what was asked for at the press would count as new. (Asking
    for one window's worth at the press, a feed silent for longer than a window gave nothing,
    and the capture took a steady window from seconds before the click.)"""
    if not held:
        return -math.inf
    return math.nextafter(max(float(s.t) for s in held), math.inf)


class CaptureAttempt:
    """One press of Capture: the first steady window of samples all at or after ``since``.

    Feed it the recent samples of the pose's device (oldest first, any overlap with earlier
    offers) with :meth:`offer` as they arrive. The first window starts at the first sample at
    or after ``since`` and is complete once a sample ``window_s`` later has arrived; if it is not
    steady, the next one starts ``WINDOW_SLIDE_S`` later, and so on. :meth:`offer` returns the
    capture of the first steady window, or None while there is none yet; it never raises for a
    window that fails: the reason is kept in :attr:`last_error`, and :attr:`progress_s` says how
    much of the window under way has arrived.
    """

    def __init__(self, pose: str, since: float, settings: CaptureSettings | None = None) -> None:
        if pose not in _POSE_BY_ID:
            raise CalibrationError(pose, "unknown pose")
        self.pose = pose
        self.since = since
        self.settings = settings or CaptureSettings()
        self.start = since  # the earliest time of the window tried next
        self.last_error: CalibrationError | None = None
        self.progress_s = 0.0
        self.windows = 0  # windows tried
        self.seen = False  # a sample at or after ``since`` has arrived

    def offer(self, samples: Sequence[PoseSample]) -> PoseCapture | None:
        window_s = self.settings.window_s
        times = [float(s.t) for s in samples]
        for _ in range(MAX_WINDOWS_PER_OFFER):
            i = bisect.bisect_left(times, self.start)
            if i >= len(times):
                self.progress_s = 0.0
                return None
            self.seen = True
            t0 = times[i]
            if times[-1] < t0 + window_s:  # the window is not complete yet
                self.progress_s = times[-1] - t0
                return None
            j = bisect.bisect_right(times, t0 + window_s)
            self.windows += 1
            try:
                return capture_pose(self.pose, samples[i:j], self.settings)
            except CalibrationError as exc:
                self.last_error = exc
                self.start = t0 + WINDOW_SLIDE_S
        return None


@dataclass(frozen=True)
class CalibrationRanges:
    """The derived extremes and neutrals (paper notation in the comments)."""

    theta_minus: float  # deg, backward extreme (theta-), relative to neutral
    theta_plus: float  # deg, forward extreme (theta+)
    phi_minus: float  # deg, left extreme (phi-)
    phi_plus: float  # deg, right extreme (phi+)
    psi0: float  # deg, neutral headset yaw (tracking space, counter-clockwise)
    psi_left: float  # deg, left extreme of the head-yaw deviation (psi_L, negative)
    psi_right: float  # deg, right extreme (psi_R, positive)
    s_min: float  # m
    s_max: float  # m
    h_min: float  # m
    h0: float  # m
    h_max: float  # m
    neutral_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    forward_axis: str = "+z"

    def inclination(self) -> TorsoInclination:
        return TorsoInclination(self.neutral_wxyz, self.forward_axis)

    def check(self, config: BodyMappingConfig | None = None) -> None:
        """Reject a calibration the mapping cannot use; the error names the pose to redo."""
        if config is None:
            config = BodyMappingConfig()
        for name in (f.name for f in dataclasses.fields(self)):
            v = getattr(self, name)
            if isinstance(v, float) and not math.isfinite(v):
                raise CalibrationError(
                    _RANGE_POSE.get(name, "torso_neutral"), f"{name} is not finite"
                )
        dz, m = config.deadzone_torso_deg, MARGIN_TORSO_DEG
        torso = (
            ("torso_forward", self.theta_plus, +1, "forward lean"),
            ("torso_backward", self.theta_minus, -1, "backward lean"),
            ("torso_left", self.phi_minus, -1, "left lean"),
            ("torso_right", self.phi_plus, +1, "right lean"),
        )
        for pose, value, sign, what in torso:
            if not sign * value > dz + m:
                raise CalibrationError(
                    pose,
                    f"the {what} measures {value:+.1f} deg from neutral; it must go beyond the "
                    f"{dz:g} deg deadzone by {m:g} deg (check the IMU mounting if the sign is wrong)",
                )
        dzy, my = config.deadzone_yaw_deg, MARGIN_YAW_DEG
        for pose, value, sign, what in (
            ("head_left", self.psi_left, -1, "left head turn"),
            ("head_right", self.psi_right, +1, "right head turn"),
        ):
            if not sign * value > dzy + my:
                raise CalibrationError(
                    pose,
                    f"the {what} measures {value:+.1f} deg (+ = right); it must go beyond the "
                    f"{dzy:g} deg deadzone by {my:g} deg",
                )
        dzh, mh = config.deadzone_height_m, MARGIN_HEIGHT_M
        if not self.h_max > self.h0 + dzh + mh:
            raise CalibrationError(
                "height_max",
                f"maximum height {self.h_max:.3f} m is not beyond neutral {self.h0:.3f} m plus the "
                f"{dzh:g} m deadzone (+{mh:g} m)",
            )
        if not self.h_min < self.h0 - dzh - mh:
            raise CalibrationError(
                "height_min",
                f"minimum height {self.h_min:.3f} m is not below neutral {self.h0:.3f} m minus the "
                f"{dzh:g} m deadzone (-{mh:g} m)",
            )
        if not self.s_max > self.s_min + MIN_SEPARATION_SPAN_M:
            raise CalibrationError(
                "separation_max",
                f"maximum separation {self.s_max:.3f} m is not above the minimum {self.s_min:.3f} m "
                f"by at least {MIN_SEPARATION_SPAN_M:g} m",
            )
        if self.s_min < 0:
            raise CalibrationError("separation_min", "separation cannot be negative")

    def spans(self) -> dict[str, float]:
        """The spans of the paper's Table I: opposing excursions combined; max - min."""
        return {
            "sagittal_torso_deg": self.theta_plus - self.theta_minus,
            "lateral_torso_deg": self.phi_plus - self.phi_minus,
            "head_yaw_deg": self.psi_right - self.psi_left,
            "controller_separation_m": self.s_max - self.s_min,
            "controller_height_m": self.h_max - self.h_min,
        }

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["neutral_wxyz"] = list(self.neutral_wxyz)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CalibrationRanges:
        ranges = from_table(cls, data, "ranges")
        parse_axis(ranges.forward_axis, "ranges.forward_axis")
        return ranges


_RANGE_POSE = {
    "theta_minus": "torso_backward",
    "theta_plus": "torso_forward",
    "phi_minus": "torso_left",
    "phi_plus": "torso_right",
    "psi0": "head_neutral",
    "psi_left": "head_left",
    "psi_right": "head_right",
    "s_min": "separation_min",
    "s_max": "separation_max",
    "h_min": "height_min",
    "h0": "height_neutral",
    "h_max": "height_max",
}


@dataclass(frozen=True)
class CalibrationFile:
    """The shape of ``calibration.json`` (:meth:`Calibration.to_dict`); each pose is checked
    by :meth:`PoseCapture.from_dict`, the derived ``ranges`` and ``spans`` are derived again."""

    schema: int
    forward_axis: str = "+z"
    settings: CaptureSettings = field(default_factory=CaptureSettings)
    poses: tuple[dict[str, Any], ...] = ()
    ranges: dict[str, Any] = field(default_factory=dict)
    spans: dict[str, Any] = field(default_factory=dict)
    # The envelope a participant's record carries (study.records.participants).
    participant: str = ""
    step: str = ""
    written_at: str = ""
    synthetic: bool = False
    software_version: str = ""


@dataclass
class Calibration:
    """The captured poses of one participant (in any order; the session walks the paper's)."""

    forward_axis: str = "+z"
    captures: dict[str, PoseCapture] = field(default_factory=dict)
    settings: CaptureSettings = field(default_factory=CaptureSettings)

    def __post_init__(self) -> None:
        parse_axis(self.forward_axis)

    def capture(self, pose: str, samples: Sequence[PoseSample]) -> PoseCapture:
        """Capture ``pose`` from a window of samples; replaces an earlier capture of that pose."""
        result = capture_pose(pose, samples, self.settings)
        self.captures[pose] = result
        return result

    def record(self, capture: PoseCapture) -> None:
        """Keep a capture made elsewhere (a :class:`CaptureAttempt`); replaces an earlier one."""
        if capture.pose not in _POSE_BY_ID:
            raise CalibrationError(capture.pose, "unknown pose")
        self.captures[capture.pose] = capture

    @property
    def missing(self) -> list[str]:
        return [p for p in POSE_IDS if p not in self.captures]

    @property
    def complete(self) -> bool:
        return not self.missing

    def next_pose(self) -> Pose | None:
        for p in POSES:
            if p.id not in self.captures:
                return p
        return None

    def ranges(self) -> CalibrationRanges:
        """Derive the ranges (CalibrationError naming the first missing pose)."""
        if self.missing:
            raise CalibrationError(self.missing[0], "not captured yet")
        c = self.captures
        neutral = c["torso_neutral"].value
        assert isinstance(neutral, tuple)
        try:
            incl = TorsoInclination(neutral, self.forward_axis)
        except ConfigError as exc:
            raise CalibrationError("torso_neutral", str(exc)) from None

        def incl_of(pose: str) -> tuple[float, float]:
            q = c[pose].value
            assert isinstance(q, tuple)
            return incl(q)

        psi0 = float(c["head_neutral"].value)  # type: ignore[arg-type]
        return CalibrationRanges(
            theta_minus=incl_of("torso_backward")[0],
            theta_plus=incl_of("torso_forward")[0],
            phi_minus=incl_of("torso_left")[1],
            phi_plus=incl_of("torso_right")[1],
            psi0=psi0,
            psi_left=wrap_deg(psi0 - float(c["head_left"].value)),  # type: ignore[arg-type]
            psi_right=wrap_deg(psi0 - float(c["head_right"].value)),  # type: ignore[arg-type]
            s_min=float(c["separation_min"].value),  # type: ignore[arg-type]
            s_max=float(c["separation_max"].value),  # type: ignore[arg-type]
            h_min=float(c["height_min"].value),  # type: ignore[arg-type]
            h0=float(c["height_neutral"].value),  # type: ignore[arg-type]
            h_max=float(c["height_max"].value),  # type: ignore[arg-type]
            neutral_wxyz=neutral,
            forward_axis=self.forward_axis,
        )

    def validate(self, config: BodyMappingConfig | None = None) -> CalibrationRanges:
        """The derived ranges, checked usable for the body mapping."""
        ranges = self.ranges()
        ranges.check(config)
        return ranges

    # --------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "schema": SCHEMA,
            "forward_axis": self.forward_axis,
            "settings": dataclasses.asdict(self.settings),
            "poses": [self.captures[p].to_dict() for p in POSE_IDS if p in self.captures],
        }
        if self.complete:
            ranges = self.ranges()
            d["ranges"] = ranges.to_dict()
            d["spans"] = ranges.spans()
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Calibration:
        doc = from_table(CalibrationFile, data)
        if doc.schema != SCHEMA:
            raise ConfigError("schema", f"expected {SCHEMA}, got {doc.schema!r}")
        parse_axis(doc.forward_axis, "forward_axis")
        cal = cls(forward_axis=doc.forward_axis, settings=doc.settings)
        for i, item in enumerate(doc.poses):
            cap = PoseCapture.from_dict(item, f"poses[{i}]")
            if cap.pose in cal.captures:
                raise ConfigError(f"poses[{i}].pose", f"{cap.pose} appears twice")
            cal.captures[cap.pose] = cap
        return cal

    def save(self, path: Path) -> None:
        """Write atomically (a reader sees the old or the new file, never half of one)."""
        atomic_write_json(Path(path), self.to_dict())

    @classmethod
    def load(cls, path: Path) -> Calibration:
        import json

        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
        except FileNotFoundError as exc:
            raise ConfigError(str(path), "calibration file not found") from exc
        except json.JSONDecodeError as exc:
            raise ConfigError(str(path), f"not valid JSON ({exc})") from exc
        return cls.from_dict(data)
