"""The study report: tables and the paper's figures from a results root (paper section IV).

:func:`analyze` reads every participant of a results root and writes into ``out``:

* ``runs.csv``: one row per run folder (practice and repeated attempts included; ``used`` marks
  the recorded runs that completed a protocol step and enter the statistics);
* ``participants.csv``: one row per participant and interface: the mean of the two recorded runs
  of every run outcome, the co-change diagonal, and the questionnaire scores of that block;
* ``stats.csv``: one row per outcome: Holm family (name, label, size m), n, means, SDs,
  difference (body - transmitter), percent change, participant counts, W, exact p,
  Holm-adjusted p within the family, effect size, and the sentence the paper would write;
* ``calibration_spans.csv``: the five calibrated spans per participant (the paper's Table I);
* ``figures/``: the paper's Figs. 3-8 and Table I, each as PNG (300 dpi), PDF and SVG
  (:mod:`study.analysis.figures`);
* ``report.md`` tying them together: the Holm families, each family's table and sentences
  (:mod:`study.analysis.text`), every figure with its caption and how its runs were chosen.
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import os
import queue
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from core.errors import LogError, SwarmStudyError
from core.fanout import default_start_method as mp_start_method
from core.fanout import map_tasks, watch_parent
from core.kinds import INTERFACES, Interface, RunOutcome
from sim.logger import read_meta
from study.analysis.figures import (
    TURN_LEAD_S,
    Chosen,
    RunCache,
    choose_runs,
    figure_calibration_table,
    figure_co_change,
    figure_course_layouts,
    figure_files,
    figure_paired,
    figure_subjective,
    figure_trajectories,
    figure_turn,
    layout_courses,
    span_digits,
    turn_gates,
)
from study.analysis.metrics import compute_metrics
from study.analysis.stats import (
    ALPHA,
    CHANGE_KEYS,
    FAMILIES,
    FAMILY_LABELS,
    MEASURES,
    RUN_MEASURE_KEYS,
    compare,
    min_attainable_p,
    pairs_needed,
    participant_means,
)
from study.analysis.text import display_unit, display_value, md_label, outcome_sentence
from study.records.participants import SESSION_NAME, Participant, RecordError, ResultsRoot
from study.records.protocol import INTERFACE_LABELS
from study.records.questionnaires import (
    FINAL_OPTIONS,
    TLX_KEYS,
    FinalResponse,
    ResponseError,
    SUSResponse,
    TLXResponse,
)
from study.records.sample import balance_lines, settings_changes, withdrawal_note
from study.records.validity import LATENESS_P99_LIMIT_MS, meta_validity, quality_flags

log = logging.getLogger(__name__)

__all__ = [
    "Report",
    "StudyData",
    "analyze",
    "attainability_note",
    "calibration_spans",
    "collect",
    "mp_start_method",
    "redone_steps",
    "run_verdicts",
]

# The five spans of the paper's Table I, as devices.body.calibration.CalibrationRanges.spans() names
# them: opposing excursions combined for angles, max - min for positions.
SPAN_KEYS: tuple[tuple[str, str], ...] = (
    ("sagittal_torso_deg", "Sagittal torso (°)"),
    ("lateral_torso_deg", "Lateral torso (°)"),
    ("head_yaw_deg", "Head yaw (°)"),
    ("controller_separation_m", "Controller separation (m)"),
    ("controller_height_m", "Controller height (m)"),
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
    notes: list[str] = field(default_factory=list)  # withdrawals, condition-order balance
    redone: list[str] = field(default_factory=list)  # redone_steps of every participant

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
    its ``ranges`` (devices.body.calibration)."""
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
        from devices.body.calibration import CalibrationRanges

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


