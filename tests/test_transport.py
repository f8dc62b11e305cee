"""The transport interface (DESIGN.md "Transports"): the in-process key matching agrees with
Zenoh's own; InprocTransport's ordering, remote_only and liveliness; ZenohTransport between
two sessions of one process."""
from __future__ import annotations

import threading
import time

import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import free_port, new_team
from quadflock.common.config import ZenohCfg
from quadflock.common.keys import Keys, parse_alive
from quadflock.common.transport import InprocBus, InprocTransport, ZenohTransport, key_matches, open_transport

SETTINGS = settings(derandomize=True, database=None, deadline=None, max_examples=600)

chunk = st.sampled_from(["a", "b", "c", "ab"])
keys_st = st.lists(chunk, min_size=1, max_size=5).map("/".join)
pattern_st = st.lists(st.one_of(chunk, st.just("*"), st.just("**")), min_size=1, max_size=6).map("/".join)


def zenoh_says(pattern: str, key: str) -> bool:
    return zenoh.KeyExpr.autocanonize(pattern).intersects(zenoh.KeyExpr(key))


# --------------------------------------------------------------------------- key matching
@SETTINGS
@given(pattern=pattern_st, key=keys_st)
def test_key_matches_agrees_with_zenoh(pattern, key):
    assert key_matches(pattern, key) == zenoh_says(pattern, key), (pattern, key)


@SETTINGS
@given(key=keys_st)
def test_key_matches_itself_and_double_star(key):
    assert key_matches(key, key)
    assert key_matches("**", key)
    assert key_matches(key + "/**", key)  # ** matches zero chunks, as in zenoh
    assert zenoh_says(key + "/**", key)


@pytest.mark.parametrize("pattern,key,expected", [
    ("qf/demo/**", "qf/demo/robot/1/lowstate", True),
    ("qf/demo/**", "qf/demox/robot/1/lowstate", False),
    ("qf/demo/agent/*/status", "qf/demo/agent/12/status", True),
    ("qf/demo/agent/*/status", "qf/demo/agent/1/2/status", False),
    ("qf/demo/alive/agent/*", "qf/demo/alive/agent/1", True),
    ("qf/demo/alive/**", "qf/demo/alive/simhost/0", True),
    ("qf/*/robot/1/lowcmd", "qf/demo/robot/1/lowcmd", True),
    ("qf/demo/robot/1/lowcmd", "qf/demo/robot/10/lowcmd", False),
    ("qf/**/lowcmd", "qf/demo/robot/1/lowcmd", True),
])
def test_key_matches_project_keys(pattern, key, expected):
    assert key_matches(pattern, key) is expected
    assert zenoh_says(pattern, key) is expected


def test_keys_layout():
    k = Keys("team1")
    assert k.lowstate(1) == "qf/team1/robot/1/lowstate"
    assert k.odom(2) == "qf/team1/robot/2/odom"
    assert k.lowcmd(1) == "qf/team1/robot/1/lowcmd"
    assert k.plan(3) == "qf/team1/agent/3/plan"
    assert k.status("*") == "qf/team1/agent/*/status"
    assert k.clock == "qf/team1/world/clock" and k.obstacles == "qf/team1/world/obstacles"
    assert k.alive("agent", 4) == "qf/team1/alive/agent/4"
    for key, short in [(k.lowstate(1), "LowState"), (k.odom(1), "Odom"), (k.lowcmd(7), "LowCmd"),
                       (k.plan(1), "Plan"), (k.status(1), "AgentStatus"), (k.obstacles, "Obstacles"),
                       (k.clock, "Clock")]:
        assert k.topic_type(key) == short
        assert key_matches(k.all, key)
    assert k.topic_type("qf/other/robot/1/lowstate") is None
    assert k.topic_type("qf/team1/robot/x/lowstate") is None
    assert k.topic_type(k.alive("agent", 1)) is None
    assert parse_alive(k.alive("agent", 4)) == ("agent", "4")
    assert parse_alive("qf/team1/robot/1/lowstate") is None
    for key in (k.alive("agent", 4), k.alive("simhost", 0)):
        assert key_matches(k.alive_all, key)


# --------------------------------------------------------------------------- in-process
def _rec():
    got = []
    return got, (lambda key, payload: got.append((key, payload)))


