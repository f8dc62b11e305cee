"""``Nmpc``: the per-robot NMPC of paper eq. 14 as one object (problem + solver + data), the
interface the planners call. Never a failed answer: a non-finite input, a solver failure or a
non-finite solution gives status ``FALLBACK`` with the previous solution shifted by one step
(its forces projected onto this step's cone), or, with no previous solution, a hover plan;
``message`` says why. An iterate stopped by an iteration limit (``MAX_ITER``) is used only if
its GRFs are admissible to ``ACCEPT_VIOLATION_N``; its HOCBF miss is reported
(``psi2_violation``), not a reason to reject it (docs/notes/nmpc.md)."""
from __future__ import annotations

import time

import numpy as np

from ...common.a1 import SrbParams
from ...common.config import RobotConfig
from ..srb import NX, N_LEGS
from .data import FALLBACK, MAX_ITER, NmpcResult, PlanEvaluation, RawSolution
from .ipopt import IpoptSolver
from .problem import SrbOcp
from .rti_hpipm import RtiHpipmSolver

BACKENDS = {"ipopt": IpoptSolver, "sqp_hpipm": RtiHpipmSolver}  # nmpc.solver -> back-end
SOLVERS = tuple(BACKENDS)
ACCEPT_VIOLATION_N = 1e-3  # an iterate stopped by an iteration limit is used if its GRFs violate no bound by more
RELEASE_PSI2_M = 1e-4  # a plan at the acceleration bound that misses psi_2 >= 0 by more is solved without it
_YAW = 8
_TWO_PI = 2.0 * np.pi
_EMPTY = np.zeros(0)
# the problem's sizes and parameters, readable on the facade as before the split
_PROBLEM_ATTRS = ("cfg", "n_neighbours", "n_obstacles", "slots", "hocbf", "d_th", "alpha1", "alpha2", "formulation",
                  "obstacle_range_m", "neighbour_range_m", "n_h", "w", "eps", "sigma", "rho_lin", "consensus", "N",
                  "dt", "cone", "model", "q", "p", "r", "cost_scale")


