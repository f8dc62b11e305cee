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
mid-stance). The result is clipped to ``reach`` around the hip at touch-down, moved off step
edges (``level_foothold``: to the nearest point of a fixed candidate set, within ``reach`` of
that hip, whose neighbourhood of radius ``edge_margin`` holds no step), and its z is the known
terrain height there plus the foot radius (the foot frame is the sphere's centre). Blind
(``perception.terrain: blind``): the terrain is ``GroundLevel``, one height everywhere (the
mean height of the feet on the ground, agent/locomotion.py), and nothing is levelled.

Everything is in the world frame, xy; ``v``, ``v_des``: horizontal base (or COM) velocity
and its reference; ``z``: the COM height above the ground. Pure functions on numpy arrays.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

G0 = 9.81

Terrain = Callable[[float, float], float]


def flat(_x: float, _y: float) -> float:
    """The default terrain: z = 0 everywhere."""
    return 0.0


@dataclass(frozen=True)
class GroundLevel:
    """Blind footholds' terrain: the height ``z`` everywhere (no map). ``kind = "flat"``:
    ``level_foothold`` levels nothing on it."""

    z: float
    kind: str = "flat"

    def __call__(self, _x: float, _y: float) -> float:
        return self.z


@dataclass(frozen=True)
class FootholdParams:
    """Gains and limits of ``foothold`` (config: ``gait.raibert_k``, ``gait.foot_reach_m``)."""

    k: float = 0.0  # Raibert feedback gain (s)
    reach: float = 0.15  # max horizontal distance of the foothold from the hip at touch-down (m)
    foot_radius: float = 0.02  # foot frame = sphere centre, this high above the ground
    g: float = G0
    # step edges (``level_foothold``; ours, the paper has none): a foothold whose disc of radius
    # edge_margin (the 2 cm foot plus 2 cm for the landing error) holds a step higher than
    # edge_step_m moves to the nearest candidate within edge_search_m that holds none (and is
    # within reach of the hip). edge_search_m = 0: off.
    edge_margin: float = 0.04
    edge_search_m: float = 0.08
    edge_step_m: float = 0.005

    @classmethod
    def from_gait(cls, gait, foot_radius: float) -> "FootholdParams":
        """From the robot config's ``gait`` section (``configs/robots/a1.yaml``)."""
        return cls(k=gait.raibert_k, reach=gait.foot_reach_m, foot_radius=foot_radius,
                   edge_margin=gait.foot_edge_margin_m, edge_search_m=gait.foot_edge_search_m,
                   edge_step_m=gait.foot_edge_step_m)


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


EDGE_RING_M = 0.015  # the candidates' spacing: rings this far apart, points about this far apart on each
_CHORDS = tuple((math.cos(a), math.sin(a)) for a in (0.0, 0.25 * math.pi, 0.5 * math.pi, 0.75 * math.pi))


@lru_cache(maxsize=16)
def edge_candidates(search: float, ring: float = EDGE_RING_M) -> tuple[tuple[float, float], ...]:
    """The fixed candidate offsets (dx, dy) of ``level_foothold``, nearest first: rings of radius
    ring, 2 ring, ... <= ``search``, each with max(8, ceil(2 pi r / ring)) points evenly spaced
    from angle 0 (every other ring turned by half a spacing)."""
    out = []
    n_rings = int(math.floor(search / ring + 1e-9))
    for k in range(1, n_rings + 1):
        r = k * ring
        n = max(8, math.ceil(2.0 * math.pi * r / ring))
        a0 = (math.pi / n) if k % 2 == 0 else 0.0
        out.extend((r * math.cos(a0 + 2.0 * math.pi * j / n), r * math.sin(a0 + 2.0 * math.pi * j / n))
                   for j in range(n))
    return tuple(out)


def step_height(terrain: Terrain, x: float, y: float, margin: float, stop: float = math.inf) -> float:
    """The largest step within ``margin`` of (x, y), as seen by four chords of length 2 margin
    through the point (0, 45, 90, 135 deg): max |z(p + m u) + z(p - m u) - 2 z(p)|. It is 0 on
    any plane, whatever its slope (a smooth heightfield gives ~h'' margin^2, under 1 mm here),
    and the step's height where an edge crosses a chord: a straight edge nearer than
    margin cos(22.5 deg) always does. Nine samples: ground whose steps repeat at a period that
    divides ``margin`` (a uniform staircase, a fine checkerboard) can hide between them; the
    scenario terrains (0.4 m blocks, the smooth heightfield) have none. Returns as soon as the
    value exceeds ``stop``."""
    z0 = 2.0 * terrain(x, y)
    worst = 0.0
    for ux, uy in _CHORDS:
        dx, dy = margin * ux, margin * uy
        d = abs(terrain(x + dx, y + dy) + terrain(x - dx, y - dy) - z0)
        if d > worst:
            worst = d
            if worst > stop:
                break
    return worst


def level_foothold(terrain: Terrain, p_xy, centre_xy, reach: float, margin: float, search: float,
                   step_tol: float = 0.005) -> np.ndarray:
    """``p_xy`` moved off step edges: ``p_xy`` itself when no step higher than ``step_tol`` lies
    within ``margin`` of it (``step_height``), else the first of ``edge_candidates(search)``
    around it (nearest first) that is within ``reach`` of ``centre_xy`` (the hip at touch-down)
    and has none; ``p_xy`` when no candidate has none (or search <= 0). Deterministic, pure;
    flat terrain returns at once."""
    p = np.asarray(p_xy, float)
    if search <= 0.0 or terrain is flat or getattr(terrain, "kind", None) == "flat":
        return p
    x, y = float(p[0]), float(p[1])
    if step_height(terrain, x, y, margin, step_tol) <= step_tol:
        return p
    cx, cy = float(centre_xy[0]), float(centre_xy[1])
    r2 = reach * reach * (1.0 + 1e-12)
    for dx, dy in edge_candidates(float(search)):
        qx, qy = x + dx, y + dy
        if (qx - cx) ** 2 + (qy - cy) ** 2 <= r2 and step_height(terrain, qx, qy, margin, step_tol) <= step_tol:
            return np.array([qx, qy])
    return p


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
    p = level_foothold(terrain, p, hip_td, params.reach, params.edge_margin, params.edge_search_m, params.edge_step_m)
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
