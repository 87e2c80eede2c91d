"""The study report: tables and the paper's figures from a results root (paper section IV).

:func:`analyze` reads every participant of a results root and writes into ``out``:

* ``runs.csv``: one row per run folder (practice and repeated attempts included; ``used`` marks
  the recorded runs that completed a protocol step and enter the statistics);
* ``participants.csv``: one row per participant and interface: the mean of the two recorded runs
  of every run outcome, the co-change diagonal, and the questionnaire scores of that block;
* ``stats.csv``: one row per outcome: family, n, means, SDs, difference (body - transmitter),
  percent change, participant counts, W, exact p, Holm-adjusted p within the family, effect size;
* ``calibration_spans.csv``: the five calibrated spans per participant (the paper's Table I);
* ``figures/*.png``: paired box plots with significance stars, the two co-change matrices on a
  shared colour scale, a top-view trajectory overlay of one course, the calibration-span table,
  the preference and motion-sickness bars;
* ``report.md`` tying them together.

Figures are drawn with matplotlib's object API on the Agg canvas (no pyplot, no GUI backend).
Orange is the transmitter, teal body motion, as in the paper.
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import sys
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.patches import Patch, Polygon

from core.errors import LogError, SwarmStudyError
from core.kinds import INTERFACES, AgentStatus, Interface, RunOutcome
from sim.course import Course, RunCourseError
from sim.logger import read_meta
from sim.runfolder import RunFolder, read_run
from study.metrics import (
    CO_CHANGE_COLUMNS,
    COMMAND_LABELS,
    COMMANDS,
    PAIR_KEYS,
    compute_metrics,
)
from study.protocol import INTERFACE_LABELS
from study.questionnaires import (
    FINAL_OPTIONS,
    TLX_KEYS,
    FinalResponse,
    ResponseError,
    SUSResponse,
    TLXResponse,
)
from study.records import SESSION_NAME, Participant, RecordError, ResultsRoot
from study.stats import (
    CHANGE_KEYS,
    FAMILIES,
    FAMILY_LABELS,
    MEASURE_BY_KEY,
    RUN_MEASURE_KEYS,
    compare,
    participant_means,
)
from study.validity import LATENESS_P99_LIMIT_MS, meta_validity, quality_flags

log = logging.getLogger(__name__)

ORANGE = "#E69F00"  # transmitter
TEAL = "#009E8C"  # body motion
GREY = "#9A9A9A"
COLORS = {Interface.TRANSMITTER: ORANGE, Interface.BODY: TEAL}
# Left to right in every paired plot, as in the paper.
PLOT_ORDER: tuple[Interface, ...] = (Interface.TRANSMITTER, Interface.BODY)

# The five spans of the paper's Table I, as devices.calibration.CalibrationRanges.spans() names
# them: opposing excursions combined for angles, max - min for positions.
SPAN_KEYS: tuple[tuple[str, str], ...] = (
    ("sagittal_torso_deg", "Sagittal torso (°)"),
    ("lateral_torso_deg", "Lateral torso (°)"),
    ("head_yaw_deg", "Head yaw (°)"),
    ("controller_separation_m", "Controller separation (m)"),
    ("controller_height_m", "Controller height (m)"),
)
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

Progress = Callable[[str, int, int], None]


@dataclass
class StudyData:
    root: Path
    runs: pd.DataFrame
    participants: pd.DataFrame
    sessions: pd.DataFrame
    calibration: pd.DataFrame
    final: pd.DataFrame
    problems: list[str] = field(default_factory=list)

    @property
    def synthetic(self) -> bool:
        return bool(len(self.sessions)) and bool(self.sessions["synthetic"].any())


@dataclass
class Report:
    out: Path
    files: dict[str, Path]
    stats: pd.DataFrame
    data: StudyData


# ----------------------------------------------------------------------------------------------
# Collecting


def calibration_spans(data: dict[str, Any]) -> dict[str, float]:
    """The five Table I spans of one ``calibration.json``: its ``spans`` object, or derived from
    its ``ranges`` (devices.calibration)."""
    if not isinstance(data, dict):
        raise RecordError("calibration.json is not a JSON object")
    spans = data.get("spans")
    if isinstance(spans, dict) and all(k in spans for k, _ in SPAN_KEYS):
        try:
            return {k: float(spans[k]) for k, _ in SPAN_KEYS}
        except (TypeError, ValueError) as exc:
            raise RecordError(f"calibration.json has a span that is not a number ({exc})") from None
    ranges = data.get("ranges")
    if isinstance(ranges, dict):
        from devices.calibration import CalibrationRanges

        return CalibrationRanges.from_dict(ranges).spans()
    raise RecordError("calibration.json has neither 'spans' nor 'ranges'")


# What reading one participant file can raise: missing or unreadable (OSError), corrupt JSON
# (RecordError), undecodable text (UnicodeDecodeError, a ValueError), or content that does not
# validate (ResponseError, ConfigError and the like). The analysis reports each as a problem
# naming the file and leaves that part out instead of stopping with a traceback.
_FILE_ERRORS = (SwarmStudyError, ResponseError, OSError, ValueError, KeyError, TypeError)


# A session.json that parses but is not shaped as the records module writes it can fail
# anywhere it is read: those too are a problem for that participant, not a traceback.
_SESSION_ERRORS = (*_FILE_ERRORS, AttributeError, LookupError)


def _file_problem(exc: BaseException, path: Path) -> str:
    """One line naming the file (``path``, or the one an OSError names) and what is wrong."""
    if isinstance(exc, OSError):
        where = Path(exc.filename) if exc.filename else path
        if isinstance(exc, FileNotFoundError):
            return f"{where}: missing"
        return f"{where}: {exc.strerror or exc}"
    text = str(exc)
    if str(path) in text or str(path.resolve()) in text:
        return text
    return f"{path}: {text}"


def _parse_step_file(
    p: Participant,
    step_id: str,
    what: str,
    problems: list[str],
    parse: Callable[[dict[str, Any]], dict[str, Any]],
) -> dict[str, Any] | None:
    """``parse`` applied to the JSON object of the file that completed ``step_id``. None if the
    step is not done, or if the file is missing, corrupt or does not validate: then a problem
    naming the file is recorded and that part of the participant is left out."""
    rec = p.step_record(step_id)
    if rec is None or "file" not in rec:
        return None
    path = p.folder / str(rec["file"])
    try:
        data = p.completed_file(step_id)
        if not isinstance(data, dict):
            raise RecordError(f"{path}: not a JSON object")
        return parse(data)
    except _FILE_ERRORS as exc:
        problems.append(f"{p.id} {what}: {_file_problem(exc, path)}; left out")
        return None


def _tlx_scores(data: dict[str, Any]) -> dict[str, Any]:
    score = TLXResponse.from_record(data).score()
    out: dict[str, Any] = {"tlx_weighted": score.weighted, "tlx_raw": score.raw}
    for k in TLX_KEYS:
        out[f"tlx_{k}"] = float(score.ratings[k])
        out[f"tlx_weight_{k}"] = float(score.weights[k])
    return out


def _questionnaire_scores(p: Participant, iface: str, problems: list[str]) -> dict[str, float]:
    """The TLX and SUS scores of one block; each questionnaire on its own, so a missing or
    corrupt TLX file leaves the SUS score in (and the other way round)."""
    out: dict[str, float] = {}
    tlx = _parse_step_file(p, f"{iface}.tlx", f"{iface} TLX", problems, _tlx_scores)
    if tlx is not None:
        out.update(tlx)
    sus = _parse_step_file(
        p,
        f"{iface}.sus",
        f"{iface} SUS",
        problems,
        lambda d: {"sus": SUSResponse.from_record(d).score()},
    )
    if sus is not None:
        out.update(sus)
    return out


def _open_participants(results: ResultsRoot, problems: list[str]) -> list[Participant]:
    """Every participant of the ledger that has a session manifest, in ledger order (as
    :meth:`ResultsRoot.participants`), except that one whose ``session.json`` cannot be read is a
    problem and is skipped rather than stopping the analysis."""
    out = []
    for pid in results.participant_ids():
        path = results.root / pid / SESSION_NAME
        missing = not path.exists()
        try:
            # Reading takes no writer lock; a lost session.json is rebuilt (in memory) from the
            # records and run folders on disk, or refused saying what is there.
            p = results.open(pid, write=False)
        except _SESSION_ERRORS as exc:
            problems.append(f"{pid}: {_file_problem(exc, path)}; participant skipped")
            continue
        if missing:
            problems.append(
                f"{pid}: {SESSION_NAME} is missing; the session was rebuilt from the records "
                "and run folders on disk for this analysis"
            )
        out.append(p)
    return out


def mp_start_method() -> str:
    """``fork`` where it is cheap and safe (Linux, and this process runs a single thread: the
    children inherit the imported modules), ``spawn`` otherwise."""
    if sys.platform.startswith("linux") and threading.active_count() == 1:
        return "fork"
    return "spawn"


def _metrics_row(run_dir: str) -> tuple[dict[str, Any], str]:
    """One runs.csv row for a run folder, and the error text if its metrics failed: a missing
    or corrupt ``meta.json``, ``samples.csv`` or ``events.csv`` is an error naming the file, not
    an exception (the row keeps what ``meta.json`` says, if anything)."""
    d = Path(run_dir)
    meta: Any = {}
    try:
        meta = read_meta(d)
        if not isinstance(meta, dict):
            raise LogError(f"{d / 'meta.json'}: not a JSON object")
        for key in _IDENTITY_TEXT:
            if meta.get(key) is not None and not isinstance(meta[key], str):
                raise LogError(f"{d / 'meta.json'}: {key} must be text, got {meta[key]!r}")
        row = compute_metrics(d).flat()
        row["error"] = ""
        return row, ""
    except (LogError, *_FILE_ERRORS) as exc:
        error = _file_problem(exc, d / "meta.json") if isinstance(exc, OSError) else str(exc)
        meta = meta if isinstance(meta, dict) else {}
        row = {k: _text_or_none(meta.get(k)) for k in _IDENTITY_TEXT}
        row["recorded"] = meta.get("recorded") if isinstance(meta.get("recorded"), bool) else None
        row["error"] = error
        return row, error


# The fields of a run's meta.json that identify it in runs.csv (grouped on, so text or absent).
_IDENTITY_TEXT = ("interface", "step", "kind", "outcome")


def _text_or_none(value: object) -> str | None:
    return value if isinstance(value, str) else None


def _final_answers(data: dict[str, Any]) -> dict[str, Any]:
    r = FinalResponse.from_record(data)
    return {"preference": r.preference, "more_sickness": r.more_sickness, "comments": r.comments}


def _report_progress(progress: Progress | None, i: int, n: int) -> None:
    if progress is not None:
        progress("metrics", i, n)
    if i == 1 or i % 20 == 0 or i == n:
        log.info("metrics: run %d of %d", i, n)


def run_verdicts(p: Participant) -> dict[str, dict[str, Any]]:
    """Per run folder of ``p``: whether it counts and why not (from ``session.json``).

    ``status`` is ``used``, ``kept_invalid`` (used although invalid, with the experimenter's
    ``keep_reason``), ``superseded`` (its step was redone: ``status_reason`` is the redo's
    reason), ``invalid`` (repeated: ``status_reason`` says why it was not valid) or
    ``not_counted`` (interrupted, or never finished).
    """
    out: dict[str, dict[str, Any]] = {}
    for a in p.session.get("attempts", []):
        rid = a.get("run_id")
        if rid and a.get("valid") is False:
            out[rid] = {"status": "invalid", "status_reason": a.get("reason", "")}
        elif rid and a.get("outcome") == RunOutcome.INTERRUPTED:
            out[rid] = {"status": "not_counted", "status_reason": RunOutcome.INTERRUPTED.value}
    for rec in p.session.get("steps_completed", []):
        rid = rec.get("run_id")
        if not rid:
            continue
        if "superseded" in rec:
            reason = (rec["superseded"] or {}).get("reason", "")
            out[rid] = {"status": "superseded", "status_reason": f"step redone: {reason}"}
        elif rec.get("kept_invalid"):
            out[rid] = {
                "status": "kept_invalid",
                "status_reason": rec.get("invalid_reason", ""),
                "keep_reason": rec.get("keep_reason", ""),
            }
        else:
            out[rid] = {"status": "used", "status_reason": ""}
    return out


def _run_quality(run_dir: Path) -> dict[str, Any]:
    """The timing-quality flags of a run folder (study.validity), for runs.csv and the report."""
    try:
        meta = read_meta(run_dir)
    except (SwarmStudyError, OSError, ValueError):  # ValueError: a meta.json not UTF-8 text
        meta = None
    if not isinstance(meta, dict):  # the run's metrics row reports what is wrong with it
        return {"quality_flags": "", "flagged": False}
    try:
        flags = quality_flags(meta)
    except (TypeError, ValueError):  # a quality field that is not a number
        flags = ["meta.json quality fields are not numbers"]
    try:
        v = meta_validity(meta) if meta.get("kind") else None
    except ValueError:  # a kind that is no run step kind: the row cannot be judged
        v = None
    return {
        "valid": v.valid if v is not None else None,
        "invalid_reason": v.reason if v is not None else "",
        "quality_flags": "; ".join(flags),
        "flagged": bool(flags),
    }


@dataclass(frozen=True)
class _Plan:
    """What :func:`collect` needs of one participant's ``session.json``."""

    session: dict[str, Any]  # the participant's row of the sessions table
    used: set[str]  # the run ids that completed a recorded step
    run_dirs: list[Path]
    verdicts: dict[str, dict[str, Any]]  # run_verdicts(p)


