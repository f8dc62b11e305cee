"""The Unitree A1: the first ``RobotModel`` (``common/robot_model.py``), from one source, the
``example-robot-data`` URDF (``ModelCfg``'s defaults, as ``configs/robots/a1.yaml`` says).

``A1`` is the instance; the module names below are its attributes (``JOINT_NAMES``,
``FOOT_FRAMES``, ``NQ``, ``NV``, ...) and the functions take a ``ModelCfg`` / ``RobotConfig``
and act on the robot model it names, so code written against the A1 reads unchanged. Code
that may run another robot takes a ``RobotModel`` (``robot_model.robot_model(robot_cfg)``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin

from .config import ModelCfg, RobotConfig
from .robot_model import JointLimits, ModelError, RobotModel, SrbParams  # noqa: F401 - re-exported

A1 = RobotModel.from_config(ModelCfg())
LEGS: tuple[str, ...] = A1.legs
"""The wire order of the legs; every per-leg array is indexed by this tuple."""
JOINT_KINDS: tuple[str, ...] = tuple(A1.cfg.joint_kinds)
JOINT_NAMES: tuple[str, ...] = A1.joint_names
"""The 12 actuated joints in wire order: FL_hip_joint, FL_thigh_joint, FL_calf_joint, FR_..."""
FOOT_FRAMES: tuple[str, ...] = A1.foot_frames
ROOT_LINK = A1.root_link
TRUNK_LINK = A1.trunk_link
NQ = A1.nq  # 7 free flyer + 12 joints
NV = A1.nv  # 6 free flyer + 12 joints


def _model(cfg: ModelCfg | None) -> RobotModel:
    return RobotModel.from_config(cfg)


def urdf_path(cfg: ModelCfg | None = None) -> Path:
    return _model(cfg).urdf_path()


def package_share_dir(cfg: ModelCfg | None = None) -> Path:
    return _model(cfg).package_share_dir()


def urdf_text(cfg: ModelCfg | None = None, *, visuals: bool = True) -> str:
    return _model(cfg).urdf_text(visuals=visuals)


def load_pinocchio(cfg: ModelCfg | None = None) -> pin.Model:
    return _model(cfg).load_pinocchio()


def joint_limits(cfg: ModelCfg | None = None) -> JointLimits:
    return _model(cfg).joint_limits()


def torque_limits(cfg: ModelCfg | None = None) -> np.ndarray:
    """|tau| bounds of the 12 joints (URDF ``effort``, N·m), wire order."""
    return _model(cfg).joint_limits().tau_max


def foot_positions(model: pin.Model, q: np.ndarray, data: pin.Data | None = None) -> np.ndarray:
    """The A1's foot-sphere centres (4, 3) for q (``RobotModel.foot_positions`` for another robot)."""
    return A1.foot_positions(model, q, data)


def pose_q(model: pin.Model, q_leg, foot_radius: float, height: float | None = None) -> np.ndarray:
    return A1.pose_q(model, q_leg, foot_radius, height)


def stand_q(robot_cfg: RobotConfig, height: float | None = None) -> np.ndarray:
    return _model(robot_cfg.model).stand_q(robot_cfg, height)


def lying_q(robot_cfg: RobotConfig) -> np.ndarray:
    return _model(robot_cfg.model).lying_q(robot_cfg)


def srb_params(robot_cfg: RobotConfig) -> SrbParams:
    return _model(robot_cfg.model).srb_params(robot_cfg)
