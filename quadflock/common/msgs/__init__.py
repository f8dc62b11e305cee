"""ROS 2 CDR messages on the wire (and, byte for byte, in the MCAP log).

The ``.msg`` files beside this module are the definitions; `rosbags` builds the
(de)serialisers from them. The fixed-size types (the per-tick LowState, LowCmd, Odom) take a
cheap path (``fixed.py``: one struct pack, one structured-dtype view) laid out from the same
definitions, byte for byte rosbags' (its fallback for anything it cannot do exactly as
rosbags does). ``decode`` is the one gate every received payload goes
through: a truncated, malformed, wrong-shape or non-finite payload raises
``MessageError`` (one line, naming the type and the field) and must be dropped and
counted by the caller, never acted on.
"""
from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

from . import fixed

PACKAGE = "quadflock_msgs"
MSG_DIR = Path(__file__).resolve().parent
TYPES = ("TimingStats", "LowState", "Odom", "LowCmd", "Plan", "AgentStatus", "Obstacles", "Clock", "Fault")
SEPARATOR = "=" * 80


class MessageError(ValueError):
    """A payload that must not be acted on."""


def typename(short: str) -> str:
    return f"{PACKAGE}/msg/{short}"


def msg_text(short: str) -> str:
    return (MSG_DIR / f"{short}.msg").read_text()


@lru_cache(maxsize=1)
def typestore():
    store = get_typestore(Stores.EMPTY)
    defs: dict[str, Any] = {}
    for short in TYPES:
        defs.update(get_types_from_msg(msg_text(short), typename(short)))
    store.register(defs)
    return store


def _deps(short: str) -> list[str]:
    out = []
    for line in msg_text(short).splitlines():
        tok = line.split("#", 1)[0].split()
        if tok and "/" in tok[0]:
            dep = tok[0].split("/")[-1].split("[")[0]
            if dep not in out:
                out.append(dep)
    return out


def ros2msg_schema(short: str) -> str:
    """The ``ros2msg`` schema text of a type, dependencies appended as ROS 2 tools expect."""
    parts = [msg_text(short)]
    for dep in _deps(short):
        parts.append(f"{SEPARATOR}\nMSG: {PACKAGE}/{dep}\n{msg_text(dep)}")
    return "\n".join(parts)


def cls(short: str):
    return typestore().types[typename(short)]


@lru_cache(maxsize=None)
def _fixed_codec(short: str) -> fixed.FixedCodec | None:
    """The cheap codec of a fixed-size type (None for the others), its length checked against rosbags'."""
    codec = fixed.build(cls(short), typestore().fielddefs[typename(short)][1])
    if codec is not None and codec.size != fixed_size(short):
        raise AssertionError(f"{short}: fixed layout {codec.size} bytes, rosbags {fixed_size(short)}")
    return codec


def _encode_generic(msg: Any, short: str) -> bytes:
    """rosbags' serialiser: every type, and whatever the fixed codec declines."""
    return bytes(typestore().serialize_cdr(msg, typename(short)))


def encode(msg: Any, short: str) -> bytes:
    """The CDR payload (little-endian, with its header) of a message."""
    codec = _fixed_codec(short)
    out = codec.encode(msg) if codec is not None else None
    return out if out is not None else _encode_generic(msg, short)


def packer(short: str):
    """``FixedCodec.pack`` of a fixed-size type (LowState, Odom, LowCmd): its payload from field values,
    arrays as raw bytes, without a message object or encode's checks (the sim-host's 1 kHz path)."""
    codec = _fixed_codec(short)
    if codec is None:
        raise TypeError(f"{short}: not a fixed-size type")
    return codec.pack


_FLOATS = ("float32", "float64")


@lru_cache(maxsize=None)
def _float_fields(short: str) -> tuple[tuple[str, str], ...]:
    """(field, kind) of every float-carrying field of a type: 'a' array, 's' scalar, 'n:T' nested T."""
    out = []
    for name, (node, arg) in typestore().fielddefs[typename(short)][1]:
        if node == 1 and arg[0] in _FLOATS:  # base type
            out.append((name, "s"))
        elif node in (3, 4) and arg[0][0] == 1 and arg[0][1][0] in _FLOATS:  # array / sequence of floats
            out.append((name, "a"))
        elif node == 2:  # nested message
            out.append((name, "n:" + arg.split("/")[-1]))
    return tuple(out)


@lru_cache(maxsize=64)
def _zeros(n: int) -> np.ndarray:
    return np.zeros(n)


def _check_finite(msg: Any, short: str) -> None:
    # An array is finite iff its dot product with zeros is: inf * 0 and nan * 0 are nan,
    # and no finite value overflows (one BLAS call, no temporary).
    for name, kind in _float_fields(short):
        v = getattr(msg, name)
        if kind == "a":
            if v.size and not math.isfinite(v.dot(_zeros(v.size))):
                raise MessageError(f"{short}.{name}: non-finite value")
        elif kind == "s":
            if not math.isfinite(v):
                raise MessageError(f"{short}.{name}: non-finite value")
        else:
            _check_finite(v, kind[2:])


