"""The wire (DESIGN.md "Encoding", "Contracts"): every message round-trips through CDR; the
``ros2msg`` schemas stand alone for outside readers; ``decode``/``decode_checked`` is the
one gate: anything it returns is a well-formed, finite message, anything else is a
``MessageError`` (never another exception)."""
from __future__ import annotations

import dataclasses
import math
import struct

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from quadflock.common import msgs
from quadflock.common.msgs import MessageError

TYPES = msgs.TYPES
SETTINGS = settings(derandomize=True, database=None, deadline=None, max_examples=120,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

_INT_RANGES = {"uint8": (0, 2**8 - 1), "uint16": (0, 2**16 - 1), "uint32": (0, 2**32 - 1), "uint64": (0, 2**64 - 1),
               "int8": (-(2**7), 2**7 - 1), "int16": (-(2**15), 2**15 - 1), "int32": (-(2**31), 2**31 - 1),
               "int64": (-(2**63), 2**63 - 1)}
_FLOATS = ("float32", "float64")
_NP = {"bool": np.bool_, "float64": np.float64, "float32": np.float32, "uint8": np.uint8, "uint16": np.uint16,
       "uint32": np.uint32, "uint64": np.uint64, "int8": np.int8, "int16": np.int16, "int32": np.int32,
       "int64": np.int64}


def fields(short: str):
    """(name, node, arg) of a type, from rosbags' parsed definition (Nodetype 1 base, 2 name, 3 array, 4 sequence)."""
    return [(name, int(node), arg) for name, (node, arg) in msgs.typestore().fielddefs[msgs.typename(short)][1]]


def _scalar(base: str, finite_floats=True):
    if base == "bool":
        return st.booleans()
    if base == "string":
        return st.text(alphabet=st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=20)
    if base in _FLOATS:
        return st.floats(allow_nan=False, allow_infinity=False, width=64 if base == "float64" else 32,
                         min_value=-1e12, max_value=1e12)
    lo, hi = _INT_RANGES[base]
    return st.integers(lo, hi)


@st.composite
def messages(draw, short: str):
    """A valid message of type ``short`` (finite floats; any lengths for sequences)."""
    values = {}
    for name, node, arg in fields(short):
        if node == 1:
            values[name] = draw(_scalar(arg[0]))
        elif node == 2:
            values[name] = draw(messages(arg.split("/")[-1]))
        else:
            (bnode, (base, _)), length = arg
            assert bnode == 1, f"{short}.{name}: arrays of messages are not generated"
            n = length if node == 3 else draw(st.integers(0, 40))
            values[name] = np.array(draw(st.lists(_scalar(base), min_size=n, max_size=n)), dtype=_NP[base])
    return msgs.cls(short)(**values)


@st.composite
def plans(draw, valid_shape=True):
    n = draw(st.integers(1, 15))
    f = st.floats(-1e6, 1e6, allow_nan=False)
    nx, nu = ((n + 1) * 12, n * 12) if valid_shape else (draw(st.integers(0, 200)), draw(st.integers(0, 200)))
    return msgs.cls("Plan")(step=draw(st.integers(0, 2**64 - 1)), sim_time=draw(f), agent_id=draw(st.integers(0, 255)),
                            horizon=n, ts=draw(st.floats(1e-4, 1.0)), x=np.array(draw(st.lists(f, min_size=nx, max_size=nx))),
                            u=np.array(draw(st.lists(f, min_size=nu, max_size=nu))), status=draw(st.integers(0, 3)),
                            solver="s", solve_ms=draw(st.floats(0, 100)))


def msg_fields(obj):
    """The message's fields (not its constants, not rosbags' ``__msgtype__``), in definition order."""
    return [n for n, _ in msgs.typestore().fielddefs[obj.__msgtype__][1]]


def assert_equal_msgs(a, b) -> None:
    assert type(a) is type(b)
    for fname in msg_fields(a):
        x, y = getattr(a, fname), getattr(b, fname)
        if dataclasses.is_dataclass(x):
            assert_equal_msgs(x, y)
        elif isinstance(x, np.ndarray):
            assert x.dtype.kind == np.asarray(y).dtype.kind, fname
            np.testing.assert_array_equal(x, y, err_msg=fname)
        else:
            assert x == y, fname


def float_paths(obj, prefix=""):
    """Every float-carrying (path, value) of a decoded message: project code not used."""
    for fname in msg_fields(obj):
        v = getattr(obj, fname)
        if dataclasses.is_dataclass(v):
            yield from float_paths(v, prefix + fname + ".")
        elif isinstance(v, np.ndarray) and v.dtype.kind == "f":
            yield prefix + fname, v
        elif isinstance(v, float):
            yield prefix + fname, v


def assert_valid(msg, short: str) -> None:
    """What the gate promises about anything it lets through."""
    assert isinstance(msg, msgs.cls(short))
    for path, v in float_paths(msg):
        assert np.isfinite(v).all(), f"{short}.{path} non-finite got through: {v}"
    msgs.decode(msgs.encode(msg, short), short)  # and it is a message we could put back on the wire


def gate(payload: bytes, short: str, checked: bool = False):
    """Either a MessageError (returns None) or a valid message (returned); any other exception fails the test."""
    fn = msgs.decode_checked if checked else msgs.decode
    try:
        m = fn(payload, short)
    except MessageError as exc:
        s = str(exc)
        assert "\n" not in s and s.startswith(short), s
        return None
    assert_valid(m, short)
    if checked and short == "Plan":
        n = int(m.horizon)
        assert n >= 1 and m.x.shape == ((n + 1) * 12,) and m.u.shape == (n * 12,) and m.ts > 0
    if checked and short == "Obstacles":
        assert m.x.shape == m.y.shape == m.radius.shape and (m.radius > 0).all()
    return m


# --------------------------------------------------------------------------- round trips
def test_every_type_is_registered():
    assert set(TYPES) == {p.stem for p in msgs.MSG_DIR.glob("*.msg")}
    for short in TYPES:
        assert msgs.typename(short) in msgs.typestore().types


@pytest.mark.parametrize("short", TYPES)
@SETTINGS
@given(data=st.data())
def test_round_trip(short, data):
    m = data.draw(messages(short))
    b = msgs.encode(m, short)
    assert isinstance(b, bytes)
    back = msgs.decode(b, short)
    assert_equal_msgs(m, back)
    assert msgs.encode(back, short) == b  # wire bytes are stable
    assert msgs.decode(bytearray(b), short) is not None and msgs.decode(memoryview(b), short) is not None


@SETTINGS
@given(plans())
def test_plan_round_trip_checked(plan):
    back = msgs.decode_checked(msgs.encode(plan, "Plan"), "Plan")
    assert_equal_msgs(plan, back)
    assert back.x.reshape(int(back.horizon) + 1, 12).shape[1] == 12


def test_constants():
    P = msgs.cls("Plan")
    assert (P.STATUS_OPTIMAL, P.STATUS_ACCEPTABLE, P.STATUS_FALLBACK, P.STATUS_PLACEHOLDER) == (0, 1, 2, 3)


# --------------------------------------------------------------------------- schemas for outside readers
@pytest.mark.parametrize("short", TYPES)
def test_ros2msg_schema_parses_standalone_with_rosbags(short):
    """A fresh typestore built from the schema text alone (no .msg files) decodes our bytes the same."""
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    text = msgs.ros2msg_schema(short)
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, msgs.typename(short)))
    m = _sample(short)
    b = msgs.encode(m, short)
    other = store.deserialize_cdr(b, msgs.typename(short))
    for fname in msg_fields(m):
        x, y = getattr(m, fname), getattr(other, fname)
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)
        elif dataclasses.is_dataclass(x):
            assert dataclasses.astuple(x) == dataclasses.astuple(y)
        else:
            assert x == y
    assert bytes(store.serialize_cdr(other, msgs.typename(short))) == b


