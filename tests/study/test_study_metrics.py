"""Per-run metrics on hand-built run folders whose answers are known."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sim.course import load_course
from sim.events import Event
from sim.logger import RunLogger
from study.analysis.metrics import (
    METRIC_KEYS,
    PAIR_KEYS,
    co_change,
    command_variation,
    compute_metrics,
    control_window,
    interval_quanta,
    load_run,
    normalise_commands,
)

DT = 0.01
REST = np.array([0.0, 0.0, 0.0, 0.0, 3.0])


def write_run(
    run_dir: Path,
    centroid: np.ndarray,
    u: np.ndarray | None = None,
    events: list[Event] = (),
    meta: dict | None = None,
    close: bool = True,
) -> Path:
    """A run folder written through the real RunLogger: one agent at the centroid."""
    m = len(centroid)
    t = np.arange(m) * DT
    if u is None:
        u = np.tile(REST, (m, 1))
    log = RunLogger(run_dir, 1, meta or {"course": "course1"})
    evs = sorted(events, key=lambda e: e.t)
    k = 0
    for i in range(m):
        while k < len(evs) and evs[k].t <= t[i] + 1e-9:
            log.write_events([evs[k]])
            k += 1
        log.write_sample(t[i], u[i], 0.0, 0, centroid[i], centroid[i][None], np.zeros(1))
    log.write_events(evs[k:])
    if close:
        log.close("finished")
    return run_dir


def line(a, b, n):
    """n points from a to b inclusive of a, exclusive of b."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return a + (b - a) * (np.arange(n)[:, None] / n)


def ev_at(kind, t, p, **kw):
    return Event(t, kind, x=p[0], y=p[1], z=p[2], **kw)


def straight_run(tmp_path, speed=10.0, length=100.0):
    n = round(length / speed / DT)
    c = np.vstack([line([0, 0, 5], [length, 0, 5], n), [[length, 0, 5]]])
    t_fin = n * DT
    gates = [
        ev_at("gate", (length / 8 * g) / speed, [length / 8 * g, 0, 5], gate=g) for g in range(1, 8)
    ]
    events = [
        ev_at("start", 0.0, c[0], agent=0),
        *gates,
        ev_at("finish", t_fin, c[-1]),
    ]
    return write_run(tmp_path / "straight", c, events=events)


def test_straight_flight(tmp_path):
    m = compute_metrics(straight_run(tmp_path))
    assert m.completion_time_s == pytest.approx(10.0)
    assert m.path_length_m == pytest.approx(100.0)
    assert m.mean_speed_mps == pytest.approx(10.0)
    assert m.path_directness == pytest.approx(1.0)
    assert m.excess_horizontal_m == pytest.approx(0.0, abs=1e-9)
    assert m.excess_vertical_m == pytest.approx(0.0, abs=1e-9)
    assert m.crashes == 0 and m.disconnections == 0
    assert m.collection_yield == 0.0
    assert m.command_variation == 0.0  # constant command
    assert m.multi_dof_pct is None  # no active control time
    assert set(m.co_change_pct) == set(PAIR_KEYS)
    d = m.to_dict()
    assert list(d)[: len(METRIC_KEYS)] == list(METRIC_KEYS)
    assert d["run"]["gates_crossed"] == 7
    json.dumps(d)


def test_detour_known_excess(tmp_path):
    # start (0,0,5) -> G1 (10,0,5) via a horizontal detour over (5,5,5);
    # G1 -> G2 (20,0,5) via a climb to 8 m and back down; then straight segments G2..G7 -> finish.
    pts = [
        line([0, 0, 5], [5, 5, 5], 50),
        line([5, 5, 5], [10, 0, 5], 50),
        line([10, 0, 5], [15, 0, 8], 50),
        line([15, 0, 8], [20, 0, 5], 50),
        line([20, 0, 5], [80, 0, 5], 600),
        [[80, 0, 5]],
    ]
    c = np.vstack(pts)
    t = np.arange(len(c)) * DT
    gate_x = [10, 20, 30, 40, 50, 60, 70]
    events = [ev_at("start", 0.0, c[0])]
    for g, gx in enumerate(gate_x, start=1):
        i = int(np.flatnonzero((np.abs(c[:, 0] - gx) < 1e-9) & (np.abs(c[:, 2] - 5) < 1e-9))[0])
        events.append(ev_at("gate", t[i], c[i], gate=g))
    events.append(ev_at("finish", t[-1], c[-1]))
    m = compute_metrics(write_run(tmp_path / "detour", c, events=events))
    d_h = 2 * math.hypot(5, 5)  # 14.142
    d_v = 2 * math.hypot(5, 3)  # 11.662
    L = d_h + d_v + 60
    assert m.path_length_m == pytest.approx(L)
    assert m.path_directness == pytest.approx(80 / L)
    assert m.excess_horizontal_m == pytest.approx(d_h - 10)
    assert m.excess_vertical_m == pytest.approx(6.0)
    assert m.completion_time_s == pytest.approx(t[-1])
    assert m.mean_speed_mps == pytest.approx(L / t[-1])


