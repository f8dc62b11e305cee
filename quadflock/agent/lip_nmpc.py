"""The ``euclid_lip`` baseline (paper Sec. V-C): a DNMPC on the linear inverted pendulum (LIP)
template with Euclidean distance constraints imposed directly over the horizon — the
authors' earlier DNMPC (Basit_ASME), against which the paper's HOCBF-DNMPC is compared.

Template (Kajita's LIP, COM at the constant height ``h`` above the ground, xy only)::

    p_ddot = g / h (p - p_cop),     p_cop = sum_l lambda_l foot_l,   lambda_l >= 0, sum_l lambda_l = 1

The input is the COP, written as convex weights ``lambda`` (4 per stage, FL FR RL RR) over the
stage's stance feet (a swing leg's weight is 0): the COP stays inside the stance support
polygon exactly (a trot's diagonal segment, a stand's quadrilateral), linearly in the
decision variables. The weights are also the vertical-load split: the GRF of leg l is
``lambda_l m (a_x, a_y, g)`` (``lip_grfs``), whose total is m (a, g) and whose moment about
the COM vanishes exactly when the feet are ``h`` below the COM (the LIP's own assumption; on
uneven ground a damped least-squares correction balances it, ``balance_moments``). Friction:
|a_x|, |a_y| <= mu g (each leg's force is then in the pyramid). The dynamics are exact
(zero-order hold of the COP over Ts: ``lip_discrete``); the NLP is posed by multiple
shooting over (s_k, lambda_k), s = (p, v) (sparse: its evaluations cost a quarter of the
single-shooting form's, measured).

Problem (N = ``baselines.euclid_lip.horizon`` stages of ``nmpc.ts_s``)::

    min  sum_{k=1}^{N-1} ||p_k - p_ref_k||_Qp^2 + ||v_k - v_ref_k||_Qv^2 + (P-weighted at N)
         + sum_{k=0}^{N-1} r_acc ||a_k||^2 + r_lambda ||lambda_k||^2
    s.t. LIP dynamics, COP in the stance support, friction,
         ||p_k - p_hat_j,k|| >= d_th + margin_j     k = 1..N, every neighbour slot (OSDCP predictions)
         ||p_k - o_l|| >= d_th + r_l                k = 1..N, every obstacle slot (r_l = 0: hocbf.obstacle_radius false)

(squared, so smooth). The range cut and fixed nearest-first slots of ``slots.py`` (same
``hocbf`` ranges and slot counts as the SRB NMPC): the problem is built once, every changing quantity is a
parameter, unused slots are masked. IPOPT, warm-started from the shifted previous solution
(primal and dual).

Its output is an SRB-shaped plan for the same WBC (``NmpcResult``): states (N+1, 12) with the
LIP's COM xy and velocity, the reference's height, level trunk, the reference's yaw and yaw
rate; GRFs (N, 12) as above. A solver failure with a finite iterate gives that iterate's
weights (projected onto the simplex of the stance legs) rolled out through the exact LIP,
status ``FALLBACK`` (its collision constraints may then be violated: ``distance_violation``
says by how much); a non-finite answer gives the previous plan shifted.
"""
from __future__ import annotations

import math
import time

import casadi as ca
import numpy as np

from ..common.a1 import SrbParams
from ..common.config import RobotConfig
from . import slots
from .nmpc import FALLBACK, MAX_ITER, OK, NmpcResult, PlanEvaluation
from .srb import G0, NX, N_LEGS

_YAW = 8
_TWO_PI = 2.0 * np.pi
SOLVER = "ipopt_lip"
_STATUS = {"Solve_Succeeded": (OK, ""), "Solved_To_Acceptable_Level": (OK, ""),
           "Maximum_Iterations_Exceeded": (MAX_ITER, "ipopt: iteration limit")}  # IPOPT return status -> ours


# --------------------------------------------------------------------------- LIP maths
def lip_omega(height: float, g: float = G0) -> float:
    """The LIP's natural frequency sqrt(g / h) (1/s)."""
    return math.sqrt(g / height)


