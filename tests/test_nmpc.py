"""The NMPC of paper eq. 14 (agent/nmpc/) with both solvers: built once, constraints
respected, never a failed answer, and an SRB closed-loop trot (bench/nmpc.py) tracked
by both, the fast path several times faster than IPOPT-8. The HOCBF: psi_1/psi_2 of every
returned plan (hypothesis), min and per-pair formulations, the range cut, the DNMPC bench."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from quadflock.agent import reference
from quadflock.bench import nmpc as nmpc_bench
from quadflock.agent.cbf import psi2
from quadflock.agent.gait import GaitScheduler
from quadflock.agent.nmpc import FALLBACK, FORMULATIONS, MAX_ITER, OK, SOLVERS, Nmpc, force_violation

TOL_N = 1e-4  # GRF constraint tolerance (N) of a returned plan, both solvers






@pytest.fixture(scope="module")
def nmpcs(robot, srb):
    return {s: Nmpc(robot, srb, solver=s) for s in SOLVERS}


@pytest.fixture(scope="module")
def bench(robot, srb):
    """Both solvers side by side in an SRB closed loop: trot, 0.5 m/s forward, 3 s."""
    return nmpc_bench.run(robot, seconds=3.0, solvers=SOLVERS, steady_from_s=1.5, srb=srb)


def _problem(robot, srb, t=0.0, x0=None):
    """A trot problem at time t: x0 (standing at the nominal height), reference, schedule, feet."""
    n, dt, h = robot.nmpc.horizon, robot.nmpc.ts_s, robot.stand.nominal_height_m
    if x0 is None:
        x0 = np.zeros(12)
        x0[2] = h
    gait = GaitScheduler(robot.gait.step_time_s)
    gait.request("trot", 0.0)
    contacts = gait.schedule(t, n, dt)
    hip = nmpc_bench.hip_offsets(robot, srb)
    feet = np.repeat(nmpc_bench.raibert_foothold(x0[:2], x0[8], x0[3:5], x0[3:5], hip, robot.gait.step_time_s)[None],
                     n, axis=0)
    x_ref = reference.from_velocity(x0, (0.5, 0.0, 0.0), n, dt, h)
    return x0, x_ref, contacts, feet


def _settled(m, x0, x_ref, contacts, feet, steps=5):
    """``m``'s solution after ``steps`` warm-started solves of one problem; it must be usable."""
    for _ in range(steps):
        res = m.solve(x0, x_ref, contacts, feet)
    assert res.status in (OK, MAX_ITER), res.message
    return res


@pytest.mark.parametrize("solver", SOLVERS)
def test_solve_builds_nothing(solver, nmpcs, robot, srb, monkeypatch):
    m = nmpcs[solver]
    m.reset()

    def packed():  # the one CasADi function a step calls (the direct interface's: its stage blocks)
        be = m.backend
        return be.nlp if solver == "ipopt" else be.qp_blocks if be.interface == "direct" else be.rti
    fn = packed()
    ids = (id(fn), id(fn.__this__) if hasattr(fn, "__this__") else None)

    def boom(*a, **k):
        raise AssertionError("solve() created a CasADi object")

    for name in ("nlpsol", "conic", "jacobian", "hessian"):
        monkeypatch.setattr(ca, name, boom)
    monkeypatch.setattr(ca.SX, "sym", boom)
    monkeypatch.setattr(ca.MX, "sym", boom)
    monkeypatch.setattr(ca.Function, "__init__", boom)
    x0, x_ref, contacts, feet = _problem(robot, srb)
    for _ in range(3):
        res = m.solve(x0, x_ref, contacts, feet)
        assert res.status in (OK, MAX_ITER), res.message
    fn2 = packed()
    assert (id(fn2), id(fn2.__this__) if hasattr(fn2, "__this__") else None) == ids


@pytest.mark.parametrize("solver", SOLVERS)
def test_one_solve_respects_the_force_constraints(solver, nmpcs, robot, srb):
    m = nmpcs[solver]
    m.reset()
    x0, x_ref, contacts, feet = _problem(robot, srb, t=0.05)
    assert not contacts.all() and contacts.any()  # trot: swing legs in the horizon
    for _ in range(5):  # warm starts too
        res = m.solve(x0, x_ref, contacts, feet)
    assert res.status in (OK, MAX_ITER), res.message
    assert res.x.shape == (m.N + 1, 12) and res.u.shape == (m.N, 12)
    np.testing.assert_array_equal(res.x[0], x0)
    v = force_violation(res.u, contacts, robot.contact.mu, robot.contact.fz_max_n)
    assert max(v.values()) <= TOL_N, v
    # the stance legs carry the weight (the reference is level, at the nominal height)
    fz = res.u.reshape(m.N, 4, 3)[..., 2].sum(axis=1)
    assert fz.mean() == pytest.approx(srb.mass * 9.81, rel=0.1)
    assert res.defect < 0.1 and np.isfinite(res.cost) and res.iterations > 0