@pytest.mark.parametrize("short", TYPES)
def test_ros2msg_schema_parses_standalone_with_mcap_ros2(short):
    from mcap_ros2._dynamic import generate_dynamic

    decoders = generate_dynamic(msgs.typename(short), msgs.ros2msg_schema(short))
    m = _sample(short)
    decoded = decoders[msgs.typename(short)](msgs.encode(m, short))
    for fname in msg_fields(m):
        x, y = getattr(m, fname), getattr(decoded, fname)
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, np.asarray(y))
        elif dataclasses.is_dataclass(x):
            for gname in msg_fields(x):
                assert getattr(x, gname) == getattr(y, gname)
        else:
            assert x == y, fname


@pytest.mark.parametrize("short", TYPES)
def test_schema_names_its_dependencies(short):
    text = msgs.ros2msg_schema(short)
    for name, node, arg in fields(short):
        if node == 2:
            dep = arg.split("/")[-1]
            assert f"MSG: {msgs.PACKAGE}/{dep}\n" in text


def _sample(short: str):
    """A deterministic, non-trivial message of each type."""
    rng = np.random.default_rng(sum(map(ord, short)))
    values = {}
    for name, node, arg in fields(short):
        if node == 1:
            base = arg[0]
            values[name] = (True if base == "bool" else f"{short}-{name}" if base == "string"
                            else float(rng.normal()) if base in _FLOATS else int(rng.integers(1, 200)))
        elif node == 2:
            values[name] = _sample(arg.split("/")[-1])
        else:
            (_b, (base, _)), length = arg
            n = length if node == 3 else 7
            if base == "bool":
                values[name] = rng.integers(0, 2, n).astype(bool)
            elif base in _FLOATS:
                values[name] = rng.normal(size=n)
            else:
                values[name] = rng.integers(0, 100, n).astype(_NP[base])
    if short == "Plan":
        values.update(horizon=3, ts=0.01, x=rng.normal(size=48), u=rng.normal(size=36))
    if short == "Obstacles":
        values.update(x=rng.normal(size=3), y=rng.normal(size=3), radius=np.array([0.1, 0.2, 0.3]))
    return msgs.cls(short)(**values)


