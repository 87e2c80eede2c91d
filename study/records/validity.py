"""Which runs count: one rule for the console, the synthetic study and the analysis.

A run is **valid** when it ended the way its step is meant to end:

* a traversal (the practice traversal, a recorded run) only when the swarm crossed the finish
  (``finished``); a run that ended ``all_crashed``, ``timeout``, ``aborted``, ``fault`` (the
  input failed for good) or ``interrupted`` (the program stopped) is not;
* free practice only when the experimenter ended it (``ended``).

An invalid run does not complete its step by itself. The experimenter repeats it (the default:
a new run folder, the invalid one kept) or keeps it as recorded with a reason, in which case the
step is completed with ``kept_invalid`` and the reason, the analysis uses it, and the report
lists it. :func:`run_validity` is the rule; the participant record applies it
(:meth:`study.records.participants.Participant.finish_run`).

Separately from validity, a run's **timing quality** is judged from the ``quality`` block the run
loop writes into ``meta.json``: input faults or a tick lateness p99 above
``LATENESS_P99_LIMIT_MS`` flag the run (shown in the console's summary, the replay and the
report) without invalidating it, since the data are still what the participant flew. The
participant's display is judged the same way from ``quality.frames`` (the frame log's figures,
:mod:`sim.framelog`): display periods without a new frame above ``MISSED_FRAMES_LIMIT`` of all,
or an input-to-photon latency p99 above the run's budget (the ``[display]`` setting
``latency_budget_ms``, recorded in the block), flag the run.

A run's **log plausibility** (:func:`log_plausibility`) is a third, separate judgement: a log
that cannot be what a run wrote (sample times that do not strictly increase, more than one
finish event or one before the last gate, a mean speed above the agents' speed limit, gates or
stars the course does not have) makes the run invalid in the analysis, whatever its outcome and
whether or not it was kept as recorded, since its numbers would be wrong.

Which runs **count in the analysis** (:func:`analysis_standing`, the one rule the report
follows) puts the three together with what ``session.json`` says of the run
(:func:`manifest_verdicts`): a run counts when it completed a recorded step (the completion
that counts), its log is plausible, and it is valid or was kept as recorded. So a run that
completed its step under an earlier version's rule (all-crashed and timed-out traversals used
to count) but is not valid now, or whose ``meta.json`` no longer says a valid run's kind and
outcome (:func:`judged_validity`), does not count unless the experimenter keeps it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from core.kinds import RunOutcome
from sim.config import SimConfig
from sim.framelog import MISSED_FRAMES_LIMIT
from study.records.files import RecordError
from study.records.manifest import AttemptStatus, Completion, SessionManifest
from study.records.protocol import FREE_PRACTICE, PRACTICE_RUN, RECORDED_RUN

if TYPE_CHECKING:
    from sim.course import Course
    from sim.runfolder import RunFolder

VALID_OUTCOMES: dict[str, tuple[RunOutcome, ...]] = {
    FREE_PRACTICE: (RunOutcome.ENDED,),
    PRACTICE_RUN: (RunOutcome.FINISHED,),
    RECORDED_RUN: (RunOutcome.FINISHED,),
}
OUTCOME_REASONS: dict[str, str] = {
    RunOutcome.ALL_CRASHED: "every agent crashed",
    RunOutcome.TIMEOUT: "the run reached its time limit without finishing",
    RunOutcome.ABORTED: "the run was aborted",
    RunOutcome.FAULT: "the run was stopped by a fault (its input failed or its log could not be "
    "written)",
    RunOutcome.INTERRUPTED: "the run was interrupted (the program stopped)",
    RunOutcome.RUNNING: "the run was interrupted (the program stopped)",
    RunOutcome.FINISHED: "the swarm finished the course",
    RunOutcome.ENDED: "free practice ended by the experimenter",
}
LATENESS_P99_LIMIT_MS = 5.0


@dataclass(frozen=True)
class RunValidity:
    valid: bool
    outcome: str
    reason: str  # why the run is invalid ("" when it is valid)

    def to_dict(self) -> dict[str, Any]:
        return {"valid": self.valid, "outcome": self.outcome, "reason": self.reason}


def run_validity(kind: str, outcome: str, abort_reason: str | None = None) -> RunValidity:
    """Whether a run of step kind ``kind`` that ended with ``outcome`` is valid."""
    if kind not in VALID_OUTCOMES:
        raise ValueError(f"{kind!r} is not a run step kind")
    try:
        closed: str = RunOutcome.closed(outcome)
    except ValueError:  # an outcome this version does not know: invalid, and said so
        closed = str(outcome)
    if closed in VALID_OUTCOMES[kind]:
        return RunValidity(True, str(closed), "")
    reason = OUTCOME_REASONS.get(closed, f"the run ended {closed}")
    if kind == FREE_PRACTICE and closed == RunOutcome.FINISHED:
        reason = "free practice ended by itself"
    if closed == RunOutcome.ABORTED and abort_reason:
        reason = f"{reason}: {abort_reason}"
    return RunValidity(False, str(closed), reason)


def meta_validity(meta: Mapping[str, Any]) -> RunValidity:
    """:func:`run_validity` of a run folder's ``meta.json``."""
    return run_validity(
        str(meta.get("kind")), str(meta.get("outcome")), meta.get("abort_reason") or None
    )


