"""The low-level whole-body controller (paper Sec. IV, "Low-Level Nonlinear WBC").

A 1 kHz QP over the full floating-base model (Pinocchio) solved with ProxSuite (dense,
warm-started). It tracks the NMPC's reduced-order trajectory through virtual constraints
(trunk position and orientation, swing feet: outputs driven to zero by PD-shaped
acceleration targets) and the NMPC's GRFs, and returns joint torques.

QP (variables x = [dv (18), f (3 nc)], nc = number of stance feet; ``wbc_tasks``):

    min  sum of tasks  w ||A x - b||^2        trunk position, trunk orientation, swing feet,
                                              GRF tracking, a small regularisation
    s.t. M[:6] dv + h[:6] = Jc[:, :6]^T f     floating-base dynamics (the six unactuated rows)
         Jc dv + Jdot_c v = 0                 stance feet fixed
         |f_x| + |f_y| <= mu f_z, 0 <= f_z <= fz_max   friction cone (``contact``, common/contact.py;
                                              the shape of MuJoCo's pyramidal cone, ``wbc_tasks``)
         |M[6:] dv + h[6:] - Jc[:, 6:]^T f| <= tau_max   (URDF effort limits)
         extra inequality tasks               (the CBF slot: ``step(..., extra=[...])``)

and tau = M[6:] dv + h[6:] - Jc[:, 6:]^T f (tau is eliminated from the QP). Swing feet
have no force variables: one QP per stance set (a 4-bit mask), built on first use and
then updated in place and warm-started from its own last solution, never re-initialised
(DESIGN.md "The WBC's floor").

Conventions
-----------
- Pinocchio configuration ``q`` (19) = [base position (3, world), base quaternion
  **x y z w** (4), joints (12, wire order FL, FR, RL, RR x hip, thigh, calf)];
  velocity ``v`` (18) = [base linear velocity (3) in the **trunk (LOCAL) frame**, base
  angular velocity (3) in the trunk frame, joint velocities (12, wire order)]. The free
  flyer sits on the URDF link ``base`` (= trunk frame). ``wire_to_pin`` converts the wire
  state (MuJoCo's quaternion w x y z, linear velocity in the world, angular in the body).
- GRFs (reference and output): the force the ground exerts ON the robot, world frame,
  (4, 3) in the wire order FL, FR, RL, RR (the NMPC's ``u``, ``agent.srb``).
- Trunk reference: the NMPC's COM (world) and ZYX Euler angles Theta = (roll, pitch, yaw),
  R = Rz(yaw) Ry(pitch) Rx(roll), body angular velocity. The COM is the SRB's, rigidly
  attached to the trunk at ``srb_params(...).com_offset_body``.
- Feet: the foot-sphere centres (frames ``FL_foot``...), world frame.
- Torques: (12,) wire order, N m.

Failures never give a non-finite torque. When the full QP fails (infeasible: e.g. a planned
stance foot still moving or off the ground, or a ProxSuite iteration limit) the same QP is
solved once more with the stance constraint as a heavy task instead (always feasible;
``status = "relaxed:<reason>"``, ``ok`` stays True). A non-finite input, a failed relaxed QP or
a non-finite result returns joint-damping torques ``-safety.damping_kd * dq`` (finite,
clipped) with ``ok=False`` and the reason in ``status``.
"""
from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from .proxsuite_portable import proxqp

from ..common import a1
from ..common.config import RobotConfig
from ..common.contact import FrictionCone
from . import wbc_tasks as T
from .state import quat_to_rot

NV = a1.NV
NQ = a1.NQ
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_SOLVED = (proxqp.QPSolverOutput.PROXQP_SOLVED,)


