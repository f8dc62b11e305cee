"""The MuJoCo world of a scenario: N A1 robots, terrain, cylindrical obstacles.

One ``mujoco.MjModel`` built with ``MjSpec`` from the same example-robot-data URDF that
Pinocchio loads (``quadflock.common.a1``, DESIGN.md "Layout"). Each scenario agent gets a
copy of the robot prefixed ``r<id>/`` (``r1/base``, ``r1/FL_calf_joint``, ...), with:

- a free joint ``r<id>/root`` on the URDF root link ``base``; static links (trunk, imu_link,
  feet, thigh shoulders) are fused into their parents, so the trunk *is* body ``r<id>/base``
  and the foot spheres are geoms ``r<id>/FL_foot``... of the calf bodies;
- 12 motor actuators ``r<id>/FL_hip``... (gear 1, ctrlrange = the URDF's effort limits);
- collision primitives only (visual meshes dropped; the 1 mm imu_link placeholder box too);
- foot spheres with ``robot.model.foot_friction`` (priority 1, so the foot's friction is
  the contact's whatever the ground's), condim 3, a stiff-ish solref;
- sensors on site ``r<id>/imu`` (the URDF's imu_link, at the trunk origin): gyro,
  accelerometer, framequat; a touch sensor per foot (site sphere 1.5 foot radii).

Joint order: MuJoCo's body order from this URDF is FR, FL, RR, RL; everything leaving this
module is in the wire order ``a1.LEGS`` = FL, FR, RL, RR, mapped by joint name.

The functions at the bottom run at 1 kHz in the shim: they index with precomputed arrays
and allocate little.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import mujoco
import numpy as np

from quadflock.common import a1
from quadflock.common.robot_model import RobotModel, robot_model
from quadflock.common.config import RobotConfig, ScenarioConfig, obstacle_list
from quadflock.common.terrain import (BLOCKS_MARGIN_M, HFIELD_BASE_M, HFIELD_CELL_M, HFIELD_FEATURE_M,  # noqa: F401
                                      START_BLEND_M, START_CLEAR_RADIUS_M, HeightMap, _terrain_square, block_heights,
                                      heightfield_samples, smooth_noise, walk_area)

TIMESTEP_S = 0.001  # the 1 kHz tick
FOOT_CONDIM = 3
FOOT_SOLREF = (0.005, 1.0)  # time constant 5 ms (>= 2 timesteps), critically damped
FOOT_TORSIONAL_ROLLING = (0.005, 0.0001)  # MuJoCo defaults; inactive at condim 3
TOUCH_SITE_SCALE = 1.5  # touch-sensor sphere radius / foot radius
CONTACT_THRESHOLD_N = 1.0  # a foot is "in contact" above this normal force
OBSTACLE_RGBA = (0.8, 0.3, 0.2, 1.0)

PART_NONE, PART_FOOT, PART_TRUNK, PART_LEG = 0, 1, 2, 3  # World.geom_part codes

_YAW_AXIS = np.array([0.0, 0.0, 1.0])


def robot_prefix(agent_id: int) -> str:
    """Name prefix of agent ``agent_id``'s robot copy: ``r<id>/``."""
    return f"r{agent_id}/"


