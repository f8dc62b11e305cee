"""The plan: per-agent x_ref(t) tables, their parameters, and the plan file (JSON).

``Plan.reference(agent_id, t0, n, dt)`` gives the NMPC's x_ref over its horizon: (n, 12)
SRB states ``p (3), p_dot (3), Theta = (roll, pitch, yaw) ZYX (3), omega body (3)`` at
``t0, t0 + dt, ...`` (sim time), linear between the plan's samples, holding the start
before ``start_time_s`` and the goal after the end.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np


FORMAT = "quadflock-plan"
VERSION = 1
NX = 12
_MAY_BE_ZERO = ("margin_m", "buffer_m", "buffer_cost", "padding_m", "smooth_iterations")


@dataclass(frozen=True)
class Samples:
    """x_ref sampled at ``t = k * dt``, k = 0 .. T-1; the last sample is the goal, at rest."""

    dt: float
    p_xy: np.ndarray  # (T, 2)
    v_xy: np.ndarray  # (T, 2)
    yaw: np.ndarray  # (T,), unwrapped
    yaw_rate: np.ndarray  # (T,)

    @property
    def duration(self) -> float:
        return (len(self.yaw) - 1) * self.dt


class PlanningError(RuntimeError):
    """A goal cannot be planned for; the message is one line naming the agent and why."""


class PlanFileError(ValueError):
    """A plan file is wrong; the message is one line naming the file, the field and why."""


@dataclass(frozen=True)
class PlannerParams:
    """Everything the planner tunes. Paper: none of these is given (Sec. IV only names A* + PF)."""

    resolution_m: float = 0.05  # grid cell
    padding_m: float = 1.0  # around starts, goals and keep-out discs
    margin_m: float = 0.05  # keep-out radius R = d_th + margin (+ obstacle radius); eased near a safe start/goal
    include_radius: bool = True  # count the obstacle's own radius in R (the paper uses centres)
    buffer_m: float = 0.10  # A* prefers this much room beyond R where it is cheap (cell penalty ramp)
    buffer_cost: float = 1.0  # the penalty's weight: an edge on a keep-out circle costs (1 + this) x its length
    step_m: float = 0.02  # potential-field step = path spacing
    lookahead_m: float = 0.40  # carrot distance along the waypoint legs
    influence_m: float = 0.30  # repulsion acts within this of a keep-out circle
    repulsion_gain: float = 2e-4  # eta (m^2 relative to a unit attraction)
    curvature_max: float = 2.0  # 1/m: the field's heading turns at most this much per metre
    smooth_iterations: int = 10  # Laplacian sweeps over the field path (0: none)
    max_length_ratio: float = 1.15  # a field path longer than this times A*'s is rejected
    accel_max: float = 0.5  # m/s^2, along the path
    lat_accel_max: float = 0.5  # m/s^2, v^2 * curvature
    yaw_rate_max: float = 1.0  # rad/s
    dt: float = 0.01  # s between samples (the NMPC's Ts)

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type in ("bool", bool):
                if not isinstance(v, bool):
                    raise ValueError(f"PlannerParams.{f.name}: must be true or false, got {v!r}")
                continue
            if f.type in ("int", int) and not (isinstance(v, int) and not isinstance(v, bool)):
                raise ValueError(f"PlannerParams.{f.name}: must be an integer, got {v!r}")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"PlannerParams.{f.name}: must be a finite number, got {v!r}")
            zero_ok = f.name in _MAY_BE_ZERO
            if v < 0 or (v == 0 and not zero_ok):
                raise ValueError(f"PlannerParams.{f.name}: must be {'>= 0' if zero_ok else '> 0'}, got {v!r}")
        if self.max_length_ratio < 1.0:
            raise ValueError(f"PlannerParams.max_length_ratio: must be >= 1, got {self.max_length_ratio!r}")


@dataclass
class AgentPlan:
    agent_id: int
    start: tuple[float, float, float]  # x, y, yaw
    goal: tuple[float, float]
    samples: Samples
    path: np.ndarray  # (M, 2) the geometric path the samples run along
    waypoints: np.ndarray  # (W, 2) pruned A* waypoints
    method: str  # "field" (potential field) or "fillet" (fallback: pruned A* with fillets)
    astar_length_m: float  # a shortest 8-connected A* path's length
    path_length_m: float
    min_clearance_m: float  # exact, over the sampled path, beyond each keep-out radius R
    note: str = ""  # why the field was not used, when it was not

    @property
    def duration(self) -> float:
        return self.samples.duration


@dataclass
class Plan:
    scenario: str
    dt: float
    speed_mps: float
    height_m: float
    start_time_s: float
    d_th: float
    params: PlannerParams
    grid: dict
    obstacles: np.ndarray  # (m, 3) x, y, radius: the obstacles planned around
    keepout_m: np.ndarray  # (m,) R per obstacle
    agents: dict[int, AgentPlan] = field(default_factory=dict)

    def _agent(self, agent_id: int) -> AgentPlan:
        try:
            return self.agents[int(agent_id)]
        except KeyError:
            raise KeyError(f"plan {self.scenario!r} has no agent {agent_id} (it has {sorted(self.agents)})") from None

    def table(self, agent_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(times (T,), states (T, 12)) in sim time: the full x_ref table."""
        a = self._agent(agent_id)
        s = a.samples
        T = len(s.yaw)
        x = np.zeros((T, NX))
        x[:, 0:2] = s.p_xy
        x[:, 2] = self.height_m
        x[:, 3:5] = s.v_xy
        x[:, 8] = s.yaw
        x[:, 11] = s.yaw_rate
        return self.start_time_s + s.dt * np.arange(T), x

    def reference(self, agent_id: int, t0: float, n: int, dt: float | None = None) -> np.ndarray:
        """(n, 12) x_ref at t0, t0 + dt, ..., t0 + (n - 1) dt (sim time; dt defaults to the plan's)."""
        a = self._agent(agent_id)
        dt = self.dt if dt is None else float(dt)
        s = a.samples
        T = len(s.yaw)
        f = (float(t0) - self.start_time_s + dt * np.arange(int(n))) / s.dt
        f = np.clip(f, 0.0, T - 1)
        i = np.minimum(np.floor(f).astype(int), T - 2) if T > 1 else np.zeros(len(f), int)
        w = (f - i) if T > 1 else np.zeros(len(f))
        j = np.minimum(i + 1, T - 1)

        def lerp(arr):
            return arr[i] * (1 - w if arr.ndim == 1 else (1 - w)[:, None]) + arr[j] * (w if arr.ndim == 1 else w[:, None])

        x = np.zeros((len(f), NX))
        x[:, 0:2] = lerp(s.p_xy)
        x[:, 2] = self.height_m
        x[:, 3:5] = lerp(s.v_xy)
        x[:, 8] = lerp(s.yaw)
        x[:, 11] = lerp(s.yaw_rate)
        return x

    def end_time(self, agent_id: int) -> float:
        """Sim time at which the agent's reference reaches its goal."""
        return self.start_time_s + self._agent(agent_id).duration


