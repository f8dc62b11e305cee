"""``quadflock up``: a compose-style launcher. Each service is its own OS process (and
process group) with coloured ``[name]`` log prefixes and a log file per service; the
run folder records what is needed to reproduce the run, and ``run.json`` the live state
of every service (pid, state, restarts), which ``quadflock ps`` reads.

Lifecycle, as docker compose: a service starts once its ``depends_on`` conditions hold:
``service_started`` (the list form), ``service_healthy`` (its Zenoh liveliness token is
up) or ``service_completed_successfully`` (a one-shot such as the planner exited 0; any
other exit, and the group goes down with that exit code, its dependants never started).
A stock agent of a compose with a planner waits for the planner to have completed (it
reads the plan file). The sim-host (which waits for the agents' tokens too) runs the
scenario; when it exits, the run is over. A service that dies is restarted by its
``restart`` policy (``on-failure[:N]``, ``always``; backoff ``restart_backoff_s``, doubling,
capped at ``restart_backoff_max_s``); after N restarts the group goes down with its
exit code. Without a policy a dead service is reported by name; the run goes on (the
sim-host damps a robot whose agent is gone) and the launcher exits non-zero at the end.
Ctrl-C stops the group: SIGINT, then SIGTERM, then SIGKILL to each process group, each
after the service's stop grace period (a second Ctrl-C skips to SIGKILL).

Every service gets ``QUADFLOCK_RUN_DIR``, ``QUADFLOCK_SERVICE`` and ``QUADFLOCK_TEAM`` in its
environment, then the compose file's ``environment``; ``THREAD_ENV`` (one BLAS / OpenMP thread)
unless the caller's environment or the compose sets those variables.

``security: {identity: usrpwd | tls | both}`` (ops/zenoh_acl.py): the launcher writes the
credentials, a throw-away CA and certificates (tls) and one Zenoh config per service into
``<run>/zenoh/`` (private files mode 0600); the sim-host becomes the team's router holding the
ACL on its ``zenoh.listen`` endpoints (port 0: a free port picked at launch), each stock
service a client with its own identity (``--zenoh-config``), the launcher's observer the tool's.
"""
from __future__ import annotations

import datetime as _dt
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import psutil
import zenoh
from rich.console import Console
from rich.text import Text

from ..common.config import ScenarioConfig, ZenohCfg, load_scenario
from ..common.keys import Keys, parse_alive
from ..common.transport import ZenohTransport
from . import provenance
from .compose import ComposeConfig, ServiceCfg, load_compose, resolve_scenario_path
from .procs import THREAD_ENV

PLAN_FILE = "plan.json"  # the planner service's output in the run folder, read by every agent
TEAM_ENV = "QUADFLOCK_UP_TEAM"  # `quadflock up`: this team instead of a fresh one (joining a live team on purpose)
_NAME = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9_.-]*$")  # a service name is a file name in the run folder
_TEAM = re.compile(r"^[A-Za-z0-9_-]+$")
COLOURS = ("cyan", "magenta", "green", "yellow", "blue", "bright_red", "bright_cyan", "bright_magenta")
console = Console(highlight=False, soft_wrap=True)


class LaunchError(RuntimeError):
    pass


@dataclass
class Proc:
    name: str
    svc: ServiceCfg
    argv: list[str]
    colour: str
    log_path: Path
    popen: subprocess.Popen | None = None
    returncode: int | None = None
    reported: bool = False
    threads: list[threading.Thread] = field(default_factory=list)
    state: str = "created"  # created | running | restarting | exited
    restarts: int = 0
    started_at: float | None = None  # wall clock (epoch s) of the newest start
    create_time: float | None = None  # psutil's, for telling this pid from a reused one
    healthy_at: float | None = None  # when its liveliness token came up (this start)
    exited_at: float | None = None
    restart_at: float = 0.0  # monotonic time of the pending restart

    @property
    def pid(self) -> int | None:
        return self.popen.pid if self.popen else None

    @property
    def final(self) -> bool:
        """Exited, and not going to be started again."""
        return self.state == "exited"


