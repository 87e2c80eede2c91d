"""Per-run metrics from a run folder (paper section III-C, docs/design.md section 8).

All trajectory measures use the centroid of the connected swarm (``cx, cy, cz``) between the
run's ``start`` and ``finish`` events. The centroid path is the polyline through the start point,
every logged sample strictly between start and finish, and the finish point; the gate crossing
points (``gate`` events, the centroid linearly interpolated at the gate plane) are inserted at
their crossing times, so the path splits exactly into the paper's 8 segments (start -> G1,
G1 -> G2, ..., G7 -> finish) and the segment lengths add up to the path length ``L``. Samples
with no connected agent (NaN centroid) are left out of the polyline.

* ``completion_time_s`` ``T``: finish event time minus start event time.
* ``path_length_m`` ``L``; ``mean_speed_mps`` ``L / T``.
* ``path_directness``: sum of the 8 segments' endpoint distances divided by ``L`` (paper eq. 3).
* ``excess_horizontal_m``: per segment, horizontal (x-y; the paper's x-z) path length minus the
  horizontal endpoint distance; summed over the segments. ``excess_vertical_m``: per segment, the
  total absolute height change minus the absolute height difference of the endpoints; summed.
* ``gate_error_m``: mean over the crossed gates of the in-plane distance sqrt(dh^2 + dv^2) of the
  crossing point from the gate centre (the course file named in ``meta.json``).
* ``collection_yield``: distinct stars collected / stars on the course (316 on courses 1 and 2).
* ``crashes``: crash events (agents lost); ``disconnections``: disconnect events.
* The **control window** of the command measures: the samples logged strictly after the
  ``start`` event, up to and including the first sample at or after the ``finish`` event (the
  tick that logged the finish; the last sample of a run that did not finish). The sample logged
  with the start event (t = 0) holds the swarm's initial state, logged before any input was
  delivered: counting it would add the jump from rest to the first delivered command (about 39
  on the mean E_cmd of the demo's runs, either interface). Every later sample holds the command
  delivered on its tick; samples under an input fault are kept, as the fault gate's command
  (zero velocities) is what the swarm received and the measures describe the whole
  delivered-command pipeline.
  ``samples.csv`` has no column saying whether input was delivered (``raw_*`` are optional).
* ``command_variation`` E_cmd (paper eq. 4) over the delivered commands of the window, each
  command normalised to [0, 1] over its limits (velocities [-10, 10] m/s, yaw rate [-48, 48]
  deg/s, spacing [1, 5] m): ``tau / 5 * sum ||q_{k+1} - q_k||^2 / (t_{k+1} - t_k)``, ``tau =
  t_M - t_1`` over the window.
* A command is *changing* on the interval between samples k and k+1 when
  ``|q_{k+1} - q_k| / (t_{k+1} - t_k) >= 0.10 /s``. Active control time is the time with at least
  one changing command; ``multi_dof_pct`` is the percentage of active time with at least two;
  ``co_change_pct[a-b]`` the percentage of active time with both a and b changing;
  ``change_pct[a]`` (the diagonal of the co-change matrix) the percentage of active time with a
  changing. With no active time these are undefined (None).
* **Intervals and the threshold, exactly.** ``t_{k+1} - t_k`` of two logged floats carries the
  rounding error of t itself (~1e-13 s at t = 600 s, 1e-11 of a 10 ms tick), enough to flip a
  rate that sits on the threshold (a 0.02 m/s step per 10 ms tick is exactly 0.10 /s) as t
  grows. So interval lengths are counted in whole quanta of the log's time resolution
  (``TIME_QUANTUM_S`` = 1 ms; the logger writes t in ms): ``dt = n * quantum`` with integer
  ``n``, bitwise the same for every tick of a run; times that are not on that grid fall back to
  float differences. The test is ``|dq| >= 0.10 * dt * (1 - RATE_TOLERANCE)`` (relative
  tolerance 1e-9, far above float noise in ``dq`` (~1e-13 relative) and far below the log's
  resolution of the commands (1e-4 in physical units, 5e-3 relative at the threshold)), and the
  percentages are ratios of integer quanta.

A run that did not finish has no completion time and no traversal measures (``None``); its
counts, yield, gate errors and command measures cover what was flown. A killed writer leaves a
torn last line in ``samples.csv`` or ``events.csv``; it is dropped (``truncated`` in the result).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import combinations, pairwise
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from core.errors import LogError
from core.kinds import COMMAND_COLUMNS
from sim.config import command_unit
from sim.course import Course, RunCourseNotFound
from sim.runfolder import CENTROID_COLUMNS, RunFolder, read_run
from study.records.validity import log_plausibility

log = logging.getLogger(__name__)

COMMANDS = ("fwd", "lat", "vert", "yaw", "rho")
CHANGE_THRESHOLD = 0.10  # 1/s on the normalised command
TIME_QUANTUM_S = 1e-3  # the run logger writes t in whole milliseconds
RATE_TOLERANCE = 1e-9  # relative, on the changing threshold (see the module docstring)
PAIRS: tuple[tuple[str, str], ...] = tuple(combinations(COMMANDS, 2))
PAIR_KEYS: tuple[str, ...] = tuple(f"{a}-{b}" for a, b in PAIRS)
DEFAULT_STARS = 316


@dataclass(frozen=True)
class Metric:
    """A per-run metric: ``key`` is its field of :class:`RunMetrics` and its column in
    ``runs.csv`` and ``participants.csv``; ``label`` the one name every table, figure and
    printout shows (the statistics' :class:`study.analysis.stats.Measure` takes it from here); ``unit``
    and the decimals it is printed with."""

    key: str
    label: str
    unit: str = ""
    digits: int = 2


COMMAND_LABELS: dict[str, str] = {
    "fwd": "Forward",
    "lat": "Lateral",
    "vert": "Vertical",
    "yaw": "Yaw",
    "rho": "Spacing",
}

METRICS: tuple[Metric, ...] = (
    Metric("completion_time_s", "Completion time", "s", 2),
    Metric("path_length_m", "Centroid path length", "m", 2),
    Metric("mean_speed_mps", "Mean speed", "m/s", 3),
    Metric("path_directness", "Path directness", "", 4),
    Metric("excess_horizontal_m", "Excess horizontal travel", "m", 2),
    Metric("excess_vertical_m", "Excess vertical travel", "m", 2),
    Metric("gate_error_m", "Gate-centering error", "m", 3),
    Metric("collection_yield", "Collection yield", "", 4),
    Metric("crashes", "Crash count", "", 0),
    Metric("disconnections", "Disconnection events", "", 0),
    Metric("command_variation", "Command variation E_cmd", "", 2),
    Metric("multi_dof_pct", "Multi-DOF coordination", "%", 1),
)
"""The scalar per-run metrics, in the order of the paper's section III-C."""

CO_CHANGE_COLUMNS: dict[str, str] = {k: "co_" + k.replace("-", "_") for k in PAIR_KEYS}
"""The flat column (``runs.csv``, ``participants.csv``) of each co-change pair."""

CO_CHANGE_METRICS: tuple[Metric, ...] = tuple(
    Metric(
        CO_CHANGE_COLUMNS[f"{a}-{b}"],
        f"Co-change {COMMAND_LABELS[a]}-{COMMAND_LABELS[b]}",
        "%",
        1,
    )
    for a, b in PAIRS
)
"""The 10 pairwise co-change percentages, under their flat column names."""

METRIC_BY_KEY: dict[str, Metric] = {m.key: m for m in (*METRICS, *CO_CHANGE_METRICS)}

METRIC_KEYS: tuple[str, ...] = (*(m.key for m in METRICS), "co_change_pct")
"""The keys of :meth:`RunMetrics.to_dict` (the data contract): the scalar metrics and the
co-change pairs as one dict."""


# ----------------------------------------------------------------------------------------------
# Reading a run folder (sim.runfolder: one reader for render, replay, metrics and the report)

METRIC_COLUMNS: tuple[str, ...] = ("t", *COMMAND_COLUMNS, *CENTROID_COLUMNS)
"""The ``samples.csv`` columns the metrics read (the agents' columns are not needed)."""


def load_run(run_dir: Path | str) -> RunFolder:
    """The run folder with the sample columns the metrics need (:data:`METRIC_COLUMNS`)."""
    return read_run(run_dir, METRIC_COLUMNS)


# ----------------------------------------------------------------------------------------------
# Formulas (pure functions on arrays)


def normalise_commands(u: np.ndarray) -> np.ndarray:
    """Commands in physical units -> [0, 1] over their limits (column order fwd, lat, vert, yaw,
    rho)."""
    return command_unit(u)


def interval_quanta(t: np.ndarray, quantum: float = TIME_QUANTUM_S) -> np.ndarray | None:
    """The sample intervals as integer counts of ``quantum``, or None if ``t`` is not on that
    grid (then callers use float differences)."""
    x = np.asarray(t, float) / quantum
    k = np.rint(x)
    if not len(x) or not np.all(np.abs(x - k) <= 1e-6):
        return None
    return np.diff(k.astype(np.int64))


def _intervals(t: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Interval lengths in seconds (from integer quanta where possible) and the quanta."""
    n = interval_quanta(t)
    if n is None:
        return np.diff(np.asarray(t, float)), None
    return n * TIME_QUANTUM_S, n


def command_variation(t: np.ndarray, q: np.ndarray) -> float:
    """E_cmd of the paper's eq. 4 on normalised commands ``q`` (M, 5) at times ``t`` (M,)."""
    t = np.asarray(t, float)
    q = np.asarray(q, float)
    if len(t) < 2:
        return math.nan
    dt, _ = _intervals(t)
    dq2 = (np.diff(q, axis=0) ** 2).sum(axis=1)
    ok = dt > 0
    tau = float(dt.sum())  # t_M - t_1
    return float(tau / 5.0 * (dq2[ok] / dt[ok]).sum())


@dataclass(frozen=True)
class CoChange:
    active_s: float
    multi_dof_pct: float | None
    pair_pct: dict[str, float | None]
    change_pct: dict[str, float | None]


def changing_mask(
    dq: np.ndarray, dt: np.ndarray, threshold: float = CHANGE_THRESHOLD
) -> np.ndarray:
    """Which commands change on each interval: ``|dq| / dt >= threshold``, tested as
    ``|dq| >= threshold * dt`` with a relative tolerance of ``RATE_TOLERANCE`` (see the module
    docstring), so a rate exactly on the threshold counts however long the run is."""
    limit = threshold * np.asarray(dt, float) * (1.0 - RATE_TOLERANCE)
    return np.abs(np.asarray(dq, float)) >= limit[:, None]


def co_change(t: np.ndarray, q: np.ndarray, threshold: float = CHANGE_THRESHOLD) -> CoChange:
    """Multi-DOF coordination and pairwise co-change (percent of active control time)."""
    t = np.asarray(t, float)
    q = np.asarray(q, float)
    empty = CoChange(0.0, None, dict.fromkeys(PAIR_KEYS), dict.fromkeys(COMMANDS))
    if len(t) < 2:
        return empty
    dt, quanta = _intervals(t)
    ok = dt > 0
    changing = changing_mask(np.diff(q, axis=0)[ok], dt[ok], threshold)
    # Durations as integer quanta where possible: the percentages are then exact ratios.
    weight = quanta[ok] if quanta is not None else dt[ok]
    n_changing = changing.sum(axis=1)
    active = weight[n_changing >= 1].sum()
    if active <= 0:
        return empty

    def pct(mask: np.ndarray) -> float:
        return float(100 * weight[mask].sum().item() / active.item())

    pairs: dict[str, float | None] = {}
    for (a, b), key in zip(PAIRS, PAIR_KEYS, strict=True):
        ia, ib = COMMANDS.index(a), COMMANDS.index(b)
        pairs[key] = pct(changing[:, ia] & changing[:, ib])
    single: dict[str, float | None] = {c: pct(changing[:, i]) for i, c in enumerate(COMMANDS)}
    active_s = float(active) * (TIME_QUANTUM_S if quanta is not None else 1.0)
    return CoChange(active_s, pct(n_changing >= 2), pairs, single)


def control_window(t: np.ndarray, t_start: float, t_finish: float | None) -> np.ndarray:
    """The samples of the command measures (see the module docstring): after the start event,
    up to and including the first sample at or after the finish event."""
    t = np.asarray(t, float)
    window = t > t_start
    if t_finish is not None:
        at_or_after = np.flatnonzero(t >= t_finish)
        if len(at_or_after):
            window[at_or_after[0] + 1 :] = False
    return window


def _finite_rows(points: np.ndarray) -> np.ndarray:
    return points[np.isfinite(points).all(axis=1)]


def polyline_length(points: np.ndarray, dims: slice = slice(0, 3)) -> float:
    p = _finite_rows(np.asarray(points, float))[:, dims]
    if len(p) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def split_segments(
    t: np.ndarray, c: np.ndarray, waypoints: Sequence[tuple[float, np.ndarray]]
) -> list[np.ndarray]:
    """The centroid path between consecutive waypoints ``(time, point)``: each segment is the
    first waypoint, the finite samples strictly between the two times, and the second waypoint."""
    t = np.asarray(t, float)
    c = np.asarray(c, float)
    segments = []
    for (ta, pa), (tb, pb) in pairwise(waypoints):
        inside = (t > ta) & (t < tb)
        mid = _finite_rows(c[inside])
        segments.append(np.vstack([np.asarray(pa, float)[None], mid, np.asarray(pb, float)[None]]))
    return segments


@dataclass(frozen=True)
class Trajectory:
    path_length_m: float
    path_directness: float
    excess_horizontal_m: float
    excess_vertical_m: float
    segments: int


def trajectory_measures(segments: Sequence[np.ndarray]) -> Trajectory:
    total = 0.0
    straight = 0.0
    exc_h = 0.0
    exc_v = 0.0
    for seg in segments:
        total += polyline_length(seg)
        a, b = seg[0], seg[-1]
        straight += float(np.linalg.norm(b - a))
        exc_h += polyline_length(seg, slice(0, 2)) - float(np.linalg.norm(b[:2] - a[:2]))
        exc_v += float(np.abs(np.diff(seg[:, 2])).sum()) - abs(float(b[2] - a[2]))
    directness = straight / total if total > 0 else math.nan
    return Trajectory(total, directness, exc_h, exc_v, len(segments))


def gate_errors(gate_events: pd.DataFrame, course: Course) -> dict[int, float]:
    """In-plane distance of each gate crossing point from the gate centre, by gate number."""
    out: dict[int, float] = {}
    for row in gate_events.itertuples(index=False):
        g = int(row.gate)
        if not 1 <= g <= len(course.gates):
            raise LogError(f"gate event for gate {g}, the course has {len(course.gates)}")
        if g in out:
            continue  # the first crossing counts
        dh, dv = course.gates[g - 1].in_plane_offset(np.array([row.x, row.y, row.z], float))
        out[g] = math.hypot(dh, dv)
    return out


# ----------------------------------------------------------------------------------------------
# The per-run result


def _num(v: float | None) -> float | None:
    if v is None:
        return None
    v = float(v)
    return None if math.isnan(v) else v


@dataclass
class RunMetrics:
    completion_time_s: float | None
    path_length_m: float | None
    mean_speed_mps: float | None
    path_directness: float | None
    excess_horizontal_m: float | None
    excess_vertical_m: float | None
    gate_error_m: float | None
    collection_yield: float | None
    crashes: int
    disconnections: int
    command_variation: float | None
    multi_dof_pct: float | None
    co_change_pct: dict[str, float | None]
    # Context (not part of the metric keys of the data contract).
    change_pct: dict[str, float | None] = field(default_factory=dict)
    run: dict[str, Any] = field(default_factory=dict)

    def to_dict(self, context: bool = True) -> dict[str, Any]:
        """The metrics under the keys of the data contract (``METRIC_KEYS``); with ``context``
        also ``change_pct`` (the co-change diagonal) and ``run`` (what run this is)."""
        d: dict[str, Any] = {k: getattr(self, k) for k in METRIC_KEYS}
        d["co_change_pct"] = dict(self.co_change_pct)
        if context:
            d["change_pct"] = dict(self.change_pct)
            d["run"] = dict(self.run)
        return d

    def flat(self) -> dict[str, Any]:
        """One flat row (for runs.csv): co-change pairs as ``co_<a>_<b>``, diagonal as
        ``change_<a>``."""
        row: dict[str, Any] = {k: v for k, v in self.run.items() if k != "gate_errors_m"}
        for g, err in self.run.get("gate_errors_m", {}).items():
            row[f"gate_error_g{g}_m"] = err
        for k in METRIC_KEYS:
            if k != "co_change_pct":
                row[k] = getattr(self, k)
        for key, column in CO_CHANGE_COLUMNS.items():
            row[column] = self.co_change_pct.get(key)
        for c in COMMANDS:
            row["change_" + c] = self.change_pct.get(c)
        return row


def _event_point(row: Any) -> np.ndarray:
    return np.array([row.x, row.y, row.z], float)


# What run a result is (``RunMetrics.run``): these keys of ``meta.json``, then ``course``.
_RUN_IDENTITY_KEYS = (
    "participant",
    "run_id",
    "step",
    "kind",
    "interface",
    "block",
    "recorded",
    "run_number",
    "synthetic",
    "outcome",
)


@dataclass(frozen=True)
class _RunEvents:
    """The events the metrics are measured between: the first start, the first finish (None
    for a run that did not finish) and each gate's first crossing, in time order."""

    start: Any
    finish: Any | None
    gates: pd.DataFrame

    @classmethod
    def of(cls, data: RunFolder) -> _RunEvents:
        ev = data.events
        starts = ev[ev["event"] == "start"]
        if starts.empty:
            raise LogError(f"{data.path}: events.csv has no start event")
        finishes = ev[ev["event"] == "finish"]
        gates = ev[ev["event"] == "gate"].sort_values("t")
        return cls(
            start=starts.iloc[0],
            finish=finishes.iloc[0] if not finishes.empty else None,
            gates=gates[~gates["gate"].duplicated()],
        )

    @property
    def t0(self) -> float:
        return float(self.start.t)

    @property
    def t_finish(self) -> float | None:
        return float(self.finish.t) if self.finish is not None else None


@dataclass(frozen=True)
class _Traversal:
    """The traversal measures of a finished run (all None for one that did not finish) and
    the length flown either way."""

    flown_m: float
    completion_s: float | None = None
    path_length_m: float | None = None
    speed_mps: float | None = None
    directness: float | None = None
    excess_horizontal_m: float | None = None
    excess_vertical_m: float | None = None


def _run_course(data: RunFolder, course: Course | None) -> Course | None:
    if course is not None:
        return course
    try:
        return data.course()
    except RunCourseNotFound as exc:
        log.warning("%s; no gate error", exc)
        return None


def _start_point(data: RunFolder, events: _RunEvents, window: np.ndarray) -> np.ndarray:
    """The start event's centroid, or the first finite centroid of the window when the start
    event has none (no connected agent at the start)."""
    start_pt = _event_point(events.start)
    if not np.isfinite(start_pt).all():
        first = _finite_rows(data.centroid[window])
        start_pt = first[0] if len(first) else start_pt
    return start_pt


def _traversal(
    data: RunFolder,
    events: _RunEvents,
    start_pt: np.ndarray,
    window: np.ndarray,
    course: Course | None,
) -> _Traversal:
    finish = events.finish
    if finish is None:
        return _Traversal(
            flown_m=polyline_length(np.vstack([start_pt[None], data.centroid[window]]))
        )
    waypoints = [(events.t0, start_pt)]
    waypoints += [(float(r.t), _event_point(r)) for r in events.gates.itertuples(index=False)]
    waypoints.append((float(finish.t), _event_point(finish)))
    traj = trajectory_measures(split_segments(data.t, data.centroid, waypoints))
    completion = float(finish.t) - events.t0
    n_expected = len(course.gates) + 1 if course is not None else 8
    if traj.segments != n_expected:
        log.warning(
            "%s: %d course segments instead of %d (a gate was not crossed)",
            data.path,
            traj.segments,
            n_expected,
        )
    return _Traversal(
        flown_m=traj.path_length_m,
        completion_s=completion,
        path_length_m=traj.path_length_m,
        speed_mps=traj.path_length_m / completion if completion > 0 else None,
        directness=traj.path_directness,
        excess_horizontal_m=traj.excess_horizontal_m,
        excess_vertical_m=traj.excess_vertical_m,
    )


def _gate_errors(gates: pd.DataFrame, course: Course | None) -> dict[int, float]:
    """Each crossed gate's error (empty without a course). A gate the course does not have is
    left out here; :func:`~study.records.validity.log_plausibility` reports it."""
    if course is None or gates.empty:
        return {}
    on_course = gates[(gates["gate"] >= 1) & (gates["gate"] <= len(course.gates))]
    return gate_errors(on_course, course) if not on_course.empty else {}


def _stars_total(course: Course | None, meta: dict[str, Any]) -> int:
    """The stars on the course; without the course, the run's summary says (or the default)."""
    if course is not None:
        return len(course.stars)
    summary = meta.get("summary") or {}
    return summary.get("stars_total") or DEFAULT_STARS


def _nums(values: dict[str, float | None]) -> dict[str, float | None]:
    return {k: _num(v) for k, v in values.items()}


def compute_metrics(run: RunFolder | Path | str, course: Course | None = None) -> RunMetrics:
    """Every per-run metric of one run folder (or one read with :func:`load_run`).

    Without ``course``, the run's course is found by :func:`sim.course.find_run_course`: a run
    whose course cannot be found has no gate error (a warning), and a course file that changed
    since the run was flown is a :class:`~sim.course.RunCourseChanged` error (metrics never
    use geometry the run was not flown on)."""
    data = run if isinstance(run, RunFolder) else load_run(run)
    meta: dict[str, Any] = dict(data.meta)
    ev = data.events
    course = _run_course(data, course)
    events = _RunEvents.of(data)
    window = control_window(data.t, events.t0, events.t_finish)
    t_w = data.t[window]
    q_w = normalise_commands(data.u[window])
    trav = _traversal(data, events, _start_point(data, events, window), window, course)
    implausible = log_plausibility(data, course, trav.speed_mps)
    per_gate = _gate_errors(events.gates, course)
    n_stars = int(ev[ev["event"] == "star"]["star"].nunique())
    stars_total = _stars_total(course, meta)
    cc = co_change(t_w, q_w)
    ident = {k: meta.get(k) for k in _RUN_IDENTITY_KEYS}
    ident["course"] = course.id if course is not None else meta.get("course_id")
    ident.update(
        run_dir=str(data.path),
        finished=events.finish is not None,
        duration_s=float(data.t[-1] - data.t[0]) if len(data.t) else None,
        gates_crossed=len(events.gates),
        stars_collected=n_stars,
        stars_total=stars_total,
        flown_length_m=trav.flown_m,
        active_control_s=cc.active_s,
        truncated=data.truncated,
        gate_errors_m={str(k): v for k, v in sorted(per_gate.items())},
        implausible="; ".join(implausible),
    )
    return RunMetrics(
        completion_time_s=_num(trav.completion_s),
        path_length_m=_num(trav.path_length_m),
        mean_speed_mps=_num(trav.speed_mps),
        path_directness=_num(trav.directness),
        excess_horizontal_m=_num(trav.excess_horizontal_m),
        excess_vertical_m=_num(trav.excess_vertical_m),
        gate_error_m=_num(float(np.mean(list(per_gate.values()))) if per_gate else None),
        collection_yield=(n_stars / stars_total) if stars_total else None,
        crashes=int((ev["event"] == "crash").sum()),
        disconnections=int((ev["event"] == "disconnect").sum()),
        command_variation=_num(command_variation(t_w, q_w)),
        multi_dof_pct=_num(cc.multi_dof_pct),
        co_change_pct=_nums(cc.pair_pct),
        change_pct=_nums(cc.change_pct),
        run=ident,
    )
