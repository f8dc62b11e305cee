"""The locomotion controller: gait, footholds and the SRB NMPC (the plan half) over the WBC
(the command half).

``LocomotionPlanner.plan`` (every 10 ms, paper Sec. III): the gait's contact schedule over
the horizon, the feet where they are (stance) or will land (Raibert + capture point, on the
known terrain, or blind on the ground the feet stand on), the reference from the command
above the ground the stance feet stand on, then the NMPC of eq. 14; it returns a
``PlanPacket``, plain data, so the planner can run in the agent's NMPC thread or in a child
process (``nmpc_process``). ``LocomotionController``
holds the command half (every 1 ms, paper Sec. IV): the newest packet interpolated at this
tick, swing-foot trajectories to the footholds, then the WBC QP. In lockstep the plan of a
step boundary is accepted before that tick's command, so a run is reproducible.

``perception.terrain``: ``map`` hands the planner the scenario's height map (``terrain``);
``blind`` (the paper's robots) uses none: the ground is the mean height of the feet that are
down by contact (``gait.TouchDown``), low-passed, and the footholds stand on it
(``footsteps.GroundLevel``, no levelling); a swing foot that touches after half its swing is a
stance foot at once (WBC contact set, NMPC schedule); a stance foot not yet down carries no
force (WBC: it keeps descending, ``swing.late_extension``, and is down once it touches or
stalls over 1 cm above that reference, ``gait.blocked``; NMPC: no force at knot 0).

The scenario's ``controller`` names a registered ``ControllerSpec`` (``common/controllers.py``;
the built-ins in ``agent/controllers/``), which picks the plan half's NMPC, what the NMPC is
handed of the team, and the WBC extras (the same gait, footholds, swing and WBC for all, as in
the paper's V-C comparison). The extra ``com_distance_cbf`` (``wbc_cbf``) is a first-order CBF
on COM distances as hard rows of the WBC QP (``wbc_tasks.com_distance_cbf_rows``), on the
neighbours' and obstacles' positions the plan step hands over in the packet (``PlanPacket.cbf``).
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..common import a1, controllers, msgs
from ..common.config import AgentCfg, RobotConfig
from ..common.robot_model import robot_model
from . import footsteps as fs
from . import slots
from .command import APPROACH_GAIN, APPROACH_STILL_MPS, ARRIVE_M, CommandReference, PlannedReference, approach
from .cbf import body_margin
from .controller import JointCommand, PlanContext, PlanResult
from .deadlock import ReferenceOffset, closing_for, right_hand_bias
from .gait import STUB_FOOTHOLD_M, GaitScheduler, TouchDown, blocked, measured_schedule, stubbed, touching
from . import wbc_tasks as T
from .nmpc import FALLBACK, MAX_ITER, Nmpc
from .state import Measurement, quat_to_rot
from .swing import SwingLegs, late_extension
from .wbc import Wbc, WbcReference, reference_from_plan, wire_to_pin

GROUND_FILTER = 0.2  # per NMPC step: the ground estimate settles over ~50 ms
_STATUS = {"OK": "STATUS_OPTIMAL", MAX_ITER: "STATUS_ACCEPTABLE", FALLBACK: "STATUS_FALLBACK"}


def known_terrain(scenario, robot: RobotConfig):
    """What the agent is told of the ground: the scenario's height map (``perception.terrain:
    map``), or nothing (``blind``, the paper's robots: flat, never read by the planner)."""
    if robot.perception.terrain == "blind":
        return fs.flat
    from ..common import terrain

    return terrain.height_map(scenario)


@dataclass
class PlanPacket:
    """What the plan half hands the command half (plain arrays: it may cross a process)."""

    t0: float
    x: np.ndarray  # (N+1, 12) predicted SRB states
    u: np.ndarray  # (N, 12) GRFs
    footholds: np.ndarray  # (4, 3) foot-sphere centres at each leg's next touch-down
    gait: tuple  # GaitScheduler.state()
    status: int  # Plan.STATUS_*
    solver: str
    mode: str  # "stand" | "trot"
    message: str = ""
    # wbc_cbf: the CBF's points at t0 (K, 2), their velocities (K, 2), thresholds (K,) and active mask (K,)
    cbf: tuple | None = None
    consensus_gain: float = 1.0  # the LJ weight's factor this step (consensus.goal_fade_m)
    accel_released: bool = False  # the NMPC solved this step without its acceleration bound


class LocomotionPlanner:
    """The plan half: gait scheduling, footholds, reference and the NMPC."""

    def __init__(self, robot: RobotConfig, srb: a1.SrbParams, agent: AgentCfg, terrain=fs.flat,
                 n_neighbours: int = 0, n_obstacles: int = 0, plan=None, controller: str = "srb_nmpc"):
        self.ts = robot.nmpc.ts_s
        spec = controllers.get(controller)
        if spec.planner is None:
            raise ValueError(f"controller {controller!r}: no plan half (it is not a locomotion controller)")
        # n_neighbours / n_obstacles > 0: the team's inputs reach the plan half (the spec's
        # nmpc_team: the NMPC's constraints of eq. 14, or its consensus term only)
        self.has_team = n_neighbours > 0 or n_obstacles > 0
        self.n_neighbours, self.n_obstacles = n_neighbours, n_obstacles
        self.controller = controller
        self.cbf_rows = "com_distance_cbf" in spec.wbc_extras  # the packet carries the WBC's CBF points
        self.consensus_only = spec.slots.nmpc_team == "consensus"
        self.d_th = robot.hocbf.d_th
        hc = robot.hocbf
        # hocbf.body_margin (ours): each neighbour's margin grows by what the two bodies need (cbf.body_margin)
        self.body = (hc.body_half_length_m, hc.body_half_width_m, hc.body_clearance_m) if hc.body_margin else None
        self.body_step_m = hc.body_margin_rate_mps * robot.nmpc.ts_s  # its growth per NMPC step at most
        self._body: dict[int, float] = {}  # per neighbour id: this step's body margin
        self.obstacle_radius = robot.hocbf.obstacle_radius  # wbc_cbf rows: d_th + r_l, or d_th to the centre
        self.cbf_range_m = robot.baselines.wbc_cbf.obstacle_range_m
        self.nmpc = spec.planner(robot, srb, n_neighbours, n_obstacles)
        self.N = self.nmpc.N
        self.gait = GaitScheduler(robot.gait.step_time_s)
        self.t_stance = self.gait.trot.stance_s
        self._prepare_nmpc()
        # the NMPC's x is the COM: its reference height is the trunk's nominal one plus the COM offset.
        # The reference: the agent's velocity command, or else the planner's x_ref(t) to its goal
        com_height = robot.stand.nominal_height_m + float(srb.com_offset_body[2])
        if agent.velocity_reference is None and agent.goal is not None:
            if plan is None:
                raise ValueError(f"agent {agent.id}: has a goal and no velocity_reference, but no plan was given "
                                 "(quadflock plan SCENARIO -o FILE; quadflock-agent --plan FILE)")
            self.command_ref = PlannedReference(plan, agent.id, com_height, float(srb.com_offset_body[2]),
                                                max_lead_m=robot.reference.max_lead_m,
                                                held_still_s=robot.reference.held_still_s,
                                                held_still_block_m=robot.reference.held_still_block_m,
                                                held_footholds=robot.reference.held_footholds,
                                                arrive_stand_m=robot.reference.arrive_stand_m)
        else:
            self.command_ref = CommandReference.from_agent(agent, com_height, robot.reference.max_lead_m,
                                                           robot.reference.max_lead_yaw_rad,
                                                           robot.reference.arrive_stand_m)
        self.deadlock = robot.deadlock
        self.offset = ReferenceOffset(robot.deadlock.speed_mps, robot.deadlock.return_mps, robot.deadlock.max_offset_m)
        self._bias = np.zeros(2)
        self.goal = None if agent.goal is None else np.asarray(agent.goal, float)
        self.approach_speed = 0.3  # m/s: back to a standing reference (command.approach)
        self.approach_to_stand = robot.reference.approach_to_stand
        self.goal_fade_m = robot.consensus.goal_fade_m
        self.lj_while_standing = robot.consensus.while_standing
        self.consensus_gain = 1.0  # this step's LJ weight factor (consensus.goal_fade_m)
        self._off_away = False
        # blind: no height map anywhere (self.terrain None: a call would fail)
        self.blind = robot.perception.terrain == "blind"
        self.terrain = None if self.blind else terrain
        # blind, or gait.touchdown "contact" on the map: the schedule follows the measured touch-down
        self.touch = TouchDown(hold_frac=robot.gait.support_hold_frac) \
            if self.blind or robot.gait.touchdown == "contact" else None
        self._holds = None  # touch-down by contact: the last plan's footholds (gait.stubbed)
        self.late_wait_s = robot.gait.late_wait_s if self.touch is not None else 0.0
        self._waited = 0.0  # the trot's clock held for the present late touch-down so far (s)
        self.foot_radius = robot.model.foot_radius_m
        self.fh_params = fs.FootholdParams.from_gait(robot.gait, self.foot_radius)
        tau = robot.gait.foothold_velocity_tau_s  # the footholds' velocity low-pass (0: off)
        self._v_alpha = 1.0 if tau <= 0.0 else self.ts / (tau + self.ts)
        self._v_foot: np.ndarray | None = None
        rm = robot_model(robot)
        model = rm.load_pinocchio()
        self._pin_model, self._pin_data = model, model.createData()
        self._foot_ids = [model.getFrameId(f) for f in rm.foot_frames]
        q_stand = rm.stand_q(robot)
        self.hip_xy = fs.hip_offsets_from_feet(rm.foot_positions(model, q_stand) - q_stand[:3])
        self._q = np.zeros(rm.nq)
        self._ground: float | None = None
        self.mode = "stand"
        self._Plan = msgs.cls("Plan")

    def _foothold_velocity(self, x0: np.ndarray) -> np.ndarray:
        """The COM xy velocity the footholds are placed for: the measured one, or with
        ``gait.foothold_velocity_tau_s`` its first-order low-pass at the plan's rate (a
        non-finite measurement passes through and restarts the filter)."""
        v = np.asarray(x0[3:5], float)
        if self._v_alpha >= 1.0:  # off: nothing kept
            return v
        if not np.isfinite(v).all() or self._v_foot is None:
            self._v_foot = v.copy() if np.isfinite(v).all() else None
            return v
        self._v_foot += self._v_alpha * (v - self._v_foot)
        return self._v_foot.copy()

    def _prepare_nmpc(self) -> None:
        """The NMPC builds ahead what it would build on meeting each schedule of a trot period and
        of the stand (``Nmpc.prepare``; the windows a walk meets most)."""
        prepare = getattr(self.nmpc, "prepare", None)
        if prepare is None:
            return
        trot = self.gait.trot
        windows = [np.ones((self.N, 4))]
        ts = self.ts
        for t0 in np.arange(0.0, trot.period_s, ts):
            windows.append(np.array([trot.contact(t0 + k * ts) for k in range(self.N)], dtype=float))
        prepare(windows)

    def _feet_now(self, m: Measurement) -> np.ndarray:
        q, _ = wire_to_pin(m.base_pos, m.base_quat, m.base_vel, m.base_omega, m.q, m.dq, self._q, None)
        pin.framesForwardKinematics(self._pin_model, self._pin_data, q)
        return np.array([self._pin_data.oMf[f].translation for f in self._foot_ids])

    def plan(self, m: Measurement, ctx: PlanContext | None = None) -> PlanPacket:
        t, x0 = m.t, m.x
        cmd = self.command_ref
        feet_now = self._feet_now(m)
        if not self.blind:
            stance_now, _, t_left = self.gait.leg_phase(t)
            self._ground_update(feet_now, stance_now)
        x_ref, gain_xy = self._reference(t, x0, ctx)
        trotting = self.gait.active is self.gait.trot
        walk = cmd.active(t) or self._off_away or self._stepping_bent()
        # reference.approach_to_stand: a walking robot is brought on to where its gait stops
        approach(x_ref, x0, self.ts, self.approach_speed,
                 stop_m=(0.25 if walk and self.approach_to_stand else 0.5) * ARRIVE_M)
        self.consensus_gain = self._lj_gain(t, gain_xy, walk, trotting)
        if walk and not trotting:
            self.gait.request("trot", t)
            self.mode = "trot"
        elif trotting and not walk:
            self.gait.request("stand", t)  # at the goal: stop at the next step boundary
            self.mode = "stand"
        self._wait_for_late()
        self.gait.update(t)
        contacts = self.gait.schedule(t, self.N, self.ts)
        stance_now, progress, t_left = self.gait.leg_phase(t)
        on_ground, force, terrain = stance_now, contacts, self.terrain
        if self.touch is not None:  # the schedule follows the measured contact
            touch = touching(m.foot_contact, m.foot_force)
            if self._holds is not None:  # a swing foot pressed far from its foothold is stubbed
                touch &= ~stubbed(~stance_now & ~self.touch.down, touch, feet_now, self._holds, STUB_FOOTHOLD_M, np.inf)
                touch |= self._blocked(t, feet_now)
            on_ground = self.touch.update(t, stance_now, progress, touch)
            contacts, force = measured_schedule(contacts, stance_now, on_ground, self.touch.held())
        if self.blind:  # the ground the down feet's
            self._ground_update(feet_now, on_ground)
            terrain = fs.GroundLevel(self._ground or 0.0)
        t_left = np.minimum(t_left, self.gait.trot.period_s)  # standing: inf
        v_des = cmd.foothold_velocity(t, x0) if hasattr(cmd, "foothold_velocity") else cmd.velocity_world(t)
        holds = fs.footholds(m.base_pos[:2], float(x0[8]), self._foothold_velocity(x0), v_des + self._bias,
                             cmd.yaw_rate(t),
                             self.hip_xy, np.where(stance_now, t_left + self.gait.trot.swing_s, t_left),
                             self.t_stance, max(float(x0[2]) - terrain(float(x0[0]), float(x0[1])), 0.05),
                             self.fh_params, terrain)
        feet = self._horizon_feet(contacts, stance_now | on_ground, feet_now, holds)
        self._update_body_margins(ctx, x0)
        team = self._team_args(ctx)
        if team and getattr(self.nmpc, "consensus", False):
            team["consensus_gain"] = self.consensus_gain
        res = self.nmpc.solve(x0, x_ref, force, feet, **team)
        if not np.isfinite(holds).all():  # a non-finite state: keep the feet where they are
            holds = np.where(np.isfinite(feet_now), feet_now, 0.0)
        if self.touch is not None:
            self._holds = holds
        return PlanPacket(t, res.x, res.u, holds, self.gait.state(), int(getattr(self._Plan, _STATUS[res.status])),
                          res.solver, self.mode, res.message, self._cbf_points(x0, ctx) if self.cbf_rows else None,
                          self.consensus_gain, bool(getattr(res, "accel_released", False)))

    def _wait_for_late(self) -> None:
        """``gait.late_wait_s``: while a stance leg was late at the last step, hold the trot's
        clock for this step (the WBC mirrors it with the plan), up to late_wait_s per late
        touch-down; the clock runs again once none is late."""
        if self.late_wait_s <= 0.0:
            return
        if not self.touch.late().any():
            self._waited = 0.0
        elif self._waited + 0.5 * self.ts < self.late_wait_s:
            self.gait.pause(self.ts)
            self._waited += self.ts

    def _blocked(self, t: float, feet_now: np.ndarray) -> np.ndarray:
        """(4,) bool: the late legs held up above their descending reference (``gait.blocked``,
        as the WBC reads them: a calf on a block's edge, no force at the foot), the reference
        being the last plan's foothold ``swing.late_extension`` lower since the scheduled touch-down."""
        late = self.touch.late()
        if not late.any():
            return late
        ref_z = self._holds[:, 2].copy()
        for leg in np.flatnonzero(late):
            ref_z[leg] -= late_extension(t - self.touch.since[leg])[0]
        return blocked(late, feet_now[:, 2], ref_z)

    def _ground_update(self, feet_now: np.ndarray, legs: np.ndarray) -> None:
        """The ground under the robot (``_ground``): the mean height of ``legs``' feet (the
        scheduled stance feet, or blind the feet down by contact), low-passed (GROUND_FILTER)."""
        if legs.any() and np.isfinite(feet_now).all():
            g = float(feet_now[legs, 2].mean()) - self.foot_radius
            self._ground = g if self._ground is None else self._ground + GROUND_FILTER * (g - self._ground)

    def _reference(self, t: float, x0: np.ndarray, ctx: PlanContext | None) -> tuple[np.ndarray, np.ndarray]:
        """x_ref over the horizon: the command's (or plan's), bent by the right-hand rule
        (agent/deadlock.py), and the unbent reference's first xy (what the goal fade measures).
        The command sees the robot in the offset's frame (its lead and arrival rules then hold
        for the bent reference), and the offset is added back."""
        cmd, dl = self.command_ref, self.deadlock
        if getattr(cmd, "held_still_block_m", None) is not None:
            cmd.obstructions = self._obstructions(ctx)
        if cmd.arrive_stand_m is not None:  # reference.arrive_stand_m: no stand while a neighbour is near
            p0 = np.asarray(x0, float)[:2]
            cmd.crowded = ctx is not None and any(
                len(e.xy) and math.hypot(e.xy[0, 0] - p0[0], e.xy[0, 1] - p0[1]) < dl.range_m for e in ctx.neighbours)
        bias = self._bias
        bias[:] = 0.0
        if dl.rule == "right_hand" and ctx is not None and (ctx.neighbours or len(ctx.obstacles)):
            nb = [e for e in ctx.neighbours if len(e.xy)]
            nb_xy = np.array([e.xy[0] for e in nb]).reshape(-1, 2)
            nb_v = np.array([(e.xy[1] - e.xy[0]) / self.ts if e.alive and len(e.xy) > 1 else np.zeros(2)
                             for e in nb]).reshape(-1, 2)
            bias[:] = right_hand_bias(x0[:2], self._rule_velocity(t, x0), nb_xy, nb_v, ctx.obstacles, self.d_th,
                                      dl.speed_mps, dl.range_m, dl.closing_mps,
                                      dl.obstacle_range_m if dl.obstacles else None,
                                      closing_for(dl.closing, cmd.finished(t)), dl.still_mps)
        off = self.offset.step(bias, self.ts)
        if not off.any():
            x_ref = cmd.horizon(t, x0, self.N, self.ts, ground=self._ground or 0.0)
            self._off_away = False
            return x_ref, x_ref[0, 0:2].copy()
        x_shift = np.array(x0, float)
        x_shift[:2] -= off
        x_ref = cmd.horizon(t, x_shift, self.N, self.ts, ground=self._ground or 0.0)
        gain_xy = x_ref[0, 0:2].copy()
        x_ref[:, 0:2] += off + np.outer(np.arange(self.N + 1) * self.ts, bias)
        x_ref[:, 3:5] += bias
        # a bent reference that leaves a standing robot behind (the offset returning after it
        # arrived) has it walk back, with the command's arrival hysteresis
        away = float(np.hypot(*(x_ref[0, 0:2] - x0[:2])))
        self._off_away = away > (0.5 * ARRIVE_M if not self._off_away else 0.25 * ARRIVE_M)
        return x_ref, gain_xy

    def _stepping_bent(self) -> bool:
        """``deadlock.step_when_bent``: the rule bends the reference faster than a standing one
        (APPROACH_STILL_MPS), so the robot trots to follow it instead of leaning after it."""
        return self.deadlock.step_when_bent and math.hypot(self._bias[0], self._bias[1]) > APPROACH_STILL_MPS

    def _rule_velocity(self, t: float, x0: np.ndarray) -> np.ndarray:
        """The reference velocity the right-hand rule weighs: the command's (plan's), or with
        ``deadlock.approach``, where that stands still and the robot is away from its goal, the
        velocity it walks back at (``command.approach``'s: toward the goal at min(speed, gain d))."""
        v = self.command_ref.velocity_world(t)
        if not self.deadlock.approach or self.goal is None or math.hypot(v[0], v[1]) > APPROACH_STILL_MPS:
            return v
        e = self.goal - np.asarray(x0, float)[:2]
        d = math.hypot(e[0], e[1])
        if d <= 0.5 * ARRIVE_M or not math.isfinite(d):
            return v
        return e * (min(self.approach_speed, APPROACH_GAIN * d) / d)

    def _lj_gain(self, t: float, ref_xy: np.ndarray, walk: bool, trotting: bool) -> float:
        """The factor on the LJ weight w this step (eq. 15's consensus term w U, eq. 16), decided
        here once: 0 for a robot told to stand and standing on four feet when
        ``consensus.while_standing`` is false (ours: a standing A1 cannot step toward its
        neighbours, only lean, and a row of four leaned until it fell); it returns with the
        command (or a push that has the robot walk back). Otherwise the goal fade
        (``consensus.goal_fade_m``, ours)."""
        if not walk and not trotting and not self.lj_while_standing:
            return 0.0
        return self._goal_gain(t, ref_xy)

    def _goal_gain(self, t: float, ref_xy: np.ndarray) -> float:
        """The LJ term's factor: 1, fading linearly to 0 over the last ``consensus.goal_fade_m``
        to the goal, measured on the reference and, for a plan, on where its own schedule has
        it (the nearer counts). Never on the robot: with w = 1e5 the LJ well outweighs tracking
        near a neighbour (four_agents: agent 2 held at 0.92 m from arrived agent 1, its plan's
        clock held with it), so a fade on the robot's or the held reference's distance alone
        would never release it; the schedule's does, by the plan's nominal end."""
        if self.goal is None or self.goal_fade_m <= 0.0:
            return 1.0
        d = float(np.hypot(*(np.asarray(ref_xy, float) - self.goal)))
        nominal = self.command_ref.nominal_xy(t)
        if nominal is not None:
            d = min(d, float(np.hypot(*(nominal - self.goal))))
        return min(d / self.goal_fade_m, 1.0) if math.isfinite(d) else 1.0

    def _obstructions(self, ctx: PlanContext | None) -> np.ndarray | None:
        """(M, 3) every neighbour's xy now (its OSDCP estimate at t0) and every perceived obstacle's
        centre, each with its barrier's threshold (d_th + margin, d_th + radius): what
        ``reference.held_still_block_m`` measures a block by."""
        if ctx is None:
            return None
        rows = [[e.xy[0, 0], e.xy[0, 1], self.d_th + self._margin(e)] for e in ctx.neighbours if len(e.xy)]
        obs = np.asarray(ctx.obstacles, float).reshape(-1, 3)
        if len(obs):
            thr = self.d_th + (obs[:, 2] if self.obstacle_radius else 0.0)
            rows += np.column_stack([obs[:, :2], np.broadcast_to(thr, (len(obs),))]).tolist()
        return np.asarray(rows, float).reshape(-1, 3)

    def _cbf_points(self, x0: np.ndarray, ctx: PlanContext | None) -> tuple:
        """wbc_cbf: the WBC's CBF points for this step, fixed slots (``slots.pick``: the nearest
        n_neighbours neighbours at t0, no range cut, then the nearest n_obstacles obstacles within
        ``cbf_range_m`` of the surface): positions at t0 (a
        neighbour's from OSDCP, its estimate at t0), velocities (a neighbour's from its first
        predicted step, a held one's 0), thresholds d_th + margin (neighbour) or + radius
        (obstacle, where ``hocbf.obstacle_radius``), mask."""
        J, L = self.n_neighbours, self.n_obstacles
        pts, vel = np.zeros((J + L, 2)), np.zeros((J + L, 2))
        thr, act = np.full(J + L, self.d_th), np.zeros(J + L)
        if ctx is None:
            return pts, vel, thr, act
        p0 = np.asarray(x0, float)[:2]
        nbs = ctx.neighbours
        if J and nbs:
            pk = slots.pick(np.array([float(np.hypot(*(e.xy[0] - p0))) for e in nbs]), None, J)
            for i, e in enumerate(nbs[j] for j in pk.idx):
                pts[i] = e.xy[0]
                if e.alive and len(e.xy) > 1:
                    vel[i] = (e.xy[1] - e.xy[0]) / self.ts
                thr[i] += self._margin(e)
                act[i] = 1.0
        obs = np.asarray(ctx.obstacles, float).reshape(-1, 3)
        if L and len(obs):
            pk = slots.pick(slots.surface_distance(obs, p0), self.cbf_range_m, L)
            pts[J:J + pk.used] = obs[pk.idx, :2]
            if self.obstacle_radius:  # hocbf.obstacle_radius false: the paper's point obstacles
                thr[J:J + pk.used] += obs[pk.idx, 2]
            act[J:J + pk.used] = 1.0
        return pts, vel, thr, act

    def _update_body_margins(self, ctx: PlanContext | None, x0: np.ndarray) -> None:
        """``hocbf.body_margin``: each neighbour's body margin this step, what the two bodies need
        in their relative pose now (own x0's COM and yaw, the neighbour's estimate at t0 and its
        plan's yaw), grown from the last step's by at most ``hocbf.body_margin_rate_mps`` (a
        neighbour first seen starts from 0), lowered at once."""
        if self.body is None or ctx is None:
            return
        now = {}
        for e in ctx.neighbours:
            want = body_margin(x0[:2], float(x0[8]), e.xy[0], e.yaw, self.d_th, *self.body)
            now[e.agent_id] = min(want, self._body.get(e.agent_id, 0.0) + self.body_step_m)
        self._body = now

    def _margin(self, e) -> float:
        """Neighbour ``e``'s margin on d_th: OSDCP's (a stale plan trusted less) and, with
        ``hocbf.body_margin``, this step's body margin (``_update_body_margins``)."""
        if self.body is None:
            return e.margin_m
        return e.margin_m + self._body.get(e.agent_id, 0.0)

    def _team_args(self, ctx: PlanContext | None) -> dict:
        """The HOCBF's inputs (paper eq. 14): neighbours' predicted COMs by OSDCP and the
        perceived obstacles (the NMPC keeps the nearest in its fixed slots); a neighbour gone
        for good is a static obstacle, its margin as radius."""
        if not self.has_team or ctx is None:
            return {}
        if self.consensus_only:  # the NMPC's consensus term: the live neighbours' predictions only
            live = [e for e in ctx.neighbours if e.alive]
            return {"neighbours": np.stack([e.xy for e in live], axis=1)} if live and self.n_neighbours else {}
        live = [e for e in ctx.neighbours if e.alive]
        gone = [[e.xy[0, 0], e.xy[0, 1], self._margin(e)] for e in ctx.neighbours if not e.alive]
        obs = np.asarray(ctx.obstacles, float).reshape(-1, 3)
        if gone:
            obs = np.concatenate([obs, np.asarray(gone, float)])
        out = {"obstacles": obs if len(obs) and self.n_obstacles else None}  # a spec without obstacle slots: none
        if live:  # a stale plan's neighbour gets its margin added to d_th
            out["neighbours"] = np.stack([e.xy for e in live], axis=1)
            out["neighbour_margins"] = np.array([self._margin(e) for e in live])
        return out

    def _horizon_feet(self, contacts: np.ndarray, stance_now: np.ndarray, feet_now: np.ndarray,
                      holds: np.ndarray) -> np.ndarray:
        """(N, 4, 3) contact points: a stance leg where its foot is, a leg that lands at its foothold."""
        feet = np.zeros((self.N, 4, 3))
        for leg in range(4):
            cur = feet_now[leg] if stance_now[leg] else holds[leg]
            for k in range(self.N):
                if k > 0 and contacts[k, leg] and not contacts[k - 1, leg]:
                    cur = holds[leg]  # touched down within the horizon
                feet[k, leg] = cur
        feet[:, :, 2] -= self.foot_radius  # sphere centre -> contact point
        return feet


class LocomotionController:
    """SRB NMPC over the WBC, for one robot. ``name``: the scenario's controller.

    ``planner``: where the plan half runs — a ``LocomotionPlanner`` in this process (the
    default) or a ``nmpc_process.RemotePlanner`` (the NMPC in a child process, so its solver
    never holds the WBC's interpreter lock)."""

    def __init__(self, robot: RobotConfig, srb: a1.SrbParams, agent: AgentCfg, name: str = "srb_nmpc",
                 terrain=fs.flat, planner=None, n_neighbours: int = 0, n_obstacles: int = 0, plan=None):
        self.name = name
        self.ts = robot.nmpc.ts_s
        self.planner = planner if planner is not None else LocomotionPlanner(
            robot, srb, agent, terrain, n_neighbours=n_neighbours, n_obstacles=n_obstacles, plan=plan,
            controller=name)
        # com_distance_cbf (wbc_cbf): one CBF row per neighbour and obstacle slot, refilled in place every tick
        k = n_neighbours + n_obstacles if "com_distance_cbf" in controllers.get(name).wbc_extras else 0
        self.wbc = Wbc(robot, n_extra_ineq=k)
        self._cbf = T.InequalityTask(np.zeros((k, 6)), np.zeros(k), np.zeros(k), "com_distance_cbf") if k else None
        self._cbf_extra = (self._cbf,) if k else ()
        self._cbf_pts = np.zeros((k, 2))
        self._com_offset = np.asarray(srb.com_offset_body, float)
        self._com_offset_list = self._com_offset.tolist()
        self._wc = np.zeros(3)
        self.cbf_gamma = robot.baselines.wbc_cbf.gamma
        self.cbf_lookahead_s = robot.baselines.wbc_cbf.lookahead_s
        self.gait = GaitScheduler(robot.gait.step_time_s)  # mirrors the planner's
        self.swing = SwingLegs(robot.gait.swing_apex_m, self.gait.trot.swing_s)
        contact = robot.perception.terrain == "blind" or robot.gait.touchdown == "contact"
        # the WBC's stance set by touch-down, at 1 kHz
        self.touch = TouchDown(hold_frac=robot.gait.support_hold_frac) if contact else None
        self.hold_ticks = robot.wbc.hold_ticks  # wbc.hold_ticks: a solve's torques serve this many ticks
        self.held_ticks = 0  # ticks answered with the previous solve's command (wbc.hold_ticks > 1)
        self._held: JointCommand | None = None
        self._held_tick = 0
        self._lock = threading.Lock()
        self._packet: PlanPacket | None = None
        self._ref = WbcReference()
        rm = robot_model(robot)
        self._q = np.zeros(rm.nq)
        self._v = np.zeros(rm.nv)
        self._zeros = np.zeros(12)
        self.wbc_failures = 0
        self.stale_plan_ticks = 0  # ticks commanded past the plan's horizon (its last knot held; realtime: a late NMPC)

    @property
    def mode(self) -> str:
        p = self._packet
        return p.mode if p is not None else "stand"

    @property
    def packet(self) -> PlanPacket | None:
        """The plan the 1 kHz half tracks now (None before the first)."""
        return self._packet

    def take_plan(self, pk: PlanPacket) -> None:
        """Hand the 1 kHz half a new plan (what ``plan`` does with the planner's; ``bench wbc --replay``
        hands it recorded ones)."""
        with self._lock:
            self._packet = pk

    def plan(self, m: Measurement, ctx: PlanContext | None = None) -> PlanResult:
        pk = self.planner.plan(m, ctx)
        self.take_plan(pk)
        return PlanResult(pk.x, pk.u, pk.status, pk.solver, consensus_gain=pk.consensus_gain,
                          accel_released=pk.accel_released, message=pk.message)

    def command(self, m: Measurement) -> JointCommand:
        """The joint command of tick ``m.tick``: a WBC solve, or with ``wbc.hold_ticks`` = n > 1 the
        last solve's command while fewer than n ticks have passed since it (a zero-order hold)."""
        held = self._held
        if held is not None and 0 < m.tick - self._held_tick < self.hold_ticks:
            self.held_ticks += 1
            return held
        out = self._solve(m)
        if self.hold_ticks > 1:
            self._held, self._held_tick = out, m.tick
        return out

    def _solve(self, m: Measurement) -> JointCommand:
        with self._lock:
            pk = self._packet
        q, v = wire_to_pin(m.base_pos, m.base_quat, m.base_vel, m.base_omega, m.q, m.dq, self._q, self._v)
        if pk is None:  # no plan yet (realtime start): joint damping until the first one
            return JointCommand(self.wbc.fallback_torques(v), self._zeros, self._zeros, self._zeros, self._zeros)
        if self.gait.state() != pk.gait:
            self.gait.set_state(pk.gait)
        if m.t - pk.t0 > self.ts * len(pk.u):
            self.stale_plan_ticks += 1
        ref = reference_from_plan(m.t, pk.t0, self.ts, pk.x, pk.u, self._ref)
        stance, progress = self.gait.stance_progress(m.t)  # lists (GaitScheduler.leg_phase's first two)
        ref.contact[:] = stance
        feet_now = self.wbc.foot_positions(q)
        pos, vel, acc = self.swing.update(stance, progress, feet_now, pk.footholds,
                                          None if self.touch is None else self.touch.held())
        if self.touch is not None:  # blind: the stance set by contact (or a blocked late foot), late feet descending
            stance, progress = np.array(stance), np.array(progress)
            touch = touching(m.foot_contact, m.foot_force)
            stub = stubbed(~stance & ~self.touch.down, touch, feet_now, ref.foot_pos)  # pressed far off its last reference
            self.swing.retract(stub)
            touch = (touch & ~stub) | blocked(self.touch.late(), feet_now, ref.foot_pos)
            self.touch.update(m.t, stance, progress, touch)
            ref.contact = self.touch.support()
            late = self.touch.late()
            if late.any():
                self.swing.extend_late(late, m.t - self.touch.since)
        ref.foot_pos[...] = pos
        ref.foot_vel[...] = vel
        ref.foot_acc[...] = acc
        extra = ()
        if self._cbf is not None and pk.cbf is not None:
            pts, pvel, thr, act = pk.cbf
            np.multiply(pvel, m.t - pk.t0, out=self._cbf_pts)  # the points moved on since the plan step
            self._cbf_pts += pts
            R = quat_to_rot(m.base_quat)
            c0, c1, c2 = self._com_offset_list  # the SRB COM: p + R c, v + R (omega x c) (as Measurement.x)
            w0, w1, w2 = m.base_omega.tolist()
            self._wc[:] = (w1 * c2 - w2 * c1, w2 * c0 - w0 * c2, w0 * c1 - w1 * c0)
            p_com = m.base_pos + R @ self._com_offset
            v_com = m.base_vel + R @ self._wc
            T.com_distance_cbf_rows(R, v[0:3], v[3:6], self._com_offset, p_com, v_com, self._cbf_pts, pvel, thr, act,
                                    self.cbf_gamma, self.cbf_lookahead_s, out=self._cbf)
            if math.isfinite(float(self._cbf.l.sum() + self._cbf.C.sum())):  # else: the WBC's own input checks
                extra = self._cbf_extra
        out = self.wbc.step(q, v, ref, extra=extra)
        if not out.ok:
            self.wbc_failures += 1
        tau = out.tau if np.isfinite(out.tau).all() else self.wbc.fallback_torques(v)
        return JointCommand(tau, self._zeros, self._zeros, self._zeros, self._zeros)

    def close(self) -> None:
        close = getattr(self.planner, "close", None)
        if close is not None:
            close()
