"""ROS 2 standard messages beside ours, and rmw_zenoh's names for them (docs/notes/ros2.md).

Two parts, both pure (no zenoh, no mujoco):

* **Standard messages** (``sensor_msgs/JointState``, ``nav_msgs/Odometry``, ``tf2_msgs/TFMessage``,
  ``geometry_msgs/WrenchStamped``, ``visualization_msgs/MarkerArray``), built from our state and
  CDR-encoded with the ROS 2 Jazzy type definitions that `rosbags` ships. Every header stamp is
  sim time; frames are ``world`` and ``robot_<i>/<link>``; quaternions x y z w, as ROS has them.
* **rmw_zenoh's wire format**, from its ``docs/design.md``: the topic key expression
  ``<domain>/<fully qualified name>/<DDS type name>/<RIHS01 type hash>``, the per-sample
  attachment (int64 sequence number, int64 source timestamp, the 16-byte source GID, zenoh-ext
  serialised: 8 + 8 little-endian bytes, a 1-byte length, 16 bytes) and the liveliness tokens of
  the graph (``@ros2_lv/<domain>/<zid>/<nid>/<id>/<kind>/<enclave>/<namespace>/<node>[/<topic>/
  <type>/<hash>/<qos>]``, names mangled ``/`` -> ``%``).
"""
from __future__ import annotations

import hashlib
import os
import re
import struct
from functools import lru_cache
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator
from rosbags.typesys import Stores, get_typestore

# The MCAP channel names of the standard topics (not ending in one of our own topic suffixes,
# /odom, /clock, /obstacles, /plan, ..., that readers of our types match on).
JOINT_STATE = "sensor_msgs/msg/JointState"
ODOMETRY = "nav_msgs/msg/Odometry"
TF = "tf2_msgs/msg/TFMessage"
WRENCH = "geometry_msgs/msg/WrenchStamped"
MARKERS = "visualization_msgs/msg/MarkerArray"
STD_TYPES = (JOINT_STATE, ODOMETRY, TF, WRENCH, MARKERS)

WORLD_FRAME = "world"
TF_TOPIC = "/tf"
OBSTACLE_TOPIC = "/world/obstacle_markers"
FOOT_NAMES = ("FL", "FR", "RL", "RR")  # the wire order (common/a1.LEGS)


def robot_ns(i: int) -> str:
    return f"robot_{i}"


def joint_states_topic(i: int) -> str:
    return f"/{robot_ns(i)}/joint_states"


def odometry_topic(i: int) -> str:
    return f"/{robot_ns(i)}/odometry"


def foot_wrench_topic(i: int, leg: str) -> str:
    return f"/{robot_ns(i)}/foot_wrench/{leg}"


def planned_path_topic(i: int) -> str:
    return f"/{robot_ns(i)}/planned_path"


def trunk_frame(i: int) -> str:
    return f"{robot_ns(i)}/trunk"


def foot_frame(i: int, leg: str) -> str:
    return f"{robot_ns(i)}/{leg}_foot"


_TOPIC_TYPES = (
    (re.compile(r"/robot_\d+/joint_states$"), JOINT_STATE),
    (re.compile(r"/robot_\d+/odometry$"), ODOMETRY),
    (re.compile(r"/tf$"), TF),
    (re.compile(r"/robot_\d+/foot_wrench/(FL|FR|RL|RR)$"), WRENCH),
    (re.compile(r"/robot_\d+/planned_path$"), MARKERS),
    (re.compile(r"/world/obstacle_markers$"), MARKERS),
)


def topic_type(topic: str) -> str | None:
    """The standard type of one of our standard topics (``/robot_1/joint_states`` ...), or None."""
    for pattern, typ in _TOPIC_TYPES:
        if pattern.fullmatch(topic):
            return typ
    return None


