"""Which runs count (study.records.validity): the rule, the participant record applying it (repeat, keep
as recorded with a reason, redo of any step), free practice that only the experimenter ends,
and the timing-quality block of a starved run loop."""

from __future__ import annotations

import json

import numpy as np
import pytest

from devices.body.mapping import TransmitterMapping
from devices.common.base import TransmitterSample
from devices.model.channels import ChannelMap, Sticks
from sim.config import SimConfig
from sim.course import load_course
from sim.logger import RunLogger, read_meta
from sim.simulation import Simulation
from study.records.participants import RecordError, ResultsRoot
from study.records.protocol import FREE_PRACTICE, PRACTICE_RUN, RECORDED_RUN
from study.records.questionnaires import FinalResponse, SUSResponse
from study.records.validity import (
    LATENESS_P99_LIMIT_MS,
    Verdict,
    analysis_standing,
    judged_validity,
    quality_flags,
    run_validity,
)
from study.running.runloop import RunLoop, RunLoopConfig
from study.running.runs import Run
from tests.study.test_study_records import DEMO, _fly, _tlx, drive


@pytest.mark.parametrize(
    ("kind", "outcome", "valid"),
    [
        (RECORDED_RUN, "finished", True),
        (RECORDED_RUN, "all_crashed", False),
        (RECORDED_RUN, "timeout", False),
        (RECORDED_RUN, "aborted", False),
        (RECORDED_RUN, "fault", False),
        (RECORDED_RUN, "interrupted", False),
        (RECORDED_RUN, "running", False),
        (PRACTICE_RUN, "finished", True),
        (PRACTICE_RUN, "all_crashed", False),
        (FREE_PRACTICE, "ended", True),
        (FREE_PRACTICE, "aborted", False),
        (FREE_PRACTICE, "finished", False),
        (FREE_PRACTICE, "timeout", False),
    ],
)
def test_only_a_run_that_ended_as_its_step_should_is_valid(kind, outcome, valid) -> None:
    v = run_validity(kind, outcome, abort_reason="participant unwell")
    assert v.valid is valid
    assert (v.reason == "") is valid
    if outcome == "aborted":
        assert v.reason.endswith(": participant unwell")


def _to_recorded(tmp_path):
    p = ResultsRoot(tmp_path).register("P01", seed=0)
    drive(p, until=f"{p.condition_order[0]}.run1")
    return p


def test_an_all_crashed_recorded_run_does_not_count_until_repeated(tmp_path) -> None:
    p = _to_recorded(tmp_path)
    step = p.next_step()
    slot = p.begin_run()
    _fly(slot, outcome="all_crashed")
    assert not p.finish_run(slot.run_id)
    assert p.next_step().id == step.id
    bad = [a for a in p.attempts_of(step.id) if a.status == "invalid"]
    assert [a.run_id for a in bad] == [slot.run_id]
    assert bad[0].reason == "every agent crashed" and bad[0].outcome == "all_crashed"
    slot2 = p.begin_run()
    _fly(slot2)
    assert p.finish_run(slot2.run_id)
    rec = p.step_record(step.id)
    assert rec.run_id == slot2.run_id and not rec.kept_invalid


def test_an_invalid_run_kept_as_recorded_needs_a_reason_and_says_so(tmp_path) -> None:
    p = _to_recorded(tmp_path)
    step = p.next_step()
    slot = p.begin_run()
    _fly(slot, outcome="timeout")
    assert not p.finish_run(slot.run_id)
    with pytest.raises(RecordError, match="reason"):
        p.keep_run(slot.run_id, "  ")
    p.keep_run(slot.run_id, "course blocked by a software bug; counted as flown")
    rec = p.step_record(step.id)
    assert rec.run_id == slot.run_id and rec.kept_invalid is True
    assert rec.invalid_reason == "the run reached its time limit without finishing"
    assert rec.keep_reason == "course blocked by a software bug; counted as flown"
    assert p.next_step().id != step.id
    session = json.loads((p.folder / "session.json").read_text())
    assert session["steps_completed"][-1]["kept_invalid"] is True


def test_a_valid_run_cannot_be_kept_and_a_kept_run_must_be_the_pending_steps(tmp_path) -> None:
    p = _to_recorded(tmp_path)
    slot = p.begin_run()
    _fly(slot)
    with pytest.raises(RecordError, match="is valid"):
        p.keep_run(slot.run_id, "why not")
    assert p.finish_run(slot.run_id)
    with pytest.raises(RecordError, match="belongs to step"):
        p.keep_run(slot.run_id, "again")


