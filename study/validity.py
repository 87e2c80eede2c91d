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
(:meth:`study.records.Participant.finish_run`).

Separately from validity, a run's **timing quality** is judged from the ``quality`` block the run
loop writes into ``meta.json``: input faults or a tick lateness p99 above
``LATENESS_P99_LIMIT_MS`` flag the run (shown in the console's summary, the replay and the
report) without invalidating it, since the data are still what the participant flew.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from core.kinds import RunOutcome
from study.protocol import FREE_PRACTICE, PRACTICE_RUN, RECORDED_RUN

VALID_OUTCOMES: dict[str, tuple[RunOutcome, ...]] = {
    FREE_PRACTICE: (RunOutcome.ENDED,),
    PRACTICE_RUN: (RunOutcome.FINISHED,),
    RECORDED_RUN: (RunOutcome.FINISHED,),
}
OUTCOME_REASONS: dict[str, str] = {
    RunOutcome.ALL_CRASHED: "every agent crashed",
    RunOutcome.TIMEOUT: "the run reached its time limit without finishing",
    RunOutcome.ABORTED: "the run was aborted",
    RunOutcome.FAULT: "the input failed and the run was stopped",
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
    return flags
