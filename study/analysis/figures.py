"""The paper's figures, drawn from the analysis tables and the recorded run folders.

Every figure is written three times (:func:`save_figure`): PNG at 300 dpi (its pHYs chunk says
so) for the report, and PDF and SVG (vector, for the paper), with the same stem. Figures use
matplotlib's object API on the Agg canvas (no pyplot, no GUI backend). Orange is the
transmitter, teal body motion; where both interfaces share an axis, body motion is solid and
the transmitter dashed, as in the paper's Fig. 7.

* Fig. 3 :func:`figure_course_layouts`: the recorded courses from above, gates labelled G1-G7,
  dashed arrows along the traversal direction.
* Fig. 4 :func:`figure_paired`: participant-level boxes per outcome with Holm stars.
* Fig. 5 :func:`figure_subjective`, Fig. 6 :func:`figure_co_change`, Table I
  :func:`figure_calibration_table`.
* Fig. 7 :func:`figure_turn`: the representative 90-degree turn from 5 s before G5 to the G6
  crossing (:func:`turn_window`): (a) top-view centroid paths, (b) the delivered commands in
  physical units aligned to G5, with the share of the interval with a positive forward command.
* Fig. 8 :func:`figure_trajectories`: one participant's course-2 runs, one panel per interface:
  (a) horizontal paths, (b) gate-aligned heights; thin lines the non-focal agents, thick the
  focal agent, black markers the gates and their openings.

The representative participant of Figs. 7 and 8 is chosen by one stated rule
(:func:`representative_order`, :data:`REPRESENTATIVE_RULE`) unless the analyst names one.
Sample logs are thinned for drawing only (:func:`_thin`, at most a few thousand points a line),
which keeps the vector files small and the report fast; no number is computed from thinned data.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib import rc_context
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import FancyArrowPatch, Patch, Polygon

from core.errors import SwarmStudyError
from core.kinds import INTERFACES, AgentStatus, Interface
from core.palette import INTERFACE_COLORS
from sim.course import Box, Course, RunCourseError, find_run_course, turn_corner
from sim.logger import read_meta
from sim.runfolder import RunFolder, read_run
from study.analysis.metrics import CO_CHANGE_COLUMNS, COMMAND_LABELS, COMMANDS, PAIR_KEYS
from study.analysis.stats import MEASURE_BY_KEY
from study.analysis.text import display_unit, display_value, number
from study.records.protocol import INTERFACE_LABELS

log = logging.getLogger(__name__)

DPI = 300
VECTOR_FORMATS = ("pdf", "svg")

COLORS = INTERFACE_COLORS  # orange the transmitter, teal body motion, as in the console
GREY = "#9A9A9A"
STYLES = {Interface.TRANSMITTER: "--", Interface.BODY: "-"}
# Left to right in every paired plot, as in the paper.
PLOT_ORDER: tuple[Interface, ...] = (Interface.TRANSMITTER, Interface.BODY)

PAIRED_FIGURE_MEASURES = (
    "completion_time_s",
    "path_length_m",
    "mean_speed_mps",
    "path_directness",
    "excess_horizontal_m",
    "excess_vertical_m",
    "command_variation",
    "multi_dof_pct",
    "gate_error_m",
    "collection_yield",
    "crashes",
    "disconnections",
    "tlx_weighted",
    "sus",
    "tlx_physical",
)

# Fig. 7: the turn window and the commands drawn, in physical units.
TURN_LEAD_S = 5.0
COMMAND_AXES: tuple[tuple[str, str], ...] = (
    ("u_fwd", "forward (m/s)"),
    ("u_lat", "lateral (m/s)"),
    ("u_vert", "vertical (m/s)"),
    ("u_yaw", "yaw rate (°/s)"),
    ("u_rho", "spacing (m)"),
)

REPRESENTATIVE_RULE = (
    "the participant whose completion-time difference on this course (body motion minus "
    "transmitter, one recorded run each) is closest to the median difference of all "
    "participants with a finished run of the course under both interfaces; ties go to the "
    "first participant id, and a participant whose runs lack a crossing the figure needs is "
    "passed over for the next closest"
)


def save_figure(fig: Figure, path: Path) -> Path:
    """Write ``fig`` as ``path`` (PNG, 300 dpi) and as PDF and SVG beside it; returns ``path``.

    The vector files carry no creation date, so the same data give the same bytes. The layout
    is computed once, for the PNG, and then frozen: the constrained layout would otherwise be
    solved again for each format (40 % of the time of the three saves) to the same positions."""
    fig.savefig(path, dpi=DPI)
    fig.set_layout_engine("none")
    fig.savefig(path.with_suffix(".pdf"), metadata={"CreationDate": None})
    with rc_context({"svg.hashsalt": "swarm-study"}):  # the SVG's element ids, else random
        fig.savefig(path.with_suffix(".svg"), metadata={"Date": None})
    return path


def figure_files(png: Path) -> list[Path]:
    """The three files :func:`save_figure` writes for ``png``."""
    return [png, *(png.with_suffix(f".{ext}") for ext in VECTOR_FORMATS)]


def _thin(n: int, max_points: int = 1200) -> slice:
    """A stride that leaves at most about ``max_points`` of ``n`` samples (drawing only)."""
    return slice(None, None, max(1, math.ceil(n / max_points)))


def tex_label(label: str) -> str:
    """A metric label for matplotlib (E_cmd typeset with its subscript)."""
    return label.replace("E_cmd", r"$E_{\mathrm{cmd}}$")


# ----------------------------------------------------------------------------------------------
# Fig. 4: participant-level outcomes


def _panel_title(key: str, letter: str) -> str:
    o = MEASURE_BY_KEY[key]
    unit = display_unit(key, o.unit)
    return f"({letter}) {tex_label(o.label)}" + (f" ({unit})" if unit else "")


def figure_paired(table: pd.DataFrame, stats: pd.DataFrame, path: Path) -> Path:
    """Fig. 4: participant-level outcomes per interface: boxes (IQR, median), mean diamonds,
    outlier circles, each participant's pair joined by a thin line, Holm-adjusted stars. Panels
    are lettered; collection yield is shown in %; an outcome whose values are all equal (no
    crash in any run) gets a range around its value and says so, instead of a flat box on an
    axis matplotlib would scale to nothing."""
    keys = [k for k in PAIRED_FIGURE_MEASURES if k in table.columns]
    ncol = 5
    nrow = max(1, math.ceil(len(keys) / ncol))
    fig = Figure(figsize=(2.35 * ncol, 2.15 * nrow), layout="constrained")
    st = stats.set_index("outcome") if not stats.empty else pd.DataFrame()
    for i, key in enumerate(keys):
        ax = fig.add_subplot(nrow, ncol, i + 1)
        wide = table.pivot(index="participant", columns="interface", values=key)
        wide = wide.reindex(columns=list(PLOT_ORDER)).astype(float) * display_value(key, 1.0)
        series = [wide[iface].dropna().to_numpy(float) for iface in PLOT_ORDER]
        if all(len(s) for s in series):
            bp = ax.boxplot(
                series,
                positions=[0, 1],
                widths=0.5,
                patch_artist=True,
                showmeans=True,
                meanprops={"marker": "D", "markerfacecolor": "white", "markeredgecolor": "k"},
                flierprops={"marker": "o", "markersize": 4, "markerfacecolor": "none"},
                medianprops={"color": "k"},
            )
            for patch, iface in zip(bp["boxes"], PLOT_ORDER, strict=True):
                patch.set_facecolor(COLORS[iface])
                patch.set_alpha(0.75)
        both = wide.dropna().to_numpy(float)  # each participant's pair, one artist for all
        segments = [np.column_stack([[0.0, 1.0], pair]) for pair in both]
        ax.add_collection(LineCollection(segments, colors=GREY, linewidths=0.6, alpha=0.6))
        ax.set_xticks([0, 1], ["Transmitter", "Body"])
        ax.set_xlim(-0.6, 1.6)
        ax.set_title(_panel_title(key, chr(ord("a") + i)), fontsize=8, loc="left")
        ax.tick_params(labelsize=7)
        vals = np.concatenate(series)
        if len(vals) == 0:
            ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", va="center")
            continue
        lo, top = float(np.min(vals)), float(np.max(vals))
        if top == lo:  # every participant, both interfaces, the same value
            pad = max(1.0, 0.1 * abs(top))
            # A count or share of 0 has nothing below it: the axis starts just under 0.
            ax.set_ylim(lo - (0.15 * pad if lo == 0 else pad), top + pad)
            ax.text(
                0.5,
                0.88,
                f"all values {lo:g}",
                transform=ax.transAxes,
                ha="center",
                fontsize=8,
                color="0.3",
            )
            continue
        sig = st.loc[key, "significance"] if key in st.index else ""
        if isinstance(sig, str) and sig:
            h = (top - lo) * 0.06
            ax.plot([0, 0, 1, 1], [top + h, top + 2 * h, top + 2 * h, top + h], color="k", lw=0.8)
            ax.text(0.5, top + 2.2 * h, sig, ha="center", va="bottom", fontsize=11)
            ax.set_ylim(top=top + 4.5 * h)
    fig.suptitle(
        f"Participant-level outcomes (n = {table['participant'].nunique()}); orange "
        "transmitter, teal body motion; stars: Holm-adjusted * p < 0.05, ** p < 0.01, "
        "*** p < 0.001",
        fontsize=10,
    )
    return save_figure(fig, path)


# ----------------------------------------------------------------------------------------------
# Fig. 6: co-change


def co_change_matrices(table: pd.DataFrame) -> dict[str, np.ndarray]:
    """5 x 5 matrices per interface: off-diagonal the mean pairwise co-change, diagonal the mean
    single-command activity (percent of active control time), averaged over participants."""
    out = {}
    for iface in INTERFACES:
        sub = table[table["interface"] == iface]
        mat = np.full((5, 5), np.nan)
        for i, c in enumerate(COMMANDS):
            col = f"change_{c}"
            if col in sub:
                mat[i, i] = sub[col].mean()
        for key in PAIR_KEYS:
            a, b = key.split("-")
            col = CO_CHANGE_COLUMNS[key]
            if col in sub:
                ia, ib = COMMANDS.index(a), COMMANDS.index(b)
                mat[ia, ib] = mat[ib, ia] = sub[col].mean()
        out[iface] = mat
    return out


def figure_co_change(table: pd.DataFrame, path: Path) -> Path:
    """Fig. 6: the two co-change matrices on a shared colour scale."""
    mats = co_change_matrices(table)
    vmax = max(float(np.nanmax(m)) if np.isfinite(m).any() else 0.0 for m in mats.values())
    vmax = vmax if vmax > 0 else 1.0
    fig = Figure(figsize=(8, 3.6), layout="constrained")
    axes = fig.subplots(1, 2)
    labels = [COMMAND_LABELS[c] for c in COMMANDS]
    im = None
    panels = (Interface.BODY, Interface.TRANSMITTER)
    for ax, iface, tag in zip(axes, panels, ("a", "b"), strict=True):
        m = mats[iface]
        im = ax.imshow(m, vmin=0, vmax=vmax, cmap="viridis")
        ax.set_xticks(range(5), labels, rotation=30, fontsize=8)
        ax.set_yticks(range(5), labels, fontsize=8)
        for i in range(5):
            for j in range(5):
                v = m[i, j]
                if np.isfinite(v):
                    color = "white" if v < 0.6 * vmax else "black"
                    ax.text(j, i, f"{v:.1f}", ha="center", va="center", fontsize=8, color=color)
        ax.set_title(f"({tag}) {INTERFACE_LABELS[iface]}", fontsize=10)
    if im is not None:  # two panels always draw; the check is for the type checker
        fig.colorbar(im, ax=list(axes), shrink=0.85, label="% of active control time")
    fig.suptitle("Pairwise command co-change (diagonal: single-command activity)", fontsize=10)
    return save_figure(fig, path)


# ----------------------------------------------------------------------------------------------
# Course drawing (Figs. 3, 7, 8)


def _is_slab(box: Box) -> bool:
    """Floor and ceiling: flat boxes that would cover everything in a top view."""
    hx, hy, hz = box.half_extents
    return 4 * hz < min(hx, hy)


def course_extent(course: Course, margin: float = 2.0) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1) of the course's walls and gates from above, with ``margin``."""
    pts = [b.footprint() for b in course.obstacles() if not _is_slab(b)]
    pts.append(np.array([g.center[:2] for g in course.gates]))
    pts.append(np.array([course.start_position[:2], course.finish_point[:2]]))
    xy = np.vstack(pts)
    x0, y0 = xy.min(axis=0) - margin
    x1, y1 = xy.max(axis=0) + margin
    return float(x0), float(x1), float(y0), float(y1)


