"""The SRB state (paper Sec. III, "Template Model") measured from odom: x = (p, p_dot, Theta, omega)."""
from __future__ import annotations

from dataclasses import dataclass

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


@dataclass(frozen=True)
class Measurement:
    """What the controllers see each tick: LowState k and Odom k, plus the SRB state x."""

    tick: int
    t: float
    q: np.ndarray  # (12,) wire order
    dq: np.ndarray
    foot_contact: np.ndarray  # (4,) bool
    base_pos: np.ndarray  # (3,) world
    base_quat: np.ndarray  # (4,) w x y z
    base_vel: np.ndarray  # (3,) world
    base_omega: np.ndarray  # (3,) body
    x: np.ndarray  # (12,) SRB state (p COM, p_dot, Theta ZYX, omega body)


def measure(ls, od, com_offset_body: np.ndarray) -> Measurement:
    x = srb_state(od.position, od.orientation, od.linear_velocity, od.angular_velocity, com_offset_body)
    return Measurement(int(ls.tick), float(ls.sim_time), ls.q, ls.dq, ls.foot_contact, od.position,
                       od.orientation, od.linear_velocity, od.angular_velocity, x)