@pytest.mark.parametrize("solver", SOLVERS)
def test_diamond_friction_keeps_the_diagonal_force_inside_mujocos_pyramid(solver, robot, srb):
    """A reference that asks for a hard diagonal push: the paper's box rows let a leg use
    |f_x| + |f_y| up to 2 mu f_z (beyond MuJoCo's pyramidal cone); contact.nmpc_cone = diamond keeps
    every stance leg within |f_x| + |f_y| <= mu f_z, the box rows then hold too."""
    diamond = robot.model_copy(update={"contact": robot.contact.model_copy(update={"nmpc_cone": "diamond"})})
    x0, _, contacts, feet = _problem(robot, srb, t=0.05)
    n, dt, h = robot.nmpc.horizon, robot.nmpc.ts_s, robot.stand.nominal_height_m
    x_ref = reference.from_velocity(x0, (1.5, 1.5, 0.0), n, dt, h)
    worst = {}
    for name, cfg in (("box", robot), ("diamond", diamond)):
        res = _settled(Nmpc(cfg, srb, solver=solver), x0, x_ref, contacts, feet)
        worst[name] = force_violation(res.u, contacts, robot.contact.mu, robot.contact.fz_max_n, "diamond")["pyramid"]
        assert max(force_violation(res.u, contacts, robot.contact.mu, robot.contact.fz_max_n).values()) <= TOL_N
    assert worst["box"] > 1.0, worst  # newtons beyond the diamond
    assert worst["diamond"] <= TOL_N, worst


