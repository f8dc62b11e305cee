"""NMPC benchmark: each solver in an SRB closed loop, side by side in one run.

The plant is the SRB model itself (eq. 13), integrated by forward Euler at ``plant_dt``
(1 ms) with the NMPC's first GRF held for one NMPC period (10 ms). The trot comes from
``GaitScheduler``; a foot lands where a Raibert rule puts it; the command is a body-frame
velocity (0.5 m/s forward by default) at the nominal height. The solvers' closed loops are
stepped in lockstep (solver A's step k, solver B's step k, ...) so that the shared machine's
load falls on all of them alike.

Reported per solver: solve time median/p95/p99/max (ms, every step, the first, cold one
included), iterations, status counts, tracking in steady state (velocity RMS against the
command, height RMS against the nominal height, from ``steady_from_s`` on), the worst
friction-pyramid / force-bound / swing-force violation over every returned plan (whole
horizon), the worst nonlinear dynamics defect of a returned plan; and the median/p99 ratios
against IPOPT. With ``obstacles`` the NMPCs carry the HOCBF, and the report adds the plant's
smallest h and the smallest psi_2 of any returned plan.
"""
from __future__ import annotations

import numpy as np

from ..common import a1
from ..common.config import RobotConfig
from .gait import GaitScheduler
from .cbf import distance_barrier, psi2
from .nmpc import Nmpc, force_violation
from .reference import from_velocity
from .srb import N_LEGS, SrbModel, rot_zyx, srb_step


def hip_offsets(robot_cfg: RobotConfig, srb: a1.SrbParams) -> np.ndarray:
    """(4, 2) nominal foot xy in the body frame relative to the COM (the stand pose's feet)."""
    model = a1.load_pinocchio(robot_cfg.model)
    q = a1.stand_q(robot_cfg)
    feet = a1.foot_positions(model, q)
    com = q[:3] + np.asarray(srb.com_offset_body)
    return feet[:, :2] - com[:2]


def raibert_foothold(p_xy, yaw: float, v_xy, v_cmd_xy, hip_xy: np.ndarray, t_stance: float,
                     k_v: float = 0.03) -> np.ndarray:
    """(4, 3) footholds on z = 0: hip under the COM at touchdown + t_stance/2 v_cmd + k_v (v - v_cmd)."""
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.array([[c, -s], [s, c]])
    v_xy, v_cmd_xy = np.asarray(v_xy, float), np.asarray(v_cmd_xy, float)
    xy = np.asarray(p_xy, float) + hip_xy @ Rz.T + 0.5 * t_stance * v_cmd_xy + k_v * (v_xy - v_cmd_xy)
    return np.column_stack([xy, np.zeros(len(hip_xy))])


def _stats(a) -> dict:
    a = np.asarray(a, dtype=float)
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "p99": float(np.percentile(a, 99)),
            "max": float(np.max(a)), "mean": float(np.mean(a))}