def test_segments_use_interpolated_gate_points(tmp_path):
    # The gate crossing point lies between two samples: the path runs through it exactly.
    c = np.vstack([line([0, 0, 5], [100, 0, 5], 1000), [[100, 0, 5]]])
    c[:, 1] = np.where(c[:, 0] < 50, 0.0, 1.0)  # a 1 m side step at x = 50 (one sample)
    events = [ev_at("start", 0.0, c[0])]
    for g in range(1, 8):
        x = 12.5 * g + 0.05  # between samples
        y = 0.0 if x < 50 else 1.0
        events.append(ev_at("gate", x / 10, [x, y, 5], gate=g))
    events.append(ev_at("finish", 10.0, c[-1]))
    m = compute_metrics(write_run(tmp_path / "interp", c, events=events))
    assert m.path_length_m == pytest.approx(100 - 0.1 + math.hypot(0.1, 1.0), abs=1e-6)


def test_gate_error_against_course(tmp_path):
    course = load_course("course1")
    offsets = [(0, 0), (1, 0), (0, -1), (3, 4), (0.5, 0.5), (-2, 0), (0, 2)]
    events = [ev_at("start", 0.0, course.start_position)]
    for g, (gate, (dh, dv)) in enumerate(zip(course.gates, offsets, strict=True), start=1):
        p = np.asarray(gate.center) + gate.lateral * dh + np.array([0, 0, dv])
        events.append(ev_at("gate", g * 1.0, p, gate=g))
    fin = np.asarray(course.finish_point)
    events.append(ev_at("finish", 8.0, fin))
    c = np.vstack([line(course.start_position, fin, 800), fin[None]])
    meta = {"course": course.summary()}
    m = compute_metrics(write_run(tmp_path / "gates", c, events=events, meta=meta))
    expected = np.mean([math.hypot(dh, dv) for dh, dv in offsets])
    assert m.gate_error_m == pytest.approx(expected)
    assert m.run["gate_errors_m"]["4"] == pytest.approx(5.0)
    assert m.run["course"] == "course1"


def test_counts_and_yield(tmp_path):
    c = np.vstack([line([0, 0, 5], [10, 0, 5], 100), [[10, 0, 5]]])
    events = [ev_at("start", 0.0, c[0])]
    events += [Event(0.1 * k, "star", agent=0, star=k, gate=1) for k in range(79)]
    events += [Event(0.2, "star", agent=1, star=3, gate=1)]  # the same star again: counted once
    events += [Event(0.5, "crash", agent=a) for a in (2, 3, 4)]
    events += [Event(0.6, "disconnect", agent=5), Event(0.7, "reconnect", agent=5)]
    events += [Event(0.8, "disconnect", agent=5)]
    events.append(ev_at("finish", 1.0, c[-1]))
    m = compute_metrics(write_run(tmp_path / "counts", c, events=events))
    assert m.collection_yield == pytest.approx(79 / 316)
    assert m.crashes == 3
    assert m.disconnections == 2