# --------------------------------------------------------------------------- the gate, property-tested
@pytest.mark.parametrize("checked", [False, True], ids=["decode", "decode_checked"])
@pytest.mark.parametrize("short", TYPES)
@SETTINGS
@given(data=st.data())
def test_truncated_payload_is_refused(short, checked, data):
    b = msgs.encode(data.draw(messages(short)), short)
    cut = data.draw(st.integers(0, len(b) - 1))
    # A CDR payload may end in up to 3 alignment bytes; cutting deeper than that must fail.
    if cut < len(b) - 3:
        with pytest.raises(MessageError):
            (msgs.decode_checked if checked else msgs.decode)(b[:cut], short)
    else:
        gate(b[:cut], short, checked)


@pytest.mark.parametrize("checked", [False, True], ids=["decode", "decode_checked"])
@pytest.mark.parametrize("short", TYPES)
@SETTINGS
@given(payload=st.one_of(st.binary(max_size=600),
                         st.binary(min_size=4, max_size=600).map(lambda b: b"\x00\x01\x00\x00" + b[4:]),
                         st.binary(min_size=4, max_size=600).map(lambda b: b"\x00\x00\x00\x00" + b[4:])))
def test_random_bytes_never_escape_the_gate(short, checked, payload):
    gate(payload, short, checked)


@pytest.mark.parametrize("short", TYPES)
@SETTINGS
@given(data=st.data())
def test_bit_flipped_payload_never_escapes_the_gate(short, data):
    b = bytearray(msgs.encode(data.draw(messages(short)), short))
    for _ in range(data.draw(st.integers(1, 8))):
        i = data.draw(st.integers(0, len(b) - 1))
        b[i] = data.draw(st.integers(0, 255))
    gate(bytes(b), short)
    gate(bytes(b), short, checked=True)


@pytest.mark.parametrize("short", TYPES)
@SETTINGS
@given(data=st.data())
def test_oversized_payload_never_escapes_the_gate(short, data):
    b = msgs.encode(data.draw(messages(short)), short)
    extra = data.draw(st.one_of(st.binary(min_size=1, max_size=64), st.just(b"\x00" * 100_000),
                                st.just(b"\xff" * 4096)))
    m = gate(b + extra, short)
    gate(b + extra, short, checked=True)
    if m is not None:
        assert len(extra) <= 3, f"{len(extra)} trailing bytes accepted"


def test_huge_payload_is_refused_quickly():
    import time

    for short in TYPES:
        t0 = time.perf_counter()
        with pytest.raises(MessageError):
            msgs.decode(b"\x00\x01\x00\x00" + b"\xff" * (8 << 20), short)
        assert time.perf_counter() - t0 < 2.0


@pytest.mark.parametrize("short", TYPES)
@SETTINGS
@given(data=st.data())
def test_another_types_bytes_never_escape_the_gate(short, data):
    other = data.draw(st.sampled_from([t for t in TYPES if t != short]))
    b = msgs.encode(data.draw(messages(other)), other)
    gate(b, short)
    gate(b, short, checked=True)


