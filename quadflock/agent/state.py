"""The SRB state (paper Sec. III, "Template Model") measured from odom: x = (p, p_dot, Theta, omega)."""
from __future__ import annotations

import numpy as np


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (body to world) from a unit quaternion w x y z."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rot_to_zyx(R: np.ndarray) -> np.ndarray:
    """ZYX Euler angles (roll, pitch, yaw) with R = Rz(yaw) Ry(pitch) Rx(roll)."""
    pitch = np.arcsin(np.clip(-R[2, 0], -1.0, 1.0))
    roll = np.arctan2(R[2, 1], R[2, 2])
    yaw = np.arctan2(R[1, 0], R[0, 0])
    return np.array([roll, pitch, yaw])


def srb_state(position: np.ndarray, quat: np.ndarray, lin_vel_world: np.ndarray, ang_vel_body: np.ndarray,
              com_offset_body: np.ndarray) -> np.ndarray:
    """x = (p, p_dot, Theta ZYX, omega body), with p the COM: base origin + R * com offset."""
    R = quat_to_rot(quat)
    p = position + R @ com_offset_body
    v = lin_vel_world + R @ np.cross(ang_vel_body, com_offset_body)
    return np.concatenate([p, v, rot_to_zyx(R), ang_vel_body])


class Measurement:
    """What the controllers see each tick: LowState k and Odom k, and the SRB state ``x``
    (p COM, p_dot, Theta ZYX, omega body), computed on first use (the 1 kHz path of a
    controller that never asks for it does not pay for it). ``foot_contact`` (4,) bool and
    ``foot_force`` (4,) N (None where not given): LowState's touch sensors."""

    __slots__ = ("tick", "t", "q", "dq", "foot_contact", "base_pos", "base_quat", "base_vel", "base_omega",
                 "com_offset", "_x", "foot_force")

    def __init__(self, tick: int, t: float, q, dq, foot_contact, base_pos, base_quat, base_vel, base_omega,
                 x: np.ndarray | None = None, com_offset: np.ndarray | None = None, foot_force=None):
        self.tick, self.t = tick, t
        self.q, self.dq, self.foot_contact = q, dq, foot_contact
        self.foot_force = foot_force
        self.base_pos, self.base_quat, self.base_vel, self.base_omega = base_pos, base_quat, base_vel, base_omega
        self.com_offset = np.zeros(3) if com_offset is None else com_offset
        self._x = x

    @property
    def x(self) -> np.ndarray:
        if self._x is None:
            self._x = srb_state(self.base_pos, self.base_quat, self.base_vel, self.base_omega, self.com_offset)
        return self._x

    def __getstate__(self):  # crosses to the NMPC's child process
        return {k: getattr(self, k) for k in self.__slots__}

    def __setstate__(self, state):
        for k, v in state.items():
            setattr(self, k, v)


def measure(ls, od, com_offset_body: np.ndarray) -> Measurement:
    return Measurement(int(ls.tick), float(ls.sim_time), ls.q, ls.dq, ls.foot_contact, od.position,
                       od.orientation, od.linear_velocity, od.angular_velocity, com_offset=com_offset_body,
                       foot_force=getattr(ls, "foot_force", None))
