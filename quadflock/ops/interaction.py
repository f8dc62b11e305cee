"""How much a world makes the team interact: from the planner's output alone (no sim), the
references' nearest time-aligned approach between agents and to an obstacle against d_th; and
from a run's log, the sim-host's interaction figures recomputed."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np


def aligned_references(plan: Any) -> tuple[list[int], np.ndarray]:
    """(agent ids, (n_agents, T, 2) reference xy on one time base), each agent holding its goal
    after its reference ends."""
    ids = sorted(plan.agents)
    tracks = [plan.agents[i].samples.p_xy for i in ids]
    T = max(len(p) for p in tracks)
    out = np.empty((len(ids), T, 2))
    for k, p in enumerate(tracks):
        out[k, : len(p)] = p
        out[k, len(p):] = p[-1]
    return ids, out


def reference_interaction(plan: Any, obstacles_xy: np.ndarray, d_th: float) -> dict[str, Any]:
    """The planner's references alone: their nearest time-aligned approach between agents, the
    nearest to an obstacle centre (the metrics' distance, COM to centre), and whether either is
    below d_th (then only the middle layer can keep the team safe)."""
    _, xy = aligned_references(plan)
    n = xy.shape[0]
    rr = math.inf
    for a in range(n):
        for b in range(a + 1, n):
            rr = min(rr, float(np.min(np.linalg.norm(xy[a] - xy[b], axis=1))))
    ro = math.inf
    if len(obstacles_xy):
        d = xy.reshape(-1, 1, 2) - np.asarray(obstacles_xy, float).reshape(1, -1, 2)
        ro = float(np.sqrt((d**2).sum(-1)).min())
    return {"ref_min_robot_robot_m": _finite(rr), "ref_min_robot_obstacle_m": _finite(ro),
            "ref_violates_d_th": bool(rr < d_th or ro < d_th)}


def _finite(x: float) -> float | None:
    return None if not math.isfinite(x) else round(x, 6)


def logged_interaction(log: Path) -> dict[str, Any] | None:
    """The sim-host's interaction figures (simhost/metrics.py Interaction) recomputed from a run's
    log: each tick's logged odometry through the same EpisodeMetrics, so the walking gate (every
    goal reached ends it) is the run's. The log has base positions where the sim-host measured
    the trunk's COM: distances agree to the COM offset (about a centimetre). None: no scenario
    beside the log, or no odometry."""
    from ..common.config import obstacle_list
    from ..simhost.metrics import EpisodeMetrics
    from .logs import odom_tracks
    from .replay import find_scenario

    scn, robot = find_scenario(Path(log))
    odom = odom_tracks(log)
    if scn is None or not odom:
        return None
    ids = [a.id for a in scn.agents]
    n = min(len(odom[i]["t"]) for i in ids)
    obstacles = np.array([[o.x, o.y] for o in obstacle_list(scn)], float).reshape(-1, 2)
    m = EpisodeMetrics(scn, robot, obstacles)
    z, tilt = np.full(len(ids), 0.3), np.zeros(len(ids))
    for k in range(n):
        xy = np.array([odom[i]["pos"][k, :2] for i in ids])
        m.update(float(odom[ids[0]]["t"][k]), ids, xy, z, tilt, [])
    return m.interaction.summary()
