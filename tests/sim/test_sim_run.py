"""Whole runs: the autopilot on the shipped courses, events, the focal rule, the log contract."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from core.errors import LogError
from sim import flocking
from sim.config import SimConfig
from sim.course import Course, load_course
from sim.csvfast import format_line
from sim.events import EVENT_COLUMNS, EVENT_KINDS
from sim.logger import SAMPLE_HEAD, RunLogger, sample_columns
from sim.pilot import AutoPilot
from sim.simulation import Simulation
from sim.swarm import CONNECTED, Swarm
from study.running.runs import Run


def _fly(course: Course, seed: int = 1, logger: RunLogger | None = None, **pilot) -> Simulation:
    sim = Run(Simulation(course, SimConfig(), seed=seed), logger)
    ap = AutoPilot(course, seed=seed, **pilot)
    while not sim.done:
        sim.step(ap.command(sim.state))
    return sim


@pytest.mark.slow
@pytest.mark.parametrize("cid", ["practice", "course1", "course2"])
def test_autopilot_finishes_every_course(cid: str) -> None:
    course = load_course(cid)
    sim = _fly(course)
    s = sim.close()
    assert s.outcome == "finished"
    assert s.survivors >= 12 and s.connected >= 12
    assert s.gates_passed == len(course.gates)
    per_gate = [
        int(sim.progress.collected[course.star_gate == g].sum()) for g in range(len(course.gates))
    ]
    assert all(n > 0 for n in per_gate), per_gate


@pytest.mark.slow
def test_autopilot_with_noise_and_lag_still_finishes() -> None:
    course = load_course("course2")
    s = _fly(course, seed=5, noise=0.08, lag_s=0.4).close()
    assert s.outcome == "finished" and s.survivors >= 12 and s.gates_passed == 7


def test_pilot_derives_the_corner_from_the_gate_axes() -> None:
    course = load_course("course1")
    ap = AutoPilot(course)
    g5, g6 = course.gates[4], course.gates[5]
    corner = ap.path[np.flatnonzero(ap.path_gate == -1)[1]]  # [0] is the start
    assert corner[0] == pytest.approx(g6.center[0])
    assert corner[1] == pytest.approx(g5.center[1])
    # Spacing shrinks towards the tightest opening and opens again after it.
    s4 = ap._gate_s[3]
    assert ap.wanted_rho(s4) < ap.wanted_rho(s4 - 20) and ap.wanted_rho(s4) < ap.wanted_rho(s4 + 8)


def test_focal_rule_needs_half_a_metre_for_half_a_second() -> None:
    pos = np.array([[0.0, 0.0, 5.0], [-0.6, 1.0, 5.0], [-0.4, -1.0, 5.0]])
    status = np.zeros(3, dtype=np.int8)
    ticks = np.zeros(3, dtype=np.int64)
    focal = 0
    for k in range(1, 50):
        focal, ticks = flocking.focal_rule(pos, status, 1.0, 0.0, focal, ticks, 0.5, 50)
        assert focal == 0 and ticks.tolist() == [0, k, 0]  # agent 2 is only 0.4 m behind
    focal, ticks = flocking.focal_rule(pos, status, 1.0, 0.0, focal, ticks, 0.5, 50)
    assert focal == 1 and ticks.tolist() == [0, 0, 0]
    # Falling back within the margin restarts the count.
    pos2 = pos.copy()
    pos2[0, 0] = -1.2  # agent 0 is now 0.6 m behind agent 1, but only for a moment
    f, t = flocking.focal_rule(pos2, status, 1.0, 0.0, 1, np.zeros(3, np.int64), 0.5, 50)
    assert f == 1 and t[0] == 1
    f, t = flocking.focal_rule(pos, status, 1.0, 0.0, 1, t, 0.5, 50)
    assert f == 1 and t[0] == 0
    # A crashed or disconnected focal agent hands over at once to the rearmost connected one.
    for gone in (1, 2):
        st = status.copy()
        st[1] = gone
        f, _ = flocking.focal_rule(pos, st, 1.0, 0.0, 1, np.zeros(3, np.int64), 0.5, 50)
        assert f == 2
    # "Behind" is along the view direction: facing -x, agent 0 is the rearmost.
    f, _ = flocking.focal_rule(pos, status, -1.0, 0.0, -1, np.zeros(3, np.int64), 0.5, 50)
    assert f == 0


def test_focal_transfer_in_a_flying_swarm_waits_the_hold_time(open_space: Course) -> None:
    swarm = Swarm(open_space, SimConfig(n_agents=2))
    st = swarm.initial_state(0)
    pos = np.array([[0.0, 0.0, 50.0], [-3.0, 0.2, 50.0]])  # agent 1 is 3 m behind at rho* = 3
    st = replace(st, pos=pos, vel=np.zeros((2, 3)), status=np.zeros(2, np.int8), focal=0)
    changes = []
    for _ in range(200):
        st, events = swarm.step(st, np.array([2.0, 0.0, 0.0, 0.0, 3.0]))
        changes += [(round(e.t, 2), e.agent) for e in events if e.event == "focal"]
    assert changes == [(0.5, 1)]
    swarm.close()


def test_events_of_a_run_are_consistent_with_the_course(tmp_path: Path) -> None:
    course = load_course("practice")
    logger = RunLogger(tmp_path / "run", 15, {"course": course.id})
    sim = _fly(course, logger=logger)
    sim.close()
    with open(tmp_path / "run" / "events.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == list(EVENT_COLUMNS)
    assert rows[0]["event"] == "start" and float(rows[0]["t"]) == 0.0
    assert rows[-1]["event"] == "finish"
    assert {r["event"] for r in rows} <= set(EVENT_KINDS)
    gates = [r for r in rows if r["event"] == "gate"]
    assert [int(r["gate"]) for r in gates] == [1, 2, 3, 4]
    for r in gates:
        g = course.gates[int(r["gate"]) - 1]
        p = np.array([float(r["x"]), float(r["y"]), float(r["z"])])
        assert abs(g.signed_distance(p)) < 1e-3  # interpolated onto the gate plane
        lat, vert = g.in_plane_offset(p)
        assert abs(lat) < g.width / 2 and abs(vert) < g.height / 2
    stars = [r for r in rows if r["event"] == "star"]
    ids = [int(r["star"]) for r in stars]
    assert len(ids) == len(set(ids)) == sim.progress.stars_collected > 0
    # The collecting agent really was inside the star at that tick.
    samples = np.genfromtxt(tmp_path / "run" / "samples.csv", delimiter=",", names=True)
    for r in stars[:10]:
        k = int(round(float(r["t"]) / 0.01))
        a, s = int(r["agent"]), int(r["star"])
        p = np.array([samples[f"x{a}"][k], samples[f"y{a}"][k], samples[f"z{a}"][k]])
        assert np.linalg.norm(p - course.stars[s]) < course.star_radius[s] + 1e-3


def test_sample_log_schema(tmp_path: Path) -> None:
    course = load_course("practice")
    raw = ("imu_theta", "raw_head_yaw")
    logger = RunLogger(tmp_path / "run", 15, {"course": course.id}, raw_columns=raw)
    sim = Run(Simulation(course, SimConfig(), seed=2), logger)
    for k in range(120):
        sim.step(np.array([3.0, 0.0, 0.5, 5.0, 2.5]), raw=[k * 0.1, -k * 0.2])
    sim.close()
    lines = (tmp_path / "run" / "samples.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert header == sample_columns(15, raw)
    assert header[: len(SAMPLE_HEAD)] == list(SAMPLE_HEAD)
    assert header[-2:] == ["raw_imu_theta", "raw_head_yaw"]
    assert len(lines) == 1 + 121  # the start state and one row per tick
    data = np.genfromtxt(tmp_path / "run" / "samples.csv", delimiter=",", names=True)
    assert np.allclose(np.diff(data["t"]), 0.01)
    assert np.allclose(data["u_fwd"][1:], 3.0) and np.allclose(data["u_rho"][1:], 2.5)
    assert data["raw_head_yaw"][-1] == pytest.approx(-119 * 0.2)
    for i in range(15):
        assert set(np.unique(data[f"s{i}"])) <= {0, 1, 2}
    meta = json.loads((tmp_path / "run" / "meta.json").read_text())
    assert meta["outcome"] == "interrupted" and meta["samples"] == 121
    assert meta["summary"]["gates_total"] == 4


def test_logs_are_appended_as_the_run_goes_and_never_overwritten(tmp_path: Path) -> None:
    course = load_course("practice")
    logger = RunLogger(tmp_path / "run", 15, {})
    sim = Run(Simulation(course, SimConfig(), seed=2), logger)
    for _ in range(30):
        sim.step(np.zeros(5) + [0, 0, 0, 0, 3])
    # Readable from another process before the run ends: every tick is already written.
    assert len((tmp_path / "run" / "samples.csv").read_text().splitlines()) == 32
    assert json.loads((tmp_path / "run" / "meta.json").read_text())["outcome"] == "running"
    sim.close()
    with pytest.raises(LogError, match="never overwritten"):
        RunLogger(tmp_path / "run", 15, {})


def test_same_seed_gives_the_same_bytes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for out in ("a", "b", "c"):
        seed = "9" if out != "c" else "10"
        code = main(
            ["simulate", "--course", "practice", "--seed", seed, "--out", str(tmp_path / out)]
        )
        assert code == 0
    line = capsys.readouterr().out
    assert "finished" in line and "stars" in line and "crashes" in line
    (a,), (b,), (c,) = ((p for p in (tmp_path / x).iterdir()) for x in "abc")
    for name in ("samples.csv", "events.csv"):
        assert (a / name).read_bytes() == (b / name).read_bytes()
        assert (a / name).read_bytes() != (c / name).read_bytes()
    meta = json.loads((a / "meta.json").read_text())
    assert meta["outcome"] == "finished" and meta["seed"] == 9 and meta["course"] == "practice"
    assert meta["software"]["version"]


def test_fast_csv_formatting_matches_the_printed_precision() -> None:
    rng = np.random.default_rng(0)
    vals = np.concatenate([rng.normal(0, 50, 500), [0.0, -0.0, -0.00004, 0.00005, 12.5, math.nan]])
    dec = rng.integers(0, 6, len(vals))
    text = format_line(vals, dec).rstrip("\n").split(",")
    assert len(text) == len(vals)
    for v, d, s in zip(vals, dec, text, strict=True):
        if math.isnan(v):
            assert s == ""
            continue
        assert float(s) == pytest.approx(np.rint(v * 10.0**d) / 10.0**d, abs=10.0**-d / 2)
        assert not s.startswith("-0") or float(s) != 0  # no negative zero
        assert ("." in s) == (d > 0) and (d == 0 or len(s.split(".")[1]) == d)


def _reference_field(v: float, d: int) -> str:
    """The field format_row writes, by plain Python integer text."""
    if not math.isfinite(v) or abs(v) > 1e12:
        return ""
    q = int(np.rint(v * 10.0**d))
    sign, digits = ("-" if q < 0 else ""), str(abs(q)).rjust(d + 1, "0")
    return sign + (digits if d == 0 else f"{digits[:-d]}.{digits[-d:]}")


def test_fast_csv_formatting_is_the_exact_decimal_text() -> None:
    """Every field byte for byte: zero padding after the point, magnitudes up to 1e12, -0 as 0,
    integers (0 decimals), the empty field for NaN, infinities and larger magnitudes."""
    rng = np.random.default_rng(4)
    for _ in range(200):
        vals = rng.normal(0, 1, 60) * 10.0 ** rng.integers(-6, 13, 60)
        vals[rng.integers(0, 60, 3)] = [math.nan, math.inf, -0.0]
        dec = rng.integers(0, 7, 60)
        want = ",".join(_reference_field(float(v), int(d)) for v, d in zip(vals, dec, strict=True))
        assert format_line(vals, dec) == want + "\n"


def test_connected_swarm_starts_whole_and_in_front_of_the_start() -> None:
    course = load_course("course1")
    swarm = Swarm(course, SimConfig())
    st = swarm.initial_state(3)
    assert (st.status == CONNECTED).all()
    assert np.linalg.norm(st.centroid() - np.asarray(course.start_position)) < 0.5
    d = np.linalg.norm(st.pos[:, None] - st.pos[None], axis=2)
    np.fill_diagonal(d, np.inf)
    assert d.min() > 0.6 * SimConfig().start_spacing
    swarm.close()
