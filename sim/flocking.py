"""Olfati-Saber (2006) flocking, Algorithm 3, compiled with numba.

Reference: R. Olfati-Saber, "Flocking for multi-agent dynamic systems: algorithms and theory",
IEEE TAC 51(3), 2006. Notation follows the paper:

* sigma-norm ``||z||_s = (sqrt(1 + eps ||z||^2) - 1) / eps`` and its gradient
  ``sigma_eps(z) = z / sqrt(1 + eps ||z||^2)``;
* bump ``rho_h(z)``: 1 on [0, h), ``(1 + cos(pi (z - h) / (1 - h))) / 2`` on [h, 1], 0 beyond;
* action ``phi(z) = ((a + b) sigma_1(z + c) + (a - b)) / 2`` with ``sigma_1(z) = z / sqrt(1 + z^2)``
  and ``c = |a - b| / sqrt(4ab)``;
* ``phi_alpha(z) = rho_h(z / r_alpha) phi(z - d_alpha)`` with ``r_alpha = ||r||_s``,
  ``d_alpha = ||d||_s``; ``phi_beta(z) = rho_h(z / d_beta) (sigma_1(z - d_beta) - 1)``.

The control input of agent i is ``u_i = u_alpha + u_beta + u_gamma``:

* alpha: ``c1a sum_j phi_alpha(||q_j - q_i||_s) n_ij + c2a sum_j a_ij (p_j - p_i)`` over the
  neighbours within the interaction radius r, ``n_ij = sigma_eps(q_j - q_i)``,
  ``a_ij = rho_h(||q_j - q_i||_s / r_alpha)``;
* beta: ``c1b sum_k phi_beta(||q_k - q_i||_s) n_ik + c2b sum_k b_ik (p_k - p_i)`` over the
  beta-agents k of agent i: its projections q_k on the obstacle surfaces within range, moving with
  ``p_k = P p_i``, ``P = I - a a^T`` for the unit surface normal a;
* gamma: ``-c2g (p_i - p_ref)``. This system tracks a reference velocity only (docs/design.md section
  5), so the position term of the paper's gamma-agent is absent.

The kernels loop over all agent pairs: for 15 agents that is 105 pairs, for 500 agents 124 750,
both well inside a 10 ms tick once compiled.
"""

from __future__ import annotations

import math

import numpy as np

from core.kinds import AgentStatus
from sim.config import FlockingParams
from sim.jit import jit

_CRASHED = int(AgentStatus.CRASHED)  # a plain int: numba compiles it in as a constant


@jit
def sigma_norm(z: float, eps: float) -> float:
    """Sigma-norm of a vector of Euclidean norm ``z``."""
    return (math.sqrt(1.0 + eps * z * z) - 1.0) / eps


@jit
def bump(z: float, h: float) -> float:
    """Smooth bump rho_h(z)."""
    if z < 0.0 or z > 1.0:
        return 0.0
    if z < h:
        return 1.0
    return 0.5 * (1.0 + math.cos(math.pi * (z - h) / (1.0 - h)))


@jit
def sigma_1(z: float) -> float:
    return z / math.sqrt(1.0 + z * z)


@jit
def phi(z: float, a: float, b: float) -> float:
    c = abs(a - b) / math.sqrt(4.0 * a * b)
    return 0.5 * ((a + b) * sigma_1(z + c) + (a - b))


@jit
def phi_alpha(z: float, r_alpha: float, d_alpha: float, h: float, a: float, b: float) -> float:
    return bump(z / r_alpha, h) * phi(z - d_alpha, a, b)


@jit
def phi_beta(z: float, d_beta: float, h: float) -> float:
    return bump(z / d_beta, h) * (sigma_1(z - d_beta) - 1.0)


@jit
def _offset(pos: np.ndarray, i: int, j: int) -> tuple[float, float, float, float]:
    """q_j - q_i and its squared norm."""
    dx = pos[j, 0] - pos[i, 0]
    dy = pos[j, 1] - pos[i, 1]
    dz = pos[j, 2] - pos[i, 2]
    return dx, dy, dz, dx * dx + dy * dy + dz * dz


def interaction_radius(rho: float) -> float:
    """R_t = max(2 rho*, rho* + 2 m) (paper section II-A)."""
    return max(2.0 * rho, rho + 2.0)


def gains(p: FlockingParams) -> np.ndarray:
    """The flocking parameters packed for the kernels."""
    return np.array(
        [p.epsilon, p.h_alpha, p.h_beta, p.a, p.b, p.c1_alpha, p.c2_alpha, p.c1_beta,
         p.c2_beta, p.c2_gamma, p.beta_range, p.lattice_scale],
        dtype=np.float64,
    )  # fmt: skip


