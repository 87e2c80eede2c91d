"""The synthetic study (docs/design.md section 11): ``swarm-study demo`` with 14 participants, both
interfaces, practice and recorded runs, plus its analysis, in under 60 s on a 2-core machine.

Prints the wall time of the study and of the analysis, the ratio to the 60 s bar, and, for one
body and one transmitter run of course 1 flown in this process with the demo's operators
(study.synthetic.effects, preset paper) at the demo's tick, where a tick's time goes: the planner
(autopilot), the synthetic participant (operator and device twin, excluding the planner), the
simulation tick (including the sample log), and the rest of the run loop (mapping, fault gate,
snapshot). The study's median recorded-run time is printed too: the models fly at human
speed (the paper's runs took ~93-115 s), so the demo's cost follows.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.results import Figure

BAR_S = 60.0


class _Timer:
    def __init__(self) -> None:
        self.spent = 0.0

    def wrap(self, fn: Any) -> Any:
        def timed(*a: Any, **k: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                self.spent += time.perf_counter() - t0

        return timed


def breakdown(interface: str, out: Path) -> dict[str, float]:
    from devices.twins.simulated import VirtualClock
    from sim.config import SimConfig
    from sim.course import load_course
    from sim.logger import RunLogger
    from sim.pilot import AutoPilot
    from sim.simulation import Simulation
    from study.running.runloop import RunLoop, RunLoopConfig
    from study.running.runs import Run
    from study.synthetic.demo import DemoSettings, draw_traits, synthetic_participant
    from study.synthetic.effects import paper

    course = load_course("course1")
    effects = paper()
    cfg = SimConfig(dt=DemoSettings().dt)
    clock = VirtualClock()
    pilot = AutoPilot(course, seed=1, n_agents=cfg.n_agents, dt=cfg.dt)
    t_pilot, t_source, t_sim = _Timer(), _Timer(), _Timer()
    pilot.command = t_pilot.wrap(pilot.command)  # type: ignore[method-assign]
    source, mapping, _ = synthetic_participant(
        interface, draw_traits(1, 1, effects), pilot, effects=effects, seed=1, clock=clock,
        dt=cfg.dt,
    )  # fmt: skip
    source.observe = t_source.wrap(source.observe)
    logger = RunLogger(
        out / interface, cfg.n_agents, {"course": course.id}, RunLoop.raw_columns(mapping)
    )
    sim = Run(Simulation(course, cfg, seed=1), logger)
    sim.step = t_sim.wrap(sim.step)  # type: ignore[method-assign]
    loop = RunLoop(sim, source, mapping, RunLoopConfig(paced=False), clock=clock)
    t0 = time.perf_counter()
    loop.run()
    wall = time.perf_counter() - t0
    sim.close()
    ticks = max(loop.stats.ticks, 1)
    per = 1e6 / ticks
    return {
        "sim_s": sim.t,
        "wall_s": wall,
        "realtime_x": sim.t / wall,
        "pilot_us": t_pilot.spent * per,
        "participant_us": (t_source.spent - t_pilot.spent) * per,
        "sim_tick_us": t_sim.spent * per,
        "loop_rest_us": (wall - t_source.spent - t_sim.spent) * per,
    }


def main() -> list[Figure]:
    from study.synthetic.demo import DemoSettings, run_demo

    cpus = os.cpu_count() or 1
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"cpus {cpus}, load average before {load:.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        for iface in ("body", "transmitter"):
            b = breakdown(iface, Path(tmp) / "breakdown")
            print(
                f"{iface:11s} course1: {b['sim_s']:.1f} s sim in {b['wall_s']:.2f} s "
                f"({b['realtime_x']:.0f}x); per tick: autopilot {b['pilot_us']:.0f} us, "
                f"participant {b['participant_us']:.0f} us, sim tick {b['sim_tick_us']:.0f} us, "
                f"loop rest {b['loop_rest_us']:.0f} us"
            )
        res = run_demo(Path(tmp) / "demo", DemoSettings(participants=14, seed=0, workers=0))
        outcomes = ", ".join(f"{k} {v}" for k, v in sorted(res.run_outcomes.items()))
        print(f"demo: 14 participants, {res.runs} runs ({outcomes})")
        print(f"  study     {res.study_s:6.1f} s on {res.workers} worker(s)")
        print(
            f"  CPU time of the participants' protocols {res.participant_cpu_s:.1f} s "
            f"(= {res.participant_cpu_s / res.workers:.1f} s per worker on idle cores)"
        )
        print(f"  analysis  {res.analysis_s:6.1f} s")
        print(
            f"  total     {res.wall_s:6.1f} s   bar {BAR_S:.0f} s   ratio {res.wall_s / BAR_S:.2f}"
        )
        figs = sorted(p.name for p in (res.report.out / "figures").iterdir())
        print(f"  figures   {', '.join(figs)}")
        runs = res.report.data.runs
        used = int(np.sum(runs["used"]))
        print(f"  recorded runs used in the statistics: {used}")
        rec = runs[runs["used"].astype(bool)]
        for iface, grp in rec.groupby("interface"):
            print(f"  median completion time {iface}: {grp['completion_time_s'].median():.1f} s")
    return [
        Figure("demo.total_s", res.wall_s, "s", BAR_S, "lower"),
        Figure("demo.study_s", res.study_s, "s"),
        Figure("demo.analysis_s", res.analysis_s, "s"),
    ]


if __name__ == "__main__":
    main()
