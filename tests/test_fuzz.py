"""Bad input, fuzzed (issue 7, part 3): truncated, oversized, wrong-type, wrong-schema (another
message's bytes), random-bytes and non-finite payloads thrown at every handler a process
receives with: the sim-host's LowCmd (shim) and status handlers, the agent's LowState,
Odom, Plan, Obstacles and Clock handlers. None crashes, none is acted on (the shim's
command and torques, the agent's answers, neighbour buffer, obstacles and run state are
unchanged), and each is counted once, on its topic.

Handlers are called directly. Per topic: a hypothesis test over the payload kinds, and a
plain seeded loop for volume (``N_BAD`` bad messages per topic; ``-m slow`` runs ``N_SLOW``).
"""
from __future__ import annotations

import types

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import scenario_dict
from quadflock.common import msgs
from quadflock.common.config import ScenarioConfig, parse
from quadflock.common.keys import Keys
from quadflock.common.transport import InprocBus, InprocTransport

N_BAD = 10_000
N_SLOW = 100_000
SETTINGS = settings(derandomize=True, database=None, deadline=None, max_examples=300)
K = Keys("fz")
TYPES = ("LowState", "Odom", "LowCmd", "Plan", "AgentStatus", "Obstacles", "Clock")
KINDS = ("truncated", "oversized", "wrong_type", "wrong_schema", "random", "non_finite", "bad_field")


# --------------------------------------------------------------------------- good messages
def good(short: str, rng: np.random.Generator, tick: int = 5):
    """A valid message of ``short`` as the handler under test would act on it."""
    z12 = lambda: rng.normal(size=12)  # noqa: E731
    C = msgs.cls(short)
    if short == "LowState":
        q = rng.normal(size=4)
        return C(tick=tick, sim_time=tick * 1e-3, robot_id=1, q=z12(), dq=z12(), tau_est=z12(),
                 imu_quaternion=q / np.linalg.norm(q), imu_gyroscope=rng.normal(size=3),
                 imu_accelerometer=rng.normal(size=3), foot_contact=rng.random(4) < 0.5, foot_force=rng.random(4))
    if short == "Odom":
        return C(tick=tick, sim_time=tick * 1e-3, robot_id=1, position=rng.normal(size=3),
                 orientation=np.array([1.0, 0, 0, 0]), linear_velocity=rng.normal(size=3),
                 angular_velocity=rng.normal(size=3))
    if short == "LowCmd":
        return C(tick=tick, robot_id=1, tau=z12(), q_des=z12(), dq_des=z12(), kp=rng.random(12) * 50,
                 kd=rng.random(12))
    if short == "Plan":
        n = int(rng.integers(1, 12))
        return C(step=int(rng.integers(0, 1000)), sim_time=0.5, agent_id=2, horizon=n, ts=0.01,
                 x=rng.normal(size=(n + 1) * 12), u=rng.normal(size=n * 12), status=0, solver="rti", solve_ms=1.0)
    if short == "AgentStatus":  # every field zero / empty, then these (new fields get zeros)
        ts = msgs.cls("TimingStats")
        base = {name: ("" if arg == ("string", 0) else 0.0 if arg[0] in ("float64", "float32") else
                       False if arg[0] == "bool" else 0) for name, (node, arg) in
                msgs.typestore().fielddefs[msgs.typename(short)][1] if node == 1}
        return C(**{**base, "sim_time": 1.0, "agent_id": 1, "mode": "stand", "controller": "stand",
                    "nmpc_solve_ms": ts(count=0, median=0.0, p95=0.0, p99=0.0, max=0.0),
                    "wbc_tick_ms": ts(count=3, median=0.1, p95=0.2, p99=0.3, max=0.4), "feasible": True,
                    "worst_plan_age_s": 0.01})
    if short == "Obstacles":
        n = int(rng.integers(0, 6))
        return C(sim_time=0.0, x=rng.normal(size=n), y=rng.normal(size=n), radius=rng.random(n) + 0.05,
                 uncertainty_m=0.0)
    if short == "Clock":
        return C(tick=tick, sim_time=tick * 1e-3, mode="lockstep", state="running")
    raise KeyError(short)


