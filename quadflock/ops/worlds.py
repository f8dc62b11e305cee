"""Evaluation world families, and how much a world makes the team interact.

Families (``quadflock eval --family NAME``; ``eval.json`` binds a folder to one):

- ``corridor``: ``scenario_gen.random_scenario``, the first 3 x 200 sweep's worlds (agents side
  by side walking straight down a 6 m wide corridor through 20 scattered obstacles; blocks
  cover the starts and goals plus 2 m). Its references seldom meet: kept by name so that
  sweep stays reproducible.
- ``team``: the team travels together through a gate. The agents start side by side at the
  LJ-like spacing (``AGENT_SPACING_M``); their goals sit side by side too, with the team's
  goal line shifted sideways and, in about half the worlds, the lanes crossed (goal order
  reversed: the paper's intersecting references). Between start and goal a wall of obstacles
  crosses the corridor with one gap (``GATE_GAP_M``, wide enough for one robot's keep-out,
  not for two abreast at d_th plus the planner's margin), so independently planned
  references converge on the same gap at about the same time; the remaining obstacles are
  scattered as in ``corridor``. Blocks cover the whole area the planner may use.
- ``field``: two teams cross on a square field (issue 20's eight robots: ``--agents 8``). The
  first ceil(n / 2) agents start side by side on the field's west line walking east, the others
  on its south line walking north, each team at the LJ-like spacing, its lanes shifted sideways
  and, in about half the worlds, crossed; both teams reach the field's centre at the same time,
  so every robot's reference meets the other team's there. The obstacles are scattered over the
  square between the start lines (``corridor``'s density at 10 m), clear of starts and goals.
  The field is ``distance`` + 2 x FIELD_MARGIN_M wide (16 x 16 m at 10 m); blocks cover it.

``reference_interaction`` checks the planner's output alone, without the middle layer: the
nearest the agents' references come to each other (time-aligned) and to an obstacle's
centre. A world whose references come within d_th of each other is one where the NMPC must
act for the team to stay safe.
"""
from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from ..common.config import ScenarioConfig, parse
from . import scenario_gen as sg
from .interaction import aligned_references, reference_interaction  # noqa: F401 (re-exported)

GATE_GAP_M = (2.4, 2.8)  # centre-to-centre width of the gate's gap (uniform): two planner keep-outs (1.74 m) and
#   a 0.66-1.06 m lane between them, where the robots' true h >= 0 band (2 x (d_th + radius)) leaves 0.96-1.36 m
GATE_PITCH_M = 1.2  # between neighbouring wall obstacles: their keep-outs overlap (no gap)
GATE_X = (0.35, 0.65)  # the gate's position as a fraction of the distance (uniform)
GATE_Y_M = 1.0  # the gap's centre |y| <= this (uniform)
GATE_CLEAR_X_M = 1.2  # no scattered obstacle centre within this of the gate's line
LANE_CLEAR_M = 1.0  # no scattered obstacle centre within this of the team's lane (start -> gap -> goal line)
GATE_HALF_WIDTH_M = 3.0  # the wall spans |y - gap| up to this beyond the gap's edges
GOAL_SHIFT_M = 1.5  # the team's goal line is shifted sideways by up to this (uniform)
CROSS_PROBABILITY = 0.5  # lanes crossed (goal order reversed)
TEAM_WIDTH_M = 6.0  # the scattered obstacles' band |y| <= width / 2 (as corridor's)
FIELD_MARGIN_M = 3.0  # the field's edge beyond each start and goal line
FIELD_SHIFT_M = 1.0  # each team's lanes shifted sideways by up to this (uniform)
WALKING_WITHIN_M = 1.5  # the team counts as "together" when a pair is within this