@pytest.mark.parametrize("short", [t for t in TYPES if any(True for _ in float_paths(_sample(t)))])
@SETTINGS
@given(data=st.data(), bad=st.sampled_from([math.nan, math.inf, -math.inf]))
def test_non_finite_payload_is_refused(short, data, bad):
    m = data.draw(messages(short)) if short not in ("Plan", "Obstacles") else _sample(short)
    paths = [p for p, v in float_paths(m) if not (isinstance(v, np.ndarray) and v.size == 0)]
    path = data.draw(st.sampled_from(paths))
    *outer, leaf = path.split(".")
    holder = m
    for o in outer:
        holder = getattr(holder, o)
    v = getattr(holder, leaf)
    if isinstance(v, np.ndarray):
        v = v.copy()
        v[data.draw(st.integers(0, v.size - 1))] = bad
        setattr(holder, leaf, v)
    else:
        setattr(holder, leaf, bad)
    b = msgs.encode(m, short)
    for fn in (msgs.decode, msgs.decode_checked):
        with pytest.raises(MessageError) as ei:
            fn(b, short)
        assert "non-finite" in str(ei.value) and leaf in str(ei.value)


@pytest.mark.parametrize("short", TYPES)
def test_every_float_field_is_guarded(short):
    """Each float scalar and each float array element, one at a time, NaN -> refused (no sampling)."""
    base = msgs.encode(_sample(short), short)
    m0 = _sample(short)
    for path, v in list(float_paths(m0)):
        n = v.size if isinstance(v, np.ndarray) else 1
        for k in range(n):
            m = msgs.decode(base, short)
            *outer, leaf = path.split(".")
            holder = m
            for o in outer:
                holder = getattr(holder, o)
            val = getattr(holder, leaf)
            if isinstance(val, np.ndarray):
                val = val.copy()
                val[k] = np.nan
                setattr(holder, leaf, val)
            else:
                setattr(holder, leaf, np.nan)
            with pytest.raises(MessageError):
                msgs.decode(msgs.encode(m, short), short)


def test_huge_finite_values_pass_the_gate_finite():
    """The gate refuses non-finite values only: huge finite values pass (the shim clips torques),
    and checking them neither overflows nor warns."""
    m = _sample("LowCmd")
    for tau in (np.full(12, 1e308), np.array([1e308, -1e308] * 6), np.full(12, -1.7e308)):
        m.tau = tau
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert_valid(msgs.decode(msgs.encode(m, "LowCmd"), "LowCmd"), "LowCmd")
    m.tau = np.full(12, 1e308)
    m.tau[3] = np.inf
    with pytest.raises(MessageError):
        msgs.decode(msgs.encode(m, "LowCmd"), "LowCmd")


# --------------------------------------------------------------------------- Plan / Obstacles shape checks
def _plan(n=10, nx=None, nu=None, ts=0.01):
    nx = (n + 1) * 12 if nx is None else nx
    nu = n * 12 if nu is None else nu
    return msgs.cls("Plan")(step=3, sim_time=0.03, agent_id=1, horizon=n, ts=ts, x=np.zeros(nx), u=np.zeros(nu),
                            status=3, solver="placeholder", solve_ms=0.1)


def test_plan_good_shape_passes():
    p = msgs.decode_checked(msgs.encode(_plan(), "Plan"), "Plan")
    assert p.x.shape == (132,) and p.u.shape == (120,)


@pytest.mark.parametrize("kw,field", [
    ({"nx": 131}, "Plan.x/u"), ({"nx": 144}, "Plan.x/u"), ({"nu": 119}, "Plan.x/u"), ({"nu": 132}, "Plan.x/u"),
    ({"nx": 0, "nu": 0}, "Plan.x/u"), ({"n": 0, "nx": 12, "nu": 0}, "Plan.x/u"),
    ({"n": 5, "nx": 132, "nu": 120}, "Plan.x/u"),  # horizon disagrees with the arrays
    ({"ts": 0.0}, "Plan.ts"), ({"ts": -0.01}, "Plan.ts"),
], ids=["x-short", "x-long", "u-short", "u-long", "empty", "horizon0", "horizon-mismatch", "ts0", "ts-neg"])
def test_plan_bad_shape_refused(kw, field):
    b = msgs.encode(_plan(**kw), "Plan")
    msgs.decode(b, "Plan")  # CDR alone accepts it
    with pytest.raises(MessageError) as ei:
        msgs.decode_checked(b, "Plan")
    assert str(ei.value).startswith(field) and "\n" not in str(ei.value)