def judged_validity(meta: Mapping[str, Any]) -> RunValidity:
    """:func:`meta_validity`, where a ``meta.json`` whose ``kind`` is no run step kind (or
    missing) is an invalid run, saying so: such a run cannot have ended the way a run step is
    meant to end."""
    try:
        return meta_validity(meta)
    except ValueError:
        kind = meta.get("kind")
        return RunValidity(
            False, str(meta.get("outcome")), f"its meta.json names no run kind (kind {kind!r})"
        )


def checked_meta_validity(path: Path, meta: Mapping[str, Any]) -> RunValidity:
    """:func:`meta_validity` of the ``meta.json`` at ``path``; a ``kind`` that is no run step
    kind is a RecordError naming the file."""
    try:
        return meta_validity(meta)
    except ValueError as exc:
        raise RecordError(f"{path}: {exc}") from exc


def quality_flags(meta: Mapping[str, Any]) -> list[str]:
    """What is wrong with a run's timing and input (empty: nothing), from ``meta.json``."""
    q = meta.get("quality")
    if not isinstance(q, Mapping):
        return []
    flags = []
    faults = int(q.get("faults") or 0)
    if faults:
        flags.append(
            f"{faults} input fault(s), {float(q.get('fault_s') or 0.0):.2f} s without input"
        )
    p99 = q.get("lateness_p99_ms")
    if p99 is not None and float(p99) > LATENESS_P99_LIMIT_MS:
        share = float(q.get("late_share") or 0.0)
        flags.append(
            f"tick lateness p99 {float(p99):.1f} ms > {LATENESS_P99_LIMIT_MS:g} ms "
            f"(max {float(q.get('lateness_max_ms') or 0.0):.0f} ms, {share:.0%} late ticks)"
        )
    for name, src in (q.get("sources") or {}).items():
        if isinstance(src, Mapping) and src.get("low"):
            flags.append(
                f"{name} at {float(src.get('rate_hz') or 0.0):.0f} Hz "
                f"(nominal {float(src.get('nominal_hz') or 0.0):.0f} Hz)"
            )
    frames = q.get("frames")
    if isinstance(frames, Mapping):
        flags += frame_flags(frames)
    return flags


