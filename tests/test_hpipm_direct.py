"""HPIPM called directly (agent/nmpc/hpipm_ocp.py, ``nmpc.hpipm_interface: direct``): a reduction
gathers exactly the kept rows and columns; the RTI with the swing legs' forces left out answers the
same plans as through CasADi's conic, swing forces exactly 0, psi_2 kept; its structures are built
once per force schedule and bounded."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from quadflock.agent.cbf import psi2
from quadflock.agent.gait import GaitScheduler
from quadflock.agent.nmpc import FALLBACK, MAX_ITER, OK, Nmpc
from quadflock.agent.nmpc import rti_hpipm
from quadflock.agent.nmpc.hpipm_ocp import HpipmLayout, available, reduce
from quadflock.bench import nmpc as nmpc_bench
from test_nmpc import _problem as _trot_problem  # a trot problem at time t (tests/ is on sys.path)

pytestmark = pytest.mark.skipif(not available(), reason="no libhpipm.so beside casadi")

PSI_TOL = 1e-4  # as tests/test_nmpc.py: psi_2 (m) of a converged answer


def _interface(robot, interface: str):
    return robot.model_copy(update={"nmpc": robot.nmpc.model_copy(update={"hpipm_interface": interface})})


def _direct(robot):
    return _interface(robot, "direct")


def _block(layout, data, f, k):
    r, c = layout.block_shape(f, k)
    o = layout.offsets[f][k]
    return data[o:o + r * c].reshape((r, c), order="F")


def test_reduce_gathers_exactly_the_kept_rows_and_columns():
    """Every block of a reduced layout is the full block's kept rows and columns (inputs and
    general rows per stage), the state blocks whole; the solution's positions are x_k then the
    kept u_k."""
    full = HpipmLayout.build(nx=[3, 2, 3], nu=[4, 4, 0], nbx=[3, 0, 0], nbu=[4, 4, 0], ng=[2, 3, 1])
    data = np.arange(full.size, dtype=float) + 0.5
    keep_u = [np.array([0, 2]), np.array([1, 2, 3])]
    keep_g = [np.array([1]), np.array([0, 2]), np.array([0])]
    red = reduce(full, keep_u, keep_g)
    small = data[red.gather]
    lay = red.layout
    assert lay.nu == (2, 3, 0) and lay.ng == (1, 2, 1) and lay.nbu == (2, 3, 0) and lay.nx == full.nx
    for k in range(full.N + 1):
        u = keep_u[k] if k < full.N else np.zeros(0, int)
        g = keep_g[k]
        expect = {"Q": (slice(None), slice(None)), "S": (u, slice(None)), "R": (u, u), "C": (g, slice(None)),
                  "D": (g, u), "q": (slice(None), slice(None)), "r": (u, slice(None)), "lbu": (u, slice(None)),
                  "ubu": (u, slice(None)), "lbx": (slice(None), slice(None)), "lg": (g, slice(None)),
                  "ug": (g, slice(None))}
        if k < full.N:
            expect.update({"A": (slice(None), slice(None)), "B": (slice(None), u), "b": (slice(None), slice(None))})
        for f, (ri, ci) in expect.items():
            want = _block(full, data, f, k)
            want = want[np.ix_(ri, ci)] if isinstance(ri, np.ndarray) and isinstance(ci, np.ndarray) else want[ri][:, ci]
            np.testing.assert_array_equal(_block(lay, small, f, k), want, err_msg=f"{f}_{k}")
    # x_0 (3) u_0 kept (0, 2) | x_1 (2) u_1 kept (1, 2, 3) | x_2 (3); full: x0 0-2, u0 3-6, x1 7-8, u1 9-12, x2 13-15
    np.testing.assert_array_equal(red.keep_w, [0, 1, 2, 3, 5, 7, 8, 10, 11, 12, 13, 14, 15])
    # the per-stage memo gives the same gather
    cache: dict = {}
    for _ in range(2):
        np.testing.assert_array_equal(reduce(full, keep_u, keep_g, cache).gather, red.gather)
    assert len(cache) == full.N + 1


def test_reduce_refuses_a_partial_input_box():
    full = HpipmLayout.build(nx=[2, 2], nu=[3, 0], nbx=[2, 0], nbu=[1, 0], ng=[0, 0])
    with pytest.raises(ValueError, match="stage 0 boxes 1 of its 3 inputs"):
        reduce(full, [np.array([0])], [np.zeros(0, int), np.zeros(0, int)])


@pytest.mark.parametrize("formulation", ["per_pair", "min"])
def test_direct_answers_the_plan_casadis_conic_answers(formulation, robot, srb):
    """A neighbour ahead and two obstacles, trot schedules across a step: after warm solves both
    interfaces return OK plans that agree to HPIPM's tolerance (states 1 % or 1 mm, forces 1 % of the largest), the
    direct one's swing forces exactly 0."""
    N = robot.nmpc.horizon
    nb = np.stack([np.array([1.2, 0.1]) - np.arange(N + 1)[:, None] * 0.01 * np.array([0.3, 0.0])], axis=1)
    obs = np.array([[0.9, -0.8, 0.1], [1.5, 0.9, 0.05]])
    ms = {i: Nmpc(r, srb, n_neighbours=1, n_obstacles=2, formulation=formulation)
          for i, r in (("casadi", _interface(robot, "casadi")), ("direct", _direct(robot)))}
    assert ms["direct"].backend.interface == "direct" and ms["casadi"].backend.interface == "casadi"
    for t in (0.0, 0.05, 0.12, 0.2):
        x0, x_ref, contacts, feet = _trot_problem(robot, srb, t)
        res = {}
        for name, m in ms.items():
            for _ in range(4):
                res[name] = m.solve(x0, x_ref, contacts, feet, neighbours=nb, obstacles=obs)
            assert res[name].status == OK, (name, t, res[name].message)
        a, b = res["casadi"], res["direct"]
        np.testing.assert_allclose(b.x, a.x, rtol=1e-2, atol=1e-3, err_msg=f"t={t}")
        np.testing.assert_allclose(b.u, a.u, atol=1e-2 * np.abs(a.u).max(), err_msg=f"t={t}")
        swing = ~np.repeat(contacts.astype(bool), 3, axis=1)
        assert np.all(b.u[swing] == 0.0)
        assert b.psi2_violation < PSI_TOL