def _open_participants(
    results: ResultsRoot, problems: list[str], notes: list[str] | None = None
) -> list[Participant]:
    """Every participant of the ledger that has a session manifest, in ledger order (as
    :meth:`ResultsRoot.participants`), except that one whose ``session.json`` cannot be read is a
    problem and is skipped rather than stopping the analysis, and that a withdrawn participant
    is left out with a note (:mod:`study.records.sample`)."""
    out = []
    try:
        gone = results.withdrawals()
    except RecordError as exc:
        problems.append(f"{exc}; no withdrawal applied")
        gone = {}
    for pid in results.participant_ids():
        if pid in gone:
            if notes is not None:
                notes.append(withdrawal_note(gone[pid]))
            continue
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


def redone_steps(p: Participant) -> list[str]:
    """One line per redone step of ``p`` that completed with a file (a questionnaire, the
    calibration, the demographics): the superseded file (it stays on disk, unused), the
    experimenter's reason and the file that counts now. Redone run steps are not here: their
    runs are in the run list, excluded with the redo's reason."""
    lines = []
    for rec in p.session.get("steps_completed", []):
        sup = rec.get("superseded")
        if sup is None or "file" not in rec:
            continue
        step = rec.get("step", "")
        reason = (sup or {}).get("reason") or "no reason recorded"
        now = p.step_record(step)
        instead = (
            f"the answers used are in `{now['file']}`"
            if now is not None and "file" in now
            else "not yet done again"
        )
        lines.append(
            f"{p.id} `{step}`: redone because {reason} (at {(sup or {}).get('at', '?')}); "
            f"`{rec['file']}` is superseded and not used, {instead}"
        )
    return lines


def _run_quality(run_dir: Path) -> dict[str, Any]:
    """The timing-quality flags of a run folder (study.records.validity), for runs.csv and the report."""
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
    redone: list[str]  # redone_steps(p)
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
    return _Plan(session, redone_steps(p), used, p.run_dirs(), run_verdicts(p))


def collect(root: Path | str, progress: Progress | None = None, workers: int = 1) -> StudyData:
    """Read every participant of ``root``: run metrics (in ``workers`` processes),
    questionnaires, calibration, final questions."""
    results = ResultsRoot(root)
    problems: list[str] = []
    participants = []
    jobs: list[tuple[Participant, Path, set[str]]] = []
    sessions = []
    verdicts: dict[str, dict[str, dict[str, Any]]] = {}
    notes: list[str] = []
    redone: list[str] = []
    for p in _open_participants(results, problems, notes):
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
        redone += plan.redone
        verdicts[p.id] = plan.verdicts
        jobs += [(p, d, plan.used) for d in plan.run_dirs]
    dirs = [str(d) for _, d, _ in jobs]
    rows_of: list[tuple[dict[str, Any], str]] = map_tasks(
        _metrics_row,
        [(d,) for d in dirs],
        workers=workers if len(dirs) > 8 else 1,
        progress=lambda i, n: _report_progress(progress, i, n),
        names=[f"{p.id} {d.name}" for p, d, _ in jobs],
    )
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
            # A log that cannot be what a run wrote (study.records.validity.log_plausibility): its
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
    problems += settings_changes(participants)
    notes += balance_lines(participants, withdrawn=sum("withdrew" in n for n in notes))
    return StudyData(
        Path(root),
        runs,
        table,
        pd.DataFrame(sessions),
        calibration,
        final,
        problems,
        notes,
        redone,
    )


# ----------------------------------------------------------------------------------------------
# Tables of the report


def _fmt(v: float, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:.{digits}f}"


def _p_text(p: float) -> str:
    if p is None or not math.isfinite(p):
        return "n/a"
    return "<0.001" if p < 0.001 else f"{p:.3f}"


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


