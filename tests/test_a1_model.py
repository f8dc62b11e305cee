"""The A1 from one source: Pinocchio, MuJoCo and the SRB agree (DESIGN.md "Known risks":
two joint orders, free joint on ``base``, the joint-PD stand)."""
from __future__ import annotations

import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from quadflock.common import a1
from quadflock.common.config import RobotConfig, ScenarioConfig, load_scenario
from quadflock.simhost import world as W




@pytest.fixture(scope="module")
def pin_model() -> pin.Model:
    return a1.load_pinocchio()


def scenario(terrain: str = "flat", seed: int = 0, starts=((0.0, 0.5, 0.0), (0.0, -0.5, 0.0)), **extra) -> ScenarioConfig:
    return ScenarioConfig.model_validate({
        "name": f"test-{terrain}",
        "duration_s": 1.0,
        "terrain": {"type": terrain, "max_height_m": 0.08, "seed": seed, "size_m": [8.0, 8.0]},
        "obstacles": [{"x": 2.0, "y": 0.0, "radius": 0.15}],
        "random_obstacles": {"count": 3, "region": [2.5, -2.0, 3.5, 2.0], "radius": 0.1, "seed": 1},
        "agents": [{"id": k + 1, "start": list(s), "goal": [3.0, 0.5 - k]} for k, s in enumerate(starts)],
        **extra,
    })


@pytest.fixture(scope="module")
def flat_world(robot) -> W.World:
    return W.build_world(load_scenario("stand"), robot)


def urdf_links_and_joints() -> tuple[float, dict[str, float]]:
    root = ET.parse(a1.urdf_path()).getroot()
    mass = sum(float(m.get("value")) for m in root.iter("mass"))
    effort = {j.get("name"): float(j.find("limit").get("effort")) for j in root.iter("joint") if j.get("type") == "revolute"}
    return mass, effort


# --------------------------------------------------------------------------- one source
def test_urdf_found_and_meshes_resolved():
    path = a1.urdf_path()
    assert path.is_file() and path.name == "a1.urdf"
    text = a1.urdf_text()
    assert "package://" not in text and str(a1.package_share_dir()) in text
    assert "<visual" not in a1.urdf_text(visuals=False)


def test_missing_package_is_one_line_error():
    from quadflock.common.config import ModelCfg

    with pytest.raises(a1.ModelError, match="not installed") as e:
        a1.urdf_path(ModelCfg(urdf_package="no-such-robot-data"))
    assert "\n" not in str(e.value)


def test_pinocchio_wire_order_and_limits(pin_model):
    assert tuple(pin_model.names[2:]) == a1.JOINT_NAMES
    assert a1.JOINT_NAMES[:3] == ("FL_hip_joint", "FL_thigh_joint", "FL_calf_joint")
    _, effort = urdf_links_and_joints()
    np.testing.assert_array_equal(a1.torque_limits(), [effort[n] for n in a1.JOINT_NAMES])


def test_mass_agrees_everywhere(robot, pin_model, flat_world):
    urdf_mass, _ = urdf_links_and_joints()
    assert urdf_mass == pytest.approx(13.741)
    assert sum(i.mass for i in pin_model.inertias) == pytest.approx(urdf_mass, abs=1e-9)
    for idx in flat_world.robots.values():
        assert flat_world.model.body_subtreemass[idx.trunk_body] == pytest.approx(urdf_mass, abs=1e-9)
    srb = a1.srb_params(robot)
    assert srb.mass == pytest.approx(urdf_mass, abs=1e-9)
    assert robot.model.paper_mass_kg == 12.45  # the paper's value stays visible in the config
    assert np.allclose(srb.inertia_body, srb.inertia_body.T) and np.all(np.linalg.eigvalsh(srb.inertia_body) > 0)


