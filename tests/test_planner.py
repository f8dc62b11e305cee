"""The offline high-level planner (paper Sec. IV; DESIGN.md layer 1): clearance on the
continuous path, smoothness, length against A*, time-parameterisation bounds, unreachable
goals, the plan file, and ``Plan.reference`` as the NMPC's x_ref."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from quadflock.common.config import RobotConfig, ScenarioConfig
from quadflock.planner import (Plan, PlanFileError, PlannerParams, PlanningError, load_plan, plan_scenario,
                               save_plan)
from quadflock.planner.field import fillet_path
from quadflock.common.planfile import plan_to_dict
from quadflock.planner.trajectory import time_parameterise

ROBOT = RobotConfig()  # d_th 0.6 (paper V-A), nominal height 0.28
D_TH = ROBOT.hocbf.d_th
FAST = PlannerParams(resolution_m=0.1)  # random maps: a coarser grid keeps the suite short
TOL = 1e-6


def make_scenario(obstacles, agents, name="test-planner") -> ScenarioConfig:
    return ScenarioConfig.model_validate({
        "name": name, "duration_s": 60.0,
        "obstacles": [{"x": float(x), "y": float(y), "radius": float(r)} for x, y, r in obstacles],
        "agents": agents,
    })


def agent(i, start, goal):
    return {"id": i, "start": [float(v) for v in start], "goal": [float(v) for v in goal]}


def keepout(obstacles, params: PlannerParams) -> tuple[np.ndarray, np.ndarray]:
    obs = np.asarray(obstacles, float).reshape(-1, 3)
    return obs[:, :2], D_TH + params.margin_m + obs[:, 2]


def dense(poly: np.ndarray, h: float = 0.005) -> np.ndarray:
    """Points every <= h metres along a polyline (its vertices included)."""
    poly = np.asarray(poly, float)
    out = [poly[:1]]
    for a, b in zip(poly[:-1], poly[1:]):
        m = max(1, int(math.ceil(np.hypot(*(b - a)) / h)))
        out.append(a + np.outer(np.arange(1, m + 1) / m, b - a))
    return np.vstack(out)


def min_clearance(points: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> float:
    if len(centres) == 0:
        return math.inf
    d = np.linalg.norm(points[:, None, :] - centres[None, :, :], axis=2)
    return float(np.min(d - radii[None, :]))


def max_turn_per_window(path: np.ndarray, window: float) -> float:
    """The largest heading change over any stretch of ``window`` metres of arc length."""
    d = np.diff(path, axis=0)
    lens = np.hypot(d[:, 0], d[:, 1])
    h = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    s = np.concatenate([[0.0], np.cumsum(lens)])[:-1]
    j = np.minimum(np.searchsorted(s, s + window, side="right") - 1, len(h) - 1)
    return float(np.max(np.abs(h[j] - h)))


def check_agent_plan(plan: Plan, aid: int, obstacles, params: PlannerParams, speed: float):
    a = plan.agents[aid]
    centres, radii = keepout(obstacles, params)
    # the margin is eased only around obstacles whose keep-out holds a start or goal, never below d_th (+ r)
    ends = np.array([p[:2] for q in plan.agents.values() for p in (q.start, q.goal)], float)
    holds = np.array([np.any(np.hypot(*(ends - c).T) < r) for c, r in zip(centres, radii)], bool)
    floor = keepout(obstacles, PlannerParams(margin_m=0.0))[1]
    assert np.all(plan.keepout_m[~holds] == radii[~holds])
    assert np.all((plan.keepout_m[holds] < radii[holds]) & (plan.keepout_m[holds] >= floor[holds]))
    radii = np.asarray(plan.keepout_m)
    # ends
    assert np.allclose(a.path[0], a.start[:2]) and np.allclose(a.path[-1], a.goal)
    s = a.samples
    assert np.allclose(s.p_xy[0], a.start[:2]) and np.allclose(s.p_xy[-1], a.goal, atol=1e-12)
    assert s.yaw[0] == pytest.approx(a.start[2])
    assert np.all(s.v_xy[-1] == 0) and s.yaw_rate[-1] == 0
    # clearance on the continuous path and on the sampled reference joined by straight lines
    assert min_clearance(dense(a.path), centres, radii) >= -TOL
    assert min_clearance(dense(s.p_xy), centres, radii) >= -TOL
    # length against A*'s shortest 8-connected path
    assert a.path_length_m <= params.max_length_ratio * a.astar_length_m + 1e-9
    # smooth: the field's heading turns at most curvature_max per metre (fillet fallback: see its test)
    if a.method == "field" and len(a.path) > 2:
        window = 0.2
        assert max_turn_per_window(a.path, window) <= params.curvature_max * (window + params.step_m) + 1e-9
    check_samples(s, params, speed)


def check_samples(s, params: PlannerParams, speed: float):
    dt = s.dt
    v = np.hypot(s.v_xy[:, 0], s.v_xy[:, 1])
    assert np.all(v <= speed + 1e-9)
    assert np.all(np.abs(np.diff(v)) <= params.accel_max * dt + 1e-9)
    assert np.all(np.abs(s.yaw_rate) <= params.yaw_rate_max + 1e-9)
    assert np.all(np.abs(np.diff(s.yaw)) <= params.yaw_rate_max * dt + 1e-9)  # unwrapped, rate-bounded
    step = np.hypot(*np.diff(s.p_xy, axis=0).T)
    assert np.all(step <= speed * dt + 1e-9)
    # the velocity is the position's derivative (trapezoidal rule, up to the path's tiny corners)
    fd = np.diff(s.p_xy, axis=0) / dt
    assert np.all(np.abs(fd - 0.5 * (s.v_xy[1:] + s.v_xy[:-1])) <= 0.02)
    # lateral acceleration v * yaw_rate (the path is followed heading first)
    assert np.all(v * np.abs(s.yaw_rate) <= params.lat_accel_max + 1e-6)


# --------------------------------------------------------------------------- random maps
obstacle = st.tuples(st.floats(1.0, 7.0), st.floats(-2.5, 2.5), st.floats(0.1, 0.2))
random_map = st.fixed_dictionaries({
    "obstacles": st.lists(obstacle, max_size=12),
    "y0": st.floats(-1.0, 1.0), "y1": st.floats(-1.0, 1.0), "x1": st.floats(6.0, 8.5),
    "yaw0": st.floats(-math.pi, math.pi), "speed": st.sampled_from([0.3, 0.5, 0.8]),
})


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(m=random_map)
def test_random_maps_clear_smooth_short_and_bounded(m):
    start, goal = (0.0, m["y0"], m["yaw0"]), (m["x1"], m["y1"])
    centres, radii = keepout(m["obstacles"], PlannerParams(margin_m=0.0))  # h < 0: refused; in the margin: eased
    inside = [len(centres) > 0 and bool(np.any(np.linalg.norm(centres - p[:2], axis=1) < radii)) for p in (start, goal)]
    scn = make_scenario(m["obstacles"], [agent(3, start, goal)])
    event(f"{len(m['obstacles'])} obstacles" if len(m["obstacles"]) < 4 else "4+ obstacles")
    if any(inside):
        event("start or goal inside a keep-out")
        with pytest.raises(PlanningError, match=r"agent 3: (goal|start) .* is inside obstacle .*\(h < 0\)"):
            plan_scenario(scn, ROBOT, speed=m["speed"], params=FAST)
        return
    plan = plan_scenario(scn, ROBOT, speed=m["speed"], params=FAST)
    event(f"method {plan.agents[3].method}")
    event("detour" if plan.agents[3].path_length_m > 1.01 * math.dist(start[:2], goal) else "straight")
    check_agent_plan(plan, 3, m["obstacles"], FAST, m["speed"])


def corridor(seed: int, n: int = 20):
    """A 10 m corridor: starts at x = 0, goals at x = 10, n obstacles (r 0.1-0.2 m) between."""
    rng = np.random.default_rng(seed)
    starts, goals = [(0.0, 0.8), (0.0, -0.8)], [(10.0, 0.8), (10.0, -0.8)]
    obs = []
    while len(obs) < n:
        x, y, r = rng.uniform(1.5, 8.5), rng.uniform(-3.0, 3.0), rng.uniform(0.1, 0.2)
        if all(np.hypot(x - px, y - py) > r + D_TH + 0.2 for px, py in starts + goals):
            obs.append((x, y, r))
    agents = [agent(k + 1, (*s, 0.0), g) for k, (s, g) in enumerate(zip(starts, goals))]
    return obs, make_scenario(obs, agents, name=f"corridor-{seed}")


@pytest.mark.parametrize("seed", [0, 1])
def test_corridor_20_obstacles_default_grid(seed):
    obs, scn = corridor(seed)
    params = PlannerParams()
    plan = plan_scenario(scn, ROBOT)
    assert sorted(plan.agents) == [1, 2]
    for aid in plan.agents:
        check_agent_plan(plan, aid, obs, params, 0.5)
        assert plan.agents[aid].method == "field", plan.agents[aid].note


def test_obstacles_argument_overrides_the_scenario():
    """The caller's (perceived) obstacles are the ones planned around."""
    scn = make_scenario([], [agent(1, (0, 0, 0), (6, 0))])
    straight = plan_scenario(scn, ROBOT, params=FAST)
    assert straight.agents[1].path_length_m == pytest.approx(6.0)
    perceived = [(3.0, 0.1, 0.15)]
    plan = plan_scenario(scn, ROBOT, obstacles_xy_r=perceived, params=FAST)
    check_agent_plan(plan, 1, perceived, FAST, 0.5)
    assert plan.agents[1].path_length_m > 6.1
    assert plan.obstacles.tolist() == [list(perceived[0])]