def _set_float(m, short: str, rng, value: float) -> None:
    """Put ``value`` into one float-carrying field (an array element, a scalar or a nested one)."""
    fields = list(msgs._float_fields(short))
    name, kind = fields[int(rng.integers(len(fields)))]
    if kind.startswith("n:"):
        sub = getattr(m, name)
        _set_float(sub, kind[2:], rng, value)
    elif kind == "a":
        arr = getattr(m, name)
        if arr.size == 0:
            setattr(m, name, np.array([value]))
        else:
            arr = arr.astype(float).copy()
            arr[int(rng.integers(arr.size))] = value
            setattr(m, name, arr)
    else:
        setattr(m, name, value)


def _bad_field(short: str, m, rng):
    """A well-formed payload with a value its handler must refuse (the gate's or the handler's check)."""
    if short in ("LowState", "Odom"):
        if rng.random() < 0.5:
            m.robot_id = int(rng.choice([0, 2, 3, 255]))  # another robot's state on robot 1's topic
        elif short == "LowState":
            m.imu_quaternion = m.imu_quaternion * float(rng.choice([0.0, 0.5, 2.0]))  # not a rotation
        else:
            m.orientation = m.orientation * float(rng.choice([0.0, 0.5, 2.0]))
    elif short == "LowCmd":
        if rng.random() < 0.5:
            m.robot_id = int(rng.choice([0, 2, 255]))
        elif rng.random() < 0.5:
            m.kp = -np.abs(m.kp) - 1.0
        else:
            m.tick = 10**6  # answers a tick not yet published
    elif short == "Plan":
        c = int(rng.integers(5))
        if c == 0:
            m.agent_id = int(rng.choice([1, 3, 255]))  # another agent's plan on agent 2's key (or ours)
        elif c == 1:
            m.horizon = int(m.horizon) + int(rng.integers(1, 5))
        elif c == 2:
            m.ts = float(rng.choice([0.0, -0.01, 5.0]))
        elif c == 3:
            m.x = m.x * 1e9  # finite, not a robot's state
        else:
            m.u = m.u[:-1]
    elif short == "Obstacles":
        if len(m.x) and rng.random() < 0.5:
            m.radius = -m.radius
        else:
            m.y = np.r_[m.y, 1.0]
    elif short == "Clock":
        if rng.random() < 0.5:
            m.state = str(rng.choice(["", "finishedd", "FINISHED", "\u00e9"]))
        else:
            m.mode = "warp"
    elif short == "AgentStatus":
        return None  # the sim-host takes any well-formed status
    return m


def bad_payloads(short: str, rng: np.random.Generator, n: int):
    """``n`` (kind, payload) pairs, each a payload the gate (or the handler's check) must refuse
    as ``short``; wrong-schema bytes that happen to be a valid ``short`` are skipped."""
    others = [t for t in TYPES if t != short]
    out = 0
    i = 0
    while out < n:
        kind = KINDS[i % len(KINDS)]
        i += 1
        m = good(short, rng)
        b = msgs.encode(m, short)
        if kind == "truncated":
            p = b[: int(rng.integers(0, len(b)))]
        elif kind == "oversized":
            extra = int(rng.choice([4, 8, 64, 4096])) if rng.random() < 0.9 else 1 << 20
            p = b + rng.bytes(extra)
        elif kind == "wrong_type":
            p = [None, 0, 7, 1.5, "lowcmd", b.hex(), list(b[:8]), {"tick": 1}, (1, 2), object()][int(rng.integers(10))]
        elif kind == "wrong_schema":
            o = others[int(rng.integers(len(others)))]
            p = msgs.encode(good(o, rng), o)
            if _acceptable(p, short):
                continue
        elif kind == "random":
            head = [b"", b"\x00\x01\x00\x00", b"\x00\x00\x00\x00", b"\x00\x01"][int(rng.integers(4))]
            p = head + rng.bytes(int(rng.integers(0, 2 * len(b) + 8)))
            if _acceptable(p, short):
                continue
        elif kind == "non_finite":
            _set_float(m, short, rng, float(rng.choice([np.nan, np.inf, -np.inf])))
            p = msgs.encode(m, short)
        else:
            m2 = _bad_field(short, m, rng)
            if m2 is None:
                continue
            p = msgs.encode(m2, short)
        out += 1
        yield kind, p


