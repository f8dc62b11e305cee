"""The Lennard-Jones consensus of paper eqs. 15-16 (agent/consensus.py) and its place in the NMPC:
zero force at 2^(1/6) sigma, repulsive inside, attractive outside; derivatives and the clipped
repulsion checked against finite differences; numpy and CasADi alike; the RTI's convexified
Hessian PSD and exact where U is convex; w = 0 removes the term; and two agents side by side
(SRB closed loop, OSDCP) close on the LJ equilibrium with it and keep their spacing without."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from quadflock.agent import consensus as lj
from quadflock.bench import nmpc as nmpc_bench
from quadflock.agent.nmpc import FALLBACK, SOLVERS, Nmpc

EPS, SIGMA = 50.0, 0.85  # paper V-A
EQ = 2.0 ** (1.0 / 6.0) * SIGMA
PROP = settings(max_examples=60, deadline=None, derandomize=True)






def test_equilibrium_zero_force_and_depth():
    assert lj.lj_equilibrium(SIGMA) == pytest.approx(0.954, abs=1e-3)
    assert lj.lj_gradient(EQ, EPS, SIGMA) == pytest.approx(0.0, abs=1e-9)
    assert lj.lj_potential(EQ, EPS, SIGMA) == pytest.approx(-EPS)  # the well's depth is eps
    assert lj.lj_potential(SIGMA, EPS, SIGMA) == pytest.approx(0.0, abs=1e-12)  # sigma: zero potential
    assert lj.lj_curvature(EQ, EPS, SIGMA) == pytest.approx(lj.equilibrium_stiffness(EPS, SIGMA))
    rm = lj.lj_max_attraction_distance(SIGMA)
    assert lj.lj_curvature(rm, EPS, SIGMA) == pytest.approx(0.0, abs=1e-9)


@PROP
@given(rho=st.floats(0.5, 5.0))
def test_repulsive_inside_attractive_outside(rho):
    g = lj.lj_gradient(rho, EPS, SIGMA)  # dU/drho: > 0 pulls the pair together (lower U nearer)
    if rho < EQ - 1e-6:
        assert g < 0
    elif rho > EQ + 1e-6:
        assert g > 0
    # the clipped potential keeps the sign of the force
    gc = lj.clipped_gradient(rho, EPS, SIGMA, SIGMA)
    assert np.sign(gc) == np.sign(g) or abs(rho - EQ) < 1e-6
    assert abs(gc) <= abs(lj.lj_gradient(SIGMA, EPS, SIGMA)) + 1e-9


@PROP
@given(rho=st.floats(0.55, 4.0), rho_lin=st.sampled_from([None, 0.6, SIGMA, EQ]))
def test_derivatives_match_finite_differences(rho, rho_lin):
    d = 1e-6
    u = lambda r: float(lj.clipped_potential(r, EPS, SIGMA, rho_lin))  # noqa: E731
    g = lambda r: float(lj.clipped_gradient(r, EPS, SIGMA, rho_lin))  # noqa: E731
    if rho_lin is not None and abs(rho - rho_lin) < 2 * d:
        return  # the kink of U'' at rho_lin
    fd1 = (u(rho + d) - u(rho - d)) / (2 * d)
    fd2 = (g(rho + d) - g(rho - d)) / (2 * d)
    assert g(rho) == pytest.approx(fd1, rel=1e-5, abs=1e-4)
    assert float(lj.clipped_curvature(rho, EPS, SIGMA, rho_lin)) == pytest.approx(fd2, rel=1e-5, abs=1e-3)


def test_clipped_potential_is_c1_and_linear_below_rho_lin():
    r0 = SIGMA
    below = np.linspace(0.1, r0, 7)
    u = lj.clipped_potential(below, EPS, SIGMA, r0)
    slope = lj.lj_gradient(r0, EPS, SIGMA)
    np.testing.assert_allclose(u, lj.lj_potential(r0, EPS, SIGMA) + slope * (below - r0), rtol=1e-12, atol=1e-9)
    assert np.isfinite(lj.clipped_potential(np.array([0.0, 1e-9]), EPS, SIGMA, r0)).all()
    above = np.linspace(r0, 3.0, 9)
    np.testing.assert_allclose(lj.clipped_potential(above, EPS, SIGMA, r0), lj.lj_potential(above, EPS, SIGMA))
    eps_ = 1e-7  # value and slope continuous at rho_lin
    assert lj.clipped_potential(r0 - eps_, EPS, SIGMA, r0) == pytest.approx(
        lj.clipped_potential(r0 + eps_, EPS, SIGMA, r0), abs=1e-3)
    assert lj.clipped_gradient(r0 - eps_, EPS, SIGMA, r0) == pytest.approx(
        lj.clipped_gradient(r0 + eps_, EPS, SIGMA, r0), rel=1e-4)


@PROP
@given(p=st.tuples(st.floats(-2, 2), st.floats(-2, 2)),
       q=st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3)), min_size=1, max_size=4),
       wts=st.lists(st.sampled_from([0.0, 1.0]), min_size=4, max_size=4),
       rho_lin=st.sampled_from([None, SIGMA]))
def test_numpy_and_casadi_agree(p, q, wts, rho_lin):
    p, q = np.array(p), np.array(q)
    if np.min(np.linalg.norm(q - p, axis=1)) < 0.3:
        return  # (the raw LJ explodes near 0; not a case the HOCBF lets happen)
    if rho_lin is not None and np.min(np.abs(np.linalg.norm(q - p, axis=1) - rho_lin)) < 1e-9:
        return  # exactly at the clip's kink CasADi's fmax splits its derivative (half each side):
        # the symbolic gradient there is half the one-sided one (noted in docs/notes/nmpc.md)
    w = np.array(wts[:len(q)])
    P, Q, W = ca.SX.sym("p", 2), ca.SX.sym("q", 2 * len(q)), ca.SX.sym("w", len(q))
    U = lj.consensus_potential(P, Q, EPS, SIGMA, W, rho_lin)
    f = ca.Function("u", [P, Q, W], [U, ca.gradient(U, P), lj.convexified_hessian(P, Q, EPS, SIGMA, W, rho_lin)])
    u_s, g_s, H_s = (np.array(v) for v in f(p, q.ravel(), w))
    u_n = lj.consensus_potential(p, q, EPS, SIGMA, w, rho_lin)
    assert u_s.item() == pytest.approx(float(u_n), rel=1e-9, abs=1e-9)
    np.testing.assert_allclose(g_s.ravel(), lj.consensus_gradient(p, q, EPS, SIGMA, w, rho_lin), rtol=1e-8, atol=1e-8)
    H_n = lj.convexified_hessian(p, q, EPS, SIGMA, w, rho_lin)
    np.testing.assert_allclose(H_s, H_n, rtol=1e-8, atol=1e-8)
    assert np.linalg.eigvalsh(H_n).min() >= -1e-9 * max(1.0, np.abs(H_n).max())  # PSD: the RTI's QP stays convex


@PROP
@given(rho=st.floats(EQ + 1e-3, lj.lj_max_attraction_distance(SIGMA) - 1e-3), ang=st.floats(0, 2 * np.pi))
def test_convexified_hessian_is_exact_where_u_is_convex(rho, ang):
    """Between the equilibrium and the strongest attraction U'' > 0 and U' > 0: nothing is clipped."""
    p = np.array([rho * np.cos(ang), rho * np.sin(ang)])
    P = ca.SX.sym("p", 2)
    U = lj.consensus_potential(P, ca.DM([0.0, 0.0]), EPS, SIGMA)
    exact = np.array(ca.Function("h", [P], [ca.hessian(U, P)[0]])(p))
    np.testing.assert_allclose(lj.convexified_hessian(p, [[0.0, 0.0]], EPS, SIGMA), exact, rtol=1e-7, atol=1e-7)


