"""Rerun dashboard: the run's samples as Rerun entities, one code path for live and replay.

``Dashboard.feed(key, payload)`` takes one sample as it is on the wire (and, byte for
byte, in the MCAP log): the sim-host's live samples (``LiveDashboard``, tapping what the
sim-host's recorder records, or subscribed on its transport) and a log's (``quadflock
replay``) go through the same method, so the live view and a replay show the same entities.

What it shows (entity paths; sim time, ``sim_time``, is the timeline):

* 3D, decimated to ``rate_3d_hz`` (default 25 Hz):
  ``world/terrain/*`` (the scenario's ground, ``common.terrain.height_map``),
  ``world/obstacles/true`` (the scenario's) and ``world/obstacles/perceived`` (the
  ``world/obstacles`` topic), per robot ``world/robot<i>/trunk`` (odom pose, a box child),
  ``world/robot<i>/feet`` and ``.../legs`` (LowState joints through Pinocchio),
  ``world/robot<i>/nmpc_path`` (Plan.x COM), ``world/robot<i>/grf`` (Plan.u[0] at the feet),
  ``world/robot<i>/footprint/d_th`` (a circle of radius ``hocbf.d_th``),
  ``world/robot<i>/reference`` (static: the reference path the agent tracks: the planner's
  x_ref(t) from the plan file, or the straight line of its velocity reference).
* time series, batched (``send_columns``; an entity's series named by ``SeriesLines``):
  per robot ``plots/robot<i>/vx|vy/measured`` (odom, ``series_hz``) and ``.../reference``
  (the NMPC's x*_1), ``plots/robot<i>/grf_z`` (Plan.u[0] z: FL FR RL RR),
  ``plots/robot<i>/nmpc_ms`` (solve, budget 10 ms), ``plots/robot<i>/wbc_ms`` (AgentStatus
  median, p99, budget 1 ms), ``plots/robot<i>/deadline_misses``, ``plots/robot<i>/consensus_cost``
  (AgentStatus: w U of eq. 15 on the newest plan, the paper's Fig. 6c); for the team
  ``plots/team/distance`` (robot<i>-robot<j>, ..., d_th) and ``plots/team/min_h``
  (robot<i>, ..., h = 0). h is the summary's: ``min(min_j |p_i - p_j|, min_l |p_i - o_l|) - d_th``
  (xy, base to base / to the obstacle's centre).

``LiveDashboard`` keeps this off the 1 kHz loop: the tap only looks at the key and the
sample's tick (no decode), drops what the view decimates away and appends the rest to a
bounded queue without blocking (full: the sample is dropped); one worker thread decodes
and logs in batches (3D rows and time series alike go out with ``send_columns``), skips
3D frames while it is behind, and yields the GIL after every sample.

The plan file (``quadflock plan``; in a compose run ``$QUADFLOCK_RUN_DIR/plan.json``, written by
the planner service, which may finish after the sim-host started) is read when the first Plan
of an agent without a reference arrives, and again at most every ``PLAN_RETRY_S`` of sim time
until it is there.
"""
from __future__ import annotations

import logging
import math
import os
import re
import struct
import threading
import time
import xml.etree.ElementTree as ET
from collections import defaultdict, deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..common import a1, msgs
from ..common.config import RobotConfig, ScenarioConfig, obstacle_list
from ..common.keys import Keys
from ..common.terrain import HFIELD_BASE_M, HeightMap, height_map

log = logging.getLogger("quadflock.dashboard")

TIMELINE = "sim_time"
DEFAULT_RATE_3D_HZ = 25.0
DEFAULT_SERIES_HZ = 100.0  # 1 kHz odom decimated to this for the velocity and distance plots
TICK_HZ = 1000.0  # LowState / odom rate (DESIGN.md topics table)
NMPC_BUDGET_MS = 10.0  # one NMPC period (100 Hz)
WBC_BUDGET_MS = 1.0  # one WBC tick (1 kHz)
GRF_SCALE_M_PER_N = 0.004  # arrow length per newton (a standing A1 carries ~34 N a foot)
AREA_MARGIN_M = 2.0  # floor drawn this far around the starts, goals and obstacles
FLUSH_PERIOD_S = 1.0  # live: buffered rows are sent this often (wall clock; each send has a fixed cost)
PLAN_RETRY_S = 1.0  # sim time between two looks for a plan file that is not there yet
PLAN_FILE = "plan.json"  # the planner service's output in a run folder (ops.launcher.PLAN_FILE)
LEGS = a1.LEGS
_OBSTACLE_TRUE = (200, 60, 40)
_OBSTACLE_SEEN = (250, 200, 40, 160)
_ROBOT_COLOURS = ((31, 119, 180), (44, 160, 44), (148, 103, 189), (255, 127, 14), (23, 190, 207),
                  (227, 119, 194), (140, 86, 75), (188, 189, 34))
_REFERENCE, _BUDGET, _P99 = (255, 160, 40), (230, 50, 50), (190, 190, 190)
_PAIR_COLOURS = ((23, 190, 207), (227, 119, 194), (188, 189, 34), (140, 86, 75))
_FOOT_STANCE, _FOOT_SWING = 0x141414FF, 0xE6E6E6FF  # RGBA: dark on the ground, light in the air
_HEAD = struct.Struct("<Qd")  # Odom, LowState, Plan all open with uint64 tick/step, float64 sim_time
_ROUTE = re.compile(r"^qf/([^/]+)/")


