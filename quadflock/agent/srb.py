"""Single-rigid-body (SRB) template model (paper Sec. III, "Template Model", eq. 13).

State ``x = (p, p_dot, Theta, omega)`` (12): COM position and velocity (world), ZYX Euler
angles ``Theta = (roll, pitch, yaw)`` with ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (body to
world), body-frame angular velocity. Input ``u`` (12): the ground reaction forces of the
four feet in the world frame, the force the ground exerts ON the robot, stacked in the
wire order ``LEGS = (FL, FR, RL, RR)``: ``u = (f_FL, f_FR, f_RL, f_RR)``, each (x, y, z).

``feet`` are the four contact points in the world frame (4, 3) (or flattened, 12, leg
major); ``E(t)`` of eq. 13 is built from them relative to the COM ``p``.

Every function is written once and works on numpy arrays and on CasADi symbols (SX/MX)
alike (STYLE.md "One paper equation, one obvious place"): the NMPC differentiates the very
functions the tests and the SRB benchmark plant evaluate numerically.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..common.a1 import SrbParams

G0 = 9.81  # m/s^2, gravity along -z (paper eq. 13: g_0)
NX = 12
NU = 12
N_LEGS = 4

# state slices
P, PDOT, THETA, OMEGA = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)


def _sym(*args) -> bool:
    return any(isinstance(a, (ca.SX, ca.MX, ca.DM)) for a in args)


def _mat3(rows, sym: bool):
    if sym:
        return ca.vertcat(*[ca.horzcat(*r) for r in rows])
    return np.array(rows, dtype=float)


def _vec(items, sym: bool):
    if sym:
        return ca.vertcat(*items)
    return np.array(items, dtype=float)


def _trig(a, sym: bool):
    return (ca.cos(a), ca.sin(a)) if sym else (np.cos(a), np.sin(a))


def _cross(a, b, sym: bool):
    if sym:
        return ca.cross(a, b)
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _mv(M, v, sym: bool):
    return ca.mtimes(M, v) if sym else M @ v


def rot_zyx(theta):
    """R = Rz(yaw) Ry(pitch) Rx(roll), body to world, from theta = (roll, pitch, yaw)."""
    sym = _sym(theta)
    cr, sr = _trig(theta[0], sym)
    cp, sp = _trig(theta[1], sym)
    cy, sy = _trig(theta[2], sym)
    return _mat3([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ], sym)


def euler_rate_matrix(theta):
    """A(Theta) of eq. 13: Theta_dot = A(Theta) omega, ZYX angles, omega in the body frame.

    Singular at pitch = +-pi/2 (a quadruped never gets there while the model holds).
    """
    sym = _sym(theta)
    cr, sr = _trig(theta[0], sym)
    cp, sp = _trig(theta[1], sym)
    return _mat3([
        [1.0, sr * sp / cp, cr * sp / cp],
        [0.0, cr, -sr],
        [0.0, sr / cp, cr / cp],
    ], sym)


def _foot(feet, i: int, sym: bool):
    if sym:
        return feet[3 * i:3 * i + 3]
    f = np.asarray(feet, dtype=float)
    return f.reshape(N_LEGS, 3)[i]


def net_wrench(p, u, feet):
    """(f_net, tau_net) = E(t) u (eq. 13, the wrench map): world frame, torque about the COM p.

    ``f_net = sum_i f_i``, ``tau_net = sum_i (r_i - p) x f_i`` with r_i the foot contact points.
    """
    sym = _sym(p, u, feet)
    f_net = 0.0
    tau_net = 0.0
    for i in range(N_LEGS):
        f_i = u[3 * i:3 * i + 3]
        r_i = _foot(feet, i, sym) - p
        f_net = f_net + f_i
        tau_net = tau_net + _cross(r_i, f_i, sym)
    return f_net, tau_net


@dataclass(frozen=True)
class SrbModel:
    """The constants of eq. 13: total mass and body-frame inertia (and its inverse)."""

    mass: float
    inertia: np.ndarray  # (3, 3) body frame
    inertia_inv: np.ndarray

    @classmethod
    def from_params(cls, params: SrbParams) -> "SrbModel":
        I = np.asarray(params.inertia_body, dtype=float)
        return cls(float(params.mass), I, np.linalg.inv(I))


def srb_dynamics(x, u, feet, model: SrbModel):
    """x_dot = f_c(x, u) of eq. 13 (continuous time)."""
    sym = _sym(x, u, feet)
    p, v, th, w = x[P], x[PDOT], x[THETA], x[OMEGA]
    f_net, tau_net = net_wrench(p, u, feet)
    R = rot_zyx(th)
    g = _vec([0.0, 0.0, G0], sym)
    p_ddot = f_net / model.mass - g  # eq. 13a
    th_dot = _mv(euler_rate_matrix(th), w, sym)  # eq. 13b
    RT = R.T
    I, Iinv = model.inertia, model.inertia_inv
    if sym:
        I, Iinv = ca.DM(I), ca.DM(Iinv)
    w_dot = _mv(Iinv, _mv(RT, tau_net, sym) - _cross(w, _mv(I, w, sym), sym), sym)  # eq. 13c
    if sym:
        return ca.vertcat(v, p_ddot, th_dot, w_dot)
    return np.concatenate([v, p_ddot, th_dot, w_dot])


def srb_step(x, u, feet, model: SrbModel, dt: float):
    """Forward-Euler discretisation of eq. 13 (paper: "discretized ... by the Euler method"):
    x_{k+1} = x_k + dt f_c(x_k, u_k), i.e. f of eq. 1 used in the NMPC's prediction (eq. 14)."""
    return x + dt * srb_dynamics(x, u, feet, model)