def _acceptable(p: bytes, short: str) -> bool:
    try:
        m = msgs.decode_checked(p, short)
    except msgs.MessageError:
        return False
    return getattr(m, "robot_id", 1) == 1 and getattr(m, "agent_id", 2) == 2


def _decodes(p: bytes, short: str) -> bool:
    try:
        msgs.decode_checked(p, short)
        return True
    except msgs.MessageError:
        return False


payload_kinds = st.sampled_from(KINDS)


# --------------------------------------------------------------------------- the sim-host's handlers
def _shim():
    from quadflock.simhost.shim import RobotShim

    s = RobotShim(1, np.full(12, 33.5), 1.0)
    s.begin_tick(5)
    s.offer(msgs.encode(good("LowCmd", np.random.default_rng(0), tick=5), "LowCmd"))
    s.damping = False
    s.applied = s.latest
    return s


def _shim_probe(s):
    q, dq = np.linspace(-1, 1, 12), np.linspace(2, -2, 12)
    return s.latest, s.received, s.torques(q, dq).copy()


def _assert_shim_refuses(s, payloads):
    before = _shim_probe(s)
    n0 = s.rejected
    count = 0
    for _, p in payloads:
        s.offer(p)
        count += 1
    after = _shim_probe(s)
    assert after[0] is before[0] and after[1] == before[1]
    np.testing.assert_array_equal(after[2], before[2])
    assert s.rejected - n0 == count


def test_shim_refuses_bad_lowcmd_volume():
    _assert_shim_refuses(_shim(), bad_payloads("LowCmd", np.random.default_rng(1), N_BAD))


@SETTINGS
@given(kind=payload_kinds, seed=st.integers(0, 2**32 - 1))
def test_shim_refuses_bad_lowcmd(kind, seed):
    rng = np.random.default_rng(seed)
    pays = [(k, p) for k, p in bad_payloads("LowCmd", rng, 3 * len(KINDS)) if k == kind]
    _assert_shim_refuses(_shim(), pays)


def _status_host():
    from quadflock.simhost.sim import SimHost
    import threading

    host = types.SimpleNamespace(_status_lock=threading.Lock(), agent_status={}, _final_status=set(),
                                 rejected_status=0, rejected_status_reasons={}, keys=K, shims={1: None, 2: None},
                                 tick=1000, dt=1e-3)
    return host, lambda key, p: SimHost._on_status(host, key, p)


def test_simhost_refuses_bad_status_volume():
    host, on_status = _status_host()
    n = 0
    for _, p in bad_payloads("AgentStatus", np.random.default_rng(2), N_BAD):
        on_status(K.status(1), p)
        n += 1
    assert host.agent_status == {} and host.rejected_status == n


# --------------------------------------------------------------------------- the agent's handlers
@pytest.fixture(scope="module")
def agent(robot):
    from quadflock.agent.main import make_core
    from quadflock.agent.runtime import AgentRuntime

    scn = parse(scenario_dict(1.0), ScenarioConfig, "<fuzz>")
    bus = InprocBus()
    tx = InprocTransport(bus)
    rt = AgentRuntime(make_core(1, scn, robot), tx, K, threaded=False, lockstep=True)
    rt.start()
    sent = []
    InprocTransport(bus).subscribe(K.lowcmd(1), lambda k, b: sent.append(b))
    # one good neighbour plan, so "unchanged" is about a non-empty buffer
    p = good("Plan", np.random.default_rng(3))
    p.step = 5  # within the start window of the agent's clock (no tick answered yet)
    rt._on_plan(K.plan(2), msgs.encode(p, "Plan"))
    assert 5 in rt.core.team._nb[2].plans
    rt.sent = sent
    yield rt
    rt.close()
    tx.close()