def lip_acceleration(p, cop, height: float, g: float = G0):
    """p_ddot = g / h (p - p_cop): numpy arrays or CasADi symbols alike."""
    return (g / height) * (p - cop)


def lip_discrete(height: float, dt: float, g: float = G0) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of one axis, state (p, v), input p_cop held over dt:
    (p, v)_{k+1} = A (p, v)_k + B p_cop_k."""
    w = lip_omega(height, g)
    ch, sh = math.cosh(w * dt), math.sinh(w * dt)
    A = np.array([[ch, sh / w], [w * sh, ch]])
    B = np.array([1.0 - ch, -w * sh])
    return A, B


def lip_step(p, v, cop, height: float, dt: float, g: float = G0):
    """One exact LIP step of both axes: (p, v) at k+1 from (p, v, p_cop) at k (arrays (..., 2)
    or CasADi 2-vectors)."""
    A, B = lip_discrete(height, dt, g)
    return A[0, 0] * p + A[0, 1] * v + B[0] * cop, A[1, 0] * p + A[1, 1] * v + B[1] * cop


def lip_rollout(p0, v0, cops, height: float, dt: float, g: float = G0) -> tuple[np.ndarray, np.ndarray]:
    """COM xy positions and velocities (N+1, 2) from (p0, v0) under the COPs (N, 2)."""
    cops = np.asarray(cops, float)
    p = np.empty((len(cops) + 1, 2))
    v = np.empty_like(p)
    p[0], v[0] = p0, v0
    for k, c in enumerate(cops):
        p[k + 1], v[k + 1] = lip_step(p[k], v[k], c, height, dt, g)
    return p, v


def cop_from_weights(lam, feet_xy):
    """The COP sum_l lambda_l foot_l: lam (..., 4), feet_xy (..., 4, 2) -> (..., 2)."""
    return np.einsum("...l,...lj->...j", np.asarray(lam, float), np.asarray(feet_xy, float))


def project_weights(lam, contacts) -> np.ndarray:
    """Weights (N, 4) onto the simplex of each stage's stance legs (clipped at 0, swing legs 0,
    renormalised; a stage with all weights 0 gets an even split)."""
    lam = np.clip(np.asarray(lam, float), 0.0, None) * np.asarray(contacts, float)
    s = lam.sum(axis=1, keepdims=True)
    even = np.asarray(contacts, float) / np.maximum(np.asarray(contacts, float).sum(axis=1, keepdims=True), 1.0)
    return np.where(s > 1e-9, lam / np.where(s > 1e-9, s, 1.0), even)


def lip_grfs(lam, acc_xy, mass: float, g: float = G0) -> np.ndarray:
    """GRFs (12,) consistent with the LIP: leg l carries lambda_l of the total m (a_x, a_y, g)."""
    lam = np.asarray(lam, float)
    total = mass * np.array([acc_xy[0], acc_xy[1], g])
    return (lam[:, None] * total[None, :]).reshape(12)


def _skew(r: np.ndarray) -> np.ndarray:
    """[r]x of (..., 3) vectors: (..., 3, 3)."""
    S = np.zeros(r.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -r[..., 2], r[..., 1], -r[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = r[..., 2], -r[..., 1], r[..., 0]
    return S


def com_moment(f, feet, com) -> np.ndarray:
    """Moment about the COM of the GRFs f (..., 4, 3) at the contact points feet (..., 4, 3)."""
    f, feet = np.asarray(f, float), np.asarray(feet, float)
    f = f.reshape(f.shape[:-1] + (4, 3)) if f.shape[-1] == 12 else f
    r = feet - np.asarray(com, float)[..., None, :]
    return (_skew(r) @ f[..., None])[..., 0].sum(axis=-2)


def balance_moments(f, feet, com, stance, damping: float = 1e-6) -> np.ndarray:
    """The smallest change of the stance legs' forces that keeps their sum and zeroes their moment
    about the COM, as well as a damped least squares allows (a trot's two feet cannot make a
    moment about the line through them: that part stays). One stage: f (12,), feet (4, 3),
    com (3,), stance (4,); or stages stacked along a leading axis. Returns f's shape."""
    f = np.asarray(f, float)
    shape = f.shape
    F = f.reshape(-1, 4, 3)
    feet = np.asarray(feet, float).reshape(-1, 4, 3)
    com = np.asarray(com, float).reshape(-1, 3)
    c = np.asarray(stance, float).reshape(-1, 4)
    n = F.shape[0]
    A = np.zeros((n, 6, 4, 3))
    A[:, 0:3] = np.eye(3)[None, :, None, :]  # sum of forces
    A[:, 3:6] = np.moveaxis(_skew(feet - com[:, None, :]), 1, 2)  # moment: [r_l]x f_l
    A *= c[:, None, :, None]  # swing legs: no force to change
    A = A.reshape(n, 6, 12)
    resid = np.zeros((n, 6))
    resid[:, 3:] = -com_moment(F, feet, com)
    # min ||delta||^2 + (1/damping) ||A delta - resid||^2  =>  delta = A^T (A A^T + damping I)^-1 resid
    y = np.linalg.solve(A @ np.swapaxes(A, 1, 2) + damping * np.eye(6), resid[..., None])
    out = F.reshape(n, 12) + (np.swapaxes(A, 1, 2) @ y)[..., 0]
    return out.reshape(shape)


