"""Locomotion in MuJoCo, lockstep: the SRB NMPC over the WBC walks, turns and rides out a push.

Checked the way a user would: summary.json and the MCAP log of real runs.
"""
from __future__ import annotations

import json
import subprocess
import sys
import uuid

import numpy as np
import pytest
import yaml

from quadflock.agent.locomotion import LocomotionController
from quadflock.agent.state import Measurement
from quadflock.common import a1
from quadflock.common.config import CONFIG_DIR, AgentCfg, ScenarioConfig, load_robot, load_scenario, parse
from quadflock.ops.inprocess import run_inprocess
from quadflock.ops.logs import odom_tracks

ROBOT = load_robot("a1")
NOMINAL = ROBOT.stand.nominal_height_m


def _run(scn: ScenarioConfig, tmp_path):
    out = tmp_path / scn.name
    summary = run_inprocess(scn, ROBOT, out)
    return summary, odom_tracks(out / "log.mcap")


def _scenario(name: str, **changes) -> ScenarioConfig:
    base = load_scenario(CONFIG_DIR / "scenarios" / f"{name}.yaml").model_dump()
    base.update(changes)
    return parse(base, ScenarioConfig, name)


def _ground(scn: ScenarioConfig):
    from quadflock.common.terrain import height_map

    return height_map(scn)


def _check_gait(d, scn, t_from=0.0):
    """Trunk height within 3 cm of nominal above the ground under it, |roll|, |pitch| < 0.15 rad."""
    hm = _ground(scn)
    m = d["t"] >= t_from
    # the ground under the robot: the mean terrain height at its four feet's nominal places
    q = a1.stand_q(ROBOT)
    hips = a1.foot_positions(a1.load_pinocchio(), q)[:, :2] - q[:2]
    ground = []
    for (x, y), yaw in zip(d["pos"][m, :2], d["rpy"][m, 2]):
        c, s_ = np.cos(yaw), np.sin(yaw)
        ground.append(np.mean([hm(x + c * hx - s_ * hy, y + s_ * hx + c * hy) for hx, hy in hips]))
    ground = np.array(ground)
    h = d["pos"][m, 2] - ground
    assert np.abs(h - NOMINAL).max() < 0.03, f"trunk height {h.min():.3f}..{h.max():.3f} m"
    assert np.abs(d["rpy"][:, 0]).max() < 0.15 and np.abs(d["rpy"][:, 1]).max() < 0.15, "tilt"


# slow (70 s: flat walking is the default suite's in test_velocity_tracking_steady_state and test_determinism's walk_flat; the 10 m walk is the long form)
@pytest.mark.slow
def test_walk_flat_10m(tmp_path):
    scn = _scenario("walk_flat")
    s, tracks = _run(scn, tmp_path)
    a = s["agents"]["1"]
    assert s["success"] and a["reached"] and not a["fell"], s
    d = tracks[1]
    assert d["pos"][-1, 0] > 9.7
    assert np.abs(d["pos"][:, 1]).max() < 0.3  # within 0.3 m of the straight line
    _check_gait(d, scn)
    walk = (d["t"] > 3.0) & (d["t"] < 19.0)
    assert abs(d["vel"][walk, 0].mean() - 0.5) < 0.05  # 0.5 m/s commanded, within 10 %
    assert a["nmpc_solve_ms"]["count"] >= 2000  # timing figures are the benchmarks' (quadflock bench nmpc)


def test_walk_rough_blocks(tmp_path):
    """The first 5 m of walk_rough (the scenario's 10 m walk is the benchmark's and the blind runs')."""
    scn = _scenario("walk_rough", duration_s=12.0, agents=[{"id": 1, "start": [0.0, 0.0, 0.0], "goal": [5.0, 0.0],
                                                           "velocity_reference": [0.5, 0.0]}])
    assert scn.terrain.type == "blocks" and scn.terrain.max_height_m == 0.05
    s, tracks = _run(scn, tmp_path)
    a = s["agents"]["1"]
    assert s["success"] and a["reached"] and not a["fell"], s
    # a shin may brush a block's edge ("body-ground"); the trunk never touches down
    assert not [c for c in s["collisions"] if c["kind"] != "body-ground"], s["collisions"]
    d = tracks[1]
    assert d["pos"][:, 2].max() > 0.3  # it did climb the blocks
    _check_gait(d, scn)