@settings(max_examples=15, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2 ** 16))
def test_direct_plans_keep_psi2(seed, direct_hocbf, robot, srb):
    """Random neighbours closing in and obstacles (as tests/test_nmpc.py's HOCBF property): every
    OK answer of the direct interface keeps psi_2 >= -PSI_TOL (min form: the RTI's 1e-3)."""
    rng = np.random.default_rng(seed)
    N, dt = robot.nmpc.horizon, robot.nmpc.ts_s
    x0, x_ref, contacts, feet = _trot_problem(robot, srb, float(rng.uniform(0, 0.36)))
    k = np.arange(N + 1)[:, None]
    nbs = []
    for _ in range(int(rng.integers(0, 3))):
        r, th = rng.uniform(0.65, 1.5), rng.uniform(-1.2, 1.2)
        p = r * np.array([np.cos(th), np.sin(th)])
        nbs.append(p - k * dt * rng.uniform(0, 0.8) * p / r)
    obs = [[(r + rad) * np.cos(th), (r + rad) * np.sin(th), rad]
           for r, th, rad in (rng.uniform([0.65, -1.5, 0.0], [2.5, 1.5, 0.2]) for _ in range(int(rng.integers(0, 5))))]
    nb = np.stack(nbs, axis=1) if nbs else None
    ob = np.array(obs) if obs else None
    a1_, a2_ = robot.hocbf.alpha1, robot.hocbf.alpha2
    for form, m in direct_hocbf.items():
        m.reset()
        for _ in range(3):
            res = m.solve(x0, x_ref, contacts, feet, neighbours=nb, obstacles=ob)
            if res.status != OK:
                assert res.status in (MAX_ITER, FALLBACK)
                continue
            h = m.hocbf_values(res.x, nb, ob)
            p2 = psi2(h[:-2], h[1:-1], h[2:], a1_, a2_)
            assert p2.min() >= -(1e-3 if form == "min" else PSI_TOL), (form, p2.min())


