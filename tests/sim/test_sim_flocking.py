"""The Olfati-Saber building blocks against the paper's formulas, and the swarm's invariants."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from sim import flocking
from sim.config import FlockingParams, SimConfig
from sim.course import Course
from sim.swarm import CONNECTED, CRASHED, DISCONNECTED, Swarm, clip_command


def test_sigma_norm_bump_and_action_function() -> None:
    eps = 0.1
    for z in (0.0, 0.5, 2.0, 7.0):
        assert flocking.sigma_norm(z, eps) == pytest.approx((math.sqrt(1 + eps * z * z) - 1) / eps)
    h = 0.2
    assert flocking.bump(0.1, h) == 1.0
    assert flocking.bump(0.6, h) == pytest.approx(0.5 * (1 + math.cos(math.pi * 0.4 / 0.8)))
    assert flocking.bump(1.0, h) == pytest.approx(0.0)
    assert flocking.bump(1.5, h) == 0.0 and flocking.bump(-0.1, h) == 0.0
    # phi(0) = 0 for any 0 < a <= b (c = |a - b| / sqrt(4ab)); saturates at a and -b.
    for a, b in ((5.0, 5.0), (0.3, 10.0), (1.0, 4.0)):
        assert flocking.phi(0.0, a, b) == pytest.approx(0.0, abs=1e-12)
        assert flocking.phi(1e6, a, b) == pytest.approx(a, rel=1e-6)
        assert flocking.phi(-1e6, a, b) == pytest.approx(-b, rel=1e-6)
    # phi_alpha vanishes beyond the interaction range; phi_beta is a pure repulsion.
    assert flocking.phi_alpha(3.1, 3.0, 1.0, 0.2, 0.3, 10.0) == 0.0
    assert all(flocking.phi_beta(z, 1.0, 0.9) <= 0.0 for z in np.linspace(0, 1.2, 13))


@pytest.mark.parametrize(("rho", "radius"), [(1.0, 3.0), (2.0, 4.0), (3.0, 6.0), (5.0, 10.0)])
def test_interaction_radius_rule(rho: float, radius: float) -> None:
    assert flocking.interaction_radius(rho) == radius


def test_pair_forces_repel_inside_and_attract_outside_the_spacing() -> None:
    g = flocking.gains(FlockingParams())
    empty_i, empty_v = np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    alive = np.ones(2, dtype=bool)
    for d, sign in ((0.5, -1), (2.5, -1), (3.5, +1), (5.5, +1)):
        pos = np.array([[0.0, 0.0, 0.0], [d, 0.0, 0.0]])
        acc = flocking.control(
            pos, np.zeros((2, 3)), alive, np.zeros(3), 3.0, 6.0, g, empty_i, empty_v, empty_v
        )
        assert np.sign(acc[0, 0]) == sign, d
        assert acc[0] == pytest.approx(-acc[1])  # action = reaction
    pos = np.array([[0.0, 0.0, 0.0], [6.5, 0.0, 0.0]])  # beyond R_t: no interaction
    acc = flocking.control(
        pos, np.ones((2, 3)), alive, np.ones(3), 3.0, 6.0, g, empty_i, empty_v, empty_v
    )
    assert np.allclose(acc, 0.0)


def test_beta_agent_pushes_away_from_the_wall_and_damps_normal_velocity() -> None:
    g = flocking.gains(FlockingParams())
    pos = np.array([[0.0, 0.0, 0.0]])
    vel = np.array([[2.0, 1.0, 0.0]])  # towards the wall at x = 0.5 and along it
    acc = flocking.control(
        pos, vel, np.ones(1, bool), vel[0].copy(), 3.0, 6.0, g,
        np.array([0]), np.array([[0.5, 0.0, 0.0]]), np.array([[-1.0, 0.0, 0.0]]),
    )  # fmt: skip
    assert acc[0, 0] < 0  # pushed back
    assert acc[0, 1] == pytest.approx(0.0)  # tangential motion untouched (v = v_ref)


def test_clip_command_limits_and_rejects_bad_vectors() -> None:
    assert clip_command([20, -20, 3, 100, 0.2]).tolist() == [10, -10, 3, 48, 1]
    assert clip_command([0, 0, 0, -100, 9]).tolist() == [0, 0, 0, -48, 5]
    with pytest.raises(ValueError, match="5 components"):
        clip_command([1, 2, 3])
    with pytest.raises(ValueError, match="finite"):
        clip_command([0, float("nan"), 0, 0, 1])


def _settle(course: Course, rho: float, seconds: float, seed: int = 4) -> tuple[Swarm, object]:
    swarm = Swarm(course, SimConfig(start_spacing=rho))
    state = swarm.initial_state(seed)
    u = np.array([0.0, 0.0, 0.0, 0.0, rho])
    for _ in range(int(seconds / swarm.config.dt)):
        state, _ = swarm.step(state, u)
    return swarm, state


@pytest.mark.parametrize("rho", [1.0, 3.0, 5.0])
def test_spacing_settles_near_rho_in_open_space(open_space: Course, rho: float) -> None:
    swarm, state = _settle(open_space, rho, 25.0)
    p = state.pos
    d = np.linalg.norm(p[:, None] - p[None], axis=2)
    np.fill_diagonal(d, np.inf)
    nearest = d.min(axis=1)
    assert (state.status == CONNECTED).all()
    assert nearest.mean() == pytest.approx(rho, rel=0.2)
    assert nearest.min() > 0.6 * rho
    assert np.abs(state.vel).max() < 0.2  # at rest: the lattice has settled
    swarm.close()


def test_determinism_same_seed_same_state_different_seed_differs(open_space: Course) -> None:
    def run(seed: int) -> np.ndarray:
        s = Swarm(open_space, SimConfig())
        st = s.initial_state(seed)
        for k in range(300):
            st, _ = s.step(st, np.array([3.0, 1.0, 0.5, 10.0 * math.sin(k / 30), 2.0]))
        s.close()
        return st.pos

    a, b, c = run(7), run(7), run(8)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


def test_graph_connectivity_follows_the_radius_rule(open_space: Course) -> None:
    cfg = SimConfig(n_agents=4)
    swarm = Swarm(open_space, cfg)
    st = swarm.initial_state(0)
    base = np.array([0.0, 0.0, 50.0])
    # A chain with gaps 2.95, 2.95 and 3.05 m: at rho* = 1 m (R_t = 3 m) the last agent is cut off.
    pos = np.array([base, base + [2.95, 0, 0], base + [5.9, 0, 0], base + [8.95, 0, 0]])
    st = replace(st, pos=pos, vel=np.zeros((4, 3)), status=np.zeros(4, np.int8), focal=0)
    st2, events = swarm.step(st, np.array([0, 0, 0, 0, 1.0]))
    assert st2.status.tolist() == [CONNECTED, CONNECTED, CONNECTED, DISCONNECTED]
    assert [(e.event, e.agent) for e in events] == [("disconnect", 3)]
    # At rho* = 1.6 m, R_t = 3.6 m: all four are one component again.
    st3, events = swarm.step(st2, np.array([0, 0, 0, 0, 1.6]))
    assert (st3.status == CONNECTED).all()
    assert [(e.event, e.agent) for e in events] == [("reconnect", 3)]
    swarm.close()


def test_agents_that_touch_crash_and_leave_the_swarm(open_space: Course) -> None:
    cfg = SimConfig(n_agents=3)
    swarm = Swarm(open_space, cfg)
    st = swarm.initial_state(0)
    base = np.array([0.0, 0.0, 50.0])
    pos = np.array([base, base + [0.25, 0, 0], base + [0, 2.0, 0]])
    st = replace(st, pos=pos, vel=np.zeros((3, 3)), status=np.zeros(3, np.int8), focal=2)
    st2, events = swarm.step(st, np.array([0, 0, 0, 0, 2.0]))
    assert st2.status.tolist() == [CRASHED, CRASHED, CONNECTED]
    assert sorted(e.agent for e in events if e.event == "crash") == [0, 1]
    frozen = st2.pos[:2].copy()
    for _ in range(50):
        st2, events = swarm.step(st2, np.array([5, 0, 0, 0, 2.0]))
        assert not [e for e in events if e.event == "crash"]
    assert np.array_equal(st2.pos[:2], frozen)  # removed agents no longer move
    assert np.all(st2.vel[:2] == 0)
    assert st2.status[2] == CONNECTED and st2.focal == 2
    swarm.close()


def test_flying_into_a_wall_crashes_the_agent(open_space: Course) -> None:
    cfg = SimConfig(n_agents=1)
    swarm = Swarm(open_space, cfg)
    st = swarm.initial_state(0)
    # The gate panel at x = 400 m is 40 x 40 m with a 20 x 20 m opening: aim beside the opening.
    pos = np.array([[390.0, 15.0, 50.0]])
    st = replace(st, pos=pos, vel=np.zeros((1, 3)), status=np.zeros(1, np.int8), focal=0)
    st = replace(st, obstacles=swarm.world.query(pos))
    crash = None
    for _ in range(600):
        st, events = swarm.step(st, np.array([8.0, 0, 0, 0, 1.0]))
        crash = next((e for e in events if e.event == "crash"), crash)
        if crash:
            break
    assert crash is not None and crash.agent == 0
    assert 399.0 < crash.x < 400.0 - 0.15 + 0.05  # at the panel's front face, within the radius
    assert st.status[0] == CRASHED and st.focal == -1
    swarm.close()


def test_obstacle_repulsion_keeps_a_slow_agent_off_the_wall(open_space: Course) -> None:
    swarm = Swarm(open_space, SimConfig(n_agents=1))
    st = swarm.initial_state(0)
    pos = np.array([[395.0, 15.0, 50.0]])
    st = replace(st, pos=pos, vel=np.zeros((1, 3)), status=np.zeros(1, np.int8), focal=0)
    for _ in range(800):  # pushing at 1 m/s into the panel for 8 s
        st, _ = swarm.step(st, np.array([1.0, 0, 0, 0, 1.0]))
    assert st.status[0] == CONNECTED
    assert 397.5 < st.pos[0, 0] < 400.0 - 0.15 - 0.15  # held off the face at x = 399.85 m
    swarm.close()


def test_settings_tables_name_the_unknown_or_nested_key() -> None:
    from core.config import from_table
    from core.errors import ConfigError

    cfg = SimConfig.from_dict({"n_agents": 20, "flocking": {"c1_alpha": 4.0}})
    assert cfg.n_agents == 20 and cfg.flocking.c1_alpha == 4.0
    with pytest.raises(ConfigError, match=r"^n_agnets: unknown setting"):
        SimConfig.from_dict({"n_agnets": 3})
    with pytest.raises(ConfigError, match=r"^flocking\.c1: unknown setting"):
        SimConfig.from_dict({"flocking": {"c1": 1.0}})
    with pytest.raises(ConfigError, match=r"^x\.flocking: must be a table"):
        from_table(SimConfig, {"flocking": 3}, "x")
