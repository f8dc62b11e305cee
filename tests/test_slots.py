"""The team-slot selector (agent/slots.py): range cut, nearest first, parking, extrapolation."""
import numpy as np

from quadflock.agent import slots


def test_pick_cuts_the_range_and_fills_nearest_first_with_ties_in_input_order():
    d = np.array([5.0, 1.0, 9.0, 1.0, 3.0])
    pk = slots.pick(d, 4.0, 2)
    assert pk.idx.tolist() == [1, 3] and pk.used == 2 and pk.dropped == 1  # 3.0 in range, no slot
    assert slots.pick(d, None, 10).idx.tolist() == [1, 3, 4, 0, 2]  # no cut: all, nearest first
    assert slots.pick(d, 0.5, 3).used == 0


def test_pick_without_sort_all_keeps_input_order_until_the_slots_overflow():
    d = np.array([3.0, 1.0, 2.0])
    assert slots.pick(d, 10.0, 3, sort_all=False).idx.tolist() == [0, 1, 2]
    assert slots.pick(d, 10.0, 2, sort_all=False).idx.tolist() == [1, 2]


def test_approach_is_the_nearest_knot_and_surface_subtracts_the_radius():
    pred = np.array([[[3.0, 4.0], [0.0, 9.0]], [[0.0, 1.0], [0.0, 8.0]]])  # (2 knots, 2 neighbours, 2)
    np.testing.assert_array_equal(slots.approach_sq(pred, np.zeros(2)), [1.0, 64.0])
    obs = slots.as_obstacles(np.array([[3.0, 4.0], [0.0, 2.0]]))
    np.testing.assert_allclose(slots.surface_distance(obs, np.zeros(2)), [5.0, 2.0])
    obs[:, 2] = [1.0, 0.5]
    np.testing.assert_allclose(slots.surface_distance(obs, np.zeros(2), hypot=False), [4.0, 1.5])


def test_extrapolation_and_resampling_continue_at_constant_velocity():
    out = slots.extrapolate(np.array([1.0, 2.0]), np.array([0.5, -1.0]), np.arange(1, 4), 0.1)
    np.testing.assert_allclose(out, [[1.05, 1.9], [1.1, 1.8], [1.15, 1.7]])
    pred = np.array([[[0.0, 0.0]], [[1.0, 0.5]]])  # 2 knots, 1 neighbour
    r = slots.resample(pred, 3)
    assert r.shape == (4, 1, 2)
    np.testing.assert_allclose(r[:, 0], [[0, 0], [1, 0.5], [2, 1.0], [3, 1.5]])
    np.testing.assert_array_equal(slots.resample(r, 1), r[:2])  # cut
