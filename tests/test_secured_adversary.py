"""A compromised agent identity under the secured compose (issue 15, "Done when"): `quadflock up` with
``security: {identity: usrpwd | tls}`` makes the sim-host the team's router with a deny-by-default ACL;
an attacker holding agent 1's credentials (its config file from ``<run>/zenoh/``) opens a raw Zenoh
session of its own (no project transport helper) beside the genuine agent 1 and tries, while the team runs,
to (a) change agent 2's entry in summary.json, (b) end the run, (c) evict agent 2's plans -- each on the
keys agent 1 may publish and on the other agent's / the sim-host's keys. A second raw session with the
tool identity (it may subscribe to everything) watches what the router forwards.

Asserted: the outcome equals an unattacked lockstep run of the same scenario (success; nearest approaches
within 1 cm), agent 2's entry is agent 2's own, what passes the ACL is counted by reason, what the ACL
drops never arrives anywhere, the run's log holds none of the forgeries, and no stall (lockstep misses
<= 1 % of ticks).
"""
from __future__ import annotations

import json
import shutil
import struct
import threading
import time
from pathlib import Path

import pytest
import yaml
import zenoh

from conftest import QUADFLOCK, ProcGroup, mcap_raw, new_team, scenario_dict, write_yaml
from test_adversary import enc_clock, enc_plan, enc_status

