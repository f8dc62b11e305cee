"""The whole-body QP controller (paper Sec. IV): conventions, the QP's guarantees, failure
handling, and closed loops in MuJoCo (stand with steps, trot in place, walk)."""
from __future__ import annotations

import math

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from quadflock.agent import wbc_tasks as T
from quadflock.agent.wbc import (Wbc, WbcReference, pin_to_wire, reference_from_plan, rpy_to_rot, state_to_pin,
                                 weight_share_grf, wire_to_pin)
from quadflock.bench.wbc import TrotReference, run, simulate
from quadflock.common import a1, config
from quadflock.common.contact import FrictionCone
from quadflock.simhost import world as W

MASKS = [np.array(m, bool) for m in ([1, 1, 1, 1], [1, 0, 0, 1], [0, 1, 1, 0], [1, 1, 1, 0], [0, 0, 0, 0])]


@pytest.fixture(scope="module")
def rc() -> config.RobotConfig:
    return config.load_robot("a1")


@pytest.fixture(scope="module")
def wbc(rc) -> Wbc:
    return Wbc(rc, n_extra_ineq=2)


def stand_reference(wbc: Wbc, q: np.ndarray, contact=np.ones(4, bool)) -> WbcReference:
    """Hold the pose of q's base (level), GRFs m g shared, swing feet where they are + 2 cm up."""
    c = np.asarray(contact, bool)
    ref = WbcReference(com_pos=q[:3] + wbc.com_offset, grf=weight_share_grf(wbc.mass, c), contact=c)
    ref.foot_pos = wbc.foot_positions(q) + [0.0, 0.0, 0.02]
    return ref


def random_state(rc, rng, scale=1.0):
    q = a1.stand_q(rc)
    q[:3] += rng.normal(0, 0.01, 3) * scale
    quat = pin.Quaternion(pin.rpy.rpyToMatrix(*(rng.normal(0, 0.05, 3) * scale)))
    q[3:7] = quat.coeffs()  # x y z w
    q[7:] += rng.normal(0, 0.1, 12) * scale
    v = rng.normal(0, 0.3, 18) * scale
    return q, v


def check_dynamics(wbc: Wbc, q, v, out, tol=1e-3):
    """M dv + h = S^T tau + Jc^T f with the QP's dv, f and tau (tau within limits)."""
    m, d = wbc.model, wbc.model.createData()
    gen = pin.rnea(m, d, q, v, out.dv)
    pin.computeJointJacobians(m, d, q)
    pin.updateFramePlacements(m, d)
    for i, f in enumerate(wbc.foot_ids):
        gen -= pin.getFrameJacobian(m, d, f, pin.LOCAL_WORLD_ALIGNED)[:3].T @ out.f[i]
    np.testing.assert_allclose(gen[:6], 0.0, atol=tol * 10)
    np.testing.assert_allclose(gen[6:], out.tau, atol=tol * 10)