def _participant_plan(p: Participant) -> _Plan:
    """Everything :func:`collect` reads from ``p``'s manifest, read at once, so a manifest of
    the wrong shape (a list where an object belongs, a run id that is not text) is one problem
    for that participant, found before any of it enters the tables."""
    used: set[str] = set()
    for step in p.protocol.recorded_steps():
        rec = p.step_record(step.id)
        if rec and rec.get("run_id"):
            rid = rec["run_id"]
            if not isinstance(rid, str):
                raise RecordError(f"step {step.id}: run_id {rid!r} is not text")
            used.add(rid)
    order = p.condition_order
    session = {
        "participant": p.id,
        "synthetic": p.synthetic,
        "first": order[0],
        "second": order[1],
        "steps_completed": len(p.completed_steps),
        "steps_total": len(p.protocol),
        "complete": p.done,
        "next_step": getattr(p.next_step(), "id", ""),
    }
    return _Plan(session, used, p.run_dirs(), run_verdicts(p))


def collect(root: Path | str, progress: Progress | None = None, workers: int = 1) -> StudyData:
    """Read every participant of ``root``: run metrics (in ``workers`` processes),
    questionnaires, calibration, final questions."""
    results = ResultsRoot(root)
    problems: list[str] = []
    participants = []
    jobs: list[tuple[Participant, Path, set[str]]] = []
    sessions = []
    verdicts: dict[str, dict[str, dict[str, Any]]] = {}
    for p in _open_participants(results, problems):
        try:
            plan = _participant_plan(p)
        except _SESSION_ERRORS as exc:
            # A session.json that reads but whose content is not what it should be.
            problems.append(
                f"{p.id}: {_file_problem(exc, p.folder / SESSION_NAME)}; participant skipped"
            )
            continue
        participants.append(p)
        sessions.append(plan.session)
        verdicts[p.id] = plan.verdicts
        jobs += [(p, d, plan.used) for d in plan.run_dirs]
    dirs = [str(d) for _, d, _ in jobs]
    rows_of: list[tuple[dict[str, Any], str]] = []
    if workers > 1 and len(dirs) > 8:
        ctx = multiprocessing.get_context(mp_start_method())
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            for i, res in enumerate(pool.map(_metrics_row, dirs, chunksize=4), start=1):
                rows_of.append(res)
                _report_progress(progress, i, len(dirs))
    else:
        for i, d_str in enumerate(dirs, start=1):
            rows_of.append(_metrics_row(d_str))
            _report_progress(progress, i, len(dirs))
    rows = []
    for (p, d, used), (row, error) in zip(jobs, rows_of, strict=True):
        if error:
            problems.append(f"{p.id} {d.name}: {error}")
        row["participant"] = p.id
        row["run_id"] = d.name
        row["run_dir"] = str(d)
        row["used"] = d.name in used
        row.update(verdicts[p.id].get(d.name, {}))
        row.update(_run_quality(d))
        implausible = row.get("implausible")
        if isinstance(implausible, str) and implausible:
            # A log that cannot be what a run wrote (study.validity.log_plausibility): its
            # numbers are wrong, so it counts for nothing, kept as recorded or not.
            why = f"implausible log: {implausible}"
            row.update(valid=False, used=False, status="invalid", status_reason=why)
            row["invalid_reason"] = why
            problems.append(f"{p.id} {row.get('step')}: {d.name}: {why}; left out")
        if row["used"] and row.get("valid") is False and row.get("status") != "kept_invalid":
            # Completed its step under the rule of an earlier version (all-crashed and timed-out
            # traversals used to count): not valid, and not kept by the experimenter.
            why = row["invalid_reason"]
            row.update(used=False, status="invalid", status_reason=why)
            problems.append(
                f"{p.id} {row.get('step')}: {d.name} completed the step but is not valid ({why}) "
                "and was not kept as recorded; it is left out (redo the step, or keep the run "
                "with a reason, to change that)"
            )
        row["block"] = (
            p.condition_order.index(row["interface"]) + 1
            if row.get("interface") in INTERFACES
            else None
        )
        rows.append(row)
    runs = pd.DataFrame(rows)
    lead = [
        "participant",
        "interface",
        "block",
        "step",
        "kind",
        "recorded",
        "used",
        "status",
        "outcome",
    ]
    lead += ["course", "run_id"]
    if not runs.empty:
        runs = runs[[c for c in lead if c in runs.columns] + [c for c in runs if c not in lead]]
        if "finished" in runs:
            ended = runs.used & (runs["finished"] != True) & (runs["error"] == "")  # noqa: E712
            for r in runs[ended].itertuples():  # a run whose metrics failed has its problem
                problems.append(
                    f"{r.participant} {r.step}: the recorded run ended {r.outcome}; its traversal "
                    "measures are missing, so the participant drops out of those comparisons"
                )
        for p in participants:
            n_used = int(runs[(runs.participant == p.id) & runs.used].shape[0])
            if p.done and n_used != 4:
                problems.append(f"{p.id}: {n_used} recorded runs instead of 4")

    # Per participant and interface: the means of the used runs plus the questionnaires.
    keys = [k for k in (*RUN_MEASURE_KEYS, *CHANGE_KEYS) if not runs.empty and k in runs]
    if not runs.empty and runs["used"].any():
        table = participant_means(runs, keys)
    else:
        table = pd.DataFrame(columns=["participant", "interface", "n_runs", *keys])
    qrows = []
    for p in participants:
        for iface in INTERFACES:
            q = _questionnaire_scores(p, iface, problems)
            qrows.append({"participant": p.id, "interface": iface, **q})
    qdf = pd.DataFrame(qrows) if qrows else pd.DataFrame(columns=["participant", "interface"])
    table = qdf.merge(table, on=["participant", "interface"], how="left")
    if "n_runs" in table:
        table["n_runs"] = pd.to_numeric(table["n_runs"], errors="coerce").fillna(0).astype(int)
    order = {p.id: p.condition_order for p in participants}
    table.insert(
        2, "block", [order[r.participant].index(r.interface) + 1 for r in table.itertuples()]
    )
    table = table[table.drop(columns=["participant", "interface", "block"]).notna().any(axis=1)]
    table = table.sort_values(["participant", "interface"]).reset_index(drop=True)

    cal_rows = []
    final_rows = []
    for p in participants:
        cal = _parse_step_file(p, "calibration", "calibration", problems, calibration_spans)
        if cal is not None:
            cal_rows.append({"participant": p.id, **cal})
        fin = _parse_step_file(p, "final", "final questions", problems, _final_answers)
        if fin is not None:
            final_rows.append({"participant": p.id, **fin})
    calibration = pd.DataFrame(cal_rows, columns=["participant", *(k for k, _ in SPAN_KEYS)])
    final = pd.DataFrame(
        final_rows, columns=["participant", "preference", "more_sickness", "comments"]
    )
    for msg in problems:
        log.warning("%s", msg)
    return StudyData(Path(root), runs, table, pd.DataFrame(sessions), calibration, final, problems)


