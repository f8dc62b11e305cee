"""Episode metrics the sim-host alone can measure (it owns the physics), and summary.json."""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..common.config import RobotConfig, ScenarioConfig


@dataclass
class RobotTrack:
    robot_id: int
    goal: np.ndarray | None
    last_xy: tuple[float, float] | None = None
    distance: float = 0.0
    min_height: float = math.inf
    max_height: float = -math.inf
    max_tilt: float = 0.0
    fell: bool = False
    fell_at: float | None = None
    fall_reason: str | None = None
    reached: bool = False
    reached_at: float | None = None
    armed: bool = False  # fall checks start once the trunk has been up (a lying start is no fall)
    start: np.ndarray | None = None
    progress: float = 0.0  # the farthest the COM got along start -> goal (m), the corridor's distance
    # a fall's onset (``fall_context``): where the robot was when its tilt last rose past ONSET_TILT_RAD
    # (or, for a fall without that, when it fell); ``tilted`` is True from that crossing until the tilt
    # is back under ONSET_RESET_RAD. ``samples``: (t, x, y) every SPEED_SAMPLE_S, the older and the newer
    onset: dict[str, Any] | None = None
    tilted: bool = False
    samples: tuple | None = None
    # (start x, start y, goal - start x, y, its length, goal x, y) as Python floats, from goal and start
    # at construction (None: no goal)
    line: tuple[float, ...] | None = field(init=False, default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.goal is not None:
            sx, sy, gx, gy = float(self.start[0]), float(self.start[1]), float(self.goal[0]), float(self.goal[1])
            self.line = (sx, sy, gx - sx, gy - sy, math.hypot(gx - sx, gy - sy), gx, gy)


TOGETHER_M = 1.5  # a pair counts as walking together within this (COM xy)
ONSET_TILT_RAD = 0.4  # a fall's onset: the last time the trunk's tilt rose past this before the fall
ONSET_RESET_RAD = 0.25  # ... after it had been back under this
SPEED_SAMPLE_S = 0.05  # the onset's speed: the COM's xy displacement over the last one to two of these
NEAR_OBSTACLE_M = 1.0  # fall_class: an obstacle centre nearer than this counts as beside the robot
NEAR_ACTIVE_M = 0.05  # the barrier counts as near active when h is below this
TEAM_SAMPLE_TICKS = 10  # the team's nearest-pair distance is kept every this many ticks (for its median)


@dataclass
class Interaction:
    """How much the team interacted while it walked (the ticks before every goal is reached):
    the fraction of those ticks with some pair within TOGETHER_M, the fraction with the team's
    barrier h = min(pair distance, obstacle distance) - d_th below NEAR_ACTIVE_M, the median of
    the nearest-pair distance and the mean |nearest-neighbour distance - LJ equilibrium| over
    the robots (the consensus well, paper eq. 16: 2^(1/6) sigma)."""

    lj_equilibrium_m: float
    d_th: float
    walking_ticks: int = 0
    together_ticks: int = 0
    near_active_ticks: int = 0
    lj_dev_sum: float = 0.0
    lj_dev_count: int = 0
    team_distance: list[float] = field(default_factory=list)

    def update(self, nearest: float, nn_d: Sequence[float] | None, min_ro: float) -> None:
        """One walking tick: ``nearest`` the nearest pair's distance (inf: no pair), ``nn_d`` each
        robot's nearest neighbour's (None: no pair), ``min_ro`` the nearest obstacle centre to any
        robot (inf: none)."""
        self.walking_ticks += 1
        if nearest <= TOGETHER_M:
            self.together_ticks += 1
        if min(nearest, min_ro) - self.d_th < NEAR_ACTIVE_M:
            self.near_active_ticks += 1
        if nn_d is not None:
            self.lj_dev_sum += _sum_abs_dev(nn_d, self.lj_equilibrium_m)
            self.lj_dev_count += len(nn_d)
            if self.walking_ticks % TEAM_SAMPLE_TICKS == 1:
                self.team_distance.append(nearest)

    def summary(self) -> dict[str, Any]:
        n = self.walking_ticks
        return {
            "walking_ticks": n,
            "together_fraction": _num(self.together_ticks / n) if n else None,
            "near_active_fraction": _num(self.near_active_ticks / n) if n else None,
            "median_team_distance_m": _num(float(np.median(self.team_distance))) if self.team_distance else None,
            "mean_lj_deviation_m": _num(self.lj_dev_sum / self.lj_dev_count) if self.lj_dev_count else None,
            "together_within_m": TOGETHER_M, "near_active_below_m": NEAR_ACTIVE_M,
            "lj_equilibrium_m": _num(self.lj_equilibrium_m),
        }


@dataclass
class EpisodeMetrics:
    scenario: ScenarioConfig
    robot: RobotConfig
    obstacles_xy: np.ndarray  # (n, 2) true centres
    goal_tolerance_m: float = 0.3
    tracks: dict[int, RobotTrack] = field(default_factory=dict)
    min_rr: float = math.inf
    min_ro: float = math.inf
    collisions: list[dict[str, Any]] = field(default_factory=list)
    _active_contacts: set[tuple] = field(default_factory=set)
    interaction: Interaction | None = None
    # the obstacle centres as (x, y) floats for update's loop, from obstacles_xy at construction;
    # None: a non-finite one (update then goes numpy's way)
    _obstacle_pts: list[tuple[float, float]] | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        c = self.robot.consensus
        self.interaction = Interaction(2.0 ** (1.0 / 6.0) * c.sigma, self.robot.hocbf.d_th)
        for a in self.scenario.agents:
            goal = np.array(a.goal, float) if a.goal is not None else None
            self.tracks[a.id] = RobotTrack(a.id, goal, start=np.array(a.start[:2], float))
        ob = np.asarray(self.obstacles_xy, float).reshape(-1, 2)
        self._obstacle_pts = [tuple(p) for p in ob.tolist()] if np.isfinite(ob).all() else None

    def update(self, t: float, ids: list[int], com_xy: np.ndarray, base_z: np.ndarray, tilt: np.ndarray,
               contacts: list[tuple[str, int, int]]) -> None:
        """One tick. ``com_xy`` (n, 2), ``base_z`` (n,), ``tilt`` (n,) in the order of ``ids``: float64
        arrays or lists of floats (``com_xy`` a list of (x, y))."""
        safety = self.robot.safety
        fall_z, fall_tilt = safety.fall_min_height_m, safety.fall_max_tilt_rad
        xy = com_xy.tolist() if isinstance(com_xy, np.ndarray) else com_xy
        zs = base_z.tolist() if isinstance(base_z, np.ndarray) else base_z
        tilts = tilt.tolist() if isinstance(tilt, np.ndarray) else tilt
        n = len(ids)
        finite = math.isfinite(sum(x + y for x, y in xy))
        nearest, nn_d, ro = math.inf, None, math.inf
        if n > 1:
            nearest, nn_d = _pair_distances(xy) if finite else _pair_distances_numpy(xy)
            self.min_rr = min(self.min_rr, nearest)
        if len(self.obstacles_xy):
            pts = self._obstacle_pts
            ro = _nearest_obstacle(xy, pts) if finite and pts is not None else \
                _nearest_obstacle_numpy(xy, self.obstacles_xy)
            self.min_ro = min(self.min_ro, ro)
        if any(tr.goal is not None and not tr.reached for tr in self.tracks.values()):
            self.interaction.update(nearest, nn_d, ro)
        for k, i in enumerate(ids):
            tr = self.tracks[i]
            x, y = xy[k]
            if tr.last_xy is not None:
                tr.distance += math.hypot(x - tr.last_xy[0], y - tr.last_xy[1])
            tr.last_xy = (x, y)
            z, tl = zs[k], tilts[k]
            if z < tr.min_height:
                tr.min_height = z
            if z > tr.max_height:
                tr.max_height = z
            if tl > tr.max_tilt:
                tr.max_tilt = tl
            sm = tr.samples
            if sm is None:
                tr.samples = ((t, x, y), (t, x, y))
            elif t - sm[1][0] >= SPEED_SAMPLE_S:
                tr.samples = (sm[1], (t, x, y))
            if tl > ONSET_TILT_RAD:
                if not tr.tilted:
                    tr.tilted = True
                    if not tr.fell:
                        tr.onset = self._context(k, t, xy, ids, z, tl)
            elif tl < ONSET_RESET_RAD:
                tr.tilted = False
            if not tr.armed and z > 1.5 * fall_z:
                tr.armed = True
            if tr.armed and not tr.fell:
                if z < fall_z:
                    self._fall(tr, t, f"trunk height {z:.3f} m < {fall_z} m")
                elif tl > fall_tilt:
                    self._fall(tr, t, f"tilt {tl:.2f} rad > {fall_tilt} rad")
                if tr.fell and not tr.tilted:  # fell without the onset's tilt: its context is the fall's
                    tr.onset = self._context(k, t, xy, ids, z, tl)
            line = tr.line
            if line is not None:
                sx, sy, gx, gy, glen, goal_x, goal_y = line
                if glen > 0:
                    prog = ((x - sx) * gx + (y - sy) * gy) / glen
                    if prog > tr.progress:
                        tr.progress = prog
                if not tr.reached and math.hypot(x - goal_x, y - goal_y) < self.goal_tolerance_m:
                    tr.reached, tr.reached_at = True, t
        if not contacts and not self._active_contacts:
            return
        active = set(contacts)
        for ck in contacts:
            if ck not in self._active_contacts:
                kind, a, b = ck
                self.collisions.append({"t": round(t, 4), "kind": kind, "a": a, "b": b})
                if kind == "trunk-ground" and not self.tracks[a].fell:
                    tr = self.tracks[a]
                    self._fall(tr, t, "trunk touched the ground")
                    if not tr.tilted and a in ids:
                        k = ids.index(a)
                        tr.onset = self._context(k, t, xy, ids, zs[k], tilts[k])
        self._active_contacts = active

    def decided(self, t: float, settle_s: float) -> str | None:
        """The episode's result once nothing later can change it (SimOptions.stop_when_decided):
        a failure (a fall, a robot-robot or robot-obstacle collision) at once; success once every
        agent with a goal has reached it and ``settle_s`` more seconds passed without a failure.
        ``body-ground`` contacts (a calf on a block) are walking, not a failure. None: undecided."""
        fell = [tr.robot_id for tr in self.tracks.values() if tr.fell]
        if fell:
            return f"fall: robot {fell[0]}"
        for kind in ("robot-robot", "robot-obstacle"):
            hit = next((c for c in self.collisions if c["kind"] == kind), None)
            if hit is not None:
                return f"{kind} collision: robot {hit['a']}"
        goals = [tr for tr in self.tracks.values() if tr.goal is not None]
        if goals and all(tr.reached for tr in goals) and t - max(tr.reached_at for tr in goals) >= settle_s:
            return "goals reached"
        return None

    def _context(self, k: int, t: float, xy: list, ids: list[int], z: float, tilt: float) -> dict[str, Any]:
        """Where robot ``ids[k]`` is at ``t`` (a fall's onset): its nearest neighbour (COM distance, id),
        how many neighbours are within TOGETHER_M, its nearest obstacle centre, its COM speed over the
        last SPEED_SAMPLE_S or two, its trunk height and tilt. Called once per onset, not per tick."""
        x, y = xy[k]
        near = sorted((math.hypot(x - xy[j][0], y - xy[j][1]), ids[j]) for j in range(len(ids)) if j != k)
        near = [(d, i) for d, i in near if math.isfinite(d)]
        pts = self._obstacle_pts
        if not len(self.obstacles_xy):
            d_ob = math.inf
        elif pts is not None and math.isfinite(x + y):
            d_ob = _nearest_obstacle([(x, y)], pts)
        else:
            d_ob = _nearest_obstacle_numpy([(x, y)], self.obstacles_xy)
        t0, x0, y0 = self.tracks[ids[k]].samples[0]
        speed = math.hypot(x - x0, y - y0) / (t - t0) if t > t0 else None
        return {"t_s": _num(t), "tilt_rad": _num(tilt), "height_m": _num(z),
                "nearest_neighbour": near[0][1] if near else None,
                "nearest_neighbour_m": _num(near[0][0]) if near else None,
                "neighbours_within_m": TOGETHER_M,
                "neighbours_within": sum(1 for d, _ in near if d <= TOGETHER_M),
                "nearest_obstacle_centre_m": _num(d_ob), "speed_mps": _num(speed) if speed is not None else None}

    @staticmethod
    def _fall(tr: RobotTrack, t: float, reason: str) -> None:
        tr.fell, tr.fell_at, tr.fall_reason = True, t, reason

    @property
    def min_h(self) -> float | None:
        d = min(self.min_rr, self.min_ro)
        return None if math.isinf(d) else d - self.robot.hocbf.d_th


def _pair_distances(xy: list) -> tuple[float, list[float]]:
    """The nearest pair's distance and each robot's nearest neighbour's, of n >= 2 finite COM
    positions ``xy`` [(x, y), ...]: sqrt(dx * dx + dy * dy) each, as _pair_distances_numpy gives them."""
    n = len(xy)
    nn = [math.inf] * n
    for i in range(n):
        xi, yi = xy[i]
        for j in range(i + 1, n):
            dx, dy = xi - xy[j][0], yi - xy[j][1]
            dij = math.sqrt(dx * dx + dy * dy)
            if dij < nn[i]:
                nn[i] = dij
            if dij < nn[j]:
                nn[j] = dij
    return min(nn), nn


def _pair_distances_numpy(xy) -> tuple[float, np.ndarray]:
    """_pair_distances by numpy's (n, n) distance matrix: what it gives for a non-finite position."""
    com_xy = np.asarray(xy, float)
    n = len(com_xy)
    diff = com_xy[:, None, :] - com_xy[None, :, :]
    full = np.sqrt((diff**2).sum(-1))
    nearest = float(full[np.triu_indices(n, 1)].min())
    np.fill_diagonal(full, np.inf)
    return nearest, full.min(axis=1)


def _nearest_obstacle(xy: list, pts: list[tuple[float, float]]) -> float:
    """The distance from the nearest of the finite positions ``xy`` to the nearest of the finite
    obstacle centres ``pts``: sqrt of the least dx * dx + dy * dy (sqrt is monotone and correctly
    rounded, so this is the least of the rounded distances)."""
    best = math.inf
    for x, y in xy:
        for ox, oy in pts:
            dx, dy = ox - x, oy - y
            s = dx * dx + dy * dy
            if s < best:
                best = s
    return math.sqrt(best)


def _nearest_obstacle_numpy(xy, obstacles_xy: np.ndarray) -> float:
    """_nearest_obstacle by numpy's (n, m) distances: what it gives for a non-finite value."""
    d = obstacles_xy[None, :, :] - np.asarray(xy, float)[:, None, :]
    return float(np.sqrt((d**2).sum(-1)).min())


def _sum_abs_dev(v: Sequence[float], c: float) -> float:
    """sum |v_i - c| as ``np.abs(np.asarray(v) - c).sum()`` gives it: two terms added in Python (any
    summation order gives the same), more by numpy's own pairwise order."""
    if len(v) == 2:
        return float(abs(v[0] - c) + abs(v[1] - c))
    return float(np.abs(np.asarray(v, float) - c).sum())


def fall_class(onset: dict[str, Any] | None) -> str | None:
    """A fall's situation from its onset context (``RobotTrack.onset``): ``crowd`` (two or more
    neighbours within TOGETHER_M), ``neighbour`` (one), ``obstacle`` (none, an obstacle centre within
    NEAR_OBSTACLE_M) or ``alone``; ``+obstacle`` added to the first two when one is that near."""
    if not onset:
        return None
    n = onset.get("neighbours_within") or 0
    d_ob = onset.get("nearest_obstacle_centre_m")
    ob = d_ob is not None and d_ob < NEAR_OBSTACLE_M
    base = "crowd" if n >= 2 else "neighbour" if n == 1 else None
    if base is None:
        return "obstacle" if ob else "alone"
    return base + ("+obstacle" if ob else "")


def _num(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), 6)


