"""Config schema: robot (paper parameters), scenario, compose.

Every loader reports a bad file in one line that names the file, the field and the reason
(``ConfigError``). Paper values live in ``configs/robots/a1.yaml``; this module only
gives their types, ranges and defaults where the paper is silent.
"""
from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import re

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

REPO_ROOT = Path(__file__).resolve().parents[2]
# a source tree's configs/; in an installed wheel, the copy shipped as package data (quadflock/configs)
_PACKAGE_CONFIGS = Path(__file__).resolve().parents[1] / "configs"
CONFIG_DIR = REPO_ROOT / "configs" if (REPO_ROOT / "configs" / "robots").is_dir() else _PACKAGE_CONFIGS


class ConfigError(ValueError):
    """A config file is wrong; the message is one line naming file, field and reason."""


class _Strict(BaseModel):
    # strict: no coercion (a YAML ``true`` or ``"3"`` in a number field is an error, not 1 or 3)
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class _Loader(yaml.SafeLoader):
    """YAML 1.2 floats: ``1.0e5`` is a float (YAML 1.1, PyYAML's default, reads it as a string)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                 |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                 |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                 |[-+]?\.(?:inf|Inf|INF)
                 |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."),
)


Finite = Annotated[float, Field(allow_inf_nan=False)]
Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Vec3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
Vec2 = Annotated[list[Finite], Field(min_length=2, max_length=2)]


# --------------------------------------------------------------------------- robot
class ModelCfg(_Strict):
    """Where the robot's URDF comes from and how its parts are named (common/robot_model.py
    builds a ``RobotModel`` from it). The defaults are the A1's."""
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")] = "a1"
    urdf_package: str = "example-robot-data"  # the package whose files hold the URDF (and its meshes)
    urdf_relpath: str = "robots/a1_description/urdf/a1.urdf"
    urdf_file: str | None = None  # a URDF file instead (its package:// meshes still resolved in urdf_package)
    # the wire order: 4 legs x 3 joints (LowState/LowCmd carry 12); names by the formats below
    legs: Annotated[list[str], Field(min_length=4, max_length=4)] = ["FL", "FR", "RL", "RR"]
    joint_kinds: Annotated[list[str], Field(min_length=3, max_length=3)] = ["hip", "thigh", "calf"]
    joint_name_format: str = "{leg}_{kind}_joint"
    foot_frame_format: str = "{leg}_foot"
    root_link: str = "base"  # the free flyer's link
    trunk_link: str = "trunk"
    paper_mass_kg: Pos = 12.45  # paper V-A; the URDF's total (13.74 kg) is what ``srb_mass: urdf`` uses
    # the SRB model's mass (common/robot_model.py srb_params): "urdf" the URDF's total, "paper"
    # ``paper_mass_kg``. The locked inertia is the URDF's either way: the paper gives none
    srb_mass: Literal["urdf", "paper"] = "urdf"
    foot_friction: Pos = 0.8
    foot_radius_m: Pos = 0.02


class StandCfg(_Strict):
    q_leg: Vec3 = [0.0, 0.8, -1.6]  # hip, thigh, calf (rad), every leg
    q_lying: Vec3 = [0.0, 1.2, -2.6]  # the start pose, feet tucked
    kp: Pos = 60.0
    kd: NonNeg = 2.0
    stand_up_time_s: Pos = 1.0
    nominal_height_m: Pos = 0.28


class SafetyCfg(_Strict):
    damping_kd: Pos = 5.0  # joint torques = -kd dq when no live agent commands the robot
    fall_min_height_m: Pos = 0.12
    fall_max_tilt_rad: Pos = 1.0
    # the agent's safety checker (agent/safety.py; ours, the paper has none): joints damped,
    # latched, once the trunk tilts beyond this; = fall_max_tilt_rad, where the sim-host calls it a fall
    stop_max_tilt_rad: Annotated[float, Field(gt=0.0, le=3.141592653589793)] = 1.0


_MOVED_TO_CONTACT = {"mu": "mu", "fz_max_n": "fz_max_n", "friction": "nmpc_cone"}  # nmpc.X -> contact.Y