def test_inproc_delivery_order_and_matching():
    bus = InprocBus()
    a, b = InprocTransport(bus), InprocTransport(bus)
    order = []
    b.subscribe("x/**", lambda k, p: order.append(("first", k, p)))
    b.subscribe("x/*/y", lambda k, p: order.append(("second", k, p)))
    a.subscribe("x/1/y", lambda k, p: order.append(("third", k, p)))
    b.subscribe("z/**", lambda k, p: order.append(("never", k, p)))
    pub = a.publisher("x/1/y")
    for i in range(3):
        pub(bytes([i]))
    a.put("x/2", b"q")
    assert order == [(n, "x/1/y", bytes([i])) for i in range(3) for n in ("first", "second", "third")] + \
        [("first", "x/2", b"q")]


def test_inproc_delivery_is_synchronous_in_the_callers_thread():
    bus = InprocBus()
    a, b = InprocTransport(bus), InprocTransport(bus)
    threads = []
    b.subscribe("k", lambda k, p: threads.append(threading.get_ident()))
    a.put("k", b"")
    assert threads == [threading.get_ident()]


def test_inproc_remote_only():
    bus = InprocBus()
    a, b = InprocTransport(bus), InprocTransport(bus)
    got_a_remote, cb1 = _rec()
    got_a_any, cb2 = _rec()
    got_b, cb3 = _rec()
    a.subscribe("k/**", cb1, remote_only=True)
    a.subscribe("k/**", cb2)
    b.subscribe("k/**", cb3, remote_only=True)
    a.put("k/1", b"from-a")
    b.put("k/1", b"from-b")
    assert got_a_remote == [("k/1", b"from-b")]
    assert got_a_any == [("k/1", b"from-a"), ("k/1", b"from-b")]
    assert got_b == [("k/1", b"from-a")]


def test_inproc_unsubscribe_and_close():
    bus = InprocBus()
    a, b = InprocTransport(bus), InprocTransport(bus)
    got, cb = _rec()
    h = b.subscribe("k", cb)
    pub = a.publisher("k")  # declared before the change: routing must still be current
    pub(b"1")
    h.close()
    pub(b"2")
    h.close()  # twice is harmless
    got2, cb2 = _rec()
    b.subscribe("k", cb2)
    pub(b"3")
    b.close()
    pub(b"4")
    assert got == [("k", b"1")]
    assert got2 == [("k", b"3")]


def test_inproc_subscribe_during_delivery_is_safe():
    bus = InprocBus()
    a, b = InprocTransport(bus), InprocTransport(bus)
    got, cb = _rec()
    b.subscribe("k", lambda k, p: b.subscribe("k", cb) if p == b"1" else None)
    a.put("k", b"1")
    a.put("k", b"2")
    assert got == [("k", b"2")]


def test_inproc_liveliness():
    bus = InprocBus()
    a, b = InprocTransport(bus), InprocTransport(bus)
    t1 = a.declare_token("qf/t/alive/agent/1")
    seen = []
    b.watch_alive("qf/t/alive/agent/*", lambda k, alive: seen.append((k, alive)))
    assert seen == [("qf/t/alive/agent/1", True)]  # history: the existing token
    t2 = a.declare_token("qf/t/alive/agent/2")
    a.declare_token("qf/t/alive/simhost/0")  # not watched
    assert seen[-1] == ("qf/t/alive/agent/2", True) and len(seen) == 2
    t1.close()
    assert seen[-1] == ("qf/t/alive/agent/1", False)
    t1.close()  # twice: no second event
    assert len(seen) == 3
    # a second token on the same key: the key stays alive until the last goes
    t3 = b.declare_token("qf/t/alive/agent/2")
    assert len(seen) == 3
    t2.close()
    assert len(seen) == 3
    t3.close()
    assert seen[-1] == ("qf/t/alive/agent/2", False) and len(seen) == 4
    # closing a transport drops its tokens
    c = InprocTransport(bus)
    c.declare_token("qf/t/alive/agent/9")
    c.close()
    assert seen[-2:] == [("qf/t/alive/agent/9", True), ("qf/t/alive/agent/9", False)]


def test_inproc_watch_close_stops_events():
    bus = InprocBus()
    a, b = InprocTransport(bus), InprocTransport(bus)
    seen = []
    w = b.watch_alive("**", lambda k, alive: seen.append((k, alive)))
    w.close()
    a.declare_token("x").close()
    assert seen == []


def test_open_transport_kinds():
    bus = InprocBus()
    assert isinstance(open_transport("inproc", bus=bus), InprocTransport)
    with pytest.raises(ValueError, match="InprocBus"):
        open_transport("inproc")
    with pytest.raises(ValueError, match="unknown kind"):
        open_transport("carrier-pigeon")


