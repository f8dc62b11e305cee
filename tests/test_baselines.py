"""The paper's V-C baselines: ``euclid_lip`` (a DNMPC on the LIP with Euclidean distance
constraints) and ``wbc_cbf`` (the SRB NMPC without CBFs, a first-order CBF in the WBC QP).

Their maths unit tested (LIP dynamics and GRF split, the WBC's CBF row against a finite
difference of the COM velocity), the LIP NMPC's constraints on its own predictions, and
closed loops in MuJoCo: each walks to its goal without falling, and each keeps d_th from an
obstacle its reference runs straight into."""
from __future__ import annotations

import functools
import math

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings, strategies as st

from quadflock.agent import wbc_tasks as T
from quadflock.agent.controller import PlanContext
from quadflock.agent.locomotion import LocomotionController
from quadflock.agent.main import make_core
from quadflock.agent.osdcp import NeighbourEstimate
from quadflock.agent.state import Measurement
from quadflock.agent.lip_nmpc import (LipNmpc, balance_moments, com_moment, cop_from_weights, lip_acceleration,
                                      lip_discrete, lip_grfs, lip_rollout, lip_step, project_weights, select_slots)
from quadflock.common import a1
from quadflock.common.config import AgentCfg, CONFIG_DIR, ScenarioConfig, load_robot, load_scenario, parse, robot_for
from quadflock.common.planfile import save_plan
from quadflock.ops.inprocess import plan_for, run_inprocess
from quadflock.ops.logs import odom_tracks

ROBOT = load_robot("a1")
G = 9.81
H = 0.3
# the A1's feet under the trunk (x, y, z = 0), legs FL FR RL RR
FEET = np.array([[0.18, 0.13, 0.0], [0.18, -0.13, 0.0], [-0.18, 0.13, 0.0], [-0.18, -0.13, 0.0]])


# --------------------------------------------------------------------------- LIP maths
def test_lip_discrete_matches_a_fine_integration():
    A, B = lip_discrete(H, 0.01)
    p, v, c = 0.03, -0.2, 0.01
    pe, ve = p, v
    for _ in range(10000):  # semi-implicit Euler at 1 us
        ve += 1e-6 * lip_acceleration(pe, c, H)
        pe += 1e-6 * ve
    np.testing.assert_allclose(A @ [p, v] + B * c, [pe, ve], rtol=1e-4, atol=1e-7)


def test_lip_equilibrium_and_divergence():
    p1, v1 = lip_step(np.array([0.2, -0.1]), np.zeros(2), np.array([0.2, -0.1]), H, 0.01)
    np.testing.assert_allclose(p1, [0.2, -0.1])  # COM over the COP at rest: stays
    np.testing.assert_allclose(v1, 0.0, atol=1e-15)
    p, v = lip_rollout([0.01, 0.0], [0.0, 0.0], np.zeros((20, 2)), H, 0.01)
    assert np.all(np.diff(p[:, 0]) > 0) and np.all(v[1:, 0] > 0)  # away from the COP: it falls away
    assert lip_acceleration(0.01, 0.0, H) == pytest.approx(G / H * 0.01)


def test_cop_weights_stay_in_the_stance_support():
    rng = np.random.default_rng(0)
    contacts = np.array([[1, 0, 0, 1], [0, 1, 1, 0], [1, 1, 1, 1]], bool)
    lam = project_weights(rng.normal(size=(3, 4)), contacts)
    np.testing.assert_allclose(lam.sum(axis=1), 1.0)
    assert np.all(lam >= 0) and np.all(lam[~contacts] == 0)
    cop = cop_from_weights(lam, np.tile(FEET[:, :2], (3, 1, 1)))
    # trot: on the diagonal segment between the two stance feet
    a, b = FEET[0, :2], FEET[3, :2]
    t = np.dot(cop[0] - a, b - a) / np.dot(b - a, b - a)
    assert 0 <= t <= 1 and np.linalg.norm(a + t * (b - a) - cop[0]) < 1e-12
    np.testing.assert_allclose(project_weights(np.zeros((1, 4)), contacts[:1]), [[0.5, 0, 0, 0.5]])


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4), st.floats(-0.08, 0.08), st.floats(-0.08, 0.08))
def test_lip_grfs_total_force_and_zero_moment_on_flat_ground(w, dx, dy):
    contact = np.array([1, 1, 1, 1], bool)
    lam = project_weights(np.array([w]), contact[None])[0]
    cop = cop_from_weights(lam, FEET[:, :2])
    com = np.array([cop[0] + dx, cop[1] + dy, H])  # feet H below the COM: the LIP's own assumption
    acc = lip_acceleration(com[:2], cop, H)
    m = 13.74
    f = lip_grfs(lam, acc, m).reshape(4, 3)
    np.testing.assert_allclose(f.sum(axis=0), m * np.array([acc[0], acc[1], G]), atol=1e-9)
    np.testing.assert_allclose(com_moment(f, FEET, com), 0.0, atol=1e-9)
    assert np.all(f[:, 2] >= 0)