@pytest.mark.parametrize("solver", SOLVERS)
def test_non_finite_input_gives_a_finite_fallback(solver, nmpcs, robot, srb):
    m = nmpcs[solver]
    m.reset()
    x0, x_ref, contacts, feet = _problem(robot, srb, t=0.05)
    bad = x0.copy()
    bad[4] = np.nan
    first = m.solve(bad, x_ref, contacts, feet)  # no previous solution: a hover plan
    assert first.status == FALLBACK and "x0" in first.message
    assert np.isfinite(first.x).all() and np.isfinite(first.u).all()
    good = m.solve(x0, x_ref, contacts, feet)
    assert good.status in (OK, MAX_ITER)
    res = m.solve(bad, x_ref, contacts, feet)
    assert res.status == FALLBACK and "shifted previous" in res.message
    assert np.isfinite(res.x).all() and np.isfinite(res.u).all()
    np.testing.assert_array_equal(res.x[:-1], good.x[1:])
    # the last knot moves on at its own velocity (a repeated knot is a kink neighbours' HOCBF rows read)
    dt = robot.nmpc.ts_s
    np.testing.assert_allclose(res.x[-1, :3], good.x[-1, :3] + dt * good.x[-1, 3:6], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(res.x[-1, 3:], good.x[-1, 3:])
    np.testing.assert_allclose(np.diff(res.x[-3:, :2], axis=0)[-1], dt * good.x[-1, 3:5], rtol=0, atol=1e-12)
    assert max(force_violation(res.u, contacts, robot.contact.mu, robot.contact.fz_max_n).values()) <= TOL_N
    for what in ("x_ref", "feet"):
        args = {"x0": x0, "x_ref": x_ref.copy(), "contacts": contacts, "feet": feet.copy()}
        if what == "x_ref":
            args["x_ref"][3, 2] = np.inf
        else:
            args["feet"][0][contacts[0]] = np.nan  # a stance foot
        assert m.solve(**args).status == FALLBACK
    swing_nan = feet.copy()
    swing_nan[~contacts] = np.nan  # swing feet are never read
    assert m.solve(x0, x_ref, contacts, swing_nan).status in (OK, MAX_ITER)


def test_closed_loop_trot_is_tracked_by_both_solvers(bench):
    for solver, r in bench["solvers"].items():
        tr = r["tracking"]
        assert FALLBACK not in r["status_counts"], (solver, r["status_counts"])
        assert tr["vx_rel_err"] < 0.10, (solver, tr)
        assert tr["vel_rms_mps"] < 0.05, (solver, tr)  # 10% of the 0.5 m/s command
        assert tr["height_rms_m"] < 0.01 and tr["max_tilt_rad"] < 0.2, (solver, tr)
        assert max(r["violation_n"].values()) <= TOL_N, (solver, r["violation_n"])
    a, b = (bench["solvers"][s]["tracking"]["vel_rms_mps"] for s in SOLVERS)
    assert b <= 1.1 * a + 1e-3  # the fast path tracks no worse than IPOPT-8


def test_fast_solver_is_several_times_faster_than_ipopt(bench, record_property):
    ratio = bench["ratio_to_ipopt"]["sqp_hpipm"]
    ms = {s: bench["solvers"][s]["solve_ms"] for s in SOLVERS}
    record_property("median_ratio", ratio["median"])
    print(f"\nsolve ms: {ms}\nsqp_hpipm / ipopt: median {ratio['median']:.3f}, p99 {ratio['p99']:.3f}")
    assert ratio["median"] < 0.3


def test_reference_from_velocity():
    x0 = np.zeros(12)
    x0[:3], x0[8] = [1.0, 2.0, 0.2], np.pi / 2  # facing +y
    ref = reference.from_velocity(x0, (0.5, 0.0, 0.0), 10, 0.01, 0.28)
    assert ref.shape == (11, 12)
    np.testing.assert_allclose(ref[:, 2], 0.28)
    np.testing.assert_allclose(ref[:, 3:5], np.tile([0.0, 0.5], (11, 1)), atol=1e-12)
    np.testing.assert_allclose(ref[-1, :2], [1.0, 2.05], atol=1e-12)
    turn = reference.from_velocity(x0, (0.0, 0.0, 1.0), 10, 0.01, 0.28)
    np.testing.assert_allclose(turn[:, 8], np.pi / 2 + 0.01 * np.arange(11))
    np.testing.assert_allclose(turn[:, 11], 1.0)
    table_t = np.array([0.0, 1.0])
    table_x = np.zeros((2, 12))
    table_x[1, 0], table_x[:, 8] = 1.0, [3.0, -3.0]  # yaw crosses +-pi: unwrapped
    s = reference.from_table(table_t, table_x, 0.5, 2, 0.25)
    np.testing.assert_allclose(s[:, 0], [0.5, 0.75, 1.0])
    assert abs(s[0, 8] - np.pi) < 0.01


def test_psi2_matches_its_definition_on_floats_and_symbols():
    h = (1.0, 0.8, 0.7)
    psi1_0 = h[1] - h[0] + 0.1 * h[0]
    psi1_1 = h[2] - h[1] + 0.1 * h[1]
    assert psi2(*h, 0.1, 0.05) == pytest.approx(psi1_1 - psi1_0 + 0.05 * psi1_0)
    s = ca.SX.sym("h", 3)
    f = ca.Function("psi2", [s], [psi2(s[0], s[1], s[2], 0.1, 0.05)])
    assert float(f(h)) == pytest.approx(psi2(*h, 0.1, 0.05))


# ------------------------------------------------------------------------------------- HOCBF
OBSTACLE = (1.2, 0.05)  # straight ahead of a robot walking +x from the origin


@pytest.fixture(scope="module")
def bench_obstacle(robot, srb):
    """Both solvers with the HOCBF on one obstacle in the way of the 0.5 m/s command, 3 s."""
    return nmpc_bench.run(robot, seconds=3.0, solvers=SOLVERS, steady_from_s=1.5, srb=srb, obstacles=[OBSTACLE])


def test_hocbf_keeps_the_closed_loop_out_of_the_obstacle(bench_obstacle, robot):
    for solver, r in bench_obstacle["solvers"].items():
        assert FALLBACK not in r["status_counts"], (solver, r["status_counts"])
        assert r["min_h_m"] > -5e-3, (solver, r["min_h_m"])  # d_th = 0.6 m kept to 5 mm (RTI: linearised)
        assert r["min_psi2_of_plans"] > -1e-3, (solver, r["min_psi2_of_plans"])
        assert max(r["violation_n"].values()) <= TOL_N, (solver, r["violation_n"])
    # without it the same command walks through: 0.5 m/s * 3 s from x = 0 passes x = 1.2
    assert bench_obstacle["solvers"]["sqp_hpipm"]["final_x_m"] < OBSTACLE[0]


@pytest.mark.parametrize("solver", SOLVERS)
def test_hocbf_plan_satisfies_psi2_with_a_neighbour_and_obstacles(solver, robot, srb):
    m = Nmpc(robot, srb, solver=solver, n_neighbours=2, n_obstacles=3)
    x0, x_ref, contacts, feet = _problem(robot, srb, t=0.05)
    x0 = x0.copy()
    x0[3] = 0.5  # already walking at the command
    x_ref = reference.from_velocity(x0, (0.5, 0.0, 0.0), m.N, m.dt, robot.stand.nominal_height_m)
    k = np.arange(m.N + 1)
    # a neighbour 0.75 m ahead coming at us at 0.5 m/s: psi_2 >= 0 binds on the closing speed
    neighbours = np.column_stack([0.75 - 0.5 * m.dt * k, np.full(m.N + 1, 0.1)])[:, None, :]
    obstacles = np.array([[0.3, 0.75, 0.05], [3.0, 3.0, 0.0]])  # one near (radius 5 cm), one far; a slot unused
    for _ in range(10):  # IPOPT-8 needs a few warm starts to converge with psi_2 active
        res = m.solve(x0, x_ref, contacts, feet, neighbours=neighbours, obstacles=obstacles)
    assert res.status in (OK, MAX_ITER), res.message
    h = m.barrier(res.x, neighbours, obstacles)
    assert h[0] > 0
    p2 = psi2(h[:-2], h[1:-1], h[2:], robot.hocbf.alpha1, robot.hocbf.alpha2)
    assert p2.min() > -1e-4, p2
    # the constraint binds: the plan brakes, where the unconstrained one keeps walking
    free = Nmpc(robot, srb, solver=solver)
    for _ in range(4):
        ref_res = free.solve(x0, x_ref, contacts, feet)
    assert res.x[-1, 0] < ref_res.x[-1, 0] - 1e-3
    with pytest.raises(ValueError, match="neighbours"):
        m.solve(x0, x_ref, contacts, feet, neighbours=np.zeros((m.N, 1, 2)))  # not N+1 stages
    with pytest.raises(ValueError, match="obstacles"):
        Nmpc(robot, srb, solver=solver, n_neighbours=1).solve(x0, x_ref, contacts, feet, obstacles=obstacles)
    # more neighbours than slots: the nearest two fill them, the third is counted
    three = np.concatenate([neighbours, neighbours + [0.0, 1.0], neighbours + [0.0, 2.0]], axis=1)
    res3 = m.solve(x0, x_ref, contacts, feet, neighbours=three, obstacles=obstacles)
    assert (res3.neighbours_used, res3.neighbours_dropped) == (2, 1) and "range cut" in res3.message
    assert (res3.obstacles_used, res3.obstacles_dropped) == (1, 0)  # (3, 3) is 4.2 m away: beyond the range cut
    bad = neighbours.copy()
    bad[2, 0, 1] = np.nan
    assert m.solve(x0, x_ref, contacts, feet, neighbours=bad, obstacles=obstacles).status == FALLBACK


# ------------------------------------------------- HOCBF properties, formulations, range cut
PSI_TOL = 1e-4  # psi_2 (m) of a converged answer: IPOPT's constr_viol_tol; the RTI's linearisation error is ~1e-5
# the RTI's min form, where two barriers cross inside the horizon: the min's kink is linearised on
# one branch (one re-linearisation, nmpc.hpipm_min_resolve, catches most); seen up to 4e-4 on the bench
PSI_TOL_MIN_RTI = 1e-3


@pytest.fixture(scope="module")
def hocbf_nmpcs(robot, srb):
    """Every solver x formulation, 2 neighbour and 4 obstacle slots."""
    return {(s, f): Nmpc(robot, srb, solver=s, n_neighbours=2, n_obstacles=4, formulation=f)
            for s in SOLVERS for f in FORMULATIONS}


def _random_hocbf_case(robot, srb, rng):
    """A trot problem at speed with 0-2 neighbours closing in and 0-4 obstacles, all in the safe set."""
    N, dt = robot.nmpc.horizon, robot.nmpc.ts_s
    x0, _, contacts, feet = _problem(robot, srb, t=float(rng.uniform(0, 0.36)))
    x0 = x0.copy()
    x0[3] = rng.uniform(0, 0.6)
    x_ref = reference.from_velocity(x0, (0.5, 0.0, 0.0), N, dt, robot.stand.nominal_height_m)
    k = np.arange(N + 1)[:, None]
    nbs = []
    for _ in range(int(rng.integers(0, 3))):
        r, th = rng.uniform(0.65, 1.5), rng.uniform(-1.2, 1.2)
        p = r * np.array([np.cos(th), np.sin(th)])
        nbs.append(p - k * dt * rng.uniform(0, 0.8) * p / r)  # coming at us
    obs = []
    for _ in range(int(rng.integers(0, 5))):
        r, th, rad = rng.uniform(0.65, 2.5), rng.uniform(-1.5, 1.5), rng.uniform(0, 0.2)
        obs.append([(r + rad) * np.cos(th), (r + rad) * np.sin(th), rad])
    return x0, x_ref, contacts, feet, (np.stack(nbs, axis=1) if nbs else None), (np.array(obs) if obs else None)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2 ** 16))
