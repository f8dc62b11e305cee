"""Blind locomotion (``perception.terrain: blind``, issue 17 item 3): touch-down by contact,
footholds on the ground the feet stand on, no height map anywhere in the agent."""
from __future__ import annotations

import numpy as np
import pytest

from quadflock.agent import footsteps as fs
from quadflock.agent.gait import TouchDown, measured_schedule, stubbed, touchdown_step, touching, trot
from quadflock.agent.locomotion import LocomotionController, known_terrain
from quadflock.agent.state import Measurement, measure
from quadflock.agent.swing import LATE_DEPTH_M, LATE_SPEED_MPS, STUB_LIFT_M, SwingLegs, late_extension
from quadflock.common import a1
from quadflock.common.config import CONFIG_DIR, AgentCfg, load_robot, load_scenario

ROBOT = load_robot("a1")
BLIND = ROBOT.model_copy(update={"perception": ROBOT.perception.model_copy(update={"terrain": "blind"})})
F = np.array([False, False, False, False])


# ------------------------------------------------------------------ touch-down by contact
def test_early_touchdown_only_after_half_the_swing_and_latched():
    swing = F.copy()
    touch = np.array([True, False, False, False])
    assert not touchdown_step(F, swing, np.full(4, 0.3), touch)[0]  # brushing early in the swing: still up
    down = touchdown_step(F, swing, np.full(4, 0.6), touch)
    assert down[0] and not down[1:].any()
    assert touchdown_step(down, swing, np.full(4, 0.7), F)[0]  # latched without contact
    assert not touchdown_step(np.ones(4, bool), swing, np.zeros(4), np.ones(4, bool)).any()  # lift-off


def test_late_touchdown_waits_for_contact_then_stays():
    stance = np.ones(4, bool)
    down = touchdown_step(F, stance, np.full(4, 0.2), F)
    assert not down.any()
    down = touchdown_step(down, stance, np.full(4, 0.3), np.array([False, True, False, False]))
    assert down.tolist() == [False, True, False, False]
    assert touchdown_step(down, stance, np.full(4, 0.4), F).tolist() == [False, True, False, False]


def test_touching_uses_the_force_threshold_or_the_contact_flag():
    assert touching([True, False, True, False]).tolist() == [True, False, True, False]
    assert touching([True] * 4, [0.5, 4.9, 5.1, 60.0]).tolist() == [False, False, True, True]


def test_touchdown_state_records_the_scheduled_touchdown_and_never_empties_the_support():
    td = TouchDown()
    assert td.down.all() and not td.late().any()  # a robot starts standing
    stance = np.array([False, True, True, False])
    td.update(0.0, stance, np.zeros(4), np.ones(4, bool))
    assert td.down.tolist() == stance.tolist()
    td.update(0.18, ~stance, np.zeros(4), F)  # FL, RR scheduled down, no contact yet: late
    assert td.late().tolist() == [True, False, False, True]
    assert td.since[0] == td.since[3] == 0.18
    assert td.support().tolist() == [True, False, False, True]  # nothing down: the schedule's set
    td.update(0.19, ~stance, np.full(4, 0.05), np.array([True, False, False, False]))
    assert td.support().tolist() == [True, False, False, False]


def test_measured_schedule_early_leg_in_contact_until_its_stance_late_leg_no_force_at_knot_0():
    g = trot(0.18)
    contacts = g.schedule(0.28, 10, 0.01)  # FL, RR swing (phase 0.78), FR, RL stance
    stance = contacts[0]
    same_feet, same_force = measured_schedule(contacts, stance, stance)
    assert (same_feet == contacts).all() and (same_force == contacts).all()  # down == schedule: unchanged
    down = stance.copy()
    down[0] = True  # FL touched early
    down[1] = False  # FR scheduled stance, not down
    feet, force = measured_schedule(contacts, stance, down)
    k = int(np.argmax(contacts[:, 0]))
    assert k > 0 and feet[:k + 1, 0].all() and (feet[:, 3] == contacts[:, 3]).all()
    assert (feet[:, 1] == contacts[:, 1]).all()  # where FR stands: unchanged
    assert not force[0, 1] and (force[1:, 1] == contacts[1:, 1]).all() and (force[:, [0, 2, 3]] == feet[:, [0, 2, 3]]).all()