# --------------------------------------------------------------------------- file
def _arr(a) -> list:
    return np.asarray(a, float).tolist()


def plan_to_dict(plan: Plan) -> dict:
    agents = []
    for aid in sorted(plan.agents):
        a = plan.agents[aid]
        s = a.samples
        agents.append({
            "id": a.agent_id, "start": list(a.start), "goal": list(a.goal), "method": a.method,
            "note": a.note, "astar_length_m": a.astar_length_m,
            "path_length_m": a.path_length_m,
            # no obstacle on the map: infinite clearance, written as null (JSON has no inf)
            "min_clearance_m": a.min_clearance_m if math.isfinite(a.min_clearance_m) else None,
            "duration_s": s.duration, "waypoints": _arr(a.waypoints), "path": _arr(a.path),
            "samples": {"p_xy": _arr(s.p_xy), "v_xy": _arr(s.v_xy), "yaw": _arr(s.yaw),
                        "yaw_rate": _arr(s.yaw_rate)},
        })
    return {
        "format": FORMAT, "version": VERSION, "scenario": plan.scenario, "dt": plan.dt,
        "speed_mps": plan.speed_mps, "height_m": plan.height_m, "start_time_s": plan.start_time_s,
        "d_th": plan.d_th, "params": asdict(plan.params), "grid": plan.grid,
        "obstacles": _arr(plan.obstacles), "keepout_m": _arr(plan.keepout_m), "agents": agents,
    }


def save_plan(path: str | Path, plan: Plan) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(plan_to_dict(plan), allow_nan=False))
    tmp.replace(path)
    return path


