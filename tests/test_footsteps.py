"""Footholds: Raibert + capture point + yaw rate, clipped to reach, on the terrain."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quadflock.agent import footsteps as F
from quadflock.common import a1, config

HIP = np.array([0.1805, 0.1308])  # FL's nominal foot point, trunk frame (a1 stand pose)
P = F.FootholdParams(k=0.0, reach=0.15, foot_radius=0.02)
Z = 0.26
T_ST = 0.18

finite = st.floats(-2.0, 2.0, allow_nan=False)
vec2 = st.tuples(finite, finite).map(np.array)


def hold(base=(0.0, 0.0), yaw=0.0, v=(0.0, 0.0), v_des=(0.0, 0.0), yaw_rate=0.0, hip=HIP, t_left=0.1,
         params=P, terrain=F.flat, z=Z):
    return F.foothold(np.array(base), yaw, np.array(v), np.array(v_des), yaw_rate, hip, t_left, T_ST, z, params, terrain)


def test_at_rest_the_foot_goes_under_the_hip_on_the_ground():
    p = hold(base=(1.0, -2.0))
    np.testing.assert_allclose(p, [1.0 + HIP[0], -2.0 + HIP[1], P.foot_radius])
    yaw = 0.7
    p = hold(yaw=yaw)
    np.testing.assert_allclose(p[:2], F.rot_z(yaw, HIP))


def test_raibert_term_is_v_times_half_stance_after_the_touchdown_projection():
    v = np.array([0.3, -0.1])
    p = hold(v=v, v_des=v, t_left=0.05)
    np.testing.assert_allclose(p[:2], HIP + v * (0.05 + T_ST / 2))


def test_capture_point_and_raibert_feedback():
    v, v_des = np.array([0.4, 0.0]), np.array([0.2, 0.1])
    base = hold(v=v, v_des=v, t_left=0.0)
    p = hold(v=v, v_des=v_des, t_left=0.0)
    np.testing.assert_allclose(p[:2] - base[:2], math.sqrt(Z / F.G0) * (v - v_des))
    k = F.FootholdParams(k=0.05, reach=1.0)
    p2 = hold(v=v, v_des=v_des, t_left=0.0, params=k)
    np.testing.assert_allclose(p2[:2] - base[:2], (0.05 + math.sqrt(Z / F.G0)) * (v - v_des))


def test_yaw_rate_turns_the_hip_and_steps_outward():
    # turning left (yaw rate > 0) while walking forward: the hip point rotates about z, and the
    # centripetal term puts the foot to the right (-y), so the ground can push the COM left
    v = np.array([0.3, 0.0])
    straight = hold(v=v, v_des=v, t_left=0.0)
    turning = hold(v=v, v_des=v, yaw_rate=0.5, t_left=0.0)
    dt = T_ST / 2
    rotated = v * dt + F.rot_z(0.5 * dt, HIP)
    expected = rotated + 0.5 * (Z / F.G0) * 0.5 * np.array([0.0, -0.3])
    np.testing.assert_allclose(turning[:2], expected)
    assert turning[1] - straight[1] < 0.5 * dt * HIP[0] + 1e-12  # outward correction applied


def test_terrain_height_and_footholds_mask():
    terrain = lambda x, y: 0.05 if x > 0 else 0.0  # noqa: E731
    p = hold(terrain=terrain)
    assert p[2] == pytest.approx(0.05 + P.foot_radius)
    hips = np.array([[0.18, 0.13], [0.18, -0.13], [-0.18, 0.13], [-0.18, -0.13]])
    legs = np.array([True, False, False, True])
    out = F.footholds(np.zeros(2), 0.0, np.zeros(2), np.zeros(2), 0.0, hips, np.full(4, 0.1), T_ST, Z, P, terrain,
                      legs=legs)
    assert np.isnan(out[~legs]).all() and np.isfinite(out[legs]).all()
    np.testing.assert_allclose(out[legs, :2], hips[legs])
    assert out[0, 2] == pytest.approx(0.07) and out[3, 2] == pytest.approx(0.02)


def test_hip_offsets_from_the_a1_stand_pose():
    rc = config.load_robot("a1")
    model = a1.load_pinocchio(rc.model)
    q = a1.stand_q(rc)
    hips = F.hip_offsets_from_feet(a1.foot_positions(model, q) - q[:3])
    assert hips.shape == (4, 2)
    signs = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]])  # FL, FR, RL, RR
    assert (np.sign(hips) == signs).all()


@settings(max_examples=200, deadline=None)
@given(base=vec2, yaw=st.floats(-math.pi, math.pi), v=vec2, v_des=vec2, yaw_rate=st.floats(-2, 2),
       t_left=st.floats(0.0, 0.2))
def test_property_within_reach_of_the_hip_at_touchdown(base, yaw, v, v_des, yaw_rate, t_left):
    p = hold(base=base, yaw=yaw, v=v, v_des=v_des, yaw_rate=yaw_rate, t_left=t_left)
    hip_td = F.projected_hip(base, yaw, v, yaw_rate, HIP, t_left)
    assert np.linalg.norm(p[:2] - hip_td) <= P.reach + 1e-9
    assert np.isfinite(p).all() and p[2] == pytest.approx(P.foot_radius)


@settings(max_examples=100, deadline=None)
@given(v=vec2, v_des=vec2, t_left=st.floats(0.0, 0.2))
def test_property_mirror_symmetry(v, v_des, t_left):
    """Mirroring the world in y (a left leg and its right twin) mirrors the foothold."""
    m = np.array([1.0, -1.0])
    p = hold(v=v, v_des=v_des, t_left=t_left)
    pm = hold(v=v * m, v_des=v_des * m, hip=HIP * m, t_left=t_left)
    np.testing.assert_allclose(pm[:2], p[:2] * m, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(v=vec2, dv=vec2)
def test_property_small_velocity_errors_move_the_foot_linearly(v, dv):
    """Inside the reach, the foothold is affine in (v - v_des) with slope k + sqrt(z/g)."""
    v_des = v
    v_err = 0.05 * dv / max(1.0, float(np.linalg.norm(dv)))
    p0 = hold(v=v_des, v_des=v_des, t_left=0.0, params=F.FootholdParams(reach=10.0))
    p1 = hold(v=v_des + v_err, v_des=v_des, t_left=0.0, params=F.FootholdParams(reach=10.0))
    # v enters both the projection (v T/2) and the feedback
    np.testing.assert_allclose(p1[:2] - p0[:2], v_err * (T_ST / 2 + math.sqrt(Z / F.G0)), atol=1e-12)


def test_clip_to_reach():
    np.testing.assert_allclose(F.clip_to_reach([3.0, 4.0], [0.0, 0.0], 1.0), [0.6, 0.8])
    np.testing.assert_allclose(F.clip_to_reach([0.3, 0.4], [0.0, 0.0], 1.0), [0.3, 0.4])


# --------------------------------------------------------------------------- step edges
from quadflock.common.terrain import HeightMap  # noqa: E402

EDGE = F.FootholdParams(k=0.0, reach=0.15, foot_radius=0.02)  # edge_margin 4 cm, search 8 cm, steps > 5 mm


def _level_disc(terrain, x, y, radius, tol, h=0.0025) -> bool:
    """Dense check: every terrain height within ``radius`` of (x, y) is within ``tol`` of z(x, y)."""
    z0 = terrain(x, y)
    for dx in np.arange(-radius, radius + 1e-12, h):
        for dy in np.arange(-radius, radius + 1e-12, h):
            if dx * dx + dy * dy < radius * radius and abs(terrain(x + dx, y + dy) - z0) > tol:
                return False
    return True


def test_flat_terrain_is_returned_at_once_and_unchanged():
    p = np.array([0.3, -0.2])
    calls = []

    def counting(x, y):
        calls.append((x, y))
        return 0.0

    np.testing.assert_array_equal(F.level_foothold(F.flat, p, p, 0.15, 0.04, 0.08), p)
    np.testing.assert_array_equal(F.level_foothold(HeightMap(), p, p, 0.15, 0.04, 0.08), p)
    np.testing.assert_array_equal(F.level_foothold(counting, p, p, 0.15, 0.04, 0.08), p)
    assert len(calls) == 9  # any level ground: the nominal point's own check, no search
    off = F.FootholdParams(edge_search_m=0.0)
    np.testing.assert_array_equal(hold(params=EDGE), hold(params=off))


def test_a_foot_next_to_a_step_moves_onto_the_nearest_level_point():
    step = lambda x, y: 0.05 if x > 0.0 else 0.0  # noqa: E731
    p = np.array([0.01, 0.0])  # 1 cm onto the high side: the sphere would sit on the edge
    q = F.level_foothold(step, p, p, 0.15, 0.04, 0.08)
    assert F.step_height(step, *q, 0.04) == 0.0 and abs(q[0]) >= 0.04
    assert np.linalg.norm(q - p) <= 0.045 + 1e-12  # the third ring: the first two hold the edge
    # through foothold(): the moved point, on the terrain there
    h = hold(terrain=lambda x, y: 0.05 if x > HIP[0] - 0.01 else 0.0, params=EDGE)
    assert abs(h[0] - (HIP[0] - 0.01)) >= 0.04 and h[2] == pytest.approx((0.05 if h[0] > HIP[0] - 0.01 else 0.0) + 0.02)
    # small steps (under edge_step_m) and slopes are level ground
    np.testing.assert_array_equal(F.level_foothold(lambda x, y: 0.004 if x > 0 else 0.0, p, p, 0.15, 0.04, 0.08), p)
    np.testing.assert_array_equal(F.level_foothold(lambda x, y: 0.3 * x + 0.1 * y, p, p, 0.15, 0.04, 0.08), p)


def test_no_level_candidate_falls_back_to_the_nominal_point():
    stripes = lambda x, y: 0.02 if (x % 0.07) < 0.035 else 0.0  # noqa: E731  3.5 cm stripes: every 4 cm disc holds a step
    p = np.array([0.031, 0.029])
    assert all(F.step_height(stripes, p[0] + dx, p[1] + dy, 0.04) > 0.005 for dx, dy in F.edge_candidates(0.08))
    np.testing.assert_array_equal(F.level_foothold(stripes, p, p, 0.15, 0.04, 0.08), p)
    # a search radius of 0, and a reach that excludes every candidate, return p too
    step = lambda x, y: 0.05 if x > 0.0 else 0.0  # noqa: E731
    np.testing.assert_array_equal(F.level_foothold(step, [0.01, 0.0], [0.01, 0.0], 0.15, 0.04, 0.0), [0.01, 0.0])
    np.testing.assert_array_equal(F.level_foothold(step, [0.01, 0.0], [0.01, 0.0], 0.01, 0.04, 0.08), [0.01, 0.0])


def test_candidates_are_fixed_nearest_first_and_within_the_search_radius():
    c = np.array(F.edge_candidates(0.08))
    r = np.hypot(c[:, 0], c[:, 1])
    assert len(c) < 100 and np.all(np.diff(r) >= -1e-12) and r.max() <= 0.08 + 1e-12 and r.min() > 0
    assert F.edge_candidates(0.08) is F.edge_candidates(0.08)  # built once


def _block_map(seed: int, block: float) -> HeightMap:
    rng = np.random.default_rng(seed)
    return HeightMap("cells", -1.0, -1.0, block, block, rng.uniform(0.0, 0.05, (8, 8)))


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), block=st.floats(0.3, 0.5), cx=st.floats(-0.5, 0.5), cy=st.floats(-0.5, 0.5),
       r=st.floats(0.0, 0.15), a=st.floats(-math.pi, math.pi))
def test_property_on_block_maps_the_foothold_is_level_whenever_a_level_candidate_is_in_reach(seed, block, cx, cy, r, a):
    hm = _block_map(seed, block)
    centre = np.array([cx, cy])  # the hip at touch-down
    p = centre + r * np.array([math.cos(a), math.sin(a)])  # a nominal foothold within reach
    m, search, tol, reach = EDGE.edge_margin, EDGE.edge_search_m, EDGE.edge_step_m, EDGE.reach
    q = F.level_foothold(hm, p, centre, reach, m, search, tol)
    assert np.linalg.norm(q - centre) <= reach + 1e-9  # never beyond reach of the hip
    assert np.linalg.norm(q - p) <= search + 1e-9
    # brute force over the same candidates: the first level one (p itself first)
    pts = [p] + [p + d for d in np.array(F.edge_candidates(search))]
    level = [x for x in pts if np.linalg.norm(x - centre) <= reach * (1 + 1e-12) and F.step_height(hm, *x, m) <= tol]
    if level:
        np.testing.assert_allclose(q, level[0], atol=1e-12)
        # and level for real: no block of another height within m / sqrt(2) (the chords' guarantee
        # on axis-aligned blocks wider than 2 m), nor a step along the axes within m
        assert _level_disc(hm, q[0], q[1], m / math.sqrt(2) - 1e-6, tol)
        for ux, uy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            assert abs(hm(q[0] + (m - 1e-6) * ux, q[1] + (m - 1e-6) * uy) - hm(*q)) <= tol
    else:
        np.testing.assert_array_equal(q, p)


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), base=st.tuples(st.floats(-0.4, 0.4), st.floats(-0.4, 0.4)).map(np.array),
       yaw=st.floats(-math.pi, math.pi), v=st.tuples(st.floats(-1, 1), st.floats(-1, 1)).map(np.array),
       v_des=st.tuples(st.floats(-1, 1), st.floats(-1, 1)).map(np.array), yaw_rate=st.floats(-1.5, 1.5),
       t_left=st.floats(0.0, 0.2))
def test_property_footholds_on_blocks_stay_within_reach_and_on_the_terrain(seed, base, yaw, v, v_des, yaw_rate, t_left):
    hm = _block_map(seed, 0.4)
    p = hold(base=base, yaw=yaw, v=v, v_des=v_des, yaw_rate=yaw_rate, t_left=t_left, terrain=hm, params=EDGE)
    hip_td = F.projected_hip(base, yaw, v, yaw_rate, HIP, t_left)
    assert np.linalg.norm(p[:2] - hip_td) <= EDGE.reach + 1e-9
    assert p[2] == pytest.approx(hm(p[0], p[1]) + EDGE.foot_radius)


def test_a_smooth_heightfield_moves_no_foot():
    """The heightfield is smooth (0.4 m features, 5 cm high): its 4 cm discs span up to ~1 cm of
    height (a max-min test at 5 mm would move feet there), but no chord sees a step."""
    from quadflock.common.terrain import heightfield_samples

    scn = config.parse({"name": "hf", "duration_s": 1.0, "terrain": {"type": "heightfield", "max_height_m": 0.05, "seed": 4},
                        "agents": [{"id": 1, "start": [0.0, 0.0, 0.0]}]}, config.ScenarioConfig, "hf")
    hm, _ = heightfield_samples(scn)
    rng = np.random.default_rng(1)
    for p in rng.uniform(-5.0, 5.0, (400, 2)):
        np.testing.assert_array_equal(F.level_foothold(hm, p, p, 0.15, 0.04, 0.08), p)
