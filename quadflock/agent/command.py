"""The agent's command: a velocity reference from the scenario (in place of the planner).

The reference is anchored in time, not re-integrated from the measured state every step:
the robot is pulled back onto the commanded line after a push or a slip instead of
forgetting the error. It never leads the robot by more than ``max_lead_m`` (``reference.max_lead_m``;
None: no limit, the paper's) nor by more than ``max_lead_yaw`` in yaw (``reference.max_lead_yaw_rad``;
None: no limit), so a robot that falls
behind is not yanked, and it stops at the agent's goal (if any), where the gait comes to a stand.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..common.config import AgentCfg
from .srb import NX

_YAW = 8


def trapezoid(distance: float, speed: float, accel: float, tau: float) -> tuple[float, float]:
    """Arc length and speed at time ``tau`` >= 0 of a rest-to-rest trapezoidal profile over
    ``distance`` (inf: accelerate to ``speed`` and cruise) with acceleration bound ``accel``."""
    if speed <= 0.0 or distance <= 0.0:
        return 0.0, 0.0
    v = min(speed, math.sqrt(accel * distance)) if math.isfinite(distance) else speed
    t_acc = v / accel
    d_acc = 0.5 * v * t_acc
    t_cruise = (distance - 2.0 * d_acc) / v if math.isfinite(distance) else math.inf
    if tau <= t_acc:
        return 0.5 * accel * tau * tau, accel * tau
    if tau <= t_acc + t_cruise:
        return d_acc + v * (tau - t_acc), v
    td = tau - t_acc - t_cruise
    if td >= t_acc:
        return distance, 0.0
    return distance - d_acc + v * td - 0.5 * accel * td * td, v - accel * td


ARRIVE_M = 0.2  # a robot farther than half of this from a standing reference walks to it
APPROACH_STILL_MPS = 0.05  # m/s: a reference slower than this stands still (approach, the rule's walk-back)
APPROACH_GAIN = 1.0  # 1/s: a standing reference d away is approached at min(speed, gain d)


def approach(x_ref: np.ndarray, x0: np.ndarray, dt: float, speed: float, gain: float = APPROACH_GAIN,
             still_mps: float = APPROACH_STILL_MPS, stop_m: float = 0.5 * ARRIVE_M) -> bool:
    """A robot more than ``stop_m`` from a reference that stands still (at its goal, after being
    pushed or bent round a neighbour) walks back to it: the horizon's xy becomes a ramp from the
    robot toward the standing point at min(speed, gain d), its velocity that speed (why:
    docs/notes/reference.md, "Approach"; ``reference.approach_to_stand`` passes 0.25 ARRIVE_M for a
    walking robot, where its gait stops). In place; True when it applied."""
    x0 = np.asarray(x0, float)
    if np.abs(x_ref[:, 3:5]).max() > still_mps:
        return False
    target = x_ref[-1, 0:2].copy()
    e = target - x0[:2]
    d = float(np.hypot(*e))
    if d <= stop_m or not math.isfinite(d):
        return False
    u = e / d
    v = min(speed, gain * d)
    n = x_ref.shape[0]
    s = np.minimum(v * dt * np.arange(n), d)
    x_ref[:, 0:2] = x0[:2] + np.outer(s, u)
    x_ref[:, 3:5] = np.where((s < d)[:, None], v * u, 0.0)
    return True


SETTLE_MPS = 0.15  # reference.arrive_stand_m: a robot slower than this near its goal has arrived


def settle(stand_xy: np.ndarray | None, x0: np.ndarray, goal: np.ndarray | None, radius: float | None,
           crowded: bool = False) -> np.ndarray | None:
    """``reference.arrive_stand_m``: where a robot whose command has ended stands. Once it is
    within ``radius`` of its goal and slower than SETTLE_MPS, its own xy then, kept from then on
    (returned as given) while no neighbour is near (``crowded``: one within ``deadlock.range_m``,
    set by the planner each step); crowded, before that, or with no radius or goal: None, the
    reference at the goal (a robot trotting on the spot can step aside; a standing one cannot).
    Why: a trot toward a goal it hovers ~0.1 m short of never comes to a stand (the arrival
    hysteresis wants 0.25 ARRIVE_M), and a standing robot told to stand where it is not leans
    after the point instead of stepping (docs/notes/reference.md, "Standing where it arrived")."""
    if crowded:
        return None
    if stand_xy is not None or radius is None or goal is None:
        return stand_xy
    x0 = np.asarray(x0, float)
    if math.hypot(x0[0] - goal[0], x0[1] - goal[1]) <= radius and math.hypot(x0[3], x0[4]) < SETTLE_MPS:
        return x0[:2].copy()
    return None


def _stand_where_arrived(ref: np.ndarray, stand_xy, x0, goal, radius, crowded: bool) -> np.ndarray | None:
    """``settle``, and a horizon ``ref`` (in place) standing at its point where there is one."""
    stand_xy = settle(stand_xy, x0, goal, radius, crowded)
    if stand_xy is not None:
        ref[:, 0:2] = stand_xy
    return stand_xy


@dataclass
class CommandReference:
    v_world: np.ndarray  # (2,) commanded COM velocity, world frame (m/s)
    wz: float  # commanded yaw rate (rad/s)
    t_start: float  # the command starts (the robot has settled)
    height: float  # COM reference height above the ground (m)
    goal: np.ndarray | None = None  # (2,) stop there
    accel: float = 0.5  # m/s^2 and rad/s^2: start and stop ramps
    max_lead_m: float | None = 0.25  # reference.max_lead_m (ours); None: the anchor is never slid back
    max_lead_yaw: float | None = 0.35  # reference.max_lead_yaw_rad (ours); None: the yaw anchor is never turned back
    arrive_stand_m: float | None = None  # reference.arrive_stand_m (ours): ``settle``'s radius; None: off
    crowded: bool = False  # a neighbour within deadlock.range_m this step (the planner sets it): ``settle``
    _anchor_xy: np.ndarray | None = field(default=None, repr=False)
    _stand_xy: np.ndarray | None = field(default=None, repr=False)  # ``settle``'s point, once arrived
    _anchor_yaw: float = 0.0
    _anchor_t: float = 0.0
    _done: bool = False
    _away: bool = False

    @classmethod
    def from_agent(cls, agent: AgentCfg, height: float, max_lead_m: float | None = 0.25,
                   max_lead_yaw: float | None = 0.35, arrive_stand_m: float | None = None) -> "CommandReference":
        v = np.asarray(agent.velocity_reference or (0.0, 0.0), float)
        wz = float(agent.yaw_rate_reference or 0.0)
        goal = np.asarray(agent.goal, float) if agent.goal is not None else None
        return cls(v, wz, float(agent.command_start_s), height, goal, max_lead_m=max_lead_m, max_lead_yaw=max_lead_yaw,
                   arrive_stand_m=arrive_stand_m)

    @property
    def moving(self) -> bool:
        return bool(np.any(self.v_world != 0.0) or self.wz != 0.0)

    def active(self, t: float) -> bool:
        """The robot should be walking at ``t``: commanded and not yet at the goal, or away
        from where the reference stands (a standing robot cannot shift its COM by much)."""
        return (self.moving and t >= self.t_start and not self._done) or self._away

    def velocity_world(self, t: float) -> np.ndarray:
        return self.v_world if self.active(t) else np.zeros(2)

    def finished(self, t: float) -> bool:
        """The command has come to its end (its goal reached, or no motion commanded), wherever
        the robot is now."""
        return self._done or not self.moving

    def nominal_xy(self, t: float) -> None:
        """A velocity command has no schedule to its goal (its anchor slides with the robot)."""
        return None

    def yaw_rate(self, t: float) -> float:
        return self.wz if self.active(t) else 0.0

    def _pose_at(self, tau: float) -> tuple[np.ndarray, float, np.ndarray, float]:
        """Reference (xy, yaw, v_xy, wz) at time ``tau`` (the anchor must be set): from the
        anchor along the commanded direction with a trapezoidal speed profile, stopping at
        the goal's projection on the commanded line."""
        dt = max(tau - self._anchor_t, 0.0)
        speed = float(np.hypot(*self.v_world))
        xy, v = self._anchor_xy.copy(), np.zeros(2)
        if speed > 0.0:
            u = self.v_world / speed
            dist = math.inf if self.goal is None else max(float((self.goal - self._anchor_xy) @ u), 0.0)
            s_arc, s_dot = trapezoid(dist, speed, self.accel, dt)
            xy += u * s_arc
            v = u * s_dot
        wz = math.copysign(min(abs(self.wz), self.accel * dt), self.wz) if self.wz else 0.0
        t_ramp = abs(self.wz) / self.accel
        yaw_arc = 0.5 * self.accel * min(dt, t_ramp) ** 2 + abs(self.wz) * max(dt - t_ramp, 0.0)
        yaw = self._anchor_yaw + math.copysign(yaw_arc, self.wz) if self.wz else self._anchor_yaw
        return xy, yaw, v, wz

    def horizon(self, t: float, x0: np.ndarray, n: int, dt: float, ground: float = 0.0) -> np.ndarray:
        """(n+1, 12) SRB reference at t, t + dt, ...: COM xy and yaw from the anchored command,
        ``height`` above ``ground``, level trunk, velocity and yaw rate as commanded."""
        x0 = np.asarray(x0, float)
        if self._anchor_xy is None:
            self._anchor_xy, self._anchor_yaw, self._anchor_t = x0[:2].copy(), float(x0[_YAW]), max(t, self.t_start)
        if t < self.t_start:  # standing: hold where the robot is now
            self._anchor_xy[:] = x0[:2]
            self._anchor_t = self.t_start
        # lead limit: slide the anchor back along the commanded line so that the reference now
        # leads the robot by at most max_lead_m along it; a sideways offset (an avoidance
        # manoeuvre, a push) stays an error the NMPC pulls back from, so the line is kept
        xy, yaw, _, _ = self._pose_at(t)
        speed = float(np.hypot(*self.v_world))
        if speed > 0.0 and self.max_lead_m is not None:
            u = self.v_world / speed
            along = float((xy - x0[:2]) @ u)
            if along > self.max_lead_m:
                self._anchor_xy -= u * (along - self.max_lead_m)
        dyaw = math.remainder(yaw - float(x0[_YAW]), 2.0 * math.pi)
        if self.max_lead_yaw is not None and abs(dyaw) > self.max_lead_yaw:
            self._anchor_yaw -= dyaw - math.copysign(self.max_lead_yaw, dyaw)
        ref = np.zeros((n + 1, NX))
        for k in range(n + 1):
            xy, yaw, v, wz = self._pose_at(t + k * dt)
            ref[k, 0:2] = xy
            ref[k, 2] = ground + self.height
            ref[k, 3:5] = v
            ref[k, _YAW] = yaw
            ref[k, 11] = wz
        if self._done:
            self._stand_xy = _stand_where_arrived(ref, self._stand_xy, x0, self.goal, self.arrive_stand_m, self.crowded)
        off = float(np.hypot(*(ref[0, 0:2] - x0[:2])))
        self._away = off > (0.5 * ARRIVE_M if not self._away else 0.25 * ARRIVE_M)  # hysteresis
        if self.goal is not None and np.all(ref[:, 3:5] == 0.0) and t >= self.t_start and self.moving:
            self._done = True  # the reference is at the goal: once the robot is too, it stands
        return ref