def test_command_step_known_variation(tmp_path):
    n = 501
    u = np.tile(REST, (n, 1))
    u[200:, 0] = 5.0  # forward 0 -> 5 m/s in one tick: normalised step of 0.25
    c = np.vstack([line([0, 0, 5], [10, 0, 5], n - 1), [[10, 0, 5]]])
    events = [ev_at("start", 0.0, c[0]), ev_at("finish", 5.0, c[-1])]
    m = compute_metrics(write_run(tmp_path / "step", c, u=u, events=events))
    tau = 5.0 - DT  # the window starts at the first tick after the start row (t = 0.01)
    assert m.command_variation == pytest.approx(tau / 5 * 0.25**2 / DT)
    # One changing interval of 0.01 s: only forward changed.
    assert m.multi_dof_pct == pytest.approx(0.0)
    assert m.change_pct["fwd"] == pytest.approx(100.0)
    assert m.run["active_control_s"] == pytest.approx(DT)
    assert all(v == 0.0 for v in m.co_change_pct.values())


def test_two_commands_changing_together(tmp_path):
    # 0..1 s: forward and vertical ramp together (normalised rate 0.5 /s);
    # 1..2 s: yaw ramps alone (0.5 /s); lateral creeps at 0.05 /s the whole time (below 0.10 /s).
    n = 301
    t = np.arange(n) * DT
    u = np.tile(REST, (n, 1))
    ramp1 = np.clip(t, 0, 1)
    ramp2 = np.clip(t - 1, 0, 1)
    u[:, 0] = -10 + 10 * ramp1  # q_fwd 0 -> 0.5
    u[:, 2] = -10 + 10 * ramp1  # q_vert 0 -> 0.5
    u[:, 3] = -48 + 48 * ramp2  # q_yaw 0 -> 0.5
    u[:, 1] = -10 + 20 * 0.05 * t  # q_lat at 0.05 /s
    c = np.vstack([line([0, 0, 5], [10, 0, 5], n - 1), [[10, 0, 5]]])
    events = [ev_at("start", 0.0, c[0]), ev_at("finish", t[-1], c[-1])]
    m = compute_metrics(write_run(tmp_path / "cochange", c, u=u, events=events))
    assert m.run["active_control_s"] == pytest.approx(2.0, abs=0.011)
    assert m.multi_dof_pct == pytest.approx(50.0, abs=0.6)
    assert m.co_change_pct["fwd-vert"] == pytest.approx(50.0, abs=0.6)
    assert m.co_change_pct["fwd-yaw"] == pytest.approx(0.0, abs=0.6)
    assert m.co_change_pct["lat-vert"] == 0.0
    assert m.change_pct["yaw"] == pytest.approx(50.0, abs=0.6)
    assert m.change_pct["lat"] == 0.0


def test_pure_formulas():
    q = normalise_commands(np.array([[-10, 10, 0, 48, 5], [10, -10, 0, -48, 1]]))
    np.testing.assert_allclose(q, [[0, 1, 0.5, 1, 1], [1, 0, 0.5, 0, 0]])
    t = np.array([0.0, 0.5, 1.0])
    qq = np.zeros((3, 5))
    qq[1, 0] = 0.1
    # tau/5 * (0.01/0.5 + 0.01/0.5) = 1/5 * 0.04
    assert command_variation(t, qq) == pytest.approx(0.008)
    cc = co_change(t, qq)
    assert cc.active_s == pytest.approx(1.0)  # rate 0.2 /s on both intervals
    assert cc.multi_dof_pct == 0.0


def test_unfinished_run(tmp_path):
    c = line([0, 0, 5], [10, 0, 5], 100)
    events = [ev_at("start", 0.0, c[0]), Event(0.99, "timeout")]
    m = compute_metrics(write_run(tmp_path / "timeout", c, events=events))
    assert m.completion_time_s is None and m.path_length_m is None
    assert m.path_directness is None and m.mean_speed_mps is None
    assert m.run["finished"] is False
    assert m.run["flown_length_m"] == pytest.approx(9.9)


def test_nan_centroid_samples_are_skipped(tmp_path):
    c = np.vstack([line([0, 0, 5], [10, 0, 5], 100), [[10, 0, 5]]])
    c[40:45] = np.nan  # no agent connected for 5 ticks
    events = [ev_at("start", 0.0, c[0]), ev_at("finish", 1.0, c[-1])]
    m = compute_metrics(write_run(tmp_path / "nan", c, events=events))
    assert m.path_length_m == pytest.approx(10.0)