@SETTINGS
@given(plans(valid_shape=False))
def test_plan_shape_property(plan):
    n = int(plan.horizon)
    ok = plan.x.size == (n + 1) * 12 and plan.u.size == n * 12
    b = msgs.encode(plan, "Plan")
    if ok:
        msgs.decode_checked(b, "Plan")
    else:
        with pytest.raises(MessageError):
            msgs.decode_checked(b, "Plan")


def _obstacles(x, y, r):
    return msgs.cls("Obstacles")(sim_time=0.0, x=np.array(x, float), y=np.array(y, float), radius=np.array(r, float),
                                 uncertainty_m=0.0)


def test_obstacles_checks():
    ok = msgs.encode(_obstacles([1, 2], [0, 0], [0.1, 0.2]), "Obstacles")
    assert msgs.decode_checked(ok, "Obstacles").x.shape == (2,)
    assert msgs.decode_checked(msgs.encode(_obstacles([], [], []), "Obstacles"), "Obstacles").x.shape == (0,)
    for bad in (_obstacles([1, 2], [0], [0.1, 0.2]), _obstacles([1], [0], [0.0]), _obstacles([1], [0], [-1.0])):
        with pytest.raises(MessageError):
            msgs.decode_checked(msgs.encode(bad, "Obstacles"), "Obstacles")


def test_message_error_is_one_line_and_names_the_type():
    with pytest.raises(MessageError) as ei:
        msgs.decode(b"\x00\x01\x00\x00garbage", "LowCmd")
    s = str(ei.value)
    assert s.startswith("LowCmd") and "\n" not in s
    assert issubclass(MessageError, ValueError)


# --------------------------------------------------------------------------- the fixed-size fast path
# The fixed-size types (the per-tick LowState, LowCmd and Odom; TimingStats) take ``msgs.fixed``
# (one struct pack, one np.frombuffer); rosbags' generic path (``_encode_generic``/``_decode_generic``)
# is the oracle: the same bytes out, the same message (field for field, dtype, flags, bool bytes)
# or the same MessageError text back.
FIXED = ("LowState", "LowCmd", "Odom", "TimingStats")


def test_fixed_codec_serves_the_fixed_size_types_only():
    for short in TYPES:
        codec = msgs._fixed_codec(short)
        assert (codec is not None) == (short in FIXED), short
        if codec is not None:
            m = _sample(short)
            assert codec.size == msgs.fixed_size(short)
            assert codec.encode(m) is not None and codec.decode(msgs._encode_generic(m, short)) is not None


def _raw_scalar(base: str):
    """Any value of a base type, non-finite floats included (encode does not check them)."""
    if base in _FLOATS:
        return st.floats(width=64 if base == "float64" else 32)
    ranges = {**_INT_RANGES, "char": _INT_RANGES["uint8"], "byte": _INT_RANGES["int8"]}  # as rosbags packs them
    return st.booleans() if base == "bool" else st.integers(*ranges[base])


@st.composite
def raw_messages(draw, short: str, store=None, name=None):
    """A message of a fixed-size type with any field values: non-finite floats, bool arrays of any
    byte (rosbags copies them as they are)."""
    store = msgs.typestore() if store is None else store
    name = msgs.typename(short) if name is None else name
    values = {}
    for fname, (node, arg) in store.fielddefs[name][1]:
        if node == 1:
            values[fname] = draw(_raw_scalar(arg[0]))
        else:
            (_b, (base, _)), n = arg
            if base == "bool":
                values[fname] = np.array(draw(st.lists(st.integers(0, 255), min_size=n, max_size=n)), np.uint8).view(bool)
            else:
                values[fname] = np.array(draw(st.lists(_raw_scalar(base), min_size=n, max_size=n)), _NP[base])
    return store.types[name](**values)


def assert_identical_msgs(a, b) -> None:
    """Field for field the same object kinds: scalars' types and bits, arrays' dtype, shape, bytes and flags."""
    assert type(a) is type(b)
    for fname in (f.name for f in dataclasses.fields(a)):
        x, y = getattr(a, fname), getattr(b, fname)
        assert type(x) is type(y), fname
        if isinstance(x, np.ndarray):
            assert (x.dtype, x.shape, x.tobytes()) == (y.dtype, y.shape, y.tobytes()), fname
            assert (x.flags.writeable, x.flags.aligned, x.flags.c_contiguous) == \
                   (y.flags.writeable, y.flags.aligned, y.flags.c_contiguous), fname
        elif isinstance(x, float):
            assert struct.pack("<d", x) == struct.pack("<d", y), fname
        else:
            assert x == y, fname


