"""``swarm-study simulate``: fly a whole course headless, as fast as possible, and log it."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import time
from datetime import UTC, datetime
from pathlib import Path

from app.commands.argtypes import integer, number, seed
from core.kinds import RunOutcome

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
    p.add_argument(
        "--agents", type=integer(1, 5000), default=15, help="number of agents (default 15)"
    )
    p.add_argument("--seed", type=seed, default=0, help="random seed, 0..2**32-1 (default 0)")
    p.add_argument(
        "--noise", type=number(0, 1), default=0.0, help="pilot command noise (fraction, 0..1)"
    )
    p.add_argument("--lag", type=number(0, 10), default=0.0, help="pilot reaction lag (s, 0..10)")
    p.add_argument(
        "--max-duration",
        type=number(0, 86_400, lo_open=True),
        default=600.0,
        help="time-out (s of sim time, at most a day)",
    )
    p.add_argument("--out", required=True, type=Path, help="folder that receives the run folder")
    p.add_argument(
        "--settings",
        type=Path,
        help="lab settings file: its [sim] constants, mapping gains and deadzones, and [lsl]",
    )
    p.add_argument(
        "--lsl",
        action="store_true",
        help="publish the run on lab streaming layer outlets (study.recording.lsl; needs --interface body "
        "or transmitter)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # Imported here: ``swarm-study --help`` must not pay for the simulation.
    from app.process import light_start, startup_done

    light_start()
    from core.errors import ConfigError
    from core.fsio import new_unique_dir
    from sim.config import SimConfig
    from sim.course import load_course, valid_course_id
    from sim.pilot import AutoPilot
    from sim.provenance import software_info
    from study.running.runs import Run

    # Everything is checked before the run folder exists: the arguments (argparse types), the
    # course (its id is a name, sim.course), the config and the pilot. A failure leaves no
    # empty folder behind.
    course = load_course(args.course)
    lab = None
    if args.settings is not None:
        from study.labsettings import load

        lab = load(args.settings)
    base = lab.sim if lab is not None else SimConfig()
    config = dataclasses.replace(base, n_agents=args.agents, max_duration=args.max_duration)
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    direct = args.interface == "direct"
    if args.lsl and direct:
        raise ConfigError("simulate --lsl", "needs --interface body or transmitter (the run loop)")
    who = args.pilot if direct else args.interface
    pilot = AutoPilot(
        course, seed=args.seed, noise=args.noise, lag_s=args.lag, n_agents=config.n_agents
    )
    if not direct:
        # A synthetic participant flies the pilot's commands: devices -> mapping -> run loop.
        from devices.twins.simulated import VirtualClock, synthetic_pipeline
        from study.running.runloop import RunLoop, RunLoopConfig

        clock = VirtualClock()
        source, mapping = synthetic_pipeline(
            args.interface, pilot, seed=args.seed, clock=clock, dt=config.dt
        )
        if lab is not None:  # the lab's gains and deadzones (smoothing, ...) fly the run
            from devices.body.mapping import BodyMapping, TransmitterMapping

            if isinstance(mapping, BodyMapping):
                mapping = BodyMapping(mapping.ranges, lab.body_mapping)
            else:
                mapping = TransmitterMapping(lab.transmitter_mapping, mapping.channels)
    name = f"{course.id}-{who}-s{args.seed}-{stamp}"  # validated parts only
    if not valid_course_id(name):
        raise ConfigError("simulate", f"{name!r} is not a run-folder name")
    run_dir = new_unique_dir(args.out, name)
    meta: dict[str, object] = {
        "run_id": run_dir.name,
        "interface": "autopilot" if direct else args.interface,
        "pilot": {"kind": args.pilot, "noise": args.noise, "lag_s": args.lag, "seed": args.seed},
        "recorded": False,
        "synthetic": True,
        "software": software_info(),
    }
    if lab is not None:
        meta["lab_settings"] = lab.provenance()
    if direct:
        # The pilot commands u_t itself: no devices, no mapping, no raw columns.
        with Run.open(run_dir, course, config, args.seed, meta) as sim_run:
            startup_done()
            t0 = time.perf_counter()  # the flight, not the start-up (the first kernel loads)
            while not sim_run.done:
                sim_run.step(pilot.command(sim_run.state))
    else:
        meta |= {"participant_model": source.describe(), "mapping": mapping.describe()}
        with Run.open(
            run_dir, course, config, args.seed, meta, raw_columns=RunLoop.raw_columns(mapping)
        ) as sim_run:
            from study.recording.lsl import LslConfig

            lsl = lab.lsl if lab is not None else LslConfig()
            if args.lsl:
                lsl = dataclasses.replace(lsl, enabled=True)
            loop_config = RunLoopConfig(paced=False, lsl=lsl)
            loop = RunLoop(sim_run, source, mapping, loop_config, clock=clock)
            startup_done()
            t0 = time.perf_counter()
            loop.run()
    summary = sim_run.summary()
    wall = time.perf_counter() - t0
    print(f"{run_dir}: {summary.line()} [{sim_run.t / max(wall, 1e-9):.0f}x real time]")
    return 0 if summary.outcome == RunOutcome.FINISHED else 3