def _zenoh_args(z: ZenohCfg) -> list[str]:
    args = ["--zenoh-mode", z.mode]
    for e in z.listen:
        args += ["--listen", e]
    for e in z.connect:
        args += ["--connect", e]
    args.append("--multicast" if z.multicast else "--no-multicast")
    if z.config_file:
        args += ["--zenoh-config", z.config_file]
    return args


def service_argv(name: str, svc: ServiceCfg, compose: ComposeConfig, scenario_path: Path, run_dir: Path,
                 zenoh: ZenohCfg | None = None) -> list[str]:
    """``zenoh``: the service's session in place of its compose ``zenoh`` (the security wiring's)."""
    common = ["--scenario", str(scenario_path), "--team", compose.team, "--mode", compose.mode]
    if svc.command:
        base = list(svc.command)
    elif svc.role == "simhost":
        base = [sys.executable, "-m", "quadflock.ops.simhost_main", *common, "--out", str(run_dir),
                "--lockstep-timeout-ms", str(compose.lockstep_timeout_ms),
                "--startup-timeout-s", str(compose.startup_timeout_s)]
        if any(s.role == "recorder" for s in compose.services.values()):
            base.append("--no-record")  # the recorder service writes the log (simhost/recorder_main.py)
        base += compose.ros2.argv()
    elif svc.role == "recorder":  # log.mcap, then log.N.mcap after each restart
        base = [sys.executable, "-m", "quadflock.simhost.recorder_main", *common, "--out", str(run_dir)]
    elif svc.role == "agent":
        base = [sys.executable, "-m", "quadflock.agent", "--id", str(svc.id), *common]
        if any(s.role == "planner" for s in compose.services.values()):
            base += ["--plan", str(run_dir / PLAN_FILE)]
        base += compose.ros2.argv()
    else:  # planner: one-shot, before everything else; no Zenoh
        return [sys.executable, "-m", "quadflock.ops", "plan", str(scenario_path), "-o", str(run_dir / PLAN_FILE),
                *svc.args]
    return base + (_zenoh_args(zenoh or svc.zenoh) if not svc.command else []) + list(svc.args)


CONDITION_RANK = {"service_started": 0, "service_healthy": 1, "service_completed_successfully": 2}


def effective_depends(name: str, compose: ComposeConfig) -> dict[str, str]:
    """``depends_on`` of a service as {dependency: condition}. An agent of the stock role reads the planner's
    plan file, so it waits for every planner service to have completed (the stricter condition wins)."""
    svc = compose.services[name]
    deps = {d: c.condition for d, c in svc.depends_on.items()}
    if svc.role == "agent" and not svc.command:
        for n, s in compose.services.items():
            if s.role == "planner" and CONDITION_RANK[deps.get(n, "service_started")] < 2:
                deps[n] = "service_completed_successfully"
    return deps


def start_order(compose: ComposeConfig) -> list[str]:
    order: list[str] = []
    seen: set[str] = set()

    def visit(n: str, stack: tuple[str, ...]) -> None:
        if n in seen:
            return
        if n in stack:
            raise LaunchError(f"services: depends_on cycle {' -> '.join(stack + (n,))}")
        for d in effective_depends(n, compose):
            visit(d, stack + (n,))
        seen.add(n)
        order.append(n)

    for n in compose.services:
        visit(n, ())
    return order


def new_run_dir(root: Path, name: str) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    d = root / f"{name}-{stamp}"
    n = 1
    while d.exists():
        n += 1
        d = root / f"{name}-{stamp}-{n}"
    (d / "logs").mkdir(parents=True)
    return d


def shell_code(rc: int) -> int:
    """A process's return code as a shell reports it: 128 + N for death by signal N."""
    return 128 - rc if rc < 0 else rc


def describe_exit(rc: int) -> str:
    return f"killed by {signal.Signals(-rc).name}" if rc < 0 else f"exited {rc}"


def prefixed(name: str, colour: str, width: int, line: str) -> Text:
    """One line of a service's output behind its coloured ``[name]`` (the console and ``quadflock logs``)."""
    text = Text(f"[{name}]".ljust(width + 2), style=colour)
    text.append(" " + line)
    return text