def test_push_mid_walk(tmp_path):
    """The push scenario's 60 N for 0.2 s, sideways, on a 3 m walk (it reaches by about 7.5 s)."""
    scn = _scenario("push", duration_s=9.0, agents=[{"id": 1, "start": [0.0, 0.0, 0.0], "goal": [3.0, 0.0],
                                                     "velocity_reference": [0.5, 0.0]}],
                    disturbances=[{**load_scenario(CONFIG_DIR / "scenarios" / "push.yaml").disturbances[0].model_dump(),
                                   "t": 3.5}])
    push = scn.disturbances[0]
    assert push.duration_s == 0.2 and abs(push.force[1]) >= 60.0
    s, tracks = _run(scn, tmp_path)
    a = s["agents"]["1"]
    assert s["success"] and a["reached"] and not a["fell"], s
    d = tracks[1]
    during = (d["t"] > push.t) & (d["t"] < push.t + 0.5)
    assert np.abs(d["vel"][during, 1]).max() > 0.1  # the push was felt


@pytest.mark.parametrize("cmd", [(0.0, 0.0, 0.0), (0.8, 0.0, 0.0), (0.0, 0.3, 0.0), (0.0, -0.3, 0.0),
                                 (0.0, 0.0, 0.5), (0.0, 0.0, -0.5)],
                         ids=["stand-still", "fwd0.8", "left0.3", "right0.3", "yaw+0.5", "yaw-0.5"])
def test_velocity_tracking_steady_state(tmp_path, cmd):
    vx, vy, wz = cmd
    scn = parse({"name": "vel", "duration_s": 4.0, "controller": "srb_nmpc",
                 "agents": [{"id": 1, "start": [0.0, 0.0, 0.0], "velocity_reference": [vx, vy],
                             "yaw_rate_reference": wz}]}, ScenarioConfig, "vel")
    s, tracks = _run(scn, tmp_path)
    assert s["success"] and not s["agents"]["1"]["fell"], s
    d = tracks[1]
    steady = d["t"] > 2.5  # ramps (0.5 m/s^2) are over by 2.1 s; 1.5 s (four trot cycles of 2 x 0.18 s) averaged
    v = d["vel"][steady, :2].mean(0)
    w = d["omega"][steady, 2].mean()
    for got, want in ((v[0], vx), (v[1], vy), (w, wz)):
        assert abs(got - want) <= 0.1 * abs(want) + 0.02, (cmd, v, w)
    _check_gait(d, scn)


def _measurement(nan_field: str | None) -> Measurement:
    q = a1.stand_q(ROBOT)
    fields = dict(tick=10, t=0.01, q=q[7:].copy(), dq=np.zeros(12), foot_contact=np.ones(4, bool),
                  base_pos=q[:3].copy(), base_quat=np.array([1.0, 0, 0, 0]), base_vel=np.zeros(3),
                  base_omega=np.zeros(3), x=np.r_[q[:3], np.zeros(9)])
    if nan_field:
        fields[nan_field] = fields[nan_field].astype(float)
        fields[nan_field][0] = np.nan
    return Measurement(**fields)


@pytest.mark.parametrize("field", ["q", "dq", "base_pos", "base_quat", "base_vel", "base_omega", "x"])
def test_nan_state_never_gives_a_non_finite_torque(field):
    srb = a1.srb_params(ROBOT)
    ctl = LocomotionController(ROBOT, srb, AgentCfg(id=1, start=[0.0, 0.0, 0.0], velocity_reference=[0.5, 0.0]))
    ctl.plan(_measurement(None))
    good = ctl.command(_measurement(None))
    assert np.isfinite(good.tau).all()
    bad = _measurement(field)
    plan = ctl.plan(bad)
    assert np.isfinite(plan.x).all() and np.isfinite(plan.u).all()
    cmd = ctl.command(bad)
    for v in (cmd.tau, cmd.q_des, cmd.dq_des, cmd.kp, cmd.kd):
        assert np.isfinite(v).all()
    assert (np.abs(cmd.tau) <= a1.torque_limits() + 1e-9).all()


@pytest.mark.zenoh
def test_walk_over_zenoh_multiprocess(tmp_path):
    """The default deployment: sim-host and agent as OS processes, two agent threads, over Zenoh."""
    scn = {"name": f"zwalk{uuid.uuid4().hex[:6]}", "duration_s": 4.0, "controller": "srb_nmpc",
           "agents": [{"id": 1, "start": [0.0, 0.0, 0.0], "velocity_reference": [0.5, 0.0]}]}
    path = tmp_path / "scn.yaml"
    path.write_text(yaml.safe_dump(scn))
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "quadflock.ops", "run", str(path), "--out", str(out), "-q"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    a = s["agents"]["1"]
    assert s["success"] and not a["fell"] and a["distance_traveled_m"] > 1.4, s
    assert s["deadline_misses"] == 0 and s["nmpc_solve_ms"]["median"] > 0
    d = odom_tracks(out / "log.mcap")[1]
    assert d["pos"][-1, 0] > 1.4 and np.abs(d["rpy"][:, :2]).max() < 0.15