def test_psi_of_the_returned_plan_satisfies_the_hocbf(seed, hocbf_nmpcs, robot, srb):
    """psi_1 and psi_2 computed from each NMPC's own returned predictions (cold start and two warm
    starts): every converged (OK) answer keeps psi_2 >= 0 to PSI_TOL (the RTI's min form to
    PSI_TOL_MIN_RTI), and psi_1 >= 0 over the
    horizon whenever x0 is in S_1 (psi_1(x_0) >= 0); an iteration-limited one (MAX_ITER: IPOPT-8,
    or HPIPM at its iteration cap, stopped before their tolerance) misses by the
    ``psi2_violation`` it reports (IPOPT up to ~6e-3 from a cold start, ~1e-3 warm)."""
    x0, x_ref, contacts, feet, nb, obs = _random_hocbf_case(robot, srb, np.random.default_rng(seed))
    a1_, a2_ = robot.hocbf.alpha1, robot.hocbf.alpha2
    answered = 0
    for (solver, form), m in hocbf_nmpcs.items():
        m.reset()
        for _ in range(3):
            res = m.solve(x0, x_ref, contacts, feet, neighbours=nb, obstacles=obs)
            if res.status == FALLBACK:
                continue
            answered += 1
            h = m.hocbf_values(res.x, nb, obs)  # (N+1, 1) min form, (N+1, J+L) per pair
            p2 = psi2(h[:-2], h[1:-1], h[2:], a1_, a2_)
            assert res.psi2_violation == pytest.approx(max(0.0, -p2.min()), abs=1e-12)
            if res.status == MAX_ITER:
                assert p2.min() >= -2e-2, (solver, form, p2.min())
            else:
                tol = PSI_TOL_MIN_RTI if (solver, form) == ("sqp_hpipm", "min") else PSI_TOL
                assert p2.min() >= -tol, (solver, form, res.status, p2.min())
                p1 = h[1:] - h[:-1] + a1_ * h[:-1]
                in_s1 = p1[0] >= 0
                assert not in_s1.any() or p1[:, in_s1].min() >= -tol, (solver, form, p1.min())
    assert answered >= 10  # (3 solves x 4 problems: FALLBACK is the exception)