def test_torn_last_line_is_dropped(tmp_path):
    run = straight_run(tmp_path)
    with open(run / "samples.csv", "a", encoding="utf-8") as f:
        f.write("10.010,0.0000,0.00")  # a writer killed mid-line
    with open(run / "events.csv", "a", encoding="utf-8") as f:
        f.write("10.02,cra")
    data = load_run(run)
    assert data.truncated
    assert len(data.t) == 1001
    m = compute_metrics(run)
    assert m.path_length_m == pytest.approx(100.0)
    assert m.run["truncated"] is True


CHILD = r"""
import sys, numpy as np
from pathlib import Path
from sim.logger import RunLogger
from sim.events import Event
run = Path(sys.argv[1])
log = RunLogger(run, 15, {"course": "course1", "recorded": True})
log.write_events([Event(0.0, "start", agent=0, x=0.0, y=0.0, z=5.0)])
pos = np.zeros((15, 3)); st = np.zeros(15)
u = np.array([1.0, 0.0, 0.0, 0.0, 3.0])
i = 0
while True:
    t = i * 0.01
    c = np.array([t, 0.0, 5.0])
    log.write_sample(t, u, 0.0, 0, c, pos + c, st)
    i += 1
    if i % 100 == 0:
        print(i, flush=True)
"""


def test_killed_writer_leaves_a_readable_run(tmp_path):
    run = tmp_path / "killed"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(run)], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        reported = 0
        deadline = time.monotonic() + 60
        while reported < 1000 and time.monotonic() < deadline:
            reported = int(proc.stdout.readline())
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    assert reported >= 1000
    meta = json.loads((run / "meta.json").read_text())
    assert meta["outcome"] == "running"
    data = load_run(run)
    # Every row written before the last report is there (rows are flushed every tick).
    assert len(data.t) >= reported
    np.testing.assert_allclose(np.diff(data.t), 0.01, atol=1e-6)
    m = compute_metrics(run)
    assert m.completion_time_s is None
    assert m.run["flown_length_m"] == pytest.approx(data.t[-1], rel=1e-3)


def test_metrics_agree_with_the_simulation_summary(tmp_path):
    from sim.config import SimConfig
    from sim.pilot import AutoPilot
    from sim.simulation import Simulation
    from study.running.runs import Run

    course = load_course("practice")
    cfg = SimConfig(max_duration=120)
    meta = {"course": course.id, "course_file": course.source, "course_sha256": course.sha256}
    log = RunLogger(tmp_path / "sim", cfg.n_agents, meta)
    sim = Run(Simulation(course, cfg, seed=3), log)
    pilot = AutoPilot(course, seed=3, n_agents=cfg.n_agents)
    while not sim.done:
        sim.step(pilot.command(sim.state))
    s = sim.close()
    m = compute_metrics(tmp_path / "sim")
    assert s.outcome == "finished"
    assert m.completion_time_s == pytest.approx(s.completion_time_s, abs=1e-3)
    assert m.crashes == s.crashes and m.disconnections == s.disconnections
    assert m.collection_yield == pytest.approx(s.stars / s.stars_total)
    assert m.run["gates_crossed"] == len(course.gates) == s.gates_passed
    assert 0.5 < m.path_directness <= 1.0
    assert m.path_length_m >= course.length_m * 0.9
    assert m.mean_speed_mps == pytest.approx(m.path_length_m / m.completion_time_s)
    assert m.excess_horizontal_m >= -1e-9 and m.excess_vertical_m >= -1e-9
    assert m.gate_error_m is not None and m.gate_error_m < 2.0
    assert 0 <= m.multi_dof_pct <= 100
    assert all(0 <= v <= m.multi_dof_pct + 1e-9 for v in m.co_change_pct.values())


# ----------------------------------------------------------------------------------------------
# The control window of the command measures, and the exact changing threshold


CRUISE = np.array([5.0, -2.0, 1.0, 12.0, 2.0])  # every command away from the rest row's value


