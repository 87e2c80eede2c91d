"""The synthetic interface path against the direct pilot, side by side (docs/design.md section 11).

Bar: a course-1 flight through a body or transmitter twin (planner -> operator -> device twin
-> byte format -> driver decode -> mapping -> run loop -> simulation -> run log) runs at least
0.95x as fast as the direct pilot (planner -> simulation -> run log, as ``swarm-study simulate
--pilot auto``) on the same machine.

The three flights alternate in one process, ``REPEATS`` times each after a warm-up, and each is
timed by the CPU time of its thread (``time.thread_time``): the machine is shared, and the CPU
time of a flight is what it costs whatever else runs (wall time is printed too). The figure is
the ratio of the best real-time factors (simulated seconds per CPU second). The flights are
those of the demo's paper effects at 100 Hz, seed 1; the synthetic ones fly the person's speed,
so their simulated time differs from the direct pilot's: the factor is per simulated second.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks.results import Figure

BAR_RATIO = 0.95
REPEATS = 5
SEED = 1


def _direct(out: Path, course: Any, cfg: Any) -> tuple[float, float, float]:
    from sim.pilot import AutoPilot
    from study.running.runs import Run

    pilot = AutoPilot(course, seed=SEED, n_agents=cfg.n_agents, dt=cfg.dt)
    with Run.open(out, course, cfg, SEED, {"bench": "direct"}) as run:
        c0, w0 = time.thread_time(), time.perf_counter()
        while not run.done:
            run.step(pilot.command(run.state))
        cpu, wall = time.thread_time() - c0, time.perf_counter() - w0
    return run.t, cpu, wall


def _synthetic(out: Path, course: Any, cfg: Any, interface: str) -> tuple[float, float, float]:
    from devices.twins.simulated import VirtualClock
    from sim.pilot import AutoPilot
    from study.running.runloop import RunLoop, RunLoopConfig
    from study.running.runs import Run
    from study.synthetic.demo import draw_traits, synthetic_participant
    from study.synthetic.effects import paper

    effects = paper()
    pilot = AutoPilot(course, seed=SEED, n_agents=cfg.n_agents, dt=cfg.dt)
    clock = VirtualClock()
    source, mapping, _ = synthetic_participant(
        interface, draw_traits(SEED, 1, effects), pilot, effects=effects, seed=SEED,
        clock=clock, dt=cfg.dt,
    )  # fmt: skip
    raw = RunLoop.raw_columns(mapping)
    with Run.open(out, course, cfg, SEED, {"bench": interface}, raw_columns=raw) as run:
        loop = RunLoop(run, source, mapping, RunLoopConfig(paced=False), clock=clock)
        c0, w0 = time.thread_time(), time.perf_counter()
        loop.run()
        cpu, wall = time.thread_time() - c0, time.perf_counter() - w0
    return run.t, cpu, wall


def main() -> list[Figure]:
    from sim.config import SimConfig
    from sim.course import load_course
    from study.synthetic.demo import DemoSettings

    cpus = os.cpu_count() or 1
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"cpus {cpus}, load average before {load:.2f}")
    course = load_course("course1")
    demo = DemoSettings()
    cfg = SimConfig(dt=demo.dt, max_duration=demo.max_duration_s)
    names = ("direct", "body", "transmitter")
    best: dict[str, float] = dict.fromkeys(names, 0.0)
    walls: dict[str, float] = dict.fromkeys(names, 0.0)
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(REPEATS + 1):  # the first round warms up (kernels, course, imports)
            for name in names:
                out = Path(tmp) / f"{name}-{k}"
                if name == "direct":
                    sim_s, cpu, wall = _direct(out, course, cfg)
                else:
                    sim_s, cpu, wall = _synthetic(out, course, cfg, name)
                if k and sim_s / cpu > best[name]:
                    best[name], walls[name] = sim_s / cpu, sim_s / wall
    for name in names:
        ratio = best[name] / best["direct"]
        print(
            f"{name:11s} course1: {best[name]:6.0f}x real time per CPU second "
            f"({walls[name]:4.0f}x wall)   ratio to direct {ratio:.2f}"
            + ("" if name == "direct" else f"   bar {BAR_RATIO:.2f}")
        )
    return [
        Figure("synthetic.direct_realtime_x", best["direct"], "x"),
        Figure("synthetic.body_realtime_x", best["body"], "x"),
        Figure("synthetic.transmitter_realtime_x", best["transmitter"], "x"),
        Figure("synthetic.body_vs_direct", best["body"] / best["direct"], "ratio", BAR_RATIO),
        Figure(
            "synthetic.transmitter_vs_direct",
            best["transmitter"] / best["direct"],
            "ratio",
            BAR_RATIO,
        ),
    ]


if __name__ == "__main__":
    main()
