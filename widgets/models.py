"""Qt-free models the console's views take and subscribe to (docs/design.md, "Style").

* :class:`Signal` is a minimal callback list (``connect``/``disconnect``/``emit``), so a model
  can be tested without Qt and a view subscribes to it like napari's ``QtDims(dims)``.
* :class:`SessionModel` is the session on screen: the participant record, the protocol's steps
  and the state of each (done, current, to do). The console calls :meth:`SessionModel.refresh`
  after every record change; the outline and the pages redraw on ``changed``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from study.records.manifest import Attempt, AttemptStatus
from study.records.participants import Participant
from study.records.protocol import Step

log = logging.getLogger(__name__)

DONE, CURRENT, TODO = "done", "current", "todo"
# The attempts that did not complete their step (a started run ends in one of them, or in a
# completion; a redo is the experimenter's choice, shown on its own).
FAILED = frozenset({AttemptStatus.INVALID, AttemptStatus.INTERRUPTED, AttemptStatus.DECLINED})


class Signal:
    """A list of callbacks; ``emit`` calls each in the order connected."""

    def __init__(self) -> None:
        self._slots: list[Callable[..., Any]] = []

    def connect(self, slot: Callable[..., Any]) -> None:
        if slot not in self._slots:
            self._slots.append(slot)

    def disconnect(self, slot: Callable[..., Any]) -> None:
        if slot in self._slots:
            self._slots.remove(slot)

    def emit(self, *args: Any) -> None:
        for slot in list(self._slots):
            slot(*args)

    def __len__(self) -> int:
        return len(self._slots)


class SessionModel:
    """The participant whose session the console shows (or none), and its progress."""

    def __init__(self, participant: Participant | None = None) -> None:
        self.changed = Signal()
        self.participant = participant

    def set_participant(self, participant: Participant | None) -> None:
        self.participant = participant
        self.changed.emit()

    def refresh(self) -> None:
        """Call after the participant record changed (a step completed, an attempt failed)."""
        self.changed.emit()

    @property
    def steps(self) -> list[Step]:
        return list(self.participant.protocol.steps) if self.participant is not None else []

    @property
    def current(self) -> Step | None:
        return self.participant.next_step() if self.participant is not None else None

    def state(self, step: Step) -> str:
        if self.participant is None:
            return TODO
        done = self.participant.completed_steps
        if step.id in done:
            return DONE
        cur = self.current
        return CURRENT if cur is not None and cur.id == step.id else TODO

    def failed_attempts(self, step_id: str) -> list[Attempt]:
        """Attempts of ``step_id`` that did not complete it (invalid or interrupted runs, a
        declined consent)."""
        if self.participant is None:
            return []
        return [a for a in self.participant.attempts_of(step_id) if a.status in FAILED]

    def redos(self, step_id: str) -> list[Attempt]:
        """The experimenter's redos of ``step_id`` (each with its reason)."""
        if self.participant is None:
            return []
        return [a for a in self.participant.attempts_of(step_id) if a.status is AttemptStatus.REDO]

    def progress_text(self) -> str:
        p = self.participant
        if p is None:
            return "no participant"
        n_done = len(p.completed_steps)
        cur = self.current
        tail = "session complete" if cur is None else f"next: {cur.title}"
        return f"{p.id}: {n_done}/{len(p.protocol)} steps; {tail}"