def frame_flags(frames: Mapping[str, Any]) -> list[str]:
    """What is wrong with the participant's display in a run, from ``quality.frames``."""
    flags = []
    display = str(frames.get("display") or "display")
    share = float(frames.get("missed_share") or 0.0)
    if share > MISSED_FRAMES_LIMIT:
        gap = frames.get("longest_gap_ms")
        gap_text = f", longest gap {float(gap):.1f} ms" if gap is not None else ""
        flags.append(
            f"{display}: {int(frames.get('missed') or 0)} missed frames ({share:.1%} of the "
            f"display periods > {MISSED_FRAMES_LIMIT:.0%}{gap_text})"
        )
    p99 = frames.get("latency_p99_ms")
    budget = float(frames.get("latency_budget_ms") or 0.0)
    if p99 is not None and budget > 0 and float(p99) > budget:
        flags.append(
            f"{display}: input-to-photon p99 {float(p99):.0f} ms > {budget:g} ms "
            f"(median {float(frames.get('latency_p50_ms') or 0.0):.0f} ms, "
            f"max {float(frames.get('latency_max_ms') or 0.0):.0f} ms)"
        )
    if frames.get("log_error"):
        flags.append(f"{display}: frame log incomplete ({frames['log_error']})")
    return flags


# ----------------------------------------------------------------------------------------------
# Which runs count in the analysis


@dataclass(frozen=True)
class Verdict:
    """What ``session.json`` says of one run folder: ``used`` (it completed its step),
    ``kept_invalid`` (completed it although invalid, with the experimenter's ``keep_reason``),
    ``superseded`` (its step was redone), ``invalid`` (repeated) or ``not_counted``
    (interrupted); ``reason`` says why it does not count."""

    status: str
    reason: str = ""
    keep_reason: str = ""

    def to_dict(self) -> dict[str, Any]:
        out = {"status": self.status, "status_reason": self.reason}
        return out | ({"keep_reason": self.keep_reason} if self.status == "kept_invalid" else {})


def manifest_verdicts(m: SessionManifest) -> dict[str, Verdict]:
    """The :class:`Verdict` of every run folder the manifest names (a later entry of a run
    overrides an earlier one; its completion overrides its attempts)."""
    out: dict[str, Verdict] = {}
    for a in m.attempts:
        if a.run_id and a.status is AttemptStatus.INVALID:
            out[a.run_id] = Verdict("invalid", a.reason)
        elif a.run_id and a.status is AttemptStatus.INTERRUPTED:
            out[a.run_id] = Verdict("not_counted", RunOutcome.INTERRUPTED.value)
    for c in m.steps_completed:
        if c.run_id:
            out[c.run_id] = _completion_verdict(c)
    return out


def _completion_verdict(c: Completion) -> Verdict:
    if c.superseded is not None:
        return Verdict("superseded", f"step redone: {c.superseded.reason}")
    if c.kept_invalid:
        return Verdict("kept_invalid", c.invalid_reason, c.keep_reason)
    return Verdict("used")


@dataclass(frozen=True)
class Standing:
    """Whether a run folder counts in the analysis (runs.csv's ``used``), its ``status`` and
    ``reason`` there ("" and "" for a run ``session.json`` does not name), and the line the
    report lists among its problems ("" when none)."""

    used: bool
    status: str
    reason: str
    problem: str = ""


def analysis_standing(
    verdict: Verdict | None,
    completes_recorded_step: bool,
    validity: RunValidity | None,
    implausible: str = "",
) -> Standing:
    """Whether a run counts in the analysis (module docstring). ``verdict``: what
    ``session.json`` says of it; ``completes_recorded_step``: it is the counting completion of a
    recorded step; ``validity``: :func:`judged_validity` of its ``meta.json``, None when that
    cannot be read (the run then counts as ``session.json`` says, without measures: its
    participant drops out of those comparisons); ``implausible``: what makes its log impossible
    (:func:`log_plausibility`, "" when nothing)."""
    if implausible:
        why = f"implausible log: {implausible}"
        return Standing(False, "invalid", why, f"{why}; left out")
    if verdict is None:
        return Standing(False, "", "")
    if not completes_recorded_step:
        return Standing(False, verdict.status, verdict.reason)
    if verdict.status == "kept_invalid" or validity is None:
        return Standing(True, verdict.status, verdict.reason)
    if not validity.valid:
        why = validity.reason
        return Standing(
            False,
            "invalid",
            why,
            f"completed the step but is not valid ({why}) and was not kept as recorded; it is "
            "left out (redo the step, or keep the run with a reason, to change that)",
        )
    return Standing(True, verdict.status, verdict.reason)


