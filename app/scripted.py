"""Scripted console sessions: a synthetic experimenter and participant at the console's widgets.

:class:`ScriptedSession` drives a :class:`app.main_window.MainWindow` through its pages with the
pages' own controls (buttons clicked, fields filled, marks chosen), the way a person would: it
registers a participant, records consent, answers the demographics, presses Capture on each of the
13 calibration poses and saves the calibration, starts every run and waits for it to end (free
practice is ended with the page's button), and answers the questionnaires. The screenshot script
and the GUI tests use it; the runs themselves are flown by the rig's synthetic participant.

Waiting processes Qt events (the run worker and the calibration timer need the event loop), so
it works without pytest-qt.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
from PySide6.QtCore import QCoreApplication, QEventLoop
from PySide6.QtWidgets import QWidget

from study.records.protocol import (
    CALIBRATION,
    CONSENT,
    DEMOGRAPHICS,
    FINAL,
    FREE_PRACTICE,
    RUN_KINDS,
    SUS,
    TLX,
)
from study.records.questionnaires import DEMOGRAPHIC_CHOICES, FINAL_OPTIONS, TLX_MARKS
from widgets import runpage
from widgets.calibration import CalibrationWizard
from widgets.questionnaires import ConsentPage, DemographicsPage, FinalPage, SUSPage, TLXPage
from widgets.runpage import ENDED, RunPage

log = logging.getLogger(__name__)

_KEEP_REASON = "scripted: kept after repeats"  # why the last invalid attempt is kept


class ScriptTimeout(RuntimeError):
    """A scripted step did not finish in time; the message says what was awaited."""


def wait_until(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Process Qt events until ``predicate()`` holds (ScriptTimeout after ``timeout_s``)."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise ScriptTimeout(f"timed out after {timeout_s:g} s waiting for {what}")
        QCoreApplication.processEvents(QEventLoop.ProcessEventsFlag.AllEvents, 20)
        time.sleep(0.002)


def pump(seconds: float) -> None:
    """Process Qt events for ``seconds``."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        QCoreApplication.processEvents(QEventLoop.ProcessEventsFlag.AllEvents, 20)
        time.sleep(0.002)


def _captured(page: CalibrationWizard, pose: str) -> Callable[[], bool]:
    """Whether the wizard holds a capture of ``pose`` (a condition for :func:`wait_until`)."""
    return lambda: pose in page.calibration.captures


def _elapsed(ctrl: Any) -> float:
    job = ctrl.job
    snap = job.snapshot() if job is not None else None
    return -1.0 if snap is None else float(snap.t)


@contextmanager
def _answering(dialog: str, answer: Callable[..., str]) -> Iterator[None]:
    """The run page's ``dialog`` (``ask_abort_reason``, ``ask_keep_reason``) answers ``answer``
    meanwhile, as the experimenter would type it."""
    saved = getattr(runpage, dialog)
    setattr(runpage, dialog, answer)
    try:
        yield
    finally:
        setattr(runpage, dialog, saved)