def add_sentences(stats: pd.DataFrame) -> pd.DataFrame:
    """``stats`` with a ``sentence`` column: each outcome as the paper would state it
    (:func:`study.analysis.text.outcome_sentence`)."""
    if stats.empty:
        return stats
    out = stats.copy()
    out["sentence"] = [outcome_sentence(r) for r in out.to_dict("records")]
    return out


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
        scale = display_value(r.outcome, 1.0)
        unit = display_unit(r.outcome, r.unit)
        rows.append(
            [
                md_label(r.label) + (f" ({unit})" if unit else ""),
                str(r.n),
                _fmt(scale * r.mean_transmitter),
                _fmt(scale * r.mean_body),
                _fmt(scale * r.difference),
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
    for their timing or input quality (study.records.validity): one line per run, with one status
    (excluded, kept as recorded, or flagged and used or not); a run both excluded or kept and
    flagged has its flags on the same line."""
    if runs.empty or "status" not in runs:
        return []
    rec = runs[runs["recorded"].astype(bool)] if "recorded" in runs else runs
    lines: list[str] = []
    for r in rec.sort_values(["participant", "run_id"]).itertuples():
        status = getattr(r, "status", None)
        where = f"{r.participant} `{r.step}` ({r.run_id})"
        flags = getattr(r, "quality_flags", "")
        flags = flags if isinstance(flags, str) else ""
        also = f"; also flagged: {flags}" if flags else ""
        if status == "kept_invalid":
            lines.append(
                f"- {where}: **kept as recorded** although {r.status_reason}; "
                f"the experimenter's reason: {r.keep_reason}{also}"
            )
        elif status in ("invalid", "superseded", "not_counted"):
            lines.append(f"- {where}: **excluded**: {r.status_reason or status}{also}")
        elif flags:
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


def attainability_note(stats: pd.DataFrame, family: str) -> str:
    """What the exact test cannot show in ``family`` with the pairs there are ("" when every
    outcome can reach p < ALPHA): with n pairs the smallest two-sided p is 2 / 2^n
    (:func:`study.analysis.stats.min_attainable_p`), above ALPHA for n < 6; Holm's adjustment over the
    family's m tested outcomes multiplies that floor by m; and an outcome with zero differences
    has the floor of its nonzero ones (``p_min``)."""
    rows = stats[(stats["family"] == family) & (stats["n"] > 0)]
    if rows.empty:
        return ""
    n = int(rows["n"].max())
    m = int(rows["p"].notna().sum())
    floor = min_attainable_p(n)
    need = pairs_needed(ALPHA)
    if floor >= ALPHA:
        return (
            f"With n = {n} pairs no exact two-sided test can reach p < {ALPHA:g} (the smallest "
            f"attainable p is 2/2^{n} = {floor:.3f}; it takes at least {need} pairs), so no "
            "outcome of this family can be significant at this sample size, whatever the data."
        )
    notes = []
    if m * floor >= ALPHA:
        notes.append(
            f"With n = {n} pairs the smallest attainable p is 2/2^{n} = {floor:.3f}, and Holm's "
            f"adjustment over m = {m} outcomes makes it {m * floor:.3f}: no outcome of this "
            f"family can reach a Holm-adjusted p < {ALPHA:g} (that takes "
            f"{pairs_needed(ALPHA, m)} pairs)."
        )
    few = rows[(rows["p_min"] >= ALPHA) & (rows["n_nonzero"] < n)] if "p_min" in rows else rows[:0]
    if len(few):
        named = ", ".join(
            f"{md_label(r.label)} ({int(r.n_nonzero)} of {int(r.n)} differences nonzero)"
            for r in few.itertuples()
        )
        notes.append(
            f"Too few nonzero differences for any exact two-sided test to reach p < {ALPHA:g}: "
            f"{named}."
        )
    return " ".join(notes)


def _family_lines(stats: pd.DataFrame) -> list[str]:
    """The Holm families: name, label, members and size, as the statistics used them."""
    lines = [
        "## Holm families",
        "",
        "Holm's adjustment runs within each family (`family` in stats.csv); the families are "
        "those the paper's adjusted p-values imply (study/analysis/stats.py states the check).",
        "",
    ]
    rows = []
    for fam in FAMILIES:
        members = [m for m in MEASURES if m.family == fam]
        tested = int((stats["family"] == fam).sum()) if not stats.empty else 0
        rows.append(
            [
                f"`{fam}`",
                FAMILY_LABELS[fam],
                ", ".join(md_label(m.label) for m in members),
                f"{tested} of {len(members)}",
            ]
        )
    lines += [_md_table(["Family", "Label", "Outcomes", "m (tested)"], rows), ""]
    return lines


@dataclass(frozen=True)
class FigureInfo:
    """One figure of the report: its PNG (the PDF and SVG beside it), caption and notes."""

    png: Path
    caption: str
    notes: tuple[str, ...] = ()


FIGURE_TITLES = {
    "course_layouts": "Fig. 3: obstacle course layouts",
    "paired": "Fig. 4: participant-level outcomes",
    "subjective": "Fig. 5: comparative responses",
    "co_change": "Fig. 6: pairwise command co-change",
    "turn": "Fig. 7: representative 90° turn",
    "trajectories": "Fig. 8: example trajectories",
    "calibration": "Table I: calibrated input spans",
}


def write_markdown(
    out: Path,
    data: StudyData,
    stats: pd.DataFrame,
    cal_summary: pd.DataFrame,
    figures: dict[str, FigureInfo | None],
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
        "(one row per participant and interface), [stats.csv](stats.csv) (one row per outcome, "
        "with its family and sentence), [calibration_spans.csv](calibration_spans.csv).",
        "",
    ]
    if data.notes:
        lines += ["## Participants", ""] + [f"- {m}" for m in data.notes] + [""]
    if data.problems:
        lines += ["## Problems found", ""] + [f"- {m}" for m in data.problems] + [""]
    lines += _run_status_lines(data.runs)
    if data.redone:
        lines += [
            "## Redone steps",
            "",
            "A step the experimenter had done again, with the reason given; the superseded "
            "file stays in the participant's folder and only the newer answers are used.",
            "",
            *(f"- {m}" for m in data.redone),
            "",
        ]
    lines += _family_lines(stats)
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
    lines += [
        "## Results by outcome family",
        "",
        "Each family's table, then each outcome as the paper's results section would state it "
        "(means as body motion versus transmitter; p Holm-adjusted within the family).",
        "",
    ]
    for fam in FAMILIES:
        if stats.empty or not (stats["family"] == fam).any():
            continue
        m = int((stats["family"] == fam).sum())
        lines += [
            f"### {FAMILY_LABELS[fam]} (family `{fam}`, m = {m})",
            "",
            _md_table(headers, _stats_rows(stats, fam)),
            "",
        ]
        if note := attainability_note(stats, fam):
            lines += [f"*{note}*", ""]
        sentences = stats.loc[stats["family"] == fam, "sentence"]
        lines += [f"- {md_label(t)}" for t in sentences] + [""]
    lines += [
        "*Improved*: participants whose mean was better with body motion (lower or higher, as "
        "the outcome's direction says); blank where no direction is better.",
        "",
        "## Figures",
        "",
        "Each figure as PNG (300 dpi), PDF and SVG in `figures/`.",
        "",
    ]
    for key, title in FIGURE_TITLES.items():
        info = figures.get(key)
        lines += [f"### {title}", ""]
        if key not in figures:
            lines += ["Not drawn: left out of this analysis.", ""]
            continue
        if info is None:
            lines += ["Not drawn: no data for it.", ""]
            continue
        f = info.png
        links = ", ".join(f"[{p.suffix[1:].upper()}](figures/{p.name})" for p in figure_files(f))
        lines += [f"![{key}](figures/{f.name})", "", f"*{info.caption}* ({links})", ""]
        lines += [*info.notes, ""] if info.notes else []
    lines += ["## Calibrated input spans (Table I)", ""]
    from devices.body.calibration import TABLE_I

    cal_rows = []
    for r in cal_summary.itertuples():
        dg = span_digits(r.span)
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
# The figures and their captions


def _chosen_note(chosen: Chosen) -> str:
    if chosen.difference_s is None:
        return f"Participant {chosen.participant}, {chosen.rule}."
    return (
        f"Participant {chosen.participant}, chosen as {chosen.rule} (its difference: "
        f"{chosen.difference_s:+.1f} s)."
    )


def _draw_figures(
    data: StudyData,
    stats: pd.DataFrame,
    cal_summary: pd.DataFrame,
    figdir: Path,
    course_id: str,
    participant: str | None,
    progress: Progress | None,
    only: Collection[str] | None = None,
    workers: int = 1,
) -> dict[str, FigureInfo | None]:
    """Every figure of the report (those named in ``only``, if given), with its caption; None
    for one that has no data. With ``workers`` > 1 they are drawn in that many forked
    processes (:func:`_draw_parallel`)."""
    has_runs = bool(len(data.participants)) and int(data.participants["n_runs"].sum()) > 0
    cache = RunCache()
    state: dict[str, Any] = {}
    found = layout_courses(data.runs)  # cheap (meta.json and the course files): read up front
    state["courses"] = {c.id: c for c in found}

    def courses() -> FigureInfo | None:
        if not found:
            return None
        png = figure_course_layouts(found, figdir / "fig3_course_layouts.png")
        names = ", ".join(f"{c.id} ({c.turn or 'no'} turn)" for c in found)
        return FigureInfo(
            png,
            "Obstacle course layouts. Labels G1–G7 mark the gate sequence; dashed arrows show "
            f"traversal direction; black bars are the gate openings. Courses: {names}.",
        )

    def paired() -> FigureInfo | None:
        if not has_runs:
            return None
        png = figure_paired(data.participants, stats, figdir / "fig4_paired_outcomes.png")
        return FigureInfo(
            png,
            f"Participant-level outcomes for transmitter and body-motion control (n = "
            f"{data.participants['participant'].nunique()}). Boxes show interquartile ranges "
            "with median lines; diamonds indicate means and circles outliers; grey lines join "
            "each participant's pair. Orange denotes transmitter and teal body motion. Stars "
            "mark Holm-adjusted paired comparisons (`*` p < 0.05, `**` p < 0.01, `***` p < 0.001). "
            "Collection yield in %.",
        )

    def subjective() -> FigureInfo | None:
        if not len(data.final):
            return None
        png = figure_subjective(data.final, figdir / "fig5_subjective_responses.png")
        return FigureInfo(
            png,
            f"Comparative responses after both interface blocks (n = {len(data.final)}): "
            "interface preference, and the interface associated with greater motion sickness.",
        )

    def co_change() -> FigureInfo | None:
        if not has_runs:
            return None
        png = figure_co_change(data.participants, figdir / "fig6_co_change.png")
        return FigureInfo(
            png,
            "Pairwise command co-change for (a) body-motion and (b) transmitter control. "
            "Off-diagonal cells: percentage of active control time with both commands "
            "changing; diagonal: single-command activity; averaged across participants on a "
            "shared colour scale.",
        )

    def turn() -> FigureInfo | None:
        course = state.get("courses", {}).get(course_id)
        gates = turn_gates(course)
        chosen = choose_runs(data.runs, course_id, participant, cache, gates)
        state["chosen"] = chosen
        if chosen is None:
            return None
        drawn = figure_turn(chosen, figdir / f"fig7_turn_{course_id}.png", course_id)
        if drawn is None:
            return None
        png, summary = drawn
        ga, gb = gates
        b, t = summary[Interface.BODY], summary[Interface.TRANSMITTER]
        notes = [
            f"- {INTERFACE_LABELS[i]}: interval {s.window.start:.2f}–{s.window.end:.2f} s of the "
            f"run (G{ga} at {s.window.gate_a:.2f} s), {s.window.end - s.window.gate_a:.2f} s "
            f"from G{ga} to G{gb}; forward command positive for {100 * s.forward_positive:.1f} % "
            "of it."
            for i, s in summary.items()
        ]
        return FigureInfo(
            png,
            f"Representative 90° turn on {course_id}, shown from {TURN_LEAD_S:g} s before "
            f"G{ga} to the G{gb} crossing. (a) Top-view swarm-centroid trajectories. (b) "
            f"Delivered commands in physical units, aligned to G{ga} (t = 0); solid teal "
            "indicates body motion and dashed orange the transmitter. Vertical lines mark the "
            f"G{gb} crossings. The delivered forward command was positive for "
            f"{100 * b.forward_positive:.1f} % of the displayed body-motion interval and "
            f"{100 * t.forward_positive:.1f} % of the displayed transmitter interval.",
            (_chosen_note(chosen), "", *notes),
        )

    def trajectories() -> FigureInfo | None:
        chosen = state.get("chosen")
        if chosen is None:  # no turn figure (no run crossed both turn gates): any runs
            chosen = choose_runs(data.runs, course_id, participant, cache)
        if chosen is None:
            return None
        png = figure_trajectories(chosen, figdir / f"fig8_trajectories_{course_id}.png", course_id)
        return FigureInfo(
            png,
            f"Example {course_id} trajectories for one participant: (a) horizontal paths and "
            "(b) gate-aligned heights under each interface. Thin lines show non-focal agents, "
            "thick lines the focal agent, and black markers gate locations and openings "
            "(horizontal width in (a), vertical extent in (b)).",
            (_chosen_note(chosen),),
        )

    def calibration() -> FigureInfo | None:
        if not len(data.calibration):
            return None
        png = figure_calibration_table(cal_summary, figdir / "table1_calibration_spans.png")
        return FigureInfo(png, "Calibrated input spans across participants (Table I).")

    steps: list[tuple[str, Callable[[], FigureInfo | None]]] = [
        ("course_layouts", courses),
        ("paired", paired),
        ("subjective", subjective),
        ("co_change", co_change),
        ("turn", turn),
        ("trajectories", trajectories),
        ("calibration", calibration),
    ]
    if only is not None:
        unknown = set(only) - {name for name, _ in steps}
        if unknown:
            raise ValueError(f"no such figure: {', '.join(sorted(unknown))}")
        steps = [(name, draw) for name, draw in steps if name in only]
    if workers > 1 and len(steps) > 1 and mp_start_method() == "fork":
        return _draw_parallel(steps, workers, progress)
    figures: dict[str, FigureInfo | None] = {}
    for i, (name, draw) in enumerate(steps, start=1):
        if progress is not None:
            progress("figures", i, len(steps))
        log.info("figure %d of %d: %s", i, len(steps), name)
        figures[name] = draw()
    return figures


# Rough drawing cost of each figure (relative), to share them out between processes; the turn
# and trajectory figures go together (Fig. 8 draws the runs Fig. 7 chose and read).
_FIGURE_COST = {"paired": 3.0, "turn": 2.0, "trajectories": 1.5, "course_layouts": 1.0}
_FIGURE_COST |= {"co_change": 1.0, "subjective": 0.3, "calibration": 0.3}
_TOGETHER = (("turn", "trajectories"),)


def _figure_groups(names: Sequence[str], workers: int) -> list[list[str]]:
    """``names`` shared out into at most ``workers`` groups of about equal cost (largest
    first), keeping :data:`_TOGETHER` figures in one group in their order."""
    units: list[list[str]] = []
    left = list(names)
    for group in _TOGETHER:
        unit = [n for n in group if n in left]
        if unit:
            units.append(unit)
            left = [n for n in left if n not in unit]
    units += [[n] for n in left]
    units.sort(key=lambda u: -sum(_FIGURE_COST.get(n, 1.0) for n in u))
    bins: list[list[str]] = [[] for _ in range(min(workers, len(units)))]
    cost = [0.0] * len(bins)
    for unit in units:
        k = cost.index(min(cost))
        bins[k] += unit
        cost[k] += sum(_FIGURE_COST.get(n, 1.0) for n in unit)
    return [b for b in bins if b]


def _draw_parallel(
    steps: list[tuple[str, Callable[[], FigureInfo | None]]],
    workers: int,
    progress: Progress | None,
) -> dict[str, FigureInfo | None]:
    """Draw ``steps`` in forked processes, one group each (:func:`_figure_groups`).

    Forked children inherit the data and the drawing closures (nothing is pickled but the
    captions that come back), and end with this process (:func:`core.fanout.watch_parent`). A figure whose child failed or died is drawn again here, so its
    exception (if any) is raised as in a sequential analysis, from this process."""
    draw = dict(steps)
    names = [name for name, _ in steps]
    groups = _figure_groups(names, workers)
    ctx = multiprocessing.get_context("fork")
    results: Any = ctx.Queue()

    parent = os.getpid()

    def child(group: list[str]) -> None:
        watch_parent(parent, "fork")  # a killed analysis takes its drawing children with it
        for name in group:  # an exception ends the child: the parent draws what is missing
            results.put((name, draw[name]()))

    procs = [ctx.Process(target=child, args=(g,), daemon=True) for g in groups]
    for proc in procs:
        proc.start()
    got: dict[str, FigureInfo | None] = {}
    while len(got) < len(names):
        try:
            name, info = results.get(timeout=0.5)
        except queue.Empty:
            if any(proc.is_alive() for proc in procs):
                continue
            try:  # every child has exited: what is left in the queue, then stop
                name, info = results.get(timeout=0.5)
            except queue.Empty:
                break
        got[name] = info
        if progress is not None:
            progress("figures", len(got), len(names))
    for proc in procs:
        proc.join()
    results.close()
    for name in names:
        if name not in got:
            log.warning("figure %s: its worker ended without it; drawing it here", name)
            got[name] = draw[name]()
    return {name: got[name] for name in names}


# ----------------------------------------------------------------------------------------------


def analyze(
    root: Path | str,
    out: Path | str,
    progress: Progress | None = None,
    trajectory_course: str = "course2",
    trajectory_participant: str | None = None,
    workers: int = 1,
    figures: Collection[str] | None = None,
) -> Report:
    """Analyse the results root ``root`` into the folder ``out`` (created; files in it are
    replaced: it holds derived data only, never participant data). ``trajectory_course`` and
    ``trajectory_participant`` pick the runs of Figs. 7 and 8 (the participant by
    :data:`study.analysis.figures.REPRESENTATIVE_RULE` unless named). ``figures`` names the
    figures to draw (keys of :data:`FIGURE_TITLES`; all by default, none with an empty
    collection): drawing all seven in three formats is most of the analysis time of a small
    study, and a table-only analysis needs none."""
    root, out = Path(root), Path(out)
    if not (root / "ledger.csv").exists():
        raise RecordError(f"{root} is not a results root (no ledger.csv)")
    if out.resolve() == root.resolve() or root.resolve() in out.resolve().parents:
        raise RecordError("the output folder must be outside the results root")
    out.mkdir(parents=True, exist_ok=True)
    figdir = out / "figures"
    figdir.mkdir(exist_ok=True)
    data = collect(root, progress, workers)
    stats = add_sentences(compare(data.participants))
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
    drawn = _draw_figures(
        data,
        stats,
        cal_summary,
        figdir,
        trajectory_course,
        trajectory_participant,
        progress,
        figures,
        workers,
    )
    for name, info in drawn.items():
        if info is not None:
            for f in figure_files(info.png):
                files[f"figure_{name}" + ("" if f.suffix == ".png" else f"_{f.suffix[1:]}")] = f
    files["report"] = write_markdown(out, data, stats, cal_summary, drawn)
    return Report(out, files, stats, data)