@pytest.fixture(scope="module")
def direct_hocbf(robot, srb):
    return {f: Nmpc(_direct(robot), srb, n_neighbours=2, n_obstacles=4, formulation=f) for f in ("per_pair", "min")}


def test_structures_are_built_once_per_schedule_and_bounded(robot, srb, monkeypatch):
    """A trot's schedules repeat: a second gait cycle builds no new HPIPM structures; the cache of
    schedules keeps at most ``REDUCTIONS_KEPT`` (the oldest goes)."""
    m = Nmpc(_direct(robot), srb)
    be = m.backend
    period = 2 * robot.gait.step_time_s
    ts = np.arange(0.0, period, robot.nmpc.ts_s)
    for t in ts:
        m.solve(*_trot_problem(robot, srb, float(t)))
    first = be.reductions_built
    assert 0 < first <= len(ts)
    for t in ts + period:
        res = m.solve(*_trot_problem(robot, srb, float(t)))
        assert res.status in (OK, MAX_ITER)
    assert be.reductions_built == first
    monkeypatch.setattr(rti_hpipm, "REDUCTIONS_KEPT", 3)
    be._reduced.clear()
    for t in ts[:6]:
        m.solve(*_trot_problem(robot, srb, float(t)))
    assert len(be._reduced) <= 3


def test_bench_takes_the_interface_as_a_solver_variant(robot):
    solver, cfg = nmpc_bench.solver_variant(robot, "sqp_hpipm:casadi")
    assert solver == "sqp_hpipm" and cfg.nmpc.hpipm_interface == "casadi"
    assert nmpc_bench.solver_variant(robot, "sqp_hpipm:direct")[1].nmpc.hpipm_interface == "direct"
    assert robot.nmpc.hpipm_interface == "direct"  # the default (docs/notes/nmpc.md)
    assert nmpc_bench.solver_variant(robot, "ipopt") == ("ipopt", robot)
    with pytest.raises(ValueError, match="only sqp_hpipm takes an interface"):
        nmpc_bench.solver_variant(robot, "ipopt:direct")
    with pytest.raises(ValueError, match="is not one of"):
        nmpc_bench.solver_variant(robot, "osqp")


def test_prepare_builds_a_trots_schedules_ahead(robot, srb):
    """``Nmpc.prepare`` with the trot's windows (what LocomotionPlanner hands it at construction):
    the solves of a trot period then build nothing; the CasADi interface has nothing to build."""
    m = Nmpc(_direct(robot), srb)
    gait = GaitScheduler(robot.gait.step_time_s)
    N, ts = robot.nmpc.horizon, robot.nmpc.ts_s
    windows = [np.array([gait.trot.contact(t0 + k * ts) for k in range(N)], dtype=float)
               for t0 in np.arange(0.0, gait.trot.period_s, ts)]
    built = m.prepare(windows)
    assert 0 < built <= len(windows) and m.prepare(windows) == 0
    before = m.backend.reductions_built
    for t in np.arange(0.0, gait.trot.period_s, ts):
        m.solve(*_trot_problem(robot, srb, float(t)))
    assert m.backend.reductions_built == before
    assert Nmpc(_interface(robot, "casadi"), srb).prepare(windows) == 0


def test_the_locomotion_planner_prepares_its_nmpc(robot, srb):
    from quadflock.agent.locomotion import LocomotionPlanner
    from quadflock.common.config import AgentCfg
    lp = LocomotionPlanner(robot, srb, AgentCfg(id=1, start=[0.0, 0.0, 0.0], velocity_reference=[0.5, 0.0]))
    assert lp.nmpc.backend.reductions_built >= 2  # the stand and the trot's windows
