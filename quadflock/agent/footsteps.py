"""Footholds for the swing legs: Raibert's heuristic with a capture-point correction.

For a leg that touches down in ``t_left`` seconds and then stands for ``t_stance``, the
foothold (world xy) is

    p = hip(t_left + t_stance/2)                     hip projected to mid-stance, yaw rate included
      + k (v - v_des)                                Raibert's velocity feedback
      + sqrt(z/g) (v - v_des)                        capture-point correction
      + 0.5 (z/g) (v x omega_z)                      centripetal (yaw-rate) term

where ``hip(dt) = p_base + v dt + Rz(yaw + yaw_rate dt) r_hip``: the leg's nominal foot
point under the hip (``r_hip``, trunk frame xy) carried along by the base velocity and
turned by the yaw rate. ``v dt`` holds Raibert's ``v T_stance/2`` (the foot under the hip at
mid-stance). The result is clipped to ``reach`` around the hip at touch-down, and its z is
the known terrain height there plus the foot radius (the foot frame is the sphere's centre).

Everything is in the world frame, xy; ``v``, ``v_des``: horizontal base (or COM) velocity
and its reference; ``z``: the COM height above the ground. Pure functions on numpy arrays.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

G0 = 9.81

Terrain = Callable[[float, float], float]


def flat(_x: float, _y: float) -> float:
    """The default terrain: z = 0 everywhere."""
    return 0.0


@dataclass(frozen=True)
class FootholdParams:
    """Gains and limits of ``foothold`` (config: ``gait.raibert_k``, ``gait.foot_reach_m``)."""

    k: float = 0.0  # Raibert feedback gain (s)
    reach: float = 0.15  # max horizontal distance of the foothold from the hip at touch-down (m)
    foot_radius: float = 0.02  # foot frame = sphere centre, this high above the ground
    g: float = G0


def rot_z(yaw: float, xy: np.ndarray) -> np.ndarray:
    """Rotate the 2-vector(s) ``xy`` (..., 2) by ``yaw`` about z."""
    c, s = math.cos(yaw), math.sin(yaw)
    xy = np.asarray(xy, dtype=float)
    return np.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], axis=-1)


def projected_hip(base_xy, yaw: float, v_xy, yaw_rate: float, hip_offset_xy, dt: float) -> np.ndarray:
    """Where the hip point ``hip_offset_xy`` (trunk frame) will be after ``dt`` at constant
    base velocity ``v_xy`` (world) and yaw rate."""
    return np.asarray(base_xy, float) + np.asarray(v_xy, float) * dt + rot_z(yaw + yaw_rate * dt, hip_offset_xy)


def raibert_feedback(v_xy, v_des_xy, k: float) -> np.ndarray:
    """Raibert's velocity feedback k (v - v_des)."""
    return k * (np.asarray(v_xy, float) - np.asarray(v_des_xy, float))


def capture_point_correction(v_xy, v_des_xy, z: float, g: float = G0) -> np.ndarray:
    """sqrt(z/g) (v - v_des): the LIP capture-point offset of the velocity error."""
    return math.sqrt(max(z, 0.0) / g) * (np.asarray(v_xy, float) - np.asarray(v_des_xy, float))


def yaw_rate_correction(v_xy, yaw_rate: float, z: float, g: float = G0) -> np.ndarray:
    """0.5 (z/g) (v x omega), omega = (0, 0, yaw_rate): the foot steps outward in a turn, so
    the ground can push the COM toward the centre."""
    v = np.asarray(v_xy, float)
    return 0.5 * (max(z, 0.0) / g) * yaw_rate * np.array([v[1], -v[0]])


def clip_to_reach(p_xy, centre_xy, reach: float) -> np.ndarray:
    """``p_xy`` moved onto the disc of radius ``reach`` around ``centre_xy`` if outside it."""
    p, c = np.asarray(p_xy, float), np.asarray(centre_xy, float)
    d = p - c
    n = math.hypot(d[0], d[1])
    return p if n <= reach else c + d * (reach / n)


def foothold(base_xy, yaw: float, v_xy, v_des_xy, yaw_rate: float, hip_offset_xy, t_left: float, t_stance: float,
             z: float, params: FootholdParams = FootholdParams(), terrain: Terrain = flat) -> np.ndarray:
    """The foothold (3,) of one swing leg, world frame: foot-sphere centre at touch-down.

    ``t_left``: time to touch-down (s, >= 0); ``t_stance``: the stance that follows (s);
    ``z``: COM height above the ground (m). See the module docstring for the terms.
    """
    t_left = max(float(t_left), 0.0)
    hip_td = projected_hip(base_xy, yaw, v_xy, yaw_rate, hip_offset_xy, t_left)
    p = (projected_hip(base_xy, yaw, v_xy, yaw_rate, hip_offset_xy, t_left + 0.5 * t_stance)
         + raibert_feedback(v_xy, v_des_xy, params.k)
         + capture_point_correction(v_xy, v_des_xy, z, params.g)
         + yaw_rate_correction(v_xy, yaw_rate, z, params.g))
    p = clip_to_reach(p, hip_td, params.reach)
    return np.array([p[0], p[1], float(terrain(float(p[0]), float(p[1]))) + params.foot_radius])


def footholds(base_xy, yaw: float, v_xy, v_des_xy, yaw_rate: float, hip_offsets_xy, t_left, t_stance: float,
              z: float, params: FootholdParams = FootholdParams(), terrain: Terrain = flat,
              legs=None) -> np.ndarray:
    """Footholds (4, 3) for every leg (wire order) or, with ``legs`` (4,) bool, for those legs
    only (the other rows are NaN). ``hip_offsets_xy`` (4, 2), ``t_left`` (4,)."""
    out = np.full((4, 3), np.nan)
    for i in range(4):
        if legs is None or legs[i]:
            out[i] = foothold(base_xy, yaw, v_xy, v_des_xy, yaw_rate, hip_offsets_xy[i], t_left[i], t_stance, z,
                              params, terrain)
    return out


def hip_offsets_from_feet(feet_body: np.ndarray) -> np.ndarray:
    """The per-leg hip points (4, 2): the xy of the feet in the trunk frame at the nominal
    stance (e.g. ``a1.foot_positions`` at ``a1.stand_q`` minus the base position)."""
    return np.asarray(feet_body, float)[:, :2].copy()