def test_zero_weight_leaves_a_neighbour_out():
    p = np.zeros(2)
    q = np.array([[1.0, 0.0], [0.0, 0.7]])
    assert lj.consensus_potential(p, q, EPS, SIGMA, [1.0, 0.0]) == pytest.approx(lj.lj_potential(1.0, EPS, SIGMA))
    np.testing.assert_allclose(lj.consensus_gradient(p, q, EPS, SIGMA, [0.0, 0.0]), 0.0)


# ------------------------------------------------------------------------- in the NMPC
def _robot_with(robot, **consensus):
    return robot.model_copy(update={"consensus": robot.consensus.model_copy(update=consensus)})


def test_w_zero_removes_the_term(robot, srb):
    off = _robot_with(robot, w=0.0)
    for solver in SOLVERS:
        m = Nmpc(off, srb, solver=solver, n_neighbours=1)
        assert not m.consensus
        ref = Nmpc(robot, srb, solver=solver, n_neighbours=1, consensus=False)
        assert not ref.consensus
        if solver == "sqp_hpipm":  # the QP's Hessian is the constant tracking one: no LJ entries
            assert m.backend.qp_data.sparsity_out(0).nnz() == m.backend.H.nnz()
        on = Nmpc(robot, srb, solver=solver, n_neighbours=1)
        assert on.consensus
        assert not Nmpc(robot, srb, solver=solver).consensus  # no neighbour slots, no consensus


