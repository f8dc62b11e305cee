"""Zenoh access control and authentication from a compose file (issue 7, part 4).

Topology: the sim-host's session is the team's Zenoh router (``mode: router``, a listen
endpoint) and holds the ``access_control`` block and the credentials dictionary; agents and
tools are clients that connect to it with their own identity (a user/password, and/or a
TLS certificate with mutual authentication), so every sample passes the router and its
checks. (Not peer mode: Zenoh's user/password authenticates the connecting side only, so
a peer that accepted a connection would not know whom to apply a deny-by-default ACL to;
measured with 1.10: nothing flowed.) The router enforces on what clients send it (ingress):

* agent i may publish only ``robot/<i>/lowcmd``, ``agent/<i>/**`` and the fault log, and
  declare only its own liveliness token ``alive/agent/<i>``;
* the sim-host alone publishes ``robot/*/lowstate``, ``robot/*/odom``, ``world/**``;
* tools (the launcher's observer, ``quadflock chaos``) publish only the fault log and declare
  only the launcher's liveliness token ``alive/launcher/*``;
* any other service (e.g. a recorder) publishes only the fault log and its ``alive/<role>/*``;
* everyone may subscribe (and watch liveliness) under ``qf/<team>/**``; nothing else passes
  (``default_permission: deny``). A peer with a wrong password cannot open a session at all.

Subjects are matched by Zenoh username (``transport/auth/usrpwd``), by the certificate's
common name (TLS with ``enable_mtls``), or both. ``write_security`` writes the files;
``service_zenoh_cfg`` gives the ZenohCfg a service opens its session with.
``make_certs`` makes a throw-away CA and per-service certificates with openssl (tests,
demos; never committed).
"""
from __future__ import annotations

import json
import secrets
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from ..common.config import ZenohCfg
from .compose import ComposeConfig

Identity = Literal["usrpwd", "tls", "both"]
TOOL_USER = "tool"  # the launcher's observer session, quadflock chaos
ROUTER_USER = "simhost"  # the sim-host's session is the team's router and enforces the ACL


def service_user(name: str, compose: ComposeConfig) -> str:
    """The Zenoh user (and certificate common name) of a service: simhost, agent<i>, or the service's name."""
    svc = compose.services[name]
    if svc.role == "simhost":
        return "simhost"
    if svc.role == "agent":
        return f"agent{svc.id}"
    return name