def select_slots(p0, neighbours, obstacles, margins, n_neighbours: int, n_obstacles: int, n_stages: int,
                 neighbour_range_m: float, obstacle_range_m: float):
    """The range cut and nearest-first fixed slots of ``slots.py``: neighbours (K+1, M, 2)
    (resampled to ``n_stages`` + 1 knots, ``slots.resample``), obstacles (M, 2|3). Returns (nb
    (n+1, J, 2), margins (J,), obs (L, 3), active (J+L,), counts (nb used, nb dropped, obs used,
    obs dropped)); unused slots sit at p0 and are masked."""
    J, L, n = n_neighbours, n_obstacles, n_stages
    p0 = np.asarray(p0, float)[:2]
    nb = np.tile(p0, (n + 1, J, 1))
    mrg = np.zeros(J)
    obs = np.zeros((L, 3))
    obs[:, :2] = p0
    act = np.zeros(J + L)
    nu = nd = ou = od = 0
    if neighbours is not None and np.size(neighbours) and J:
        a = slots.resample(np.asarray(neighbours, float), n)
        pk = slots.pick(slots.approach_sq(a, p0), neighbour_range_m ** 2, J)
        nu, nd = pk.used, pk.dropped
        nb[:, :nu] = a[:, pk.idx]
        act[:nu] = 1.0
        if margins is not None:
            mrg[:nu] = np.asarray(margins, float).reshape(-1)[pk.idx]
    if obstacles is not None and np.size(obstacles) and L:
        o = slots.as_obstacles(obstacles)
        pk = slots.pick(slots.surface_distance(o, p0), obstacle_range_m, L)
        ou, od = pk.used, pk.dropped
        obs[:ou] = o[pk.idx]
        act[J:J + ou] = 1.0
    return nb, mrg, obs, act, (nu, nd, ou, od)


