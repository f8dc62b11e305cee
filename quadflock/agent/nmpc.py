"""The per-robot NMPC of paper eq. 14 on the SRB model (eq. 13), built once, solved many times.

Problem (paper Sec. III, eq. 14 with the costs of Sec. V-A)::

    min  sum_{k=0}^{N-1} ||x_k - x_ref_k||_Q^2 + ||u_k||_R^2  +  ||x_N - x_ref_N||_P^2
    s.t. x_0 = x(t),  x_{k+1} = x_k + Ts f_c(x_k, u_k, feet_k)          (prediction, eq. 13 + Euler)
         stance leg l at stage k:  0 <= f_z <= fz_max,  |f_x|, |f_y| <= mu f_z   (friction pyramid, FC)
         swing leg l at stage k:   f = 0

``Q = blockdiag(Q_p, Q_pdot, Q_Theta, Q_omega)``, ``P = p_scale Q``, ``R = r I`` from
``nmpc`` in the robot config. Everything that changes per step is an input of the compiled
problem (x0, the reference (N+1, 12), the contact schedule (N, 4), the feet (N, 4, 3), the
neighbours and obstacles of the HOCBF): nothing symbolic is created in ``solve`` (STYLE.md
"Build once, solve many").

Scaling: the objective is divided by ``nmpc.cost_scale`` before it reaches a solver. That is
an exact rescaling (a positive constant factor: same minimiser, multipliers scaled by
1/cost_scale); it brings the paper's weights (Q up to 8e6, P = 100 Q, R = I) to gradients of
order 1e0..1e4, where the solvers' absolute tolerances mean something. ``NmpcResult.cost``
is reported in the paper's units (unscaled).

Solvers (``nmpc.solver``), one interface:

- ``ipopt``: the paper's (Sec. V-A) -- the NLP over (u_0, x_1, ..., u_{N-1}, x_N)
  (240 variables), SX, exact Hessian, IPOPT limited to ``ipopt_max_iter`` iterations,
  warm-started from the shifted previous solution, primal and dual (lam_x, lam_g).
- ``sqp_hpipm``: one SQP real-time iteration per call. The dynamics are linearised about
  the shifted previous solution (x_0 replaced by the measured state); the tracking cost is
  quadratic, so its Hessian is the exact one and constant (the consensus term below adds a
  convexified part); the constraints on u are linear and enter unchanged. The QP keeps the
  stage-wise OCP structure (variables x_0 u_0 x_1 ... x_N, rows gap_0 pyramid_0 gap_1 ...)
  and is solved by HPIPM through CasADi's ``conic`` (a Riccati-based interior point).
  Linearisation, QP and the nonlinear defect check are one CasADi function: one call per step.

Never a failed answer: a non-finite input, a solver failure or a non-finite solution gives
status ``FALLBACK`` with the previous solution shifted by one step (inputs projected onto
this step's force bounds, so the WBC still gets a feasible GRF plan), or, with no previous
solution, a hover plan; ``message`` says why. An iterate stopped by an iteration limit
(``MAX_ITER``) is used only if its GRFs are admissible to ``ACCEPT_VIOLATION_N``. Its HOCBF is
not checked for acceptance: IPOPT-8's iterates miss psi_2 >= 0 by up to ~1e-3 in a head-on, and
putting the shifted-plan fallback in their place cascaded into a collision on the SRB loop
(measured); ``NmpcResult.psi2_violation`` reports every answer's miss instead.

HOCBF (paper eqs. 8-12, 14; built when ``n_neighbours + n_obstacles > 0``), two forms
(``hocbf.formulation``, or the ``formulation`` argument):

- ``min`` (Sec. V-A's reformulation): one barrier ``h = min(min_j h_ij, min_l h_il)`` with
  ``h_ij = ||p_xy - p_j|| - d_th``, ``h_il = ||p_xy - o_l|| - d_th - r_l`` (``r_l`` an optional
  obstacle radius, ours) and ``psi_2(h_k, h_k+1, h_k+2) >= 0`` for k = 0 .. N-2 (``cbf.psi2``);
- ``per_pair`` (eq. 7 as written): one ``psi_2 >= 0`` per neighbour slot and per obstacle slot.

IPOPT takes them as written. For HPIPM they are made stage-wise (DESIGN.md), so that the
constraint at stage k (k = 2 .. N) touches stage k alone, by one of two exact state
augmentations, the smaller: ``min`` carries ``h(x_k-1)``, ``h(x_k-2)`` (z = (x, h_-1, h_-2), 14
states); ``per_pair`` (n_h = J + L barriers) carries the COM xy of x_k-1 and x_k-2 instead (16
states whatever n_h; stage k evaluates every h_-1, h_-2 from them and the neighbours' inputs of
those stages). h is linearised with the dynamics; the row is scaled by ``_PSI2_ROW_SCALE``
(exact). The min form's linearisation follows the branch (neighbour or obstacle) nearest at
the linearisation point; where the solution's nearest differs at some stage (the min's kink:
psi_2 then missed by up to 2e-3 on the SRB bench), one more SQP iteration about the solution
is taken (``nmpc.hpipm_min_resolve``; ~1.5% of steps with 4 agents and 20 obstacles). Where
two barriers cross inside the horizon even that can flip back: up to 4e-4 remained (4 agents,
5 obstacles; h = 0.35 m there). ``per_pair`` has no kink (2e-5 on the same runs).

Range cut and fixed slots (ours): ``solve`` takes any number of neighbours and obstacles.
Obstacles whose surface is farther than ``hocbf.obstacle_range_m`` from x0, and neighbours whose
predicted COM never comes nearer than ``hocbf.neighbour_range_m``, are left out; the nearest of
the rest fill the ``n_obstacles`` / ``n_neighbours`` slots the problem was built with (in range
but without a slot: counted in ``NmpcResult``); an unused slot is parked ``_PARK_M`` away and
masked (its h is the constant ``_H_PARKED``, its consensus weight 0). The problem's size is
fixed by the slots, never by the map.

Consensus (eqs. 15-16, ``consensus.py``; built when ``consensus.w > 0`` and there are neighbour
slots, ``consensus=False`` leaves it out): ``+ w sum_k U(x_k, p_hat_k)`` over k = 0 .. N-1, U the
Lennard-Jones potential on the xy distances to the neighbours' predicted COMs (the same OSDCP
inputs as the HOCBF), continued linearly below ``consensus.rho_lin_m`` (repulsion clipped). IPOPT
takes its exact Hessian. The RTI's QP must stay convex: the LJ term enters with its exact
gradient and the positive part of its 2x2 xy Hessian at the linearisation point (eigenvalues
U'' along the line to the neighbour and U'/rho across it, each clipped at 0;
``consensus.convexified_hessian``), so the QP Hessian is no longer constant and is an output
of the one RTI function. The paper's w = 1e9 makes the term swamp tracking (DESIGN.md);
a1.yaml's ``consensus.w`` is the documented deviation.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..common.a1 import SrbParams
from ..common.config import RobotConfig
from ..common.contact import FrictionCone
from .cbf import distance_barrier, psi2
from . import slots
from .consensus import consensus_cost, convexified_hessian, consensus_potential
from .srb import G0, NU, NX, N_LEGS, SrbModel, srb_step

SOLVERS = ("ipopt", "sqp_hpipm")
FORMULATIONS = ("min", "per_pair")
OK, MAX_ITER, FALLBACK = "OK", "MAX_ITER", "FALLBACK"
_YAW = 8
_TWO_PI = 2.0 * np.pi
_N_PYR = 4  # friction pyramid rows per leg
_PSI2_ROW_SCALE = 100.0  # sqp_hpipm: the QP row is 100 psi_2 >= 0 (exact; psi_2 ~ 1e-3 m is small for the IPM)
_EMPTY = np.zeros(0)
_PARK_M = slots.PARK_M
_H_PARKED = 10.0  # h of an unused (masked) slot: constant, never binding (psi_2 = alpha1 alpha2 10 > 0)
ACCEPT_VIOLATION_N = 1e-3  # an iterate stopped by an iteration limit is used if its GRFs violate no bound by more


@dataclass(frozen=True)
class NmpcResult:
    """One NMPC answer. ``x`` (N+1, 12): predicted states, x[0] = the x0 given; ``u`` (N, 12):
    world-frame GRFs on the robot, legs FL, FR, RL, RR, (x, y, z) each; u[0] is for now."""

    x: np.ndarray
    u: np.ndarray
    status: str  # OK | MAX_ITER (iteration limit reached, iterate accepted) | FALLBACK
    solve_ms: float
    iterations: int  # IPOPT iterations, or HPIPM interior-point iterations of the one QP
    solver: str
    cost: float = math.nan  # paper units, of the returned (x, u)
    defect: float = math.nan  # max |x_{k+1} - f(x_k, u_k)| of the returned plan, nonlinear model
    message: str = ""
    psi2_violation: float = 0.0  # max(0, -psi_2) over the returned plan's HOCBF rows (nonlinear, m)
    # range cut and slots: how many were put in the problem, and how many were in range without a slot
    neighbours_used: int = 0
    neighbours_dropped: int = 0
    obstacles_used: int = 0
    obstacles_dropped: int = 0


def cost_weights(cfg) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Q diag (12), P diag (12), R diag (12)) in the paper's units (Sec. V-A)."""
    q = np.concatenate([cfg.q_p, cfg.q_pdot, cfg.q_theta, cfg.q_omega]).astype(float)
    return q, cfg.p_scale * q, np.full(NU, cfg.r, dtype=float)


