"""Stereo FPV frame time on the OpenGL implementation at hand (docs/design.md section 11).

Bar: 2 x 640x480 stereo at 30 Hz or better on software OpenGL (Mesa llvmpipe); draw calls
independent of the number of agents and stars. Measured on course 1 (316 stars) from the start,
looking down the first leg with the swarm spread ahead, at 2 x 640x480 and at the Quest 3S's
per-eye size 2 x 1832x1920, with 15 and 500 agents. Two figures per case: the frame as a headset
pays it (upload, both eyes drawn, glFinish) and as the desktop mirror / CLI pay it (plus reading
both images back into numpy); each the median wall time per frame (robust to other processes on
a shared machine) and the CPU time per frame of all threads (llvmpipe rasterises on its own).
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np

from benchmarks.results import Figure
from sim.course import Course, load_course
from sim.render import FpvRenderer, FrameInput, RenderSettings

BAR_HZ = 30.0
CASES = [((640, 480), 15), ((640, 480), 500), ((1832, 1920), 15), ((1832, 1920), 500)]


def swarm_frame(course: Course, n: int) -> FrameInput:
    """The focal agent at the start, the others spread 3-40 m ahead inside the first leg."""
    rng = np.random.default_rng(0)
    start = np.asarray(course.start_position, dtype=float)
    pos = start + np.column_stack(
        [rng.uniform(3, 40, n), rng.uniform(-6, 6, n), rng.uniform(-3, 5, n)]
    )
    pos[0] = start
    return FrameInput(
        pos, np.zeros(n, np.int8), 0, course.start_heading_deg, np.zeros(len(course.stars), bool)
    )


def _timed(fn, warm: int, reps: int) -> tuple[float, float]:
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


def measure(size: tuple[int, int], n_agents: int) -> dict[str, Any]:
    course = load_course("course1")
    settings = RenderSettings(width=size[0], height=size[1])
    frame = swarm_frame(course, n_agents)
    big = size[0] * size[1] > 1_000_000
    warm, reps = (1, 5) if big else (5, 60)
    with FpvRenderer(course, settings) as r, r.activate():
        fovs = (settings.default_fov(),) * 2
        eyes = settings.default_eyes()
        # a target like a swapchain image: colour + depth, never read back
        target = r.ctx.framebuffer(
            color_attachments=[r.ctx.renderbuffer(settings.size, 4)],
            depth_attachment=r.ctx.depth_renderbuffer(settings.size),
        )

        def draw_only() -> None:
            r.begin_frame(frame)
            for eye in (0, 1):
                r.render_eye(target, fovs[eye], eyes[eye])
            r.ctx.finish()

        draw_s, draw_cpu = _timed(draw_only, warm, reps)
        calls = r.stats.draw_calls
        read_s, read_cpu = _timed(lambda: r.render_stereo(frame), warm, reps)
        target.release()
        gl = r.gl_renderer
    return {
        "draw_s": draw_s,
        "draw_cpu": draw_cpu,
        "read_s": read_s,
        "read_cpu": read_cpu,
        "calls": calls,
        "gl": gl,
    }


def main() -> list[Figure]:
    results = {}
    for size, n in CASES:
        m = measure(size, n)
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
    return figures