class NmpcCfg(_Strict):
    horizon: Annotated[int, Field(ge=2, le=100)] = 10  # paper V-A: N = 10
    ts_s: Pos = 0.01  # paper V-A: Ts = 10 ms
    q_p: Vec3 = [1e5, 1e5, 8e6]  # paper V-A
    q_pdot: Vec3 = [5e5, 5e5, 8e6]  # paper V-A
    q_theta: Vec3 = [1e4, 1e4, 1e4]  # paper V-A
    q_omega: Vec3 = [1e4, 1e4, 1e4]  # paper V-A
    p_scale: Pos = 100.0  # paper V-A: P = 100 Q
    r: Pos = 1.0  # paper V-A: R = I
    solver: Literal["ipopt", "sqp_hpipm"] = "sqp_hpipm"
    ipopt_max_iter: Annotated[int, Field(ge=1)] = 8  # paper V-A
    cost_scale: Pos = 1.0e4  # exact rescaling: the solvers see J / cost_scale (same minimiser); paper: none
    ipopt_mu_init: Pos = 1.0e-1  # IPOPT's initial barrier (its default); paper: not given
    # sqp_hpipm (not in the paper): HPIPM's mode, iteration cap, initial barrier, residual bounds
    # (res_g/b/d/m_max; speed_abs stops on res_m only), on the scaled cost; primal warm start
    hpipm_mode: Literal["speed_abs", "speed", "balance", "robust"] = "speed_abs"
    hpipm_iter_max: Annotated[int, Field(ge=1)] = 30
    hpipm_mu0: Pos = 10.0
    hpipm_tol: Pos = 1e-5
    hpipm_warm_start: bool = True
    hpipm_inf: Pos = 1.0e4  # HPIPM's stand-in for infinite bounds (CasADi's 1e8 default stalls it, DESIGN.md)
    # how sqp_hpipm calls HPIPM: through CasADi's conic (every variable of every stage, structures built
    # per call) or directly (agent/nmpc/hpipm_ocp.py: structures built once per force schedule, only the
    # stance legs' forces and the rows that read them or the state: the same QP, a smaller Riccati stage)
    hpipm_interface: Literal["casadi", "direct"] = "direct"
    # sqp_hpipm, HOCBF min form: one more SQP iteration when the solution's nearest neighbour/obstacle
    # differs from the linearisation point's at some stage (the min's kink; ~1.5% of steps)
    hpipm_min_resolve: bool = True
    # ours (paper: no bound): the SRB's horizontal acceleration sum_l f_xy,l / m at every stage, in the
    # trunk frame of x0's yaw (longitudinal, lateral), bounded to what a trot carries (None: no row);
    # named constraints accel/lon and accel/lat, both solvers (docs/notes/lateral.md)
    accel_lon_max_mps2: Pos | None = None
    accel_lat_max_mps2: Pos | None = None

    @model_validator(mode="before")
    @classmethod
    def _moved_to_contact(cls, data: Any) -> Any:
        """The friction cone's fields live in ``contact`` (common/contact.py): say where."""
        if isinstance(data, dict):
            for old, new in _MOVED_TO_CONTACT.items():
                if old in data:
                    raise ValueError(f"nmpc.{old} moved to contact.{new}")
        return data


class ContactCfg(_Strict):
    """The friction cone of paper eq. 14's FC (``common/contact.py``), read by the NMPC and the WBC."""

    mu: Pos = 0.6  # friction coefficient of the cone; paper: not given
    fz_max_n: Pos = 250.0  # normal force cap per foot; paper: not given
    # the cone's shape per user: "cone" sqrt(f_x^2 + f_y^2) <= mu f_z (paper eq. 14's FC; the NMPC
    # only); "box" |f_x|, |f_y| <= mu f_z (linearised, around the circle); "diamond" |f_x| + |f_y| <=
    # mu f_z (MuJoCo's pyramidal cone, inside it)
    nmpc_cone: Literal["box", "diamond", "cone"] = "box"
    wbc_cone: Literal["box", "diamond"] = "diamond"
    # the least normal force the NMPC may plan on a stance foot (N; 0: none): plans that put a trot's
    # weight on one foot of its diagonal pair (the other at 0 N) are the ones robots tipped over from
    nmpc_fz_min_n: Annotated[float, Field(ge=0.0, le=50.0)] = 0.0


class GaitCfg(_Strict):
    step_time_s: Pos = 0.18  # paper V-A: trot, 180 ms steps
    swing_apex_m: Pos = 0.08
    raibert_k: NonNeg = 0.0  # foothold feedback k (v - v_des), s; the capture-point term sqrt(z/g) is always on
    foot_reach_m: Pos = 0.15  # footholds clipped to this horizontal distance from the hip at touch-down
    foot_edge_margin_m: NonNeg = 0.04  # footholds moved off step edges: no step within this of the foot
    foot_edge_search_m: NonNeg = 0.08  # ... searched this far from the nominal foothold (0: off)
    foot_edge_step_m: NonNeg = 0.005  # ... a height change above this is a step
    # ours: with perception.terrain map, whether a scheduled stance leg that has not touched down
    # is a contact at once ("schedule") or, as blind, only once it touches ("contact": the NMPC
    # gives it no force at knot 0, the WBC keeps it descending; agent/gait.TouchDown). Blind: contact.
    touchdown: Literal["schedule", "contact"] = "schedule"
    # ours (touch-down by contact only: blind, or touchdown "contact"): while a stance leg is late,
    # the legs just lifting stay on the ground until it is down, for at most this fraction of their
    # swing, then swing in the time left (agent/gait.touchdown_step; 0: off, they lift on schedule)
    support_hold_frac: Annotated[float, Field(ge=0.0, lt=0.5)] = 0.25
    # ours (touch-down by contact only): while a stance leg is late, the planner holds the trot's
    # clock, one NMPC step at a time, for at most this long per late touch-down (the legs lifting
    # stay in their first part of the swing, inside the support hold, and swing in full once the
    # late foot is down; agent/locomotion.LocomotionPlanner, GaitScheduler.pause; 0: off)
    late_wait_s: Annotated[float, Field(ge=0.0, le=0.5)] = 0.0
    # ours: the COM velocity the footholds are placed for (the hip's projection and the capture-point
    # term), low-passed with this time constant at the NMPC's rate (s; 0: each step's measured velocity).
    # A trunk rocking in a crowd swings the measured velocity by 0.2 m/s in 10 ms, which moves a swing
    # foot's target by up to ~5 cm a step (docs/notes/lateral.md, session 24)
    foothold_velocity_tau_s: Annotated[float, Field(ge=0.0, le=0.5)] = 0.0


class PerceptionCfg(_Strict):
    """What the agent knows of the ground. ``blind`` (the paper's robots: proprioception only):
    footholds and the body height from the ground the stance feet stand on, touch-down found by
    contact. ``map``: the scenario's exact height map for footholds (to compare)."""

    terrain: Literal["blind", "map"] = "map"