@pytest.mark.parametrize("solver", SOLVERS)
def test_one_solve_moves_toward_a_neighbour_beyond_equilibrium(solver, robot, srb):
    """A neighbour 1.2 m to the left (beyond 0.954 m): the plan drifts left with the LJ term,
    and not without it; both solvers, the same direction."""
    from test_nmpc import _problem  # noqa: PLC0415 - the shared trot problem

    x0, x_ref, contacts, feet = _problem(robot, srb, t=0.05)
    nb = np.tile([0.0, 1.2], (robot.nmpc.horizon + 1, 1))[:, None, :]
    ys = {}
    for on in (True, False):
        m = Nmpc(robot, srb, solver=solver, n_neighbours=1, consensus=on)
        for _ in range(5):
            res = m.solve(x0, x_ref, contacts, feet, neighbours=nb)
        assert res.status != FALLBACK, res.message
        ys[on] = res.x[-1, 1]
        if on:
            assert m.consensus_cost(res.x, nb) < 0  # inside the well
    assert ys[True] > ys[False] + 1e-4, ys


@pytest.fixture(scope="module")
def side_by_side(robot, srb):
    return nmpc_bench.run_consensus(robot, seconds=3.0, solver="sqp_hpipm", spacing=1.0, settle_from_s=1.5, srb=srb)


def test_consensus_closes_on_the_equilibrium_and_off_keeps_the_spacing(side_by_side, record_property):
    on, off = side_by_side["consensus_on"], side_by_side["consensus_off"]
    eq = side_by_side["equilibrium_m"]
    print(f"\nconsensus on: final {on['final_distance_m']:.4f} m, mean |gap| {on['mean_abs_gap_m']:.4f} m, "
          f"t_half {on['t_half_s']} s; off: final {off['final_distance_m']:.4f} m, "
          f"mean |gap| {off['mean_abs_gap_m']:.4f} m")
    record_property("gap_on_m", on["mean_abs_gap_m"])
    record_property("gap_off_m", off["mean_abs_gap_m"])
    assert abs(on["final_distance_m"] - eq) < 0.005  # within 5 mm of 0.954 m after 3 s
    assert on["t_half_s"] is not None and on["t_half_s"] < 1.0  # half the 4.6 cm gap closed within 1 s
    assert abs(off["final_distance_m"] - 1.0) < 0.005  # without it the anchored references hold 1 m
    assert on["mean_abs_gap_m"] < 0.2 * off["mean_abs_gap_m"]
    for r in (on, off):  # tracking is not destabilised
        assert FALLBACK not in r["status_counts"], r["status_counts"]
        for tr in r["tracking"]:
            assert tr["vel_rms_mps"] < 0.05 and abs(tr["vx_mean_mps"] - 0.5) < 0.05, tr
            assert tr["height_rms_m"] < 0.01 and tr["max_tilt_rad"] < 0.2, tr
    assert max(t["vel_rms_mps"] for t in on["tracking"]) < 1.2 * max(t["vel_rms_mps"] for t in off["tracking"]) + 0.005


def test_consensus_with_ipopt_agrees(robot, srb):
    """The paper's solver, shorter: the same convergence."""
    r = nmpc_bench.run_consensus(robot, seconds=1.5, solver="ipopt", spacing=1.0, settle_from_s=1.0, srb=srb)
    on, off = r["consensus_on"], r["consensus_off"]
    assert abs(on["final_distance_m"] - r["equilibrium_m"]) < 0.01
    assert abs(off["final_distance_m"] - 1.0) < 0.005
    assert FALLBACK not in on["status_counts"]
