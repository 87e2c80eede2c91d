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

import functools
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
from core.kinds import INTERFACES, Interface
from sim.logger import read_meta
from study.analysis import frames as frame_report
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
from study.analysis.text import (
    display_unit,
    display_value,
    md_label,
    number,
    outcome_sentence,
    p_value,
)
from study.records.manifest import SESSION_NAME
from study.records.participants import Participant, RecordError, ResultsRoot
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
from study.records.validity import (
    LATENESS_P99_LIMIT_MS,
    RunValidity,
    Verdict,
    analysis_standing,
    judged_validity,
    manifest_verdicts,
    quality_flags,
)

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
    frames: frame_report.FrameTiming | None = None  # the display's frame timing (analyze)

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
    if rec is None or not rec.file:
        return None
    path = p.folder / rec.file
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
        except _FILE_ERRORS as exc:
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
    """Per run folder of ``p``: whether it counts and why not, as ``session.json`` says
    (:func:`study.records.validity.manifest_verdicts`): ``status`` is ``used``, ``kept_invalid``
    (used although invalid, with the experimenter's ``keep_reason``), ``superseded`` (its step
    was redone: ``status_reason`` is the redo's reason), ``invalid`` (repeated:
    ``status_reason`` says why it was not valid) or ``not_counted`` (interrupted)."""
    return {rid: v.to_dict() for rid, v in manifest_verdicts(p.manifest).items()}


def redone_steps(p: Participant) -> list[str]:
    """One line per redone step of ``p`` that completed with a file (a questionnaire, the
    calibration, the demographics): the superseded file (it stays on disk, unused), the
    experimenter's reason and the file that counts now. Redone run steps are not here: their
    runs are in the run list, excluded with the redo's reason."""
    lines = []
    for c in p.manifest.steps_completed:
        if c.superseded is None or not c.file:
            continue
        reason = c.superseded.reason or "no reason recorded"
        now = p.step_record(c.step)
        instead = (
            f"the answers used are in `{now.file}`"
            if now is not None and now.file
            else "not yet done again"
        )
        lines.append(
            f"{p.id} `{c.step}`: redone because {reason} (at {c.superseded.at or '?'}); "
            f"`{c.file}` is superseded and not used, {instead}"
        )
    return lines


def _run_quality(run_dir: Path) -> tuple[dict[str, Any], RunValidity | None]:
    """The validity and timing-quality columns of a run folder (study.records.validity), for
    runs.csv and the report, and the run's validity (None when its meta.json cannot be read)."""
    try:
        meta = read_meta(run_dir)
    except (SwarmStudyError, OSError, ValueError):  # ValueError: a meta.json not UTF-8 text
        meta = None
    if not isinstance(meta, dict):  # the run's metrics row reports what is wrong with it
        return {"quality_flags": "", "flagged": False}, None
    try:
        flags = quality_flags(meta)
    except (TypeError, ValueError):  # a quality field that is not a number
        flags = ["meta.json quality fields are not numbers"]
    v = judged_validity(meta)
    columns = {
        "valid": v.valid,
        "invalid_reason": v.reason,
        "quality_flags": "; ".join(flags),
        "flagged": bool(flags),
    }
    return columns, v


@dataclass(frozen=True)
class _Plan:
    """What :func:`collect` needs of one participant's manifest and folder."""

    participant: Participant
    session: dict[str, Any]  # the participant's row of the sessions table
    redone: list[str]  # redone_steps(p)
    used: set[str]  # the run ids that completed a recorded step (the completions that count)
    run_dirs: list[Path]
    verdicts: dict[str, Verdict]  # what session.json says of each run folder


def _participant_plan(p: Participant) -> _Plan:
    """Everything :func:`collect` reads from ``p``'s manifest and folder, read at once, so a
    folder that cannot be listed is one problem for that participant, found before any of it
    enters the tables (the manifest itself was checked when it was read)."""
    used: set[str] = set()
    for step in p.protocol.recorded_steps():
        rec = p.step_record(step.id)
        if rec is not None and rec.run_id:
            used.add(rec.run_id)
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
    verdicts = manifest_verdicts(p.manifest)
    return _Plan(p, session, redone_steps(p), used, p.run_dirs(), verdicts)