# ----------------------------------------------------------------------------------------------
# Log plausibility

SPEED_TOLERANCE = 1.01  # a mean speed up to 1 % above the agents' limit is rounding, not a fault
EVENT_TIME_TOLERANCE_S = 1e-6


def max_agent_speed(meta: Mapping[str, Any]) -> float:
    """The agents' speed limit (m/s) the run was flown with: ``meta.json``'s sim configuration,
    else :class:`~sim.config.SimConfig`'s default."""
    config = meta.get("config")
    v = config.get("max_speed") if isinstance(config, Mapping) else None
    if isinstance(v, int | float) and not isinstance(v, bool) and np.isfinite(v) and v > 0:
        return float(v)
    return SimConfig().max_speed


def log_plausibility(
    run: RunFolder, course: Course | None, mean_speed_mps: float | None = None
) -> list[str]:
    """What makes the run folder's log impossible (empty: nothing): sample times that do not
    strictly increase; more than one ``finish`` event, or a finish before the last gate event;
    a mean speed (``mean_speed_mps``, else the centroid path between the start and the finish
    event over their time) above the agents' limit; gate numbers or star indices the course
    does not have, or more of them than it has (with ``course``)."""
    reasons: list[str] = []
    t = run.t
    if len(t) and not np.isfinite(t).all():
        reasons.append("a sample time is not a number")
    steps = np.diff(t)
    back = np.flatnonzero(~(steps > 0))
    if len(back):
        i = int(back[0])
        reasons.append(
            f"sample time runs back or stands still {len(back)} time(s) (first at row {i + 2}: "
            f"{t[i]:.3f} s then {t[i + 1]:.3f} s)"
        )
    ev = run.events
    kinds = ev["event"]
    finishes = ev[kinds == "finish"]
    gates = ev[kinds == "gate"]
    if len(finishes) > 1:
        times = ", ".join(f"{v:.3f}" for v in finishes["t"])
        reasons.append(f"{len(finishes)} finish events (at {times} s); a run finishes once")
    elif len(finishes) == 1 and len(gates):
        tf, tg = float(finishes["t"].iloc[0]), float(gates["t"].max())
        if tf < tg - EVENT_TIME_TOLERANCE_S:
            reasons.append(f"the finish ({tf:.3f} s) is before the last gate crossing ({tg:.3f} s)")
    starts = ev[kinds == "start"]
    if mean_speed_mps is None and len(finishes) == 1 and len(starts):
        mean_speed_mps = _centroid_mean_speed(run, float(starts["t"].iloc[0]), finishes)
    limit = max_agent_speed(run.meta)
    if mean_speed_mps is not None and mean_speed_mps > limit * SPEED_TOLERANCE:
        reasons.append(
            f"mean speed {mean_speed_mps:.1f} m/s is above the agents' limit of {limit:g} m/s"
        )
    if course is not None:
        n_gates, n_stars = len(course.gates), len(course.stars)
        g = gates["gate"].to_numpy(np.float64)
        bad = g[~((g >= 1) & (g <= n_gates) & (g == np.round(g)))]
        if len(bad):
            reasons.append(f"gate {bad[0]:g} does not exist on a course of {n_gates} gates")
        elif len(np.unique(g)) > n_gates:  # pragma: no cover - implied by the range check
            reasons.append(f"{len(np.unique(g))} gates crossed on a course of {n_gates}")
        st = ev[kinds == "star"]["star"].to_numpy(np.float64)
        bad = st[~((st >= 0) & (st < n_stars) & (st == np.round(st)))]
        if len(bad):
            reasons.append(f"star {bad[0]:g} does not exist on a course of {n_stars} stars")
    return reasons


def _centroid_mean_speed(run: RunFolder, t0: float, finishes: Any) -> float | None:
    tf = float(finishes["t"].iloc[0])
    if not tf > t0:
        return None
    inside = (run.t >= t0) & (run.t <= tf)
    c = run.centroid[inside]
    c = c[np.isfinite(c).all(axis=1)]
    if len(c) < 2:
        return None
    return float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum()) / (tf - t0)