@jit
def control(
    pos: np.ndarray,
    vel: np.ndarray,
    alive: np.ndarray,
    v_ref: np.ndarray,
    spacing: float,
    radius: float,
    g: np.ndarray,
    b_agent: np.ndarray,
    b_surface: np.ndarray,
    b_normal: np.ndarray,
) -> np.ndarray:
    """Control input u_alpha + u_beta + u_gamma of every alive agent (zeros for crashed ones)."""
    eps, h_a, h_b, a, b = g[0], g[1], g[2], g[3], g[4]
    c1a, c2a, c1b, c2b, c2g, d_beta = g[5], g[6], g[7], g[8], g[9], g[10]
    lattice = g[11]
    n = pos.shape[0]
    acc = np.zeros((n, 3))
    # The alpha terms are evaluated in coordinates scaled so that the target spacing is always
    # ``lattice`` metres: the sigma-norm is not scale-invariant, and at 1 m spacing its
    # repulsion would be too weak to hold the lattice against the wide interaction radius.
    sc = lattice / spacing if lattice > 0.0 else 1.0
    r_a = sigma_norm(radius * sc, eps)
    d_a = sigma_norm(spacing * sc, eps)
    r2 = radius * radius
    for i in range(n):
        if not alive[i]:
            continue
        for j in range(i + 1, n):
            if not alive[j]:
                continue
            dx, dy, dz, d2 = _offset(pos, i, j)
            if d2 >= r2:
                continue
            d2 *= sc * sc
            root = math.sqrt(1.0 + eps * d2)
            zs = (root - 1.0) / eps
            grad = c1a * phi_alpha(zs, r_a, d_a, h_a, a, b) / root * sc
            aij = c2a * bump(zs / r_a, h_a)
            fx = grad * dx + aij * (vel[j, 0] - vel[i, 0])
            fy = grad * dy + aij * (vel[j, 1] - vel[i, 1])
            fz = grad * dz + aij * (vel[j, 2] - vel[i, 2])
            acc[i, 0] += fx
            acc[i, 1] += fy
            acc[i, 2] += fz
            acc[j, 0] -= fx
            acc[j, 1] -= fy
            acc[j, 2] -= fz
    d_b = sigma_norm(d_beta, eps)
    for k in range(b_agent.shape[0]):
        i = b_agent[k]
        if not alive[i]:
            continue
        dx = b_surface[k, 0] - pos[i, 0]
        dy = b_surface[k, 1] - pos[i, 1]
        dz = b_surface[k, 2] - pos[i, 2]
        d2 = dx * dx + dy * dy + dz * dz
        root = math.sqrt(1.0 + eps * d2)
        zs = (root - 1.0) / eps
        grad = c1b * phi_beta(zs, d_b, h_b) / root
        bik = c2b * bump(zs / d_b, h_b)
        nx, ny, nz = b_normal[k, 0], b_normal[k, 1], b_normal[k, 2]
        vn = vel[i, 0] * nx + vel[i, 1] * ny + vel[i, 2] * nz
        # p_k - p_i = P p_i - p_i = -(a . p_i) a
        acc[i, 0] += grad * dx - bik * vn * nx
        acc[i, 1] += grad * dy - bik * vn * ny
        acc[i, 2] += grad * dz - bik * vn * nz
    for i in range(n):
        if alive[i]:
            for k in range(3):
                acc[i, k] -= c2g * (vel[i, k] - v_ref[k])
    return acc


