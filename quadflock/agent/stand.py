"""Joint-PD stand controller: the foundation's controller in the WBC's seat.

From the joint angles measured at its first tick it moves every joint to the stand
pose along a smoothstep over ``stand.stand_up_time_s``, then holds it; the PD itself
runs in the shim at every physics step, through LowCmd's q_des / kp / kd, as on an A1.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..common.config import RobotConfig


def smoothstep(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


@dataclass
class JointCommand:
    tau: np.ndarray
    q_des: np.ndarray
    dq_des: np.ndarray
    kp: np.ndarray
    kd: np.ndarray


class StandController:
    name = "stand"

    def __init__(self, robot: RobotConfig):
        st = robot.stand
        self.q_stand = np.tile(np.asarray(st.q_leg, float), 4)
        self.T = st.stand_up_time_s
        self._kp = np.full(12, st.kp)
        self._kd = np.full(12, st.kd)
        self._zeros = np.zeros(12)
        self.q0: np.ndarray | None = None
        self.t0 = 0.0

    @property
    def mode(self) -> str:
        return "stand"

    def command(self, t: float, q: np.ndarray) -> JointCommand:
        if self.q0 is None:
            self.q0, self.t0 = q.copy(), t
        s = smoothstep((t - self.t0) / self.T)
        q_des = self.q0 + s * (self.q_stand - self.q0)
        return JointCommand(self._zeros, q_des, self._zeros, self._kp, self._kd)
