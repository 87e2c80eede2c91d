"""The report's frame-timing section: what the participants' display showed, per interface.

Each run shown on the headset (or, in laptop mode, on the desktop mirror) has a frame log
(:mod:`sim.framelog`) and its figures in ``meta.json``'s ``quality.frames``. This module reads
them for the runs of a study (:func:`frame_timing`), writes ``frame_timing.csv`` (one row per
run with a frame log), the section of ``report.md`` (:func:`section_lines`: per interface the
frame rate against the display's, the missed display periods, the longest gap and the
input-to-photon latency), the methods sentence a paper states (:func:`methods_sentence`:
"frames were rendered at ... Hz; ... % were missed; median input-to-photon latency was ... ms")
and the figure of the latency distribution per interface (:func:`figure_latency`).

The figures are those of the recorded runs the analysis uses; a run without a frame log (a
free-running synthetic run, a run shown on no display) is counted as such. A run whose
``meta.json`` lacks ``quality.frames`` (the console stopped before the run closed) has it
computed from its frame log here.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from core.errors import SwarmStudyError
from core.kinds import Interface
from sim.framelog import LATENCY_BUDGET_MS, MISSED_FRAMES_LIMIT, frame_quality
from sim.logger import read_meta
from sim.runfolder import read_frame_log
from study.analysis.figures import COLORS, PLOT_ORDER, figure_files, save_figure
from study.records.protocol import INTERFACE_LABELS, RECORDED_RUN
from study.records.validity import frame_flags

log = logging.getLogger(__name__)

FIGURE_KEY = "frame_latency"
FIGURE_NAME = "frame_latency.png"
TABLE_NAME = "frame_timing.csv"
COLUMNS = (
    "participant",
    "interface",
    "step",
    "run_id",
    "used",
    "display",
    "display_hz",
    "frame_rate_hz",
    "frames",
    "rendered",
    "missed",
    "missed_share",
    "longest_gap_ms",
    "render_p50_ms",
    "render_p99_ms",
    "latency_n",
    "latency_p50_ms",
    "latency_p99_ms",
    "latency_max_ms",
    "latency_budget_ms",
    "flagged",
)


@dataclass
class FrameTiming:
    """The frame timing of a study's runs: one row per run with a frame log, and the latencies
    (ms) of the used recorded runs by interface."""

    runs: pd.DataFrame
    latency: dict[str, np.ndarray] = field(default_factory=dict)
    without_log: dict[str, int] = field(default_factory=dict)  # used recorded runs, none
    problems: list[str] = field(default_factory=list)

    def used(self) -> pd.DataFrame:
        r = self.runs
        return r[r["used"].astype(bool)] if len(r) else r


def _run_frames(run_dir: Path) -> tuple[dict[str, Any] | None, np.ndarray]:
    """``quality.frames`` of a run (from its frame log when meta.json lacks it) and its
    latencies; (None, empty) for a run without a frame log."""
    tables = read_frame_log(run_dir)
    if tables is None:
        return None, np.zeros(0)
    latency = tables.latency["latency_ms"].to_numpy(float)
    meta = read_meta(run_dir)
    q = meta.get("quality") if isinstance(meta, dict) else None
    frames = q.get("frames") if isinstance(q, dict) else None
    if not isinstance(frames, dict):
        f = tables.frames
        frames = frame_quality(
            {c: f[c].to_numpy(float) for c in f.columns}, latency, display="display"
        )
    return frames, latency


def frame_timing(runs: pd.DataFrame) -> FrameTiming:
    """Read the frame timing of the runs of ``runs`` (the report's run table: ``run_dir``,
    ``participant``, ``interface``, ``step``, ``run_id``, ``used``, ``kind``)."""
    rows: list[dict[str, Any]] = []
    latency: dict[str, list[np.ndarray]] = {}
    without: dict[str, int] = {}
    problems: list[str] = []
    if runs.empty or "run_dir" not in runs:
        return FrameTiming(pd.DataFrame(columns=list(COLUMNS)))
    for r in runs.itertuples():
        iface = str(getattr(r, "interface", "") or "")
        used = bool(getattr(r, "used", False)) and getattr(r, "kind", RECORDED_RUN) == RECORDED_RUN
        try:
            frames, lat = _run_frames(Path(str(r.run_dir)))
        except (SwarmStudyError, OSError, ValueError, KeyError) as exc:
            problems.append(f"{r.participant} {r.run_id}: frame log not read ({exc})")
            continue
        if frames is None:
            if used:
                without[iface] = without.get(iface, 0) + 1
            continue
        row = {c: frames.get(c) for c in COLUMNS if c in frames}
        row.update(
            participant=r.participant,
            interface=iface,
            step=getattr(r, "step", None),
            run_id=r.run_id,
            used=used,
            flagged=bool(frame_flags(frames)),
        )
        rows.append(row)
        if used:
            latency.setdefault(iface, []).append(lat)
    table = pd.DataFrame(rows, columns=list(COLUMNS))
    return FrameTiming(
        table,
        {k: np.concatenate(v) if v else np.zeros(0) for k, v in latency.items()},
        without,
        problems,
    )


def write_table(timing: FrameTiming, out: Path) -> Path:
    path = out / TABLE_NAME
    timing.runs.to_csv(path, index=False)
    return path


_DISPLAY_WORDS = {"headset": "on the headset", "mirror": "on the desktop mirror"}


@dataclass(frozen=True)
class InterfaceFrames:
    """One interface's frame figures over its used recorded runs with a frame log."""

    interface: str
    runs: int
    displays: tuple[str, ...]
    display_hz: float
    frame_rate_hz: float  # the mean of the runs' rates
    missed: int
    periods: int  # display periods from each run's first frame to its last, all runs
    missed_share: float  # of all display periods of these runs
    longest_gap_ms: float
    latency_n: int
    latency_p50_ms: float
    latency_p99_ms: float
    latency_max_ms: float
    flagged: int


