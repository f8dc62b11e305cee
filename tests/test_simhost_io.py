"""The sim loop's batched 1 kHz I/O (simhost/world.py RobotsIO, the shim's torques into a buffer)
gives bit for bit what the robot-by-robot functions give (read_state, write_torques, torques)."""
from __future__ import annotations

import mujoco
import numpy as np
import pytest

from quadflock.common.config import robot_for
from quadflock.ops.scenario_gen import random_scenario
from quadflock.simhost import world as W
from quadflock.simhost.shim import Command, RobotShim

FIELDS = ("q", "dq", "tau", "quat", "gyro", "acc", "contact", "foot_force", "pos", "vel", "omega")


@pytest.fixture(scope="module")
def world():
    scn = random_scenario(0, agents=3, obstacles=2, terrain="blocks", max_height=0.05, distance=2.0)
    return W.build_world(scn, robot_for(scn))


def _robots(world):
    return [world.robots[i] for i in sorted(world.robots)]


def test_read_gives_read_states_values_every_tick(world):
    d = mujoco.MjData(world.model)
    world.reset(d)
    io = W.RobotsIO(d, _robots(world))
    rng = np.random.default_rng(0)
    for _ in range(60):
        states = io.read()
        for idx, st in zip(_robots(world), states):
            ref = W.read_state(world.model, d, idx)
            assert st.time == ref.time
            for f in FIELDS:
                a, b = getattr(st, f), getattr(ref, f)
                assert a.dtype == b.dtype and a.shape == b.shape and a.flags.c_contiguous, f
                assert a.tobytes() == b.tobytes(), f
        d.ctrl[:] = rng.uniform(-20, 20, d.ctrl.shape)
        mujoco.mj_step(world.model, d)
    assert io.read() is io.states  # the same objects, refilled


def test_write_torques_gives_write_torques_ctrl(world):
    d, ref = mujoco.MjData(world.model), mujoco.MjData(world.model)
    io = W.RobotsIO(d, _robots(world))
    rng = np.random.default_rng(1)
    for _ in range(20):
        io.tau_cmd[:] = rng.normal(0.0, 40.0, io.tau_cmd.shape)  # beyond the limits too
        io.write_torques()
        for idx, tau in zip(_robots(world), io.tau_cmd):
            W.write_torques(ref, idx, tau)
        assert d.ctrl.tobytes() == ref.ctrl.tobytes()


def test_write_torques_refuses_a_non_finite_one_as_write_torques_does(world):
    d, ref = mujoco.MjData(world.model), mujoco.MjData(world.model)
    robots = _robots(world)
    io = W.RobotsIO(d, robots)
    io.tau_cmd[:] = 1.0
    io.tau_cmd[1, 4] = np.nan
    with pytest.raises(ValueError, match=f"robot {robots[1].prefix} needs 12 finite torques"):
        io.write_torques()
    W.write_torques(ref, robots[0], io.tau_cmd[0])
    assert d.ctrl.tobytes() == ref.ctrl.tobytes()  # the robot before it written, the rest not


def test_torques_into_a_buffer_are_torques():
    lim = np.linspace(20.0, 35.0, 12)
    rng = np.random.default_rng(2)
    out = np.zeros(12)
    for k in range(200):
        s = RobotShim(1, lim, 2.0)
        s.current_tick = 10
        if k % 4:
            s.applied = Command(10 - k % 3, *(rng.normal(0, 10, 12) for _ in range(3)), rng.uniform(0, 50, 12),
                                rng.uniform(0, 2, 12))
            s.damping = k % 5 == 0
        if k % 7 == 0 and s.applied is not None:  # kp * (q_des - q) overflows: damping
            s.applied.q_des[3] = 1e308
        q, dq = rng.normal(0, 1, 12), rng.normal(0, 5, 12)
        with np.errstate(all="ignore"):
            got = s.torques(q, dq, out=out)
            expect = s.torques(q, dq)
        assert got is out
        assert out.tobytes() == expect.tobytes()
        c = s.applied
        if not (s.damping or c is None):
            with np.errstate(all="ignore"):
                law = c.tau + c.kp * (c.q_des - q) + c.kd * (c.dq_des - dq)
            if np.isfinite(law).all():
                assert expect.tobytes() == np.clip(law, -lim, lim).tobytes()
            else:
                assert expect.tobytes() == np.clip(-2.0 * dq, -lim, lim).tobytes()


