"""A legged robot's model, built from its config (``model:`` of ``configs/robots/<name>.yaml``).

``RobotModel.from_config`` reads where the URDF comes from (a package's installed files, or a
file) and how the robot's parts are named; Pinocchio loads the URDF here for the WBC and the
SRB parameters, and the sim-host builds its MuJoCo model from the same text
(``quadflock.simhost.world``), so the three models agree. The A1 is the first instance
(``common/a1.py``). No MuJoCo here.

Conventions (the wire contract, DESIGN.md "Two joint orders"):

- Legs in the config's ``legs`` order (the A1: FL, FR, RL, RR, Pinocchio's order); MuJoCo's
  is mapped by joint name in the sim-host. Every per-leg array is indexed in this order.
- A configuration is Pinocchio's: ``q = [p_base (3), quat_base xyzw (4), q_joints (12)]``,
  the free flyer on the URDF's ``root_link``. MuJoCo's quaternions are wxyz.
"""
from __future__ import annotations

import functools
import importlib.metadata
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from .config import ModelCfg, RobotConfig


class ModelError(RuntimeError):
    """The robot model cannot be found or does not match the wire contract (one line)."""


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits from the URDF, wire order (12,) each."""

    q_min: np.ndarray
    q_max: np.ndarray
    dq_max: np.ndarray
    tau_max: np.ndarray


@dataclass(frozen=True)
class SrbParams:
    """Single-rigid-body parameters of the paper's SRB model (Sec. III, eq. 11), from the URDF.

    ``mass``: total mass (kg), the URDF's sum (the A1: 13.74 kg), or with ``model.srb_mass:
    paper`` the paper's ``model.paper_mass_kg`` (12.45 kg). ``inertia_body``: 3x3 rotational inertia about the
    COM, in the trunk frame, of the whole robot locked at the nominal stance (composite
    rigid-body inertia). ``com_offset_body``: the COM in the base frame at that stance.
    """

    mass: float
    inertia_body: np.ndarray
    com_offset_body: np.ndarray


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class RobotModel:
    """One robot's names and sizes, and its URDF. ``joint_names``: the 12 actuated joints in
    wire order (leg by leg, ``joint_kinds`` within a leg); ``foot_frames``: one per leg."""

    cfg: ModelCfg
    name: str
    legs: tuple[str, ...]
    joint_names: tuple[str, ...]
    foot_frames: tuple[str, ...]
    root_link: str
    trunk_link: str
    nq: int
    nv: int

    @classmethod
    def from_config(cls, cfg: ModelCfg | None = None) -> "RobotModel":
        cfg = cfg or ModelCfg()
        key = cfg.model_dump_json()  # a ModelCfg holds lists: not hashable itself
        model = _MODELS.get(key)
        if model is None:
            model = _MODELS.setdefault(key, _model_of(cfg))
        return model

    # ----------------------------------------------------------------------- files
    def urdf_path(self) -> Path:
        """``cfg.urdf_file``, or ``cfg.urdf_relpath`` among the installed files of ``cfg.urdf_package``.

        The example-robot-data 6.0 wheel ships data only (no Python module), under
        ``cmeel.prefix/share/example-robot-data/``, so the file is found through
        ``importlib.metadata.files`` rather than an import.
        """
        cfg = self.cfg
        if cfg.urdf_file is not None:
            path = Path(cfg.urdf_file).expanduser().resolve()
            if not path.is_file():
                raise ModelError(f"robot model {self.name}: model.urdf_file {cfg.urdf_file!r}: no such file")
            return path
        return _package_file(cfg.urdf_package, cfg.urdf_relpath)

    def package_share_dir(self) -> Path:
        """The directory that ``package://<name>/`` URIs in the URDF refer to (…/share/<name>)."""
        cfg = self.cfg
        path = _package_file(cfg.urdf_package, cfg.urdf_relpath)
        depth = len(Path(cfg.urdf_relpath.strip("/")).parts)
        return path.parents[depth - 1]

    def urdf_text(self, *, visuals: bool = True) -> str:
        """The URDF with ``package://<share-name>/`` mesh URIs resolved to absolute paths.

        ``visuals=False`` drops every ``<visual>`` element (the A1's visual meshes are COLLADA
        ``.dae`` files, which MuJoCo cannot load); collision primitives and inertias are kept.
        """
        share = self.package_share_dir()
        text = self.urdf_path().read_text()
        if not visuals:
            root = ET.fromstring(text)
            for link in root.iter("link"):
                for vis in link.findall("visual"):
                    link.remove(vis)
            text = ET.tostring(root, encoding="unicode")
        text = text.replace(f"package://{share.name}/", f"{share.as_posix()}/")
        left = re.search(r"package://[^\"']*", text)
        if left:
            raise ModelError(f"robot model: {self.urdf_path()}: unresolved mesh URI {left.group(0)!r}")
        return text

    # ----------------------------------------------------------------------- pinocchio
    def load_pinocchio(self) -> pin.Model:
        """The robot as a Pinocchio model with a free flyer (JointModelFreeFlyer) on ``root_link``.

        Raises ModelError unless its actuated joints are exactly ``joint_names``, in wire order.
        """
        model = pin.buildModelFromXML(self.urdf_text(), pin.JointModelFreeFlyer())
        names = tuple(model.names[2:])
        if model.nq != self.nq or model.nv != self.nv or names != self.joint_names:
            raise ModelError(f"robot model: Pinocchio joints {names} (nq={model.nq}) differ from the wire order "
                             f"{self.joint_names}")
        root_frame = model.frames[model.getFrameId(self.root_link)]
        if root_frame.parentJoint != 1:
            raise ModelError(f"robot model: the free flyer is not on link {self.root_link!r}")
        return model

    def joint_limits(self) -> JointLimits:
        """Position, velocity and effort limits of the 12 joints (URDF ``<limit>``), wire order."""
        m = self.load_pinocchio()
        return JointLimits(
            q_min=_frozen(m.lowerPositionLimit[7:]),
            q_max=_frozen(m.upperPositionLimit[7:]),
            dq_max=_frozen(m.velocityLimit[6:]),
            tau_max=_frozen(m.effortLimit[6:]),
        )

    def foot_positions(self, model: pin.Model, q: np.ndarray, data: pin.Data | None = None) -> np.ndarray:
        """World positions (4, 3) of the foot-sphere centres, wire order, for configuration q."""
        data = model.createData() if data is None else data
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        return np.array([data.oMf[model.getFrameId(f)].translation for f in self.foot_frames])

    def pose_q(self, model: pin.Model, q_leg, foot_radius: float, height: float | None = None) -> np.ndarray:
        """Configuration (nq) with every leg at ``q_leg`` (hip, thigh, calf), trunk level at the
        origin facing +x; base at ``height``, or, if None, at the height where the lowest foot
        sphere (``foot_radius``) touches z = 0."""
        q = pin.neutral(model)
        q[7:] = np.tile(np.asarray(q_leg, dtype=float), len(self.legs))
        if height is None:
            q[2] = 0.0
            height = foot_radius - self.foot_positions(model, q)[:, 2].min()
        q[2] = height
        return q

    def stand_q(self, robot_cfg: RobotConfig, height: float | None = None) -> np.ndarray:
        """The nominal stance (``stand.q_leg`` on every leg), feet on z = 0 unless ``height``."""
        return self.pose_q(self.load_pinocchio(), robot_cfg.stand.q_leg, robot_cfg.model.foot_radius_m, height)

    def lying_q(self, robot_cfg: RobotConfig) -> np.ndarray:
        """The start pose (``stand.q_lying``, feet tucked) resting on its feet at z = 0."""
        return self.pose_q(self.load_pinocchio(), robot_cfg.stand.q_lying, robot_cfg.model.foot_radius_m)

    # ----------------------------------------------------------------------- SRB
    def srb_params(self, robot_cfg: RobotConfig) -> SrbParams:
        """SRB mass, locked inertia and COM offset at ``stand_q`` (Pinocchio ccrba); the mass is
        ``model.paper_mass_kg`` where ``model.srb_mass`` is "paper" (the inertia stays the URDF's:
        the paper gives none)."""
        model = self.load_pinocchio()
        data = model.createData()
        q = self.stand_q(robot_cfg)  # base orientation identity: world axes = trunk axes
        pin.ccrba(model, data, q, np.zeros(model.nv))
        pin.centerOfMass(model, data, q)
        mc = robot_cfg.model
        return SrbParams(
            mass=float(mc.paper_mass_kg) if mc.srb_mass == "paper" else float(data.Ig.mass),
            inertia_body=_frozen(data.Ig.inertia),
            com_offset_body=_frozen(data.com[0] - q[:3]),
        )


