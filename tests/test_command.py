"""The agent's references: the planner's x_ref(t) with its held clock (agent/command.py)."""
from __future__ import annotations

import numpy as np
import pytest

from quadflock.agent.command import CommandReference, PlannedReference
from quadflock.common.config import RobotConfig, ScenarioConfig
from quadflock.planner import PlannerParams, plan_scenario

ROBOT = RobotConfig()


@pytest.fixture(scope="module")
def straight_plan():
    scn = ScenarioConfig.model_validate({"name": "straight", "duration_s": 30.0, "obstacles": [],
                                         "agents": [{"id": 1, "start": [0.0, 0.0, 0.0], "goal": [6.0, 0.0]}]})
    return plan_scenario(scn, ROBOT, speed=0.5, params=PlannerParams(resolution_m=0.1))


def _follow(plan, offset_xy, pace: float, t_end: float = 8.0, dt: float = 0.01,
            max_lead_m: float | None = 0.25) -> tuple[float, float]:
    """A robot that walks the plan at ``pace`` × its speed, displaced by ``offset_xy``; returns
    (t, the plan's clock) at ``t_end``."""
    ref = PlannedReference(plan, 1, 0.3, 0.0, max_lead_m=max_lead_m)
    x0 = np.zeros(12)
    for k in range(int(t_end / dt) + 1):
        t = k * dt
        p = plan.reference(1, pace * t, 1)[0, :2]
        x0[:2] = p + np.asarray(offset_xy)
        ref.horizon(t, x0, 10, 0.01)
    return t, ref._tau


def test_clock_runs_for_a_robot_beside_the_path(straight_plan):
    """0.3 m sideways (yielding to an obstacle) but keeping pace: the reference keeps running
    (the plain distance would have frozen the clock for good at 0.25 m)."""
    t, tau = _follow(straight_plan, (0.0, 0.3), pace=1.0)
    assert tau == pytest.approx(t, abs=0.02)


def test_clock_holds_for_a_robot_that_falls_behind(straight_plan):
    """At half pace the plan's clock waits: the reference never leads by more than max_lead_m along the path."""
    ref = PlannedReference(straight_plan, 1, 0.3, 0.0)
    t, tau = _follow(straight_plan, (0.0, 0.0), pace=0.5)
    assert tau < 0.6 * t
    x0 = np.zeros(12)
    x0[:2] = straight_plan.reference(1, 0.5 * t, 1)[0, :2]
    lead = ref.lead(tau, x0)
    assert lead <= ref.max_lead_m + 0.5 * 0.01 + 1e-9


def test_finished_once_the_plans_clock_reaches_its_end_wherever_the_robot_is(straight_plan):
    """``finished`` (what deadlock.closing=own_after_plan reads): false while the plan's clock
    runs, true from its end on, also for a robot pushed off its goal (then ``active`` again)."""
    ref = PlannedReference(straight_plan, 1, 0.3, 0.0, max_lead_m=None)
    end = straight_plan.end_time(1)
    x0 = np.zeros(12)
    ref.horizon(0.0, x0, 10, 0.01)
    assert not ref.finished(0.0)
    x0[:2] = straight_plan.reference(1, end, 1)[0, :2] + np.array([0.0, 0.5])  # pushed 0.5 m aside
    ref.horizon(end + 1.0, x0, 10, 0.01)
    assert ref.finished(end + 1.0) and ref.active(end + 1.0)


def test_a_velocity_command_is_finished_at_its_goal_or_when_it_commands_nothing():
    walk = CommandReference(np.array([0.5, 0.0]), 0.0, 0.0, 0.3, goal=np.array([2.0, 0.0]))
    assert not walk.finished(1.0)
    walk._done = True  # what horizon() sets at the goal
    assert walk.finished(1.0)
    assert CommandReference(np.zeros(2), 0.0, 0.0, 0.3).finished(0.0)


def test_no_hold_without_max_lead(straight_plan):
    """reference.max_lead_m None (the paper's x_ref(t)): at half pace the plan's clock runs on
    with the wall clock; the config's value reaches the reference the locomotion builds."""
    t, tau = _follow(straight_plan, (0.0, 0.0), pace=0.5, max_lead_m=None)
    assert tau == pytest.approx(t, abs=1e-9)
    assert RobotConfig().reference.max_lead_m == 0.25