def opening_ends(gate: Any) -> np.ndarray:
    """The two horizontal ends of a gate's opening (2, 2): its marker in a top view."""
    c = np.asarray(gate.center)[:2]
    lat = gate.lateral[:2] * gate.width / 2
    return np.array([c - lat, c + lat])


def _draw_course_top(ax: Any, course: Course, labels: bool = True, fontsize: float = 7) -> None:
    """Walls light grey, gate panels dark grey beside their openings, each opening a black
    marker across its width (its horizontal size), labelled G1..G7."""
    for box in course.walls:
        if _is_slab(box):
            continue
        ax.add_patch(Polygon(box.footprint(), facecolor="0.75", edgecolor="none", zorder=0))
    for g in course.gates:
        for box in g.panel_boxes():
            if box.name.endswith((".left", ".right")):  # above/below would hide the opening
                poly = Polygon(box.footprint(), facecolor="0.45", edgecolor="none", zorder=1)
                ax.add_patch(poly)
        ends = opening_ends(g)
        ax.plot(ends[:, 0], ends[:, 1], color="k", lw=1.6, zorder=4, solid_capstyle="butt")
        if labels:
            n = np.asarray(g.normal)[:2]
            at = np.asarray(g.center)[:2] + g.lateral[:2] * (g.width / 2 + 2.2) - n * 2.2
            ax.text(
                at[0],
                at[1],
                f"G{g.index + 1}",
                fontsize=fontsize,
                ha="center",
                va="center",
                zorder=6,
                fontweight="bold",
                clip_on=True,
            )


