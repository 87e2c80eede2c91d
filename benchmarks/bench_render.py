"""Stereo FPV frame time on the OpenGL implementation at hand (docs/design.md section 11).

Bar: 2 x 640x480 stereo at 30 Hz or better on software OpenGL (Mesa llvmpipe); draw calls
independent of the number of agents and stars. Measured on course 1 (316 stars) from the start,
looking down the first leg with the swarm spread ahead, at 2 x 640x480 and at the Quest 3S's
per-eye size 2 x 1832x1920, with 15 and 500 agents. Two figures per case: the frame as a headset
pays it (upload, both eyes drawn, glFinish) and as the desktop mirror / CLI pay it (plus reading
both images back into numpy); each the median wall time per frame (robust to other processes on
a shared machine) and the CPU time per frame of all threads (llvmpipe rasterises on its own).

Against the headset: each size's headset frame (15 agents) is set against the frame budgets of
the Quest 3S at 72 Hz (13.9 ms) and 90 Hz (11.1 ms), saying whether it meets them and by how
much it misses. Software rendering cannot draw 2 x 1832x1920 in a headset's budget; the lab's
headset renders on the PC's GPU, and a GPU machine runs the same benchmark (the notes hold its
figure). Where the time goes: one profiled frame per size, each group of draw calls finished on
its own (boxes, stars, agents, sky and ground, finish), the upload of the snapshot (agent
instances, star visibility, box order), the clears and state changes (the rest), and the cost of
the stars measured directly as the frame with every star collected (the star call then culls
every instance in its vertex shader) against the frame with none.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from benchmarks.results import Figure
from sim.course import Course, load_course
from sim.render import DRAW_CALLS_PER_EYE, FpvRenderer, FrameInput, RenderSettings

BAR_HZ = 30.0
CASES = [((640, 480), 15), ((640, 480), 500), ((1832, 1920), 15), ((1832, 1920), 500)]
HEADSET_BUDGETS_MS = {72: 1000 / 72, 90: 1000 / 90}


def swarm_frame(course: Course, n: int, collected: bool = False) -> FrameInput:
    """The focal agent at the start, the others spread 3-40 m ahead inside the first leg."""
    rng = np.random.default_rng(0)
    start = np.asarray(course.start_position, dtype=float)
    pos = start + np.column_stack(
        [rng.uniform(3, 40, n), rng.uniform(-6, 6, n), rng.uniform(-3, 5, n)]
    )
    pos[0] = start
    stars = np.full(len(course.stars), collected, bool)
    return FrameInput(pos, np.zeros(n, np.int8), 0, course.start_heading_deg, stars)


def _timed(fn: Callable[[], None], warm: int, reps: int) -> tuple[float, float]:
    """Median wall time and mean CPU time (all threads, llvmpipe's included) of ``fn``."""
    for _ in range(warm):
        fn()
    walls = []
    cpu0 = time.process_time()
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t0)
    return float(np.median(walls)), (time.process_time() - cpu0) / reps


def measure(size: tuple[int, int], n_agents: int, profile: bool = False) -> dict[str, Any]:
    course = load_course("course1")
    settings = RenderSettings(width=size[0], height=size[1])
    frame = swarm_frame(course, n_agents)
    big = size[0] * size[1] > 1_000_000
    warm, reps = (1, 5) if big else (5, 60)
    out: dict[str, Any] = {}
    with FpvRenderer(course, settings) as r, r.activate():
        fovs = (settings.default_fov(),) * 2
        eyes = settings.default_eyes()
        # a target like a swapchain image: colour + depth, never read back
        target = r.ctx.framebuffer(
            color_attachments=[r.ctx.renderbuffer(settings.size, 4)],
            depth_attachment=r.ctx.depth_renderbuffer(settings.size),
        )

        def draw(f: FrameInput = frame) -> None:
            r.begin_frame(f)
            for eye in (0, 1):
                r.render_eye(target, fovs[eye], eyes[eye])
            r.ctx.finish()

        out["draw_s"], out["draw_cpu"] = _timed(draw, warm, reps)
        out["calls"] = r.stats.draw_calls
        out["read_s"], out["read_cpu"] = _timed(lambda: r.render_stereo(frame), warm, reps)
        if profile:
            no_stars = swarm_frame(course, n_agents, collected=True)
            # with and without the stars, alternately, so the machine's other load falls on both
            pairs = []
            for _ in range(reps):
                t0 = time.perf_counter()
                draw()
                t1 = time.perf_counter()
                draw(no_stars)
                pairs.append((t1 - t0, time.perf_counter() - t1))
            with_s, without_s = np.median(np.asarray(pairs), axis=0)
            out["stars_s"] = float(with_s - without_s)

            def upload() -> None:
                r.begin_frame(frame)
                r.ctx.finish()

            out["upload_s"], _ = _timed(upload, warm, reps)
            parts: list[dict[str, float]] = []
            totals = []
            for _ in range(3 if big else 10):
                r.profile = {}
                t0 = time.perf_counter()
                draw()
                totals.append(time.perf_counter() - t0)
                parts.append(r.profile)
            r.profile = None
            out["parts_s"] = {k: float(np.median([p[k] for p in parts])) for k in parts[0]}
            out["profiled_s"] = float(np.median(totals))
        target.release()
        out["gl"] = r.gl_renderer
    return out