# --------------------------------------------------------------------------- conversions
def wire_to_pin(pos, quat_wxyz, vel_world, omega_body, q_joints, dq_joints,
                q_out: np.ndarray | None = None, v_out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pinocchio (q (19), v (18)) from the wire state: base position (world), quaternion
    w x y z (normalised here), linear velocity (world), angular velocity (body), joint
    positions and velocities (wire order). ``v``'s base linear part is R^T vel_world."""
    q = np.empty(NQ) if q_out is None else q_out
    v = np.empty(NV) if v_out is None else v_out
    w, x, y, z = quat_wxyz
    n = math.sqrt(w * w + x * x + y * y + z * z)
    n = 1.0 / n if n > 0.0 else math.nan  # a zero quaternion is a non-finite input
    q[0:3] = pos
    q[3], q[4], q[5], q[6] = x * n, y * n, z * n, w * n
    q[7:] = q_joints
    R = quat_to_rot((q[6], q[3], q[4], q[5]))
    np.dot(R.T, np.asarray(vel_world, dtype=float), out=v[0:3])
    v[3:6] = omega_body
    v[6:] = dq_joints
    return q, v


def state_to_pin(s, q_out: np.ndarray | None = None, v_out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``wire_to_pin`` of anything with the wire state's attributes ``pos, quat (wxyz), vel
    (world), omega (body), q, dq`` (e.g. the sim-host's RobotState, the agent's odom)."""
    return wire_to_pin(s.pos, s.quat, s.vel, s.omega, s.q, s.dq, q_out, v_out)


def pin_to_wire(q: np.ndarray, v: np.ndarray) -> dict[str, np.ndarray]:
    """The inverse of ``wire_to_pin``: pos, quat (wxyz), vel (world), omega (body), q, dq."""
    quat = np.array([q[6], q[3], q[4], q[5]])
    R = quat_to_rot(quat)
    return {"pos": q[:3].copy(), "quat": quat, "vel": R @ v[:3], "omega": v[3:6].copy(), "q": q[7:].copy(),
            "dq": v[6:].copy()}


def rpy_to_rot(theta) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) from ZYX Euler angles (roll, pitch, yaw)."""
    return pin.rpy.rpyToMatrix(float(theta[0]), float(theta[1]), float(theta[2]))


# --------------------------------------------------------------------------- reference / output
_REF_FIELDS: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("com_pos", (3,)), ("theta", (3,)), ("com_vel", (3,)), ("com_acc", (3,)), ("omega", (3,)),
    ("omega_dot", (3,)), ("grf", (4, 3)), ("foot_pos", (4, 3)), ("foot_vel", (4, 3)), ("foot_acc", (4, 3)),
)
_REF_SLICES: dict[str, tuple[slice, tuple[int, ...]]] = {}
_o = 0
for _name, _shape in _REF_FIELDS:
    _n = int(np.prod(_shape))
    _REF_SLICES[_name] = (slice(_o, _o + _n), _shape)
    _o += _n
_REF_SIZE = _o


class WbcReference:
    """What the WBC tracks at this tick (world frame unless stated; per-leg rows in LEGS order).

    ``com_pos``, ``com_vel``, ``com_acc``: the SRB COM (NMPC x[0:6]) and a feed-forward
    acceleration; ``theta``: ZYX Euler angles (roll, pitch, yaw; NMPC x[6:9]); ``omega``,
    ``omega_dot``: body-frame angular velocity (NMPC x[9:12]) and its feed-forward; ``grf``
    (4, 3): GRFs on the robot (NMPC u), used for the stance legs; ``contact`` (4,) bool: the
    planned stance set; ``foot_pos``, ``foot_vel``, ``foot_acc`` (4, 3): the swing-foot
    trajectories (foot-sphere centres), used for the swing legs. Unset fields are zero
    (``contact``: all four feet down).

    The float fields are views into one buffer ``buf`` (so the WBC checks them all for
    finiteness in one sum); assigning a field copies into its view.
    """

    __slots__ = ("buf", "contact") + tuple(n for n, _ in _REF_FIELDS)

    def __init__(self, contact=None, **fields):
        object.__setattr__(self, "buf", np.zeros(_REF_SIZE))
        for name, (sl, shape) in _REF_SLICES.items():
            object.__setattr__(self, name, self.buf[sl].reshape(shape))
        object.__setattr__(self, "contact", np.ones(4, dtype=bool))
        if contact is not None:
            self.contact[:] = contact
        for name, value in fields.items():
            setattr(self, name, value)

    def __setattr__(self, name: str, value) -> None:
        if name == "contact":
            self.contact[:] = np.asarray(value, dtype=bool)
        elif name in _REF_SLICES:
            getattr(self, name)[...] = value
        else:
            raise AttributeError(f"WbcReference has no field {name!r}")

    def __repr__(self) -> str:
        return "WbcReference(" + ", ".join(f"{n}={getattr(self, n).tolist()}" for n in ("contact",) + tuple(_REF_SLICES)) + ")"

    def copy(self) -> "WbcReference":
        r = WbcReference(contact=self.contact)
        r.buf[:] = self.buf
        return r

    def finite_sum(self) -> float:
        """A sum that is finite iff every float field is (one cheap check)."""
        return float(self.buf.sum())


def weight_share_grf(mass: float, contact, g: float = 9.81) -> np.ndarray:
    """GRFs (4, 3) carrying m g, shared equally by the stance legs (zeros in flight)."""
    c = np.asarray(contact, dtype=bool)
    f = np.zeros((4, 3))
    if c.any():
        f[c, 2] = mass * g / c.sum()
    return f


def reference_from_plan(t: float, t0: float, ts: float, x_pred: np.ndarray, u_pred: np.ndarray,
                        out: WbcReference | None = None) -> WbcReference:
    """The NMPC's plan (made at ``t0``, knots every ``ts``: states ``x_pred`` (N+1, 12) =
    (COM, COM velocity, ZYX Theta, body omega), inputs ``u_pred`` (N, 12) = GRFs FL, FR, RL,
    RR) at time ``t``: states interpolated linearly between knots (feed-forward accelerations
    from the knot differences), GRFs held over their interval. Beyond the horizon, the last
    knot. Fills ``out``'s trunk and GRF fields (contact and feet are the caller's)."""
    N = u_pred.shape[0]
    s = min(max((t - t0) / ts, 0.0), float(N))
    k = min(int(s), N - 1)
    a = s - k
    xk, xk1 = x_pred[k], x_pred[k + 1]
    x = (1.0 - a) * xk + a * xk1
    ref = out if out is not None else WbcReference()
    ref.com_pos[:] = x[0:3]
    ref.com_vel[:] = x[3:6]
    ref.theta[:] = x[6:9]
    ref.omega[:] = x[9:12]
    ref.com_acc[:] = (xk1[3:6] - xk[3:6]) / ts
    ref.omega_dot[:] = (xk1[9:12] - xk[9:12]) / ts
    ref.grf[:] = u_pred[k].reshape(4, 3)
    return ref


@dataclass(slots=True)
class WbcOutput:
    tau: np.ndarray  # (12,) joint torques, wire order, within the URDF limits, always finite
    ok: bool  # False: ``tau`` is the damping fallback
    # "solved"; "relaxed:<why the full QP failed>" (the stance constraint as a heavy task);
    # fallbacks: "nonfinite_input" | "bad_input_shape" | "qp_failed:<ProxSuite status>" | "nonfinite_output"
    status: str
    f: np.ndarray  # (4, 3) GRFs on the robot, world frame (zeros for swing legs / fallback)
    dv: np.ndarray  # (18,) generalised acceleration (zeros on fallback)
    contact: np.ndarray  # (4,) the stance set the QP used
    tick_s: float  # wall time of this step: model update + QP build + solve
    iterations: int = 0
    phases_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  # (model update, QP build, solve + torques)


# --------------------------------------------------------------------------- one QP per stance set
class _StanceQp:
    """The live QP of one stance set: buffers, constant rows, the ProxSuite object."""

    def __init__(self, mask: int, wbc: "Wbc"):
        cfg = wbc.cfg
        self.mask = mask
        self.stance = tuple(i for i in range(4) if mask >> i & 1)
        self.swing = tuple(i for i in range(4) if not mask >> i & 1)
        self.stance_rows = np.array([3 * i + a for i in self.stance for a in range(3)], dtype=int)
        self.swing_rows = np.array([3 * i + a for i in self.swing for a in range(3)], dtype=int)
        nc = len(self.stance)
        self.nc, self.nf = nc, 3 * nc
        self.n = n = NV + 3 * nc
        self.n_eq = 6 + 3 * nc
        self.r_tau = 5 * nc  # first torque row in C
        self.r_extra = self.r_tau + 12
        self.n_in = self.r_extra + wbc.n_extra_ineq
        self.H = np.zeros((n, n))
        self.g = np.zeros(n)
        self.A = np.zeros((self.n_eq, n))
        self.b = np.zeros(self.n_eq)
        self.C = np.zeros((self.n_in, n))
        self.l = np.zeros(self.n_in)
        self.u = np.zeros(self.n_in)
        # fixed views into the buffers (the 1 kHz loop slices nothing)
        self.A_fb, self.b_fb, self.A_c, self.b_c = self.A[:6], self.b[:6], self.A[6:], self.b[6:]
        self.C_tau, self.l_tau, self.u_tau = self.C[self.r_tau:self.r_extra], self.l[self.r_tau:self.r_extra], \
            self.u[self.r_tau:self.r_extra]
        self.Jc = np.zeros((3 * nc, NV))
        self.drift = np.zeros(3 * nc)
        self.f_ref = np.zeros(3 * nc)
        fric = T.friction_task(nc, wbc.cone)
        self.C[:self.r_tau, NV:] = fric.C
        self.l[:self.r_tau], self.u[:self.r_tau] = fric.l, fric.u
        self.l[self.r_extra:], self.u[self.r_extra:] = -1.0, 1.0  # unused extra rows: 0 in [-1, 1]
        self.grf = T.Task(np.eye(3 * nc), self.f_ref, cfg.w_grf, "grf", NV, True)  # b is f_ref itself
        # the swing feet as one stacked task (one Hessian product per tick); per-leg views into it
        ns = len(self.swing)
        self.swing_feet = T.Task(np.zeros((3 * ns, NV)), np.zeros(3 * ns), cfg.w_swing, "swing_feet", 0, False)
        self.swing_tasks = {i: T.Task(self.swing_feet.A[3 * k:3 * k + 3], self.swing_feet.b[3 * k:3 * k + 3],
                                      cfg.w_swing, f"swing_{a1.LEGS[i]}", 0, False)
                            for k, i in enumerate(self.swing)}  # per-leg views, for inspection
        self.sw_drift = np.zeros(3 * ns)
        self.sw_pos = np.zeros(3 * ns)
        self.cost = T.Cost((wbc.trunk,))
        if nc:
            self.cost = self.cost + self.grf
        if ns:
            self.cost = self.cost + self.swing_feet
        # Hessian of the static tasks (trunk, GRF) and the regularisation, once
        self.H_static = np.zeros((n, n))
        self.bound_cost = self.cost.bind(self.H, self.g)
        static = T.Cost(tuple(t for t in self.cost if t.static)) + T.regularisation_task(NV, cfg.w_reg)
        static.accumulate(self.H_static, np.zeros(n))
        self.qp = self._new_qp(n, self.n_eq, self.n_in, cfg)
        self.initialized = False
        # the relaxed twin (made on first need): stance feet as a heavy task, not a constraint
        self.w_contact = cfg.w_contact_relaxed
        self.qp_relaxed: proxqp.dense.QP | None = None
        self.relaxed_initialized = False
        self.H2 = np.zeros((n, n))
        self.g2 = np.zeros(n)

    @staticmethod
    def _new_qp(n: int, n_eq: int, n_in: int, cfg) -> proxqp.dense.QP:
        qp = proxqp.dense.QP(n, n_eq, n_in)
        s = qp.settings
        s.eps_abs = cfg.qp_eps_abs
        s.eps_rel = 0.0
        s.max_iter = cfg.qp_max_iter
        s.verbose = False
        s.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        return qp

    def solve(self) -> proxqp.dense.QP:
        if self.initialized:
            self.qp.update(H=self.H, g=self.g, A=self.A, b=self.b, C=self.C, l=self.l, u=self.u,
                           update_preconditioner=False)
        else:
            self.qp.init(self.H, self.g, self.A, self.b, self.C, self.l, self.u)
            self.initialized = True
        self.qp.solve()
        return self.qp

    def solve_relaxed(self, cfg) -> proxqp.dense.QP:
        """The same QP with ``Jc dv + Jdot_c v = 0`` moved into the cost (weight
        ``wbc.w_contact_relaxed``): only the floating-base rows stay equalities, so it is always
        feasible (f = 0, tau = 0, dv = -M^-1 h satisfies every row). Used when the full QP fails
        (e.g. a planned stance foot that is still moving or in the air)."""
        np.copyto(self.H2, self.H)
        np.copyto(self.g2, self.g)
        if self.nc:
            wJt = self.w_contact * self.Jc.T
            self.H2[:NV, :NV] += wJt @ self.Jc
            self.g2[:NV] += wJt @ self.drift
        if self.qp_relaxed is None:
            self.qp_relaxed = self._new_qp(self.n, 6, self.n_in, cfg)
        warm = self.relaxed_initialized
        if warm:
            self.qp_relaxed.update(H=self.H2, g=self.g2, A=self.A_fb, b=self.b_fb, C=self.C, l=self.l, u=self.u,
                                   update_preconditioner=False)
        else:
            self.qp_relaxed.init(self.H2, self.g2, self.A_fb, self.b_fb, self.C, self.l, self.u)
            self.relaxed_initialized = True
        self.qp_relaxed.solve()
        if warm and self.qp_relaxed.results.info.status not in _SOLVED:
            # the warm start (or the preconditioner of an earlier state) failed it: once more afresh
            # (measured: a random state that a fresh init solves in 7 iterations reported infeasible)
            self.qp_relaxed.init(self.H2, self.g2, self.A_fb, self.b_fb, self.C, self.l, self.u)
            self.qp_relaxed.solve()
        return self.qp_relaxed


# --------------------------------------------------------------------------- the controller
class Wbc:
    """Built once per model; ``step`` at 1 kHz.

    ``n_extra_ineq``: rows reserved for extra inequality tasks (the CBF slot); each
    ``step(..., extra=[InequalityTask, ...])`` fills up to that many rows over the QP
    variables [dv, f] (unused rows are inactive).
    """

    def __init__(self, robot_cfg: RobotConfig, model: pin.Model | None = None, n_extra_ineq: int = 0):
        self.robot_cfg = robot_cfg
        self.cfg = cfg = robot_cfg.wbc
        self.model = model if model is not None else a1.load_pinocchio(robot_cfg.model)
        self.data = self.model.createData()
        self._fk_data = self.model.createData()
        self.foot_ids = tuple(self.model.getFrameId(f) for f in a1.FOOT_FRAMES)
        self.tau_max = np.array(self.model.effortLimit[6:], dtype=float)
        self.cone = FrictionCone.from_config(robot_cfg.contact, "wbc")
        self.mu, self.fz_max = self.cone.mu, self.cone.fz_max
        self.damping_kd = float(robot_cfg.safety.damping_kd)
        self.n_extra_ineq = int(n_extra_ineq)
        srb = a1.srb_params(robot_cfg)
        self.mass = srb.mass
        self.com_offset = np.array(srb.com_offset_body)
        self.com_offset_list = self.com_offset.tolist()
        self.kp_pos, self.kd_pos = np.array(cfg.kp_pos), np.array(cfg.kd_pos)
        self.kp_ori, self.kd_ori = np.array(cfg.kp_ori), np.array(cfg.kd_ori)
        # tasks made once, refilled in place every tick
        # the trunk pose as one 6-row task (A = I on dv[0:6]); position and orientation rows as views
        self.trunk = T.Task(np.eye(6), np.zeros(6), cfg.w_trunk, "trunk_pose", 0, True)
        self.trunk_pos = T.Task(self.trunk.A[0:3, 0:3], self.trunk.b[0:3], cfg.w_trunk, "trunk_position", 0, True)
        self.trunk_ori = T.Task(self.trunk.A[3:6, 3:6], self.trunk.b[3:6], cfg.w_trunk, "trunk_orientation", 3, True)
        self._qps: dict[int, _StanceQp] = {}
        self.last: WbcOutput | None = None

    # ------------------------------------------------------------------ helpers
    def qp_for(self, contact) -> _StanceQp:
        mask = int(contact[0]) | int(contact[1]) << 1 | int(contact[2]) << 2 | int(contact[3]) << 3
        qp = self._qps.get(mask)
        if qp is None:
            qp = self._qps[mask] = _StanceQp(mask, self)
        return qp

    def foot_positions(self, q: np.ndarray) -> np.ndarray:
        """World positions (4, 3) of the foot-sphere centres at configuration ``q``."""
        m, d = self.model, self._fk_data
        pin.forwardKinematics(m, d, q)
        return np.array([pin.updateFramePlacement(m, d, f).translation for f in self.foot_ids])

    def base_reference(self, ref: WbcReference) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(R_ref, p_base_ref, v_base_ref, a_ref) from the COM reference: p_base = p_com - R c,
        v_base = v_com - R (omega x c); and the COM of a base pose is ``p + R c``."""
        r, pt, y = ref.theta.tolist()
        R_ref = pin.rpy.rpyToMatrix(r, pt, y)
        c0, c1, c2 = self.com_offset_list
        w0, w1, w2 = ref.omega.tolist()
        p = ref.com_pos - R_ref @ self.com_offset
        v = ref.com_vel - R_ref @ np.array((w1 * c2 - w2 * c1, w2 * c0 - w0 * c2, w0 * c1 - w1 * c0))
        return R_ref, p, v, ref.com_acc

    def fallback_torques(self, v: np.ndarray) -> np.ndarray:
        dq = np.nan_to_num(np.asarray(v, dtype=float)[6:], nan=0.0, posinf=0.0, neginf=0.0) if len(v) == NV \
            else np.zeros(12)
        return np.clip(-self.damping_kd * dq, -self.tau_max, self.tau_max)

    def _fallback(self, t0: float, v, contact, status: str) -> WbcOutput:
        out = WbcOutput(self.fallback_torques(v), False, status, np.zeros((4, 3)), np.zeros(NV),
                        np.array(contact, dtype=bool), time.perf_counter() - t0)
        self.last = out
        return out

    # ------------------------------------------------------------------ the tick
    def step(self, q: np.ndarray, v: np.ndarray, ref: WbcReference,
             extra: Sequence[T.InequalityTask] = (), extra_cost: Sequence[T.Task] = ()) -> WbcOutput:
        """Joint torques for Pinocchio state (q (19), v (18)) tracking ``ref``."""
        t0 = time.perf_counter()
        contact = ref.contact
        if np.shape(q) != (NQ,) or np.shape(v) != (NV,):
            return self._fallback(t0, np.zeros(NV), contact, "bad_input_shape")
        if not math.isfinite(float(q.sum() + v.sum()) + ref.finite_sum()):
            return self._fallback(t0, v, contact, "nonfinite_input")
        m, d, cfg = self.model, self.data, self.cfg
        pin.computeAllTerms(m, d, q, v)  # kinematics, Jacobians, M (symmetric), nle; data.a = drift
        M, h = d.M, d.nle
        R = d.oMi[1].rotation
        v_local, omega_b = v[0:3], v[3:6]
        qp = self.qp_for(contact)
        # feet: stance rows of Jc and their drift Jdot v; swing feet's J, drift, position
        for k, i in enumerate(qp.stance):
            f = self.foot_ids[i]
            qp.Jc[3 * k:3 * k + 3] = pin.getFrameJacobian(m, d, f, LWA)[:3]
            qp.drift[3 * k:3 * k + 3] = pin.getFrameClassicalAcceleration(m, d, f, LWA).linear
        sw = qp.swing_feet  # stacked rows of the swing feet: A = J (3 ns, 18); drift and position stacked
        for k, i in enumerate(qp.swing):
            f = self.foot_ids[i]
            sw.A[3 * k:3 * k + 3] = pin.getFrameJacobian(m, d, f, LWA)[:3]
            qp.sw_drift[3 * k:3 * k + 3] = pin.getFrameClassicalAcceleration(m, d, f, LWA).linear
            qp.sw_pos[3 * k:3 * k + 3] = pin.updateFramePlacement(m, d, f).translation
        t_model = time.perf_counter()

        # tasks: trunk (trunk frame, A = I), swing feet, GRFs
        R_ref, p_ref, v_ref, a_ref = self.base_reference(ref)
        T.trunk_position_task(R, v_local, omega_b, q[0:3], R @ v_local, p_ref, v_ref, a_ref,
                              self.kp_pos, self.kd_pos, cfg.w_trunk, out=self.trunk_pos)
        T.trunk_orientation_task(R, omega_b, R_ref, ref.omega, ref.omega_dot, self.kp_ori, self.kd_ori,
                                 cfg.w_trunk, out=self.trunk_ori)
        if qp.swing:
            si = qp.swing_rows  # flat indices of the swing feet's (x, y, z) in a (4, 3) array
            T.swing_foot_task(sw.A, qp.sw_drift, qp.sw_pos, sw.A @ v, ref.foot_pos.ravel()[si],
                              ref.foot_vel.ravel()[si], ref.foot_acc.ravel()[si], cfg.kp_swing, cfg.kd_swing,
                              cfg.w_swing, out=sw)
        if qp.nc:
            np.take(ref.grf.ravel(), qp.stance_rows, out=qp.f_ref)
        # cost: static Hessian once per stance set, the swing tasks' each tick
        np.copyto(qp.H, qp.H_static)
        qp.g.fill(0.0)
        qp.bound_cost.accumulate()  # == qp.cost.accumulate(qp.H, qp.g, static=False)
        for t in extra_cost:
            T.Cost((t,)).accumulate(qp.H, qp.g)
        # constraints
        T.floating_base_rows(M, h, qp.Jc, qp.A_fb, qp.b_fb)
        if qp.nc:
            T.contact_rows(qp.Jc, qp.drift, qp.A_c, qp.b_c)
        T.torque_rows(M, h, qp.Jc, self.tau_max, qp.C_tau, qp.l_tau, qp.u_tau)
        if self.n_extra_ineq:
            self._fill_extra(qp, extra)
        elif extra:
            raise ValueError("Wbc.step: extra inequality tasks need Wbc(..., n_extra_ineq=rows)")

        t_build = time.perf_counter()
        status_str = "solved"
        res = qp.solve().results
        if res.info.status not in _SOLVED:
            qp.initialized = False  # the next use of this stance set starts afresh
            first = res.info.status.name
            res = qp.solve_relaxed(cfg).results
            if res.info.status not in _SOLVED:
                qp.relaxed_initialized = False
                return self._fallback(t0, v, contact, f"qp_failed:{first}")
            status_str = f"relaxed:{first}"
        x = res.x
        tau = qp.C_tau @ x
        tau += h[6:]
        if not math.isfinite(float(tau.sum())):
            qp.initialized = False
            return self._fallback(t0, v, contact, "nonfinite_output")
        np.clip(tau, -self.tau_max, self.tau_max, out=tau)
        f_out = np.zeros((4, 3))
        if qp.nc:
            f_out.ravel()[qp.stance_rows] = x[NV:]
        t1 = time.perf_counter()
        out = WbcOutput(tau, True, status_str, f_out, x[:NV].copy(), np.array(contact, dtype=bool),
                        t1 - t0, int(res.info.iter), (t_model - t0, t_build - t_model, t1 - t_build))
        self.last = out
        return out

    def _fill_extra(self, qp: _StanceQp, extra: Sequence[T.InequalityTask]) -> None:
        r0 = qp.r_extra
        qp.C[r0:].fill(0.0)
        qp.l[r0:], qp.u[r0:] = -1.0, 1.0
        r = r0
        for t in extra:
            if t.col0 + t.C.shape[1] > qp.n:
                raise ValueError(f"Wbc.step: extra task {t.name!r} spans columns beyond the QP's {qp.n}")
            if r + t.rows > qp.n_in:
                raise ValueError(f"Wbc.step: extra tasks need more than the {self.n_extra_ineq} reserved rows")
            qp.C[r:r + t.rows, t.cols] = t.C
            qp.l[r:r + t.rows], qp.u[r:r + t.rows] = t.l, t.u
            r += t.rows