@lru_cache(maxsize=None)
def fixed_size(short: str) -> int:
    """The CDR length of every message of a type with fixed-size fields only (LowState, Odom, LowCmd)."""
    store = typestore()
    kw = {}
    for name, (node, arg) in store.fielddefs[typename(short)][1]:
        if node == 1:
            kw[name] = 0.0 if arg[0] in _FLOATS else False if arg[0] == "bool" else 0
        elif node == 3:  # fixed array
            kw[name] = np.zeros(arg[1], bool if arg[0][1][0] == "bool" else float)
        else:
            raise TypeError(f"{short}.{name}: not a fixed-size field")
    return len(_encode_generic(cls(short)(**kw), short))


def _decode_generic(payload: bytes | bytearray | memoryview, short: str) -> Any:
    """rosbags' deserialiser and the finite check: every type, and whatever the fixed codec declines
    (a big-endian payload, a length rosbags may refuse). The oracle of the fixed path's tests."""
    try:
        msg = typestore().deserialize_cdr(bytes(payload), typename(short))
    except Exception as exc:  # rosbags raises several types for bad bytes
        raise MessageError(f"{short}: malformed payload ({len(payload)} bytes): {type(exc).__name__}") from None
    _check_finite(msg, short)
    return msg


def decode(payload: bytes | bytearray | memoryview, short: str) -> Any:
    """Deserialise and validate; raise MessageError on anything not to be acted on."""
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise MessageError(f"{short}: payload is {type(payload).__name__}, not bytes")
    codec = _fixed_codec(short)
    got = codec.decode(bytes(payload)) if codec is not None else None
    if got is None:
        return _decode_generic(payload, short)
    msg, finite = got
    if not finite:
        _check_finite(msg, short)  # raises, naming the first non-finite field
    return msg


PLAN_MAX_TS_S = 1.0  # a plan's knots further apart than this are no MPC's
PLAN_MAX_HORIZON = 1000
PLAN_MAX_ABS = 1.0e6  # predicted states (m, m/s, rad, rad/s) beyond this would overflow the HOCBF's squares


# Fixed-shape helpers: the contracts on array lengths that CDR alone does not check
# (dynamic sequences in Plan and Obstacles).
def check_plan(msg: Any) -> Any:
    n = int(msg.horizon)
    if n < 1 or msg.x.shape != ((n + 1) * 12,) or msg.u.shape != (n * 12,):
        raise MessageError(
            f"Plan.x/u: shape {msg.x.shape}/{msg.u.shape} does not match horizon {n} "
            f"(expected {(n + 1) * 12}/{n * 12})"
        )
    if not 0 < msg.ts <= PLAN_MAX_TS_S:
        raise MessageError(f"Plan.ts: must be in (0, {PLAN_MAX_TS_S}] s, got {msg.ts}")
    if n > PLAN_MAX_HORIZON:
        raise MessageError(f"Plan.horizon: {n} > {PLAN_MAX_HORIZON}")
    if msg.x.size and np.abs(msg.x).max() > PLAN_MAX_ABS:
        raise MessageError(f"Plan.x: |value| > {PLAN_MAX_ABS:g} (finite but not a robot's state)")
    return msg


def check_obstacles(msg: Any) -> Any:
    if not (msg.x.shape == msg.y.shape == msg.radius.shape):
        raise MessageError(f"Obstacles: x/y/radius lengths differ {msg.x.shape}/{msg.y.shape}/{msg.radius.shape}")
    if (msg.radius <= 0).any():
        raise MessageError("Obstacles.radius: must be > 0")
    return msg


QUAT_NORM2_TOL = 0.2  # an orientation quaternion's squared norm is 1; random bytes' almost never within this


def _check_quat(q: Any, where: str) -> None:
    w, x, y, z = q.tolist()  # Python floats: a huge finite value squares to inf (refused below), no warning
    n2 = w * w + x * x + y * y + z * z
    if not abs(n2 - 1.0) <= QUAT_NORM2_TOL:
        raise MessageError(f"{where}: not a unit quaternion (|q|^2 = {n2:.3g})")


def check_lowstate(msg: Any) -> Any:
    _check_quat(msg.imu_quaternion, "LowState.imu_quaternion")
    return msg


def check_odom(msg: Any) -> Any:
    _check_quat(msg.orientation, "Odom.orientation")
    return msg


CLOCK_MODES = ("lockstep", "realtime")
CLOCK_STATES = ("waiting", "running", "finished", "aborted")


def check_clock(msg: Any) -> Any:
    if msg.mode not in CLOCK_MODES or msg.state not in CLOCK_STATES:
        raise MessageError(f"Clock.mode/state: {msg.mode!r}/{msg.state!r} not in {CLOCK_MODES}/{CLOCK_STATES}")
    return msg


_CHECKS = {"Plan": check_plan, "Obstacles": check_obstacles, "Clock": check_clock, "LowState": check_lowstate,
           "Odom": check_odom}


def decode_checked(payload: bytes | bytearray | memoryview, short: str) -> Any:
    msg = decode(payload, short)
    check = _CHECKS.get(short)
    return check(msg) if check else msg