def _plans(participants: list[Participant], problems: list[str]) -> list[_Plan]:
    out = []
    for p in participants:
        try:
            out.append(_participant_plan(p))
        except _FILE_ERRORS as exc:
            problems.append(
                f"{p.id}: {_file_problem(exc, p.folder / SESSION_NAME)}; participant skipped"
            )
    return out


def _collect_parallel(
    jobs: list[tuple[_Plan, Path]], progress: Progress | None, workers: int
) -> list[tuple[dict[str, Any], str]]:
    """:func:`_metrics_row` of every run folder of ``jobs``, in ``workers`` processes
    (:func:`core.fanout.map_tasks`; in this process for a few runs)."""
    dirs = [str(d) for _, d in jobs]
    rows_of: list[tuple[dict[str, Any], str]] = map_tasks(
        _metrics_row,
        [(d,) for d in dirs],
        workers=workers if len(dirs) > 8 else 1,
        progress=lambda i, n: _report_progress(progress, i, n),
        names=[f"{plan.participant.id} {d.name}" for plan, d in jobs],
    )
    return rows_of


def _run_row(
    plan: _Plan, d: Path, row: dict[str, Any], error: str, problems: list[str]
) -> dict[str, Any]:
    """One row of runs.csv: the run's metrics, what session.json says of it, its validity and
    quality, and whether it counts (:func:`study.records.validity.analysis_standing`)."""
    p = plan.participant
    if error:
        problems.append(f"{p.id} {d.name}: {error}")
    verdict = plan.verdicts.get(d.name)
    row.update(participant=p.id, run_id=d.name, run_dir=str(d), used=d.name in plan.used)
    row.update(verdict.to_dict() if verdict is not None else {})
    quality, validity = _run_quality(d)
    row.update(quality)
    implausible = row.get("implausible")
    implausible = implausible if isinstance(implausible, str) else ""
    standing = analysis_standing(verdict, row["used"], validity, implausible)
    if standing.problem:
        problems.append(f"{p.id} {row.get('step')}: {d.name}: {standing.problem}")
    if standing.status:
        row.update(used=standing.used, status=standing.status, status_reason=standing.reason)
    if implausible:  # its numbers are wrong: not valid, whatever its outcome
        row.update(valid=False, invalid_reason=standing.reason)
    interface = row.get("interface")
    row["block"] = p.condition_order.index(interface) + 1 if interface in INTERFACES else None
    return row


_RUN_LEAD: tuple[str, ...] = ("participant", "interface", "block", "step", "kind", "recorded")
_RUN_LEAD += ("used", "status", "outcome", "course", "run_id")


def _runs_table(
    plans: list[_Plan], problems: list[str], progress: Progress | None, workers: int
) -> pd.DataFrame:
    """runs.csv: one row per run folder of every participant (:func:`_run_row`)."""
    jobs = [(plan, d) for plan in plans for d in plan.run_dirs]
    rows_of = _collect_parallel(jobs, progress, workers)
    rows = [
        _run_row(plan, d, row, error, problems)
        for (plan, d), (row, error) in zip(jobs, rows_of, strict=True)
    ]
    runs = pd.DataFrame(rows)
    if runs.empty:
        return runs
    lead = [c for c in _RUN_LEAD if c in runs.columns]
    runs = runs[lead + [c for c in runs if c not in _RUN_LEAD]]
    problems += _used_run_problems(runs, [plan.participant for plan in plans])
    return runs


def _used_run_problems(runs: pd.DataFrame, participants: list[Participant]) -> list[str]:
    """Recorded runs that count but have no traversal measures, and complete sessions without
    four recorded runs."""
    out = []
    if "finished" in runs:
        ended = runs.used & (runs["finished"] != True) & (runs["error"] == "")  # noqa: E712
        for r in runs[ended].itertuples():  # a run whose metrics failed has its problem
            out.append(
                f"{r.participant} {r.step}: the recorded run ended {r.outcome}; its traversal "
                "measures are missing, so the participant drops out of those comparisons"
            )
    for p in participants:
        n_used = int(runs[(runs.participant == p.id) & runs.used].shape[0])
        if p.done and n_used != 4:
            out.append(f"{p.id}: {n_used} recorded runs instead of 4")
    return out


