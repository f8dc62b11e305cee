"""Swing-foot trajectories: endpoints, landing at rest, apex height, consistent derivatives."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quadflock.agent.swing import SwingLegs, min_jerk, swing_point

P0 = np.array([0.18, 0.13, 0.02])
P1 = np.array([0.25, 0.10, 0.05])
APEX = 0.08
T = 0.18

coord = st.floats(-1.0, 1.0, allow_nan=False)
point = st.tuples(coord, coord, st.floats(0.0, 0.2)).map(np.array)


def test_min_jerk_ends():
    assert min_jerk(0.0) == (0.0, 0.0, 0.0)
    assert min_jerk(1.0) == pytest.approx((1.0, 0.0, 0.0), abs=1e-12)
    assert min_jerk(0.5)[0] == pytest.approx(0.5)


def test_endpoints_at_rest():
    for s, p in ((0.0, P0), (1.0, P1)):
        pos, vel, acc = swing_point(P0, P1, APEX, T, s)
        np.testing.assert_allclose(pos, p, atol=1e-12)
        np.testing.assert_allclose(vel, 0.0, atol=1e-12)
        np.testing.assert_allclose(acc, 0.0, atol=1e-12)


def test_apex_height_and_midpoint():
    pos, vel, _ = swing_point(P0, P1, APEX, T, 0.5)
    assert pos[2] == pytest.approx(max(P0[2], P1[2]) + APEX)
    assert vel[2] == pytest.approx(0.0)
    np.testing.assert_allclose(pos[:2], (P0[:2] + P1[:2]) / 2)
    zs = [swing_point(P0, P1, APEX, T, s)[0][2] for s in np.linspace(0, 1, 201)]
    assert max(zs) == pytest.approx(P1[2] + APEX)
    assert min(zs) >= min(P0[2], P1[2]) - 1e-12


def test_phase_is_clipped():
    np.testing.assert_allclose(swing_point(P0, P1, APEX, T, -0.3)[0], P0)
    np.testing.assert_allclose(swing_point(P0, P1, APEX, T, 1.7)[0], P1)


def test_derivatives_match_finite_differences():
    dt = 1e-6
    for s in np.linspace(0.02, 0.98, 25):
        p, v, a = swing_point(P0, P1, APEX, T, s)
        p2, v2, _ = swing_point(P0, P1, APEX, T, s + dt / T)
        np.testing.assert_allclose((p2 - p) / dt, v, atol=2e-4)
        np.testing.assert_allclose((v2 - v) / dt, a, atol=2e-2)


@settings(max_examples=150, deadline=None)
@given(p0=point, p1=point, apex=st.floats(0.01, 0.2), duration=st.floats(0.05, 0.5), s=st.floats(0.0, 1.0))
def test_property_shape(p0, p1, apex, duration, s):
    pos, vel, acc = swing_point(p0, p1, apex, duration, s)
    assert np.isfinite(pos).all() and np.isfinite(vel).all() and np.isfinite(acc).all()
    top = max(p0[2], p1[2]) + apex
    assert min(p0[2], p1[2]) - 1e-9 <= pos[2] <= top + 1e-9
    lo, hi = np.minimum(p0[:2], p1[:2]), np.maximum(p0[:2], p1[:2])
    assert (pos[:2] >= lo - 1e-9).all() and (pos[:2] <= hi + 1e-9).all()  # xy moves monotonically
    for end, target in ((0.0, p0), (1.0, p1)):
        pe, ve, _ = swing_point(p0, p1, apex, duration, end)
        np.testing.assert_allclose(pe, target, atol=1e-9)
        np.testing.assert_allclose(ve, 0.0, atol=1e-9)


def test_swing_legs_record_lift_off_and_follow():
    legs = SwingLegs(APEX, T)
    feet = np.array([P0, P0 * [1, -1, 1], P0 * [-1, 1, 1], P0 * [-1, -1, 1]])
    holds = feet + [0.05, 0.0, 0.0]
    stance = np.ones(4, bool)
    pos, vel, acc = legs.update(stance, np.zeros(4), feet, holds)
    np.testing.assert_allclose(pos, feet)
    assert not vel.any() and not acc.any()
    # FL and RR lift off: the lift-off point is the foot where it was
    stance = np.array([False, True, True, False])
    legs.update(stance, np.zeros(4), feet, holds)
    np.testing.assert_allclose(legs.lift_off[[0, 3]], feet[[0, 3]])
    # mid-swing, with the measured feet moved: the trajectory still starts at the lift-off point
    pos, vel, _ = legs.update(stance, np.full(4, 0.5), feet + 0.01, holds)
    np.testing.assert_allclose(pos[0], swing_point(feet[0], holds[0], APEX, T, 0.5)[0])
    np.testing.assert_allclose(pos[1], feet[1] + 0.01)  # stance legs: where they are, at rest
    assert not vel[1].any()
    pos, vel, _ = legs.update(stance, np.full(4, 1.0), feet, holds)
    np.testing.assert_allclose(pos[[0, 3]], holds[[0, 3]])
    np.testing.assert_allclose(vel[[0, 3]], 0.0, atol=1e-12)