def test_command_window_leaves_out_the_row_logged_before_input(tmp_path):
    # The start row (t = 0) holds the swarm at rest; from the first tick on the command is steady.
    n = 301
    u = np.tile(CRUISE, (n, 1))
    u[0] = REST
    c = np.vstack([line([0, 0, 5], [10, 0, 5], n - 1), [[10, 0, 5]]])
    events = [ev_at("start", 0.0, c[0]), ev_at("finish", 3.0, c[-1])]
    m = compute_metrics(write_run(tmp_path / "steady", c, u=u, events=events))
    assert m.command_variation == 0.0  # the jump from rest is not a delivered-command change
    assert m.multi_dof_pct is None and m.run["active_control_s"] == 0.0
    assert all(v is None for v in m.co_change_pct.values())
    # Counting the rest row (the old window) would have added the jump from rest.
    t = np.arange(n) * DT
    q = normalise_commands(u)
    jump = float(((q[1] - q[0]) ** 2).sum())
    assert command_variation(t, q) == pytest.approx(3.0 / 5 * jump / DT)


def test_command_window_runs_to_the_tick_that_logged_the_finish(tmp_path):
    # The finish is crossed between two ticks (t = 2.005, logged on the tick at 2.01); a
    # command step on that tick counts, the rows logged after it do not.
    n = 401
    t = np.arange(n) * DT
    u = np.tile(CRUISE, (n, 1))
    u[201:, 0] = 7.0  # the finish tick: forward 5 -> 7 m/s (normalised step 0.1)
    u[202:, 1] = 9.0  # after the finish: a lateral jump that must not count
    c = np.vstack([line([0, 0, 5], [10, 0, 5], n - 1), [[10, 0, 5]]])
    events = [ev_at("start", 0.0, c[0]), ev_at("finish", 2.005, c[200])]
    m = compute_metrics(write_run(tmp_path / "finish", c, u=u, events=events))
    window = control_window(t, 0.0, 2.005)
    assert np.flatnonzero(window).tolist() == list(range(1, 202))
    tau = 2.01 - 0.01
    assert m.command_variation == pytest.approx(tau / 5 * 0.1**2 / DT)
    assert m.change_pct["fwd"] == 100.0 and m.change_pct["lat"] == 0.0
    assert control_window(t, 0.0, None).sum() == n - 1  # no finish: to the last row


class SteadyBody:
    """A body source holding one posture: every tick a fresh sample of the same pose."""

    name = "steady-body"

    def __init__(self, clock, sample) -> None:
        self.clock, self.sample = clock, sample

    def latest(self):
        from dataclasses import replace

        return replace(self.sample, t=self.clock())


def test_a_steady_body_run_has_no_start_up_transient(tmp_path):
    """End to end through the run loop and the body mapping: a participant who holds one
    posture from the start delivers one steady command, so E_cmd is zero (the smoothing starts
    from the first command, and the t = 0 row before any input is outside the window)."""
    from devices.body.mapping import BodyMapping
    from devices.common.base import BodySample
    from devices.twins.simulated import VirtualClock
    from sim.config import SimConfig
    from sim.simulation import Simulation
    from study.running.runloop import RunLoop, RunLoopConfig
    from study.running.runs import Run
    from tests.devices.test_devices_mapping import RANGES

    ranges = RANGES
    mapping = BodyMapping(ranges)  # default smoothing, tau 0.25 s
    course = load_course("practice")
    cfg = SimConfig()
    log = RunLogger(
        tmp_path / "body",
        cfg.n_agents,
        {"course": course.id, "course_file": course.source},
        raw_columns=RunLoop.raw_columns(mapping),
    )
    sim = Run(Simulation(course, cfg, seed=1), log)
    clock = VirtualClock()
    lean = BodySample(0.0, 15.0, 0.0, 170.0, 1.0, 0.8)  # half forward, spacing 3 m
    loop = RunLoop(sim, SteadyBody(clock, lean), mapping, RunLoopConfig(paced=False), clock=clock)
    loop.run(max_ticks=150)
    sim.close()
    data = load_run(tmp_path / "body")
    assert data.u[0].tolist() == [0.0, 0.0, 0.0, 0.0, 3.0]  # the rest row before any input
    assert data.u[1, 0] == pytest.approx(10.0 * (15.0 - 5.0) / (35.0 - 5.0), abs=1e-4)
    assert (data.u[1:] == data.u[1]).all()  # steady from the first tick: no ramp from zero
    m = compute_metrics(tmp_path / "body", course)
    assert m.command_variation == 0.0
    assert m.multi_dof_pct is None