class _Loop:
    """One solver's SRB closed loop."""

    def __init__(self, robot_cfg: RobotConfig, srb: a1.SrbParams, solver: str, cmd, hip_xy, plant_dt: float,
                 obstacles=None):
        self.obstacles = None if obstacles is None or not len(obstacles) else np.asarray(obstacles, dtype=float)
        n_obs = 0 if self.obstacles is None else len(self.obstacles)
        self.nmpc = Nmpc(robot_cfg, srb, solver=solver, n_obstacles=n_obs)
        self.model = SrbModel.from_params(srb)
        self.N, self.dt = self.nmpc.N, self.nmpc.dt
        self.h = robot_cfg.stand.nominal_height_m
        self.cmd = np.asarray(cmd, dtype=float)
        self.hip_xy = hip_xy
        self.plant_dt = plant_dt
        self.sub = max(1, int(round(self.dt / plant_dt)))
        self.gait = GaitScheduler(robot_cfg.gait.step_time_s)
        self.t_stance = robot_cfg.gait.step_time_s
        self.x = np.zeros(12)
        self.x[2] = self.h
        self.feet = raibert_foothold(self.x[:2], 0.0, np.zeros(2), np.zeros(2), hip_xy, self.t_stance)
        self.was_stance = np.ones(N_LEGS, dtype=bool)
        self.log: dict[str, list] = {k: [] for k in ("t", "x", "solve_ms", "iters", "status", "viol", "defect",
                                                     "psi2_min")}

    def _v_cmd_world(self, yaw: float) -> np.ndarray:
        c, s = np.cos(yaw), np.sin(yaw)
        return np.array([c * self.cmd[0] - s * self.cmd[1], s * self.cmd[0] + c * self.cmd[1]])

    def _horizon_feet(self, x_ref: np.ndarray, contacts: np.ndarray) -> np.ndarray:
        """(N, 4, 3): a stance foot stays where it is; a swing foot that lands inside the horizon
        is predicted at the Raibert foothold of the reference state at its touchdown stage."""
        feet = np.full((self.N, N_LEGS, 3), np.nan)
        for leg in range(N_LEGS):
            cur = self.feet[leg] if contacts[0, leg] else None
            for k in range(self.N):
                if not contacts[k, leg]:
                    cur = None
                    continue
                if cur is None:
                    xr = x_ref[k]
                    cur = raibert_foothold(xr[:2], xr[8], xr[3:5], self._v_cmd_world(xr[8]), self.hip_xy,
                                           self.t_stance)[leg]
                feet[k, leg] = cur
        return feet

    def _touchdowns(self, ts: float) -> np.ndarray:
        """Land the feet that touch down at ``ts`` (Raibert, from the state now); the stance set."""
        stance = self.gait.contact(ts)
        for leg in np.flatnonzero(stance & ~self.was_stance):
            yaw = self.x[8]
            self.feet[leg] = raibert_foothold(self.x[:2], yaw, self.x[3:5], self._v_cmd_world(yaw), self.hip_xy,
                                              self.t_stance)[leg]
        self.was_stance = stance
        return stance

    def step(self, t: float) -> None:
        self.gait.update(t)
        self._touchdowns(t)
        contacts = self.gait.schedule(t, self.N, self.dt)
        x_ref = from_velocity(self.x, self.cmd, self.N, self.dt, self.h)
        feet = self._horizon_feet(x_ref, contacts)
        res = self.nmpc.solve(self.x, x_ref, contacts, feet, obstacles=self.obstacles)
        lg = self.log
        lg["t"].append(t)
        lg["x"].append(self.x.copy())
        lg["solve_ms"].append(res.solve_ms)
        lg["iters"].append(res.iterations)
        lg["status"].append(res.status)
        v = force_violation(res.u, contacts, self.nmpc.mu, self.nmpc.fz_max)
        lg["viol"].append([v["pyramid"], v["fz_bounds"], v["swing"]])
        lg["defect"].append(res.defect)
        if self.nmpc.hocbf:  # the HOCBF of the returned plan: psi_2(h_k, h_k+1, h_k+2), k = 0 .. N-2
            h = self.nmpc.barrier(res.x, obstacles=self.obstacles)
            lg["psi2_min"].append(float(np.min(psi2(h[:-2], h[1:-1], h[2:], self.nmpc.alpha1, self.nmpc.alpha2))))
        u0 = res.u[0]
        for j in range(self.sub):
            stance = self._touchdowns(t + j * self.plant_dt)
            u = u0 * np.repeat(stance, 3)  # the plant: no force through a foot in the air
            self.x = srb_step(self.x, u, self.feet, self.model, self.plant_dt)

    def report(self, steady_from_s: float, h: float) -> dict:
        lg = self.log
        t = np.asarray(lg["t"])
        X = np.asarray(lg["x"])
        m = t >= steady_from_s
        Rz = [rot_zyx(np.array([0.0, 0.0, x[8]])) for x in X[m]]
        v_body = np.array([R.T @ x[3:6] for R, x in zip(Rz, X[m])])
        ev = v_body[:, :2] - self.cmd[None, :2]
        statuses, counts = np.unique(lg["status"], return_counts=True)
        viol = np.asarray(lg["viol"])
        return {
            "solve_ms": _stats(lg["solve_ms"]),
            "iterations": {"median": float(np.median(lg["iters"])), "max": int(np.max(lg["iters"]))},
            "status_counts": {str(s): int(c) for s, c in zip(statuses, counts)},
            "tracking": {
                "steady_from_s": steady_from_s,
                "vel_rms_mps": float(np.sqrt(np.mean(np.sum(ev ** 2, axis=1)))),
                "vx_mean_mps": float(np.mean(v_body[:, 0])),
                "vx_rel_err": float(abs(np.mean(v_body[:, 0]) - self.cmd[0]) / max(abs(self.cmd[0]), 1e-9)),
                "height_rms_m": float(np.sqrt(np.mean((X[m, 2] - h) ** 2))),
                "max_tilt_rad": float(np.max(np.abs(X[m, 6:8]))),
                "yaw_rate_rms": float(np.sqrt(np.mean((X[m, 11] - self.cmd[2]) ** 2))),
            },
            "violation_n": {"pyramid": float(viol[:, 0].max()), "fz_bounds": float(viol[:, 1].max()),
                            "swing": float(viol[:, 2].max())},
            "defect_max": float(np.nanmax(lg["defect"])) if np.any(np.isfinite(lg["defect"])) else float("nan"),
            "steps": int(len(t)),
            **self._hocbf_report(X),
        }

    def _hocbf_report(self, X: np.ndarray) -> dict:
        if not self.nmpc.hocbf:
            return {}
        L = len(self.obstacles)
        radii = self.obstacles[:, 2] if self.obstacles.shape[1] > 2 else None
        h = distance_barrier(X[:, :2], np.broadcast_to(self.obstacles[:, :2], (len(X), L, 2)), self.nmpc.d_th, radii)
        return {"min_h_m": float(np.min(h)), "min_psi2_of_plans": float(np.min(self.log["psi2_min"])),
                "final_x_m": float(X[-1, 0]), "final_y_m": float(X[-1, 1])}


