"""Evaluation world families (ops/worlds.py): the team family's properties, the references-alone
check, and the sim-host's interaction metrics."""
from __future__ import annotations

import json

import numpy as np
import pytest

from quadflock.common.config import robot_for
from quadflock.common.planfile import Plan, Samples, AgentPlan, PlannerParams
from quadflock.common.terrain import block_heights, walk_area
from quadflock.ops import evaluate as E
from quadflock.ops import worlds as W
from quadflock.ops.inprocess import PLAN_MARGIN_M, plan_for
from quadflock.ops.scenario_gen import obstacle_xy, world_key
from quadflock.simhost.metrics import EpisodeMetrics, Interaction


@pytest.fixture(scope="module")
def team3():
    scn = W.team_scenario(3, distance=10.0)
    return scn, plan_for(scn, robot_for(scn))


def test_team_world_is_reproducible_and_the_same_for_every_controller(team3):
    scn, _ = team3
    again = W.team_scenario(3, distance=10.0, controller="wbc_cbf")
    assert world_key(again) == world_key(scn) and again.controller == "wbc_cbf"
    assert world_key(W.team_scenario(4, distance=10.0)) != world_key(scn)


def test_team_world_has_a_gate_and_blocks_under_every_reference(team3):
    scn, plan = team3
    robot = robot_for(scn)
    xy = obstacle_xy(scn)
    assert len(xy) == 20
    # the wall: obstacles on one line x = x_g, one gap wider than every other spacing on it
    xs, counts = np.unique(np.round(xy[:, 0], 9), return_counts=True)
    xg = xs[np.argmax(counts)]
    wall = np.sort(xy[np.isclose(xy[:, 0], xg), 1])
    gaps = np.diff(wall)
    assert counts.max() == 8 and np.isclose(gaps, W.GATE_PITCH_M).sum() == len(gaps) - 1
    assert W.GATE_GAP_M[0] <= gaps.max() <= W.GATE_GAP_M[1]
    # blocks cover the planner's whole area, so every reference sample is on blocks
    x0, y0, x1, y1 = walk_area(scn)
    assert [x0, y0, x1, y1] == pytest.approx(plan.grid["bbox"])
    hm = block_heights(scn)
    for a in plan.agents.values():
        p = a.samples.p_xy
        assert np.all((p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1))
        on_blocks = [hm(float(x), float(y)) > 0 for x, y in p[:: 25]]
        assert np.mean(on_blocks) > 0.8  # the rest: the flat patches at the starts, cells drawn near 0
    # every path goes through the gap, not round the wall
    for a in plan.agents.values():
        p = a.samples.p_xy
        k = int(np.argmin(np.abs(p[:, 0] - xg)))
        lo, hi = wall[np.argmax(gaps)], wall[np.argmax(gaps) + 1]
        assert lo + robot.hocbf.d_th < p[k, 1] < hi - robot.hocbf.d_th


def test_team_references_alone_violate_d_th(team3):
    scn, plan = team3
    ri = W.reference_interaction(plan, obstacle_xy(scn), robot_for(scn).hocbf.d_th)
    assert ri["ref_violates_d_th"] and ri["ref_min_robot_robot_m"] < 0.6
    # the planner keeps its margin from every obstacle: the robot-robot pair is what violates
    assert ri["ref_min_robot_obstacle_m"] > 0.6 + PLAN_MARGIN_M


@pytest.fixture(scope="module")
def field0():
    scn = W.field_scenario(0)
    return scn, plan_for(scn, robot_for(scn))


def test_field_world_is_reproducible_and_the_same_for_every_controller(field0):
    scn, _ = field0
    again = W.field_scenario(0, controller="wbc_cbf")
    assert world_key(again) == world_key(scn) and again.controller == "wbc_cbf"
    assert world_key(W.field_scenario(1)) != world_key(scn)
    assert world_key(W.world("field", 0)) == world_key(scn)


