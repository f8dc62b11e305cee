"""The consensus protocol (paper Sec. III, eqs. 15-16): a Lennard-Jones potential on the
predicted xy distances to every neighbour, added to the NMPC's stage cost as ``w U``.

    U(p, p_hat) = sum_j 4 eps ((sigma / rho_j)^12 - (sigma / rho_j)^6),  rho_j = ||p_xy - p_hat_j||

Written once for floats, numpy arrays and CasADi symbols alike (like ``cbf.psi2``), so the
same function is unit tested numerically and used symbolically in the NMPC.

Two additions of ours, both documented where they are used (agent/nmpc/, a1.yaml):

- ``rho_lin`` (``consensus.rho_lin_m``): below this distance the potential is continued
  along its tangent (value and slope continuous, C^1): the repulsive force is clipped to
  ``|U'(rho_lin)|``. The raw LJ repulsion grows as rho^-13 (at the HOCBF's d_th = 0.6 m it
  is 1700 times the LJ's strongest attraction); the HOCBF, not the consensus, keeps robots
  apart, so the consensus needs no more than a bounded push.
- ``convexified_hessian``: the positive part of U's xy Hessian (its two eigenvalues, along
  and across the line to the neighbour, clipped at 0): the Gauss-Newton-like PSD model the
  RTI/HPIPM path needs to stay a convex QP.
"""
from __future__ import annotations

import casadi as ca
import numpy as np


def _is_sym(*a) -> bool:
    return any(isinstance(v, (ca.SX, ca.MX)) for v in a)


def lj_equilibrium(sigma: float) -> float:
    """The distance of zero force, U'(rho) = 0: 2^(1/6) sigma (0.954 m for the paper's sigma)."""
    return 2.0 ** (1.0 / 6.0) * sigma


def lj_max_attraction_distance(sigma: float) -> float:
    """Where the attraction U'(rho) > 0 is strongest (U'' = 0): (26/7)^(1/6) sigma."""
    return (26.0 / 7.0) ** (1.0 / 6.0) * sigma


def lj_potential(rho, eps: float, sigma: float):
    """U(rho) = 4 eps ((sigma/rho)^12 - (sigma/rho)^6) of one pair (eq. 16)."""
    s6 = (sigma / rho) ** 6
    return 4.0 * eps * (s6 * s6 - s6)


def lj_gradient(rho, eps: float, sigma: float):
    """dU/drho = (24 eps / rho) ((sigma/rho)^6 - 2 (sigma/rho)^12): > 0 attracts, < 0 repels."""
    s6 = (sigma / rho) ** 6
    return 24.0 * eps / rho * (s6 - 2.0 * s6 * s6)


def lj_curvature(rho, eps: float, sigma: float):
    """d2U/drho2 = (24 eps / rho^2) (26 (sigma/rho)^12 - 7 (sigma/rho)^6)."""
    s6 = (sigma / rho) ** 6
    return 24.0 * eps / (rho * rho) * (26.0 * s6 * s6 - 7.0 * s6)


def clipped_potential(rho, eps: float, sigma: float, rho_lin: float | None):
    """U(rho) for rho >= rho_lin, its tangent at rho_lin below (the repulsion clipped to
    |U'(rho_lin)|); ``rho_lin`` None: the plain LJ potential."""
    if rho_lin is None:
        return lj_potential(rho, eps, sigma)
    u0, g0 = lj_potential(rho_lin, eps, sigma), lj_gradient(rho_lin, eps, sigma)
    if _is_sym(rho):
        r = ca.fmax(rho, rho_lin)
        return ca.if_else(rho >= rho_lin, lj_potential(r, eps, sigma), u0 + g0 * (rho - rho_lin))
    rho = np.asarray(rho, dtype=float)
    r = np.maximum(rho, rho_lin)  # no overflow in the branch that is not taken
    return np.where(rho >= rho_lin, lj_potential(r, eps, sigma), u0 + g0 * (rho - rho_lin))


def clipped_gradient(rho, eps: float, sigma: float, rho_lin: float | None):
    """dU/drho of ``clipped_potential``."""
    if rho_lin is None:
        return lj_gradient(rho, eps, sigma)
    g0 = lj_gradient(rho_lin, eps, sigma)
    if _is_sym(rho):
        return ca.if_else(rho >= rho_lin, lj_gradient(ca.fmax(rho, rho_lin), eps, sigma), g0)
    rho = np.asarray(rho, dtype=float)
    return np.where(rho >= rho_lin, lj_gradient(np.maximum(rho, rho_lin), eps, sigma), g0)


def clipped_curvature(rho, eps: float, sigma: float, rho_lin: float | None):
    """d2U/drho2 of ``clipped_potential`` (0 on the linear part)."""
    if rho_lin is None:
        return lj_curvature(rho, eps, sigma)
    if _is_sym(rho):
        return ca.if_else(rho >= rho_lin, lj_curvature(ca.fmax(rho, rho_lin), eps, sigma), 0.0)
    rho = np.asarray(rho, dtype=float)
    return np.where(rho >= rho_lin, lj_curvature(np.maximum(rho, rho_lin), eps, sigma), 0.0)