# ----------------------------------------------------------------------------------------------
# Figures


def _fmt(v: float, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:.{digits}f}"


def _p_text(p: float) -> str:
    if p is None or not math.isfinite(p):
        return "n/a"
    return "<0.001" if p < 0.001 else f"{p:.3f}"


def figure_paired(table: pd.DataFrame, stats: pd.DataFrame, path: Path) -> Path:
    """Participant-level outcomes per interface: boxes (IQR, median), mean diamonds, outlier
    circles, each participant's pair joined by a thin line, Holm-adjusted significance stars."""
    keys = [k for k in PAIRED_FIGURE_MEASURES if k in table.columns]
    ncol = 5
    nrow = max(1, math.ceil(len(keys) / ncol))
    fig = Figure(figsize=(3.1 * ncol, 2.9 * nrow), layout="constrained")
    st = stats.set_index("outcome") if not stats.empty else pd.DataFrame()
    for i, key in enumerate(keys):
        ax = fig.add_subplot(nrow, ncol, i + 1)
        o = MEASURE_BY_KEY[key]
        wide = table.pivot(index="participant", columns="interface", values=key)
        series = [
            wide[iface].dropna().to_numpy(float) if iface in wide else np.zeros(0)
            for iface in PLOT_ORDER
        ]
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
        both = wide.reindex(columns=list(PLOT_ORDER)).dropna()
        for _, r in both.iterrows():
            ax.plot(
                [0, 1], [r[iface] for iface in PLOT_ORDER], color=GREY, lw=0.6, alpha=0.6, zorder=1
            )
        ax.set_xticks([0, 1], ["Transmitter", "Body"])
        ax.set_title(o.label + (f" ({o.unit})" if o.unit else ""), fontsize=9)
        ax.tick_params(labelsize=8)
        if key in st.index:
            sig = st.loc[key, "significance"]
            if sig:
                vals = np.concatenate([s for s in series if len(s)])
                top = float(np.nanmax(vals)) if len(vals) else 1.0
                lo = float(np.nanmin(vals)) if len(vals) else 0.0
                h = (top - lo) * 0.06 or 0.05 * max(abs(top), 1.0)
                ax.plot(
                    [0, 0, 1, 1], [top + h, top + 2 * h, top + 2 * h, top + h], color="k", lw=0.8
                )
                ax.text(0.5, top + 2.2 * h, sig, ha="center", va="bottom", fontsize=11)
                ax.set_ylim(top=top + 4.5 * h)
    fig.suptitle(
        f"Participant-level outcomes (n = {table['participant'].nunique()}); "
        "orange transmitter, teal body; stars: Holm-adjusted p",
        fontsize=10,
    )
    fig.savefig(path, dpi=110)
    return path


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
    mats = co_change_matrices(table)
    vmax = max(float(np.nanmax(m)) if np.isfinite(m).any() else 0.0 for m in mats.values())
    vmax = vmax if vmax > 0 else 1.0
    fig = Figure(figsize=(10, 4.4), layout="constrained")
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
                    ax.text(
                        j,
                        i,
                        f"{v:.1f}",
                        ha="center",
                        va="center",
                        fontsize=8,
                        color="white" if v < 0.6 * vmax else "black",
                    )
        ax.set_title(f"({tag}) {INTERFACE_LABELS[iface]}", fontsize=10)
    if im is not None:  # two panels always draw; the check is for the type checker
        fig.colorbar(im, ax=list(axes), shrink=0.85, label="% of active control time")
    fig.suptitle("Pairwise command co-change (diagonal: single-command activity)", fontsize=10)
    fig.savefig(path, dpi=110)
    return path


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