def test_narrow_gap_is_threaded_with_clearance():
    """A wall with a gap 0.2 m wider than two keep-out radii: through it, not around."""
    r, params = 0.15, PlannerParams()
    R = D_TH + params.margin_m + r
    gap = 2 * R + 0.2
    ys = [0.3 + gap / 2 + k for k in range(8)] + [0.3 - gap / 2 - k for k in range(8)]
    obs = [(4.0, y, r) for y in ys]
    plan = plan_scenario(make_scenario(obs, [agent(1, (0, -0.5, 0), (8, 0.8))]), ROBOT, params=params)
    check_agent_plan(plan, 1, obs, params, 0.5)
    assert plan.agents[1].path_length_m < 9.0


def test_fallback_fillets_are_clear_and_tangent():
    """The pruned polyline with fillets: clear exactly, heading continuous except at sharp corners."""
    params = PlannerParams()
    obs = [(3.0, 0.0, 0.15), (5.5, 1.6, 0.2)]
    centres, radii = keepout(obs, params)
    wps = np.array([[0.0, 0.0], [3.0, -0.9], [6.0, 0.0], [7.0, 0.0]])  # bends around obstacle 0
    assert min_clearance(dense(wps), centres, radii) > 0
    path = fillet_path(wps, centres, radii, step=params.step_m, curvature_max=params.curvature_max)
    assert min_clearance(dense(path), centres, radii) >= -TOL
    assert np.allclose(path[0], wps[0]) and np.allclose(path[-1], wps[-1])
    assert max_turn_per_window(path, 0.2) < math.radians(60)  # the raw corners are rounded
    # forcing the fallback through the planner: a field that may not turn cannot bridge a bend
    stiff = PlannerParams(resolution_m=0.1, curvature_max=0.05)
    scn = make_scenario(obs, [agent(1, (0, 0, 0), (7, 0))])
    plan = plan_scenario(scn, ROBOT, params=stiff)
    assert plan.agents[1].method == "fillet" and "potential field" in plan.agents[1].note
    check_agent_plan(plan, 1, obs, stiff, 0.5)


