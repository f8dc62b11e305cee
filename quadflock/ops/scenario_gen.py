"""Random Monte-Carlo worlds (issue 6, after the paper's Sec. V-C): a corridor ``distance``
long with rough terrain and cylindrical obstacles, agents side by side at x = 0 walking to
x = ``distance``.

Everything is drawn from ``seed`` alone; the controller is copied into the scenario after
the world is drawn, so one seed gives the same world to every controller. Obstacles
that would block a start or a goal are redrawn (one at a time, from the same seeded
stream), and a world in which the planner finds no path for some agent is redrawn as a
whole (attempt k uses the stream ``[seed, k]``): every world returned is reachable.
"""
from __future__ import annotations

import math
from typing import Literal

import numpy as np

from ..common.config import ObstacleCfg, ScenarioConfig, parse

COMMAND_SPEED_MPS = 0.5  # the planner's commanded speed (ops/inprocess.plan_for's default)
SETTLE_S = 2.0  # the duration's allowance for standing up and stopping at the goal
DURATION_SLACK = 1.5  # episode duration = SETTLE_S + slack x (the longest planned path, at least distance) / speed
OBSTACLE_RADIUS_M = 0.12  # as configs/scenarios/four_agents.yaml; paper: not given
CORRIDOR_WIDTH_M = 6.0  # obstacles within |y| <= width / 2; paper: not given
AGENT_SPACING_M = 1.0  # between neighbouring starts (and goals): the paper's nominal 1 m separation
END_ZONE_M = 1.5  # no obstacle centre within this of the start line or the goal line (shorter for short corridors)
CLEAR_M = 0.35  # extra clearance of an obstacle's keep-out disc (d_th + radius + planner margin) from starts/goals
MAX_REDRAWS = 200  # per obstacle
MAX_ATTEMPTS = 20  # whole worlds, when the planner finds no path


class GenerationError(RuntimeError):
    """No reachable world after MAX_ATTEMPTS draws (too many obstacles for the corridor)."""


def corridor(distance: float, width: float = CORRIDOR_WIDTH_M) -> tuple[float, float, float, float]:
    """(xmin, ymin, xmax, ymax) of the obstacle centres."""
    end = min(END_ZONE_M, 0.25 * distance)
    return (end, -width / 2, distance - end, width / 2)


def episode_duration(path_length: float, speed: float = COMMAND_SPEED_MPS) -> float:
    return round(SETTLE_S + DURATION_SLACK * path_length / speed, 1)


def agent_lines(agents: int, distance: float, spacing: float = AGENT_SPACING_M) -> list[dict]:
    ys = [(k - (agents - 1) / 2) * spacing for k in range(agents)]
    # id 1 on the left (largest y), as in the shipped team scenarios
    return [{"id": k + 1, "start": [0.0, float(y), 0.0], "goal": [float(distance), float(y)]}
            for k, y in enumerate(sorted(ys, reverse=True))]


def _keepout(d_th: float, margin: float, radius: float) -> float:
    return d_th + margin + radius + CLEAR_M


def _draw_obstacles(rng: np.random.Generator, n: int, region, points: np.ndarray, clear: float) -> list[list[float]]:
    out = []
    for k in range(n):
        for _ in range(MAX_REDRAWS):
            x, y = rng.uniform(region[0], region[2]), rng.uniform(region[1], region[3])
            if not len(points) or np.min(np.hypot(points[:, 0] - x, points[:, 1] - y)) > clear:
                break
        else:
            raise GenerationError(f"obstacle {k}: no place clear of the starts and goals after {MAX_REDRAWS} draws")
        out.append([float(x), float(y)])
    return out


def check_world_args(distance: float, agents: int, obstacles: int) -> None:
    """A world family's common arguments, each refused in one line."""
    if not (distance > 0 and math.isfinite(distance)):
        raise ValueError(f"distance: must be a finite number > 0, got {distance!r}")
    if agents < 1:
        raise ValueError(f"agents: must be >= 1, got {agents}")
    if obstacles < 0:
        raise ValueError(f"obstacles: must be >= 0, got {obstacles}")


def random_scenario(seed: int, agents: int = 2, obstacles: int = 20, terrain: Literal["flat", "blocks", "heightfield"] = "blocks",
                    max_height: float = 0.05, distance: float = 10.0, controller: str = "hocbf_dnmpc", *,
                    width: float = CORRIDOR_WIDTH_M, radius: float = OBSTACLE_RADIUS_M, uncertainty: float = 0.0,
                    check_reachable: bool = True) -> ScenarioConfig:
    """The Monte-Carlo world of ``seed``; raises GenerationError when none is reachable,
    ConfigError on bad arguments (the controller name included)."""
    from ..common.config import robot_for
    from ..common.planfile import PlanningError
    from .inprocess import PLAN_MARGIN_M, plan_for

    check_world_args(distance, agents, obstacles)
    lines = agent_lines(agents, distance)
    points = np.array([a["start"][:2] for a in lines] + [a["goal"] for a in lines], float)
    base = {
        "name": f"mc-{seed}", "seed": int(seed), "duration_s": episode_duration(distance),
        # the terrain square is centred on the origin; blocks cover only the starts and goals + 2 m
        "terrain": {"type": terrain, "max_height_m": float(max_height), "seed": int(seed), "block_size_m": 0.4,
                    "size_m": [max(30.0, 2.0 * distance + 8.0), max(30.0, width + agents * AGENT_SPACING_M + 8.0)]},
        "obstacle_uncertainty_m": float(uncertainty), "agents": lines, "controller": "hocbf_dnmpc",
    }
    region = corridor(distance, width)
    probe = parse(base, ScenarioConfig, f"random_scenario(seed={seed})")
    robot = robot_for(probe)
    clear = _keepout(robot.hocbf.d_th, PLAN_MARGIN_M + uncertainty, radius)
    last = ""
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng([int(seed), attempt])
        xy = _draw_obstacles(rng, obstacles, region, points, clear)
        data = {**base, "obstacles": [{"x": x, "y": y, "radius": float(radius)} for x, y in xy]}
        scn = parse(data, ScenarioConfig, f"random_scenario(seed={seed})")
        if not check_reachable:
            break
        try:
            plan = plan_for(scn, robot, speed=COMMAND_SPEED_MPS)
            break
        except PlanningError as exc:
            last = str(exc)
    else:
        raise GenerationError(f"seed {seed}: no reachable world in {MAX_ATTEMPTS} draws (last: {last})")
    longest = max([distance] + ([a.path_length_m for a in plan.agents.values()] if check_reachable else []))
    return parse({**scn.model_dump(), "duration_s": episode_duration(longest), "controller": controller},
                 ScenarioConfig, f"random_scenario(seed={seed})")


def world_key(scn: ScenarioConfig) -> dict:
    """What makes the world (everything but the controller): equal for every controller of one seed."""
    d = scn.model_dump()
    d.pop("controller")
    return d


def obstacle_xy(scn: ScenarioConfig) -> np.ndarray:
    return np.array([[o.x, o.y] for o in scn.obstacles], float).reshape(-1, 2)


__all__ = ["random_scenario", "episode_duration", "corridor", "agent_lines", "world_key", "obstacle_xy",
           "GenerationError", "ObstacleCfg"]
