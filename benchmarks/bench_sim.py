"""Headless simulation speed (docs/design.md section 11).

Bars: a full course with 15 agents at least 200x faster than real time; 500 agents still real
time at 100 Hz. Reports the real-time factor (simulated seconds per wall second) of the
simulation tick including the sample log, with the autopilot's time excluded, and the cost per
tick split into the controller (flocking + integration), the obstacle queries (pybullet broad
phase + exact box projection), the graph/crash/focal bookkeeping and events, and logging.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from benchmarks.results import Figure
from sim.config import SimConfig
from sim.course import load_course
from sim.logger import RunLogger
from sim.pilot import AutoPilot
from sim.simulation import Simulation
from sim.swarm import StepTimings
from study.running.runs import Run


class _TimedLogger(RunLogger):
    spent = 0.0

    def write_sample(self, *a, **k) -> None:  # type: ignore[override]
        t0 = time.perf_counter()
        super().write_sample(*a, **k)
        self.spent += time.perf_counter() - t0

    def write_events(self, *a, **k) -> None:  # type: ignore[override]
        t0 = time.perf_counter()
        super().write_events(*a, **k)
        self.spent += time.perf_counter() - t0


def _fly(n_agents: int, max_sim_s: float | None, seed: int, timed: bool) -> tuple:
    """One logged run with the autopilot; returns (sim, seconds inside tick, logger, timings).

    Without ``timed`` nothing but the whole tick is timed (the real-time factor); with it the
    step and the logger are instrumented (the split, which the instrumentation slows a little).
    """
    course = load_course("course1")
    cfg = SimConfig(n_agents=n_agents)
    with tempfile.TemporaryDirectory() as tmp:
        cls = _TimedLogger if timed else RunLogger
        logger = cls(Path(tmp) / "run", n_agents, {"bench": True})
        sim = Run(Simulation(course, cfg, seed=seed), logger)
        pilot = AutoPilot(course, seed=seed, n_agents=n_agents)
        timings = StepTimings()
        if timed:
            sim.sim.swarm.timings = timings
        in_tick = cpu = 0.0
        clock, cpu_clock = time.perf_counter, time.thread_time
        while not sim.done and (max_sim_s is None or sim.t < max_sim_s):
            u = pilot.command(sim.state)
            t0, c0 = clock(), cpu_clock()
            sim.step(u)
            in_tick += clock() - t0
            cpu += cpu_clock() - c0
        sim.close()
    return sim, (in_tick, cpu), logger, timings


def measure(
    n_agents: int, max_sim_s: float | None, seed: int = 1, repeats: int = 1
) -> dict[str, float]:
    """The real-time factor is the best of ``repeats`` uninstrumented runs (the least disturbed
    by other load on a shared machine); the median is reported next to it."""
    runs = [_fly(n_agents, max_sim_s, seed, timed=False) for _ in range(repeats)]
    walls = sorted(r[1][0] for r in runs)
    sim, (in_tick, cpu), _, _ = min(runs, key=lambda r: r[1][0])
    _, _, logger, timings = _fly(n_agents, max_sim_s, seed, timed=True)
    ticks = max(timings.ticks, 1)
    us = 1e6 / ticks
    return {
        "agents": n_agents,
        "sim_s": sim.t,
        "rtf": sim.t / in_tick,
        "rtf_median": sim.t / walls[len(walls) // 2],
        "rtf_cpu": sim.t / max(cpu, 1e-9),
        "tick_us": in_tick * 1e6 / max(sim.state.tick, 1),
        "controller_us": timings.controller * us,
        "obstacles_us": timings.obstacles * us,
        "graph_events_us": timings.graph * us,
        "logging_us": logger.spent * us,
        "outcome": sim.outcome or "running",
    }


def main() -> list[Figure]:
    measure(15, 1.0)  # compile and warm the caches
    print("RTF and tick_us from an uninstrumented run; the split from an instrumented one.")
    print("RTF = simulated s per wall s; RTF_cpu per CPU s of this thread (robust to other load).")
    print(
        "agents  sim_s    RTF  RTF_cpu  tick_us  controller  obstacles  graph+events  logging  outcome"
    )
    rows = [measure(15, None, repeats=5), measure(50, 30.0), measure(200, 20.0), measure(500, 10.0)]
    for r in rows:
        print(
            f"{r['agents']:6d} {r['sim_s']:6.1f} {r['rtf']:6.0f}x {r['rtf_cpu']:7.0f}x {r['tick_us']:8.1f} "
            f"{r['controller_us']:11.1f} {r['obstacles_us']:10.1f} {r['graph_events_us']:13.1f} "
            f"{r['logging_us']:8.1f}  {r['outcome']}"
        )
    r15, r500 = rows[0], rows[-1]
    print(
        f"bar 15 agents >= 200x real time: {r15['rtf']:.0f}x wall (best of 5; median "
        f"{r15['rtf_median']:.0f}x), {r15['rtf_cpu']:.0f}x CPU "
        f"(ratio {r15['rtf'] / 200:.2f} / {r15['rtf_cpu'] / 200:.2f})"
    )
    print(
        f"bar 500 agents >= 1x real time:  {r500['rtf']:.2f}x wall, {r500['rtf_cpu']:.2f}x CPU "
        f"(ratio {r500['rtf']:.2f} / {r500['rtf_cpu']:.2f})"
    )
    return [
        Figure("sim.rtf_15_agents_x", r15["rtf"], "x", 200.0, "higher"),
        Figure("sim.rtf_15_agents_median_x", r15["rtf_median"], "x"),
        Figure("sim.rtf_15_agents_cpu_x", r15["rtf_cpu"], "x"),
        Figure("sim.tick_15_agents_us", r15["tick_us"], "us"),
        Figure("sim.rtf_500_agents_x", r500["rtf"], "x", 1.0, "higher"),
        Figure("sim.rtf_500_agents_cpu_x", r500["rtf_cpu"], "x"),
    ]


if __name__ == "__main__":
    main()