def robot_colour(i: int) -> tuple[int, int, int]:
    return _ROBOT_COLOURS[(i - 1) % len(_ROBOT_COLOURS)]


def peek_head(payload: bytes) -> tuple[int, float] | None:
    """(tick, sim_time) of an Odom/LowState/Plan payload without decoding it (little-endian
    CDR: 4-byte encapsulation header, then uint64 at offset 4, float64 at 12); None if the
    payload is not little-endian CDR or too short (then the caller decodes)."""
    if len(payload) < 20 or payload[1] != 1:
        return None
    return _HEAD.unpack_from(payload, 4)


# --------------------------------------------------------------------------- the scene
def _trunk_size(robot: RobotConfig | None) -> tuple[float, float, float]:
    """The trunk's collision box from the A1 URDF (one model source)."""
    try:
        root = ET.fromstring(a1.urdf_text(robot.model if robot else None, visuals=False))
        for link in root.iter("link"):
            if link.get("name") == a1.TRUNK_LINK:
                box = link.find("collision/geometry/box")
                if box is not None:
                    sx, sy, sz = (float(v) for v in box.get("size").split())
                    return sx, sy, sz
    except Exception:  # a drawing detail: never fail the run for it
        pass
    return 0.267, 0.194, 0.114


def _time_panel(rrb, **kw):
    """``rrb.TimePanel(**kw)`` without the arguments the installed rerun-sdk's TimePanel does not take
    (0.46 has no ``play_state``: the viewer's own default playback applies there)."""
    import inspect

    params = inspect.signature(rrb.TimePanel.__init__).parameters
    return rrb.TimePanel(**{k: v for k, v in kw.items() if k in params})


@dataclass
class Scene:
    """What the dashboard draws that is not in the samples: the scenario's ground and true
    obstacles, the agents, d_th, the robot's trunk box. ``None`` fields are unknown (a
    replay without its scenario): the samples still show."""

    ids: list[int] = field(default_factory=list)
    d_th: float = 0.6
    heightmap: HeightMap = field(default_factory=HeightMap)
    terrain_square: tuple[float, float, float, float] = (-15.0, -15.0, 15.0, 15.0)
    area: tuple[float, float, float, float] | None = None  # where the robots go: the floor drawn, the eye
    obstacles_true: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))  # x, y, radius, height
    trunk_size: tuple[float, float, float] = (0.267, 0.194, 0.114)
    name: str = "quadflock"
    robot: RobotConfig | None = None
    # per robot, the reference path the agent tracks (M, 3): x_ref(t) of the plan, or the velocity line
    references: dict[int, np.ndarray] = field(default_factory=dict)
    goal_ids: list[int] = field(default_factory=list)  # agents whose reference comes from the plan file

    @classmethod
    def from_scenario(cls, scn: ScenarioConfig, robot: RobotConfig, plan=None) -> "Scene":
        """``plan``: a ``common.planfile.Plan`` (the goal agents' x_ref(t)); without it those agents'
        references wait for ``Dashboard.add_plan``."""
        obs = obstacle_list(scn)
        sx, sy = scn.terrain.size_m
        pts = [a.start[:2] for a in scn.agents] + [a.goal for a in scn.agents if a.goal is not None]
        pts += [[o.x, o.y] for o in obs]
        pts += [[a.start[0] + a.velocity_reference[0] * scn.duration_s, a.start[1] + a.velocity_reference[1] * scn.duration_s]
                for a in scn.agents if a.velocity_reference is not None and a.goal is None]
        lo, hi = np.min(pts, axis=0) - AREA_MARGIN_M, np.max(pts, axis=0) + AREA_MARGIN_M
        sq = (-sx / 2, -sy / 2, sx / 2, sy / 2)
        area = (max(lo[0], sq[0]), max(lo[1], sq[1]), min(hi[0], sq[2]), min(hi[1], sq[3]))
        refs = {}
        z = float(robot.stand.nominal_height_m)
        for a in scn.agents:
            if a.velocity_reference is not None:  # the line the command drives along, over the run
                v = np.asarray(a.velocity_reference, float)
                refs[a.id] = np.array([[a.start[0], a.start[1], z],
                                       [a.start[0] + v[0] * scn.duration_s, a.start[1] + v[1] * scn.duration_s, z]])
        scene = cls(ids=[a.id for a in scn.agents], d_th=float(robot.hocbf.d_th), heightmap=height_map(scn),
                    terrain_square=sq, area=area if area[0] < area[2] and area[1] < area[3] else None,
                    obstacles_true=np.array([[o.x, o.y, o.radius, o.height] for o in obs], float).reshape(-1, 4),
                    trunk_size=_trunk_size(robot), name=scn.name, robot=robot, references=refs,
                    goal_ids=[a.id for a in scn.agents if a.velocity_reference is None and a.goal is not None])
        if plan is not None:
            scene.references.update(plan_references(plan, scene.goal_ids))
        return scene


def plan_references(plan, ids) -> dict[int, np.ndarray]:
    """The planner's x_ref(t) positions (T, 3) of each of ``ids`` that the plan has."""
    out = {}
    for i in ids:
        if i in plan.agents:
            _t, x = plan.table(i)
            out[i] = np.ascontiguousarray(x[:, 0:3])
    return out


