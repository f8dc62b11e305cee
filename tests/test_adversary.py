"""An outside client against a live team (issue 15): raw Zenoh sessions of its own and a CDR encoder
written here from the .msg field lists (no project helper encodes what it sends), one test per
class of attack. Each runs the same short lockstep stand episode over Zenoh (the sim-host and two
threaded agent runtimes in this process, each on its own session) and asserts: nothing applied, the
bad messages counted by reason in summary.json's ``rejected_reasons``, the outcome equal to the
unattacked run's (success; nearest approaches within 1 cm), no stall (lockstep misses <= 1 % of ticks).
"""
from __future__ import annotations

import json
import struct
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from conftest import mcap_raw, new_team, scenario_dict

DURATION_S = 1.0
ATTACK_TICK = 300  # the attacker strikes once robot 1's LowState passes this tick
N_TICKS = int(DURATION_S * 1000)


# --------------------------------------------------------------------------- a CDR encoder of our own
class Cdr:
    """Little-endian plain CDR (the ROS 2 default): a 4-byte encapsulation header, then every primitive
    aligned to its size relative to the byte after the header."""

    def __init__(self):
        self.b = bytearray(b"\x00\x01\x00\x00")

    def _put(self, fmt: str, size: int, *v) -> "Cdr":
        self.b += b"\x00" * ((-(len(self.b) - 4)) % size)
        self.b += struct.pack("<" + fmt, *v)
        return self

    def u8(self, v): return self._put("B", 1, v)
    def boolean(self, v): return self._put("B", 1, 1 if v else 0)
    def u16(self, v): return self._put("H", 2, v)
    def u32(self, v): return self._put("I", 4, v)
    def u64(self, v): return self._put("Q", 8, v)
    def f64(self, v): return self._put("d", 8, v)

    def f64s(self, vs):
        vs = list(vs)
        return self._put(f"{len(vs)}d", 8, *vs) if vs else self

    def bools(self, vs):
        for v in vs:
            self.boolean(v)
        return self

    def seq_f64(self, vs):
        vs = list(vs)
        return self.u32(len(vs)).f64s(vs)

    def string(self, s: str):
        raw = s.encode() + b"\x00"
        self.u32(len(raw))
        self.b += raw
        return self

    def bytes(self) -> bytes:
        return bytes(self.b)


def enc_lowstate(tick, robot_id, dq=0.0):
    c = Cdr().u64(tick).f64(tick * 1e-3).u8(robot_id)
    c.f64s([0.0, 0.8, -1.6] * 4).f64s([dq] * 12).f64s([0.0] * 12)
    return c.f64s([1, 0, 0, 0]).f64s([0, 0, 0]).f64s([0, 0, 9.81]).bools([True] * 4).f64s([30.0] * 4).bytes()


def enc_odom(tick, robot_id, position=(0.0, 0.5, 0.28), velocity=(0.0, 0.0, 0.0)):
    c = Cdr().u64(tick).f64(tick * 1e-3).u8(robot_id)
    return c.f64s(position).f64s([1, 0, 0, 0]).f64s(velocity).f64s([0, 0, 0]).bytes()


def enc_plan(step, agent_id, n=10):
    c = Cdr().u64(step).f64(step * 0.01).u8(agent_id).u16(n).f64(0.01)
    x = np.zeros((n + 1, 12))
    x[:, 0] = 0.0  # a plan sitting right on top of the neighbour
    return c.seq_f64(x.ravel()).seq_f64(np.zeros(n * 12)).u8(0).string("rti").f64(1.0).bytes()


def enc_clock(tick, state):
    return Cdr().u64(tick).f64(tick * 1e-3).string("lockstep").string(state).bytes()


def enc_status(agent_id, sim_time, note, misses):
    c = Cdr().f64(sim_time).u8(agent_id).string("stand").string("stand")
    for _ in range(2):  # TimingStats nmpc_solve_ms, wbc_tick_ms
        c.u64(1).f64(0.1).f64(0.1).f64(0.1).f64(0.1)
    c.u32(misses).boolean(True).u32(0).string(note)
    for _ in range(5):  # rejected_<topic>
        c.u32(0)
    # worst_plan_age_steps, worst_plan_age_s, consensus_cost, rejected_reasons, nmpc_timeouts, wbc_fallbacks,
    # nmpc_accel_releases, nmpc_overruns, wbc_stale_plan_ticks, wbc_held_ticks, nmpc_fallbacks, nmpc_fallback_reason
    return c.u32(0).f64(0.0).f64(0.0).string("").u32(0).u32(0).u32(0).u32(0).u32(0).u32(0).u32(0).string("").bytes()


