"""The run loop and the device path (docs/design.md sections 3 and 11).

Bar: in a session the run loop's tick jitter p99 stays under 1 ms at 100 Hz (the console bar adds
"while the GUI updates its live plots"; this benchmark measures the loop alone, headless, with
a logged run and a synthetic body participant, so the GUI's share is what remains of the bar).

Also reported: the cost of one mapping per sample (body, transmitter), the LPBUS decoder's
throughput against the 100 Hz stream it must keep up with, and the free-running speed of the
full synthetic pipeline (participant -> devices -> mapping -> sim -> log).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.results import Figure
from devices.body.mapping import BodyMapping, TransmitterMapping
from devices.common.base import BodySample, TransmitterSample
from devices.imu import lpbus
from devices.twins.simulated import VirtualClock, synthetic_pipeline, synthetic_ranges
from sim.config import SimConfig
from sim.course import load_course
from sim.logger import RunLogger
from sim.pilot import AutoPilot
from sim.simulation import Simulation
from study.running.runloop import RunLoop, RunLoopConfig
from study.running.runs import Run

JITTER_BAR_MS = 1.0


def _loop(
    interface: str, paced: bool, out: Path, seconds: float | None
) -> tuple[RunLoop, float, float]:
    """Run one logged synthetic run; returns the loop, wall seconds and CPU fraction."""
    course = load_course("course1")
    cfg = SimConfig()
    pilot = AutoPilot(course, seed=3)
    clock = time.monotonic if paced else VirtualClock()
    source, mapping = synthetic_pipeline(interface, pilot, seed=3, clock=clock, dt=cfg.dt)
    logger = RunLogger(out, cfg.n_agents, {"bench": True}, raw_columns=RunLoop.raw_columns(mapping))
    sim = Run(Simulation(course, cfg, seed=3), logger)
    loop = RunLoop(sim, source, mapping, RunLoopConfig(paced=paced), clock=clock)
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        loop.run(max_ticks=None if seconds is None else round(seconds / cfg.dt))
    finally:
        sim.close()
    wall = time.perf_counter() - t0
    return loop, wall, (time.process_time() - c0) / wall


def bench_jitter(seconds: float = 10.0) -> list[Figure]:
    with tempfile.TemporaryDirectory() as tmp:
        loop, _, cpu = _loop("body", True, Path(tmp) / "run", seconds)
    lat = loop.stats.lateness_values() * 1e3
    p50, p99, mx = np.percentile(lat, 50), np.percentile(lat, 99), lat.max()
    print(
        f"paced loop, body participant, logged, {len(lat)} ticks at 100 Hz: lateness "
        f"p50 {p50:.3f} ms, p99 {p99:.3f} ms, max {mx:.3f} ms, late (>1 ms) "
        f"{loop.stats.late_ticks}, resyncs {loop.stats.resyncs}; CPU "
        f"{cpu * 100:.0f}% of one core (spin {loop.config.spin_s * 1e3:g} ms)"
    )
    print(f"  jitter p99 / bar ({JITTER_BAR_MS:g} ms): {p99 / JITTER_BAR_MS:.2f} (<= 1 passes)")
    return [
        Figure("runloop.jitter_p99_ms", float(p99), "ms", JITTER_BAR_MS, "lower"),
        Figure("runloop.jitter_max_ms", float(mx), "ms"),
    ]


def bench_mapping(n: int = 20000) -> list[Figure]:
    ranges = synthetic_ranges(0)
    body = BodyMapping(ranges)
    rng = np.random.default_rng(0)
    samples = [
        BodySample(0.0, *rng.uniform(-20, 20, 2), ranges.psi0 + rng.uniform(-40, 40),
                   ranges.h0 + rng.uniform(-0.2, 0.2), ranges.s_min + rng.uniform(0, 0.5))
        for _ in range(1000)
    ]  # fmt: skip
    t0 = time.perf_counter()
    for i in range(n):
        body.map(samples[i % 1000], 0.01)
    t_body = (time.perf_counter() - t0) / n
    tx = TransmitterMapping()
    txs = [TransmitterSample(0.0, tuple(rng.uniform(-1, 1, 8))) for _ in range(1000)]
    t0 = time.perf_counter()
    for i in range(n):
        tx.map(txs[i % 1000], 0.01)
    t_tx = (time.perf_counter() - t0) / n
    print(f"mapping per sample: body {t_body * 1e6:.1f} us, transmitter {t_tx * 1e6:.1f} us "
          f"({t_body / 0.01 * 100:.2f}% of a 10 ms tick)")  # fmt: skip
    return [
        Figure("runloop.mapping_body_us", t_body * 1e6, "us"),
        Figure("runloop.mapping_transmitter_us", t_tx * 1e6, "us"),
    ]


def bench_decoder(n: int = 20000) -> list[Figure]:
    mask = lpbus.BIT_QUATERNION | lpbus.BIT_EULER | lpbus.BIT_ANGULAR_VELOCITY
    layout = lpbus.layout_for(mask)
    values = {"quaternion": (1, 0, 0, 0), "euler": (0, 0, 0), "angular_velocity": (0, 0, 0)}
    frames = b"".join(lpbus.encode_frame(9, layout.encode(i, values)) for i in range(n))
    dec = lpbus.FrameDecoder()
    t0 = time.perf_counter()
    got = 0
    for i in range(0, len(frames), 256):  # 256-byte reads, as a busy serial port gives
        for f in dec.feed(frames[i : i + 256]):
            layout.decode(f.data)
            got += 1
    dt = time.perf_counter() - t0
    rate = got / dt
    print(f"LPBUS decode + payload: {rate:,.0f} frames/s ({rate / 100:,.0f}x the 100 Hz stream)")
    # The decoder must keep up with the sensor's 100 Hz stream: that is its bar.
    return [Figure("runloop.lpbus_decode_frames_per_s", rate, "1/s", 100.0, "higher")]


def bench_pipeline() -> list[Figure]:
    figures = []
    with tempfile.TemporaryDirectory() as tmp:
        for interface in ("transmitter", "body"):
            loop, wall, _ = _loop(interface, False, Path(tmp) / interface, None)
            sim_s = loop.stats.ticks * 0.01
            print(
                f"free-running synthetic {interface} on course1 (logged): {sim_s:.1f} s simulated "
                f"in {wall:.2f} s = {sim_s / wall:.0f}x real time"
            )
            figures.append(Figure(f"runloop.pipeline_{interface}_x", sim_s / wall, "x"))
    return figures


def main() -> list[Figure]:
    return [*bench_mapping(), *bench_decoder(), *bench_pipeline(), *bench_jitter()]


if __name__ == "__main__":
    main()