def test_a_redone_run_and_questionnaire_keep_the_earlier_records(tmp_path) -> None:
    p = ResultsRoot(tmp_path).register("P01", seed=0)
    first = p.condition_order[0]
    drive(p, until=f"{first}.sus")
    old_run = p.completed_run(f"{first}.run1")
    old_tlx = p.step_record(f"{first}.tlx").file
    with pytest.raises(RecordError, match="reason"):
        p.redo_step(f"{first}.tlx", "")
    with pytest.raises(RecordError, match="not completed"):
        p.redo_step(f"{first}.sus", "early")
    with pytest.raises(RecordError, match="consent"):
        p.redo_step("consent", "changed mind")

    p.redo_step(f"{first}.tlx", "participant rated the wrong scale")
    assert p.next_step().id == f"{first}.tlx"
    assert f"{first}.tlx" not in p.completed_steps and f"{first}.run2" in p.completed_steps
    new_tlx = p.submit_tlx(_tlx())
    assert new_tlx != old_tlx and (p.folder / old_tlx).exists()
    assert p.step_record(f"{first}.tlx").file == new_tlx
    assert p.next_step().id == f"{first}.sus"  # back where the session was

    p.redo_step(f"{first}.run1", "the participant was not ready")
    assert p.next_step().id == f"{first}.run1"
    slot = p.begin_run()
    _fly(slot)
    assert p.finish_run(slot.run_id)
    assert p.completed_run(f"{first}.run1").name == slot.run_id != old_run.name
    assert old_run.exists()
    session = json.loads((p.folder / "session.json").read_text())
    superseded = [s for s in session["steps_completed"] if "superseded" in s]
    assert [s["step"] for s in superseded] == [f"{first}.run1", f"{first}.tlx"]  # in time
    assert superseded[0]["run_id"] == old_run.name
    redos = [a for a in session["attempts"] if a["status"] == "redo"]
    assert redos[0]["supersedes"] == {"file": old_tlx}
    assert redos[1]["reason"] == "the participant was not ready"
    # A reopened record agrees, and the session completes normally.
    again = ResultsRoot(tmp_path).open("P01")
    assert again.next_step().id == f"{first}.sus"
    again.submit_sus(SUSResponse([3] * 10))
    drive(again)
    assert again.done
    assert DEMO and FinalResponse  # the helpers used by drive()


def _sample(t: float) -> TransmitterSample:
    return TransmitterSample(t, ChannelMap().axes(Sticks(0, 0, -1.0, 0, 0)))


def test_free_practice_respawns_after_all_crash_and_ends_only_by_the_experimenter(tmp_path):
    course = load_course("practice")
    cfg = SimConfig()
    logger = RunLogger(tmp_path / "run", cfg.n_agents, {"kind": FREE_PRACTICE})
    sim = Run(Simulation(course, cfg, seed=3, free=True), logger)
    mapping = TransmitterMapping()
    for k in range(1500):  # full descent into the floor, then on
        sim.step(mapping.map(_sample(k * cfg.dt), cfg.dt).u)
        assert not sim.done
    assert sim.progress.respawns >= 1
    sim.end("free practice ended by the experimenter")
    summary = sim.close(ended_by="experimenter")
    assert summary.outcome == "ended"
    meta = read_meta(tmp_path / "run")
    assert meta["outcome"] == "ended"
    assert run_validity(FREE_PRACTICE, meta["outcome"]).valid
    events = (tmp_path / "run" / "events.csv").read_text().splitlines()
    kinds = [row.split(",")[1] for row in events[1:]]
    assert "respawn" in kinds and kinds[-1] == "end"
    # The same flight as a traversal ends by itself when every agent has crashed.
    sim2 = Simulation(course, cfg, seed=3)
    for k in range(1500):
        sim2.tick(mapping.map(_sample(k * cfg.dt), cfg.dt).u)
        if sim2.done:
            break
    assert sim2.outcome == "all_crashed"
    sim2.close()


class StarvedTime:
    """A paced loop whose ticks take 15 ms of a 10 ms period: the machine is overloaded."""

    def __init__(self) -> None:
        self.t = 100.0

    def clock(self) -> float:
        self.t += 1e-6
        return self.t

    def sleep(self, d: float) -> None:
        self.t += d


