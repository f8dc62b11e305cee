"""The sim-host's per-tick metrics (simhost/metrics.py EpisodeMetrics.update) on Python floats give
bit for bit what the straightforward numpy computation gives (the reference below), for 1 to 5
robots, with and without obstacles, with non-finite positions among them."""
from __future__ import annotations

import math

import numpy as np
import pytest

from quadflock.common.config import robot_for
from quadflock.ops.scenario_gen import random_scenario
from quadflock.simhost import metrics as M
from quadflock.simhost.metrics import EpisodeMetrics


def reference_update(m: EpisodeMetrics, t, ids, com_xy, base_z, tilt, contacts) -> None:
    """EpisodeMetrics.update by numpy's (n, n) and (n, m) distance arrays."""
    safety = m.robot.safety
    n = len(ids)
    pair_d = nn_d = None
    ro = math.inf
    if n > 1:
        diff = com_xy[:, None, :] - com_xy[None, :, :]
        full = np.sqrt((diff**2).sum(-1))
        d = full[np.triu_indices(n, 1)]
        m.min_rr = min(m.min_rr, float(d.min()))
        pair_d = d
        np.fill_diagonal(full, np.inf)
        nn_d = full.min(axis=1)
    if len(m.obstacles_xy):
        d = m.obstacles_xy[None, :, :] - com_xy[:, None, :]
        ro = float(np.sqrt((d**2).sum(-1)).min())
        m.min_ro = min(m.min_ro, ro)
    if any(tr.goal is not None and not tr.reached for tr in m.tracks.values()):
        it = m.interaction
        it.walking_ticks += 1
        nearest = float(pair_d.min()) if pair_d is not None else math.inf
        if nearest <= M.TOGETHER_M:
            it.together_ticks += 1
        if min(nearest, ro) - it.d_th < M.NEAR_ACTIVE_M:
            it.near_active_ticks += 1
        if nn_d is not None:
            it.lj_dev_sum += float(np.abs(nn_d - it.lj_equilibrium_m).sum())
            it.lj_dev_count += len(nn_d)
            if it.walking_ticks % M.TEAM_SAMPLE_TICKS == 1:
                it.team_distance.append(nearest)
    for k, i in enumerate(ids):
        tr = m.tracks[i]
        x, y = float(com_xy[k, 0]), float(com_xy[k, 1])
        if tr.last_xy is not None:
            tr.distance += math.hypot(x - tr.last_xy[0], y - tr.last_xy[1])
        tr.last_xy = (x, y)
        z, tl = float(base_z[k]), float(tilt[k])
        if z < tr.min_height:
            tr.min_height = z
        if z > tr.max_height:
            tr.max_height = z
        if tl > tr.max_tilt:
            tr.max_tilt = tl
        if not tr.armed and z > 1.5 * safety.fall_min_height_m:
            tr.armed = True
        if tr.armed and not tr.fell:
            if z < safety.fall_min_height_m:
                m._fall(tr, t, f"trunk height {z:.3f} m < {safety.fall_min_height_m} m")
            elif tl > safety.fall_max_tilt_rad:
                m._fall(tr, t, f"tilt {tl:.2f} rad > {safety.fall_max_tilt_rad} rad")
        if tr.goal is not None:
            gx, gy = tr.goal[0] - tr.start[0], tr.goal[1] - tr.start[1]
            glen = math.hypot(gx, gy)
            if glen > 0:
                prog = ((x - tr.start[0]) * gx + (y - tr.start[1]) * gy) / glen
                if prog > tr.progress:
                    tr.progress = prog
            if not tr.reached and math.hypot(x - tr.goal[0], y - tr.goal[1]) < m.goal_tolerance_m:
                tr.reached, tr.reached_at = True, t


def _same(a, b) -> bool:
    """Equal bit for bit (floats: the same value, NaN as NaN, the same sign of zero), recursively."""
    if isinstance(a, float) or isinstance(b, float):
        fa, fb = float(a), float(b)
        return (math.isnan(fa) and math.isnan(fb)) or (fa == fb and math.copysign(1, fa) == math.copysign(1, fb))
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