# --------------------------------------------------------------------------- types
@lru_cache(maxsize=1)
def typestore():
    """ROS 2 Jazzy's message definitions (rmw_zenoh's first distribution); the hashes are Jazzy's."""
    return get_typestore(Stores.ROS2_JAZZY)


@lru_cache(maxsize=None)
def cls(typ: str):
    return typestore().types[typ]


def encode(msg: Any, typ: str) -> bytes:
    return bytes(typestore().serialize_cdr(msg, typ))


def decode(payload: bytes, typ: str) -> Any:
    return typestore().deserialize_cdr(bytes(payload), typ)


@lru_cache(maxsize=None)
def ros2msg_schema(typ: str) -> str:
    """The ``ros2msg`` MCAP schema text (the definition, dependencies appended)."""
    return typestore().generate_msgdef(typ, ros_version=2)[0]


@lru_cache(maxsize=None)
def type_hash(typ: str) -> str:
    """REP-2011's ``RIHS01_<sha256>`` over the type description (rosbags' ``hash_rihs01``)."""
    return typestore().hash_rihs01(typ)


def dds_type_name(typ: str) -> str:
    """``sensor_msgs/msg/JointState`` -> ``sensor_msgs::msg::dds_::JointState_`` (rmw_zenoh's key)."""
    pkg, kind, name = typ.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


# --------------------------------------------------------------------------- rmw_zenoh names
ROS_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
# rclcpp's default QoS (reliable, volatile, keep last 10) as rmw_zenoh's qos_to_keyexpr writes it:
# only what differs from its own default is written (design.md's listener example).
DEFAULT_QOS = "::,10:,:,:,,"
GID_SIZE = 16


def ros_name_token(s: str) -> str:
    """A team name as one ROS name token: ``[A-Za-z][A-Za-z0-9_]*`` (``-`` and ``.`` become ``_``)."""
    out = re.sub(r"[^A-Za-z0-9_]", "_", s)
    return out if out[:1].isalpha() else f"qf_{out}"


def fq_name(namespace: str, topic: str) -> str:
    """The fully qualified name: ``/<namespace>/<topic>`` (namespace "" for none)."""
    ns = namespace.strip("/")
    return f"/{ns}{topic}" if ns else topic


def topic_key(domain_id: int, fq_topic: str, typ: str) -> str:
    """``<domain_id>/<fully qualified name without leading slash>/<DDS type>/<RIHS01 hash>``."""
    return f"{int(domain_id)}/{fq_topic.strip('/')}/{dds_type_name(typ)}/{type_hash(typ)}"


def mangle(name: str) -> str:
    return name.replace("/", "%")


def node_token(domain_id: int, zid: str, nid: int, namespace: str, node: str, enclave: str = "") -> str:
    """The liveliness token of a node (entity kind ``NN``; its entity id is its node id)."""
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return (f"@ros2_lv/{int(domain_id)}/{zid}/{nid}/{nid}/NN/{mangle(enclave) or '%'}/"
            f"{mangle(ns) or '%'}/{mangle(node)}")


def publisher_token(domain_id: int, zid: str, nid: int, eid: int, namespace: str, node: str, fq_topic: str,
                    typ: str, qos: str = DEFAULT_QOS, enclave: str = "") -> str:
    """The liveliness token of a message publisher (entity kind ``MP``)."""
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return (f"@ros2_lv/{int(domain_id)}/{zid}/{nid}/{eid}/MP/{mangle(enclave) or '%'}/{mangle(ns) or '%'}/"
            f"{mangle(node)}/{mangle(fq_topic)}/{dds_type_name(typ)}/{type_hash(typ)}/{qos}")


def entity_gid(token: str) -> bytes:
    """16 bytes naming an entity, from its liveliness token. rmw_zenoh takes XXH3-128 of the token;
    without an xxhash package here it is sha256's first 16 bytes (a GID is opaque to subscribers)."""
    return hashlib.sha256(token.encode()).digest()[:GID_SIZE]


_ATTACH = struct.Struct("<qqB")


