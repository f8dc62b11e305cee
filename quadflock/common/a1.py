"""The Unitree A1 model, from one source: the ``example-robot-data`` URDF.

Pinocchio loads it here for the WBC and the SRB parameters; the sim-host builds its MuJoCo
model from the same file (``quadflock.simhost.world``), so the three models agree (tested in
``tests/test_a1_model.py``). No MuJoCo here.

Conventions (the wire contract, DESIGN.md "Two joint orders"):

- Legs are ordered ``LEGS = ("FL", "FR", "RL", "RR")``, Pinocchio's order; MuJoCo's
  (FR, FL, RR, RL) is mapped by joint name in the sim-host.
- A configuration is Pinocchio's: ``q = [p_base (3), quat_base xyzw (4), q_joints (12)]``,
  the free flyer on the URDF's root link ``base`` (the trunk hangs from it by an identity
  fixed joint, so base frame = trunk frame). MuJoCo's quaternions are wxyz.
"""
from __future__ import annotations

import importlib.metadata
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from quadflock.common.config import ModelCfg, RobotConfig

LEGS: tuple[str, ...] = ("FL", "FR", "RL", "RR")
"""The wire order of the legs; every per-leg array is indexed by this tuple."""
JOINT_KINDS: tuple[str, ...] = ("hip", "thigh", "calf")
JOINT_NAMES: tuple[str, ...] = tuple(f"{leg}_{k}_joint" for leg in LEGS for k in JOINT_KINDS)
"""The 12 actuated joints in wire order: FL_hip_joint, FL_thigh_joint, FL_calf_joint, FR_..."""
FOOT_FRAMES: tuple[str, ...] = tuple(f"{leg}_foot" for leg in LEGS)
ROOT_LINK = "base"
TRUNK_LINK = "trunk"
NQ = 19  # 7 free flyer + 12 joints
NV = 18  # 6 free flyer + 12 joints


class ModelError(RuntimeError):
    """The robot model cannot be found or does not match the wire contract (one line)."""


# --------------------------------------------------------------------------- files
def urdf_path(cfg: ModelCfg | None = None) -> Path:
    """Locate ``cfg.urdf_relpath`` among the installed files of ``cfg.urdf_package``.

    The example-robot-data 6.0 wheel ships data only (no Python module), under
    ``cmeel.prefix/share/example-robot-data/``, so the file is found through
    ``importlib.metadata.files`` rather than an import.
    """
    cfg = cfg or ModelCfg()
    try:
        files = importlib.metadata.files(cfg.urdf_package)
    except importlib.metadata.PackageNotFoundError:
        raise ModelError(
            f"robot model: package {cfg.urdf_package!r} is not installed (pip install {cfg.urdf_package})"
        ) from None
    suffix = "/" + cfg.urdf_relpath.strip("/")
    for f in files or ():
        if ("/" + str(f).replace("\\", "/")).endswith(suffix):
            path = Path(f.locate()).resolve()
            if path.is_file():
                return path
    raise ModelError(f"robot model: {cfg.urdf_relpath!r} is not among the files of package {cfg.urdf_package!r}")


def package_share_dir(cfg: ModelCfg | None = None) -> Path:
    """The directory that ``package://<name>/`` URIs in the URDF refer to (…/share/<name>)."""
    cfg = cfg or ModelCfg()
    path = urdf_path(cfg)
    depth = len(Path(cfg.urdf_relpath.strip("/")).parts)
    return path.parents[depth - 1]


def urdf_text(cfg: ModelCfg | None = None, *, visuals: bool = True) -> str:
    """The URDF with ``package://<share-name>/`` mesh URIs resolved to absolute paths.

    ``visuals=False`` drops every ``<visual>`` element (the A1's visual meshes are COLLADA
    ``.dae`` files, which MuJoCo cannot load); collision primitives and inertias are kept.
    """
    cfg = cfg or ModelCfg()
    share = package_share_dir(cfg)
    text = urdf_path(cfg).read_text()
    if not visuals:
        root = ET.fromstring(text)
        for link in root.iter("link"):
            for vis in link.findall("visual"):
                link.remove(vis)
        text = ET.tostring(root, encoding="unicode")
    text = text.replace(f"package://{share.name}/", f"{share.as_posix()}/")
    left = re.search(r"package://[^\"']*", text)
    if left:
        raise ModelError(f"robot model: {urdf_path(cfg)}: unresolved mesh URI {left.group(0)!r}")
    return text


