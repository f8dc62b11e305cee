"""``quadflock up`` (DESIGN.md "Contracts", "Time", "Transports"): the sim-host and two agents
as OS processes over Zenoh, on multicast scouting and on explicit endpoints; lockstep runs
are bit for bit the same twice and the same as in-process; a SIGKILLed agent is named, its
robot damped within 50 ms of sim time, and the other robot runs to the end."""
from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import (QUADFLOCK, ProcGroup, compose_dict, free_port, mcap_raw, new_team, payloads, scenario_dict,
                      write_yaml)
from quadflock.common import msgs
from quadflock.common.config import CONFIG_DIR
from quadflock.common.config import ScenarioConfig, ZenohCfg, load_robot
from quadflock.common.keys import Keys

pytestmark = pytest.mark.zenoh

IDS = (1, 2)
KINDS = ("robot/{i}/lowstate", "robot/{i}/odom", "robot/{i}/lowcmd", "agent/{i}/plan", "world/clock")
RUN_TIMEOUT_S = 120.0


def setup_run(tmp_path: Path, team: str, duration_s: float = 1.0, **compose_over) -> tuple[Path, Path]:
    scn = write_yaml(tmp_path / "scenario.yaml", scenario_dict(duration_s=duration_s))
    comp = write_yaml(tmp_path / "compose.yaml", compose_dict(team, scn.name, **compose_over))
    return comp, tmp_path / "runs"


def start_up(comp: Path, runs: Path, team: str | None = None) -> ProcGroup:
    """``team``: the run joins exactly this team (the test watches it), not a fresh one."""
    return ProcGroup([QUADFLOCK, "up", str(comp), "--runs", str(runs), "--quiet"], cwd=comp.parent,
                     env={"QUADFLOCK_UP_TEAM": team} if team else None)


def run_dir_of(runs: Path) -> Path:
    dirs = [d for d in runs.iterdir() if d.is_dir()]
    assert len(dirs) == 1, dirs
    return dirs[0]


def up_and_wait(comp: Path, runs: Path) -> tuple[ProcGroup, int, Path]:
    p = start_up(comp, runs)
    try:
        rc = p.wait(RUN_TIMEOUT_S)
    finally:
        p.kill()
    return p, rc, run_dir_of(runs)


def dedup(seq: list[bytes]) -> list[bytes]:
    """Collapse consecutive identical payloads: the lockstep loop re-sends LowState k (same bytes) when an
    answer is late, and the recorder logs every sample sent."""
    out: list[bytes] = []
    for b in seq:
        if not out or out[-1] != b:
            out.append(b)
    return out


def ticks(raw, topic: str, short: str) -> list[int]:
    return [int(msgs.decode(b, short).tick) for b in dedup(payloads(raw, topic))]


def check_summary_ok(summary: dict, n_ticks: int) -> None:
    assert summary["success"] is True, summary
    assert summary["completed"] is True
    assert summary["failed_processes"] == []
    assert summary["interrupted"] is False
    assert summary["sim_time_s"] == pytest.approx(n_ticks / 1000)
    assert summary["collisions"] == []
    for i in ("1", "2"):
        a = summary["agents"][i]
        assert not a["fell"], a
        assert 0.25 <= a["min_trunk_height_m"] <= a["max_trunk_height_m"] <= 0.32, a
        assert a["agent_died_at_s"] is None and a["damped_at_s"] is None
        assert a["rejected_commands"] == 0
    for name, pr in summary["processes"].items():
        assert pr["exit_code"] == 0, (name, pr)


