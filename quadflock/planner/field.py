"""Potential-field bridging of the A* waypoints (paper Sec. IV, after the hybrid A*-APF).

A particle walks in steps of ``step_m`` along the direction of the field

    F(p) = F_att(p) + F_rep(p)
    F_att = unit(c - p)          c: the carrot, ``lookahead_m`` ahead of p's projection on
                                 the waypoint polyline (so: the leg to the next waypoint)
    F_rep = sum_l eta (1/rho_l - 1/rho_0) / rho_l^2 * n_l     for rho_l < rho_0

with ``rho_l = ||p - o_l|| - R_l`` the distance to obstacle l's keep-out circle and n_l its
outward normal (Khatib's repulsion, measured from the keep-out circle). The particle's
heading turns by at most ``curvature_max * step_m`` a step, so the path's curvature is
bounded by construction and A*'s grid corners are gone. Within ``lookahead_m`` of the goal,
once the circular arc from the particle (tangent to its heading) onto the goal is within
the curvature bound and clear, the path ends along that arc: a goal near an obstacle, where
the repulsion would hold the particle off, is still reached exactly.

The field does not by itself guarantee clearance: ``field_path`` checks the result exactly
(segment-to-circle) and returns None with a reason when it fails; ``fillet_path`` is the
fallback, the pruned polyline with circular fillets that are each checked exactly.
"""
from __future__ import annotations

import math

import numpy as np

from .grid import TOL, path_clearance