# --------------------------------------------------------------------------- pinocchio
def load_pinocchio(cfg: ModelCfg | None = None) -> pin.Model:
    """The A1 as a Pinocchio model with a free flyer (JointModelFreeFlyer) on link ``base``.

    Raises ModelError unless its actuated joints are exactly JOINT_NAMES, in wire order.
    """
    model = pin.buildModelFromXML(urdf_text(cfg), pin.JointModelFreeFlyer())
    names = tuple(model.names[2:])
    if model.nq != NQ or model.nv != NV or names != JOINT_NAMES:
        raise ModelError(f"robot model: Pinocchio joints {names} (nq={model.nq}) differ from the wire order {JOINT_NAMES}")
    root_frame = model.frames[model.getFrameId(ROOT_LINK)]
    if root_frame.parentJoint != 1:
        raise ModelError(f"robot model: the free flyer is not on link {ROOT_LINK!r}")
    return model


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits from the URDF, wire order (12,) each."""

    q_min: np.ndarray
    q_max: np.ndarray
    dq_max: np.ndarray
    tau_max: np.ndarray


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def joint_limits(cfg: ModelCfg | None = None) -> JointLimits:
    """Position, velocity and effort limits of the 12 joints (URDF ``<limit>``), wire order."""
    m = load_pinocchio(cfg)
    return JointLimits(
        q_min=_frozen(m.lowerPositionLimit[7:]),
        q_max=_frozen(m.upperPositionLimit[7:]),
        dq_max=_frozen(m.velocityLimit[6:]),
        tau_max=_frozen(m.effortLimit[6:]),
    )


def torque_limits(cfg: ModelCfg | None = None) -> np.ndarray:
    """|tau| bounds of the 12 joints (URDF ``effort``, N·m), wire order."""
    return joint_limits(cfg).tau_max


def foot_positions(model: pin.Model, q: np.ndarray, data: pin.Data | None = None) -> np.ndarray:
    """World positions (4, 3) of the foot-sphere centres, wire order, for configuration q."""
    data = model.createData() if data is None else data
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    return np.array([data.oMf[model.getFrameId(f)].translation for f in FOOT_FRAMES])


def pose_q(model: pin.Model, q_leg, foot_radius: float, height: float | None = None) -> np.ndarray:
    """Configuration (19) with every leg at ``q_leg`` (hip, thigh, calf), trunk level at the
    origin facing +x; base at ``height``, or, if None, at the height where the lowest foot
    sphere (``foot_radius``) touches z = 0."""
    q = pin.neutral(model)
    q[7:] = np.tile(np.asarray(q_leg, dtype=float), len(LEGS))
    if height is None:
        q[2] = 0.0
        height = foot_radius - foot_positions(model, q)[:, 2].min()
    q[2] = height
    return q


def stand_q(robot_cfg: RobotConfig, height: float | None = None) -> np.ndarray:
    """The nominal stance (``stand.q_leg`` on every leg), feet on z = 0 unless ``height``."""
    return pose_q(load_pinocchio(robot_cfg.model), robot_cfg.stand.q_leg, robot_cfg.model.foot_radius_m, height)


def lying_q(robot_cfg: RobotConfig) -> np.ndarray:
    """The start pose (``stand.q_lying``, feet tucked) resting on its feet at z = 0."""
    return pose_q(load_pinocchio(robot_cfg.model), robot_cfg.stand.q_lying, robot_cfg.model.foot_radius_m)


# --------------------------------------------------------------------------- SRB
@dataclass(frozen=True)
class SrbParams:
    """Single-rigid-body parameters of the paper's SRB model (Sec. III), from the URDF.

    ``mass``: total mass (kg), the URDF's sum (13.74 kg; the paper's 12.45 kg stays in the
    config as ``model.paper_mass_kg``). ``inertia_body``: 3x3 rotational inertia about the
    COM, in the trunk frame, of the whole robot locked at the nominal stance (composite
    rigid-body inertia). ``com_offset_body``: the COM in the base frame at that stance.
    """

    mass: float
    inertia_body: np.ndarray
    com_offset_body: np.ndarray


def srb_params(robot_cfg: RobotConfig) -> SrbParams:
    """SRB mass, locked inertia and COM offset at ``stand_q`` (Pinocchio ccrba)."""
    model = load_pinocchio(robot_cfg.model)
    data = model.createData()
    q = stand_q(robot_cfg)  # base orientation identity: world axes = trunk axes
    pin.ccrba(model, data, q, np.zeros(model.nv))
    pin.centerOfMass(model, data, q)
    return SrbParams(
        mass=float(data.Ig.mass),
        inertia_body=_frozen(data.Ig.inertia),
        com_offset_body=_frozen(data.com[0] - q[:3]),
    )