def _budget_lines(size: tuple[int, int], frame_ms: float) -> list[str]:
    w, h = size
    lines = []
    for hz, budget in HEADSET_BUDGETS_MS.items():
        if frame_ms <= budget:
            lines.append(
                f"  2 x {w}x{h} at {hz} Hz: {frame_ms:.1f} ms of the {budget:.1f} ms budget "
                f"(meets it, {budget - frame_ms:.1f} ms to spare)"
            )
        else:
            lines.append(
                f"  2 x {w}x{h} at {hz} Hz: {frame_ms:.1f} ms against a {budget:.1f} ms budget: "
                f"MISSES it by {frame_ms - budget:.1f} ms ({frame_ms / budget:.1f}x the budget; "
                f"{1000 / frame_ms:.1f} frames a second)"
            )
    return lines


def _where_lines(size: tuple[int, int], m: dict[str, Any]) -> list[str]:
    w, h = size
    parts = {k: v * 1e3 for k, v in m["parts_s"].items()}  # both eyes
    upload = m["upload_s"] * 1e3
    total = m["profiled_s"] * 1e3
    rest = max(0.0, total - upload - sum(parts.values()))
    order = sorted(parts.items(), key=lambda kv: -kv[1])
    text = ", ".join(f"{k} {v:.1f} ms ({100 * v / total:.0f} %)" for k, v in order)
    return [
        f"  where the time goes at 2 x {w}x{h} (15 agents, both eyes; {m['calls']} draw calls, "
        f"{DRAW_CALLS_PER_EYE} an eye; each group of calls finished on its own, so this frame "
        f"took {total:.1f} ms instead of {m['draw_s'] * 1e3:.1f}): {text}; upload of the "
        f"snapshot {upload:.2f} ms ({100 * upload / total:.1f} %); clears and state changes "
        f"{rest:.1f} ms ({100 * rest / total:.0f} %)",
        f"  the stars (316, one instanced call an eye): {m['stars_s'] * 1e3:+.1f} ms a frame "
        f"against the same frame with every star collected (alternate frames, medians)",
    ]


def main() -> list[Figure]:
    results = {}
    for size, n in CASES:
        m = measure(size, n, profile=n == 15)
        results[size, n] = m
        w, h = size
        print(
            f"stereo 2 x {w}x{h}, {n:3d} agents, 316 stars: "
            f"draw {m['draw_s'] * 1e3:6.1f} ms ({1 / m['draw_s']:5.1f} Hz, "
            f"cpu {m['draw_cpu'] * 1e3:6.1f} ms), "
            f"draw + readback {m['read_s'] * 1e3:6.1f} ms ({1 / m['read_s']:5.1f} Hz, "
            f"cpu {m['read_cpu'] * 1e3:6.1f} ms), {m['calls']} draw calls",
            flush=True,
        )
    print(
        f"OpenGL: {results[CASES[0]]['gl']}; load average {os.getloadavg()[0] if hasattr(os, 'getloadavg') else float('nan'):.2f} "
        f"on {os.cpu_count()} cores (median wall time per frame; cpu = all threads)"
    )
    calls = {m["calls"] for m in results.values()}
    print(f"draw calls per stereo frame: {sorted(calls)} (independent of agents and stars)")
    print("the headset frame (upload, both eyes, glFinish; 15 agents) against the Quest 3S:")
    for size in ((640, 480), (1832, 1920)):
        m = results[size, 15]
        for line in _budget_lines(size, m["draw_s"] * 1e3):
            print(line)
        for line in _where_lines(size, m):
            print(line)
    figures = [Figure("render.distinct_draw_call_counts", float(len(calls)), "", 1.0, "lower")]
    for n in (15, 500):
        m = results[(640, 480), n]
        hz = 1 / m["read_s"]
        print(
            f"bar: >= {BAR_HZ:.0f} Hz stereo at 2 x 640x480 ({n} agents, with readback): "
            f"{hz:.1f} Hz = {hz / BAR_HZ:.2f}x the bar"
        )
        figures.append(Figure(f"render.stereo_640x480_{n}_agents_hz", hz, "Hz", BAR_HZ, "higher"))
    for n in (15, 500):
        m = results[(1832, 1920), n]
        figures.append(Figure(f"render.stereo_1832x1920_{n}_agents_hz", 1 / m["read_s"], "Hz"))
    for size in ((640, 480), (1832, 1920)):
        w, h = size
        m = results[size, 15]
        ms = m["draw_s"] * 1e3
        # reported, not a bar: software OpenGL cannot meet the headset size's budget
        figures.append(Figure(f"render.headset_frame_{w}x{h}_ms", ms, "ms"))
        figures.append(
            Figure(
                f"render.headset_frame_{w}x{h}_over_72hz_budget", ms / HEADSET_BUDGETS_MS[72], "x"
            )
        )
        figures.append(
            Figure(
                f"render.headset_frame_{w}x{h}_over_90hz_budget", ms / HEADSET_BUDGETS_MS[90], "x"
            )
        )
    return figures