# --------------------------------------------------------------------------- conventions
def test_wire_to_pin_matches_mujoco(rc):
    """Pinocchio at state_to_pin(read_state(...)) puts the feet where MuJoCo has them, moving as
    MuJoCo's do: joint order, quaternion order and velocity frames agree."""
    world = W.build_world(config.ScenarioConfig.model_validate(
        {"name": "conv", "duration_s": 1.0, "agents": [{"id": 1, "start": [0.3, -0.2, 0.4]}]}), rc)
    model, data = world.model, mujoco.MjData(world.model)
    world.reset(data, "stand")
    idx = world.robots[1]
    rng = np.random.default_rng(3)
    quat = np.array([0.9, 0.1, -0.2, 0.3])
    data.qpos[idx.qpos_adr[3:7]] = quat / np.linalg.norm(quat)
    data.qpos[idx.qpos_adr[7:]] += rng.normal(0, 0.2, 12)
    data.qvel[idx.qvel_adr] = rng.normal(0, 0.5, 18)
    mujoco.mj_forward(model, data)
    s = W.read_state(model, data, idx)
    q, v = state_to_pin(s)
    m = a1.load_pinocchio(rc.model)
    d = m.createData()
    pin.forwardKinematics(m, d, q, v)
    pin.updateFramePlacements(m, d)
    np.testing.assert_allclose(d.oMi[1].rotation, data.xmat[idx.trunk_body].reshape(3, 3), atol=1e-9)
    for leg, f, g in zip(a1.LEGS, a1.FOOT_FRAMES, idx.foot_geoms):
        fid = m.getFrameId(f)
        np.testing.assert_allclose(d.oMf[fid].translation, data.geom_xpos[g], atol=1e-9, err_msg=leg)
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_GEOM, int(g), vel, 0)  # world: (rot, lin)
        v_pin = pin.getFrameVelocity(m, d, fid, pin.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(v_pin.linear, vel[3:], atol=1e-9, err_msg=leg)
    back = pin_to_wire(q, v)
    np.testing.assert_allclose(back["vel"], s.vel, atol=1e-12)
    np.testing.assert_allclose(back["quat"], s.quat, atol=1e-12)
    np.testing.assert_allclose(back["dq"], s.dq)


def test_wire_to_pin_conventions():
    yaw = 0.5
    quat = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]) * 2.0  # wxyz, not normalised
    q, v = wire_to_pin([1, 2, 3], quat, [1.0, 0.0, 0.0], [0.0, 0.0, 0.2], np.arange(12.0), -np.arange(12.0))
    np.testing.assert_allclose(q[3:7], [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])  # x y z w
    np.testing.assert_allclose(v[:3], [math.cos(yaw), -math.sin(yaw), 0.0])  # world x seen from the trunk
    np.testing.assert_allclose(v[3:6], [0.0, 0.0, 0.2])
    assert (q[7:] == np.arange(12.0)).all() and (v[6:] == -np.arange(12.0)).all()
    np.testing.assert_allclose(rpy_to_rot([0.0, 0.0, yaw]), pin.Quaternion(q[3:7]).matrix(), atol=1e-12)


# --------------------------------------------------------------------------- the QP
def test_random_states_give_finite_torques_within_limits_and_consistent_dynamics(rc, wbc):
    rng = np.random.default_rng(0)
    solved = relaxed = 0
    for k in range(60):
        q, v = random_state(rc, rng, scale=1.0 + (k % 3))
        contact = MASKS[k % len(MASKS)]
        ref = stand_reference(wbc, q, contact)
        ref.com_pos = ref.com_pos + rng.normal(0, 0.02, 3)
        ref.theta = rng.normal(0, 0.1, 3)
        out = wbc.step(q, v, ref)
        assert out.tau.shape == (12,) and np.isfinite(out.tau).all()
        assert (np.abs(out.tau) <= wbc.tau_max + 1e-9).all()
        assert np.isfinite(out.tick_s) and out.tick_s > 0
        assert out.ok, out.status  # the relaxed QP (stance feet as a task) is always feasible
        solved += out.status == "solved"
        relaxed += out.status.startswith("relaxed:")
        check_dynamics(wbc, q, v, out)
        assert T.in_pyramid(out.f[contact], wbc.mu, wbc.fz_max, tol=1e-3)
        assert not out.f[~contact].any()
    # the random states include stance feet off the ground, moving fast: some need the relaxed QP
    assert solved >= 45 and solved + relaxed == 60


def test_friction_pyramid_holds_when_the_reference_asks_for_more(rc, wbc):
    q = a1.stand_q(rc)
    for contact in MASKS[:4]:
        ref = stand_reference(wbc, q, contact)
        ref.grf = ref.grf + np.array([40.0, -30.0, 0.0])  # far outside mu = 0.6
        ref.com_pos = ref.com_pos + [0.3, -0.3, 0.0]  # and a trunk pull beyond what friction allows
        out = wbc.step(q, np.zeros(18), ref)
        assert out.ok, out.status
        f = out.f[contact]
        assert T.in_pyramid(f, wbc.mu, wbc.fz_max, tol=1e-3), f
        assert np.isclose(np.abs(f[:, :2]).sum(axis=1), wbc.mu * f[:, 2], rtol=1e-3, atol=1e-2).any()  # active
        check_dynamics(wbc, q, np.zeros(18), out)


