"""Network faults in the transport layer (issue 7, part 1): the spec grammar, FaultyTransport's
delays, drops and partitions (seeded, in sim time), the fault log on qf/<team>/faults and
in the MCAP, and the done-when run: intersect with 30% of plans dropped and 50 ms added."""
from __future__ import annotations

import time

import numpy as np
import pytest

from quadflock.common import msgs
from quadflock.common.config import CONFIG_DIR, ConfigError, ScenarioConfig, load_scenario, parse, robot_for
from quadflock.common.faults import FaultSpecError, FaultyTransport, parse_fault, parse_faults
from quadflock.common.keys import Keys
from quadflock.common.transport import InprocBus, InprocTransport

K = Keys("f")


# --------------------------------------------------------------------------- specs
@pytest.mark.parametrize("kind,text,want", [
    ("delay", "plan:50ms", dict(target="plan", delay_s=0.05)),
    ("delay", "plan:0.05s~10ms", dict(target="plan", delay_s=0.05, jitter_s=0.01)),
    ("delay", "odom:2:500us@5..6", dict(target="odom:2", delay_s=5e-4, window=(5.0, 6.0))),
    ("drop", "plan:30%", dict(target="plan", p=0.3)),
    ("drop", "agent/2/plan:100%@8.0..9.5", dict(target="agent/2/plan", p=1.0, window=(8.0, 9.5))),
    ("partition", "agent:1@5.0..7.0", dict(target="agent:1", window=(5.0, 7.0))),
    ("partition", "clock@1..2", dict(target="clock", window=(1.0, 2.0))),
])
def test_specs_parse(kind, text, want):
    s = parse_fault(kind, text)
    assert s.kind == kind and s.text == text
    for k, v in want.items():
        assert getattr(s, k) == pytest.approx(v) if isinstance(v, float) else getattr(s, k) == v


@pytest.mark.parametrize("kind,text,names", [
    ("delay", "plan50ms", "TARGET:DURATION"), ("delay", "plan:50", "duration"), ("delay", "plan:-5ms", "duration"),
    ("drop", "plan:30", "percentage"), ("drop", "plan:130%", "percentage"), ("drop", "plon:3%", "unknown target"),
    ("partition", "agent:1", "window"), ("partition", "agent:1@7..5", "after"), ("partition", "agent:1@x..5", "T0..T1"),
    ("drop", "plan:x:3%", "index"), ("drop", "clock:1:3%", "per-robot"), ("delay", "", "empty"),
    ("jam", "plan:1%", "kind"),
])
def test_bad_spec_is_one_line_naming_it(kind, text, names):
    with pytest.raises(FaultSpecError) as ei:
        parse_fault(kind, text)
    msg = str(ei.value)
    assert "\n" not in msg and names in msg and (text in msg or not text)


def test_scenario_faults_are_validated_in_one_line():
    d = load_scenario(CONFIG_DIR / "scenarios" / "intersect.yaml").model_dump()
    d["faults"] = {"delay": ["plan:50ms"], "drop": ["plan:30%"]}
    scn = parse(d, ScenarioConfig, "x.yaml")
    assert [str(s) for s in scn.faults.specs()] == ["delay plan:50ms", "drop plan:30%"] and scn.faults.any
    d["faults"] = {"drop": ["plan:300%"]}
    with pytest.raises(ConfigError) as ei:
        parse(d, ScenarioConfig, "x.yaml")
    assert str(ei.value).startswith("x.yaml: faults") and "plan:300%" in str(ei.value)


# --------------------------------------------------------------------------- the wrapper
def _plan(agent: int, step: int) -> bytes:
    return msgs.encode(msgs.cls("Plan")(step=step, sim_time=step * 0.01, agent_id=agent, horizon=1, ts=0.01,
                                        x=np.zeros(24), u=np.zeros(12), status=3, solver="t", solve_ms=0.0), "Plan")


def _clock(t: float) -> bytes:
    return msgs.encode(msgs.cls("Clock")(tick=int(round(t * 1000)), sim_time=t, mode="lockstep", state="running"),
                       "Clock")