def team_scenario(seed: int, agents: int = 2, obstacles: int = 20, terrain: str = "blocks", max_height: float = 0.05,
                  distance: float = 10.0, controller: str = "hocbf_dnmpc", *, radius: float = sg.OBSTACLE_RADIUS_M,
                  uncertainty: float = 0.0) -> ScenarioConfig:
    """The ``team`` family's world of ``seed`` (every controller gets the same one); raises
    GenerationError when no reachable world is drawn in ``scenario_gen.MAX_ATTEMPTS``."""
    from ..common.config import robot_for
    from ..common.planfile import PlanningError
    from .inprocess import PLAN_MARGIN_M

    sg.check_world_args(distance, agents, obstacles)
    last = ""
    for attempt in range(sg.MAX_ATTEMPTS):
        rng = np.random.default_rng([int(seed), 1000 + attempt])  # streams apart from the corridor family's
        base = _team_base(seed, rng, agents, terrain, max_height, distance, uncertainty)
        probe = parse(base, ScenarioConfig, f"team_scenario(seed={seed})")
        robot = robot_for(probe)
        clear = sg._keepout(robot.hocbf.d_th, PLAN_MARGIN_M + uncertainty, radius)
        points = np.array([a["start"][:2] for a in base["agents"]] + [a["goal"] for a in base["agents"]], float)
        try:
            gate, gap = _gate(rng, distance, obstacles)
            lane = np.array([[0.0, 0.0], gap, [distance, float(np.mean([a["goal"][1] for a in base["agents"]]))]])
            xy = gate + _scatter(rng, obstacles - len(gate), distance, points, clear, lane)
        except sg.GenerationError as exc:
            last = str(exc)
            continue
        xy = [p for p in xy if np.min(np.hypot(*(points - np.array(p)).T)) > clear]  # starts and goals stay free
        try:
            scn, plan, longest = _reachable(base, xy, radius, robot, distance, f"team_scenario(seed={seed})")
        except PlanningError as exc:
            last = str(exc)
            continue
        x0, y0, x1, y1 = (float(v) for v in plan.grid["bbox"])
        data = scn.model_dump()
        data["terrain"] = {**data["terrain"], "area_m": [x0, y0, x1, y1],
                           "size_m": [2.0 * max(abs(x0), abs(x1)) + 2.0, 2.0 * max(abs(y0), abs(y1)) + 2.0]}
        return parse({**data, "duration_s": sg.episode_duration(longest), "controller": controller},
                     ScenarioConfig, f"team_scenario(seed={seed})")
    raise sg.GenerationError(f"seed {seed}: no reachable team world in {sg.MAX_ATTEMPTS} draws (last: {last})")


def _reachable(base: dict[str, Any], xy, radius: float, robot, distance: float, where: str):
    """The world ``base`` with obstacles at ``xy``, planned: (scenario, plan, the longest path or
    ``distance``); raises PlanningError when some agent has no path."""
    from .inprocess import plan_for

    scn = parse({**base, "obstacles": [{"x": x, "y": y, "radius": float(radius)} for x, y in xy]}, ScenarioConfig, where)
    plan = plan_for(scn, robot, speed=sg.COMMAND_SPEED_MPS)
    return scn, plan, max([distance] + [a.path_length_m for a in plan.agents.values()])


def _team_base(seed: int, rng: np.random.Generator, agents: int, terrain: str, max_height: float, distance: float,
               uncertainty: float) -> dict[str, Any]:
    """Starts side by side at x = 0, goals side by side at x = distance (shifted, maybe crossed)."""
    lines = sg.agent_lines(agents, distance)
    shift = float(rng.uniform(-GOAL_SHIFT_M, GOAL_SHIFT_M))
    goals_y = [a["goal"][1] for a in lines]
    if agents > 1 and rng.uniform() < CROSS_PROBABILITY:
        goals_y = goals_y[::-1] if agents == 2 else [goals_y[k] for k in rng.permutation(agents)]
    for a, gy in zip(lines, goals_y):
        a["goal"] = [float(distance), float(gy + shift)]
    return {"name": f"team-{seed}", "seed": int(seed), "duration_s": sg.episode_duration(distance),
            "terrain": {"type": terrain, "max_height_m": float(max_height), "seed": int(seed), "block_size_m": 0.4,
                        "size_m": [max(30.0, 2.0 * distance + 8.0), 30.0]},
            "obstacle_uncertainty_m": float(uncertainty), "agents": lines, "controller": "hocbf_dnmpc"}


