"""Time-parameterisation of a planar path into a sampled x_ref(t).

The path is a polyline (its vertices kept, its segments split to at most ``ds``). Yaw
follows the path's heading: at a vertex the mean of the two segment headings, linear in
arc length in between, unwrapped. The speed profile v(s) is the fastest one with

    v <= speed,    |dv/dt| <= accel_max,    v * |dyaw/ds| <= yaw_rate_max,
    v^2 * |dyaw/ds| <= lat_accel_max,        v = 0 at both ends,

found by a forward and a backward pass over the vertices with v^2 linear in s (constant
acceleration) on each segment. On a straight path this is the trapezoid in arc length; a
sharp corner makes v dip towards 0 there (stop, turn, go). Before moving, the robot turns
in place from its start yaw to the path's first heading at ``yaw_rate_max``. After the
goal the samples hold it (zero velocity, zero yaw rate).
"""
from __future__ import annotations

import math

import numpy as np

from ..common.planfile import Samples  # noqa: F401  (the plan file's contract)


def densify(path, ds: float) -> np.ndarray:
    """The same polyline (vertices kept, repeated points dropped), no segment longer than ds."""
    p = np.asarray(path, float).reshape(-1, 2)
    if len(p) > 1:
        keep = np.concatenate([[True], np.hypot(*np.diff(p, axis=0).T) > 1e-12])
        p = p[keep]
    if len(p) < 2:
        return p
    out = [p[:1]]
    for a, b in zip(p[:-1], p[1:]):
        m = max(1, int(math.ceil(math.hypot(*(b - a)) / ds - 1e-9)))
        out.append(a + np.outer(np.arange(1, m + 1) / m, b - a))
    return np.vstack(out)


def speed_profile(lens: np.ndarray, dyaw: np.ndarray, speed: float, accel_max: float,
                  yaw_rate_max: float, lat_accel_max: float) -> np.ndarray:
    """Vertex speeds (n+1,) for segments of length ``lens`` whose yaw changes by ``dyaw``."""
    n = len(lens)
    kappa = np.abs(dyaw) / lens
    with np.errstate(divide="ignore"):
        seg_lim = np.minimum(speed, np.minimum(yaw_rate_max / kappa, np.sqrt(lat_accel_max / kappa)))
    lim = np.full(n + 1, float(speed))
    lim[:-1] = np.minimum(lim[:-1], seg_lim)
    lim[1:] = np.minimum(lim[1:], seg_lim)
    lim[0] = lim[-1] = 0.0
    v = lim.copy()
    for i in range(n):
        v[i + 1] = min(v[i + 1], math.sqrt(v[i] * v[i] + 2.0 * accel_max * lens[i]))
    for i in range(n - 1, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] * v[i + 1] + 2.0 * accel_max * lens[i]))
    return v


def time_parameterise(path, yaw0: float, *, speed: float, accel_max: float, yaw_rate_max: float,
                      lat_accel_max: float, dt: float, ds: float) -> Samples:
    P = densify(path, ds)
    if len(P) < 2:  # start == goal: hold
        return Samples(dt, P[:1].copy(), np.zeros((1, 2)), np.array([float(yaw0)]), np.zeros(1))
    if len(P) == 2:  # one segment cannot both start and end at rest: split it
        P = np.vstack([P[0], 0.5 * (P[0] + P[1]), P[1]])
    d = np.diff(P, axis=0)
    lens = np.hypot(d[:, 0], d[:, 1])
    u = d / lens[:, None]
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    heading += math.tau * round((yaw0 - heading[0]) / math.tau)  # the branch nearest the start yaw
    yaw_v = np.concatenate([[heading[0]], 0.5 * (heading[:-1] + heading[1:]), [heading[-1]]])
    dyaw = np.diff(yaw_v)
    v = speed_profile(lens, dyaw, speed, accel_max, yaw_rate_max, lat_accel_max)
    dts = 2.0 * lens / (v[:-1] + v[1:])
    acc = (v[1:] ** 2 - v[:-1] ** 2) / (2.0 * lens)
    turn = yaw_v[0] - yaw0
    t_turn = abs(turn) / yaw_rate_max
    tv = t_turn + np.concatenate([[0.0], np.cumsum(dts)])
    t_end = float(tv[-1])

    T = int(math.ceil(t_end / dt - 1e-9)) + 1
    t = dt * np.arange(T)
    p_xy = np.empty((T, 2))
    v_xy = np.zeros((T, 2))
    yaw = np.empty(T)
    rate = np.zeros(T)
    # turning in place
    m0 = t < t_turn
    p_xy[m0] = P[0]
    yaw[m0] = yaw0 + math.copysign(1.0, turn) * yaw_rate_max * t[m0]
    rate[m0] = math.copysign(yaw_rate_max, turn)
    # along the path
    m1 = (~m0) & (t < t_end)
    i = np.clip(np.searchsorted(tv, t[m1], side="right") - 1, 0, len(lens) - 1)
    tau = t[m1] - tv[i]
    sig = np.clip(v[i] * tau + 0.5 * acc[i] * tau * tau, 0.0, lens[i])
    vel = np.clip(v[i] + acc[i] * tau, 0.0, None)
    p_xy[m1] = P[i] + sig[:, None] * u[i]
    v_xy[m1] = vel[:, None] * u[i]
    yaw[m1] = yaw_v[i] + sig / lens[i] * dyaw[i]
    rate[m1] = vel * dyaw[i] / lens[i]
    # at the goal, holding
    m2 = t >= t_end
    p_xy[m2] = P[-1]
    yaw[m2] = yaw_v[-1]
    p_xy[-1], yaw[-1] = P[-1], yaw_v[-1]
    v_xy[-1], rate[-1] = 0.0, 0.0
    return Samples(dt, p_xy, v_xy, yaw, rate)
