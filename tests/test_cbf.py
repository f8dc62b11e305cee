"""The discrete-time HOCBF (paper eqs. 8-12, agent/cbf.py) and its barriers in the NMPC:
psi_2 as defined, forward invariance of h >= 0 under psi_2 >= 0, one ``distance_barrier`` for
numpy and CasADi, Sec. V-A's min reformulation equal to the smallest per-pair h, the range cut
and fixed slots; and, over closed loops of the SRB model alone (no WBC), h >= 0 kept for
randomised two-agent head-on cases (both agents with an Nmpc, exchanging previous plans:
OSDCP) and robot-vs-obstacle cases, with the min and the per-pair formulations."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from quadflock.bench import nmpc as nmpc_bench
from quadflock.agent.cbf import distance_barrier, psi2
from quadflock.agent.nmpc import _H_PARKED, FALLBACK, FORMULATIONS, Nmpc

ALPHA1, ALPHA2 = 0.1, 0.05  # paper V-A
PROP = settings(max_examples=60, deadline=None, derandomize=True)
LOOP = settings(max_examples=2, deadline=None, derandomize=True)  # closed loops: a few seconds each
# the plant's h over a closed loop (m): the neighbour moves as its previous plan said only up
# to the replanning, and the RTI's constraint is linearised
H_TOL_M = 1e-3
PSI_TOL = {"per_pair": 1e-4, "min": 1e-3}  # psi_2 of the RTI's plans; min: its kink (test_nmpc.PSI_TOL_MIN_RTI)






@pytest.fixture(scope="module")
def hip(robot, srb):
    return nmpc_bench.hip_offsets(robot, srb)


# ------------------------------------------------------------------------------ psi_2, h
@PROP
@given(h=st.tuples(*[st.floats(-2, 2)] * 3), a1_=st.floats(0.01, 1), a2_=st.floats(0.01, 1))
def test_psi2_is_eq10_on_floats_arrays_and_symbols(h, a1_, a2_):
    psi1_0 = h[1] - h[0] + a1_ * h[0]  # psi_1 = Delta psi_0 + alpha_1 psi_0
    psi1_1 = h[2] - h[1] + a1_ * h[1]
    want = psi1_1 - psi1_0 + a2_ * psi1_0  # psi_2 = Delta psi_1 + alpha_2 psi_1
    assert psi2(*h, a1_, a2_) == pytest.approx(want, abs=1e-12)
    np.testing.assert_allclose(psi2(*(np.array([v, v]) for v in h), a1_, a2_), [want, want], atol=1e-12)
    s = ca.SX.sym("h", 3)
    assert float(ca.Function("p", [s], [psi2(s[0], s[1], s[2], a1_, a2_)])(h)) == pytest.approx(want, abs=1e-12)


@PROP
@given(h0=st.floats(0.0, 1.0), slack=st.lists(st.floats(0.0, 0.05), min_size=30, max_size=30),
       dh=st.floats(-0.05, 0.05))
def test_psi2_nonnegative_keeps_h_nonnegative(h0, slack, dh):
    """Theorem 1 (r = 2): from x_0 in S_0 and S_1 (h_0 >= 0, psi_1(x_0) >= 0), any sequence with
    psi_2 >= 0 at every step keeps h >= 0 and psi_1 >= 0."""
    h1 = max(h0 + dh, (1 - ALPHA1) * h0)  # psi_1(x_0) = h_1 - (1 - alpha_1) h_0 >= 0
    h = [h0, h1]
    for s in slack:  # the smallest h_k+2 with psi_2 = s >= 0, the adversary's choice
        h.append(s - (ALPHA1 + ALPHA2 - 2.0) * h[-1] - (1 - ALPHA1) * (1 - ALPHA2) * h[-2])
    h = np.array(h)
    assert psi2(h[:-2], h[1:-1], h[2:], ALPHA1, ALPHA2).min() >= -1e-12
    assert h.min() >= -1e-12
    assert (h[1:] - h[:-1] + ALPHA1 * h[:-1]).min() >= -1e-12


@PROP
@given(p=st.tuples(st.floats(-3, 3), st.floats(-3, 3)),
       pts=st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(0, 0.3)), min_size=1, max_size=6))
def test_min_reformulation_equals_smallest_per_pair_h(p, pts):
    """Sec. V-A: h = min(min_j h_ij, min_l h_il), numerically, numpy and CasADi."""
    p, pts = np.array(p), np.array(pts)
    per_pair = [distance_barrier(p, q[None, :2], 0.6, q[2:]) for q in pts]  # one point each: h_il
    h = distance_barrier(p, pts[:, :2], 0.6, pts[:, 2])
    assert h == pytest.approx(min(per_pair), abs=1e-12)
    assert per_pair[0] == pytest.approx(np.linalg.norm(p - pts[0, :2]) - 0.6 - pts[0, 2], abs=1e-12)
    P, Q, R = ca.SX.sym("p", 2), ca.SX.sym("q", 2 * len(pts)), ca.SX.sym("r", len(pts))
    f = ca.Function("h", [P, Q, R], [distance_barrier(P, Q, 0.6, R)])
    assert float(f(p, pts[:, :2].ravel(), pts[:, 2])) == pytest.approx(h, abs=1e-12)


@pytest.fixture(scope="module")
def slots(robot, srb):
    """Both formulations, 2 neighbour and 3 obstacle slots (RTI)."""
    return {f: Nmpc(robot, srb, n_neighbours=2, n_obstacles=3, formulation=f) for f in FORMULATIONS}


@PROP
@given(seed=st.integers(0, 2 ** 16))
def test_nmpc_barrier_is_the_min_over_its_pairs(seed, slots):
    """The NMPC's min-form h (numpy, and the CasADi graph the solvers see) equals the smallest of
    its per-pair h's, the per-pair graph gives the same per-pair h's."""
    rng = np.random.default_rng(seed)
    m_min, m_pp = slots["min"], slots["per_pair"]
    N = m_min.N
    x = np.zeros((N + 1, 12))
    x[:, :2] = rng.uniform(-1, 1, 2) + np.cumsum(rng.normal(0, 0.01, (N + 1, 2)), axis=0)
    nb = rng.uniform(-3, 3, (N + 1, rng.integers(0, 4), 2))
    n_obs = int(rng.integers(0, 5))
    obs = np.column_stack([rng.uniform(-3, 3, (n_obs, 2)), rng.uniform(0, 0.3, n_obs)])
    pairs = m_min.barrier_pairs(x, nb, obs)
    assert pairs.shape == (N + 1, 5)
    np.testing.assert_allclose(m_min.barrier(x, nb, obs), pairs.min(axis=1), atol=1e-12)
    np.testing.assert_array_equal(m_pp.hocbf_values(x, nb, obs), pairs)
    np.testing.assert_allclose(m_min.hocbf_values(x, nb, obs)[:, 0], pairs.min(axis=1), atol=1e-12)
    # the symbolic barriers of both problems, at stage 3
    nbp, obp, act, _ = m_min.problem.pack_team(x[0], nb, obs)
    X, NB, OB, AC = ca.SX.sym("x", 12), ca.SX.sym("nb", nbp.size), ca.SX.sym("ob", obp.size), ca.SX.sym("a", act.size)
    for m, want in ((m_min, pairs[3].min()), (m_pp, pairs[3])):
        f = ca.Function("h", [X, NB, OB, AC], [m.problem.barriers(X, NB, OB, AC, 3)])
        np.testing.assert_allclose(np.array(f(x[3], nbp, obp, act)).ravel(), np.atleast_1d(want), atol=1e-9)


def test_range_cut_and_fixed_slots(slots):
    m = slots["per_pair"]
    N, x0 = m.N, np.zeros(12)
    x = np.tile(x0, (N + 1, 1))
    rng = np.random.default_rng(3)
    far = np.column_stack([rng.uniform(5, 50, (200, 2)) * rng.choice([-1, 1], (200, 2)), np.full(200, 0.1)])
    near = np.array([[1.0, 0.0, 0.1], [0.0, -2.0, 0.2], [2.5, 2.5, 0.0], [0.0, 3.05, 0.1], [-1.5, 0.0, 0.0]])
    obs = np.vstack([far, near])  # the whole map: 205 obstacles; within 3 m of x0 (to the surface): 4
    h = m.barrier_pairs(x, None, obs)
    # neighbour slots unused: masked; obstacle slots: the three nearest of the four in range
    np.testing.assert_array_equal(h[:, :2], _H_PARKED)
    want = sorted(np.linalg.norm(near[:, :2], axis=1) - 0.6 - near[:, 2])[:3]
    np.testing.assert_allclose(np.sort(h[0, 2:]), want, atol=1e-12)
    _, _, act, sel = m.problem.pack_team(x0, None, obs)
    assert act.tolist() == [0, 0, 1, 1, 1, 0, 0] and sel == (0, 0, 3, 1)
    # nothing in range: every slot parked and masked, the problem unchanged in size
    h_none = m.barrier_pairs(x, None, far)
    np.testing.assert_array_equal(h_none, _H_PARKED)
    # a neighbour beyond neighbour_range_m is left out, one that comes within it over the horizon is not
    k = np.arange(N + 1)[:, None]
    nb = np.stack([np.hstack([np.full((N + 1, 1), 12.0), np.zeros((N + 1, 1))]),
                   np.hstack([10.05 - 0.01 * k, np.zeros((N + 1, 1))])], axis=1)
    assert m.problem.pack_team(x0, nb, None)[2][:2].tolist() == [1.0, 0.0]


# --------------------------------------------------------------------------- closed loops
def _min_h(r) -> float:
    return min(v for v in (r.get("min_h_agents_m"), r.get("min_h_obstacles_m")) if v is not None)


@pytest.mark.parametrize("form", FORMULATIONS)
@LOOP
@given(seed=st.integers(0, 2 ** 16), cons=st.booleans())
def test_head_on_pair_keeps_h_nonnegative(form, seed, cons, robot, srb, hip):
    """Two agents walking at each other (the paper's intersect case, collinear or offset), already
    at speed, one Nmpc each (sqp_hpipm, with or without the consensus), OSDCP plans: neither
    the plant's h nor any plan's psi_2 goes negative."""
    rng = np.random.default_rng(seed)
    dy, gap, v = rng.uniform(-0.3, 0.3), rng.uniform(1.2, 2.0), rng.uniform(0.3, 0.6)
    starts = [(0.0, 0.0, 0.0, v, 0.0), (gap, dy, np.pi, -v, 0.0)]
    r = nmpc_bench.run_team(robot, starts, [(v, 0.0, 0.0)] * 2, seconds=2.5, solver="sqp_hpipm", formulation=form,
                            consensus=cons, anchored=False, srb=srb, hip_xy=hip)
    print(f"\nhead-on dy={dy:.3f} gap={gap:.2f} v={v:.2f} {form} consensus={cons}: min h {r['min_h_agents_m']:.5f} m, "
          f"min psi2 {r['min_psi2_of_plans']:.2e}, {r['status_counts']}")
    assert FALLBACK not in r["status_counts"], r["status_counts"]
    assert r["min_h_agents_m"] >= -H_TOL_M
    assert r["min_psi2_of_plans"] >= -PSI_TOL[form]
    assert min(np.asarray(r["distance"][0])) < gap - 0.3  # they did walk at each other


@pytest.mark.parametrize("form", FORMULATIONS)
@LOOP
@given(seed=st.integers(0, 2 ** 16))
def test_robot_vs_obstacle_keeps_h_nonnegative(form, seed, robot, srb, hip):
    """One agent at speed toward an obstacle it would walk through (v T > the gap) and a second
    one beside its path: h >= 0 on the plant, psi_2 >= 0 in every plan."""
    rng = np.random.default_rng(seed)
    dy, gap, rad, v = rng.uniform(-0.25, 0.25), rng.uniform(0.25, 0.8), rng.uniform(0.0, 0.3), rng.uniform(0.4, 0.6)
    obstacles = np.array([[gap + 0.6 + rad, dy, rad], [gap + 1.5, -np.sign(dy) * 0.9, 0.1]])
    r = nmpc_bench.run_team(robot, [(0.0, 0.0, 0.0, v, 0.0)], [(v, 0.0, 0.0)], seconds=2.5, solver="sqp_hpipm",
                            obstacles=obstacles, formulation=form, anchored=False, srb=srb, hip_xy=hip)
    print(f"\nobstacle dy={dy:.3f} gap={gap:.2f} r={rad:.2f} v={v:.2f} {form}: min h {r['min_h_obstacles_m']:.5f} m, "
          f"min psi2 {r['min_psi2_of_plans']:.2e}, {r['status_counts']}")
    assert FALLBACK not in r["status_counts"], r["status_counts"]
    assert r["min_h_obstacles_m"] >= -H_TOL_M
    assert r["min_psi2_of_plans"] >= -PSI_TOL[form]
    assert v * 2.5 > gap  # without the HOCBF it would have walked into it


def test_head_on_pair_with_ipopt_keeps_h_nonnegative(robot, srb, hip):
    """The paper's solver (IPOPT-8), one fixed case: h >= 0 on the plant. Its iteration-limited
    iterates miss psi_2 >= 0 by up to ~1e-3 (reported as ``psi2_violation``, not rejected)."""
    r = nmpc_bench.run_team(robot, [(0.0, 0.0, 0.0), (2.2, 0.1, np.pi)], [(0.5, 0.0, 0.0)] * 2, seconds=2.0,
                            solver="ipopt", formulation="min", anchored=False, srb=srb, hip_xy=hip)
    print(f"\nhead-on IPOPT-8: min h {r['min_h_agents_m']:.4f} m, min psi2 {r['min_psi2_of_plans']:.2e}, "
          f"{r['status_counts']}")
    assert FALLBACK not in r["status_counts"], r["status_counts"]
    assert r["min_h_agents_m"] >= -H_TOL_M
    assert r["min_psi2_of_plans"] >= -5e-3


def test_neighbour_margins_widen_d_th_per_neighbour(slots, robot, srb):
    """A stale neighbour's growing margin (OSDCP, issue: margin grows with the plan's age): h
    shrinks by the margin for that neighbour alone, and the plan keeps the wider distance."""
    m = slots["per_pair"]
    N = m.N
    x = np.zeros((N + 1, 12))
    nb = np.stack([np.tile([1.0, 0.0], (N + 1, 1)), np.tile([0.0, 2.0], (N + 1, 1))], axis=1)
    h0 = m.barrier_pairs(x, nb, None)
    h1 = m.barrier_pairs(x, nb, None, neighbour_margins=[0.2, 0.0])
    np.testing.assert_allclose(h0[:, 0] - h1[:, 0], 0.2)
    np.testing.assert_allclose(h0[:, 1:], h1[:, 1:])
    with pytest.raises(ValueError, match="neighbour_margins"):
        m.barrier_pairs(x, nb, None, neighbour_margins=[0.2])
    from test_nmpc import _problem  # noqa: PLC0415 - the shared trot problem

    x0, x_ref, contacts, feet = _problem(robot, srb, t=0.05)
    x0 = x0.copy()
    x0[3] = 0.5  # walking at a standing neighbour 0.95 m ahead
    ahead = np.tile([0.95, 0.0], (N + 1, 1))[:, None, :]
    ends = {}
    for margin in (0.0, 0.3):
        mm = Nmpc(robot, srb, n_neighbours=1, consensus=False)
        for _ in range(3):
            res = mm.solve(x0, x_ref, contacts, feet, neighbours=ahead, neighbour_margins=[margin])
        assert res.status != FALLBACK and res.psi2_violation < 1e-4, res
        ends[margin] = res.x[-1, 0]
    assert ends[0.3] < ends[0.0] - 1e-3  # it brakes harder for the wider margin
    bad = Nmpc(robot, srb, n_neighbours=1).solve(x0, x_ref, contacts, feet, neighbours=ahead,
                                                 neighbour_margins=[np.nan])
    assert bad.status == FALLBACK and "margin" in bad.message