def test_support_hold_keeps_lifting_legs_down_while_a_stance_leg_is_late():
    """gait.support_hold_frac: at a trot's switch with FL, RR late, FR, RL (still pressed) stay
    down until both are down or hold_frac of their swing has passed; no late leg: no hold."""
    new = np.array([True, False, False, True])
    old_down = ~new
    touch_old = ~new
    held = touchdown_step(old_down, new, np.full(4, 0.1), touch_old, hold_frac=0.25)
    assert held.tolist() == [False, True, True, False]
    assert not touchdown_step(old_down, new, np.full(4, 0.1), touch_old, hold_frac=0.0).any()  # off: lift
    assert not touchdown_step(old_down, new, np.full(4, 0.3), touch_old, hold_frac=0.25).any()  # past the hold
    lifted = np.array([False, True, True, False]) & ~touch_old  # a held leg that no longer touches lifts
    assert not touchdown_step(old_down, new, np.full(4, 0.1), lifted, hold_frac=0.25).any()
    one = touchdown_step(held, new, np.full(4, 0.12), np.array([True, True, True, False]), hold_frac=0.25)
    assert one.tolist() == [True, True, True, False]  # FL down, RR still late: FR, RL held
    both = touchdown_step(one, new, np.full(4, 0.13), np.ones(4, bool), hold_frac=0.25)
    assert both.tolist() == new.tolist()  # RR down: FR, RL lift at once
    td = TouchDown(hold_frac=0.25)
    td.update(0.0, ~new, np.zeros(4), np.ones(4, bool))
    td.update(0.18, new, np.full(4, 0.05), touch_old)
    assert td.held().tolist() == [False, True, True, False] and td.late().tolist() == new.tolist()
    assert td.support().tolist() == [False, True, True, False]


def test_measured_schedule_held_legs_in_contact_at_knot_0_only():
    g = trot(0.18)
    contacts = g.schedule(0.185, 10, 0.01)  # FL, RR just entered stance, FR, RL just began their swing
    stance = contacts[0]
    held = ~stance
    down = held.copy()  # FL, RR late, FR, RL held
    feet, force = measured_schedule(contacts, stance, down, held)
    assert feet[0, held].all() and force[0, held].all()
    assert (feet[1:, held] == contacts[1:, held]).all()  # then their swing, as scheduled
    assert not force[0, stance].any()  # the late legs: no force at knot 0


def test_swing_after_a_support_hold_starts_at_the_foot_and_lands_on_time():
    """A leg held to 20 % of its swing lifts from where it stands (no jump in its reference) and
    swings to its foothold in the time left; without a hold the swing is as before."""
    sw, ref = SwingLegs(0.08, 0.18), SwingLegs(0.08, 0.18)
    feet = np.array([[0.2, 0.1, 0.02], [0.2, -0.1, 0.02], [-0.2, 0.1, 0.02], [-0.2, -0.1, 0.02]])
    holds = feet + [0.1, 0.0, 0.0]
    swing = np.array([True, False, False, True])
    held = swing.copy()
    for p in (0.0, 0.1, 0.2):
        sw.update(~swing, np.full(4, p), feet, holds, held)
        ref.update(~swing, np.full(4, p), feet, holds)
    pos, vel, _ = sw.update(~swing, np.full(4, 0.2), feet, holds, F)
    assert pos[0] == pytest.approx(feet[0]) and vel[0] == pytest.approx(np.zeros(3), abs=1e-12)
    assert sw.update(~swing, np.full(4, 0.6), feet, holds, F)[0][0, 2] > feet[0, 2] + 0.05  # near its apex
    assert sw.update(~swing, np.ones(4), feet, holds, F)[0][0] == pytest.approx(holds[0])
    assert ref.update(~swing, np.full(4, 0.5), feet, holds)[0][0, 2] == pytest.approx(0.02 + 0.08)  # unheld: as before


