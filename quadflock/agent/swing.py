"""Swing-foot trajectories: from lift-off to the foothold, with an apex, landing at rest.

Phase ``s`` in [0, 1] over a swing of ``duration`` seconds:

- xy: a minimum-jerk (quintic) blend ``p0 + m(s) (p1 - p0)``, ``m = 10s^3 - 15s^4 + 6s^5``:
  zero velocity and acceleration at lift-off and touch-down;
- z: two quintic pieces, lift-off -> apex over s in [0, 1/2], apex -> touch-down over
  [1/2, 1], each at rest at its ends; the apex is ``apex_height`` above the higher of the
  two end points.

Position, velocity and acceleration come per second (d/dt = (1/duration) d/ds). The
foothold may move during the swing (it is recomputed each tick); the trajectory is then
re-evaluated with the same ``p0`` and the new ``p1``.

``SwingLegs`` is the only state: it remembers each leg's lift-off point and its last target.

Blind locomotion (``perception.terrain: blind``): a foot still in the air at its scheduled
touch-down keeps descending from its last target (``late_extension``: down at a bounded speed,
at most a bounded depth below it) until it touches (``gait.TouchDown``), and a stubbed foot
(``gait.stubbed``) is retracted: its swing's apex is raised by ``STUB_LIFT_M``
(``SwingLegs.retract``). (A lift-first, land-vertically blind profile was measured and dropped:
walk_rough blind fell at 12.2 s with it, a calf on a block edge next to a vertically landed foot;
it reached without it.)
"""
from __future__ import annotations

import numpy as np


def min_jerk(s: float) -> tuple[float, float, float]:
    """m(s) = 10s^3 - 15s^4 + 6s^5 on s clipped to [0, 1], and its first two derivatives in s."""
    s = min(max(float(s), 0.0), 1.0)
    s2 = s * s
    return (s2 * s * (10.0 - 15.0 * s + 6.0 * s2),
            30.0 * s2 * (1.0 - 2.0 * s + s2),
            60.0 * s * (1.0 - 3.0 * s + 2.0 * s2))