def _pump(stream: IO[bytes], proc: Proc, prefix_width: int) -> None:
    """Copy a service's output to its log file and to the console behind a coloured ``[name]``."""
    with open(proc.log_path, "ab") as f:
        for raw in iter(stream.readline, b""):
            f.write(raw)
            f.flush()
            console.print(prefixed(proc.name, proc.colour, prefix_width, raw.decode(errors="replace").rstrip("\n")))


def unique_team(prefix: str) -> str:
    """A team of its own for one run (DESIGN.md: two runs on one machine never hear each other)."""
    return f"{prefix}-{uuid.uuid4().hex[:6]}"


def _stat_fields(path: str) -> list[bytes] | None:
    try:
        with open(path, "rb") as f:
            stat = f.read()
    except OSError:
        return None
    return stat[stat.rindex(b")") + 2:].split()  # after "pid (comm) ": state ppid pgrp ...


def _live_task(pid: str) -> bool:
    """Whether any thread of process ``pid`` is not a zombie: a thread-group leader that exited shows
    ``Z`` while its other threads still run (then the process is alive, and the group with it)."""
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return False
    for tid in tasks:
        f = _stat_fields(f"/proc/{pid}/task/{tid}/stat")
        if f is not None and f[0] not in (b"Z", b"X"):
            return True
    return False


def group_members(pgid: int) -> list[int]:
    """The live processes of a process group, by group id, from /proc: killpg(pgid, 0) would count a
    zombie that its new parent has not reaped yet; a zombie leader whose other threads live counts."""
    out = []
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        fields = _stat_fields(f"/proc/{entry.name}/stat")
        if fields is None or int(fields[2]) != pgid:
            continue
        if fields[0] not in (b"Z", b"X") or _live_task(entry.name):
            out.append(int(entry.name))
    return out