# ------------------------------------------------------------------ late feet keep descending
def test_late_extension_bounded_depth_and_speed_continuous():
    assert late_extension(0.0) == (0.0, 0.0, pytest.approx(LATE_SPEED_MPS / 0.02))
    taus = np.linspace(0.0, 0.5, 5001)
    d = np.array([late_extension(t)[0] for t in taus])
    v = np.array([late_extension(t)[1] for t in taus])
    assert d.max() == pytest.approx(LATE_DEPTH_M) and (np.diff(d) >= 0).all()
    assert v.max() <= LATE_SPEED_MPS + 1e-12 and np.abs(np.diff(d)).max() <= LATE_SPEED_MPS * 1e-4 + 1e-12
    np.testing.assert_allclose(np.gradient(d, taus)[50:1000], v[50:1000], atol=0.02)
    assert late_extension(1.0) == (LATE_DEPTH_M, 0.0, 0.0)


def test_swing_extends_a_late_foot_down_from_its_last_target():
    sw = SwingLegs(0.08, 0.18)
    feet = np.array([[0.2, 0.1, 0.02], [0.2, -0.1, 0.02], [-0.2, 0.1, 0.02], [-0.2, -0.1, 0.02]])
    holds = feet + [0.05, 0.0, 0.0]
    swing = np.array([True, False, False, True])  # FL, RR in stance; FR, RL swing
    sw.update(swing, np.zeros(4), feet, holds)
    sw.update(swing, np.full(4, 0.99), feet, holds)
    sw.update(np.ones(4, bool), np.zeros(4), feet + [0, 0, 0.03], holds + 1.0)  # now stance: holds are the next ones
    late = np.array([False, True, False, False])
    sw.extend_late(late, np.full(4, 0.1))
    d, v, _ = late_extension(0.1)
    np.testing.assert_allclose(sw.pos[1], holds[1] - [0, 0, d])
    np.testing.assert_allclose(sw.vel[1], [0, 0, -v])
    np.testing.assert_allclose(sw.pos[2], feet[2] + [0, 0, 0.03])  # not late: the measured foot


# ------------------------------------------------------------------ footholds without a map
def test_footholds_on_the_ground_level_are_not_levelled():
    params = fs.FootholdParams(edge_search_m=0.08)
    hips = np.array([[0.18, 0.13], [0.18, -0.13], [-0.18, 0.13], [-0.18, -0.13]])
    args = (np.zeros(2), 0.0, np.array([0.5, 0.0]), np.array([0.4, 0.0]), 0.0, hips, np.full(4, 0.05), 0.18, 0.3)
    flat = fs.footholds(*args, params=params, terrain=fs.flat)
    up = fs.footholds(*args, params=params, terrain=fs.GroundLevel(0.037))
    np.testing.assert_allclose(up[:, :2], flat[:, :2])
    np.testing.assert_allclose(up[:, 2], 0.037 + params.foot_radius)


def test_blind_agent_never_reads_the_height_map(monkeypatch):
    from quadflock.agent import main
    from quadflock.common import terrain

    def no_map(*_a, **_k):
        raise AssertionError("blind: the agent read the scenario's height map")

    monkeypatch.setattr(terrain, "height_map", no_map)
    scn = load_scenario(CONFIG_DIR / "scenarios" / "walk_rough.yaml")
    assert known_terrain(scn, BLIND) is fs.flat
    with pytest.raises(AssertionError):
        known_terrain(scn, ROBOT)  # map: it does
    core = main.make_core(1, scn, BLIND)
    ctl = core.controller
    assert ctl.planner.terrain is None and ctl.planner.blind
    for k in range(30):  # the plan and command halves walk on without it
        m = _measurement(0.01 * (k + 1), np.full(4, 40.0))
        ctl.plan(m)
        assert np.isfinite(ctl.command(m).tau).all()


