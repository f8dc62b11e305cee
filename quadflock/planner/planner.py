"""The offline high-level planner (paper Sec. IV; DESIGN.md layer 1): grid, A*, potential
field, time-parameterisation, per agent, each on its own."""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..common.config import RobotConfig, ScenarioConfig, obstacle_list
from . import astar as A
from .field import field_path, fillet_path, relax
from .grid import TOL, Grid, bounding_box, build_grid, keepout_radii, nearest_violation, obstacle_array, path_clearance
from ..common.planfile import AgentPlan, Plan, PlannerParams, PlanningError
from .trajectory import densify, time_parameterise

log = logging.getLogger("quadflock.planner")


@dataclass
class PathResult:
    path: np.ndarray  # (M, 2) piecewise-linear, spacing <= step_m
    waypoints: np.ndarray  # pruned A* waypoints
    astar: np.ndarray  # the A* polyline the waypoints come from: [start, cells..., goal]
    astar_length_m: float  # a shortest 8-connected path's length (the yardstick for max_length_ratio)
    length_m: float
    method: str  # "field" | "fillet"
    min_clearance_m: float  # beyond the keep-out radii
    note: str = ""


class PathPlanner:
    """Plans paths among one set of obstacles; the grid and its graph are shared between queries."""

    def __init__(self, obstacles, d_th: float, params: PlannerParams, extent_points):
        self.params = params
        self.obstacles = obstacle_array(obstacles)
        self.centres = self.obstacles[:, :2].copy()
        self.radii = keepout_radii(self.obstacles, d_th, params.margin_m, params.include_radius)
        self.d_th = d_th
        self._extent = extent_points
        self.bbox = bounding_box(extent_points, self.centres, self.radii, params.padding_m)
        self._grid: Grid | None = None
        self._graph = None

    @property
    def grid(self) -> Grid:
        if self._grid is None:
            self._grid = build_grid(self.bbox, self.params.resolution_m, self.centres, self.radii, cap=self.params.buffer_m)
        return self._grid

    @property
    def graph(self) -> A.GridGraph:
        """The grid's 8-connected graph with its ``length`` and ``weight`` edge costs (built once)."""
        if self._graph is None:
            self._graph = A.grid_graph(self.grid, self.params.buffer_m, self.params.buffer_cost)
        return self._graph

    def ease_margins(self, points) -> list[str]:
        """Keep the margin where it can be kept: for each ``(label, xy)`` (starts and goals)
        inside obstacle k's keep-out disc but outside its safe-set boundary ``d_th (+ r_k)``
        (h >= 0, paper Sec. II), R_k shrinks to halfway between that boundary and the point.
        Returns one line per reduction; raises PlanningError, naming the point and the
        obstacle, for a point with h < 0 (no margin can make it safe)."""
        floor = keepout_radii(self.obstacles, self.d_th, 0.0, self.params.include_radius)
        radii = self.radii.copy()
        notes = []
        for label, xy in points:
            xy = np.asarray(xy, float)[:2]
            if not len(self.centres):
                break
            dist = np.hypot(self.centres[:, 0] - xy[0], self.centres[:, 1] - xy[1])
            bad = np.nonzero(floor - dist > TOL)[0]
            if bad.size:
                k = int(bad[np.argmax((floor - dist)[bad])])
                x, y, r = self.obstacles[k]
                parts = f"d_th {self.d_th:g}" + (f" + radius {r:g}" if self.params.include_radius else "")
                raise PlanningError(f"{label} ({xy[0]:.2f}, {xy[1]:.2f}) is inside obstacle #{k} at ({x:.2f}, {y:.2f}): "
                                    f"{dist[k]:.2f} m from its centre, under {parts} = {floor[k]:.2f} m (h < 0)")
            for k in np.nonzero(radii - dist > TOL)[0]:
                before = radii[k]
                radii[k] = floor[k] + 0.5 * (dist[k] - floor[k])
                x, y, _ = self.obstacles[k]
                notes.append(f"{label} ({xy[0]:.2f}, {xy[1]:.2f}) is {dist[k]:.2f} m from obstacle #{k} at ({x:.2f}, {y:.2f}): "
                             f"planning margin there reduced from {before - floor[k]:.3g} to "
                             f"{radii[k] - floor[k]:.3g} m (keep-out {radii[k]:.3f} m)")
        if notes:
            self.radii = radii
            self.bbox = bounding_box(self._extent, self.centres, self.radii, self.params.padding_m)
            self._grid = self._graph = None
        return notes

    def _why_inside(self, what: str, xy) -> str | None:
        v = nearest_violation(xy, self.centres, self.radii)
        if v is None:
            return None
        k, dist = v
        x, y, r = self.obstacles[k]
        parts = f"d_th {self.d_th:g} + margin {self.params.margin_m:g}" + (f" + radius {r:g}" if self.params.include_radius else "")
        return (f"{what} ({xy[0]:.2f}, {xy[1]:.2f}) is inside obstacle #{k} at ({x:.2f}, {y:.2f}): "
                f"{dist:.2f} m from its centre, keep-out {self.radii[k]:.2f} m ({parts})")

    def plan(self, start, goal) -> PathResult:
        """A path from start to goal (xy); PlanningError (one line) when there is none."""
        start = np.asarray(start, float)[:2]
        goal = np.asarray(goal, float)[:2]
        for what, xy in (("goal", goal), ("start", start)):
            why = self._why_inside(what, xy)
            if why:
                raise PlanningError(why)
        p = self.params
        try:
            shortest = A.astar_polyline(self.grid, self.graph, start, goal, self.centres, self.radii, weight="length")
        except A.NoPath as exc:
            raise PlanningError(f"no path from ({start[0]:.2f}, {start[1]:.2f}) to ({goal[0]:.2f}, {goal[1]:.2f}): {exc}") from None
        short_len = A.polyline_length(shortest)
        raw = shortest
        if p.buffer_m > 0 and p.buffer_cost > 0:
            roomy = A.astar_polyline(self.grid, self.graph, start, goal, self.centres, self.radii, weight="weight")
            if A.polyline_length(roomy) <= p.max_length_ratio * short_len:
                raw = roomy
        return self._smooth(raw, short_len)

    def _smooth(self, raw: np.ndarray, short_len: float) -> PathResult:
        p = self.params
        wps = A.prune(raw, self.centres, self.radii, p.buffer_m)
        path, note = field_path(wps, self.centres, self.radii, step=p.step_m, lookahead=p.lookahead_m,
                                influence=p.influence_m, gain=p.repulsion_gain, curvature_max=p.curvature_max)
        method = "field"
        if path is not None:
            path = relax(path, p.smooth_iterations, self.centres, self.radii)
            clr = path_clearance(path, self.centres, self.radii)
            length = A.polyline_length(path)
            if clr < -TOL:
                note = f"potential field: came {-clr:.3f} m inside a keep-out circle"
            elif length > p.max_length_ratio * short_len + 1e-9:
                note = f"potential field: {length / short_len:.3f} x A*'s length (limit {p.max_length_ratio:g})"
            if note:
                path = None
        if path is None:
            method = "fillet"
            path = densify(fillet_path(wps, self.centres, self.radii, step=p.step_m, curvature_max=p.curvature_max), p.step_m)
        clr = path_clearance(path, self.centres, self.radii)
        if clr < -TOL:  # the fallback runs along clear segments and checked arcs: a bug if reached
            raise PlanningError(f"internal: the {method} path comes {-clr:.3g} m inside a keep-out circle")
        return PathResult(path=path, waypoints=wps, astar=raw, astar_length_m=short_len,
                          length_m=A.polyline_length(path), method=method, min_clearance_m=clr, note=note)


