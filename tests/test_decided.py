"""How an episode is decided (simhost/metrics.py EpisodeMetrics.decided, build_summary) and how
its row names the failure (ops/evaluate.py row_from_summary): a contact, a fall and a timeout
each fail; a calf on a block does not; success needs every goal reached and the settle time."""
from __future__ import annotations

import numpy as np
import pytest

from quadflock.common.config import robot_for
from quadflock.ops import evaluate as E
from quadflock.ops import worlds as W
from quadflock.simhost.metrics import EpisodeMetrics, build_summary

SETTLE_S = 0.5


class _Shim:
    deadline_misses = late_commands = rejected = 0
    died_at = damped_at = None


@pytest.fixture(scope="module")
def world():
    scn = W.team_scenario(3, distance=10.0)
    return scn, robot_for(scn)


@pytest.fixture()
def walk(world):
    """The two robots of a team world at their starts, walking; obstacle 0 at (5, 5)."""
    scn, robot = world
    m = EpisodeMetrics(scn, robot, np.array([[5.0, 5.0]]))
    ids = [a.id for a in scn.agents]
    xy = np.array([a.start[:2] for a in scn.agents], float)
    z, tilt = np.full(2, 0.3), np.zeros(2)
    for k in range(100):  # up on its feet: the fall detector arms
        m.update(k * 1e-3, ids, xy, z, tilt, [])
    return scn, m, ids, xy, z, tilt


def _row(scn, m, t, completed=True):
    summary = build_summary(m, sim_time=t, wall_time=1.0, completed=completed,
                            shims={a.id: _Shim() for a in scn.agents}, agent_status={})
    spec = E.EvalSpec(controllers=("hocbf_dnmpc",), episodes=1, agents=2, obstacles=20, seed=3, distance=10.0,
                      family="team")
    return summary, E.row_from_summary(3, "hocbf_dnmpc", spec, summary, 1.0)


@pytest.mark.parametrize("kind", ["robot-robot", "robot-obstacle"])
def test_a_contact_decides_failure(walk, kind):
    scn, m, ids, xy, z, tilt = walk
    assert m.decided(0.1, SETTLE_S) is None
    m.update(0.2, ids, xy, z, tilt, [(kind, ids[0], ids[1] if kind == "robot-robot" else 0)])
    assert m.decided(0.2, SETTLE_S) == f"{kind} collision: robot {ids[0]}"
    summary, row = _row(scn, m, 0.2)
    assert summary["success"] is False and row["success"] is False
    assert row["failure"] == f"{kind} collision" and row["failed_at_s"] == pytest.approx(0.2)


@pytest.mark.parametrize("how", ["tilt", "height", "trunk-ground"])
def test_a_fall_decides_failure(walk, how):
    scn, m, ids, xy, z, tilt = walk
    contacts = []
    if how == "tilt":
        tilt = np.array([0.0, m.robot.safety.fall_max_tilt_rad + 0.1])
    elif how == "height":
        z = np.array([0.3, m.robot.safety.fall_min_height_m - 0.01])
    else:
        contacts = [("trunk-ground", ids[1], -1)]
    m.update(0.3, ids, xy, z, tilt, contacts)
    assert m.decided(0.3, SETTLE_S) == f"fall: robot {ids[1]}"
    _, row = _row(scn, m, 0.3)
    assert row["success"] is False and row["failure"] == "fall" and row["failed_at_s"] == pytest.approx(0.3)


def test_a_calf_on_a_block_is_walking_not_failure(walk):
    scn, m, ids, xy, z, tilt = walk
    m.update(0.3, ids, xy, z, tilt, [("body-ground", ids[0], -1)])
    assert m.decided(0.3, SETTLE_S) is None


def test_a_timeout_is_a_failure_and_reaching_is_success_after_settling(walk):
    scn, m, ids, xy, z, tilt = walk
    # the episode ran out with neither robot at its goal: never decided, and the row says timeout
    assert m.decided(30.0, SETTLE_S) is None
    summary, row = _row(scn, m, 30.0)
    assert summary["success"] is False and row["failure"] == "timeout"
    assert "short of the goal" in row["failure_detail"]
    # both at their goals: success only once the settle time has passed without a failure
    goals = np.array([a.goal for a in scn.agents], float)
    m.update(31.0, ids, goals, z, tilt, [])
    assert m.decided(31.0, SETTLE_S) is None
    assert m.decided(31.0 + SETTLE_S, SETTLE_S) == "goals reached"
    summary, row = _row(scn, m, 31.0 + SETTLE_S)
    assert summary["success"] is True and row["success"] is True and row["failure"] is None
    # a fall after arriving still fails the episode
    m.update(31.6, ids, goals, z, np.array([2.0, 0.0]), [])
    assert m.decided(31.6, SETTLE_S) == f"fall: robot {ids[0]}"


def test_a_row_names_each_robots_latest_nmpc_fallback(walk):
    """Rows carry the count of NMPC fallbacks and, per robot that had one, its latest reason."""
    scn, m, ids, xy, z, tilt = walk
    summary, row = _row(scn, m, 0.2)
    assert row["nmpc_fallback_reasons"] == {}
    a = summary["agents"][str(ids[1])] if str(ids[1]) in summary["agents"] else summary["agents"][ids[1]]
    a["nmpc_fallbacks"], a["nmpc_fallback_reason"] = 2, "10.130 s: hpipm: return status 2"
    spec = E.EvalSpec(controllers=("hocbf_dnmpc",), episodes=1, agents=2, obstacles=20, seed=3, distance=10.0,
                      family="team")
    row = E.row_from_summary(3, "hocbf_dnmpc", spec, summary, 1.0)
    assert list(row["nmpc_fallback_reasons"].values()) == ["10.130 s: hpipm: return status 2"]
