"""The Monte-Carlo world generator (issue 6): seeded, valid, reachable, the same for every controller."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from quadflock.common.config import ConfigError, robot_for
from quadflock.common.planfile import PlanningError
from quadflock.ops.evaluate import controller_names
from quadflock.ops.inprocess import PLAN_MARGIN_M, plan_for
from quadflock.ops.scenario_gen import CLEAR_M, corridor, obstacle_xy, random_scenario, world_key

SLOW = settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SLOW
@given(seed=st.integers(0, 2**31 - 1), agents=st.sampled_from([1, 2, 4]), distance=st.sampled_from([3.0, 6.0, 10.0]))
def test_world_is_valid(seed, agents, distance):
    scn = random_scenario(seed, agents=agents, distance=distance)
    robot = robot_for(scn)
    # agents side by side, each goal `distance` straight ahead of its start
    assert [a.id for a in scn.agents] == list(range(1, agents + 1))
    for a in scn.agents:
        assert math.hypot(a.goal[0] - a.start[0], a.goal[1] - a.start[1]) == pytest.approx(distance)
    ys = sorted(a.start[1] for a in scn.agents)
    assert all(b - a >= robot.hocbf.d_th for a, b in zip(ys, ys[1:]))
    # 20 cylinders inside the corridor, their keep-out discs clear of every start and goal
    xy = obstacle_xy(scn)
    assert len(xy) == 20
    x0, y0, x1, y1 = corridor(distance)
    assert np.all((xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1))
    ends = np.array([a.start[:2] for a in scn.agents] + [a.goal for a in scn.agents])
    clear = robot.hocbf.d_th + PLAN_MARGIN_M + scn.obstacles[0].radius + CLEAR_M
    d = np.hypot(xy[:, None, 0] - ends[None, :, 0], xy[:, None, 1] - ends[None, :, 1])
    assert d.min() > clear
    # the planner reaches every goal; the episode is long enough to walk the longest path at 0.5 m/s
    plan = plan_for(scn, robot)
    assert set(plan.agents) == {a.id for a in scn.agents}
    assert scn.duration_s >= max(p.path_length_m for p in plan.agents.values()) / 0.5
    assert scn.terrain.type == "blocks" and scn.terrain.max_height_m == 0.05


# slow (23 s: tests/test_worlds.py checks the default family's reproducibility per controller)
@pytest.mark.slow
@settings(max_examples=4, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_same_seed_same_world_for_every_controller(seed):
    worlds = {c: random_scenario(seed, distance=6.0, controller=c) for c in controller_names()}
    keys = [world_key(s) for s in worlds.values()]
    assert all(k == keys[0] for k in keys)
    assert {c: s.controller for c, s in worlds.items()} == {c: c for c in controller_names()}


def test_seeds_differ_and_repeat():
    a, b, a2 = random_scenario(1, distance=4.0), random_scenario(2, distance=4.0), random_scenario(1, distance=4.0)
    assert world_key(a) == world_key(a2)
    assert not np.allclose(obstacle_xy(a), obstacle_xy(b))
    assert a.terrain.seed != b.terrain.seed


def test_unknown_controller_is_one_line_error():
    with pytest.raises(ConfigError) as exc:
        random_scenario(0, distance=3.0, controller="nope")
    assert "controller" in str(exc.value) and "\n" not in str(exc.value)


def test_blocked_worlds_are_redrawn(monkeypatch):
    """A world the planner cannot cross is redrawn from the seed's next stream, deterministically
    (here the planner refuses every first draw)."""
    import quadflock.ops.inprocess as inproc

    real = inproc.plan_for
    calls = []

    def refuse_first(scn, robot, **kw):
        calls.append(obstacle_xy(scn))
        if len(calls) % 2 == 1:
            raise PlanningError("agent 1: no path (test)")
        return real(scn, robot, **kw)

    monkeypatch.setattr(inproc, "plan_for", refuse_first)
    raw = random_scenario(5, distance=4.0, check_reachable=False)
    fixed = random_scenario(5, distance=4.0)
    again = random_scenario(5, distance=4.0)
    assert len(calls) == 4
    assert np.allclose(calls[0], obstacle_xy(raw)) and not np.allclose(obstacle_xy(fixed), obstacle_xy(raw))
    assert world_key(fixed) == world_key(again)
