"""Plausibility at every intake (issue 15): well-formed messages whose stamps, ids or states cannot be
genuine are dropped and counted by reason, never acted on and never "the latest".

Handlers are called directly (no processes): the agent's LowState/Odom/Plan/Obstacles/Clock intake,
the sim-host's status handler; tests/test_adversary.py throws the same over real Zenoh at a run.
"""
from __future__ import annotations

import copy
import threading
import time
import types

import numpy as np
import pytest

from conftest import scenario_dict
from quadflock.common import msgs
from quadflock.common import plausibility as plaus
from quadflock.common.config import ScenarioConfig, parse
from quadflock.common.keys import Keys
from quadflock.common.transport import InprocBus, InprocTransport

K = Keys("pl")


def lowstate(tick: int, robot_id: int = 1, **over):
    z = np.zeros(12)
    f = dict(tick=tick, sim_time=tick * 1e-3, robot_id=robot_id, q=np.tile([0.0, 0.8, -1.6], 4), dq=z.copy(),
             tau_est=z.copy(), imu_quaternion=np.array([1.0, 0, 0, 0]), imu_gyroscope=np.zeros(3),
             imu_accelerometer=np.array([0, 0, 9.81]), foot_contact=np.ones(4, bool), foot_force=np.full(4, 30.0))
    f.update(over)
    return msgs.encode(msgs.cls("LowState")(**f), "LowState")


def odom(tick: int, robot_id: int = 1, **over):
    f = dict(tick=tick, sim_time=tick * 1e-3, robot_id=robot_id, position=np.array([0.0, 0.5, 0.28]),
             orientation=np.array([1.0, 0, 0, 0]), linear_velocity=np.zeros(3), angular_velocity=np.zeros(3))
    f.update(over)
    return msgs.encode(msgs.cls("Odom")(**f), "Odom")


def plan(step: int, agent_id: int = 2, x=None):
    n = 10
    x = np.zeros((n + 1) * 12) if x is None else x
    return msgs.encode(msgs.cls("Plan")(step=step, sim_time=step * 0.01, agent_id=agent_id, horizon=n, ts=0.01, x=x,
                                        u=np.zeros(n * 12), status=0, solver="rti", solve_ms=1.0), "Plan")


def clock(tick: int, state: str = "running"):
    return msgs.encode(msgs.cls("Clock")(tick=tick, sim_time=tick * 1e-3, mode="lockstep", state=state), "Clock")


def make_agent(robot, threaded: bool = False):
    from quadflock.agent.main import make_core
    from quadflock.agent.runtime import AgentRuntime

    scn = parse(scenario_dict(1.0), ScenarioConfig, "<plausibility>")
    bus = InprocBus()
    tx = InprocTransport(bus)
    rt = AgentRuntime(make_core(1, scn, robot), tx, K, threaded=threaded, lockstep=True, idle_timeout_s=5.0)
    sent: list[int] = []
    InprocTransport(bus).subscribe(K.lowcmd(1), lambda k, b: sent.append(int(msgs.decode(b, "LowCmd").tick)))
    rt.start()
    rt.sent = sent
    return rt, tx


@pytest.fixture
def agent(robot):
    rt, tx = make_agent(robot)
    yield rt
    rt.close()
    tx.close()


def feed(rt, tick: int) -> None:
    rt._intake("ls", lowstate(tick))
    rt._intake("od", odom(tick))


def test_tick_clock_window():
    c = plaus.TickClock(1000.0)
    c.check(plaus.START_TICKS, "t")  # before any tick: the start window
    with pytest.raises(plaus.Implausible, match="^tick_window"):
        c.check(plaus.START_TICKS + 1, "t")
    c.advance(500)
    c.check(500 + plaus.SLACK_TICKS, "t")
    with pytest.raises(plaus.Implausible):
        c.check(500 + 10**9, "t")
    with pytest.raises(plaus.Implausible):
        c.check(500 - plaus.PAST_TICKS - 1, "t")
    time.sleep(0.05)  # the wall clock widens the lead (realtime: the sim-host runs on without us)
    c.check(500 + plaus.SLACK_TICKS + 80, "t")


