"""The NMPC's answer (``NmpcResult``) and its per-agent workspace (``NmpcData``): what one
solve leaves for the next (the previous plan for the warm start and the fallback, IPOPT's
multipliers, the RTI's barrier history states, the last slot counts)."""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

OK, MAX_ITER, FALLBACK = "OK", "MAX_ITER", "FALLBACK"
_YAW = 8
_TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class PlanEvaluation:
    """A returned plan evaluated: its cost and how far it is from each named constraint."""

    cost: float = math.nan  # paper units, of the returned (x, u)
    psi2_violation: float = 0.0  # max(0, -psi_2) over the returned plan's HOCBF rows (nonlinear, m)
    # worst violation per named constraint (SrbOcp.violations; empty for a fallback)
    violations: dict = field(default_factory=dict)


@dataclass(frozen=True)
class NmpcResult:
    """One NMPC answer. ``x`` (N+1, 12): predicted states, x[0] = the x0 given; ``u`` (N, 12):
    world-frame GRFs on the robot, legs FL, FR, RL, RR, (x, y, z) each; u[0] is for now.

    ``cost``, ``psi2_violation`` and ``violations`` are the plan's ``evaluation``: a
    ``PlanEvaluation``, or a function that works it out on first access and is then replaced by
    its answer (``Nmpc``'s: the numpy evaluation of the plan costs about a quarter of an RTI step,
    and nothing in the closed loop reads it; the safety checks that decide whether a plan is used
    run in ``Nmpc.solve`` itself)."""

    x: np.ndarray
    u: np.ndarray
    status: str  # OK | MAX_ITER (iteration limit reached, iterate accepted) | FALLBACK
    solve_ms: float
    iterations: int  # IPOPT iterations, or HPIPM interior-point iterations of the one QP
    solver: str
    defect: float = math.nan  # max |x_{k+1} - f(x_k, u_k)| of the returned plan, nonlinear model
    message: str = ""
    # range cut and slots: how many were put in the problem, and how many were in range without a slot
    neighbours_used: int = 0
    neighbours_dropped: int = 0
    obstacles_used: int = 0
    obstacles_dropped: int = 0
    accel_released: bool = False  # solved without the acceleration bound (the HOCBF needed more)
    evaluation: PlanEvaluation | Callable[[], PlanEvaluation] = field(default_factory=PlanEvaluation,
                                                                      repr=False, compare=False)

    def _evaluated(self) -> PlanEvaluation:
        e = self.evaluation
        if not isinstance(e, PlanEvaluation):
            e = e()
            object.__setattr__(self, "evaluation", e)  # once: the answer replaces the function
        return e

    @property
    def cost(self) -> float:
        return self._evaluated().cost

    @property
    def psi2_violation(self) -> float:
        return self._evaluated().psi2_violation

    @property
    def violations(self) -> dict:
        return self._evaluated().violations


@dataclass
class RawSolution:
    """What a solver back-end returns: the plan, its status (OK | MAX_ITER | FALLBACK), the
    iterations, the nonlinear defect and a message."""

    x: np.ndarray
    u: np.ndarray
    status: str
    iterations: int
    defect: float
    message: str
    accel_released: bool = False


@dataclass
class NmpcData:
    """One agent's NMPC workspace, one per ``Nmpc``; ``reset`` forgets it."""

    prev: NmpcResult | None = None
    prev_contacts: np.ndarray | None = None
    lam: tuple[np.ndarray, np.ndarray] | None = None  # IPOPT duals (lam_x, lam_g) of the last solve
    prev_hist: np.ndarray | None = None  # sqp_hpipm with HOCBF: the h history states of the last QP
    sel: tuple[int, int, int, int] = (0, 0, 0, 0)  # neighbours used/dropped, obstacles used/dropped
    branch_resolves: int = 0  # sqp_hpipm, min form: steps that took a second SQP iteration
    accel_releases: int = 0  # steps solved without the acceleration bound (Nmpc._release_needed)
    accel_released: bool = False  # the last step was: the next one starts without it too

    def reset(self) -> None:
        """Forget the previous solution (warm start, fallback); the counters stay."""
        self.prev, self.prev_contacts, self.lam, self.prev_hist = None, None, None, None
        self.sel = (0, 0, 0, 0)
        self.accel_released = False

    def shifted(self, ts: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The previous plan shifted by one step, or None. The new last knot is the old one
        moved on for ``ts`` at its own COM velocity (its velocities, attitude and rates kept;
        its input repeated): the plan stays a trajectory its neighbours can read. Repeating
        the knot instead stops the COM dead for the last step, a kink that a neighbour's
        HOCBF row reads as ts-scale relative acceleration (psi_2 ~ the second difference of
        h): it made their QP infeasible and their plans leap (docs/notes/nmpc.md)."""
        if self.prev is None:
            return None
        x, u = self.prev.x, self.prev.u
        last = x[-1:].copy()
        last[0, 0:3] += ts * last[0, 3:6]
        return np.vstack([x[1:], last]), np.vstack([u[1:], u[-1:]])

    def guess(self, problem, x0, x_ref, contacts, *, project: bool) -> tuple[np.ndarray, np.ndarray]:
        """The shifted previous solution (yaw moved by whole turns next to x0's), x_0 = x0; at the
        first call the reference and a hover force plan. ``project``: u onto this step's cone."""
        if self.prev is None:
            x, u = x_ref.copy(), problem.hover_u(contacts)
        else:
            px, pu = self.prev.x, self.prev.u
            x = np.empty_like(px)
            x[:-1], x[-1] = px[1:], px[-1]
            u = np.empty_like(pu)
            u[:-1], u[-1] = pu[1:], pu[-1]
            x[:, _YAW] += _TWO_PI * np.round((x0[_YAW] - x[0, _YAW]) / _TWO_PI)
            if project:
                u = problem.cone.project(u, contacts)
        x[0] = x0
        return x, u


__all__ = ["OK", "MAX_ITER", "FALLBACK", "NmpcResult", "RawSolution", "NmpcData"]