def _state(m: EpisodeMetrics) -> dict:
    it = m.interaction
    out = {"min_rr": m.min_rr, "min_ro": m.min_ro,
           "interaction": (it.walking_ticks, it.together_ticks, it.near_active_ticks, it.lj_dev_sum,
                           it.lj_dev_count, list(it.team_distance))}
    for i, tr in m.tracks.items():
        out[i] = (tr.last_xy, tr.distance, tr.min_height, tr.max_height, tr.max_tilt, tr.fell, tr.fell_at,
                  tr.fall_reason, tr.reached, tr.reached_at, tr.armed, tr.progress)
    return out


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the non-finite positions
@pytest.mark.parametrize("agents,obstacles,bad", [(1, 5, False), (2, 20, False), (2, 0, False), (3, 8, False),
                                                  (5, 20, False), (2, 20, True), (4, 3, True)])
def test_update_matches_the_numpy_reference(agents, obstacles, bad):
    scn = random_scenario(7, agents=agents, obstacles=obstacles, distance=2.0)
    robot = robot_for(scn)
    rng = np.random.default_rng(agents * 100 + obstacles)
    ob = rng.uniform(-3.0, 3.0, (obstacles, 2))
    fast, ref = EpisodeMetrics(scn, robot, ob), EpisodeMetrics(scn, robot, ob)
    ids = [a.id for a in scn.agents]
    xy = np.array([a.start[:2] for a in scn.agents], float)
    goal = np.array([a.goal if a.goal is not None else a.start[:2] for a in scn.agents], float)
    for k in range(400):
        xy = xy + rng.normal(0.0, 0.02, xy.shape) + 0.01 * (goal - xy)
        if k % 97 == 50:  # two robots on the same spot: a zero distance
            xy[-1] = xy[0]
        com = xy.copy()
        if bad and k % 50 == 25:
            com[rng.integers(len(ids)), rng.integers(2)] = [np.nan, np.inf, -np.inf][k % 3]
        z = rng.uniform(0.05, 0.35, len(ids))
        tilt = rng.uniform(0.0, 1.2, len(ids))
        fast.update(k * 1e-3, ids, com, z, tilt, [])
        reference_update(ref, k * 1e-3, ids, com, z, tilt, [])
        assert _same(list(_state(fast).values()), list(_state(ref).values())), k


def test_update_takes_lists_as_arrays():
    scn = random_scenario(3, agents=2, obstacles=6, distance=2.0)
    robot = robot_for(scn)
    ob = np.array([[0.5, 0.2], [1.0, -1.0], [2.0, 0.0], [3.0, 1.0], [-1.0, 0.5], [0.0, 2.0]])
    a, b = EpisodeMetrics(scn, robot, ob), EpisodeMetrics(scn, robot, ob)
    ids = [x.id for x in scn.agents]
    rng = np.random.default_rng(0)
    for k in range(50):
        xy, z, tilt = rng.uniform(-2, 2, (2, 2)), rng.uniform(0.1, 0.3, 2), rng.uniform(0, 0.5, 2)
        a.update(k * 1e-3, ids, xy, z, tilt, [])
        b.update(k * 1e-3, ids, [tuple(p) for p in xy.tolist()], z.tolist(), tilt.tolist(), [])
    assert _same(list(_state(a).values()), list(_state(b).values()))


@pytest.mark.parametrize("n", [2, 3, 4, 7, 9])
def test_pair_distances_and_lj_sum_match_numpy(n):
    rng = np.random.default_rng(n)
    for _ in range(200):
        xy = rng.uniform(-5, 5, (n, 2)) * 10.0 ** rng.integers(-3, 2)
        nearest, nn = M._pair_distances(xy.tolist())
        ref_nearest, ref_nn = M._pair_distances_numpy(xy)
        assert nearest == ref_nearest and nn == ref_nn.tolist()
        c = float(rng.uniform(0, 2))
        assert M._sum_abs_dev(nn, c) == float(np.abs(ref_nn - c).sum())
        ob = rng.uniform(-5, 5, (int(rng.integers(1, 30)), 2))
        assert M._nearest_obstacle(xy.tolist(), [tuple(p) for p in ob.tolist()]) == \
            M._nearest_obstacle_numpy(xy, ob)


def test_a_non_finite_obstacle_goes_numpys_way():
    scn = random_scenario(3, agents=2, obstacles=2, distance=2.0)
    ob = np.array([[np.nan, 0.0], [1.0, 1.0]])
    m = EpisodeMetrics(scn, robot_for(scn), ob)
    assert m._obstacle_pts is None
    m.update(0.0, [a.id for a in scn.agents], np.array([[0.0, 0.0], [3.0, 0.0]]), np.full(2, 0.3), np.zeros(2), [])
    assert math.isinf(m.min_ro)  # numpy's min is nan there, and min(inf, nan) keeps inf