def test_future_stamped_pair_does_not_freeze_the_agent(agent):
    """Finding 1: one LowState + Odom at tick + 10^9 is refused; every genuine tick is still answered."""
    for k in range(5):
        feed(agent, k)
    feed(agent, 4 + 10**9)
    for k in range(5, 10):
        feed(agent, k)
    assert agent.sent == list(range(10))
    assert agent.core.rejected_reasons == {"lowstate.tick_window": 1, "odom.tick_window": 1}
    assert agent.clock.latest == 9


def test_absurd_state_is_refused(agent):
    """Finding 4: finite but absurd odom (1e300) and joint velocities never reach the controller."""
    feed(agent, 0)
    agent._intake("ls", lowstate(1))
    agent._intake("od", odom(1, position=np.array([1e300, 0.0, 0.28])))
    agent._intake("od", odom(1, linear_velocity=np.array([0.0, 1e6, 0.0])))
    agent._intake("ls", lowstate(1, dq=np.full(12, 1e9)))
    assert agent.sent == [0] and 1 not in agent._od
    assert agent.core.rejected_reasons == {"odom.bounds": 2, "lowstate.bounds": 1}
    agent._intake("od", odom(1))
    assert agent.sent == [0, 1]


def test_absurd_foot_force_is_refused(agent):
    """A well-formed LowState whose touch sensors lie (1e7 N: blind touch-down reads them) is
    refused as bounds, and the genuine one after it is taken."""
    feed(agent, 0)
    agent._intake("ls", lowstate(1, foot_force=np.array([30.0, 30.0, 1e7, 30.0])))
    agent._intake("od", odom(1))
    assert agent.sent == [0] and agent.core.rejected_reasons == {"lowstate.bounds": 1}
    agent._intake("ls", lowstate(1))
    assert agent.sent == [0, 1]


def test_wrong_id_counted_as_id(agent):
    agent._intake("ls", lowstate(0, robot_id=2))
    agent._on_plan(K.plan(3), plan(0, agent_id=2))
    assert agent.core.rejected_reasons == {"lowstate.id": 1, "plan.id": 1}


def test_future_plans_cannot_evict_genuine_ones(agent):
    """Finding 2: eight plans stamped far ahead of the receiver's clock are refused; the genuine ones stay."""
    for k in range(0, 51):
        feed(agent, k)
    for s in range(1, 6):
        agent._on_plan(K.plan(2), plan(s))
    for j in range(8):
        agent._on_plan(K.plan(2), plan(10**6 + j))
    assert sorted(agent.core.team._nb[2].plans) == [1, 2, 3, 4, 5]
    assert agent.core.rejected_reasons == {"plan.tick_window": 8}
    est = agent.core.team.estimate(6)
    assert est and est[0].age_steps == 0
    bad = np.zeros(11 * 12)
    bad[3] = 1e5  # a velocity no robot has
    agent._on_plan(K.plan(2), plan(6, x=bad))
    assert agent.core.rejected_reasons["plan.bounds"] == 1 and 6 not in agent.core.team._nb[2].plans


def test_obstacles_capped_and_bounded(agent):
    C = msgs.cls("Obstacles")
    n = 1001
    big = C(sim_time=0.0, x=np.zeros(n), y=np.zeros(n), radius=np.full(n, 0.1), uncertainty_m=0.0)
    agent._on_obstacles(K.obstacles, msgs.encode(big, "Obstacles"))
    far = C(sim_time=0.0, x=np.array([1e9]), y=np.zeros(1), radius=np.full(1, 0.1), uncertainty_m=0.0)
    agent._on_obstacles(K.obstacles, msgs.encode(far, "Obstacles"))
    assert agent.core.rejected_reasons == {"obstacles.bounds": 2}
    assert agent.core.obstacles.shape == (1, 3)