def barrier_h(p_xy: np.ndarray, others_xy: np.ndarray, obstacles_xy: np.ndarray, d_th: float) -> float:
    """``min(min_j |p - p_j|, min_l |p - o_l|) - d_th`` in xy (summary.json's min_h, per robot);
    inf when there is nothing to keep away from."""
    d = math.inf
    if len(others_xy):
        d = min(d, float(np.min(np.linalg.norm(others_xy - p_xy, axis=1))))
    if len(obstacles_xy):
        d = min(d, float(np.min(np.linalg.norm(obstacles_xy - p_xy, axis=1))))
    return d - d_th


# --------------------------------------------------------------------------- sinks
def parse_sink(spec: str) -> tuple[str, str | None]:
    """``spawn`` | ``connect`` | ``connect:URL`` | ``save:PATH`` -> (kind, argument)."""
    kind, _, arg = spec.partition(":")
    if kind == "spawn" and not arg:
        return "spawn", None
    if kind == "connect":
        return "connect", arg or None
    if kind == "save" and arg:
        return "save", arg
    raise ValueError(f"--rerun: expected spawn, connect[:URL] or save:PATH, got {spec!r}")


def open_recording(spec: str, name: str = "quadflock", recording_id: str | None = None):
    """A Rerun recording stream on the sink that ``spec`` names (see ``parse_sink``)."""
    import rerun as rr

    kind, arg = parse_sink(spec)
    rec = rr.RecordingStream(f"quadflock_{name}", recording_id=recording_id)
    rec.set_log_time_enabled(False)  # sim time is the timeline
    rec.set_log_tick_enabled(False)
    if kind == "save":
        rec.save(arg)
    elif kind == "spawn":
        rec.spawn()
    else:
        rec.connect_grpc(arg)
    return rec


# --------------------------------------------------------------------------- the dashboard
@dataclass
class _Robot:
    pos: np.ndarray | None = None  # base position (odom), world
    quat_xyzw: np.ndarray | None = None
    feet: np.ndarray | None = None  # (4, 3) world
    plan_bucket: int = -1  # last 3D bucket of this robot's plan


class _Series:
    """Buffered (t, values) rows of one entity, sent with ``send_columns``; a row may hold several
    named series (``names``), and the count may change (a robot that joins late)."""

    __slots__ = ("t", "v", "n", "names")

    def __init__(self):
        self.t: list[float] = []
        self.v: list[float] = []
        self.n: list[int] = []
        self.names: tuple[str, ...] | None = None


class _Frames:
    """Buffered 3D rows of one entity (one archetype), sent with ``send_columns``: each row's
    fields are arrays of ``n`` instances (``n`` None: one instance, no partition)."""

    __slots__ = ("archetype", "n", "t", "fields")

    def __init__(self, archetype, n: int | None):
        self.archetype, self.n = archetype, n
        self.t: list[float] = []
        self.fields: dict[str, list] = defaultdict(list)