def _num(r: pd.DataFrame, col: str, how: str = "mean") -> float:
    v = pd.to_numeric(r[col], errors="coerce").dropna()
    if v.empty:
        return math.nan
    return float(v.max() if how == "max" else v.median() if how == "median" else v.mean())


def summary(timing: FrameTiming) -> list[InterfaceFrames]:
    """Per interface (in the report's order), the pooled figures of the used runs."""
    used = timing.used()
    out = []
    for iface in PLOT_ORDER:
        r = used[used["interface"] == iface]
        if r.empty:
            continue
        frames = pd.to_numeric(r["rendered"], errors="coerce").fillna(0)
        missed = pd.to_numeric(r["missed"], errors="coerce").fillna(0)
        periods = float(frames.sum() + missed.sum())
        lat = timing.latency.get(iface, np.zeros(0))
        lat = lat[np.isfinite(lat)]

        out.append(
            InterfaceFrames(
                interface=str(iface),
                runs=len(r),
                displays=tuple(sorted({str(d) for d in r["display"].dropna()})),
                display_hz=_num(r, "display_hz", "median"),
                frame_rate_hz=_num(r, "frame_rate_hz"),
                missed=int(missed.sum()),
                periods=int(periods),
                missed_share=float(missed.sum()) / periods if periods else 0.0,
                longest_gap_ms=_num(r, "longest_gap_ms", "max"),
                latency_n=len(lat),
                latency_p50_ms=float(np.percentile(lat, 50)) if len(lat) else math.nan,
                latency_p99_ms=float(np.percentile(lat, 99)) if len(lat) else math.nan,
                latency_max_ms=float(lat.max()) if len(lat) else math.nan,
                flagged=int(r["flagged"].astype(bool).sum()),
            )
        )
    return out


def _ms(v: float) -> str:
    return "n/a" if not math.isfinite(v) else f"{v:.0f}"


_WITH = {"body": "body motion", "transmitter": "the transmitter"}


def _where(rows: list[InterfaceFrames]) -> str:
    """Where the frames were shown: the displays the sentence can name, in order."""
    displays = sorted({d for r in rows for d in r.displays})
    named = [_DISPLAY_WORDS[d] for d in displays if d in _DISPLAY_WORDS]
    return " and ".join(named) or "on the display"


def _rates(rows: list[InterfaceFrames]) -> str:
    """The displays' refresh rates, whole hertz, lowest first."""
    hz = sorted({round(r.display_hz) for r in rows if math.isfinite(r.display_hz)})
    return ", ".join(f"{h} Hz" for h in hz) or "an unknown rate"


def _rendered(rows: list[InterfaceFrames]) -> str:
    runs = sum(r.runs for r in rows)
    achieved = np.nanmean([r.frame_rate_hz for r in rows])
    return (
        f"Frames were rendered {_where(rows)} at {_rates(rows)} (mean achieved rate "
        f"{achieved:.1f} Hz over {runs} recorded run{'s' if runs != 1 else ''})"
    )


def _missed(rows: list[InterfaceFrames]) -> str:
    periods = sum(r.periods for r in rows)
    share = sum(r.missed for r in rows) / periods if periods else 0.0
    return f"{100 * share:.2g} % of display periods were missed (no new frame)"


def _latency(r: InterfaceFrames) -> str:
    return (
        f"{_ms(r.latency_p50_ms)} ms with {_WITH.get(r.interface, r.interface)}"
        f" (p99 {_ms(r.latency_p99_ms)} ms, n = {r.latency_n})"
    )


def methods_sentence(rows: list[InterfaceFrames]) -> str:
    """The paper's sentence on the display's timing (empty without a frame log): where and at
    what rate the frames were rendered, the share of display periods missed, and the median
    input-to-photon latency of each interface that has one."""
    if not rows:
        return ""
    parts = [_rendered(rows), _missed(rows)]
    latencies = [_latency(r) for r in rows if r.latency_n]
    if latencies:
        parts.append("median input-to-photon latency was " + " and ".join(latencies))
    return "; ".join(parts) + "."