def test_mujoco_joint_order_maps_by_name(flat_world):
    m = flat_world.model
    _, effort = urdf_links_and_joints()
    for aid, idx in flat_world.robots.items():
        assert idx.mj_joint_names[:3] == ("FR_hip_joint", "FR_thigh_joint", "FR_calf_joint")  # MuJoCo's own order
        assert tuple(np.array(idx.mj_joint_names)[idx.mj_to_wire]) == a1.JOINT_NAMES
        assert tuple(np.array(a1.JOINT_NAMES)[idx.wire_to_mj]) == idx.mj_joint_names
        names = [m.joint(j).name for j in idx.joint_ids]
        assert names == [f"r{aid}/{n}" for n in a1.JOINT_NAMES]
        assert [m.actuator(k).name for k in idx.actuator_ids] == [f"r{aid}/{n.removesuffix('_joint')}" for n in a1.JOINT_NAMES]
        np.testing.assert_array_equal(m.actuator_ctrlrange[idx.actuator_ids, 1], [effort[n] for n in a1.JOINT_NAMES])
        assert m.actuator_ctrllimited[idx.actuator_ids].all()
        assert [m.geom(g).name for g in idx.foot_geoms] == [f"r{aid}/{f}" for f in a1.FOOT_FRAMES]


def test_forward_kinematics_agree(pin_model, flat_world):
    """Same random joints and base pose: the feet are where both models say, to 1e-6 m."""
    m = flat_world.model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(7)
    lim = a1.joint_limits()
    pdata = pin_model.createData()
    for _ in range(5):
        for idx in flat_world.robots.values():
            q_wire = rng.uniform(lim.q_min, lim.q_max)
            pos = rng.uniform(-1.0, 1.0, 3)
            quat_wxyz = rng.normal(size=4)
            quat_wxyz /= np.linalg.norm(quat_wxyz)
            d.qpos[idx.qpos_adr] = np.concatenate([pos, quat_wxyz, q_wire])
            mujoco.mj_kinematics(m, d)
            q_pin = np.concatenate([pos, quat_wxyz[[1, 2, 3, 0]], q_wire])  # Pinocchio: xyzw
            np.testing.assert_allclose(d.geom_xpos[idx.foot_geoms], a1.foot_positions(pin_model, q_pin, pdata), atol=1e-6)
            pin.framesForwardKinematics(pin_model, pdata, q_pin)
            np.testing.assert_allclose(d.xpos[idx.trunk_body], pdata.oMf[pin_model.getFrameId("trunk")].translation, atol=1e-9)


def test_stand_and_lying_poses_touch_ground(robot, pin_model, flat_world):
    for q in (a1.stand_q(robot), a1.lying_q(robot)):
        feet = a1.foot_positions(pin_model, q)
        np.testing.assert_allclose(feet[:, 2], robot.model.foot_radius_m, atol=1e-9)
    assert a1.stand_q(robot, height=0.3)[2] == 0.3
    m, d = flat_world.model, mujoco.MjData(flat_world.model)
    flat_world.reset(d, "lying")
    for agent in flat_world.scenario.agents:
        idx = flat_world.robots[agent.id]
        np.testing.assert_allclose(d.qpos[idx.qpos_adr[:2]], agent.start[:2])
        assert d.qpos[idx.qpos_adr[2]] == pytest.approx(a1.lying_q(robot)[2], abs=1e-9)
        np.testing.assert_allclose(d.geom_xpos[idx.foot_geoms, 2], robot.model.foot_radius_m, atol=1e-9)


