"""Discrete-time high-order control barrier functions (paper Sec. II, eqs. 7-10; Sec. III, eq. 13).

Written once for floats, numpy arrays and CasADi symbols alike, so the same function is
unit tested numerically and used symbolically in the NMPC.
"""
from __future__ import annotations

import math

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



def _rect_support(n, yaw: float, a: float, b: float) -> float:
    """Support function of a centred rectangle (half sizes a along heading ``yaw``, b across) in
    direction n (2,)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return a * abs(n[0] * c + n[1] * s) + b * abs(-n[0] * s + n[1] * c)


def contact_distance(bearing: float, yaw_i: float, yaw_j: float, half_length: float, half_width: float) -> float:
    """The centre distance along ``bearing`` (rad, world; from robot i to robot j) at which two
    rectangles of half sizes (``half_length`` along each one's heading, ``half_width`` across) first
    touch: the radial function of their Minkowski sum A + (-B), a convex polygon whose edge normals
    are the two rectangles' own, r(u) = min over those normals n with u.n > 0 of
    (h_A(n) + h_B(n)) / (u.n). Nose to tail 2a, side by side 2b. A heading not known (non-finite)
    counts as a disc of the rectangle's circumradius (then only the other's normals bound it)."""
    u = (math.cos(bearing), math.sin(bearing))
    known = [y for y in (yaw_i, yaw_j) if math.isfinite(y)]
    disc = (2 - len(known)) * math.hypot(half_length, half_width)
    if not known:
        return disc
    best = math.inf
    for y in known:
        for k in range(4):  # the rectangle's four edge normals
            ang = y + k * math.pi / 2
            n = (math.cos(ang), math.sin(ang))
            un = u[0] * n[0] + u[1] * n[1]
            if un > 1e-9:
                h = sum(_rect_support(n, yk, half_length, half_width) for yk in known) + disc
                best = min(best, h / un)
    return best


def body_margin(p_i, yaw_i: float, p_j, yaw_j: float, d_th: float, half_length: float, half_width: float,
                clearance: float) -> float:
    """Ours (not in the paper, whose h^{i,j} of eq. 6 is a COM distance): what two robot bodies need
    beyond d_th in their relative pose, max(0, contact_distance + clearance - d_th), the bodies as
    rectangles about their COMs. Two A1s side by side touch at about 0.32 m, nose to tail at
    about 0.6 m (their legs): added to the neighbour's d_th (a per-neighbour margin), it keeps the
    HOCBF's COM threshold a body distance where d_th alone is not one."""
    dx, dy = float(p_j[0]) - float(p_i[0]), float(p_j[1]) - float(p_i[1])
    need = contact_distance(math.atan2(dy, dx), float(yaw_i), float(yaw_j), half_length, half_width) + clearance
    return max(need - d_th, 0.0)