# --------------------------------------------------------------------------- time-parameterisation
polyline = st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3)), min_size=2, max_size=6)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(pts=polyline, yaw0=st.floats(-4.0, 4.0), speed=st.floats(0.1, 1.0))
def test_time_parameterisation_respects_bounds(pts, yaw0, speed):
    """Any polyline, sharp corners included: speed, acceleration and yaw-rate bounds hold."""
    p = np.asarray(pts)
    assume(np.all(np.hypot(*np.diff(p, axis=0).T) > 0.05))
    params = PlannerParams()
    s = time_parameterise(p, yaw0, speed=speed, accel_max=params.accel_max, yaw_rate_max=params.yaw_rate_max,
                          lat_accel_max=params.lat_accel_max, dt=params.dt, ds=params.step_m)
    check_samples(s, params, speed)
    assert np.allclose(s.p_xy[0], p[0]) and np.allclose(s.p_xy[-1], p[-1])
    assert s.yaw[0] == pytest.approx(yaw0)


def test_trapezoid_on_a_straight_line():
    params = PlannerParams()
    s = time_parameterise([[0, 0], [4, 0]], 0.0, speed=0.5, accel_max=params.accel_max, yaw_rate_max=1.0,
                          lat_accel_max=0.5, dt=0.01, ds=0.02)
    v = s.v_xy[:, 0]
    # accelerate 1 s, cruise 7 s at 0.5 m/s, decelerate 1 s: 9 s for 4 m
    assert s.duration == pytest.approx(9.0, abs=0.011)
    assert v.max() == pytest.approx(0.5) and np.all(s.v_xy[:, 1] == 0)
    assert v[50] == pytest.approx(0.25, abs=1e-9) and v[450] == pytest.approx(0.5)
    assert np.all(s.yaw == 0)


