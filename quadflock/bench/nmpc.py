"""NMPC benchmark: each solver in an SRB closed loop, side by side in one run.

The plant is the SRB model itself (eq. 11), integrated by forward Euler at ``plant_dt``
(1 ms) with the NMPC's first GRF held for one NMPC period (10 ms). The trot comes from
``GaitScheduler``; a foot lands where a Raibert rule puts it; the command is a body-frame
velocity (0.5 m/s forward by default) at the nominal height. The solvers' closed loops are
stepped in lockstep (solver A's step k, solver B's step k, ...) so that the shared machine's
load falls on all of them alike.

Reported per solver: solve time median/p95/p99/max (ms, every step, the first, cold one
included; ``solve_ms`` wall clock, ``cpu_ms`` the solving thread's CPU time, which a shared
machine's load disturbs less), iterations, status counts, tracking in steady state (velocity RMS against the
command, height RMS against the nominal height, from ``steady_from_s`` on), the worst
friction-pyramid / force-bound / swing-force violation over every returned plan (whole
horizon), the worst nonlinear dynamics defect of a returned plan; and the median/p99 ratios
against IPOPT. With ``obstacles`` the NMPCs carry the HOCBF, and the report adds the plant's
smallest h and the smallest psi_2 of any returned plan.

Teams (``run_team``, ``run_consensus``, ``run_dnmpc``): several SRB closed loops, one Nmpc
each, stepped in lockstep; OSDCP as in the paper: at step t every agent gets each
neighbour's plan of step t-1 shifted by one step (its last stage extrapolated at constant
velocity; at t = 0, the neighbour's state extrapolated), so each solves its own problem
with the others' predictions as parameters. Predicted footholds in the horizon follow the
reference moved onto the robot (an anchored reference may run beside it: footholds
predicted on the reference line, 2 cm off the robot, gave gait-synchronous lateral
kicks that hid the consensus). ``run_consensus``: two agents side by side on
anchored straight references (the runtime's ``CommandReference``), with and without the LJ
term. ``run_dnmpc``: solve time per configuration (agents x obstacles x formulation x solver)
for ``quadflock bench nmpc --agents 2,4 --obstacles 5,20,80``.
"""
from __future__ import annotations

import time

import numpy as np

