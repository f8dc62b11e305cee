"""What an agent's controller is to the runtime: a plan step (NMPC thread, every
``ticks_per_step`` ticks) and a command step (WBC thread, every tick)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .state import Measurement


@dataclass
class JointCommand:
    """Unitree LowCmd semantics: torque = tau + kp (q_des - q) + kd (dq_des - dq), wire order."""

    tau: np.ndarray
    q_des: np.ndarray
    dq_des: np.ndarray
    kp: np.ndarray
    kd: np.ndarray


@dataclass
class PlanContext:
    """What the team and the world say at an NMPC step: neighbours' predictions (OSDCP) and
    the perceived obstacles. Plain data (it may cross to the NMPC's child process)."""

    step: int
    neighbours: list = field(default_factory=list)  # [osdcp.NeighbourEstimate]
    obstacles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (L, 3) x, y, radius


@dataclass
class PlanResult:
    x: np.ndarray  # (N+1, 12) predicted SRB states
    u: np.ndarray  # (N, 12) world-frame GRFs, FL, FR, RL, RR
    status: int  # Plan.STATUS_*
    solver: str
    timed: bool = True  # False: no optimiser ran (placeholder), so no solve time is reported
    consensus_gain: float = 1.0  # the factor on the LJ weight w the NMPC used (consensus.goal_fade_m)
    accel_released: bool = False  # the NMPC solved this step without its acceleration bound (nmpc.accel_*)
    message: str = ""  # the solver's word on this plan (a fallback's: why the solve failed)


class Controller(Protocol):
    name: str

    @property
    def mode(self) -> str: ...

    def plan(self, m: Measurement, ctx: PlanContext | None = None) -> PlanResult: ...

    def command(self, m: Measurement) -> JointCommand: ...