def force_bounds(contacts: np.ndarray, mu: float, fz_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Box bounds (lb, ub) (n, 12) on the GRFs for a contact schedule (n, 4) (``FrictionCone.bounds``)."""
    return FrictionCone("box", mu, fz_max).bounds(contacts)


def force_violation(u: np.ndarray, contacts: np.ndarray, mu: float, fz_max: float, friction: str = "box") -> dict:
    """Worst violations (N, >= 0) of a GRF plan (``FrictionCone.violation`` of shape ``friction``)."""
    return FrictionCone(friction, mu, fz_max).violation(u, contacts)


class Nmpc:
    """Paper eq. 14 for one robot, built once from (RobotConfig, SrbParams).

    ``solve(x0, x_ref, contacts, feet, neighbours=None, obstacles=None)``: x0 (12), x_ref
    (N+1, 12), contacts (N, 4) bool (stage k's stance legs), feet (N, 4, 3) world contact
    points per stage (only stance legs' entries are read: swing legs' may be NaN);
    with the HOCBF built (``n_neighbours`` + ``n_obstacles`` > 0): neighbours (N+1, M, 2),
    the neighbours' predicted COM xy at t, t+1, ..., t+N (OSDCP: the plans they published at
    t-1, shifted by one step: the caller's job), any M; obstacles (M, 2) xy or (M, 3) xy +
    radius (added to d_th), any M (the whole map may be passed); keyword
    ``neighbour_margins`` (M,) metres added to d_th per neighbour (default 0). The range cut and
    the nearest-first slot filling are done here (module doc). ``NmpcResult`` says how many
    were used and how many were in range without a slot, and the plan's ``psi2_violation``.

    Constructor options: ``n_neighbours`` / ``n_obstacles`` the slots (``hocbf.max_neighbours`` /
    ``hocbf.max_obstacles`` are the configured ones); ``formulation`` ``"min"`` | ``"per_pair"``
    (default ``hocbf.formulation``); ``consensus`` False leaves the LJ term out (default: on
    when ``consensus.w > 0`` and ``n_neighbours > 0``); ``cbf`` False builds no HOCBF rows (the
    slots still feed the consensus: the ``wbc_cbf`` baseline's NMPC).
    """

    def __init__(self, robot_cfg: RobotConfig, srb: SrbParams, *, solver: str | None = None,
                 n_neighbours: int = 0, n_obstacles: int = 0, formulation: str | None = None,
                 consensus: bool | None = None, cbf: bool = True):
        cfg = robot_cfg.nmpc
        self.cfg = cfg
        self.solver = solver or cfg.solver
        if self.solver not in SOLVERS:
            raise ValueError(f"nmpc: solver {self.solver!r} is not one of {SOLVERS} (nmpc.solver)")
        if n_neighbours < 0 or n_obstacles < 0:
            raise ValueError("nmpc: n_neighbours and n_obstacles must be >= 0")
        self.n_neighbours, self.n_obstacles = int(n_neighbours), int(n_obstacles)
        # slots: the team's inputs are packed and passed (the HOCBF's and the LJ term's); hocbf: the
        # psi_2 rows are built (cbf=False: the wbc_cbf baseline's NMPC, consensus without barriers)
        self.slots = self.n_neighbours + self.n_obstacles > 0
        self.hocbf = self.slots and bool(cbf)
        hc, cc = robot_cfg.hocbf, robot_cfg.consensus
        self.d_th, self.alpha1, self.alpha2 = hc.d_th, hc.alpha1, hc.alpha2
        self.formulation = formulation or hc.formulation
        if self.formulation not in FORMULATIONS:
            raise ValueError(f"nmpc: formulation {self.formulation!r} is not one of {FORMULATIONS} (hocbf.formulation)")
        self.obstacle_range_m, self.neighbour_range_m = hc.obstacle_range_m, hc.neighbour_range_m
        # barriers: one (min) or one per slot (per_pair)
        self.n_h = 0 if not self.hocbf else (1 if self.formulation == "min" else self.n_neighbours + self.n_obstacles)
        self.w, self.eps, self.sigma, self.rho_lin = cc.w, cc.eps, cc.sigma, cc.rho_lin_m
        self.consensus = bool(self.n_neighbours > 0 and self.w > 0 and (consensus is None or consensus))
        self.N, self.dt = cfg.horizon, cfg.ts_s
        self.cone = FrictionCone.from_config(robot_cfg.contact, "nmpc")
        self.mu, self.fz_max, self.friction = self.cone.mu, self.cone.fz_max, self.cone.shape
        self.model = SrbModel.from_params(srb)
        self.q, self.p, self.r = cost_weights(cfg)
        self.cost_scale = cfg.cost_scale
        self._prev: NmpcResult | None = None
        self._prev_contacts: np.ndarray | None = None
        self._prev_hist: np.ndarray | None = None  # sqp_hpipm with HOCBF: the h history states of the last QP
        self._sel = (0, 0, 0, 0)  # neighbours used/dropped, obstacles used/dropped of the last inputs
        self._min_resolve = cfg.hpipm_min_resolve
        self._pts = np.empty((self.N + 1, self.n_neighbours + self.n_obstacles, 2))  # scratch (numpy h)
        self._off = np.full(self.n_neighbours + self.n_obstacles, self.d_th)
        self.branch_resolves = 0  # sqp_hpipm, min form: steps that took a second SQP iteration
        self._lam: tuple[np.ndarray, np.ndarray] | None = None  # IPOPT duals (lam_x, lam_g) of the last solve
        self._build()

    # ------------------------------------------------------------------ build (once)
    def _objective(self, xs, us, xref):
        """Eq. 14's tracking cost (eq. 15 without the consensus term), divided by cost_scale."""
        N = self.N
        Q, P, R = (ca.DM(v / self.cost_scale) for v in (self.q, self.p, self.r))
        J = 0
        for k in range(N):
            e = xs[k] - xref[k * NX:(k + 1) * NX]
            J += ca.dot(Q * e, e) + ca.dot(R * us[k], us[k])
        e = xs[N] - xref[N * NX:]
        return J + ca.dot(P * e, e)

    def _nb_stage(self, NB, k: int):
        return NB[2 * self.n_neighbours * k:2 * self.n_neighbours * (k + 1)]

    def _lj_weights(self, act):
        """The LJ term's per-neighbour weights: the slots' last J entries of the active vector
        (its first J + L mask the HOCBF's slots): the slot's mask times the solve's
        ``consensus_gain``."""
        J, L = self.n_neighbours, self.n_obstacles
        return act[J + L:J + L + J]

    def _consensus_stage(self, p, NB, ACT, k: int):
        """w U(x_k, p_hat_k) (eq. 15's consensus term, eq. 16), divided by cost_scale."""
        return (self.w / self.cost_scale) * consensus_potential(
            p[:2], self._nb_stage(NB, k), self.eps, self.sigma, self._lj_weights(ACT), self.rho_lin)

    def _consensus_hessian(self, p, NB, ACT, k: int):
        """The PSD part of the consensus term's xy Hessian at stage k (RTI), divided by cost_scale."""
        return (self.w / self.cost_scale) * convexified_hessian(
            p[:2], self._nb_stage(NB, k), self.eps, self.sigma, self._lj_weights(ACT), self.rho_lin)

    def _barriers(self, p, NB, OBS, ACT, k: int):
        """h(x_k) (paper eq. 6): the min form (one, Sec. V-A) or one per slot (per_pair), as a
        column of n_h. A masked (unused) slot's h is the constant _H_PARKED."""
        J, L = self.n_neighbours, self.n_obstacles
        hs = []
        nb = self._nb_stage(NB, k)
        mrg = NB[2 * J * (self.N + 1):]  # per-neighbour margins, added to d_th
        for j in range(J):
            hs.append(distance_barrier(p[:2], nb[2 * j:2 * j + 2], self.d_th, mrg[j:j + 1]))
        for m in range(L):
            hs.append(distance_barrier(p[:2], OBS[2 * m:2 * m + 2], self.d_th, OBS[2 * L + m:2 * L + m + 1]))
        hs = [ACT[i] * h + (1 - ACT[i]) * _H_PARKED for i, h in enumerate(hs)]
        if self.formulation == "min":
            h = hs[0]
            for hi in hs[1:]:
                h = ca.fmin(h, hi)
            return h
        return ca.vertcat(*hs)

    def _build(self):
        N = self.N
        X0 = ca.SX.sym("x0", NX)
        XREF = ca.SX.sym("xref", NX * (N + 1))
        FEET = ca.SX.sym("feet", 12 * N)
        C = ca.SX.sym("contacts", N_LEGS * N)
        # stage-major (x, y) per neighbour, then one margin per neighbour
        NB = ca.SX.sym("neighbours", 2 * self.n_neighbours * (N + 1) + self.n_neighbours)
        OBS = ca.SX.sym("obstacles", 3 * self.n_obstacles)  # x_1 y_1 x_2 y_2 ... r_1 r_2 ...
        # 1: a real slot, 0: parked (J neighbours, L obstacles), then the LJ weights of the J neighbours
        ACT = ca.SX.sym("active", 2 * self.n_neighbours + self.n_obstacles)
        self._n_par = {"nb": NB.numel(), "obs": OBS.numel(), "act": ACT.numel()}
        if self.solver == "ipopt":
            self._build_ipopt(X0, XREF, FEET, NB, OBS, ACT)
        else:
            self._build_hpipm(X0, XREF, FEET, C, NB, OBS, ACT)

    def _build_ipopt(self, X0, XREF, FEET, NB, OBS, ACT):
        N = self.N
        blk = NU + NX
        V = ca.SX.sym("v", N * blk)  # u_0 x_1 u_1 ... x_N: the paper's 240 decision variables (x_0 a parameter)
        us = [V[k * blk:k * blk + NU] for k in range(N)]
        xs = [X0] + [V[k * blk + NU:(k + 1) * blk] for k in range(N)]
        g = []
        for k in range(N):
            g.append(srb_step(xs[k], us[k], FEET[12 * k:12 * (k + 1)], self.model, self.dt) - xs[k + 1])
            g.append(self.cone.rows(us[k]))
        ng_stage = NX + _N_PYR * N_LEGS
        lbg = np.zeros((N, ng_stage))
        lbg[:, NX:] = -np.inf
        lbg, ubg = list(lbg.ravel()), [0.0] * (N * ng_stage)
        self._n_cbf_rows = 0
        if self.hocbf:  # paper eq. 14 (HOCBF): psi_2(h_k, h_k+1, h_k+2) >= 0, k = 0 .. N-2 (n_h rows each)
            hs = [self._barriers(xs[k], NB, OBS, ACT, k) for k in range(N + 1)]
            for k in range(N - 1):
                g.append(psi2(hs[k], hs[k + 1], hs[k + 2], self.alpha1, self.alpha2))
            self._n_cbf_rows = (N - 1) * self.n_h
            lbg += [0.0] * self._n_cbf_rows
            ubg += [np.inf] * self._n_cbf_rows
        J = self._objective(xs, us, XREF)
        if self.consensus:  # eq. 15: + w U, k = 1 .. N-1 (k = 0 is x(t) itself, a constant)
            for k in range(1, N):
                J += self._consensus_stage(xs[k], NB, ACT, k)
        nlp = {"x": V, "p": ca.vertcat(X0, XREF, FEET, NB, OBS, ACT), "f": J, "g": ca.vertcat(*g)}
        opts = {
            "print_time": False,
            "ipopt": {
                "max_iter": self.cfg.ipopt_max_iter,
                "print_level": 0,
                "sb": "yes",
                "warm_start_init_point": "yes",
                "warm_start_bound_push": 1e-6,
                "warm_start_mult_bound_push": 1e-6,
                "mu_init": self.cfg.ipopt_mu_init,
            },
        }
        self._nlp = ca.nlpsol("nmpc_ipopt", "ipopt", nlp, opts)
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)
        self._ng_stage = ng_stage

    def _build_hpipm(self, X0, XREF, FEET, C, NB, OBS, ACT):
        N = self.N
        mu, fz_max = self.mu, self.fz_max
        nh = self.n_h
        # stage-wise HOCBF, the smaller of two exact augmentations: the state carries h(x_k-1),
        # h(x_k-2) of each barrier (2 n_h states; min form) or the COM xy of x_k-1, x_k-2 (4 states,
        # whatever the number of barriers; per_pair), from which stage k evaluates every h itself
        self._hist = "" if not self.hocbf else ("h" if 2 * nh < 4 else "p")
        nxa = NX + {"": 0, "h": 2 * nh, "p": 4}[self._hist]
        self._nxa = nxa
        nw = nxa * (N + 1) + NU * N  # z_0 u_0 z_1 u_1 ... z_N
        self._nw = nw
        W = ca.SX.sym("w", nw)
        zs = [W[k * (nxa + NU):k * (nxa + NU) + nxa] for k in range(N + 1)]
        us = [W[k * (nxa + NU) + nxa:(k + 1) * (nxa + NU)] for k in range(N)]
        xs = [z[:NX] for z in zs]
        hs = [self._barriers(xs[k], NB, OBS, ACT, k) for k in range(N + 1)] if self.hocbf else None
        rows, lbg, ubg, ng = [], [], [], []

        def cbf_row(k):  # psi_2 >= 0 on stage k alone: (h(x_k-2), h(x_k-1)) from the state, h(x_k) from x_k
            if self._hist == "h":
                h1, h2 = zs[k][NX:NX + nh], zs[k][NX + nh:NX + 2 * nh]
            else:
                h1 = self._barriers(zs[k][NX:NX + 2], NB, OBS, ACT, k - 1)
                h2 = self._barriers(zs[k][NX + 2:NX + 4], NB, OBS, ACT, k - 2)
            rows.append(_PSI2_ROW_SCALE * psi2(h2, h1, hs[k], self.alpha1, self.alpha2))
            lbg.append(ca.DM.zeros(nh))
            ubg.append(ca.inf * ca.DM.ones(nh))

        gaps = []
        for k in range(N):
            gap = srb_step(xs[k], us[k], FEET[12 * k:12 * (k + 1)], self.model, self.dt) - xs[k + 1]
            gaps.append(gap)
            if self._hist == "h":  # z_k+1 = (x_k+1, h(x_k), h(x_k-1))
                gap = ca.vertcat(gap, hs[k] - zs[k + 1][NX:NX + nh], zs[k][NX:NX + nh] - zs[k + 1][NX + nh:])
            elif self._hist == "p":  # z_k+1 = (x_k+1, p_xy(x_k), p_xy(x_k-1)): linear, exact
                gap = ca.vertcat(gap, xs[k][:2] - zs[k + 1][NX:NX + 2], zs[k][NX:NX + 2] - zs[k + 1][NX + 2:])
            rows.append(gap)
            lbg.append(ca.DM.zeros(nxa))
            ubg.append(ca.DM.zeros(nxa))
            rows.append(self.cone.rows(us[k]))
            lbg.append(-ca.inf * ca.DM.ones(_N_PYR * N_LEGS))
            ubg.append(ca.DM.zeros(_N_PYR * N_LEGS))
            ng.append(_N_PYR * N_LEGS)
            if self.hocbf and k >= 2:  # the paper's constraint k-2 (k-2 = 0 .. N-2)
                cbf_row(k)
                ng[-1] += nh
        ng.append(0)
        if self.hocbf and N >= 2:
            cbf_row(N)
            ng[-1] = nh
        self._defect_fn = ca.Function("defect", [W, FEET], [ca.mmax(ca.fabs(ca.vertcat(*gaps)))])
        G = ca.vertcat(*rows)
        A = ca.jacobian(G, W)
        b = ca.mtimes(A, W) - G  # G(w) ~ G(wbar) + A (w - wbar)  =>  A w in [lbg + b, ubg + b]
        lba, uba = ca.vertcat(*lbg) + b, ca.vertcat(*ubg) + b
        J = self._objective(xs, us, XREF)
        H, grad = ca.hessian(J, W)
        if ca.depends_on(H, ca.vertcat(W, XREF)):  # pragma: no cover - the tracking cost is quadratic
            raise RuntimeError("nmpc: the RTI path needs a quadratic tracking cost; this one is not")
        H_dm = ca.DM(ca.evalf(H))
        if self.consensus:
            # eq. 15's LJ term, k = 1 .. N-1: exact gradient, PSD part of its xy Hessian (module doc)
            H_lj = ca.SX(nw, nw)
            for k in range(1, N):
                i = k * (nxa + NU)  # x_k's p_x in w
                J += self._consensus_stage(xs[k], NB, ACT, k)
                H_lj[i:i + 2, i:i + 2] = self._consensus_hessian(xs[k], NB, ACT, k)
            grad = ca.gradient(J, W)
            H_qp = ca.SX(H_dm) + H_lj  # sparsity: tracking's diagonal and the xy blocks
        else:
            H_qp = ca.SX(H_dm)
        gq = grad - ca.mtimes(H_qp, W)  # J ~ 1/2 w'Hw + gq'w + const about the linearisation point
        # bounds: z_0 fixed (x0 and, for the HOCBF, h(x0) or p_xy(x0) twice: never read by a
        # constraint), stance/swing force boxes from the schedule, states free
        z0 = {"": X0, "h": ca.vertcat(X0, hs[0], hs[0]) if self.hocbf else X0,
              "p": ca.vertcat(X0, X0[:2], X0[:2])}[self._hist]
        z0 = ca.substitute(z0, W, ca.vertcat(X0, ca.DM.zeros(nw - NX)))  # h(x_0) from the measured x0
        lbx, ubx = [z0], [z0]
        per_lb, per_ub = self.cone.stage_limits()
        for k in range(N):
            c = ca.vertcat(*[C[N_LEGS * k + i] for i in range(N_LEGS) for _ in range(3)])
            lbx.append(-c * ca.DM(per_lb))
            ubx.append(c * ca.DM(per_ub))
            lbx.append(-ca.inf * ca.DM.ones(nxa))
            ubx.append(ca.inf * ca.DM.ones(nxa))
        lbx, ubx = ca.vertcat(*lbx), ca.vertcat(*ubx)
        qp_data = ca.Function("qp_data", [W, X0, XREF, FEET, C, NB, OBS, ACT], [H_qp, gq, A, lba, uba, lbx, ubx])
        self._qp_data, self._H = qp_data, H_dm
        nx = [nxa] * (N + 1)
        nu = [NU] * N + [0]  # CasADi 3.8: length N+1, trailing 0 (DESIGN.md)
        self._qp = ca.conic("nmpc_qp", "hpipm", {"h": H_qp.sparsity(), "a": A.sparsity()}, {
            "N": N, "nx": nx, "nu": nu, "ng": ng,
            "inf": self.cfg.hpipm_inf,
            "error_on_fail": False,
            "hpipm": {"mode": self.cfg.hpipm_mode, "iter_max": self.cfg.hpipm_iter_max, "mu0": self.cfg.hpipm_mu0,
                      "res_g_max": self.cfg.hpipm_tol, "res_b_max": self.cfg.hpipm_tol,
                      "res_d_max": self.cfg.hpipm_tol, "res_m_max": self.cfg.hpipm_tol,
                      "warm_start": int(self.cfg.hpipm_warm_start)},
        })
        # One call per step: linearise, solve the QP, check the nonlinear defect. One packed input
        # vector and one packed output vector: CasADi's numpy <-> DM conversion costs ~15 us per
        # argument, more than the linearisation itself.
        sizes = [nw, NX, NX * (N + 1), 12 * N, N_LEGS * N, NB.numel(), OBS.numel(), ACT.numel()]
        PIN = ca.MX.sym("p", sum(sizes))
        Wm, X0m, XREFm, FEETm, Cm, NBm, OBSm, ACTm = ca.vertsplit(PIN, list(np.cumsum([0] + sizes)))
        H_m, gq_m, A_m, lba_m, uba_m, lbx_m, ubx_m = qp_data(Wm, X0m, XREFm, FEETm, Cm, NBm, OBSm, ACTm)
        if not self.consensus:
            H_m = ca.MX(H_dm)  # constant: no Hessian evaluation per call
        sol = self._qp(h=H_m, g=gq_m, a=A_m, lba=lba_m, uba=uba_m, lbx=lbx_m, ubx=ubx_m, x0=Wm,
                       lam_x0=ca.MX.zeros(nw), lam_a0=ca.MX.zeros(A.size1()))
        defect = self._defect_fn(sol["x"], FEETm)
        # every output of the conic is wired out: CasADi 3.8's HPIPM interface writes lam_a, lam_x and
        # cost without checking for a null output pointer (a segfault inside an MX graph otherwise)
        # (summed into one number, never read: their buffers only need to exist)
        out = ca.vertcat(sol["x"], defect, sol["cost"] + ca.sum1(sol["lam_a"]) + ca.sum1(sol["lam_x"]))
        self._rti = ca.Function("nmpc_rti", [PIN], [out])
        self._rti_in = np.empty(sum(sizes))
        # views into the packed input: w, x0, x_ref, feet, contacts, neighbours, obstacles, active
        self._rti_views = np.split(self._rti_in, np.cumsum(sizes)[:-1])

    # ------------------------------------------------------------------ solve (many)
    def _nb_xy(self, nb: np.ndarray) -> np.ndarray:
        """The neighbours' predicted xy (N+1, J, 2) of a packed neighbour input."""
        J = self.n_neighbours
        return nb[:2 * J * (self.N + 1)].reshape(self.N + 1, J, 2)

    def cost(self, x: np.ndarray, u: np.ndarray, x_ref: np.ndarray, neighbours=None) -> float:
        """Eq. 14's objective of a plan (x (N+1, 12), u (N, 12)), paper units (unscaled); with the
        consensus built and ``neighbours`` given (as to ``solve``), eq. 15's w U over k = 0 .. N-1."""
        e = np.asarray(x) - np.asarray(x_ref)
        e2 = e * e
        J = float(e2[:-1].sum(axis=0) @ self.q + e2[-1] @ self.p + (np.asarray(u) ** 2).sum(axis=0) @ self.r)
        if self.consensus and neighbours is not None:
            J += self.consensus_cost(x, neighbours)
        return J

    def consensus_cost(self, x: np.ndarray, neighbours, consensus_gain: float = 1.0) -> float:
        """w sum_{k<N} U(x_k, p_hat_k) (eq. 15-16) of a plan, paper units, the neighbours selected
        and masked as ``solve`` does (0 when the consensus is not built)."""
        if not self.consensus:
            return 0.0
        x = np.asarray(x, dtype=float)
        nb, _, act = self._hocbf_params(x[0], neighbours, None, gain=consensus_gain)
        pts = self._nb_xy(nb)[:self.N]
        return consensus_cost(x[:self.N, :2], pts, self.w, self.eps, self.sigma, self._lj_weights(act), self.rho_lin)

    def reset(self) -> None:
        """Forget the previous solution (warm start, fallback)."""
        self._prev, self._prev_contacts, self._lam, self._prev_hist = None, None, None, None
        self._sel = (0, 0, 0, 0)

    def hover_u(self, contacts: np.ndarray) -> np.ndarray:
        """m g shared equally by each stage's stance legs (N, 12)."""
        c = np.asarray(contacts, dtype=float)
        n = np.maximum(c.sum(axis=1, keepdims=True), 1.0)
        u = np.zeros((c.shape[0], N_LEGS, 3))
        u[..., 2] = c * self.model.mass * G0 / n
        return u.reshape(c.shape[0], NU)

    def _project_u(self, u: np.ndarray, contacts: np.ndarray) -> np.ndarray:
        return self.cone.project(u, contacts)

    def _shifted(self) -> tuple[np.ndarray, np.ndarray] | None:
        if self._prev is None:
            return None
        x, u = self._prev.x, self._prev.u
        return np.vstack([x[1:], x[-1:]]), np.vstack([u[1:], u[-1:]])

    def _fallback(self, t0: float, why: str, x0, x_ref, contacts) -> NmpcResult:
        sh = self._shifted()
        c_ok = contacts is not None and np.all(np.isfinite(contacts))
        cont = np.asarray(contacts, dtype=bool) if c_ok else np.ones((self.N, N_LEGS), bool)
        if sh is not None:
            x, u = sh
            u = self._project_u(u, cont)
            src = "shifted previous solution"
        else:
            base = next((v for v in (x0, None if x_ref is None else np.asarray(x_ref)[0])
                         if v is not None and np.all(np.isfinite(v))), np.zeros(NX))
            x = np.tile(np.asarray(base, dtype=float), (self.N + 1, 1))
            u = self.hover_u(cont)
            src = "hover plan (no previous solution)"
        res = NmpcResult(x=x, u=u, status=FALLBACK, solve_ms=(time.perf_counter() - t0) * 1e3, iterations=0,
                         solver=self.solver, message=f"{why}; returned the {src}")
        self._prev = res  # a later fallback keeps shifting
        self._lam, self._prev_hist = None, None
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
        swing = ~contacts
        feet[swing] = 0.0  # never read (zero force), kept finite for the derivatives
        if not np.isfinite(feet).all():
            return None, "non-finite stance foot position"
        # yaw: the reference nearest to the measured yaw (rot_to_zyx wraps to (-pi, pi])
        x_ref[:, _YAW] += _TWO_PI * np.round((x0[_YAW] - x_ref[0, _YAW]) / _TWO_PI)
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
        nb, obs, act = self._hocbf_params(x0, neighbours, obstacles, record=True, margins=margins, gain=gain)
        return (x0, x_ref, contacts, feet, nb, obs, act), ""

    def _hocbf_params(self, x0, neighbours, obstacles, record: bool = False, margins=None, gain: float = 1.0):
        """The range cut and the slots: neighbours (N+1, M, 2) (with ``margins`` (M,), m added to
        d_th per neighbour) and obstacles (M, 2|3), any M, packed for the solver as (neighbours,
        obstacles, active mask). Kept: obstacles whose surface is within ``obstacle_range_m`` of
        x0, neighbours whose predicted COM comes within ``neighbour_range_m``; the nearest fill
        the slots. Unused slots are parked _PARK_M away from x0 and masked (active 0)."""
        N, J, L = self.N, self.n_neighbours, self.n_obstacles
        p0 = np.asarray(x0, dtype=float)[:2]
        nb = np.empty((N + 1, J, 2))
        nb[:] = p0 + _PARK_M
        mrg = np.zeros(J)
        act = np.zeros(2 * J + L)
        nb_used = nb_drop = ob_used = ob_drop = 0
        if neighbours is not None and np.size(neighbours):
            a = np.asarray(neighbours, dtype=float)
            if a.ndim != 3 or a.shape[0] != N + 1 or a.shape[2] != 2 or (J == 0 and a.shape[1]):
                raise ValueError(f"nmpc.solve: neighbours must be ({N + 1}, M, 2) with neighbour slots "
                                 f"(n_neighbours = {J}), got {a.shape}")
            pk = slots.pick(slots.approach_sq(a, p0), self.neighbour_range_m ** 2, J, sort_all=False)
            nb_used, nb_drop = pk.used, pk.dropped
            nb[:, :nb_used] = a[:, pk.idx]
            act[:nb_used] = 1.0
            if margins is not None:
                mg = np.asarray(margins, dtype=float).reshape(-1)
                if mg.shape != (a.shape[1],) or (mg < 0).any():
                    raise ValueError(f"nmpc.solve: neighbour_margins must be ({a.shape[1]},), >= 0 (m), "
                                     f"one per neighbour, got {mg.shape}")
                mrg[:nb_used] = mg[pk.idx]
        obs = np.zeros((3, L))
        obs[:2] = (p0 + _PARK_M)[:, None]
        if obstacles is not None and np.size(obstacles):
            o = np.asarray(obstacles, dtype=float)
            if o.ndim != 2 or o.shape[1] not in (2, 3) or (L == 0 and o.shape[0]):
                raise ValueError(f"nmpc.solve: obstacles must be (M, 2 or 3) with obstacle slots "
                                 f"(n_obstacles = {L}), got {o.shape}")
            o = slots.as_obstacles(o)
            pk = slots.pick(slots.surface_distance(o, p0, hypot=False), self.obstacle_range_m, L, sort_all=False)
            ob_used, ob_drop = pk.used, pk.dropped
            obs[:, :ob_used] = o[pk.idx].T
            act[J:J + ob_used] = 1.0
        act[J + L:] = act[:J] * gain  # the LJ weights
        if record:
            self._sel = (nb_used, nb_drop, ob_used, ob_drop)
        # solver layout: neighbours stage-major (x, y), then margins; obstacles x_1 y_1 ... x_L y_L, r_1 ... r_L
        return np.concatenate([nb.ravel(), mrg]), np.concatenate([obs[:2].T.ravel(), obs[2]]), act

    def _pairs_packed(self, xy: np.ndarray, nb: np.ndarray, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        """h of every slot (N+1, J+L) over COM xy (N+1, 2), from the packed solver inputs."""
        N, J, L = self.N, self.n_neighbours, self.n_obstacles
        pts = self._pts
        pts[:, :J] = nb[:2 * J * (N + 1)].reshape(N + 1, J, 2)
        pts[:, J:] = obs[:2 * L].reshape(L, 2)
        self._off[:J] = self.d_th + nb[2 * J * (N + 1):]
        self._off[J:] = self.d_th + obs[2 * L:]
        d = pts - xy[:, None]
        h = np.sqrt((d * d).sum(axis=2)) - self._off
        h[:, act[:J + L] < 0.5] = _H_PARKED
        return h

    def _psi2_violation(self, x: np.ndarray, nb, obs, act) -> float:
        """max(0, -psi_2) over a plan's HOCBF rows (the formulation's barriers), nonlinear."""
        h = self._pairs_packed(x[:, :2], nb, obs, act)
        if self.formulation == "min":
            h = h.min(axis=1)
        return float(max(0.0, -psi2(h[:-2], h[1:-1], h[2:], self.alpha1, self.alpha2).min()))

    def barrier_pairs(self, x: np.ndarray, neighbours=None, obstacles=None, neighbour_margins=None) -> np.ndarray:
        """h of every slot over a plan x (N+1, 12): (N+1, n_neighbours + n_obstacles), the slots
        filled and masked as ``solve`` does for x0 = x[0] (a masked slot: _H_PARKED)."""
        x = np.asarray(x, dtype=float)
        nb, obs, act = self._hocbf_params(x[0], neighbours, obstacles, margins=neighbour_margins)
        return self._pairs_packed(x[:, :2], nb, obs, act)

    def barrier(self, x: np.ndarray, neighbours=None, obstacles=None, neighbour_margins=None) -> np.ndarray:
        """h(x_k) of a plan x (N+1, 12) (paper eq. 6, Sec. V-A's min form), for the HOCBF's inputs,
        after the range cut (``barrier_pairs``' smallest); (N+1,)."""
        h = self.barrier_pairs(x, neighbours, obstacles, neighbour_margins)
        return h.min(axis=1) if h.shape[1] else np.full(h.shape[0], np.inf)

    def hocbf_values(self, x: np.ndarray, neighbours=None, obstacles=None, neighbour_margins=None) -> np.ndarray:
        """The barriers the problem constrains, over a plan: (N+1, n_h) (``min``: one column)."""
        h = self.barrier_pairs(x, neighbours, obstacles, neighbour_margins)
        return h.min(axis=1, keepdims=True) if self.formulation == "min" else h

    def _guess(self, x0, x_ref, contacts, *, project: bool) -> tuple[np.ndarray, np.ndarray]:
        """The shifted previous solution (yaw moved by whole turns next to x0's), x_0 = x0; at the
        first call the reference and a hover force plan. ``project``: u onto this step's bounds."""
        if self._prev is None:
            x, u = x_ref.copy(), self.hover_u(contacts)
        else:
            px, pu = self._prev.x, self._prev.u
            x = np.empty_like(px)
            x[:-1], x[-1] = px[1:], px[-1]
            u = np.empty_like(pu)
            u[:-1], u[-1] = pu[1:], pu[-1]
            x[:, _YAW] += _TWO_PI * np.round((x0[_YAW] - x[0, _YAW]) / _TWO_PI)
            if project:
                u = self._project_u(u, contacts)
        x[0] = x0
        return x, u

    def solve(self, x0, x_ref, contacts, feet, neighbours=None, obstacles=None, *,
              neighbour_margins=None, consensus_gain: float = 1.0) -> NmpcResult:
        """One NMPC step (see the class doc for the arguments); never raises on non-finite data.
        ``neighbour_margins`` (M,), one per neighbour given (m, >= 0): added to d_th for that
        neighbour (e.g. a margin growing with the age of a stale plan); default 0.
        ``consensus_gain`` in [0, 1] scales the LJ term's w for this step (the planner fades it
        near the agent's goal: ``consensus.goal_fade_m``)."""
        t0 = time.perf_counter()
        args, why = self._check_inputs(x0, x_ref, contacts, feet, neighbours, obstacles, neighbour_margins,
                                       consensus_gain)
        if args is None:
            return self._fallback(t0, why, None, None, None if why.startswith("non-finite contact") else contacts)
        x0, x_ref, contacts = args[:3]
        try:
            if self.solver == "ipopt":
                out = self._solve_ipopt(*args)
            else:
                out = self._solve_rti(*args)
        except RuntimeError as exc:  # CasADi raises on evaluation errors
            return self._fallback(t0, f"{self.solver} raised: {str(exc).splitlines()[0]}", x0, x_ref, contacts)
        x, u, status, iters, defect, msg = out
        if status == FALLBACK or not (np.isfinite(x).all() and np.isfinite(u).all()):
            return self._fallback(t0, msg or f"{self.solver}: non-finite solution", x0, x_ref, contacts)
        if status == MAX_ITER:  # an unconverged iterate is used only if its GRFs are admissible
            worst = max(self.cone.violation(u, contacts).values())
            if worst > ACCEPT_VIOLATION_N:
                return self._fallback(t0, f"{msg}, iterate violates the force constraints by {worst:.3g} N",
                                      x0, x_ref, contacts)
        # its HOCBF is not a reason to reject it: IPOPT-8's iterates miss psi_2 >= 0 by up to ~1e-3 in a
        # head-on, and the shifted-plan fallback in their place cascaded into a collision (measured);
        # the violation is reported instead
        psi2_viol = self._psi2_violation(x, *args[4:7]) if self.hocbf else 0.0
        cost = self.cost(x, u, x_ref)
        if self.consensus:  # eq. 15's w U, with the slots of this solve
            J = self.n_neighbours
            pts = self._nb_xy(args[4])[:self.N]
            cost += consensus_cost(x[:self.N, :2], pts, self.w, self.eps, self.sigma, self._lj_weights(args[6]),
                                   self.rho_lin)
        nu, nd, ou, od = self._sel
        if nd or od:
            cut = f"range cut: {nd} neighbour(s), {od} obstacle(s) in range without a slot"
            msg = f"{msg}; {cut}" if msg else cut
        res = NmpcResult(x=x, u=u, status=status, solve_ms=(time.perf_counter() - t0) * 1e3, iterations=iters,
                         solver=self.solver, cost=cost, defect=defect, message=msg, psi2_violation=psi2_viol,
                         neighbours_used=nu,
                         neighbours_dropped=nd, obstacles_used=ou, obstacles_dropped=od)
        self._prev, self._prev_contacts = res, contacts
        return res

    # -------------------------------------------------------------- sqp_hpipm (RTI)
    def _solve_rti(self, x0, x_ref, contacts, feet, nb, obs, act):
        N, nxa = self.N, self._nxa
        nha = nxa - NX
        xg, ug = self._guess(x0, x_ref, contacts, project=False)
        w0, x0p, xrp, fp, cp, nbp, obp, acp = self._rti_views
        blk = w0[:N * (nxa + NU)].reshape(N, nxa + NU)
        blk[:, :NX], blk[:, nxa:] = xg[:N], ug
        w0[N * (nxa + NU):N * (nxa + NU) + NX] = xg[N]
        if self._hist == "h":  # the h history states: shifted from the last QP (they enter the QP linearly)
            hist = np.zeros((N + 1, nha)) if self._prev_hist is None else np.vstack([self._prev_hist[1:],
                                                                                    self._prev_hist[-1:]])
            blk[:, NX:nxa] = hist[:N]
            w0[-nha:] = hist[N]
        elif self._hist == "p":  # the xy history states: the guess's own previous stages
            pxy = xg[:, :2]
            hist = np.empty((N + 1, 4))
            hist[0, :2] = hist[0, 2:] = hist[1, 2:] = pxy[0]
            hist[1:, :2] = pxy[:-1]
            hist[2:, 2:] = pxy[:-2]
            blk[:, NX:nxa] = hist[:N]
            w0[-4:] = hist[N]
        x0p[:], xrp[:], fp[:], cp[:] = x0, x_ref.ravel(), feet.ravel(), contacts.ravel()
        if self.slots:
            nbp[:], obp[:], acp[:] = nb, obs, act
        out = np.array(self._rti(self._rti_in).nonzeros())
        st = self._rti.stats()  # the MX function reports its conic's stats
        w, defect = out[:self._nw], out[self._nw]
        if self.hocbf and self.formulation == "min" and self._min_resolve and st.get("return_status", -1) in (0, 1):
            # the min form is linearised on the branch (neighbour/obstacle) nearest at the guess; where
            # the solution's nearest differs at some stage, one more SQP iteration about the solution
            xy_g = np.vstack([blk[:, :2], w0[N * (nxa + NU):N * (nxa + NU) + 2][None]])
            bw = w[:N * (nxa + NU)].reshape(N, nxa + NU)
            xy_s = np.vstack([bw[:, :2], w[N * (nxa + NU):N * (nxa + NU) + 2][None]])
            a_g = self._pairs_packed(xy_g, nb, obs, act).argmin(axis=1)
            a_s = self._pairs_packed(xy_s, nb, obs, act).argmin(axis=1)
            if np.any(a_g[1:] != a_s[1:]):
                w0[:] = w
                out = np.array(self._rti(self._rti_in).nonzeros())
                st = self._rti.stats()
                w, defect = out[:self._nw], out[self._nw]
                self.branch_resolves += 1
        blk = w[:N * (nxa + NU)].reshape(N, nxa + NU)
        x = np.empty((N + 1, NX))
        x[:N], x[N] = blk[:, :NX], w[N * (nxa + NU):N * (nxa + NU) + NX]
        u = blk[:, nxa:].copy()
        ret = st.get("return_status", -1)
        iters = int(st.get("iter_count", -1))
        if ret == 0:
            status, msg = OK, ""
        elif ret == 1:  # iteration limit: accepted if its GRFs are admissible (solve checks)
            status, msg = MAX_ITER, "hpipm: iteration limit"
        else:
            why = f"hpipm: return status {ret} ({st.get('unified_return_status', '')})"
            return x, u, FALLBACK, iters, math.nan, why
        if self._hist == "h":
            self._prev_hist = np.vstack([blk[:, NX:nxa], w[-nha:][None]])
        x[0] = x0
        return x, u, status, iters, float(defect), msg

    # ---------------------------------------------------------------- ipopt (paper)
    def _shift_blocks(self, v: np.ndarray, n_stage: int) -> np.ndarray:
        """Shift the N stage blocks of v (N * n_stage, then any tail of HOCBF rows, n_h per stage)
        by one stage."""
        N = self.N
        b = v[:N * n_stage].reshape(N, n_stage)
        out = [b[1:].ravel(), b[-1]]
        tail = v[N * n_stage:]
        if tail.size:
            nh = self.n_h
            out += [tail[nh:], tail[-nh:]]
        return np.concatenate(out)

    def _solve_ipopt(self, x0, x_ref, contacts, feet, nb, obs, act):
        N, blk = self.N, NU + NX
        xg, ug = self._guess(x0, x_ref, contacts, project=True)
        v0 = np.empty((N, blk))
        v0[:, :NU], v0[:, NU:] = ug, xg[1:]
        lb_u, ub_u = self.cone.bounds(contacts)
        lbx = np.full((N, blk), -np.inf)
        ubx = np.full((N, blk), np.inf)
        lbx[:, :NU], ubx[:, :NU] = lb_u, ub_u
        args = dict(x0=v0.ravel(), p=np.concatenate([x0, x_ref.ravel(), feet.ravel(), nb, obs, act]),
                    lbx=lbx.ravel(), ubx=ubx.ravel(), lbg=self._lbg, ubg=self._ubg)
        if self._lam is not None:
            lam_x, lam_g = self._lam
            lam_x = self._shift_blocks(lam_x, blk).reshape(N, blk)
            if self._prev_contacts is not None:  # a leg whose contact flips gets no stale bound multiplier
                old = np.vstack([self._prev_contacts[1:], self._prev_contacts[-1:]])
                flip = np.repeat(old != contacts, 3, axis=1)
                lam_x[:, :NU][flip] = 0.0
            args["lam_x0"] = lam_x.ravel()
            args["lam_g0"] = self._shift_blocks(lam_g, self._ng_stage)
        sol = self._nlp(**args)
        st = self._nlp.stats()
        v = np.asarray(sol["x"]).reshape(N, blk)
        x = np.vstack([x0, v[:, NU:]])
        u = v[:, :NU].copy()
        self._lam = (np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel())
        rs = st.get("return_status", "")
        iters = int(st.get("iter_count", -1))
        g = np.asarray(sol["g"]).ravel()[:N * self._ng_stage].reshape(N, self._ng_stage)
        defect = float(np.max(np.abs(g[:, :NX])))
        if rs in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
            return x, u, OK, iters, defect, ""
        if rs == "Maximum_Iterations_Exceeded":
            return x, u, MAX_ITER, iters, defect, "ipopt: iteration limit"
        return x, u, FALLBACK, iters, defect, f"ipopt: {rs}"