def test_turns_in_place_before_leaving():
    """Start yaw pi/2, path along +x: yaw sweeps at the bounded rate while p holds, then goes."""
    params = PlannerParams()
    s = time_parameterise([[0, 0], [2, 0]], math.pi / 2, speed=0.5, accel_max=0.5, yaw_rate_max=1.0,
                          lat_accel_max=0.5, dt=0.01, ds=0.02)
    k = int(math.pi / 2 / 0.01)  # 1.57 s of turning
    assert np.all(s.p_xy[:k] == 0) and np.all(s.yaw_rate[:k] == -1.0)
    assert s.yaw[k + 1] == pytest.approx(0.0, abs=1e-9)
    check_samples(s, params, 0.5)


# --------------------------------------------------------------------------- unreachable goals
def test_goal_that_violates_d_th_raises_naming_agent_and_obstacle():
    # 0.5 m from the centre: outside the 0.15 m obstacle, inside d_th + radius = 0.75 m (h < 0)
    scn = make_scenario([(5.0, 0.0, 0.15)], [agent(1, (0, 1, 0), (9, 1)), agent(2, (0, 0, 0), (5.5, 0.0))])
    with pytest.raises(PlanningError) as err:
        plan_scenario(scn, ROBOT, params=FAST)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("agent 2: goal (5.50, 0.00) is inside obstacle #0 at (5.00, 0.00)")
    assert "under d_th 0.6 + radius 0.15 = 0.75 m (h < 0)" in msg


def test_start_that_violates_d_th_raises():
    scn = make_scenario([(0.3, 0.0, 0.1)], [agent(4, (0, 0, 0), (5, 0))])
    with pytest.raises(PlanningError, match=r"^agent 4: start \(0.00, 0.00\) is inside obstacle #0"):
        plan_scenario(scn, ROBOT, params=FAST)