def test_packed_odom_and_lowstate_are_encodes_bytes(world):
    """What the sim-host publishes (msgs.packer on RobotsIO's views) is msgs.encode of the message."""
    from quadflock.common import msgs

    d = mujoco.MjData(world.model)
    world.reset(d)
    io = W.RobotsIO(d, _robots(world))
    pack_ls, pack_od = msgs.packer("LowState"), msgs.packer("Odom")
    LowState, Odom = msgs.cls("LowState"), msgs.cls("Odom")
    rng = np.random.default_rng(3)
    for tick in range(30):
        t = tick * 1e-3
        for i, st in zip(sorted(world.robots), io.read()):
            od = Odom(tick=tick, sim_time=t, robot_id=i, position=st.pos, orientation=st.quat, linear_velocity=st.vel,
                      angular_velocity=st.omega)
            assert pack_od(tick, t, i, st.pos.tobytes(), st.quat.tobytes(), st.vel.tobytes(),
                           st.omega.tobytes()) == msgs.encode(od, "Odom") == msgs._encode_generic(od, "Odom")
            ls = LowState(tick=tick, sim_time=t, robot_id=i, q=st.q, dq=st.dq, tau_est=st.tau,
                          imu_quaternion=st.quat, imu_gyroscope=st.gyro, imu_accelerometer=st.acc,
                          foot_contact=st.contact, foot_force=st.foot_force)
            assert pack_ls(tick, t, i, st.q.tobytes(), st.dq.tobytes(), st.tau.tobytes(), st.quat.tobytes(),
                           st.gyro.tobytes(), st.acc.tobytes(), st.contact.tobytes(), st.foot_force.tobytes()) == \
                msgs.encode(ls, "LowState") == msgs._encode_generic(ls, "LowState")
        d.ctrl[:] = rng.uniform(-20, 20, d.ctrl.shape)
        mujoco.mj_step(world.model, d)
    with pytest.raises(TypeError):
        msgs.packer("Clock")


def test_pushes_are_written_while_active_and_cleared_after():
    """SimHost._disturb writes each trunk's summed push while a disturbance is active and zeros once after."""
    from quadflock.common.config import DisturbanceCfg
    from quadflock.common.keys import Keys
    from quadflock.common.transport import InprocBus, InprocTransport
    from quadflock.simhost.sim import SimHost, SimOptions

    scn = random_scenario(0, agents=2, obstacles=0, distance=2.0)
    a, b = (x.id for x in scn.agents)
    scn = scn.model_copy(update={"disturbances": [
        DisturbanceCfg(agent=a, t=0.002, force=[10.0, 0.0, 0.0], duration_s=0.003),
        DisturbanceCfg(agent=a, t=0.004, force=[0.0, -5.0, 1.0], duration_s=0.002),
        DisturbanceCfg(agent=b, t=0.008, force=[0.0, 3.0, 0.0], duration_s=0.001)]})
    sim = SimHost(scn, robot_for(scn), InprocTransport(InprocBus()), Keys("io"),
                  SimOptions(record=False, wait_for_agents=False, lockstep_timeout_s=0.0, std_every=0))
    try:
        trunk = {i: sim.world.robots[i].trunk_body for i in (a, b)}
        sim.data.xfrc_applied[:] = 7.0  # the first tick writes every trunk's push, zeros included
        for k in range(12):
            t = k * sim.dt
            sim._disturb(t)
            for i in (a, b):
                want = np.zeros(3)
                for d in scn.disturbances:
                    if d.agent == i and d.t <= t < d.t + d.duration_s:
                        want += np.asarray(d.force, float)
                got = sim.data.xfrc_applied[trunk[i]]
                assert got[:3].tobytes() == want.tobytes() and not got[3:].any(), (k, i)
    finally:
        sim.close()
