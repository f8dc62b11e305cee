"""Episode metrics the sim-host alone can measure (it owns the physics), and summary.json."""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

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

    def __post_init__(self) -> None:
        for a in self.scenario.agents:
            goal = np.array(a.goal, float) if a.goal is not None else None
            self.tracks[a.id] = RobotTrack(a.id, goal)

    def update(self, t: float, ids: list[int], com_xy: np.ndarray, base_z: np.ndarray, tilt: np.ndarray,
               contacts: list[tuple[str, int, int]]) -> None:
        """One tick. ``com_xy`` (n, 2), ``base_z`` (n,), ``tilt`` (n,) in the order of ``ids``."""
        safety = self.robot.safety
        n = len(ids)
        if n > 1:
            diff = com_xy[:, None, :] - com_xy[None, :, :]
            d = np.sqrt((diff**2).sum(-1))[np.triu_indices(n, 1)]
            self.min_rr = min(self.min_rr, float(d.min()))
        if len(self.obstacles_xy):
            d = self.obstacles_xy[None, :, :] - com_xy[:, None, :]
            self.min_ro = min(self.min_ro, float(np.sqrt((d**2).sum(-1)).min()))
        for k, i in enumerate(ids):
            tr = self.tracks[i]
            x, y = float(com_xy[k, 0]), float(com_xy[k, 1])
            if tr.last_xy is not None:
                tr.distance += math.hypot(x - tr.last_xy[0], y - tr.last_xy[1])
            tr.last_xy = (x, y)
            z, tl = float(base_z[k]), float(tilt[k])
            if z < tr.min_height:
                tr.min_height = z
            if z > tr.max_height:
                tr.max_height = z
            if tl > tr.max_tilt:
                tr.max_tilt = tl
            if not tr.armed and z > 1.5 * safety.fall_min_height_m:
                tr.armed = True
            if tr.armed and not tr.fell:
                if z < safety.fall_min_height_m:
                    self._fall(tr, t, f"trunk height {z:.3f} m < {safety.fall_min_height_m} m")
                elif tl > safety.fall_max_tilt_rad:
                    self._fall(tr, t, f"tilt {tl:.2f} rad > {safety.fall_max_tilt_rad} rad")
            if tr.goal is not None and not tr.reached and \
                    math.hypot(x - tr.goal[0], y - tr.goal[1]) < self.goal_tolerance_m:
                tr.reached, tr.reached_at = True, t
        if not contacts and not self._active_contacts:
            return
        active = set(contacts)
        for ck in contacts:
            if ck not in self._active_contacts:
                kind, a, b = ck
                self.collisions.append({"t": round(t, 4), "kind": kind, "a": a, "b": b})
                if kind == "trunk-ground" and not self.tracks[a].fell:
                    self._fall(self.tracks[a], t, "trunk touched the ground")
        self._active_contacts = active

    @staticmethod
    def _fall(tr: RobotTrack, t: float, reason: str) -> None:
        tr.fell, tr.fell_at, tr.fall_reason = True, t, reason

    @property
    def min_h(self) -> float | None:
        d = min(self.min_rr, self.min_ro)
        return None if math.isinf(d) else d - self.robot.hocbf.d_th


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
            "distance_traveled_m": _num(tr.distance),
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
            "nmpc_solve_ms": _stats(st.nmpc_solve_ms) if st is not None else None,
            "wbc_tick_ms": _stats(st.wbc_tick_ms) if st is not None else None,
            "agent_deadline_misses": int(st.deadline_misses) if st is not None else None,
            "agent_rejected_messages": int(st.rejected_messages) if st is not None else None,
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
        "nmpc_solve_ms": _worst([a["nmpc_solve_ms"] for a in agents.values()]),
        "wbc_tick_ms": _worst([a["wbc_tick_ms"] for a in agents.values()]),
        "deadline_misses": sum(s.deadline_misses for s in shims.values()),
        "rejected_messages": {"lowcmd": sum(s.rejected for s in shims.values())},
        "sim_time_s": _num(sim_time),
        "wall_time_s": _num(wall_time),
    }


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