@pytest.mark.parametrize("solver", SOLVERS)
def test_per_pair_keeps_every_pair_where_min_keeps_the_nearest(solver, robot, srb):
    """Two obstacles either side of the path and a neighbour ahead: per_pair constrains each,
    min the nearest; both answers keep every pair's h >= 0 over the horizon."""
    x0, x_ref, contacts, feet = _problem(robot, srb, t=0.05)
    x0 = x0.copy()
    x0[3] = 0.5
    x_ref = reference.from_velocity(x0, (0.5, 0.0, 0.0), robot.nmpc.horizon, robot.nmpc.ts_s,
                                    robot.stand.nominal_height_m)
    k = np.arange(robot.nmpc.horizon + 1)[:, None]
    nb = np.hstack([0.7 - 0.3 * 0.01 * k, np.full_like(k, 0.05, dtype=float)])[:, None, :]
    obs = np.array([[0.2, 0.68, 0.0], [0.2, -0.7, 0.05]])
    for form in FORMULATIONS:
        m = Nmpc(robot, srb, solver=solver, n_neighbours=1, n_obstacles=2, formulation=form)
        assert m.n_h == (1 if form == "min" else 3)
        for _ in range(6):
            res = m.solve(x0, x_ref, contacts, feet, neighbours=nb, obstacles=obs)
        assert res.status in (OK, MAX_ITER), res.message
        pairs = m.barrier_pairs(res.x, nb, obs)
        assert pairs.min() > 0, (form, pairs.min())
        assert res.psi2_violation < (5e-3 if res.status == MAX_ITER and solver == "ipopt" else PSI_TOL)


def test_problem_size_does_not_grow_with_the_map(robot, srb):
    """The range cut: 5 or 500 obstacles in the map, the same compiled problem (8 slots), the
    nearest in range used; the selection's cost is small beside the solve."""
    import time

    m = Nmpc(robot, srb, n_neighbours=1, n_obstacles=robot.hocbf.max_obstacles)
    nw, fn = m.backend.nw, m.backend.qp_blocks
    x0, x_ref, contacts, feet = _problem(robot, srb, t=0.05)
    rng = np.random.default_rng(0)
    cpu = {}
    for n in (5, 500):
        obs = np.column_stack([rng.uniform(-15, 15, (n, 2)), np.full(n, 0.1)])
        obs[:, :2][np.linalg.norm(obs[:, :2], axis=1) < 1.0] += 2.0  # none on the robot
        m.reset()
        ts = []
        for _ in range(12):
            c0 = time.thread_time()
            res = m.solve(x0, x_ref, contacts, feet, obstacles=obs)
            ts.append(time.thread_time() - c0)
            assert res.status in (OK, MAX_ITER), res.message
        in_range = int(np.sum(np.linalg.norm(obs[:, :2] - x0[:2], axis=1) - 0.1 <= robot.hocbf.obstacle_range_m))
        assert res.obstacles_used == min(in_range, m.n_obstacles)
        assert res.obstacles_dropped == max(in_range - m.n_obstacles, 0)
        cpu[n] = float(np.median(ts))
    assert m.backend.nw == nw and m.backend.qp_blocks is fn
    print(f"\nsolve CPU ms median: 5 obstacles {cpu[5] * 1e3:.2f}, 500 obstacles {cpu[500] * 1e3:.2f}")
    assert cpu[500] < 1.5 * cpu[5] + 0.5e-3


def test_dnmpc_bench_runs_every_configuration(robot, srb):
    r = nmpc_bench.run_dnmpc(robot, agents=(2,), obstacles=(5, 40), solvers=("sqp_hpipm",), seconds=0.3, srb=srb)
    assert [(x["obstacles"], x["formulation"]) for x in r["runs"]] == [(5, "min"), (5, "per_pair"), (40, "min"),
                                                                      (40, "per_pair")]
    for x in r["runs"]:
        assert FALLBACK not in x["status_counts"], x
        assert {"median", "p99"} <= set(x["solve_ms"]) and {"median", "p99"} <= set(x["cpu_ms"])
        assert x["obstacles_used_mean"] <= robot.hocbf.max_obstacles
        assert x["min_h_agents_m"] > 0 and x["min_h_obstacles_m"] > 0


@pytest.mark.parametrize("solver", SOLVERS)
def test_consensus_gain_scales_the_lj_term(solver, robot, srb):
    """``consensus_gain`` (consensus.goal_fade_m near the goal): 0 gives the plan of the NMPC built
    without the LJ term (the HOCBF kept), 1 the full term; the reported cost scales with it."""
    x0, x_ref, contacts, feet = _problem(robot, srb, t=0.05)
    N = robot.nmpc.horizon
    nb = np.tile([[[0.0, 0.8]]], (N + 1, 1, 1))  # inside the LJ equilibrium: repulsion
    plans = {}
    for name, kw, gain in (("off", {"consensus": False}, 1.0), ("g0", {}, 0.0), ("g1", {}, 1.0)):
        m = Nmpc(robot, srb, solver=solver, n_neighbours=1, **kw)
        for _ in range(3):
            r = m.solve(x0, x_ref, contacts, feet, neighbours=nb, consensus_gain=gain)
        plans[name] = r
    np.testing.assert_allclose(plans["g0"].x, plans["off"].x, atol=1e-7)
    assert abs(plans["g1"].x[-1, 1] - plans["off"].x[-1, 1]) > 1e-4  # pushed away from the neighbour
    m = Nmpc(robot, srb, solver=solver, n_neighbours=1)
    full = m.consensus_cost(plans["g1"].x, nb)
    assert m.consensus_cost(plans["g1"].x, nb, consensus_gain=0.25) == pytest.approx(0.25 * full)
    with pytest.raises(ValueError, match="consensus_gain"):
        m.solve(x0, x_ref, contacts, feet, neighbours=nb, consensus_gain=1.5)