def test_command_reference_anchor_slides_only_with_max_lead():
    """A velocity command (CommandReference): a robot standing still while commanded at 0.4 m/s
    is led by at most max_lead_m along the line; with None the reference runs away from it."""
    from quadflock.agent.command import CommandReference
    from quadflock.common.config import AgentCfg

    agent = AgentCfg(id=1, start=[0.0, 0.0, 0.0], velocity_reference=[0.4, 0.0], command_start_s=0.0)
    leads = {}
    for lead in (0.25, None):
        c = CommandReference.from_agent(agent, 0.3, lead)
        for k in range(500):
            ref = c.horizon(k * 0.01, np.zeros(12), 10, 0.01)
        leads[lead] = float(ref[0, 0])
    assert leads[0.25] == pytest.approx(0.25, abs=1e-6)
    assert leads[None] > 1.0


def test_command_reference_yaw_anchor_turns_back_only_with_max_lead_yaw():
    """A yaw-rate command (0.5 rad/s) to a robot that does not turn: its reference yaw leads by at
    most reference.max_lead_yaw_rad; with None it runs on (2.5 rad after 5 s)."""
    from quadflock.agent.command import CommandReference
    from quadflock.common.config import AgentCfg

    agent = AgentCfg(id=1, start=[0.0, 0.0, 0.0], velocity_reference=[0.0, 0.0], yaw_rate_reference=0.5,
                     command_start_s=0.0)
    assert RobotConfig().reference.max_lead_yaw_rad == 0.35
    yaws = {}
    for lead in (0.35, None):
        c = CommandReference.from_agent(agent, 0.3, 0.25, lead)
        for k in range(500):
            ref = c.horizon(k * 0.01, np.zeros(12), 10, 0.01)
        yaws[lead] = float(ref[0, 8])
    assert yaws[0.35] == pytest.approx(0.35, abs=1e-6)
    assert yaws[None] == pytest.approx(0.5 * 4.99 - 0.25, abs=0.02)  # the 1 s ramp at 0.5 rad/s^2 costs 0.25 rad


def test_lead_is_along_the_tangent(straight_plan):
    ref = PlannedReference(straight_plan, 1, 0.3, 0.0)
    tau = 4.0
    p = straight_plan.reference(1, tau, 1)[0, :2]
    x0 = np.zeros(12)
    x0[:2] = p + (-0.1, 0.7)  # 0.1 m behind, 0.7 m beside
    assert ref.lead(tau, x0) == pytest.approx(0.1, abs=1e-6)


def test_approach_walks_back_to_a_standing_reference():
    """command.approach: a still reference 0.4 m away becomes a ramp from the robot to it at
    min(speed, gain d); a moving reference, or one within ARRIVE_M / 2 (``stop_m``; ARRIVE_M / 4 for a
    walking robot with reference.approach_to_stand), is left alone."""
    from quadflock.agent.command import ARRIVE_M, approach

    n, dt = 11, 0.01
    ref = np.zeros((n, 12))
    ref[:, 0:2] = [1.0, 2.0]
    x0 = np.zeros(12)
    x0[:2] = [0.6, 2.0]
    r = ref.copy()
    assert approach(r, x0, dt, speed=0.3, gain=1.0)
    np.testing.assert_allclose(r[:, 3], 0.3)  # min(0.3, 1.0 * 0.4)
    np.testing.assert_allclose(r[:, 0], 0.6 + 0.3 * dt * np.arange(n))
    np.testing.assert_allclose(r[:, 1], 2.0)
    near = ref.copy()
    x0[:2] = [1.0 - 0.4 * ARRIVE_M, 2.0]
    assert not approach(near, x0, dt, speed=0.3) and np.array_equal(near, ref)
    # reference.approach_to_stand: a walking robot is brought on to within 0.25 ARRIVE_M, where its gait stops
    assert approach(near, x0, dt, speed=0.3, stop_m=0.25 * ARRIVE_M)
    np.testing.assert_allclose(near[:, 3], 0.4 * ARRIVE_M)  # gain d: it slows as it arrives
    near = ref.copy()
    x0[:2] = [1.0 - 0.2 * ARRIVE_M, 2.0]
    assert not approach(near, x0, dt, speed=0.3, stop_m=0.25 * ARRIVE_M) and np.array_equal(near, ref)
    moving = ref.copy()
    moving[:, 3] = 0.4
    x0[:2] = [0.0, 0.0]
    assert not approach(moving, x0, dt, speed=0.3)
    slow = ref.copy()
    x0[:2] = [1.0, 1.85]  # 0.15 m: speed gain * d = 0.15 m/s, never past the target
    assert approach(slow, x0, 0.5, speed=0.3)
    np.testing.assert_allclose(slow[-1, 0:2], [1.0, 2.0])
    assert np.all(slow[2:, 4] == 0.0) and slow[0, 4] == pytest.approx(0.15)