def test_encoder_matches_the_wire_types():
    """The hand-written encoder speaks the project's types (else the attacks below test nothing)."""
    from quadflock.common import msgs

    assert int(msgs.decode_checked(enc_lowstate(7, 1), "LowState").tick) == 7
    assert msgs.decode_checked(enc_odom(7, 2), "Odom").robot_id == 2
    p = msgs.decode_checked(enc_plan(3, 2), "Plan")
    assert p.step == 3 and p.x.shape == (132,) and p.solver == "rti"
    assert msgs.decode_checked(enc_clock(9, "finished"), "Clock").state == "finished"
    st = msgs.decode(enc_status(2, 0.5, "forged", 424242), "AgentStatus")
    assert st.note == "forged" and st.deadline_misses == 424242 and st.wbc_tick_ms.count == 1


# --------------------------------------------------------------------------- the attacker
class Attacker:
    """Its own Zenoh session; watches robot 1's LowState tick from the raw bytes and fires once."""

    def __init__(self, team: str, attack):
        self.team, self.attack = team, attack
        self.session = zenoh.open(zenoh.Config())
        self.tick = -1
        self.sent: dict[str, int] = {}
        self._go = threading.Event()
        self._stop = threading.Event()
        self._sub = self.session.declare_subscriber(f"qf/{team}/robot/1/lowstate", self._on)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _on(self, sample) -> None:
        raw = bytes(sample.payload.to_bytes())
        self.tick = struct.unpack_from("<Q", raw, 4)[0]
        if self.tick >= ATTACK_TICK:
            self._go.set()

    def put(self, suffix: str, payload: bytes) -> None:
        self.session.put(f"qf/{self.team}/{suffix}", payload)
        self.sent[suffix] = self.sent.get(suffix, 0) + 1

    def _run(self) -> None:
        while not self._go.wait(0.05):
            if self._stop.is_set():
                return
        self.attack(self)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=30)
        self._sub.undeclare()
        self.session.close()


# --------------------------------------------------------------------------- one episode over Zenoh
def run_team(out: Path, robot, attack=None) -> dict:
    from quadflock.agent.main import make_core
    from quadflock.agent.runtime import AgentRuntime
    from quadflock.common.config import ScenarioConfig, parse
    from quadflock.common.keys import Keys
    from quadflock.common.transport import ZenohTransport
    from quadflock.simhost.sim import SimHost, SimOptions

    team = new_team()
    keys = Keys(team)
    scn = parse(scenario_dict(DURATION_S), ScenarioConfig, "<adversary>")
    sim_tx = ZenohTransport()
    sim = SimHost(scn, robot, sim_tx, keys, SimOptions(mode="lockstep", startup_timeout_s=30.0,
                                                         final_status_timeout_s=3.0), out_dir=out)
    agents = []
    for a in scn.agents:
        tx = ZenohTransport()
        rt = AgentRuntime(make_core(a.id, scn, robot), tx, keys, threaded=True, lockstep=True, idle_timeout_s=20.0)
        agents.append((rt, tx))
    attacker = Attacker(team, attack) if attack is not None else None
    t0 = time.monotonic()
    try:
        for rt, _ in agents:
            rt.start()
        summary = sim.run()
        codes = {rt.core.id: rt.wait(timeout=10.0) for rt, _ in agents}
        finished = {rt.core.id: rt.done.is_set() for rt, _ in agents}
    finally:
        if attacker is not None:
            attacker.close()
        for rt, tx in agents:
            rt.done.set()
            rt._q.put(("stop", b""))
            rt.close()
            tx.close()
        sim.close()
        sim_tx.close()
    summary["_wall_s"] = time.monotonic() - t0
    summary["_exit"] = codes
    summary["_finished"] = finished
    summary["_sent"] = dict(attacker.sent) if attacker is not None else {}
    summary["_agents"] = {rt.core.id: rt for rt, _ in agents}
    return summary


@pytest.fixture(scope="module")
def baseline(tmp_path_factory, robot):
    return run_team(tmp_path_factory.mktemp("adv-base"), robot)


def assert_unchanged(s: dict, base: dict) -> None:
    assert s["completed"] and s["success"] == base["success"] is True
    assert s["sim_time_s"] == pytest.approx(DURATION_S)
    for k in ("min_robot_robot_distance_m", "min_robot_obstacle_distance_m"):
        assert abs(s[k] - base[k]) <= 0.01, k
    assert s["deadline_misses"] <= 0.01 * N_TICKS * len(s["agents"])
    assert s["_exit"] == {1: 0, 2: 0} and all(s["_finished"].values())
    for a in s["agents"].values():
        assert a["agent_died_at_s"] is None and not a["fell"]


