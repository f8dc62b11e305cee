"""hocbf.body_margin (ours): the centre distance at which two robot rectangles touch, and the margin
it adds to a neighbour's d_th."""
from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings, strategies as st

from quadflock.agent.cbf import body_margin, contact_distance
from quadflock.agent.osdcp import PlanBuffer

A, B = 0.30, 0.16

angles = st.floats(-math.pi, math.pi, allow_nan=False)


def _corners(c, yaw, a, b):
    R = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    return np.array([c + R @ np.array([sx * a, sy * b]) for sx in (-1, 1) for sy in (-1, 1)])


def _separated(c1, y1, c2, y2, a, b) -> bool:
    """Separating-axis test of two rectangles (the axes are their four edge normals)."""
    P, Q = _corners(np.asarray(c1), y1, a, b), _corners(np.asarray(c2), y2, a, b)
    for y in (y1, y2):
        for ang in (y, y + math.pi / 2):
            n = np.array([math.cos(ang), math.sin(ang)])
            p, q = P @ n, Q @ n
            if p.max() < q.min() - 1e-9 or q.max() < p.min() - 1e-9:
                return True
    return False


def test_nose_to_tail_side_by_side_and_crossed():
    assert math.isclose(contact_distance(0.0, 0.0, 0.0, A, B), 2 * A)  # nose to tail
    assert math.isclose(contact_distance(math.pi / 2, 0.0, 0.0, A, B), 2 * B)  # side by side
    assert math.isclose(contact_distance(0.0, 0.0, math.pi / 2, A, B), A + B)  # a T
    assert math.isclose(contact_distance(0.3, 1.0, -2.0, A, B), contact_distance(0.3 + math.pi, -2.0, 1.0, A, B))


@settings(max_examples=200, deadline=None)
@given(angles, angles, angles)
def test_the_contact_distance_is_where_the_rectangles_first_touch(bearing, y1, y2):
    """Just beyond it the two rectangles are apart along that bearing; just inside they overlap."""
    d = contact_distance(bearing, y1, y2, A, B)
    u = np.array([math.cos(bearing), math.sin(bearing)])
    assert _separated((0, 0), y1, (d + 1e-6) * u, y2, A, B)
    assert not _separated((0, 0), y1, (d - 1e-4) * u, y2, A, B)


@settings(max_examples=100, deadline=None)
@given(angles, angles, angles)
def test_an_unknown_heading_is_a_disc_that_covers_every_heading(bearing, y1, y2):
    assert contact_distance(bearing, y1, math.nan, A, B) >= contact_distance(bearing, y1, y2, A, B) - 1e-12
    assert math.isclose(contact_distance(bearing, math.nan, math.nan, A, B), 2 * math.hypot(A, B))


def test_the_margin_is_what_the_bodies_need_beyond_d_th():
    # nose to tail: 0.6 + 0.08 clearance - 0.6 = 0.08; side by side and diagonally: nothing
    assert math.isclose(body_margin((0, 0), 0.0, (0.7, 0.0), 0.0, 0.6, A, B, 0.08), 0.08)
    assert body_margin((0, 0), 0.0, (0.0, 0.7), 0.0, 0.6, A, B, 0.08) == 0.0
    assert body_margin((0, 0), 0.0, (0.5, 0.5), 0.0, 0.6, A, B, 0.08) == 0.0
    # it depends on the bearing, not on the distance: the HOCBF's threshold is d_th + margin
    assert body_margin((0, 0), 0.0, (3.0, 0.0), 0.0, 0.6, A, B, 0.08) == body_margin(
        (0, 0), 0.0, (0.61, 0.0), 0.0, 0.6, A, B, 0.08)


def test_the_estimate_carries_the_neighbours_yaw_at_its_first_knot():
    buf = PlanBuffer(1, 10, 0.01)
    x = np.zeros((11, 12))
    x[:, 8] = np.linspace(0.0, 1.0, 11)
    buf.offer(2, 4, x, 0.01)
    (e,) = buf.estimate(5)  # the plan stamped 4: shifted by one step
    assert math.isclose(e.yaw, 0.1)