def _polyline_arclength(w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    seg = np.diff(w, axis=0)
    lens = np.hypot(seg[:, 0], seg[:, 1])
    S = np.concatenate([[0.0], np.cumsum(lens)])
    return seg, lens, S


def _point_at(w: np.ndarray, lens: np.ndarray, S: np.ndarray, s: float) -> np.ndarray:
    k = int(np.clip(np.searchsorted(S, s, side="right") - 1, 0, len(lens) - 1))
    t = 0.0 if lens[k] == 0 else (s - S[k]) / lens[k]
    return w[k] + min(max(t, 0.0), 1.0) * (w[k + 1] - w[k])


def field_path(waypoints: np.ndarray, centres: np.ndarray, radii: np.ndarray, *, step: float,
               lookahead: float, influence: float, gain: float, curvature_max: float,
               max_steps: int | None = None) -> tuple[np.ndarray | None, str]:
    """Integrate the field from the first waypoint to the last; (path, "") or (None, reason).

    ``radii`` are the hard keep-out radii the repulsion is measured from; clearance is
    checked by the caller (``path_clearance``), this only reports non-arrival.
    """
    w = np.asarray(waypoints, float)
    goal = w[-1]
    if len(w) < 2 or np.hypot(*(goal - w[0])) <= step:
        return np.vstack([w[0], goal]), ""
    seg, lens, S = _polyline_arclength(w)
    total = float(S[-1])
    seg_l2 = np.where(lens > 0, lens * lens, 1.0)
    if max_steps is None:
        max_steps = int(3.0 * total / step) + 200
    dpsi_max = curvature_max * step
    has_obs = len(centres) > 0

    def direction(p: np.ndarray, s_proj: float) -> tuple[np.ndarray, float]:
        # projection: the closest point on the legs at or ahead of s_proj, within 2 lookaheads
        ahead = (S[1:] >= s_proj) & (S[:-1] <= s_proj + 2.0 * lookahead)
        if np.any(ahead):
            t_lo = np.clip((s_proj - S[:-1][ahead]) / np.maximum(lens[ahead], 1e-12), 0.0, 1.0)
            t = np.einsum("ij,ij->i", p - w[:-1][ahead], seg[ahead]) / seg_l2[ahead]
            t = np.clip(t, t_lo, 1.0)
            q = w[:-1][ahead] + t[:, None] * seg[ahead]
            k = int(np.argmin(np.hypot(q[:, 0] - p[0], q[:, 1] - p[1])))
            s_proj = max(s_proj, float(S[:-1][ahead][k] + t[k] * lens[ahead][k]))
        carrot = _point_at(w, lens, S, min(s_proj + lookahead, total))
        a = carrot - p
        na = math.hypot(a[0], a[1])
        f = a / na if na > 1e-12 else np.zeros(2)
        if has_obs:
            d_vec = p[None, :] - centres
            d = np.hypot(d_vec[:, 0], d_vec[:, 1])
            rho = d - radii
            near = rho < influence
            if np.any(near):
                r = np.maximum(rho[near], 1e-3)
                mag = gain * (1.0 / r - 1.0 / influence) / (r * r)
                n = d_vec[near] / np.maximum(d[near], 1e-12)[:, None]
                f = f + np.sum(mag[:, None] * n, axis=0)
        return f, s_proj

    p = w[0].copy()
    f, s_proj = direction(p, 0.0)
    psi = math.atan2(f[1], f[0])
    out = [p.copy()]
    for _ in range(max_steps):
        if s_proj + lookahead >= total and math.hypot(goal[0] - p[0], goal[1] - p[1]) <= lookahead:
            arc = _arc_to(p, psi, goal, curvature_max, step)
            if arc is not None and path_clearance(np.vstack([p, arc]), centres, radii) >= -TOL:
                out.extend(arc)
                return np.asarray(out), ""
        f, s_proj = direction(p, s_proj)
        if f[0] == 0.0 and f[1] == 0.0:
            return None, "potential field: zero force (a local minimum)"
        err = math.remainder(math.atan2(f[1], f[0]) - psi, math.tau)
        psi += max(-dpsi_max, min(dpsi_max, err))
        p = p + step * np.array([math.cos(psi), math.sin(psi)])
        out.append(p.copy())
    return None, f"potential field: goal not reached within {max_steps} steps"


def _arc_to(p: np.ndarray, psi: float, goal: np.ndarray, curvature_max: float, step: float) -> np.ndarray | None:
    """Points (after p) of the circular arc that leaves p at heading psi and ends on the goal,
    if its curvature ``2 sin(eps) / d`` is within the bound (None otherwise)."""
    d = math.hypot(goal[0] - p[0], goal[1] - p[1])
    if d < 1e-12:
        return goal[None].copy()
    eps = math.remainder(math.atan2(goal[1] - p[1], goal[0] - p[0]) - psi, math.tau)
    if abs(eps) >= 0.5 * math.pi or 2.0 * math.sin(abs(eps)) > curvature_max * d:
        return None
    if abs(eps) < 1e-9:
        m = max(1, int(math.ceil(d / step)))
        return p + np.outer(np.arange(1, m + 1) / m, goal - p)
    rho = d / (2.0 * math.sin(abs(eps)))
    sgn = 1.0 if eps > 0 else -1.0
    C = p + rho * sgn * np.array([-math.sin(psi), math.cos(psi)])
    a0 = math.atan2(p[1] - C[1], p[0] - C[0])
    m = max(1, int(math.ceil(2.0 * abs(eps) * rho / step)))
    a = a0 + sgn * 2.0 * abs(eps) * np.arange(1, m + 1) / m
    pts = C + rho * np.stack([np.cos(a), np.sin(a)], axis=1)
    pts[-1] = goal
    return pts


def relax(path: np.ndarray, iterations: int, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """A few sweeps of Laplacian smoothing (ends fixed): evens out the field path's curvature
    steps where the carrot moves onto the next leg. Kept only if still clear."""
    if iterations <= 0 or len(path) < 3:
        return path
    q = np.array(path, float)
    for _ in range(iterations):
        q[1:-1] += 0.25 * (q[:-2] + q[2:] - 2.0 * q[1:-1])
    return q if path_clearance(q, centres, radii) >= -TOL else path


# --------------------------------------------------------------------------- fallback
def _arc_clearance(C: np.ndarray, rho: float, a0: float, span: float, centres: np.ndarray,
                   radii: np.ndarray) -> float:
    """Exact clearance of the arc centred at C, radius rho, angles a0 .. a0 + span (span signed)."""
    if len(centres) == 0:
        return math.inf
    v = centres - C
    dist_c = np.hypot(v[:, 0], v[:, 1])
    ang = np.arctan2(v[:, 1], v[:, 0])
    rel = np.mod((ang - a0) * np.sign(span), math.tau)
    on_arc = rel <= abs(span)
    ends = C + rho * np.array([[math.cos(a0), math.sin(a0)], [math.cos(a0 + span), math.sin(a0 + span)]])
    d_end = np.min(np.hypot(centres[:, None, 0] - ends[None, :, 0], centres[:, None, 1] - ends[None, :, 1]), axis=1)
    d = np.where(on_arc, np.abs(dist_c - rho), d_end)
    return float(np.min(d - radii))


def fillet_path(waypoints: np.ndarray, centres: np.ndarray, radii: np.ndarray, *, step: float,
                curvature_max: float) -> np.ndarray:
    """The waypoint polyline with each corner rounded by the largest safe circular fillet.

    Radii are tried from ``2 / curvature_max`` down (x0.7) to 1 cm; a fillet is kept only
    if the exact arc clearance exceeds the sagitta of its ``step``-long chords, so the
    sampled polyline is clear too. A corner with no safe fillet stays sharp (the time
    parameterisation then stops and turns in place there). The polyline itself is clear,
    so the result always is.
    """
    w = np.asarray(waypoints, float)
    n = len(w)
    if n <= 2:
        return w.copy()
    seg, lens, _ = _polyline_arclength(w)
    u = seg / np.maximum(lens, 1e-12)[:, None]
    share = np.full(n - 1, 0.5)
    share[0] = share[-1] = 0.95
    if n == 3:
        share[:] = 0.95
    out = [w[0]]
    for k in range(1, n - 1):
        u1, u2 = u[k - 1], u[k]
        cross = u1[0] * u2[1] - u1[1] * u2[0]
        theta = math.atan2(abs(cross), float(u1 @ u2))  # turn angle, 0 = straight
        if theta < 1e-6:
            out.append(w[k])
            continue
        t_max = min(share[k - 1] * lens[k - 1], share[k] * lens[k])
        tan_half = math.tan(theta / 2.0)
        rho = min(2.0 / curvature_max, t_max / tan_half)
        sgn = 1.0 if cross > 0 else -1.0
        arc = None
        while rho >= 0.01:
            t = rho * tan_half
            T1 = w[k] - t * u1
            nrm = sgn * np.array([-u1[1], u1[0]])
            C = T1 + rho * nrm
            a0 = math.atan2(T1[1] - C[1], T1[0] - C[0])
            span = sgn * theta
            m = max(2, int(math.ceil(rho * theta / step)))
            sagitta = rho * (1.0 - math.cos(theta / (2 * m)))
            if _arc_clearance(C, rho, a0, span, centres, radii) >= sagitta + TOL:
                a = a0 + span * np.linspace(0.0, 1.0, m + 1)
                arc = C + rho * np.stack([np.cos(a), np.sin(a)], axis=1)
                break
            rho *= 0.7
        if arc is None:
            out.append(w[k])
        else:
            out.extend(arc)
    out.append(w[-1])
    path = np.asarray(out)
    keep = np.concatenate([[True], np.hypot(*np.diff(path, axis=0).T) > 1e-12])
    return path[keep]


__all__ = ["field_path", "fillet_path", "relax"]