# --------------------------------------------------------------------------- world
@pytest.mark.parametrize("terrain", ["flat", "blocks", "heightfield"])
def test_world_builds_with_terrain_and_obstacles(robot, terrain):
    w = W.build_world(scenario(terrain), robot)
    m, d = w.model, mujoco.MjData(w.model)
    assert m.opt.timestep == W.TIMESTEP_S and m.nu == 24 and len(w.robots) == 2
    assert len(w.obstacles) == 4 and len(w.obstacle_geoms) == 4
    for k, g in enumerate(w.obstacle_geoms):
        assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER
        assert m.geom_size[g, 0] == pytest.approx(w.obstacles[k].radius)
    assert (terrain == "flat") == (len(w.terrain_geoms) == 1)
    w.reset(d)
    for agent in w.scenario.agents:  # a flat patch at each start
        x, y, _ = agent.start
        for dx, dy in ((0.3, 0.2), (-0.3, -0.2), (0.3, -0.2), (-0.3, 0.2)):
            assert w.terrain_height(x + dx, y + dy) == 0.0
    # the known height map is MuJoCo's surface: ray casts from above
    rng = np.random.default_rng(3)
    gid = np.zeros(1, np.int32)
    hits = 0
    for x, y in rng.uniform(-3.5, 3.5, (200, 2)):
        dist = mujoco.mj_ray(m, d, np.array([x, y, 2.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, gid)
        if gid[0] in w.terrain_geoms:
            hits += 1
            assert 2.0 - dist == pytest.approx(w.terrain_height(x, y), abs=1e-6), (x, y)
    assert hits > 150
    if terrain != "flat":
        assert max(w.terrain_height(x, y) for x, y in rng.uniform(-3.5, 3.5, (200, 2))) > 0.02


@pytest.mark.parametrize("terrain", ["blocks", "heightfield"])
def test_terrain_is_seeded(robot, terrain):
    pts = np.random.default_rng(0).uniform(-3.5, 3.5, (300, 2))
    def heights(seed):
        w = W.build_world(scenario(terrain, seed=seed), robot)
        return np.array([w.terrain_height(x, y) for x, y in pts])
    a, b, c = heights(4), heights(4), heights(5)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_read_state_and_write_torques(robot, flat_world):
    m, d = flat_world.model, mujoco.MjData(flat_world.model)
    flat_world.reset(d, "stand")
    idx = flat_world.robots[2]
    s = W.read_state(m, d, idx)
    np.testing.assert_array_equal(s.q, np.tile(robot.stand.q_leg, 4))
    np.testing.assert_allclose(s.quat, [1, 0, 0, 0])
    assert s.pos[1] == pytest.approx(-0.5)
    tau = np.linspace(-50.0, 50.0, 12)
    W.write_torques(d, idx, tau)
    np.testing.assert_array_equal(d.ctrl[idx.actuator_ids], np.clip(tau, -33.5, 33.5))
    assert not d.ctrl[flat_world.robots[1].actuator_ids].any()
    with pytest.raises(ValueError, match="12 finite"):
        W.write_torques(d, idx, np.full(12, np.nan))
    q_stand = np.tile(robot.stand.q_leg, 4)
    for _ in range(500):
        s = W.read_state(m, d, idx, out=s)
        W.write_torques(d, idx, robot.stand.kp * (q_stand - s.q) - robot.stand.kd * s.dq)
        mujoco.mj_step(m, d)
    s = W.read_state(m, d, idx, out=s)
    assert s.contact.all()
    assert s.foot_force.sum() == pytest.approx(13.741 * 9.81, rel=0.05)  # the feet carry the weight
    assert s.acc[2] == pytest.approx(9.81, abs=0.3)  # proper acceleration at rest: +g


def test_push_moves_the_trunk(flat_world):
    m, d = flat_world.model, mujoco.MjData(flat_world.model)
    flat_world.reset(d, "stand")
    idx = flat_world.robots[1]
    W.apply_push(d, idx, [0.0, 200.0, 0.0])
    for _ in range(20):
        mujoco.mj_step(m, d)
    assert W.read_state(m, d, idx).vel[1] > 0.1
    assert abs(W.read_state(m, d, flat_world.robots[2]).vel[1]) < 1e-3


def pd_stand(world: W.World, robot: RobotConfig, seconds: float, ramp_s: float = 0.0) -> np.ndarray:
    """Joint PD to ``stand.q_leg`` (kp, kd from the config) from ``stand.q_lying``, through
    write_torques each 1 ms step; the target steps (ramp_s = 0) or ramps linearly."""
    m, d = world.model, mujoco.MjData(world.model)
    world.reset(d, "lying")
    q_lying, q_stand = np.tile(robot.stand.q_lying, 4), np.tile(robot.stand.q_leg, 4)
    kp, kd = robot.stand.kp, robot.stand.kd
    states = {i: W.new_state() for i in world.robots}
    n = round(seconds / m.opt.timestep)
    z = np.zeros((n, len(world.robots)))
    for k in range(n):
        q_des = q_stand if ramp_s == 0 else q_lying + (q_stand - q_lying) * min(1.0, d.time / ramp_s)
        for c, (i, idx) in enumerate(world.robots.items()):
            s = W.read_state(m, d, idx, states[i])
            W.write_torques(d, idx, kp * (q_des - s.q) - kd * s.dq)
            z[k, c] = s.pos[2]
        mujoco.mj_step(m, d)
    return z


@pytest.mark.parametrize("ramp_s", [0.0, 1.0])
def test_joint_pd_stand_holds_both_robots(robot, flat_world, ramp_s):
    """kp 60, kd 2 from lying: the trunk settles and holds for 3 s. Its equilibrium is
    0.2495 m, not 0.25: with kp = 60 the stance joints sag under the weight
    (kp * dq = J^T f, calf errors 0.07-0.12 rad), so the band's floor is 0.245 m."""
    settle_s = 1.5
    z = pd_stand(flat_world, robot, settle_s + 3.0, ramp_s)
    hold = z[round(settle_s / W.TIMESTEP_S):]
    assert hold.min() > 0.245 and hold.max() < 0.32, (hold.min(), hold.max())
    assert np.ptp(hold[-1000:], axis=0).max() < 2e-3  # still, for the last second


# --------------------------------------------------------------------------- contacts
def test_contacts_robots_apart_report_nothing(robot, flat_world):
    m, d = flat_world.model, mujoco.MjData(flat_world.model)
    flat_world.reset(d, "stand")
    q_stand = np.tile(robot.stand.q_leg, 4)
    for _ in range(200):
        for idx in flat_world.robots.values():
            s = W.read_state(m, d, idx)
            W.write_torques(d, idx, robot.stand.kp * (q_stand - s.q) - robot.stand.kd * s.dq)
        mujoco.mj_step(m, d)
    assert d.ncon >= 8  # the feet are on the ground ...
    assert W.classify_contacts(m, d, flat_world) == []  # ... which is no collision


def test_contacts_robots_overlapping(robot, flat_world):
    m, d = flat_world.model, mujoco.MjData(flat_world.model)
    flat_world.reset(d, "stand")
    q_stand = np.tile(robot.stand.q_leg, 4)
    W.set_pose(m, d, flat_world.robots[2], 0.0, 0.35, 0.0, q_stand)  # robot 1 stands at y = 0.5
    mujoco.mj_step(m, d)
    assert ("robot-robot", 1, 2) in W.classify_contacts(m, d, flat_world)


def test_contacts_obstacle_and_ground(robot):
    w = W.build_world(scenario("flat"), robot)
    m, d = w.model, mujoco.MjData(w.model)
    w.reset(d, "stand")
    ob = w.obstacles[0]
    W.set_pose(m, d, w.robots[1], ob.x - ob.radius - 0.1, ob.y, 0.0, np.tile(robot.stand.q_leg, 4))
    W.set_pose(m, d, w.robots[2], 0.0, -0.5, 0.0, np.tile(robot.stand.q_leg, 4), z=0.05)  # trunk sunk into the floor
    mujoco.mj_step(m, d)
    got = W.classify_contacts(m, d, w)
    assert ("robot-obstacle", 1, 0) in got and ("trunk-ground", 2, 0) in got and ("body-ground", 2, 0) in got
    assert not any(k == "trunk-ground" and i == 1 for k, i, _ in got)