def _fit_course(ax: Any, course: Course) -> None:
    x0, x1, y0, y1 = course_extent(course)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)", fontsize=8)
    ax.set_ylabel("y (m)", fontsize=8)
    ax.tick_params(labelsize=7)


# ----------------------------------------------------------------------------------------------
# Fig. 3: course layouts


def _traversal_points(course: Course) -> np.ndarray:
    """Start, gate centres and finish, with the corner of each turn inserted
    (:func:`sim.course.turn_corner`, the one the autopilot flies through), so the dashed route
    follows the corridor instead of cutting the inner wall's corner."""
    wp = course.waypoints()
    out = [wp[0], wp[1]]  # the start and G1
    for i, (a, b) in enumerate(pairwise(course.gates)):
        corner = turn_corner(a, b)
        if corner is not None:
            out.append(corner)
        out.append(wp[i + 2])  # gate b's centre
    out.append(wp[-1])  # the finish
    return np.array(out)


def figure_course_layouts(courses: Sequence[Course], path: Path) -> Path:
    """Fig. 3: each course from above, gates labelled G1-G7, dashed arrows along the traversal
    direction (start -> G1 -> ... -> G7 -> finish), the start marked and the finish line."""
    fig = Figure(figsize=(4.6 * len(courses), 3.4), layout="constrained")
    axes = fig.subplots(1, len(courses), squeeze=False)[0]
    for i, (ax, course) in enumerate(zip(axes, courses, strict=True)):
        _draw_course_top(ax, course)
        wp = _traversal_points(course)
        for a, b in pairwise(wp):
            ax.add_patch(
                FancyArrowPatch(
                    tuple(a[:2]),
                    tuple(b[:2]),
                    arrowstyle="-|>",
                    mutation_scale=9,
                    linestyle=(0, (4, 3)),
                    lw=1.0,
                    color="#3060A0",
                    shrinkA=4,
                    shrinkB=4,
                    zorder=5,
                )
            )
        s = course.start_position
        ax.plot(s[0], s[1], "o", color="#3060A0", ms=5, zorder=6)
        ax.annotate(
            "start",
            s[:2],
            xytext=(0, -10),
            textcoords="offset points",
            fontsize=7,
            ha="center",
            va="top",
        )
        fin = np.asarray(course.finish_point)
        lat = np.array([-course.finish_normal[1], course.finish_normal[0]]) * 6
        ends = np.array([fin[:2] - lat, fin[:2] + lat])
        ax.plot(ends[:, 0], ends[:, 1], color="#3060A0", lw=1.2, ls=":", zorder=5)
        ax.annotate(
            "finish",
            fin[:2],
            xytext=(-10, 0),
            textcoords="offset points",
            fontsize=7,
            ha="right",
            va="center",
        )
        _fit_course(ax, course)
        name = course.name or course.id
        turn = f", {course.turn} 90° turn" if course.turn and course.turn not in name else ""
        ax.set_title(f"({chr(ord('a') + i)}) {name}{turn}", fontsize=9)
    fig.suptitle(
        "Obstacle course layouts: gates G1-G7, dashed arrows the traversal direction", fontsize=10
    )
    return save_figure(fig, path)