def test_an_absurd_state_is_one_bounded_counted_wbc_fallback():
    """A finite but absurd base position (1e300) costs one bounded WBC tick (wbc.qp_max_iter_in,
    wbc.qp_time_budget_ms), counted in the controller's wbc_failures and the agent's status
    (AgentStatus.wbc_fallbacks); the next tick is solved again."""
    import time

    from quadflock.agent.runtime import AgentCore
    from quadflock.common import msgs

    # the bounds a realtime deployment sets (the defaults, 1500 inner iterations and no time budget, keep
    # lockstep runs exact; tests/test_wbc.py)
    robot = ROBOT.model_copy(update={"wbc": ROBOT.wbc.model_copy(update={"qp_max_iter_in": 200, "qp_time_budget_ms": 20.0})})
    srb = a1.srb_params(robot)
    ctl = LocomotionController(robot, srb, AgentCfg(id=1, start=[0.0, 0.0, 0.0], velocity_reference=[0.5, 0.0]))
    core = AgentCore(1, robot, ctl, srb.com_offset_body, ticks_per_step=10)
    ctl.plan(_measurement(None))
    ctl.command(_measurement(None))
    assert ctl.wbc_failures == 0
    bad = _measurement(None)
    bad.base_pos[0] = 1e300
    t0 = time.thread_time()  # CPU time: the bound is on work (wall time grew to 1.06 s on a loaded machine)
    cmd = ctl.command(bad)
    assert time.thread_time() - t0 < 1.0  # 0.13 s measured; 2.0 s before the bound
    assert np.isfinite(cmd.tau).all() and ctl.wbc_failures == 1
    ctl.command(_measurement(None))
    assert ctl.wbc_failures == 1 and ctl.wbc.last.ok
    assert msgs.decode(core.status(0.01), "AgentStatus").wbc_fallbacks == 1


def test_a_step_solved_without_the_acceleration_bound_is_counted_in_the_status(monkeypatch):
    """An NMPC answer solved without nmpc.accel_*_max_mps2 (Nmpc's release, the HOCBF first) travels
    as PlanPacket.accel_released to the agent's AgentStatus.nmpc_accel_releases."""
    import dataclasses

    from quadflock.agent.runtime import AgentCore
    from quadflock.common import msgs

    srb = a1.srb_params(ROBOT)
    ctl = LocomotionController(ROBOT, srb, AgentCfg(id=1, start=[0.0, 0.0, 0.0], velocity_reference=[0.5, 0.0]))
    core = AgentCore(1, ROBOT, ctl, srb.com_offset_body, ticks_per_step=10)
    core.plan(_measurement(None))
    assert msgs.decode(core.status(0.01), "AgentStatus").nmpc_accel_releases == 0
    solve = ctl.planner.nmpc.solve
    monkeypatch.setattr(ctl.planner.nmpc, "solve", lambda *a, **k: dataclasses.replace(solve(*a, **k), accel_released=True))
    core.plan(_measurement(None))
    core.plan(_measurement(None))
    assert msgs.decode(core.status(0.02), "AgentStatus").nmpc_accel_releases == 2


def test_a_plan_longer_than_its_step_is_counted_as_an_nmpc_overrun(monkeypatch):
    """A plan that takes longer than nmpc.ts_s (the step it plans) counts in AgentStatus.nmpc_overruns."""
    import time

    from quadflock.agent.runtime import AgentCore
    from quadflock.common import msgs

    srb = a1.srb_params(ROBOT)
    ctl = LocomotionController(ROBOT, srb, AgentCfg(id=1, start=[0.0, 0.0, 0.0], velocity_reference=[0.5, 0.0]))
    core = AgentCore(1, ROBOT, ctl, srb.com_offset_body, ticks_per_step=10)
    core.plan(_measurement(None))  # the first (cold) solve may itself overrun on a loaded machine
    n0 = msgs.decode(core.status(0.01), "AgentStatus").nmpc_overruns
    solve = ctl.planner.nmpc.solve

    def slow(*a, **k):
        time.sleep(1.5 * ROBOT.nmpc.ts_s)
        return solve(*a, **k)

    monkeypatch.setattr(ctl.planner.nmpc, "solve", slow)
    core.plan(_measurement(None))
    assert msgs.decode(core.status(0.02), "AgentStatus").nmpc_overruns == n0 + 1