from ..common import a1
from ..common.config import RobotConfig
from ..agent.command import CommandReference
from ..agent.consensus import lj_equilibrium
from ..agent.gait import GaitScheduler
from ..agent.cbf import distance_barrier, psi2
from ..agent.nmpc import FORMULATIONS, SOLVERS, Nmpc, force_violation
from ..agent.reference import from_velocity
from ..agent.srb import N_LEGS, SrbModel, rot_zyx, srb_step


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
    """One solver's SRB closed loop (one agent).

    ``start`` (x, y, yaw) or (x, y, yaw, vx, vy) with a world-frame start velocity;
    ``n_neighbours`` neighbour slots; ``n_obstacles`` obstacle slots
    (default: one per obstacle given: none left out for want of a slot); ``anchored``: the reference is
    the runtime's time-anchored ``CommandReference`` (a world-frame line from the start),
    else ``from_velocity`` re-integrated from the state every step (the original bench)."""

    def __init__(self, robot_cfg: RobotConfig, srb: a1.SrbParams, solver: str, cmd, hip_xy, plant_dt: float,
                 obstacles=None, *, start=(0.0, 0.0, 0.0), n_neighbours: int = 0, n_obstacles: int | None = None,
                 formulation: str | None = None, consensus: bool | None = None, anchored: bool = False):
        self.obstacles = None if obstacles is None or not len(obstacles) else np.asarray(obstacles, dtype=float)
        n_obs = (0 if self.obstacles is None else len(self.obstacles)) if n_obstacles is None else n_obstacles
        self.nmpc = Nmpc(robot_cfg, srb, solver=solver, n_neighbours=n_neighbours, n_obstacles=n_obs,
                         formulation=formulation, consensus=consensus)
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
        self.x[0], self.x[1], self.x[8] = start[:3]
        if len(start) > 3:
            self.x[3:5] = start[3:5]
        self.x[2] = self.h
        self.feet = raibert_foothold(self.x[:2], self.x[8], self.x[3:5], self.x[3:5], hip_xy, self.t_stance)
        self.was_stance = np.ones(N_LEGS, dtype=bool)
        self.anchor = None
        if anchored:
            self.anchor = CommandReference(np.array(self._v_cmd_world(self.x[8])), float(self.cmd[2]), 0.0, self.h)
        self.plan: np.ndarray | None = None  # (N+1, 12): the last returned plan (OSDCP: published)
        self.log: dict[str, list] = {k: [] for k in ("t", "x", "solve_ms", "cpu_ms", "iters", "status", "viol",
                                                     "defect", "psi2_min", "obs_used", "obs_dropped")}

    def predicted(self) -> np.ndarray:
        """OSDCP: this agent's COM xy over t, ..., t+N as a neighbour sees it at step t: the plan of
        t-1 shifted by one step, the last stage extrapolated at constant velocity (no plan yet:
        the state extrapolated); (N+1, 2)."""
        if self.plan is None:
            k = np.arange(self.N + 1)[:, None]
            return self.x[None, :2] + k * self.dt * self.x[None, 3:5]
        x = self.plan
        return np.vstack([x[1:, :2], x[-1:, :2] + self.dt * x[-1:, 3:5]])

    def _v_cmd_world(self, yaw: float) -> np.ndarray:
        c, s = np.cos(yaw), np.sin(yaw)
        return np.array([c * self.cmd[0] - s * self.cmd[1], s * self.cmd[0] + c * self.cmd[1]])

    def _horizon_feet(self, x_ref: np.ndarray, contacts: np.ndarray) -> np.ndarray:
        """(N, 4, 3): a stance foot stays where it is; a swing foot that lands inside the horizon
        is predicted at the Raibert foothold of the reference state at its touchdown stage, the
        reference moved onto the robot (x_ref[0]'s xy at x0's: an anchored reference may be off
        the robot, and the foot lands where the robot is, as ``_touchdowns`` does)."""
        feet = np.full((self.N, N_LEGS, 3), np.nan)
        x_ref = x_ref.copy()
        x_ref[:, :2] += self.x[:2] - x_ref[0, :2]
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

    def step(self, t: float, neighbours=None) -> None:
        """One NMPC period: solve (``neighbours`` (N+1, M, 2): the others' OSDCP predictions), then
        integrate the plant over it."""
        self.gait.update(t)
        self._touchdowns(t)
        contacts = self.gait.schedule(t, self.N, self.dt)
        if self.anchor is not None:
            x_ref = self.anchor.horizon(t, self.x, self.N, self.dt)
        else:
            x_ref = from_velocity(self.x, self.cmd, self.N, self.dt, self.h)
        feet = self._horizon_feet(x_ref, contacts)
        c0 = time.thread_time()
        res = self.nmpc.solve(self.x, x_ref, contacts, feet, neighbours=neighbours, obstacles=self.obstacles)
        cpu_ms = (time.thread_time() - c0) * 1e3
        lg = self.log
        lg["t"].append(t)
        lg["x"].append(self.x.copy())
        lg["solve_ms"].append(res.solve_ms)
        lg["cpu_ms"].append(cpu_ms)
        lg["iters"].append(res.iterations)
        lg["status"].append(res.status)
        lg["obs_used"].append(res.obstacles_used)
        lg["obs_dropped"].append(res.obstacles_dropped)
        v = force_violation(res.u, contacts, self.nmpc.mu, self.nmpc.fz_max)
        lg["viol"].append([v["pyramid"], v["fz_bounds"], v["swing"]])
        lg["defect"].append(res.defect)
        if self.nmpc.hocbf:  # the HOCBF of the returned plan: psi_2(h_k, h_k+1, h_k+2), k = 0 .. N-2
            if res.status != "FALLBACK":
                h = self.nmpc.hocbf_values(res.x, neighbours, self.obstacles)
                lg["psi2_min"].append(float(np.min(psi2(h[:-2], h[1:-1], h[2:], self.nmpc.alpha1,
                                                        self.nmpc.alpha2))))
        self.plan = res.x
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
            "cpu_ms": _stats(lg["cpu_ms"]),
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
        out = {"min_psi2_of_plans": float(np.min(self.log["psi2_min"])) if self.log["psi2_min"] else float("nan"),
               "final_x_m": float(X[-1, 0]), "final_y_m": float(X[-1, 1])}
        if self.obstacles is not None:  # the plant's h against every obstacle (no range cut)
            L = len(self.obstacles)
            radii = self.obstacles[:, 2] if self.obstacles.shape[1] > 2 else None
            h = distance_barrier(X[:, :2], np.broadcast_to(self.obstacles[:, :2], (len(X), L, 2)), self.nmpc.d_th,
                                 radii)
            out["min_h_m"] = float(np.min(h))
            used = self.log["obs_used"]
            out["obstacles_used"] = {"mean": float(np.mean(used)), "max": int(np.max(used))}
            out["obstacles_dropped_max"] = int(np.max(self.log["obs_dropped"]))
        return out