def test_goal_in_the_margin_but_safe_is_planned_with_the_margin_eased(caplog):
    # 0.8 m from a 0.15 m obstacle: h = 0.8 - (0.6 + 0.15) = 0.05 >= 0, inside the 0.9 m keep-out of margin 0.15
    params = PlannerParams(resolution_m=0.1, margin_m=0.15)
    scn = make_scenario([(5.0, 0.0, 0.15), (2.5, 2.0, 0.15)], [agent(1, (0, 0, 0), (5.8, 0.0))])
    with caplog.at_level("WARNING", logger="quadflock.planner"):
        plan = plan_scenario(scn, ROBOT, params=params)
    np.testing.assert_allclose(plan.keepout_m, [0.775, 0.9])  # halfway between d_th + r and the goal; the other kept
    assert "planning margin there reduced from 0.15 to 0.025 m" in plan.agents[1].note
    assert any(r.getMessage().startswith("agent 1: goal (5.80, 0.00) is 0.80 m from obstacle #0") for r in caplog.records)
    check_agent_plan(plan, 1, [(5.0, 0.0, 0.15), (2.5, 2.0, 0.15)], params, 0.5)


def test_walled_in_goal_raises_no_path():
    ring = [(6.0 + 1.2 * math.cos(a), 1.2 * math.sin(a), 0.15) for a in np.linspace(0, 2 * math.pi, 12, endpoint=False)]
    scn = make_scenario(ring, [agent(7, (0, 0, 0), (6.0, 0.0))])
    with pytest.raises(PlanningError) as err:
        plan_scenario(scn, ROBOT, params=FAST)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("agent 7: no path from (0.00, 0.00) to (6.00, 0.00)")


def test_velocity_reference_agents_are_not_planned():
    scn = ScenarioConfig.model_validate({"name": "mixed", "duration_s": 5.0, "agents": [
        {"id": 1, "start": [0, 0, 0], "velocity_reference": [0.2, 0.0]},
        agent(2, (0, 1, 0), (3, 1))]})
    plan = plan_scenario(scn, ROBOT, params=FAST)
    assert sorted(plan.agents) == [2]
    with pytest.raises(KeyError, match="has no agent 1"):
        plan.reference(1, 0.0, 10)


def test_bad_params_are_named():
    with pytest.raises(ValueError, match="PlannerParams.resolution_m: must be > 0"):
        PlannerParams(resolution_m=0.0)
    with pytest.raises(ValueError, match="speed"):
        plan_scenario(make_scenario([], [agent(1, (0, 0, 0), (1, 0))]), ROBOT, speed=-1.0)


# --------------------------------------------------------------------------- plan file and reference
@pytest.fixture(scope="module")
def two_agent_plan() -> Plan:
    obs = [(3.0, 0.4, 0.15), (5.0, -0.9, 0.2), (6.5, 1.0, 0.1)]
    scn = make_scenario(obs, [agent(1, (0, 0.6, 0.3), (8, 0.6)), agent(2, (0, -0.6, -2.5), (8, -0.6))], name="two")
    return plan_scenario(scn, ROBOT, speed=0.5, params=FAST, start_time_s=1.5)


def test_plan_file_round_trip(tmp_path, two_agent_plan):
    path = save_plan(tmp_path / "sub" / "plan.json", two_agent_plan)
    data = json.loads(path.read_text())
    assert data["format"] == "quadflock-plan" and data["scenario"] == "two" and data["dt"] == 0.01
    assert data["speed_mps"] == 0.5 and data["grid"]["resolution_m"] == 0.1 and len(data["agents"]) == 2
    back = load_plan(path)
    assert back.params == two_agent_plan.params and back.start_time_s == 1.5 and back.height_m == 0.28
    assert np.array_equal(back.obstacles, two_agent_plan.obstacles)
    for aid, a in two_agent_plan.agents.items():
        b = back.agents[aid]
        assert (b.method, b.start, b.goal, b.astar_length_m) == (a.method, a.start, a.goal, a.astar_length_m)
        for f in ("p_xy", "v_xy", "yaw", "yaw_rate"):
            assert np.array_equal(getattr(b.samples, f), getattr(a.samples, f))
        assert np.array_equal(b.path, a.path) and np.array_equal(b.waypoints, a.waypoints)
        for t0 in (0.0, 1.5, 3.333, 40.0):
            assert np.array_equal(back.reference(aid, t0, 10), two_agent_plan.reference(aid, t0, 10))


