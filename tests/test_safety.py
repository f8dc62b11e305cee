"""The agent's safety checker (agent/safety.py): trunk tilt, the latch, the damping LowCmd, and a
robot knocked over in MuJoCo that is damped from the tick it tips beyond the limit."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import scenario_dict
from quadflock.agent.runtime import AgentCore
from quadflock.agent.safety import SafetyChecker, trunk_tilt
from quadflock.agent.state import Measurement
from quadflock.common import msgs
from quadflock.common.config import ScenarioConfig, load_robot, robot_for
from quadflock.ops.inprocess import run_inprocess


def quat(axis, angle: float) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.r_[math.cos(angle / 2), math.sin(angle / 2) * a]


def qmul(p, q) -> np.ndarray:
    w1, x1, y1, z1 = p
    w2, x2, y2, z2 = q
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


@settings(max_examples=200, deadline=None)
@given(heading=st.floats(0, 2 * math.pi), angle=st.floats(0, math.pi), yaw=st.floats(-math.pi, math.pi),
       scale=st.floats(0.1, 10.0))
def test_tilt_is_the_angle_off_vertical_whatever_the_yaw_and_norm(heading, angle, yaw, scale):
    """Roll/pitch by ``angle`` about any horizontal axis, then any yaw: the tilt is ``angle``."""
    q = qmul(quat([0, 0, 1], yaw), quat([math.cos(heading), math.sin(heading), 0.0], angle)) * scale
    assert trunk_tilt(q) == pytest.approx(angle, abs=1e-6)


def test_tilt_of_a_degenerate_quaternion_is_nan():
    assert math.isnan(trunk_tilt(np.zeros(4)))
    assert math.isnan(trunk_tilt(np.array([np.nan, 0, 0, 0])))
    assert trunk_tilt(np.array([1.0, 0, 0, 0])) == 0.0


def test_the_checker_latches_and_names_the_tilt():
    s = SafetyChecker(1.0)
    assert s.check(0.1, quat([1, 0, 0], 0.99)) is None
    assert s.check(0.2, np.full(4, np.nan)) is None  # non-finite: the controllers' fallback, not this latch
    why = s.check(0.3, quat([0, 1, 0], 1.2))
    assert why is not None and "0.300 s" in why and "1.20 rad > 1.0 rad" in why and s.stopped_at == 0.3
    assert s.check(0.4, quat([1, 0, 0], 0.0)) == why  # upright again: still stopped


class CountingController:
    name, mode = "counting", "trot"

    def __init__(self):
        self.calls = 0

    def command(self, m):
        self.calls += 1
        z = np.ones(12)
        return SimpleNamespace(tau=z, q_des=z, dq_des=z, kp=z, kd=z)


def meas(tick: int, q: np.ndarray) -> Measurement:
    z = np.zeros(12)
    return Measurement(tick, tick * 1e-3, z, z, np.zeros(4), np.array([0.0, 0.0, 0.3]), q, np.zeros(3), np.zeros(3))


def test_a_tipped_robot_gets_damping_not_the_controller():
    robot = load_robot("a1")
    ctl = CountingController()
    core = AgentCore(1, robot, ctl, np.zeros(3), 10)
    up = msgs.decode(core.command(meas(0, quat([1, 0, 0], 0.5))), "LowCmd")
    assert ctl.calls == 1 and np.all(np.asarray(up.tau) == 1.0)
    for k, q in ((1, quat([1, 1, 0], 1.3)), (2, quat([1, 0, 0], 0.0))):
        c = msgs.decode(core.command(meas(k, q)), "LowCmd")
        assert int(c.tick) == k
        assert np.all(np.asarray(c.tau) == 0) and np.all(np.asarray(c.kp) == 0) and np.all(np.asarray(c.dq_des) == 0)
        assert np.all(np.asarray(c.kd) == robot.safety.damping_kd)
    assert ctl.calls == 1
    status = msgs.decode(core.status(0.002), "AgentStatus")
    assert status.mode == "safety_stop" and status.note.startswith("safety stop at 0.001 s")
    assert msgs.decode(core.status(0.003, final=True), "AgentStatus").note == status.note


def test_a_robot_knocked_over_in_mujoco_is_damped_where_it_tips():
    """A standing A1 (its NMPC and WBC) hit sideways by 400 N for 0.2 s: it falls, and its agent
    stops controlling it at the tilt the sim-host calls a fall."""
    d = scenario_dict(duration_s=2.5, controller="srb_nmpc", obstacles=[],
                      agents=[{"id": 1, "start": [0.0, 0.0, 0.0], "velocity_reference": [0.0, 0.0]}],
                      disturbances=[{"agent": 1, "t": 0.5, "force": [0.0, 400.0, 0.0], "duration_s": 0.2}])
    scn = ScenarioConfig.model_validate(d)
    s = run_inprocess(scn, robot_for(scn), None)
    a = s["agents"]["1"]
    assert a["fell"], a
    assert a["note"] and a["note"].startswith("safety stop at "), a["note"]
    stop_t = float(a["note"].split()[3])
    assert a["fall_reason"].startswith("tilt") or a["fall_reason"].startswith("trunk")
    assert 0.5 < stop_t < 2.5
    if a["fall_reason"].startswith("tilt"):  # the same threshold, seen one tick later at most
        assert a["fell_at_s"] - 1e-9 <= stop_t <= a["fell_at_s"] + 2e-3