# ------------------------------------------------------------------ the WBC's stance set follows contact
def _measurement(t: float, force) -> Measurement:
    q = a1.stand_q(ROBOT)
    return Measurement(tick=int(round(t * 1e3)), t=t, q=q[7:].copy(), dq=np.zeros(12),
                       foot_contact=np.asarray(force) > 1.0, base_pos=q[:3].copy(),
                       base_quat=np.array([1.0, 0, 0, 0]), base_vel=np.zeros(3), base_omega=np.zeros(3),
                       x=np.r_[q[:3], np.zeros(9)], foot_force=np.asarray(force, float))


def _tick(ctl, k: int, force) -> None:
    """Tick k (1 ms) as the runtime runs it: the plan on a 10 ms boundary first, then the command."""
    m = _measurement(k * 1e-3, force)
    if k % 10 == 0:
        ctl.plan(m)
    assert np.isfinite(ctl.command(m).tau).all()


def _to_fl_touchdown(ctl) -> int:
    """Ticks a trotting controller (all four feet loaded) to FL's swing and through it with FL and
    RR unloaded, up to FL's scheduled touch-down; returns that tick."""
    load = np.full(4, 40.0)
    k = 0
    while ctl.gait.active is not ctl.gait.trot:
        k += 1
        _tick(ctl, k, load)
        assert k < 2000
    while ctl.gait.leg_phase(k * 1e-3)[0][0]:  # to FL's swing ...
        k += 1
        _tick(ctl, k, load)
    while not ctl.gait.leg_phase(k * 1e-3)[0][0]:  # ... and its scheduled touch-down, FL, RR unloaded
        k += 1
        _tick(ctl, k, [0.0, 40.0, 40.0, 0.0])
    return k


def test_blind_wbc_early_foot_is_stance_late_foot_is_not_and_descends():
    srb = a1.srb_params(BLIND)
    ctl = LocomotionController(BLIND, srb, AgentCfg(id=1, start=[0.0, 0.0, 0.0], velocity_reference=[0.5, 0.0]))
    load = np.array([40.0, 40.0, 40.0, 40.0])
    k = 0
    while ctl.gait.active is not ctl.gait.trot:  # standing until the command starts the trot
        k += 1
        _tick(ctl, k, load)
        assert k < 2000
    swing = ~ctl.gait.leg_phase(k * 1e-3)[0]
    assert swing.tolist() == [True, False, False, True]  # FL, RR lift first
    while ctl.gait.leg_phase(k * 1e-3)[1][0] < 0.45:  # the first half of the swing: FL, RR unloaded
        k += 1
        _tick(ctl, k, np.where(swing, 0.0, 40.0))
        assert ctl.wbc.last.contact.tolist() == [False, True, True, False]
    brush = np.where(swing, 0.0, 40.0)
    brush[0] = 20.0
    _tick(ctl, k + 1, brush)  # FL presses before half its swing: still a swing foot
    assert ctl.wbc.last.contact.tolist() == [False, True, True, False]
    k += 1
    while ctl.gait.leg_phase(k * 1e-3)[1][0] < 0.6:
        k += 1
        _tick(ctl, k, np.where(swing, 0.0, 40.0))
    _tick(ctl, k, brush)  # after 60 %, pressed where it lifted off, far short of its reference: a stub
    assert ctl.wbc.last.contact.tolist() == [False, True, True, False]
    assert ctl.swing.extra[0] == STUB_LIFT_M and ctl.swing.extra[3] == 0.0  # retracted: its apex raised
    measured = ctl.wbc.foot_positions

    def at_reference(q):  # FL where its reference is (it followed it)
        feet = measured(q)
        feet[0] = ctl.swing.pos[0]
        return feet

    ctl.wbc.foot_positions = at_reference
    k += 1
    _tick(ctl, k, brush)  # pressed at its reference: an early touch-down
    ctl.wbc.foot_positions = measured
    assert ctl.wbc.last.contact.tolist() == [True, True, True, False]
    k += 1
    _tick(ctl, k, np.where(swing, 0.0, 40.0))  # it stays down
    assert ctl.wbc.last.contact.tolist() == [True, True, True, False]
    while not ctl.gait.leg_phase(k * 1e-3)[0][3]:  # to RR's scheduled touch-down
        k += 1
        _tick(ctl, k, [40.0, 0.0, 0.0, 0.0])
    t_td = k * 1e-3
    for _ in range(30):  # RR scheduled stance, no contact: late, no support, below its target
        k += 1
        _tick(ctl, k, [40.0, 40.0, 40.0, 0.0])
        assert ctl.wbc.last.contact.tolist() == [True, False, False, False] or ctl.gait.leg_phase(k * 1e-3)[0][1]
    assert ctl.wbc.last.contact.tolist() == [True, False, False, False]  # FR, RL in swing now
    d, v, _ = late_extension(k * 1e-3 - t_td)
    assert d > 0.005
    np.testing.assert_allclose(ctl._ref.foot_pos[3], ctl.swing.target[3] - [0, 0, d], atol=1e-9)
    assert ctl._ref.foot_vel[3, 2] == pytest.approx(-v)
    k += 1
    _tick(ctl, k, [40.0, 0.0, 0.0, 30.0])  # RR lands
    assert ctl.wbc.last.contact.tolist() == [True, False, False, True]


