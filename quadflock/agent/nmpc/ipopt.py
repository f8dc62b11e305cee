"""The paper's solver (Sec. V-A): the NLP of eq. 14 over (u_0, x_1, ..., u_{N-1}, x_N) (240
variables), SX, exact Hessian, IPOPT limited to ``nmpc.ipopt_max_iter`` iterations, warm-started
from the shifted previous solution, primal and dual (lam_x, lam_g)."""
from __future__ import annotations

import casadi as ca
import numpy as np

from ..cbf import psi2
from ..srb import NU, NX, N_LEGS
from .data import FALLBACK, MAX_ITER, OK, NmpcData, RawSolution
from .problem import SrbOcp


class IpoptSolver:
    """IPOPT on ``SrbOcp``, built once. Rows per stage k: dynamics (12), friction cone (4 per
    leg), the bounded trunk-frame accelerations (``accel_max``, 0-2); then the HOCBF's psi_2
    rows, k = 0 .. N-2 (n_h each)."""

    name = "ipopt"

    def __init__(self, problem: SrbOcp):
        self.problem = problem
        pb, N = problem, problem.N
        blk = NU + NX
        sym = pb.symbols()
        X0, XREF, FEET, NB, OBS, ACT = (sym[k] for k in ("x0", "xref", "feet", "nb", "obs", "act"))
        V = ca.SX.sym("v", N * blk)  # u_0 x_1 u_1 ... x_N: the paper's 240 decision variables (x_0 a parameter)
        us = [V[k * blk:k * blk + NU] for k in range(N)]
        xs = [X0] + [V[k * blk + NU:(k + 1) * blk] for k in range(N)]
        g, lbg, ubg = self._rows(xs, us, FEET, NB, OBS, ACT)
        J = pb.objective(xs, us, XREF)
        if pb.consensus:  # eq. 15: + w U, k = 1 .. N-1 (k = 0 is x(t) itself, a constant)
            for k in range(1, N):
                J += pb.consensus_stage(xs[k], NB, ACT, k)
        nlp = {"x": V, "p": ca.vertcat(X0, XREF, FEET, NB, OBS, ACT), "f": J, "g": ca.vertcat(*g)}
        cfg = pb.cfg
        opts = {
            "print_time": False,
            "ipopt": {
                "max_iter": cfg.ipopt_max_iter,
                "print_level": 0,
                "sb": "yes",
                "warm_start_init_point": "yes",
                "warm_start_bound_push": 1e-6,
                "warm_start_mult_bound_push": 1e-6,
                "mu_init": cfg.ipopt_mu_init,
            },
        }
        self.nlp = ca.nlpsol("nmpc_ipopt", "ipopt", nlp, opts)
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)
        # the same rows with the acceleration bound released (``solve(..., released=True)``)
        self._lbg_rel, self._ubg_rel = self._lbg.copy(), self._ubg.copy()
        if pb.accel_max:
            rows = (np.arange(N)[:, None] * self.ng_stage + NX + pb.cone.rows_per_leg * N_LEGS
                    + np.arange(len(pb.accel_max))[None]).ravel()
            self._lbg_rel[rows] = -np.tile(pb.accel_bound(released=True), N)
            self._ubg_rel[rows] = np.tile(pb.accel_bound(released=True), N)

    def _rows(self, xs, us, FEET, NB, OBS, ACT):
        """The constraint rows and their bounds: per stage dynamics then friction cone, then the
        HOCBF (paper eq. 14: psi_2(h_k, h_k+1, h_k+2) >= 0, k = 0 .. N-2, n_h rows each)."""
        pb, N = self.problem, self.problem.N
        n_cone, n_acc = pb.cone.rows_per_leg * N_LEGS, len(pb.accel_max)
        g = []
        for k in range(N):
            g.append(pb.dynamics(xs[k], us[k], FEET[12 * k:12 * (k + 1)]) - xs[k + 1])
            g.append(pb.cone.rows(us[k]))
            if n_acc:
                acc, lb_a, ub_a = pb.accel_rows(us[k], xs[0])
                g.append(acc)
        self.ng_stage = ng_stage = NX + n_cone + n_acc
        lbg = np.zeros((N, ng_stage))
        ubg = np.zeros((N, ng_stage))
        lbg[:, NX:NX + n_cone] = -np.inf
        if n_acc:
            lbg[:, NX + n_cone:], ubg[:, NX + n_cone:] = lb_a, ub_a
        lbg, ubg = list(lbg.ravel()), list(ubg.ravel())
        self.n_cbf_rows = 0
        if pb.hocbf:
            hs = [pb.barriers(xs[k], NB, OBS, ACT, k) for k in range(N + 1)]
            for k in range(N - 1):
                g.append(psi2(hs[k], hs[k + 1], hs[k + 2], pb.alpha1, pb.alpha2))
            self.n_cbf_rows = (N - 1) * pb.n_h
            lbg += [0.0] * self.n_cbf_rows
            ubg += [np.inf] * self.n_cbf_rows
        return g, lbg, ubg

    def create_data(self) -> NmpcData:
        return NmpcData()

    def _shift_blocks(self, v: np.ndarray, n_stage: int) -> np.ndarray:
        """Shift the N stage blocks of v (N * n_stage, then any tail of HOCBF rows, n_h per stage)
        by one stage."""
        N = self.problem.N
        b = v[:N * n_stage].reshape(N, n_stage)
        out = [b[1:].ravel(), b[-1]]
        tail = v[N * n_stage:]
        if tail.size:
            nh = self.problem.n_h
            out += [tail[nh:], tail[-nh:]]
        return np.concatenate(out)

    def _warm_duals(self, data: NmpcData, contacts, args: dict) -> None:
        """The previous multipliers, shifted; a leg whose contact flips gets no stale bound multiplier."""
        N, blk = self.problem.N, NU + NX
        lam_x, lam_g = data.lam
        lam_x = self._shift_blocks(lam_x, blk).reshape(N, blk)
        if data.prev_contacts is not None:
            old = np.vstack([data.prev_contacts[1:], data.prev_contacts[-1:]])
            flip = np.repeat(old != contacts, 3, axis=1)
            lam_x[:, :NU][flip] = 0.0
        args["lam_x0"] = lam_x.ravel()
        args["lam_g0"] = self._shift_blocks(lam_g, self.ng_stage)

    def solve(self, data: NmpcData, x0, x_ref, contacts, feet, nb, obs, act, released: bool = False) -> RawSolution:
        """One IPOPT solve from the shifted previous solution (primal projected onto the cone);
        ``released``: without the acceleration bound."""
        pb, N, blk = self.problem, self.problem.N, NU + NX
        xg, ug = data.guess(pb, x0, x_ref, contacts, project=True)
        v0 = np.empty((N, blk))
        v0[:, :NU], v0[:, NU:] = ug, xg[1:]
        lb_u, ub_u = pb.cone.bounds(contacts)
        lbx = np.full((N, blk), -np.inf)
        ubx = np.full((N, blk), np.inf)
        lbx[:, :NU], ubx[:, :NU] = lb_u, ub_u
        args = dict(x0=v0.ravel(), p=np.concatenate([x0, x_ref.ravel(), feet.ravel(), nb, obs, act]),
                    lbx=lbx.ravel(), ubx=ubx.ravel(), lbg=self._lbg_rel if released else self._lbg,
                    ubg=self._ubg_rel if released else self._ubg)
        if data.lam is not None:
            self._warm_duals(data, contacts, args)
        sol = self.nlp(**args)
        st = self.nlp.stats()
        v = np.asarray(sol["x"]).reshape(N, blk)
        x = np.vstack([x0, v[:, NU:]])
        u = v[:, :NU].copy()
        data.lam = (np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel())
        rs = st.get("return_status", "")
        iters = int(st.get("iter_count", -1))
        g = np.asarray(sol["g"]).ravel()[:N * self.ng_stage].reshape(N, self.ng_stage)
        defect = float(np.max(np.abs(g[:, :NX])))
        if rs in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
            return RawSolution(x, u, OK, iters, defect, "")
        if rs == "Maximum_Iterations_Exceeded":
            return RawSolution(x, u, MAX_ITER, iters, defect, "ipopt: iteration limit")
        return RawSolution(x, u, FALLBACK, iters, defect, f"ipopt: {rs}")