def test_field_world_two_teams_cross_at_the_centre(field0):
    """Eight robots: four west -> east, four south -> north, each team 1 m apart, 20 obstacles
    between the start lines and clear of every start and goal; the references alone meet."""
    scn, plan = field0
    robot = robot_for(scn)
    west = [a for a in scn.agents if a.start[2] == 0.0]
    south = [a for a in scn.agents if a.start[2] != 0.0]
    assert [a.id for a in west] == [1, 2, 3, 4] and [a.id for a in south] == [5, 6, 7, 8]
    for a in west:
        assert a.start[0] == -5.0 and a.goal[0] == 5.0
    for a in south:
        assert a.start[1] == -5.0 and a.goal[1] == 5.0 and a.start[2] == pytest.approx(np.pi / 2)
    assert np.diff(sorted(a.start[1] for a in west)) == pytest.approx([1.0] * 3)
    assert np.diff(sorted(a.start[0] for a in south)) == pytest.approx([1.0] * 3)
    xy = obstacle_xy(scn)
    assert len(xy) == 20 and np.all(np.abs(xy) <= 5.0 - 1.5)
    ends = np.array([a.start[:2] for a in scn.agents] + [a.goal for a in scn.agents])
    assert np.min(np.hypot(*(ends[:, None, :] - xy[None]).transpose(2, 0, 1))) > robot.hocbf.d_th + PLAN_MARGIN_M
    assert scn.terrain.size_m == [16.0, 16.0] and walk_area(scn) == pytest.approx([-8.0, -8.0, 8.0, 8.0])
    ri = W.reference_interaction(plan, xy, robot.hocbf.d_th)
    assert ri["ref_violates_d_th"] and ri["ref_min_robot_robot_m"] < 0.6
    assert ri["ref_min_robot_obstacle_m"] > 0.6 + PLAN_MARGIN_M
    # a team of two crosses too: one robot each way
    two = W.field_scenario(0, agents=2)
    assert [(a.start[2], a.goal) for a in two.agents][0][0] == 0.0 and two.agents[1].start[2] == pytest.approx(np.pi / 2)


def _plan(tracks: dict[int, np.ndarray]) -> Plan:
    plan = Plan(scenario="t", dt=0.01, speed_mps=0.5, height_m=0.3, start_time_s=0.0, d_th=0.6,
                params=PlannerParams(), grid={}, obstacles=np.zeros((0, 2)), keepout_m=np.zeros(0))
    for i, p in tracks.items():
        n = len(p)
        s = Samples(0.01, p, np.zeros((n, 2)), np.zeros(n), np.zeros(n))
        plan.agents[i] = AgentPlan(agent_id=i, start=(*p[0], 0.0), goal=tuple(p[-1]), samples=s, path=p,
                                   waypoints=p[[0, -1]], method="field", astar_length_m=1.0, path_length_m=1.0,
                                   min_clearance_m=1.0, note="")
    return plan


def test_reference_interaction_time_aligns_and_holds_the_goal():
    t = np.linspace(0.0, 1.0, 101)[:, None]
    crossing = _plan({1: np.hstack([10 * t, 0.5 - t]), 2: np.hstack([10 * t, -0.5 + t])})
    ri = W.reference_interaction(crossing, np.zeros((0, 2)), 0.6)
    assert ri["ref_violates_d_th"] and ri["ref_min_robot_robot_m"] == pytest.approx(0.0, abs=1e-9)
    assert ri["ref_min_robot_obstacle_m"] is None
    # the same lines, one walked twice as fast: never at the crossing together
    fast = np.hstack([10 * t[::2], 0.5 - t[::2]])
    apart = W.reference_interaction(_plan({1: fast, 2: np.hstack([10 * t, -0.5 + t])}), [[5.0, 3.0]], 0.6)
    assert apart["ref_min_robot_robot_m"] > 0.6 and apart["ref_min_robot_obstacle_m"] == pytest.approx(30 / np.sqrt(101), abs=1e-3)
    assert not apart["ref_violates_d_th"]


def test_interaction_metrics_from_a_walk():
    """Two robots walking 1 m apart, closing to 0.62 m for a tenth of the walk, then one reaches."""
    scn = W.team_scenario(3, distance=10.0)
    m = EpisodeMetrics(scn, robot_for(scn), np.zeros((0, 2)))
    ids = [a.id for a in scn.agents]
    z, tilt = np.full(2, 0.3), np.zeros(2)
    for k in range(1000):
        gap = 0.62 if 400 <= k < 500 else 1.0
        m.update(k * 1e-3, ids, np.array([[0.0, gap / 2], [0.0, -gap / 2]]), z, tilt, [])
    inter = m.interaction.summary()
    assert inter["walking_ticks"] == 1000 and inter["together_fraction"] == 1.0
    assert inter["near_active_fraction"] == pytest.approx(0.1)
    assert inter["median_team_distance_m"] == pytest.approx(1.0)
    eq = 2 ** (1 / 6) * robot_for(scn).consensus.sigma
    assert inter["mean_lj_deviation_m"] == pytest.approx(0.9 * abs(1.0 - eq) + 0.1 * abs(0.62 - eq), abs=1e-6)
    for tr in m.tracks.values():  # every goal reached: the walk is over, nothing more counts
        tr.reached = True
    m.update(1.0, ids, np.array([[0.0, 3.0], [0.0, -3.0]]), z, tilt, [])
    assert m.interaction.summary()["walking_ticks"] == 1000


def test_unknown_family_is_one_line(tmp_path):
    with pytest.raises(E.EvalError, match="--family: unknown 'nope'"):
        E.EvalSpec(family="nope").validate()
    with pytest.raises(ValueError, match="family: unknown 'nope'"):
        W.world("nope", 0)