def test_balance_moments_keeps_the_force_and_removes_the_moment():
    feet = FEET + np.array([0, 0, 0.03]) * np.array([[1], [0], [0], [1]])  # two feet on a 3 cm block
    lam = np.array([0.25, 0.25, 0.25, 0.25])
    com = np.array([0.02, 0.0, H])
    acc = lip_acceleration(com[:2], cop_from_weights(lam, feet[:, :2]), H)
    f = lip_grfs(lam, acc, 13.74)
    m0 = np.linalg.norm(com_moment(f, feet, com))
    g = balance_moments(f, feet, com, np.ones(4, bool))
    np.testing.assert_allclose(g.reshape(4, 3).sum(axis=0), f.reshape(4, 3).sum(axis=0), atol=1e-6)
    assert m0 > 0.05 and np.linalg.norm(com_moment(g, feet, com)) < 1e-4 * m0
    # a trot's diagonal pair: the moment about their line cannot be made; the rest is removed
    st_ = np.array([1, 0, 0, 1], bool)
    f2 = lip_grfs(project_weights(np.ones((1, 4)), st_[None])[0], acc, 13.74)
    g2 = balance_moments(f2, feet, com, st_)
    assert np.linalg.norm(com_moment(g2, feet, com)) <= np.linalg.norm(com_moment(f2, feet, com)) + 1e-12
    assert np.all(g2.reshape(4, 3)[~st_] == 0)


def test_select_slots_cuts_range_and_fills_nearest_first():
    nb = np.zeros((11, 3, 2))
    nb[:, 0] = [20.0, 0.0]  # out of range
    nb[:, 1] = [2.0, 0.0]
    nb[:, 2] = [1.0, 0.0]
    obs = np.array([[1.0, 1.0, 0.1], [0.5, 0.0, 0.1], [9.0, 0.0, 0.1]])
    n, mrg, o, act, sel = select_slots([0, 0], nb, obs, [0.1, 0.2, 0.3], 1, 2, 15, 10.0, 3.0)
    assert n.shape == (16, 1, 2) and np.allclose(n[:, 0], [1.0, 0.0]) and mrg[0] == 0.3
    np.testing.assert_allclose(o[:, :2], [[0.5, 0.0], [1.0, 1.0]])
    assert list(act) == [1, 1, 1] and sel == (1, 1, 2, 0)


# --------------------------------------------------------------------------- the WBC's CBF row
def _com_acc_fd(R, v_local, omega, c, dv, eps=1e-6):
    """World COM acceleration of a rigid trunk by a central difference of v_com = R (v + omega x c)."""
    def vcom(s):
        Rs = R @ pin.exp3(omega * s + 0.5 * dv[3:6] * s * s)
        return Rs @ (v_local + dv[0:3] * s + np.cross(omega + dv[3:6] * s, c))
    return (vcom(eps) - vcom(-eps)) / (2 * eps)


vec3 = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).map(np.array)


@settings(max_examples=200, deadline=None)
@given(rpy=vec3, v_local=vec3, omega=vec3, dv=st.lists(st.floats(-20, 20), min_size=6, max_size=6).map(np.array),
       ang=st.floats(-math.pi, math.pi), dist=st.floats(0.65, 3.0), speed=st.floats(0.0, 1.0),
       along=st.floats(-1.0, 1.0))