def report(name: str, s: dict) -> None:
    line = {"class": name, "sent": s["_sent"], "rejected_reasons": s["rejected_reasons"],
            "deadline_misses": s["deadline_misses"], "wall_s": round(s["_wall_s"], 2)}
    print("ADVERSARY " + json.dumps(line))


def test_unattacked_counts_nothing(baseline):
    assert_unchanged(baseline, baseline)
    assert baseline["rejected_reasons"] == {}
    report("none", baseline)


def test_future_stamped_lowstate_and_odom(tmp_path, robot, baseline):
    """Finding 1: one LowState + Odom pair at tick + 10^9 per robot froze an agent."""
    def attack(a):
        for i in (1, 2):
            a.put(f"robot/{i}/lowstate", enc_lowstate(a.tick + 10**9, i))
            a.put(f"robot/{i}/odom", enc_odom(a.tick + 10**9, i))

    s = run_team(tmp_path, robot, attack)
    report("future_tick", s)
    assert_unchanged(s, baseline)
    assert s["rejected_reasons"] == {"lowstate.tick_window": 2, "odom.tick_window": 2}


def test_future_plans_cannot_evict(tmp_path, robot, baseline):
    """Finding 2: eight plans per neighbour id stamped far ahead evicted the genuine ones."""
    def attack(a):
        step = a.tick // 10
        for i in (1, 2):
            for j in range(8):
                a.put(f"agent/{i}/plan", enc_plan(step + 10**9 + j, i))

    s = run_team(tmp_path, robot, attack)
    report("future_plans", s)
    assert_unchanged(s, baseline)
    assert s["rejected_reasons"] == {"plan.tick_window": 32}  # 16 forged plans, each seen by both agents
    last_step = N_TICKS // 10
    for i, rt in s["_agents"].items():
        steps = sorted(rt.core.team._nb[3 - i].plans)
        assert steps and max(steps) <= last_step and len(steps) == 8


def test_status_of_another_agent(tmp_path, robot, baseline):
    """Finding 3: a status on agent 1's own key naming agent 2 replaced agent 2's summary entry."""
    def attack(a):
        for _ in range(3):
            a.put("agent/1/status", enc_status(2, a.tick * 1e-3, "forged", 424242))
            time.sleep(0.05)

    s = run_team(tmp_path, robot, attack)
    report("status_id", s)
    assert_unchanged(s, baseline)
    assert s["rejected_reasons"] == {"status.id": 3} and s["rejected_messages"]["status"] == 3
    a2 = s["agents"]["2"]
    assert a2["note"] != "forged" and a2["agent_deadline_misses"] != 424242 and a2["mode"] == "final"


def test_absurd_state(tmp_path, robot, baseline):
    """Finding 4: finite but absurd odom (1e300) stalled the controller."""
    def attack(a):
        a.put("robot/1/odom", enc_odom(a.tick + 1, 1, position=(1e300, 0.0, 0.28)))
        a.put("robot/1/odom", enc_odom(a.tick + 2, 1, velocity=(0.0, 1e300, 0.0)))
        a.put("robot/1/lowstate", enc_lowstate(a.tick + 3, 1, dq=1e300))

    s = run_team(tmp_path, robot, attack)
    report("absurd_state", s)
    assert_unchanged(s, baseline)
    assert s["rejected_reasons"] == {"odom.bounds": 2, "lowstate.bounds": 1}


def test_forged_end_of_run(tmp_path, robot, baseline):
    """Finding 5: one Clock 'finished' ended the run (both agents exited 0, their robots fell)."""
    def attack(a):
        a.put("world/clock", enc_clock(a.tick + 1, "finished"))  # plausible: the next tick
        a.put("world/clock", enc_clock(a.tick + 10**9, "aborted"))  # implausible

    s = run_team(tmp_path, robot, attack)
    report("forged_end", s)
    assert_unchanged(s, baseline)
    assert s["rejected_reasons"] == {"clock.contradicted": 2, "clock.tick_window": 2}