def attachment(seq: int, timestamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's per-sample attachment: int64 sequence number, int64 source timestamp (ns), the
    GID as zenoh-ext serialises a ``std::array<uint8_t, 16>`` (a 1-byte length, then 16 bytes)."""
    if len(gid) != GID_SIZE:
        raise ValueError(f"attachment: source gid must be {GID_SIZE} bytes, got {len(gid)}")
    return _ATTACH.pack(seq, timestamp_ns, GID_SIZE) + gid


DOMAIN_ENV = "ROS_DOMAIN_ID"


def env_domain_id() -> int:
    """``$ROS_DOMAIN_ID`` (0 when unset or empty); a value that is not an integer is a one-line error."""
    raw = os.environ.get(DOMAIN_ENV, "").strip()
    try:
        return int(raw) if raw else 0
    except ValueError:
        raise ValueError(f"{DOMAIN_ENV}: {raw!r} is not an integer") from None


class Ros2Cfg(BaseModel):
    """The ``--ros2`` naming mode: ``domain_id`` (default ``$ROS_DOMAIN_ID`` or 0) and the namespace
    of every topic (default: the team, so two runs on one machine stay apart as they do on qf/)."""

    model_config = ConfigDict(extra="forbid")
    enabled: bool = False
    domain_id: int = Field(default_factory=env_domain_id, ge=0, le=232)
    namespace: str | None = None

    @field_validator("namespace")
    @classmethod
    def _ros_namespace(cls, v: str | None) -> str | None:
        if v is not None and v.strip("/") and not all(ROS_NAME.match(t) for t in v.strip("/").split("/")):
            raise ValueError(f"{v!r} is not a ROS namespace (tokens [A-Za-z][A-Za-z0-9_]* joined by /)")
        return v

    def resolved_namespace(self, team: str) -> str:
        return ros_name_token(team) if self.namespace is None else self.namespace.strip("/")

    def argv(self) -> list[str]:
        """The process options of this configuration (the launcher's)."""
        if not self.enabled:
            return []
        return ["--ros2", "--ros2-domain", str(self.domain_id)] + \
            (["--ros2-namespace", self.namespace or "/"] if self.namespace is not None else [])  # "/": none


def ros2_config(enabled: bool, domain_id: int = -1, namespace: str = "") -> Ros2Cfg | None:
    """A process's ``--ros2`` options as a Ros2Cfg (None when off); raises ValueError naming the option."""
    if not enabled:
        return None
    kw: dict[str, Any] = {"enabled": True, "namespace": namespace or None}
    if domain_id >= 0:
        kw["domain_id"] = domain_id
    try:
        return Ros2Cfg(**kw)
    except ValidationError as exc:
        err = exc.errors()[0]
        opt = "--ros2-namespace" if err["loc"] == ("namespace",) else "--ros2-domain"
        raise ValueError(f"{opt}: {err['msg'].removeprefix('Value error, ')}") from None


# --------------------------------------------------------------------------- builders
def stamp(t_s: float):
    """builtin_interfaces/Time of a sim time (s), exact to the nanosecond."""
    ns = int(round(t_s * 1e9))
    return cls("builtin_interfaces/msg/Time")(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header(t_s: float, frame: str):
    return cls("std_msgs/msg/Header")(stamp=stamp(t_s), frame_id=frame)


def xyzw(q_wxyz: np.ndarray):
    return cls("geometry_msgs/msg/Quaternion")(x=float(q_wxyz[1]), y=float(q_wxyz[2]), z=float(q_wxyz[3]),
                                               w=float(q_wxyz[0]))


def vec3(v) -> Any:
    return cls("geometry_msgs/msg/Vector3")(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def point(v) -> Any:
    return cls("geometry_msgs/msg/Point")(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def rotate_to_body(q_wxyz: np.ndarray, v_world: np.ndarray) -> tuple[float, float, float]:
    """R(q)^T v: a world-frame vector in the body frame of orientation q (w x y z)."""
    w, x, y, z = (float(c) for c in q_wxyz)
    a, b, c = (float(c) for c in v_world)
    # R^T v = v - 2w (u x v) + 2 u x (u x v), u = (x, y, z): the conjugate quaternion's rotation
    cx, cy, cz = y * c - z * b, z * a - x * c, x * b - y * a
    dx, dy, dz = y * cz - z * cy, z * cx - x * cz, x * cy - y * cx
    return a - 2.0 * w * cx + 2.0 * dx, b - 2.0 * w * cy + 2.0 * dy, c - 2.0 * w * cz + 2.0 * dz


def joint_state(t_s: float, names: list[str], q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> Any:
    return cls(JOINT_STATE)(header=header(t_s, ""), name=names, position=np.array(q, float),
                            velocity=np.array(dq, float), effort=np.array(tau, float))


_ZERO36 = np.zeros(36)


def odometry(t_s: float, i: int, pos: np.ndarray, q_wxyz: np.ndarray, vel_world: np.ndarray,
             omega_body: np.ndarray) -> Any:
    """nav_msgs/Odometry: pose in ``world``, twist in the trunk frame (child_frame_id), as REP-105 has it."""
    C = typestore().types
    pose = C["geometry_msgs/msg/PoseWithCovariance"](
        pose=C["geometry_msgs/msg/Pose"](position=point(pos), orientation=xyzw(q_wxyz)), covariance=_ZERO36.copy())
    twist = C["geometry_msgs/msg/TwistWithCovariance"](
        twist=C["geometry_msgs/msg/Twist"](linear=vec3(rotate_to_body(q_wxyz, vel_world)), angular=vec3(omega_body)),
        covariance=_ZERO36.copy())
    return cls(ODOMETRY)(header=header(t_s, WORLD_FRAME), child_frame_id=trunk_frame(i), pose=pose, twist=twist)


_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def transform(t_s: float, parent: str, child: str, pos, q_wxyz=_IDENTITY) -> Any:
    C = typestore().types
    return C["geometry_msgs/msg/TransformStamped"](
        header=header(t_s, parent), child_frame_id=child,
        transform=C["geometry_msgs/msg/Transform"](translation=vec3(pos), rotation=xyzw(q_wxyz)))


def tf_message(transforms: list[Any]) -> Any:
    return cls(TF)(transforms=transforms)


_F64X6 = struct.Struct("<6d")
_TIME = struct.Struct("<iI")


@lru_cache(maxsize=None)
def _header_tail(frame: str) -> tuple[bytes, int]:
    """CDR of Header.frame_id (uint32 length with the NUL, the bytes, the NUL) and the padding after
    it to the next 8-byte boundary; offsets count from the end of the 4-byte encapsulation header."""
    raw = frame.encode() + b"\0"
    end = 8 + 4 + len(raw)  # stamp (8), length (4), string
    return struct.pack("<I", len(raw)) + raw, -end % 8


def foot_wrench_cdr(t_s: float, i: int, leg: str, fz: float) -> bytes:
    """``encode(foot_wrench(t_s, i, leg, (0, 0, fz)), WRENCH)``, byte for byte, packed directly
    (WrenchStamped is fixed-layout; 8 of them per sample make rosbags' generic path the main cost)."""
    ns = int(round(t_s * 1e9))
    tail, pad = _header_tail(foot_frame(i, leg))
    return (b"\x00\x01\x00\x00" + _TIME.pack(ns // 1_000_000_000, ns % 1_000_000_000) + tail + b"\0" * pad
            + _F64X6.pack(0.0, 0.0, float(fz), 0.0, 0.0, 0.0))


def foot_wrench(t_s: float, i: int, leg: str, force_world: np.ndarray) -> Any:
    """The ground reaction force on one foot, in its (world-aligned) foot frame; torque zero (a point contact)."""
    C = typestore().types
    return cls(WRENCH)(header=header(t_s, foot_frame(i, leg)),
                       wrench=C["geometry_msgs/msg/Wrench"](force=vec3(force_world), torque=vec3((0.0, 0.0, 0.0))))


def _color(r: float, g: float, b: float, a: float = 1.0) -> Any:
    return cls("std_msgs/msg/ColorRGBA")(r=r, g=g, b=b, a=a)


def _marker(t_s: float, ns: str, mid: int, mtype: int, pos, scale, color, points=()) -> Any:
    C = typestore().types
    M = C["visualization_msgs/msg/Marker"]
    return M(header=header(t_s, WORLD_FRAME), ns=ns, id=mid, type=mtype, action=M.ADD,
             pose=C["geometry_msgs/msg/Pose"](position=point(pos), orientation=xyzw(_IDENTITY)),
             scale=vec3(scale), color=color,
             lifetime=C["builtin_interfaces/msg/Duration"](sec=0, nanosec=0), frame_locked=False,
             points=[point(p) for p in points], colors=[], texture_resource="",
             texture=C["sensor_msgs/msg/CompressedImage"](header=header(0.0, ""), format="",
                                                           data=np.zeros(0, np.uint8)),
             uv_coordinates=[], text="", mesh_resource="", mesh_file=C["visualization_msgs/msg/MeshFile"](
                 filename="", data=np.zeros(0, np.uint8)), mesh_use_embedded_materials=False)


OBSTACLE_HEIGHT_M = 0.5


def obstacle_markers(t_s: float, xy_r: np.ndarray) -> Any:
    """One CYLINDER per obstacle (rows x, y, radius), ``OBSTACLE_HEIGHT_M`` tall, in ``world``."""
    M = cls("visualization_msgs/msg/Marker")
    h = OBSTACLE_HEIGHT_M
    return cls(MARKERS)(markers=[
        _marker(t_s, "obstacles", k, M.CYLINDER, (x, y, h / 2), (2 * r, 2 * r, h), _color(0.8, 0.3, 0.2))
        for k, (x, y, r) in enumerate(np.asarray(xy_r, float).reshape(-1, 3))])


def plan_step(payload: bytes) -> int | None:
    """The step of a quadflock Plan's CDR payload without decoding it (its first field, a uint64), or
    None where the payload is not little-endian CDR; only to skip plans, never to act on one."""
    if len(payload) >= 12 and payload[:2] == b"\x00\x01":
        return struct.unpack_from("<Q", payload, 4)[0]
    return None


def planned_path(plan: Any) -> Any:
    """A quadflock Plan's predicted COM positions, x*_k[0:3] for k = 0..N, as one LINE_STRIP in
    ``world`` stamped with the plan's sim time."""
    M = cls("visualization_msgs/msg/Marker")
    n = int(plan.horizon)
    com = np.asarray(plan.x, float).reshape(n + 1, 12)[:, :3]
    i = int(plan.agent_id)
    return cls(MARKERS)(markers=[_marker(float(plan.sim_time), f"{robot_ns(i)}/plan", 0, M.LINE_STRIP, (0, 0, 0),
                                         (0.02, 0.0, 0.0), _color(0.2, 0.5, 0.9), points=com)])


# --------------------------------------------------------------------------- on qf/ and in the log
def qf_key(root: str, topic: str) -> str:
    """The key a standard topic travels on inside our own tree: ``qf/<team>/ros/robot_1/joint_states``
    (so a recorder of its own logs it); ``topic`` is its MCAP channel name (``/robot_1/joint_states``)."""
    return f"{root}/ros{topic}"


def log_channel(root: str, key: str) -> tuple[str, str] | None:
    """(MCAP channel name, standard type) of a ``qf_key``, or None."""
    prefix = f"{root}/ros/"
    if not key.startswith(prefix):
        return None
    topic = key[len(prefix) - 1:]
    typ = topic_type(topic)
    return None if typ is None else (topic, typ)