def _pairs(p_xy, points):
    """CasADi: p_xy a 2-vector, points a 2M column -> list of (dx, dy, rho)."""
    m = points.shape[0] // 2
    out = []
    for j in range(m):
        dx, dy = p_xy[0] - points[2 * j], p_xy[1] - points[2 * j + 1]
        out.append((dx, dy, ca.sqrt(dx * dx + dy * dy)))
    return out


def consensus_potential(p_xy, points, eps: float, sigma: float, weights=None, rho_lin: float | None = None):
    """U^i of eq. 16: sum over neighbours j of weights_j U(||p_xy - points_j||).

    numpy: p_xy (..., 2), points (..., M, 2), weights (M,) or None -> (...). CasADi: p_xy a
    2-vector, points a 2M column (x_1, y_1, x_2, ...), weights an M column or None -> scalar.
    ``weights`` (ours, default 1): 0 leaves a neighbour slot out (an unused, parked slot).
    """
    if _is_sym(p_xy, points, weights):
        total = 0
        for j, (_, _, rho) in enumerate(_pairs(p_xy, points)):
            u = clipped_potential(rho, eps, sigma, rho_lin)
            total = total + (u if weights is None else weights[j] * u)
        return total
    p_xy, points = np.asarray(p_xy, dtype=float), np.asarray(points, dtype=float)
    rho = np.linalg.norm(points - p_xy[..., None, :], axis=-1)
    u = clipped_potential(rho, eps, sigma, rho_lin)
    if weights is not None:
        u = u * np.asarray(weights, dtype=float)
    return u.sum(axis=-1)


def consensus_cost(p_xy, points, w: float, eps: float, sigma: float, weights=None,
                   rho_lin: float | None = None) -> float:
    """Eq. 15's consensus term of a plan, w sum_k U^i(p_k, p_hat_k) (U^i eq. 16), numpy: p_xy
    (K, 2) the plan's COM xy, points (K, M, 2) the neighbours' predictions at the same knots."""
    return float(w * consensus_potential(p_xy, points, eps, sigma, weights, rho_lin).sum())


def consensus_gradient(p_xy, points, eps: float, sigma: float, weights=None, rho_lin: float | None = None):
    """d U^i / d p_xy (numpy): p_xy (2,), points (M, 2) -> (2,). The force on the robot is its negative."""
    p_xy, points = np.asarray(p_xy, dtype=float), np.asarray(points, dtype=float).reshape(-1, 2)
    d = p_xy[None] - points
    rho = np.linalg.norm(d, axis=-1)
    g = clipped_gradient(rho, eps, sigma, rho_lin)
    if weights is not None:
        g = g * np.asarray(weights, dtype=float)
    return ((g / rho)[:, None] * d).sum(axis=0)


def convexified_hessian(p_xy, points, eps: float, sigma: float, weights=None, rho_lin: float | None = None):
    """The PSD part of U^i's 2x2 xy Hessian (numpy (2, 2) or CasADi SX 2x2).

    For one neighbour, with n the unit vector from it to the robot, the exact Hessian is
    U''(rho) n n' + (U'(rho) / rho) (I - n n'): eigenvalue U'' along n, U'/rho across it.
    Each is clipped at 0 (U'' < 0 beyond (26/7)^(1/6) sigma, U' < 0 inside the equilibrium),
    so the RTI's QP stays convex and exact wherever U is locally convex.
    """
    if _is_sym(p_xy, points, weights):
        H = ca.SX.zeros(2, 2)
        for j, (dx, dy, rho) in enumerate(_pairs(p_xy, points)):
            a = ca.fmax(clipped_curvature(rho, eps, sigma, rho_lin), 0.0)
            b = ca.fmax(clipped_gradient(rho, eps, sigma, rho_lin) / rho, 0.0)
            nx, ny = dx / rho, dy / rho
            nn = ca.vertcat(ca.horzcat(nx * nx, nx * ny), ca.horzcat(nx * ny, ny * ny))
            Hj = a * nn + b * (ca.SX.eye(2) - nn)
            H = H + (Hj if weights is None else weights[j] * Hj)
        return H
    p_xy, points = np.asarray(p_xy, dtype=float), np.asarray(points, dtype=float).reshape(-1, 2)
    H = np.zeros((2, 2))
    w = np.ones(len(points)) if weights is None else np.asarray(weights, dtype=float)
    for j, q in enumerate(points):
        d = p_xy - q
        rho = float(np.linalg.norm(d))
        n = d / rho
        a = max(float(clipped_curvature(rho, eps, sigma, rho_lin)), 0.0)
        b = max(float(clipped_gradient(rho, eps, sigma, rho_lin)) / rho, 0.0)
        H += w[j] * (a * np.outer(n, n) + b * (np.eye(2) - np.outer(n, n)))
    return H


def equilibrium_stiffness(eps: float, sigma: float) -> float:
    """U''(2^(1/6) sigma) = 36 2^(2/3) eps / sigma^2: the LJ's radial stiffness at its equilibrium."""
    return 36.0 * 2.0 ** (2.0 / 3.0) * eps / sigma ** 2


__all__ = [
    "lj_equilibrium", "lj_max_attraction_distance", "lj_potential", "lj_gradient", "lj_curvature",
    "clipped_potential", "clipped_gradient", "clipped_curvature", "consensus_potential", "consensus_cost", "consensus_gradient",
    "convexified_hessian", "equilibrium_stiffness",
]