@pytest.mark.parametrize("still_s", [None, 0.0, 0.5])
def test_a_held_clocks_horizon_runs_on_or_stands_still(straight_plan, still_s):
    """A robot standing still 1 m into the plan: once the clock is held, ``held_still_s=None``
    (today's) runs the horizon on from the held point at the plan's speed; a number stands it there
    at rest, with velocity_world and yaw_rate 0, once the clock has been held that long, until the
    robot catches up and the clock runs again."""
    ref = PlannedReference(straight_plan, 1, 0.3, 0.0, held_still_s=still_s)
    x0 = np.zeros(12)
    x0[:2] = straight_plan.reference(1, 2.0, 1)[0, :2]  # where the plan is at 2 s
    held_at = None
    for k in range(301):  # the plan's clock starts at 2 s: 3 s with the robot standing there
        t = 2.0 + 0.01 * k
        tau = ref._tau
        h = ref.horizon(t, x0, 10, 0.01)
        if held_at is None and tau is not None and ref._tau == tau:
            held_at = t
        if still_s is not None and held_at is not None:
            assert ref._still_now == (t - held_at >= still_s - 1e-9), t
    assert ref._tau < 2.0 + 1.0 and held_at is not None
    if still_s is None:
        assert h[-1, 0] - h[0, 0] == pytest.approx(0.5 * 0.1, rel=0.05) and h[0, 3] == pytest.approx(0.5, rel=0.05)
        assert ref.velocity_world(5.0)[0] == pytest.approx(0.5, rel=0.05)
    else:
        assert np.all(h[:, 0] == h[0, 0]) and np.all(h[:, 3:6] == 0.0) and np.all(h[:, 9:12] == 0.0)
        assert h[0, 0] - x0[0] == pytest.approx(ref.max_lead_m, abs=0.01)
        assert np.all(ref.velocity_world(5.0) == 0.0) and ref.yaw_rate(5.0) == 0.0
    x0[:2] = h[0, :2]  # the robot catches up: the clock runs, the horizon moves on again
    h = ref.horizon(5.01, x0, 10, 0.01)
    assert not ref._still_now and h[-1, 0] > h[0, 0] and ref.velocity_world(5.01)[0] > 0.4


def test_a_held_clock_stands_still_only_where_blocked(straight_plan):
    """``held_still_block_m``: a held clock stands the horizon still only while a barrier ahead of
    the robot (along the plan's direction) is within that of active: a neighbour 0.65 m ahead (h =
    0.05 m at d_th 0.6) stands it; the same neighbour behind, or 1 m ahead (h = 0.4 m), or none,
    leaves the horizon running on at the plan's speed."""
    x0 = np.zeros(12)
    x0[:2] = straight_plan.reference(1, 2.0, 1)[0, :2]
    v = straight_plan.reference(1, 2.0, 1)[0, 3:5]
    fwd = v / np.hypot(*v)

    def still_after(obstructions) -> bool:
        ref = PlannedReference(straight_plan, 1, 0.3, 0.0, held_still_s=0.0, held_still_block_m=0.1)
        for k in range(101):  # a robot standing 1 s while the plan runs on: its clock is held
            ref.obstructions = obstructions
            ref.horizon(2.0 + 0.01 * k, x0, 10, 0.01)
        return ref._still_now

    def at(d):
        return np.array([[*(x0[:2] + d * fwd), 0.6]])
    assert still_after(at(0.65))
    assert not still_after(at(-0.65))
    assert not still_after(at(1.0))
    assert not still_after(None) and not still_after(np.zeros((0, 3)))
    ref = PlannedReference(straight_plan, 1, 0.3, 0.0, held_still_s=0.0, held_still_block_m=0.1)
    ref.horizon(2.0, x0, 10, 0.01)
    ref.obstructions = np.vstack([at(1.0), at(0.62)])  # one of several is enough
    assert ref.blocked(x0)


def test_held_and_blocked_footholds_take_the_robots_own_velocity(straight_plan):
    """``held_footholds``: while the plan's clock is held and a barrier ahead is near active, the
    footholds' desired velocity is the robot's own; running, or held without a block, the plan's
    (the horizon itself runs on: held_still_s is None)."""
    x0 = np.zeros(12)
    x0[:2] = straight_plan.reference(1, 2.0, 1)[0, :2]
    x0[3:5] = [0.05, -0.02]
    v = straight_plan.reference(1, 2.0, 1)[0, 3:5]
    fwd = v / np.hypot(*v)
    ref = PlannedReference(straight_plan, 1, 0.3, 0.0, held_still_block_m=0.1, held_footholds=True)
    ref.obstructions = np.array([[*(x0[:2] + 0.65 * fwd), 0.6]])
    ref.horizon(2.0, x0, 10, 0.01)
    assert np.array_equal(ref.foothold_velocity(2.0, x0), ref.velocity_world(2.0))  # the clock runs
    for k in range(1, 101):
        h = ref.horizon(2.0 + 0.01 * k, x0, 10, 0.01)
    assert ref._held_since is not None and not ref._still_now and h[-1, 0] > h[0, 0]
    np.testing.assert_array_equal(ref.foothold_velocity(3.0, x0), [0.05, -0.02])
    ref.obstructions = np.zeros((0, 3))  # held, nothing ahead: the plan's
    assert np.array_equal(ref.foothold_velocity(3.0, x0), ref.velocity_world(3.0))
    off = PlannedReference(straight_plan, 1, 0.3, 0.0, held_still_block_m=0.1)
    off.obstructions = np.array([[*(x0[:2] + 0.65 * fwd), 0.6]])
    for k in range(101):
        off.horizon(2.0 + 0.01 * k, x0, 10, 0.01)
    assert np.array_equal(off.foothold_velocity(3.0, x0), off.velocity_world(3.0))


