"""The SRB NMPC's problem (paper eq. 14 with the costs of eq. 15), pure: stages, named
constraints, cost, team slots. No solver state; the solvers (``ipopt.py``, ``rti_hpipm.py``)
build their programs from it, the per-agent ``NmpcData`` carries what changes between solves.

    min  sum_{k=0}^{N-1} ||x_k - x_ref_k||_Q^2 + ||u_k||_R^2 + w U(x_k, p_hat_k)  +  ||x_N - x_ref_N||_P^2
    s.t. x_{k+1} = x_k + Ts f_c(x_k, u_k, feet_k)                ("dynamics": eq. 11, Euler)
         u_k in FC (common/contact.py)                          ("friction_cone", per leg)
         psi_2(h_k, h_k+1, h_k+2) >= 0, k = 0 .. N-2            ("hocbf": eqs. 8 and 13, h of eq. 6
                                                                 or its min, eq. 17)
         |R(yaw_0)^T sum_l f_xy,l / m| <= (a_lon, a_lat)        ("accel/lon", "accel/lat": ours, the paper
                                                                 has none; nmpc.accel_*_max_mps2, off: None;
                                                                 released where the HOCBF needs more:
                                                                 ``Nmpc.solve``)

(U: eq. 16). The objective reaches the solvers divided by ``nmpc.cost_scale`` (exact).
Parameters per solve: x0, x_ref (N+1, 12), contacts (N, 4), feet (N, 4, 3) and the team's
slots (``pack_team``). docs/notes/nmpc.md has the measurements behind the choices.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from ...common.a1 import LEGS, SrbParams
from ...common.config import RobotConfig
from ...common.contact import FrictionCone
from .. import slots
from ..cbf import distance_barrier, psi2
from ..consensus import consensus_cost, consensus_potential, convexified_hessian
from ..srb import G0, NU, NX, N_LEGS, SrbModel, srb_step

FORMULATIONS = ("min", "per_pair")
H_PARKED = 10.0  # h of an unused (masked) slot: constant, never binding (psi_2 = alpha1 alpha2 10 > 0)
PARK_M = slots.PARK_M  # unused slots sit this far (x and y) from the robot
YIELD_MIN_SPEED_MPS = 0.1  # consensus.yield_opposed: below this mean speed a robot has no direction to oppose


def cost_weights(cfg) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Q diag (12), P diag (12), R diag (12)) in the paper's units (eq. 15, Sec. V-A)."""
    q = np.concatenate([cfg.q_p, cfg.q_pdot, cfg.q_theta, cfg.q_omega]).astype(float)
    return q, cfg.p_scale * q, np.full(NU, cfg.r, dtype=float)