def run(robot_cfg: RobotConfig, seconds: float = 10.0, solvers=("ipopt", "sqp_hpipm"), *, cmd=(0.5, 0.0, 0.0),
        plant_dt: float = 0.001, steady_from_s: float = 2.0, srb: a1.SrbParams | None = None,
        obstacles=None) -> dict:
    """Run ``solvers`` side by side for ``seconds`` of simulated trot; return the report dict.

    ``obstacles`` ((L, 2) xy or (L, 3) xy + radius): builds each NMPC with the HOCBF and adds
    ``min_h_m`` (the plant's), ``min_psi2_of_plans`` and the final position to each report.
    """
    srb = srb or a1.srb_params(robot_cfg)
    hip_xy = hip_offsets(robot_cfg, srb)
    variants = {s: solver_variant(robot_cfg, s) for s in solvers}  # label -> (solver, its config)
    loops = {s: _Loop(cfg, srb, solver, cmd, hip_xy, plant_dt, obstacles) for s, (solver, cfg) in variants.items()}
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


# ------------------------------------------------------------------------------------ teams
def _osdcp(loops: list[_Loop]) -> list[np.ndarray | None]:
    """For each agent, its neighbours' predictions (N+1, n-1, 2) at this step (OSDCP)."""
    preds = [lp.predicted() for lp in loops]
    if len(loops) < 2:
        return [None] * len(loops)
    return [np.stack([p for j, p in enumerate(preds) if j != i], axis=1) for i in range(len(loops))]


def run_team(robot_cfg: RobotConfig, starts, cmds, *, seconds: float = 4.0, solver: str | None = None,
             obstacles=None, n_obstacles: int | None = None, formulation: str | None = None,
             consensus: bool | None = None, anchored: bool = True, plant_dt: float = 0.001,
             srb: a1.SrbParams | None = None, hip_xy: np.ndarray | None = None, steady_from_s: float = 2.0) -> dict:
    """A team of SRB closed loops, one Nmpc per agent (neighbour slots n - 1), OSDCP between them.

    ``starts`` [(x, y, yaw) or (x, y, yaw, vx, vy)], ``cmds`` [(vx, vy, yaw_rate)] body frame, one per agent;
    ``obstacles`` (L, 2|3) the whole map, given to every agent (the range cut picks); the
    obstacle slots ``n_obstacles`` (default ``hocbf.max_obstacles`` when obstacles are given).
    Returns per-agent reports (``agents``), the inter-agent COM distance series (``distance``,
    ``t``) and ``min_h_agents_m`` / ``min_h_obstacles_m`` of the plant (no range cut: every
    obstacle), the smallest psi_2 of any returned plan, and the pooled solve-time statistics.
    """
    srb = srb or a1.srb_params(robot_cfg)
    hip_xy = hip_offsets(robot_cfg, srb) if hip_xy is None else hip_xy
    n = len(starts)
    obs = None if obstacles is None or not len(obstacles) else np.asarray(obstacles, dtype=float)
    if obs is not None and n_obstacles is None:
        n_obstacles = robot_cfg.hocbf.max_obstacles
    loops = [_Loop(robot_cfg, srb, solver or robot_cfg.nmpc.solver, cmds[i], hip_xy, plant_dt, obs,
                   start=starts[i], n_neighbours=n - 1, n_obstacles=n_obstacles or 0, formulation=formulation,
                   consensus=consensus, anchored=anchored) for i in range(n)]
    for lp in loops:
        lp.gait.request("trot", 0.0)
    dt = robot_cfg.nmpc.ts_s
    for k in range(int(round(seconds / dt))):
        t = k * dt
        nbs = _osdcp(loops)
        for lp, nb in zip(loops, nbs):
            lp.step(t, nb)
    X = np.stack([np.asarray(lp.log["x"]) for lp in loops])  # (n, T, 12)
    t = np.asarray(loops[0].log["t"])
    d_th = robot_cfg.hocbf.d_th
    out: dict = {"n_agents": n, "t": t.tolist(), "seconds": seconds}
    if n > 1:
        pair = [(i, j) for i in range(n) for j in range(i + 1, n)]
        dist = np.stack([np.linalg.norm(X[i, :, :2] - X[j, :, :2], axis=1) for i, j in pair])  # (P, T)
        out["distance"] = dist.tolist()
        out["pairs"] = pair
        out["min_h_agents_m"] = float(dist.min() - d_th)
    if obs is not None:
        radii = obs[:, 2] if obs.shape[1] > 2 else np.zeros(len(obs))
        d = np.linalg.norm(X[:, :, None, :2] - obs[None, None, :, :2], axis=-1) - radii
        out["min_h_obstacles_m"] = float(d.min() - d_th)
    reps = [lp.report(min(steady_from_s, seconds / 2), lp.h) for lp in loops]
    out["agents"] = reps
    psi = [r["min_psi2_of_plans"] for r in reps if "min_psi2_of_plans" in r]
    out["min_psi2_of_plans"] = float(np.nanmin(psi)) if psi else float("nan")
    out["solve_ms"] = _stats(np.concatenate([lp.log["solve_ms"] for lp in loops]))
    out["cpu_ms"] = _stats(np.concatenate([lp.log["cpu_ms"] for lp in loops]))
    statuses = np.concatenate([lp.log["status"] for lp in loops])
    out["status_counts"] = {str(s): int(c) for s, c in zip(*np.unique(statuses, return_counts=True))}
    return out