class HocbfCfg(_Strict):
    d_th: Pos = 0.6  # paper V-A
    alpha1: Annotated[float, Field(gt=0, le=1)] = 0.1  # paper V-A
    alpha2: Annotated[float, Field(gt=0, le=1)] = 0.05  # paper V-A
    # "min": one h = min(min_j h_ij, min_l h_il) (paper V-A); "per_pair": one psi_2 >= 0 per slot
    formulation: Literal["min", "per_pair"] = "per_pair"
    # range cut (ours): obstacles whose surface is farther, neighbours whose predicted COM is
    # never nearer, are left out; the nearest fill a fixed number of slots (Nmpc's n_obstacles /
    # n_neighbours: pass max_obstacles / max_neighbours), so the problem does not grow with the map
    obstacle_range_m: Pos = 3.0
    neighbour_range_m: Pos = 10.0
    max_obstacles: Annotated[int, Field(ge=0, le=64)] = 8
    max_neighbours: Annotated[int, Field(ge=0, le=16)] = 3
    # ours: h^{i,l} = ||g(x^i) - o^l|| - d_th - r_l (the obstacle's radius widens its threshold);
    # False: the paper's point obstacles, h^{i,l} = ||g(x^i) - o^l|| - d_th (eq. 6). Every
    # controller's obstacle distance reads it (the SRB NMPC's HOCBF, euclid_lip's distance
    # constraint, wbc_cbf's CBF rows); the range cut measures to the surface either way
    obstacle_radius: bool = True
    # ours (paper: the COM distance alone, eq. 6): a neighbour's d_th grows by what the two bodies
    # need beyond it in their relative pose (agent/cbf.body_margin): rectangles of
    # body_half_length_m x body_half_width_m about the COMs, body_clearance_m apart
    body_margin: bool = False
    body_half_length_m: NonNeg = 0.30
    body_half_width_m: NonNeg = 0.16
    body_clearance_m: NonNeg = 0.08
    # ... which grows at most this fast (m/s; it falls at once): a robot turning on the spot changes
    # its own margin faster than the NMPC, which holds it constant over the horizon, can answer
    body_margin_rate_mps: Pos = 0.2


class DeadlockCfg(_Strict):
    """The right-hand rule that breaks the symmetric deadlocks the CBFs alone leave (ours: the
    paper gives none; agent/deadlock.py). A neighbour (or obstacle) that the reference drives
    into, nearer than ``range_m``, bends the agent's reference round it: tangentially to the
    line of sight, to the agent's right for a neighbour (so two agents always turn the same
    way round each other, as a roundabout), to the side the reference already passes on for an
    obstacle. The bend is an offset of the reference that returns once clear."""

    rule: Literal["right_hand", "none"] = "right_hand"
    speed_mps: NonNeg = 0.25  # tangential reference velocity at full weight
    range_m: Pos = 1.3  # COM distance to a neighbour where the bend starts
    obstacle_range_m: Pos = 0.9  # distance to an obstacle's surface where it starts (the planner's paths keep d_th + margin)
    closing_mps: Pos = 0.2  # the reference's approach speed at which the weight is full
    # whose approach weighs a neighbour's bend: "relative", the reference's velocity against j's
    # predicted one (a robot standing at its goal turns too when a neighbour comes up behind it);
    # "own", the agent's reference's speed toward j alone (only the robot that drives into j turns);
    # "own_after_plan", relative while the plan (command) runs, own once it has ended: a robot
    # whose plan has ended keeps its place and the newcomer goes round it
    closing: Literal["relative", "own", "own_after_plan"] = "relative"
    # a neighbour whose predicted speed is below this is passed like an obstacle, on the side the
    # reference already passes it (None: every neighbour to the agent's right)
    still_mps: NonNeg | None = None
    # a robot whose reference stands still away from it (at the goal, the plan's last point)
    # walks back at command.approach's velocity: with ``approach`` the rule takes that velocity as
    # the reference's, so a robot pressed against a neighbour standing between it and its goal
    # is bent round it; false: the reference's own (zero: no bend, the pair stays pressed)
    approach: bool = False
    # a robot standing (arrived, its command done) whose reference the rule bends at more than
    # command.APPROACH_STILL_MPS trots to follow it: standing, it followed the moving reference by
    # leaning over its feet until it tipped (four agents seed 19); false: it stands while bent
    step_when_bent: bool = False
    return_mps: Pos = 0.15  # once clear, the offset returns at most this fast
    max_offset_m: Pos = 1.5
    obstacles: bool = True  # also bend round obstacles the reference drives into


class ConsensusCfg(_Strict):
    w: NonNeg = 1e9  # paper V-A
    eps: Pos = 50.0  # paper V-A
    sigma: Pos = 0.85  # paper V-A (m)
    # ours: below rho_lin_m the LJ potential continues along its tangent (repulsion clipped to
    # |U'(rho_lin_m)|); None: the plain LJ potential
    rho_lin_m: Pos | None = 0.85
    # ours: the LJ weight fades linearly to 0 over the reference's last goal_fade_m to the agent's
    # goal (0: never fades). The team walks together; at the end each robot stands at its own goal
    goal_fade_m: NonNeg = 1.0
    # ours: a robot told to stand (no active command) and standing on four feet carries the LJ term
    # only if this is true (the paper's DNMPC always does): it cannot step toward the LJ well, only lean
    while_standing: bool = False
    # ours (off: the paper's LJ term acts between every pair): a neighbour whose predicted motion over
    # the horizon opposes the robot's reference (negative dot product, both faster than 0.1 m/s) gets
    # no LJ term this step (the HOCBF still keeps d_th): the term models a team walking together
    yield_opposed: bool = False