def section_lines(timing: FrameTiming | None, figure: Any = None) -> list[str]:
    """The ``## Display frame timing`` section of ``report.md``; ``figure`` the report's
    ``FigureInfo`` of :func:`figure_latency` (or None)."""
    lines = ["## Display frame timing", ""]
    if timing is None:
        return lines + ["Not read in this analysis.", ""]
    rows = summary(timing)
    missing = sum(timing.without_log.values())
    if not rows:
        lines += [
            "No recorded run used here has a frame log (runs flown free-running or shown on no "
            "display, e.g. synthetic participants): nothing to report.",
            "",
        ]
        return lines + [f"- {p}" for p in timing.problems] + ([""] if timing.problems else [])
    lines += [
        "What the participants saw, from each run's frame log (`frames.csv`: one row per frame "
        "the headset or the desktop mirror showed; `input_latency.csv`: for each input sample "
        "that changed the command, the time to the predicted display of the first frame "
        "showing it). Recorded runs used in the analysis; per run in "
        f"[{TABLE_NAME}]({TABLE_NAME}). A run is flagged when more than "
        f"{MISSED_FRAMES_LIMIT:.0%} of its display periods had no new frame or its p99 "
        "latency exceeds the latency budget (default "
        f"{LATENCY_BUDGET_MS:g} ms).",
        "",
        "| Interface | Runs | Display | Frame rate (Hz) | Missed periods | Longest gap (ms) "
        "| Latency p50 / p99 / max (ms) | Flagged runs |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        rate = (
            f"{r.frame_rate_hz:.1f} of {r.display_hz:.0f}" if math.isfinite(r.display_hz) else "n/a"
        )
        lines.append(
            f"| {INTERFACE_LABELS.get(r.interface, r.interface)} | {r.runs} | "
            f"{', '.join(r.displays)} | {rate} | {r.missed} ({100 * r.missed_share:.2g} %) | "
            f"{_ms(r.longest_gap_ms)} | {_ms(r.latency_p50_ms)} / {_ms(r.latency_p99_ms)} / "
            f"{_ms(r.latency_max_ms)} (n = {r.latency_n}) | {r.flagged} |"
        )
    lines.append("")
    if missing:
        lines += [f"{missing} used recorded run(s) have no frame log.", ""]
    lines += ["Methods: " + methods_sentence(rows), ""]
    if figure is not None:
        links = ", ".join(
            f"[{p.suffix[1:].upper()}](figures/{p.name})" for p in figure_files(figure.png)
        )
        lines += [
            f"![{FIGURE_KEY}](figures/{figure.png.name})",
            "",
            f"*{figure.caption}* ({links})",
            "",
        ]
    lines += [f"- {p}" for p in timing.problems] + ([""] if timing.problems else [])
    return lines


def figure_latency(timing: FrameTiming | None, figdir: Path) -> Path | None:
    """The input-to-photon latency distribution per interface (used recorded runs), with the
    budget, as ``figdir/frame_latency.png`` (PDF and SVG beside); None when no run has one."""
    if timing is None:
        return None
    path = figdir / FIGURE_NAME
    data = {i: timing.latency.get(i, np.zeros(0)) for i in PLOT_ORDER}
    data = {i: v[np.isfinite(v)] for i, v in data.items() if len(v)}
    if not data:
        return None
    budget = pd.to_numeric(timing.used()["latency_budget_ms"], errors="coerce").dropna()
    budget_ms = float(budget.median()) if len(budget) else LATENCY_BUDGET_MS
    fig = Figure(figsize=(5.2, 2.8), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    hi = max(float(np.percentile(v, 99.5)) for v in data.values())
    hi = max(hi, budget_ms) * 1.1
    bins = np.linspace(0.0, hi, 60).tolist()
    for iface, v in data.items():
        color = COLORS[Interface(iface)]
        label = INTERFACE_LABELS.get(iface, iface)
        ax.hist(v, bins=bins, histtype="step", color=color, linewidth=1.4, density=True,
                label=f"{label} (median {np.median(v):.0f} ms, n = {len(v)})")  # fmt: skip
        ax.axvline(float(np.median(v)), color=color, linewidth=0.8, linestyle=":")
    ax.axvline(
        budget_ms, color="k", linewidth=0.9, linestyle="--", label=f"budget {budget_ms:g} ms"
    )
    ax.set_xlabel("input-to-photon latency (ms)")
    ax.set_ylabel("density")
    ax.set_xlim(0.0, hi)
    # above the axes, so that it never covers a distribution
    ax.legend(frameon=False, fontsize=7, loc="lower left", bbox_to_anchor=(0.0, 1.0), ncols=2)
    return save_figure(fig, path)


FIGURE_CAPTION = (
    "Input-to-photon latency per interface over the recorded runs used: for each input sample "
    "that changed the command, the time from the sample to the predicted display time of the "
    "first frame showing it (dotted: medians; dashed: the latency budget)."
)


def own_figure(figures: Any) -> tuple[Any, bool]:
    """Split the report's ``figures`` choice (None: all) into the other figures' choice and
    whether :func:`figure_latency` is drawn."""
    if figures is None:
        return None, True
    names = list(figures)
    return [n for n in names if n != FIGURE_KEY], FIGURE_KEY in names