@pytest.mark.parametrize("nc", [1, 3])
def test_friction_pyramid_rows_are_the_diamond(nc):
    """The QP's rows hold a force exactly when |fx| + |fy| <= mu fz and 0 <= fz <= fz_max."""
    mu, fz_max = 0.6, 250.0
    fric = T.friction_pyramid(nc, mu, fz_max)
    rng = np.random.default_rng(0)
    f = np.column_stack([rng.uniform(-200, 200, (3600, 2)), rng.uniform(-20, 300, 3600)])
    for fk in f.reshape(-1, nc, 3)[:1000]:
        y = fric.C @ fk.ravel()
        rows_ok = bool(np.all(y >= fric.l - 1e-9) and np.all(y <= fric.u + 1e-9))
        assert rows_ok == T.in_pyramid(fk, mu, fz_max, tol=1e-9)
    # the box's corner (inside the old |fx|, |fy| <= mu fz) is outside; the axes' ends are on the edge
    assert not T.in_pyramid([0.5, 0.5, 1.0], mu, fz_max) and T.in_pyramid([0.6, 0.0, 1.0], mu, fz_max)


def test_mujoco_feet_hold_the_pyramid_and_slip_outside_it(rc):
    """Why the pyramid is a diamond: the sim's contact (pyramidal cone, the feet's friction 0.8)
    holds |ft| = 0.75 fn along an axis but slides at |ft| = 0.6 fn on the diagonal (its limit
    there is 0.8 / sqrt(2) = 0.57), which the old box |fx|, |fy| <= 0.6 fz allowed; the WBC
    pyramid's vertices and edges hold. (Below the limit MuJoCo's soft contact creeps at a few
    mm/s; past it the foot slides at 0.5 m/s and more.)"""
    world = W.build_world(config.parse({"name": "cone", "duration_s": 1.0,
                                        "agents": [{"id": 1, "start": [0.0, 0.0, 0.0]}]},
                                       config.ScenarioConfig, "cone"), rc)
    assert world.model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    mu_sim, r = rc.model.foot_friction, rc.model.foot_radius_m
    xml = f"""<mujoco><option timestep="0.001" cone="pyramidal" gravity="0 0 0"/><worldbody>
      <geom type="plane" size="1 1 0.1"/>
      <body pos="0 0 {r}"><joint type="slide" axis="1 0 0"/><joint type="slide" axis="0 1 0"/>
            <joint type="slide" axis="0 0 1"/><geom type="sphere" size="{r}" mass="3" friction="{mu_sim} 0.02 0.01"
            priority="1" solref="{W.FOOT_SOLREF[0]} {W.FOOT_SOLREF[1]}"/></body></worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)

    def slide_speed(ratio: float, angle: float) -> float:
        d = mujoco.MjData(m)
        fn = 100.0  # pressed down by 100 N (no gravity), pushed sideways by ratio * fn
        f = [ratio * fn * math.cos(angle), ratio * fn * math.sin(angle), -fn]
        for _ in range(300):
            d.xfrc_applied[1, :3] = f
            mujoco.mj_step(m, d)
        return float(np.hypot(*d.qvel[:2]))  # slide joints: the foot cannot roll

    assert slide_speed(0.6, math.pi / 4) > 0.3  # in the old box, outside the sim's cone: slides
    assert slide_speed(0.75, 0.0) < 0.03  # along an axis the sim holds up to 0.8
    assert slide_speed(0.6 / math.sqrt(2), math.pi / 4) < 0.03  # the pyramid's diagonal edge: holds
    assert slide_speed(0.6, 0.0) < 0.03  # the pyramid's axis vertex: holds


def test_standing_forces_carry_the_weight(rc):
    # A fresh WBC: the module's one is warm-started from the previous test's extreme references,
    # and from that far a start ProxSuite stops at eps_abs = 1e-4 with the weight carried to
    # 0.8 % (measured: 133.7 N of 134.8 N with the portable build; the AVX build happened to
    # land nearer). At 1 kHz each tick starts from the last, a few newtons away.
    wbc = Wbc(rc, n_extra_ineq=2)
    q = a1.stand_q(rc)
    out = wbc.step(q, np.zeros(18), stand_reference(wbc, q))
    assert out.ok and out.status == "solved"
    assert out.f[:, 2].sum() == pytest.approx(wbc.mass * 9.81, rel=1e-3)
    assert (out.f[:, 2] > 20).all()
    np.testing.assert_allclose(out.dv[:6], 0.0, atol=1e-2)  # the GRF task (m g / 4 each) trades a little


@pytest.mark.parametrize("where", ["q", "v", "ref", "quat0"])
def test_nonfinite_input_gives_finite_damping_torques_and_the_flag(rc, wbc, where):
    q, v = a1.stand_q(rc), np.full(18, 0.5)
    ref = stand_reference(wbc, q)
    if where == "q":
        q = q.copy()
        q[9] = np.nan
    elif where == "v":
        v = v.copy()
        v[12] = np.inf
        v[7] = np.nan
    elif where == "ref":
        ref.grf[2, 1] = np.nan
    else:
        q, v = wire_to_pin(q[:3], np.zeros(4), np.zeros(3), np.zeros(3), q[7:], v[6:])
    out = wbc.step(q, v, ref)
    assert not out.ok and out.status == "nonfinite_input"
    assert np.isfinite(out.tau).all() and (np.abs(out.tau) <= wbc.tau_max).all()
    if where in ("q", "ref", "quat0"):
        np.testing.assert_allclose(out.tau, -rc.safety.damping_kd * 0.5)
    # and the next finite tick is solved again
    q2 = a1.stand_q(rc)
    assert wbc.step(q2, np.zeros(18), stand_reference(wbc, q2)).ok


def test_failed_qp_gives_the_fallback_and_recovers(rc, wbc):
    q = a1.stand_q(rc)
    ref = stand_reference(wbc, q)
    impossible = T.InequalityTask(np.zeros((1, 1)), np.array([1.0]), np.array([2.0]), "impossible")  # 0 in [1, 2]
    out = wbc.step(q, np.zeros(18), ref, extra=[impossible])
    assert not out.ok and out.status.startswith("qp_failed"), out.status
    assert np.isfinite(out.tau).all()
    out = wbc.step(q, np.zeros(18), ref)
    assert out.ok


def test_extra_inequality_slot_constrains_the_solution(rc, wbc):
    """The CBF slot: an extra row over [dv, f] is enforced without touching the tasks."""
    q = a1.stand_q(rc)
    ref = stand_reference(wbc, q)
    free = wbc.step(q, np.zeros(18), ref)
    assert abs(free.dv[2]) < 1e-3
    up = T.InequalityTask(np.array([[1.0]]), np.array([0.5]), np.array([100.0]), "base_z_accel", col0=2)
    out = wbc.step(q, np.zeros(18), ref, extra=[up])
    assert out.ok and out.dv[2] >= 0.5 - 1e-3
    with pytest.raises(ValueError, match="reserved rows"):
        wbc.step(q, np.zeros(18), ref, extra=[up, up, up])


def test_tasks_compose_into_a_least_squares_cost():
    rng = np.random.default_rng(1)
    t1 = T.Task(rng.normal(size=(3, 4)), rng.normal(size=3), 2.0, "a", col0=1)
    t2 = T.Task(np.eye(2), rng.normal(size=2), 0.5, "b", col0=4, static=True)
    t3 = T.regularisation_task(6, 1e-3)
    cost = t1 + t2 + t3
    assert [t.name for t in cost] == ["a", "b", "regularisation"]
    H, g = cost.hessian_gradient(6)
    x = np.linalg.solve(H, -g)
    # the same minimiser as the stacked weighted least-squares problem
    rows = []
    for t in cost:
        A = np.zeros((t.A.shape[0], 6))
        A[:, t.cols] = t.A
        rows.append((np.sqrt(t.weight) * A, np.sqrt(t.weight) * t.b))
    x_ls = np.linalg.lstsq(np.vstack([r[0] for r in rows]), np.concatenate([r[1] for r in rows]), rcond=None)[0]
    np.testing.assert_allclose(x, x_ls, atol=1e-9)
    # the bound (1 kHz) form agrees with the plain one
    H2, g2 = np.zeros((6, 6)), np.zeros(6)
    Cost2 = T.Cost(tuple(cost))
    static = T.Cost(tuple(t for t in cost if t.static))
    static.accumulate(H2, np.zeros(6))
    Cost2.bind(H2, g2).accumulate()
    np.testing.assert_allclose(H2, H)
    np.testing.assert_allclose(g2, g)


class _ToyBlock:
    """An inequality block a baseline might add: x[col] in [lo, hi] (one row)."""
    name, constant, rows = "toy", False, 1

    def __init__(self, col: int, lo: float, hi: float):
        self.col, self.lo, self.hi = col, lo, hi

    def bind(self, C, l, u):
        self.C, self.l, self.u = C, l, u

    def fill(self, inputs):
        self.C[0, self.col], self.l[0], self.u[0] = 1.0, self.lo, self.hi


def test_row_blocks_stack_in_list_order_with_offsets_from_their_rows(rc, wbc):
    """The QP of a stance set is the blocks' rows stacked in order (equalities: floating base,
    contact; inequalities: friction, torque, extra), each filled from the formula's function."""
    rng = np.random.default_rng(3)
    q, v = random_state(rc, rng)
    ref = stand_reference(wbc, q, MASKS[1])
    extra = [T.InequalityTask(rng.normal(size=(2, 6)), -np.ones(2), np.ones(2), "cbf")]
    assert wbc.step(q, v, ref, extra=extra).ok
    qp = wbc.qp_for(MASKS[1])
    nc, n = 2, 18 + 6
    assert qp.eq.offsets == {"floating_base": slice(0, 6), "contact": slice(6, 6 + 3 * nc)}
    assert qp.ineq.offsets == {"friction": slice(0, 5 * nc), "torque": slice(5 * nc, 5 * nc + 12),
                               "extra": slice(5 * nc + 12, 5 * nc + 14)}
    assert (qp.n_eq, qp.n_in) == (6 + 3 * nc, 5 * nc + 14) and qp.A.shape == (qp.n_eq, n)
    # the same numbers as the row functions write into a stack assembled by hand
    M, h = wbc.data.M, wbc.data.nle
    A, b = np.zeros((6 + 3 * nc, n)), np.zeros(6 + 3 * nc)
    T.floating_base_rows(M, h, qp.Jc, A[:6], b[:6])
    T.contact_rows(qp.Jc, qp.drift, A[6:], b[6:])
    np.testing.assert_array_equal(qp.A, A)
    np.testing.assert_array_equal(qp.b, b)
    C_tau, l_tau, u_tau = np.zeros((12, n)), np.zeros(12), np.zeros(12)
    T.torque_rows(M, h, qp.Jc, wbc.tau_max, C_tau, l_tau, u_tau)
    fric = T.friction_pyramid(nc, wbc.mu, wbc.fz_max)
    C, l, u = T.stack_inequalities([fric, T.InequalityTask(C_tau, l_tau, u_tau, "torque"), extra[0]], n)
    np.testing.assert_array_equal(qp.C, C)
    np.testing.assert_array_equal(qp.l, l)
    np.testing.assert_array_equal(qp.u, u)
    # every block writes views of the stacked buffers (filled in place, never reallocated)
    assert np.shares_memory(qp.fb.A, qp.A) and np.shares_memory(qp.torque.C, qp.C)