@pytest.mark.parametrize("formulation", FORMULATIONS)
def test_named_constraints_are_reported_by_name(formulation, robot, srb):
    """The problem registers its constraints by name; every accepted answer reports the worst
    violation of each (a plan pushed into a neighbour's psi_2 shows under its slot's name)."""
    m = Nmpc(robot, srb, n_neighbours=1, n_obstacles=1, formulation=formulation)
    hocbf = ["hocbf/min"] if formulation == "min" else ["hocbf/neighbour_0", "hocbf/obstacle_0"]
    assert list(m.problem.constraints) == ["dynamics", "friction_cone/FL", "friction_cone/FR", "friction_cone/RL",
                                          "friction_cone/RR", "accel/lon", "accel/lat", *hocbf]
    x0, x_ref, contacts, feet = _problem(robot, srb, t=0.05)
    k = np.arange(m.N + 1)
    ahead = np.column_stack([0.62 - 0.5 * m.dt * k, np.zeros(m.N + 1)])[:, None, :]  # closing, nearly at d_th
    res = m.solve(x0, x_ref, contacts, feet, neighbours=ahead, obstacles=np.array([[5.0, 5.0, 0.1]]))
    assert res.status != FALLBACK, res.message
    assert set(res.violations) == set(m.problem.constraints) | {"fz_bounds", "swing"}
    assert all(v >= 0.0 for v in res.violations.values())
    assert res.violations["dynamics"] == res.defect
    assert res.psi2_violation == max(res.violations[h] for h in hocbf)
    assert max(res.violations[f"friction_cone/{leg}"] for leg in ("FL", "FR", "RL", "RR")) <= TOL_N
    if formulation == "per_pair":
        assert res.violations["hocbf/obstacle_0"] == 0.0  # 7 m away: never binding


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_plans_evaluation_read_late_is_the_one_read_at_once(solver, robot, srb):
    """``NmpcResult``'s cost and named violations are worked out on first read, from copies: read
    after two more solves on the same Nmpc (its buffers and warm start reused, the returned arrays
    overwritten), they are the ones an identical Nmpc gives when read at once."""
    x0, x_ref, contacts, feet = _problem(robot, srb, t=0.05)
    now, late = (Nmpc(robot, srb, solver=solver, n_neighbours=1, n_obstacles=1) for _ in range(2))
    k = np.arange(now.N + 1)
    ahead = np.column_stack([0.62 - 0.5 * now.dt * k, np.zeros(k.size)])[:, None, :]
    kw = dict(neighbours=ahead, obstacles=np.array([[1.5, 0.3, 0.1]]))
    first = now.solve(x0, x_ref.copy(), contacts, feet, **kw)
    read = (first.cost, first.psi2_violation, dict(first.violations))
    held = late.solve(x0, x_ref.copy(), contacts, feet, **kw)
    for t in (0.06, 0.07):
        x0b, x_refb, cb, fb = _problem(robot, srb, t=t)
        late.solve(x0b, x_refb, cb, fb, **kw)
        held.x[:] = 0.0  # a caller may scribble on the arrays it was given
    assert np.isfinite(read[0]) and set(read[2]) >= set(now.problem.constraints)
    assert (held.cost, held.psi2_violation, held.violations) == read


@pytest.mark.parametrize("solver", SOLVERS)
def test_trunk_frame_acceleration_bound_binds_by_name(solver, robot, srb):
    """nmpc.accel_lon/lat_max_mps2 (ours; 6 m/s^2 by default): a reference that asks a standing
    trunk, yawed 0.8 rad, for 1 m/s sideways plans more lateral acceleration than 2 m/s^2 unbounded;
    with the bounds every stage's sum f_xy / m, in the trunk frame of x0's yaw, stays within them,
    reported as accel/lon and accel/lat; with both None (the paper's) no such rows are built."""
    n, dt, h = robot.nmpc.horizon, robot.nmpc.ts_s, robot.stand.nominal_height_m
    x0 = np.zeros(12)
    x0[2], x0[8] = h, 0.8
    _, _, contacts, feet = _problem(robot, srb, t=0.05, x0=x0)
    x_ref = reference.from_velocity(x0, (0.3, 1.0, 0.0), n, dt, h)
    bounded = _accel_bound(robot, 1.5, 2.0)
    acc = {}
    for name, cfg in (("free", _accel_bound(robot, None, None)), ("bounded", bounded)):
        m = Nmpc(cfg, srb, solver=solver)
        res = _settled(m, x0, x_ref, contacts, feet)
        acc[name] = m.problem.accel_values(res.u, x0[8])
        if name == "free":
            assert not any(k.startswith("accel/") for k in m.problem.constraints)
        else:
            assert [k for k in m.problem.constraints if k.startswith("accel/")] == ["accel/lon", "accel/lat"]
            assert res.violations["accel/lon"] <= 1e-4 and res.violations["accel/lat"] <= 1e-4, res.violations
    assert np.abs(acc["free"]["lat"]).max() > 2.5, acc["free"]
    assert np.abs(acc["bounded"]["lat"]).max() <= 2.0 + 1e-4
    assert np.abs(acc["bounded"]["lon"]).max() <= 1.5 + 1e-4
    assert np.abs(acc["bounded"]["lat"]).max() > 1.9  # the bound binds: the plan still pushes up to it


