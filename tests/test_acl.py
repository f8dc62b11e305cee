"""Zenoh access control and authentication (issue 7, part 4) over real Zenoh on loopback:
with the config ops/zenoh_acl.py writes from a compose file, a session holding agent 1's
credentials gets its own LowCmd through and is refused on agent 2's; a wrong password gets
nothing through; a mutually authenticated TLS pair works (certificates made at test time)."""
from __future__ import annotations

import shutil
import threading
import time

import pytest

from conftest import free_port, new_team
from quadflock.common.config import ZenohCfg, parse
from quadflock.ops.compose import ComposeConfig
from quadflock.common.keys import Keys
from quadflock.common.transport import ZenohTransport
from quadflock.ops.zenoh_acl import acl_block, make_certs, service_zenoh_cfg, write_security

pytestmark = pytest.mark.zenoh


def _compose(team: str) -> ComposeConfig:
    return parse({"name": "acl", "team": team, "scenario": "x.yaml", "services": {
        "simhost": {"role": "simhost"},
        "agent1": {"role": "agent", "id": 1}, "agent2": {"role": "agent", "id": 2}}}, ComposeConfig, "<acl>")


class Inbox:
    def __init__(self):
        self.keys: list[str] = []
        self.cond = threading.Condition()

    def __call__(self, key: str, _payload: bytes) -> None:
        with self.cond:
            self.keys.append(key)
            self.cond.notify_all()

    def wait_for(self, key: str, timeout: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout
        with self.cond:
            while key not in self.keys:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.cond.wait(left)
            return True


def _pair(files, team, sim_user="simhost", peer_user="agent1", scheme="tcp", peer_files=None):
    port = free_port()
    host = "localhost" if scheme == "tls" else "127.0.0.1"
    sim = ZenohTransport(service_zenoh_cfg(ZenohCfg(listen=[f"{scheme}/{host}:{port}"], multicast=False),
                                           files, sim_user))
    sim.endpoint = f"{scheme}/{host}:{port}"
    peer = ZenohTransport(service_zenoh_cfg(ZenohCfg(connect=[f"{scheme}/{host}:{port}"], multicast=False),
                                            peer_files or files, peer_user))
    return sim, peer


def _put_until(pub, inbox: Inbox, key: str, timeout: float = 5.0) -> bool:
    """Publish until it arrives (a session's routes take a moment after it opens)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        pub(b"x")
        if inbox.wait_for(key, 0.1):
            return True
    return False


def test_acl_block_names_each_agents_keys():
    acl = acl_block(_compose("t"))
    rules = {r["id"]: r for r in acl["rules"]}
    assert acl["default_permission"] == "deny" and acl["enabled"]
    assert rules["agent1-publishes"]["key_exprs"] == ["qf/t/robot/1/lowcmd", "qf/t/agent/1/**"]
    assert rules["agent2-publishes"]["key_exprs"] == ["qf/t/robot/2/lowcmd", "qf/t/agent/2/**"]
    assert "qf/t/robot/*/lowstate" in rules["simhost-publishes"]["key_exprs"]
    pol = {p["id"]: p["rules"] for p in acl["policies"]}
    assert "simhost-publishes" not in pol["agent1"] and "agent2-publishes" not in pol["agent1"]


def test_agent1_credentials_cannot_command_robot2(tmp_path):
    """The sim-host (the team's router) and agent 2 never see what agent 1 may not publish."""
    team = new_team()
    k = Keys(team)
    files = write_security(_compose(team), tmp_path / "zenoh")
    assert (files.dictionary.stat().st_mode & 0o777) == 0o600
    assert "access_control" not in files.config_for("agent1").read_text()  # clients hold credentials only
    sim, agent1 = _pair(files, team)
    agent2 = ZenohTransport(service_zenoh_cfg(ZenohCfg(connect=agent1_connect(sim)), files, "agent2"))
    try:
        inbox, inbox2 = Inbox(), Inbox()
        sim.subscribe(k.all, inbox)
        agent2.subscribe(k.all, inbox2)
        assert _put_until(agent1.publisher(k.lowcmd(1)), inbox, k.lowcmd(1)), "agent 1's own LowCmd never arrived"
        assert _put_until(agent1.publisher(k.plan(1)), inbox2, k.plan(1)), "agent 1's plan never reached agent 2"
        for _ in range(20):
            agent1.publisher(k.lowcmd(2))(b"spoof")
            agent1.publisher(k.lowstate(1))(b"spoof")
            agent1.publisher(k.plan(2))(b"spoof")
            agent1.publisher(k.clock)(b"spoof")
        assert _put_until(agent1.publisher(k.status(1)), inbox, k.status(1))  # sent after the refused ones
        assert inbox2.wait_for(k.status(1))
        time.sleep(0.2)
        for box in (inbox, inbox2):
            assert not {k.lowcmd(2), k.lowstate(1), k.plan(2), k.clock} & set(box.keys), box.keys
    finally:
        agent2.close()
        agent1.close()
        sim.close()


def agent1_connect(sim: ZenohTransport) -> list[str]:
    return [sim.endpoint]


def test_simhost_alone_publishes_lowstate(tmp_path):
    team = new_team()
    k = Keys(team)
    files = write_security(_compose(team), tmp_path / "zenoh")
    sim, agent1 = _pair(files, team)
    try:
        inbox = Inbox()
        agent1.subscribe(k.all, inbox)
        assert _put_until(sim.publisher(k.lowstate(1)), inbox, k.lowstate(1))
        assert _put_until(sim.publisher(k.clock), inbox, k.clock)
    finally:
        agent1.close()
        sim.close()


def test_wrong_password_gets_nothing_through(tmp_path):
    team = new_team()
    comp = _compose(team)
    files = write_security(comp, tmp_path / "zenoh")
    forged = write_security(comp, tmp_path / "forged", passwords={"agent1": "guessed"})
    _refused(files, forged, team)


def _refused(files, rogue, team, scheme="tcp"):
    """A client with the wrong credentials cannot open its session (a client exits when its
    router refuses it); nothing it could publish reaches the router."""
    import zenoh

    k = Keys(team)
    port = free_port()
    host = "localhost" if scheme == "tls" else "127.0.0.1"
    sim = ZenohTransport(service_zenoh_cfg(ZenohCfg(listen=[f"{scheme}/{host}:{port}"]), files, "simhost"))
    try:
        inbox = Inbox()
        sim.subscribe(k.all, inbox)
        with pytest.raises(zenoh.ZError):
            ZenohTransport(service_zenoh_cfg(ZenohCfg(connect=[f"{scheme}/{host}:{port}"]), rogue, "agent1"))
        time.sleep(0.2)
        assert not inbox.keys
    finally:
        sim.close()


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl makes the test certificates")
@pytest.mark.parametrize("identity", ["tls", "both"])
def test_mutual_tls_pair_with_acl_by_certificate(tmp_path, identity):
    """Subjects by certificate common name (tls) or by common name and user (both)."""
    team = new_team()
    k = Keys(team)
    comp = _compose(team)
    certs = make_certs(tmp_path / "certs", ["simhost", "agent1", "agent2", "tool"])
    files = write_security(comp, tmp_path / "zenoh", identity=identity, certs=certs)
    sim, agent1 = _pair(files, team, scheme="tls")
    try:
        inbox = Inbox()
        sim.subscribe(k.all, inbox)
        assert _put_until(agent1.publisher(k.lowcmd(1)), inbox, k.lowcmd(1), timeout=8.0)
        for _ in range(20):
            agent1.publisher(k.lowcmd(2))(b"spoof")
        assert _put_until(agent1.publisher(k.status(1)), inbox, k.status(1))
        assert k.lowcmd(2) not in inbox.keys
    finally:
        agent1.close()
        sim.close()


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl makes the test certificates")
def test_tls_refuses_a_certificate_from_another_ca(tmp_path):
    team = new_team()
    comp = _compose(team)
    good = write_security(comp, tmp_path / "good", identity="tls",
                          certs=make_certs(tmp_path / "ca1", ["simhost", "agent1", "agent2", "tool"]))
    rogue = write_security(comp, tmp_path / "rogue", identity="tls",
                           certs=make_certs(tmp_path / "ca2", ["simhost", "agent1", "agent2", "tool"]))
    _refused(good, rogue, team, scheme="tls")


@pytest.mark.parametrize("identity", ["usrpwd", "both"])
def test_secure_services_is_all_a_launcher_calls(tmp_path, identity):
    """secure_services(compose, folder) -> each service's ZenohCfg; the stack's sessions then talk,
    under the ACL, and a bad compose (no router endpoint) is one line."""
    if identity == "both" and shutil.which("openssl") is None:
        pytest.skip("openssl makes the test certificates")
    from quadflock.ops.zenoh_acl import TOOL_USER, secure_services

    team = new_team()
    k = Keys(team)
    scheme = "tls" if identity == "both" else "tcp"
    comp = parse({"name": "acl", "team": team, "scenario": "x.yaml", "services": {
        "simhost": {"role": "simhost", "zenoh": {"listen": [f"{scheme}/127.0.0.1:{free_port()}"]}},
        "agent1": {"role": "agent", "id": 1}, "agent2": {"role": "agent", "id": 2}}}, ComposeConfig, "<acl>")
    cfgs = secure_services(comp, tmp_path / "sec", identity=identity)
    assert set(cfgs) == {"simhost", "agent1", "agent2", TOOL_USER}
    assert cfgs["simhost"].mode == "router" and cfgs["agent1"].mode == "client"
    sim = ZenohTransport(cfgs["simhost"])
    a1 = ZenohTransport(cfgs["agent1"])
    tool = ZenohTransport(cfgs[TOOL_USER])
    try:
        inbox = Inbox()
        sim.subscribe(k.all, inbox)
        assert _put_until(a1.publisher(k.lowcmd(1)), inbox, k.lowcmd(1), timeout=8.0)
        assert _put_until(tool.publisher(k.faults), inbox, k.faults)
        for _ in range(10):
            a1.publisher(k.lowcmd(2))(b"x")
            tool.publisher(k.lowstate(2))(b"x")
        assert _put_until(a1.publisher(k.plan(1)), inbox, k.plan(1))
        assert k.lowcmd(2) not in inbox.keys and k.lowstate(2) not in inbox.keys
    finally:
        tool.close()
        a1.close()
        sim.close()
    bad = parse({**comp.model_dump(), "services": {**comp.model_dump()["services"],
                 "simhost": {"role": "simhost"}}}, ComposeConfig, "<acl>")
    with pytest.raises(ValueError) as ei:
        secure_services(bad, tmp_path / "bad")
    assert "\n" not in str(ei.value) and "listen" in str(ei.value)
