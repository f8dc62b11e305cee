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

and tau = M[6:] dv + h[6:] - Jc[:, 6:]^T f (tau is eliminated from the QP). The cost is a
``Cost`` (a sum of ``Task``s); the constraints are row blocks (``wbc_tasks.RowBlock``) stacked
by ``RowStack`` in list order, each filling views of its own rows: equalities [floating base,
contact], inequalities [friction, torque, extra]; the offsets follow from the list (the row
order is the QP's, and ProxSuite's result depends on it). Swing feet have no force
variables: one QP per stance set (a 4-bit mask), built on first use and then updated in place
and warm-started from its own last solution, never re-initialised (DESIGN.md "The WBC's
floor"). Notes on the layout and its measurements: docs/notes/wbc.md.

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
from .wbc_tasks import (ContactBlock, Cost, ExtraInequalityBlock, FloatingBaseBlock, FrictionBlock, InequalityTask,
                        RowBlock, RowInputs, RowStack, Task, TorqueBlock, regularisation_task)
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
    # a float64 array's values as Python floats: the same IEEE arithmetic, without numpy scalars
    w, x, y, z = quat_wxyz.tolist() if type(quat_wxyz) is np.ndarray and quat_wxyz.dtype == np.float64 else quat_wxyz
    n = math.sqrt(w * w + x * x + y * y + z * z)
    n = 1.0 / n if n > 0.0 else math.nan  # a zero quaternion is a non-finite input
    q[0:3] = pos
    q[3:7] = qn = (x * n, y * n, z * n, w * n)
    q[7:] = q_joints
    # the normalised quaternion as stored in q (Python floats store exactly; other scalars read back)
    R = quat_to_rot((qn[3], qn[0], qn[1], qn[2]) if type(w) is float else (q[6], q[3], q[4], q[5]))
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
# Wbc._refill_tasks reads the trunk fields and the feet's in one go each: their order in the buffer
assert tuple(n for n, _ in _REF_FIELDS[:7]) == ("com_pos", "theta", "com_vel", "com_acc", "omega", "omega_dot", "grf")
assert tuple(n for n, _ in _REF_FIELDS[7:]) == ("foot_pos", "foot_vel", "foot_acc") and _REF_FIELDS[-1][1] == (4, 3)
_FEET = slice(_REF_SLICES["foot_pos"][0].start, _REF_SIZE)


def bound_swing_accel(b: np.ndarray, drift: np.ndarray, a_max: float) -> None:
    """``wbc.swing_accel_max_mps2``: in place, each swing foot's task target ``b`` (3 rows a foot, J dv = b)
    such that its commanded acceleration a = b + drift (the reference's plus the PD's) is at most
    ``a_max`` in norm, its direction kept."""
    bb, dd = b.reshape(-1, 3), drift.reshape(-1, 3)
    a = bb + dd
    n = np.sqrt((a * a).sum(axis=1))
    big = n > a_max
    if big.any():  # only the feet over the bound are rewritten (the others keep their bits)
        bb[big] = a[big] * (a_max / n[big])[:, None] - dd[big]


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
    ref = out if out is not None else WbcReference()
    if x_pred.dtype == np.float64 and xk.shape == (12,) and u_pred.shape[1:] == (12,) and type(a) is float \
            and type(ts) is float:
        # the 1 kHz form: per element the same IEEE operations as the array form below, on floats
        b = 1.0 - a
        lk, lk1 = xk.tolist(), xk1.tolist()
        x = [b * e + a * f for e, f in zip(lk, lk1)]
        _, _, _, v0, v1, v2, _, _, _, w0, w1, w2 = lk
        _, _, _, V0, V1, V2, _, _, _, W0, W1, W2 = lk1
        # buf: com_pos, theta, com_vel, com_acc, omega, omega_dot, grf (the layout asserted at the top)
        buf = ref.buf
        buf[0:18] = (x[0], x[1], x[2], x[6], x[7], x[8], x[3], x[4], x[5],
                     (V0 - v0) / ts, (V1 - v1) / ts, (V2 - v2) / ts, x[9], x[10], x[11],
                     (W0 - w0) / ts, (W1 - w1) / ts, (W2 - w2) / ts)
        buf[18:30] = u_pred[k]
        return ref
    x = (1.0 - a) * xk + a * xk1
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
    """The live QP of one stance set: its cost tasks and constraint blocks, their buffers, the
    ProxSuite object and its relaxed twin. Built on the stance set's first use; the 1 kHz loop
    then refills views only."""

    def __init__(self, mask: int, wbc: "Wbc"):
        self.mask = mask
        self.stance = tuple(i for i in range(4) if mask >> i & 1)
        self.swing = tuple(i for i in range(4) if not mask >> i & 1)
        self.stance_rows = np.array([3 * i + a for i in self.stance for a in range(3)], dtype=int)
        self.swing_rows = np.array([3 * i + a for i in self.swing for a in range(3)], dtype=int)
        self.swing_rows_list = self.swing_rows.tolist()
        nc = len(self.stance)
        self.nc, self.nf = nc, 3 * nc
        self.n = NV + 3 * nc
        self.Jc = np.zeros((3 * nc, NV))
        self.drift = np.zeros(3 * nc)
        self.f_ref = np.zeros(3 * nc)
        self._build_cost(wbc)
        self._build_constraints(wbc)
        # per foot: (frame, its 3 rows of Jc, of drift) and for a swing foot (frame, rows of A, drift, position)
        fid, sw = wbc.foot_ids, self.swing_feet
        self.stance_views = tuple((fid[i], self.Jc[3 * k:3 * k + 3], self.drift[3 * k:3 * k + 3])
                                  for k, i in enumerate(self.stance))
        self.swing_views = tuple((fid[i], sw.A[3 * k:3 * k + 3], self.sw_drift[3 * k:3 * k + 3],
                                  self.sw_pos[3 * k:3 * k + 3]) for k, i in enumerate(self.swing))
        self.qp = self._new_qp(self.n, self.n_eq, self.n_in, wbc.cfg)
        self.initialized = False
        # the relaxed twin (made on first need): stance feet as a heavy task, not a constraint
        self.w_contact = wbc.cfg.w_contact_relaxed
        self.qp_relaxed: proxqp.dense.QP | None = None
        self.relaxed_initialized = False
        self.H2 = np.zeros((self.n, self.n))
        self.g2 = np.zeros(self.n)

    def _build_cost(self, wbc: "Wbc") -> None:
        """The cost tasks: the trunk pose (shared with the Wbc), the GRFs (stance feet), the swing
        feet stacked as one task (one Hessian product per tick; per-leg views for inspection), and
        the Hessian of the static tasks plus the regularisation, once."""
        cfg, nc, n = wbc.cfg, self.nc, self.n
        self.grf = Task(np.eye(3 * nc), self.f_ref, cfg.w_grf, "grf", NV, True)  # b is f_ref itself
        ns = len(self.swing)
        self.swing_feet = Task(np.zeros((3 * ns, NV)), np.zeros(3 * ns), cfg.w_swing, "swing_feet", 0, False)
        self.swing_tasks = {i: Task(self.swing_feet.A[3 * k:3 * k + 3], self.swing_feet.b[3 * k:3 * k + 3],
                                    cfg.w_swing, f"swing_{a1.LEGS[i]}", 0, False)
                            for k, i in enumerate(self.swing)}
        self.sw_drift = np.zeros(3 * ns)
        self.sw_pos = np.zeros(3 * ns)
        self.cost = Cost((wbc.trunk,))
        if nc:
            self.cost = self.cost + self.grf
        if ns:
            self.cost = self.cost + self.swing_feet
        self.H = np.zeros((n, n))
        self.g = np.zeros(n)
        self.H_static = np.zeros((n, n))
        self.bound_cost = self.cost.bind(self.H, self.g)
        static = Cost(tuple(t for t in self.cost if t.static)) + regularisation_task(NV, cfg.w_reg)
        static.accumulate(self.H_static, np.zeros(n))

    def _build_constraints(self, wbc: "Wbc") -> None:
        """The constraint blocks, stacked in this order (the QP's row order):
        equalities [floating base (6), contact (3 nc)], inequalities [friction (5 nc),
        torque (12), the extra slot (``n_extra_ineq``, when reserved)]."""
        self.fb = FloatingBaseBlock()
        self.torque = TorqueBlock(wbc.tau_max)
        ineq: list[RowBlock] = [FrictionBlock(self.nc, wbc.cone), self.torque]
        if wbc.n_extra_ineq:
            ineq.append(ExtraInequalityBlock(wbc.n_extra_ineq))
        self.eq = RowStack((self.fb, ContactBlock(self.nc)), self.n, sides=1)
        self.ineq = RowStack(ineq, self.n, sides=2)
        self.A, (self.b,) = self.eq.mat, self.eq.bounds
        self.C, (self.l, self.u) = self.ineq.mat, self.ineq.bounds
        self.n_eq, self.n_in = self.eq.rows, self.ineq.rows
        self.inputs = RowInputs(np.zeros((NV, NV)), np.zeros(NV), self.Jc, self.drift)

    @staticmethod
    def _new_qp(n: int, n_eq: int, n_in: int, cfg) -> proxqp.dense.QP:
        qp = proxqp.dense.QP(n, n_eq, n_in)
        s = qp.settings
        s.eps_abs = cfg.qp_eps_abs
        s.eps_rel = 0.0
        s.max_iter = cfg.qp_max_iter
        s.max_iter_in = cfg.qp_max_iter_in  # with max_iter: at most max_iter * (max_iter_in + 1) iterations a solve
        s.verbose = False
        s.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        return qp

    def refill_cost(self, extra_cost: Sequence[Task]) -> None:
        """H, g of this tick: the static Hessian (made once), the tasks' terms, the extra tasks."""
        np.copyto(self.H, self.H_static)
        self.g.fill(0.0)
        self.bound_cost.accumulate()  # == self.cost.accumulate(self.H, self.g, static=False)
        for t in extra_cost:
            Cost((t,)).accumulate(self.H, self.g)

    def solve(self) -> proxqp.dense.QP:
        if self.initialized:
            self.qp.update(H=self.H, g=self.g, A=self.A, b=self.b, C=self.C, l=self.l, u=self.u,
                           update_preconditioner=False)
        else:
            self.qp.init(self.H, self.g, self.A, self.b, self.C, self.l, self.u)
            self.initialized = True
        self.qp.solve()
        return self.qp

    def solve_relaxed(self, cfg, t0: float | None = None) -> proxqp.dense.QP:
        """The same QP with ``Jc dv + Jdot_c v = 0`` moved into the cost (weight
        ``wbc.w_contact_relaxed``): only the floating-base rows stay equalities, so it is always
        feasible (f = 0, tau = 0, dv = -M^-1 h satisfies every row). A warm start that fails is
        retried once from a fresh init (docs/notes/wbc.md, "The relaxed QP's retry"), unless the tick that
        began at ``t0`` (perf_counter) is past ``wbc.qp_time_budget_ms`` already."""
        np.copyto(self.H2, self.H)
        np.copyto(self.g2, self.g)
        if self.nc:
            wJt = self.w_contact * self.Jc.T
            self.H2[:NV, :NV] += wJt @ self.Jc
            self.g2[:NV] += wJt @ self.drift
        if self.qp_relaxed is None:
            self.qp_relaxed = self._new_qp(self.n, self.fb.rows, self.n_in, cfg)
        warm = self.relaxed_initialized
        if warm:
            self.qp_relaxed.update(H=self.H2, g=self.g2, A=self.fb.A, b=self.fb.b, C=self.C, l=self.l, u=self.u,
                                   update_preconditioner=False)
        else:
            self.qp_relaxed.init(self.H2, self.g2, self.fb.A, self.fb.b, self.C, self.l, self.u)
            self.relaxed_initialized = True
        self.qp_relaxed.solve()
        if warm and self.qp_relaxed.results.info.status not in _SOLVED and \
                (t0 is None or cfg.qp_time_budget_ms is None or (time.perf_counter() - t0) * 1e3 <= cfg.qp_time_budget_ms):
            self.qp_relaxed.init(self.H2, self.g2, self.fb.A, self.fb.b, self.C, self.l, self.u)
            self.qp_relaxed.solve()
        return self.qp_relaxed

    def solve_with_fallback(self, cfg, t0: float | None = None):
        """The full QP, or when it fails its relaxed twin: (results, ``"solved"`` |
        ``"relaxed:<why the full QP failed>"``), or (None, ``"qp_failed:<why>"``). A failed QP
        starts afresh at its next use; one whose result is not finite is rebuilt (ProxSuite warm
        starts even a fresh init from the previous result, and a NaN one would fail every tick after).

        The tick's work is bounded: each solve by ``wbc.qp_max_iter`` outer and ``wbc.qp_max_iter_in``
        inner iterations, and, where ``wbc.qp_time_budget_ms`` is set (realtime deployments; a
        wall-clock decision would make a lockstep run depend on the machine's load), a full QP that
        failed later than that after ``t0`` (perf_counter) gets no relaxed retry: (None, ``"qp_timeout:<why>"``)."""
        res = self.solve().results
        if res.info.status in _SOLVED:
            return res, "solved"
        self.initialized = False
        first = res.info.status.name
        if not np.isfinite(res.x).all():
            self.qp = self._new_qp(self.n, self.n_eq, self.n_in, cfg)
        if t0 is not None and cfg.qp_time_budget_ms is not None and (time.perf_counter() - t0) * 1e3 > cfg.qp_time_budget_ms:
            return None, f"qp_timeout:{first}"
        res = self.solve_relaxed(cfg, t0).results
        if res.info.status not in _SOLVED:
            self.relaxed_initialized = False
            if not np.isfinite(res.x).all():
                self.qp_relaxed = None  # rebuilt at its next use
            return None, f"qp_failed:{first}"
        return res, f"relaxed:{first}"


# --------------------------------------------------------------------------- the controller
class Wbc:
    """Built once per model; ``step`` at 1 kHz.

    ``n_extra_ineq``: rows reserved for extra inequality tasks (the CBF slot, one more
    inequality block after the others); each ``step(..., extra=[InequalityTask, ...])`` fills
    up to that many rows over the QP variables [dv, f] (unused rows are inactive).
    """

    def __init__(self, robot_cfg: RobotConfig, model: pin.Model | None = None, n_extra_ineq: int = 0):
        self.robot_cfg = robot_cfg
        self.cfg = cfg = robot_cfg.wbc
        self.model = model if model is not None else a1.load_pinocchio(robot_cfg.model)
        self.data = self.model.createData()
        self._fk_data = self.model.createData()
        self.foot_ids = tuple(self.model.getFrameId(f) for f in a1.FOOT_FRAMES)
        self.tau_max = np.array(self.model.effortLimit[6:], dtype=float)
        self._neg_tau_max = -self.tau_max
        self.cone = FrictionCone.from_config(robot_cfg.contact, "wbc")
        self.mu, self.fz_max = self.cone.mu, self.cone.fz_max
        self.damping_kd = float(robot_cfg.safety.damping_kd)
        self.n_extra_ineq = int(n_extra_ineq)
        srb = a1.srb_params(robot_cfg)
        self.mass = srb.mass
        self.com_offset = np.array(srb.com_offset_body)
        self.com_offset_list = self.com_offset.tolist()
        # the trunk's gains, fixed at construction (read-only: _refill_tasks uses them as Python floats
        # per axis, _kp_pos ..., made here once)
        self.kp_pos, self.kd_pos = np.array(cfg.kp_pos), np.array(cfg.kd_pos)
        self.kp_ori, self.kd_ori = np.array(cfg.kp_ori), np.array(cfg.kd_ori)
        for k in (self.kp_pos, self.kd_pos, self.kp_ori, self.kd_ori):
            k.setflags(write=False)
        self._kp_pos, self._kd_pos, self._kp_ori, self._kd_ori = (
            np.broadcast_to(np.asarray(k, dtype=float), (3,)).tolist()
            for k in (self.kp_pos, self.kd_pos, self.kp_ori, self.kd_ori))
        # tasks made once, refilled in place every tick
        # the trunk pose as one 6-row task (A = I on dv[0:6]); position and orientation rows as views
        self.trunk = Task(np.eye(6), np.zeros(6), cfg.w_trunk, "trunk_pose", 0, True)
        self.trunk_pos = Task(self.trunk.A[0:3, 0:3], self.trunk.b[0:3], cfg.w_trunk, "trunk_position", 0, True)
        self.trunk_ori = Task(self.trunk.A[3:6, 3:6], self.trunk.b[3:6], cfg.w_trunk, "trunk_orientation", 3, True)
        self._qps: dict[int, _StanceQp] = {}
        self.last: WbcOutput | None = None

    # ------------------------------------------------------------------ helpers
    def qp_for(self, contact) -> _StanceQp:
        if type(contact) is np.ndarray and contact.dtype == np.bool_ and contact.shape == (4,):
            c = contact.tobytes()  # a bool is one byte, 0 or 1
            mask = c[0] | c[1] << 1 | c[2] << 2 | c[3] << 3
        else:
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
             extra: Sequence[InequalityTask] = (), extra_cost: Sequence[Task] = ()) -> WbcOutput:
        """Joint torques for Pinocchio state (q (19), v (18)) tracking ``ref``: the model update,
        the tasks' and the constraint blocks' refill, the QP solved (its relaxed twin when it
        fails), the torques tau = M[6:] dv + h[6:] - Jc[:, 6:]^T f."""
        t0 = time.perf_counter()
        contact = ref.contact
        if (q.shape if type(q) is np.ndarray else np.shape(q)) != (NQ,) or \
                (v.shape if type(v) is np.ndarray else np.shape(v)) != (NV,):
            return self._fallback(t0, np.zeros(NV), contact, "bad_input_shape")
        if not math.isfinite(float(q.sum() + v.sum()) + ref.finite_sum()):
            return self._fallback(t0, v, contact, "nonfinite_input")
        qp = self.qp_for(contact)
        R = self._update_model(qp, q, v)
        t_model = time.perf_counter()
        self._refill_tasks(qp, q, v, R, ref)
        qp.refill_cost(extra_cost)
        self._refill_constraints(qp, extra)
        t_build = time.perf_counter()
        res, status = qp.solve_with_fallback(self.cfg, t0)
        if res is None:
            return self._fallback(t0, v, contact, status)
        return self._output(qp, res, status, v, contact, (t0, t_model, t_build))

    def _update_model(self, qp: _StanceQp, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Kinematics, Jacobians, M (symmetric) and h = nle at (q, v); the stance feet's Jc rows
        and drift Jdot v, the swing feet's J, drift and position into ``qp``'s buffers. Returns
        the trunk's rotation R (world from trunk)."""
        m, d = self.model, self.data
        pin.computeAllTerms(m, d, q, v)  # data.a = drift
        R = d.oMi[1].rotation
        J, acc, place = pin.getFrameJacobian, pin.getFrameClassicalAcceleration, pin.updateFramePlacement
        for f, Jk, ak in qp.stance_views:  # the stance feet's rows of Jc and drift
            Jk[...] = J(m, d, f, LWA)[:3]
            ak[...] = acc(m, d, f, LWA).linear
        for f, Jk, ak, pk in qp.swing_views:  # the swing feet's: stacked rows A = J (3 ns, 18), drift, position
            Jk[...] = J(m, d, f, LWA)[:3]
            ak[...] = acc(m, d, f, LWA).linear
            pk[...] = place(m, d, f).translation
        return R

    def _refill_tasks(self, qp: _StanceQp, q: np.ndarray, v: np.ndarray, R: np.ndarray, ref: WbcReference) -> None:
        """The tracking tasks' targets in place: trunk position and orientation (trunk frame,
        A = I), the swing feet (A = J), the stance feet's reference GRFs.

        ``trunk_position_task``, ``trunk_orientation_task`` and ``swing_foot_task`` on
        ``base_reference``'s targets, fused: the elementwise arithmetic on Python floats, per element
        the same IEEE operations in the same order as those builders' array expressions
        (``pd_target``: (ff - kp y) - kd y_dot), every matrix product and Pinocchio call theirs
        (tests/test_agent_fastpath.py holds the two equal bit for bit)."""
        (p0, p1, p2, th0, th1, th2, cv0, cv1, cv2, a0, a1, a2, w0, w1, w2) = ref.buf[0:15].tolist()
        # base_reference: p_base = p_com - R_ref c, v_base = v_com - R_ref (omega x c)
        R_ref = pin.rpy.rpyToMatrix(th0, th1, th2)
        c0, c1, c2 = self.com_offset_list
        r0, r1, r2 = (R_ref @ self.com_offset).tolist()
        s0, s1, s2 = (R_ref @ np.array((w1 * c2 - w2 * c1, w2 * c0 - w0 * c2, w0 * c1 - w1 * c0))).tolist()
        # trunk_position_task: R^T (a_ref - Kp y - Kd y_dot) - omega x v_local
        u0, u1, u2, o0, o1, o2 = v[0:6].tolist()
        x0, x1, x2 = q[0:3].tolist()
        vw0, vw1, vw2 = (R @ v[0:3]).tolist()
        (k0, k1, k2), (d0, d1, d2) = self._kp_pos, self._kd_pos
        a_w = np.array((a0 - k0 * (x0 - (p0 - r0)) - d0 * (vw0 - (cv0 - s0)),
                        a1 - k1 * (x1 - (p1 - r1)) - d1 * (vw1 - (cv1 - s1)),
                        a2 - k2 * (x2 - (p2 - r2)) - d2 * (vw2 - (cv2 - s2))))
        b = self.trunk.b
        np.dot(R.T, a_w, out=b[0:3])
        b0, b1, b2 = b[0:3].tolist()
        # trunk_orientation_task: -Kp log(R_ref^T R) - Kd (omega - R^T R_ref omega_ref) + R^T R_ref omegadot_ref
        RtRr = R.T @ R_ref
        e0, e1, e2 = pin.log3(RtRr.T).tolist()
        m0, m1, m2 = (RtRr @ ref.omega).tolist()
        f0, f1, f2 = (RtRr @ ref.omega_dot).tolist()
        (k0, k1, k2), (d0, d1, d2) = self._kp_ori, self._kd_ori
        b[:] = (b0 - (o1 * u2 - o2 * u1), b1 - (o2 * u0 - o0 * u2), b2 - (o0 * u1 - o1 * u0),
                f0 - k0 * e0 - d0 * (o0 - m0), f1 - k1 * e1 - d1 * (o1 - m1), f2 - k2 * e2 - d2 * (o2 - m2))
        if qp.swing:  # swing_foot_task: a_ref - Kp (p - p_ref) - Kd (J v - v_ref) - drift
            cfg = self.cfg
            sw = qp.swing_feet
            kp, kd = cfg.kp_swing, cfg.kd_swing
            feet = ref.buf[_FEET].tolist()  # foot_pos, foot_vel, foot_acc (4, 3) each, flat
            sw.b[:] = [feet[i + 24] - kp * (p - feet[i]) - kd * (jv - feet[i + 12]) - dr
                       for i, p, jv, dr in zip(qp.swing_rows_list, qp.sw_pos.tolist(), (sw.A @ v).tolist(),
                                               qp.sw_drift.tolist())]
            if cfg.swing_accel_max_mps2 is not None:
                bound_swing_accel(sw.b, qp.sw_drift, cfg.swing_accel_max_mps2)
        if qp.nc:
            np.take(ref.grf.ravel(), qp.stance_rows, out=qp.f_ref)

    def _refill_constraints(self, qp: _StanceQp, extra: Sequence[InequalityTask]) -> None:
        """Every non-constant constraint block's rows, from this tick's M, h, Jc, drift, extra."""
        if extra and not self.n_extra_ineq:
            raise ValueError("Wbc.step: extra inequality tasks need Wbc(..., n_extra_ineq=rows)")
        d, inputs = self.data, qp.inputs
        inputs.M, inputs.h, inputs.extra = d.M, d.nle, extra
        qp.eq.fill(inputs)
        qp.ineq.fill(inputs)

    def _output(self, qp: _StanceQp, res, status: str, v: np.ndarray, contact,
                times: tuple[float, float, float]) -> WbcOutput:
        """tau = M[6:] dv + h[6:] - Jc[:, 6:]^T f from the solution x = [dv, f] (clipped to the
        limits; a non-finite one gives the fallback), the GRFs in the (4, 3) leg layout."""
        t0, t_model, t_build = times
        x = res.x
        tau = qp.torque.C @ x
        tau += qp.inputs.h[6:]
        if not math.isfinite(float(tau.sum())):
            qp.initialized = False
            return self._fallback(t0, v, contact, "nonfinite_output")
        tau.clip(self._neg_tau_max, self.tau_max, out=tau)  # np.clip's own method, bounds made once
        f_out = np.zeros((4, 3))
        if qp.nc:
            f_out.ravel()[qp.stance_rows] = x[NV:]
        t1 = time.perf_counter()
        out = WbcOutput(tau, True, status, f_out, x[:NV].copy(), np.array(contact, dtype=bool),
                        t1 - t0, int(res.info.iter), (t_model - t0, t_build - t_model, t1 - t_build))
        self.last = out
        return out