def test_measure_carries_the_foot_forces():
    from types import SimpleNamespace as NS

    ls = NS(tick=3, sim_time=0.003, q=np.zeros(12), dq=np.zeros(12), foot_contact=np.ones(4, bool),
            foot_force=np.array([1.0, 2.0, 3.0, 4.0]))
    od = NS(position=np.zeros(3), orientation=np.array([1.0, 0, 0, 0]), linear_velocity=np.zeros(3),
            angular_velocity=np.zeros(3))
    m = measure(ls, od, np.zeros(3))
    assert m.foot_force.tolist() == [1.0, 2.0, 3.0, 4.0]
    import pickle

    assert pickle.loads(pickle.dumps(m)).foot_force.tolist() == [1.0, 2.0, 3.0, 4.0]


def test_a_late_foot_held_above_its_reference_counts_as_down():
    from quadflock.agent.gait import BLOCKED_M, blocked

    late = np.array([True, True, False, False])
    feet = np.array([0.03, 0.03, 0.05, 0.05])
    ref = np.array([0.03 - BLOCKED_M - 1e-3, 0.03 - BLOCKED_M + 1e-3, 0.0, 0.0])
    assert blocked(late, feet, ref).tolist() == [True, False, False, False]  # not late: never
    f3, r3 = np.zeros((4, 3)), np.zeros((4, 3))
    f3[:, 2], r3[:, 2] = feet, ref
    assert blocked(late, f3, r3).tolist() == [True, False, False, False]


def test_the_planner_reads_a_blocked_late_foot_as_down_as_the_wbc_does():
    """A late foot stalled above its descending reference (the last plan's foothold, late_extension
    lower since its scheduled touch-down) is down for the NMPC too (team seed 5 blind: FL's calf on
    a block's edge, no force at the foot, the NMPC gave it none and the trunk rolled over)."""
    from quadflock.agent.gait import BLOCKED_M

    pl = LocomotionController(BLIND, a1.srb_params(BLIND), AgentCfg(id=1, start=[0.0, 0.0, 0.0],
                                                                    velocity_reference=[0.5, 0.0])).planner
    new = np.array([True, False, False, True])
    pl.touch.update(0.0, ~new, np.zeros(4), np.ones(4, bool))
    pl.touch.update(0.18, new, np.zeros(4), ~new)  # FL, RR scheduled down, not pressed: late
    pl._holds = np.zeros((4, 3))
    pl._holds[:, 2] = 0.04
    d = late_extension(0.05)[0]
    feet = np.zeros((4, 3))
    feet[:, 2] = 0.04 - d  # on their references 50 ms after the scheduled touch-down ...
    feet[0, 2] += BLOCKED_M + 1e-3  # ... but FL held up above its reference
    assert pl._blocked(0.23, feet).tolist() == [True, False, False, False]
    feet[0, 2] -= 2e-3
    assert not pl._blocked(0.23, feet).any()