def test_a_realtime_status_says_what_slipped_since_the_last_one(monkeypatch):
    """Realtime: the status note names the NMPC overruns, skipped inputs and ticks past the plan's
    horizon since the previous status, once; a lockstep status (nothing waits on the NMPC) never does."""
    import time

    from quadflock.agent.runtime import AgentCore
    from quadflock.common import msgs

    srb = a1.srb_params(ROBOT)
    ctl = LocomotionController(ROBOT, srb, AgentCfg(id=1, start=[0.0, 0.0, 0.0], velocity_reference=[0.5, 0.0]))
    core = AgentCore(1, ROBOT, ctl, srb.com_offset_body, ticks_per_step=10)
    m = _measurement(None)
    core.plan(m)
    core.status(0.01, realtime=True)  # whatever the cold solve did
    solve = ctl.planner.nmpc.solve
    monkeypatch.setattr(ctl.planner.nmpc, "solve", lambda *a, **k: (time.sleep(1.5 * ROBOT.nmpc.ts_s), solve(*a, **k))[1])
    core.plan(m)
    core.stale_plan_inputs += 2
    m.t += ROBOT.nmpc.horizon * ROBOT.nmpc.ts_s + 0.01
    ctl.command(m)
    note = msgs.decode(core.status(0.2, realtime=True), "AgentStatus").note
    assert note.startswith("degraded: 1 NMPC steps over 10 ms, 2 NMPC inputs skipped, 1 WBC ticks past"), note
    assert "degraded" not in msgs.decode(core.status(0.3, realtime=True), "AgentStatus").note
    core.plan(m)
    assert "degraded" not in msgs.decode(core.status(0.4), "AgentStatus").note


def test_ticks_past_the_plans_horizon_are_counted_and_hold_its_last_knot():
    """A late NMPC (realtime): the WBC keeps tracking the plan it has; past the plan's horizon
    (N ts after it was made) it holds the last knot, and each such tick counts in
    AgentStatus.wbc_stale_plan_ticks. Ticks within the horizon do not."""
    from quadflock.agent.runtime import AgentCore
    from quadflock.common import msgs

    srb = a1.srb_params(ROBOT)
    ctl = LocomotionController(ROBOT, srb, AgentCfg(id=1, start=[0.0, 0.0, 0.0], velocity_reference=[0.5, 0.0]))
    core = AgentCore(1, ROBOT, ctl, srb.com_offset_body, ticks_per_step=10)
    m = _measurement(None)
    ctl.plan(m)
    horizon = ROBOT.nmpc.horizon * ROBOT.nmpc.ts_s
    t_plan = m.t
    for dt in (0.0, 0.05, horizon - 1e-6):
        m.t = t_plan + dt
        ctl.command(m)
    assert ctl.stale_plan_ticks == 0
    for dt in (horizon + 1e-3, horizon + 0.05):
        m.t = t_plan + dt
        out = ctl.command(m)
        assert np.isfinite(out.tau).all()
    assert ctl.stale_plan_ticks == 2
    assert msgs.decode(core.status(0.2), "AgentStatus").wbc_stale_plan_ticks == 2


def test_wbc_hold_ticks_solves_every_nth_tick_and_holds_its_command_between():
    """wbc.hold_ticks = 2 (a declared deviation): ticks 0, 2, 4 solve the WBC, ticks 1, 3 return the
    previous solve's command unchanged and count in held_ticks; the paper's 1 solves every tick."""
    from quadflock.common.config import apply_robot_overrides

    robot = apply_robot_overrides(ROBOT, {"wbc": {"hold_ticks": 2},
                                          "deviations": {"wbc.hold_ticks": "test: a 500 Hz WBC"}}, "test")
    srb = a1.srb_params(robot)
    ctl = LocomotionController(robot, srb, AgentCfg(id=1, start=[0.0, 0.0, 0.0], velocity_reference=[0.5, 0.0]))
    m = _measurement(None)
    ctl.plan(m)
    solves = []
    solve = ctl._solve
    ctl._solve = lambda mm: (solves.append(mm.tick), solve(mm))[1]
    outs = []
    for k in range(5):
        m.tick, m.t = k, k * 1e-3
        outs.append(ctl.command(m))
    assert solves == [0, 2, 4] and ctl.held_ticks == 2
    assert outs[1] is outs[0] and outs[3] is outs[2] and np.isfinite(outs[4].tau).all()
    paper = LocomotionController(ROBOT, srb, AgentCfg(id=1, start=[0.0, 0.0, 0.0], velocity_reference=[0.5, 0.0]))
    paper.plan(m)
    for k in range(3):
        m.tick = k
        paper.command(m)
    assert paper.held_ticks == 0
    from quadflock.agent.runtime import AgentCore
    from quadflock.common import msgs

    core = AgentCore(1, robot, ctl, srb.com_offset_body, ticks_per_step=10)
    assert msgs.decode(core.status(0.01), "AgentStatus").wbc_held_ticks == 2