def test_cbf_row_is_the_cbf_condition_and_its_sign_is_right(rpy, v_local, omega, dv, ang, dist, speed, along):
    R = pin.rpy.rpyToMatrix(*(0.3 * rpy))
    c = np.array([0.01, 0.002, -0.005])
    p = np.array([0.3, -0.2, 0.28])
    n = np.array([math.cos(ang), math.sin(ang)])
    q = p[:2] - dist * n  # the point; n points from it to the COM
    v_com = R @ (v_local + np.cross(omega, c))
    # a point moving at `speed` along the line (towards the COM if along > 0)
    qv = along * speed * n
    gamma, Tla, d_th = 2.5, 0.1, 0.6
    task = T.InequalityTask(np.zeros((1, 6)), np.zeros(1), np.zeros(1), "cbf")
    T.com_distance_cbf_rows(R, v_local, omega, c, p, v_com, q[None], qv[None], np.array([d_th]), np.ones(1),
                            gamma, Tla, out=task)
    a = _com_acc_fd(R, v_local, omega, c, dv)
    h = dist - d_th
    rel = float(n @ (v_com[:2] - qv))
    # the row, evaluated at dv, is exactly  n.(v + a T - v_q) + gamma h >= 0
    assert float(task.C[0] @ dv) - task.l[0] == pytest.approx(Tla * float(n @ a[:2]) + rel + gamma * h, abs=1e-5)
    # its sign: the bound on the approach acceleration n.a is  (-gamma h - n.v_rel) / T
    bound = (-gamma * h - rel) / Tla
    ok = float(task.C[0] @ dv) >= task.l[0]
    if rel < -gamma * h - 1e-3:  # approaching faster than gamma h allows: it must accelerate away
        assert bound > 0
        if float(n @ a[:2]) <= 0.0:
            assert not ok
    if rel > 0.0:  # leaving: unconstrained, down to braking the whole separation speed within the lookahead
        assert bound <= -rel / Tla < 0.0
        if float(n @ a[:2]) >= -rel / Tla:
            assert ok


