"""The study protocol as a Qt-free sequence of steps (paper section III-B, docs/design.md section 7).

A session is::

    consent, demographics,
    block 1 (interface A): [calibration if A is body], free practice, practice traversal,
                           recorded run 1 (course 1), recorded run 2 (course 2), NASA-TLX, SUS,
    block 2 (interface B): the same,
    final questions

Calibration comes right before the body block, wherever that block falls in the order. Each block
starts on the practice course: free manoeuvring with the experimenter's guidance (ended by the
experimenter, logged but not recorded), then one full unrecorded traversal, then the two recorded
runs in the fixed order course 1 then course 2 (the paper's "fixed order"; the same in both blocks,
so the interface is the only thing that differs between the blocks).

:class:`Protocol` is pure data: given the condition order, it lists the steps and, given the ids of
the completed steps, says which step comes next. The participant record
(:class:`study.records.participants.Participant`) persists progress and refuses out-of-order completions; the
console and the synthetic study both drive a session with ``next_step()`` /
``complete_step()``, so they follow the same model.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from core.config import from_table
from core.errors import ConfigError, SwarmStudyError
from core.kinds import INTERFACES, Interface

INTERFACE_LABELS = {"body": "Body motion", "transmitter": "Transmitter"}

# Step kinds.
CONSENT = "consent"
DEMOGRAPHICS = "demographics"
CALIBRATION = "calibration"
FREE_PRACTICE = "free_practice"
PRACTICE_RUN = "practice_run"
RECORDED_RUN = "recorded_run"
TLX = "tlx"
SUS = "sus"
FINAL = "final"
STEP_KINDS = (
    CONSENT,
    DEMOGRAPHICS,
    CALIBRATION,
    FREE_PRACTICE,
    PRACTICE_RUN,
    RECORDED_RUN,
    TLX,
    SUS,
    FINAL,
)
RUN_KINDS = (FREE_PRACTICE, PRACTICE_RUN, RECORDED_RUN)


class ProtocolError(SwarmStudyError):
    """A step was completed out of order, or the recorded progress does not fit the protocol."""


@dataclass(frozen=True)
class Step:
    """One step of the session. ``id`` is unique within the session, e.g. ``body.run1``."""

    id: str
    kind: str
    title: str
    interface: str | None = None
    block: int | None = None  # 1 or 2
    course: str | None = None  # course id for run steps
    run: int | None = None  # 1 or 2 for recorded runs

    @property
    def is_run(self) -> bool:
        return self.kind in RUN_KINDS

    @property
    def recorded(self) -> bool:
        return self.kind == RECORDED_RUN

    def interface_of(self) -> Interface:
        """The interface of a block step (a run, TLX or SUS); an error for any other step."""
        if self.interface is None:
            raise ConfigError(f"step {self.id}", "has no interface")
        return Interface(self.interface)

    def course_of(self) -> str:
        """The course id of a run step; an error for any other step."""
        if self.course is None:
            raise ConfigError(f"step {self.id}", "has no course")
        return self.course

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class ProtocolSettings:
    """Course ids of the practice course and the two recorded runs (in the order flown), and the
    suggested length of free practice (the experimenter ends it)."""

    practice_course: str = "practice"
    recorded_courses: tuple[str, str] = ("course1", "course2")
    free_practice_s: float = 180.0

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        if not self.practice_course:
            raise ConfigError("protocol.practice_course", "must be a course id or path")
        for i, course in enumerate(self.recorded_courses):
            if not course:
                raise ConfigError(f"protocol.recorded_courses[{i}]", "must be a course id or path")
        if not 0 < self.free_practice_s <= 3600:
            raise ConfigError("protocol.free_practice_s", "must be in (0, 3600] s")

    def to_dict(self) -> dict[str, Any]:
        return {
            "practice_course": self.practice_course,
            "recorded_courses": list(self.recorded_courses),
            "free_practice_s": self.free_practice_s,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ProtocolSettings:
        return from_table(cls, data, "protocol")


def validate_order(order: Sequence[str]) -> tuple[str, str]:
    order = tuple(order)
    if len(order) != 2 or set(order) != set(INTERFACES):
        raise ConfigError("condition_order", f"must be a permutation of {INTERFACES}, got {order}")
    return order


def build_steps(order: Sequence[str], settings: ProtocolSettings) -> tuple[Step, ...]:
    order = validate_order(order)
    steps = [
        Step(CONSENT, CONSENT, "Informed consent"),
        Step(DEMOGRAPHICS, DEMOGRAPHICS, "Demographics"),
    ]
    for block, iface in enumerate(order, start=1):
        label = INTERFACE_LABELS[iface]
        if iface == Interface.BODY:
            steps.append(
                Step(CALIBRATION, CALIBRATION, "Body calibration (13 poses)", iface, block)
            )
        steps += [
            Step(
                f"{iface}.free_practice",
                FREE_PRACTICE,
                f"{label}: free practice",
                iface,
                block,
                settings.practice_course,
            ),
            Step(
                f"{iface}.practice_run",
                PRACTICE_RUN,
                f"{label}: practice traversal (not recorded)",
                iface,
                block,
                settings.practice_course,
            ),
        ]
        for k, course in enumerate(settings.recorded_courses, start=1):
            steps.append(
                Step(
                    f"{iface}.run{k}",
                    RECORDED_RUN,
                    f"{label}: recorded run {k} ({course})",
                    iface,
                    block,
                    course,
                    k,
                )
            )
        steps += [
            Step(f"{iface}.tlx", TLX, f"{label}: NASA-TLX", iface, block),
            Step(f"{iface}.sus", SUS, f"{label}: SUS", iface, block),
        ]
    steps.append(Step(FINAL, FINAL, "Final questions"))
    return tuple(steps)


class Protocol:
    """The steps of one participant's session, in order."""

    def __init__(self, order: Sequence[str], settings: ProtocolSettings | None = None) -> None:
        self.order = validate_order(order)
        self.settings = settings or ProtocolSettings()
        self.steps = build_steps(self.order, self.settings)
        self._by_id = {s.id: s for s in self.steps}

    def __len__(self) -> int:
        return len(self.steps)

    def __iter__(self) -> Iterator[Step]:
        return iter(self.steps)

    def step(self, step_id: str) -> Step:
        try:
            return self._by_id[step_id]
        except KeyError:
            raise ProtocolError(f"no step {step_id!r} in this protocol") from None

    def check_progress(self, completed: Iterable[str]) -> list[str]:
        """Check ``completed`` (the steps that count as done, in the order they were done).

        Without a redo it is the protocol's first steps in order. A redone step no longer counts
        until it is done again, so the steps after it may count while it does not: the rule is
        then that every counted step is a protocol step, counted once; order is enforced when a
        step is completed (:meth:`check_can_complete`: only the next step can be).
        """
        done = list(completed)
        seen: set[str] = set()
        for sid in done:
            if sid not in self._by_id:
                raise ProtocolError(f"completed step {sid!r} is not a step of this protocol")
            if sid in seen:
                raise ProtocolError(f"step {sid!r} is completed twice")
            seen.add(sid)
        return done

    def next_step(self, completed: Iterable[str]) -> Step | None:
        """The first step, in protocol order, that does not count as done (None: all do)."""
        done = set(self.check_progress(completed))
        return next((s for s in self.steps if s.id not in done), None)

    def check_can_complete(self, completed: Iterable[str], step_id: str) -> Step:
        nxt = self.next_step(completed)
        if nxt is None:
            raise ProtocolError(f"the session is complete; {step_id!r} cannot be completed")
        if nxt.id != step_id:
            raise ProtocolError(f"the next step is {nxt.id!r}, not {step_id!r}")
        return nxt

    def recorded_steps(self, interface: str | None = None) -> list[Step]:
        return [s for s in self.steps if s.recorded and interface in (None, s.interface)]