def test_lowcmd_flood(tmp_path, robot, baseline):
    """Finding 7: junk on agent 1's own lowcmd key slowed the team 8x and grew the log without bound."""
    rng = np.random.default_rng(0)
    good_len = len(Cdr().u64(0).u8(1).f64s([0.0] * 60).bytes())

    def attack(a):
        for k in range(3000):
            n = good_len if k % 2 else int(rng.integers(1, 400))
            a.put("robot/1/lowcmd", rng.integers(0, 256, n, dtype=np.uint8).tobytes())

    s = run_team(tmp_path, robot, attack)
    report("lowcmd_flood", s)
    assert_unchanged(s, baseline)
    got = s["rejected_messages"]["lowcmd"]
    assert got > 0 and s["recorder_refused"] == {"lowcmd": got}
    assert set(s["rejected_reasons"]) <= {"lowcmd.LowCmd", "lowcmd.rate"} | {
        f"lowcmd.LowCmd.{f}" for f in ("tau", "q_des", "dq_des", "kp", "kd", "kp/kd", "robot_id", "tick")}
    raw = mcap_raw(tmp_path / "log.mcap")
    assert len(raw["robot/1/lowcmd"]) <= len(raw["robot/1/lowstate"])  # no junk was written
    assert s["_wall_s"] < 3 * baseline["_wall_s"] + 10


@pytest.mark.slow
def test_two_ups_of_one_compose_at_once(tmp_path):
    """Finding 6: two `quadflock up` of the same compose file on one machine cross-talked (both on team
    demo). Each now gets a team of its own: both succeed, each log holds only its own robots' messages."""
    from conftest import QUADFLOCK, ProcGroup, compose_dict, write_yaml
    from quadflock.common import msgs

    duration = 2.0
    n = int(duration * 1000)
    scn = write_yaml(tmp_path / "scenario.yaml", scenario_dict(duration_s=duration))
    comp = write_yaml(tmp_path / "compose.yaml", compose_dict("demo", scn.name))
    runs = [tmp_path / "runs-a", tmp_path / "runs-b"]
    env = {"QUADFLOCK_UP_TEAM": ""}  # unset: each `up` picks its own
    groups = [ProcGroup([QUADFLOCK, "up", str(comp), "--runs", str(r), "--quiet"], cwd=tmp_path, env=env)
              for r in runs]
    try:
        codes = [g.wait(240) for g in groups]
    finally:
        for g in groups:
            g.kill()
    assert codes == [0, 0], [g.output[-2000:] for g in groups]
    teams = []
    for r in runs:
        (run,) = [d for d in r.iterdir() if d.is_dir()]
        meta = json.loads((run / "run.json").read_text())
        teams.append(meta["team"])
        s = json.loads((run / "summary.json").read_text())
        assert s["success"] and s["deadline_misses"] <= 0.01 * n * 2
        from mcap.reader import make_reader

        with open(run / "log.mcap", "rb") as f:
            topics = {ch.topic for ch in make_reader(f).get_summary().channels.values()}
        assert topics and all(t.startswith(f"qf/{meta['team']}/") for t in topics), topics
        raw = mcap_raw(run / "log.mcap")
        for i in (1, 2):
            by_tick: dict[int, set[bytes]] = {}
            for _t, b in raw[f"robot/{i}/lowcmd"]:
                by_tick.setdefault(int(msgs.decode(b, "LowCmd").tick), set()).add(b)
            # one answer per tick (a resend's answer is the same bytes); another run's would differ
            assert len(by_tick) >= 0.99 * n and max(by_tick) < n
            assert all(len(v) == 1 for v in by_tick.values())
    assert teams[0] != teams[1] and all(t.startswith("demo-") for t in teams)


def test_wellformed_flood_on_one_key(tmp_path, robot, baseline):
    """Issue 15, flood isolation in the agent: 5000 well-formed, plausible LowStates (a recent tick, robot 1's
    id) on robot 1's key as fast as one session sends them. Past the key's intake budget they are dropped
    before decoding and counted as lowstate.rate; the ones within it are stale and answered by nothing."""
    def attack(a):
        payload = enc_lowstate(a.tick - 5, 1)
        for _ in range(5000):
            a.put("robot/1/lowstate", payload)

    s = run_team(tmp_path, robot, attack)
    report("lowstate_flood", s)
    assert_unchanged(s, baseline)
    assert set(s["rejected_reasons"]) == {"lowstate.rate"}, s["rejected_reasons"]
    got = s["rejected_reasons"]["lowstate.rate"]
    assert 0 < got <= 5000 and s["agents"]["1"]["rejected_messages"]["lowstate"] == got
    assert s["agents"]["2"]["agent_rejected_messages"] == 0
    assert s["_wall_s"] < 3 * baseline["_wall_s"] + 10