def plan_scenario(scenario: ScenarioConfig, robot: RobotConfig, obstacles_xy_r=None, speed: float = 0.5, *,
                  params: PlannerParams | None = None, start_time_s: float = 0.0) -> Plan:
    """Plan every agent that has a goal (agents with a ``velocity_reference`` are skipped).

    ``obstacles_xy_r``: (m, 3) rows ``x, y, radius`` or ObstacleCfg's, e.g. the perceived
    obstacles; default: the scenario's true ones. ``start_time_s``: the sim time at which
    the references leave their starts (they hold the start before it).
    Raises PlanningError (one line, naming the agent) when a goal cannot be reached.
    """
    params = params or PlannerParams()
    if not (speed > 0 and np.isfinite(speed)):
        raise ValueError(f"speed: must be a finite number > 0, got {speed!r}")
    obs = obstacle_list(scenario) if obstacles_xy_r is None else obstacles_xy_r
    agents = [a for a in scenario.agents if a.goal is not None]
    pts = [a.start[:2] for a in agents] + [a.goal for a in agents]
    planner = PathPlanner(obs, robot.hocbf.d_th, params, pts or [[0.0, 0.0]])
    eased: dict[int, list[str]] = {}
    for a in agents:
        for line in planner.ease_margins([(f"agent {a.id}: goal", a.goal), (f"agent {a.id}: start", a.start[:2])]):
            log.warning(line)
            eased.setdefault(a.id, []).append(line.split(": ", 1)[1])
    plan = Plan(scenario=scenario.name, dt=params.dt, speed_mps=float(speed), height_m=robot.stand.nominal_height_m,
                start_time_s=float(start_time_s), d_th=robot.hocbf.d_th, params=params,
                grid={**planner.grid.describe(), "bbox": list(planner.bbox)} if agents else {},
                obstacles=planner.obstacles, keepout_m=planner.radii)
    for a in agents:
        try:
            res = planner.plan(a.start[:2], a.goal)
        except PlanningError as exc:
            raise PlanningError(f"agent {a.id}: {exc}") from None
        samples = time_parameterise(res.path, a.start[2], speed=speed, accel_max=params.accel_max,
                                    yaw_rate_max=params.yaw_rate_max, lat_accel_max=params.lat_accel_max,
                                    dt=params.dt, ds=params.step_m)
        # the guarantee, on what the NMPC will see: the samples joined by straight lines
        clr = path_clearance(samples.p_xy, planner.centres, planner.radii)
        if clr < -TOL:
            raise PlanningError(f"agent {a.id}: internal: the sampled reference comes {-clr:.3g} m inside a keep-out circle")
        plan.agents[a.id] = AgentPlan(
            agent_id=a.id, start=tuple(float(v) for v in a.start), goal=tuple(float(v) for v in a.goal),
            samples=samples, path=res.path, waypoints=res.waypoints, method=res.method,
            astar_length_m=res.astar_length_m, path_length_m=res.length_m, min_clearance_m=min(clr, res.min_clearance_m),
            note="; ".join(filter(None, [res.note] + eased.get(a.id, []))))
    return plan