def run(robot_cfg: RobotConfig, seconds: float = 10.0, solvers=("ipopt", "sqp_hpipm"), *, cmd=(0.5, 0.0, 0.0),
        plant_dt: float = 0.001, steady_from_s: float = 2.0, srb: a1.SrbParams | None = None,
        obstacles=None) -> dict:
    """Run ``solvers`` side by side for ``seconds`` of simulated trot; return the report dict.

    ``obstacles`` ((L, 2) xy or (L, 3) xy + radius): builds each NMPC with the HOCBF and adds
    ``min_h_m`` (the plant's), ``min_psi2_of_plans`` and the final position to each report.
    """
    srb = srb or a1.srb_params(robot_cfg)
    hip_xy = hip_offsets(robot_cfg, srb)
    loops = {s: _Loop(robot_cfg, srb, s, cmd, hip_xy, plant_dt, obstacles) for s in solvers}
    dt = robot_cfg.nmpc.ts_s
    for lp in loops.values():
        lp.gait.request("trot", 0.0)
    n_steps = int(round(seconds / dt))
    for k in range(n_steps):
        t = k * dt
        for lp in loops.values():
            lp.step(t)
    h = robot_cfg.stand.nominal_height_m
    out = {
        "config": {"seconds": seconds, "cmd": list(cmd), "horizon": robot_cfg.nmpc.horizon, "ts_s": dt,
                   "plant_dt_s": plant_dt, "step_time_s": robot_cfg.gait.step_time_s,
                   "cost_scale": robot_cfg.nmpc.cost_scale, "ipopt_max_iter": robot_cfg.nmpc.ipopt_max_iter,
                   "obstacles": None if obstacles is None else np.asarray(obstacles, dtype=float).tolist()},
        "solvers": {s: lp.report(min(steady_from_s, seconds / 2), h) for s, lp in loops.items()},
    }
    if "ipopt" in loops:
        base = out["solvers"]["ipopt"]["solve_ms"]
        out["ratio_to_ipopt"] = {s: {"median": r["solve_ms"]["median"] / base["median"],
                                     "p99": r["solve_ms"]["p99"] / base["p99"]}
                                 for s, r in out["solvers"].items() if s != "ipopt"}
    return out