class ReferenceCfg(_Strict):
    """How the NMPC's reference follows the command (agent/command.py; ours, the paper has none)."""

    # the plan's clock (a planned reference) or the command's anchor (a velocity reference) is
    # held while the reference leads the robot by more than this along its path; None: never held
    max_lead_m: Pos | None = 0.25
    # a velocity command's anchor is turned back while its yaw leads the robot's by more than
    # this (rad); None: never turned back
    max_lead_yaw_rad: Pos | None = 0.35
    # a walking robot's approach to a standing reference (command.approach) runs on to where its
    # gait comes to a stand (0.25 ARRIVE_M, the arrival hysteresis); false: it ends at 0.5 ARRIVE_M
    # and a robot parked between the two trots on the spot until the run ends
    approach_to_stand: bool = False
    # a plan's clock held (max_lead_m) this long (s) stands the horizon at the held point at rest, the
    # footholds a standing robot's, until the clock runs again (agent/command.py PlannedReference);
    # None: a held clock's horizon runs on along the plan from the held point at the plan's speed
    held_still_s: Annotated[float, Field(ge=0.0, le=10.0)] | None = None
    # with held_still_s: only where the lag is a block, a neighbour's or an obstacle's barrier ahead of
    # the robot (along the plan's direction) within this of active (h = distance - d_th - margin or
    # radius, m); None: any held clock
    held_still_block_m: Annotated[float, Field(ge=0.0, le=2.0)] | None = None
    # while the clock is held and a barrier ahead is within held_still_block_m of active, the swing
    # footholds take the robot's own velocity for the desired one (Raibert's and the capture point's
    # feedback vanish: feet for the speed it has, not the plan's); false: the plan's velocity
    held_footholds: bool = False
    # a robot whose command has ended (its goal held) stands where it arrived: within this of its goal
    # and slower than 0.15 m/s, while no neighbour is within deadlock.range_m, its own position becomes
    # its standing reference (agent/command.py ``settle``; pushed 0.1 m from there it walks back to it;
    # a neighbour near: the goal again); None: the reference stays at the goal and a robot hovering
    # short of it trots on the spot (m; at most the eval's 0.3 m goal tolerance)
    arrive_stand_m: Annotated[float, Field(gt=0.0, le=0.3)] | None = None

    @model_validator(mode="after")
    def _footholds_need_a_block(self):
        if self.held_footholds and self.held_still_block_m is None:
            raise ValueError("reference.held_footholds: needs reference.held_still_block_m (what counts as blocked)")
        return self


class SimulatorCfg(_Strict):
    """The physics engine the sim-host runs (simhost/). The paper's simulations ran RaiSim; only
    MuJoCo is available here: a mechanism that cannot be switched, named so its difference
    from the paper is declared like any other (``NOT_RUNNABLE``)."""

    engine: Literal["mujoco", "raisim"] = "mujoco"


class WbcCfg(_Strict):
    rate_hz: Pos = 1000.0
    # ticks each WBC solve's torques are applied for (1: a QP every tick, the paper's 1 kHz WBC; 2: a
    # 500 Hz WBC whose torques the 1 kHz loop holds, as a motor board holds its last command)
    hold_ticks: Annotated[int, Field(ge=1, le=10)] = 1
    kp_pos: Vec3 = [100.0, 100.0, 150.0]
    kd_pos: Vec3 = [20.0, 20.0, 25.0]
    kp_ori: Vec3 = [150.0, 150.0, 100.0]
    kd_ori: Vec3 = [20.0, 20.0, 15.0]
    kp_swing: Pos = 400.0
    kd_swing: Pos = 40.0
    w_trunk: Pos = 10.0
    w_swing: Pos = 10.0
    # ours (paper: none): the swing feet's commanded acceleration (reference + PD) bounded to this norm
    # per foot (m/s^2), its direction kept; None: unbounded (docs/notes/blind.md, session 23)
    swing_accel_max_mps2: Annotated[float, Field(ge=5.0, le=1000.0)] | None = None  # below 5: feet that cannot lift
    w_grf: Pos = 1e-3
    w_reg: Pos = 1e-6  # weight ||dv||^2: keeps the QP's Hessian positive definite
    w_contact_relaxed: Pos = 1e3  # stance-foot acceleration task weight when the full QP fails
    qp_eps_abs: Pos = 1e-4  # ProxSuite absolute tolerance (N, m/s^2 residuals)
    qp_max_iter: Annotated[int, Field(ge=1)] = 100  # ProxSuite iterations per tick
    # bounds on one tick's QP work (never reached in normal runs: at most 18 inner iterations a solve, measured)
    qp_max_iter_in: Annotated[int, Field(ge=1, le=100_000)] = 1500  # ProxSuite inner iterations per outer one
    # a failed QP past this: no relaxed retry (None: off; a wall-clock decision breaks lockstep reproducibility)
    qp_time_budget_ms: Annotated[float, Field(gt=0.0)] | None = None