def _participants_table(
    runs: pd.DataFrame, participants: list[Participant], problems: list[str]
) -> pd.DataFrame:
    """participants.csv: per participant and interface, the means of the used runs and the
    questionnaire scores of that block."""
    keys = [k for k in (*RUN_MEASURE_KEYS, *CHANGE_KEYS) if not runs.empty and k in runs]
    if not runs.empty and runs["used"].any():
        table = participant_means(runs, keys)
    else:
        table = pd.DataFrame(columns=["participant", "interface", "n_runs", *keys])
    qrows = [
        {"participant": p.id, "interface": iface, **_questionnaire_scores(p, iface, problems)}
        for p in participants
        for iface in INTERFACES
    ]
    qdf = pd.DataFrame(qrows) if qrows else pd.DataFrame(columns=["participant", "interface"])
    table = qdf.merge(table, on=["participant", "interface"], how="left")
    if "n_runs" in table:
        table["n_runs"] = pd.to_numeric(table["n_runs"], errors="coerce").fillna(0).astype(int)
    order = {p.id: p.condition_order for p in participants}
    table.insert(
        2, "block", [order[r.participant].index(r.interface) + 1 for r in table.itertuples()]
    )
    table = table[table.drop(columns=["participant", "interface", "block"]).notna().any(axis=1)]
    return table.sort_values(["participant", "interface"]).reset_index(drop=True)


