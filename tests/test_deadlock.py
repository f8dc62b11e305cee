"""The right-hand rule (agent/deadlock.py): which way a reference is bent round a neighbour or
an obstacle, when it is not, and how the offset returns."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from quadflock.agent.deadlock import ReferenceOffset, closing_for, right_hand_bias

D_TH, SPEED, RANGE, CLOSING, O_RANGE = 0.6, 0.25, 1.3, 0.2, 0.9
NO_OBS = np.zeros((0, 3))
PROP = settings(max_examples=200, deadline=None, derandomize=True)


def bias(p, v, nb=(), nbv=(), obs=NO_OBS, o_range=O_RANGE, closing="relative", still_mps=None):
    return right_hand_bias(np.asarray(p, float), np.asarray(v, float), np.asarray(nb, float).reshape(-1, 2),
                           np.asarray(nbv, float).reshape(-1, 2), obs, D_TH, SPEED, RANGE, CLOSING, o_range,
                           closing, still_mps)


coord = st.floats(-3, 3, allow_nan=False)
vel = st.floats(-0.6, 0.6, allow_nan=False)


@PROP
@given(p=st.tuples(coord, coord), q=st.tuples(coord, coord), v1=st.tuples(vel, vel), v2=st.tuples(vel, vel))
@pytest.mark.parametrize("closing", ["own", "relative"])
def test_two_agents_always_turn_the_same_way_round_each_other(closing, p, q, v1, v2):
    """Each bias is tangential to the line of sight (it never closes the distance) and the
    pair's relative bias turns them counter-clockwise round each other (each keeps to its
    right, as on a right-hand-traffic roundabout): no symmetric standoff."""
    p, q = np.array(p), np.array(q)
    d = np.hypot(*(q - p))
    if d < 1e-3:
        return
    b1, b2 = bias(p, v1, [q], [v2], closing=closing), bias(q, v2, [p], [v1], closing=closing)
    e = (q - p) / d
    assert abs(b1 @ e) < 1e-12 and abs(b2 @ e) < 1e-12
    assert np.hypot(*b1) <= SPEED + 1e-12 and np.hypot(*b2) <= SPEED + 1e-12
    rel = b2 - b1  # q's motion relative to p from the biases
    r = q - p
    assert r[0] * rel[1] - r[1] * rel[0] >= -1e-12  # counter-clockwise (or none)


def test_symmetric_crossing_sends_one_ahead_and_one_behind():
    """The paper's intersect: equal x speeds, crossing y. Agent 1 (below) is sent forward, agent 2
    (above) back, by equal amounts: the tie is broken the same way in every run."""
    p1, p2 = np.array([2.0, 1.1]), np.array([2.0, 1.9])
    v1, v2 = np.array([0.4, 0.24]), np.array([0.4, -0.24])
    b1, b2 = bias(p1, v1, [p2], [v2]), bias(p2, v2, [p1], [v1])
    assert b1[0] > 0.1 and b2[0] < -0.1
    np.testing.assert_allclose(b1, -b2, atol=1e-12)


def test_head_on_agents_each_step_to_their_right():
    b1 = bias([0.0, 0.0], [0.5, 0.0], [[1.0, 0.0]], [[-0.5, 0.0]])
    b2 = bias([1.0, 0.0], [-0.5, 0.0], [[0.0, 0.0]], [[0.5, 0.0]])
    assert b1[1] < 0 and b2[1] > 0  # right of +x is -y; right of -x is +y
    assert b1[1] == pytest.approx(-SPEED * (RANGE - 1.0) / (RANGE - D_TH))


@pytest.mark.parametrize("d", [RANGE, 2.0, 5.0])
def test_out_of_range_is_not_bent(d):
    np.testing.assert_array_equal(bias([0, 0], [0.5, 0], [[d, 0]], [[-0.5, 0]]), 0.0)


def test_walking_beside_a_neighbour_or_away_from_it_is_not_bent():
    """Side by side with the same velocity (push_pair, consensus pairs): no closing, no bend;
    nor walking away from it, nor standing while it passes by."""
    np.testing.assert_array_equal(bias([0, 0], [0.5, 0], [[0, 0.9]], [[0.5, 0]]), 0.0)
    np.testing.assert_array_equal(bias([0, 0], [-0.5, 0], [[0.8, 0]], [[0.0, 0]]), 0.0)
    np.testing.assert_array_equal(bias([0, 0], [0.0, 0], [[0.8, 0.0]], [[0.0, 0.5]]), 0.0)


def test_a_robot_standing_at_its_goal_is_not_bent_by_a_neighbour_coming_up_behind_it():
    """Own closing: only the robot whose reference drives into the other turns; the one standing
    at its goal keeps its place. With the pair's relative closing the standing robot is bent to
    the right of its line of sight to the newcomer, across the newcomer's lane (four agents,
    seed 9: the two met again crossed at the goal line)."""
    stander, newcomer = np.array([10.1, 0.8]), np.array([9.3, 0.75])
    v_new = np.array([0.4, 0.1])
    np.testing.assert_array_equal(bias(stander, [0.0, 0.0], [newcomer], [v_new], closing="own"), 0.0)
    old = bias(stander, [0.0, 0.0], [newcomer], [v_new], closing="relative")
    assert old[1] > 0.1  # into the newcomer's side
    b_new = bias(newcomer, v_new, [stander], [[0.0, 0.0]], closing="own")
    np.testing.assert_allclose(b_new, bias(newcomer, v_new, [stander], [[0.0, 0.0]], closing="relative"))
    assert b_new[1] < -0.1  # the newcomer still turns to its right


def test_own_after_plan_is_relative_while_the_plan_runs_and_own_after_it():
    assert [closing_for("own_after_plan", f) for f in (False, True)] == ["relative", "own"]
    assert [closing_for(c, True) for c in ("relative", "own")] == ["relative", "own"]
    assert [closing_for(c, False) for c in ("relative", "own")] == ["relative", "own"]


def test_a_standing_neighbour_is_passed_on_the_side_the_reference_already_passes_it():
    """still_mps: a newcomer whose way to its goal passes left of a robot standing at its own goal
    goes round it on the left, not the long way round to the right (four agents, seed 7: the
    right-hand side took robot 3 1.3 m off toward the far side and it timed out)."""
    newcomer, v = np.array([9.25, -1.82]), np.array([0.3, 0.4])  # heading up-right, to its goal above
    stander = np.array([10.09, -1.47])
    right = bias(newcomer, v, [stander], [[0.0, 0.0]])
    assert right[1] < -0.1  # the plain rule: to its right, below the stander
    left = bias(newcomer, v, [stander], [[0.0, 0.0]], still_mps=0.1)
    np.testing.assert_allclose(left, -right)  # the same weight, the side it already passes on
    moving = bias(newcomer, v, [stander], [[0.3, 0.0]], still_mps=0.1)
    np.testing.assert_allclose(moving, bias(newcomer, v, [stander], [[0.3, 0.0]]))  # a walker: the roundabout
    ahead = bias([0, 0], [0.5, 0], [[1.0, 0.0]], [[0.0, 0.0]], still_mps=0.1)
    assert ahead[1] < 0  # dead ahead: its right, as for an obstacle


def test_closing_must_be_own_or_relative():
    with pytest.raises(ValueError, match="closing 'pair'"):
        bias([0, 0], [0.5, 0], [[1.0, 0]], [[0, 0]], closing="pair")


def test_full_weight_at_d_th_and_full_closing():
    b = bias([0, 0], [0.5, 0], [[D_TH, 0]], [[0, 0]])
    np.testing.assert_allclose(b, [0.0, -SPEED])


def test_obstacle_dead_ahead_is_passed_on_the_right_and_an_offset_one_on_its_near_side():
    ahead = np.array([[0.8, 0.0, 0.1]])  # surface 0.7 m away
    assert bias([0, 0], [0.5, 0], obs=ahead)[1] < 0
    left_of_path = np.array([[0.8, 0.1, 0.1]])  # the reference already passes it on its right
    assert bias([0, 0], [0.5, 0], obs=left_of_path)[1] < 0
    right_of_path = np.array([[0.8, -0.1, 0.1]])
    assert bias([0, 0], [0.5, 0], obs=right_of_path)[1] > 0
    np.testing.assert_array_equal(bias([0, 0], [0.5, 0], obs=ahead, o_range=None), 0.0)
    far = np.array([[0.8 + O_RANGE, 0.0, 0.1]])
    np.testing.assert_array_equal(bias([0, 0], [0.5, 0], obs=far), 0.0)


def test_biases_add_and_are_clipped_to_the_speed():
    b = bias([0, 0], [0.5, 0], [[D_TH, 0.0], [D_TH * 0.8, -D_TH * 0.6]], [[0, 0], [0, 0]])
    assert np.hypot(*b) == pytest.approx(SPEED)


def test_offset_integrates_the_bias_then_returns_at_its_rate_and_is_bounded():
    off = ReferenceOffset(SPEED, return_mps=0.15, max_offset_m=0.5)
    for _ in range(100):  # 1 s of full bias
        off.step(np.array([0.0, -SPEED]), 0.01)
    np.testing.assert_allclose(off.offset, [0.0, -0.25])
    for _ in range(100):
        off.step(np.zeros(2), 0.01)
    np.testing.assert_allclose(off.offset, [0.0, -0.10], atol=1e-9)  # 0.15 m/s back
    for _ in range(100):
        off.step(np.zeros(2), 0.01)
    np.testing.assert_array_equal(off.offset, 0.0)  # never past zero
    for _ in range(400):
        off.step(np.array([SPEED, 0.0]), 0.01)
    assert np.hypot(*off.offset) == pytest.approx(0.5)
    off.step(np.array([np.nan, 0.0]), 0.01)
    assert np.isfinite(off.offset).all()


def test_approach_a_robot_walking_back_to_its_goal_is_bent_round_a_neighbour_standing_in_the_way():
    """deadlock.approach: a robot whose plan stands still at its goal, 1.3 m from it, with a
    neighbour standing between (team seed 4 blind: robot 1 pressed 0.65 m from robot 2 for 10 s,
    no bend since its reference velocity was zero) takes its walk-back velocity as the
    reference's, and is bent; off, or at its goal, or while the plan moves: the reference's."""
    from quadflock.agent.locomotion import LocomotionController
    from quadflock.common import a1
    from quadflock.common.config import AgentCfg, load_robot

    base = load_robot("a1")
    robot, on = (base.model_copy(update={"deadlock": base.deadlock.model_copy(update={"approach": v})})
                 for v in (False, True))
    start, goal = [0.0, 0.0, 0.0], [0.0, -1.3]
    plan = {k: LocomotionController(r, a1.srb_params(r), AgentCfg(id=1, start=start, goal=goal,
                                                                  velocity_reference=[0.0, 0.0])).planner
            for k, r in (("off", robot), ("on", on))}
    x0 = np.zeros(12)
    t = 30.0  # long after the (zero) command started: the reference stands at the start
    assert np.hypot(*plan["on"].command_ref.velocity_world(t)) < 1e-9
    v_on = plan["on"]._rule_velocity(t, x0)
    np.testing.assert_allclose(v_on, [0.0, -plan["on"].approach_speed])  # toward the goal, walking back
    np.testing.assert_array_equal(plan["off"]._rule_velocity(t, x0), [0.0, 0.0])
    nb, nbv = [[0.05, -0.65]], [[0.0, 0.0]]  # standing between the robot and its goal
    assert np.hypot(*bias(x0[:2], v_on, nb, nbv)) > 0.1 and not bias(x0[:2], [0.0, 0.0], nb, nbv).any()
    at_goal = x0.copy()
    at_goal[:2] = [0.0, -1.25]
    np.testing.assert_array_equal(plan["on"]._rule_velocity(t, at_goal), [0.0, 0.0])  # within ARRIVE_M / 2


def test_step_when_bent_a_standing_robot_whose_reference_is_bent_trots():
    """deadlock.step_when_bent: a robot standing at its goal whose reference the rule bends faster
    than a standing one (four agents seed 19: it leaned after the bent reference and tipped)
    trots; off, or bent slower than APPROACH_STILL_MPS, it stands."""
    from quadflock.agent.command import APPROACH_STILL_MPS
    from quadflock.agent.locomotion import LocomotionController
    from quadflock.common import a1
    from quadflock.common.config import AgentCfg, load_robot

    base = load_robot("a1")
    robot, on = (base.model_copy(update={"deadlock": base.deadlock.model_copy(update={"step_when_bent": v})})
                 for v in (False, True))
    plan = {k: LocomotionController(r, a1.srb_params(r), AgentCfg(id=1, start=[0.0, 0.0, 0.0], goal=[0.0, 0.0],
                                                                  velocity_reference=[0.0, 0.0])).planner
            for k, r in (("off", robot), ("on", on))}
    for p in plan.values():
        p._bias[:] = [0.0, -0.2]  # the rule bending the reference at 0.2 m/s
    assert plan["on"]._stepping_bent() and not plan["off"]._stepping_bent()
    plan["on"]._bias[:] = [0.0, -0.9 * APPROACH_STILL_MPS]
    assert not plan["on"]._stepping_bent()