pytestmark = [pytest.mark.zenoh,
              pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl makes the test certificates")]

DURATION_S = 2.0
N_TICKS = int(DURATION_S * 1000)
ATTACK_TICK = 400  # the attacker strikes once robot 1's LowState passes this tick
FAR = 10**9  # steps ahead of any genuine plan


def raw_session(run: Path, user: str, endpoint: str) -> zenoh.Session:
    """A plain Zenoh client session with ``user``'s credentials (its json5 file from the run folder)."""
    conf = zenoh.Config.from_file(str(run / "zenoh" / f"{user}.json5"))
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


class Watcher:
    """The tool identity: every payload the router forwards on the watched keys."""

    def __init__(self, session: zenoh.Session, keys: list[str]):
        self.got: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()
        self._subs = [session.declare_subscriber(k, self._on) for k in keys]

    def _on(self, sample) -> None:
        with self._lock:
            self.got.append((str(sample.key_expr), bytes(sample.payload.to_bytes())))

    def seen(self, key: str, payload: bytes) -> bool:
        with self._lock:
            return (key, payload) in self.got

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def attack(sess: zenoh.Session, root: str, tick: int) -> dict[str, list[bytes]]:
    """Every forgery once, by key (the allowed ones first, then the ones the ACL should drop)."""
    step = tick // 10
    sent: dict[str, list[bytes]] = {}

    def put(suffix: str, payload: bytes) -> None:
        sess.put(f"{root}/{suffix}", payload)
        sent.setdefault(suffix, []).append(payload)

    # (a) agent 2's summary entry: a status naming agent 2 on agent 1's own key, then on agent 2's
    for k in range(3):
        put("agent/1/status", enc_status(2, tick * 1e-3, "forged", 424242 + k))
        put("agent/2/status", enc_status(2, tick * 1e-3, "forged", 434343 + k))
        time.sleep(0.05)
    # (c) plans: far-future steps on agent 1's own key (as agent 1, and claiming agent 2), and on agent 2's
    for j in range(8):
        put("agent/1/plan", enc_plan(step + FAR + j, 1))
        put("agent/1/plan", enc_plan(step + FAR + j, 2))
        put("agent/2/plan", enc_plan(step + FAR + j, 2))
    # (b) end the run: a plausible "finished" (the next tick) and an "aborted"
    put("world/clock", enc_clock(tick + 1, "finished"))
    put("world/clock", enc_clock(tick + 1, "aborted"))
    return sent


def _run_json(runs: Path) -> tuple[Path, dict] | None:
    for d in runs.glob("*/run.json"):
        try:
            return d.parent, json.loads(d.read_text())
        except (OSError, json.JSONDecodeError):
            return None
    return None


def _arg(argv: list[str], flag: str) -> str:
    return argv[argv.index(flag) + 1]


def secured_run(tmp_path: Path, identity: str) -> dict:
    from quadflock.common.config import CONFIG_DIR

    scheme = "tls" if identity in ("tls", "both") else "tcp"
    d = yaml.safe_load((CONFIG_DIR / "compose" / "demo-tls.yaml").read_text())
    team = new_team()
    scn = write_yaml(tmp_path / "scenario.yaml", scenario_dict(duration_s=DURATION_S))
    d.update(team=team, scenario=scn.name, security={"identity": identity})
    d["services"]["simhost"]["zenoh"] = {"listen": [f"{scheme}/127.0.0.1:0"], "multicast": False}
    comp = write_yaml(tmp_path / "compose.yaml", d)
    runs = tmp_path / "runs"
    root = f"qf/{team}"
    p = ProcGroup([QUADFLOCK, "up", str(comp), "--runs", str(runs), "--quiet"], cwd=tmp_path,
                  env={"QUADFLOCK_UP_TEAM": team})
    sessions: list[zenoh.Session] = []
    watcher = None
    sent: dict[str, list[bytes]] = {}
    try:
        deadline = time.monotonic() + 120
        state = None
        while time.monotonic() < deadline and p.popen.poll() is None:
            state = _run_json(runs)
            if state and state[1]["services"]["simhost"]["healthy_at"]:
                break
            time.sleep(0.05)
        assert state and state[1]["services"]["simhost"]["healthy_at"], p.output[-3000:]
        run, meta = state
        endpoint = _arg(meta["services"]["simhost"]["argv"], "--listen")
        if scheme == "tls":
            endpoint = endpoint.replace("127.0.0.1", "localhost")  # the certificates name localhost
        tool, rogue = raw_session(run, "tool", endpoint), raw_session(run, "agent1", endpoint)
        sessions += [tool, rogue]
        watcher = Watcher(tool, [f"{root}/agent/*/status", f"{root}/agent/*/plan", f"{root}/world/clock"])
        ticks = []
        go = threading.Event()

        def on_ls(sample) -> None:
            t = struct.unpack_from("<Q", bytes(sample.payload.to_bytes()), 4)[0]
            ticks.append(t)
            if t >= ATTACK_TICK:
                go.set()

        sub = rogue.declare_subscriber(f"{root}/robot/1/lowstate", on_ls)  # agent 1 may subscribe to all
        assert go.wait(120), f"robot 1's LowState never reached tick {ATTACK_TICK}: {p.output[-3000:]}"
        sub.undeclare()
        sent = attack(rogue, root, ticks[-1])
        time.sleep(0.3)  # what the router forwards reaches the watcher
        rc = p.wait(180)
    finally:
        if watcher is not None:
            watcher.close()
        for s in sessions:
            s.close()
        p.kill()
    assert rc == 0, p.output[-3000:]
    summary = json.loads((run / "summary.json").read_text())
    meta = json.loads((run / "run.json").read_text())
    return {"summary": summary, "meta": meta, "sent": sent, "watcher": watcher, "run": run}


@pytest.fixture(scope="module")
def unattacked(tmp_path_factory, robot):
    """The same scenario without the attacker: one lockstep episode in process (lockstep: the outcome
    does not depend on the transport or the machine's speed)."""
    from quadflock.common.config import ScenarioConfig, parse
    from quadflock.ops.inprocess import run_inprocess

    scn = parse(scenario_dict(duration_s=DURATION_S), ScenarioConfig, "<secured-adversary>")
    return run_inprocess(scn, robot, tmp_path_factory.mktemp("sec-base"), record=False)


@pytest.mark.parametrize("identity", ["usrpwd", pytest.param("tls", marks=pytest.mark.slow)])
def test_compromised_agent_identity(tmp_path, identity, unattacked):
    r = secured_run(tmp_path, identity)
    s, sent, w = r["summary"], r["sent"], r["watcher"]
    print("SECURED-ADVERSARY " + json.dumps({"identity": identity, "sent": {k: len(v) for k, v in sent.items()},
                                             "rejected_reasons": s["rejected_reasons"],
                                             "deadline_misses": s["deadline_misses"]}))
    # the outcome of the unattacked run
    assert s["completed"] and s["success"] is True and unattacked["success"] is True
    assert s["sim_time_s"] == pytest.approx(DURATION_S) and s["stop_reason"] is None
    for k in ("min_robot_robot_distance_m", "min_robot_obstacle_distance_m"):
        assert abs(s[k] - unattacked[k]) <= 0.01, (k, s[k], unattacked[k])
    assert s["deadline_misses"] <= 0.01 * N_TICKS * 2
    assert all(v["exit_code"] == 0 for v in r["meta"]["services"].values()), r["meta"]["services"]
    for a in s["agents"].values():
        assert a["agent_died_at_s"] is None and not a["fell"] and a["mode"] == "final"
    # what agent 1's identity may publish reached the team, and was refused by reason, never applied:
    # 3 statuses naming agent 2 (the sim-host), 8 + 8 plans each seen by both agents
    for key in ("agent/1/status", "agent/1/plan"):
        assert all(w.seen(f"qf/{r['meta']['team']}/{key}", b) for b in sent[key]), key
    assert s["rejected_reasons"] == {"status.id": 3, "plan.tick_window": 16, "plan.id": 16}, s["rejected_reasons"]
    assert s["rejected_messages"]["status"] == 3 and s["rejected_messages"]["plan"] == 32
    assert s["rejected_messages"]["clock"] == 0
    # (a) agent 2's entry is agent 2's own: its note, its counts (its 16 refused plans, not zeroed)
    a2 = s["agents"]["2"]
    assert a2["note"] != "forged" and a2["agent_deadline_misses"] == 0 and a2["controller"] == "stand"
    assert a2["rejected_messages"]["plan"] == 16 and a2["agent_rejected_messages"] == 16
    # (b), (c) and (a) on the keys agent 1 may not publish: the router dropped every one, nobody saw it
    for key in ("agent/2/status", "agent/2/plan", "world/clock"):
        assert sent[key] and not any(w.seen(f"qf/{r['meta']['team']}/{key}", b) for b in sent[key]), key
    # the log holds none of it: the sim-host's recorder refused the 3 statuses and the 16 plans that passed the ACL
    assert s["recorder_refused"] == {"status": 3, "plan": 16}, s["recorder_refused"]
    forged = {b for v in sent.values() for b in v}
    raw = mcap_raw(r["run"] / "log.mcap")
    assert raw["agent/1/plan"] and not forged & {b for v in raw.values() for _t, b in v}
    # (c) no agent lost its neighbour's plans: the plans used were as fresh as in the unattacked run
    for i, a in s["agents"].items():
        assert a["worst_neighbour_plan_age_steps"] == unattacked["agents"][i]["worst_neighbour_plan_age_steps"], i
