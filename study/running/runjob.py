"""The console's run of a session step, Qt-free: record -> run folder -> run loop -> record.

:class:`RunJob` is the plain worker object of docs/design.md, "Style": it is built on the GUI thread (which
owns the participant record), :meth:`RunJob.run` runs on the worker thread and its shutdown always
runs (the run and its logger are closed whatever happens), and :meth:`RunJob.finish`, back on
the GUI thread, tells the participant record how the run ended so it completes the step or
records the failed attempt (the step is then repeated under a new run id).

While the run goes, :meth:`RunJob.snapshot` is the run loop's newest immutable
:class:`~study.running.runloop.Snapshot` (the swarm state, the delivered command and the simulation's
frozen :class:`~sim.progress.RunProgress`), readable from any thread without blocking the loop.
A paced run also has :attr:`RunJob.display`, the participant's display feed
(:mod:`study.running.display`): whichever display shows the run draws from it and so writes the
run's frame log; its figures go into ``meta.json``'s ``quality.frames`` when the run closes.
"""

from __future__ import annotations

import logging
import threading
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from core.errors import ConfigError, SwarmStudyError
from core.kinds import Interface, RunOutcome
from devices.body.calibration import Calibration, CalibrationRanges
from devices.body.mapping import BodyMappingConfig
from devices.rig import DeviceRig, RunInput
from sim.config import SimConfig
from sim.course import Course, load_course
from sim.framelog import DisplaySettings
from sim.frames import RecordedFeed
from sim.simulation import RunSummary
from study.recording.labrecorder import LabRecorderSettings, RunRecording, plan_recording
from study.recording.lsl import MarkerOutlet
from study.records.participants import Participant, RecordError
from study.records.protocol import CALIBRATION, FREE_PRACTICE, Step
from study.running.display import run_feed
from study.running.runloop import RunLoop, RunLoopConfig, Snapshot
from study.running.runs import FREE_PRACTICE_END, Run

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunResult:
    run_id: str
    step_id: str
    outcome: str
    summary: RunSummary | None
    abort_reason: str | None = None
    error: str | None = None


def participant_ranges(
    participant: Participant, body_mapping: BodyMappingConfig | None = None
) -> CalibrationRanges:
    """The calibrated ranges of the participant's completed calibration step (recomputed from the
    13 stored poses and checked usable)."""
    data = participant.completed_file(CALIBRATION)
    if data is None:
        raise RecordError(f"{participant.id}: no completed calibration")
    try:
        cal = Calibration.from_dict(data)
    except ConfigError as exc:
        raise RecordError(f"{participant.id}: calibration.json: {exc}") from exc
    return cal.validate(body_mapping)


def run_seed(participant_id: str, run_id: str) -> int:
    """The simulation seed of a run: stable for the run id, recorded in ``meta.json``."""
    return zlib.crc32(f"{participant_id}/{run_id}".encode()) & 0x7FFFFFFF