def check_mcap_topics(run_dir: Path, n_ticks: int) -> dict:
    raw = mcap_raw(run_dir / "log.mcap")
    for i in IDS:
        for kind in KINDS:
            assert raw.get(kind.format(i=i)), f"no {kind.format(i=i)} in the MCAP: {sorted(raw)}"
        assert ticks(raw, f"robot/{i}/lowstate", "LowState") == list(range(n_ticks))
        assert ticks(raw, f"robot/{i}/odom", "Odom") == list(range(n_ticks))
        assert ticks(raw, f"robot/{i}/lowcmd", "LowCmd") == list(range(n_ticks))
        assert [int(msgs.decode(b, "Plan").step) for b in payloads(raw, f"agent/{i}/plan")] == \
            list(range(n_ticks // 10))
    assert len(raw["world/clock"]) >= n_ticks // 10
    return raw


# --------------------------------------------------------------------------- (a) quadflock up, multicast
@pytest.fixture(scope="module")
def demo_up(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("up")
    comp, runs = setup_run(tmp, new_team())
    p, rc, run_dir = up_and_wait(comp, runs)
    return p, rc, run_dir


def test_up_exits_zero_with_four_processes(demo_up):
    p, rc, run_dir = demo_up
    assert rc == 0, p.output[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    check_summary_ok(summary, 1000)
    # launcher + 3: the three services were separate OS processes, children of the launcher
    pids = {name: pr["pid"] for name, pr in summary["processes"].items()}
    assert set(pids) == {"simhost", "agent1", "agent2"}
    assert len(set(pids.values())) == 3 and p.popen.pid not in pids.values()
    # (the launcher's own helpers aside: git rev-parse / status for run.json's git_revision, seen as git
    # or, when a poll caught one between its fork and its exec and it was gone by the next, with the
    # launcher's own command line)
    launcher_argv = [str(a) for a in p.argv]  # the script's; its command line has the interpreter before it
    children = {pid: " ".join(argv) for pid, argv in p.direct_children().items()
                if argv[:1] != ["git"] and argv[-len(launcher_argv):] != launcher_argv}
    assert set(children) == set(pids.values()), children  # the launcher started these three and nothing else
    assert "-m quadflock.ops.simhost_main" in children[pids["simhost"]]
    assert "-m quadflock.agent --id 1" in children[pids["agent1"]]
    assert "-m quadflock.agent --id 2" in children[pids["agent2"]]


def test_up_writes_the_run_folder(demo_up):
    _p, _rc, run_dir = demo_up
    for f in ("log.mcap", "summary.json", "run.json", "compose.yaml", "scenario.yaml"):
        assert (run_dir / f).is_file(), f
    for name in ("simhost", "agent1", "agent2"):
        assert (run_dir / "logs" / f"{name}.log").is_file()
    meta = json.loads((run_dir / "run.json").read_text())
    assert set(meta["services"]) == {"simhost", "agent1", "agent2"}
    assert "versions" in meta and "git_revision" in meta
    agent_log = (run_dir / "logs" / "agent1.log").read_text()
    assert "agent 1 up" in agent_log


def test_up_mcap_has_the_five_topic_kinds_for_both_robots(demo_up):
    _p, _rc, run_dir = demo_up
    check_mcap_topics(run_dir, 1000)


# --------------------------------------------------------------------------- (b) explicit endpoints
def test_up_on_explicit_endpoints(tmp_path):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    comp, runs = setup_run(tmp_path, new_team(), simhost_zenoh={"listen": [ep], "multicast": False},
                           agent_zenoh={"connect": [ep], "multicast": False})
    p, rc, run_dir = up_and_wait(comp, runs)
    assert rc == 0, p.output[-3000:]
    meta = json.loads((run_dir / "run.json").read_text())
    sim_argv = meta["services"]["simhost"]["argv"]
    assert meta["services"]["simhost"]["pid"] > 0
    assert sim_argv[sim_argv.index("--listen") + 1] == ep and "--no-multicast" in sim_argv
    for a in ("agent1", "agent2"):
        argv = meta["services"][a]["argv"]
        assert argv[argv.index("--connect") + 1] == ep and "--no-multicast" in argv
    check_summary_ok(json.loads((run_dir / "summary.json").read_text()), 1000)
    check_mcap_topics(run_dir, 1000)


# --------------------------------------------------------------------------- (c) determinism
# slow (25 s: tests/test_determinism.py's two-agent team over Zenoh is the default suite's byte-for-byte check)
@pytest.mark.slow
def test_lockstep_is_bit_for_bit_over_zenoh_and_in_process(tmp_path):
    from quadflock.ops.inprocess import run_inprocess

    # A generous lockstep timeout: on a shared 2-core machine a 200 ms stall is a deadline miss, which
    # (by design) changes the trajectory. The contract is reproducibility when every answer arrives.
    runs = []
    for k in range(2):
        comp, root = setup_run(tmp_path / f"z{k}", new_team(), lockstep_timeout_ms=5000)
        p, rc, run_dir = up_and_wait(comp, root)
        assert rc == 0, p.output[-3000:]
        summary = json.loads((run_dir / "summary.json").read_text())
        assert summary["deadline_misses"] == 0, summary
        runs.append(mcap_raw(run_dir / "log.mcap"))
    scn = ScenarioConfig.model_validate(scenario_dict(duration_s=1.0))
    run_inprocess(scn, load_robot("a1"), tmp_path / "inproc")
    inproc = mcap_raw(tmp_path / "inproc" / "log.mcap")
    for i in IDS:
        for kind in ("lowstate", "odom", "lowcmd"):
            topic = f"robot/{i}/{kind}"
            z0, z1, ip = (dedup(payloads(r, topic)) for r in (*runs, inproc))
            assert len(z0) == 1000
            assert z0 == z1, f"{topic}: the two Zenoh runs differ"
            assert z0 == ip, f"{topic}: Zenoh and in-process differ"


# --------------------------------------------------------------------------- (d) an agent dies
class ClockWatch:
    """The newest world/clock tick of a team, watched over Zenoh from the test process."""

    def __init__(self, team: str):
        from quadflock.common.transport import ZenohTransport

        self.tick, self.state = -1, None
        self._lock = threading.Lock()
        self.tx = ZenohTransport(ZenohCfg())
        self.tx.subscribe(Keys(team).clock, self._on)

    def _on(self, _k: str, payload: bytes) -> None:
        c = msgs.decode(payload, "Clock")
        with self._lock:
            self.tick, self.state = max(self.tick, int(c.tick)), str(c.state)

    def close(self) -> None:
        self.tx.close()


def kill_agent_at(p: ProcGroup, watch: ClockWatch, tick: int, agent_id: int) -> tuple[int, int]:
    """Wait (the run alive, within RUN_TIMEOUT_S) for the team's clock to reach ``tick``, then
    SIGKILL agent ``agent_id``'s process; its pid and the clock's tick just after the kill."""
    deadline = time.monotonic() + RUN_TIMEOUT_S
    while watch.tick < tick:
        assert p.popen.poll() is None, p.output[-3000:]
        assert time.monotonic() < deadline, f"the run never reached tick {tick} (at {watch.tick})"
        time.sleep(0.01)
    victim = p.child_pid("-m quadflock.agent", f"--id {agent_id}")
    assert victim is not None, p.seen
    os.kill(victim, signal.SIGKILL)
    return victim, watch.tick


def team_run_killing_agent_2(tmp_path: Path, scenario: str, tick: int, timeout_s: float, **changes) -> tuple[Path, dict]:
    """``configs/scenarios/<scenario>.yaml`` (with ``changes``) over the stack, agent 2 SIGKILLed
    at ``tick``: the run folder and its summary, once the run exits non-zero naming agent2."""
    import yaml

    team = new_team()
    scn = yaml.safe_load((CONFIG_DIR / "scenarios" / f"{scenario}.yaml").read_text())
    scn.update(changes)
    scn_path = write_yaml(tmp_path / "scenario.yaml", scn)
    comp = write_yaml(tmp_path / "compose.yaml", compose_dict(team, scn_path.name))
    runs = tmp_path / "runs"
    watch = ClockWatch(team)
    p = start_up(comp, runs, team)
    try:
        kill_agent_at(p, watch, tick, 2)
        rc = p.wait(timeout_s)
    finally:
        p.kill()
        watch.close()
    assert rc != 0
    run_dir = run_dir_of(runs)
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["failed_processes"] == ["agent2"]
    return run_dir, s


def test_killed_agent_is_named_and_its_robot_damped(tmp_path):
    team = new_team()
    duration = 3.0
    n = int(duration * 1000)
    comp, runs = setup_run(tmp_path, team, duration_s=duration)
    watch = ClockWatch(team)
    p = start_up(comp, runs, team)
    try:
        victim, killed_at_tick = kill_agent_at(p, watch, 1000, 1)  # mid-run: 1 s of the 3 s simulated
        rc = p.wait(RUN_TIMEOUT_S)
    finally:
        p.kill()
        watch.close()
    assert rc != 0, p.output[-3000:]
    run_dir = run_dir_of(runs)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["failed_processes"] == ["agent1"], summary["failed_processes"]
    assert summary["processes"]["agent1"]["pid"] == victim
    assert summary["processes"]["agent1"]["signal"] == "SIGKILL"
    assert summary["processes"]["agent2"]["exit_code"] == 0
    assert summary["processes"]["simhost"]["exit_code"] == 0
    assert summary["success"] is False
    assert summary["completed"] is True  # the sim-host ran the scenario to its end
    a1, a2 = summary["agents"]["1"], summary["agents"]["2"]
    assert a1["agent_died_at_s"] is not None and a1["damped_at_s"] is not None, a1
    assert a1["agent_died_at_s"] >= killed_at_tick / 1000 - 0.05
    assert a2["agent_died_at_s"] is None and a2["damped_at_s"] is None
    assert not a2["fell"] and 0.25 <= a2["min_trunk_height_m"] <= a2["max_trunk_height_m"] <= 0.32, a2

    raw = mcap_raw(run_dir / "log.mcap")  # readable after the death
    last_cmd_s = max(t for t, _ in raw["robot/1/lowcmd"]) / 1e9
    assert 0.0 <= a1["damped_at_s"] - last_cmd_s <= 0.050, (last_cmd_s, a1["damped_at_s"])
    # the other robot (and this one, damped) kept stepping to the end
    assert ticks(raw, "robot/2/lowstate", "LowState") == list(range(n))
    assert ticks(raw, "robot/2/lowcmd", "LowCmd") == list(range(n))
    assert ticks(raw, "robot/1/lowstate", "LowState") == list(range(n))
    # after damping began, robot 1's applied torques are the damping law: tau(k) = clip(-kd dq(k-1))
    states = [msgs.decode(b, "LowState") for b in dedup(payloads(raw, "robot/1/lowstate"))]
    k0 = int(round(a1["damped_at_s"] * 1000))
    kd = load_robot("a1").safety.damping_kd
    from quadflock.common import a1 as a1model

    lim = np.asarray(a1model.torque_limits())
    for k in range(k0 + 1, n, 97):
        np.testing.assert_allclose(states[k].tau_est, np.clip(-kd * states[k - 1].dq, -lim, lim), atol=1e-9)


# slow (120 s: the default suite's kill test is test_killed_agent_is_named_and_its_robot_damped)
@pytest.mark.slow
@pytest.mark.zenoh
def test_killed_agent_in_a_team_keeps_the_other_clear(tmp_path):
    """Team safety (OSDCP): agent 2 is SIGKILLed mid-walk; agent 1 keeps d_th from its robot's
    last known position (held), reaches its goal, and its status names the stale neighbour."""
    run_dir, s = team_run_killing_agent_2(tmp_path, "push_pair", 4000, RUN_TIMEOUT_S,  # mid-walk
                                          duration_s=18.0, disturbances=[])
    a1 = s["agents"]["1"]
    assert a1["reached"] and not a1["fell"], a1
    assert s["min_robot_robot_distance_m"] >= 0.6 - 0.05, s["min_robot_robot_distance_m"]
    assert not [c for c in s["collisions"] if c["kind"] == "robot-robot"], s["collisions"]
    notes = {msgs.decode(d, "AgentStatus").note for t, d in mcap_raw(run_dir / "log.mcap")["agent/1/status"]}
    assert any("2: gone, held" in n for n in notes), notes


@pytest.mark.slow
@pytest.mark.zenoh
def test_agent_killed_mid_intersect_is_damped_and_the_other_finishes_clear(tmp_path):
    """Issue 7 done-when: intersect over the stack, agent 2 SIGKILLed at 6 s, while the right-hand
    rule has the two passing each other (nearest ~0.64 m at 7-8 s without the kill): robot 2 is
    damped within 50 ms of its last command, summary.json names the death, and robot 1 keeps
    d_th - 0.05 m from it (held at its last position, extrapolated 0.2 s) and reaches its goal."""
    from quadflock.ops.logs import odom_tracks

    run_dir, s = team_run_killing_agent_2(tmp_path, "intersect", 6000, 4 * RUN_TIMEOUT_S)
    a1, a2 = s["agents"]["1"], s["agents"]["2"]
    assert a2["agent_died_at_s"] is not None and a2["damped_at_s"] is not None, a2
    raw = mcap_raw(run_dir / "log.mcap")
    last_cmd_s = max(t for t, _ in raw["robot/2/lowcmd"]) / 1e9
    assert 0.0 <= a2["damped_at_s"] - last_cmd_s <= 0.050, (last_cmd_s, a2["damped_at_s"])
    assert a1["reached"] and not a1["fell"], a1
    assert not [c for c in s["collisions"] if c["kind"] in ("robot-robot", "trunk-ground") and 1 in (c["a"], c["b"])]
    tr = odom_tracks(run_dir / "log.mcap")
    n = min(len(tr[1]["t"]), len(tr[2]["t"]))
    d = np.hypot(*(tr[1]["pos"][:n, :2] - tr[2]["pos"][:n, :2]).T)
    assert d.min() >= 0.6 - 0.05, d.min()
    print(f"\nkilled mid-intersect: robot 1 reached at {a1['reached_at_s']} s, min distance {d.min():.3f} m, "
          f"robot 2 damped {1e3 * (a2['damped_at_s'] - last_cmd_s):.1f} ms after its last command")