def layout_courses(runs: pd.DataFrame) -> list[Course]:
    """The courses of the recorded runs used, in id order, each as the runs were flown on it
    (the course the first such run's ``meta.json`` names); a course that cannot be found is
    left out with a warning."""
    if runs.empty or "course" not in runs:
        return []
    used = runs[runs["used"].astype(bool)] if "used" in runs else runs
    out = []
    for cid in sorted({c for c in used["course"].dropna().unique() if isinstance(c, str)}):
        d = Path(used[used["course"] == cid].iloc[0]["run_dir"])
        try:
            out.append(find_run_course(read_meta(d), d))
        except (SwarmStudyError, OSError, ValueError) as exc:  # RunCourseError, LogError
            log.warning("course layout without %s: %s", cid, exc)
    return out


# ----------------------------------------------------------------------------------------------
# The representative participant (Figs. 7 and 8)


def representative_order(runs: pd.DataFrame, course_id: str) -> list[tuple[str, float]]:
    """The participants with a used, finished recorded run of ``course_id`` under both
    interfaces, ordered by :data:`REPRESENTATIVE_RULE`: by the distance of their completion-time
    difference (body - transmitter, first run each by run number) from the median of those
    differences, then by participant id. Each item: (participant, difference in s)."""
    need = {"participant", "interface", "course", "used", "completion_time_s"}
    if runs.empty or not need <= set(runs.columns):
        return []
    sel = runs[runs["used"].astype(bool) & (runs["course"] == course_id)]
    sel = sel[pd.to_numeric(sel["completion_time_s"], errors="coerce").notna()]
    if "run_number" in sel:
        sel = sel.sort_values(["participant", "run_number"], kind="stable")
    first = sel.groupby(["participant", "interface"], sort=True)["completion_time_s"].first()
    wide = first.unstack("interface")
    if not set(INTERFACES) <= set(wide.columns):
        return []
    wide = wide[[Interface.TRANSMITTER.value, Interface.BODY.value]].astype(float).dropna()
    if wide.empty:
        return []
    diff = wide[Interface.BODY.value] - wide[Interface.TRANSMITTER.value]
    med = float(np.median(diff.to_numpy()))
    ranked = sorted(diff.items(), key=lambda kv: (abs(kv[1] - med), str(kv[0])))
    return [(str(pid), float(d)) for pid, d in ranked]


