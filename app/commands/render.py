"""``swarm-study render``: the stereo FPV pair, side by side, as a PNG.

At the course start (the swarm's initial state for ``--seed``) or at a moment of a recorded run::

    swarm-study render --course course1 --out start.png
    swarm-study render --course course1 --run participants/P01/runs/RUN --t 42.5 --out t42.png

With ``--run``, the sample at or just before ``--t`` gives the agents, their status, the focal
agent and the heading; the ``star`` events up to ``--t`` give the collected stars. The run folder
is read by :func:`sim.runfolder.read_run` and its course found by the one rule of
:func:`sim.course.find_run_course`: ``--course`` (or, left out, the course ``meta.json`` names)
must be the course the run was flown on; a course file that changed since (another sha256) is
refused unless ``courses/`` holds a copy with the recorded hash, or ``--allow-changed-course``
asks for a look with the changed geometry.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from app.commands.argtypes import integer, number, seed
from core.errors import ConfigError, LogError
from core.kinds import AgentStatus
from sim.config import SimConfig
from sim.course import Course, RunCourseChanged, load_course, recorded_course
from sim.render import FpvRenderer, FrameInput, RenderSettings, encode_png

if TYPE_CHECKING:
    from sim.runfolder import RunFolder


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("render", help="render the stereo FPV (side by side) to a PNG")
    p.add_argument("--course", help="course file or built-in id (default: the run's course)")
    p.add_argument("--run", type=Path, help="a recorded run folder (samples.csv, events.csv)")
    p.add_argument(
        "--t",
        type=number(0, 86_400),
        help="time in the run (s since its start); needs --run",
    )
    p.add_argument("--seed", type=seed, default=0, help="seed of the start formation (default 0)")
    p.add_argument(
        "--width", type=integer(16, 8192), default=640, help="pixels per eye (default 640)"
    )
    p.add_argument(
        "--height", type=integer(16, 8192), default=480, help="pixels per eye (default 480)"
    )
    p.add_argument(
        "--ipd",
        type=number(0, 0.5, lo_open=True),
        default=0.063,
        help="interpupillary distance (m)",
    )
    p.add_argument(
        "--fov", type=number(1, 179), default=90.0, help="horizontal field of view (deg)"
    )
    p.add_argument("--out", required=True, type=Path, help="PNG file to write")
    p.add_argument("--force", action="store_true", help="replace --out if it exists")
    p.add_argument(
        "--allow-changed-course",
        action="store_true",
        help="render a run whose course file changed since it was flown, with the changed "
        "geometry (a look only; refused otherwise)",
    )
    p.set_defaults(func=run)


def frame_at(
    run: RunFolder | Path, t: float, course: Course, dt: float = 0.01
) -> tuple[FrameInput, float]:
    """The FPV snapshot of a recorded run at time ``t``: the sample at or just before it (``t``
    may lie up to one tick ``dt`` past the last sample); the ``star`` events up to ``t`` give the
    collected stars."""
    from sim.runfolder import SAMPLES_NAME, RunFolder, read_run

    if not isinstance(run, RunFolder):
        run = read_run(run)
    samples = run.path / SAMPLES_NAME
    i = run.index_at(t)
    if i is None:
        raise LogError(f"{samples}: --t {t} is before the first sample (t = {run.t[0]})")
    sample_t = float(run.t[i])
    last_t = float(run.t[-1])
    if t > last_t + dt + 1e-6:
        raise LogError(f"{samples}: the run ends at t = {last_t} s, before --t {t}")
    frame = FrameInput(
        pos=run.pos[i].copy(),
        status=run.status[i].astype(np.int8),
        focal=int(run.focal[i]),
        heading_deg=float(run.heading[i]),
        collected=run.collected_at(t, len(course.stars)),
    )
    return frame, sample_t


def start_frame(course: Course, seed: int) -> FrameInput:
    """The FPV snapshot at the course start: the swarm's initial formation for ``seed``."""
    from sim.swarm import Swarm

    swarm = Swarm(course, SimConfig())
    try:
        state = swarm.initial_state(seed)
    finally:
        swarm.close()
    return FrameInput.from_state(state, np.zeros(len(course.stars), dtype=bool))


def write_file_atomically(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename (no half-written PNG)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def run(args: argparse.Namespace) -> int:
    if args.t is not None and args.run is None:
        raise ConfigError("--t", "needs --run (a recorded run folder)")
    if args.run is not None and args.t is None:
        raise ConfigError("--t", "give the moment of the run to render (seconds)")
    if args.t is not None and not (math.isfinite(args.t) and args.t >= 0):
        raise ConfigError("--t", f"must be a time >= 0 s, got {args.t}")
    if args.out.exists() and not args.force:
        raise ConfigError("--out", f"{args.out} exists; pass --force to replace it")
    settings = RenderSettings(
        width=args.width, height=args.height, ipd_m=args.ipd, fov_h_deg=args.fov
    )
    if args.run is not None:
        from sim.runfolder import read_run

        run_folder = read_run(args.run)
        try:
            course = run_folder.course(args.course, allow_changed=args.allow_changed_course)
        except RunCourseChanged as exc:
            raise RunCourseChanged(
                f"{exc}; pass --allow-changed-course for a look with the changed geometry",
                exc.path,
                exc.recorded_sha256,
                exc.found_sha256,
            ) from exc
        config = run_folder.meta.get("config")
        dt = config.get("dt", 0.01) if isinstance(config, dict) else 0.01
        frame, t = frame_at(run_folder, args.t, course, float(dt))
        where = f"{args.run.name} at t = {t:.3f} s"
        recorded_sha = recorded_course(run_folder.meta)[1]
        if recorded_sha and course.sha256 != recorded_sha:
            where += " (with the changed course file)"
    else:
        if not args.course:
            raise ConfigError("--course", "give a course file or built-in id")
        course = load_course(args.course)
        frame = start_frame(course, args.seed)
        where = f"the start of {course.id} (seed {args.seed})"
    with FpvRenderer(course, settings) as renderer:
        image = renderer.render_side_by_side(frame)
        info = renderer.gl_renderer
    write_file_atomically(args.out, encode_png(image))
    print(
        f"wrote {args.out}: 2 x {settings.width}x{settings.height} stereo at {where}; "
        f"focal agent {frame.focal}, heading {frame.heading_deg:.1f} deg, "
        f"{int((frame.status != AgentStatus.CRASHED).sum())} agents flying, "
        f"{int(frame.collected.sum())}/{len(frame.collected)} stars collected [{info}]"
    )
    return 0