def _gate(rng: np.random.Generator, distance: float, budget: int) -> tuple[list[list[float]], list[float]]:
    """A wall across the corridor at x_g with one gap centred at y_g: (its obstacles, [x_g, y_g]).
    The wall takes pairs from the obstacle ``budget`` (up to GATE_HALF_WIDTH_M on each side)."""
    xg = float(rng.uniform(*GATE_X)) * distance
    yg = float(rng.uniform(-GATE_Y_M, GATE_Y_M))
    half = float(rng.uniform(*GATE_GAP_M)) / 2.0
    pairs = min(int(math.ceil(GATE_HALF_WIDTH_M / GATE_PITCH_M)) + 1, budget // 2)
    out = []
    for k in range(pairs):
        out += [[xg, yg + half + k * GATE_PITCH_M], [xg, yg - half - k * GATE_PITCH_M]]
    return out, [xg, yg]


def _scatter(rng: np.random.Generator, n: int, distance: float, points: np.ndarray, clear: float,
             lane: np.ndarray) -> list[list[float]]:
    """The rest of the obstacles, uniform in the band, clear of the starts and goals
    (``corridor``'s rule), of the gate's line by GATE_CLEAR_X_M and of the team's lane (the
    polyline start centre -> gap -> goal centre) by LANE_CLEAR_M: they flank the team's way."""
    region = sg.corridor(distance, TEAM_WIDTH_M)
    out: list[list[float]] = []
    for _ in range(max(0, n)):
        for _ in range(sg.MAX_REDRAWS):
            (p,) = sg._draw_obstacles(rng, 1, region, points, clear)
            if abs(p[0] - lane[1, 0]) > GATE_CLEAR_X_M and _polyline_distance(lane, p) > LANE_CLEAR_M:
                break
        else:
            raise sg.GenerationError(f"no obstacle place clear of the gate after {sg.MAX_REDRAWS} draws")
        out.append(p)
    return out


def _polyline_distance(line: np.ndarray, p: list[float]) -> float:
    """Distance from point p to the polyline ``line`` (k, 2)."""
    q = np.asarray(p, float)
    best = math.inf
    for a, b in zip(line[:-1], line[1:]):
        ab = b - a
        t = float(np.clip(np.dot(q - a, ab) / max(float(np.dot(ab, ab)), 1e-12), 0.0, 1.0))
        best = min(best, float(np.linalg.norm(q - (a + t * ab))))
    return best


def field_scenario(seed: int, agents: int = 8, obstacles: int = 20, terrain: str = "blocks", max_height: float = 0.05,
                   distance: float = 10.0, controller: str = "hocbf_dnmpc", *, radius: float = sg.OBSTACLE_RADIUS_M,
                   uncertainty: float = 0.0) -> ScenarioConfig:
    """The ``field`` family's world of ``seed`` (every controller gets the same one): two teams
    crossing at the field's centre; raises GenerationError when no reachable world is drawn in
    ``scenario_gen.MAX_ATTEMPTS``."""
    from ..common.config import robot_for
    from ..common.planfile import PlanningError
    from .inprocess import PLAN_MARGIN_M

    sg.check_world_args(distance, agents, obstacles)
    half = distance / 2.0
    end = min(sg.END_ZONE_M, 0.25 * distance)
    size = distance + 2.0 * FIELD_MARGIN_M
    last = ""
    for attempt in range(sg.MAX_ATTEMPTS):
        rng = np.random.default_rng([int(seed), 2000 + attempt])  # streams apart from the other families'
        lines = _field_lines(rng, agents, half)
        base = {"name": f"field-{seed}", "seed": int(seed), "duration_s": sg.episode_duration(distance),
                "terrain": {"type": terrain, "max_height_m": float(max_height), "seed": int(seed), "block_size_m": 0.4,
                            "size_m": [size, size], "area_m": [-size / 2, -size / 2, size / 2, size / 2]},
                "obstacle_uncertainty_m": float(uncertainty), "agents": lines, "controller": "hocbf_dnmpc"}
        probe = parse(base, ScenarioConfig, f"field_scenario(seed={seed})")
        robot = robot_for(probe)
        clear = sg._keepout(robot.hocbf.d_th, PLAN_MARGIN_M + uncertainty, radius)
        points = np.array([a["start"][:2] for a in lines] + [a["goal"] for a in lines], float)
        try:
            xy = sg._draw_obstacles(rng, obstacles, (-half + end, -half + end, half - end, half - end), points, clear)
        except sg.GenerationError as exc:
            last = str(exc)
            continue
        try:
            scn, _plan, longest = _reachable(base, xy, radius, robot, distance, f"field_scenario(seed={seed})")
        except PlanningError as exc:
            last = str(exc)
            continue
        return parse({**scn.model_dump(), "duration_s": sg.episode_duration(longest), "controller": controller},
                     ScenarioConfig, f"field_scenario(seed={seed})")
    raise sg.GenerationError(f"seed {seed}: no reachable field world in {sg.MAX_ATTEMPTS} draws (last: {last})")


def _field_lines(rng: np.random.Generator, agents: int, half: float) -> list[dict[str, Any]]:
    """Team W (the first ceil(n / 2) ids) from x = -half to x = +half, team S from y = -half to
    y = +half; each side by side at AGENT_SPACING_M, shifted, its goal order maybe permuted."""
    out: list[dict[str, Any]] = []
    for team, n in enumerate((agents - agents // 2, agents // 2)):
        if n == 0:
            continue
        offsets = [(k - (n - 1) / 2) * sg.AGENT_SPACING_M for k in range(n)]
        shift = float(rng.uniform(-FIELD_SHIFT_M, FIELD_SHIFT_M))
        goals = list(offsets)
        if n > 1 and rng.uniform() < CROSS_PROBABILITY:
            goals = goals[::-1] if n == 2 else [goals[k] for k in rng.permutation(n)]
        for s, g in zip(offsets, goals):
            aid = len(out) + 1
            if team == 0:  # west -> east, id 1 on the left (largest y) as agent_lines
                s, g = -s, -g
                out.append({"id": aid, "start": [-half, s + shift, 0.0], "goal": [half, g + shift]})
            else:  # south -> north, the first of the team on the left (smallest x)
                out.append({"id": aid, "start": [s + shift, -half, math.pi / 2], "goal": [g + shift, half]})
    return out


def corridor_scenario(seed: int, agents: int = 2, obstacles: int = 20, terrain: str = "blocks", max_height: float = 0.05,
                      distance: float = 10.0, controller: str = "hocbf_dnmpc") -> ScenarioConfig:
    return sg.random_scenario(seed, agents=agents, obstacles=obstacles, terrain=terrain, max_height=max_height,
                              distance=distance, controller=controller)


FAMILIES: dict[str, Callable[..., ScenarioConfig]] = {"corridor": corridor_scenario, "team": team_scenario,
                                                     "field": field_scenario}


def world(family: str, seed: int, **kw: Any) -> ScenarioConfig:
    """The world of ``seed`` in ``family``; a one-line error for an unknown family."""
    try:
        make = FAMILIES[family]
    except KeyError:
        raise ValueError(f"family: unknown {family!r} (known: {', '.join(FAMILIES)})") from None
    return make(seed, **kw)


__all__ = ["FAMILIES", "world", "team_scenario", "field_scenario", "corridor_scenario", "reference_interaction", "aligned_references",
           "WALKING_WITHIN_M"]
