"""The right-hand rule: how an agent's reference gets round a neighbour or an obstacle that the
CBFs alone would leave it pressed against (ours; the paper gives no deadlock rule).

A CBF only stops an agent from coming nearer; it never says which way round. Two agents whose
references cross symmetrically (the paper's ``intersect``) or meet head-on come to a stand
0.6 m apart with their references still pulling them into each other, and the NMPCs push
sideways against each other until a robot loses its footing (docs/notes/reference.md,
"Deadlock"). The standard cure (Wang, Ames and Egerstedt 2017; Grover et al. 2020)
is a tie-breaking perturbation tangential to the line of sight. Here it bends the reference:

* a neighbour j nearer than ``range_m`` that the reference drives into (closing speed of the
  reference's velocity against j's predicted one) adds a velocity to the agent's RIGHT of the
  line of sight: every agent turns the same way round the others, so two agents circle each
  other like a roundabout and one passes in front of the other;
* an obstacle does the same, but to the side the reference already passes it on (the shorter
  way round; its right when dead ahead); so does a neighbour that stands (its predicted speed
  below ``still_mps``, when given): a robot standing at its goal does not circle, so the
  roundabout's shared sense is not needed, and the right-hand side sent a newcomer the long way
  round it, away from its own goal (docs/notes/reference.md, "Arrival in a crowd");
* the weight is ``clip((range - d) / (range - d_th)) * clip(closing / closing_mps)``, so an
  agent walking beside another (no closing) is not bent, and the bend is full at d_th;
* ``closing`` is the pair's approach (``closing="relative"``: the reference's velocity against
  j's predicted one), or the agent's OWN reference's speed toward j (``"own"``): with the
  relative speed a robot standing at its goal is bent by a neighbour coming up behind it, and
  the pair's roundabout can swap their lanes so that they meet again crossed at the goal line
  (docs/notes/reference.md, "Arrival in a crowd"); with its own, only the robot whose reference
  drives into j turns; ``"own_after_plan"`` (``closing_for``) is the relative rule while the
  agent's plan runs and its own once the plan has ended;
* the velocities integrate into an offset of the reference (``ReferenceOffset``), which
  returns once clear: the agent comes back to its own line (or plan) after passing.

Pure functions and one small state; the plan step applies them (``locomotion.py``).
"""
from __future__ import annotations

import math

import numpy as np


def _clip01(x: float) -> float:
    return 0.0 if x <= 0.0 else (1.0 if x >= 1.0 else x)


def _side_passed(v_ref: np.ndarray, right: np.ndarray) -> np.ndarray:
    """``right`` or its opposite: the side a reference moving at ``v_ref`` already passes on
    (right when dead ahead)."""
    return right if float(v_ref @ right) >= 0.0 else -right


def right_hand_bias(p: np.ndarray, v_ref: np.ndarray, nb_xy: np.ndarray, nb_v: np.ndarray,
                    obstacles: np.ndarray, d_th: float, speed: float, range_m: float,
                    closing_mps: float, obstacle_range_m: float | None = None,
                    closing: str = "relative", still_mps: float | None = None) -> np.ndarray:
    """(2,) tangential reference velocity for an agent at ``p`` whose reference moves at
    ``v_ref``; neighbours at ``nb_xy`` (K, 2) moving at ``nb_v`` (K, 2); obstacles (L, 3)
    x, y, radius, bent round from ``obstacle_range_m`` of their surface (None: not at all).
    ``closing``: "own" (the reference's speed toward a neighbour) or "relative" (against the
    neighbour's). A neighbour slower than ``still_mps`` (None: none) is passed on the side the
    reference already passes it, as an obstacle. Its norm is at most ``speed``."""
    if closing not in ("own", "relative"):
        raise ValueError(f"right_hand_bias: closing {closing!r}, expected 'own' or 'relative'")
    relative = closing == "relative"
    p = np.asarray(p, float)
    v_ref = np.asarray(v_ref, float)
    span = max(range_m - d_th, 1e-6)
    bias = np.zeros(2)
    for q, vq in zip(np.asarray(nb_xy, float).reshape(-1, 2), np.asarray(nb_v, float).reshape(-1, 2)):
        d = math.hypot(q[0] - p[0], q[1] - p[1])
        if d >= range_m or d < 1e-9:
            continue
        e = (q - p) / d
        vc = v_ref - vq if relative else v_ref
        w = _clip01((range_m - d) / span) * _clip01(float(vc @ e) / closing_mps)
        right = np.array([e[1], -e[0]])  # the line of sight turned to the right
        if still_mps is not None and math.hypot(vq[0], vq[1]) < still_mps:
            right = _side_passed(v_ref, right)  # a standing neighbour: passed as an obstacle
        bias += speed * w * right
    if obstacle_range_m is not None:
        o_span = max(obstacle_range_m - d_th, 1e-6)
        for ox, oy, r in np.asarray(obstacles, float).reshape(-1, 3):
            c = math.hypot(ox - p[0], oy - p[1])
            d = c - r  # to the surface: compared with d_th as the HOCBF's ||p - o|| >= d_th + r
            if d >= obstacle_range_m or c < 1e-9:
                continue
            e = np.array([ox - p[0], oy - p[1]]) / c
            right = np.array([e[1], -e[0]])
            t = _side_passed(v_ref, right)
            w = _clip01((obstacle_range_m - d) / o_span) * _clip01(float(v_ref @ e) / closing_mps)
            bias += speed * w * t
    n = math.hypot(bias[0], bias[1])
    return bias * (speed / n) if n > speed else bias


def closing_for(closing: str, plan_finished: bool) -> str:
    """The ``closing`` that ``right_hand_bias`` uses this step for the config's
    ``deadlock.closing``: "own_after_plan" is "relative" while the agent's plan (or command)
    runs and "own" once it has ended, so a robot standing at its goal is bent by no neighbour
    (its own reference no longer moves) and a newcomer goes round it."""
    if closing == "own_after_plan":
        return "own" if plan_finished else "relative"
    return closing


class ReferenceOffset:
    """The reference's offset: the bias integrated, returning toward zero at up to
    ``return_mps`` (scaled down while a bias still acts), at most ``max_offset_m`` long."""

    def __init__(self, speed: float, return_mps: float, max_offset_m: float):
        self.speed, self.return_mps, self.max_offset_m = speed, return_mps, max_offset_m
        self.offset = np.zeros(2)

    def step(self, bias: np.ndarray, dt: float) -> np.ndarray:
        b = np.asarray(bias, float)
        if not np.isfinite(b).all():
            b = np.zeros(2)
        o = self.offset + b * dt
        n = math.hypot(o[0], o[1])
        if n > 0.0:
            back = self.return_mps * dt * (1.0 - min(math.hypot(b[0], b[1]) / max(self.speed, 1e-9), 1.0))
            o *= max(n - back, 0.0) / n
            n = math.hypot(o[0], o[1])
            if n > self.max_offset_m:
                o *= self.max_offset_m / n
        self.offset = o
        return o