class EuclidLipCfg(_Strict):
    """The ``euclid_lip`` baseline's DNMPC on the LIP template (paper V-C; the authors' earlier
    DNMPC, Basit_ASME). The paper gives none of these values: ours."""

    horizon: Annotated[int, Field(ge=2, le=100)] = 10  # stages of nmpc.ts_s (the SRB NMPC's N by default)
    q_p: Vec2 = [1.0e3, 1.0e3]  # COM xy tracking
    q_v: Vec2 = [1.0e2, 1.0e2]  # COM xy velocity tracking
    p_scale: Pos = 10.0  # terminal weight P = p_scale Q
    r_acc: NonNeg = 1.0  # ||a||^2, a = g/h (p - p_cop): the COM acceleration
    r_lambda: NonNeg = 1.0e-2  # ||lambda||^2, the COP's convex weights over the stance feet (even split)
    ipopt_max_iter: Annotated[int, Field(ge=1)] = 20
    ipopt_tol: Pos = 1.0e-6


class WbcCbfCfg(_Strict):
    """The ``wbc_cbf`` baseline's first-order CBF on COM distances in the WBC QP (paper V-C). The
    paper gives none of these values: ours."""

    gamma: Pos = 2.5  # 1/s: dh/dt >= -gamma h
    lookahead_s: Pos = 0.1  # T: the constraint is on the COM velocity v + a T (an ECBF with k1 = 1/T, k0 = gamma/T)
    max_obstacles: Annotated[int, Field(ge=0, le=64)] = 8  # obstacle rows (the nearest in range fill them)
    obstacle_range_m: Pos = 3.0  # obstacles whose surface is farther get no row


class BaselinesCfg(_Strict):
    euclid_lip: EuclidLipCfg = EuclidLipCfg()
    wbc_cbf: WbcCbfCfg = WbcCbfCfg()


# "section.field" -> why the paper's value cannot run here: the preset keeps ours and says so
NOT_RUNNABLE = {
    "simulator.engine": "the sim-host runs MuJoCo; RaiSim is not available",
}
_ENGINES_HERE = ("mujoco",)  # simulator.engine values the sim-host can run
# RobotConfig fields that are no section of the robot (the paper's values cannot name them)
_NOT_SECTIONS = ("name", "paper", "deviations")


def _paper_values(robot: "RobotConfig") -> dict[str, Any]:
    """``paper:`` as "section.field" -> the paper's value, each validated by its section's schema
    (a section or field the robot config does not have is a ValueError naming it)."""
    out: dict[str, Any] = {}
    for sec, fields in robot.paper.items():
        if sec in _NOT_SECTIONS or sec not in type(robot).model_fields:
            raise ValueError(f"paper.{sec}: no such robot config section")
        if not isinstance(fields, dict):
            raise ValueError(f"paper.{sec}: expected a mapping of field: the paper's value")
        cur = getattr(robot, sec)
        for f in fields:
            if f not in type(cur).model_fields:
                raise ValueError(f"paper.{sec}.{f}: no such field in {sec}")
        try:
            checked = type(cur).model_validate({**cur.model_dump(), **fields})
        except ValidationError as exc:
            err = exc.errors()[0]
            raise ValueError(f"paper.{sec}.{_loc(err['loc'])}: {err['msg']}") from None
        out.update({f"{sec}.{f}": getattr(checked, f) for f in fields})
    return out


def _in_use(robot: "RobotConfig", key: str) -> Any:
    sec, f = key.split(".", 1)
    return getattr(getattr(robot, sec), f)


def _check_deviations(robot: "RobotConfig") -> None:
    """Every field of ``paper:`` whose value in use differs is named in ``deviations`` (paper V-A
    and the mechanisms); every deviation names a paper field that differs. ValueError, one line."""
    paper = _paper_values(robot)
    for key in robot.deviations:
        if key not in paper:
            raise ValueError(f"deviations.{key}: names no field of paper: (add the paper's value there)")
    for key, value in paper.items():
        used = _in_use(robot, key)
        if used != value and key not in robot.deviations:
            raise ValueError(f"{key} = {used!r} differs from the paper's {value!r}: name it in deviations "
                             f"with the reason")
        if used == value and key in robot.deviations:
            raise ValueError(f"deviations.{key}: listed, but the value equals the paper's")


WBC_RATE_MAX_HZ = 10_000.0
OBSTACLES_MAX = 1000  # a scenario's obstacles, explicit and random (each is in every process's world)


class RobotConfig(_Strict):
    name: str = "a1"
    # the paper's value of every field it gives, by section as below ({nmpc: {horizon: 10}, ...});
    # the values in use are the sections, and each that differs is named in deviations
    paper: dict[str, dict[str, Any]] = {}
    deviations: dict[str, str] = {}  # "section.field": why the value in use differs from the paper's
    model: ModelCfg = ModelCfg()
    stand: StandCfg = StandCfg()
    safety: SafetyCfg = SafetyCfg()
    nmpc: NmpcCfg = NmpcCfg()
    contact: ContactCfg = ContactCfg()
    gait: GaitCfg = GaitCfg()
    perception: PerceptionCfg = PerceptionCfg()
    hocbf: HocbfCfg = HocbfCfg()
    consensus: ConsensusCfg = ConsensusCfg()
    deadlock: DeadlockCfg = DeadlockCfg()
    reference: ReferenceCfg = ReferenceCfg()
    wbc: WbcCfg = WbcCfg()
    simulator: SimulatorCfg = SimulatorCfg()
    baselines: BaselinesCfg = BaselinesCfg()  # the comparison's baseline controllers (paper V-C)

    @model_validator(mode="after")
    def _deviations_documented(self) -> "RobotConfig":
        _check_deviations(self)
        if self.simulator.engine not in _ENGINES_HERE:
            raise ValueError(f"simulator.engine: {self.simulator.engine} cannot run here "
                             f"({NOT_RUNNABLE['simulator.engine']})")
        return self

    @model_validator(mode="after")
    def _rates(self) -> "RobotConfig":
        rate, ts = self.wbc.rate_hz, self.nmpc.ts_s
        if rate > WBC_RATE_MAX_HZ:
            raise ValueError(f"wbc.rate_hz: {rate:g} > {WBC_RATE_MAX_HZ:g}")
        ticks = rate * ts
        if round(ticks) < 1 or abs(ticks - round(ticks)) > 1e-6:
            raise ValueError(f"wbc.rate_hz {rate:g} x nmpc.ts_s {ts:g} = {ticks:g}: an NMPC step must be a whole "
                             f"number (>= 1) of WBC ticks")
        return self

    def paper_values(self) -> dict[str, Any]:
        """``paper:`` as "section.field" -> the paper's value."""
        return _paper_values(self)

    def paper_deviations(self) -> dict[str, tuple]:
        """``section.field`` -> (paper value, value in use) for every deviation in force."""
        return {k: (v, _in_use(self, k)) for k, v in _paper_values(self).items() if _in_use(self, k) != v}


