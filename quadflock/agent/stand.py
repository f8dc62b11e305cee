"""Joint-PD stand controller: the foundation's controller in the WBC's seat.

From the joint angles measured at its first tick it moves every joint to the stand
pose along a smoothstep over ``stand.stand_up_time_s``, then holds it; the PD itself
runs in the shim at every physics step, through LowCmd's q_des / kp / kd, as on an A1.
Its plan is a placeholder, marked as such: the measured SRB state repeated over the
horizon, the weight shared by the four feet.
"""
from __future__ import annotations

import numpy as np

from ..common import msgs
from ..common.config import RobotConfig
from .controller import JointCommand, PlanResult
from .state import Measurement


def smoothstep(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


class StandController:
    name = "stand"

    def __init__(self, robot: RobotConfig, mass: float):
        st = robot.stand
        self.q_stand = np.tile(np.asarray(st.q_leg, float), 4)
        self.T = st.stand_up_time_s
        self.horizon = robot.nmpc.horizon
        self.mass = mass
        self._kp = np.full(12, st.kp)
        self._kd = np.full(12, st.kd)
        self._zeros = np.zeros(12)
        self.q0: np.ndarray | None = None
        self.t0 = 0.0

    @property
    def mode(self) -> str:
        return "stand"

    def plan(self, m: Measurement, ctx=None) -> PlanResult:
        x = np.tile(m.x, (self.horizon + 1, 1))
        u = np.zeros((self.horizon, 12))
        u[:, 2::3] = self.mass * 9.81 / 4.0
        return PlanResult(x, u, int(msgs.cls("Plan").STATUS_PLACEHOLDER), "placeholder", timed=False)

    def command(self, m: Measurement) -> JointCommand:
        if self.q0 is None:
            self.q0, self.t0 = m.q.copy(), m.t
        s = smoothstep((m.t - self.t0) / self.T)
        q_des = self.q0 + s * (self.q_stand - self.q0)
        return JointCommand(self._zeros, q_des, self._zeros, self._kp, self._kd)