# ------------------------------------------------------------------ stubbed swing feet
def test_stubbed_is_a_pressed_swing_foot_off_its_reference():
    ref = np.array([[0.1, 0.0, 0.12], [0.1, 0.0, 0.05], [0.1, 0.0, 0.05], [0.1, 0.0, 0.05]])
    feet = np.array([[0.1, 0.0, 0.04],   # jammed low under its reference (intersect: 4 cm vs 12 cm)
                     [0.05, 0.0, 0.05],  # 5 cm short horizontally
                     [0.11, 0.0, 0.04],  # pressed at its reference: a touch-down
                     [0.1, 0.0, 0.04]])  # stance: never a stub
    swing = np.array([True, True, True, False])
    assert stubbed(swing, np.ones(4, bool), feet, ref).tolist() == [True, True, False, False]
    assert not stubbed(swing, F, feet, ref).any()  # not pressed: nothing


def test_retract_raises_this_swings_apex_only():
    sw = SwingLegs(0.08, 0.18)
    feet = np.zeros((4, 3))
    holds = np.tile([0.15, 0.0, 0.0], (4, 1))
    swing = np.array([True, False, False, False])
    z = sw.update(~swing, np.full(4, 0.5), feet, holds)[0][0, 2]  # mid-swing: at the apex
    sw.retract(swing)
    assert sw.update(~swing, np.full(4, 0.5), feet, holds)[0][0, 2] == pytest.approx(z + STUB_LIFT_M)
    sw.update(np.ones(4, bool), np.zeros(4), feet, holds)  # touch-down, then a new swing
    assert sw.update(~swing, np.full(4, 0.5), feet, holds)[0][0, 2] == pytest.approx(z)


@pytest.mark.parametrize("touchdown,hold", [("schedule", 0.25), ("contact", 0.0), ("contact", 0.25)])
def test_on_the_map_gait_touchdown_decides_whether_a_late_foot_is_a_contact(touchdown, hold):
    """perception.terrain map with gait.touchdown: "schedule" (default) takes a scheduled stance
    foot as a contact at once; "contact" waits for it to touch, as blind does: no support in the
    WBC, no force for it at the NMPC's knot 0, and its swing keeps descending. With
    gait.support_hold_frac the legs lifting at its scheduled touch-down, still loaded, keep
    supporting while it is late."""
    robot = ROBOT.model_copy(update={"gait": ROBOT.gait.model_copy(update={"touchdown": touchdown,
                                                                           "support_hold_frac": hold})})
    assert robot.perception.terrain == "map"
    ctl = LocomotionController(robot, a1.srb_params(robot), AgentCfg(id=1, start=[0.0, 0.0, 0.0],
                                                                     velocity_reference=[0.5, 0.0]))
    k = _to_fl_touchdown(ctl)
    k += 1 + (-(k + 1)) % 10  # a plan tick
    m = _measurement(k * 1e-3, [0.0, 40.0, 40.0, 40.0])  # RR down, FL late
    ctl.plan(m)
    ctl.command(m)
    fz0 = ctl.packet.u[0].reshape(4, 3)[:, 2]
    # FR, RL lifted at FL's scheduled touch-down; RR is down
    if touchdown == "contact" and hold:
        assert ctl.wbc.last.contact.tolist() == [False, True, True, True]  # FL late: FR, RL held down
        assert fz0[0] == pytest.approx(0.0, abs=1e-6)
        assert ctl.planner.touch.held().tolist() == [False, True, True, False]
        assert fz0[1] + fz0[2] > 1.0  # the held legs may carry the trunk at knot 0 (and do)
    elif touchdown == "contact":
        assert ctl.wbc.last.contact.tolist() == [False, False, False, True]  # FL late: not a support yet
        assert fz0[0] == pytest.approx(0.0, abs=1e-6)  # and no force on it at knot 0
    else:
        assert ctl.wbc.last.contact.tolist() == [True, False, False, True]  # the schedule's: FL a contact already
        assert fz0[0] > 1.0