def _calibration_and_final(
    participants: list[Participant], problems: list[str]
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """calibration_spans.csv and the final questions, one row per participant that has them."""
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
    return calibration, final


def collect(root: Path | str, progress: Progress | None = None, workers: int = 1) -> StudyData:
    """Read every participant of ``root``: run metrics (in ``workers`` processes),
    questionnaires, calibration, final questions."""
    results = ResultsRoot(root)
    problems: list[str] = []
    notes: list[str] = []
    plans = _plans(_open_participants(results, problems, notes), problems)
    participants = [plan.participant for plan in plans]
    runs = _runs_table(plans, problems, progress, workers)
    table = _participants_table(runs, participants, problems)
    calibration, final = _calibration_and_final(participants, problems)
    for msg in problems:
        log.warning("%s", msg)
    problems += settings_changes(participants)
    notes += balance_lines(participants, withdrawn=sum("withdrew" in n for n in notes))
    return StudyData(
        Path(root),
        runs,
        table,
        pd.DataFrame([plan.session for plan in plans]),
        calibration,
        final,
        problems,
        notes,
        [line for plan in plans for line in plan.redone],
    )


# ----------------------------------------------------------------------------------------------
# Tables of the report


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
                number(scale * r.mean_transmitter, 2),
                number(scale * r.mean_body, 2),
                number(scale * r.difference, 2),
                number(r.percent_change, 1),
                improved,
                number(r.W, 1),
                p_value(r.p),
                p_value(r.p_holm) + (f" {r.significance}" if r.significance else ""),
                number(r.rank_biserial, 2),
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


@dataclass(frozen=True)
class ReportParts:
    """What report.md is written from: the collected data, the statistics, the calibration
    summary and the figures drawn (None: no data for it; absent: not drawn)."""

    data: StudyData
    stats: pd.DataFrame
    cal_summary: pd.DataFrame
    figures: dict[str, FigureInfo | None]


def _header_section(r: ReportParts) -> list[str]:
    data, s = r.data, r.data.sessions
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
    return lines + [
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


def _bullets(title: str, items: Sequence[str], intro: str = "") -> list[str]:
    """A section listing ``items`` (none when there are none)."""
    if not items:
        return []
    return [f"## {title}", "", *([intro, ""] if intro else []), *(f"- {m}" for m in items), ""]


def _notes_section(r: ReportParts) -> list[str]:
    return _bullets("Participants", r.data.notes) + _bullets("Problems found", r.data.problems)


def _run_status_section(r: ReportParts) -> list[str]:
    return _run_status_lines(r.data.runs)


def _redone_section(r: ReportParts) -> list[str]:
    intro = (
        "A step the experimenter had done again, with the reason given; the superseded "
        "file stays in the participant's folder and only the newer answers are used."
    )
    return _bullets("Redone steps", r.data.redone, intro)


def _families_section(r: ReportParts) -> list[str]:
    return _family_lines(r.stats)


def _frames_section(r: ReportParts) -> list[str]:
    return frame_report.section_lines(r.data.frames, r.figures.get(frame_report.FIGURE_KEY))


_STATS_HEADERS: tuple[str, ...] = ("Outcome", "n", "Transmitter", "Body", "Diff.", "% change")
_STATS_HEADERS += ("Improved", "W", "p", "Holm p", "r")


def _results_section(r: ReportParts) -> list[str]:
    stats = r.stats
    lines = [
        "## Results by outcome family",
        "",
        "Each family's table, then each outcome as the paper's results section would state it "
        "(means as body motion versus transmitter; p Holm-adjusted within the family).",
        "",
    ]
    for fam in FAMILIES:
        if not stats.empty and (stats["family"] == fam).any():
            lines += _family_results(stats, fam)
    return lines + [
        "*Improved*: participants whose mean was better with body motion (lower or higher, as "
        "the outcome's direction says); blank where no direction is better.",
        "",
    ]


def _family_results(stats: pd.DataFrame, fam: str) -> list[str]:
    """One family's table, its attainability note and its outcomes' sentences."""
    m = int((stats["family"] == fam).sum())
    lines = [
        f"### {FAMILY_LABELS[fam]} (family `{fam}`, m = {m})",
        "",
        _md_table(_STATS_HEADERS, _stats_rows(stats, fam)),
        "",
    ]
    if note := attainability_note(stats, fam):
        lines += [f"*{note}*", ""]
    sentences = stats.loc[stats["family"] == fam, "sentence"]
    return lines + [f"- {md_label(t)}" for t in sentences] + [""]


def _figures_section(r: ReportParts) -> list[str]:
    lines = ["## Figures", "", "Each figure as PNG (300 dpi), PDF and SVG in `figures/`.", ""]
    for key, title in FIGURE_TITLES.items():
        lines += [f"### {title}", "", *_figure_lines(key, r.figures)]
    return lines


def _figure_lines(key: str, figures: dict[str, FigureInfo | None]) -> list[str]:
    if key not in figures:
        return ["Not drawn: left out of this analysis.", ""]
    info = figures[key]
    if info is None:
        return ["Not drawn: no data for it.", ""]
    f = info.png
    links = ", ".join(f"[{p.suffix[1:].upper()}](figures/{p.name})" for p in figure_files(f))
    lines = [f"![{key}](figures/{f.name})", "", f"*{info.caption}* ({links})", ""]
    return lines + ([*info.notes, ""] if info.notes else [])


def _calibration_section(r: ReportParts) -> list[str]:
    from devices.body.calibration import TABLE_I

    cal_rows = []
    for c in r.cal_summary.itertuples():
        dg = span_digits(c.span)
        pm, psd, plo, phi = TABLE_I[c.span]
        cal_rows.append(
            [
                c.label,
                str(c.n),
                f"{number(c.mean, dg)} ± {number(c.sd, dg)}",
                f"{number(c.min, dg)}–{number(c.max, dg)}",
                f"{pm:.{dg}f} ± {psd:.{dg}f} ({plo:.{dg}f}–{phi:.{dg}f})",
            ]
        )
    headers = ["Input span", "N", "Mean ± SD", "Range", "Paper (N = 14)"]
    return ["## Calibrated input spans (Table I)", "", _md_table(headers, cal_rows), ""]


def _final_section(r: ReportParts) -> list[str]:
    fin = r.data.final
    rows = []
    for col, label in (("preference", "Preferred"), ("more_sickness", "More motion sickness")):
        counts = fin[col].value_counts().to_dict() if len(fin) else {}
        rows.append([label, *(str(counts.get(o, 0)) for o in FINAL_OPTIONS)])
    lines = ["## Final questions", "", _md_table(["Question", *FINAL_OPTIONS], rows), ""]
    comments = [(f.participant, f.comments) for f in fin.itertuples() if f.comments]
    if comments:
        lines += ["Comments:", ""] + [f"- {pid}: {c}" for pid, c in comments] + [""]
    return lines


def _sessions_section(r: ReportParts) -> list[str]:
    rows = [
        [
            s.participant,
            f"{s.first} → {s.second}",
            f"{s.steps_completed}/{s.steps_total}",
            s.next_step or "done",
            "yes" if s.synthetic else "no",
        ]
        for s in r.data.sessions.itertuples()
    ]
    headers = ["Participant", "Order", "Steps", "Next step", "Synthetic"]
    return ["## Sessions", "", _md_table(headers, rows), ""]


ReportSection = Callable[[ReportParts], list[str]]
# report.md, section by section, in order: a new section is one function here.
REPORT_SECTIONS: tuple[ReportSection, ...] = (
    _header_section,
    _notes_section,
    _run_status_section,
    _redone_section,
    _families_section,
    _frames_section,
    _results_section,
    _figures_section,
    _calibration_section,
    _final_section,
    _sessions_section,
)


def write_markdown(
    out: Path,
    data: StudyData,
    stats: pd.DataFrame,
    cal_summary: pd.DataFrame,
    figures: dict[str, FigureInfo | None],
    sections: Sequence[ReportSection] = REPORT_SECTIONS,
) -> Path:
    """``out/report.md``: each of ``sections`` in turn (:data:`REPORT_SECTIONS`)."""
    parts = ReportParts(data, stats, cal_summary, figures)
    lines = [line for section in sections for line in section(parts)]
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


@dataclass
class _Figures:
    """What the figures are drawn from. ``chosen``: the runs Fig. 7 picked, which Fig. 8 draws
    too (the two are drawn in one process, :data:`_TOGETHER`)."""

    data: StudyData
    stats: pd.DataFrame
    cal_summary: pd.DataFrame
    figdir: Path
    course_id: str
    participant: str | None
    courses: dict[str, Any]  # the courses of the runs, by id (layout_courses)
    cache: RunCache = field(default_factory=RunCache)
    chosen: Chosen | None = None

    @property
    def has_runs(self) -> bool:
        table = self.data.participants
        return bool(len(table)) and int(table["n_runs"].sum()) > 0


def _fig_courses(f: _Figures) -> FigureInfo | None:
    found = list(f.courses.values())
    if not found:
        return None
    png = figure_course_layouts(found, f.figdir / "fig3_course_layouts.png")
    names = ", ".join(f"{c.id} ({c.turn or 'no'} turn)" for c in found)
    return FigureInfo(
        png,
        "Obstacle course layouts. Labels G1–G7 mark the gate sequence; dashed arrows show "
        f"traversal direction; black bars are the gate openings. Courses: {names}.",
    )


def _fig_paired(f: _Figures) -> FigureInfo | None:
    if not f.has_runs:
        return None
    table = f.data.participants
    png = figure_paired(table, f.stats, f.figdir / "fig4_paired_outcomes.png")
    return FigureInfo(
        png,
        f"Participant-level outcomes for transmitter and body-motion control (n = "
        f"{table['participant'].nunique()}). Boxes show interquartile ranges "
        "with median lines; diamonds indicate means and circles outliers; grey lines join "
        "each participant's pair. Orange denotes transmitter and teal body motion. Stars "
        "mark Holm-adjusted paired comparisons (`*` p < 0.05, `**` p < 0.01, `***` p < 0.001). "
        "Collection yield in %.",
    )


def _fig_subjective(f: _Figures) -> FigureInfo | None:
    final = f.data.final
    if not len(final):
        return None
    png = figure_subjective(final, f.figdir / "fig5_subjective_responses.png")
    return FigureInfo(
        png,
        f"Comparative responses after both interface blocks (n = {len(final)}): "
        "interface preference, and the interface associated with greater motion sickness.",
    )


def _fig_co_change(f: _Figures) -> FigureInfo | None:
    if not f.has_runs:
        return None
    png = figure_co_change(f.data.participants, f.figdir / "fig6_co_change.png")
    return FigureInfo(
        png,
        "Pairwise command co-change for (a) body-motion and (b) transmitter control. "
        "Off-diagonal cells: percentage of active control time with both commands "
        "changing; diagonal: single-command activity; averaged across participants on a "
        "shared colour scale.",
    )


def _fig_turn(f: _Figures) -> FigureInfo | None:
    cid = f.course_id
    gates = turn_gates(f.courses.get(cid))
    f.chosen = choose_runs(f.data.runs, cid, f.participant, f.cache, gates)
    if f.chosen is None:
        return None
    drawn = figure_turn(f.chosen, f.figdir / f"fig7_turn_{cid}.png", cid)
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
        f"Representative 90° turn on {cid}, shown from {TURN_LEAD_S:g} s before "
        f"G{ga} to the G{gb} crossing. (a) Top-view swarm-centroid trajectories. (b) "
        f"Delivered commands in physical units, aligned to G{ga} (t = 0); solid teal "
        "indicates body motion and dashed orange the transmitter. Vertical lines mark the "
        f"G{gb} crossings. The delivered forward command was positive for "
        f"{100 * b.forward_positive:.1f} % of the displayed body-motion interval and "
        f"{100 * t.forward_positive:.1f} % of the displayed transmitter interval.",
        (_chosen_note(f.chosen), "", *notes),
    )


def _fig_trajectories(f: _Figures) -> FigureInfo | None:
    cid = f.course_id
    chosen = f.chosen
    if chosen is None:  # no turn figure (no run crossed both turn gates): any runs
        chosen = choose_runs(f.data.runs, cid, f.participant, f.cache)
    if chosen is None:
        return None
    png = figure_trajectories(chosen, f.figdir / f"fig8_trajectories_{cid}.png", cid)
    return FigureInfo(
        png,
        f"Example {cid} trajectories for one participant: (a) horizontal paths and "
        "(b) gate-aligned heights under each interface. Thin lines show non-focal agents, "
        "thick lines the focal agent, and black markers gate locations and openings "
        "(horizontal width in (a), vertical extent in (b)).",
        (_chosen_note(chosen),),
    )


def _fig_calibration(f: _Figures) -> FigureInfo | None:
    if not len(f.data.calibration):
        return None
    png = figure_calibration_table(f.cal_summary, f.figdir / "table1_calibration_spans.png")
    return FigureInfo(png, "Calibrated input spans across participants (Table I).")


# Every figure of the report, in the order drawn (Fig. 8 after Fig. 7, whose runs it reuses).
_FIGURES: dict[str, Callable[[_Figures], FigureInfo | None]] = {
    "course_layouts": _fig_courses,
    "paired": _fig_paired,
    "subjective": _fig_subjective,
    "co_change": _fig_co_change,
    "turn": _fig_turn,
    "trajectories": _fig_trajectories,
    "calibration": _fig_calibration,
}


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
    if only is not None and (unknown := set(only) - set(_FIGURES)):
        raise ValueError(f"no such figure: {', '.join(sorted(unknown))}")
    # The courses are cheap to read (meta.json and the course files): read up front.
    courses = {c.id: c for c in layout_courses(data.runs)}
    ctx = _Figures(data, stats, cal_summary, figdir, course_id, participant, courses)
    steps: list[tuple[str, Callable[[], FigureInfo | None]]] = [
        (name, functools.partial(draw, ctx))
        for name, draw in _FIGURES.items()
        if only is None or name in only
    ]
    if workers > 1 and len(steps) > 1 and mp_start_method() == "fork":
        return _draw_parallel(steps, workers, progress)
    figures: dict[str, FigureInfo | None] = {}
    for i, (name, draw_one) in enumerate(steps, start=1):
        if progress is not None:
            progress("figures", i, len(steps))
        log.info("figure %d of %d: %s", i, len(steps), name)
        figures[name] = draw_one()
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
    files: dict[str, Path] = {}
    data = collect(root, progress, workers)
    data.frames = frame_report.frame_timing(data.runs)
    files["frame_timing"] = frame_report.write_table(data.frames, out)
    stats = add_sentences(compare(data.participants))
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
    figures, frame_figure = frame_report.own_figure(figures)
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
    if frame_figure and (png := frame_report.figure_latency(data.frames, figdir)) is not None:
        drawn[frame_report.FIGURE_KEY] = FigureInfo(png, frame_report.FIGURE_CAPTION)
    for name, info in drawn.items():
        if info is not None:
            for f in figure_files(info.png):
                files[f"figure_{name}" + ("" if f.suffix == ".png" else f"_{f.suffix[1:]}")] = f
    files["report"] = write_markdown(out, data, stats, cal_summary, drawn)
    return Report(out, files, stats, data)