def test_a_starved_run_loop_is_flagged_in_the_quality_block(tmp_path) -> None:
    ft = StarvedTime()

    class Slow:
        name = "slow-transmitter"
        nominal_hz = 100.0

        def latest(self) -> TransmitterSample:
            ft.t += 0.015  # the tick's work takes longer than the tick
            return TransmitterSample(ft.t, ChannelMap().axes(Sticks(0.3, 0, 0, 0, 0)))

    cfg = SimConfig()
    logger = RunLogger(tmp_path / "run", cfg.n_agents, {"kind": RECORDED_RUN})
    sim = Run(Simulation(load_course("practice"), cfg, seed=1), logger)
    loop_cfg = RunLoopConfig(paced=True, startup_timeout_s=0.0, spin_s=0.0)
    loop = RunLoop(sim, Slow(), TransmitterMapping(), loop_cfg, clock=ft.clock, sleep=ft.sleep)
    loop.run(max_ticks=300)
    sim.close()
    q = read_meta(tmp_path / "run")["quality"]
    assert q["paced"] is True and q["ticks"] == 300
    assert q["lateness_p99_ms"] > LATENESS_P99_LIMIT_MS
    assert q["late_share"] > 0.5
    src = q["sources"]["slow-transmitter"]
    assert src["nominal_hz"] == 100.0 and src["rate_hz"] < 90.0 and src["low"] is True
    flags = quality_flags({"quality": q})
    assert any("lateness p99" in f for f in flags)
    assert any(f.startswith("slow-transmitter at") for f in flags)


def test_a_run_on_time_with_no_fault_has_no_flags(tmp_path) -> None:
    cfg = SimConfig()
    logger = RunLogger(tmp_path / "run", cfg.n_agents, {"kind": RECORDED_RUN})
    sim = Run(Simulation(load_course("practice"), cfg, seed=1), logger)
    clock = [0.0]

    class Fresh:
        name = "tx"
        nominal_hz = 100.0

        def latest(self) -> TransmitterSample:
            return TransmitterSample(clock[0], ChannelMap().axes(Sticks(0.3, 0, 0, 0, 0)))

    def now() -> float:
        return clock[0]

    class Advance:
        def __call__(self) -> float:
            return clock[0]

        def advance(self, dt: float) -> None:
            clock[0] += dt

    loop = RunLoop(sim, Fresh(), TransmitterMapping(), RunLoopConfig(paced=False), clock=Advance())
    loop.run(max_ticks=200)
    sim.close()
    meta = read_meta(tmp_path / "run")
    assert meta["quality"]["faults"] == 0 and meta["quality"]["sources"]["tx"]["low"] is False
    assert quality_flags(meta) == []
    assert np.isclose(meta["quality"]["sources"]["tx"]["rate_hz"], 100.0) and now() > 0


@pytest.mark.parametrize(
    ("verdict", "recorded", "validity", "implausible", "used", "status"),
    [
        (Verdict("used"), True, run_validity("recorded_run", "finished"), "", True, "used"),
        (Verdict("used"), True, run_validity("recorded_run", "timeout"), "", False, "invalid"),
        (Verdict("kept_invalid", "every agent crashed", "blocked"), True,
         run_validity("recorded_run", "all_crashed"), "", True, "kept_invalid"),
        (Verdict("kept_invalid", "x", "y"), True, run_validity("recorded_run", "timeout"),
         "2 finish events", False, "invalid"),
        (Verdict("used"), True, None, "", True, "used"),  # unreadable meta: no measures, counted
        (Verdict("used"), False, run_validity("practice_run", "finished"), "", False, "used"),
        (Verdict("superseded", "step redone: x"), False, None, "", False, "superseded"),
        (None, False, run_validity("recorded_run", "aborted"), "", False, ""),
    ],
)  # fmt: skip
def test_analysis_standing_is_the_one_rule_of_what_counts(
    verdict, recorded, validity, implausible, used, status
) -> None:
    s = analysis_standing(verdict, recorded, validity, implausible)
    assert (s.used, s.status) == (used, status)
    assert bool(s.problem) == (implausible != "" or (status == "invalid" and recorded))


def test_a_meta_json_without_a_run_kind_is_an_invalid_run() -> None:
    v = judged_validity({"kind": "tlx", "outcome": "finished"})
    assert not v.valid and v.reason == "its meta.json names no run kind (kind 'tlx')"
    assert judged_validity({"kind": "recorded_run", "outcome": "finished"}).valid