class ScriptedSession:
    def __init__(
        self,
        window: Any,
        *,
        seed: int = 0,
        run_timeout_s: float = 180.0,
        free_practice_s: float = 0.5,
        capture_timeout_s: float = 30.0,
        arm_delay_s: float = 0.1,
    ) -> None:
        self.window = window
        # End and Abort wait this long after a run starts, not the second a person gets
        # (widgets.runpage.ARM_DELAY_S, which guards against a double click on Start; its own
        # tests cover it): on synthetic devices faster than real time a recorded run can finish
        # within that second, before the script could abort it.
        self.arm_delay_s = arm_delay_s
        self.rng = np.random.default_rng(seed)
        self.run_timeout_s = run_timeout_s
        self.free_practice_s = free_practice_s
        self.capture_timeout_s = capture_timeout_s
        self.done_steps: list[str] = []
        self.before_step: Callable[[str, QWidget], None] | None = None
        # on_event(name, page): "pose:<id>" before a capture, "calibration-summary" before the
        # save, "run-mid" once the run has flown ``mid_run_s`` seconds, "run-end" when it has
        # ended, "tlx-pairs" before the TLX is submitted. Screenshots hook in here.
        self.on_event: Callable[[str, QWidget], None] | None = None
        self.mid_run_s = 20.0
        self.max_invalid = 3  # invalid attempts of a run step before the last one is kept

    @property
    def page(self) -> QWidget:
        return self.window.current_page()

    # ---- the start screen ---------------------------------------------------------------------
    def register(self, pid: str | None = None, experimenter: str = "EX") -> str:
        sp = self.window.start_page
        self.window.show_start()
        if pid is not None:
            sp.id_edit.setText(pid)
        pid = sp.id_edit.text()
        sp.experimenter_edit.setText(experimenter)
        sp.register_button.click()
        wait_until(lambda: self.window.model.participant is not None, 10, "the registration")
        return pid

    def resume(self, pid: str) -> None:
        sp = self.window.start_page
        self.window.show_start()
        sp.select(pid)
        sp.resume_button.click()
        wait_until(lambda: self.window.model.participant is not None, 10, f"{pid} to open")

    # ---- steps --------------------------------------------------------------------------------
    def current_step(self) -> Any:
        return self.window.session.step

    def do_step(self, *, abort_reason: str | None = None) -> str:
        """Complete the step on screen (or, with ``abort_reason``, abort its run once)."""
        step = self.current_step()
        if step is None:
            raise ScriptTimeout("the session is complete; no step to do")
        page = self.page
        if self.before_step is not None:
            self.before_step(step.id, page)
        kind = step.kind
        if kind == CONSENT:
            self.consent(page)
        elif kind == DEMOGRAPHICS:
            self.demographics(page)
        elif kind == CALIBRATION:
            self.calibration(page)
        elif kind in RUN_KINDS:
            self.run(page, free=kind == FREE_PRACTICE, abort_reason=abort_reason)
            if abort_reason is not None:
                return step.id
        elif kind == TLX:
            self.tlx(page)
        elif kind == SUS:
            self.sus(page)
        elif kind == FINAL:
            self.final(page)
        wait_until(
            lambda: self.current_step() is None or self.current_step().id != step.id,
            10,
            f"{step.id} to complete",
        )
        self.done_steps.append(step.id)
        return step.id

    def run_to_end(self, stop_before: str | None = None) -> None:
        """Do every step up to the end of the session (or up to the step ``stop_before``)."""
        while self.current_step() is not None:
            if stop_before is not None and self.current_step().id == stop_before:
                return
            self.do_step()

    def _event(self, name: str, page: QWidget) -> None:
        if self.on_event is not None:
            self.on_event(name, page)

    def consent(self, page: QWidget) -> None:
        assert isinstance(page, ConsentPage), type(page)
        page.check.setChecked(True)
        page.initials.setText("EX")
        page.accept_button.click()

    def demographics(self, page: QWidget) -> None:
        assert isinstance(page, DemographicsPage), type(page)
        answers = {c.key: str(self.rng.choice(c.options)) for c in DEMOGRAPHIC_CHOICES}
        page.fill(int(self.rng.integers(19, 36)), answers)
        page.submit_button.click()

    def calibration(self, page: QWidget) -> None:
        assert isinstance(page, CalibrationWizard), type(page)
        while page.calibration.missing:
            pose = page.current_pose or page.calibration.missing[0]
            page.show_pose(pose)
            self._event(f"pose:{pose}", page)
            page.pages[pose].capture_button.click()
            wait_until(_captured(page, pose), self.capture_timeout_s, f"a steady capture of {pose}")
        wait_until(lambda: page.current_pose == "", 5, "the calibration summary")
        wait_until(lambda: page.summary.save_button.isEnabled(), 5, "a valid calibration")
        self._event("calibration-summary", page)
        page.summary.save_button.click()

    def run(self, page: QWidget, *, free: bool, abort_reason: str | None = None) -> None:
        """Fly the run on ``page``; an invalid run is repeated (the console's default) and the
        last of ``max_invalid`` invalid attempts is kept as recorded with a reason."""
        assert isinstance(page, RunPage), type(page)
        for attempt in range(1, self.max_invalid + 1):
            self._fly(page, free=free, abort_reason=abort_reason)
            if abort_reason is not None or page.continue_button.isVisible():
                break
            if attempt == self.max_invalid and page.keep_button.isVisible():
                with _answering("ask_keep_reason", lambda parent, why_invalid: _KEEP_REASON):
                    page.keep_button.click()
        if page.continue_button.isVisible():
            page.continue_button.click()

    def _fly(self, page: RunPage, *, free: bool, abort_reason: str | None = None) -> None:
        """One attempt at the run on ``page``: start it, end free practice with its button (or
        abort the run with ``abort_reason``) once it flies, and wait for it to end."""
        assert isinstance(page, RunPage), type(page)
        ctrl = self.window.session.runs
        self._start(page, ctrl)
        if free or abort_reason is not None:
            wait_until(
                lambda: page.state == ENDED or _elapsed(ctrl) > 0.2, 10, "the run's first ticks"
            )
            if abort_reason is None:
                self._end_free_practice(page)
            else:
                self._abort(page, abort_reason)
        if self.on_event is not None and page.state != ENDED:
            self._mid_run(page, ctrl)
        wait_until(lambda: page.state == ENDED, self.run_timeout_s, "the run to end")
        self._event("run-end", page)

    def _start(self, page: RunPage, ctrl: Any) -> None:
        """Start (or repeat) the run once the input is neutral, and wait until it runs."""
        wait_until(lambda: not page.start_blocked, 10, "the input to be neutral")
        page.arm_delay_s = self.arm_delay_s
        if page.start_button.isVisible():
            page.start_button.click()
        else:
            page.repeat_button.click()
        # The first Start may wait for the simulation to be prepared (study.running.warmup).
        wait_until(lambda: ctrl.running or page.state == ENDED, 120, "the run to start")

    def _end_free_practice(self, page: RunPage) -> None:
        """Practise for :attr:`free_practice_s`, then press End free practice."""
        pump(self.free_practice_s)
        if page.state != ENDED:
            # End takes clicks once the run has gone on for a second (runpage).
            wait_until(lambda: page.end_button.isEnabled() or page.state == ENDED, 10, "End")
        if page.state != ENDED:
            page.end_button.click()

    def _abort(self, page: RunPage, reason: str) -> None:
        """Abort the running run with ``reason`` (nothing when it has ended already)."""
        if page.state == ENDED:
            return
        wait_until(lambda: page.abort_button.isEnabled() or page.state == ENDED, 10, "Abort")
        with _answering("ask_abort_reason", lambda parent: reason):
            page.abort_button.click()

    def _mid_run(self, page: RunPage, ctrl: Any) -> None:
        """Report "run-mid" once the run has flown :attr:`mid_run_s` (or timed out waiting)."""
        try:
            wait_until(
                lambda: page.state == ENDED or _elapsed(ctrl) >= self.mid_run_s,
                self.run_timeout_s,
                "the middle of the run",
            )
        finally:
            if page.state != ENDED:
                pump(0.1)  # let the monitor draw the newest snapshot
                self._event("run-mid", page)

    def tlx(self, page: QWidget) -> None:
        assert isinstance(page, TLXPage), type(page)
        for scale in page.scales.values():
            scale.set_value(int(self.rng.choice(TLX_MARKS)))
        page.next_button.click()
        for i, (a, b) in enumerate(page.pairs):
            page.choose_pair(i, a if self.rng.random() < 0.5 else b)
        self._event("tlx-pairs", page)
        page.submit_button.click()

    def sus(self, page: QWidget) -> None:
        assert isinstance(page, SUSPage), type(page)
        for i in range(len(page.items)):
            page.answer(i, int(self.rng.integers(1, 6)))
        page.submit_button.click()

    def final(self, page: QWidget) -> None:
        assert isinstance(page, FinalPage), type(page)
        page.preference.choose(str(self.rng.choice(FINAL_OPTIONS)))
        page.sickness.choose(str(self.rng.choice(FINAL_OPTIONS)))
        page.comments.setPlainText("scripted session")
        page.submit_button.click()
