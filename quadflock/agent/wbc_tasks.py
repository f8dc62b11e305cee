"""WBC tasks and constraints over the QP variables x = [dv (18), f (3 nc)] (paper Sec. IV).

A ``Task`` is a least-squares wish ``A x[c] ~ b`` with a weight (STYLE.md "WBC tasks
compose"); tasks add up into a ``Cost``, whose Hessian and gradient are

    H = sum_t w_t A_t^T A_t,     g = -sum_t w_t A_t^T b_t   (over each task's columns)

An ``InequalityTask`` is a hard row block ``l <= C x[c] <= u``: the WBC's extra-inequality
slot (a CBF baseline adds one without touching the tasks below).

The constraints compose as row blocks (``RowBlock``: floating base, contact, friction, torque,
the extra slot), each declaring its row count and filling views of its own rows; a
``RowStack`` stacks a list of them into one preallocated matrix with its bounds, the offsets
computed from the list, and refills the blocks in place each tick.

The tracking tasks are the paper's virtual constraints: an output y (trunk position,
trunk orientation, swing-foot position, each minus its reference) is driven to zero by the
PD-shaped acceleration target  y_ddot = -Kp y - Kd y_dot (+ the reference's feed-forward).

Frames (Pinocchio free flyer, see ``wbc.py``): dv[0:3] is the base's linear acceleration
in the trunk (LOCAL) frame (spatial, i.e. without the omega x v term), dv[3:6] its angular
acceleration in the trunk frame; foot Jacobians are LOCAL_WORLD_ALIGNED (world axes at the
foot); the contact forces f are world-frame forces the ground exerts ON the robot.

Every builder takes ``out=``, a Task of the same shape made once, whose arrays it
overwrites in place (the 1 kHz loop allocates no tasks); without it, it allocates one.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import pinocchio as pin

from ..common.contact import FrictionCone

NV = 18  # generalised velocity: 6 free flyer + 12 joints
F_COL0 = NV  # first force column


# --------------------------------------------------------------------------- algebra
@dataclass(frozen=True)
class Task:
    """``weight * ||A x[col0 : col0 + A.shape[1]] - b||^2`` in the cost.

    ``static``: A is the same every tick (only b changes), so its Hessian term can be
    computed once per QP structure.
    """

    A: np.ndarray  # (m, k): rows over the QP variables, from column col0
    b: np.ndarray  # (m,)
    weight: float
    name: str
    col0: int = 0
    static: bool = False

    @property
    def cols(self) -> slice:
        return slice(self.col0, self.col0 + self.A.shape[1])

    def __add__(self, other: "Task | Cost") -> "Cost":
        return Cost((self,)) + other

    def residual(self, x: np.ndarray) -> np.ndarray:
        return self.A @ x[self.cols] - self.b


@dataclass(frozen=True)
class Cost:
    """A sum of tasks."""

    tasks: tuple[Task, ...] = ()

    def __post_init__(self) -> None:
        # per task: (A, b, w, columns, static, w A^T): the 1 kHz loop reads these, not attributes
        object.__setattr__(self, "_terms", tuple(
            (t.A, t.b, t.weight, t.cols, t.static, t.weight * t.A.T if t.static else None) for t in self.tasks))

    def __add__(self, other: "Task | Cost") -> "Cost":
        more = (other,) if isinstance(other, Task) else tuple(other.tasks)
        return Cost(self.tasks + more)

    def __iter__(self):
        return iter(self.tasks)

    def __len__(self) -> int:
        return len(self.tasks)

    def accumulate(self, H: np.ndarray, g: np.ndarray, hessian: bool = True, static: bool = True) -> None:
        """Add this cost's terms to ``H`` (n, n) and ``g`` (n,) in place. ``hessian=False``:
        gradient only; ``static=False``: skip the Hessian of static tasks (already in H).
        A static task's A must not change after the Cost is made (its w A^T is cached)."""
        for A, b, w, c, is_static, wAt in self._terms:
            if is_static:
                if hessian and static:
                    H[c, c] += wAt @ A
                g[c] -= wAt @ b
            else:
                if hessian:
                    H[c, c] += w * (A.T @ A)
                g[c] -= w * (A.T @ b)

    def bind(self, H: np.ndarray, g: np.ndarray) -> "BoundCost":
        """This cost tied to fixed buffers ``H``, ``g`` (views made once): the 1 kHz form."""
        return BoundCost(self, H, g)

    def hessian_gradient(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        H, g = np.zeros((n, n)), np.zeros(n)
        self.accumulate(H, g)
        return H, g

    def value(self, x: np.ndarray) -> float:
        """The cost at x: sum of w ||A x - b||^2."""
        return float(sum(t.weight * float(np.dot(t.residual(x), t.residual(x))) for t in self.tasks))


class BoundCost:
    """A Cost tied to fixed H, g buffers: ``accumulate`` does what ``Cost.accumulate(H, g,
    static=False)`` does, on views made once (static tasks: gradient only; their Hessian is
    expected in H already, e.g. copied from a precomputed one)."""

    def __init__(self, cost: Cost, H: np.ndarray, g: np.ndarray):
        self.cost = cost
        self._static = tuple((g[t.cols], t.weight * t.A.T, t.b) for t in cost.tasks if t.static)
        self._dynamic = tuple((H[t.cols, t.cols], g[t.cols], t.weight, t.A, t.b) for t in cost.tasks if not t.static)

    def accumulate(self) -> None:
        for gv, wAt, b in self._static:
            gv -= wAt @ b
        for Hv, gv, w, A, b in self._dynamic:
            wAt = w * A.T
            Hv += wAt @ A
            gv -= wAt @ b


@dataclass(frozen=True)
class InequalityTask:
    """Hard constraint ``l <= C x[col0 : col0 + C.shape[1]] <= u`` (use finite bounds:
    a large one where a side is open). The slot for a CBF: ``Wbc.step(..., extra=[...])``."""

    C: np.ndarray
    l: np.ndarray
    u: np.ndarray
    name: str
    col0: int = 0

    @property
    def rows(self) -> int:
        return self.C.shape[0]

    @property
    def cols(self) -> slice:
        return slice(self.col0, self.col0 + self.C.shape[1])


def _task(out: Task | None, m: int, k: int, weight: float, name: str, col0: int, static: bool,
          identity: bool) -> Task:
    if out is not None:
        return out
    A = np.eye(m) if identity else np.zeros((m, k))
    return Task(A, np.zeros(m), float(weight), name, col0, static)


def pd_target(y: np.ndarray, y_dot: np.ndarray, kp, kd, ff=0.0) -> np.ndarray:
    """The virtual constraint's acceleration target y_ddot = -Kp y - Kd y_dot + ff."""
    return ff - kp * y - kd * y_dot


# --------------------------------------------------------------------------- tasks
def trunk_position_task(R: np.ndarray, v_local: np.ndarray, omega_b: np.ndarray, p: np.ndarray,
                        v_world: np.ndarray, p_ref: np.ndarray, v_ref: np.ndarray, a_ref: np.ndarray,
                        kp, kd, weight: float, out: Task | None = None) -> Task:
    """Base position to ``p_ref`` (world): y = p - p_ref, target a_w = a_ref - Kp y - Kd y_dot
    (Kp, Kd per world axis). Posed in the trunk frame, so A = I on dv[0:3]:

        dv_lin = R^T a_w - omega x v_local       (classical -> spatial acceleration)
    """
    t = _task(out, 3, 3, weight, "trunk_position", 0, True, True)
    np.dot(R.T, pd_target(p - p_ref, v_world - v_ref, kp, kd, a_ref), out=t.b)
    w0, w1, w2 = omega_b.tolist()
    u0, u1, u2 = v_local.tolist()
    b = t.b
    b[0] -= w1 * u2 - w2 * u1
    b[1] -= w2 * u0 - w0 * u2
    b[2] -= w0 * u1 - w1 * u0
    return t


def trunk_orientation_task(R: np.ndarray, omega_b: np.ndarray, R_ref: np.ndarray, omega_ref_b: np.ndarray,
                           omegadot_ref_b: np.ndarray, kp, kd, weight: float, out: Task | None = None) -> Task:
    """Trunk orientation to ``R_ref``: y = log(R_ref^T R) (trunk frame), y_dot = omega -
    R^T R_ref omega_ref; target dv[3:6] = -Kp y - Kd y_dot + R^T R_ref omegadot_ref (Kp, Kd per
    trunk axis: roll, pitch, yaw about the trunk's x, y, z). A = I on dv[3:6]."""
    t = _task(out, 3, 3, weight, "trunk_orientation", 3, True, True)
    RtRr = R.T @ R_ref
    np.copyto(t.b, pd_target(pin.log3(RtRr.T), omega_b - RtRr @ omega_ref_b, kp, kd, RtRr @ omegadot_ref_b))
    return t


def swing_foot_task(J: np.ndarray, drift: np.ndarray, p: np.ndarray, v: np.ndarray, p_ref: np.ndarray,
                    v_ref: np.ndarray, a_ref: np.ndarray, kp: float, kd: float, weight: float,
                    name: str = "swing_foot", out: Task | None = None) -> Task:
    """Swing feet (world positions ``p``, velocities ``v``) to their trajectories:
    J dv + drift = a_ref - Kp (p - p_ref) - Kd (v - v_ref), with J (3k, 18) the feet's
    LOCAL_WORLD_ALIGNED linear Jacobians and ``drift`` = Jdot v (their classical
    acceleration at dv = 0); k feet stacked (3 rows each), all in the world frame."""
    t = _task(out, len(drift), NV, weight, name, 0, False, False)
    if t.A is not J:
        t.A[:] = J
    np.subtract(pd_target(p - p_ref, v - v_ref, kp, kd, a_ref), drift, out=t.b)
    return t


def grf_task(f_ref: np.ndarray, weight: float, col0: int = F_COL0, out: Task | None = None) -> Task:
    """Contact forces (stacked 3 per stance foot, world, on the robot) close to ``f_ref``."""
    t = _task(out, len(f_ref), len(f_ref), weight, "grf", col0, True, True)
    t.b[:] = f_ref
    return t


def regularisation_task(n: int, weight: float, col0: int = 0, name: str = "regularisation") -> Task:
    """weight ||x[col0 : col0 + n]||^2: keeps H positive definite."""
    return Task(np.eye(n), np.zeros(n), float(weight), name, col0, True)


# --------------------------------------------------------------------------- constraints
def floating_base_rows(M: np.ndarray, h: np.ndarray, Jc: np.ndarray, A: np.ndarray, b: np.ndarray) -> None:
    """The six unactuated rows of M dv + h = S^T tau + Jc^T f:  [M[:6], -Jc[:, :6]^T] x = -h[:6].
    Writes ``A`` (6, 18 + 3nc) and ``b`` (6,) in place."""
    A[:, :NV] = M[:6]
    if Jc.shape[0]:
        np.negative(Jc[:, :6].T, out=A[:, NV:])
    np.negative(h[:6], out=b)


def contact_rows(Jc: np.ndarray, drift: np.ndarray, A: np.ndarray, b: np.ndarray) -> None:
    """Stance feet fixed: Jc dv + Jdot_c v = 0. Writes ``A`` (3nc, n) (force columns stay 0)
    and ``b`` (3nc,)."""
    A[:, :NV] = Jc
    np.negative(drift, out=b)


def torque_rows(M: np.ndarray, h: np.ndarray, Jc: np.ndarray, tau_max: np.ndarray, C: np.ndarray,
                l: np.ndarray, u: np.ndarray, neg_tau_max: np.ndarray | None = None) -> None:
    """|tau| <= tau_max with tau = M[6:] dv + h[6:] - Jc[:, 6:]^T f (the actuated rows);
    ``neg_tau_max``: -tau_max made once (the 1 kHz caller's)."""
    C[:, :NV] = M[6:]
    if Jc.shape[0]:
        np.negative(Jc[:, 6:].T, out=C[:, NV:])
    np.subtract(-tau_max if neg_tau_max is None else neg_tau_max, h[6:], out=l)
    np.subtract(tau_max, h[6:], out=u)


def friction_task(nc: int, cone: FrictionCone, col0: int = F_COL0) -> InequalityTask:
    """The contact model's friction cone (paper eq. 14's FC, ``FrictionCone.qp_rows``: 5 rows per
    stance foot) over the stance feet's forces."""
    C, l, u = cone.qp_rows(nc)
    return InequalityTask(C, l, u, "friction_pyramid", col0)


def friction_pyramid(nc: int, mu: float, fz_max: float, col0: int = F_COL0) -> InequalityTask:
    """``friction_task`` of the diamond cone |fx| + |fy| <= mu fz, 0 <= fz <= fz_max (the shape of
    MuJoCo's pyramidal cone; docs/notes/contact.md)."""
    return friction_task(nc, FrictionCone("diamond", mu, fz_max), col0)


def com_distance_cbf_rows(R: np.ndarray, v_local: np.ndarray, omega_b: np.ndarray, c_body: np.ndarray,
                          p_com: np.ndarray, v_com: np.ndarray, points: np.ndarray, points_vel: np.ndarray,
                          thresholds: np.ndarray, active: np.ndarray, gamma: float, lookahead_s: float,
                          out: InequalityTask, big: float = 1.0e6) -> InequalityTask:
    """First-order CBF on the COM's xy distance to K points (neighbours' COMs, obstacle centres),
    a hard row each over dv[0:6] (the ``wbc_cbf`` baseline, paper V-C; ``out`` has C (K, 6)):

        h_i = ||p - q_i|| - d_i,   n_i = (p - q_i) / ||p - q_i||   (xy; d_i = d_th + radius or margin)
        n_i . (v + a T - v_i) >= -gamma h_i                  (dh/dt of the COM velocity T ahead)

    with p, v the COM's (world xy), q_i, v_i the point's position and velocity, T
    ``lookahead_s`` and a the COM's world acceleration, linear in the QP's dv (the COM c is
    fixed in the trunk frame; dv[0:3] the base's spatial acceleration in the trunk frame):

        a = R (dv[0:3] + omega x v_local) + R (dv[3:6] x c) + R (omega x (omega x c))

    so the row is  T (r . dv[0:3] + (c x r) . dv[3:6]) >= -gamma h - n.(v - v_i) - T r.drift,
    r = R^T n. (An exponential CBF of relative degree 2: k1 = 1/T, k0 = gamma/T.) Inactive
    slots (``active`` 0) get a zero row in [-1, 1]. Writes ``out`` in place."""
    d = p_com[:2] - points  # (K, 2)
    dist = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
    n = d / np.maximum(dist, 1e-9)[:, None]
    r = n @ R[:2, :]  # (K, 3): R^T n3 for n3 = (n_x, n_y, 0)
    w0, w1, w2 = omega_b.tolist()
    u0, u1, u2 = v_local.tolist()
    c0, c1, c2 = c_body.tolist()
    k0, k1, k2 = w1 * c2 - w2 * c1, w2 * c0 - w0 * c2, w0 * c1 - w1 * c0  # omega x c
    # drift (trunk frame): omega x v_local + omega x (omega x c)
    dr = np.array((w1 * u2 - w2 * u1 + w1 * k2 - w2 * k1, w2 * u0 - w0 * u2 + w2 * k0 - w0 * k2,
                   w0 * u1 - w1 * u0 + w0 * k1 - w1 * k0))
    T = lookahead_s
    C, l = out.C, out.l
    np.multiply(r, T, out=C[:, 0:3])
    C[:, 3] = T * (c1 * r[:, 2] - c2 * r[:, 1])  # T (c x r)
    C[:, 4] = T * (c2 * r[:, 0] - c0 * r[:, 2])
    C[:, 5] = T * (c0 * r[:, 1] - c1 * r[:, 0])
    rel = v_com[:2] - points_vel
    np.subtract(thresholds, dist, out=l)  # -h
    l *= gamma
    l -= n[:, 0] * rel[:, 0] + n[:, 1] * rel[:, 1]
    l -= T * (r @ dr)
    out.u.fill(big)
    if not active.all():
        off = active < 0.5
        C[off] = 0.0
        l[off] = -1.0
        out.u[off] = 1.0
    return out


def in_pyramid(f: np.ndarray, mu: float, fz_max: float, tol: float = 1e-6) -> bool:
    """Whether every row of ``f`` (k, 3) lies in the diamond cone of ``friction_pyramid`` within
    ``tol`` (``FrictionCone.contains``)."""
    return FrictionCone("diamond", mu, fz_max).contains(f, tol)


def stack_inequalities(tasks: Iterable[InequalityTask], n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dense (C, l, u) over all n variables of a list of inequality tasks."""
    tasks = list(tasks)
    m = sum(t.rows for t in tasks)
    C, l, u = np.zeros((m, n)), np.zeros(m), np.zeros(m)
    r = 0
    for t in tasks:
        C[r:r + t.rows, t.cols] = t.C
        l[r:r + t.rows], u[r:r + t.rows] = t.l, t.u
        r += t.rows
    return C, l, u


# --------------------------------------------------------------------------- constraint blocks
@dataclass(slots=True)
class RowInputs:
    """What the constraint blocks read at a tick: the joint-space inertia ``M`` (18, 18) and
    nonlinear effects ``h`` (18,) of M dv + h = S^T tau + Jc^T f, the stance feet's stacked
    Jacobian ``Jc`` (3nc, 18) and drift ``drift`` = Jdot_c v (3nc,), the tick's ``extra``
    inequality tasks."""

    M: np.ndarray
    h: np.ndarray
    Jc: np.ndarray
    drift: np.ndarray
    extra: Sequence[InequalityTask] = ()


class RowBlock(Protocol):
    """A block of QP constraint rows (after legged_control's task algebra). ``bind`` gets, once,
    the views of its rows in the stacked arrays (equality: A, b; inequality: C, l, u) and writes
    whatever is constant there; ``fill`` rewrites them each tick (not called when ``constant``)."""

    name: str
    rows: int
    constant: bool

    def bind(self, *views: np.ndarray) -> None: ...

    def fill(self, inputs: RowInputs) -> None: ...


class FloatingBaseBlock:
    """Equality, 6 rows: the unactuated rows of M dv + h = S^T tau + Jc^T f (``floating_base_rows``)."""

    __slots__ = ("rows", "A", "b")
    name = "floating_base"
    constant = False

    def __init__(self) -> None:
        self.rows = 6

    def bind(self, A: np.ndarray, b: np.ndarray) -> None:
        self.A, self.b = A, b

    def fill(self, inputs: RowInputs) -> None:
        floating_base_rows(inputs.M, inputs.h, inputs.Jc, self.A, self.b)


class ContactBlock:
    """Equality, 3 rows per stance foot: Jc dv + Jdot_c v = 0 (``contact_rows``)."""

    __slots__ = ("rows", "A", "b")
    name = "contact"
    constant = False

    def __init__(self, nc: int) -> None:
        self.rows = 3 * nc

    def bind(self, A: np.ndarray, b: np.ndarray) -> None:
        self.A, self.b = A, b

    def fill(self, inputs: RowInputs) -> None:
        contact_rows(inputs.Jc, inputs.drift, self.A, self.b)


class FrictionBlock:
    """Inequality, 5 rows per stance foot, constant: the contact model's friction cone
    (``friction_task``, common/contact.py) over the force columns."""

    __slots__ = ("rows", "nc", "cone")
    name = "friction"
    constant = True

    def __init__(self, nc: int, cone: FrictionCone) -> None:
        self.rows, self.nc, self.cone = 5 * nc, nc, cone

    def bind(self, C: np.ndarray, l: np.ndarray, u: np.ndarray) -> None:
        fric = friction_task(self.nc, self.cone)
        C[:, fric.cols] = fric.C
        l[:], u[:] = fric.l, fric.u

    def fill(self, inputs: RowInputs) -> None:
        """Nothing to refill: the rows are constant (written in ``bind``)."""


class TorqueBlock:
    """Inequality, 12 rows: |tau| <= tau_max, tau = M[6:] dv + h[6:] - Jc[:, 6:]^T f (``torque_rows``).
    ``C`` is also the map x -> tau - h[6:] that gives the torques from the solution."""

    __slots__ = ("rows", "tau_max", "neg_tau_max", "C", "l", "u")
    name = "torque"
    constant = False

    def __init__(self, tau_max: np.ndarray) -> None:
        self.rows, self.tau_max = len(tau_max), tau_max
        self.neg_tau_max = -np.asarray(tau_max)

    def bind(self, C: np.ndarray, l: np.ndarray, u: np.ndarray) -> None:
        self.C, self.l, self.u = C, l, u

    def fill(self, inputs: RowInputs) -> None:
        torque_rows(inputs.M, inputs.h, inputs.Jc, self.tau_max, self.C, self.l, self.u, self.neg_tau_max)


class ExtraInequalityBlock:
    """Inequality, ``rows`` reserved for the tick's extra tasks (the CBF slot,
    ``Wbc.step(..., extra=[...])``): each task's rows in turn over its columns; unused rows are
    0 in [-1, 1] (inactive)."""

    __slots__ = ("rows", "C", "l", "u")
    name = "extra"
    constant = False

    def __init__(self, rows: int) -> None:
        self.rows = rows

    def bind(self, C: np.ndarray, l: np.ndarray, u: np.ndarray) -> None:
        self.C, self.l, self.u = C, l, u
        l[:], u[:] = -1.0, 1.0

    def fill(self, inputs: RowInputs) -> None:
        C, l, u = self.C, self.l, self.u
        C.fill(0.0)
        l[:], u[:] = -1.0, 1.0
        n = C.shape[1]
        r = 0
        for t in inputs.extra:
            if t.col0 + t.C.shape[1] > n:
                raise ValueError(f"Wbc.step: extra task {t.name!r} spans columns beyond the QP's {n}")
            if r + t.rows > self.rows:
                raise ValueError(f"Wbc.step: extra tasks need more than the {self.rows} reserved rows")
            C[r:r + t.rows, t.cols] = t.C
            l[r:r + t.rows], u[r:r + t.rows] = t.l, t.u
            r += t.rows


class RowStack:
    """Constraint blocks stacked in list order over ``n`` QP variables into one preallocated
    matrix ``mat`` and its bound vectors ``bounds`` (``sides`` 1: A x = b; 2: l <= C x <= u).
    A block's rows start after the rows of the blocks before it (``offsets``); blocks of no rows
    are left out. ``fill`` refills the non-constant blocks' views in place (no allocation)."""

    def __init__(self, blocks: Iterable[RowBlock], n: int, sides: int):
        if sides not in (1, 2):
            raise ValueError(f"RowStack: sides must be 1 (equalities) or 2 (inequalities), got {sides}")
        self.blocks = tuple(b for b in blocks if b.rows)
        self.rows = sum(b.rows for b in self.blocks)
        self.mat = np.zeros((self.rows, n))
        self.bounds = tuple(np.zeros(self.rows) for _ in range(sides))
        self.offsets: dict[str, slice] = {}
        r = 0
        for blk in self.blocks:
            if blk.name in self.offsets:
                raise ValueError(f"RowStack: two blocks named {blk.name!r}")
            rows = self.offsets[blk.name] = slice(r, r + blk.rows)
            blk.bind(self.mat[rows], *(side[rows] for side in self.bounds))
            r += blk.rows
        self.fills = tuple(b.fill for b in self.blocks if not b.constant)  # bound once, called each tick

    def fill(self, inputs: RowInputs) -> None:
        for fill in self.fills:
            fill(inputs)