def run_consensus(robot_cfg: RobotConfig, *, seconds: float = 6.0, solver: str | None = None, spacing: float = 1.0,
                  speed: float = 0.5, settle_from_s: float = 3.0, srb: a1.SrbParams | None = None) -> dict:
    """Two agents side by side, ``spacing`` apart, on straight anchored references at ``speed``
    (+x), with and without the consensus term. Reported for each: the inter-agent distance at
    the end, its mean absolute gap to the LJ equilibrium 2^(1/6) sigma from ``settle_from_s`` on,
    the first time it comes within half of the initial gap (``t_half_s``), and each agent's
    tracking (velocity RMS, lateral drift from its reference line, height, tilt)."""
    srb = srb or a1.srb_params(robot_cfg)
    hip_xy = hip_offsets(robot_cfg, srb)
    eq = lj_equilibrium(robot_cfg.consensus.sigma)
    starts = [(0.0, 0.0, 0.0), (0.0, spacing, 0.0)]
    cmds = [(speed, 0.0, 0.0)] * 2
    out = {"equilibrium_m": eq, "spacing_m": spacing, "w": robot_cfg.consensus.w,
           "rho_lin_m": robot_cfg.consensus.rho_lin_m}
    for name, on in (("consensus_on", True), ("consensus_off", False)):
        r = run_team(robot_cfg, starts, cmds, seconds=seconds, solver=solver, consensus=on, srb=srb, hip_xy=hip_xy,
                     steady_from_s=settle_from_s)
        d = np.asarray(r["distance"][0])
        t = np.asarray(r["t"])
        gap0 = abs(spacing - eq)
        within = np.flatnonzero(np.abs(d - eq) <= 0.5 * gap0)
        m = t >= settle_from_s
        out[name] = {
            "final_distance_m": float(d[-1]),
            "mean_abs_gap_m": float(np.mean(np.abs(d[m] - eq))),
            "distance_min_m": float(d.min()), "distance_max_m": float(d.max()),
            "t_half_s": float(t[within[0]]) if len(within) else None,
            "status_counts": r["status_counts"],
            "solve_ms": r["solve_ms"], "cpu_ms": r["cpu_ms"],
            "tracking": [a["tracking"] for a in r["agents"]],
            "min_h_agents_m": r["min_h_agents_m"],
        }
    return out


def _random_obstacles(n: int, rng: np.random.Generator, keep_out: np.ndarray, clearance: float,
                      density_per_m2: float, radius: float) -> np.ndarray:
    """``n`` obstacles (x, y, r) uniform in a square centred on the team at constant density (the
    map grows with n), none within ``clearance`` of a start in ``keep_out`` (M, 2)."""
    half = 0.5 * np.sqrt(n / density_per_m2)
    c = keep_out.mean(axis=0)
    pts = []
    while len(pts) < n:
        p = c + rng.uniform(-half, half, 2)
        if np.all(np.linalg.norm(keep_out - p, axis=1) > clearance):
            pts.append(p)
    return np.column_stack([np.array(pts), np.full(n, radius)])


def solver_variant(robot_cfg: RobotConfig, label: str) -> tuple[str, RobotConfig]:
    """A bench solver label: a solver name, or ``sqp_hpipm:direct`` / ``sqp_hpipm:casadi`` (the
    solver with that ``nmpc.hpipm_interface``). Returns (solver, the config to run it with)."""
    solver, _, interface = label.partition(":")
    if solver not in SOLVERS:
        raise ValueError(f"bench nmpc: solver {solver!r} is not one of {SOLVERS} (--solvers {label!r})")
    if not interface:
        return solver, robot_cfg
    if solver != "sqp_hpipm" or interface not in ("casadi", "direct"):
        raise ValueError(f"bench nmpc: {label!r}: only sqp_hpipm takes an interface, casadi or direct")
    nm = robot_cfg.nmpc.model_copy(update={"hpipm_interface": interface})
    return solver, robot_cfg.model_copy(update={"nmpc": nm})


