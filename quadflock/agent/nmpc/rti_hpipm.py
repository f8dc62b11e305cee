"""One SQP real-time iteration per call, its QP solved by HPIPM (not in the paper; DESIGN.md).

The dynamics are linearised about the shifted previous solution (x_0 replaced by the measured
state); the tracking cost is quadratic, so its Hessian is exact and constant (the consensus
term adds the PSD part of its xy Hessian, ``consensus.convexified_hessian``); the cone rows are
linear. The QP keeps the stage-wise OCP structure (variables z_0 u_0 z_1 ... z_N, rows gap_0
cone_0 gap_1 ...) and is solved by HPIPM (Riccati-based interior point), called directly
(``nmpc.hpipm_interface: direct``, the default; hpipm_ocp.py: the stage blocks from one SX
function, and per force schedule a smaller QP with only the stance legs' forces and the rows that
read them or the state: a swing leg's forces are boxed to 0, so it is the same QP, with 6 inputs a
trot stage instead of 12) or through CasADi's ``conic`` (``casadi``: linearisation, QP and the
nonlinear defect check in one CasADi function). The HOCBF rows (eq. 13) are made stage-wise by an
exact state augmentation, the smaller of: ``h`` (min form: z = (x, h_-1, h_-2)) or ``p``
(per_pair: z carries the COM xy of x_k-1 and x_k-2).
docs/notes/nmpc.md has the measurements behind these choices.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ...common.contact import LINEAR_SHAPES
from ..cbf import psi2
from ..srb import NU, NX, N_LEGS
from .data import FALLBACK, MAX_ITER, OK, NmpcData, RawSolution
from .hpipm_ocp import STATUS, HpipmLayout, HpipmOcp, Reduction, reduce
from .problem import SrbOcp

PSI2_ROW_SCALE = 100.0  # the QP row is 100 psi_2 >= 0 (exact; psi_2 ~ 1e-3 m is small for the IPM)
REDUCTIONS_KEPT = 64  # direct interface: force schedules whose HPIPM structures are kept (~0.5 MB each;
# a trot period and the stand are 37, an eval episode meets ~45)


class RtiHpipmSolver:
    """SQP-RTI + HPIPM on ``SrbOcp``, built once (``nmpc.hpipm_*`` options)."""

    name = "sqp_hpipm"

    def __init__(self, problem: SrbOcp):
        self.problem = pb = problem
        if pb.cone.shape not in LINEAR_SHAPES:
            raise ValueError(f"nmpc: sqp_hpipm takes the linear cones ({', '.join(LINEAR_SHAPES)}), not "
                             f"contact.nmpc_cone={pb.cone.shape!r}: linearised about a leg entering stance "
                             f"(f_t = 0) the circular cone's row bounds no tangential force; run it with "
                             f"nmpc.solver=ipopt")
        self.min_resolve = pb.cfg.hpipm_min_resolve
        nh = pb.n_h
        # the state carries h(x_k-1), h(x_k-2) of each barrier (2 n_h states; min form) or the COM xy
        # of x_k-1, x_k-2 (4 states whatever the number of barriers; per_pair)
        self.hist = "" if not pb.hocbf else ("h" if 2 * nh < 4 else "p")
        self.nxa = nxa = NX + {"": 0, "h": 2 * nh, "p": 4}[self.hist]
        self.nw = nw = nxa * (pb.N + 1) + NU * pb.N  # z_0 u_0 z_1 u_1 ... z_N
        sym = pb.symbols()
        # the acceleration rows' bounds, a per-call parameter (released where the HOCBF needs more)
        sym["amax"] = self._amax = ca.SX.sym("amax", len(pb.accel_max))
        W = ca.SX.sym("w", nw)
        G, ng = self._rows(W, sym)
        A = ca.jacobian(G, W)
        b = ca.mtimes(A, W) - G  # G(w) ~ G(wbar) + A (w - wbar)  =>  A w in [lbg + b, ubg + b]
        lba, uba = ca.vertcat(*self._lbg) + b, ca.vertcat(*self._ubg) + b
        H_qp, gq = self._cost(W, sym)
        lbx, ubx = self._bounds(W, sym)
        args = [W] + [sym[k] for k in ("x0", "xref", "feet", "contacts", "nb", "obs", "act", "amax")]
        self.qp_data = ca.Function("qp_data", args, [H_qp, gq, A, lba, uba, lbx, ubx])
        self.interface = pb.cfg.hpipm_interface
        if self.interface == "direct":
            self._direct(W, sym, (H_qp, gq, A, lba, uba, lbx, ubx), ng)
        else:
            self._conic(H_qp, A, ng)
        self._packed_function(sym)

    def _stage_views(self, W):
        pb, nxa = self.problem, self.nxa
        zs = [W[k * (nxa + NU):k * (nxa + NU) + nxa] for k in range(pb.N + 1)]
        us = [W[k * (nxa + NU) + nxa:(k + 1) * (nxa + NU)] for k in range(pb.N)]
        return zs, us, [z[:NX] for z in zs]

    def _cbf_row(self, k, zs, hs, sym, rows, lbg, ubg):
        """psi_2 >= 0 on stage k alone: (h(x_k-2), h(x_k-1)) from the state, h(x_k) from x_k."""
        pb, nh = self.problem, self.problem.n_h
        NB, OBS, ACT = sym["nb"], sym["obs"], sym["act"]
        if self.hist == "h":
            h1, h2 = zs[k][NX:NX + nh], zs[k][NX + nh:NX + 2 * nh]
        else:
            h1 = pb.barriers(zs[k][NX:NX + 2], NB, OBS, ACT, k - 1)
            h2 = pb.barriers(zs[k][NX + 2:NX + 4], NB, OBS, ACT, k - 2)
        rows.append(PSI2_ROW_SCALE * psi2(h2, h1, hs[k], pb.alpha1, pb.alpha2))
        lbg.append(ca.DM.zeros(nh))
        ubg.append(ca.inf * ca.DM.ones(nh))

    def _rows(self, W, sym):
        """Per stage: the augmented dynamics gap, the cone rows, the acceleration rows (if bounded),
        the HOCBF row of stage k (k >= 2);
        the defect function; returns (G, ng per stage)."""
        pb, N, nh, nxa = self.problem, self.problem.N, self.problem.n_h, self.nxa
        FEET, NB, OBS, ACT = sym["feet"], sym["nb"], sym["obs"], sym["act"]
        zs, us, xs = self._stage_views(W)
        self._hs = hs = [pb.barriers(xs[k], NB, OBS, ACT, k) for k in range(N + 1)] if pb.hocbf else None
        rows, lbg, ubg, ng, gaps = [], [], [], [], []
        for k in range(N):
            gap = pb.dynamics(xs[k], us[k], FEET[12 * k:12 * (k + 1)]) - xs[k + 1]
            gaps.append(gap)
            if self.hist == "h":  # z_k+1 = (x_k+1, h(x_k), h(x_k-1))
                gap = ca.vertcat(gap, hs[k] - zs[k + 1][NX:NX + nh], zs[k][NX:NX + nh] - zs[k + 1][NX + nh:])
            elif self.hist == "p":  # z_k+1 = (x_k+1, p_xy(x_k), p_xy(x_k-1)): linear, exact
                gap = ca.vertcat(gap, xs[k][:2] - zs[k + 1][NX:NX + 2], zs[k][NX:NX + 2] - zs[k + 1][NX + 2:])
            rows.append(gap)
            lbg.append(ca.DM.zeros(nxa))
            ubg.append(ca.DM.zeros(nxa))
            rows.append(pb.cone.rows(us[k]))
            n_cone = pb.cone.rows_per_leg * N_LEGS
            lbg.append(-ca.inf * ca.DM.ones(n_cone))
            ubg.append(ca.DM.zeros(n_cone))
            ng.append(n_cone)
            if pb.accel_max:  # stage k's trunk-frame acceleration rows (linear in u_k; x0 a parameter)
                acc, lb_a, ub_a = pb.accel_rows(us[k], sym["x0"], sym["amax"])
                rows.append(acc)
                lbg.append(lb_a)
                ubg.append(ub_a)
                ng[-1] += len(pb.accel_max)
            if pb.hocbf and k >= 2:  # the paper's constraint k-2 (k-2 = 0 .. N-2)
                self._cbf_row(k, zs, hs, sym, rows, lbg, ubg)
                ng[-1] += nh
        ng.append(0)
        if pb.hocbf and N >= 2:
            self._cbf_row(N, zs, hs, sym, rows, lbg, ubg)
            ng[-1] = nh
        self.defect_fn = ca.Function("defect", [W, FEET], [ca.mmax(ca.fabs(ca.vertcat(*gaps)))])
        self._lbg, self._ubg = lbg, ubg
        return ca.vertcat(*rows), ng

    def _cost(self, W, sym):
        """The QP's Hessian and linear term about the linearisation point: the tracking cost's
        exact (constant) Hessian, plus the LJ term's exact gradient and PSD xy Hessian."""
        pb, N, nxa = self.problem, self.problem.N, self.nxa
        NB, ACT = sym["nb"], sym["act"]
        zs, us, xs = self._stage_views(W)
        J = pb.objective(xs, us, sym["xref"])
        H, grad = ca.hessian(J, W)
        if ca.depends_on(H, ca.vertcat(W, sym["xref"])):  # pragma: no cover - the tracking cost is quadratic
            raise RuntimeError("nmpc: the RTI path needs a quadratic tracking cost; this one is not")
        self.H = H_dm = ca.DM(ca.evalf(H))
        if pb.consensus:
            # eq. 15's LJ term, k = 1 .. N-1: exact gradient, PSD part of its xy Hessian
            H_lj = ca.SX(self.nw, self.nw)
            for k in range(1, N):
                i = k * (nxa + NU)  # x_k's p_x in w
                J += pb.consensus_stage(xs[k], NB, ACT, k)
                H_lj[i:i + 2, i:i + 2] = pb.consensus_hessian(xs[k], NB, ACT, k)
            grad = ca.gradient(J, W)
            H_qp = ca.SX(H_dm) + H_lj  # sparsity: tracking's diagonal and the xy blocks
        else:
            H_qp = ca.SX(H_dm)
        return H_qp, grad - ca.mtimes(H_qp, W)  # J ~ 1/2 w'Hw + gq'w + const about the linearisation point

    def _bounds(self, W, sym):
        """z_0 fixed (x0 and, for the HOCBF, h(x0) or p_xy(x0) twice: never read by a constraint),
        stance/swing force boxes from the schedule, states free."""
        pb, N, nxa, hs = self.problem, self.problem.N, self.nxa, self._hs
        X0, C = sym["x0"], sym["contacts"]
        z0 = {"": X0, "h": ca.vertcat(X0, hs[0], hs[0]) if pb.hocbf else X0,
              "p": ca.vertcat(X0, X0[:2], X0[:2])}[self.hist]
        z0 = ca.substitute(z0, W, ca.vertcat(X0, ca.DM.zeros(self.nw - NX)))  # h(x_0) from the measured x0
        lbx, ubx = [z0], [z0]
        per_lb, per_ub = pb.cone.stage_limits()
        for k in range(N):
            c = ca.vertcat(*[C[N_LEGS * k + i] for i in range(N_LEGS) for _ in range(3)])
            lbx.append(-c * ca.DM(per_lb))
            ubx.append(c * ca.DM(per_ub))
            lbx.append(-ca.inf * ca.DM.ones(nxa))
            ubx.append(ca.inf * ca.DM.ones(nxa))
        return ca.vertcat(*lbx), ca.vertcat(*ubx)

    def _conic(self, H_qp, A, ng) -> None:
        cfg, N = self.problem.cfg, self.problem.N
        nx = [self.nxa] * (N + 1)
        nu = [NU] * N + [0]  # CasADi 3.8: length N+1, trailing 0 (DESIGN.md)
        self.qp = ca.conic("nmpc_qp", "hpipm", {"h": H_qp.sparsity(), "a": A.sparsity()}, {
            "N": N, "nx": nx, "nu": nu, "ng": ng,
            "inf": cfg.hpipm_inf,
            "error_on_fail": False,
            "hpipm": {"mode": cfg.hpipm_mode, "iter_max": cfg.hpipm_iter_max, "mu0": cfg.hpipm_mu0,
                      "res_g_max": cfg.hpipm_tol, "res_b_max": cfg.hpipm_tol,
                      "res_d_max": cfg.hpipm_tol, "res_m_max": cfg.hpipm_tol,
                      "warm_start": int(cfg.hpipm_warm_start)},
        })
        self._n_rows = A.size1()

    def _packed_function(self, sym) -> None:
        """One call per step: linearise, solve the QP, check the nonlinear defect, over one packed
        input and one packed output vector (CasADi's numpy <-> DM conversion costs ~15 us per
        argument, more than the linearisation itself)."""
        pb, N, nw = self.problem, self.problem.N, self.nw
        sizes = [nw, NX, NX * (N + 1), 12 * N, N_LEGS * N, sym["nb"].numel(), sym["obs"].numel(),
                 sym["act"].numel(), sym["amax"].numel()]
        self._rti_in = np.empty(sum(sizes))
        # views into the packed input: w, x0, x_ref, feet, contacts, neighbours, obstacles, active,
        # the acceleration bounds
        self._views = np.split(self._rti_in, np.cumsum(sizes)[:-1])
        self._amax_on = pb.accel_bound()
        self._amax_off = pb.accel_bound(released=True)
        if self.interface == "direct":
            self._direct_buffers(sizes)
            return
        PIN = ca.MX.sym("p", sum(sizes))
        Wm, X0m, XREFm, FEETm, Cm, NBm, OBSm, ACTm, AMm = ca.vertsplit(PIN, list(np.cumsum([0] + sizes)))
        H_m, gq_m, A_m, lba_m, uba_m, lbx_m, ubx_m = self.qp_data(Wm, X0m, XREFm, FEETm, Cm, NBm, OBSm, ACTm, AMm)
        if not pb.consensus:
            H_m = ca.MX(self.H)  # constant: no Hessian evaluation per call
        sol = self.qp(h=H_m, g=gq_m, a=A_m, lba=lba_m, uba=uba_m, lbx=lbx_m, ubx=ubx_m, x0=Wm,
                      lam_x0=ca.MX.zeros(nw), lam_a0=ca.MX.zeros(self._n_rows))
        defect = self.defect_fn(sol["x"], FEETm)
        # every output of the conic is wired out: CasADi 3.8's HPIPM interface writes lam_a, lam_x and
        # cost without checking for a null output pointer (a segfault inside an MX graph otherwise)
        # (summed into one number, never read: their buffers only need to exist)
        out = ca.vertcat(sol["x"], defect, sol["cost"] + ca.sum1(sol["lam_a"]) + ca.sum1(sol["lam_x"]))
        self.rti = ca.Function("nmpc_rti", [PIN], [out])

    def _direct(self, W, sym, qp, ng) -> None:
        """The QP in HPIPM's stage form (``HpipmLayout``) as one SX function of the packed input:
        A_k, B_k, b_k from the linearised gap rows (their z_k+1 block is -I), 0.5 H's and 0.5 g's
        stage blocks (CasADi's conic does the same: HPIPM's cost lacks the factor 2 of 1/2 w'Hw,
        the same minimiser), the boxes of z_0 and u_k, C_k, D_k and the row bounds of the other
        rows (a side that is not there: +-``hpipm_inf``, as through CasADi). Also which legs'
        forces each general row reads and whether it reads the state (``_row_legs``,
        ``_row_state``), from A's sparsity: the stage reductions are made from them."""
        pb, N, nxa, cfg = self.problem, self.problem.N, self.nxa, self.problem.cfg
        H, gq, A, lba, uba, lbx, ubx = qp
        nx, nu = [nxa] * (N + 1), [NU] * N + [0]
        nbx, nbu = [nxa] + [0] * N, [NU] * N + [0]
        self.layout = L = HpipmLayout.build(nx, nu, nbx, nbu, ng)
        col = [k * (nxa + NU) for k in range(N + 1)]  # z_k's first column in w
        row, r = [], 0  # stage k's first general row in G (after its gap rows)
        for k in range(N + 1):
            r += nxa if k < N else 0
            row.append(r)
            r += ng[k]
        inf = cfg.hpipm_inf
        out, nnz_a, nnz_h = [], 0, 0

        def blk(M, r0, r1, c0, c1):
            sub = M[r0:r1, c0:c1]
            return ca.vec(ca.densify(sub)), sub.nnz()
        a_rows, a_cols = (np.asarray(v) for v in A.sparsity().get_triplet())
        self._row_legs, self._row_state = [], []
        for k in range(N + 1):
            z0, z1 = col[k], col[k] + nxa
            u0, u1 = z1, z1 + nu[k]
            if k < N:
                g0 = row[k] - nxa  # the gap rows of stage k
                a, na = blk(A, g0, g0 + nxa, z0, z1)
                b_, nb = blk(A, g0, g0 + nxa, u0, u1)
                eye = A[g0:g0 + nxa, col[k + 1]:col[k + 1] + nxa]
                if not (eye.is_constant() and np.array_equal(np.array(ca.evalf(ca.densify(eye))), -np.eye(nxa))):
                    raise RuntimeError("nmpc: the direct HPIPM path needs gap rows f(z_k, u_k) - z_k+1")
                nnz_a += na + nb + nxa
                out += [a, b_, -lba[g0:g0 + nxa]]  # gap rows are equalities: A w = lba (= uba)
            for (r0, r1, c0, c1) in ((z0, z1, z0, z1), (u0, u1, z0, z1), (u0, u1, u0, u1)):
                v, n = blk(H, r0, r1, c0, c1)
                out.append(0.5 * v)
                nnz_h += n * (2 if (r0, c0) == (u0, z0) else 1)
            out += [0.5 * gq[z0:z1], 0.5 * gq[u0:u1]]
            if nbx[k]:
                out += [lbx[z0:z1], ubx[z0:z1]]
            if nbu[k]:
                out += [lbx[u0:u1], ubx[u0:u1]]
            g0, g1 = row[k], row[k] + ng[k]
            c, nc = blk(A, g0, g1, z0, z1)
            d, nd = blk(A, g0, g1, u0, u1)
            nnz_a += nc + nd
            out += [c, d, ca.fmax(lba[g0:g1], -inf), ca.fmin(uba[g0:g1], inf)]
            legs = np.zeros((ng[k], N_LEGS), dtype=bool)
            state = np.zeros(ng[k], dtype=bool)
            here = (a_rows >= g0) & (a_rows < g1)
            for rr, cc in zip(a_rows[here] - g0, a_cols[here]):
                if z0 <= cc < z1:
                    state[rr] = True
                elif u0 <= cc < u1:
                    legs[rr, (cc - u0) // 3] = True
            self._row_legs.append(legs)
            self._row_state.append(state)
        if nnz_a != A.nnz() or nnz_h != H.nnz():  # pragma: no cover - the stage structure is the build's
            raise RuntimeError(f"nmpc: the QP is not stage-wise (A {nnz_a} of {A.nnz()}, H {nnz_h} of {H.nnz()} "
                               f"non-zeros in the stage blocks)")
        flat = ca.vertcat(*out)
        assert flat.numel() == L.size
        args = [W] + [sym[k] for k in ("x0", "xref", "feet", "contacts", "nb", "obs", "act", "amax")]
        self._blocks_sx = (args, flat)
        self._data = np.zeros(L.size)  # the full QP's stage blocks, evaluated in place each step
        self._sol = np.zeros(sum(L.nx) + sum(L.nu))  # the full QP's primal answer (w's order)
        self._warm = cfg.hpipm_warm_start
        self._reduced: dict[bytes, tuple[HpipmOcp, Reduction]] = {}
        self._stage_gathers: dict = {}  # reduce's per-stage segments (at most N + 1 stages x 16 stance sets)
        self.reductions_built = 0

    def _direct_buffers(self, sizes) -> None:
        """The direct path's two CasADi functions, evaluated in place (``Function.buffer``: no
        numpy <-> DM conversion): the stage blocks from the packed input into the full data
        buffer, and the nonlinear defect of the solution."""
        args, flat = self._blocks_sx
        PIN = ca.SX.sym("p", sum(sizes))
        parts = ca.vertsplit(PIN, list(np.cumsum([0] + sizes)))
        fn = ca.Function("nmpc_qp_blocks", args, [flat])
        self.qp_blocks = ca.Function("nmpc_qp_blocks_packed", [PIN], [fn(*parts)])
        self._blocks_buf, self._blocks_eval = self.qp_blocks.buffer()
        self._blocks_buf.set_arg(0, memoryview(self._rti_in))
        self._blocks_buf.set_res(0, memoryview(self._data))
        self._defect_out = np.zeros(1)
        self._feet_view = self._views[3]
        self._defect_buf, self._defect_eval = self.defect_fn.buffer()
        self._defect_buf.set_arg(0, memoryview(self._sol))
        self._defect_buf.set_arg(1, memoryview(self._feet_view))
        self._defect_buf.set_res(0, memoryview(self._defect_out))
        del self._blocks_sx

    def prepare(self, schedules) -> int:
        """The direct interface's structures for each force schedule ((N, 4) each) built now
        (``_reduction``); the CasADi path has none. Returns how many were new."""
        if self.interface != "direct":
            return 0
        before = self.reductions_built
        for c in schedules:
            self._reduction(np.asarray(c, dtype=float).ravel())
        return self.reductions_built - before

    def _reduction(self, contacts: np.ndarray) -> tuple[HpipmOcp, Reduction]:
        """The QP of this force schedule ((N, 4), 1 where a leg may push), its HPIPM structures
        built on first use: each stage keeps its stance legs' forces (a swing leg's are boxed to
        0) and the rows that read a kept force or the state (a swing leg's cone rows go).
        At most ``REDUCTIONS_KEPT`` schedules are kept (the oldest goes first)."""
        key = contacts.tobytes()
        hit = self._reduced.get(key)
        if hit is not None:
            return hit
        N, cfg = self.problem.N, self.problem.cfg
        stance = contacts.reshape(N, N_LEGS) > 0.5
        keep_u = [np.flatnonzero(np.repeat(stance[k], 3)) for k in range(N)]
        keep_g = [np.flatnonzero(self._row_state[k] | (self._row_legs[k] & (stance[k] if k < N else False)).any(axis=1))
                  for k in range(N + 1)]
        red = reduce(self.layout, keep_u, keep_g, self._stage_gathers)
        lay = red.layout
        hp = HpipmOcp(lay, [np.arange(n) for n in lay.nbx], [np.arange(n) for n in lay.nbu], mode=cfg.hpipm_mode,
                      iter_max=cfg.hpipm_iter_max, mu0=cfg.hpipm_mu0, tol=cfg.hpipm_tol,
                      warm_start=cfg.hpipm_warm_start)
        if len(self._reduced) >= REDUCTIONS_KEPT:
            del self._reduced[next(iter(self._reduced))]
        self._reduced[key] = (hp, red)
        self.reductions_built += 1
        return hp, red

    def _step(self):
        """One SQP iteration about the packed input's w: (w, stats, defect)."""
        if self.interface == "direct":
            self._blocks_eval()
            hp, red = self._reduction(self._views[4])
            np.take(self._data, red.gather, out=hp.data)
            if self._warm:
                np.take(self._views[0], red.keep_w, out=hp.solution)
            status, iters = hp.solve(hp.solution if self._warm else None)
            sol = self._sol
            sol.fill(0.0)  # the forces left out are the swing legs': boxed to 0
            sol[red.keep_w] = hp.solution
            self._defect_eval()
            st = {"return_status": status, "iter_count": iters, "unified_return_status": STATUS.get(status, "")}
            return sol.copy(), st, float(self._defect_out[0])
        out = np.array(self.rti(self._rti_in).nonzeros())
        st = self.rti.stats()  # the MX function reports its conic's stats
        return out[:self.nw], st, out[self.nw]

    def create_data(self) -> NmpcData:
        return NmpcData()

    # ------------------------------------------------------------------ solve
    def _fill_guess(self, data: NmpcData, xg, ug) -> None:
        """The linearisation point into the packed input: the guess, and the history states
        (``h``: shifted from the last QP, they enter the QP linearly; ``p``: the guess's own
        previous stages)."""
        N, nxa = self.problem.N, self.nxa
        nha = nxa - NX
        w0 = self._views[0]
        blk = w0[:N * (nxa + NU)].reshape(N, nxa + NU)
        blk[:, :NX], blk[:, nxa:] = xg[:N], ug
        w0[N * (nxa + NU):N * (nxa + NU) + NX] = xg[N]
        if self.hist == "h":
            hist = np.zeros((N + 1, nha)) if data.prev_hist is None else np.vstack([data.prev_hist[1:],
                                                                                    data.prev_hist[-1:]])
            blk[:, NX:nxa] = hist[:N]
            w0[-nha:] = hist[N]
        elif self.hist == "p":
            pxy = xg[:, :2]
            hist = np.empty((N + 1, 4))
            hist[0, :2] = hist[0, 2:] = hist[1, 2:] = pxy[0]
            hist[1:, :2] = pxy[:-1]
            hist[2:, 2:] = pxy[:-2]
            blk[:, NX:nxa] = hist[:N]
            w0[-4:] = hist[N]

    def _xy(self, w) -> np.ndarray:
        """The COM xy (N+1, 2) of a packed primal w."""
        N, nxa = self.problem.N, self.nxa
        bw = w[:N * (nxa + NU)].reshape(N, nxa + NU)
        return np.vstack([bw[:, :2], w[N * (nxa + NU):N * (nxa + NU) + 2][None]])

    def _resolve_branch(self, data: NmpcData, w, st, defect, team):
        """The min form is linearised on the branch (neighbour/obstacle) nearest at the guess; where
        the solution's nearest differs at some stage, one more SQP iteration about the solution."""
        pb, w0 = self.problem, self._views[0]
        a_g = pb.pairs_packed(self._xy(w0), *team).argmin(axis=1)
        a_s = pb.pairs_packed(self._xy(w), *team).argmin(axis=1)
        if np.any(a_g[1:] != a_s[1:]):
            w0[:] = w
            w, st, defect = self._step()
            data.branch_resolves += 1
        return w, st, defect

    def solve(self, data: NmpcData, x0, x_ref, contacts, feet, nb, obs, act, released: bool = False) -> RawSolution:
        """One SQP-RTI step about the shifted previous solution; ``released``: without the
        acceleration bound."""
        pb, N, nxa = self.problem, self.problem.N, self.nxa
        xg, ug = data.guess(pb, x0, x_ref, contacts, project=False)
        self._fill_guess(data, xg, ug)
        _, x0p, xrp, fp, cp, nbp, obp, acp, amp = self._views
        x0p[:], xrp[:], fp[:], cp[:] = x0, x_ref.ravel(), feet.ravel(), contacts.ravel()
        amp[:] = self._amax_off if released else self._amax_on
        if pb.slots:
            nbp[:], obp[:], acp[:] = nb, obs, act
        w, st, defect = self._step()
        if pb.hocbf and pb.formulation == "min" and self.min_resolve and st.get("return_status", -1) in (0, 1):
            w, st, defect = self._resolve_branch(data, w, st, defect, (nb, obs, act))
        blk = w[:N * (nxa + NU)].reshape(N, nxa + NU)
        x = np.empty((N + 1, NX))
        x[:N], x[N] = blk[:, :NX], w[N * (nxa + NU):N * (nxa + NU) + NX]
        u = blk[:, nxa:].copy()
        ret = st.get("return_status", -1)
        iters = int(st.get("iter_count", -1))
        if ret == 0:
            status, msg = OK, ""
        elif ret == 1:  # iteration limit: accepted if its GRFs are admissible (the facade checks)
            status, msg = MAX_ITER, "hpipm: iteration limit"
        else:
            why = f"hpipm: return status {ret} ({st.get('unified_return_status', '')})"
            return RawSolution(x, u, FALLBACK, iters, math.nan, why)
        if self.hist == "h":
            data.prev_hist = np.vstack([blk[:, NX:nxa], w[-(nxa - NX):][None]])
        x[0] = x0
        return RawSolution(x, u, status, iters, float(defect), msg)