def yaw_quat(yaw: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of a rotation by ``yaw`` about world z."""
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def _add_terrain(spec: mujoco.MjSpec, scenario: ScenarioConfig) -> tuple[list[str], HeightMap]:
    """Add the ground of ``scenario.terrain.type``; return its geom names and height map."""
    t = scenario.terrain
    wb = spec.worldbody
    kind = t.type if t.max_height_m > 0 else "flat"
    if kind == "heightfield":
        hm, z = heightfield_samples(scenario)
        nrow, ncol = z.shape
        x0, y0, x1, y1 = _terrain_square(t)
        spec.add_hfield(
            name="terrain", nrow=nrow, ncol=ncol,
            size=[(x1 - x0) / 2, (y1 - y0) / 2, t.max_height_m, HFIELD_BASE_M],
            userdata=z.ravel().tolist(),
        )
        wb.add_geom(name="terrain/hfield", type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="terrain",
                    pos=[(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
        wb.add_geom(name="terrain/floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 1], pos=[0, 0, -HFIELD_BASE_M])
        return ["terrain/hfield", "terrain/floor"], hm
    wb.add_geom(name="terrain/floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 1])
    if kind == "flat":
        return ["terrain/floor"], HeightMap()
    hm = block_heights(scenario)
    names = ["terrain/floor"]
    for r, c in zip(*np.nonzero(hm.heights > 0)):
        h = float(hm.heights[r, c])
        name = f"terrain/block_{r}_{c}"
        wb.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=[hm.dx / 2, hm.dy / 2, h / 2],
                    pos=[hm.x0 + (c + 0.5) * hm.dx, hm.y0 + (r + 0.5) * hm.dy, h / 2])
        names.append(name)
    return names, hm


# --------------------------------------------------------------------------- robot
def _add_sensor(spec: mujoco.MjSpec, name: str, kind: mujoco.mjtSensor, site: str) -> None:
    spec.add_sensor(name=name, type=kind, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=site)


def robot_spec(robot: RobotConfig) -> mujoco.MjSpec:
    """The robot (``robot.model``; the A1) as an MjSpec from the URDF: free joint, motors, sensors,
    fused static links."""
    rm = robot_model(robot)
    spec = mujoco.MjSpec.from_string(rm.urdf_text(visuals=False))
    for body in spec.bodies:  # URDF collision geoms are unnamed: name them after their link
        for k, g in enumerate(body.geoms):
            g.name = body.name if k == 0 else f"{body.name}_{k}"
    spec.delete(spec.geom("imu_link"))  # a 1 mm placeholder box inside the trunk box
    spec.body(rm.root_link).add_freejoint(name="root")

    spec.body("imu_link").add_site(name="imu")
    _add_sensor(spec, "imu_gyro", mujoco.mjtSensor.mjSENS_GYRO, "imu")
    _add_sensor(spec, "imu_acc", mujoco.mjtSensor.mjSENS_ACCELEROMETER, "imu")
    _add_sensor(spec, "imu_quat", mujoco.mjtSensor.mjSENS_FRAMEQUAT, "imu")

    radius = robot.model.foot_radius_m
    for foot in rm.foot_frames:
        g = spec.geom(foot)
        if g.type != mujoco.mjtGeom.mjGEOM_SPHERE or abs(g.size[0] - radius) > 1e-9:
            raise a1.ModelError(f"robot model: URDF foot {foot} is not a sphere of model.foot_radius_m={radius}")
        g.condim = FOOT_CONDIM
        g.friction = [robot.model.foot_friction, *FOOT_TORSIONAL_ROLLING]
        g.priority = 1
        g.solref = list(FOOT_SOLREF)
        spec.body(foot).add_site(name=f"{foot}_touch", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                                 size=[TOUCH_SITE_SCALE * radius, 0, 0], rgba=[0, 0, 0, 0])
        _add_sensor(spec, f"{foot}_touch", mujoco.mjtSensor.mjSENS_TOUCH, f"{foot}_touch")

    tau_max = rm.joint_limits().tau_max
    for name, lim in zip(rm.joint_names, tau_max):
        act = spec.add_actuator(name=name.removesuffix("_joint"), target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_motor()
        act.ctrlrange = [-lim, lim]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    spec.fuse_static()
    return spec


@dataclass(frozen=True)
class RobotIndex:
    """Addresses of one robot in the world model; every per-joint array is in WIRE order.

    ``qpos_adr``: 19 = free joint (pos 3, quat wxyz 4) + 12 joints; ``qvel_adr``: 18 = free
    joint (linear velocity, world frame; angular velocity, body frame) + 12 joints.
    ``mj_to_wire``: ``x_wire = x_mj[mj_to_wire]`` for a 12-vector over this robot's joints in
    MuJoCo's order (``mj_joint_names``); ``wire_to_mj`` is its inverse.
    """

    agent_id: int
    prefix: str
    qpos_adr: np.ndarray
    qvel_adr: np.ndarray
    actuator_ids: np.ndarray
    joint_ids: np.ndarray
    mj_joint_names: tuple[str, ...]
    mj_to_wire: np.ndarray
    wire_to_mj: np.ndarray
    trunk_body: int
    foot_geoms: np.ndarray
    foot_radius: np.ndarray
    geoms: frozenset[int]
    tau_max: np.ndarray
    gyro_adr: np.ndarray
    acc_adr: np.ndarray
    quat_sensor_adr: np.ndarray
    touch_adr: np.ndarray
    imu_touch_adr: np.ndarray  # acc (3) then touch (4): one gather in read_state


def _sensor_slice(model: mujoco.MjModel, name: str) -> np.ndarray:
    s = model.sensor(name)
    return np.arange(int(s.adr[0]), int(s.adr[0]) + int(s.dim[0]))


def robot_index(model: mujoco.MjModel, agent_id: int, rm: RobotModel = a1.A1) -> RobotIndex:
    """Look up agent ``agent_id``'s robot (of model ``rm``) in ``model`` by name (never by position)."""
    p = robot_prefix(agent_id)
    jids = np.array([model.joint(p + n).id for n in rm.joint_names])
    mj_order = np.sort(jids)
    mj_to_wire = np.searchsorted(mj_order, jids)
    free = model.joint(p + "root")
    aids = np.array([model.actuator(p + n.removesuffix("_joint")).id for n in rm.joint_names])
    if not np.array_equal(model.actuator_trnid[aids, 0], jids):
        raise a1.ModelError(f"world: robot {p} actuators do not drive the joints of their names")
    trunk = model.body(p + rm.root_link).id
    feet = np.array([model.geom(p + f).id for f in rm.foot_frames])
    geoms = np.flatnonzero(model.body_rootid[model.geom_bodyid] == trunk)
    acc = _sensor_slice(model, p + "imu_acc")
    touch = np.concatenate([_sensor_slice(model, f"{p}{f}_touch") for f in rm.foot_frames])
    return RobotIndex(
        agent_id=agent_id,
        prefix=p,
        qpos_adr=np.concatenate([free.qposadr[0] + np.arange(7), model.jnt_qposadr[jids]]),
        qvel_adr=np.concatenate([free.dofadr[0] + np.arange(6), model.jnt_dofadr[jids]]),
        actuator_ids=aids,
        joint_ids=jids,
        mj_joint_names=tuple(model.joint(j).name.removeprefix(p) for j in mj_order),
        mj_to_wire=mj_to_wire,
        wire_to_mj=np.argsort(mj_to_wire),
        trunk_body=trunk,
        foot_geoms=feet,
        foot_radius=model.geom_size[feet, 0].copy(),
        geoms=frozenset(int(g) for g in geoms),
        tau_max=model.actuator_ctrlrange[aids, 1].copy(),
        gyro_adr=_sensor_slice(model, p + "imu_gyro"),
        acc_adr=acc,
        quat_sensor_adr=_sensor_slice(model, p + "imu_quat"),
        touch_adr=touch,
        imu_touch_adr=np.concatenate([acc, touch]),
    )


# --------------------------------------------------------------------------- world
@dataclass
class World:
    """A compiled scenario world and the indices the shim, recorder and metrics need.

    ``geom_agent[g]``: owning agent id (0: none); ``geom_part[g]``: PART_* code;
    ``geom_obstacle[g]``: index into ``obstacles`` (-1: none); ``geom_terrain[g]``: ground;
    ``geom_class[g]``: the four as a tuple of Python scalars.
    Keyframes ``lying`` (``stand.q_lying``, the start pose) and ``stand`` (``stand.q_leg``)
    put every robot at its start with its feet on the ground.
    """

    model: mujoco.MjModel
    spec: mujoco.MjSpec
    scenario: ScenarioConfig
    robot: RobotConfig
    robots: dict[int, RobotIndex]
    obstacles: list  # list[ObstacleCfg], index = obstacle index
    obstacle_geoms: np.ndarray
    terrain_geoms: np.ndarray
    heightmap: HeightMap
    geom_agent: np.ndarray
    geom_part: np.ndarray
    geom_obstacle: np.ndarray
    geom_terrain: np.ndarray
    geom_class: list[tuple[int, int, int, bool]] = field(init=False, repr=False)
    # classify_contacts' answer per geom pair g1 * ngeom + g2 (None: not a collision), filled as pairs touch
    contact_class: dict[int, tuple[str, int, int] | None] = field(init=False, repr=False, compare=False,
                                                                   default_factory=dict)

    def __post_init__(self) -> None:
        # per geom (agent, part, obstacle, terrain) as Python scalars, for classify_contacts
        self.geom_class = list(zip(self.geom_agent.tolist(), self.geom_part.tolist(),
                                   self.geom_obstacle.tolist(), self.geom_terrain.tolist()))

    def terrain_height(self, x: float, y: float) -> float:
        """Known ground height at (x, y), obstacles excluded (for footholds)."""
        return self.heightmap(x, y)

    def reset(self, data: mujoco.MjData, key: Literal["lying", "stand"] = "lying") -> None:
        """Reset ``data`` to keyframe ``key`` and recompute derived quantities."""
        mujoco.mj_resetDataKeyframe(self.model, data, self.model.key(key).id)
        mujoco.mj_forward(self.model, data)


def build_world(scenario: ScenarioConfig, robot: RobotConfig) -> World:
    """Build the MuJoCo world of ``scenario``: terrain, obstacles, one A1 per agent at
    ``agent.start`` = [x, y, yaw], timestep TIMESTEP_S, gravity -9.81 z."""
    spec = mujoco.MjSpec()
    spec.modelname = scenario.name
    spec.option.timestep = TIMESTEP_S
    spec.option.gravity = [0.0, 0.0, -9.81]
    spec.copy_during_attach = True  # attach one robot spec many times

    terrain_names, hm = _add_terrain(spec, scenario)
    obstacles = obstacle_list(scenario)
    for k, ob in enumerate(obstacles):
        spec.worldbody.add_geom(name=f"obstacle/{k}", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                                size=[ob.radius, ob.height / 2, 0], pos=[ob.x, ob.y, ob.height / 2],
                                rgba=list(OBSTACLE_RGBA))

    rspec = robot_spec(robot)
    for agent in scenario.agents:
        x, y, yaw = agent.start
        # qpos0 (legs straight) clears the ground from 0.5 m up; the keyframes are the real starts
        frame = spec.worldbody.add_frame(pos=[x, y, hm(x, y) + 0.5], quat=yaw_quat(yaw).tolist())
        spec.attach(rspec, prefix=robot_prefix(agent.id), frame=frame)
    for key in ("lying", "stand"):
        spec.add_key(name=key)

    model = spec.compile()
    rm = robot_model(robot)
    robots = {a.id: robot_index(model, a.id, rm) for a in scenario.agents}
    if model.nq != rm.nq * len(robots):
        raise a1.ModelError(f"world: nq={model.nq}, expected {rm.nq} per robot")

    geom_agent = np.zeros(model.ngeom, dtype=np.int32)
    geom_part = np.full(model.ngeom, PART_NONE, dtype=np.int8)
    for aid, idx in robots.items():
        g = np.fromiter(idx.geoms, dtype=np.int64)
        geom_agent[g] = aid
        geom_part[g] = np.where(model.geom_bodyid[g] == idx.trunk_body, PART_TRUNK, PART_LEG)
        geom_part[idx.foot_geoms] = PART_FOOT
    obstacle_geoms = np.array([model.geom(f"obstacle/{k}").id for k in range(len(obstacles))], dtype=np.int64)
    geom_obstacle = np.full(model.ngeom, -1, dtype=np.int32)
    geom_obstacle[obstacle_geoms] = np.arange(len(obstacles))
    terrain_geoms = np.array([model.geom(n).id for n in terrain_names], dtype=np.int64)
    geom_terrain = np.zeros(model.ngeom, dtype=bool)
    geom_terrain[terrain_geoms] = True
    if hm.kind == "hfield":  # MuJoCo's own samples are the truth
        h = model.hfield_data.reshape(model.hfield_nrow[0], model.hfield_ncol[0]) * model.hfield_size[0, 2]
        hm = HeightMap("hfield", hm.x0, hm.y0, hm.dx, hm.dy, h, hm.outside)

    world = World(model, spec, scenario, robot, robots, obstacles, obstacle_geoms, terrain_geoms, hm,
                  geom_agent, geom_part, geom_obstacle, geom_terrain)
    _fill_keyframes(world)
    return world


def _fill_keyframes(world: World) -> None:
    model = world.model
    data = mujoco.MjData(model)
    for key, q_leg in (("lying", world.robot.stand.q_lying), ("stand", world.robot.stand.q_leg)):
        for agent in world.scenario.agents:
            x, y, yaw = agent.start
            set_pose(model, data, world.robots[agent.id], x, y, yaw, np.tile(q_leg, len(robot_model(world.robot).legs)),
                     ground_z=world.terrain_height(x, y))
        model.key_qpos[model.key(key).id] = data.qpos


# --------------------------------------------------------------------------- 1 kHz I/O
@dataclass(slots=True)
class RobotState:
    """One robot's state, wire order (DESIGN.md ``robot/<i>/lowstate`` and ``odom``).

    Read after ``mj_step``: ``q, dq, quat, gyro, pos, vel, omega`` are the current state
    (qpos/qvel, what the next step integrates from); ``tau`` (actuator force), ``acc``
    (accelerometer), ``contact`` and ``foot_force`` (touch sensors) come from the last step's
    dynamics pass, one tick earlier, as a real sensor's latency. ``gyro`` equals ``omega``
    (noise-free sim); ``acc`` is the proper acceleration in the body frame (+9.81 z at rest).
    """

    time: float
    q: np.ndarray  # (12,) joint positions
    dq: np.ndarray  # (12,)
    tau: np.ndarray  # (12,) applied joint torques
    quat: np.ndarray  # (4,) base orientation, wxyz, world from body
    gyro: np.ndarray  # (3,) body frame
    acc: np.ndarray  # (3,) body frame, incl. gravity
    contact: np.ndarray  # (4,) bool, foot normal force > CONTACT_THRESHOLD_N
    foot_force: np.ndarray  # (4,) foot normal forces, N
    pos: np.ndarray  # (3,) base position, world
    vel: np.ndarray  # (3,) base linear velocity, world
    omega: np.ndarray  # (3,) base angular velocity, body frame
    qpos_buf: np.ndarray = field(repr=False, compare=False)  # (19,) pos, quat, q
    qvel_buf: np.ndarray = field(repr=False, compare=False)  # (18,) vel, omega, dq
    sensor_buf: np.ndarray = field(repr=False, compare=False)  # (7,) acc, foot_force


def new_state() -> RobotState:
    """A zeroed RobotState to pass to ``read_state(..., out=)``.

    Its arrays are views into three buffers laid out as the robot's qpos (pos, quat, q), qvel
    (vel, omega, dq) and sensor (acc, foot_force) slices, so ``read_state`` fills each with
    one gather; treat them as read-only (copy before changing one).
    """
    qb, vb, sb = np.zeros(a1.NQ), np.zeros(a1.NV), np.zeros(7)
    return RobotState(
        time=0.0, q=qb[7:], dq=vb[6:], tau=np.zeros(12), quat=qb[3:7], gyro=np.zeros(3), acc=sb[:3],
        contact=np.zeros(4, dtype=bool), foot_force=sb[3:], pos=qb[:3], vel=vb[:3], omega=vb[3:6],
        qpos_buf=qb, qvel_buf=vb, sensor_buf=sb,
    )


def read_state(model: mujoco.MjModel, data: mujoco.MjData, idx: RobotIndex, out: RobotState | None = None) -> RobotState:
    """Robot ``idx``'s state from ``data`` (see RobotState for timing); fills ``out`` if given
    (``out`` must come from ``new_state``)."""
    s = new_state() if out is None else out
    s.time = float(data.time)
    data.qpos.take(idx.qpos_adr, out=s.qpos_buf)
    data.qvel.take(idx.qvel_adr, out=s.qvel_buf)
    data.sensordata.take(idx.imu_touch_adr, out=s.sensor_buf)
    data.actuator_force.take(idx.actuator_ids, out=s.tau)
    s.gyro[:] = s.omega
    np.greater(s.foot_force, CONTACT_THRESHOLD_N, out=s.contact)
    return s


def write_torques(data: mujoco.MjData, idx: RobotIndex, tau_wire: np.ndarray) -> None:
    """Set robot ``idx``'s motor commands to ``tau_wire`` (12, wire order), clipped to the
    URDF's effort limits. Raises ValueError on a wrong shape or a non-finite value."""
    tau = np.asarray(tau_wire, dtype=float)
    if tau.shape != (12,) or not np.isfinite(tau).all():
        raise ValueError(f"write_torques: robot {idx.prefix} needs 12 finite torques, got shape {tau.shape}")
    data.ctrl[idx.actuator_ids] = np.clip(tau, -idx.tau_max, idx.tau_max)


class RobotsIO:
    """``read_state`` and ``write_torques`` for the robots ``robots`` of ``data`` at once (the sim
    loop's 1 kHz I/O): one gather per MjData array into one buffer for all of them, whose rows
    the RobotStates view (each laid out as ``new_state``'s, gyro beside its qvel row), and one
    clip and one scatter of every robot's torques. The MjData arrays are viewed once: ``data``
    must stay the same MjData object (its buffers are never reallocated).
    """

    def __init__(self, data: mujoco.MjData, robots: list[RobotIndex]):
        n = len(robots)
        self._data = data
        self._qpos, self._qvel, self._sensordata = data.qpos, data.qvel, data.sensordata
        self._actuator_force, self._ctrl = data.actuator_force, data.ctrl
        self.robots = list(robots)
        self._qpos_idx = np.array([r.qpos_adr for r in robots], dtype=np.intp).reshape(n, a1.NQ)
        # qvel (vel, omega, dq) then omega again: the gyro
        self._qvel_idx = np.array([np.concatenate([r.qvel_adr, r.qvel_adr[3:6]]) for r in robots],
                                  dtype=np.intp).reshape(n, a1.NV + 3)
        self._sensor_idx = np.array([r.imu_touch_adr for r in robots], dtype=np.intp).reshape(n, 7)
        self._act_idx = np.array([r.actuator_ids for r in robots], dtype=np.intp).reshape(n, 12)
        self._qpos_all = np.zeros(self._qpos_idx.shape)
        self._qvel_all = np.zeros(self._qvel_idx.shape)
        self._sensor_all = np.zeros(self._sensor_idx.shape)
        self._tau_all = np.zeros(self._act_idx.shape)
        self._contact_all = np.zeros((n, 4), dtype=bool)
        self._foot_force_all = self._sensor_all[:, 3:]
        self.states = [
            RobotState(time=0.0, q=qb[7:], dq=vb[6:a1.NV], tau=tb, quat=qb[3:7], gyro=vb[a1.NV:], acc=sb[:3],
                       contact=cb, foot_force=sb[3:], pos=qb[:3], vel=vb[:3], omega=vb[3:6],
                       qpos_buf=qb, qvel_buf=vb[:a1.NV], sensor_buf=sb)
            for qb, vb, sb, tb, cb in zip(self._qpos_all, self._qvel_all, self._sensor_all, self._tau_all,
                                          self._contact_all)]
        # write_torques': row k robot k's command (the caller fills it), the limits, the clipped copy
        self.tau_cmd = np.zeros((n, 12))
        self._tau_flat = self.tau_cmd.reshape(-1)
        self._tau_zeros = np.zeros(self._tau_flat.size)
        self._tau_max = np.array([r.tau_max for r in robots], dtype=float).reshape(n, 12)
        self._tau_min = -self._tau_max
        self._tau_clipped = np.zeros((n, 12))

    def read(self) -> list[RobotState]:
        """Every robot's state (``read_state``'s, in the order of ``robots``): the same RobotState objects
        every call, refilled."""
        self._qpos.take(self._qpos_idx, out=self._qpos_all)
        self._qvel.take(self._qvel_idx, out=self._qvel_all)
        self._sensordata.take(self._sensor_idx, out=self._sensor_all)
        self._actuator_force.take(self._act_idx, out=self._tau_all)
        np.greater(self._foot_force_all, CONTACT_THRESHOLD_N, out=self._contact_all)
        t = float(self._data.time)
        for s in self.states:
            s.time = t
        return self.states

    def write_torques(self) -> None:
        """``write_torques`` of every row of ``tau_cmd`` to its robot: raises its ValueError on a
        non-finite value (having written the robots before it, as robot-by-robot calls would)."""
        if not math.isfinite(self._tau_flat.dot(self._tau_zeros)):  # inf * 0 and nan * 0 are nan
            for idx, tau in zip(self.robots, self.tau_cmd):
                write_torques(self._data, idx, tau)
            return
        self.tau_cmd.clip(self._tau_min, self._tau_max, out=self._tau_clipped)
        self._ctrl.put(self._act_idx, self._tau_clipped)


def set_pose(model: mujoco.MjModel, data: mujoco.MjData, idx: RobotIndex, x: float, y: float, yaw: float,
             q_joints_wire, z: float | None = None, *, ground_z: float = 0.0) -> None:
    """Place robot ``idx`` at (x, y, z) facing ``yaw`` with joints ``q_joints_wire``, at rest.

    ``z=None``: the base height at which the lowest foot sphere touches ``ground_z``.
    Runs ``mj_forward`` afterwards (not for the 1 kHz loop).
    """
    qpos = data.qpos
    qpos[idx.qpos_adr[:3]] = (x, y, 0.0 if z is None else z)
    qpos[idx.qpos_adr[3:7]] = yaw_quat(yaw)
    qpos[idx.qpos_adr[7:]] = np.asarray(q_joints_wire, dtype=float)
    data.qvel[idx.qvel_adr] = 0.0
    if z is None:
        mujoco.mj_kinematics(model, data)
        lowest = (data.geom_xpos[idx.foot_geoms, 2] - idx.foot_radius).min()
        qpos[idx.qpos_adr[2]] = ground_z - lowest
    mujoco.mj_forward(model, data)


def apply_push(data: mujoco.MjData, idx: RobotIndex, force_world) -> None:
    """Apply ``force_world`` (N, world frame) at the trunk's COM until changed; zeros clear it
    (scenario ``disturbances``; the caller times ``duration_s``)."""
    data.xfrc_applied[idx.trunk_body, :3] = force_world
    data.xfrc_applied[idx.trunk_body, 3:] = 0.0


def classify_contacts(model: mujoco.MjModel, data: mujoco.MjData, world: World) -> list[tuple[str, int, int]]:
    """Physical contacts that count as collisions (summary ``collisions``), unique, sorted:

    ``("robot-robot", i, j)`` agent ids i < j; ``("robot-obstacle", i, k)`` obstacle index k;
    ``("trunk-ground", i, 0)`` the trunk on the terrain; ``("body-ground", i, 0)`` a hip,
    thigh or calf on the terrain. Feet on the terrain are normal and not reported.
    """
    n = data.ncon
    if n == 0:
        return []
    memo, ng = world.contact_class, len(world.geom_class)
    out: set[tuple[str, int, int]] = set()
    for g1, g2 in data.contact.geom[:n].tolist():
        key = g1 * ng + g2
        c = memo.get(key, _UNSEEN)
        if c is _UNSEEN:
            c = memo[key] = _contact_pair(world.geom_class, g1, g2)
        if c is not None:
            out.add(c)
    return sorted(out)


_UNSEEN = object()


def _contact_pair(cls: list[tuple[int, int, int, bool]], g1: int, g2: int) -> tuple[str, int, int] | None:
    """classify_contacts' entry for a contact of geoms ``g1`` and ``g2`` (None: not a collision)."""
    r1, part1, ob1, ground1 = cls[g1]
    r2, part2, ob2, ground2 = cls[g2]
    if not r1:  # put the robot side first
        if not r2:
            return None
        r1, part1, r2, part2, ob2, ground2 = r2, part2, r1, part1, ob1, ground1
    if r2:
        if r2 != r1:
            return ("robot-robot", min(r1, r2), max(r1, r2))
        return None
    if ob2 >= 0:
        return ("robot-obstacle", r1, ob2)
    if ground2 and part1 != PART_FOOT:
        return ("trunk-ground" if part1 == PART_TRUNK else "body-ground", r1, 0)
    return None