def test_an_added_block_leaves_the_others_rows_alone():
    inputs = T.RowInputs(np.eye(18), np.arange(18.0), np.ones((3, 18)), np.ones(3))
    plain = T.RowStack([T.FrictionBlock(1, FrictionCone("diamond", 0.6, 200.0)), T.TorqueBlock(np.full(12, 30.0))], 21, sides=2)
    more = T.RowStack([T.FrictionBlock(1, FrictionCone("diamond", 0.6, 200.0)), T.TorqueBlock(np.full(12, 30.0)), _ToyBlock(2, 0.5, 9.0),
                       T.ContactBlock(0)], 21, sides=2)
    plain.fill(inputs)
    more.fill(inputs)
    assert more.offsets["toy"] == slice(17, 18) and "contact" not in more.offsets  # no rows: left out
    np.testing.assert_array_equal(more.mat[:17], plain.mat)
    for a, b in zip(more.bounds, plain.bounds):
        np.testing.assert_array_equal(a[:17], b)
    assert more.mat[17, 2] == 1.0 and (more.bounds[0][17], more.bounds[1][17]) == (0.5, 9.0)
    with pytest.raises(ValueError, match="two blocks named 'torque'"):
        T.RowStack([T.TorqueBlock(np.ones(12)), T.TorqueBlock(np.ones(12))], 18, sides=2)
    with pytest.raises(ValueError, match="sides"):
        T.RowStack([], 18, sides=3)


