"""The agent's 1 kHz fast paths (issue 18 item 2) against the straightforward array forms they
replaced, bit for bit on random inputs: each reference below is the code as it was."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from quadflock.agent import gait as G
from quadflock.agent.swing import SwingLegs, min_jerk, swing_point


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


# --------------------------------------------------------------------------- swing
def _swing_point_ref(p0, p1, apex_height, duration, s):
    p0 = np.asarray(p0, dtype=float)
    p1 = np.asarray(p1, dtype=float)
    s = min(max(float(s), 0.0), 1.0)
    inv_t = 1.0 / duration
    m, dm, ddm = min_jerk(s)
    d = p1 - p0
    pos = p0 + m * d
    vel = (dm * inv_t) * d
    acc = (ddm * inv_t * inv_t) * d
    apex = max(p0[2], p1[2]) + apex_height
    if s <= 0.5:
        za, zb, u = p0[2], apex, 2.0 * s
    else:
        za, zb, u = apex, p1[2], 2.0 * s - 1.0
    mz, dmz, ddmz = min_jerk(u)
    dz = zb - za
    pos[2] = za + mz * dz
    vel[2] = dmz * 2.0 * inv_t * dz
    acc[2] = ddmz * 4.0 * inv_t * inv_t * dz
    return pos, vel, acc


class _SwingLegsRef:
    def __init__(self, apex_height, swing_s):
        self.apex, self.swing_s = float(apex_height), float(swing_s)
        self.extra = np.zeros(4)
        self.lift_off = np.zeros((4, 3))
        self.target = np.zeros((4, 3))
        self._was_stance = np.ones(4, dtype=bool)
        self.pos, self.vel, self.acc = np.zeros((4, 3)), np.zeros((4, 3)), np.zeros((4, 3))

    def update(self, in_stance, progress, feet_now, footholds):
        for i in range(4):
            if in_stance[i]:
                self.pos[i] = feet_now[i]
                self.vel[i] = 0.0
                self.acc[i] = 0.0
            else:
                if self._was_stance[i]:
                    self.lift_off[i] = feet_now[i]
                    self.extra[i] = 0.0
                self.target[i] = footholds[i]
                self.pos[i], self.vel[i], self.acc[i] = _swing_point_ref(
                    self.lift_off[i], footholds[i], self.apex + self.extra[i], self.swing_s, progress[i])
            self._was_stance[i] = bool(in_stance[i])
        return self.pos, self.vel, self.acc


def test_swing_point_is_the_array_form_bit_for_bit():
    rng = np.random.default_rng(1)
    for _ in range(2000):
        p0, p1 = rng.normal(size=3) * rng.choice([1e-3, 1.0, 1e3]), rng.normal(size=3)
        s = rng.uniform(-0.3, 1.3) if rng.random() < 0.9 else rng.choice([0.0, 0.5, 1.0])
        apex, dur = rng.uniform(0.0, 0.2), rng.uniform(0.05, 0.5)
        for a, b in zip(swing_point(p0, p1, apex, dur, s), _swing_point_ref(p0, p1, apex, dur, s)):
            assert _same(a, b)


def test_swing_legs_update_is_the_array_form_bit_for_bit():
    rng = np.random.default_rng(2)
    new, ref = SwingLegs(0.08, 0.18), _SwingLegsRef(0.08, 0.18)
    stance = np.ones(4, dtype=bool)
    for k in range(3000):
        if rng.random() < 0.1:
            stance = rng.random(4) < 0.5
        if rng.random() < 0.05:
            lift = rng.random(4) < 0.5
            new.extra[lift] = 0.06
            ref.extra[lift] = 0.06
        prog, feet, holds = rng.uniform(0, 1, 4), rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
        as_lists = k % 2 == 0  # the controller hands lists (GaitScheduler.stance_progress); others arrays
        out = new.update(stance.tolist() if as_lists else stance, prog.tolist() if as_lists else prog, feet, holds)
        for a, b in zip(out, ref.update(stance, prog, feet, holds)):
            assert _same(a, b)
        for name in ("lift_off", "target", "extra", "_was_stance"):
            assert _same(getattr(new, name), getattr(ref, name))


# --------------------------------------------------------------------------- gait
def _leg_phase_ref(g: G.Gait, t):
    if g.duty >= 1.0:
        return np.ones(4, dtype=bool), np.zeros(4), np.full(4, np.inf)
    with np.errstate(invalid="ignore"):
        ph = np.mod(t / g.period_s + np.asarray(g.offsets) + 1e-9, 1.0)
    stance = ph < g.duty
    prog = np.where(stance, ph / g.duty, (ph - g.duty) / (1.0 - g.duty))
    left = np.where(stance, (g.duty - ph) * g.period_s, (1.0 - ph) * g.period_s)
    return stance, prog, left


@pytest.mark.parametrize("gait", [G.trot(0.18), G.trot(0.2), G.STAND,
                                  G.Gait("odd", 0.37, 0.62, (0.0, 0.25, 0.7, 0.999))])
def test_leg_phase_is_the_array_form_bit_for_bit(gait):
    rng = np.random.default_rng(3)
    ts = np.concatenate([rng.uniform(-5, 50, 3000), np.arange(0, 3, 1e-3), np.arange(-1, 1, 0.09),
                         [0.0, -0.0, 0.18, 0.36, 1e6 + 0.18, np.nan, np.inf]])
    for t in ts:
        t = float(t)
        for a, b in zip(gait.leg_phase(t), _leg_phase_ref(gait, t)):
            assert _same(a, b) or (np.isnan(a).all() and np.isnan(b).all())


def test_stance_progress_is_leg_phase():
    s = G.GaitScheduler(0.18)
    s.request("trot", 0.3)
    for k in range(2000):
        t = 0.3 + k * 1e-3
        if k == 1200:
            s.request("stand", t)
        st, pr = s.stance_progress(t)
        a, b, _ = s.leg_phase(t)
        assert _same(np.array(st), a) and _same(np.array(pr), b)
        s.update(t)


# --------------------------------------------------------------------------- wbc
from quadflock.agent import wbc_tasks as T  # noqa: E402
from quadflock.agent.state import quat_to_rot  # noqa: E402
from quadflock.agent.wbc import Wbc, WbcReference, reference_from_plan, wire_to_pin  # noqa: E402
from quadflock.common import a1, config  # noqa: E402

MASKS = [np.array(m, bool)
         for m in ([1, 1, 1, 1], [1, 0, 0, 1], [0, 1, 1, 0], [1, 1, 1, 0], [0, 0, 0, 0], [1, 0, 0, 0])]


@pytest.fixture(scope="module")
def rc() -> config.RobotConfig:
    return config.load_robot("a1")


@pytest.fixture(scope="module")
def wbc(rc) -> Wbc:
    return Wbc(rc, n_extra_ineq=2)


def _wire_to_pin_ref(pos, quat_wxyz, vel_world, omega_body, q_joints, dq_joints):
    import math
    q, v = np.empty(a1.NQ), np.empty(a1.NV)
    w, x, y, z = quat_wxyz
    n = math.sqrt(w * w + x * x + y * y + z * z)
    n = 1.0 / n if n > 0.0 else math.nan
    q[0:3] = pos
    q[3], q[4], q[5], q[6] = x * n, y * n, z * n, w * n
    q[7:] = q_joints
    R = quat_to_rot((q[6], q[3], q[4], q[5]))
    np.dot(R.T, np.asarray(vel_world, dtype=float), out=v[0:3])
    v[3:6] = omega_body
    v[6:] = dq_joints
    return q, v


def test_wire_to_pin_is_the_numpy_scalar_form_bit_for_bit():
    rng = np.random.default_rng(4)
    qo, vo = np.zeros(a1.NQ), np.zeros(a1.NV)
    for k in range(1000):
        pos, vel, om = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        qj, dqj = rng.normal(size=12), rng.normal(size=12)
        quat = rng.normal(size=4) * rng.choice([1e-3, 1.0, 10.0])
        if k % 4 == 1:
            quat = quat.tolist()
        elif k % 4 == 2:
            quat = quat.astype(np.float32)
        elif k == 3:
            quat = np.zeros(4)
        with np.errstate(invalid="ignore"):
            want = _wire_to_pin_ref(pos, quat, vel, om, qj, dqj)
            got = wire_to_pin(pos, quat, vel, om, qj, dqj, qo, vo)
        for a, b in zip(got, want):
            assert a.tobytes() == b.tobytes()


def _reference_from_plan_ref(t, t0, ts, x_pred, u_pred):
    N = u_pred.shape[0]
    s = min(max((t - t0) / ts, 0.0), float(N))
    k = min(int(s), N - 1)
    a = s - k
    xk, xk1 = x_pred[k], x_pred[k + 1]
    x = (1.0 - a) * xk + a * xk1
    ref = WbcReference()
    ref.com_pos[:] = x[0:3]
    ref.com_vel[:] = x[3:6]
    ref.theta[:] = x[6:9]
    ref.omega[:] = x[9:12]
    ref.com_acc[:] = (xk1[3:6] - xk[3:6]) / ts
    ref.omega_dot[:] = (xk1[9:12] - xk[9:12]) / ts
    ref.grf[:] = u_pred[k].reshape(4, 3)
    return ref


def test_reference_from_plan_is_the_array_form_bit_for_bit():
    rng = np.random.default_rng(5)
    out = WbcReference()
    for _ in range(1000):
        N, ts, t0 = int(rng.integers(1, 12)), float(rng.choice([0.01, 0.02, 0.013])), float(rng.uniform(0, 10))
        x, u = rng.normal(size=(N + 1, 12)) * 3, rng.normal(size=(N, 12)) * 50
        t = t0 + float(rng.uniform(-0.02, (N + 2) * ts))
        out.foot_pos = rng.normal(size=(4, 3))  # fields the plan does not set are left alone
        feet = out.buf[30:].copy()
        got, want = reference_from_plan(t, t0, ts, x, u, out), _reference_from_plan_ref(t, t0, ts, x, u)
        assert got is out and got.buf[:30].tobytes() == want.buf[:30].tobytes()
        assert got.buf[30:].tobytes() == feet.tobytes()


def _refill_tasks_ref(wbc, qp, q, v, R, ref):
    """The tracking tasks' targets through the public builders (wbc_tasks) on base_reference's targets."""
    cfg = wbc.cfg
    v_local, omega_b = v[0:3], v[3:6]
    R_ref, p_ref, v_ref, a_ref = wbc.base_reference(ref)
    tp = T.trunk_position_task(R, v_local, omega_b, q[0:3], R @ v_local, p_ref, v_ref, a_ref, wbc.kp_pos, wbc.kd_pos,
                               cfg.w_trunk)
    to = T.trunk_orientation_task(R, omega_b, R_ref, ref.omega, ref.omega_dot, wbc.kp_ori, wbc.kd_ori, cfg.w_trunk)
    sw = None
    if qp.swing:
        si = qp.swing_rows
        J = qp.swing_feet.A
        sw = T.swing_foot_task(J, qp.sw_drift, qp.sw_pos, J @ v, ref.foot_pos.ravel()[si], ref.foot_vel.ravel()[si],
                               ref.foot_acc.ravel()[si], cfg.kp_swing, cfg.kd_swing, cfg.w_swing)
    return np.concatenate([tp.b, to.b]), (None if sw is None else sw.b.copy())


def _random_ref(rng, contact) -> WbcReference:
    ref = WbcReference(contact=contact)
    ref.buf[:] = rng.normal(size=ref.buf.size)
    ref.theta = rng.normal(0, 0.3, 3)
    return ref


@pytest.mark.parametrize("mask", MASKS, ids=lambda m: "".join(str(int(c)) for c in m))
def test_refill_tasks_is_the_builders_bit_for_bit(wbc, rc, mask):
    rng = np.random.default_rng(int(mask @ [1, 2, 4, 8]))
    for _ in range(150):
        q = a1.stand_q(rc)
        q[:3] += rng.normal(0, 0.05, 3)
        q[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(*rng.normal(0, 0.3, 3))).coeffs()
        q[7:] += rng.normal(0, 0.2, 12)
        v = rng.normal(0, 1.0, 18)
        ref = _random_ref(rng, mask)
        qp = wbc.qp_for(mask)
        R = wbc._update_model(qp, q, v)
        wbc._refill_tasks(qp, q, v, R, ref)
        trunk_b, swing_b = _refill_tasks_ref(wbc, qp, q, v, R, ref)
        assert wbc.trunk.b.tobytes() == trunk_b.tobytes()
        if swing_b is not None:
            assert qp.swing_feet.b.tobytes() == swing_b.tobytes()
        if qp.nc:
            assert qp.f_ref.tobytes() == ref.grf.ravel()[qp.stance_rows].tobytes()


@pytest.mark.parametrize("mask", MASKS, ids=lambda m: "".join(str(int(c)) for c in m))
def test_update_model_views_are_the_per_foot_rows(wbc, rc, mask):
    """The per-foot views made once per stance set hold what the straightforward per-tick slicing gives."""
    rng = np.random.default_rng(7 + int(mask @ [1, 2, 4, 8]))
    LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    acc = pin.getFrameClassicalAcceleration
    qp = wbc.qp_for(mask)
    assert wbc.qp_for(mask.tolist()) is qp and wbc.qp_for(mask.astype(float)) is qp
    m, d = wbc.model, wbc.model.createData()
    for _ in range(20):
        q = a1.stand_q(rc)
        q[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(*rng.normal(0, 0.3, 3))).coeffs()
        q[7:] += rng.normal(0, 0.2, 12)
        v = rng.normal(0, 1.0, 18)
        R = wbc._update_model(qp, q, v)
        pin.computeAllTerms(m, d, q, v)
        assert R.tobytes() == d.oMi[1].rotation.tobytes()
        for k, i in enumerate(qp.stance):
            f = wbc.foot_ids[i]
            assert qp.Jc[3 * k:3 * k + 3].tobytes() == pin.getFrameJacobian(m, d, f, LWA)[:3].tobytes()
            assert qp.drift[3 * k:3 * k + 3].tobytes() == acc(m, d, f, LWA).linear.tobytes()
        for k, i in enumerate(qp.swing):
            f = wbc.foot_ids[i]
            assert qp.swing_feet.A[3 * k:3 * k + 3].tobytes() == pin.getFrameJacobian(m, d, f, LWA)[:3].tobytes()
            assert qp.sw_drift[3 * k:3 * k + 3].tobytes() == acc(m, d, f, LWA).linear.tobytes()
            assert qp.sw_pos[3 * k:3 * k + 3].tobytes() == pin.updateFramePlacement(m, d, f).translation.tobytes()


def test_trunk_gains_are_fixed_and_their_float_copies_match(wbc):
    for arr, floats in ((wbc.kp_pos, wbc._kp_pos), (wbc.kd_pos, wbc._kd_pos), (wbc.kp_ori, wbc._kp_ori),
                        (wbc.kd_ori, wbc._kd_ori)):
        assert np.broadcast_to(arr, (3,)).astype(float).tobytes() == np.array(floats).tobytes()
        with pytest.raises(ValueError):
            arr[...] = 0.0  # read-only: the float copies cannot go stale


def test_swing_buffers_are_views_of_one():
    legs = SwingLegs(0.08, 0.18)
    for a in (legs.pos, legs.vel, legs.acc, legs._pva_flat):
        assert np.shares_memory(a, legs.pva)