def _outcome(fn, *args):
    """('ok', result) or ('error', exception class, its text)."""
    try:
        return ("ok", fn(*args))
    except Exception as exc:  # noqa: BLE001 - compared, not swallowed
        return ("error", type(exc), str(exc))


def _decode_today(payload, short: str):
    """The gate as it was before the fast path: the type check, then rosbags and the finite check."""
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise MessageError(f"{short}: payload is {type(payload).__name__}, not bytes")
    return msgs._decode_generic(payload, short)


def assert_same_decode(payload, short: str) -> None:
    got, want = _outcome(msgs.decode, payload, short), _outcome(_decode_today, payload, short)
    if want[0] == "error":
        assert want[1] is MessageError and got == want
    else:
        assert got[0] == "ok", got
        assert_identical_msgs(got[1], want[1])


@pytest.mark.parametrize("short", FIXED)
@SETTINGS
@given(data=st.data())
def test_fixed_encode_is_rosbags_bytes(short, data):
    m = data.draw(raw_messages(short))
    assert msgs._fixed_codec(short).encode(m) is not None
    assert msgs.encode(m, short) == msgs._encode_generic(m, short)


ODD_ARRAYS = {  # an array field as a caller might get it wrong: rosbags packs some (raw bytes), refuses others
    "int64": lambda v: v.view(np.int64) if v.dtype == np.float64 else v.astype(np.int64),
    "float32": lambda v: v.astype(np.float32),
    "list": list,
    "short": lambda v: v[:-1],
    "long": lambda v: np.r_[v, v[:1]],
    "strided": lambda v: np.repeat(v, 2)[::2],
    "2d": lambda v: v[:, None],
    "uint8": lambda v: v.view(np.uint8)[: len(v)],
    "masked": lambda v: np.ma.masked_array(v, mask=v != v),
    "big-endian": lambda v: v.astype(v.dtype.newbyteorder(">")),
}


@pytest.mark.parametrize("short", ("LowState", "LowCmd", "Odom"))
@SETTINGS
@given(data=st.data(), how=st.sampled_from(sorted(ODD_ARRAYS)),
       scalar=st.sampled_from([None, -1, 2**64, 1.5, "x", np.float64(2.0), np.uint8(3), True]))
def test_fixed_encode_of_odd_fields_is_rosbags_outcome(short, data, how, scalar):
    """Arrays of another dtype, length, stride or kind, scalars out of range or of another type:
    the same bytes as rosbags, or the same exception."""
    m = data.draw(raw_messages(short))
    names = [n for n, _ in fields_of(short, 3)]
    with np.errstate(over="ignore"):
        odd = ODD_ARRAYS[how](getattr(m, data.draw(st.sampled_from(names))))
    setattr(m, data.draw(st.sampled_from(names)), odd)
    if scalar is not None:
        setattr(m, data.draw(st.sampled_from([n for n, _ in fields_of(short, 1)])), scalar)
    got, want = _outcome(msgs.encode, m, short), _outcome(msgs._encode_generic, m, short)
    assert got[:2] == want[:2]


def fields_of(short: str, node: int):
    return [(name, arg) for name, n, arg in fields(short) if n == node]


def _payloads(short: str):
    """Valid payloads, random bytes of an accepted length (either header), truncations,
    extensions, bit flips, non-finite values, any bytes at all."""
    size = msgs.fixed_size(short)
    valid = raw_messages(short).map(lambda m: msgs._encode_generic(m, short))
    header = st.sampled_from([b"\x00\x01", b"\x00\x00", b"\x01\x00", b"\x00\x02"]).flatmap(
        lambda h: st.binary(min_size=2, max_size=2).map(lambda o: h + o))
    right_length = st.tuples(header, st.integers(size - 4, size - 1).flatmap(
        lambda n: st.binary(min_size=n, max_size=n))).map(b"".join)

    @st.composite
    def cut(draw):
        b = draw(valid)
        return b[:draw(st.integers(0, len(b) - 1))]

    @st.composite
    def extended(draw):
        return draw(valid) + draw(st.one_of(st.binary(min_size=1, max_size=64), st.just(b"\xff" * 4096)))

    @st.composite
    def flipped(draw):
        b = bytearray(draw(valid))
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(b) - 1))
            b[i] ^= 1 << draw(st.integers(0, 7)) if draw(st.booleans()) else draw(st.integers(0, 255))
        return bytes(b)

    return st.one_of(valid, right_length, cut(), extended(), flipped(), st.binary(max_size=2 * size))