def _agent_probe(rt):
    nb = {i: (dict(n.plans), n.alive) for i, n in rt.core.team._nb.items()}
    return (nb, rt.core.obstacles.copy(), dict(rt._ls), dict(rt._od), rt._answered, len(rt.sent), rt.done.is_set())


def _assert_same(a, b):
    assert a[0].keys() == b[0].keys()
    for i in a[0]:
        assert a[0][i][0].keys() == b[0][i][0].keys() and a[0][i][1] == b[0][i][1]
        for s in a[0][i][0]:
            assert a[0][i][0][s][0] is b[0][i][0][s][0]
    np.testing.assert_array_equal(a[1], b[1])
    assert a[2].keys() == b[2].keys() and a[3].keys() == b[3].keys()
    assert a[4] == b[4] and a[5] == b[5] and a[6] == b[6]


HANDLERS = {  # topic -> (message type, how the runtime receives it)
    "lowstate": ("LowState", lambda rt, p: rt._intake("ls", p)),
    "odom": ("Odom", lambda rt, p: rt._intake("od", p)),
    "plan": ("Plan", lambda rt, p: rt._on_plan(K.plan(2), p)),
    "obstacles": ("Obstacles", lambda rt, p: rt._on_obstacles(K.obstacles, p)),
    "clock": ("Clock", lambda rt, p: rt._on_clock(K.clock, p)),
}


def _assert_agent_refuses(rt, topic, payloads):
    short, handle = HANDLERS[topic]
    before = _agent_probe(rt)
    counts0 = dict(rt.core.rejected)
    n = 0
    for _, p in payloads:
        handle(rt, p)
        n += 1
    _assert_same(before, _agent_probe(rt))
    got = {t: rt.core.rejected.get(t, 0) - counts0.get(t, 0) for t in set(rt.core.rejected) | set(counts0)}
    assert got.get(topic, 0) == n and all(v == 0 for t, v in got.items() if t != topic), got


@pytest.mark.parametrize("topic", list(HANDLERS))
def test_agent_refuses_bad_messages_volume(agent, topic):
    _assert_agent_refuses(agent, topic, bad_payloads(HANDLERS[topic][0], np.random.default_rng(10), N_BAD))


@pytest.mark.parametrize("topic", list(HANDLERS))
@SETTINGS
@given(kind=payload_kinds, seed=st.integers(0, 2**32 - 1))
def test_agent_refuses_bad_messages(agent, topic, kind, seed):
    rng = np.random.default_rng(seed)
    pays = [(k, p) for k, p in bad_payloads(HANDLERS[topic][0], rng, 2 * len(KINDS)) if k == kind]
    _assert_agent_refuses(agent, topic, pays)


@SETTINGS
@given(data=st.binary(max_size=600), topic=st.sampled_from(list(HANDLERS)))
def test_agent_survives_any_bytes(agent, data, topic):
    """Hypothesis' own bytes: refused and counted, or (a valid message by chance) taken."""
    short, handle = HANDLERS[topic]
    n0 = agent.core.rejected.get(topic, 0)
    handle(agent, data)
    if not _acceptable(data, short):
        assert agent.core.rejected.get(topic, 0) == n0 + 1


def test_rejections_reach_the_status_per_topic(agent):
    st_ = msgs.decode(agent.core.status(0.0), "AgentStatus")
    for t in HANDLERS:
        assert getattr(st_, f"rejected_{t}") == agent.core.rejected.get(t, 0)
    assert st_.rejected_messages == sum(agent.core.rejected.values())