def test_eval_perception_blind_by_default_map_to_compare(tmp_path):
    """issue 17 item 3: `quadflock eval` runs the paper's blind robots unless told --perception map;
    --set applies on top; the folder binds it (a map folder is not resumed blind)."""
    import inspect

    from quadflock.common.config import load_robot, parse_override
    from quadflock.ops import cli

    assert inspect.signature(cli.eval_cmd).parameters["perception"].default.default == "blind"
    assert E.EvalSpec(perception="blind").robot().perception.terrain == "blind"
    assert E.EvalSpec(perception="map").robot().perception.terrain == "map"
    assert E.EvalSpec().robot().perception.terrain == load_robot("a1").perception.terrain  # the API: a1.yaml's
    on_top = E.EvalSpec(perception="blind", robot_overrides=(parse_override("perception.terrain=map"),))
    assert on_top.robot().perception.terrain == "map"
    with pytest.raises(E.EvalError, match="--perception: unknown 'lidar'"):
        E.EvalSpec(perception="lidar").validate()
    scn = E.episode_scenario(0, "hocbf_dnmpc", E.EvalSpec(perception="blind"))
    assert robot_for(scn).perception.terrain == "blind"  # every agent of the episode
    E._check_params(tmp_path, E.EvalSpec(perception="map"))
    with pytest.raises(E.EvalError, match="perception='map', not 'blind'"):
        E._check_params(tmp_path, E.EvalSpec(perception="blind"))
    old = _old_folder(tmp_path, E.EvalSpec(perception="map"), "perception")  # map (a1.yaml's), or its --set's
    E._check_params(old, E.EvalSpec(perception="map"))
    with pytest.raises(E.EvalError, match="perception='map'"):
        E._check_params(old, E.EvalSpec(perception="blind"))
    blind = _old_folder(tmp_path / "b", E.EvalSpec(robot_overrides=(parse_override("perception.terrain=blind"),)),
                        "perception")
    E._check_params(blind, E.EvalSpec(robot_overrides=(parse_override("perception.terrain=blind"),)))


def _old_folder(tmp_path, spec, key: str):
    """A results folder whose eval.json is ``spec``'s from before ``key`` was recorded."""
    old = tmp_path / "old"
    old.mkdir(parents=True)
    world = spec.world()
    del world[key]
    (old / E.PARAMS).write_text(json.dumps(world))
    return old


def test_a_folder_binds_its_family(tmp_path):
    """eval.json holds the family; a folder from before families is the corridor family's."""
    spec = E.EvalSpec(family="team")
    E._check_params(tmp_path, spec)
    assert json.loads((tmp_path / E.PARAMS).read_text())["family"] == "team"
    with pytest.raises(E.EvalError, match="family='team'"):
        E._check_params(tmp_path, E.EvalSpec(family="corridor"))
    old = _old_folder(tmp_path, E.EvalSpec(family="corridor"), "family")
    E._check_params(old, E.EvalSpec(family="corridor"))
    with pytest.raises(E.EvalError, match="family='corridor'"):
        E._check_params(old, E.EvalSpec(family="team"))


def test_interaction_fields_recomputed_from_a_logged_run(tmp_path):
    """A recorded episode's summary.json interaction figures equal those recomputed from its log
    (ops/interaction.logged_interaction), to the COM offset: two robots walking 1 m apart to goals
    1.2 m ahead, an obstacle beside their lane."""
    import yaml

    from conftest import scenario_dict
    from quadflock.common.config import ScenarioConfig, parse
    from quadflock.ops.inprocess import run_inprocess
    from quadflock.ops.interaction import logged_interaction

    data = scenario_dict(duration_s=5.0, name="pair_walk", controller="hocbf_dnmpc",
                         obstacles=[{"x": 1.0, "y": 1.45, "radius": 0.2}],
                         agents=[{"id": 1, "start": [0.0, 0.5, 0.0], "goal": [1.2, 0.5], "velocity_reference": [0.4, 0.0]},
                                 {"id": 2, "start": [0.0, -0.5, 0.0], "goal": [1.2, -0.5], "velocity_reference": [0.4, 0.0]}])
    (tmp_path / "scenario.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    scn = parse(data, ScenarioConfig, "test")
    summary = run_inprocess(scn, robot_for(scn), tmp_path)
    live, logged = summary["interaction"], logged_interaction(tmp_path / "log.mcap")
    assert live["walking_ticks"] > 2000 and logged is not None
    assert logged["walking_ticks"] == pytest.approx(live["walking_ticks"], rel=0.02)
    for k in ("together_fraction", "near_active_fraction"):
        assert logged[k] == pytest.approx(live[k], abs=0.02), k
    for k in ("median_team_distance_m", "mean_lj_deviation_m"):
        assert logged[k] == pytest.approx(live[k], abs=0.02), k
    assert live["together_fraction"] == 1.0 and 0.8 < live["median_team_distance_m"] < 1.1
