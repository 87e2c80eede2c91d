"""``swarm-study simulate``: fly a whole course headless, as fast as possible, and log it."""

from __future__ import annotations

import argparse
import logging
import time
from datetime import UTC, datetime
from pathlib import Path

from core.fsio import new_unique_dir
from devices.simulated import VirtualClock, synthetic_pipeline
from sim.config import SimConfig
from sim.course import Course, load_course
from sim.logger import RunLogger
from sim.pilot import AutoPilot
from sim.provenance import software_info
from sim.simulation import Simulation
from study.runloop import RunLoop, RunLoopConfig

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="fly a course headless with a synthetic pilot")
    p.add_argument("--course", required=True, help="course file or built-in id (course1, ...)")
    p.add_argument("--pilot", choices=["auto"], default="auto", help="who flies (default auto)")
    p.add_argument(
        "--interface",
        choices=["direct", "body", "transmitter"],
        default="direct",
        help="direct: the pilot commands u_t; body or transmitter: a synthetic participant flies "
        "the pilot's commands through that interface's devices and mapping (default direct)",
    )
    p.add_argument("--agents", type=int, default=15, help="number of agents (default 15)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--noise", type=float, default=0.0, help="pilot command noise (fraction)")
    p.add_argument("--lag", type=float, default=0.0, help="pilot reaction lag (s)")
    p.add_argument("--max-duration", type=float, default=600.0, help="time-out (s of sim time)")
    p.add_argument("--out", required=True, type=Path, help="folder that receives the run folder")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    course = load_course(args.course)
    config = SimConfig(n_agents=args.agents, max_duration=args.max_duration)
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    who = args.pilot if args.interface == "direct" else args.interface
    run_dir = new_unique_dir(args.out, f"{course.id}-{who}-s{args.seed}-{stamp}")
    meta = {
        "run_id": run_dir.name,
        "interface": "autopilot" if args.interface == "direct" else args.interface,
        "pilot": {"kind": args.pilot, "noise": args.noise, "lag_s": args.lag, "seed": args.seed},
        "course": course.id,
        "course_file": str(Path(course.source).resolve()),
        "course_version": course.version,
        "course_sha256": course.sha256,
        "seed": args.seed,
        "recorded": False,
        "synthetic": True,
        "config": config.to_dict(),
        "software": software_info(),
    }
    pilot = AutoPilot(
        course, seed=args.seed, noise=args.noise, lag_s=args.lag, n_agents=config.n_agents
    )
    if args.interface != "direct":
        return _run_interface(args, course, config, pilot, run_dir, meta)
    logger = RunLogger(run_dir, config.n_agents, meta)
    sim = Simulation(course, config, seed=args.seed, logger=logger)
    t0 = time.perf_counter()
    try:
        while not sim.done:
            sim.tick(pilot.command(sim.state))
    finally:
        summary = sim.close()
    wall = time.perf_counter() - t0
    print(f"{run_dir}: {summary.line()} [{sim.t / max(wall, 1e-9):.0f}x real time]")
    return 0 if summary.outcome == "finished" else 3


def _run_interface(
    args: argparse.Namespace,
    course: Course,
    config: SimConfig,
    pilot: AutoPilot,
    run_dir: Path,
    meta: dict,
) -> int:
    """Fly through a synthetic participant: devices -> mapping -> run loop (free-running)."""
    clock = VirtualClock()
    source, mapping = synthetic_pipeline(
        args.interface, pilot, seed=args.seed, clock=clock, dt=config.dt
    )
    meta = {**meta, "participant_model": source.describe(), "mapping": mapping.describe()}
    logger = RunLogger(run_dir, config.n_agents, meta, raw_columns=RunLoop.raw_columns(mapping))
    sim = Simulation(course, config, seed=args.seed, logger=logger)
    t0 = time.perf_counter()
    try:
        RunLoop(sim, source, mapping, RunLoopConfig(paced=False), clock=clock).run()
    finally:
        summary = sim.close()
    wall = time.perf_counter() - t0
    print(f"{run_dir}: {summary.line()} [{sim.t / max(wall, 1e-9):.0f}x real time]")
    return 0 if summary.outcome == "finished" else 3