def test_clock_out_of_window_is_refused(agent):
    feed(agent, 0)
    agent._on_clock(K.clock, clock(10**9, "finished"))
    agent._on_clock(K.clock, clock(0, "finished"))  # not after the last tick answered
    assert not agent.done.is_set()
    assert agent.core.rejected_reasons == {"clock.tick_window": 2}


def test_forged_finish_is_contradicted_then_the_genuine_one_ends_the_run(robot):
    """Finding 5 at the handler: a plausible 'finished' ends nothing while the ticks go on."""
    from quadflock.agent import runtime

    rt, tx = make_agent(robot, threaded=True)
    try:
        pub_ls, pub_od = tx.publisher(K.lowstate(1)), tx.publisher(K.odom(1))

        def tick(k):
            pub_ls(lowstate(k))
            pub_od(odom(k))
            deadline = time.monotonic() + 5.0
            while (not rt.sent or rt.sent[-1] != k) and time.monotonic() < deadline:
                time.sleep(0.001)
            assert rt.sent[-1] == k

        for k in range(5):
            tick(k)
        rt._on_clock(K.clock, clock(5, "finished"))  # forged: tick 5 comes next
        tick(5)
        tick(6)
        assert not rt.done.is_set()
        assert rt.core.rejected_reasons == {"clock.contradicted": 1}
        rt._on_clock(K.clock, clock(7, "finished"))  # genuine: silence follows
        assert rt.done.wait(runtime.FINISH_GRACE_S + 3.0)
        assert rt.exit_code == 0 and "finished" in rt.exit_reason
    finally:
        rt.done.set()
        rt._q.put(("stop", b""))
        rt.close()
        tx.close()


def _status_host():
    from quadflock.simhost.sim import SimHost

    host = types.SimpleNamespace(_status_lock=threading.Lock(), agent_status={}, _final_status=set(),
                                 rejected_status=0, rejected_status_reasons={}, keys=K, shims={1: None, 2: None},
                                 tick=1000, dt=1e-3, _plan_ticks=10)
    return host, lambda key, p: SimHost._on_status(host, key, p)


def _status(agent_id: int, sim_time: float = 0.5, mode: str = "stand", **fields) -> bytes:
    C = msgs.cls("AgentStatus")
    base = {name: ("" if arg == ("string", 0) else 0.0 if arg[0] in ("float64", "float32") else
                   False if arg[0] == "bool" else 0) for name, (node, arg) in
            msgs.typestore().fielddefs[msgs.typename("AgentStatus")][1] if node == 1}
    ts = msgs.cls("TimingStats")(**{n: 0.0 if a[0] == "float64" else 0 for n, (_, a) in
                                    msgs.typestore().fielddefs[msgs.typename("TimingStats")][1]})
    return msgs.encode(C(**{**base, "sim_time": sim_time, "agent_id": agent_id, "mode": mode, "controller": "stand",
                            "nmpc_solve_ms": ts, "wbc_tick_ms": ts, **fields}), "AgentStatus")


def test_simhost_status_tied_to_its_key():
    """Finding 3: agent 1 publishing on its own key cannot replace agent 2's entry."""
    host, on = _status_host()
    on(K.status(2), _status(2))
    on(K.status(1), _status(2, mode="final"))  # agent 1's key, agent 2's id
    on(K.status(2), _status(2, sim_time=1e9))  # far ahead of the sim-host's clock
    on(K.status(7), _status(7))  # no such robot
    assert host.agent_status[2].mode == "stand" and 2 not in host._final_status
    assert host.rejected_status_reasons == {"id": 2, "tick_window": 1}
    on(K.status(2), _status(2, mode="final"))
    on(K.status(2), _status(2))  # taken back (its end was contradicted)
    assert host._final_status == set()