@pytest.mark.parametrize("radius", [None, 0.2])
def test_a_robot_hovering_short_of_its_goal_stands_where_it_arrived_only_with_arrive_stand(radius, straight_plan):
    """A robot that trots ~0.15 m short of its goal, slowly, after its command ended: with
    ``reference.arrive_stand_m`` the reference moves to where it is (no longer away: it stands)
    and stays there; without, the reference stays at the goal and the robot stays away (trots on
    the spot). Both for a velocity command and for a planned reference; one still walking fast
    past the goal does not settle."""
    goal = np.array([2.0, 0.0])
    cmd = CommandReference(np.array([0.5, 0.0]), 0.0, 0.0, 0.3, goal=goal, arrive_stand_m=radius)
    plan_ref = PlannedReference(straight_plan, 1, 0.3, 0.0, max_lead_m=None, arrive_stand_m=radius)
    end = straight_plan.end_time(1)
    plan_goal = straight_plan.reference(1, end, 1)[0, :2]
    x0 = np.zeros(12)
    t = 0.0
    while not cmd.finished(t):  # a robot on the command's reference until it is at the goal
        x0[:2] = cmd.horizon(t, x0, 10, 0.01)[0, :2]
        t += 0.01
    for ref, g, t0 in ((cmd, goal, t), (plan_ref, plan_goal, end + 1.0)):
        x0 = np.zeros(12)
        x0[:2] = g + np.array([-0.3, 0.0])
        x0[3] = 0.4  # walking in fast: no settling yet
        for k in range(3):
            ref.horizon(t0 + 0.01 * k, x0, 10, 0.01)
        x0[:2] = g + np.array([-0.15, 0.02])
        ref.horizon(t0 + 0.05, x0, 10, 0.01)
        assert ref._stand_xy is None  # fast: not arrived
        x0[3] = 0.05
        for k in range(3):
            h = ref.horizon(t0 + 0.1 + 0.01 * k, x0, 10, 0.01)
        if radius is None:
            np.testing.assert_allclose(h[-1, 0:2], g, atol=0.06)  # at (or settling into) the goal
            assert ref._stand_xy is None and ref.active(t0 + 0.2)  # away from it: trots on the spot
        else:
            np.testing.assert_allclose(h[:, 0:2], np.repeat(x0[None, :2], 11, axis=0))
            assert not ref.active(t0 + 0.2)
            pushed = x0.copy()
            pushed[:2] += [0.0, 0.12]  # pushed 0.12 m: walks back to where it stood, not to the goal
            h = ref.horizon(t0 + 0.3, pushed, 10, 0.01)
            np.testing.assert_allclose(h[0, 0:2], x0[:2])
            assert ref.active(t0 + 0.3)


def test_arrive_stand_is_bounded_by_the_goal_tolerance():
    from quadflock.common.config import ReferenceCfg
    with pytest.raises(ValueError, match="arrive_stand_m"):
        ReferenceCfg(arrive_stand_m=0.5)
    assert ReferenceCfg(arrive_stand_m=0.2).arrive_stand_m == 0.2


def test_arrived_robot_stands_only_while_no_neighbour_is_near():
    """``settle`` with ``crowded`` (a neighbour within deadlock.range_m): no stand point, and a kept
    one is given up (the reference back at the goal: a robot trotting on the spot can step aside)."""
    from quadflock.agent.command import settle
    goal = np.array([2.0, 0.0])
    x0 = np.zeros(12)
    x0[:2] = [1.85, 0.02]
    assert settle(None, x0, goal, 0.2, crowded=True) is None
    p = settle(None, x0, goal, 0.2)
    np.testing.assert_array_equal(p, x0[:2])
    assert settle(p, x0, goal, 0.2) is p and settle(p, x0, goal, 0.2, crowded=True) is None