def build_summary(m: EpisodeMetrics, *, sim_time: float, wall_time: float, completed: bool,
                  shims: dict[int, Any], agent_status: dict[int, Any]) -> dict[str, Any]:
    """summary.json as DESIGN.md fixes it; what cannot be measured yet is null."""
    agents = {}
    for i, tr in m.tracks.items():
        sh = shims[i]
        st = agent_status.get(i)
        agents[str(i)] = {
            "reached": tr.reached if tr.goal is not None else None,
            "reached_at_s": _num(tr.reached_at) if tr.reached_at is not None else None,
            "fell": tr.fell,
            "fell_at_s": _num(tr.fell_at) if tr.fell_at is not None else None,
            "fall_reason": tr.fall_reason,
            "fall_onset": tr.onset if tr.fell else None,
            "distance_traveled_m": _num(tr.distance),
            "progress_m": _num(tr.progress) if tr.goal is not None else None,
            "min_trunk_height_m": _num(tr.min_height),
            "max_trunk_height_m": _num(tr.max_height),
            "max_tilt_rad": _num(tr.max_tilt),
            "deadline_misses": sh.deadline_misses,
            "late_commands": sh.late_commands,
            "rejected_commands": sh.rejected,
            "agent_died_at_s": _num(sh.died_at) if sh.died_at is not None else None,
            "damped_at_s": _num(sh.damped_at) if sh.damped_at is not None else None,
            "controller": st.controller if st is not None else None,
            "mode": st.mode if st is not None else None,
            "note": (st.note or None) if st is not None else None,  # the agent's last: e.g. its safety stop
            "nmpc_solve_ms": _stats(st.nmpc_solve_ms) if st is not None else None,
            "wbc_tick_ms": _stats(st.wbc_tick_ms) if st is not None else None,
            "agent_deadline_misses": int(st.deadline_misses) if st is not None else None,
            "agent_rejected_messages": int(st.rejected_messages) if st is not None else None,
            "rejected_messages": _agent_rejected(st),
            "worst_neighbour_plan_age_steps": int(st.worst_plan_age_steps) if st is not None else None,
            "worst_neighbour_plan_age_s": _num(st.worst_plan_age_s) if st is not None else None,
            "nmpc_timeouts": int(st.nmpc_timeouts) if st is not None else None,
            "wbc_fallbacks": int(st.wbc_fallbacks) if st is not None else None,
            "nmpc_accel_releases": int(st.nmpc_accel_releases) if st is not None else None,
            "nmpc_overruns": int(st.nmpc_overruns) if st is not None else None,
            "wbc_stale_plan_ticks": int(st.wbc_stale_plan_ticks) if st is not None else None,
            "wbc_held_ticks": int(st.wbc_held_ticks) if st is not None else None,
            "nmpc_fallbacks": int(st.nmpc_fallbacks) if st is not None else None,
            "nmpc_fallback_reason": str(st.nmpc_fallback_reason) if st is not None else None,
        }
    collided = any(c["kind"] in ("robot-robot", "robot-obstacle") for c in m.collisions)
    goals_ok = all(tr.reached for tr in m.tracks.values() if tr.goal is not None)
    died = any(s.died_at is not None for s in shims.values())
    success = completed and not collided and not any(t.fell for t in m.tracks.values()) and goals_ok and not died
    return {
        "scenario": m.scenario.name,
        "seed": m.scenario.seed,
        "controller": m.scenario.controller,
        "success": success,
        "completed": completed,
        "agents": agents,
        "min_robot_robot_distance_m": _num(m.min_rr),
        "min_robot_obstacle_distance_m": _num(m.min_ro),
        "collisions": m.collisions,
        "min_h": _num(m.min_h) if m.min_h is not None else None,
        # the paper's distance rule beside the contact rule: every COM distance (robot-robot, robot to
        # an obstacle's centre, paper eq. 7's h) stayed >= d_th; null without a pair to measure
        "d_th_m": _num(m.robot.hocbf.d_th),
        "clear_of_d_th": None if m.min_h is None else bool(m.min_h >= 0.0),
        "interaction": m.interaction.summary(),
        "nmpc_solve_ms": _worst([a["nmpc_solve_ms"] for a in agents.values()]),
        "wbc_tick_ms": _worst([a["wbc_tick_ms"] for a in agents.values()]),
        "deadline_misses": sum(s.deadline_misses for s in shims.values()),
        "rejected_messages": _team_rejected(shims, agents),
        "worst_neighbour_plan_age_steps": _max_or_none(a["worst_neighbour_plan_age_steps"] for a in agents.values()),
        "worst_neighbour_plan_age_s": _max_or_none(a["worst_neighbour_plan_age_s"] for a in agents.values()),
        "nmpc_accel_releases": _sum_or_none(a["nmpc_accel_releases"] for a in agents.values()),
        "nmpc_overruns": _sum_or_none(a["nmpc_overruns"] for a in agents.values()),
        "wbc_stale_plan_ticks": _sum_or_none(a["wbc_stale_plan_ticks"] for a in agents.values()),
        "wbc_held_ticks": _sum_or_none(a["wbc_held_ticks"] for a in agents.values()),
        "nmpc_fallbacks": _sum_or_none(a["nmpc_fallbacks"] for a in agents.values()),
        "sim_time_s": _num(sim_time),
        "wall_time_s": _num(wall_time),
    }