@pytest.mark.parametrize("to_stand", [True, pytest.param(False, marks=pytest.mark.slow)], ids=["on", "off"])
def test_approach_to_stand_a_pushed_robot_walks_back_and_stands(tmp_path, to_stand):
    """reference.approach_to_stand: a robot standing at its goal, pushed 0.5-0.8 m off it (120 N
    for 0.2 s, sideways), walks back and stands within 0.25 ARRIVE_M (where its gait stops); off,
    its approach ends at 0.5 ARRIVE_M and it trots on the spot 0.05-0.1 m from the goal to the end
    (intersect's robots did; in realtime that is where they fell: docs/notes/reference.md)."""
    from quadflock.agent.command import ARRIVE_M
    goal = np.array([0.6, 0.0])
    scn = parse({"name": "pushed-at-goal", "duration_s": 12.0, "controller": "hocbf_dnmpc",
                 "agents": [{"id": 1, "start": [0.0, 0.0, 0.0], "goal": goal.tolist(), "velocity_reference": [0.3, 0.0]}],
                 "disturbances": [{"agent": 1, "t": 4.5, "force": [0.0, 120.0, 0.0], "duration_s": 0.2}]},
                ScenarioConfig, "pushed-at-goal")
    robot = ROBOT.model_copy(update={"reference": ROBOT.reference.model_copy(update={"approach_to_stand": to_stand})})
    modes: list[tuple[float, str]] = []

    def hook(core):
        planner = core.controller.planner
        plan = planner.plan

        def logged(m, ctx=None):
            out = plan(m, ctx)
            modes.append((m.t, planner.mode))
            return out
        planner.plan = logged

    out = tmp_path / "run"
    s = run_inprocess(scn, robot, out, core_hook=hook)
    assert s["success"] and not s["agents"]["1"]["fell"], s
    d = odom_tracks(out / "log.mcap")[1]
    off_goal = np.hypot(*(d["pos"][:, :2] - goal).T)
    assert off_goal[(d["t"] > 4.5) & (d["t"] < 6.5)].max() > 0.4  # the push took it well off its goal
    last = d["t"] > 11.0
    tail_modes = {mode for t, mode in modes if t > 11.0}
    if to_stand:
        assert tail_modes == {"stand"} and off_goal[last].max() <= 0.25 * ARRIVE_M, (tail_modes, off_goal[last].max())
    else:
        assert tail_modes == {"trot"}
        assert 0.25 * ARRIVE_M < off_goal[last].min() and off_goal[last].max() <= 0.5 * ARRIVE_M + 0.02


@pytest.mark.parametrize("tau", [0.0, 0.03])
def test_the_footholds_velocity_is_low_passed_only_with_its_time_constant(tau, robot, srb):
    """``gait.foothold_velocity_tau_s``: 0 gives each step's measured velocity as it is; > 0 its
    first-order low-pass at the plan's rate (a 0.2 m/s step is followed by ts / (tau + ts) of it
    per step); a non-finite velocity passes through and restarts the filter."""
    from quadflock.agent.locomotion import LocomotionPlanner
    from quadflock.common.config import AgentCfg
    rob = robot.model_copy(update={"gait": robot.gait.model_copy(update={"foothold_velocity_tau_s": tau})})
    lp = LocomotionPlanner(rob, srb, AgentCfg(id=1, start=[0.0, 0.0, 0.0], velocity_reference=[0.5, 0.0]))
    x0 = np.zeros(12)
    x0[3:5] = [0.5, 0.0]
    np.testing.assert_array_equal(lp._foothold_velocity(x0), [0.5, 0.0])
    x0[3:5] = [0.5, 0.2]
    a = rob.nmpc.ts_s / (tau + rob.nmpc.ts_s) if tau else 1.0
    for k in range(1, 4):
        np.testing.assert_allclose(lp._foothold_velocity(x0), [0.5, 0.2 * (1.0 - (1.0 - a) ** k)])
    x0[3] = np.nan
    assert np.isnan(lp._foothold_velocity(x0)[0])
    x0[3] = 0.1
    np.testing.assert_array_equal(lp._foothold_velocity(x0), [0.1, 0.2])
