"""The WBC closed on MuJoCo, alone (no NMPC): a stand-in reference, a loop, a benchmark.

``TrotReference`` plays the NMPC's part: a constant stand pose (or a pose integrated from a
constant velocity), GRFs = m g shared by the stance legs, the contact schedule from
``GaitScheduler``, footholds from ``footsteps``, swing trajectories from ``swing``.
``simulate`` runs one robot in a flat MuJoCo world at 1 kHz (read_state -> Wbc.step ->
write_torques -> mj_step) and logs what the tests check; ``run`` is ``quadflock bench wbc``:
the WBC's tick time (model update + QP build + solve) during a trot in place.

A harness, not product code (``quadflock.bench`` may import agent and simhost): it imports
``quadflock.simhost.world`` (and so MuJoCo) inside ``simulate`` only, so importing it stays
MuJoCo-free.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from ..common import a1
from ..common.config import RobotConfig, ScenarioConfig
from ..agent.footsteps import FootholdParams, Terrain, flat, footholds, hip_offsets_from_feet
from ..agent.gait import GaitScheduler
from ..agent.state import quat_to_rot, rot_to_zyx
from ..agent.swing import SwingLegs
from ..agent.wbc import Wbc, WbcReference, state_to_pin, weight_share_grf

Reference = Callable[[float, np.ndarray, np.ndarray], WbcReference]


class TrotReference:
    """A constant-velocity trunk reference with a trot (or a stand) under it.

    The base reference starts at ``start`` = (x, y, yaw) at ``height`` (default
    ``stand.nominal_height_m``) and moves at ``v_des`` (world xy, m/s) from ``t_move``; the
    trot starts at ``t_trot`` (None: stand on four feet throughout). The COM reference is
    the base reference plus the SRB COM offset.
    """

    def __init__(self, wbc: Wbc, robot_cfg: RobotConfig, start=(0.0, 0.0, 0.0), v_des=(0.0, 0.0),
                 height: float | None = None, t_trot: float | None = 0.3, t_move: float = 0.5,
                 terrain: Terrain = flat):
        self.wbc = wbc
        self.cfg = robot_cfg
        self.start = np.asarray(start, dtype=float)
        self.v_des = np.asarray(v_des, dtype=float)
        self.height = robot_cfg.stand.nominal_height_m if height is None else float(height)
        self.t_trot, self.t_move = t_trot, float(t_move)
        self.terrain = terrain
        g = robot_cfg.gait
        self.sched = GaitScheduler(g.step_time_s)
        self.swing = SwingLegs(g.swing_apex_m, self.sched.trot.swing_s)
        self.params = FootholdParams.from_gait(g, robot_cfg.model.foot_radius_m)
        q_stand = a1.stand_q(robot_cfg)
        self.hips = hip_offsets_from_feet(wbc.foot_positions(q_stand) - q_stand[:3])
        self.ref = WbcReference()
        self._started = False
        self.feet = np.zeros((4, 3))

    def base_xy(self, t: float) -> np.ndarray:
        return self.start[:2] + self.v_des * max(t - self.t_move, 0.0)

    def __call__(self, t: float, q: np.ndarray, v: np.ndarray) -> WbcReference:
        ref, wbc = self.ref, self.wbc
        if self.t_trot is not None and not self._started and t >= self.t_trot:
            self.sched.request("trot", t)
            self._started = True
        self.sched.update(t)
        in_stance, prog, left = self.sched.leg_phase(t)
        moving = t >= self.t_move
        v_des = self.v_des if moving else np.zeros(2)
        # trunk: base pose reference -> COM reference
        yaw = self.start[2]
        c, s = math.cos(yaw), math.sin(yaw)
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        p_base = np.array([*self.base_xy(t), self.height + self.terrain(*self.base_xy(t))])
        ref.com_pos = p_base + Rz @ wbc.com_offset
        ref.com_vel = [v_des[0], v_des[1], 0.0]
        ref.theta = [0.0, 0.0, yaw]
        ref.contact = in_stance
        ref.grf = weight_share_grf(wbc.mass, in_stance)
        # feet
        R = wbc_rotation(q)
        v_world = R @ v[0:3]
        yaw_now = math.atan2(R[1, 0], R[0, 0])
        yaw_rate = float((R @ v[3:6])[2])
        self.feet = wbc.foot_positions(q)
        holds = footholds(q[0:2], yaw_now, v_world[:2], v_des, yaw_rate, self.hips, left, self.sched.trot.stance_s,
                          ref.com_pos[2] - self.terrain(*q[0:2]), self.params, self.terrain, legs=~in_stance)
        pos, vel, acc = self.swing.update(in_stance, prog, self.feet, holds)
        ref.foot_pos, ref.foot_vel, ref.foot_acc = pos, vel, acc
        return ref


def wbc_rotation(q: np.ndarray) -> np.ndarray:
    """Body-to-world rotation of a Pinocchio configuration (quaternion x y z w at q[3:7])."""
    return quat_to_rot((q[6], q[3], q[4], q[5]))


def _scenario(x: float, y: float, yaw: float) -> ScenarioConfig:
    return ScenarioConfig.model_validate({"name": "wbc-bench", "duration_s": 10.0, "terrain": {"type": "flat"},
                                          "agents": [{"id": 1, "start": [x, y, yaw]}]})


def simulate(robot_cfg: RobotConfig, seconds: float, reference: Reference | None = None, wbc: Wbc | None = None,
             start=(0.0, 0.0, 0.0), stop_on_fall: bool = True) -> dict[str, np.ndarray]:
    """One A1 on flat ground under the WBC for ``seconds`` (1 kHz), from the ``stand`` keyframe.

    ``reference(t, q, v) -> WbcReference`` (default: ``TrotReference`` trotting in place).
    Returns per tick: ``t``, ``pos`` (base, world), ``rpy`` (ZYX), ``vel`` (world),
    ``contact`` (measured), ``planned`` (the stance set the QP used), ``tau``, ``ok``,
    ``relaxed`` (the stance constraint had to be relaxed),
    ``tick_s``, ``iterations``, ``slip`` (mean horizontal speed of the feet that are both
    planned and measured in stance, m/s), and ``fell`` (trunk below safety.fall_min_height_m
    or tilted beyond safety.fall_max_tilt_rad).
    """
    import mujoco

    from ..simhost import world as sim_world

    world = sim_world.build_world(_scenario(*start), robot_cfg)
    model = world.model
    data = mujoco.MjData(model)
    world.reset(data, "stand")
    idx = world.robots[1]
    wbc = wbc if wbc is not None else Wbc(robot_cfg)
    reference = reference if reference is not None else TrotReference(wbc, robot_cfg, start)
    n = int(round(seconds / sim_world.TIMESTEP_S))
    log = {k: np.zeros((n, 3)) for k in ("pos", "rpy", "vel")}
    log.update(t=np.zeros(n), contact=np.zeros((n, 4), bool), planned=np.zeros((n, 4), bool), tau=np.zeros((n, 12)),
               ok=np.zeros(n, bool), relaxed=np.zeros(n, bool), tick_s=np.zeros(n), iterations=np.zeros(n, int), slip=np.zeros(n))
    st = sim_world.new_state()
    q, v = np.zeros(a1.NQ), np.zeros(a1.NV)
    feet_prev = None
    fell = False
    k = 0
    for k in range(n):
        sim_world.read_state(model, data, idx, out=st)
        state_to_pin(st, q, v)
        ref = reference(st.time, q, v)
        out = wbc.step(q, v, ref)
        sim_world.write_torques(data, idx, out.tau)
        mujoco.mj_step(model, data)
        R = wbc_rotation(q)
        log["t"][k] = st.time
        log["pos"][k], log["vel"][k], log["rpy"][k] = st.pos, st.vel, rot_to_zyx(R)
        log["contact"][k], log["planned"][k], log["tau"][k] = st.contact, out.contact, out.tau
        log["ok"][k], log["tick_s"][k], log["iterations"][k] = out.ok, out.tick_s, out.iterations
        log["relaxed"][k] = out.status.startswith("relaxed")
        feet = getattr(reference, "feet", None)
        if feet is not None and feet_prev is not None:
            both = out.contact & st.contact
            if both.any():
                log["slip"][k] = float(np.linalg.norm((feet - feet_prev)[both, :2], axis=1).mean() / sim_world.TIMESTEP_S)
        feet_prev = None if feet is None else feet.copy()
        tilt = math.acos(max(-1.0, min(1.0, R[2, 2])))
        if st.pos[2] < robot_cfg.safety.fall_min_height_m or tilt > robot_cfg.safety.fall_max_tilt_rad:
            fell = True
            if stop_on_fall:
                break
    m = k + 1
    out_log = {key: val[:m] for key, val in log.items()}
    out_log["fell"] = np.array(fell)
    return out_log


def tick_stats(tick_s: np.ndarray) -> dict[str, float]:
    ms = np.asarray(tick_s) * 1e3
    return {"median": float(np.median(ms)), "p95": float(np.percentile(ms, 95)),
            "p99": float(np.percentile(ms, 99)), "max": float(ms.max())}


def run(robot_cfg: RobotConfig, seconds: float = 5.0, gil: bool = True) -> dict:
    """``quadflock bench wbc``: WBC tick time (ms: median, p95, p99, max) during a MuJoCo trot
    in place of ``seconds``, with how the trot went."""
    wall0 = time.perf_counter()
    log = simulate(robot_cfg, seconds)
    t = log["t"]
    trot = t >= 0.5
    z, rpy = log["pos"][:, 2], log["rpy"]
    report = {
        "wbc_tick_ms": tick_stats(log["tick_s"]),
        "ticks": int(len(t)),
        "qp_failures": int((~log["ok"]).sum()),
        "qp_relaxed": int(log["relaxed"].sum()),
        "qp_iterations_median": float(np.median(log["iterations"])),
        "fell": bool(log["fell"]),
        "trunk_height_m": {"min": float(z[trot].min()), "max": float(z[trot].max())} if trot.any() else {},
        "max_abs_roll_rad": float(np.abs(rpy[trot, 0]).max()) if trot.any() else 0.0,
        "max_abs_pitch_rad": float(np.abs(rpy[trot, 1]).max()) if trot.any() else 0.0,
        "sim_time_s": float(t[-1] + 1e-3) if len(t) else 0.0,
        "wall_time_s": time.perf_counter() - wall0,
    }
    if gil:  # the WBC's 1 kHz slots with the NMPC beside it: in a thread, and in a child process
        from . import gil as gil_bench

        g = gil_bench.run(robot_cfg, seconds)
        c = gil_bench.run_child(robot_cfg, seconds)["together_nmpc_in_child_process"]
        report["deadline_miss_share"] = {
            "wbc_alone": g["wbc_alone"]["wbc_missed_share"],
            "nmpc_thread": g["together"]["wbc_missed_share"],
            "nmpc_child_process": c["wbc_missed_share"],
        }
        report["wbc_tick_ms_with_nmpc"] = {"nmpc_thread": g["together"]["wbc_tick_ms"],
                                           "nmpc_child_process": c["wbc_tick_ms"]}
        report["nmpc_solve_ms_beside_wbc"] = {"alone": g["nmpc_alone"]["nmpc_solve_ms"],
                                              "nmpc_thread": g["together"]["nmpc_solve_ms"],
                                              "nmpc_child_process": c["nmpc_solve_ms"]}
    return report