def _draw_course_top(ax: Any, course: Course) -> None:
    for box in course.obstacles():
        hx, hy, hz = box.half_extents
        if 4 * hz < min(hx, hy):
            continue  # floor and ceiling slabs would hide everything in a top view
        corners = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]])
        world = corners @ box.rotation().T + np.asarray(box.center)
        is_gate = box.name.startswith("gate")
        ax.add_patch(
            Polygon(
                world[:, :2],
                closed=True,
                facecolor="0.2" if is_gate else "0.6",
                edgecolor="none",
                zorder=0,
            )
        )
    for g in course.gates:
        c = np.asarray(g.center)
        ax.plot(c[0], c[1], "k+", ms=6, zorder=5)
        ax.annotate(f"G{g.index + 1}", c[:2], textcoords="offset points", xytext=(4, 4), fontsize=7)


def _choose_trajectory_runs(runs: pd.DataFrame, course_id: str, participant: str | None):
    sel = runs[runs["used"].astype(bool) & (runs["course"] == course_id)]
    if sel.empty:
        return None, {}
    pids = [participant] if participant else sorted(sel["participant"].unique())
    for pid in pids:
        mine = sel[sel["participant"] == pid]
        if set(mine["interface"]) >= set(INTERFACES):
            return pid, {
                iface: Path(mine[mine["interface"] == iface].iloc[0]["run_dir"])
                for iface in INTERFACES
            }
    return None, {}