def test_simhost_status_counters_bounded_by_its_clock():
    """A status counting more WBC ticks or NMPC steps than the sim-host has run (tick 1000, 10
    ticks a step, 20 ticks of slack) is refused, as are disordered timing statistics; the largest
    counts the clock allows, and any number of rejections, are taken."""
    host, on = _status_host()
    TS = msgs.cls("TimingStats")
    ok = {"deadline_misses": 1020, "wbc_stale_plan_ticks": 1020, "nmpc_overruns": 103, "nmpc_accel_releases": 103,
          "rejected_messages": 10**9, "wbc_tick_ms": TS(count=1020, median=0.1, p95=0.2, p99=0.3, max=5.0)}
    on(K.status(2), _status(2, **ok))
    assert host.rejected_status == 0 and host.agent_status[2].deadline_misses == 1020
    for bad in ({"deadline_misses": 1021}, {"wbc_stale_plan_ticks": 4_000_000_000}, {"nmpc_overruns": 104},
                {"nmpc_accel_releases": 104}, {"worst_plan_age_steps": 104}, {"wbc_held_ticks": 1021}, {"nmpc_fallbacks": 104},
                {"nmpc_timeouts": 10**6},
                {"wbc_tick_ms": TS(count=10**6, median=0.1, p95=0.2, p99=0.3, max=0.4)},
                {"nmpc_solve_ms": TS(count=10, median=2.0, p95=1.0, p99=3.0, max=4.0)},
                {"nmpc_solve_ms": TS(count=10, median=-1.0, p95=1.0, p99=3.0, max=4.0)}):
        on(K.status(2), _status(2, mode="final", **bad))
    assert host.rejected_status_reasons == {"bounds": 11}
    assert host.agent_status[2].deadline_misses == 1020 and 2 not in host._final_status


def test_simhost_status_text_fields_are_bounded_in_length():
    """A well-formed status whose fallback reason (or note) is 10 000 characters long is refused as
    bounds, undecoded into summary.json; one at the limit is taken."""
    from quadflock.common.plausibility import STATUS_TEXT_CHARS

    host, on = _status_host()
    on(K.status(2), _status(2, nmpc_fallback_reason="x" * STATUS_TEXT_CHARS))
    assert host.rejected_status == 0 and len(host.agent_status[2].nmpc_fallback_reason) == STATUS_TEXT_CHARS
    on(K.status(2), _status(2, mode="final", nmpc_fallback_reason="0.010 s: " + "y" * 10_000))
    on(K.status(2), _status(2, mode="final", note="z" * 10_000))
    assert host.rejected_status_reasons == {"bounds": 2} and 2 not in host._final_status


def test_shim_refuses_wrong_length_undecoded_and_caps_each_tick():
    from quadflock.simhost.shim import LOWCMD_BYTES, LOWCMD_PER_TICK, RobotShim

    s = RobotShim(1, np.full(12, 33.5), 5.0)
    s.begin_tick(5)
    for n in (0, 1, LOWCMD_BYTES - 1, LOWCMD_BYTES + 1, 4096):
        assert s.offer(bytes(n)) is False
    z = np.zeros(12)
    cmd = lambda tick, rid=1: msgs.encode(msgs.cls("LowCmd")(tick=tick, robot_id=rid, tau=z, q_des=z, dq_des=z,  # noqa: E731
                                                               kp=z, kd=z), "LowCmd")
    for _ in range(LOWCMD_PER_TICK - 5):
        assert s.offer(cmd(5, rid=2)) is False  # right length, wrong robot: decoded, refused
    assert s.offer(cmd(5)) is False  # over this tick's budget: refused undecoded, even a good one
    assert s.reject_reasons == {"LowCmd": 5, "LowCmd.robot_id": LOWCMD_PER_TICK - 5, "rate": 1}
    s.begin_tick(6)
    assert s.offer(cmd(6)) is True and s.has_tick(6)


def test_planner_child_call_is_bounded_and_its_late_answer_dropped():
    """A child that does not answer within the bound: PlannerTimeout (counted); its late answer is not
    taken for the next step's."""
    import multiprocessing as mp

    from quadflock.agent.nmpc_process import PlannerTimeout, RemotePlanner

    parent, child = mp.Pipe()
    rp = object.__new__(RemotePlanner)
    rp._conn, rp.timeout_s, rp.timeouts, rp._stale = parent, 0.2, 0, 0

    def serve():
        while True:
            m = child.recv()
            if m is None:
                return
            if m[0] == "slow":
                time.sleep(0.5)
            child.send(("plan for", m[0]))

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    t0 = time.monotonic()
    with pytest.raises(PlannerTimeout):
        rp.plan("slow")
    assert time.monotonic() - t0 < 0.4 and rp.timeouts == 1
    time.sleep(0.4)  # the child answers the slow request late
    assert rp.plan("fast") == ("plan for", "fast")  # not ("plan for", "slow")
    assert rp.timeouts == 1 and rp._stale == 0
    parent.send(None)
    t.join(2)