def _run_dirs(runs: pd.DataFrame, course_id: str, pid: str, timed: bool = False) -> dict[str, Path]:
    """``pid``'s first used run of ``course_id`` per interface (by run number); with ``timed``,
    the first with a completion time (the run :func:`representative_order` compared)."""
    sel = runs[runs["used"].astype(bool) & (runs["course"] == course_id)]
    sel = sel[sel["participant"] == pid]
    if timed:
        sel = sel[pd.to_numeric(sel["completion_time_s"], errors="coerce").notna()]
    if "run_number" in sel:
        sel = sel.sort_values("run_number", kind="stable")
    out = {}
    for iface in INTERFACES:
        mine = sel[sel["interface"] == iface]
        if len(mine):
            out[iface] = Path(mine.iloc[0]["run_dir"])
    return out


def _read_runs(cache: RunCache, dirs: dict[str, Path]) -> dict[str, RunFolder] | None:
    """The run folders read, or None (with a warning) if one cannot be read: a figure is drawn
    from another participant, or not at all, rather than stopping the analysis."""
    try:
        return {k: cache.get(d) for k, d in dirs.items()}
    except (SwarmStudyError, OSError) as exc:
        log.warning("figure runs left out: %s", exc)
        return None


@dataclass(frozen=True)
class Chosen:
    """The participant and runs of Figs. 7 and 8, and how they were chosen."""

    participant: str
    runs: dict[str, RunFolder]
    rule: str  # REPRESENTATIVE_RULE, or that the analyst named the participant
    difference_s: float | None  # the completion-time difference of the rule


class RunCache:
    """Each run folder read once for the figures that draw it."""

    def __init__(self) -> None:
        self._runs: dict[Path, RunFolder] = {}

    def get(self, d: Path) -> RunFolder:
        if d not in self._runs:
            self._runs[d] = read_run(d)
        return self._runs[d]


def choose_runs(
    runs: pd.DataFrame,
    course_id: str,
    participant: str | None,
    cache: RunCache,
    gates: tuple[int, int] | None = None,
) -> Chosen | None:
    """The runs of ``course_id`` of ``participant`` (named by the analyst) or of the
    representative participant; with ``gates``, one whose runs both crossed those gates."""
    if runs.empty or "course" not in runs:
        return None
    if participant:
        dirs = _run_dirs(runs, course_id, participant)
        if set(dirs) != set(INTERFACES):
            log.warning("%s has no recorded %s runs under both interfaces", participant, course_id)
            return None
        read = _read_runs(cache, dirs)
        if read is None:
            return None
        return Chosen(participant, read, "named by the analyst (--participant)", None)
    for pid, diff in representative_order(runs, course_id):
        read = _read_runs(cache, _run_dirs(runs, course_id, pid, timed=True))
        if read is None:
            continue
        if gates is None or all(turn_window(r.events, *gates) is not None for r in read.values()):
            return Chosen(pid, read, REPRESENTATIVE_RULE, diff)
    log.warning("no participant with recorded %s runs under both interfaces", course_id)
    return None


def _figure_course(run: RunFolder) -> Course | None:
    """The course a figure draws; drawn without it when it cannot be used (not found, or changed
    since the run: a figure never shows geometry the run was not flown on)."""
    try:
        return run.course()
    except RunCourseError as exc:
        log.warning("figure without the course: %s", exc)
        return None


# ----------------------------------------------------------------------------------------------
# Fig. 7: the representative 90-degree turn


def turn_gates(course: Course | None) -> tuple[int, int]:
    """The gates (1-based) before and after the course's 90-degree turn: the first consecutive
    pair whose traversal directions differ by more than 45 degrees (G5 and G6 on courses 1 and
    2, as in the paper); (5, 6) without a course or a turn."""
    if course is not None:
        for a, b in pairwise(course.gates):
            if float(np.dot(a.normal[:2], b.normal[:2])) < math.cos(math.radians(45)):
                return a.index + 1, b.index + 1
    return 5, 6


@dataclass(frozen=True)
class TurnWindow:
    """Fig. 7's interval: from ``start`` (``lead`` s before the first gate's crossing, not
    before the run's start event) to ``end`` (the second gate's first crossing after it)."""

    start: float
    gate_a: float  # the first gate's crossing: t = 0 of panel (b)
    end: float


def turn_window(
    events: pd.DataFrame, gate_a: int = 5, gate_b: int = 6, lead: float = TURN_LEAD_S
) -> TurnWindow | None:
    """The interval of Fig. 7 from a run's ``events.csv`` rows: ``lead`` seconds before the
    first crossing of ``gate_a`` to the first crossing of ``gate_b`` after it. None when the run
    did not cross both."""
    gates = events[events["event"] == "gate"]
    ta = gates.loc[gates["gate"] == gate_a, "t"].astype(float)
    if ta.empty:
        return None
    t_a = float(ta.min())
    tb = gates.loc[(gates["gate"] == gate_b) & (gates["t"].astype(float) > t_a), "t"]
    if tb.empty:
        return None
    starts = events.loc[events["event"] == "start", "t"].astype(float)
    t0 = float(starts.min()) if len(starts) else -math.inf
    return TurnWindow(max(t_a - lead, t0), t_a, float(tb.astype(float).min()))