class Dashboard:
    """Samples -> Rerun entities (see the module docstring). Not thread-safe: one thread
    feeds it (``LiveDashboard``'s worker, or the replay loop)."""

    def __init__(self, scene: Scene, rec, rate_3d_hz: float = DEFAULT_RATE_3D_HZ,
                 series_hz: float = DEFAULT_SERIES_HZ, plan_path: str | Path | None = None):
        """``plan_path``: the plan file to draw the goal agents' references from (read when needed)."""
        import rerun as rr

        self.rr, self.rec, self.scene = rr, rec, scene
        self.rate_3d_hz = float(rate_3d_hz)
        if not self.rate_3d_hz > 0 or not series_hz > 0:
            raise ValueError("dashboard: rates must be > 0")
        self.every_3d = max(1, int(round(TICK_HZ / self.rate_3d_hz)))
        self.every_series = max(1, int(round(TICK_HZ / series_hz)))
        self._model = a1.load_pinocchio(scene.robot.model if scene.robot else None)
        self._data = self._model.createData()
        self._jids = [[self._model.getJointId(f"{leg}_{k}_joint") for k in a1.JOINT_KINDS] for leg in LEGS]
        self._robots: dict[int, _Robot] = defaultdict(_Robot)
        self._series: dict[str, _Series] = {}
        self._frames: dict[str, _Frames] = {}
        self._pending = 0  # rows buffered since the last flush
        self.autoflush_rows = 20000
        self._routes: dict[str, tuple[str, int] | None] = {}
        self._last_tick: dict[str, int] = {}
        self._team_pos: dict[int, dict[int, np.ndarray]] = defaultdict(dict)
        self._seen_obstacles: np.ndarray | None = None
        self._blueprint_ids: list[int] | None = None
        self.counts: dict[str, int] = defaultdict(int)  # decoded samples per type
        self.rejected = 0
        self.frames_skipped = 0
        self.t_first: float | None = None
        self.t_last: float | None = None
        self._static_done = False
        self.plan_path = Path(plan_path) if plan_path else None
        self._plan_tried_at: float | None = None

    # -- intake -------------------------------------------------------------------------
    def route(self, key: str) -> tuple[str, int] | None:
        """(message type, robot/agent id or 0) of a key, or None for keys not shown."""
        r = self._routes.get(key, False)
        if r is not False:
            return r
        m = _ROUTE.match(key)
        typ = Keys(m.group(1)).topic_type(key) if m else None
        r = None
        if typ in ("Odom", "LowState", "Plan", "AgentStatus"):
            r = (typ, int(key.split("/")[-2]))
        elif typ == "Obstacles":
            r = (typ, 0)
        self._routes[key] = r
        return r

    def wanted(self, key: str, payload: bytes) -> bool:
        """Cheap pre-filter (no decode): is this sample shown at all at the configured rates?"""
        r = self.route(key)
        if r is None:
            return False
        if r[0] in ("Odom", "LowState"):
            head = peek_head(payload)
            if head is not None:
                tick = head[0]
                if r[0] == "LowState":
                    return tick % self.every_3d == 0
                return tick % self.every_series == 0 or tick % self.every_3d == 0
        return True

    def feed(self, key: str, payload: bytes, frames: bool = True) -> None:
        """One sample. ``frames=False``: time series only (the live worker when it is behind).
        A tick's odom/LowState re-sent by the lockstep loop (same tick) is shown once."""
        if not self.wanted(key, payload):
            return
        typ, i = self._routes[key]
        if typ in ("Odom", "LowState"):
            head = peek_head(payload)
            if head is not None:
                if head[0] <= self._last_tick.get(key, -1):
                    return
                self._last_tick[key] = head[0]
        try:
            msg = msgs.decode_checked(payload, typ)
        except msgs.MessageError:
            self.rejected += 1
            return
        self.counts[typ] += 1
        if not self._static_done:
            self.log_static()
        t = float(msg.sim_time)
        self.t_first = t if self.t_first is None else min(self.t_first, t)
        self.t_last = t if self.t_last is None else max(self.t_last, t)
        if typ == "Odom":
            self._on_odom(i, msg, frames)
        elif typ == "LowState":
            if frames:
                self._on_lowstate(i, msg)
        elif typ == "Plan":
            self._on_plan(i, msg, frames)
        elif typ == "AgentStatus":
            self._on_status(int(msg.agent_id), msg)
        else:
            self._on_obstacles(msg)

    # -- series buffers -----------------------------------------------------------------
    def _add(self, path: str, t: float, values, names: tuple[str, ...] | None = None, colors=None) -> None:
        """One row of ``path``'s time series: a float, or several (one per name; ``colors`` with them)."""
        s = self._series.get(path)
        if s is None:
            s = self._series[path] = _Series()
        if isinstance(values, float):
            values = (values,)
        names = names or (path.rsplit("/", 1)[-1],)
        if names != s.names:
            s.names = names
            self.rec.log(path, self.rr.SeriesLines(names=list(names), colors=colors), static=True)
        s.t.append(t)
        s.v.extend(values)
        s.n.append(len(values))
        self._pending += 1
        if self._pending >= self.autoflush_rows:
            self.flush()

    def _frame(self, path: str, archetype, t: float, n: int | None = None, **fields) -> None:
        """Buffer one 3D row of ``path`` (sent by ``flush``, columnar, not one ``log`` call a frame)."""
        f = self._frames.get(path)
        if f is None:
            f = self._frames[path] = _Frames(archetype, n)
        f.t.append(t)
        for k, v in fields.items():
            if archetype is self.rr.LineStrips3D:
                f.fields[k].extend(v)  # a list of strips
            else:
                f.fields[k].append(v)
        self._pending += 1

    def flush(self, yield_gil: bool = False) -> None:
        """Send every buffered 3D row and time series (one ``send_columns`` per entity)."""
        rr = self.rr
        self._pending = 0
        for path, f in self._frames.items():
            if not f.t:
                continue
            if f.archetype is rr.LineStrips3D:
                arrays = {k: v for k, v in f.fields.items()}
            else:
                arrays = {k: (np.concatenate(v) if f.n is not None else np.asarray(v)) for k, v in f.fields.items()}
            cols = f.archetype.columns(**arrays)
            if f.n is not None:
                cols = cols.partition([f.n] * len(f.t))
            self.rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(f.t))], columns=cols)
            f.t.clear()
            f.fields.clear()
            if yield_gil:
                time.sleep(0)  # the live worker: one entity at a time, the loop runs in between
        for path, s in self._series.items():
            if not s.t:
                continue
            cols = rr.Scalars.columns(scalars=np.asarray(s.v, float))
            if len(s.v) != len(s.t):
                cols = cols.partition(s.n)
            self.rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(s.t))], columns=cols)
            s.t.clear()
            s.v.clear()
            s.n.clear()
            if yield_gil:
                time.sleep(0)

    # -- static -------------------------------------------------------------------------
    def log_static(self) -> None:
        """Terrain, true obstacles, trunk boxes, d_th circles and (ids known) the blueprint."""
        self._static_done = True
        rr, rec, sc = self.rr, self.rec, self.scene
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._log_terrain()
        if len(sc.obstacles_true):
            o = sc.obstacles_true
            rec.log("world/obstacles/true", rr.Cylinders3D(
                lengths=o[:, 3], radii=o[:, 2], centers=np.c_[o[:, 0], o[:, 1], o[:, 3] / 2],
                colors=[_OBSTACLE_TRUE], labels=[f"obstacle {k}" for k in range(len(o))], show_labels=False),
                static=True)
        for i in sc.ids:
            self._log_robot_static(i)
        if sc.ids:
            self.send_blueprint(sc.ids)

    def _log_terrain(self) -> None:
        rr, rec, hm = self.rr, self.rec, self.scene.heightmap
        x0, y0, x1, y1 = self.scene.area or self.scene.terrain_square
        floor = -HFIELD_BASE_M if hm.kind == "hfield" else 0.0
        rec.log("world/terrain/floor", rr.Boxes3D(centers=[[(x0 + x1) / 2, (y0 + y1) / 2, floor - 0.005]],
                                                  half_sizes=[[(x1 - x0) / 2, (y1 - y0) / 2, 0.005]],
                                                  colors=[(90, 90, 90)], fill_mode="solid"), static=True)
        if hm.kind == "cells":
            r, c = np.nonzero(hm.heights > 0)
            h = hm.heights[r, c]
            if len(h):
                shade = (80 + 150 * h / max(float(h.max()), 1e-9)).astype(np.uint8)
                rec.log("world/terrain/blocks", rr.Boxes3D(
                    centers=np.c_[hm.x0 + (c + 0.5) * hm.dx, hm.y0 + (r + 0.5) * hm.dy, h / 2],
                    half_sizes=np.c_[np.full(len(h), hm.dx / 2), np.full(len(h), hm.dy / 2), h / 2],
                    colors=np.c_[shade, shade, shade], fill_mode="solid"), static=True)
        elif hm.kind == "hfield":
            z = hm.heights
            step = max(1, int(math.ceil(max(z.shape) / 200)))  # at most ~200 x 200 vertices
            zs = z[::step, ::step]
            nr, nc = zs.shape
            xs = hm.x0 + hm.dx * step * np.arange(nc)
            ys = hm.y0 + hm.dy * step * np.arange(nr)
            X, Y = np.meshgrid(xs, ys)
            verts = np.c_[X.ravel(), Y.ravel(), zs.ravel()]
            idx = np.arange(nr * nc).reshape(nr, nc)
            a, b, c_, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
            tris = np.r_[np.c_[a, b, d], np.c_[a, d, c_]]
            shade = (70 + 160 * zs.ravel() / max(float(zs.max()), 1e-9)).astype(np.uint8)
            rec.log("world/terrain/heightfield", rr.Mesh3D(vertex_positions=verts, triangle_indices=tris,
                                                           vertex_colors=np.c_[shade, shade, shade]), static=True)

    def _log_robot_static(self, i: int) -> None:
        rr, rec = self.rr, self.rec
        sx, sy, sz = self.scene.trunk_size
        col = robot_colour(i)
        rec.log(f"world/robot{i}/trunk/body", rr.Boxes3D(half_sizes=[[sx / 2, sy / 2, sz / 2]], colors=[col],
                                                         labels=[f"robot {i}"], fill_mode="solid"), static=True)
        th = np.linspace(0, 2 * np.pi, 65)
        r = self.scene.d_th
        rec.log(f"world/robot{i}/legs", rr.LineStrips3D.from_fields(colors=[col], radii=[0.012]), static=True)
        rec.log(f"world/robot{i}/feet", rr.Points3D.from_fields(radii=[0.022], labels=list(LEGS), show_labels=False),
                static=True)
        rec.log(f"world/robot{i}/nmpc_path", rr.LineStrips3D.from_fields(colors=[col], radii=[0.008]), static=True)
        rec.log(f"world/robot{i}/grf", rr.Arrows3D.from_fields(colors=[(220, 40, 40)], radii=[0.006]), static=True)
        rec.log(f"world/robot{i}/footprint/d_th", rr.LineStrips3D([np.c_[r * np.cos(th), r * np.sin(th),
                                                                          np.full(65, 0.01)]], colors=[col]),
                static=True)
        self._log_reference(i)

    def _log_reference(self, i: int) -> None:
        ref = self.scene.references.get(i)
        if ref is not None and len(ref):
            self.rec.log(f"world/robot{i}/reference", self.rr.LineStrips3D(
                [ref], colors=[_REFERENCE], radii=[0.005], labels=[f"robot {i} reference"], show_labels=False),
                static=True)

    def add_plan(self, plan) -> list[int]:
        """The goal agents' references from a plan (``common.planfile.Plan``); returns the ids drawn."""
        refs = plan_references(plan, [i for i in self.scene.goal_ids if i not in self.scene.references])
        self.scene.references.update(refs)
        if self._static_done:
            for i in refs:
                self._log_reference(i)
        return sorted(refs)

    def _look_for_plan(self, i: int, t: float) -> None:
        """A goal agent without its reference: read the plan file, if there is one and it is time."""
        if self.plan_path is None or i not in self.scene.goal_ids or i in self.scene.references:
            return
        if self._plan_tried_at is not None and t - self._plan_tried_at < PLAN_RETRY_S:
            return
        self._plan_tried_at = t
        if not self.plan_path.is_file():
            return
        from ..common.planfile import PlanFileError, load_plan

        try:
            self.add_plan(load_plan(self.plan_path))
        except (PlanFileError, OSError, ValueError) as exc:
            log.warning("dashboard: plan file %s: %s", self.plan_path, exc)

    def send_blueprint(self, ids: list[int]) -> None:
        """The layout: the 3D world beside per-robot tabs of time series and the team's plots."""
        import rerun.blueprint as rrb

        ids = sorted(ids)
        if self._blueprint_ids == ids:
            return
        self._blueprint_ids = ids
        tabs = []
        for i in ids:
            p = f"/plots/robot{i}"
            tabs.append(rrb.Grid(
                rrb.TimeSeriesView(origin=f"{p}/vx", name=f"robot {i}: vx (m/s)"),
                rrb.TimeSeriesView(origin=f"{p}/vy", name=f"robot {i}: vy (m/s)"),
                rrb.TimeSeriesView(origin=f"{p}/grf_z", name=f"robot {i}: NMPC GRF z (N)"),
                rrb.TimeSeriesView(origin=f"{p}/nmpc_ms", name=f"robot {i}: NMPC solve (ms)"),
                rrb.TimeSeriesView(origin=f"{p}/wbc_ms", name=f"robot {i}: WBC tick (ms)"),
                rrb.TimeSeriesView(origin=f"{p}/deadline_misses", name=f"robot {i}: deadline misses"),
                rrb.TimeSeriesView(origin=f"{p}/consensus_cost", name=f"robot {i}: consensus cost w U"),
                grid_columns=2, name=f"robot {i}"))
        team = [rrb.TimeSeriesView(origin="/plots/team/min_h", name="min h (m)")]
        if len(ids) > 1:
            team.insert(0, rrb.TimeSeriesView(origin="/plots/team/distance", name="inter-agent distance (m)"))
        x0, y0, x1, y1 = self.scene.area or (-2.0, -2.0, 2.0, 2.0)
        c = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.2])
        r = max(2.0, 0.6 * max(x1 - x0, y1 - y0))
        eye = rrb.EyeControls3D(position=c + r * np.array([-0.8, -0.9, 0.7]), look_target=c, eye_up=[0, 0, 1])
        bp = rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial3DView(origin="/world", name="world", eye_controls=eye),
                rrb.Vertical(rrb.Tabs(*tabs), rrb.Horizontal(*team), row_shares=[3, 1]),
                column_shares=[1, 1]),
            _time_panel(rrb, state="expanded", timeline=TIMELINE, play_state="following"), collapse_panels=True)
        self.rec.send_blueprint(bp)

    def _ensure_robot(self, i: int) -> None:
        if i not in self.scene.ids:
            self.scene.ids.append(i)
            self._log_robot_static(i)
            self.send_blueprint(self.scene.ids)

    # -- per type -----------------------------------------------------------------------
    def _on_odom(self, i: int, m, frames: bool) -> None:
        self._ensure_robot(i)
        t, tick = float(m.sim_time), int(m.tick)
        rb = self._robots[i]
        pos = np.asarray(m.position, float)
        q = m.orientation
        rb.pos = pos
        rb.quat_xyzw = np.array([q[1], q[2], q[3], q[0]])
        if tick % self.every_series == 0:
            v = m.linear_velocity
            col = [robot_colour(i)]
            self._add(f"plots/robot{i}/vx/measured", t, float(v[0]), colors=col)
            self._add(f"plots/robot{i}/vy/measured", t, float(v[1]), colors=col)
            self._team(tick, t, i, pos)
        if frames and tick % self.every_3d == 0:
            rr = self.rr
            self._frame(f"world/robot{i}/trunk", rr.Transform3D, t, translation=pos, quaternion=rb.quat_xyzw)
            z = self.scene.heightmap(float(pos[0]), float(pos[1]))
            self._frame(f"world/robot{i}/footprint", rr.Transform3D, t, translation=np.array([pos[0], pos[1], z]))

    def _team(self, tick: int, t: float, i: int, pos: np.ndarray) -> None:
        ids = self.scene.ids
        at = self._team_pos[tick]
        at[i] = pos[:2].copy()
        if len(at) < len(ids):
            return
        del self._team_pos[tick]
        for old in [k for k in self._team_pos if k < tick]:  # a robot whose sample never came
            del self._team_pos[old]
        d_th = self.scene.d_th
        xy = {j: at[j] for j in ids if j in at}
        order = sorted(xy)
        if len(order) > 1:
            pairs = [(a_, b_) for k, a_ in enumerate(order) for b_ in order[k + 1:]]
            self._add("plots/team/distance", t, [float(np.linalg.norm(xy[a_] - xy[b_])) for a_, b_ in pairs] + [d_th],
                      names=tuple(f"robot{a_}-robot{b_}" for a_, b_ in pairs) + ("d_th",),
                      colors=[_PAIR_COLOURS[k % len(_PAIR_COLOURS)] for k in range(len(pairs))] + [_BUDGET])
        obs = self._obstacle_xy()
        if len(order) > 1 or len(obs):
            hs = [barrier_h(xy[j], np.array([xy[k] for k in order if k != j]).reshape(-1, 2), obs, d_th) for j in order]
            self._add("plots/team/min_h", t, hs + [0.0], names=tuple(f"robot{j}" for j in order) + ("h = 0 (d_th)",),
                      colors=[robot_colour(j) for j in order] + [_BUDGET])

    def _obstacle_xy(self) -> np.ndarray:
        if len(self.scene.obstacles_true):
            return self.scene.obstacles_true[:, :2]
        if self._seen_obstacles is not None:
            return self._seen_obstacles[:, :2]
        return np.zeros((0, 2))

    def _on_lowstate(self, i: int, m) -> None:
        rb = self._robots[i]
        if rb.pos is None:
            return
        if int(m.tick) % self.every_3d:
            return
        model, data = self._model, self._data
        q = np.concatenate([rb.pos, rb.quat_xyzw, m.q])
        feet = a1.foot_positions(model, q, data)  # forward kinematics of ``data`` done here
        rb.feet = feet
        legs = [np.vstack([data.oMi[j].translation for j in jl] + [feet[k]]) for k, jl in enumerate(self._jids)]
        rr, t = self.rr, float(m.sim_time)
        contact = np.asarray(m.foot_contact, bool)
        self._frame(f"world/robot{i}/legs", rr.LineStrips3D, t, 4, strips=legs)
        self._frame(f"world/robot{i}/feet", rr.Points3D, t, 4, positions=feet,
                    colors=np.where(contact, _FOOT_STANCE, _FOOT_SWING).astype(np.uint32))

    def _on_plan(self, i: int, m, frames: bool) -> None:
        self._ensure_robot(i)
        t = float(m.sim_time)
        self._look_for_plan(i, t)
        n = int(m.horizon)
        x = m.x.reshape(n + 1, 12)
        u0 = m.u[:12].reshape(4, 3)
        self._add(f"plots/robot{i}/vx/reference", t, float(x[1, 3]), colors=[_REFERENCE])
        self._add(f"plots/robot{i}/vy/reference", t, float(x[1, 4]), colors=[_REFERENCE])
        self._add(f"plots/robot{i}/grf_z", t, u0[:, 2].tolist(), names=LEGS)
        self._add(f"plots/robot{i}/nmpc_ms", t, [float(m.solve_ms), NMPC_BUDGET_MS], names=("solve", "budget"),
                  colors=[robot_colour(i), _BUDGET])
        rb = self._robots[i]
        bucket = int(math.floor(t * self.rate_3d_hz + 1e-6))
        if not frames or bucket == rb.plan_bucket:
            return
        rb.plan_bucket = bucket
        rr = self.rr
        self._frame(f"world/robot{i}/nmpc_path", rr.LineStrips3D, t, 1, strips=[x[:, :3].copy()])
        if rb.feet is not None:
            self._frame(f"world/robot{i}/grf", rr.Arrows3D, t, 4, origins=rb.feet, vectors=u0 * GRF_SCALE_M_PER_N)

    def _on_status(self, i: int, m) -> None:
        t = float(m.sim_time)
        w = m.wbc_tick_ms
        if int(w.count) > 0:
            self._add(f"plots/robot{i}/wbc_ms", t, [float(w.median), float(w.p99), WBC_BUDGET_MS],
                      names=("median", "p99", "budget"), colors=[robot_colour(i), _P99, _BUDGET])
        self._add(f"plots/robot{i}/deadline_misses", t, float(m.deadline_misses))
        self._add(f"plots/robot{i}/consensus_cost", t, float(m.consensus_cost), colors=[robot_colour(i)])

    def _on_obstacles(self, m) -> None:
        o = np.c_[m.x, m.y, m.radius]
        if self._seen_obstacles is not None and self._seen_obstacles.shape == o.shape and \
                np.array_equal(self._seen_obstacles, o):
            return  # re-sent for late joiners: unchanged
        self._seen_obstacles = o
        rr, rec = self.rr, self.rec
        rec.set_time(TIMELINE, duration=float(m.sim_time))
        if not len(o):
            rec.log("world/obstacles/perceived", rr.Clear(recursive=False))
            return
        heights = self.scene.obstacles_true[:, 3] if len(self.scene.obstacles_true) == len(o) else np.full(len(o), 0.6)
        rec.log("world/obstacles/perceived", rr.Cylinders3D(
            lengths=heights, radii=o[:, 2], centers=np.c_[o[:, 0], o[:, 1], heights / 2], colors=[_OBSTACLE_SEEN],
            fill_mode="MajorWireframe"))

    def close(self) -> None:
        """Flush the series, send the blueprint for the robots seen, and finish the sink."""
        if not self._static_done:
            self.log_static()
        self.flush()
        if self.scene.ids:
            self.send_blueprint(self.scene.ids)
        self.rec.flush()
        try:
            self.rec.disconnect()  # a file sink writes its footer
        except Exception:  # pragma: no cover - older SDKs
            pass


