"""OSDCP (paper Sec. III): neighbours' predictions picked by stamp, shifted one step; stale
and vanished neighbours handled explicitly."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from quadflock.agent.osdcp import DEAD_EXTRAPOLATION_S, PlanBuffer, shifted_xy

N, TS = 10, 0.01


def plan(x0: float, y0: float, vx: float, vy: float, n: int = N) -> np.ndarray:
    """A straight constant-velocity plan (n+1, 12)."""
    k = np.arange(n + 1)
    x = np.zeros((n + 1, 12))
    x[:, 0], x[:, 1] = x0 + vx * TS * k, y0 + vy * TS * k
    x[:, 3], x[:, 4] = vx, vy
    return x


def test_uses_the_plan_stamped_t_minus_1_shifted_by_one_step():
    b = PlanBuffer(own_id=1, horizon=N, ts=TS)
    p4, p5 = plan(0, 0, 1.0, 0), plan(5, 5, 1.0, 0)
    b.offer(2, 4, p4, TS)
    b.offer(2, 5, p5, TS)  # a newer plan than the protocol uses must not be picked
    (e,) = b.estimate(5)
    assert e.agent_id == 2 and e.age_steps == 0 and e.alive and e.margin_m == 0.0
    np.testing.assert_allclose(e.xy[:N], p4[1:, :2])  # x_hat_{t+k|t} = x*_{t+k|t-1}
    np.testing.assert_allclose(e.xy[N], p4[N, :2] + p4[N, 3:5] * TS)  # beyond its horizon: constant velocity


def test_a_stale_plan_is_extrapolated_aged_and_given_a_margin():
    b = PlanBuffer(own_id=1, horizon=N, ts=TS, margin_per_s=0.5)
    p = plan(0, 0, 0.5, 0.2)
    b.offer(3, 10, p, TS)
    (e,) = b.estimate(16)  # t-1 = 15 is missing: 6 steps shift, 5 beyond the protocol's delay
    assert e.age_steps == 5 and e.margin_m == pytest.approx(0.5 * 5 * TS)
    np.testing.assert_allclose(e.xy[0], p[6, :2])
    np.testing.assert_allclose(e.xy[-1], p[N, :2] + p[N, 3:5] * TS * 6)


def test_own_and_never_seen_agents_are_absent():
    b = PlanBuffer(own_id=1, horizon=N, ts=TS)
    b.offer(1, 0, plan(0, 0, 1, 0), TS)  # own plan
    b.set_alive(4, True)  # alive, never published
    assert b.estimate(1) == []
    assert b.wait_for(0, [4], timeout_s=0.0) == [4]  # its plan is late, but it is no obstacle


def test_a_vanished_neighbour_is_held_where_its_last_plan_put_it():
    b = PlanBuffer(own_id=1, horizon=N, ts=TS)
    p = plan(1.0, 2.0, 1.0, 0.0, n=N)
    b.offer(2, 0, p, TS)
    b.set_alive(2, False)
    (e,) = b.estimate(100)  # long gone
    assert not e.alive and e.age_steps == 99
    assert np.all(e.xy == e.xy[0])  # held, not extrapolated across the map
    shift = 1 + int(round(DEAD_EXTRAPOLATION_S / TS))
    np.testing.assert_allclose(e.xy[0], shifted_xy(p, shift, N, TS)[0])


def test_lockstep_wait_returns_when_the_plans_arrive():
    b = PlanBuffer(own_id=1, horizon=N, ts=TS)
    b.offer(2, 0, plan(0, 0, 0, 0), TS)
    b.offer(3, 0, plan(0, 1, 0, 0), TS)
    b.set_alive(2, True)
    b.set_alive(3, True)
    threading.Timer(0.05, lambda: (b.offer(2, 1, plan(0, 0, 0, 0), TS), b.offer(3, 1, plan(0, 1, 0, 0), TS))).start()
    t0 = time.monotonic()
    assert b.wait_for(1, [2, 3], timeout_s=5.0) == []
    assert time.monotonic() - t0 < 2.0
    b.set_alive(3, False)  # a dead neighbour is not waited for
    assert b.wait_for(2, [2, 3], timeout_s=0.05) == [2]