def _walk_and_tip(m: EpisodeMetrics, ids, tilt_of, z_of=lambda k: 0.3, ticks=900):
    """Robot ids[0] walks +x at 0.5 m/s from (0, 0); ids[1] stands 0.8 m to its left, ids[2] 1.2 m
    to its right, ids[3] far away; tick k (1 ms) gives robot ids[0] tilt_of(k), the others 0.05 rad."""
    for k in range(ticks):
        t = k * 1e-3
        xy = [(0.5 * t, 0.0), (0.5 * t, 0.8), (0.5 * t, -1.2), (9.0, 9.0)]
        m.update(t, ids, xy, [z_of(k), 0.3, 0.3, 0.3], [tilt_of(k), 0.05, 0.05, 0.05], [])


def test_a_falls_onset_says_where_the_robot_was():
    """The onset is the last time the tilt rose past ONSET_TILT_RAD before the fall (an earlier
    wobble that came back under ONSET_RESET_RAD does not count), with the neighbours, the nearest
    obstacle centre and the speed there; summary.json carries it for the fallen robot."""
    scn = random_scenario(3, agents=4, obstacles=2, distance=2.0)
    robot = robot_for(scn)
    ob = np.array([[0.5, -0.6], [5.0, 5.0]])
    m = EpisodeMetrics(scn, robot, ob)
    ids = [a.id for a in scn.agents]
    wobble = lambda k: 0.45 if 200 <= k < 260 else 0.1 if k < 600 else 0.1 + (k - 600) * 0.004  # 0.4 at k = 675
    _walk_and_tip(m, ids, wobble)
    tr = m.tracks[ids[0]]
    assert tr.fell and tr.fall_reason.startswith("tilt")
    on = tr.onset
    assert on["t_s"] == pytest.approx(0.676, abs=1e-3) and on["tilt_rad"] > M.ONSET_TILT_RAD
    assert on["nearest_neighbour"] == ids[1] and on["nearest_neighbour_m"] == pytest.approx(0.8)
    assert on["neighbours_within"] == 2  # 0.8 m and 1.2 m; the fourth is far
    x = 0.5 * 0.676
    assert on["nearest_obstacle_centre_m"] == pytest.approx(math.hypot(x - 0.5, 0.6), abs=1e-3)
    assert on["speed_mps"] == pytest.approx(0.5, rel=1e-6)
    assert M.fall_class(on) == "crowd+obstacle"
    assert m.tracks[ids[1]].onset is None
    from quadflock.simhost.metrics import build_summary
    shims = {i: type("S", (), {"deadline_misses": 0, "late_commands": 0, "rejected": 0, "died_at": None,
                               "damped_at": None})() for i in ids}
    s = build_summary(m, sim_time=0.9, wall_time=1.0, completed=True, shims=shims, agent_status={})
    assert s["agents"][str(ids[0])]["fall_onset"] == on and s["agents"][str(ids[1])]["fall_onset"] is None


def test_a_fall_without_the_onset_tilt_has_the_falls_context():
    scn = random_scenario(3, agents=4, obstacles=0, distance=2.0)
    robot = robot_for(scn)
    m = EpisodeMetrics(scn, robot, np.zeros((0, 2)))
    ids = [a.id for a in scn.agents]
    _walk_and_tip(m, ids, lambda k: 0.1, z_of=lambda k: 0.3 if k < 500 else 0.02)
    tr = m.tracks[ids[0]]
    assert tr.fell and tr.fall_reason.startswith("trunk height")
    assert tr.onset["t_s"] == pytest.approx(0.5) and tr.onset["height_m"] == pytest.approx(0.02)
    assert tr.onset["nearest_obstacle_centre_m"] is None  # no obstacle: inf, written as null


@pytest.mark.parametrize("onset,cls", [
    ({"neighbours_within": 3, "nearest_obstacle_centre_m": 2.0}, "crowd"),
    ({"neighbours_within": 1, "nearest_obstacle_centre_m": 0.7}, "neighbour+obstacle"),
    ({"neighbours_within": 1, "nearest_obstacle_centre_m": None}, "neighbour"),
    ({"neighbours_within": 0, "nearest_obstacle_centre_m": 0.9}, "obstacle"),
    ({"neighbours_within": 0, "nearest_obstacle_centre_m": 1.0}, "alone"),
    (None, None)])
def test_fall_class(onset, cls):
    assert M.fall_class(onset) == cls
