"""The SRB template model (paper eq. 13): one implementation for numpy and CasADi, checked
against finite differences, free fall, hover, and the ZYX Euler-rate kinematics."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from quadflock.agent import srb
from quadflock.agent.state import rot_to_zyx
from quadflock.common.a1 import SrbParams

MASS = 13.741
INERTIA = np.array([[0.152, -2.7e-4, -1.0e-2], [-2.7e-4, 0.369, -5.1e-4], [-1.0e-2, -5.1e-4, 0.388]])
MODEL = srb.SrbModel.from_params(SrbParams(mass=MASS, inertia_body=INERTIA, com_offset_body=np.zeros(3)))
RNG = np.random.default_rng(7)


def _random_case():
    x = np.concatenate([
        RNG.normal(0, 0.3, 3) + [0, 0, 0.28], RNG.normal(0, 0.5, 3),
        RNG.uniform(-0.4, 0.4, 3), RNG.normal(0, 1.0, 3),
    ])
    u = np.tile([0.0, 0.0, MASS * srb.G0 / 4], 4) + RNG.normal(0, 10.0, 12)
    feet = np.array([[0.18, 0.13, 0.0], [0.18, -0.13, 0.0], [-0.18, 0.13, 0.0], [-0.18, -0.13, 0.0]])
    feet = feet + RNG.normal(0, 0.03, (4, 3))
    return x, u, feet


def _skew(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def test_casadi_and_numpy_agree_and_jacobian_matches_finite_differences():
    xs, us, fs = ca.SX.sym("x", 12), ca.SX.sym("u", 12), ca.SX.sym("f", 12)
    f = srb.srb_dynamics(xs, us, fs, MODEL)
    jac = ca.Function("srb_jacobian", [xs, us, fs], [f, ca.jacobian(f, ca.vertcat(xs, us))])
    for _ in range(5):
        x, u, feet = _random_case()
        val, J = (np.asarray(v) for v in jac(x, u, feet.ravel()))
        np.testing.assert_allclose(val.ravel(), srb.srb_dynamics(x, u, feet, MODEL), rtol=1e-12, atol=1e-12)
        z = np.concatenate([x, u])
        J_fd = np.zeros((12, 24))
        for i in range(24):
            h = 1e-6 * max(1.0, abs(z[i]))
            zp, zm = z.copy(), z.copy()
            zp[i] += h
            zm[i] -= h
            J_fd[:, i] = (srb.srb_dynamics(zp[:12], zp[12:], feet, MODEL)
                          - srb.srb_dynamics(zm[:12], zm[12:], feet, MODEL)) / (2 * h)
        np.testing.assert_allclose(J, J_fd, rtol=1e-6, atol=1e-6)


def test_free_fall_with_zero_forces():
    x, _, feet = _random_case()
    x[9:12] = 0.0  # no spin: no gyroscopic term
    xd = srb.srb_dynamics(x, np.zeros(12), feet, MODEL)
    np.testing.assert_allclose(xd[0:3], x[3:6])
    np.testing.assert_allclose(xd[3:6], [0.0, 0.0, -srb.G0])
    np.testing.assert_allclose(xd[6:12], 0.0, atol=1e-15)
    x1 = srb.srb_step(x, np.zeros(12), feet, MODEL, 0.01)
    np.testing.assert_allclose(x1, x + 0.01 * xd)


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5])
def test_hover_four_feet_under_the_com_gives_zero_acceleration(yaw):
    p = np.array([0.3, -0.2, 0.28])
    x = np.concatenate([p, np.zeros(3), [0.0, 0.0, yaw], np.zeros(3)])
    c, s = np.cos(yaw), np.sin(yaw)
    corners = np.array([[0.18, 0.13], [0.18, -0.13], [-0.18, 0.13], [-0.18, -0.13]]) @ np.array([[c, s], [-s, c]])
    feet = np.column_stack([p[:2] + corners, np.zeros(4)])
    u = np.tile([0.0, 0.0, MASS * srb.G0 / 4], 4)
    xd = srb.srb_dynamics(x, u, feet, MODEL)
    np.testing.assert_allclose(xd, 0.0, atol=1e-12)
    f_net, tau_net = srb.net_wrench(p, u, feet)
    np.testing.assert_allclose(f_net, [0, 0, MASS * srb.G0])
    np.testing.assert_allclose(tau_net, 0.0, atol=1e-12)


def test_net_wrench_is_the_torque_about_the_com():
    x, u, feet = _random_case()
    f_net, tau = srb.net_wrench(x[:3], u, feet)
    f = u.reshape(4, 3)
    np.testing.assert_allclose(f_net, f.sum(axis=0))
    np.testing.assert_allclose(tau, sum(np.cross(feet[i] - x[:3], f[i]) for i in range(4)))


def test_euler_rate_matrix_against_numerical_differentiation_of_rot_zyx():
    for _ in range(10):
        th = RNG.uniform([-0.6, -0.6, -np.pi], [0.6, 0.6, np.pi])
        w = RNG.normal(0, 1.0, 3)
        th_dot = srb.euler_rate_matrix(th) @ w
        h = 1e-6
        R_dot = (srb.rot_zyx(th + h * th_dot) - srb.rot_zyx(th - h * th_dot)) / (2 * h)
        R = srb.rot_zyx(th)
        np.testing.assert_allclose(R.T @ R_dot, _skew(w), atol=1e-8)  # body rates: R^T R_dot = [w]x


def test_rot_zyx_is_a_rotation_and_inverts_rot_to_zyx():
    for _ in range(10):
        th = RNG.uniform([-1.0, -1.2, -np.pi], [1.0, 1.2, np.pi])
        R = srb.rot_zyx(th)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(rot_to_zyx(R), th, atol=1e-12)
    th_s = ca.SX.sym("th", 3)
    R_fn = ca.Function("R", [th_s], [srb.rot_zyx(th_s)])
    np.testing.assert_allclose(np.asarray(R_fn(th)), srb.rot_zyx(th), atol=1e-15)