def acl_block(compose: ComposeConfig, identity: Identity = "usrpwd") -> dict[str, Any]:
    """The ``access_control`` block for a team (every session of the team uses the same one)."""
    root = f"qf/{compose.team}"
    rules: list[dict] = [
        {"id": "everyone-subscribes", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
         "key_exprs": [f"{root}/**"]},
        {"id": "everyone-receives", "permission": "allow", "flows": ["egress"],
         "messages": ["put", "liveliness_token"], "key_exprs": [f"{root}/**"]},
        {"id": "fault-log", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
         "key_exprs": [f"{root}/faults"]},
        {"id": "simhost-publishes", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
         "key_exprs": [f"{root}/robot/*/lowstate", f"{root}/robot/*/odom", f"{root}/world/**"]},
        {"id": "simhost-alive", "permission": "allow", "flows": ["ingress"], "messages": ["liveliness_token"],
         "key_exprs": [f"{root}/alive/simhost/*"]},
        {"id": "tool-alive", "permission": "allow", "flows": ["ingress"], "messages": ["liveliness_token"],
         "key_exprs": [f"{root}/alive/launcher/*"]},
    ]
    subjects: list[dict] = []
    policies: list[dict] = []

    def subject(sid: str, user: str) -> None:
        s: dict[str, Any] = {"id": sid}
        if identity in ("usrpwd", "both"):
            s["usernames"] = [user]
        if identity in ("tls", "both"):
            s["cert_common_names"] = [user]
        subjects.append(s)

    users = [service_user(n, compose) for n in compose.services] + [TOOL_USER]
    for user in users:
        subject(user, user)
    everyone = ["everyone-subscribes", "everyone-receives", "fault-log"]
    if "simhost" in users:
        policies.append({"id": "simhost", "subjects": ["simhost"],
                         "rules": everyone + ["simhost-publishes", "simhost-alive"]})
    for n, svc in compose.services.items():
        if svc.role != "agent":
            continue
        i, user = svc.id, service_user(n, compose)
        rules.append({"id": f"{user}-publishes", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
                      "key_exprs": [f"{root}/robot/{i}/lowcmd", f"{root}/agent/{i}/**"]})
        rules.append({"id": f"{user}-alive", "permission": "allow", "flows": ["ingress"],
                      "messages": ["liveliness_token"], "key_exprs": [f"{root}/alive/agent/{i}"]})
        policies.append({"id": user, "subjects": [user], "rules": everyone + [f"{user}-publishes", f"{user}-alive"]})
    for n, svc in compose.services.items():  # any other long-lived role (e.g. a recorder): listens, its token
        if svc.role in ("simhost", "agent", "planner"):
            continue
        user = service_user(n, compose)
        rules.append({"id": f"{user}-alive", "permission": "allow", "flows": ["ingress"],
                      "messages": ["liveliness_token"], "key_exprs": [f"{root}/alive/{svc.role}/*"]})
        policies.append({"id": user, "subjects": [user], "rules": everyone + [f"{user}-alive"]})
    policies.append({"id": TOOL_USER, "subjects": [TOOL_USER], "rules": everyone + ["tool-alive"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


@dataclass(frozen=True)
class SecurityFiles:
    """What ``write_security`` wrote: per user, a Zenoh json5 config file a session opens with
    (the router's, ``simhost``, with the ACL and dictionary; the clients' with credentials)."""
    folder: Path
    dictionary: Path | None  # user:password lines (usrpwd)
    configs: dict[str, Path]  # user -> json5 config file
    passwords: dict[str, str]

    def config_for(self, user: str) -> Path:
        return self.configs[user]


def write_security(compose: ComposeConfig, folder: str | Path, *, identity: Identity = "usrpwd",
                   certs: dict[str, dict[str, Path]] | None = None, passwords: dict[str, str] | None = None
                   ) -> SecurityFiles:
    """Write the credentials dictionary and one json5 config per user (mode 0600) to ``folder``:
    the router's (``simhost``) with the ACL and the dictionary, a client's with its credentials.

    ``certs`` (identity tls/both): user -> {"ca", "cert", "key"} paths (``make_certs`` gives
    them); every session then listens and connects with its certificate and checks its
    peers' against the CA (mutual TLS). Endpoints themselves (``tls/host:port``) stay in the
    compose file's ``zenoh: listen/connect``."""
    folder = Path(folder)
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    users = [service_user(n, compose) for n in compose.services] + [TOOL_USER]
    pw = dict(passwords or {})
    for u in users:
        pw.setdefault(u, secrets.token_urlsafe(18))
    dictionary = None
    if identity in ("usrpwd", "both"):
        dictionary = folder / "credentials.txt"
        _write_private(dictionary, "".join(f"{u}:{pw[u]}\n" for u in users))
    acl = acl_block(compose, identity)
    configs = {}
    for u in users:
        router = u == ROUTER_USER
        conf: dict[str, Any] = {"access_control": acl} if router else {}
        transport: dict[str, Any] = {}
        if dictionary is not None:
            auth = {"user": u, "password": pw[u]}
            if router:
                auth["dictionary_file"] = str(dictionary)
            transport["auth"] = {"usrpwd": auth}
        if identity in ("tls", "both"):
            if not certs or u not in certs:
                raise ValueError(f"zenoh security: identity {identity!r} needs a certificate for {u!r}")
            c = certs[u]
            transport["link"] = {"tls": {
                "root_ca_certificate": str(c["ca"]),
                "listen_private_key": str(c["key"]), "listen_certificate": str(c["cert"]),
                "connect_private_key": str(c["key"]), "connect_certificate": str(c["cert"]),
                "enable_mtls": True, "verify_name_on_connect": False}}
        if transport:
            conf["transport"] = transport
        path = folder / f"{u}.json5"
        _write_private(path, json.dumps(conf, indent=2) + "\n")
        configs[u] = path
    return SecurityFiles(folder, dictionary, configs, pw)


def service_zenoh_cfg(base: ZenohCfg, files: SecurityFiles, user: str) -> ZenohCfg:
    """A service's ZenohCfg with its security config file; the sim-host a router, the rest
    clients (endpoints kept: the router listens, clients connect to it; scouting off)."""
    mode = "router" if user == ROUTER_USER else "client"
    return base.model_copy(update={"config_file": str(files.config_for(user)), "mode": mode, "multicast": False})


def _write_private(path: Path, text: str) -> None:
    path.touch(mode=0o600, exist_ok=True)
    path.chmod(0o600)
    path.write_text(text)


# --------------------------------------------------------------------------- certificates
def make_certs(folder: str | Path, names: list[str], days: int = 2) -> dict[str, dict[str, Path]]:
    """A throw-away CA and, per name, a certificate with CN=name (and SAN localhost, 127.0.0.1)
    signed by it, via openssl: {name: {"ca", "cert", "key"}}. For tests and demos. The CA's key
    is deleted once they are signed: nobody can sign another certificate this team trusts."""
    folder = Path(folder)
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    ca_key, ca = folder / "ca.key", folder / "ca.pem"

    def run(*args: str) -> None:
        r = subprocess.run(["openssl", *args], capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"openssl {args[0]}: {(r.stderr.strip().splitlines() or ['failed'])[-1]}")

    run("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-keyout", str(ca_key),
        "-out", str(ca), "-days", str(days), "-subj", "/CN=quadflock-test-ca",
        "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign,cRLSign")
    ca_key.chmod(0o600)
    out = {}
    for n in names:
        key, csr, cert, ext = (folder / f"{n}.key", folder / f"{n}.csr", folder / f"{n}.pem", folder / f"{n}.ext")
        ext.write_text("basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature,keyEncipherment\n"
                       "extendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=DNS:localhost,IP:127.0.0.1\n")
        run("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-keyout", str(key),
            "-out", str(csr), "-subj", f"/CN={n}")
        run("x509", "-req", "-in", str(csr), "-CA", str(ca), "-CAkey", str(ca_key), "-CAcreateserial",
            "-out", str(cert), "-days", str(days), "-extfile", str(ext))
        key.chmod(0o600)
        out[n] = {"ca": ca, "cert": cert, "key": key}
    ca_key.unlink()
    return out


# --------------------------------------------------------------------------- for the launcher
def pick_free_ports(compose: ComposeConfig) -> ComposeConfig:
    """The compose with each ``host:0`` endpoint of the sim-host's ``zenoh.listen`` given a free
    loopback port, picked now (the clients must be told the router's port, so Zenoh's own pick
    will not do); parallel runs of one compose file then never clash."""
    import socket

    def free(e: str) -> str:
        head, sep, port = e.rpartition(":")
        if not sep or port != "0":
            return e
        with socket.socket() as so:
            so.bind(("127.0.0.1", 0))
            return f"{head}:{so.getsockname()[1]}"

    services = dict(compose.services)
    for n, s in services.items():
        if s.role == "simhost" and any(e.endswith(":0") for e in s.zenoh.listen):
            z = s.zenoh.model_copy(update={"listen": [free(e) for e in s.zenoh.listen]})
            services[n] = s.model_copy(update={"zenoh": z})
    return compose.model_copy(update={"services": services})


def secure_services(compose: ComposeConfig, folder: str | Path, *, identity: Identity = "usrpwd"
                    ) -> dict[str, ZenohCfg]:
    """Everything a launcher needs for a team under access control, in one call: writes the
    credentials (and, for identity tls/both, a throw-away CA and certificates) under ``folder``
    and returns each service's ZenohCfg, plus ``TOOL_USER`` for the launcher's own observer
    session: the sim-host a router on its compose ``zenoh.listen`` endpoints (required:
    ``tcp/...`` or, with TLS, ``tls/...``), every other service a client connecting to them.
    Each process then opens ``ZenohTransport(cfg)``; from a command line:
    ``--zenoh-mode router|client --listen/--connect ... --zenoh-config cfg.config_file``."""
    folder = Path(folder)
    sim = next((n for n, s in compose.services.items() if s.role == "simhost"), None)
    listen = list(compose.services[sim].zenoh.listen) if sim else []
    if not listen:
        raise ValueError(f"compose {compose.name!r}: access control needs the sim-host's zenoh.listen endpoints "
                         f"(it is the team's router), e.g. tcp/127.0.0.1:7461")
    tls = identity in ("tls", "both")
    wrong = [e for e in listen if e.startswith("tls/") != tls]
    if wrong:
        raise ValueError(f"compose {compose.name!r}: simhost zenoh.listen {wrong[0]!r}: identity {identity!r} "
                         f"needs {'tls/' if tls else 'tcp/'} endpoints")
    users = {n: service_user(n, compose) for n in compose.services if compose.services[n].role != "planner"}
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    certs = make_certs(folder / "certs", sorted(set(users.values()) | {TOOL_USER})) if tls else None
    files = write_security(compose, folder, identity=identity, certs=certs)
    connect = [e.replace("0.0.0.0", "127.0.0.1").replace("[::]", "127.0.0.1") for e in listen]
    if tls:
        connect = [e.replace("127.0.0.1", "localhost") for e in connect]  # the certificates name localhost
    # A service's client that starts before the router listens keeps trying (up to the startup timeout) rather
    # than failing at once; in its config file, as the command line carries the file only. The tool's does not
    # (the launcher opens its observer once the router is up, and must not block on it).
    wait = {"timeout_ms": {"client": int(compose.startup_timeout_s * 1000)},
            "retry": {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}}
    for u in set(users.values()) - {ROUTER_USER}:
        conf = json.loads(files.config_for(u).read_text())
        conf["connect"] = {**conf.get("connect", {}), **wait}
        _write_private(files.config_for(u), json.dumps(conf, indent=2) + "\n")
    out = {}
    for n, u in list(users.items()) + [(TOOL_USER, TOOL_USER)]:
        base = ZenohCfg(listen=listen) if u == ROUTER_USER else ZenohCfg(connect=connect)
        out[n] = service_zenoh_cfg(base, files, u)
    return out