def test_bad_plan_files_get_one_line_errors(tmp_path, two_agent_plan):
    good = json.loads(json.dumps(plan_to_dict(two_agent_plan)))
    cases = {
        "garbage": ("{not json", "invalid JSON"),
        "format": ({**good, "format": "other"}, "format: expected 'quadflock-plan'"),
        "samples": ({**good, "agents": [{k: v for k, v in good["agents"][0].items() if k != "samples"}]},
                    "agents.0.samples: missing"),
        "nan": ({**good, "agents": [{**good["agents"][0], "samples": {**good["agents"][0]["samples"],
                                                                      "yaw": [None] * 3}}]},
                "agents.0.samples.yaw: expected shape"),
    }
    for name, (content, expected) in cases.items():
        f = tmp_path / f"{name}.json"
        f.write_text(content if isinstance(content, str) else json.dumps(content))
        with pytest.raises(PlanFileError) as err:
            load_plan(f)
        assert expected in str(err.value) and str(f) in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(PlanFileError, match="cannot read"):
        load_plan(tmp_path / "missing.json")


def test_reference_shapes_and_continuity(two_agent_plan):
    plan = two_agent_plan
    params = plan.params
    for aid in (1, 2):
        a = plan.agents[aid]
        times, table = plan.table(aid)
        assert table.shape == (len(times), 12) and times[0] == 1.5
        x = plan.reference(aid, 1.5, 10, 0.01)
        assert x.shape == (10, 12)
        assert np.array_equal(x, table[:10])
        # before the start: the start pose at rest; after the end: the goal at rest
        x = plan.reference(aid, 0.0, 5)
        assert np.allclose(x[:, :2], a.start[:2]) and np.all(x[:, 3:6] == 0) and np.allclose(x[:, 8], a.start[2])
        end = plan.end_time(aid)
        x = plan.reference(aid, end + 2.0, 5)
        assert np.allclose(x[:, :2], a.goal) and np.all(x[:, 3:6] == 0) and np.all(x[:, 9:] == 0)
        # over the whole plan, at the NMPC's Ts and at an odd step: continuous, level, at height
        for dt in (0.01, 0.013):
            n = int((end - 1.0) / dt) + 200
            x = plan.reference(aid, 1.0, n, dt)
            assert np.all(x[:, 2] == ROBOT.stand.nominal_height_m) and np.all(x[:, 5] == 0)
            assert np.all(x[:, 6:8] == 0) and np.all(x[:, 9:11] == 0)
            assert np.all(np.hypot(*np.diff(x[:, :2], axis=0).T) <= plan.speed_mps * dt + 1e-9)
            assert np.all(np.abs(np.diff(x[:, 8])) <= params.yaw_rate_max * dt + 1e-9)
            assert np.all(np.abs(np.diff(x[:, 3:5], axis=0)) <= 0.05)  # no velocity jumps
            assert np.allclose(x[-1, :2], a.goal)
        # the yaw follows the direction of travel while moving
        moving = np.hypot(table[:, 3], table[:, 4]) > 0.1
        heading = np.arctan2(table[moving, 4], table[moving, 3])
        assert np.max(np.abs(np.remainder(table[moving, 8] - heading + np.pi, 2 * np.pi) - np.pi)) < 0.05


def test_plan_file_of_an_empty_map_round_trips(tmp_path):
    """No obstacle: the clearance is infinite, written as null (JSON has no inf) and read back as inf."""
    p = plan_scenario(make_scenario([], [agent(1, (0, 0, 0), (3, 0))], name="empty"), ROBOT, speed=0.5, params=FAST)
    assert math.isinf(p.agents[1].min_clearance_m)
    back = load_plan(save_plan(tmp_path / "plan.json", p))
    assert math.isinf(back.agents[1].min_clearance_m)
    assert np.array_equal(back.reference(1, 1.0, 10), p.reference(1, 1.0, 10))
