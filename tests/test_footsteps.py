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