@dataclass
class PlannedReference:
    """The high-level planner's x_ref(t) (``common.planfile.Plan``) as the NMPC's reference.

    The plan's clock is held back while the robot lags more than ``max_lead_m`` behind it
    along the path (an NMPC that yields to a neighbour or an obstacle is not dragged along a
    reference that has run away; ``reference.max_lead_m``, ours: None never holds it, the
    paper's x_ref(t)); past the plan's end the goal is held and the gait comes to a stand.
    """

    plan: object  # common.planfile.Plan
    agent_id: int
    height: float  # COM reference height above the ground (m)
    com_dz: float  # COM minus base height: the plan's height is the trunk's nominal one
    max_lead_m: float | None = 0.25  # reference.max_lead_m; None: the clock is never held
    # reference.held_still_s (ours): a clock held this long stands its horizon at the held point, every
    # knot there at rest, and velocity_world / yaw_rate are 0 (footholds for standing, not walking)
    # until the clock runs again; None: a held clock's horizon runs on along the plan at its speed
    held_still_s: float | None = None
    # reference.held_still_block_m (ours): with held_still_s, the horizon stands still only while a
    # barrier ahead is this near active (``obstructions``, set by the planner each step); None: always
    held_still_block_m: float | None = None
    # reference.held_footholds (ours): ``foothold_velocity`` is the robot's own while held and blocked
    held_footholds: bool = False
    # (M, 3): each neighbour's and obstacle's xy and its threshold (d_th + margin or + radius) this step
    obstructions: np.ndarray | None = None
    arrive_stand_m: float | None = None  # reference.arrive_stand_m (ours): ``settle``'s radius; None: off
    crowded: bool = False  # a neighbour within deadlock.range_m this step (the planner sets it): ``settle``
    _stand_xy: np.ndarray | None = None  # ``settle``'s point, once arrived
    _tau: float | None = None  # the plan's clock
    _last_t: float | None = None
    _away: bool = False
    _held_since: float | None = None  # when the clock was last held after running (None: it runs)
    _still_now: bool = False  # the last horizon stood still

    def _clock(self, t: float) -> float:
        return t if self._tau is None else self._tau

    def active(self, t: float) -> bool:
        return self._clock(t) < self.plan.end_time(self.agent_id) or self._away

    def velocity_world(self, t: float) -> np.ndarray:
        if self._still_now:
            return np.zeros(2)
        return self.plan.reference(self.agent_id, self._clock(t), 1)[0, 3:5].copy()

    def finished(self, t: float) -> bool:
        """The plan's clock has reached the plan's end (the goal is held), wherever the robot is now."""
        return self._clock(t) >= self.plan.end_time(self.agent_id)

    def yaw_rate(self, t: float) -> float:
        if self._still_now:
            return 0.0
        return float(self.plan.reference(self.agent_id, self._clock(t), 1)[0, 11])

    def nominal_xy(self, t: float) -> np.ndarray:
        """Where the plan's own schedule has the reference at ``t`` (its clock never held)."""
        return self.plan.reference(self.agent_id, t, 1)[0, 0:2].copy()

    def lead(self, tau: float, x0: np.ndarray) -> float:
        """How far the plan at ``tau`` leads the robot ALONG the path (its tangent there); where
        the plan stands still, the plain distance. A robot beside the path (yielding sideways
        to an obstacle or a neighbour, or cutting a bend) but keeping pace does not stop the
        clock (why not the plain distance: docs/notes/reference.md, "Lead along the path")."""
        r = self.plan.reference(self.agent_id, tau, 1)[0]
        d = r[:2] - np.asarray(x0, float)[:2]
        speed = float(np.hypot(r[3], r[4]))
        if speed < 1e-6:
            return float(np.hypot(*d))
        return float(d @ r[3:5]) / speed

    def foothold_velocity(self, t: float, x0: np.ndarray) -> np.ndarray:
        """The desired velocity the swing footholds are placed for: ``velocity_world``, or with
        ``held_footholds`` the robot's own xy velocity while the clock is held and ``blocked``."""
        if self.held_footholds and self._held_since is not None and self.blocked(x0):
            return np.asarray(x0, float)[3:5].copy()
        return self.velocity_world(t)

    def blocked(self, x0: np.ndarray) -> bool:
        """Whether a barrier ahead is within ``held_still_block_m`` of active: some obstruction with
        h = |p - x0| - threshold below it and in front of the robot along the plan's direction at
        the held clock (its velocity there; where the plan stands, any direction)."""
        ob = self.obstructions
        if self.held_still_block_m is None or ob is None or not len(ob):
            return False
        p0 = np.asarray(x0, float)[:2]
        rel = ob[:, :2] - p0
        h = np.hypot(rel[:, 0], rel[:, 1]) - ob[:, 2]
        v = self.plan.reference(self.agent_id, self._clock(0.0), 1)[0, 3:5]
        ahead = rel @ v > 0.0 if float(np.hypot(*v)) > 1e-6 else np.ones(len(ob), dtype=bool)
        return bool(np.any((h < self.held_still_block_m) & ahead))

    def horizon(self, t: float, x0: np.ndarray, n: int, dt: float, ground: float = 0.0) -> np.ndarray:
        if self._tau is None:
            self._tau, self._last_t = t, t
        step = max(t - self._last_t, 0.0)
        self._last_t = t
        if step == 0.0 or self.max_lead_m is None or self.lead(self._tau + step, x0) <= self.max_lead_m:
            self._tau += step  # the plan's clock runs while the robot keeps up
            if step > 0.0:
                self._held_since = None
        elif self._held_since is None:
            self._held_since = t
        self._still_now = (self.held_still_s is not None and self._held_since is not None
                           and t - self._held_since >= self.held_still_s
                           and (self.held_still_block_m is None or self.blocked(x0)))
        if self._still_now:  # the held point, at rest over the whole horizon
            ref = np.repeat(self.plan.reference(self.agent_id, self._tau, 1), n + 1, axis=0)
            ref[:, 3:6] = 0.0
            ref[:, 9:12] = 0.0
        else:
            ref = self.plan.reference(self.agent_id, self._tau, n + 1, dt)
        ref[:, 2] = ground + self.height
        if self.arrive_stand_m is not None and self.finished(t):
            goal = self.plan.reference(self.agent_id, self.plan.end_time(self.agent_id), 1)[0, 0:2]
            self._stand_xy = _stand_where_arrived(ref, self._stand_xy, x0, goal, self.arrive_stand_m, self.crowded)
        off = float(np.hypot(*(ref[0, 0:2] - np.asarray(x0)[:2])))
        self._away = off > (0.5 * ARRIVE_M if not self._away else 0.25 * ARRIVE_M)
        return ref