@jit
def integrate(
    pos: np.ndarray,
    vel: np.ndarray,
    acc: np.ndarray,
    alive: np.ndarray,
    dt: float,
    max_accel: float,
    max_speed: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Double integrator with acceleration and speed limits (semi-implicit Euler)."""
    n = pos.shape[0]
    new_pos = pos.copy()
    new_vel = np.zeros_like(vel)
    for i in range(n):
        if not alive[i]:
            continue
        ax, ay, az = acc[i, 0], acc[i, 1], acc[i, 2]
        am = math.sqrt(ax * ax + ay * ay + az * az)
        if am > max_accel:
            s = max_accel / am
            ax, ay, az = ax * s, ay * s, az * s
        vx = vel[i, 0] + ax * dt
        vy = vel[i, 1] + ay * dt
        vz = vel[i, 2] + az * dt
        vm = math.sqrt(vx * vx + vy * vy + vz * vz)
        if vm > max_speed:
            s = max_speed / vm
            vx, vy, vz = vx * s, vy * s, vz * s
        new_vel[i, 0], new_vel[i, 1], new_vel[i, 2] = vx, vy, vz
        new_pos[i, 0] += vx * dt
        new_pos[i, 1] += vy * dt
        new_pos[i, 2] += vz * dt
    return new_pos, new_vel


@jit
def graph(
    pos: np.ndarray, alive: np.ndarray, radius: float, touch: float
) -> tuple[np.ndarray, np.ndarray]:
    """Connected components of the interaction graph and agents touching another agent.

    Returns ``labels`` (the smallest agent index of each alive agent's component, -1 for crashed
    agents) and ``touching`` (True for agents closer than ``touch`` to another alive agent).
    """
    n = pos.shape[0]
    parent = np.arange(n)
    touching = np.zeros(n, dtype=np.bool_)
    r2 = radius * radius
    t2 = touch * touch
    for i in range(n):
        if not alive[i]:
            continue
        for j in range(i + 1, n):
            if not alive[j]:
                continue
            d2 = _offset(pos, i, j)[3]
            if d2 < t2:
                touching[i] = True
                touching[j] = True
            if d2 < r2:
                ri = i
                while parent[ri] != ri:
                    ri = parent[ri]
                rj = j
                while parent[rj] != rj:
                    rj = parent[rj]
                if ri != rj:
                    if ri < rj:
                        parent[rj] = ri
                    else:
                        parent[ri] = rj
    labels = np.full(n, -1)
    for i in range(n):
        if alive[i]:
            r = i
            while parent[r] != r:
                r = parent[r]
            labels[i] = r
    return labels, touching


@jit
def closest_on_boxes(
    pos: np.ndarray,
    alive: np.ndarray,
    cand_agent: np.ndarray,
    cand_box: np.ndarray,
    centers: np.ndarray,
    rotations: np.ndarray,
    halves: np.ndarray,
    max_range: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Exact nearest points of candidate (agent, box) pairs on the oriented boxes.

    Returns the pairs within ``max_range`` as (agent, box, surface point, outward normal, signed
    distance; negative inside the box).
    """
    m = cand_agent.shape[0]
    keep = np.zeros(m, dtype=np.bool_)
    surf = np.zeros((m, 3))
    norm = np.zeros((m, 3))
    dist = np.zeros(m)
    for k in range(m):
        i = cand_agent[k]
        if not alive[i]:
            continue
        b = cand_box[k]
        R = rotations[b]
        d = pos[i] - centers[b]
        local = np.empty(3)
        for ax in range(3):
            local[ax] = R[0, ax] * d[0] + R[1, ax] * d[1] + R[2, ax] * d[2]
        inside = True
        clamped = np.empty(3)
        for ax in range(3):
            h = halves[b, ax]
            v = local[ax]
            if v > h:
                clamped[ax] = h
                inside = False
            elif v < -h:
                clamped[ax] = -h
                inside = False
            else:
                clamped[ax] = v
        nl = np.zeros(3)
        if inside:
            # Project to the nearest face; the distance is negative (penetration).
            best, best_ax, sign = 1e300, 0, 1.0
            for ax in range(3):
                gap = halves[b, ax] - abs(local[ax])
                if gap < best:
                    best, best_ax = gap, ax
                    sign = 1.0 if local[ax] >= 0.0 else -1.0
            clamped[best_ax] = sign * halves[b, best_ax]
            nl[best_ax] = sign
            dk = -best
        else:
            dx = local[0] - clamped[0]
            dy = local[1] - clamped[1]
            dz = local[2] - clamped[2]
            dk = math.sqrt(dx * dx + dy * dy + dz * dz)
            nl[0], nl[1], nl[2] = dx / dk, dy / dk, dz / dk
        if dk >= max_range:
            continue
        keep[k] = True
        dist[k] = dk
        for ax in range(3):
            surf[k, ax] = centers[b, ax] + (
                R[ax, 0] * clamped[0] + R[ax, 1] * clamped[1] + R[ax, 2] * clamped[2]
            )
            norm[k, ax] = R[ax, 0] * nl[0] + R[ax, 1] * nl[1] + R[ax, 2] * nl[2]
    idx = np.flatnonzero(keep)
    return cand_agent[idx], cand_box[idx], surf[idx], norm[idx], dist[idx]


@jit
def stars_entered(
    pos: np.ndarray, alive: np.ndarray, stars: np.ndarray, r2: np.ndarray, collected: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Uncollected stars that an alive agent is inside now, with the lowest such agent index."""
    n = pos.shape[0]
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for i in range(n):
        if alive[i]:
            for k in range(3):
                lo[k] = min(lo[k], pos[i, k])
                hi[k] = max(hi[k], pos[i, k])
    m = stars.shape[0]
    hits = np.empty(m, dtype=np.int64)
    agents = np.empty(m, dtype=np.int64)
    count = 0
    for s in range(m):
        if collected[s]:
            continue
        r = math.sqrt(r2[s])
        if (
            stars[s, 0] < lo[0] - r or stars[s, 0] > hi[0] + r
            or stars[s, 1] < lo[1] - r or stars[s, 1] > hi[1] + r
            or stars[s, 2] < lo[2] - r or stars[s, 2] > hi[2] + r
        ):  # fmt: skip
            continue  # outside the swarm's bounding box
        for i in range(n):
            if not alive[i]:
                continue
            dx = pos[i, 0] - stars[s, 0]
            dy = pos[i, 1] - stars[s, 1]
            dz = pos[i, 2] - stars[s, 2]
            if dx * dx + dy * dy + dz * dz < r2[s]:
                hits[count] = s
                agents[count] = i
                count += 1
                break
    return hits[:count], agents[:count]


@jit
def classify(labels: np.ndarray, focal: int) -> np.ndarray:
    """Status per agent from component labels: 0 connected (the largest component), 1
    disconnected, 2 crashed (label -1). A tie between equally large components keeps the one
    that holds the focal agent, else the one with the lowest agent index."""
    n = labels.shape[0]
    counts = np.zeros(n, dtype=np.int64)
    for i in range(n):
        if labels[i] >= 0:
            counts[labels[i]] += 1
    best = 0
    main = -1
    for lab in range(n):
        if counts[lab] > best:
            best = counts[lab]
            main = lab
    if focal >= 0 and labels[focal] >= 0 and counts[labels[focal]] == best:
        main = labels[focal]
    status = np.empty(n, dtype=np.int8)
    for i in range(n):
        if labels[i] < 0:
            status[i] = 2
        elif labels[i] == main:
            status[i] = 0
        else:
            status[i] = 1
    return status


@jit
def rearmost(pos: np.ndarray, status: np.ndarray, fx: float, fy: float) -> int:
    """The connected agent farthest back along the horizontal view direction (fx, fy)."""
    best = 1e300
    idx = -1
    for i in range(pos.shape[0]):
        if status[i] == 0:
            a = pos[i, 0] * fx + pos[i, 1] * fy
            if a < best:
                best = a
                idx = i
    return idx


@jit
def focal_rule(
    pos: np.ndarray,
    status: np.ndarray,
    fx: float,
    fy: float,
    focal: int,
    behind_ticks: np.ndarray,
    margin: float,
    hold_ticks: int,
) -> tuple[int, np.ndarray]:
    """The rear-focal rule (paper section II-A).

    The view moves at once to the rearmost connected agent when the focal agent is gone (crashed
    or disconnected). Otherwise each connected agent counts the consecutive ticks it has spent at
    least ``margin`` behind the focal agent along the view direction; the rearmost of those that
    reach ``hold_ticks`` takes over, and every count restarts.
    """
    n = pos.shape[0]
    ticks = np.zeros(n, dtype=np.int64)
    if focal < 0 or status[focal] != 0:
        return rearmost(pos, status, fx, fy), ticks
    ref = pos[focal, 0] * fx + pos[focal, 1] * fy - margin
    best = 1e300
    new = -1
    for i in range(n):
        if status[i] != 0:
            continue
        a = pos[i, 0] * fx + pos[i, 1] * fy
        if a <= ref:
            ticks[i] = behind_ticks[i] + 1
            if ticks[i] >= hold_ticks and a < best:
                best = a
                new = i
    if new >= 0:
        return new, np.zeros(n, dtype=np.int64)
    return focal, ticks


@jit
def connected_centroid(pos: np.ndarray, status: np.ndarray) -> np.ndarray:
    c = np.zeros(3)
    m = 0
    for i in range(pos.shape[0]):
        if status[i] == 0:
            c += pos[i]
            m += 1
    if m == 0:
        return np.full(3, np.nan)
    return c / m


@jit
def moved_beyond(pos: np.ndarray, anchor: np.ndarray, active: np.ndarray, margin: float) -> bool:
    """True when an active agent is ``margin`` or more away from its anchor position."""
    m2 = margin * margin
    for i in range(pos.shape[0]):
        if active[i]:
            dx = pos[i, 0] - anchor[i, 0]
            dy = pos[i, 1] - anchor[i, 1]
            dz = pos[i, 2] - anchor[i, 2]
            if not dx * dx + dy * dy + dz * dz < m2:
                return True
    return False


@jit
def plane_crossings(
    prev_c: np.ndarray, c: np.ndarray, centres: np.ndarray, normals: np.ndarray, done: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Planes (point, normal) not yet ``done`` whose positive side the segment prev_c -> c
    entered this tick, with the interpolation fraction of the crossing."""
    m = centres.shape[0]
    idx = np.empty(m, dtype=np.int64)
    frac = np.empty(m)
    count = 0
    for i in range(m):
        if done[i]:
            continue
        d0 = 0.0
        d1 = 0.0
        for k in range(3):
            d0 += (prev_c[k] - centres[i, k]) * normals[i, k]
            d1 += (c[k] - centres[i, k]) * normals[i, k]
        if d0 < 0.0 <= d1:
            idx[count] = i
            frac[count] = d0 / (d0 - d1)
            count += 1
    return idx[:count], frac[:count]


@jit
def advance(
    pos: np.ndarray,
    vel: np.ndarray,
    status: np.ndarray,
    v_ref: np.ndarray,
    spacing: float,
    radius: float,
    g: np.ndarray,
    b_agent: np.ndarray,
    b_surface: np.ndarray,
    b_normal: np.ndarray,
    dt: float,
    max_accel: float,
    max_speed: float,
) -> tuple[np.ndarray, np.ndarray]:
    """One tick of the control law and the double integrator for the alive agents."""
    alive = status != _CRASHED
    acc = control(pos, vel, alive, v_ref, spacing, radius, g, b_agent, b_surface, b_normal)
    return integrate(pos, vel, acc, alive, dt, max_accel, max_speed)


@jit
def assess(
    pos: np.ndarray,
    vel: np.ndarray,
    status: np.ndarray,
    b_agent: np.ndarray,
    b_distance: np.ndarray,
    radius: float,
    agent_radius: float,
    focal: int,
    behind_ticks: np.ndarray,
    fx: float,
    fy: float,
    margin: float,
    hold_ticks: int,
) -> tuple[np.ndarray, int, np.ndarray, np.ndarray]:
    """Crashes, the interaction graph, connected/disconnected and the focal agent after a move.

    An agent crashes when a wall is within ``agent_radius`` of it or another alive agent within
    ``2 agent_radius``; crashed agents stop (``vel`` is zeroed in place). Returns the new status,
    the focal agent, the per-agent behind-counters and the indices whose status changed.
    """
    n = pos.shape[0]
    alive = status != _CRASHED
    labels, touching = graph(pos, alive, radius, 2.0 * agent_radius)
    for k in range(b_agent.shape[0]):
        if b_distance[k] < agent_radius:
            touching[b_agent[k]] = True
    any_crash = False
    for i in range(n):
        if touching[i] and alive[i]:
            alive[i] = False
            any_crash = True
            vel[i, 0] = 0.0
            vel[i, 1] = 0.0
            vel[i, 2] = 0.0
    if any_crash:
        labels, touching = graph(pos, alive, radius, 0.0)
    new = classify(labels, focal)
    new_focal, behind = focal_rule(pos, new, fx, fy, focal, behind_ticks, margin, hold_ticks)
    changed = np.flatnonzero(new != status)
    return new, new_focal, behind, changed


@jit
def course_events(
    pos: np.ndarray,
    status: np.ndarray,
    stars: np.ndarray,
    r2: np.ndarray,
    collected: np.ndarray,
    prev_c: np.ndarray,
    c: np.ndarray,
    centres: np.ndarray,
    normals: np.ndarray,
    done: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Stars entered by alive agents and planes crossed by the centroid, in one call per tick."""
    star, agent = stars_entered(pos, status != _CRASHED, stars, r2, collected)
    if math.isnan(prev_c[0]) or math.isnan(c[0]):
        return star, agent, np.empty(0, dtype=np.int64), np.empty(0)
    plane, frac = plane_crossings(prev_c, c, centres, normals, done)
    return star, agent, plane, frac


@jit
def clip_command(u: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Clip a 5-command vector to [lower, upper]; NaN or infinite entries give an empty array."""
    out = np.empty(5)
    for k in range(5):
        v = u[k]
        if not math.isfinite(v):
            return np.empty(0)
        out[k] = min(max(v, lower[k]), upper[k])
    return out
