"""Reference trajectories x_ref over the NMPC horizon (paper eq. 14's x^ref).

Two sources, one output: an (N+1, 12) array of SRB states (p, p_dot, Theta, omega).

- ``from_velocity``: a body-frame command (vx, vy, yaw_rate) at the nominal height,
  integrated from the current state (the xy position and yaw of x0), level trunk.
- ``from_table``: a time-parameterised x_ref(t) table (the planner's), sampled at
  t0, t0 + dt, ... by linear interpolation (yaw unwrapped), clamped at the table's ends.
"""
from __future__ import annotations

import numpy as np

from .srb import NX

_YAW = 8


def from_velocity(x0: np.ndarray, cmd, n: int, dt: float, height: float) -> np.ndarray:
    """(n+1, 12) reference for the body-frame command ``cmd = (vx, vy, yaw_rate)``.

    Stage k: yaw_k = yaw_0 + k dt yaw_rate; velocity = Rz(yaw_k) (vx, vy, 0); position
    integrated from x0's (x, y) by forward Euler (the NMPC's own discretisation), z at
    ``height``; roll = pitch = 0; omega = (0, 0, yaw_rate).
    """
    vx, vy, wz = (float(c) for c in cmd)
    x0 = np.asarray(x0, dtype=float)
    k = np.arange(n + 1)
    yaw = x0[_YAW] + k * dt * wz
    c, s = np.cos(yaw), np.sin(yaw)
    vxw, vyw = c * vx - s * vy, s * vx + c * vy
    ref = np.zeros((n + 1, NX))
    ref[:, 0] = x0[0] + np.concatenate([[0.0], np.cumsum(vxw[:-1]) * dt])
    ref[:, 1] = x0[1] + np.concatenate([[0.0], np.cumsum(vyw[:-1]) * dt])
    ref[:, 2] = height
    ref[:, 3], ref[:, 4] = vxw, vyw
    ref[:, _YAW] = yaw
    ref[:, 11] = wz
    return ref


def from_table(times: np.ndarray, states: np.ndarray, t0: float, n: int, dt: float) -> np.ndarray:
    """(n+1, 12) samples of a reference table (times (M,), increasing; states (M, 12))."""
    times = np.asarray(times, dtype=float)
    states = np.array(states, dtype=float).reshape(len(times), NX)
    states[:, _YAW] = np.unwrap(states[:, _YAW])
    t = t0 + dt * np.arange(n + 1)
    return np.stack([np.interp(t, times, states[:, j]) for j in range(NX)], axis=1)
