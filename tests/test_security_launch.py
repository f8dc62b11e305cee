"""Zenoh access control wired into ``quadflock up`` (issue 7, part 4): a compose file's
``security: {identity: tls}`` makes the launcher write a throw-away CA, certificates and one
Zenoh config per service into ``<run>/zenoh/``; the sim-host is the team's router holding the
ACL, the agents and the launcher's observer are clients with their own certificates. The demo
runs with TLS on, and a session holding agent 1's identity is refused, by the launched stack's
router, when it publishes robot 2's LowCmd."""
from __future__ import annotations

import json
import shutil
import subprocess
import threading
import time
from pathlib import Path

import pytest
import yaml

from conftest import QUADFLOCK, ProcGroup, mcap_raw, new_team, scenario_dict, write_yaml
from quadflock.common.config import CONFIG_DIR, ConfigError, ZenohCfg
from quadflock.ops.compose import load_compose
from quadflock.common.keys import Keys
from quadflock.common.transport import ZenohTransport

pytestmark = [pytest.mark.zenoh,
              pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl makes the test certificates")]

SPOOF = b"spoofed-by-agent1"


def _run_json(runs: Path) -> tuple[Path, dict] | None:
    for d in runs.glob("*/run.json"):
        try:
            return d.parent, json.loads(d.read_text())
        except (OSError, json.JSONDecodeError):
            return None
    return None


def _arg(argv: list[str], flag: str) -> str:
    return argv[argv.index(flag) + 1]


class Seen:
    def __init__(self):
        self.items: list[tuple[str, bytes]] = []
        self.cond = threading.Condition()

    def __call__(self, key: str, payload: bytes) -> None:
        with self.cond:
            self.items.append((key, payload))
            self.cond.notify_all()

    def has(self, key: str, payload: bytes, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        with self.cond:
            while (key, payload) not in self.items:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.cond.wait(left)
            return True


def _probe(run: Path, sim_argv: list[str], team: str) -> dict:
    """While the stack runs: a client with agent 1's identity (its config file from the run folder)
    publishes robot 2's LowCmd (refused) and its own keys (let through); a tool-identity client
    watches what the router forwards."""
    k = Keys(team)
    probe_key = f"{k.root}/agent/1/probe"  # under agent/1/**: agent 1 may publish it
    endpoint = _arg(sim_argv, "--listen").replace("127.0.0.1", "localhost")  # the certificates name localhost

    def client(user: str) -> ZenohTransport:
        return ZenohTransport(ZenohCfg(mode="client", connect=[endpoint], multicast=False,
                                       config_file=str(run / "zenoh" / f"{user}.json5")))

    watcher, rogue = client("tool"), client("agent1")
    try:
        seen = Seen()
        watcher.subscribe(k.lowcmd(2), seen)
        watcher.subscribe(probe_key, seen)
        time.sleep(0.3)  # the watcher's subscriptions reach the router
        spoof, probe, own = rogue.publisher(k.lowcmd(2)), rogue.publisher(probe_key), rogue.publisher(k.lowcmd(1))
        allowed = False
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not allowed:
            for _ in range(5):
                spoof(SPOOF)
            own(SPOOF)  # malformed on its own key: passes the ACL, the sim-host drops and counts it
            probe(SPOOF)
            allowed = seen.has(probe_key, SPOOF, 0.1)
        time.sleep(0.3)
        return {"allowed_arrived": allowed, "spoof_arrived": (k.lowcmd(2), SPOOF) in seen.items}
    finally:
        rogue.close()
        watcher.close()


def test_demo_tls_runs_and_refuses_agent1_commanding_robot2(tmp_path):
    """configs/compose/demo-tls.yaml (a 3 s stand): TLS and the ACL on, the run succeeds; agent 1's identity
    gets its own keys through the launched router and never robot 2's LowCmd; private keys only in <run>/zenoh."""
    d = yaml.safe_load((CONFIG_DIR / "compose" / "demo-tls.yaml").read_text())
    assert d["security"] == {"identity": "tls"} and d["services"]["simhost"]["zenoh"]["listen"][0].startswith("tls/")
    team = new_team()
    scn = write_yaml(tmp_path / "scenario.yaml", scenario_dict(duration_s=3.0))
    d.update(team=team, scenario=scn.name)
    comp = write_yaml(tmp_path / "compose.yaml", d)
    runs = tmp_path / "runs"
    p = ProcGroup([QUADFLOCK, "up", str(comp), "--runs", str(runs), "--quiet"], cwd=tmp_path,
                  env={"QUADFLOCK_UP_TEAM": team})
    try:
        deadline = time.monotonic() + 120
        state = None
        while time.monotonic() < deadline and p.popen.poll() is None:
            state = _run_json(runs)
            if state and state[1]["services"]["simhost"]["healthy_at"]:
                break
            time.sleep(0.1)
        assert state and state[1]["services"]["simhost"]["healthy_at"], p.output[-3000:]
        run, meta = state
        sim_argv, a1_argv = meta["services"]["simhost"]["argv"], meta["services"]["agent1"]["argv"]
        assert _arg(sim_argv, "--zenoh-mode") == "router" and _arg(a1_argv, "--zenoh-mode") == "client"
        assert _arg(a1_argv, "--zenoh-config") == str(run / "zenoh" / "agent1.json5")
        assert not _arg(sim_argv, "--listen").endswith(":0")  # a free port picked at launch
        probe = _probe(run, sim_argv, team)
        rc = p.wait(180)
    finally:
        p.kill()
    assert rc == 0, p.output[-3000:]
    assert probe["allowed_arrived"], "agent 1's identity got none of its own keys through"
    assert not probe["spoof_arrived"], "robot 2's LowCmd from agent 1's identity passed the router"
    summary = json.loads((run / "summary.json").read_text())
    assert summary["success"] is True, summary
    ag = summary["agents"]
    assert ag["1"]["rejected_commands"] > 0  # the control: what passed the ACL reached the sim-host's shim
    assert ag["2"]["rejected_commands"] == 0  # the spoof never did
    raw = mcap_raw(run / "log.mcap")
    assert SPOOF not in {b for _t, b in raw.get("robot/2/lowcmd", [])}
    # secrets: private keys only under <run>/zenoh, 0600, in a 0700 folder; the CA key is gone
    zdir = run / "zenoh"
    assert (zdir.stat().st_mode & 0o777) == 0o700
    keys = [f for f in run.rglob("*") if f.is_file() and b"PRIVATE KEY" in f.read_bytes()]
    assert keys and all(zdir in f.parents for f in keys), keys
    assert all((f.stat().st_mode & 0o777) == 0o600 for f in keys), [(f, oct(f.stat().st_mode)) for f in keys]
    assert not list(zdir.rglob("ca.key"))
    for f in zdir.glob("*.json5"):
        assert (f.stat().st_mode & 0o777) == 0o600


@pytest.mark.parametrize("security, reason", [
    ({"identity": "tlz"}, "security.identity: Input should be 'none', 'usrpwd', 'tls' or 'both'"),
    ({"identity": "tls", "cert": "x"}, "security.cert: unknown field"),
    ("tls", "security: Input should be a valid dictionary"),
    ({"identity": "usrpwd"}, "simhost zenoh.listen 'tls/127.0.0.1:0' must be a tcp/ endpoint"),
])
def test_bad_security_fails_in_one_line(tmp_path, security, reason):
    d = yaml.safe_load((CONFIG_DIR / "compose" / "demo-tls.yaml").read_text())
    d["security"] = security
    comp = write_yaml(tmp_path / "compose.yaml", d)
    with pytest.raises(ConfigError) as ei:
        load_compose(comp)
    msg = str(ei.value)
    assert "\n" not in msg and str(comp) in msg and reason in msg, msg


def test_up_with_a_bad_security_key_exits_2_in_one_line(tmp_path):
    d = yaml.safe_load((CONFIG_DIR / "compose" / "demo-tls.yaml").read_text())
    d["security"] = {"identiy": "tls"}
    comp = write_yaml(tmp_path / "compose.yaml", d)
    r = subprocess.run([QUADFLOCK, "up", str(comp), "--runs", str(tmp_path / "runs")], capture_output=True, text=True,
                       timeout=60, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "security.identiy: unknown field" in lines[0] and str(comp) in lines[0], r.stderr
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_a_security_less_compose_is_unchanged():
    """No ``security``: identity none, and the stock demo keeps its peer-mode command lines."""
    from quadflock.ops.launcher import service_argv

    comp = load_compose(CONFIG_DIR / "compose" / "demo.yaml")
    assert comp.security.identity == "none"
    argv = service_argv("agent1", comp.services["agent1"], comp, Path("s.yaml"), Path("run"))
    assert "--zenoh-config" not in argv and _arg(argv, "--zenoh-mode") == "peer"


def test_bench_loop_with_usrpwd_agents_started_before_the_router():
    """bench loop's stack (agents depend on the sim-host only being started): under usrpwd the agents' clients
    keep trying until the router listens, and the run completes."""
    from quadflock.ops.bench import loop_bench

    res = loop_bench(1.0, record=False, security="usrpwd")
    assert res["exit_code"] == 0 and res["security"] == "usrpwd" and res["sim_s"] >= 1.0 - 1e-9, res
    assert res["cpu_s_per_sim_s"] > 0


def test_loop_security_bench_pairs_each_run_with_its_neighbouring_none_runs(monkeypatch):
    import quadflock.ops.bench as bench

    rates = iter([0.6, 0.54, 0.5, 0.5, 0.55])
    monkeypatch.setattr(bench, "loop_bench", lambda d, r, scenario=None, security="none", robot_overrides=None: {
        "security": security, "sim_seconds_per_wall_second": next(rates)})
    out = bench.loop_security_bench(1.0, False, ["none", "tls", "none", "usrpwd", "none"])["settings"]
    assert out["none"]["mean"] == pytest.approx(0.55) and out["tls"]["ratio_to_none"] == pytest.approx(0.54 / 0.55)
    assert out["tls"]["paired_ratios"] == [pytest.approx(0.54 / 0.55)]
    assert out["usrpwd"]["paired_median"] == pytest.approx(0.5 / 0.525)


def test_the_router_cannot_wait_for_its_clients(tmp_path):
    """Under security the sim-host is the router: a depends_on of it on a Zenoh service (the recorder of
    demo-recorder.yaml) could never hold, and is refused in one line; on the planner (no Zenoh) it is fine."""
    d = yaml.safe_load((CONFIG_DIR / "compose" / "demo-recorder.yaml").read_text())
    d["security"] = {"identity": "tls"}
    d["services"]["simhost"]["zenoh"] = {"listen": ["tls/127.0.0.1:0"]}
    comp = write_yaml(tmp_path / "compose.yaml", d)
    with pytest.raises(ConfigError) as ei:
        load_compose(comp)
    assert "\n" not in str(ei.value) and "services.simhost.depends_on 'recorder'" in str(ei.value), ei.value
    del d["services"]["recorder"], d["services"]["simhost"]["depends_on"]
    d["services"] = {"planner": {"role": "planner"}, **d["services"]}
    d["services"]["simhost"]["depends_on"] = {"planner": {"condition": "completed"}}
    assert load_compose(write_yaml(tmp_path / "ok.yaml", d)).security.identity == "tls"