def test_summary_aggregates_rejections_per_topic(robot):
    from quadflock.simhost.metrics import EpisodeMetrics, build_summary

    scn = parse(scenario_dict(1.0), ScenarioConfig, "<fuzz>")
    m = EpisodeMetrics(scn, robot, np.zeros((0, 2)))
    sh = {i: types.SimpleNamespace(deadline_misses=0, late_commands=0, rejected=r, died_at=None, damped_at=None)
          for i, r in ((1, 3), (2, 4))}
    statuses = {}
    for i, (ls, pl) in ((1, (5, 1)), (2, (7, 0))):
        s = good("AgentStatus", np.random.default_rng(i))
        s.rejected_lowstate, s.rejected_plan, s.worst_plan_age_steps, s.worst_plan_age_s = ls, pl, 3 * i, 0.01 * (3 * i + 1)
        statuses[i] = s
    out = build_summary(m, sim_time=1.0, wall_time=1.0, completed=True, shims=sh, agent_status=statuses)
    assert out["rejected_messages"] == {"lowcmd": 7, "lowstate": 12, "odom": 0, "plan": 1, "obstacles": 0, "clock": 0}
    assert out["agents"]["1"]["rejected_messages"]["lowstate"] == 5
    assert out["worst_neighbour_plan_age_steps"] == 6 and out["worst_neighbour_plan_age_s"] == pytest.approx(0.07)


def test_good_messages_are_still_taken(agent):
    """The oracle's other side: the same handlers act on good messages."""
    rng = np.random.default_rng(5)
    p = good("Plan", rng)
    p.step = 50
    agent._on_plan(K.plan(2), msgs.encode(p, "Plan"))
    assert 50 in agent.core.team._nb[2].plans
    p.step = 10_000  # beyond the window of the agent's own clock: refused, counted by reason
    before = agent.core.rejected_reasons.get("plan.tick_window", 0)
    agent._on_plan(K.plan(2), msgs.encode(p, "Plan"))
    assert 10_000 not in agent.core.team._nb[2].plans
    assert agent.core.rejected_reasons["plan.tick_window"] == before + 1
    ob = good("Obstacles", rng)
    agent._on_obstacles(K.obstacles, msgs.encode(ob, "Obstacles"))
    np.testing.assert_array_equal(agent.core.obstacles, np.c_[ob.x, ob.y, ob.radius])


@pytest.mark.slow
@pytest.mark.parametrize("topic", list(HANDLERS) + ["lowcmd", "status"])
def test_fuzz_volume_slow(agent, topic):
    rng = np.random.default_rng(99)
    if topic == "lowcmd":
        _assert_shim_refuses(_shim(), bad_payloads("LowCmd", rng, N_SLOW))
    elif topic == "status":
        host, on_status = _status_host()
        n = sum(1 for _, p in bad_payloads("AgentStatus", rng, N_SLOW) if on_status(K.status(1), p) is None)
        assert host.rejected_status == n and host.agent_status == {}
    else:
        _assert_agent_refuses(agent, topic, bad_payloads(HANDLERS[topic][0], rng, N_SLOW))


def test_dashboard_survives_bad_messages(tmp_path, robot):
    """The sim-host's live view decodes what it shows (odom, LowState, plans, statuses, obstacles):
    bad bytes never raise out of it, and none is drawn. (It receives bytes from the transport:
    the non-bytes kinds are not thrown at it.)"""
    from quadflock.viz.dashboard import Dashboard, Scene, open_recording

    scn = parse({**scenario_dict(duration_s=1.0), "agents": [{"id": 1, "start": [0.0, 0.0, 0.0]},
                                                              {"id": 2, "start": [0.0, 1.0, 0.0]}]},
                ScenarioConfig, "<fuzz>")
    dash = Dashboard(Scene.from_scenario(scn, robot), open_recording(f"save:{tmp_path / 'f.rrd'}"))
    rng = np.random.default_rng(4)
    topics = {"Odom": K.odom(1), "LowState": K.lowstate(1), "Plan": K.plan(2), "AgentStatus": K.status(1),
              "Obstacles": K.obstacles}
    for short, key in topics.items():
        for kind, p in bad_payloads(short, rng, N_BAD // 5):
            if kind == "wrong_type" or _decodes(p, short):  # not bytes / valid for a viewer (another robot's)
                continue
            dash.feed(key, p)
    assert sum(dash.counts.values()) == 0, dash.counts