def window_mask(t: np.ndarray, w: TurnWindow) -> np.ndarray:
    """The samples inside the window (both ends included)."""
    t = np.asarray(t, float)
    return (t >= w.start) & (t <= w.end)


def positive_share(t: np.ndarray, u: np.ndarray, w: TurnWindow) -> float:
    """The share of the window's time with ``u > 0``: each sample's command holds until the
    next sample (the swarm receives it for that tick), cut at the window's ends."""
    t = np.asarray(t, float)
    u = np.asarray(u, float)
    if w.end <= w.start or len(t) == 0:
        return math.nan
    nxt = np.append(t[1:], np.inf)
    lo = np.clip(t, w.start, w.end)
    hi = np.clip(nxt, w.start, w.end)
    held = hi - lo
    return float(held[u > 0].sum() / (w.end - w.start))


@dataclass(frozen=True)
class TurnSummary:
    """What Fig. 7 shows of one run, for its caption and report.md."""

    window: TurnWindow
    forward_positive: float  # share of the window with a positive forward command


def turn_summaries(chosen: Chosen, gates: tuple[int, int]) -> dict[str, TurnSummary]:
    out = {}
    for iface, run in chosen.runs.items():
        w = turn_window(run.events, *gates)
        if w is not None:
            share = positive_share(run.t, run.column("u_fwd"), w)
            out[iface] = TurnSummary(w, share)
    return out


TURN_PANEL_ASPECT = 1.1  # height / width of Fig. 7's panel (a) in its layout


def _fill_box(lo: np.ndarray, hi: np.ndarray, aspect: float) -> tuple[np.ndarray, np.ndarray]:
    """The limits ``lo``-``hi`` widened about their centre to the ``aspect`` (height / width)
    of the panel, so an equal-aspect top view fills it instead of shrinking to a strip."""
    lo, hi = np.asarray(lo, float).copy(), np.asarray(hi, float).copy()
    w, h = hi - lo
    mid = (lo + hi) / 2
    if h < aspect * w:
        lo[1], hi[1] = mid[1] - aspect * w / 2, mid[1] + aspect * w / 2
    else:
        lo[0], hi[0] = mid[0] - h / aspect / 2, mid[0] + h / aspect / 2
    return lo, hi


def figure_turn(
    chosen: Chosen, path: Path, course_id: str
) -> tuple[Path, dict[str, TurnSummary]] | None:
    """Fig. 7: (a) top-view centroid paths over the turn window, (b) the five delivered
    commands in physical units against time from the G5 crossing, solid teal body motion, dashed
    orange transmitter, a vertical line at each interface's G6 crossing; the legend gives the
    share of the window with a positive forward command."""
    course = _figure_course(next(iter(chosen.runs.values())))
    ga, gb = turn_gates(course)
    summary = turn_summaries(chosen, (ga, gb))
    if set(summary) != set(INTERFACES):
        return None
    fig = Figure(figsize=(10, 5.2), layout="constrained")
    grid = fig.add_gridspec(len(COMMAND_AXES), 2, width_ratios=[1.0, 1.25])
    ax_top = fig.add_subplot(grid[:, 0])
    axes_u = [fig.add_subplot(grid[k, 1]) for k in range(len(COMMAND_AXES))]
    for ax in axes_u[1:]:
        ax.sharex(axes_u[0])
    pts = []
    if course is not None:
        _draw_course_top(ax_top, course, fontsize=8)
    for iface in PLOT_ORDER:
        run = chosen.runs[iface]
        s = summary[iface]
        m = window_mask(run.t, s.window)
        c = run.centroid[m]
        color, ls = COLORS[iface], STYLES[iface]
        share = 100 * s.forward_positive
        label = f"{INTERFACE_LABELS[iface]} (forward > 0: {share:.1f} % of the interval)"
        ax_top.plot(c[:, 0], c[:, 1], color=color, ls=ls, lw=1.8, label=label, zorder=7)
        ax_top.plot(c[:1, 0], c[:1, 1], "o", color=color, ms=4, zorder=8)
        pts.append(c[np.isfinite(c).all(axis=1), :2])
        t = run.t[m] - s.window.gate_a
        for ax, (col, _) in zip(axes_u, COMMAND_AXES, strict=True):
            ax.plot(t, run.column(col)[m], color=color, ls=ls, lw=1.2)
            ax.axvline(s.window.end - s.window.gate_a, color=color, ls=ls, lw=0.9)
    for ax, (_, ylabel) in zip(axes_u, COMMAND_AXES, strict=True):
        ax.axvline(0.0, color="k", lw=0.8, ls=":")
        ax.set_ylabel(ylabel, fontsize=7, rotation=0, ha="right", va="center")
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3, lw=0.5)
    for ax in axes_u[:-1]:
        ax.tick_params(labelbottom=False)
    axes_u[-1].set_xlabel(
        f"time from the G{ga} crossing (s); vertical lines: G{gb} crossings", fontsize=8
    )
    axes_u[0].set_title(f"(b) delivered commands, aligned to G{ga} (t = 0)", fontsize=9)
    xy = np.vstack(pts)
    if course is not None:
        near = np.array([course.gates[ga - 1].center[:2], course.gates[gb - 1].center[:2]])
        xy = np.vstack([xy, near])
    lo, hi = _fill_box(xy.min(axis=0) - 6, xy.max(axis=0) + 6, TURN_PANEL_ASPECT)
    ax_top.set_xlim(lo[0], hi[0])
    ax_top.set_ylim(lo[1], hi[1])
    ax_top.set_aspect("equal", adjustable="box")
    ax_top.set_xlabel("x (m)", fontsize=8)
    ax_top.set_ylabel("y (m)", fontsize=8)
    ax_top.tick_params(labelsize=7)
    ax_top.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1))
    ends = [s.window.end - s.window.gate_a for s in summary.values()]
    axes_u[0].set_xlim(-TURN_LEAD_S - 0.3, max(ends) + 0.5)
    ax_top.set_title(
        f"(a) centroid paths, {course_id}, {chosen.participant}: {TURN_LEAD_S:g} s before "
        f"G{ga} to the G{gb} crossing",
        fontsize=9,
    )
    fig.suptitle("Representative 90° turn", fontsize=10)
    return save_figure(fig, path), summary