def _figure_course(run: RunFolder) -> Course | None:
    """The course of the trajectory figure; drawn without it when it cannot be used (not found,
    or changed since the run: the figure never shows geometry the run was not flown on)."""
    try:
        return run.course()
    except RunCourseError as exc:
        log.warning("trajectory figure without the course: %s", exc)
        return None


def figure_trajectories(
    runs: pd.DataFrame, path: Path, course_id: str = "course2", participant: str | None = None
) -> Path | None:
    """One participant's recorded runs of one course under both interfaces: (a) top view, thin
    lines for every agent, thick for the focal agent; (b) the centroid's height along the course
    with the gates' vertical openings."""
    if runs.empty or "course" not in runs:
        return None
    pid, dirs = _choose_trajectory_runs(runs, course_id, participant)
    if not dirs:
        log.warning("no participant with recorded %s runs under both interfaces", course_id)
        return None
    runs_read = {iface: read_run(d) for iface, d in dirs.items()}
    course = _figure_course(next(iter(runs_read.values())))
    fig = Figure(figsize=(12, 5.2), layout="constrained")
    ax_top, ax_h = fig.subplots(1, 2, width_ratios=[1.25, 1])
    if course is not None:
        _draw_course_top(ax_top, course)
        wp = course.waypoints()
    else:
        wp = None
    for iface in PLOT_ORDER:
        run = runs_read[iface]
        n = run.n_agents
        pos = run.pos
        xs, ys, zs = pos[:, :, 0], pos[:, :, 1], pos[:, :, 2]
        status = run.status
        color = COLORS[iface]
        for i in range(n):
            alive = status[:, i] < AgentStatus.CRASHED
            ax_top.plot(xs[alive, i], ys[alive, i], color=color, lw=0.4, alpha=0.35)
        focal = run.focal
        rows = np.arange(len(focal))
        ok = focal >= 0
        fx = np.where(ok, xs[rows, np.clip(focal, 0, n - 1)], np.nan)
        fy = np.where(ok, ys[rows, np.clip(focal, 0, n - 1)], np.nan)
        ls = "-" if iface == Interface.BODY else "--"
        ax_top.plot(fx, fy, color=color, lw=2.2, ls=ls, label=f"{INTERFACE_LABELS[iface]} (focal)")
        c = run.centroid
        good = np.isfinite(c).all(axis=1)
        if wp is not None and good.any():
            s = _along_track(c[good], wp)
            ax_h.plot(s, c[good, 2], color=color, lw=1.8, ls=ls, label=INTERFACE_LABELS[iface])
            fz = np.where(ok, zs[rows, np.clip(focal, 0, n - 1)], np.nan)
            ax_h.plot(s, fz[good], color=color, lw=0.6, alpha=0.6)
    if course is not None and wp is not None:
        s_g = _along_track(np.array([g.center for g in course.gates]), wp)
        for g, sg in zip(course.gates, s_g, strict=True):
            z0, z1 = g.center[2] - g.height / 2, g.center[2] + g.height / 2
            ax_h.plot([sg, sg], [z0, z1], color="k", lw=3, solid_capstyle="butt")
            ax_h.text(sg, z1 + 0.2, f"G{g.index + 1}", ha="center", fontsize=7)
    ax_top.set_aspect("equal", adjustable="datalim")
    ax_top.set_xlabel("x (m)")
    ax_top.set_ylabel("y (m)")
    ax_top.set_title(f"(a) {course_id}, {pid}: horizontal paths (top view)", fontsize=10)
    ax_top.legend(fontsize=8, loc="best")
    ax_h.set_xlabel("distance along the course (m)")
    ax_h.set_ylabel("height (m)")
    ax_h.set_title("(b) centroid height (thick), focal agent (thin), gate openings", fontsize=10)
    ax_h.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    return path


