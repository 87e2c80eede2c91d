"""``swarm-study render``: the stereo FPV pair, side by side, as a PNG.

At the course start (the swarm's initial state for ``--seed``) or at a moment of a recorded run::

    swarm-study render --course course1 --out start.png
    swarm-study render --course course1 --run participants/P01/runs/RUN --t 42.5 --out t42.png

With ``--run``, the sample at or just before ``--t`` gives the agents, their status, the focal
agent and the heading; the ``star`` events up to ``--t`` give the collected stars. The run's
``meta.json`` must name the same course (id and file hash); ``--course`` may be left out when the
run's course file is still where it was recorded.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from core.errors import ConfigError, LogError
from core.kinds import AgentStatus
from sim.config import SimConfig
from sim.course import Course, load_course
from sim.logger import read_meta
from sim.render import FpvRenderer, FrameInput, RenderSettings, encode_png


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("render", help="render the stereo FPV (side by side) to a PNG")
    p.add_argument("--course", help="course file or built-in id (default: the run's course)")
    p.add_argument("--run", type=Path, help="a recorded run folder (samples.csv, events.csv)")
    p.add_argument("--t", type=float, help="time in the run (s since its start); needs --run")
    p.add_argument("--seed", type=int, default=0, help="seed of the start formation (default 0)")
    p.add_argument("--width", type=int, default=640, help="pixels per eye (default 640)")
    p.add_argument("--height", type=int, default=480, help="pixels per eye (default 480)")
    p.add_argument("--ipd", type=float, default=0.063, help="interpupillary distance (m)")
    p.add_argument("--fov", type=float, default=90.0, help="horizontal field of view (deg)")
    p.add_argument("--out", required=True, type=Path, help="PNG file to write")
    p.add_argument("--force", action="store_true", help="replace --out if it exists")
    p.set_defaults(func=run)


def _course_for_run(args: argparse.Namespace, meta: dict[str, Any]) -> Course:
    if args.course:
        course = load_course(args.course)
    elif meta.get("course_file"):
        course = load_course(meta["course_file"])
    else:
        raise ConfigError("--course", "the run's meta.json names no course file; pass --course")
    want_id, want_sha = meta.get("course"), meta.get("course_sha256")
    if isinstance(want_id, str) and want_id != course.id:
        raise LogError(f"{args.run}: the run was flown on course {want_id!r}, not {course.id!r}")
    if isinstance(want_sha, str) and want_sha and course.sha256 and want_sha != course.sha256:
        raise LogError(
            f"{args.run}: course file {course.source} differs from the one the run was flown on "
            f"(sha256 {course.sha256[:12]}... vs {want_sha[:12]}...)"
        )
    return course


def _number(row: dict[str, str], key: str, where: str) -> float:
    try:
        return float(row[key])
    except (KeyError, ValueError) as exc:
        raise LogError(f"{where}: bad or missing {key!r}: {row.get(key)!r}") from exc


def frame_at(run_dir: Path, t: float, course: Course, dt: float = 0.01) -> tuple[FrameInput, float]:
    """The FPV snapshot of a recorded run at time ``t``: the sample at or just before it (``t``
    may lie up to one tick ``dt`` past the last sample)."""
    samples = run_dir / "samples.csv"
    try:
        fh = open(samples, encoding="utf-8", newline="")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise LogError(f"{samples}: cannot read ({exc.strerror or exc})") from exc
    with fh:
        reader = csv.DictReader(fh)
        cols = reader.fieldnames or []
        n = 0
        while f"x{n}" in cols:
            n += 1
        for key in ("t", "heading", "focal"):
            if key not in cols:
                raise LogError(f"{samples}: no {key!r} column")
        if n == 0:
            raise LogError(f"{samples}: no agent columns (x0, y0, z0, s0, ...)")
        chosen: dict[str, str] | None = None
        first_t = last_t = math.nan
        for row in reader:
            rt = _number(row, "t", str(samples))
            if math.isnan(first_t):
                first_t = rt
            last_t = rt
            if rt <= t + 1e-9:
                chosen = row
            else:
                break
    if chosen is None:
        if math.isnan(first_t):
            raise LogError(f"{samples}: holds no samples")
        raise LogError(f"{samples}: --t {t} is before the first sample (t = {first_t})")
    sample_t = _number(chosen, "t", str(samples))
    if t > last_t + dt + 1e-6 and sample_t == last_t:
        raise LogError(f"{samples}: the run ends at t = {last_t} s, before --t {t}")
    where = f"{samples} at t = {sample_t}"
    pos = np.array(
        [[_number(chosen, f"{a}{i}", where) for a in "xyz"] for i in range(n)], dtype=float
    )
    status = np.array([int(_number(chosen, f"s{i}", where)) for i in range(n)], dtype=np.int8)
    collected = np.zeros(len(course.stars), dtype=bool)
    events = run_dir / "events.csv"
    if events.exists():
        with open(events, encoding="utf-8", newline="") as fh:
            for row in csv.DictReader(fh):
                if row.get("event") != "star" or _number(row, "t", str(events)) > t + 1e-9:
                    continue
                k = int(_number(row, "star", str(events)))
                if not 0 <= k < len(collected):
                    raise LogError(f"{events}: star {k} does not exist on course {course.id!r}")
                collected[k] = True
    frame = FrameInput(
        positions=pos,
        status=status,
        focal=int(_number(chosen, "focal", where)),
        heading_deg=_number(chosen, "heading", where),
        collected=collected,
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
        meta = read_meta(args.run)
        course = _course_for_run(args, meta)
        config = meta.get("config")
        dt = config.get("dt", 0.01) if isinstance(config, dict) else 0.01
        frame, t = frame_at(args.run, args.t, course, float(dt))
        where = f"{args.run.name} at t = {t:.3f} s"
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