def _on_the_threshold(n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` ticks of 10 ms, t as the logger writes it (ms). Forward alternates by 0.02 m/s and
    yaw by 0.096 deg/s per tick: a normalised rate of exactly 0.10 /s, on the threshold; lateral
    alternates by 0.0199 m/s, just below it. The base values drift so float noise varies."""
    k = np.arange(n)
    t = np.round(k * DT, 3)
    u = np.tile(REST, (n, 1))
    base = np.round(np.sin(k // 1000) * 6.0, 2)  # a new base every 10 s
    odd = k % 2
    u[:, 0] = base + 0.02 * odd
    u[:, 1] = base + 0.0199 * odd
    u[:, 3] = np.round(base * 4.0, 3) + 0.096 * odd
    return t, np.round(u, 4)


def test_changing_threshold_is_exact_on_a_run_longer_than_600_s():
    t, u = _on_the_threshold(72_001)  # 720 s
    cc = co_change(t, normalise_commands(u))
    assert cc.active_s == pytest.approx(720.0, abs=1e-9)
    assert cc.change_pct["fwd"] == 100.0  # every interval, also past t = 512 s
    assert cc.change_pct["yaw"] == 100.0
    assert cc.pair_pct["fwd-yaw"] == 100.0
    assert cc.multi_dof_pct == 100.0
    # Lateral (0.0995 /s) only changes where the base value steps: 72 intervals of 72 000.
    assert cc.change_pct["lat"] == 100 * 72 / 72_000
    # The same intervals are counted whatever the time offset: late intervals as early ones.
    late = co_change(t[60_000:], normalise_commands(u[60_000:]))
    early = co_change(t[:12_001], normalise_commands(u[:12_001]))
    assert late.change_pct["fwd"] == early.change_pct["fwd"] == 100.0


def test_interval_quanta():
    t = np.round(np.arange(70_001) * DT, 3)
    n = interval_quanta(t)
    assert n is not None and n.dtype == np.int64 and (n == 10).all()
    assert interval_quanta(np.array([0.0, 0.0105])) is None  # not on the 1 ms grid


def test_long_logged_run_counts_every_threshold_interval(tmp_path):
    t, u = _on_the_threshold(65_001)  # 650 s, written and read back through the logger
    c = np.vstack([line([0, 0, 5], [100, 0, 5], len(t) - 1), [[100, 0, 5]]])
    events = [ev_at("start", 0.0, c[0]), ev_at("finish", float(t[-1]), c[-1])]
    m = compute_metrics(write_run(tmp_path / "long", c, u=u, events=events))
    assert m.change_pct["fwd"] == 100.0 and m.change_pct["yaw"] == 100.0
    assert m.multi_dof_pct == 100.0
    assert m.run["active_control_s"] == pytest.approx(650.0 - DT, abs=1e-9)


def test_a_run_whose_course_file_changed_is_not_measured(tmp_path):
    """The gate errors of a run must come from the geometry it was flown on: a course file
    edited since (another sha256, no copy with the recorded one in courses/) is an error naming
    both hashes, with no override for the metrics (sim.course.find_run_course)."""
    from sim.course import RunCourseChanged

    mine = tmp_path / "mine.toml"
    text = Path(load_course("course1").source).read_text(encoding="utf-8")
    mine.write_text(text.replace('id = "course1"', 'id = "mine"', 1), encoding="utf-8")
    course = load_course(mine)
    meta = {"course": "mine", "course_file": str(mine), "course_sha256": course.sha256}
    c = np.vstack([line([0, 0, 5], [10, 0, 5], 100), [[10, 0, 5]]])
    events = [ev_at("start", 0.0, c[0]), ev_at("finish", 1.0, c[-1])]
    run = write_run(tmp_path / "r", c, events=events, meta=meta)
    assert compute_metrics(run).completion_time_s == pytest.approx(1.0)
    with open(mine, "a", encoding="utf-8") as f:
        f.write("\n# moved a gate after the run\n")
    with pytest.raises(RunCourseChanged, match=course.sha256):
        compute_metrics(run)
    # A course given explicitly is the caller's choice (the study report passes none).
    assert compute_metrics(run, course=course).completion_time_s == pytest.approx(1.0)
