"""Discrete-time high-order control barrier functions (paper Sec. II, eqs. 7-10; Sec. III, eq. 13).

Written once for floats, numpy arrays and CasADi symbols alike, so the same function is
unit tested numerically and used symbolically in the NMPC.
"""
from __future__ import annotations

import casadi as ca
import numpy as np


def psi2(h_k, h_k1, h_k2, alpha1, alpha2):
    """psi_2 of the discrete-time HOCBF of relative degree 2 (paper eq. 8, r = 2, alpha_a(s) = alpha_a s);
    the condition psi_2 >= 0 is eq. 10 (eq. 13 in the NMPC)."""
    psi1_k = h_k1 - h_k + alpha1 * h_k
    psi1_k1 = h_k2 - h_k1 + alpha1 * h_k1
    return psi1_k1 - psi1_k + alpha2 * psi1_k


def distance_barrier(p_xy, points, d_th, radii=None):
    """h = min_l (||p_xy - points_l|| - d_th - radii_l): the paper's h^{i,j} (neighbours) and
    h^{i,l} (obstacles) of eq. 6 under eq. 17's min reformulation (one h per agent).

    numpy: p_xy (..., 2), points (..., M, 2), radii (M,) or None -> h (...). CasADi: p_xy a
    2-vector, points a 2M column (x_1, y_1, x_2, ...), radii an M column or None -> scalar.
    ``radii`` (ours, default 0) widens the threshold per point, e.g. an obstacle's radius.
    """
    if isinstance(p_xy, (ca.SX, ca.MX)) or isinstance(points, (ca.SX, ca.MX)):
        m = points.shape[0] // 2
        h = None
        for j in range(m):
            d = ca.sqrt((p_xy[0] - points[2 * j]) ** 2 + (p_xy[1] - points[2 * j + 1]) ** 2) - d_th
            if radii is not None:
                d = d - radii[j]
            h = d if h is None else ca.fmin(h, d)
        return h
    p_xy, points = np.asarray(p_xy, dtype=float), np.asarray(points, dtype=float)
    d = np.linalg.norm(points - p_xy[..., None, :], axis=-1) - d_th
    if radii is not None:
        d = d - np.asarray(radii, dtype=float)
    return d.min(axis=-1)