class SrbOcp:
    """Paper eq. 14 for one robot: sizes, slots, weights, the cone and the SRB model, with the
    symbolic stage pieces (numpy and CasADi) and the named constraints (``constraints``).

    ``n_neighbours`` / ``n_obstacles``: the slots; ``formulation`` "min" | "per_pair" (None:
    ``hocbf.formulation``); ``consensus`` False leaves the LJ term out (None: on when
    ``consensus.w > 0`` and there are neighbour slots); ``cbf`` False builds no HOCBF rows (the
    slots still feed the consensus: the ``wbc_cbf`` baseline's NMPC)."""

    def __init__(self, robot_cfg: RobotConfig, srb: SrbParams, *, n_neighbours: int = 0, n_obstacles: int = 0,
                 formulation: str | None = None, consensus: bool | None = None, cbf: bool = True):
        cfg, hc, cc = robot_cfg.nmpc, robot_cfg.hocbf, robot_cfg.consensus
        if n_neighbours < 0 or n_obstacles < 0:
            raise ValueError("nmpc: n_neighbours and n_obstacles must be >= 0")
        self.cfg = cfg
        self.n_neighbours, self.n_obstacles = int(n_neighbours), int(n_obstacles)
        self.slots = self.n_neighbours + self.n_obstacles > 0  # the team's inputs are packed and passed
        self.hocbf = self.slots and bool(cbf)  # the psi_2 rows are built
        self.d_th, self.alpha1, self.alpha2 = hc.d_th, hc.alpha1, hc.alpha2
        self.formulation = formulation or hc.formulation
        if self.formulation not in FORMULATIONS:
            raise ValueError(f"nmpc: formulation {self.formulation!r} is not one of {FORMULATIONS} (hocbf.formulation)")
        self.obstacle_range_m, self.neighbour_range_m = hc.obstacle_range_m, hc.neighbour_range_m
        self.obstacle_radius = hc.obstacle_radius  # r_l in h^{i,l} (ours) or point obstacles (paper eq. 6)
        # barriers: one (min) or one per slot (per_pair)
        self.n_h = 0 if not self.hocbf else (1 if self.formulation == "min" else self.n_neighbours + self.n_obstacles)
        self.w, self.eps, self.sigma, self.rho_lin = cc.w, cc.eps, cc.sigma, cc.rho_lin_m
        self.yield_opposed = cc.yield_opposed
        self.consensus = bool(self.n_neighbours > 0 and self.w > 0 and (consensus is None or consensus))
        self.N, self.dt = cfg.horizon, cfg.ts_s
        self.cone = FrictionCone.from_config(robot_cfg.contact, "nmpc")
        self.model = SrbModel.from_params(srb)
        self.q, self.p, self.r = cost_weights(cfg)
        self.cost_scale = cfg.cost_scale
        self._pts = np.empty((self.N + 1, self.n_neighbours + self.n_obstacles, 2))  # scratch (numpy h)
        self._off = np.full(self.n_neighbours + self.n_obstacles, self.d_th)
        self.accel_max = {k: v for k, v in (("lon", cfg.accel_lon_max_mps2), ("lat", cfg.accel_lat_max_mps2))
                          if v is not None}  # the bounded axes of the trunk-frame acceleration rows
        self.constraints = self._register()
        self._leg_names = [f"friction_cone/{leg}" for leg in LEGS]
        self._hocbf_names = [n for n in self.constraints if n.startswith("hocbf/")]

    def _register(self) -> dict[str, int]:
        """The named constraints and their rows per stage (OCS2-style registration): what the
        solvers build and what ``violations`` reports."""
        named = {"dynamics": NX}
        named.update({f"friction_cone/{leg}": self.cone.rows_per_leg for leg in LEGS})
        named.update({f"accel/{a}": 1 for a in self.accel_max})
        if self.hocbf:
            named.update({"hocbf/min": 1} if self.formulation == "min" else
                         {f"hocbf/{s}": 1 for s in self.slot_names()})
        return named

    def slot_names(self) -> list[str]:
        return [f"neighbour_{j}" for j in range(self.n_neighbours)] + \
            [f"obstacle_{m}" for m in range(self.n_obstacles)]

    # ------------------------------------------------------------------ symbols
    def symbols(self) -> dict:
        """The problem's parameters as CasADi SX symbols, in the solvers' packing order."""
        N, J, L = self.N, self.n_neighbours, self.n_obstacles
        return {
            "x0": ca.SX.sym("x0", NX),
            "xref": ca.SX.sym("xref", NX * (N + 1)),
            "feet": ca.SX.sym("feet", 12 * N),
            "contacts": ca.SX.sym("contacts", N_LEGS * N),
            # stage-major (x, y) per neighbour, then one margin per neighbour
            "nb": ca.SX.sym("neighbours", 2 * J * (N + 1) + J),
            "obs": ca.SX.sym("obstacles", 3 * L),  # x_1 y_1 x_2 y_2 ... r_1 r_2 ...
            # 1: a real slot, 0: parked (J neighbours, L obstacles), then the LJ weights of the J neighbours
            "act": ca.SX.sym("active", 2 * J + L),
        }

    def accel_rows(self, u_k, x0, bound=None):
        """The SRB's horizontal acceleration sum_l f_xy,l / m of stage k in the trunk frame of x0's
        yaw, one row per bounded axis (``accel_max``: lon, lat), and their bounds (lb, ub): linear in
        u_k (x0 is a parameter), 0 at zero tangential force, so feasible alone (with the HOCBF it
        may not be: ``accel_bound(released=True)``). ``bound``: the bounds as a symbol (the RTI's
        per-call parameter), default the configured values."""
        fx = sum(u_k[3 * i] for i in range(N_LEGS)) / self.model.mass
        fy = sum(u_k[3 * i + 1] for i in range(N_LEGS)) / self.model.mass
        c, s = ca.cos(x0[8]), ca.sin(x0[8])
        axis = {"lon": c * fx + s * fy, "lat": -s * fx + c * fy}
        rows = [axis[a] for a in self.accel_max]
        if bound is None:
            bound = self.accel_bound()
        return ca.vertcat(*rows), -bound, bound

    def accel_bound(self, released: bool = False) -> np.ndarray:
        """The acceleration rows' bounds (one per bounded axis, m/s^2): the configured ones, or,
        ``released`` (the bound yields to the HOCBF: ``Nmpc.solve``), twice the most any force plan
        inside the cone's box can reach (|a_lon|, |a_lat| <= 4 (|f_x| + |f_y|) / m <= 8 mu fz_max / m):
        a row that never binds, scaled like the others (an RTI QP with 1e4 there needed more HPIPM
        iterations than one without the rows)."""
        if released:
            return np.full(len(self.accel_max), 2.0 * 8.0 * self.cone.mu * self.cone.fz_max / self.model.mass)
        return np.array(list(self.accel_max.values()), dtype=float)

    def accel_active(self, u: np.ndarray, yaw0: float, tol: float = 1e-3) -> bool:
        """Whether a GRF plan u (N, 12) reaches the acceleration bound (within ``tol`` m/s^2) at any stage."""
        if not self.accel_max:
            return False
        acc = self.accel_values(u, yaw0)
        return any(float(np.abs(acc[a]).max()) >= b - tol for a, b in self.accel_max.items())

    def accel_values(self, u: np.ndarray, yaw0: float) -> dict[str, np.ndarray]:
        """The trunk-frame horizontal acceleration (lon, lat) (n,) of a GRF plan u (n, 12), numpy."""
        f = np.asarray(u, dtype=float).reshape(-1, N_LEGS, 3)[..., :2].sum(axis=1) / self.model.mass
        c, s = np.cos(yaw0), np.sin(yaw0)
        return {"lon": c * f[:, 0] + s * f[:, 1], "lat": -s * f[:, 0] + c * f[:, 1]}

    def dynamics(self, x_k, u_k, feet_k):
        """x_{k+1} of eq. 11 discretised by Euler (``srb.srb_step``)."""
        return srb_step(x_k, u_k, feet_k, self.model, self.dt)

    def objective(self, xs, us, xref):
        """Eq. 15's tracking cost (without the consensus term) plus the terminal cost, divided by
        cost_scale."""
        N = self.N
        Q, P, R = (ca.DM(v / self.cost_scale) for v in (self.q, self.p, self.r))
        J = 0
        for k in range(N):
            e = xs[k] - xref[k * NX:(k + 1) * NX]
            J += ca.dot(Q * e, e) + ca.dot(R * us[k], us[k])
        e = xs[N] - xref[N * NX:]
        return J + ca.dot(P * e, e)

    def nb_stage(self, NB, k: int):
        return NB[2 * self.n_neighbours * k:2 * self.n_neighbours * (k + 1)]

    def lj_weights(self, act):
        """The LJ term's per-neighbour weights: the last J entries of the active vector (its first
        J + L mask the HOCBF's slots): the slot's mask times the solve's ``consensus_gain``."""
        J, L = self.n_neighbours, self.n_obstacles
        return act[J + L:J + L + J]

    def consensus_stage(self, p, NB, ACT, k: int):
        """w U(x_k, p_hat_k) (eq. 15's consensus term, U eq. 16), divided by cost_scale."""
        return (self.w / self.cost_scale) * consensus_potential(
            p[:2], self.nb_stage(NB, k), self.eps, self.sigma, self.lj_weights(ACT), self.rho_lin)

    def consensus_hessian(self, p, NB, ACT, k: int):
        """The PSD part of the consensus term's xy Hessian at stage k (RTI), divided by cost_scale."""
        return (self.w / self.cost_scale) * convexified_hessian(
            p[:2], self.nb_stage(NB, k), self.eps, self.sigma, self.lj_weights(ACT), self.rho_lin)

    def barriers(self, p, NB, OBS, ACT, k: int):
        """h(x_k) (paper eq. 6): the min form (one, eq. 17) or one per slot (per_pair), as a column
        of n_h. A masked (unused) slot's h is the constant H_PARKED."""
        J, L = self.n_neighbours, self.n_obstacles
        hs = []
        nb = self.nb_stage(NB, k)
        mrg = NB[2 * J * (self.N + 1):]  # per-neighbour margins, added to d_th
        for j in range(J):
            hs.append(distance_barrier(p[:2], nb[2 * j:2 * j + 2], self.d_th, mrg[j:j + 1]))
        for m in range(L):
            hs.append(distance_barrier(p[:2], OBS[2 * m:2 * m + 2], self.d_th, OBS[2 * L + m:2 * L + m + 1]))
        hs = [ACT[i] * h + (1 - ACT[i]) * H_PARKED for i, h in enumerate(hs)]
        if self.formulation == "min":
            h = hs[0]
            for hi in hs[1:]:
                h = ca.fmin(h, hi)
            return h
        return ca.vertcat(*hs)

    # ------------------------------------------------------------------ team slots (numpy)
    def pack_team(self, x0, neighbours, obstacles, margins=None, gain: float = 1.0, heading=None):
        """The range cut and the slots (``slots.py``): neighbours (N+1, M, 2) (with ``margins``
        (M,), m added to d_th per neighbour) and obstacles (M, 2|3), any M, packed for the
        solvers as (neighbours, obstacles, active mask, (nb used, nb dropped, obs used, obs
        dropped)). Unused slots are parked PARK_M away from x0 and masked (active 0); the LJ
        weights are the neighbour masks times ``gain``, and, with ``consensus.yield_opposed`` and
        the robot's reference displacement over the horizon ``heading`` (2,), 0 for a neighbour
        whose predicted displacement opposes it (``yielding``)."""
        J, L = self.n_neighbours, self.n_obstacles
        p0 = np.asarray(x0, dtype=float)[:2]
        act = np.zeros(2 * J + L)
        nb, mrg, nb_used, nb_drop = self._pack_neighbours(p0, neighbours, margins, act)
        obs, ob_used, ob_drop = self._pack_obstacles(p0, obstacles, act)
        act[J + L:] = act[:J] * gain  # the LJ weights
        if self.yield_opposed and heading is not None and nb_used:
            act[J + L:J + L + nb_used] *= ~self.yielding(heading, nb[:, :nb_used])
        # solver layout: neighbours stage-major (x, y), then margins; obstacles x_1 y_1 ... x_L y_L, r_1 ... r_L
        return (np.concatenate([nb.ravel(), mrg]), np.concatenate([obs[:2].T.ravel(), obs[2]]), act,
                (nb_used, nb_drop, ob_used, ob_drop))

    def _pack_neighbours(self, p0, neighbours, margins, act):
        N, J = self.N, self.n_neighbours
        nb = np.empty((N + 1, J, 2))
        nb[:] = p0 + PARK_M
        mrg = np.zeros(J)
        if neighbours is None or not np.size(neighbours):
            return nb, mrg, 0, 0
        a = np.asarray(neighbours, dtype=float)
        if a.ndim != 3 or a.shape[0] != N + 1 or a.shape[2] != 2 or (J == 0 and a.shape[1]):
            raise ValueError(f"nmpc.solve: neighbours must be ({N + 1}, M, 2) with neighbour slots "
                             f"(n_neighbours = {J}), got {a.shape}")
        pk = slots.pick(slots.approach_sq(a, p0), self.neighbour_range_m ** 2, J, sort_all=False)
        nb[:, :pk.used] = a[:, pk.idx]
        act[:pk.used] = 1.0
        if margins is not None:
            mg = np.asarray(margins, dtype=float).reshape(-1)
            if mg.shape != (a.shape[1],) or (mg < 0).any():
                raise ValueError(f"nmpc.solve: neighbour_margins must be ({a.shape[1]},), >= 0 (m), "
                                 f"one per neighbour, got {mg.shape}")
            mrg[:pk.used] = mg[pk.idx]
        return nb, mrg, pk.used, pk.dropped

    def _pack_obstacles(self, p0, obstacles, act):
        J, L = self.n_neighbours, self.n_obstacles
        obs = np.zeros((3, L))
        obs[:2] = (p0 + PARK_M)[:, None]
        if obstacles is None or not np.size(obstacles):
            return obs, 0, 0
        o = np.asarray(obstacles, dtype=float)
        if o.ndim != 2 or o.shape[1] not in (2, 3) or (L == 0 and o.shape[0]):
            raise ValueError(f"nmpc.solve: obstacles must be (M, 2 or 3) with obstacle slots "
                             f"(n_obstacles = {L}), got {o.shape}")
        o = slots.as_obstacles(o)
        pk = slots.pick(slots.surface_distance(o, p0, hypot=False), self.obstacle_range_m, L, sort_all=False)
        obs[:, :pk.used] = o[pk.idx].T
        if not self.obstacle_radius:
            obs[2, :pk.used] = 0.0  # hocbf.obstacle_radius false: eq. 6's point obstacles (the range cut keeps r)
        act[J:J + pk.used] = 1.0
        return obs, pk.used, pk.dropped

    def yielding(self, heading, nb_xy: np.ndarray) -> np.ndarray:
        """Which neighbours (predictions (N+1, M, 2)) move against ``heading`` (the robot's reference
        displacement over the horizon, (2,)): a negative dot product of the two displacements, each
        faster than ``YIELD_MIN_SPEED_MPS`` on average (M,) bool."""
        h = np.asarray(heading, dtype=float)
        d = nb_xy[-1] - nb_xy[0]  # (M, 2)
        slow = YIELD_MIN_SPEED_MPS * self.N * self.dt
        return (d @ h < 0.0) & (np.hypot(d[:, 0], d[:, 1]) > slow) & (float(np.hypot(*h)) > slow)

    def nb_xy(self, nb: np.ndarray) -> np.ndarray:
        """The neighbours' predicted xy (N+1, J, 2) of a packed neighbour input."""
        J = self.n_neighbours
        return nb[:2 * J * (self.N + 1)].reshape(self.N + 1, J, 2)

    # ------------------------------------------------------------------ evaluation (numpy)
    def pairs_packed(self, xy: np.ndarray, nb: np.ndarray, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        """h of every slot (N+1, J+L) over COM xy (N+1, 2), from the packed solver inputs (eq. 6)."""
        N, J, L = self.N, self.n_neighbours, self.n_obstacles
        pts = self._pts
        pts[:, :J] = nb[:2 * J * (N + 1)].reshape(N + 1, J, 2)
        pts[:, J:] = obs[:2 * L].reshape(L, 2)
        self._off[:J] = self.d_th + nb[2 * J * (N + 1):]
        self._off[J:] = self.d_th + obs[2 * L:]
        d = pts - xy[:, None]
        h = np.sqrt((d * d).sum(axis=2)) - self._off
        h[:, act[:J + L] < 0.5] = H_PARKED
        return h

    def psi2_values(self, x: np.ndarray, nb, obs, act) -> np.ndarray:
        """psi_2 (eq. 8, r = 2) of a plan's HOCBF rows, (N-1, n_h) (nonlinear)."""
        h = self.pairs_packed(x[:, :2], nb, obs, act)
        if self.formulation == "min":
            h = h.min(axis=1)
        return psi2(h[:-2], h[1:-1], h[2:], self.alpha1, self.alpha2)

    def psi2_violation(self, x: np.ndarray, nb, obs, act) -> float:
        """max(0, -psi_2) over a plan's HOCBF rows (the formulation's barriers), nonlinear (m)."""
        return float(max(0.0, -self.psi2_values(x, nb, obs, act).min()))

    def tracking_cost(self, x: np.ndarray, u: np.ndarray, x_ref: np.ndarray) -> float:
        """Eq. 15's tracking and terminal cost of a plan, paper units (unscaled)."""
        e = np.asarray(x) - np.asarray(x_ref)
        e2 = e * e
        return float(e2[:-1].sum(axis=0) @ self.q + e2[-1] @ self.p + (np.asarray(u) ** 2).sum(axis=0) @ self.r)

    def consensus_value(self, x: np.ndarray, nb: np.ndarray, act: np.ndarray) -> float:
        """Eq. 15's w sum_{k<N} U(x_k, p_hat_k) of a plan over packed slots, paper units."""
        pts = self.nb_xy(nb)[:self.N]
        return consensus_cost(x[:self.N, :2], pts, self.w, self.eps, self.sigma, self.lj_weights(act), self.rho_lin)

    def hover_u(self, contacts: np.ndarray) -> np.ndarray:
        """m g shared equally by each stage's stance legs (N, 12)."""
        c = np.asarray(contacts, dtype=float)
        n = np.maximum(c.sum(axis=1, keepdims=True), 1.0)
        u = np.zeros((c.shape[0], N_LEGS, 3))
        u[..., 2] = c * self.model.mass * G0 / n
        return u.reshape(c.shape[0], NU)

    def violations(self, x, u, contacts, defect: float, team) -> dict[str, float]:
        """Worst violation (>= 0) of a plan per named constraint (``constraints``' names, the
        cone's box and swing rows as ``fz_bounds`` and ``swing``): "dynamics" the nonlinear
        defect, "friction_cone/<leg>" the tangential excess (N), "accel/<lon|lat>" the excess
        (m/s^2), "hocbf/<slot|min>" max(0, -psi_2) (m)."""
        f = np.asarray(u, dtype=float).reshape(-1, N_LEGS, 3)
        c = np.asarray(contacts, dtype=bool)[:f.shape[0]]
        fz = f[..., 2]
        legs = np.maximum(np.where(c, self.cone.tangential_excess(f), 0.0).max(axis=0), 0.0)
        bnd = np.where(c, np.maximum(self.cone.fz_min - fz, fz - self.cone.fz_max), 0.0).max()
        swing = np.where(c, 0.0, np.abs(f).max(axis=-1)).max()
        out = {"dynamics": float(defect)}
        out.update(zip(self._leg_names, legs.tolist()))
        out["fz_bounds"], out["swing"] = max(float(bnd), 0.0), max(float(swing), 0.0)
        if self.accel_max:
            acc = self.accel_values(u, float(np.asarray(x)[0, 8]))
            out.update({f"accel/{a}": max(float(np.abs(acc[a]).max() - b), 0.0) for a, b in self.accel_max.items()})
        if self.hocbf:
            p2 = self.psi2_values(x, *team)
            worst = np.maximum(-p2.reshape(len(p2), -1).min(axis=0), 0.0)
            out.update(zip(self._hocbf_names, worst.tolist()))
        return out