AGENT_TOPICS = ("lowstate", "odom", "plan", "obstacles", "clock")  # agent/runtime.py RECEIVED_TOPICS


def _agent_rejected(st: Any) -> dict[str, int] | None:
    """An agent's rejected messages per topic it receives, from its last status."""
    if st is None:
        return None
    return {t: int(getattr(st, f"rejected_{t}")) for t in AGENT_TOPICS}


def _team_rejected(shims: dict[int, Any], agents: dict[str, dict]) -> dict[str, int]:
    """Per topic, everything the sim-host (lowcmd; the sim loop adds status) and the agents
    (from their statuses) dropped; an agent that sent no status counts nothing."""
    out = {"lowcmd": sum(s.rejected for s in shims.values())}
    for t in AGENT_TOPICS:
        out[t] = sum((a["rejected_messages"] or {}).get(t, 0) for a in agents.values())
    return out


def _max_or_none(values) -> Any:
    ok = [v for v in values if v is not None]
    return max(ok) if ok else None


def _sum_or_none(values) -> Any:
    ok = [v for v in values if v is not None]
    return sum(ok) if ok else None


def _stats(ts: Any) -> dict[str, float] | None:
    if ts is None or int(ts.count) == 0:
        return None
    return {"median": _num(ts.median), "p95": _num(ts.p95), "p99": _num(ts.p99), "max": _num(ts.max),
            "count": int(ts.count)}


def _worst(stats: list[dict | None]) -> dict | None:
    """Team-level figure: for each statistic, the worst agent's (per-agent figures are kept too)."""
    ok = [s for s in stats if s]
    if not ok:
        return None
    return {k: max(s[k] for s in ok) for k in ("median", "p95", "p99", "max")}


def write_summary(path: str | Path, summary: dict[str, Any]) -> None:
    path = Path(path)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(summary, indent=2) + "\n")
    tmp.replace(path)