class Nmpc:
    """Paper eq. 14 for one robot, built once from (RobotConfig, SrbParams).

    ``solve(x0, x_ref, contacts, feet, neighbours=None, obstacles=None)``: x0 (12), x_ref
    (N+1, 12), contacts (N, 4) bool (stage k's stance legs), feet (N, 4, 3) world contact
    points per stage (only stance legs' entries are read: swing legs' may be NaN); with slots
    (``n_neighbours`` + ``n_obstacles`` > 0): neighbours (N+1, M, 2), the neighbours' predicted
    COM xy at t .. t+N (OSDCP: the caller shifts them), any M; obstacles (M, 2) xy or (M, 3) xy
    + radius, any M; keyword ``neighbour_margins`` (M,) metres added to d_th per neighbour. The
    range cut and slot filling are ``slots.py``'s. Options as ``SrbOcp``'s, and ``solver``
    (``nmpc.solver``: one of ``SOLVERS``)."""

    def __init__(self, robot_cfg: RobotConfig, srb: SrbParams, *, solver: str | None = None,
                 n_neighbours: int = 0, n_obstacles: int = 0, formulation: str | None = None,
                 consensus: bool | None = None, cbf: bool = True):
        self.solver = solver or robot_cfg.nmpc.solver
        if self.solver not in SOLVERS:
            raise ValueError(f"nmpc: solver {self.solver!r} is not one of {SOLVERS} (nmpc.solver)")
        self.problem = SrbOcp(robot_cfg, srb, n_neighbours=n_neighbours, n_obstacles=n_obstacles,
                              formulation=formulation, consensus=consensus, cbf=cbf)
        for a in _PROBLEM_ATTRS:
            setattr(self, a, getattr(self.problem, a))
        self.mu, self.fz_max, self.friction = self.cone.mu, self.cone.fz_max, self.cone.shape
        self.backend = BACKENDS[self.solver](self.problem)
        self.data = self.backend.create_data()

    @property
    def accel_releases(self) -> int:
        """Steps solved without the acceleration bound (the HOCBF needed more: ``_release_needed``)."""
        return self.data.accel_releases

    @property
    def branch_resolves(self) -> int:
        """sqp_hpipm, min form: steps that took a second SQP iteration."""
        return self.data.branch_resolves

    # ------------------------------------------------------------------ evaluation
    def cost(self, x: np.ndarray, u: np.ndarray, x_ref: np.ndarray, neighbours=None) -> float:
        """Eq. 15's objective of a plan (x (N+1, 12), u (N, 12)), paper units (unscaled); with the
        consensus built and ``neighbours`` given (as to ``solve``), its w U over k = 0 .. N-1."""
        J = self.problem.tracking_cost(x, u, x_ref)
        if self.consensus and neighbours is not None:
            J += self.consensus_cost(x, neighbours)
        return J

    def consensus_cost(self, x: np.ndarray, neighbours, consensus_gain: float = 1.0) -> float:
        """w sum_{k<N} U(x_k, p_hat_k) (eqs. 15-16) of a plan, paper units, the neighbours selected
        and masked as ``solve`` does (0 when the consensus is not built)."""
        if not self.consensus:
            return 0.0
        x = np.asarray(x, dtype=float)
        nb, _, act, _ = self.problem.pack_team(x[0], neighbours, None, gain=consensus_gain)
        return self.problem.consensus_value(x, nb, act)

    def barrier_pairs(self, x: np.ndarray, neighbours=None, obstacles=None, neighbour_margins=None) -> np.ndarray:
        """h of every slot over a plan x (N+1, 12): (N+1, n_neighbours + n_obstacles), the slots
        filled and masked as ``solve`` does for x0 = x[0] (a masked slot: H_PARKED)."""
        x = np.asarray(x, dtype=float)
        nb, obs, act, _ = self.problem.pack_team(x[0], neighbours, obstacles, margins=neighbour_margins)
        return self.problem.pairs_packed(x[:, :2], nb, obs, act)

    def barrier(self, x: np.ndarray, neighbours=None, obstacles=None, neighbour_margins=None) -> np.ndarray:
        """h(x_k) of a plan x (N+1, 12) (paper eq. 6 in eq. 17's min form) after the range cut
        (``barrier_pairs``' smallest); (N+1,)."""
        h = self.barrier_pairs(x, neighbours, obstacles, neighbour_margins)
        return h.min(axis=1) if h.shape[1] else np.full(h.shape[0], np.inf)

    def hocbf_values(self, x: np.ndarray, neighbours=None, obstacles=None, neighbour_margins=None) -> np.ndarray:
        """The barriers the problem constrains, over a plan: (N+1, n_h) (``min``: one column)."""
        h = self.barrier_pairs(x, neighbours, obstacles, neighbour_margins)
        return h.min(axis=1, keepdims=True) if self.formulation == "min" else h

    def hover_u(self, contacts: np.ndarray) -> np.ndarray:
        """m g shared equally by each stage's stance legs (N, 12)."""
        return self.problem.hover_u(contacts)

    def reset(self) -> None:
        """Forget the previous solution (warm start, fallback)."""
        self.data.reset()

    def prepare(self, schedules) -> int:
        """Build ahead what a solve would build on first meeting each of these contact schedules
        ((N, 4) each: the gait's windows), so the closed loop does not pay for it (the direct
        HPIPM interface's per-schedule structures; nothing for the other back ends). Returns how
        many were built."""
        prep = getattr(self.backend, "prepare", None)
        return prep(schedules) if prep is not None else 0

    # ------------------------------------------------------------------ solve
    def solve(self, x0, x_ref, contacts, feet, neighbours=None, obstacles=None, *,
              neighbour_margins=None, consensus_gain: float = 1.0) -> NmpcResult:
        """One NMPC step (see the class doc for the arguments); never raises on non-finite data.
        ``neighbour_margins`` (M,), one per neighbour given (m, >= 0): added to d_th for that
        neighbour; ``consensus_gain`` in [0, 1] scales the LJ term's w for this step (the planner
        fades it near the agent's goal: ``consensus.goal_fade_m``).

        Bounded work (issue 15): in process (the agent's NMPC thread) the bound is an iteration count,
        not a wall time -- ``sqp_hpipm`` runs one SQP iteration (a second only when the min-form HOCBF's
        nearest branch switched, ``nmpc.hpipm_min_resolve``), each QP at most ``nmpc.hpipm_iter_max``
        HPIPM iterations; ``ipopt`` at most ``nmpc.ipopt_max_iter`` IPOPT iterations. A limit hit is
        status MAX_ITER (kept if its GRFs are admissible, else the fallback plan). A call cannot be
        interrupted mid-solve; the wall-time bound is the planner child's (``nmpc_process.RemotePlanner``:
        ``PlannerTimeout``, counted as AgentStatus.nmpc_timeouts)."""
        t0 = time.perf_counter()
        args, why = self._check_inputs(x0, x_ref, contacts, feet, neighbours, obstacles, neighbour_margins,
                                       consensus_gain)
        if args is None:
            return self._fallback(t0, why, None, None, None if why.startswith("non-finite contact") else contacts)
        x0, x_ref, contacts = args[:3]
        try:
            d, lam = self.data, self.data.lam
            out = self.backend.solve(d, *args, released=d.accel_released)
            why = ""
            if d.accel_released:
                why = "acceleration bound released"
                if np.isfinite(out.u).all() and not self.problem.accel_active(out.u, float(x0[8])):
                    d.accel_released = False  # the bound no longer binds: the next step has it again
            elif self._release_needed(out, x0, args[4:7]):
                why = f"acceleration bound released ({out.message or 'psi_2 missed with it'})"
                d.lam = lam  # the released solve warm-starts as the first did
                out = self.backend.solve(d, *args, released=True)
                d.accel_released = True
            if why:
                d.accel_releases += 1
                out = RawSolution(out.x, out.u, out.status, out.iterations, out.defect,
                                  "; ".join(m for m in (out.message, why) if m), accel_released=True)
        except RuntimeError as exc:  # CasADi raises on evaluation errors
            return self._fallback(t0, f"{self.solver} raised: {str(exc).splitlines()[0]}", x0, x_ref, contacts)
        x, u, status, msg = out.x, out.u, out.status, out.message
        if status == FALLBACK or not (np.isfinite(x).all() and np.isfinite(u).all()):
            return self._fallback(t0, msg or f"{self.solver}: non-finite solution", x0, x_ref, contacts)
        if status == MAX_ITER:  # an unconverged iterate is used only if its GRFs are admissible
            worst = max(self.cone.violation(u, contacts).values())
            if worst > ACCEPT_VIOLATION_N:
                return self._fallback(t0, f"{msg}, iterate violates the force constraints by {worst:.3g} N",
                                      x0, x_ref, contacts)
        return self._answer(t0, out, args)

    def _release_needed(self, out: RawSolution, x0, team) -> bool:
        """The acceleration bound (``nmpc.accel_*_max_mps2``, ours) yields to the HOCBF: a solve
        with both that failed, or whose plan reaches the bound and misses psi_2 >= 0 by more than
        ``RELEASE_PSI2_M``, is solved once more without the bound, and the steps after it too until
        a plan no longer reaches the bound (so the warm starts follow one problem);
        ``accel_releases`` counts the steps solved without it."""
        pb = self.problem
        if not (pb.accel_max and pb.hocbf):
            return False
        if out.status == FALLBACK or not (np.isfinite(out.x).all() and np.isfinite(out.u).all()):
            return True
        if not pb.accel_active(out.u, float(x0[8])):
            return False
        return pb.psi2_violation(out.x, *team) > RELEASE_PSI2_M

    def _evaluation(self, out: RawSolution, x_ref: np.ndarray, contacts: np.ndarray, team) -> PlanEvaluation:
        """The accepted plan's cost (paper units: eq. 15's tracking, terminal and, with consensus, w U
        terms) and its worst violation per named constraint (``SrbOcp.violations``)."""
        viol = self.problem.violations(out.x, out.u, contacts, out.defect, team)
        psi2_viol = max((v for k, v in viol.items() if k.startswith("hocbf/")), default=0.0)
        cost = self.problem.tracking_cost(out.x, out.u, x_ref)
        if self.consensus:  # eq. 15's w U, with the slots of this solve
            cost += self.problem.consensus_value(out.x, team[0], team[2])
        return PlanEvaluation(cost=cost, psi2_violation=psi2_viol, violations=viol)

    def _answer(self, t0: float, out, args) -> NmpcResult:
        """The accepted plan with its slot counts; its evaluation (cost, named violations) is worked
        out when first read (``NmpcResult.evaluation``), from copies of this solve's plan and inputs,
        in the reader's thread (it uses this Nmpc's scratch buffers: read it where the Nmpc solves)."""
        x0, x_ref, contacts = args[:3]
        team = args[4:7]
        # the caller's schedule and the returned arrays may be reused or changed; x_ref and team are this call's
        plan = RawSolution(out.x.copy(), out.u.copy(), out.status, out.iterations, out.defect, out.message)
        contacts = np.array(contacts, dtype=bool)
        msg = out.message
        nu, nd, ou, od = self.data.sel
        if nd or od:
            cut = f"range cut: {nd} neighbour(s), {od} obstacle(s) in range without a slot"
            msg = f"{msg}; {cut}" if msg else cut
        res = NmpcResult(x=out.x, u=out.u, status=out.status, solve_ms=(time.perf_counter() - t0) * 1e3,
                         iterations=out.iterations, solver=self.solver, defect=out.defect, message=msg,
                         neighbours_used=nu, neighbours_dropped=nd, obstacles_used=ou, obstacles_dropped=od,
                         accel_released=out.accel_released,
                         evaluation=lambda: self._evaluation(plan, x_ref, contacts, team))
        self.data.prev, self.data.prev_contacts = res, contacts
        return res

    def _fallback(self, t0: float, why: str, x0, x_ref, contacts) -> NmpcResult:
        sh = self.data.shifted(self.problem.dt)
        c_ok = contacts is not None and np.all(np.isfinite(contacts))
        cont = np.asarray(contacts, dtype=bool) if c_ok else np.ones((self.N, N_LEGS), bool)
        if sh is not None:
            x, u = sh
            u = self.cone.project(u, cont)
            src = "shifted previous solution"
        else:
            base = next((v for v in (x0, None if x_ref is None else np.asarray(x_ref)[0])
                         if v is not None and np.all(np.isfinite(v))), np.zeros(NX))
            x = np.tile(np.asarray(base, dtype=float), (self.N + 1, 1))
            u = self.problem.hover_u(cont)
            src = "hover plan (no previous solution)"
        res = NmpcResult(x=x, u=u, status=FALLBACK, solve_ms=(time.perf_counter() - t0) * 1e3, iterations=0,
                         solver=self.solver, message=f"{why}; returned the {src}")
        self.data.prev = res  # a later fallback keeps shifting
        self.data.lam, self.data.prev_hist = None, None
        return res

    def _check_inputs(self, x0, x_ref, contacts, feet, neighbours, obstacles, margins=None, gain=1.0):
        """Shapes are a programming error (ValueError); non-finite values a FALLBACK (the reason)."""
        N = self.N
        try:
            x0 = np.asarray(x0, dtype=float).reshape(NX)
            x_ref = np.array(x_ref, dtype=float).reshape(N + 1, NX)
            contacts = np.asarray(contacts).reshape(N, N_LEGS)
            feet = np.array(feet, dtype=float).reshape(N, N_LEGS, 3)
        except ValueError as exc:
            raise ValueError(f"nmpc.solve: expected x0 (12,), x_ref ({N + 1}, 12), contacts ({N}, 4), "
                             f"feet ({N}, 4, 3): {exc}") from None
        if not np.isfinite(x0).all():
            return None, "non-finite x0"
        if not np.isfinite(x_ref).all():
            return None, "non-finite x_ref"
        if contacts.dtype != bool:
            cf = contacts.astype(float)
            if not np.isfinite(cf).all():
                return None, "non-finite contact schedule"
            contacts = cf > 0.5
        feet[~contacts] = 0.0  # never read (zero force), kept finite for the derivatives
        if not np.isfinite(feet).all():
            return None, "non-finite stance foot position"
        # yaw: the reference nearest to the measured yaw (rot_to_zyx wraps to (-pi, pi])
        x_ref[:, _YAW] += _TWO_PI * np.round((x0[_YAW] - x_ref[0, _YAW]) / _TWO_PI)
        return self._check_team(x0, x_ref, contacts, feet, neighbours, obstacles, margins, gain)

    def _check_team(self, x0, x_ref, contacts, feet, neighbours, obstacles, margins, gain):
        """The team's inputs checked and packed into the slots (``SrbOcp.pack_team``)."""
        if not self.slots:
            if (neighbours is not None and np.size(neighbours)) or (obstacles is not None and np.size(obstacles)):
                raise ValueError("nmpc.solve: neighbours/obstacles given to an Nmpc built without slots "
                                 "(n_neighbours = n_obstacles = 0)")
            return (x0, x_ref, contacts, feet, _EMPTY, _EMPTY, _EMPTY), ""
        for what, a in (("neighbour position", neighbours), ("obstacle position", obstacles),
                        ("neighbour margin", margins)):
            if a is not None and np.size(a) and not np.isfinite(np.asarray(a, dtype=float)).all():
                return None, f"non-finite {what}"
        if not (np.isfinite(gain) and 0.0 <= gain <= 1.0):
            raise ValueError(f"nmpc.solve: consensus_gain must be in [0, 1], got {gain!r}")
        nb, obs, act, self.data.sel = self.problem.pack_team(x0, neighbours, obstacles, margins=margins, gain=gain,
                                                             heading=x_ref[-1, :2] - x_ref[0, :2])
        return (x0, x_ref, contacts, feet, nb, obs, act), ""
