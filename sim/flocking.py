"""Olfati-Saber (2006) flocking, Algorithm 3, as pure numpy functions.

Reference: R. Olfati-Saber, "Flocking for multi-agent dynamic systems: algorithms and theory",
IEEE TAC 51(3), 2006. Notation follows the paper:

* sigma-norm ``||z||_s = (sqrt(1 + eps ||z||^2) - 1) / eps`` and its gradient
  ``sigma_eps(z) = z / sqrt(1 + eps ||z||^2)``;
* bump ``rho_h(z)``: 1 on [0, h), a cosine fall-off on [h, 1], 0 beyond;
* action ``phi(z) = ((a + b) sigma_1(z + c) + (a - b)) / 2`` with ``sigma_1(z) = z / sqrt(1 + z^2)``
  and ``c = |a - b| / sqrt(4ab)``;
* ``phi_alpha(z) = rho_h(z / r_alpha) phi(z - d_alpha)`` with ``r_alpha = ||r||_s``,
  ``d_alpha = ||d||_s``; ``phi_beta(z) = rho_h(z / d_beta) (sigma_1(z - d_beta) - 1)``.

The controller of agent i is ``u_i = u_alpha + u_beta + u_gamma``:

* alpha: ``c1a sum phi_alpha(||q_j - q_i||_s) n_ij + c2a sum a_ij (p_j - p_i)`` over neighbours
  within the interaction radius r, with ``n_ij = sigma_eps(q_j - q_i)`` and
  ``a_ij = rho_h(||q_j - q_i||_s / r_alpha)``;
* beta: the same form against beta-agents, the projections of agent i on nearby obstacle
  surfaces, with velocity ``P p_i`` (``P = I - a a^T``, a the unit surface normal);
* gamma: ``-c2g (p_i - p_ref)``; this system tracks a reference velocity only (DESIGN.md
  section 5), so the position term of the paper's gamma-agent is absent.

Pairwise terms are computed on an explicit list of neighbour pairs so that the same code serves
15 agents (all pairs) and 500 agents (pairs from a k-d tree).
"""

from __future__ import annotations

import numpy as np

from sim.config import FlockingParams


def sigma_norm(z2: np.ndarray, eps: float) -> np.ndarray:
    """Sigma-norm from squared Euclidean norms ``z2``."""
    return (np.sqrt(1.0 + eps * z2) - 1.0) / eps


def sigma_norm_scalar(z: float, eps: float) -> float:
    return float((np.sqrt(1.0 + eps * z * z) - 1.0) / eps)


def bump(z: np.ndarray, h: float) -> np.ndarray:
    """Smooth bump rho_h on [0, 1]; 1 below h, 0 above 1."""
    z = np.asarray(z, dtype=float)
    out = np.where(z < h, 1.0, 0.5 * (1.0 + np.cos(np.pi * (z - h) / (1.0 - h))))
    return np.where((z >= 0.0) & (z <= 1.0), out, 0.0)


def sigma_1(z: np.ndarray) -> np.ndarray:
    return z / np.sqrt(1.0 + z * z)


def phi(z: np.ndarray, a: float, b: float) -> np.ndarray:
    c = abs(a - b) / np.sqrt(4.0 * a * b)
    return 0.5 * ((a + b) * sigma_1(z + c) + (a - b))


def phi_alpha(z: np.ndarray, r_alpha: float, d_alpha: float, p: FlockingParams) -> np.ndarray:
    return bump(z / r_alpha, p.h_alpha) * phi(z - d_alpha, p.a, p.b)


def phi_beta(z: np.ndarray, d_beta: float, h: float) -> np.ndarray:
    return bump(z / d_beta, h) * (sigma_1(z - d_beta) - 1.0)


def interaction_radius(rho: float) -> float:
    """R_t = max(2 rho*, rho* + 2 m) (paper section II-A)."""
    return max(2.0 * rho, rho + 2.0)


def alpha_term(
    pos: np.ndarray,
    vel: np.ndarray,
    pi: np.ndarray,
    pj: np.ndarray,
    diff: np.ndarray,
    dist2: np.ndarray,
    spacing: float,
    radius: float,
    p: FlockingParams,
) -> np.ndarray:
    """Gradient + consensus terms summed over the undirected neighbour pairs (pi < pj).

    ``diff = pos[pj] - pos[pi]`` and ``dist2 = |diff|^2`` are passed in because the caller already
    computed them for the interaction graph.
    """
    n = len(pos)
    out = np.zeros((n, 3))
    if len(pi) == 0:
        return out
    eps = p.epsilon
    r_a = sigma_norm_scalar(radius, eps)
    d_a = sigma_norm_scalar(spacing, eps)
    root = np.sqrt(1.0 + eps * dist2)
    zs = (root - 1.0) / eps  # sigma-norm of q_j - q_i
    grad = p.c1_alpha * phi_alpha(zs, r_a, d_a, p) / root  # phi_alpha * n_ij / (q_j - q_i)
    aij = p.c2_alpha * bump(zs / r_a, p.h_alpha)
    dv = vel[pj] - vel[pi]
    f = grad[:, None] * diff + aij[:, None] * dv  # force on i from j; j gets the opposite
    for k in range(3):
        out[:, k] = np.bincount(pi, f[:, k], minlength=n) - np.bincount(pj, f[:, k], minlength=n)
    return out


def beta_term(
    pos: np.ndarray,
    vel: np.ndarray,
    agent: np.ndarray,
    surface: np.ndarray,
    normal: np.ndarray,
    p: FlockingParams,
) -> np.ndarray:
    """Obstacle repulsion from beta-agents.

    ``agent[k]`` is the agent index of beta-agent k, ``surface[k]`` its position (the nearest
    point of one obstacle to that agent) and ``normal[k]`` the outward unit surface normal there.
    """
    n = len(pos)
    out = np.zeros((n, 3))
    if len(agent) == 0:
        return out
    eps = p.epsilon
    d_b = sigma_norm_scalar(p.beta_range, eps)
    q = pos[agent]
    v = vel[agent]
    diff = surface - q
    dist2 = np.einsum("ij,ij->i", diff, diff)
    root = np.sqrt(1.0 + eps * dist2)
    zs = (root - 1.0) / eps
    grad = p.c1_beta * phi_beta(zs, d_b, p.h_beta) / root
    b_ik = p.c2_beta * bump(zs / d_b, p.h_beta)
    # beta-agent velocity: the agent's velocity projected on the obstacle surface, P p_i.
    v_hat = v - np.einsum("ij,ij->i", v, normal)[:, None] * normal
    f = grad[:, None] * diff + b_ik[:, None] * (v_hat - v)
    for k in range(3):
        out[:, k] = np.bincount(agent, f[:, k], minlength=n)
    return out


def gamma_term(vel: np.ndarray, v_ref: np.ndarray, p: FlockingParams) -> np.ndarray:
    """Reference-velocity tracking, ``-c2g (p_i - p_ref)``."""
    return -p.c2_gamma * (vel - v_ref)