def test_cbf_row_inactive_slot_is_free():
    task = T.InequalityTask(np.ones((2, 6)), np.zeros(2), np.zeros(2), "cbf")
    T.com_distance_cbf_rows(np.eye(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.array([1.0, 0, 0]),
                            np.array([[0.7, 0.0], [5.0, 0.0]]), np.zeros((2, 2)), np.full(2, 0.6), np.array([1.0, 0.0]),
                            2.5, 0.1, out=task)
    assert np.all(task.C[1] == 0) and task.l[1] < 0 < task.u[1]
    assert task.l[0] > 0  # slot 0: approaching at 1 m/s from 0.1 m beyond d_th: must brake


# --------------------------------------------------------------------------- the LIP NMPC
@functools.lru_cache(maxsize=None)
def _lip(n_nb: int, n_ob: int) -> LipNmpc:
    return LipNmpc(ROBOT, a1.srb_params(ROBOT), n_neighbours=n_nb, n_obstacles=n_ob)


def _reference(p0, v, n, dt, z=0.3):
    ref = np.zeros((n + 1, 12))
    ref[:, 0:2] = p0 + np.outer(np.arange(n + 1) * dt, v)
    ref[:, 3:5] = v
    ref[:, 2] = z
    return ref


@settings(max_examples=25, deadline=None)
@given(ang=st.floats(-0.6, 0.6), gap=st.floats(0.08, 0.6), speed=st.floats(0.1, 0.6), r=st.floats(0.05, 0.3),
       trot=st.booleans(), steps=st.integers(1, 30))
def test_lip_nmpc_keeps_d_th_on_its_own_predictions(ang, gap, speed, r, trot, steps):
    """An obstacle ahead (off the line by ang), the reference straight through it: every plan of a
    short closed loop on the LIP's own prediction keeps ||p_k - o|| >= d_th + r, k = 1..N."""
    m = _lip(1, 2)
    m.reset()
    N, dt = m.N, m.dt
    d = ROBOT.hocbf.d_th + r + gap
    o = np.array([[d * math.cos(ang), d * math.sin(ang), r], [-5.0, 0.0, 0.2]])
    nb = np.tile([[[0.0, 3.0]]], (N + 1, 1, 1))  # a neighbour standing clear
    x = np.zeros(12)
    x[2], x[3] = 0.3, speed
    for i in range(steps):
        contacts = np.ones((N, 4), bool)
        if trot:
            contacts = np.zeros((N, 4), bool)
            for k in range(N):
                contacts[k, [0, 3] if ((i + k) // 18) % 2 == 0 else [1, 2]] = True
        feet = np.tile(FEET + [x[0], x[1], 0.0], (N, 1, 1))
        res = m.solve(x, _reference(x[:2], [0.5, 0.0], N, dt), contacts, feet, neighbours=nb, obstacles=o)
        assert res.status in ("OK", "MAX_ITER"), res.message
        assert m.distance_violation(res.x, nb, o) < 1e-5, (i, res.message)
        assert np.linalg.norm(res.x[1:, :2] - o[0, :2], axis=1).min() >= ROBOT.hocbf.d_th + r - 1e-5
        x = res.x[1].copy()


@settings(max_examples=20, deadline=None)
@given(gap=st.floats(0.1, 1.0), lateral=st.floats(-0.3, 0.3), speed=st.floats(0.0, 0.5),
       margin=st.floats(0.0, 0.1), steps=st.integers(1, 25))
def test_lip_nmpc_keeps_d_th_from_a_head_on_neighbour(gap, lateral, speed, margin, steps):
    """A neighbour walking head-on (its OSDCP prediction over the horizon, with a stale-plan margin):
    each plan keeps ||p_k - p_j,k|| >= d_th + margin at every stage k = 1..N."""
    m = _lip(1, 1)
    m.reset()
    N, dt = m.N, m.dt
    d_min = ROBOT.hocbf.d_th + margin
    q0 = np.array([d_min + gap, lateral])
    x = np.zeros(12)
    x[2], x[3] = 0.3, 0.4
    for i in range(steps):
        t = i * dt
        nb = (q0 + np.outer(t + np.arange(N + 1) * dt, [-speed, 0.0]))[:, None, :]
        if np.hypot(*(x[:2] - nb[0, 0])) < d_min + 0.02:  # the neighbour walked into us: no longer this case
            break
        res = m.solve(x, _reference(x[:2], [0.5, 0.0], N, dt), np.ones((N, 4), bool),
                      np.tile(FEET + [x[0], x[1], 0.0], (N, 1, 1)), neighbours=nb,
                      neighbour_margins=np.array([margin]))
        assert res.status in ("OK", "MAX_ITER"), res.message
        assert np.linalg.norm(res.x[1:, :2] - nb[1:, 0], axis=1).min() >= d_min - 1e-5
        x = res.x[1].copy()


def test_lip_nmpc_tracks_and_its_plan_is_srb_shaped():
    m = _lip(0, 0)
    m.reset()
    N, dt = m.N, m.dt
    x = np.zeros(12)
    x[2] = 0.3
    for _ in range(100):
        ref = _reference(x[:2] + [0.0025, 0.0], [0.5, 0.0], N, dt)
        ref[:, 8] = 0.2  # yaw from the reference
        res = m.solve(x, ref, np.ones((N, 4), bool), np.tile(FEET + [x[0], x[1], 0], (N, 1, 1)))
        assert res.status == "OK", res.message
        x = res.x[1].copy()
    assert res.x.shape == (N + 1, 12) and res.u.shape == (N, 12)
    assert abs(x[3] - 0.5) < 0.05
    np.testing.assert_allclose(res.x[:, 2], 0.3)
    np.testing.assert_allclose(res.x[:, 6:8], 0.0)
    np.testing.assert_allclose(res.x[1:, 8], 0.2)
    f = res.u.reshape(N, 4, 3)
    np.testing.assert_allclose(f[:, :, 2].sum(axis=1), m.mass * G, rtol=1e-3)
    assert np.all(np.abs(f[..., :2]) <= ROBOT.contact.mu * f[..., 2:3] + 1e-6)  # in the pyramid


# --------------------------------------------------------------------------- wbc_cbf's NMPC
@pytest.mark.parametrize("solver", ["sqp_hpipm", "ipopt"])
def test_consensus_nmpc_has_no_cbf_rows_and_keeps_the_lj_term(solver):
    """wbc_cbf's SRB NMPC: the problem of an Nmpc without slots plus the consensus term. A
    neighbour 0.5 m to the left (inside sigma: LJ repulsion) moves its plan right, where the
    plain SRB NMPC keeps the line; no psi_2 rows, so its plan may approach where the HOCBF's may not."""
    from quadflock.agent.nmpc import Nmpc

    srb = a1.srb_params(ROBOT)
    c = Nmpc(ROBOT, srb, solver=solver, n_neighbours=1, cbf=False)
    plain = Nmpc(ROBOT, srb, solver=solver)
    assert c.consensus and c.slots and not c.hocbf and (solver != "sqp_hpipm" or c.backend.hist == "") and getattr(c.backend, "n_cbf_rows", 0) == 0
    N, h = ROBOT.nmpc.horizon, ROBOT.stand.nominal_height_m + float(srb.com_offset_body[2])
    x0 = np.zeros(12)
    x0[2] = h
    ref = _reference(x0[:2], [0.0, 0.0], N, ROBOT.nmpc.ts_s, z=h)
    feet = np.tile(FEET, (N, 1, 1))
    nb = np.tile([[[0.0, 0.5]]], (N + 1, 1, 1))
    for _ in range(5):
        rc = c.solve(x0, ref, np.ones((N, 4), bool), feet, neighbours=nb)
        rp = plain.solve(x0, ref, np.ones((N, 4), bool), feet)
    assert rc.status in ("OK", "MAX_ITER") and rc.psi2_violation == 0.0
    assert rc.x[-1, 1] < -1e-4 and abs(rp.x[-1, 1]) < 1e-5, (rc.x[-1, 1], rp.x[-1, 1])


# --------------------------------------------------------------------------- the controller halves
def _measurement(x=0.0, y=0.0, nan: bool = False) -> Measurement:
    q = a1.stand_q(ROBOT)
    pos = q[:3] + [x, y, 0.0]
    m = Measurement(tick=10, t=0.01, q=q[7:].copy(), dq=np.zeros(12), foot_contact=np.ones(4, bool), base_pos=pos,
                    base_quat=np.array([1.0, 0, 0, 0]), base_vel=np.zeros(3), base_omega=np.zeros(3),
                    com_offset=a1.srb_params(ROBOT).com_offset_body)
    if nan:
        m.base_vel = np.array([np.nan, 0.0, 0.0])
    return m


def _context(step: int = 1) -> PlanContext:
    xy = np.tile([0.5, 0.0], (ROBOT.nmpc.horizon + 1, 1)) + np.outer(np.arange(ROBOT.nmpc.horizon + 1), [-0.005, 0])
    nb = NeighbourEstimate(agent_id=2, xy=xy, age_steps=0, alive=True, margin_m=0.0, yaw=0.0)
    return PlanContext(step, [nb], np.array([[0.0, 1.0, 0.15], [9.0, 9.0, 0.1]]))


@pytest.mark.parametrize("controller", ["euclid_lip", "wbc_cbf"])
def test_baseline_controller_halves(controller):
    """The plan half answers with an SRB-shaped plan (wbc_cbf: and the CBF points for the WBC), the
    command half gives finite torques within the limits, with or without a non-finite state."""
    agent = AgentCfg(id=1, start=[0.0, 0.0, 0.0], velocity_reference=[0.5, 0.0])
    ctl = LocomotionController(ROBOT, a1.srb_params(ROBOT), agent, name=controller, n_neighbours=1, n_obstacles=2)
    r = ctl.plan(_measurement(), _context())
    assert r.x.shape == (ROBOT.baselines.euclid_lip.horizon + 1 if controller == "euclid_lip"
                         else ROBOT.nmpc.horizon + 1, 12) and np.isfinite(r.u).all()
    pk = ctl.packet
    if controller == "wbc_cbf":
        pts, vel, thr, act = pk.cbf
        np.testing.assert_allclose(pts[0], [0.5, 0.0])  # the neighbour's estimate at t0
        np.testing.assert_allclose(vel[0], [-0.5, 0.0])  # its first predicted step
        # d_th (+ the radius); the far obstacle left out. The neighbour 0.5 m straight ahead, facing
        # the same way: hocbf.body_margin's nose-to-tail margin on it (2 x 0.30 + 0.08 clearance - d_th),
        # on the first step one step's growth of it (hocbf.body_margin_rate_mps)
        hc = ROBOT.hocbf
        body = min(hc.body_clearance_m, hc.body_margin_rate_mps * ROBOT.nmpc.ts_s) if hc.body_margin else 0.0
        np.testing.assert_allclose(thr, [0.6 + body, 0.75, 0.6], atol=1e-4)  # own COM 2 mm off the line
        assert list(act) == [1, 1, 0]
        assert ctl.wbc.n_extra_ineq == 3
    else:
        assert r.solver == "ipopt_lip" and pk.cbf is None
    for nan in (False, True):
        cmd = ctl.command(_measurement(nan=nan))
        assert np.isfinite(cmd.tau).all() and (np.abs(cmd.tau) <= a1.torque_limits() + 1e-9).all()
        if controller == "wbc_cbf" and not nan:  # the approaching neighbour's row is in the QP, the free slot's not
            rows = ctl._cbf
            assert np.isfinite(rows.l[0]) and np.any(rows.C[0] != 0) and np.all(rows.C[2] == 0)


@pytest.mark.parametrize("controller", ["euclid_lip", "wbc_cbf"])
def test_baselines_read_hocbf_obstacle_radius(controller):
    """hocbf.obstacle_radius false (the paper's point obstacles, as under --preset paper): the
    baseline's obstacle threshold is d_th to the centre, not d_th + r."""
    # (hocbf.body_margin off too, as under --preset paper: the neighbour's threshold is then d_th alone)
    robot = ROBOT.model_copy(update={"hocbf": ROBOT.hocbf.model_copy(update={"obstacle_radius": False,
                                                                             "body_margin": False})})
    agent = AgentCfg(id=1, start=[0.0, 0.0, 0.0], velocity_reference=[0.5, 0.0])
    ctl = LocomotionController(robot, a1.srb_params(robot), agent, name=controller, n_neighbours=1, n_obstacles=2)
    ctl.plan(_measurement(), _context())
    if controller == "wbc_cbf":
        np.testing.assert_allclose(ctl.packet.cbf[2], [0.6, 0.6, 0.6])
    else:
        obs = ctl.planner.nmpc._slots(np.zeros(12), None, _context().obstacles, None)[2]
        np.testing.assert_allclose(obs[0], [0.0, 1.0, 0.6])  # the near obstacle: d_th, its radius left out
        default = LocomotionController(ROBOT, a1.srb_params(ROBOT), agent, name=controller, n_neighbours=1,
                                       n_obstacles=2).planner.nmpc._slots(np.zeros(12), None, _context().obstacles, None)[2]
        np.testing.assert_allclose(default[0], [0.0, 1.0, 0.75])


@pytest.mark.parametrize("controller", ["euclid_lip", "wbc_cbf"])
def test_baseline_plan_half_in_the_nmpc_child_process(controller, tmp_path):
    """The multi-process agent's path (nmpc_process.RemotePlanner): the child builds the baseline's
    planner from the scenario's controller and answers with its packet."""
    scn = _scenario("uncertain_obstacles", controller=controller, **PAIR)
    save_plan(tmp_path / "plan.json", plan_for(scn, ROBOT))
    core = make_core(1, scn, ROBOT, nmpc_process=True, plan_path=str(tmp_path / "plan.json"))
    try:
        ctl = core.controller
        r = ctl.plan(_measurement(0.0, 0.5), _context())
        assert np.isfinite(r.x).all() and r.solver == ("ipopt_lip" if controller == "euclid_lip" else "sqp_hpipm")
        assert (ctl.packet.cbf is not None) == (controller == "wbc_cbf")
        assert np.isfinite(ctl.command(_measurement(0.0, 0.5)).tau).all()
    finally:
        ctl.close()


# --------------------------------------------------------------------------- closed loops in MuJoCo
def _scenario(base_name: str, **changes) -> ScenarioConfig:
    base = load_scenario(CONFIG_DIR / "scenarios" / f"{base_name}.yaml").model_dump()
    base.update(changes)
    return parse(base, ScenarioConfig, base["name"])


PAIR = dict(
    name="baseline_pair", duration_s=8.0,  # both reach by 6.1 s terrain={"type": "flat"},
    random_obstacles=None,  # beside the lanes, in the constraints' range (the planner's paths stay straight)
    obstacles=[{"x": 2.0, "y": 1.5, "radius": 0.15}, {"x": 3.0, "y": -1.5, "radius": 0.15}],
    obstacle_uncertainty_m=0.0,
    agents=[{"id": 1, "start": [0.0, 0.5, 0.0], "goal": [3.0, 0.5]},
            {"id": 2, "start": [0.0, -0.5, 0.0], "goal": [3.0, -0.5]}])


@pytest.mark.parametrize("controller", ["euclid_lip", "wbc_cbf"])
def test_baseline_pair_walks_to_the_goals(controller, tmp_path):
    """Two A1s side by side on the planner's references past two obstacles: both reach their goals
    and nobody falls. (Whether they touch or deadlock is the evaluation's measure, not this test's.)"""
    scn = _scenario("uncertain_obstacles", controller=controller, **PAIR)
    s = run_inprocess(scn, robot_for(scn), tmp_path / controller, stop_when_decided=True)  # ends when both reach
    assert s["stop_reason"] == "decided: goals reached", s["stop_reason"]
    for i, a in s["agents"].items():
        assert a["reached"] and not a["fell"], (i, a)
        assert a["controller"] == controller and a["nmpc_solve_ms"]["count"] >= 500
    assert not [c for c in s["collisions"] if c["kind"] == "trunk-ground"]
    assert s["min_robot_robot_distance_m"] >= ROBOT.hocbf.d_th - 0.05
    print(controller, "nmpc_solve_ms", {i: a["nmpc_solve_ms"] for i, a in s["agents"].items()},
          "min distances", s["min_robot_robot_distance_m"], s["min_robot_obstacle_distance_m"])


@pytest.mark.parametrize("controller", ["euclid_lip", "wbc_cbf"])
def test_baseline_keeps_d_th_from_an_obstacle_on_its_reference(controller, tmp_path):
    """A velocity reference straight into an obstacle: the baseline's constraint (the LIP NMPC's
    distance constraint; the WBC's CBF row) stops the COM at d_th + r, the robot standing."""
    r, ox = 0.15, 2.0
    scn = _scenario("walk_flat", controller=controller, duration_s=6.0, name=f"into_{controller}",
                    obstacles=[{"x": ox, "y": 0.05, "radius": r}])
    out = tmp_path / controller
    s = run_inprocess(scn, robot_for(scn), out)
    a = s["agents"]["1"]
    assert not a["fell"] and not a["reached"], a
    tr = odom_tracks(out / "log.mcap")[1]
    assert tr["pos"][-1, 0] > 0.9  # it walked up to it (d_th + r = 0.75 m short of the centre)
    assert s["min_robot_obstacle_distance_m"] >= ROBOT.hocbf.d_th + r - 0.05, s["min_robot_obstacle_distance_m"]


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["euclid_lip", "wbc_cbf"])
def test_baseline_uncertain_obstacles(controller, tmp_path):
    """The paper's V-B scene (nine obstacles, 10 cm perception error, 5 cm blocks) for a baseline:
    they walk to their goals without falling (safety is what the evaluation measures)."""
    scn = _scenario("uncertain_obstacles", controller=controller)
    s = run_inprocess(scn, robot_for(scn), tmp_path / controller)
    for i, a in s["agents"].items():
        assert a["reached"] and not a["fell"], (i, a)


# slow (45 s each): the baselines' closed loops run in the default suite in-process; the
# multi-process stack over Zenoh is the default suite's for hocbf_dnmpc (test_determinism, test_multiprocess)
@pytest.mark.slow
@pytest.mark.zenoh
@pytest.mark.parametrize("controller", ["euclid_lip", "wbc_cbf"])
def test_baseline_over_zenoh_multiprocess(controller, tmp_path):
    """``quadflock run --controller``: sim-host and two agents as OS processes over Zenoh, each
    agent's NMPC in its child process; both walk, nobody falls."""
    import json
    import subprocess
    import sys
    import uuid

    import yaml

    scn = {"name": f"zb{uuid.uuid4().hex[:6]}", "duration_s": 4.0, "terrain": {"type": "flat"},
           "obstacles": [{"x": 1.5, "y": 1.3, "radius": 0.15}], "controller": "srb_nmpc",
           "agents": [{"id": 1, "start": [0.0, 0.5, 0.0], "velocity_reference": [0.4, 0.0]},
                      {"id": 2, "start": [0.0, -0.5, 0.0], "velocity_reference": [0.4, 0.0]}]}
    path = tmp_path / "scn.yaml"
    path.write_text(yaml.safe_dump(scn))
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "quadflock.ops", "run", str(path), "--controller", controller,
                        "--out", str(out), "-q"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    for a in s["agents"].values():
        assert a["controller"] == controller and not a["fell"] and a["distance_traveled_m"] > 1.0, a
    assert s["success"] and s["min_robot_robot_distance_m"] >= ROBOT.hocbf.d_th