def test_pd_targets_are_the_virtual_constraints():
    # at the reference and at rest, the trunk and swing targets are zero accelerations
    R = rpy_to_rot([0.1, -0.2, 0.3])
    z3 = np.zeros(3)
    t = T.trunk_position_task(R, z3, z3, np.ones(3), z3, np.ones(3), z3, z3, 100.0, 20.0, 1.0)
    np.testing.assert_allclose(t.b, 0.0, atol=1e-12)
    t = T.trunk_orientation_task(R, z3, R, z3, z3, 150.0, 20.0, 1.0)
    np.testing.assert_allclose(t.b, 0.0, atol=1e-12)
    # an orientation error about the trunk's z gives a restoring yaw acceleration
    t = T.trunk_orientation_task(R @ rpy_to_rot([0, 0, 0.1]), z3, R, z3, z3, 150.0, 20.0, 1.0)
    np.testing.assert_allclose(t.b, [0.0, 0.0, -15.0], atol=1e-9)
    # a 1 cm low trunk pulls up at kp * 0.01 (world z = trunk z here)
    t = T.trunk_position_task(np.eye(3), z3, z3, np.array([0, 0, 0.27]), z3, np.array([0, 0, 0.28]), z3, z3,
                              np.array([100.0, 100.0, 150.0]), 20.0, 1.0)
    np.testing.assert_allclose(t.b, [0.0, 0.0, 1.5], atol=1e-12)