def _rig(specs, seed=0, owner_id=1, clock="sim"):
    bus = InprocBus()
    sender = InprocTransport(bus)
    log = []
    InprocTransport(bus).subscribe(K.faults, lambda k, b: log.append(msgs.decode(b, "Fault")))
    ft = FaultyTransport(InprocTransport(bus), parse_faults(**specs), K, seed=seed, owner=f"agent/{owner_id}",
                         owner_id=owner_id, clock=clock)
    got = []
    ft.subscribe(K.plan("*"), lambda k, b: got.append((k, msgs.decode(b, "Plan").step, ft.now())))
    ft.subscribe(K.clock, lambda k, b: None)
    return sender, ft, got, log


def _steps(sender, n, agent=2, delay_clock=True):
    for s in range(n):
        if delay_clock:
            sender.put(K.clock, _clock(s * 0.01))
        sender.put(K.plan(agent), _plan(agent, s))


def test_drop_is_seeded_and_near_its_probability():
    runs = []
    for _ in range(2):
        sender, ft, got, log = _rig({"drop": ["plan:30%"]}, seed=7)
        _steps(sender, 2000)
        runs.append([g[1] for g in got])
        assert ft.injected["drop"] == 2000 - len(got) == len(log)
        assert all(f.kind == "drop" and f.spec == "drop plan:30%" and f.injector == "agent/1" for f in log)
    assert runs[0] == runs[1]  # the same samples on every run
    assert 0.26 < 1 - len(runs[0]) / 2000 < 0.34
    sender, ft, got, _ = _rig({"drop": ["plan:30%"]}, seed=8)
    _steps(sender, 2000)
    assert [g[1] for g in got] != runs[0]


def test_delay_in_sim_time_is_handed_on_by_the_clock():
    sender, ft, got, log = _rig({"delay": ["plan:50ms"]})
    _steps(sender, 20)
    # plan s (stamped s*0.01) arrives once the clock reaches s*0.01 + 0.05
    assert [g[1] for g in got] == list(range(0, 15))
    for _, s, now in got:
        assert now == pytest.approx(s * 0.01 + 0.05)
    assert ft.pending == 5 and len(log) == 20 and all(f.delay_s == pytest.approx(0.05) for f in log)


def test_jitter_is_bounded_and_seeded():
    out = []
    for _ in range(2):
        sender, ft, got, log = _rig({"delay": ["plan:20ms~30ms"]}, seed=3)
        _steps(sender, 300)
        out.append([f.delay_s for f in log])
    assert out[0] == out[1]
    d = np.array(out[0])
    assert d.min() >= 0.02 and d.max() <= 0.05 and d.std() > 0.005


def test_partition_of_one_agent_cuts_it_from_the_team_in_its_window():
    for owner, sender_agent, cut in [(1, 2, True), (2, 1, True), (2, 3, False), (1, 1, False)]:
        sender, ft, got, log = _rig({"partition": ["agent:1@0.05..0.1"]}, owner_id=owner)
        _steps(sender, 20, agent=sender_agent)
        steps = [g[1] for g in got]
        if cut:
            assert steps == [s for s in range(20) if not 5 <= s < 10], (owner, sender_agent)
            assert len(log) == 5 and all(f.kind == "partition" for f in log)
        else:  # a third agent's plans, and one's own, are never cut
            assert steps == list(range(20)) and not log, (owner, sender_agent)


def test_withheld_plans_are_reported_to_the_listener():
    sender, ft, got, _ = _rig({"drop": ["plan:50%"]})
    seen = []
    ft.on_withheld(lambda k, b, kind: seen.append((msgs.decode(b, "Plan").step, kind)))
    _steps(sender, 100)
    assert len(seen) + len(got) == 100 and {k for _, k in seen} == {"drop"}
    assert not {s for s, _ in seen} & {g[1] for g in got}


def test_wall_clock_delay():
    sender, ft, got, log = _rig({"delay": ["plan:50ms"]}, clock="wall")
    t0 = time.monotonic()
    sender.put(K.plan(2), _plan(2, 0))
    assert not got
    deadline = time.monotonic() + 2.0
    while not got and time.monotonic() < deadline:
        time.sleep(0.005)
    assert got and time.monotonic() - t0 >= 0.05
    ft.close()


def test_faults_are_recorded_in_the_mcap(tmp_path):
    from quadflock.ops.logs import iter_samples
    from quadflock.simhost.recorder import Recorder

    assert K.topic_type(K.faults) == "Fault"
    sender, ft, got, _ = _rig({"drop": ["plan:100%"]})
    rec = Recorder(tmp_path / "log.mcap", K)
    InprocTransport(ft.inner.bus).subscribe(K.all, rec.record)
    _steps(sender, 5)
    rec.close()
    faults = [msgs.decode(b, "Fault") for b in _payloads(tmp_path / "log.mcap")]
    assert len(faults) == 5 and all(f.kind == "drop" for f in faults)
    assert [d for _, _, d in iter_samples(tmp_path / "log.mcap", "/faults")] == _payloads(tmp_path / "log.mcap")