# --------------------------------------------------------------------------- live
class LiveDashboard:
    """The dashboard on a worker thread, fed from a transport without blocking it.

    ``offer`` runs on the transport's threads (and, for the sim-host's own samples, on the
    1 kHz loop): a dict lookup and, for odom/LowState, a 12-byte peek at the tick; what the
    view shows is appended to a bounded deque (no lock, no wake-up; full: the sample is
    dropped and counted). The worker wakes every ``period_s``, decodes and logs what has
    queued, yielding the GIL after each sample; it logs no 3D frames for the samples beyond
    ``behind`` in one wake (it is behind: frames are dropped, the time series kept), and
    sends the buffered rows every ``flush_s``.
    """

    def __init__(self, dash: Dashboard, maxsize: int = 8192, behind: int = 512, period_s: float = 0.02,
                 flush_s: float = FLUSH_PERIOD_S):
        self.dash = dash
        self._q: deque = deque()
        self.maxsize, self.behind, self.period_s, self.flush_s = maxsize, behind, period_s, flush_s
        self.dropped = 0
        self._handles: list = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="dashboard", daemon=True)
        self._thread.start()
        self._closed = False

    def attach(self, tx, keys: Keys) -> "LiveDashboard":
        """Subscribe to the topics the dashboard shows (not LowCmd nor the clock)."""
        for expr in (f"{keys.root}/robot/*/odom", f"{keys.root}/robot/*/lowstate", keys.plan("*"),
                     keys.status("*"), keys.obstacles):
            self._handles.append(tx.subscribe(expr, self.offer))
        return self

    def offer(self, key: str, payload: bytes) -> None:
        if not self.dash.wanted(key, payload):
            return
        if len(self._q) >= self.maxsize:
            self.dropped += 1
            return
        self._q.append((key, bytes(payload)))

    def _drain(self) -> None:
        d, q = self.dash, self._q
        n = 0
        while q:
            key, payload = q.popleft()
            n += 1
            frames = n <= self.behind
            if not frames:
                d.frames_skipped += 1
            try:
                d.feed(key, payload, frames=frames)
            except Exception:  # the view must never take the sim-host down
                log.exception("dashboard: sample on %s failed", key)
            time.sleep(0)  # hand the GIL back to the loop between samples

    def _run(self) -> None:
        next_flush = time.monotonic() + self.flush_s
        while not self._stop.wait(self.period_s):
            self._drain()
            now = time.monotonic()
            if now >= next_flush:
                next_flush = now + self.flush_s
                try:
                    self.dash.flush(yield_gil=True)
                except Exception:
                    log.exception("dashboard: flush failed")
        self._drain()

    def close(self) -> None:
        """Unsubscribe, drain what is queued, finish the recording."""
        if self._closed:
            return
        self._closed = True
        for h in self._handles:
            try:
                h.close()
            except Exception:
                pass
        self._stop.set()
        self._thread.join(timeout=30)
        self.dash.close()
        if self.dropped or self.dash.frames_skipped:
            log.info("dashboard: %d samples dropped (queue full), %d without their 3D frame (behind)",
                     self.dropped, self.dash.frames_skipped)