N_WELLFORMED = 10_000


def _wild(rng, n):
    """Finite values across the float range: sign * 10^U(-3, 300), some zeros."""
    v = np.sign(rng.normal(size=n)) * 10.0 ** rng.uniform(-3, 300, n)
    v[rng.random(n) < 0.1] = 0.0
    return v


def test_fuzz_wellformed_random_fields(robot):
    """Issue 15's fuzz: N_WELLFORMED well-formed messages per topic with random stamps, ids and values across
    their ranges. Nothing outside the window, the id or the bounds is ever acted on; no crash, no stall."""
    rt, tx = make_agent(robot)
    try:
        rng = np.random.default_rng(15)
        used = []
        measure = rt.core.measure
        rt.core.measure = lambda ls, od: (used.append((ls, od)), measure(ls, od))[1]
        feed(rt, 0)
        horizon = 0
        t0 = time.monotonic()
        for k in range(N_WELLFORMED):
            near = rng.random() < 0.5
            tick = int(rt.clock.latest + rng.integers(-3, 30)) if near else int(rng.integers(0, 2**63))
            rid = 1 if rng.random() < 0.7 else int(rng.integers(0, 256))
            pos = _wild(rng, 3) if rng.random() < 0.5 else np.array([0.0, 0.5, 0.28])
            vel = _wild(rng, 3) if rng.random() < 0.5 else np.zeros(3)
            dq = _wild(rng, 12) if rng.random() < 0.5 else np.zeros(12)
            snap = copy.copy(rt.clock)  # the clock as this round's samples find it
            latest, n_sent = rt.clock.latest, len(rt.sent)
            try:
                ls_b = lowstate(max(tick, 0), robot_id=rid, dq=dq)
                od_b = odom(max(tick, 0), robot_id=rid, position=pos, linear_velocity=vel)
            except msgs.MessageError:
                continue
            rt._intake("ls", ls_b)
            rt._intake("od", od_b)
            # the widest window any stored sample arrived in: the window grows with wall time, so it is
            # read after the intake, from the clock as it was before it
            horizon = max(horizon, snap.horizon())
            if len(rt.sent) > n_sent:  # acted on: what the controller measured passed every check
                ls, od = used[-1]
                assert int(ls.robot_id) == int(od.robot_id) == 1 and int(ls.tick) == int(od.tick)
                assert latest - plaus.PAST_TICKS <= int(ls.tick) <= horizon, (k, int(ls.tick))
                assert np.abs(od.position[:2]).max() <= plaus.WORLD_HALF_EXTENT_M
                assert np.abs(od.linear_velocity).max() <= plaus.LINEAR_VELOCITY_MAX
                assert np.abs(ls.dq).max() <= plaus.ANGULAR_VELOCITY_MAX
            assert rt.clock.latest <= max(latest, horizon)  # never adopted beyond the window
            # plans: random step, id and states
            step = int(rt.clock.latest // 10 + rng.integers(-5, 5)) if near else int(rng.integers(0, 2**63))
            x = _wild(rng, 132) if rng.random() < 0.5 else np.zeros(132)
            pid = 2 if rng.random() < 0.7 else int(rng.integers(0, 256))
            before = set(rt.core.team._nb.get(2).plans) if 2 in rt.core.team._nb else set()
            try:
                rt._on_plan(K.plan(2), plan(max(step, 0), agent_id=pid, x=x))
            except msgs.MessageError:
                pass
            after = set(rt.core.team._nb.get(2).plans) if 2 in rt.core.team._nb else set()
            if after - before:
                (s,) = after - before
                assert pid == 2 and (s - 1) * 10 <= rt.clock.horizon() and np.abs(x).max() <= plaus.WORLD_HALF_EXTENT_M
            # clocks: random tick and state
            c_tick = int(rt.clock.latest + rng.integers(-2, 3)) if near else int(rng.integers(0, 2**63))
            latest = rt.clock.latest
            rt._on_clock(K.clock, clock(max(c_tick, 0), ("running", "finished", "aborted", "waiting")[k % 4]))
            if rt.done.is_set():  # in-process: a plausible end ends it; reopen for the next round
                assert c_tick > latest
                rt.done.clear()
                rt._finish_pending = None
        assert time.monotonic() - t0 < 600
        counted = sum(rt.core.rejected.values())
        assert counted > 0 and set(rt.core.rejected) <= {"lowstate", "odom", "plan", "clock"}
    finally:
        rt.close()
        tx.close()


def test_intake_budget_bursts_then_refills_by_tick_and_by_wall_time():
    from quadflock.common.ratelimit import IntakeBudget

    b = IntakeBudget(3.0, 10, 1000.0)
    assert all(b.take(None, 0.0) for _ in range(10)) and not b.take(None, 0.0) and b.dropped == 1
    assert [b.take(1, 0.0) for _ in range(4)] == [True, True, True, False]  # a tick further: 3 more
    assert [b.take(1, 0.002) for _ in range(7)] == [True] * 6 + [False]  # 2 ms of wall time: 6 more
    assert sum(b.take(10**6, 0.002) for _ in range(20)) == 10  # never more than the burst saved
    with pytest.raises(ValueError, match="IntakeBudget"):
        IntakeBudget(0.0, 10, 1000.0)


def test_a_flood_on_one_key_is_dropped_undecoded_and_counted_as_rate(agent, monkeypatch):
    """Well-formed, plausible and excess: 5000 copies of the current LowState on the agent's key and 500 plans
    on one neighbour's key in one tick. Beyond the key's budget (INTAKE_BUDGET) nothing is decoded; the
    excess is counted as <topic>.rate, the genuine ticks are answered, and other keys keep their budget."""
    from quadflock.agent import runtime as rt_mod

    decoded = []
    real = msgs.decode_checked
    monkeypatch.setattr(rt_mod.msgs, "decode_checked", lambda b, t: (decoded.append(t), real(b, t))[1])
    pub_ls, pub_plan2, pub_plan3 = (InprocTransport(agent.tx.bus).publisher(k)
                                    for k in (K.lowstate(1), K.plan(2), K.plan(3)))
    for k in range(3):
        feed(agent, k)
    ls3, p0 = lowstate(3), plan(0)
    decoded.clear()

    class Frozen:  # the agent's wall clock stands still during the flood: no refill, however slow the machine
        now = time.monotonic()

        def __getattr__(self, name):
            return getattr(time, name)

        def monotonic(self):
            return self.now

    monkeypatch.setattr(rt_mod, "time", Frozen())
    for _ in range(5000):
        pub_ls(ls3)
    for _ in range(500):
        pub_plan2(p0)
    pub_plan3(plan(0, agent_id=3))  # another neighbour's key: its own budget
    monkeypatch.setattr(rt_mod, "time", time)
    ls_burst, plan_burst = rt_mod.INTAKE_BUDGET["lowstate"][1], rt_mod.INTAKE_BUDGET["plan"][1]
    r = agent.core.rejected_reasons
    assert r["lowstate.rate"] >= 5000 - ls_burst and r["plan.rate"] >= 500 - plan_burst, r
    assert set(r) == {"lowstate.rate", "plan.rate"}
    assert decoded.count("LowState") == 5000 - r["lowstate.rate"] and decoded.count("Plan") == 501 - r["plan.rate"]
    assert 3 in agent.core.team._nb and 0 in agent.core.team._nb[3].plans
    agent._intake("od", odom(3))
    for k in range(4, 8):
        feed(agent, k)
    assert agent.sent == list(range(8))