def test_reference_from_plan_interpolates():
    N, ts = 10, 0.01
    x = np.zeros((N + 1, 12))
    x[:, 0] = np.arange(N + 1) * 0.003  # COM x moving at 0.3 m/s
    x[:, 3] = 0.3
    x[:, 8] = np.arange(N + 1) * 0.001  # yaw
    u = np.tile(np.arange(12.0), (N, 1)) + np.arange(N)[:, None]
    ref = reference_from_plan(1.0 + 0.025, 1.0, ts, x, u)
    assert ref.com_pos[0] == pytest.approx(0.0075)
    assert ref.theta[2] == pytest.approx(0.0025)
    np.testing.assert_allclose(ref.grf, (np.arange(12.0) + 2).reshape(4, 3))
    late = reference_from_plan(5.0, 1.0, ts, x, u)
    assert late.com_pos[0] == pytest.approx(0.03)


# --------------------------------------------------------------------------- closed loops
def test_closed_loop_stand_tracks_height_step_and_tilt(rc):
    """(a) On four feet: a +2 cm height step at 0.5 s, then yaw +0.1 and pitch +0.05 rad at 1.5 s."""
    wbc = Wbc(rc)
    base = TrotReference(wbc, rc, t_trot=None)
    h0 = rc.stand.nominal_height_m

    def reference(t, q, v):
        base.height = h0 + (0.02 if t >= 0.5 else 0.0)
        ref = base(t, q, v)
        if t >= 1.5:
            ref.theta = [0.0, 0.05, 0.1]
            ref.com_pos = ref.com_pos - wbc.com_offset + rpy_to_rot(ref.theta) @ wbc.com_offset
        return ref

    log = simulate(rc, 2.5, reference, wbc)
    t, z, rpy = log["t"], log["pos"][:, 2], log["rpy"]
    assert not log["fell"] and log["ok"].all()
    before = (t > 0.3) & (t < 0.5)
    after = (t > 1.0) & (t < 1.5)
    tilted = t > 2.0
    assert np.abs(z[before] - h0).max() < 0.005
    assert np.abs(z[after] - (h0 + 0.02)).max() < 0.003
    assert np.abs(rpy[tilted, 2] - 0.1).max() < 0.01
    assert np.abs(rpy[tilted, 1] - 0.05).max() < 0.01
    assert np.abs(rpy[tilted, 0]).max() < 0.01
    assert np.abs(z[tilted] - (h0 + 0.02)).max() < 0.005
    assert log["contact"][t > 0.3].all()  # never lifted a foot