def robot_model(robot_cfg: RobotConfig) -> RobotModel:
    """The model of a robot config (``robot_cfg.model``)."""
    return RobotModel.from_config(robot_cfg.model)


_MODELS: dict[str, RobotModel] = {}


def _model_of(cfg: ModelCfg) -> RobotModel:
    joints = tuple(cfg.joint_name_format.format(leg=leg, kind=k) for leg in cfg.legs for k in cfg.joint_kinds)
    feet = tuple(cfg.foot_frame_format.format(leg=leg) for leg in cfg.legs)
    return RobotModel(cfg=cfg, name=cfg.name, legs=tuple(cfg.legs), joint_names=joints, foot_frames=feet,
                      root_link=cfg.root_link, trunk_link=cfg.trunk_link, nq=7 + len(joints), nv=6 + len(joints))


@functools.lru_cache(maxsize=32)
def _package_file(package: str, relpath: str) -> Path:
    """The installed file ``relpath`` of ``package``, looked up once a process (a package's file
    list is read from its RECORD: 0.04 s a call for example-robot-data's 1 800 files)."""
    try:
        files = importlib.metadata.files(package)
    except importlib.metadata.PackageNotFoundError:
        raise ModelError(f"robot model: package {package!r} is not installed (pip install {package})") from None
    suffix = "/" + relpath.strip("/")
    for f in files or ():
        if ("/" + str(f).replace("\\", "/")).endswith(suffix):
            path = Path(f.locate()).resolve()
            if path.is_file():
                return path
    raise ModelError(f"robot model: {relpath!r} is not among the files of package {package!r}")