def _cpu_ratios(runs: list[dict]) -> None:
    """Each run's CPU median over IPOPT's in the same configuration (``cpu_ratio_to_ipopt``), where
    the grid ran IPOPT."""
    base = {(r["agents"], r["obstacles"], r["formulation"]): r["cpu_ms"]["median"] for r in runs
            if r["solver"] == "ipopt"}
    for r in runs:
        b = base.get((r["agents"], r["obstacles"], r["formulation"]))
        if b and r["solver"] != "ipopt":
            r["cpu_ratio_to_ipopt"] = r["cpu_ms"]["median"] / b


def run_dnmpc(robot_cfg: RobotConfig, agents=(2, 4), obstacles=(5, 20, 80), *, solvers=SOLVERS,
              formulations=FORMULATIONS, seconds: float = 2.0, seed: int = 0, speed: float = 0.5,
              density_per_m2: float = 0.25, radius: float = 0.1, srb: a1.SrbParams | None = None) -> dict:
    """Solve time of the HOCBF-DNMPC per configuration: for each team size in ``agents`` (side by
    side, 1 m apart, walking +x at ``speed``), each obstacle count in ``obstacles`` (random,
    seeded, ``density_per_m2``: the map grows with the count, so the range cut keeps the
    problem's obstacles to ``hocbf.max_obstacles`` slots), each formulation and each solver: a
    ``seconds`` SRB closed loop of the whole team with OSDCP, consensus as configured.

    Returns ``{"config": ..., "runs": [{"agents", "obstacles", "formulation", "solver",
    "solve_ms" {median, p95, p99, max, mean} (wall, all agents' solves pooled), "cpu_ms" (thread
    CPU time, the same statistics: less sensitive to a shared machine), "status_counts",
    "obstacles_used_mean", "obstacles_dropped_max", "min_h_agents_m", "min_h_obstacles_m",
    "min_psi2_of_plans"}, ...]}``.
    """
    srb = srb or a1.srb_params(robot_cfg)
    hip_xy = hip_offsets(robot_cfg, srb)
    rng_seed = np.random.SeedSequence(seed)
    runs = []
    for n_ag in agents:
        starts = [(0.0, float(i), 0.0) for i in range(n_ag)]
        cmds = [(speed, 0.0, 0.0)] * n_ag
        keep = np.array([s[:2] for s in starts], dtype=float)
        for n_obs in obstacles:
            rng = np.random.default_rng([rng_seed.entropy, n_ag, n_obs])
            obs = _random_obstacles(n_obs, rng, keep, robot_cfg.hocbf.d_th + radius + 0.3, density_per_m2, radius)
            for form in formulations:
                for label in solvers:
                    solver, cfg = solver_variant(robot_cfg, label)
                    r = run_team(cfg, starts, cmds, seconds=seconds, solver=solver, obstacles=obs,
                                 formulation=form, srb=srb, hip_xy=hip_xy)
                    runs.append({
                        "agents": n_ag, "obstacles": n_obs, "formulation": form, "solver": solver,
                        "solve_ms": r["solve_ms"], "cpu_ms": r["cpu_ms"], "status_counts": r["status_counts"],
                        "obstacles_used_mean": float(np.mean([a["obstacles_used"]["mean"] for a in r["agents"]])),
                        "obstacles_dropped_max": int(max(a["obstacles_dropped_max"] for a in r["agents"])),
                        "min_h_agents_m": r.get("min_h_agents_m"), "min_h_obstacles_m": r.get("min_h_obstacles_m"),
                        "min_psi2_of_plans": r["min_psi2_of_plans"],
                    })
                    if label != solver:
                        runs[-1]["solver"], runs[-1]["variant"] = solver, label
    _cpu_ratios(runs)
    hc = robot_cfg.hocbf
    return {"config": {"seconds": seconds, "speed": speed, "seed": seed, "density_per_m2": density_per_m2,
                       "radius_m": radius, "obstacle_range_m": hc.obstacle_range_m, "max_obstacles": hc.max_obstacles,
                       "consensus_w": robot_cfg.consensus.w, "horizon": robot_cfg.nmpc.horizon},
            "runs": runs}