def _controller(body: bool):
    from quadflock.agent.locomotion import LocomotionController
    from quadflock.common import a1
    from quadflock.common.config import AgentCfg, load_robot

    robot = load_robot("a1")
    robot = robot.model_copy(update={"hocbf": robot.hocbf.model_copy(update={"body_margin": body})})
    agent = AgentCfg(id=1, start=[0.0, 0.0, 0.0], velocity_reference=[0.5, 0.0])
    return robot, LocomotionController(robot, a1.srb_params(robot), agent, name="hocbf_dnmpc", n_neighbours=3,
                                       n_obstacles=2)


def test_the_nmpc_gets_the_body_margin_on_top_of_the_staleness_margin():
    """The body margin reaches the NMPC's neighbour margins on top of OSDCP's, growing at most
    hocbf.body_margin_rate_mps (from 0 for a neighbour first seen), and falls at once."""
    from quadflock.agent.controller import PlanContext
    from quadflock.agent.osdcp import NeighbourEstimate

    ahead = NeighbourEstimate(2, np.tile([0.7, 0.0], (11, 1)), 2, True, 0.01, yaw=0.0)  # nose to tail
    beside = NeighbourEstimate(3, np.tile([0.0, 0.7], (11, 1)), 0, True, 0.0, yaw=0.0)  # side by side
    ctx = PlanContext(1, [ahead, beside], np.zeros((0, 3)))
    x0 = np.zeros(12)
    robot, on = _controller(True)
    hc = robot.hocbf
    pl = on.planner  # the plan half (LocomotionPlanner)
    full = 2 * hc.body_half_length_m + hc.body_clearance_m - hc.d_th
    step = hc.body_margin_rate_mps * robot.nmpc.ts_s
    seen = []
    for _ in range(int(np.ceil(full / step)) + 3):
        pl._update_body_margins(ctx, x0)
        seen.append(pl._team_args(ctx)["neighbour_margins"].copy())
    seen = np.array(seen)
    np.testing.assert_allclose(seen[0], [0.01 + step, 0.0])  # one step's growth from 0
    assert np.all(np.diff(seen[:, 0]) <= step + 1e-12)
    np.testing.assert_allclose(seen[-1], [0.01 + full, 0.0])  # then what the bodies need
    turned = NeighbourEstimate(2, ahead.xy, 2, True, 0.01, yaw=np.pi / 2)  # it turns across: a T, no margin
    pl._update_body_margins(PlanContext(2, [turned, beside], np.zeros((0, 3))), x0)
    np.testing.assert_allclose(pl._team_args(PlanContext(2, [turned, beside], np.zeros((0, 3))))
                               ["neighbour_margins"], [0.01, 0.0])
    _, off = _controller(False)
    off.planner._update_body_margins(ctx, x0)
    np.testing.assert_allclose(off.planner._team_args(ctx)["neighbour_margins"], [0.01, 0.0])


def test_the_obstructions_a_held_reference_measures_a_block_by():
    """``reference.held_still_block_m``'s inputs: each neighbour's xy at t0 with d_th + its margin,
    each perceived obstacle's centre with d_th + its radius (hocbf.obstacle_radius)."""
    from quadflock.agent.controller import PlanContext
    from quadflock.agent.osdcp import NeighbourEstimate

    ahead = NeighbourEstimate(2, np.tile([0.7, 0.0], (11, 1)), 2, True, 0.01, yaw=np.pi / 2)
    ctx = PlanContext(1, [ahead], np.array([[2.0, 1.0, 0.2]]))
    robot, c = _controller(False)
    pl = c.planner
    pl._update_body_margins(ctx, np.zeros(12))
    d_th = robot.hocbf.d_th
    np.testing.assert_allclose(pl._obstructions(ctx), [[0.7, 0.0, d_th + 0.01], [2.0, 1.0, d_th + 0.2]])
    assert pl._obstructions(PlanContext(1, [], np.zeros((0, 3)))).shape == (0, 3)
    assert pl._obstructions(None) is None