def _group_alive(p: Proc) -> bool:
    """Whether any process of the service's process group is left (the leader reaped first)."""
    if p.popen is None:
        return False
    p.popen.poll()
    try:
        os.killpg(p.popen.pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return bool(group_members(p.popen.pid))


class _GroupDown(Exception):
    """The group must go down with this exit code (a dependency that can never hold, restarts used up)."""

    def __init__(self, code: int, reason: str):
        super().__init__(reason)
        self.code = code


class Launcher:
    def __init__(self, compose: ComposeConfig, scenario: ScenarioConfig, *, compose_text: str, scenario_text: str,
                 compose_source: str = "<generated>", runs_root: str | Path = "runs", out_dir: str | Path | None = None,
                 quiet: bool = False):
        for n in compose.services:
            if not _NAME.match(n):
                raise LaunchError(f"services.{n!r}: a service name is a file name in the run folder: "
                                  f"letters, digits, _ . - (not starting with .)")
        self.compose, self.scenario = compose, scenario
        self.compose_text, self.scenario_text, self.compose_source = compose_text, scenario_text, compose_source
        self.keys = Keys(compose.team)
        self.runs_root = Path(runs_root)
        self.out_dir = Path(out_dir) if out_dir else None
        self.quiet = quiet
        self.procs: dict[str, Proc] = {}
        self.run_dir: Path | None = None
        self._alive: set[tuple[str, str]] = set()
        self._alive_lock = threading.Lock()
        self._stopping = threading.Event()
        self._interrupts = 0
        self._meta: dict | None = None
        self._group_state = "starting"
        self._exit_code: int | None = None
        self._zenoh: dict[str, ZenohCfg] = {}  # per service (and the tool) under security

    @classmethod
    def from_file(cls, compose_path: str | Path, **kw) -> "Launcher":
        compose_path = Path(compose_path)
        compose = load_compose(compose_path)
        # every `up` its own team, the compose file's plus a suffix (TEAM_ENV names one instead)
        team = os.environ.get(TEAM_ENV) or unique_team(compose.team)
        if not _TEAM.match(team):
            raise LaunchError(f"{TEAM_ENV}={team!r}: a team is letters, digits, _ and -")
        compose = compose.model_copy(update={"team": team})
        scenario_path = resolve_scenario_path(compose_path, compose)
        scenario = load_scenario(scenario_path)  # fail before anything starts
        start_order(compose)  # a depends_on cycle too
        return cls(compose, scenario, compose_text=compose_path.read_text(), scenario_text=scenario_path.read_text(),
                   compose_source=str(compose_path.resolve()), **kw)

    def say(self, msg: str, style: str = "bold") -> None:
        if not self.quiet:
            text = Text("[launcher]", style=style)
            text.append(" " + msg)
            console.print(text)

    # -- records ---------------------------------------------------------------------------
    def _write_records(self) -> None:
        """run.json: what reproduces the run, and the live state of every service (``quadflock ps`` reads it)."""
        assert self.run_dir is not None
        if self._meta is None:
            (self.run_dir / "compose.yaml").write_text(self.compose_text)
            self._meta = {"compose": self.compose_source, "project": self.compose.name, "team": self.compose.team,
                          "git_revision": provenance.git_revision(), "versions": provenance.versions(),
                          "cpu": provenance.cpu(),
                          "started": _dt.datetime.now().isoformat(), "host": os.uname().nodename,
                          "launcher_pid": os.getpid(), "launcher_create_time": psutil.Process().create_time()}
        services = {}
        for n, p in self.procs.items():
            services[n] = {"argv": p.argv, "pid": p.pid, "state": p.state, "exit_code": p.returncode,
                           "restarts": p.restarts, "restart": p.svc.restart, "started_at": p.started_at,
                           "create_time": p.create_time, "healthy_at": p.healthy_at, "exited_at": p.exited_at,
                           "log": str(p.log_path.relative_to(self.run_dir)), "colour": p.colour,
                           "stop_grace_period_s": p.svc.stop_grace_period_s,
                           "depends_on": effective_depends(n, self.compose)}
        meta = {**self._meta, "state": self._group_state, "exit_code": self._exit_code, "services": services}
        tmp = self.run_dir / "run.json.tmp"
        tmp.write_text(json.dumps(meta, indent=2) + "\n")
        tmp.replace(self.run_dir / "run.json")

    # -- zenoh observer --------------------------------------------------------------------
    def _observer_cfg(self) -> ZenohCfg:
        from .zenoh_acl import TOOL_USER

        if TOOL_USER in self._zenoh:
            return self._zenoh[TOOL_USER]
        svcs = list(self.compose.services.values())
        connect = [e.replace("0.0.0.0", "127.0.0.1") for s in svcs for e in s.zenoh.listen]
        return ZenohCfg(mode="peer", connect=connect, multicast=all(s.zenoh.multicast for s in svcs))

    def _open_observer(self) -> tuple[ZenohTransport, object] | None:
        """The observer session watching the team's liveliness tokens, and the launcher's own token. Under
        security it is a client of the sim-host's router, which must be up first: None until then."""
        try:
            observer = ZenohTransport(self._observer_cfg())
        except zenoh.ZError:
            if not self._zenoh:
                raise
            return None
        observer.watch_alive(self.keys.alive_all, self._on_alive)
        return observer, observer.declare_token(self.keys.alive("launcher", 0))

    def _on_alive(self, key: str, alive: bool) -> None:
        parsed = parse_alive(key)
        if parsed is None:
            return
        with self._alive_lock:
            (self._alive.add if alive else self._alive.discard)(parsed)

    def _expected_tokens(self) -> dict[str, tuple[str, str]]:
        out = {}
        for n, s in self.compose.services.items():
            if s.role == "simhost":
                out[n] = ("simhost", "0")
            elif s.role == "agent":
                out[n] = ("agent", str(s.id))
            elif s.role == "recorder":
                out[n] = ("recorder", "0")
        return out

    # -- processes ---------------------------------------------------------------------------
    def _spawn(self, p: Proc) -> None:
        assert self.run_dir is not None
        env = dict(os.environ)
        env.update({"QUADFLOCK_RUN_DIR": str(self.run_dir), "QUADFLOCK_SERVICE": p.name,
                    "QUADFLOCK_TEAM": self.compose.team})
        env.update(p.svc.environment)
        for k, v in THREAD_ENV.items():
            env.setdefault(k, v)
        env.setdefault("PYTHONUNBUFFERED", "1")
        p.popen = subprocess.Popen(p.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                   env=env, start_new_session=True)
        p.state, p.started_at, p.healthy_at, p.exited_at, p.returncode, p.reported = \
            "running", time.time(), None, None, None, False
        try:
            p.create_time = psutil.Process(p.popen.pid).create_time()
        except psutil.Error:
            p.create_time = None
        width = max(len(n) for n in self.compose.services)
        t = threading.Thread(target=_pump, args=(p.popen.stdout, p, width), daemon=True)
        t.start()
        p.threads.append(t)
        again = f", restart {p.restarts}" if p.restarts else ""
        self.say(f"started {p.name} (pid {p.pid}{again})")
        self._write_records()

    def _signal(self, p: Proc, sig: int) -> None:
        if _group_alive(p):
            try:
                os.killpg(p.popen.pid, sig)
            except ProcessLookupError:
                pass

    def _on_interrupt(self, *_args) -> None:
        self._interrupts += 1
        self._stopping.set()

    def stop_all(self) -> None:
        """SIGINT to every process group that has a process left; then, for each service on its own clock,
        SIGTERM after its stop grace period and SIGKILL after another (a second Ctrl-C: SIGKILL at once)."""
        self._stopping.set()
        first_interrupts = max(self._interrupts, 1)
        ladder = (signal.SIGINT, signal.SIGTERM, signal.SIGKILL)
        stage: dict[str, int] = {}
        due: dict[str, float] = {}
        for p in self.procs.values():
            if _group_alive(p):
                self._signal(p, ladder[0])
                stage[p.name], due[p.name] = 0, time.monotonic() + p.svc.stop_grace_period_s
        kill_deadline = None
        while True:
            live = [self.procs[n] for n in stage if _group_alive(self.procs[n])]
            if not live:
                return
            now = time.monotonic()
            hurry = self._interrupts > first_interrupts
            for p in live:
                k = stage[p.name]
                if k < 2 and (now >= due[p.name] or hurry):
                    if not hurry:
                        self.say(f"{p.name} still up after {ladder[k].name} ({p.svc.stop_grace_period_s:g} s): "
                                 f"{ladder[k + 1].name}", "yellow")
                    stage[p.name] = k = 2 if hurry else k + 1
                    self._signal(p, ladder[k])
                    due[p.name] = now + p.svc.stop_grace_period_s
            if all(stage[p.name] == 2 for p in live):
                kill_deadline = kill_deadline or now + 5.0
                if now > kill_deadline:  # unkillable (D state): say so, do not hang
                    self.say(f"{', '.join(p.name for p in live)} still there 5 s after SIGKILL", "bold red")
                    return
            time.sleep(0.02)

    def _backoff_s(self, p: Proc) -> float:
        return min(self.compose.restart_backoff_s * 2 ** p.restarts, self.compose.restart_backoff_max_s)

    def _reap(self) -> list[Proc]:
        """Notice exits: report them, schedule restarts by policy; return those that failed for good."""
        died = []
        for p in self.procs.values():
            if p.popen is None or p.reported:
                continue
            rc = p.popen.poll()
            if rc is None:
                continue
            p.returncode, p.reported, p.exited_at = rc, True, time.time()
            if _group_alive(p):  # what the service left behind in its group goes with it
                self._signal(p, signal.SIGKILL)
            kind, limit = p.svc.restart_policy
            wants = kind == "always" or (kind == "on-failure" and rc != 0)
            if wants and not self._stopping.is_set() and (limit is None or p.restarts < limit):
                delay = self._backoff_s(p)
                p.state, p.restart_at = "restarting", time.monotonic() + delay
                left = "" if limit is None else f" of {limit}"
                self.say(f"{p.name} {describe_exit(rc)}: restart {p.restarts + 1}{left} in {delay:g} s "
                         f"(restart: {p.svc.restart})", "yellow")
                self._write_records()
                continue
            p.state = "exited"
            self._write_records()
            if rc == 0:
                self.say(f"{p.name} exited 0")
                continue
            self.say(f"{p.name} {describe_exit(rc)}", "bold red")
            died.append(p)
            if wants and not self._stopping.is_set():
                raise _GroupDown(shell_code(rc), f"{p.name} {describe_exit(rc)} after {p.restarts} restart(s) "
                                                 f"(restart: {p.svc.restart}): the group goes down")
        return died

    def _restart_due(self) -> None:
        now = time.monotonic()
        for p in self.procs.values():
            if p.state == "restarting" and now >= p.restart_at:
                p.restarts += 1
                self._spawn(p)

    def _healthy(self, n: str, expected: dict[str, tuple[str, str]]) -> bool:
        p = self.procs[n]
        if n not in expected or p.state != "running":
            return False
        with self._alive_lock:
            return expected[n] in self._alive

    def _condition(self, dep: str, cond: str, expected: dict[str, tuple[str, str]]) -> bool | str:
        """True: holds; False: not yet; a string: can never hold (why)."""
        d = self.procs[dep]
        if cond == "service_started":
            return d.started_at is not None
        if cond == "service_healthy":
            if self._healthy(dep, expected):
                return True
            return f"{dep} {describe_exit(d.returncode)} before it was healthy" if d.final else False
        if d.final:  # service_completed_successfully
            return True if d.returncode == 0 else f"{dep} {describe_exit(d.returncode)}"
        return False

    def _start_ready(self, pending: list[str], expected: dict[str, tuple[str, str]]) -> None:
        for n in list(pending):
            verdicts = {d: self._condition(d, c, expected) for d, c in effective_depends(n, self.compose).items()}
            never = {d: v for d, v in verdicts.items() if isinstance(v, str)}
            if never:
                dep, why = next(iter(never.items()))
                cond = effective_depends(n, self.compose)[dep]
                rc = self.procs[dep].returncode
                raise _GroupDown(shell_code(rc) if rc else 1,
                                 f"{n} cannot start: {why} (depends_on {dep}: {cond}); nothing more is started")
            if all(v is True for v in verdicts.values()):
                pending.remove(n)
                self._spawn(self.procs[n])

    def _secure(self) -> None:
        """Under ``security``: credentials, certificates and each service's Zenoh config in ``<run>/zenoh/``."""
        from .zenoh_acl import pick_free_ports, secure_services

        ident = self.compose.security.identity
        if ident == "none":
            return
        try:
            self._zenoh = secure_services(pick_free_ports(self.compose), self.run_dir / "zenoh", identity=ident)
        except (ValueError, RuntimeError, OSError) as exc:
            raise LaunchError(f"security.identity {ident}: {str(exc).splitlines()[0]}") from None
        sim = next(n for n, s in self.compose.services.items() if s.role == "simhost")
        self.say(f"security {ident}: the sim-host routes and checks on {', '.join(self._zenoh[sim].listen)}; "
                 f"identities in {self.run_dir / 'zenoh'}")

    def up(self) -> int:
        order = start_order(self.compose)
        if self.out_dir is not None:
            self.run_dir = self.out_dir
            (self.run_dir / "logs").mkdir(parents=True, exist_ok=True)
        else:
            self.run_dir = new_run_dir(self.runs_root, self.compose.name)
        # Every process reads the run folder's copy: the run is reproducible from it alone.
        scenario_path = self.run_dir / "scenario.yaml"
        scenario_path.write_text(self.scenario_text)
        self._secure()
        for idx, n in enumerate(order):
            svc = self.compose.services[n]
            self.procs[n] = Proc(n, svc, service_argv(n, svc, self.compose, scenario_path, self.run_dir,
                                                      self._zenoh.get(n)),
                                 COLOURS[idx % len(COLOURS)], self.run_dir / "logs" / f"{n}.log")
        self._write_records()
        self.say(f"run folder {self.run_dir}")
        # under security the observer connects once the sim-host (the router) listens
        observing = None if self._zenoh else self._open_observer()
        failed: list[Proc] = []
        interrupted = False
        down: _GroupDown | None = None
        prev = signal.signal(signal.SIGINT, self._on_interrupt)
        prev_term = signal.signal(signal.SIGTERM, self._on_interrupt)
        self._group_state = "up"
        try:
            expected = self._expected_tokens()
            pending = list(order)
            sim = next(p for p in self.procs.values() if p.svc.role == "simhost")
            deadline = time.monotonic() + self.compose.startup_timeout_s
            announced = False
            while True:
                failed += self._reap()
                if observing is None and sim.popen is not None:
                    observing = self._open_observer()
                if self._stopping.is_set():
                    interrupted = True
                    self.say("interrupted: stopping the group", "yellow")
                    break
                for n, p in self.procs.items():
                    if p.healthy_at is None and self._healthy(n, expected):
                        p.healthy_at = time.time()
                        self.say(f"{n} is healthy (liveliness token up)")
                        self._write_records()
                self._start_ready(pending, expected)
                self._restart_due()
                up = {n for n in expected if self._healthy(n, expected)}
                if not announced and up == set(expected):
                    announced = True
                    self.say(f"all {len(expected)} services are up: the run starts")
                if not announced and time.monotonic() > deadline:
                    missing = sorted(set(expected) - up)
                    waiting = [n for n in missing if n in pending]
                    more = f" ({', '.join(waiting)} not started: waiting on depends_on)" if waiting else ""
                    self.say(f"startup timeout: no liveliness token from {', '.join(missing)}{more}", "bold red")
                    interrupted = True
                    break
                if sim.final:
                    break
                time.sleep(0.05)
            if not interrupted:
                # The sim-host is done; agents finish on the clock's "finished". Give them time.
                self._group_state = "ending"
                self._stopping.set()  # no restarts from here on
                grace = time.monotonic() + max(p.svc.stop_grace_period_s for p in self.procs.values())
                while time.monotonic() < grace and any(p.state == "running" and p.popen.poll() is None
                                                       for p in self.procs.values()):
                    time.sleep(0.05)
                failed += self._reap()
        except _GroupDown as exc:
            down = exc
            self.say(str(exc), "bold red")
        finally:
            self._group_state = "stopping"
            self._write_records()
            self.stop_all()
            try:
                failed += self._reap()
            except _GroupDown:
                pass
            for p in self.procs.values():
                if p.state == "restarting":
                    p.state = "exited"
            signal.signal(signal.SIGINT, prev)
            signal.signal(signal.SIGTERM, prev_term)
            if observing is not None:
                observing[1].close()
                observing[0].close()
            for p in self.procs.values():
                for t in p.threads:
                    t.join(timeout=2.0)
        code = self._finish(failed, interrupted, down)
        self._group_state, self._exit_code = "down", code
        self._write_records()
        return code

    def _finish(self, failed: list[Proc], interrupted: bool, down: _GroupDown | None = None) -> int:
        assert self.run_dir is not None
        path = self.run_dir / "summary.json"
        summary = json.loads(path.read_text()) if path.exists() else None
        procs = {}
        for n, p in self.procs.items():
            rc = p.returncode
            procs[n] = {"pid": p.pid, "exit_code": rc, "restarts": p.restarts,
                        "signal": signal.Signals(-rc).name if rc is not None and rc < 0 else None}
        if summary is None:
            summary = {"success": False, "completed": False, "note": "the sim-host wrote no summary"}
        summary["processes"] = procs
        summary["failed_processes"] = [p.name for p in failed]
        summary["interrupted"] = interrupted
        if down is not None:
            summary["group_down"] = str(down)
        if failed or interrupted or down is not None:
            summary["success"] = False
        path.write_text(json.dumps(summary, indent=2) + "\n")
        if down is not None:
            self.say(f"failed: {down}; exit {down.code}", "bold red")
            return down.code
        if failed:
            first = failed[0]
            code = shell_code(first.returncode or 1)
            self.say(f"failed: {', '.join(p.name for p in failed)}; exit {code}", "bold red")
            return code
        if interrupted:
            return 130
        ok = bool(summary.get("success"))
        self.say(f"summary {path}: success={ok}", "bold green" if ok else "bold red")
        return 0 if ok else 1