# --------------------------------------------------------------------------- scenario
class TerrainCfg(_Strict):
    type: Literal["flat", "blocks", "heightfield"] = "flat"
    max_height_m: Annotated[float, Field(ge=0, le=0.2, allow_inf_nan=False)] = 0.05
    seed: Annotated[int, Field(ge=0)] = 0
    size_m: Vec2 = [30.0, 30.0]
    block_size_m: Pos = 0.4
    # blocks cover this rectangle [xmin, ymin, xmax, ymax] (within size_m); None: the agents'
    # starts and goals plus a margin (terrain.walk_area). A world family sets it to the whole
    # area its planner may use, so a detour walks on blocks too
    area_m: Annotated[list[Finite], Field(min_length=4, max_length=4)] | None = None

    @field_validator("area_m")
    @classmethod
    def _area_ordered(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and not (v[0] < v[2] and v[1] < v[3]):
            raise ValueError("area_m must be [xmin, ymin, xmax, ymax] with xmin < xmax and ymin < ymax")
        return v


class ObstacleCfg(_Strict):
    x: Finite
    y: Finite
    radius: Pos
    height: Pos = 0.6


class RandomObstaclesCfg(_Strict):
    count: Annotated[int, Field(ge=0, le=1000)]
    region: Annotated[list[Finite], Field(min_length=4, max_length=4)]  # xmin, ymin, xmax, ymax
    radius: Pos = 0.1
    seed: Annotated[int, Field(ge=0)] = 0

    @field_validator("region")
    @classmethod
    def _ordered(cls, v: list[float]) -> list[float]:
        if not (v[0] < v[2] and v[1] < v[3]):
            raise ValueError("region must be [xmin, ymin, xmax, ymax] with xmin < xmax and ymin < ymax")
        return v


class AgentCfg(_Strict):
    id: Annotated[int, Field(ge=1, le=255)]
    start: Vec3  # x, y, yaw
    goal: Vec2 | None = None
    velocity_reference: Vec2 | None = None  # world-frame [vx, vy] (m/s) in place of the planner
    yaw_rate_reference: Finite | None = None  # rad/s, with velocity_reference
    command_start_s: NonNeg = 0.5  # the velocity command starts after the robot has settled


class DisturbanceCfg(_Strict):
    agent: Annotated[int, Field(ge=1, le=255)]
    t: NonNeg
    force: Vec3
    duration_s: Pos


class FaultsCfg(_Strict):
    """Network faults for a chaos run (common/faults.py has the spec grammar): applied by each
    agent's transport to what it receives; seeded (default: the scenario's seed)."""
    seed: Annotated[int, Field(ge=0)] | None = None
    clock: Literal["sim", "wall"] = "sim"  # sim: reproducible in lockstep; wall: realtime runs
    delay: list[str] = []  # e.g. plan:50ms, plan:50ms~10ms
    drop: list[str] = []  # e.g. plan:30%
    partition: list[str] = []  # e.g. agent:1@5.0..7.0

    @model_validator(mode="after")
    def _specs_parse(self) -> "FaultsCfg":
        self.specs()
        return self

    def specs(self) -> list:
        from .faultspec import parse_faults

        return parse_faults(self.delay, self.drop, self.partition)

    @property
    def any(self) -> bool:
        return bool(self.delay or self.drop or self.partition)


class ScenarioConfig(_Strict):
    name: Annotated[str, Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")]
    seed: Annotated[int, Field(ge=0)] = 0
    duration_s: Annotated[float, Field(gt=0, le=3600, allow_inf_nan=False)]
    robot: str = "a1"  # configs/robots/<robot>.yaml
    # changes to that robot config for this scenario only, e.g. {consensus: {w: 0.0}}; merged
    # section by section and validated as a robot config (deviations from the paper included)
    robot_overrides: dict[str, dict[str, Any]] = {}
    terrain: TerrainCfg = TerrainCfg()
    obstacles: Annotated[list[ObstacleCfg], Field(max_length=OBSTACLES_MAX)] = []
    random_obstacles: RandomObstaclesCfg | None = None
    obstacle_uncertainty_m: NonNeg = 0.0
    agents: Annotated[list[AgentCfg], Field(min_length=1)]
    spawn_pose: Literal["stand", "lying"] = "stand"  # robots appear standing, or lying on their bellies
    disturbances: list[DisturbanceCfg] = []
    faults: FaultsCfg | None = None  # network faults (quadflock chaos); None: a clean network
    # no controller line: hocbf_dnmpc when an agent has a goal or a non-zero velocity reference, else stand
    # a registered controller (common/controllers.py; the built-ins: agent/controllers/<name>.py)
    controller: str = "stand"

    @field_validator("controller")
    @classmethod
    def _registered(cls, v: str) -> str:
        from . import controllers  # the registry finds its plug-ins lazily; it imports no config

        controllers.get(v)
        return v

    @model_validator(mode="before")
    @classmethod
    def _default_controller(cls, data: Any) -> Any:
        if isinstance(data, dict) and "controller" not in data and isinstance(data.get("agents"), list):
            def walks(a: Any) -> bool:
                get = a.get if isinstance(a, dict) else (lambda k: getattr(a, k, None))
                v = get("velocity_reference")
                return get("goal") is not None or (v is not None and any(c != 0 for c in v))
            if any(walks(a) for a in data["agents"]):
                data = {**data, "controller": "hocbf_dnmpc"}
        return data

    @model_validator(mode="after")
    def _consistent(self) -> "ScenarioConfig":
        ids = [a.id for a in self.agents]
        if len(set(ids)) != len(ids):
            raise ValueError(f"agent ids must be unique, got {ids}")
        n_obs = len(self.obstacles) + (self.random_obstacles.count if self.random_obstacles is not None else 0)
        if n_obs > OBSTACLES_MAX:
            raise ValueError(f"obstacles + random_obstacles.count: {n_obs} > {OBSTACLES_MAX}")
        for d in self.disturbances:
            if d.agent not in ids:
                raise ValueError(f"disturbance names agent {d.agent}, which is not in agents {ids}")
        return self


# --------------------------------------------------------------------------- compose
class ZenohCfg(_Strict):
    mode: Literal["peer", "client", "router"] = "peer"  # router: the sim-host under access control
    listen: list[str] = []
    connect: list[str] = []
    multicast: bool = True
    # security and anything else Zenoh takes (ops/zenoh_acl.py writes these): a Zenoh json5
    # config file read first, then ``json5`` keys ({"transport/auth/usrpwd/user": "agent1"}),
    # then the fields above
    config_file: str | None = None
    json5: dict[str, Any] = {}


# --------------------------------------------------------------------------- loading
M = TypeVar("M", bound=BaseModel)


def _loc(loc: tuple[Any, ...]) -> str:
    return ".".join(str(p) for p in loc) or "<root>"


def parse(data: Any, model: type[M], source: str) -> M:
    """Validate ``data`` against ``model``; raise ConfigError in one line on failure."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: <root>: expected a mapping, got {type(data).__name__}")
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        more = f" (+{exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
        msg = err["msg"].replace("\n", " ")
        if err["type"] == "extra_forbidden":
            msg = "unknown field"
        raise ConfigError(f"{source}: {_loc(err['loc'])}: {msg}{more}") from None


def load_yaml(path: str | Path, model: type[M]) -> M:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        data = yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else "<parse>"
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{path}: {where}: invalid YAML: {problem}") from None
    return parse(data, model, str(path))


def load_robot(name_or_path: str | Path = "a1") -> RobotConfig:
    p = Path(name_or_path)
    if p.suffix not in (".yaml", ".yml"):
        p = CONFIG_DIR / "robots" / f"{name_or_path}.yaml"
    robot = load_yaml(p, RobotConfig)
    urdf = robot.model.urdf_file
    if urdf is not None and not Path(urdf).expanduser().is_absolute():  # relative to the robot file
        model = robot.model.model_copy(update={"urdf_file": str((p.parent / urdf).resolve())})
        robot = robot.model_copy(update={"model": model})
    return robot


def merge_overrides(base: dict[str, dict] | None, extra: dict[str, dict] | None) -> dict[str, dict]:
    """Robot config overrides ``{section: {field: value}}``: ``extra``'s over a copy of ``base``'s,
    field by field (``extra`` wins); neither is changed."""
    merged = {k: dict(v) for k, v in (base or {}).items()}
    for section, fields in (extra or {}).items():
        merged.setdefault(section, {}).update(fields)
    return merged


def parse_override(text: str, where: str = "--set") -> tuple[str, str, Any]:
    """``SECTION.FIELD=VALUE`` (a robot config field; VALUE read as YAML: ``none`` is the string,
    ``null`` None, ``0.3`` a float, ``true`` a bool) -> (section, field, value), for a scenario's
    ``robot_overrides``; ``deviations.SECTION.FIELD=REASON`` declares a deviation for the run (REASON
    taken as written, not as YAML: it may hold ": "). A malformed one is a one-line ConfigError
    naming ``where``."""
    key, eq, raw = text.partition("=")
    section, dot, field = key.strip().partition(".")
    if not (eq and dot and section and field) or ("." in field) != (section == "deviations"):
        raise ConfigError(f"{where} {text!r}: expected SECTION.FIELD=VALUE, e.g. deadlock.rule=none")
    if not raw.strip():
        raise ConfigError(f"{where} {text!r}: no VALUE")
    if section == "deviations":
        return section, field, raw.strip()
    try:
        value = yaml.load(raw, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass (1.0e5 a float)
    except yaml.YAMLError:
        raise ConfigError(f"{where} {text!r}: VALUE is not YAML") from None
    return section, field, value


def robot_for(scenario: ScenarioConfig, name_or_path: str | Path | None = None) -> RobotConfig:
    """The scenario's robot config (``robot``, or ``name_or_path``) with its ``robot_overrides``."""
    return apply_robot_overrides(load_robot(name_or_path or scenario.robot), scenario.robot_overrides,
                                 f"scenario {scenario.name}: robot_overrides")


def apply_robot_overrides(robot: RobotConfig, overrides: dict[str, dict[str, Any]], where: str) -> RobotConfig:
    """``robot`` with ``{section: {field: value}}`` replaced, validated; a bad one is a ConfigError
    naming ``where``. A field set back to the paper's value drops its deviation for this config
    (``paper_deviations`` then lists the deviations in force)."""
    if not overrides:
        return robot
    data = robot.model_dump()
    for section, fields in overrides.items():
        if section == "paper" or section not in data or not isinstance(data[section], dict) \
                or not isinstance(fields, dict):
            raise ConfigError(f"{where}.{section}: no such robot config section")
        data[section] = {**data[section], **fields}
    paper = _paper_values(robot)  # robot is valid: its paper: validates
    for section, fields in overrides.items():
        for f in fields if section != "deviations" else ():
            key = f"{section}.{f}"
            if key in paper and fields[f] == paper[key]:
                data["deviations"].pop(key, None)
    return parse(data, RobotConfig, where)


PRESETS = ("paper",)


def preset_overrides(robot: RobotConfig, preset: str) -> tuple[dict[str, dict[str, Any]], dict[str, str]]:
    """``--preset paper``: robot_overrides setting every field of ``paper:`` to the paper's value
    (w = 1e9 and IPOPT-8 included: used as written, never substituted), and the fields kept as
    ours because the paper's value cannot run here ("section.field" -> why, ``NOT_RUNNABLE``)."""
    if preset not in PRESETS:
        raise ConfigError(f"--preset: unknown {preset!r} (known: {', '.join(PRESETS)})")
    out: dict[str, dict[str, Any]] = {}
    kept: dict[str, str] = {}
    for key, value in robot.paper_values().items():
        if key in NOT_RUNNABLE:
            kept[key] = NOT_RUNNABLE[key]
            continue
        sec, f = key.split(".", 1)
        out.setdefault(sec, {})[f] = value
    return out, kept


def with_preset(scenario: ScenarioConfig, preset: str | None) -> ScenarioConfig:
    """``scenario`` with the preset's robot overrides merged over its own ``robot_overrides``
    (the preset's values win: ``intersect``'s w = 0 becomes the paper's 1e9); None: unchanged."""
    if preset is None:
        return scenario
    overrides, _ = preset_overrides(load_robot(scenario.robot), preset)
    merged = {k: dict(v) for k, v in scenario.robot_overrides.items()}
    for section, fields in overrides.items():
        merged[section] = {**merged.get(section, {}), **fields}
    return scenario.model_copy(update={"robot_overrides": merged})


def load_scenario(path: str | Path) -> ScenarioConfig:
    p = Path(path)
    if not p.exists() and p.suffix == "" and (CONFIG_DIR / "scenarios" / f"{p}.yaml").exists():
        p = CONFIG_DIR / "scenarios" / f"{p}.yaml"
    return load_yaml(p, ScenarioConfig)


def obstacle_list(scn: ScenarioConfig) -> list[ObstacleCfg]:
    """The scenario's true obstacles: the explicit list plus the seeded random ones."""
    obs = list(scn.obstacles)
    ro = scn.random_obstacles
    if ro is not None and ro.count:
        rng = np.random.default_rng(ro.seed)
        xs = rng.uniform(ro.region[0], ro.region[2], ro.count)
        ys = rng.uniform(ro.region[1], ro.region[3], ro.count)
        obs += [ObstacleCfg(x=float(x), y=float(y), radius=ro.radius) for x, y in zip(xs, ys)]
    return obs


def perceived_obstacles(scn: ScenarioConfig) -> tuple[np.ndarray, np.ndarray]:
    """True obstacle centres and the perceived ones (true + seeded error of at most the uncertainty)."""
    obs = obstacle_list(scn)
    true = np.array([[o.x, o.y] for o in obs], float).reshape(-1, 2)
    u = scn.obstacle_uncertainty_m
    if u <= 0 or not len(true):
        return true, true.copy()
    rng = np.random.default_rng([scn.seed, 7])
    r = u * np.sqrt(rng.uniform(0, 1, len(true)))
    th = rng.uniform(0, 2 * np.pi, len(true))
    return true, true + np.c_[r * np.cos(th), r * np.sin(th)]


def process_config(scenario: str | Path, robot: str, mode: str, zenoh_mode: str, listen: list[str],
                   connect: list[str], multicast: bool, zenoh_config: str | None = None
                   ) -> tuple[ScenarioConfig, RobotConfig, ZenohCfg]:
    """What every process of a run reads from its command line: scenario, robot, Zenoh
    (``zenoh_config``: a Zenoh json5 file, e.g. the security config ops/zenoh_acl.py writes);
    a bad value raises ConfigError (or ValueError) in one line."""
    if mode not in ("lockstep", "realtime"):
        raise ConfigError(f"--mode: expected lockstep or realtime, got {mode!r}")
    if zenoh_mode not in ("peer", "client", "router"):
        raise ConfigError(f"--zenoh-mode: expected peer, client or router, got {zenoh_mode!r}")
    if zenoh_config and not Path(zenoh_config).is_file():
        raise ConfigError(f"--zenoh-config: {zenoh_config}: no such file")
    scn = load_scenario(scenario)
    return scn, robot_for(scn, robot or None), ZenohCfg(mode=zenoh_mode, listen=listen, connect=connect,
                                                        multicast=multicast, config_file=zenoh_config or None)