@pytest.mark.parametrize("short", FIXED)
@settings(SETTINGS, max_examples=400)
@given(data=st.data())
def test_fixed_decode_is_rosbags_outcome(short, data):
    p = data.draw(_payloads(short))
    assert_same_decode(p, short)
    assert_same_decode(bytearray(p), short)
    assert_same_decode(memoryview(p), short)


@pytest.mark.parametrize("short", FIXED)
@SETTINGS
@given(data=st.data(), bad=st.sampled_from([math.nan, -math.nan, math.inf, -math.inf]))
def test_fixed_decode_of_a_non_finite_value_is_rosbags_error(short, data, bad):
    m = data.draw(messages(short))
    name, arg = data.draw(st.sampled_from([(n, a) for n, node, a in fields(short)
                                           if node in (1, 3) and (a[0] if node == 1 else a[0][1][0]) in _FLOATS]))
    v = getattr(m, name)
    if isinstance(v, np.ndarray):
        v = v.copy()
        v[data.draw(st.integers(0, v.size - 1))] = bad
    else:
        v = bad
    setattr(m, name, v)
    with pytest.raises(MessageError, match=f"{short}.{name}: non-finite"):
        msgs.decode(msgs.encode(m, short), short)
    assert_same_decode(msgs.encode(m, short), short)


@pytest.mark.parametrize("short", FIXED)
def test_fixed_decode_of_odd_payload_objects_is_rosbags_outcome(short):
    """Not bytes at all, memoryviews of another format (their len is not their byte count), another type's bytes."""
    b = msgs.encode(_sample(short), short)
    pad = b + b"\0" * (-len(b) % 4)
    for p in (None, 0, "x", b.hex(), list(b), memoryview(b).cast("B", (len(b),)), memoryview(pad).cast("I"),
              memoryview(pad[:-4]).cast("I"), *(msgs.encode(_sample(o), o) for o in TYPES)):
        assert_same_decode(p, short)


MIXED = """uint8 a
float64 b
bool c
int16 d
uint32 e
char f
byte g
float32 h
int64 i
bool[3] j
uint16[3] k
float32[3] l
int8 m
float64[2] n
float64[1] o
uint64 p
bool q
"""


@pytest.fixture(scope="module")
def mixed():
    """A type with every primitive at awkward offsets, in a typestore of its own."""
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    from quadflock.common.msgs import fixed

    name = "quadflock_test/msg/Mixed"
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(MIXED, name))
    codec = fixed.build(store.types[name], store.fielddefs[name][1])
    assert codec is not None
    return store, name, codec


@SETTINGS
@given(data=st.data())
def test_fixed_layout_of_every_primitive_is_rosbags(mixed, data):
    """Offsets, alignment and dtypes derived from the field definitions, checked on a type made for it:
    the codec's bytes are rosbags', and its decode of any bytes of an accepted length is rosbags'
    (bool scalars and bool bytes other than 0/1 included), finite flag and all."""
    store, name, codec = mixed
    m = data.draw(raw_messages("", store, name))
    want = _outcome(lambda: bytes(store.serialize_cdr(m, name)))
    got = codec.encode(m)
    assert got == want[1] if want[0] == "ok" else got is None
    body = data.draw(st.integers(codec.size - 4, codec.size - 1).flatmap(lambda n: st.binary(min_size=n, max_size=n)))
    raw = b"\x00\x01" + data.draw(st.binary(min_size=2, max_size=2)) + body
    msg, finite = codec.decode(raw)
    ref = store.deserialize_cdr(raw, name)
    assert_identical_msgs(msg, ref)
    floats = [getattr(ref, f) for f, (node, arg) in store.fielddefs[name][1]
              if (arg[0] if node == 1 else arg[0][1][0]) in _FLOATS]
    assert finite == all(np.isfinite(v).all() for v in floats)
    assert codec.decode(raw[:codec.size - 1]) is None and codec.decode(raw + b"\0" * 4) is None
    assert codec.decode(b"\x00\x00" + raw[2:]) is None  # big-endian: rosbags' to decode