# --------------------------------------------------------------------------- the NMPC
class LipNmpc:
    """The ``euclid_lip`` DNMPC, built once; ``solve`` has ``Nmpc.solve``'s interface and answer."""

    def __init__(self, robot_cfg: RobotConfig, srb: SrbParams, *, n_neighbours: int = 0, n_obstacles: int = 0):
        cfg = robot_cfg.baselines.euclid_lip
        self.cfg = cfg
        self.solver = SOLVER
        self.N, self.dt = cfg.horizon, robot_cfg.nmpc.ts_s
        self.mass = srb.mass
        self.height = robot_cfg.stand.nominal_height_m + float(srb.com_offset_body[2])  # COM above the ground
        self.w2 = G0 / self.height
        self.mu = robot_cfg.contact.mu
        self.d_th = robot_cfg.hocbf.d_th
        self.obstacle_radius = robot_cfg.hocbf.obstacle_radius  # d_th + r_l, or d_th to the centre
        self.neighbour_range_m, self.obstacle_range_m = robot_cfg.hocbf.neighbour_range_m, \
            robot_cfg.hocbf.obstacle_range_m
        self.n_neighbours, self.n_obstacles = int(n_neighbours), int(n_obstacles)
        self.hocbf = self.n_neighbours + self.n_obstacles > 0  # (the planner's name for "has slots")
        self._prev: NmpcResult | None = None
        self._lam_prev: np.ndarray | None = None
        self._duals: tuple[np.ndarray, np.ndarray] | None = None
        self._sel = (0, 0, 0, 0)
        self._build()

    def _build(self):
        """The NLP, multiple shooting (sparse: IPOPT's evaluations cost a quarter of single shooting's):
        w = (s_0, lam_0, s_1, lam_1, ..., s_N), s = (p_xy, v_xy), s_0 fixed to x(t) by its bounds;
        per stage k the rows: sum lam_k = 1, friction |a_k| <= mu g, the distance rows on s_k
        (k >= 1), then the gap s_k+1 = A s_k + B p_cop_k; the distance rows on s_N last."""
        N, J, L, cfg = self.N, self.n_neighbours, self.n_obstacles, self.cfg
        A, B = lip_discrete(self.height, self.dt)
        W = ca.SX.sym("w", 8 * N + 4)
        ss = [W[8 * k:8 * k + 4] for k in range(N + 1)]
        lams = [W[8 * k + 4:8 * k + 8] for k in range(N)]
        S0 = ca.SX.sym("s0", 4)  # p0 xy, v0 xy
        REF = ca.SX.sym("ref", 4 * (N + 1))  # per knot p_ref xy, v_ref xy
        FEET = ca.SX.sym("feet", 8 * N)  # per stage, leg-major x y
        NB = ca.SX.sym("nb", 2 * J * (N + 1))  # stage-major, x y per slot
        NBR = ca.SX.sym("nbr", J)  # d_th + margin per neighbour slot
        OBS = ca.SX.sym("obs", 3 * L)  # x y (d_th + r) per slot
        ACT = ca.SX.sym("act", J + L)
        qp, qv = np.asarray(cfg.q_p, float), np.asarray(cfg.q_v, float)
        mug = self.mu * G0
        J_cost, g, lbg, ubg = 0, [], [], []

        def distance_rows(k):  # squared; a masked slot's row is the constant 1
            p = ss[k][0:2]
            for j in range(J):
                q = NB[2 * J * k + 2 * j:2 * J * k + 2 * j + 2]
                g.append(ACT[j] * (ca.sumsqr(p - q) - NBR[j] ** 2) + (1 - ACT[j]))
            for m in range(L):
                g.append(ACT[J + m] * (ca.sumsqr(p - OBS[3 * m:3 * m + 2]) - OBS[3 * m + 2] ** 2) + (1 - ACT[J + m]))
            lbg.extend([0.0] * (J + L))
            ubg.extend([ca.inf] * (J + L))

        for k in range(N):
            s, lam, f = ss[k], lams[k], FEET[8 * k:8 * k + 8]
            cop = ca.vertcat(ca.dot(lam, f[0::2]), ca.dot(lam, f[1::2]))
            a = lip_acceleration(s[0:2], cop, self.height)
            g += [ca.sum1(lam), a]  # the simplex; friction
            lbg.extend([1.0, -mug, -mug])
            ubg.extend([1.0, mug, mug])
            if k >= 1:
                distance_rows(k)
                r = REF[4 * k:4 * k + 4]
                J_cost += ca.dot(qp, (s[0:2] - r[0:2]) ** 2) + ca.dot(qv, (s[2:4] - r[2:4]) ** 2)
            J_cost += cfg.r_acc * ca.sumsqr(a) + cfg.r_lambda * ca.sumsqr(lam)
            nxt = ca.vertcat(A[0, 0] * s[0:2] + A[0, 1] * s[2:4] + B[0] * cop,
                             A[1, 0] * s[0:2] + A[1, 1] * s[2:4] + B[1] * cop)
            g.append(nxt - ss[k + 1])
            lbg.extend([0.0] * 4)
            ubg.extend([0.0] * 4)
        distance_rows(N)
        r = REF[4 * N:]
        J_cost += cfg.p_scale * (ca.dot(qp, (ss[N][0:2] - r[0:2]) ** 2) + ca.dot(qv, (ss[N][2:4] - r[2:4]) ** 2))
        nlp = {"x": W, "p": ca.vertcat(S0, REF, FEET, NB, NBR, OBS, ACT), "f": J_cost, "g": ca.vertcat(*g)}
        self._compile(nlp, lbg, ubg)

    def _compile(self, nlp: dict, lbg: list, ubg: list) -> None:
        """IPOPT on the NLP (warm-started, ``baselines.euclid_lip`` options) and its bounds."""
        N, cfg = self.N, self.cfg
        opts = {"print_time": False, "ipopt": {
            "max_iter": cfg.ipopt_max_iter, "tol": cfg.ipopt_tol, "print_level": 0, "sb": "yes",
            "warm_start_init_point": "yes", "warm_start_bound_push": 1e-6, "warm_start_mult_bound_push": 1e-6,
            "mu_init": 1e-2}}
        self._nlp = ca.nlpsol("lip_nmpc", "ipopt", nlp, opts)
        self._lbg, self._ubg = np.array(lbg, float), np.array(ubg, float)
        # bounds: s_0 = x(t) and 0 <= lam_l <= contact_l (set per solve), states free
        self._lbx = np.full(8 * N + 4, -np.inf)
        self._ubx = np.full(8 * N + 4, np.inf)
        self._lam_idx = (8 * np.arange(N)[:, None] + 4 + np.arange(4)[None]).ravel()
        self._lbx[self._lam_idx] = 0.0
        self._ng = len(lbg)

    # ------------------------------------------------------------------ solve
    def reset(self) -> None:
        self._prev, self._lam_prev, self._duals, self._sel = None, None, None, (0, 0, 0, 0)

    def _slots(self, x0, neighbours, obstacles, margins):
        nb, mrg, obs, act, sel = select_slots(x0[:2], neighbours, obstacles, margins, self.n_neighbours,
                                              self.n_obstacles, self.N, self.neighbour_range_m,
                                              self.obstacle_range_m)
        obs = obs.copy()
        if not self.obstacle_radius:  # hocbf.obstacle_radius false: the paper's point obstacles (the range cut keeps r)
            obs[:, 2] = 0.0
        obs[:, 2] += self.d_th
        return nb, mrg + self.d_th, obs, act, sel

    def distance_violation(self, x: np.ndarray, neighbours=None, obstacles=None, neighbour_margins=None) -> float:
        """max(0, -(||p_k - q|| - threshold)) over a plan's stages 1..N and its slots (m)."""
        x = np.asarray(x, float)
        nb, nbr, obs, act, _ = self._slots(x[0], neighbours, obstacles, neighbour_margins)
        J = self.n_neighbours
        worst = 0.0
        p = x[1:, :2]
        for j in range(J):
            if act[j]:
                worst = max(worst, float(np.max(nbr[j] - np.hypot(*(p - nb[1:, j]).T))))
        for m in range(self.n_obstacles):
            if act[J + m]:
                worst = max(worst, float(np.max(obs[m, 2] - np.hypot(*(p - obs[m, :2]).T))))
        return max(worst, 0.0)

    def solve(self, x0, x_ref, contacts, feet, neighbours=None, obstacles=None, *,
              neighbour_margins=None) -> NmpcResult:
        """One step: x0 (12) the measured SRB state, x_ref (N+1, 12), contacts (N, 4), feet (N, 4, 3)
        (stance legs' contact points), neighbours (N'+1, M, 2), obstacles (M, 2|3), margins (M,)."""
        t0 = time.perf_counter()
        x0, x_ref, contacts, feet = self._inputs(x0, x_ref, contacts, feet)
        team = [a for a in (neighbours, obstacles, neighbour_margins) if a is not None and np.size(a)]
        if not (np.isfinite(x0).all() and np.isfinite(x_ref).all() and np.isfinite(feet).all()
                and all(np.isfinite(np.asarray(a, float)).all() for a in team)):
            return self._fallback(t0, "non-finite input", x0, x_ref, contacts)
        nb, nbr, obs, act, self._sel = self._slots(x0, neighbours, obstacles, neighbour_margins)
        s0 = np.r_[x0[0:2], x0[3:5]]
        ref = x_ref[:, [0, 1, 3, 4]]
        par = np.concatenate([s0, ref.ravel(), feet[:, :, :2].ravel(), nb.ravel(), nbr, obs.ravel(), act])
        args = self._warm_start(s0, par, contacts, feet)
        try:
            sol = self._nlp(**args)
        except RuntimeError as exc:
            return self._fallback(t0, f"ipopt raised: {str(exc).splitlines()[0]}", x0, x_ref, contacts)
        st = self._nlp.stats()
        rs, iters = st.get("return_status", ""), int(st.get("iter_count", -1))
        lam = np.asarray(sol["x"]).ravel()[self._lam_idx].reshape(self.N, 4)
        if not np.isfinite(lam).all():
            return self._fallback(t0, f"ipopt: {rs}, non-finite iterate", x0, x_ref, contacts)
        status, msg = _STATUS.get(rs, (FALLBACK, f"ipopt: {rs}; its iterate rolled out"))
        lam = project_weights(lam, contacts)
        self._lam_prev = lam
        self._duals = (np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel()) if status != FALLBACK \
            else None
        x, u = self._plan(x0, x_ref, lam, feet, contacts)
        msg = self._message(msg, status, x, neighbours, obstacles, neighbour_margins)
        nu, nd, ou, od = self._sel
        res = NmpcResult(x=x, u=u, status=status, solve_ms=(time.perf_counter() - t0) * 1e3, iterations=iters,
                         solver=self.solver, evaluation=PlanEvaluation(cost=float(sol["f"])), defect=0.0, message=msg,
                         neighbours_used=nu, neighbours_dropped=nd, obstacles_used=ou, obstacles_dropped=od)
        self._prev = res
        return res

    def _inputs(self, x0, x_ref, contacts, feet):
        """The step's inputs as arrays: no stance at a stage means all feet; swing feet zeroed; the
        reference's yaw moved by whole turns next to x0's."""
        N = self.N
        x0 = np.asarray(x0, float).reshape(NX)
        x_ref = np.array(x_ref, float).reshape(N + 1, NX)
        contacts = np.asarray(contacts).reshape(N, N_LEGS).astype(bool)
        feet = np.array(feet, float).reshape(N, N_LEGS, 3)
        contacts = np.where(contacts.any(axis=1, keepdims=True), contacts, True)  # no stance: all feet
        feet[~contacts] = 0.0
        x_ref[:, _YAW] += _TWO_PI * np.round((x0[_YAW] - x_ref[0, _YAW]) / _TWO_PI)
        return x0, x_ref, contacts, feet

    def _warm_start(self, s0, par, contacts, feet) -> dict:
        """IPOPT's arguments: the shifted weights rolled out from x(t) (dynamically consistent), the
        bounds of this schedule, and the previous multipliers shifted by one stage."""
        N = self.N
        if self._lam_prev is None:
            lam0 = project_weights(np.ones((N, 4)), contacts)
        else:
            lam0 = project_weights(np.vstack([self._lam_prev[1:], self._lam_prev[-1:]]), contacts)
        p, v = lip_rollout(s0[:2], s0[2:], cop_from_weights(lam0, feet[:, :, :2]), self.height, self.dt)
        w0 = np.empty(8 * N + 4)
        blk = w0[:8 * N].reshape(N, 8)
        blk[:, 0:2], blk[:, 2:4], blk[:, 4:8] = p[:N], v[:N], lam0
        w0[8 * N:8 * N + 2], w0[8 * N + 2:] = p[N], v[N]
        lbx, ubx = self._lbx.copy(), self._ubx.copy()
        lbx[:4] = ubx[:4] = s0
        ubx[self._lam_idx] = contacts.astype(float).ravel()
        args = dict(x0=w0, p=par, lbx=lbx, ubx=ubx, lbg=self._lbg, ubg=self._ubg)
        if self._duals is not None:  # shifted by one stage (the stage-0 block and the last stage kept)
            lx, lg = self._duals
            lxs = np.concatenate([lx[8:8 * N], lx[8 * N - 8:8 * N], lx[8 * N:]])
            lxs[self._lam_idx] *= ubx[self._lam_idx]
            n0 = 3 + 4  # stage 0: simplex, friction, gap
            ns = 3 + self.n_neighbours + self.n_obstacles + 4  # stage k >= 1
            st1 = lg[n0:n0 + (N - 1) * ns].reshape(N - 1, ns)
            lgs = np.concatenate([st1[0, :3], st1[0, -4:], st1[1:].ravel(), st1[-1], lg[n0 + (N - 1) * ns:]])
            if lgs.shape == lg.shape:
                args.update(lam_x0=lxs, lam_g0=lgs)
        return args

    def _message(self, msg, status, x, neighbours, obstacles, margins) -> str:
        """The answer's message: the solver's, the range cut's counts, a missed distance row."""
        _, nd, _, od = self._sel
        if nd or od:
            cut = f"range cut: {nd} neighbour(s), {od} obstacle(s) in range without a slot"
            msg = f"{msg}; {cut}" if msg else cut
        viol = self.distance_violation(x, neighbours, obstacles, margins) if self.hocbf else 0.0
        if viol > 1e-4 and status != FALLBACK:
            msg = f"{msg}; distance constraints missed by {viol:.2g} m" if msg else \
                f"distance constraints missed by {viol:.2g} m"
        return msg

    def _plan(self, x0, x_ref, lam, feet, contacts) -> tuple[np.ndarray, np.ndarray]:
        """The SRB-shaped plan of the weights: LIP xy, reference height/yaw, level trunk; LIP GRFs."""
        N = self.N
        cops = cop_from_weights(lam, feet[:, :, :2])
        p, v = lip_rollout(x0[0:2], x0[3:5], cops, self.height, self.dt)
        x = np.zeros((N + 1, NX))
        x[:, 0:2], x[:, 3:5] = p, v
        x[:, 2], x[:, 5] = x_ref[:, 2], x_ref[:, 5]
        x[:, _YAW], x[:, 9:12] = x_ref[:, _YAW], x_ref[:, 9:12]
        x[:, 9:11] = 0.0
        acc = lip_acceleration(p[:N], cops, self.height)  # (N, 2)
        total = self.mass * np.c_[acc, np.full(N, G0)]
        u = (lam[:, :, None] * total[:, None, :]).reshape(N, 12)  # lip_grfs, every stage at once
        return x, balance_moments(u, feet, x[:N, 0:3], contacts)

    def _fallback(self, t0, why, x0, x_ref, contacts) -> NmpcResult:
        if self._prev is not None:
            px, pu = self._prev.x, self._prev.u
            x, u = np.vstack([px[1:], px[-1:]]), np.vstack([pu[1:], pu[-1:]])
            src = "shifted previous solution"
        else:
            base = x0 if np.isfinite(x0).all() else np.zeros(NX)
            x = np.tile(base, (self.N + 1, 1))
            c = np.asarray(contacts, float)
            u = np.zeros((self.N, 4, 3))
            u[..., 2] = c * self.mass * G0 / np.maximum(c.sum(axis=1, keepdims=True), 1.0)
            u = u.reshape(self.N, 12)
            src = "hover plan (no previous solution)"
        res = NmpcResult(x=x, u=u, status=FALLBACK, solve_ms=(time.perf_counter() - t0) * 1e3, iterations=0,
                         solver=self.solver, message=f"{why}; returned the {src}")
        self._prev, self._duals = res, None
        return res