def start_live(spec: str, scenario: ScenarioConfig, robot: RobotConfig, tx, keys: Keys,
               rate_3d_hz: float = DEFAULT_RATE_3D_HZ, sim=None, plan_path: str | Path | None = None) -> LiveDashboard:
    """The sim-host's live dashboard on sink ``spec`` (``spawn`` | ``connect[:URL]`` | ``save:PATH``).
    ``plan_path``: the run's plan file (default: ``plan.json`` in ``$QUADFLOCK_RUN_DIR``, which the
    launcher sets).

    With ``sim`` (a recording SimHost) it taps the samples as the recorder records them
    (``SimHost.sample_observer``: a plain call on the loop's thread); otherwise it subscribes on
    ``tx`` (a local Zenoh subscriber costs each of the loop's puts a GIL hand-off)."""
    rec = open_recording(spec, scenario.name)
    if plan_path is None and os.environ.get("QUADFLOCK_RUN_DIR"):
        plan_path = Path(os.environ["QUADFLOCK_RUN_DIR"]) / PLAN_FILE
    dash = Dashboard(Scene.from_scenario(scenario, robot), rec, rate_3d_hz=rate_3d_hz, plan_path=plan_path)
    dash.log_static()
    live = LiveDashboard(dash)
    if sim is not None and getattr(sim, "recorder", None) is not None:
        sim.sample_observer = live.offer
        return live
    return live.attach(tx, keys)