@pytest.mark.parametrize("solver", SOLVERS)
def test_min_form_kink_forces_a_violent_plan_where_per_pair_does_not(solver, robot, srb):
    """The falls of docs/notes/lateral.md in one solve: a neighbour receding at 1.5 m/s (h rising
    1.5 cm per step) and an obstacle 0.65 m beside (h nearly flat) hand eq. 17's min over to the
    obstacle mid-horizon; psi_2 of the min then sees Delta^2 h ~ -1.5 cm per step^2 at the kink (the
    allowed -alpha_2 psi_1 is ~ -3.5 mm), though neither pair's own psi_2 is near binding. The min
    form plans > 10 m/s^2 sideways and a foot at >= 200 N (an A1 cannot carry that); per_pair,
    each pair its own psi_2 >= 0, plans a normal step (< 7 m/s^2, < 150 N) and satisfies every row."""
    n, dt, h = robot.nmpc.horizon, robot.nmpc.ts_s, robot.stand.nominal_height_m
    x0 = np.zeros(12)
    x0[2], x0[3] = h, 0.3
    _, _, contacts, feet = _problem(robot, srb, t=0.05, x0=x0)
    x_ref = reference.from_velocity(x0, (0.3, 0.0, 0.0), n, dt, h)
    k = np.arange(n + 1)
    nb = np.column_stack([0.3 * dt * k, -(1.2 + 1.5 * dt * k)])[:, None, :]  # h = 0.6 at k = 0, receding
    obs = np.array([[0.0, 1.35, 0.1]])  # h = 0.65 beside the robot
    plans = {}
    free = _accel_bound(robot, None, None)  # the mechanism as measured: no acceleration bound
    for form in FORMULATIONS:
        m = Nmpc(free, srb, solver=solver, n_neighbours=1, n_obstacles=1, formulation=form)
        for _ in range(3):
            res = m.solve(x0, x_ref, contacts, feet, neighbours=nb, obstacles=obs)
        assert res.status in (OK, MAX_ITER), res.message
        hp = m.barrier_pairs(res.x, nb, obs)
        assert hp[0, 0] < hp[0, 1] and hp[-1, 0] > hp[-1, 1]  # the nearest switches within the horizon
        plans[form] = (np.abs(m.problem.accel_values(res.u, 0.0)["lat"]).max(), res.u.reshape(-1, 4, 3)[..., 2].max(),
                       res.psi2_violation)
    assert plans["min"][0] > 10.0 and plans["min"][1] >= 200.0, plans
    assert plans["per_pair"][0] < 7.0 and plans["per_pair"][1] < 150.0 and plans["per_pair"][2] <= 1e-6, plans


def _walking(robot, srb):
    """``_problem`` at t = 0.05 s for a robot already walking +x at the 0.5 m/s it is commanded."""
    x0, _, contacts, feet = _problem(robot, srb, t=0.05)
    x0 = x0.copy()
    x0[3] = 0.5
    x_ref = reference.from_velocity(x0, (0.5, 0.0, 0.0), robot.nmpc.horizon, robot.nmpc.ts_s,
                                    robot.stand.nominal_height_m)
    return x0, x_ref, contacts, feet


def _accel_bound(robot, lon, lat):
    """``robot`` with nmpc.accel_lon/lat_max_mps2 set (None: unbounded, the paper's)."""
    return robot.model_copy(update={"nmpc": robot.nmpc.model_copy(
        update={"accel_lon_max_mps2": lon, "accel_lat_max_mps2": lat})})


@pytest.mark.parametrize("solver", SOLVERS)
def test_acceleration_bound_yields_to_the_hocbf(solver, robot, srb):
    """A neighbour 0.75 m ahead closing at 1 m/s: stopping in time needs more than 2 m/s^2, so with
    the bound at 2 the HOCBF and the bound cannot both hold. The step is solved again without the
    bound (counted, named in the message) and keeps psi_2 >= 0; the released RTI plan is the
    unbounded NMPC's; once a plan no longer reaches the bound, the next step has it again. A
    walk with nothing in the way never releases it."""
    x0, x_ref, contacts, feet = _walking(robot, srb)
    N, dt = robot.nmpc.horizon, robot.nmpc.ts_s
    k = np.arange(N + 1)
    ahead = np.column_stack([0.75 - 0.5 * dt * k, np.full(N + 1, 0.1)])[:, None, :]
    tight = Nmpc(_accel_bound(robot, 2.0, 2.0), srb, solver=solver, n_neighbours=1)
    free = Nmpc(_accel_bound(robot, None, None), srb, solver=solver, n_neighbours=1)
    tol = 5e-3 if solver == "ipopt" else PSI_TOL
    res = tight.solve(x0, x_ref, contacts, feet, neighbours=ahead)
    ref = free.solve(x0, x_ref, contacts, feet, neighbours=ahead)
    for _ in range(3):  # every step keeps psi_2, released while the plan brakes beyond the bound
        assert res.status in (OK, MAX_ITER) and res.psi2_violation <= tol, res
        if np.abs(tight.problem.accel_values(res.u, x0[8])["lon"]).max() > 2.0 + 1e-3:
            assert "acceleration bound released" in res.message, res.message
        res = tight.solve(x0, x_ref, contacts, feet, neighbours=ahead)
        ref = free.solve(x0, x_ref, contacts, feet, neighbours=ahead)
    assert tight.accel_releases >= 1  # (IPOPT-8's cold start stops short of the bound: from its first warm start)
    assert np.abs(tight.problem.accel_values(res.u, x0[8])["lon"]).max() > 2.0  # it brakes harder than the bound
    if solver == "sqp_hpipm":  # (IPOPT-8's iterates stop short of convergence: two warm-start chains differ)
        np.testing.assert_allclose(res.x[:, :6], ref.x[:, :6], atol=5e-3)  # the unbounded NMPC's COM plan
    # nothing ahead: the released state ends with the first plan inside the bound
    far = np.column_stack([5.0 + 0.0 * k, np.full(N + 1, 5.0)])[:, None, :]
    n0 = tight.accel_releases
    for _ in range(3):
        res = tight.solve(x0, x_ref, contacts, feet, neighbours=far)
    assert tight.accel_releases <= n0 + 1 and "released" not in res.message, res.message
    walk = Nmpc(robot, srb, solver=solver, n_neighbours=1)
    for _ in range(5):
        walk.solve(x0, x_ref, contacts, feet, neighbours=far)
    assert walk.accel_releases == 0


