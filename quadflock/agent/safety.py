"""The agent's safety checker (as legged_control's): a robot whose trunk has tipped beyond
``safety.stop_max_tilt_rad`` is latched into joint damping for the rest of the run.

Past that tilt an A1 cannot be walked back up by the WBC: its QP is infeasible or fights the
ground (a fallen robot's relaxed QPs took 35 ms median, 287 ms at worst, per 1 ms tick), and on
hardware the flailing legs are the danger. Damping is what the motors do on their own (Unitree
LowCmd with kd only: torque = kd (0 - dq)), the same as the shim's damping mode. The latch
clears only with a new run (legged_control asks for a restart too).

Non-finite measurements are not this checker's: the controllers already turn them into
finite damping torques (``wbc.fallback_torques``); a non-finite tilt does not trip the latch.
"""
from __future__ import annotations

import math

import numpy as np


def trunk_tilt(quat_wxyz: np.ndarray) -> float:
    """Angle (rad) between the trunk's z axis and the world's: acos(R[2, 2]) for the unit
    quaternion (w, x, y, z), R[2, 2] = 1 - 2 (x^2 + y^2); 0 upright, pi upside down. The
    quaternion need not be normalised."""
    w, x, y, z = (float(v) for v in quat_wxyz)
    n2 = w * w + x * x + y * y + z * z
    if not n2 > 0.0 or not math.isfinite(n2):
        return math.nan
    c = 1.0 - 2.0 * (x * x + y * y) / n2
    return math.acos(min(1.0, max(-1.0, c)))


class SafetyChecker:
    """``check(t, quat)``: None while the robot is safe to control; once the trunk tilt exceeds
    ``max_tilt_rad``, the reason (latched; ``stopped_at`` is the sim time it tripped)."""

    def __init__(self, max_tilt_rad: float):
        self.max_tilt_rad = float(max_tilt_rad)
        self.reason: str | None = None
        self.stopped_at: float | None = None

    def check(self, t: float, quat_wxyz: np.ndarray) -> str | None:
        if self.reason is not None:
            return self.reason
        tilt = trunk_tilt(quat_wxyz)
        if tilt > self.max_tilt_rad:
            self.stopped_at = float(t)
            self.reason = f"safety stop at {t:.3f} s: trunk tilt {tilt:.2f} rad > {self.max_tilt_rad} rad, joints damped"
        return self.reason