def calibration_summary(cal: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for key, label in SPAN_KEYS:
        v = cal[key].dropna().to_numpy(float) if key in cal else np.zeros(0)
        rows.append(
            {
                "span": key,
                "label": label,
                "n": len(v),
                "mean": float(v.mean()) if len(v) else math.nan,
                "sd": float(v.std(ddof=1)) if len(v) > 1 else math.nan,
                "min": float(v.min()) if len(v) else math.nan,
                "max": float(v.max()) if len(v) else math.nan,
            }
        )
    return pd.DataFrame(rows)


def _span_digits(key: str) -> int:
    return 1 if key.endswith("_deg") else 2


def figure_calibration_table(summary: pd.DataFrame, path: Path) -> Path:
    n = int(summary["n"].max()) if len(summary) else 0
    cells = [
        [
            r.label,
            f"{_fmt(r.mean, _span_digits(r.span))} ± {_fmt(r.sd, _span_digits(r.span))}",
            f"{_fmt(r.min, _span_digits(r.span))}–{_fmt(r.max, _span_digits(r.span))}",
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
    fig.savefig(path, dpi=120)
    return path


def figure_subjective(final: pd.DataFrame, path: Path) -> Path:
    fig = Figure(figsize=(7.5, 2.6), layout="constrained")
    ax = fig.add_subplot()
    questions = (("preference", "Preference"), ("more_sickness", "More motion sickness"))
    seg_colors = {"body": TEAL, "neutral": GREY, "transmitter": ORANGE}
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
    fig.savefig(path, dpi=110)
    return path


# ----------------------------------------------------------------------------------------------
# report.md


def _md_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def _stats_rows(stats: pd.DataFrame, family: str) -> list[list[str]]:
    rows = []
    for r in stats[stats["family"] == family].itertuples():
        improved = "" if r.n_improved is None or pd.isna(r.n_improved) else f"{int(r.n_improved)}"
        rows.append(
            [
                r.label + (f" ({r.unit})" if r.unit else ""),
                str(r.n),
                _fmt(r.mean_transmitter),
                _fmt(r.mean_body),
                _fmt(r.difference),
                _fmt(r.percent_change, 1),
                improved,
                _fmt(r.W, 1),
                _p_text(r.p),
                _p_text(r.p_holm) + (f" {r.significance}" if r.significance else ""),
                _fmt(r.rank_biserial),
            ]
        )
    return rows


def _run_status_lines(runs: pd.DataFrame) -> list[str]:
    """The report's list of recorded runs that were excluded, kept although invalid, or flagged
    for their timing or input quality (study.validity)."""
    if runs.empty or "status" not in runs:
        return []
    rec = runs[runs["recorded"].astype(bool)] if "recorded" in runs else runs
    lines: list[str] = []
    for r in rec.sort_values(["participant", "run_id"]).itertuples():
        status = getattr(r, "status", None)
        where = f"{r.participant} `{r.step}` ({r.run_id})"
        if status == "kept_invalid":
            lines.append(
                f"- {where}: **kept as recorded** although {r.status_reason}; "
                f"the experimenter's reason: {r.keep_reason}"
            )
        elif status in ("invalid", "superseded", "not_counted"):
            lines.append(f"- {where}: **excluded**: {r.status_reason or status}")
        flags = getattr(r, "quality_flags", "")
        if isinstance(flags, str) and flags:
            used = "used" if bool(r.used) else "not used"
            lines.append(f"- {where}: **flagged** ({used}): {flags}")
    if not lines:
        return [
            "## Run validity and timing quality",
            "",
            "Every recorded run that counts was valid, and none was flagged for timing or input.",
            "",
        ]
    return [
        "## Run validity and timing quality",
        "",
        "Only valid runs count (the swarm finished the course), unless the experimenter kept an "
        "invalid one as recorded; a run is flagged when it had input faults or its tick "
        f"lateness p99 was above {LATENESS_P99_LIMIT_MS:g} ms.",
        "",
        *lines,
        "",
    ]


def write_markdown(
    out: Path,
    data: StudyData,
    stats: pd.DataFrame,
    cal_summary: pd.DataFrame,
    figures: dict[str, Path | None],
) -> Path:
    s = data.sessions
    n = len(s)
    lines = ["# Study report", ""]
    if data.synthetic:
        lines += [
            "> **Synthetic data.** Some or all participants are synthetic (`swarm-study demo`): "
            "these numbers test the pipeline and say nothing about people.",
            "",
        ]
    used = data.runs[data.runs["used"].astype(bool)] if not data.runs.empty else data.runs
    complete = int(s["complete"].sum()) if n else 0
    firsts = s["first"].value_counts().to_dict() if n else {}
    lines += [
        f"Results root: `{data.root}`",
        "",
        f"- Participants: {n} ({complete} with a complete session); starting with body motion: "
        f"{firsts.get(Interface.BODY, 0)}, with the transmitter: "
        f"{firsts.get(Interface.TRANSMITTER, 0)}.",
        f"- Run folders: {len(data.runs)}; recorded runs used: {len(used)} "
        f"(the two recorded runs per interface are averaged per participant).",
        "- Tests: exact two-sided Wilcoxon signed-rank tests on body minus transmitter (all "
        "sign flips, zeros dropped, ties with average ranks), Holm adjustment within each "
        "outcome family; effect size: matched-pairs rank-biserial r (positive: larger with "
        "body motion). Stars: Holm-adjusted * p < 0.05, ** p < 0.01, *** p < 0.001.",
        "",
        "Tables: [runs.csv](runs.csv) (one row per run), [participants.csv](participants.csv) "
        "(one row per participant and interface), [stats.csv](stats.csv) (one row per outcome), "
        "[calibration_spans.csv](calibration_spans.csv).",
        "",
    ]
    if data.problems:
        lines += ["## Problems found", ""] + [f"- {m}" for m in data.problems] + [""]
    lines += _run_status_lines(data.runs)
    headers = [
        "Outcome",
        "n",
        "Transmitter",
        "Body",
        "Diff.",
        "% change",
        "Improved",
        "W",
        "p",
        "Holm p",
        "r",
    ]
    lines += ["## Results by outcome family", ""]
    for fam in FAMILIES:
        if stats.empty or not (stats["family"] == fam).any():
            continue
        lines += [f"### {FAMILY_LABELS[fam]}", "", _md_table(headers, _stats_rows(stats, fam)), ""]
    lines += [
        "*Improved*: participants whose mean was better with body motion (lower or higher, as "
        "the outcome's direction says); blank where no direction is better.",
        "",
        "## Figures",
        "",
    ]
    captions = {
        "paired": "Participant-level outcomes for transmitter (orange) and body motion (teal). "
        "Boxes show interquartile ranges with median lines, diamonds means, circles outliers; "
        "grey lines join each participant's pair.",
        "co_change": "Pairwise command co-change for (a) body motion and (b) the transmitter. "
        "Off-diagonal cells: percentage of active control time with both commands changing; "
        "diagonal: single-command activity; averaged across participants on a shared colour "
        "scale.",
        "trajectories": "Example course trajectories of one participant under each interface: "
        "(a) horizontal paths (thin: agents, thick: focal agent), (b) centroid height along "
        "the course with the gates' vertical openings.",
        "calibration": "Calibrated input spans across participants (the paper's Table I).",
        "subjective": "Interface preference and the interface associated with more motion "
        "sickness.",
    }
    for key, cap in captions.items():
        f = figures.get(key)
        if f is None:
            lines += [f"*{cap}* — not drawn: no data for it.", ""]
            continue
        lines += [f"![{key}](figures/{f.name})", "", f"*{cap}*", ""]
    lines += ["## Calibrated input spans (Table I)", ""]
    from devices.calibration import TABLE_I

    cal_rows = []
    for r in cal_summary.itertuples():
        dg = _span_digits(r.span)
        pm, psd, plo, phi = TABLE_I[r.span]
        cal_rows.append(
            [
                r.label,
                str(r.n),
                f"{_fmt(r.mean, dg)} ± {_fmt(r.sd, dg)}",
                f"{_fmt(r.min, dg)}–{_fmt(r.max, dg)}",
                f"{pm:.{dg}f} ± {psd:.{dg}f} ({plo:.{dg}f}–{phi:.{dg}f})",
            ]
        )
    lines += [
        _md_table(["Input span", "N", "Mean ± SD", "Range", "Paper (N = 14)"], cal_rows),
        "",
        "## Final questions",
        "",
    ]
    fin = data.final
    rows = []
    for col, label in (("preference", "Preferred"), ("more_sickness", "More motion sickness")):
        counts = fin[col].value_counts().to_dict() if len(fin) else {}
        rows.append([label, *(str(counts.get(o, 0)) for o in FINAL_OPTIONS)])
    lines += [_md_table(["Question", *FINAL_OPTIONS], rows), ""]
    comments = [(r.participant, r.comments) for r in fin.itertuples() if r.comments]
    if comments:
        lines += ["Comments:", ""] + [f"- {pid}: {c}" for pid, c in comments] + [""]
    lines += ["## Sessions", ""]
    srows = [
        [
            r.participant,
            f"{r.first} → {r.second}",
            f"{r.steps_completed}/{r.steps_total}",
            r.next_step or "done",
            "yes" if r.synthetic else "no",
        ]
        for r in s.itertuples()
    ]
    lines += [_md_table(["Participant", "Order", "Steps", "Next step", "Synthetic"], srows), ""]
    path = out / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


# ----------------------------------------------------------------------------------------------


def analyze(
    root: Path | str,
    out: Path | str,
    progress: Progress | None = None,
    trajectory_course: str = "course2",
    trajectory_participant: str | None = None,
    workers: int = 1,
) -> Report:
    """Analyse the results root ``root`` into the folder ``out`` (created; files in it are
    replaced: it holds derived data only, never participant data)."""
    root, out = Path(root), Path(out)
    if not (root / "ledger.csv").exists():
        raise RecordError(f"{root} is not a results root (no ledger.csv)")
    if out.resolve() == root.resolve() or root.resolve() in out.resolve().parents:
        raise RecordError("the output folder must be outside the results root")
    out.mkdir(parents=True, exist_ok=True)
    figdir = out / "figures"
    figdir.mkdir(exist_ok=True)
    data = collect(root, progress, workers)
    stats = compare(data.participants)
    files: dict[str, Path] = {}
    data.runs.to_csv(out / "runs.csv", index=False)
    data.participants.to_csv(out / "participants.csv", index=False)
    stats.to_csv(out / "stats.csv", index=False)
    cal_summary = calibration_summary(data.calibration)
    data.calibration.to_csv(out / "calibration_spans.csv", index=False)
    files.update(
        runs=out / "runs.csv",
        participants=out / "participants.csv",
        stats=out / "stats.csv",
        calibration_spans=out / "calibration_spans.csv",
    )
    has_runs = bool(len(data.participants)) and int(data.participants["n_runs"].sum()) > 0
    steps: list[tuple[str, Callable[[], Path | None]]] = [
        (
            "paired",
            lambda: (
                figure_paired(data.participants, stats, figdir / "paired_outcomes.png")
                if has_runs
                else None
            ),
        ),
        (
            "co_change",
            lambda: (
                figure_co_change(data.participants, figdir / "co_change.png") if has_runs else None
            ),
        ),
        (
            "trajectories",
            lambda: figure_trajectories(
                data.runs,
                figdir / f"trajectories_{trajectory_course}.png",
                trajectory_course,
                trajectory_participant,
            ),
        ),
        (
            "calibration",
            lambda: (
                figure_calibration_table(cal_summary, figdir / "calibration_spans.png")
                if len(data.calibration)
                else None
            ),
        ),
        (
            "subjective",
            lambda: (
                figure_subjective(data.final, figdir / "subjective_responses.png")
                if len(data.final)
                else None
            ),
        ),
    ]
    figures: dict[str, Path | None] = {}
    for i, (name, draw) in enumerate(steps, start=1):
        if progress is not None:
            progress("figures", i, len(steps))
        log.info("figure %d of %d: %s", i, len(steps), name)
        figures[name] = draw()
        if figures[name] is not None:
            files[f"figure_{name}"] = figures[name]  # type: ignore[assignment]
    files["report"] = write_markdown(out, data, stats, cal_summary, figures)
    return Report(out, files, stats, data)