def swing_point(p0, p1, apex_height: float, duration: float, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position, velocity, acceleration) (3,) each, world frame, at phase ``s`` of a swing
    from ``p0`` to ``p1`` lasting ``duration`` seconds. ``s`` is clipped to [0, 1]."""
    p0 = np.asarray(p0, dtype=float).tolist()
    p1 = np.asarray(p1, dtype=float).tolist()
    pos, vel, acc = _swing_floats(p0, p1, apex_height, 1.0 / duration, s)
    return np.array(pos), np.array(vel), np.array(acc)


def _swing_floats(p0: list, p1: list, apex_height: float, inv_t: float, s: float) -> tuple[list, list, list]:
    """``swing_point`` on Python floats (``p0``, ``p1``: 3 floats each; ``inv_t`` = 1 / duration):
    (pos, vel, acc) as lists, the same IEEE operations in the same order as the array form
    p0 + m d, (dm / T) d, (ddm / T / T) d per axis, z from its two pieces (the 1 kHz path)."""
    s = min(max(float(s), 0.0), 1.0)
    m, dm, ddm = min_jerk(s)
    a0, a1, a2 = p0
    b0, b1, b2 = p1
    d0, d1 = b0 - a0, b1 - a1
    kv = dm * inv_t
    ka = ddm * inv_t * inv_t
    apex = max(a2, b2) + apex_height
    if s <= 0.5:
        za, zb, u = a2, apex, 2.0 * s
    else:
        za, zb, u = apex, b2, 2.0 * s - 1.0
    mz, dmz, ddmz = min_jerk(u)
    dz = zb - za
    return ([a0 + m * d0, a1 + m * d1, za + mz * dz],
            [kv * d0, kv * d1, dmz * 2.0 * inv_t * dz],
            [ka * d0, ka * d1, ddmz * 4.0 * inv_t * inv_t * dz])


# ours (blind): a stubbed swing foot's apex is raised this much for the rest of its swing (the
# eval's blocks step by up to 5 cm; the apex is 8 cm above the higher end)
STUB_LIFT_M = 0.06


# ours (blind; paper: none): a late foot descends at up to LATE_SPEED_MPS, reached over LATE_RAMP_S,
# to at most LATE_DEPTH_M below its planned touch-down (the eval's blocks step by up to 5 cm)
LATE_SPEED_MPS = 0.4
LATE_RAMP_S = 0.02
LATE_DEPTH_M = 0.07


def late_extension(tau: float, speed: float = LATE_SPEED_MPS, depth: float = LATE_DEPTH_M,
                   ramp_s: float = LATE_RAMP_S) -> tuple[float, float, float]:
    """(depth, downward speed, downward acceleration) ``tau`` seconds after a missed touch-down:
    accelerating at speed / ramp_s for ramp_s, then at ``speed``, held at rest at ``depth``."""
    tau = max(float(tau), 0.0)
    a = speed / ramp_s if ramp_s > 0.0 else 0.0
    if tau < ramp_s:
        d, v, acc = 0.5 * a * tau * tau, a * tau, a
    else:
        d, v, acc = 0.5 * speed * ramp_s + speed * (tau - ramp_s), speed, 0.0
    if d >= depth:
        return depth, 0.0, 0.0
    return d, v, acc


class SwingLegs:
    """Foot references (4, 3) for the four legs from a contact schedule and footholds.

    ``update`` is called every tick with the schedule's ``in_stance``/``progress`` (from
    ``GaitScheduler.leg_phase``), the measured foot positions and the footholds. A leg that
    has just left stance records its current foot position as the lift-off point; a swing
    leg follows ``swing_point`` from there to its foothold; a stance leg's reference is its
    measured position at rest (the WBC holds stance feet by constraint, not by this).
    """

    def __init__(self, apex_height: float, swing_s: float):
        self.apex = float(apex_height)
        self.swing_s = float(swing_s)
        self.extra = np.zeros(4)  # blind: each leg's apex raise this swing (retract); 0 on map
        self.lift_off = np.zeros((4, 3))
        self.target = np.zeros((4, 3))  # each leg's foothold at its last swing tick
        self._was_stance = np.ones(4, dtype=bool)
        self._was_held = [False] * 4
        self.s0 = [0.0] * 4  # each leg's schedule progress at its lift-off (> 0 after a support hold)
        self.pva = np.zeros((3, 4, 3))  # pos, vel, acc in one buffer (one write a tick)
        self.pos, self.vel, self.acc = self.pva
        self._pva_flat = self.pva.reshape(36)  # a view
        self._inv_t = 1.0 / self.swing_s

    def reset(self) -> None:
        self._was_stance[:] = True

    def update(self, in_stance, progress, feet_now, footholds, held=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(pos, vel, acc) (4, 3): arrays owned by this object (views of ``pva``), overwritten on
        the next call. ``held`` (4,) bool (blind, ``gait.TouchDown.held``): legs the support hold
        keeps on the ground; a leg lifting after one swings in the rest of its swing time (its
        phase runs from the schedule's progress at lift-off to 1)."""
        stance = [bool(x) for x in in_stance] if isinstance(in_stance, list) else \
            np.asarray(in_stance, dtype=bool).tolist()
        hold = [False] * 4 if held is None else np.asarray(held, dtype=bool).tolist()
        if held is not None:
            stance = [a or b for a, b in zip(stance, hold)]
        was = self._was_stance.tolist()
        feet = np.asarray(feet_now, dtype=float).tolist()
        pos, vel, acc = feet, [[0.0, 0.0, 0.0]] * 4, [[0.0, 0.0, 0.0]] * 4  # stance legs: at rest
        if not all(stance):
            holds = np.asarray(footholds, dtype=float)
            hl = holds.tolist()
            prog = progress if isinstance(progress, list) else np.asarray(progress, dtype=float).tolist()
            apex, inv_t = self.apex, self._inv_t
            lift, extra, s0 = self.lift_off.tolist(), self.extra.tolist(), self.s0
            for i in range(4):
                if stance[i]:
                    continue
                if was[i]:
                    self.lift_off[i] = lift[i] = feet[i]
                    self.extra[i] = extra[i] = 0.0
                    s0[i] = min(prog[i], 0.9) if self._was_held[i] else 0.0
                self.target[i] = holds[i]
                if s0[i] > 0.0:  # lifted late (support hold): the rest of the swing in the time left
                    k = 1.0 / (1.0 - s0[i])
                    pos[i], vel[i], acc[i] = _swing_floats(lift[i], hl[i], apex + extra[i], inv_t * k,
                                                           (prog[i] - s0[i]) * k)
                else:
                    pos[i], vel[i], acc[i] = _swing_floats(lift[i], hl[i], apex + extra[i], inv_t, prog[i])
        (p0, p1, p2, p3), (v0, v1, v2, v3), (a0, a1, a2, a3) = pos, vel, acc
        self._pva_flat[:] = [*p0, *p1, *p2, *p3, *v0, *v1, *v2, *v3, *a0, *a1, *a2, *a3]
        self._was_stance[:] = stance
        self._was_held = hold
        return self.pos, self.vel, self.acc

    def retract(self, stub, lift_m: float = STUB_LIFT_M) -> None:
        """Blind: each ``stub`` leg's (4,) bool apex raised by ``lift_m`` for the rest of its
        swing (from the next ``update``; once per swing)."""
        self.extra[np.asarray(stub, dtype=bool)] = lift_m

    def extend_late(self, late, tau) -> None:
        """Blind: each ``late`` leg's (4,) bool reference, in place, ``tau`` (4,) s after its
        scheduled touch-down: its last target, ``late_extension`` lower (call after ``update``)."""
        for i in np.flatnonzero(late):
            d, v, a = late_extension(tau[i])
            self.pos[i] = self.target[i]
            self.pos[i, 2] -= d
            self.vel[i] = (0.0, 0.0, -v)
            self.acc[i] = (0.0, 0.0, -a)