def test_closed_loop_trot_in_place(rc):
    """(b) Trot in place for 5 s on the WBC alone: height within 3 cm, tilt below 0.15 rad."""
    log = simulate(rc, 5.0)
    t, z, rpy = log["t"], log["pos"][:, 2], log["rpy"]
    assert not log["fell"] and len(t) == 5000
    assert log["ok"].all()
    h0 = rc.stand.nominal_height_m
    assert np.abs(z[t > 0.3] - h0).max() < 0.03
    assert np.abs(rpy[:, :2]).max() < 0.15
    assert np.abs(log["pos"][-1, :2]).max() < 0.05  # stayed in place
    trotting = t > 0.5
    planned, measured = log["planned"][trotting], log["contact"][trotting]
    assert (planned.sum(axis=1) == 2).mean() > 0.95  # diagonal pairs
    assert (planned == measured).mean() > 0.9  # the feet really lift and land on schedule
    assert np.median(log["slip"][trotting]) < 0.02  # m/s


def test_closed_loop_walk_forward(rc):
    """(c) 0.3 m/s forward, position reference integrated from it."""
    wbc = Wbc(rc)
    ref = TrotReference(wbc, rc, v_des=(0.3, 0.0), t_trot=0.3, t_move=0.5)
    log = simulate(rc, 5.0, ref, wbc)
    t, pos, vel, rpy = log["t"], log["pos"], log["vel"], log["rpy"]
    assert not log["fell"] and log["ok"].all()
    late = t > 3.0
    assert abs(vel[late, 0].mean() - 0.3) < 0.05
    x_ref = 0.3 * (t[-1] - 0.5)
    assert abs(pos[-1, 0] - x_ref) < 0.05
    assert abs(pos[-1, 1]) < 0.05
    assert np.abs(rpy[:, :2]).max() < 0.15
    assert np.abs(pos[t > 0.3, 2] - rc.stand.nominal_height_m).max() < 0.03


def test_bench_reports_tick_times(rc):
    r = run(rc, seconds=1.0)
    ms = r["wbc_tick_ms"]
    assert set(ms) == {"median", "p95", "p99", "max"}
    assert 0 < ms["median"] <= ms["p95"] <= ms["p99"] <= ms["max"]
    assert ms["median"] < 1.0  # generous: the 0.15 ms target is a benchmark figure, not a test
    assert not r["fell"] and r["qp_failures"] == 0