# ----------------------------------------------------------------------------------------------
# Fig. 8: example trajectories


def _along_track(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Arc length along ``polyline`` (horizontal) of each point's nearest projection."""
    p = points[:, :2]
    a = polyline[:-1, :2]
    b = polyline[1:, :2]
    ab = b - a
    seg_len = np.linalg.norm(ab, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    ap = p[:, None, :] - a[None, :, :]
    s = np.clip((ap * ab[None]).sum(-1) / np.maximum(seg_len**2, 1e-12)[None], 0, 1)
    proj = a[None] + s[..., None] * ab[None]
    d = np.linalg.norm(p[:, None, :] - proj, axis=-1)
    k = np.argmin(d, axis=1)
    return cum[k] + s[np.arange(len(p)), k] * seg_len[k]


def _agent_tracks(run: RunFolder) -> tuple[np.ndarray, np.ndarray]:
    """Agent positions thinned for drawing, NaN once crashed (N, n_agents, 3), and the focal
    agent's position (N, 3) at the same samples."""
    step = _thin(len(run.t))
    pos = run.pos[step].copy()
    status = run.status[step]
    pos[status >= AgentStatus.CRASHED] = np.nan
    focal = run.focal[step]
    rows = np.arange(len(focal))
    fpos = run.pos[step][rows, np.clip(focal, 0, run.n_agents - 1)]
    fpos[focal < 0] = np.nan
    return pos, fpos


def figure_trajectories(chosen: Chosen, path: Path, course_id: str) -> Path:
    """Fig. 8: one participant's runs of one course, one column per interface: (a) horizontal
    paths, (b) heights along the course with the gates at their positions (gate-aligned); thin
    lines the non-focal agents, a thick line the focal agent, black markers the gates and their
    openings (horizontal in (a), vertical in (b)); axes fitted to the course."""
    course = _figure_course(next(iter(chosen.runs.values())))
    fig = Figure(figsize=(10, 6.8), layout="constrained")
    axes = fig.subplots(2, 2, height_ratios=[1.25, 1])
    wp = course.waypoints() if course is not None else None
    zmax = 0.0
    for col, iface in enumerate(PLOT_ORDER):
        run = chosen.runs[iface]
        pos, fpos = _agent_tracks(run)
        color = COLORS[iface]
        ax_top, ax_h = axes[0, col], axes[1, col]
        if course is not None:
            _draw_course_top(ax_top, course)
        for i in range(pos.shape[1]):
            ax_top.plot(pos[:, i, 0], pos[:, i, 1], color=color, lw=0.4, alpha=0.45)
        ax_top.plot(fpos[:, 0], fpos[:, 1], color=color, lw=2.0, label="focal agent", zorder=7)
        zmax = max(zmax, float(np.nanmax(pos[:, :, 2])) if np.isfinite(pos).any() else 0.0)
        if wp is not None:
            flat = pos.reshape(-1, 3)
            ok = np.isfinite(flat).all(axis=1)
            s_all = np.full(len(flat), np.nan)
            s_all[ok] = _along_track(flat[ok], wp)
            s_agents = s_all.reshape(pos.shape[:2])
            for i in range(pos.shape[1]):
                ax_h.plot(s_agents[:, i], pos[:, i, 2], color=color, lw=0.4, alpha=0.45)
            fok = np.isfinite(fpos).all(axis=1)
            s_f = np.full(len(fpos), np.nan)
            s_f[fok] = _along_track(fpos[fok], wp)
            ax_h.plot(s_f, fpos[:, 2], color=color, lw=2.0, zorder=7)
        if course is not None and wp is not None:
            _fit_course(ax_top, course)
            s_g = _along_track(np.array([g.center for g in course.gates]), wp)
            for g, sg in zip(course.gates, s_g, strict=True):
                z0, z1 = g.center[2] - g.height / 2, g.center[2] + g.height / 2
                ax_h.plot([sg, sg], [z0, z1], color="k", lw=2.5, solid_capstyle="butt", zorder=8)
                ax_h.plot([sg - 1.5, sg + 1.5], [z0, z0], color="k", lw=1.2, zorder=8)
                ax_h.plot([sg - 1.5, sg + 1.5], [z1, z1], color="k", lw=1.2, zorder=8)
                ax_h.text(sg, z1 + 0.25, f"G{g.index + 1}", ha="center", fontsize=7)
            ax_h.set_xlim(0, float(np.sum(np.linalg.norm(np.diff(wp[:, :2], axis=0), axis=1))))
        else:
            ax_top.set_aspect("equal", adjustable="datalim")
        ax_h.set_ylim(0, max(12.0, zmax + 0.5))
        ax_h.set_xlabel("distance along the course (m)", fontsize=8)
        ax_h.set_ylabel("height (m)", fontsize=8)
        ax_h.tick_params(labelsize=7)
        name = INTERFACE_LABELS[iface]
        ax_top.set_title(f"(a) {name}: horizontal paths", fontsize=9, loc="left")
        ax_h.set_title(f"(b) {name}: gate-aligned heights", fontsize=9, loc="left")
        ax_top.legend(fontsize=7, loc="lower left")
    fig.suptitle(
        f"{course_id}, {chosen.participant}: thin lines non-focal agents, thick line the focal "
        "agent, black markers the gates and their openings",
        fontsize=10,
    )
    return save_figure(fig, path)


# ----------------------------------------------------------------------------------------------
# Table I and Fig. 5


def span_digits(key: str) -> int:
    return 1 if key.endswith("_deg") else 2


def figure_calibration_table(summary: pd.DataFrame, path: Path) -> Path:
    """Table I as a figure: the calibrated spans across participants."""
    n = int(summary["n"].max()) if len(summary) else 0
    cells = [
        [
            r.label,
            f"{number(r.mean, span_digits(r.span))} ± {number(r.sd, span_digits(r.span))}",
            f"{number(r.min, span_digits(r.span))}–{number(r.max, span_digits(r.span))}",
        ]
        for r in summary.itertuples()
    ]
    fig = Figure(figsize=(6.4, 2.3), layout="constrained")
    ax = fig.add_subplot()
    ax.axis("off")
    tab = ax.table(
        cellText=cells,
        colLabels=["Input span", "Mean ± SD", "Range"],
        loc="center",
        cellLoc="center",
        colLoc="center",
    )
    tab.auto_set_font_size(False)
    tab.set_fontsize(9)
    tab.scale(1, 1.35)
    ax.set_title(f"Calibrated input spans across participants (N = {n})", fontsize=10)
    return save_figure(fig, path)


def figure_subjective(final: pd.DataFrame, path: Path) -> Path:
    """Fig. 5: interface preference and the interface with more motion sickness."""
    fig = Figure(figsize=(7.5, 2.6), layout="constrained")
    ax = fig.add_subplot()
    questions = (("preference", "Preference"), ("more_sickness", "More motion sickness"))
    seg_colors = {
        "body": COLORS[Interface.BODY],
        "neutral": GREY,
        "transmitter": COLORS[Interface.TRANSMITTER],
    }
    seg_order = ("body", "neutral", "transmitter")
    n = len(final)
    for y, (col, _label) in enumerate(questions):
        counts = final[col].value_counts() if n else pd.Series(dtype=int)
        left = 0
        for opt in seg_order:
            k = int(counts.get(opt, 0))
            if k:
                ax.barh(y, k, left=left, color=seg_colors[opt], edgecolor="white", height=0.6)
                ax.text(left + k / 2, y, str(k), ha="center", va="center", color="white")
            left += k
    ax.set_yticks(range(len(questions)), [q[1] for q in questions])
    ax.invert_yaxis()
    ax.set_xlim(0, max(n, 1))
    ax.set_xlabel("participants")
    names = {"body": "Body motion", "neutral": "Neutral", "transmitter": "Transmitter"}
    handles = [Patch(color=seg_colors[o], label=names[o]) for o in seg_order]
    fig.legend(handles=handles, ncol=3, fontsize=8, loc="outside lower center")
    ax.set_title(f"Comparative responses after both blocks (n = {n})", fontsize=10)
    return save_figure(fig, path)