# ------------------------------------------------------------------ in MuJoCo (summary.json, as a user reads it)
def _blind_run(name: str, tmp_path, **changes):
    from quadflock.common.config import ScenarioConfig, parse
    from quadflock.ops.inprocess import run_inprocess

    base = load_scenario(CONFIG_DIR / "scenarios" / f"{name}.yaml").model_dump()
    base.update(changes)
    scn = parse(base, ScenarioConfig, name)
    return run_inprocess(scn, BLIND, None, record=False)


def _walked(s: dict, max_tilt: float) -> None:
    assert s["success"], s
    for a in s["agents"].values():
        assert a["reached"] and not a["fell"] and a["max_tilt_rad"] < max_tilt, a
    assert not [c for c in s["collisions"] if c["kind"] != "body-ground"], s["collisions"]  # a shin may brush a block


def test_blind_walks_the_first_3m_of_walk_rough(tmp_path):
    """Blind on 5 cm blocks (the first 3 m of walk_rough): reaches, no fall, the trunk level
    within 0.1 rad (0.02 measured; with gait.support_hold_frac 0, 0.17 rad, and the full walk 0.85)."""
    s = _blind_run("walk_rough", tmp_path, duration_s=8.0,
                   agents=[{"id": 1, "start": [0.0, 0.0, 0.0], "goal": [3.0, 0.0], "velocity_reference": [0.5, 0.0]}])
    _walked(s, 0.1)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["intersect", "walk_rough"])
def test_blind_scenarios_succeed(tmp_path, name):
    """issue 17: `quadflock run` of walk_rough and intersect blind succeed (135 s and 45 s)."""
    s = _blind_run(name, tmp_path)
    _walked(s, 0.5)
    if name == "intersect":
        assert s["min_robot_robot_distance_m"] >= s["d_th_m"]


def test_gait_pause_holds_every_phase_and_a_pending_stop():
    from quadflock.agent.gait import GaitScheduler

    g = GaitScheduler(0.18)
    g.pause(0.05)  # standing: nothing to hold
    assert g.state() == (False, 0.0, None)
    g.request("trot", 1.0)
    before = [x.copy() for x in g.leg_phase(1.3)]
    g.pause(0.02)
    for now, then in zip(g.leg_phase(1.32), before):
        np.testing.assert_allclose(now, then, atol=1e-9)  # the phase at t + dt is the one it had at t
    g.request("stand", 1.4)
    stop = g.state()[2]
    g.pause(0.03)
    assert g.state()[2] == pytest.approx(stop + 0.03)  # a stop still falls on a step boundary


@pytest.mark.parametrize("wait", [0.0, 0.02, 0.1])
def test_late_wait_holds_the_trot_clock_while_a_foot_is_late(wait):
    """gait.late_wait_s: at the trot's switch with FL and RR late (unloaded), the planner holds the
    trot's clock for every NMPC step that starts with a late foot, at most late_wait_s in all (the
    legs lifting stay early in their swing, inside the support hold); once no foot is late the
    clock runs again and the wait is reset. 0 (the default): the clock never stops. (Here the late
    feet count as down after ~40 ms: standing still above their descending reference, blocked.)"""
    robot = BLIND.model_copy(update={"gait": BLIND.gait.model_copy(update={"late_wait_s": wait})})
    ctl = LocomotionController(robot, a1.srb_params(robot), AgentCfg(id=1, start=[0.0, 0.0, 0.0],
                                                                     velocity_reference=[0.5, 0.0]))
    pl = ctl.planner
    k = _to_fl_touchdown(ctl)
    anchor = pl.gait.state()[1]
    late_steps = 0
    for _ in range(150):  # FL, RR unloaded for 150 ms; FR, RL pressed
        k += 1
        if k % 10 == 0 and pl.touch.late().any():
            late_steps += 1  # this step starts with a late foot
        _tick(ctl, k, [0.0, 40.0, 40.0, 0.0])
        if k % 10 == 0:
            assert ctl.gait.state() == pl.gait.state()  # the WBC mirrors the planner's clock with each plan
    held = pl.gait.state()[1] - anchor
    assert late_steps >= 3
    assert held == pytest.approx(min(late_steps * pl.ts, wait), abs=1e-9)
    assert pl._waited == 0.0  # no foot late any more: the wait is reset