class RunJob:
    """The next run step of ``participant``, flown with the devices of ``rig``."""

    def __init__(
        self,
        participant: Participant,
        rig: DeviceRig,
        *,
        sim_config: SimConfig | None = None,
        loop_config: RunLoopConfig | None = None,
        body_mapping: BodyMappingConfig | None = None,
        course: Course | None = None,
        expected_step: str | None = None,
        markers: MarkerOutlet | None = None,
        recorder: LabRecorderSettings | None = None,
        display: DisplaySettings | None = None,
    ) -> None:
        step = participant.next_step()
        if step is None or not step.is_run:
            raise RecordError(
                f"{participant.id}: the next step is {getattr(step, 'id', None)!r}, not a run"
            )
        if expected_step is not None and step.id != expected_step:
            # A page acts only on the step it shows (a stray key once started the next run
            # from the previous step's page).
            raise RecordError(
                f"{participant.id}: this page is for {expected_step!r}, but the next step is "
                f"{step.id!r}"
            )
        self.participant = participant
        self.step: Step = step
        self.rig = rig
        self.sim_config = sim_config or SimConfig()
        assert step.course is not None
        self.course = course or load_course(step.course)
        ranges = (
            participant_ranges(participant, body_mapping)
            if step.interface == Interface.BODY
            else None
        )
        self._stop = threading.Event()
        self._abort_reason: str | None = None
        self.result: RunResult | None = None
        self._ran = False
        # The seed depends on the run id, which the record chooses: take the slot first.
        slot = participant.begin_run()
        self.run_id = slot.run_id
        self.run_dir: Path = slot.path
        self.seed = run_seed(participant.id, slot.run_id)
        self.input: RunInput = rig.run_input(
            step.interface or "",
            self.course,
            ranges=ranges,
            seed=self.seed,
            n_agents=self.sim_config.n_agents,
        )
        try:
            base = loop_config or RunLoopConfig()
            self.loop_config = RunLoopConfig.from_dict(
                {**base.to_dict(), "paced": self.input.paced}
            )
            # The lab's XDF recording of this run (LabRecorder), when LSL is on.
            self.recording: RunRecording | None = None
            if recorder is not None and recorder.enabled and self.loop_config.lsl.enabled:
                self.recording = plan_recording(
                    recorder,
                    participant=participant.id,
                    participant_folder=participant.folder,
                    results_root=participant.folder.parent,
                    run_dir=self.run_dir,
                    course=self.course.id,
                    interface=step.interface or "",
                )
            xdf = {"xdf": self.recording.describe()} if self.recording is not None else {}
            self.sim_run = Run.open(
                self.run_dir,
                self.course,
                self.sim_config,
                self.seed,
                {
                    **slot.meta,
                    "runloop": self.loop_config.to_dict(),
                    "mapping": self.input.mapping.describe(),
                    "input": self.input.describe(),
                    **xdf,
                },
                kind=step.kind,
                raw_columns=RunLoop.raw_columns(self.input.mapping),
            )
            self.loop = RunLoop(
                self.sim_run,
                self.input,
                self.input.mapping,
                self.loop_config,
                clock=self.input.clock,
                stop=self._stop,
                markers=markers,
                recorder=self.recording,
            )
            # The participant's display feed (a paced run only: nobody watches a free run).
            self.display: RecordedFeed | None = (
                run_feed(self.loop.recent, self.run_dir, self.sim_config.dt, display)
                if self.loop_config.paced
                else None
            )
        except BaseException:
            rig.end_run()
            raise
        log.info(
            "%s: run %s (%s on %s, seed %d)",
            participant.id,
            self.run_id,
            step.id,
            self.course.id,
            self.seed,
        )

    # ---- any thread ------------------------------------------------------------------------
    def snapshot(self) -> Snapshot | None:
        return self.loop.snapshot()

    def request_stop(self, reason: str) -> None:
        """Stop at the next tick; the run ends ``aborted`` with ``reason`` in its meta.json."""
        if self._abort_reason is None:
            self._abort_reason = reason.strip() or "stopped by the experimenter"
        self._stop.set()

    def request_end(self, reason: str = FREE_PRACTICE_END) -> None:
        """Free practice: end it normally at the next tick (outcome ``ended``)."""
        if not self.free_practice:
            raise RecordError(f"{self.step.id} is not free practice; abort it instead")
        if self._abort_reason is None:
            self.loop.end_reason = reason
        self._stop.set()

    @property
    def stop_requested(self) -> bool:
        return self._stop.is_set()

    @property
    def free_practice(self) -> bool:
        return self.step.kind == FREE_PRACTICE

    # ---- worker thread ---------------------------------------------------------------------
    def run(self, practice_s: float | None = None) -> RunResult:
        """Run to the end (or the stop request); the simulation and its logger always close.

        ``practice_s`` (free practice, headless callers): the experimenter ends it after that
        many simulated seconds."""
        if self._ran:
            raise RuntimeError("a run job runs once; start a new job to repeat the step")
        self._ran = True
        error: str | None = None
        summary: RunSummary | None = None
        run = self.sim_run
        try:
            if practice_s is not None and self.free_practice:
                self.loop.run(max_ticks=round(practice_s / self.sim_config.dt))
                if not run.done:
                    self.loop.end_reason = FREE_PRACTICE_END
                    run.end(FREE_PRACTICE_END)
            else:
                self.loop.run()
        except (SwarmStudyError, OSError) as exc:
            # A log that cannot be written (disk full, read-only) ends here as a fault: the
            # reason goes to the result, the page shows it, meta.json records it if it can.
            error = f"{type(exc).__name__}: {exc}"
            log.error("run %s failed: %s", self.run_id, error)
        except (ValueError, RuntimeError) as exc:
            error = f"{type(exc).__name__}: {exc}"
            log.exception("run %s failed", self.run_id)
        finally:
            try:
                extra: dict[str, Any] = {}
                if self._abort_reason is not None and run.outcome == RunOutcome.ABORTED:
                    extra["abort_reason"] = self._abort_reason
                    extra["ended_by"] = "experimenter"
                elif run.outcome == RunOutcome.ENDED:
                    extra["ended_by"] = "experimenter"
                    extra["end_reason"] = self.loop.end_reason
                if error is not None:
                    extra["error"] = error
                frames = self.display.close() if self.display is not None else None
                if frames is not None:
                    extra["quality"] = {**self.loop.quality(), "frames": frames}
                try:
                    summary = run.close(**extra)
                except (SwarmStudyError, OSError) as exc:
                    # meta.json could not be written either: the result still says why.
                    log.error("run %s: closing its log failed: %s", self.run_id, exc)
                    error = f"{error}; {exc}" if error else f"{type(exc).__name__}: {exc}"
                    summary = run.summary()
            finally:
                self.rig.end_run()
        if error is None and run.fault is not None:
            error = f"LogWriteError: {run.fault}"  # found by the last write (meta, last flush)
        outcome = (
            RunOutcome.closed(summary.outcome) if summary is not None else RunOutcome.INTERRUPTED
        )
        self.result = RunResult(
            run_id=self.run_id,
            step_id=self.step.id,
            outcome=outcome,
            summary=summary,
            abort_reason=self._abort_reason if outcome == RunOutcome.ABORTED else None,
            error=error,
        )
        log.info("%s: run %s ended %s", self.participant.id, self.run_id, outcome)
        return self.result

    # ---- GUI thread ------------------------------------------------------------------------
    def finish(self) -> bool:
        """Record the outcome with the participant: True when the run was valid and completed
        the step (:mod:`study.records.validity`); otherwise the step waits for a repeat or a keep."""
        if self.result is None:
            raise RuntimeError("the run has not ended")
        return self.participant.finish_run(self.run_id)

    def keep(self, reason: str) -> None:
        """Keep this invalid run as recorded (the experimenter's ``reason``)."""
        self.participant.keep_run(self.run_id, reason)