def test_the_papers_circular_cone_keeps_diagonal_forces_inside_the_circle(robot, srb):
    """contact.nmpc_cone = cone (eq. 14's FC, --preset paper) with IPOPT (the paper's solver): a trunk
    yawed 0.8 rad asked for a fast diagonal walk pushes the stance feet diagonally; the box lets a
    foot ask for up to sqrt(2) mu f_z there, the circular cone keeps |f_t| <= mu f_z in every
    answer IPOPT-8 gives (an iterate that violates it is refused by the facade's force check), one
    named row per leg. The RTI refuses the circular cone (its row, linearised about a leg entering
    stance, bounds no tangential force)."""
    n, dt, h = robot.nmpc.horizon, robot.nmpc.ts_s, robot.stand.nominal_height_m
    x0 = np.zeros(12)
    x0[2], x0[8] = h, 0.8
    _, _, contacts, feet = _problem(robot, srb, t=0.05, x0=x0)
    x_ref = reference.from_velocity(x0, (1.0, 1.0, 0.0), n, dt, h)
    free = _accel_bound(robot, None, None)
    excess = {}
    for shape in ("box", "cone"):
        cfg = free.model_copy(update={"contact": free.contact.model_copy(update={"nmpc_cone": shape})})
        m = Nmpc(cfg, srb, solver="ipopt")
        assert m.problem.constraints["friction_cone/FL"] == (1 if shape == "cone" else 4)
        ratios = []
        for _ in range(6):
            res = m.solve(x0, x_ref, contacts, feet)
            if res.status == FALLBACK:
                continue
            f = res.u.reshape(-1, 4, 3)
            st = contacts[:len(f)].astype(bool)
            ratios.append(float((np.hypot(f[..., 0], f[..., 1])[st] / np.maximum(f[..., 2][st], 1e-9)).max()))
            assert max(res.violations[f"friction_cone/{leg}"] for leg in ("FL", "FR", "RL", "RR")) <= TOL_N
        assert len(ratios) >= 3, shape
        excess[shape] = max(ratios)
    assert excess["box"] > robot.contact.mu * 1.05, excess  # the box's corner: beyond the circle
    assert excess["cone"] <= robot.contact.mu * (1 + 1e-4), excess
    cone = free.model_copy(update={"contact": free.contact.model_copy(update={"nmpc_cone": "cone"})})
    with pytest.raises(ValueError, match="sqp_hpipm takes the linear cones"):
        Nmpc(cone, srb, solver="sqp_hpipm")


@pytest.mark.parametrize("solver", SOLVERS)
def test_lj_term_yields_to_a_neighbour_walking_the_other_way(solver, robot, srb):
    """consensus.yield_opposed (ours, off by default): a neighbour 1.4 m to the side (inside the LJ
    term's reach, beyond its well: attraction) walking the other way gets no LJ term, so the plan
    is the one without consensus; one walking our way keeps it (the plan is pulled toward it); off,
    both pull."""
    x0, x_ref, contacts, feet = _walking(robot, srb)
    N, dt = robot.nmpc.horizon, robot.nmpc.ts_s
    k = np.arange(N + 1)
    against = np.column_stack([1.0 - 0.5 * dt * k, np.full(N + 1, 1.4)])[:, None, :]
    along = np.column_stack([0.5 * dt * k, np.full(N + 1, 1.4)])[:, None, :]
    on = robot.model_copy(update={"consensus": robot.consensus.model_copy(update={"yield_opposed": True})})
    plans = {}
    for name, cfg, nb, kw in (("alone", robot, against, {"consensus": False}), ("on_against", on, against, {}),
                              ("on_along", on, along, {}), ("off_against", robot, against, {})):
        m = Nmpc(cfg, srb, solver=solver, n_neighbours=1, **kw)
        for _ in range(3):
            r = m.solve(x0, x_ref, contacts, feet, neighbours=nb)
        assert r.status in (OK, MAX_ITER), (name, r.message)
        plans[name] = r.x
    np.testing.assert_allclose(plans["on_against"], plans["alone"], atol=1e-7)  # yielded: no LJ term
    assert plans["off_against"][-1, 1] - plans["alone"][-1, 1] > 1e-4  # pulled toward y = 1.4
    assert plans["on_along"][-1, 1] - plans["alone"][-1, 1] > 1e-4
    pb = Nmpc(on, srb, n_neighbours=1).problem
    assert pb.yielding(np.array([0.05, 0.0]), against).tolist() == [True]
    assert pb.yielding(np.array([0.05, 0.0]), along).tolist() == [False]
    assert pb.yielding(np.array([0.0, 0.0]), against).tolist() == [False]  # standing: no direction to oppose