class _Reader:
    def __init__(self, source: str):
        self.source = source

    def fail(self, where: str, why: str):
        raise PlanFileError(f"{self.source}: {where}: {why}")

    def get(self, d: dict, key: str, where: str):
        if not isinstance(d, dict) or key not in d:
            self.fail(f"{where}{key}" if where else key, "missing")
        return d[key]

    def num(self, d: dict, key: str, where: str = "", positive: bool = False) -> float:
        v = self.get(d, key, where)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            self.fail(f"{where}{key}", f"expected a finite number, got {v!r}")
        if positive and v <= 0:
            self.fail(f"{where}{key}", f"must be > 0, got {v!r}")
        return float(v)

    def array(self, d: dict, key: str, where: str, shape: tuple) -> np.ndarray:
        v = self.get(d, key, where)
        try:
            a = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            self.fail(f"{where}{key}", "expected an array of numbers")
        if a.size == 0 and len(shape) == 2:
            a = a.reshape(0, shape[1])
        if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
            self.fail(f"{where}{key}", f"expected shape {tuple('n' if s is None else s for s in shape)}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            self.fail(f"{where}{key}", "non-finite value")
        return a


def plan_from_dict(data: dict, source: str = "<plan>") -> Plan:
    r = _Reader(source)
    if not isinstance(data, dict):
        r.fail("<root>", f"expected a mapping, got {type(data).__name__}")
    if data.get("format") != FORMAT:
        r.fail("format", f"expected {FORMAT!r}, got {data.get('format')!r}")
    if data.get("version") != VERSION:
        r.fail("version", f"expected {VERSION}, got {data.get('version')!r}")
    pdict = r.get(data, "params", "")
    try:
        params = PlannerParams(**pdict)
    except (TypeError, ValueError) as exc:
        r.fail("params", str(exc).splitlines()[0])
    dt = r.num(data, "dt", positive=True)
    agents: dict[int, AgentPlan] = {}
    raw_agents = r.get(data, "agents", "")
    if not isinstance(raw_agents, list):
        r.fail("agents", "expected a list")
    for k, ad in enumerate(raw_agents):
        where = f"agents.{k}."
        aid = r.get(ad, "id", where)
        if isinstance(aid, bool) or not isinstance(aid, int):
            r.fail(f"{where}id", f"expected an integer, got {aid!r}")
        if aid in agents:
            r.fail(f"{where}id", f"duplicate agent {aid}")
        sd = r.get(ad, "samples", where)
        p_xy = r.array(sd, "p_xy", f"{where}samples.", (None, 2))
        T = len(p_xy)
        if T < 1:
            r.fail(f"{where}samples.p_xy", "no samples")
        samples = Samples(dt, p_xy, r.array(sd, "v_xy", f"{where}samples.", (T, 2)),
                          r.array(sd, "yaw", f"{where}samples.", (T,)),
                          r.array(sd, "yaw_rate", f"{where}samples.", (T,)))
        agents[aid] = AgentPlan(
            agent_id=aid, start=tuple(r.array(ad, "start", where, (3,)).tolist()),
            goal=tuple(r.array(ad, "goal", where, (2,)).tolist()), samples=samples,
            path=r.array(ad, "path", where, (None, 2)), waypoints=r.array(ad, "waypoints", where, (None, 2)),
            method=str(r.get(ad, "method", where)),
            astar_length_m=r.num(ad, "astar_length_m", where), path_length_m=r.num(ad, "path_length_m", where),
            min_clearance_m=math.inf if ad.get("min_clearance_m", 0.0) is None else r.num(ad, "min_clearance_m", where),
            note=str(ad.get("note", "")))
    obstacles = r.array(data, "obstacles", "", (None, 3))
    return Plan(scenario=str(r.get(data, "scenario", "")), dt=dt, speed_mps=r.num(data, "speed_mps", positive=True),
                height_m=r.num(data, "height_m", positive=True), start_time_s=r.num(data, "start_time_s"),
                d_th=r.num(data, "d_th", positive=True), params=params, grid=dict(r.get(data, "grid", "")),
                obstacles=obstacles, keepout_m=r.array(data, "keepout_m", "", (len(obstacles),)), agents=agents)


def load_plan(path: str | Path) -> Plan:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise PlanFileError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PlanFileError(f"{path}: line {exc.lineno}: invalid JSON: {exc.msg}") from None
    return plan_from_dict(data, str(path))