# --------------------------------------------------------------------------- zenoh, two sessions
def _wait(pred, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


@pytest.fixture
def zpair():
    """Two Zenoh sessions over an explicit loopback endpoint, no multicast (nothing else can join)."""
    port = free_port()
    a = ZenohTransport(ZenohCfg(listen=[f"tcp/127.0.0.1:{port}"], multicast=False))
    b = None
    try:
        b = ZenohTransport(ZenohCfg(connect=[f"tcp/127.0.0.1:{port}"], multicast=False))
        yield a, b, f"qf/{new_team()}"
    finally:
        if b is not None:
            b.close()
        a.close()


@pytest.mark.zenoh
def test_zenoh_pub_sub(zpair):
    a, b, root = zpair
    got, lock = [], threading.Lock()

    def cb(k, p):
        with lock:
            got.append((k, p))

    b.subscribe(f"{root}/robot/*/lowstate", cb)
    pub = a.publisher(f"{root}/robot/1/lowstate")
    # the subscription may take a moment to propagate: send until the first sample arrives
    assert _wait(lambda: (pub(b"hello"), bool(got))[1], timeout=10.0), "no sample crossed"
    with lock:
        got.clear()
    for i in range(200):
        pub(i.to_bytes(2, "little"))
    data = lambda: [p for _k, p in got if p != b"hello"]  # noqa: E731 (warm-up samples may still be in flight)
    assert _wait(lambda: len(data()) >= 200)
    with lock:
        assert data() == [i.to_bytes(2, "little") for i in range(200)]  # ordered, none lost
        assert {k for k, _ in got} == {f"{root}/robot/1/lowstate"}
    a.put(f"{root}/robot/1/odom", b"x")  # not matched
    time.sleep(0.1)
    assert len(data()) == 200


@pytest.mark.zenoh
def test_zenoh_remote_only(zpair):
    a, b, root = zpair
    local_any, local_remote, remote = [], [], []
    a.subscribe(f"{root}/k", lambda k, p: local_any.append(p))
    a.subscribe(f"{root}/k", lambda k, p: local_remote.append(p), remote_only=True)
    b.subscribe(f"{root}/k", lambda k, p: remote.append(p))
    pub_a = a.publisher(f"{root}/k")
    assert _wait(lambda: (pub_a(b"a"), bool(remote))[1], timeout=10.0)
    pub_b = b.publisher(f"{root}/k")
    assert _wait(lambda: (pub_b(b"b"), bool(local_remote))[1], timeout=10.0)
    assert set(local_remote) == {b"b"}
    # each subscriber's callback runs on its own: b's sample may reach local_any a moment after local_remote
    assert _wait(lambda: b"b" in local_any, timeout=10.0) and b"a" in local_any


@pytest.mark.zenoh
def test_zenoh_liveliness(zpair):
    a, b, root = zpair
    seen, lock = [], threading.Lock()

    def cb(k, alive):
        with lock:
            seen.append((k, alive))

    tok = a.declare_token(f"{root}/alive/agent/1")
    b.watch_alive(f"{root}/alive/agent/*", cb)
    assert _wait(lambda: (f"{root}/alive/agent/1", True) in seen, timeout=10.0), seen  # history
    tok2 = a.declare_token(f"{root}/alive/agent/2")
    assert _wait(lambda: (f"{root}/alive/agent/2", True) in seen), seen
    tok.close()
    assert _wait(lambda: (f"{root}/alive/agent/1", False) in seen), seen  # the drop is seen
    assert (f"{root}/alive/agent/2", False) not in seen
    tok2.close()
    assert _wait(lambda: (f"{root}/alive/agent/2", False) in seen), seen


@pytest.mark.zenoh
def test_zenoh_session_close_drops_tokens():
    port = free_port()
    root = f"qf/{new_team()}"
    watcher = ZenohTransport(ZenohCfg(listen=[f"tcp/127.0.0.1:{port}"], multicast=False))
    other = ZenohTransport(ZenohCfg(connect=[f"tcp/127.0.0.1:{port}"], multicast=False))
    try:
        seen = []
        watcher.watch_alive(f"{root}/alive/**", lambda k, alive: seen.append((k, alive)))
        other.declare_token(f"{root}/alive/simhost/0")
        assert _wait(lambda: (f"{root}/alive/simhost/0", True) in seen, timeout=10.0), seen
        other.close()
        assert _wait(lambda: (f"{root}/alive/simhost/0", False) in seen), seen
        other.close()  # twice is harmless
    finally:
        other.close()
        watcher.close()