def _payloads(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        r = make_reader(f)
        chans = {c.id: c for c in r.get_summary().channels.values()}
        schemas = r.get_summary().schemas
        out = []
        for _, ch, m in r.iter_messages():
            if ch.topic == K.faults:
                assert schemas[chans[ch.id].schema_id].name == "quadflock_msgs/msg/Fault"
                out.append(m.data)
        return out


# --------------------------------------------------------------------------- done when
def _intersect_chaos(tmp_path, duration_s=None):
    from quadflock.ops.chaos import run_chaos_inprocess, with_faults

    scn = load_scenario(CONFIG_DIR / "scenarios" / "intersect.yaml")
    if duration_s is not None:
        scn = parse({**scn.model_dump(), "duration_s": duration_s}, ScenarioConfig, "intersect (cut)")
    scn = with_faults(scn, delay=["plan:50ms"], drop=["plan:30%"])
    return scn, run_chaos_inprocess(scn, robot_for(scn), tmp_path)


# slow (50 s: the network faults in the agent processes are the default suite's (test_network_faults_apply_in_the_agent_processes_over_the_stack); this is the long intersect under them)
@pytest.mark.slow
def test_intersect_crossing_with_dropped_and_delayed_plans(tmp_path):
    """The first 9 s of intersect (the references cross at ~7 s) with 30% of plans dropped and
    50 ms added: no contact, d_th kept (within the stated 5 cm), the faults in the log."""
    from quadflock.ops.logs import iter_samples

    scn, s = _intersect_chaos(tmp_path, duration_s=9.0)
    robot = robot_for(scn)
    assert not [c for c in s["collisions"] if c["kind"] in ("robot-robot", "robot-obstacle", "trunk-ground")]
    assert s["min_robot_robot_distance_m"] >= robot.hocbf.d_th - 0.05
    assert s["worst_neighbour_plan_age_steps"] >= 4
    logged = [msgs.decode(d, "Fault") for _, _, d in iter_samples(tmp_path / "log.mcap", "/faults")]
    kinds = {f.kind for f in logged}
    assert kinds == {"drop", "delay"}
    assert len(logged) == sum(sum(v.values()) for v in s["faults"]["injected"].values())


@pytest.mark.slow
def test_intersect_with_dropped_and_delayed_plans_is_safe(tmp_path):
    """Issue 7 done-when: intersect with 30% of plans dropped and 50 ms added: no collision; status
    and summary report the worst neighbour-plan age used. (Slow: ~50 s alone, 90-130 s on a
    loaded machine.) With the right-hand rule both robots now pass and reach their goals
    (12.2 s / 12.9 s; nearest 0.587 m, the stalest plan used 11 steps beyond OSDCP's)."""
    from quadflock.ops.logs import statuses

    scn, s = _intersect_chaos(tmp_path)
    robot = robot_for(scn)
    physical = [c for c in s["collisions"] if c["kind"] in ("robot-robot", "robot-obstacle", "trunk-ground")]
    assert not physical, physical
    assert s["min_robot_robot_distance_m"] >= robot.hocbf.d_th - 0.05
    assert s["success"] and all(a["reached"] and not a["fell"] for a in s["agents"].values()), s["agents"]
    # 50 ms is 5 NMPC steps: the freshest plan is 4 steps beyond OSDCP's own delay, drops add more
    assert s["worst_neighbour_plan_age_steps"] >= 4
    assert s["worst_neighbour_plan_age_s"] == pytest.approx((s["worst_neighbour_plan_age_steps"] + 1) * 0.01)
    for i, a in s["agents"].items():
        assert a["worst_neighbour_plan_age_steps"] >= 4, i
        inj = s["faults"]["injected"][i]
        assert inj["drop"] > 0 and inj["delay"] > 0
    assert s["faults"]["network"] == ["delay plan:50ms", "drop plan:30%"]
    last = {i: st[-1] for i, st in statuses(tmp_path / "log.mcap").items()}
    assert all(int(st.worst_plan_age_steps) >= 4 for st in last.values())


# --------------------------------------------------------------------------- process faults
def test_process_fault_specs():
    from quadflock.ops.chaos import parse_process_fault

    f = parse_process_fault("kill", "agent:2@8.0")
    assert (f.service, f.t0, f.t1) == ("agent2", 8.0, None)
    f = parse_process_fault("stall", "agent:1@6.0..6.5")
    assert (f.service, f.t0, f.t1) == ("agent1", 6.0, 6.5)
    for kind, text in (("kill", "agent:2"), ("kill", "agent:2@1..2"), ("stall", "agent:1@6"), ("stall", "x@5..4")):
        with pytest.raises(ConfigError) as ei:
            parse_process_fault(kind, text)
        assert "\n" not in str(ei.value) and text in str(ei.value)


@pytest.mark.zenoh
def test_chaos_kill_agent_over_the_stack(tmp_path):
    """quadflock chaos --kill agent:2@1.0: the stack runs on, robot 2 is damped within 50 ms of
    sim time, the kill is in the log and in summary.json."""
    import json
    import subprocess

    from conftest import QUADFLOCK, scenario_dict, write_yaml
    from quadflock.ops.logs import iter_samples

    scn = write_yaml(tmp_path / "stand.yaml", scenario_dict(3.0))
    out = tmp_path / "run"
    r = subprocess.run([QUADFLOCK, "chaos", str(scn), "--kill", "agent:2@1.0", "--out", str(out), "-q"],
                       capture_output=True, text=True, timeout=240)
    s = json.loads((out / "summary.json").read_text())
    a2 = s["agents"]["2"]
    assert a2["agent_died_at_s"] is not None and 1.0 <= a2["agent_died_at_s"] <= 1.05 + 0.05, (a2, r.stderr[-2000:])
    assert a2["damped_at_s"] - 1.0 <= 0.05 + 0.05
    assert s["agents"]["1"]["agent_died_at_s"] is None
    kills = [f for f in s["faults"]["process"] if f["kind"] == "kill"]
    assert kills and kills[0]["sent"] and kills[0]["target"] == "agent:2"
    logged = [msgs.decode(d, "Fault") for _, _, d in iter_samples(out / "log.mcap", "/faults")]
    assert [f.kind for f in logged] == ["kill"] and logged[0].injector == "chaos"


@pytest.mark.zenoh
def test_chaos_stall_agent_over_the_stack(tmp_path):
    """--stall agent:1@1.0..1.03: SIGSTOP then SIGCONT; the sim-host counts the missed ticks (each
    waits out the lockstep timeout), agent 1 answers again after, both logged. The injector acts
    on the clock topic, outside the lockstep loop, so on a loaded machine its SIGSTOP lands some
    ticks after 1.0 (16 ticks late once, in a CI run beside an eval): the misses are bounded by
    the window, not pinned to it. (30 ticks x the 200 ms lockstep timeout stay inside Zenoh's
    10 s liveliness lease; a 60-tick stall has the sim-host declare the agent gone.)"""
    import json
    import subprocess

    from conftest import QUADFLOCK, scenario_dict, write_yaml
    from quadflock.ops.logs import iter_samples

    scn = write_yaml(tmp_path / "stand.yaml", scenario_dict(2.0))
    out = tmp_path / "run"
    r = subprocess.run([QUADFLOCK, "chaos", str(scn), "--stall", "agent:1@1.0..1.03", "--out", str(out), "-q"],
                       capture_output=True, text=True, timeout=240)
    s = json.loads((out / "summary.json").read_text())
    assert r.returncode == 0, r.stderr[-2000:]
    a1, a2 = s["agents"]["1"], s["agents"]["2"]
    assert 1 <= a1["deadline_misses"] <= 32 and a1["agent_died_at_s"] is None, a1
    assert a2["deadline_misses"] <= 5, a2  # not stalled (a loaded machine: a few 200 ms waits on it too)
    ticks = [int(msgs.decode(d, "LowCmd").tick) for _, _, d in iter_samples(out / "log.mcap", "robot/1/lowcmd")]
    assert max(ticks) >= 1900  # agent 1 answered again after the resume, to the end
    assert [f["kind"] for f in s["faults"]["process"]] == ["stall", "resume"]
    logged = [msgs.decode(d, "Fault").kind for _, _, d in iter_samples(out / "log.mcap", "/faults")]
    assert logged == ["stall", "resume"]


def test_nmpc_stall_finds_the_spawned_child():
    """--stall nmpc:I hits only agent I's NMPC child (a multiprocessing spawn process)."""
    import multiprocessing as mp
    import os

    from quadflock.ops.chaos import nmpc_children, parse_process_fault

    f = parse_process_fault("stall", "nmpc:1@6.0..6.5")
    assert f.service == "agent1" and f.nmpc_child
    p = mp.get_context("spawn").Process(target=time.sleep, args=(30,))
    p.start()
    try:
        # a just-started child shows the parent's command line until its exec: wait for it (a
        # chaos stall comes seconds into a run, long after the NMPC child started)
        deadline = time.monotonic() + 10.0
        while p.pid not in nmpc_children(os.getpid()) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert p.pid in nmpc_children(os.getpid())
    finally:
        p.kill()
        p.join()


def test_an_nmpc_fault_asks_for_that_agents_nmpc_child_and_lockstep_agents_default_to_a_thread():
    """A lockstep agent runs its NMPC in a thread unless told (agent/main.py ``nmpc_in_child``); a realtime
    one in a child. An ``nmpc:I`` fault's compose gives agent I ``--nmpc-process`` (its child is the
    target), and no other agent."""
    from conftest import scenario_dict

    from quadflock.agent.main import nmpc_in_child
    from quadflock.ops.chaos import with_nmpc_children
    from quadflock.ops.compose import generated_compose

    assert nmpc_in_child(lockstep=True) is False and nmpc_in_child(lockstep=False) is True
    assert nmpc_in_child(True, True) is True and nmpc_in_child(False, False) is False
    scn = parse(scenario_dict(2.0), ScenarioConfig, "test")
    compose = generated_compose(scn, "lockstep")
    out = with_nmpc_children(compose, {"agent1"})
    assert out.services["agent1"].args == [*compose.services["agent1"].args, "--nmpc-process"]
    assert out.services["agent2"].args == compose.services["agent2"].args
    assert with_nmpc_children(compose, set()) is compose


# --------------------------------------------------------------------------- a silent agent
def test_shim_damps_a_live_agent_whose_commands_stopped():
    """A live agent whose newest command is > 50 ticks old (stalled, cut off, dropped): damping."""
    from quadflock.simhost.shim import RobotShim

    s = RobotShim(1, np.full(12, 33.5), 1.0)
    s.begin_tick(100)
    cmd = msgs.cls("LowCmd")(tick=100, robot_id=1, tau=np.full(12, 5.0), q_des=np.zeros(12), dq_des=np.zeros(12),
                             kp=np.zeros(12), kd=np.zeros(12))
    s.offer(msgs.encode(cmd, "LowCmd"))
    s.damping, s.applied = False, s.latest
    dq = np.linspace(-1, 1, 12)
    for tick in (100, 120, 150):  # up to 50 ticks old: still applied
        s.begin_tick(tick)
        np.testing.assert_array_equal(s.torques(np.zeros(12), dq), np.full(12, 5.0))
    s.begin_tick(151)
    np.testing.assert_array_equal(s.torques(np.zeros(12), dq), -1.0 * dq)
    assert s.stale_ticks == 1


@pytest.mark.zenoh
def test_network_faults_apply_in_the_agent_processes_over_the_stack(tmp_path):
    """--drop plan:50% with a process fault (so the multi-process stack runs): each agent
    process wraps its transport in the scenario's faults, and their drops are in the log."""
    import json
    import subprocess

    from conftest import QUADFLOCK, scenario_dict, write_yaml
    from quadflock.ops.logs import iter_samples

    scn = write_yaml(tmp_path / "pair.yaml", scenario_dict(2.0, controller="hocbf_dnmpc", obstacles=[]))
    out = tmp_path / "run"
    r = subprocess.run([QUADFLOCK, "chaos", str(scn), "--drop", "plan:50%", "--stall", "agent:1@1.5..1.52",
                        "--out", str(out), "-q"], capture_output=True, text=True, timeout=300)
    s = json.loads((out / "summary.json").read_text())
    assert "warning" not in s["faults"], (s["faults"], r.stderr[-2000:])
    logged = [msgs.decode(d, "Fault") for _, _, d in iter_samples(out / "log.mcap", "/faults")]
    by = {f.injector for f in logged if f.kind == "drop"}
    assert by == {"agent/1", "agent/2"}, by
    assert s["faults"]["injected"]["1"].get("drop", 0) > 20 and s["faults"]["injected"]["2"].get("drop", 0) > 20