def test_an_absurd_state_costs_one_bounded_tick_and_the_next_is_solved(rc):
    """A finite but absurd state (a base at x = 1e300) once took ~2 s a tick (100 outer x 1500 inner ProxSuite
    iterations, three solves) and left a NaN warm start that failed every tick after. Now: the inner
    iterations are capped (wbc.qp_max_iter_in), a full QP that failed past wbc.qp_time_budget_ms gets no
    relaxed retry (status qp_timeout, a fallback the controller counts), and a NaN result is not kept."""
    import time

    assert rc.wbc.qp_max_iter_in == 1500 and rc.wbc.qp_time_budget_ms is None  # the defaults keep lockstep exact
    rc = rc.model_copy(update={"wbc": rc.wbc.model_copy(update={"qp_max_iter_in": 200, "qp_time_budget_ms": 20.0})})
    wbc = Wbc(rc)
    q = a1.stand_q(rc)
    ref = stand_reference(wbc, q)
    assert wbc.step(q, np.zeros(18), ref).ok
    qp = wbc.qp_for(ref.contact)
    assert qp.qp.settings.max_iter_in == 200 and qp.qp.settings.max_iter == rc.wbc.qp_max_iter
    for where in ("q", "v"):
        q2, v2 = q.copy(), np.zeros(18)
        if where == "q":
            q2[0] = 1e300
        else:
            v2[1] = 1e300
        # the work bounded, on this thread's CPU clock (a loaded machine stretches the wall time:
        # 1.04 s wall beside three evaluations on 2 cores)
        t0 = time.thread_time()
        out = wbc.step(q2, v2, ref)
        dt = time.thread_time() - t0
        assert not out.ok and out.status.split(":")[0] in ("qp_timeout", "qp_failed"), out.status
        assert np.isfinite(out.tau).all() and (np.abs(out.tau) <= wbc.tau_max).all()
        assert dt < 1.0, dt  # 0.13 s measured; 2.0 s before the bound
        t0 = time.thread_time()
        back = wbc.step(q, np.zeros(18), ref)
        assert back.ok and back.status == "solved", back.status  # before: qp_failed, 2 s, every tick after
        assert time.thread_time() - t0 < 0.1


def test_the_swing_feet_commanded_acceleration_is_bounded_keeping_its_direction():
    """``wbc.swing_accel_max_mps2``: each swing foot's commanded acceleration (the task target plus the
    Jacobian's drift) is scaled onto the bound's sphere when it is longer, its direction kept; a
    shorter one, and the target rows of every other foot, are left as they are."""
    from quadflock.agent.wbc import bound_swing_accel

    b = np.array([30.0, 40.0, 0.0, 3.0, -4.0, 12.0, 100.0, 0.0, -10.0])
    drift = np.array([0.0, 0.0, 0.0, 1.0, 1.0, 1.0, -20.0, 5.0, 10.0])
    before = b.copy()
    bound_swing_accel(b, drift, 50.0)
    a = (b + drift).reshape(3, 3)
    a0 = (before + drift).reshape(3, 3)
    np.testing.assert_array_equal(b[:6], before[:6])  # |a| 50 (on the bound) and 13: as they were
    assert np.linalg.norm(a[2]) == pytest.approx(50.0)
    np.testing.assert_allclose(a[2] / np.linalg.norm(a[2]), a0[2] / np.linalg.norm(a0[2]))


def test_a_bounded_swing_task_asks_at_most_the_bound_and_unbounded_is_todays(rc):
    """In ``Wbc.step``: a swing foot 10 cm off its reference (kp 400: 40 m/s^2 and more) gets a commanded
    acceleration of at most ``swing_accel_max_mps2`` with the bound set; without it (the default) the
    target is the PD's own, longer than the bound, and the two steps' answers differ."""
    q = a1.stand_q(rc)
    v = np.zeros(18)
    contact = np.array([1, 0, 0, 1], bool)
    bounded = Wbc(rc.model_copy(update={"wbc": rc.wbc.model_copy(update={"swing_accel_max_mps2": 20.0})}))
    plain = Wbc(rc)
    outs = {}
    for name, w in (("bounded", bounded), ("plain", plain)):
        ref = stand_reference(w, q, contact)
        ref.foot_pos[1] += [0.1, 0.0, 0.0]
        ref.foot_pos[2] += [0.0, -0.1, 0.05]
        outs[name] = w.step(q, v, ref)
        qp = w.qp_for(contact)
        a = (qp.swing_feet.b + qp.sw_drift).reshape(-1, 3)
        if name == "bounded":
            assert np.all(np.linalg.norm(a, axis=1) <= 20.0 + 1e-9)
        else:
            assert np.all(np.linalg.norm(a, axis=1) > 20.0)
    assert outs["bounded"].ok and outs["plain"].ok
    assert not np.allclose(outs["bounded"].dv, outs["plain"].dv)