# --------------------------------------------------------------------------- reading back
def read_rrd(path) -> dict[str, dict]:
    """What an ``.rrd`` holds, per entity path (without the leading ``/``): ``components`` (set of
    ``Archetype:field``), ``rows`` (temporal rows), ``static`` (has static data), ``timelines``,
    ``t`` (sorted sim times, s, of its temporal rows) and ``names`` (SeriesLines names, if any)."""
    from rerun.chunk import RrdReader

    out: dict[str, dict] = {}
    for ch in RrdReader(str(path)).stream():
        rb = ch.to_record_batch()
        e = out.setdefault(ch.entity_path.lstrip("/"), {"components": set(), "rows": 0, "static": False,
                                                        "timelines": set(), "t": [], "names": None})
        e["components"].update(n for n in rb.schema.names if ":" in n)
        if ch.is_static:
            e["static"] = True
            if "SeriesLines:names" in rb.schema.names:
                e["names"] = [v for row in rb.column("SeriesLines:names").to_pylist() for v in (row or [])]
        else:
            e["rows"] += ch.num_rows
            e["timelines"].update(ch.timeline_names)
            if TIMELINE in rb.schema.names:
                e["t"].extend(v / 1e9 for v in rb.column(TIMELINE).cast("int64").to_pylist() if v is not None)
    for e in out.values():
        e["t"] = sorted(e["t"])
    return out


def rrd_scalars(path, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """(sim times (n,), values (n, k)) of a time-series entity in an ``.rrd``, sorted by time."""
    from rerun.chunk import RrdReader

    ts, vs = [], []
    for ch in RrdReader(str(path)).stream():
        if ch.entity_path.lstrip("/") != entity or ch.is_static:
            continue
        rb = ch.to_record_batch()
        if "Scalars:scalars" not in rb.schema.names:
            continue
        ts += [v / 1e9 for v in rb.column(TIMELINE).cast("int64").to_pylist()]
        vs += rb.column("Scalars:scalars").to_pylist()
    order = np.argsort(ts, kind="stable")
    width = max((len(v) for v in vs), default=0)
    vals = np.full((len(vs), width), np.nan)
    for k, v in enumerate(vs):
        vals[k, :len(v)] = v
    return np.asarray(ts)[order], vals[order]
