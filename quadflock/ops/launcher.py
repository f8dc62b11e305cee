"""``quadflock up``: a compose-style launcher. Each service is its own OS process (and
process group) with coloured ``[name]`` log prefixes and a log file per service; the
run folder records what is needed to reproduce the run.

Lifecycle: start services in ``depends_on`` order; wait until every service's
liveliness token is up; the sim-host (which waits for the agents' tokens too) then
runs the scenario. A service that dies is reported by name; the run goes on (the
sim-host damps a robot whose agent is gone) and the launcher exits non-zero at the end.
Ctrl-C stops the group: SIGINT, then SIGTERM, then SIGKILL, each after the service's
``stop_grace_period_s``.
"""
from __future__ import annotations

import datetime as _dt
import functools
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import IO

from rich.console import Console
from rich.text import Text

from ..common.config import (ComposeConfig, ScenarioConfig, ServiceCfg, ZenohCfg, load_compose, load_scenario,
                             resolve_scenario_path)
from ..common.keys import Keys, parse_alive
from ..common.transport import ZenohTransport

PLAN_FILE = "plan.json"  # the planner service's output in the run folder, read by every agent
COLOURS = ("cyan", "magenta", "green", "yellow", "blue", "bright_red", "bright_cyan", "bright_magenta")
console = Console(highlight=False, soft_wrap=True)


class LaunchError(RuntimeError):
    pass


class _OneShotFailed(Exception):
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

    @property
    def pid(self) -> int | None:
        return self.popen.pid if self.popen else None


def _zenoh_args(z: ZenohCfg) -> list[str]:
    args = ["--zenoh-mode", z.mode]
    for e in z.listen:
        args += ["--listen", e]
    for e in z.connect:
        args += ["--connect", e]
    args.append("--multicast" if z.multicast else "--no-multicast")
    return args


def service_argv(name: str, svc: ServiceCfg, compose: ComposeConfig, scenario_path: Path, run_dir: Path) -> list[str]:
    common = ["--scenario", str(scenario_path), "--team", compose.team, "--mode", compose.mode]
    if svc.command:
        base = list(svc.command)
    elif svc.role == "simhost":
        base = [sys.executable, "-m", "quadflock.simhost", *common, "--out", str(run_dir),
                "--lockstep-timeout-ms", str(compose.lockstep_timeout_ms),
                "--startup-timeout-s", str(compose.startup_timeout_s)]
    elif svc.role == "agent":
        base = [sys.executable, "-m", "quadflock.agent", "--id", str(svc.id), *common]
        if any(s.role == "planner" for s in compose.services.values()):
            base += ["--plan", str(run_dir / PLAN_FILE)]
    else:  # planner: one-shot, before everything else; no Zenoh
        return [sys.executable, "-m", "quadflock.ops", "plan", str(scenario_path), "-o", str(run_dir / PLAN_FILE),
                *svc.args]
    return base + (_zenoh_args(svc.zenoh) if not svc.command else []) + list(svc.args)


def start_order(compose: ComposeConfig) -> list[str]:
    order: list[str] = []
    seen: set[str] = set()

    def visit(n: str, stack: tuple[str, ...]) -> None:
        if n in seen:
            return
        if n in stack:
            raise LaunchError(f"services: depends_on cycle {' -> '.join(stack + (n,))}")
        for d in compose.services[n].depends_on:
            visit(d, stack + (n,))
        seen.add(n)
        order.append(n)

    for n in compose.services:
        visit(n, ())
    return order


@functools.lru_cache(maxsize=1)
def _git_rev() -> str | None:
    try:
        root = Path(__file__).resolve().parents[2]
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        if out.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return out.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.TimeoutExpired):
        return None


def _versions() -> dict[str, str]:
    names = ("quadflock", "eclipse-zenoh", "mujoco", "pin", "casadi", "proxsuite", "mcap", "mcap-ros2-support",
             "rerun-sdk", "rosbags", "numpy", "example-robot-data")
    out = {}
    for n in names:
        try:
            out[n] = metadata.version(n)
        except metadata.PackageNotFoundError:
            pass
    out["python"] = sys.version.split()[0]
    return out


def new_run_dir(root: Path, name: str) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    d = root / f"{name}-{stamp}"
    n = 1
    while d.exists():
        n += 1
        d = root / f"{name}-{stamp}-{n}"
    (d / "logs").mkdir(parents=True)
    return d


def _pump(stream: IO[bytes], proc: Proc, prefix_width: int) -> None:
    """Copy a service's output to its log file and to the console behind a coloured ``[name]``."""
    tag = f"[{proc.name}]".ljust(prefix_width + 2)
    with open(proc.log_path, "ab") as f:
        for raw in iter(stream.readline, b""):
            f.write(raw)
            f.flush()
            text = Text(tag, style=proc.colour)
            text.append(" " + raw.decode(errors="replace").rstrip("\n"))
            console.print(text)


class Launcher:
    def __init__(self, compose: ComposeConfig, scenario: ScenarioConfig, *, compose_text: str, scenario_text: str,
                 compose_source: str = "<generated>", runs_root: str | Path = "runs", out_dir: str | Path | None = None,
                 quiet: bool = False):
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

    @classmethod
    def from_file(cls, compose_path: str | Path, **kw) -> "Launcher":
        compose_path = Path(compose_path)
        compose = load_compose(compose_path)
        scenario_path = resolve_scenario_path(compose_path, compose)
        scenario = load_scenario(scenario_path)  # fail before anything starts
        return cls(compose, scenario, compose_text=compose_path.read_text(), scenario_text=scenario_path.read_text(),
                   compose_source=str(compose_path.resolve()), **kw)

    def say(self, msg: str, style: str = "bold") -> None:
        if not self.quiet:
            text = Text("[launcher]", style=style)
            text.append(" " + msg)
            console.print(text)

    # -- records ---------------------------------------------------------------------------
    def _write_records(self) -> None:
        assert self.run_dir is not None
        (self.run_dir / "compose.yaml").write_text(self.compose_text)
        meta = {"compose": self.compose_source, "git_revision": _git_rev(), "versions": _versions(),
                "started": _dt.datetime.now().isoformat(), "host": os.uname().nodename,
                "services": {n: {"argv": p.argv, "pid": p.pid} for n, p in self.procs.items()}}
        (self.run_dir / "run.json").write_text(json.dumps(meta, indent=2) + "\n")

    # -- zenoh observer --------------------------------------------------------------------
    def _observer_cfg(self) -> ZenohCfg:
        svcs = list(self.compose.services.values())
        connect = [e.replace("0.0.0.0", "127.0.0.1") for s in svcs for e in s.zenoh.listen]
        return ZenohCfg(mode="peer", connect=connect, multicast=all(s.zenoh.multicast for s in svcs))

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
        return out

    # -- processes ---------------------------------------------------------------------------
    def _spawn(self, p: Proc) -> None:
        env = dict(os.environ)
        env.update(p.svc.environment)
        env.setdefault("PYTHONUNBUFFERED", "1")
        p.popen = subprocess.Popen(p.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                   env=env, start_new_session=True)
        width = max(len(n) for n in self.compose.services)
        t = threading.Thread(target=_pump, args=(p.popen.stdout, p, width), daemon=True)
        t.start()
        p.threads.append(t)
        self.say(f"started {p.name} (pid {p.pid})")

    def _signal(self, p: Proc, sig: int) -> None:
        if p.popen is not None and p.popen.poll() is None:
            try:
                os.killpg(p.popen.pid, sig)
            except ProcessLookupError:
                pass

    def stop_all(self) -> None:
        """SIGINT, then SIGTERM, then SIGKILL to every live process group."""
        self._stopping.set()
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            live = [p for p in self.procs.values() if p.popen is not None and p.popen.poll() is None]
            if not live:
                return
            for p in live:
                self._signal(p, sig)
            if sig == signal.SIGKILL:
                for p in live:
                    p.popen.wait()
                return
            deadline = time.monotonic() + max(p.svc.stop_grace_period_s for p in live)
            while time.monotonic() < deadline and any(p.popen.poll() is None for p in live):
                time.sleep(0.05)
            still = [p.name for p in live if p.popen.poll() is None]
            if still:
                self.say(f"{', '.join(still)} still up after {signal.Signals(sig).name}", "yellow")

    def _reap(self) -> list[Proc]:
        died = []
        for p in self.procs.values():
            if p.popen is None or p.reported:
                continue
            rc = p.popen.poll()
            if rc is None:
                continue
            p.returncode, p.reported = rc, True
            if rc == 0:
                self.say(f"{p.name} exited 0")
            else:
                how = f"killed by {signal.Signals(-rc).name}" if rc < 0 else f"exited {rc}"
                self.say(f"{p.name} {how}", "bold red")
                died.append(p)
        return died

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
        for idx, n in enumerate(order):
            svc = self.compose.services[n]
            self.procs[n] = Proc(n, svc, service_argv(n, svc, self.compose, scenario_path, self.run_dir),
                                 COLOURS[idx % len(COLOURS)], self.run_dir / "logs" / f"{n}.log")
        self._write_records()
        self.say(f"run folder {self.run_dir}")
        observer = ZenohTransport(self._observer_cfg())
        observer.watch_alive(self.keys.alive_all, self._on_alive)
        token = observer.declare_token(self.keys.alive("launcher", 0))
        failed: list[Proc] = []
        interrupted = False
        prev = signal.signal(signal.SIGINT, lambda *_: self._stopping.set())
        prev_term = signal.signal(signal.SIGTERM, lambda *_: self._stopping.set())
        try:
            # one-shot services (the planner) run to completion before the rest start
            for n in [n for n in order if self.procs[n].svc.role == "planner"]:
                p = self.procs[n]
                self._spawn(p)
                p.popen.wait()
                failed += self._reap()
                if p.returncode != 0:
                    raise _OneShotFailed(n)
            for n in [n for n in order if self.procs[n].svc.role != "planner"]:
                self._spawn(self.procs[n])
            self._write_records()  # now with the pids
            expected = self._expected_tokens()
            deadline = time.monotonic() + self.compose.startup_timeout_s
            announced = False
            while True:
                failed += self._reap()
                if self._stopping.is_set():
                    interrupted = True
                    self.say("interrupted: stopping the group", "yellow")
                    break
                with self._alive_lock:
                    up = {n for n, tok in expected.items() if tok in self._alive}
                if not announced and up == set(expected):
                    announced = True
                    self.say(f"all {len(expected)} services are up: the run starts")
                if not announced and time.monotonic() > deadline:
                    missing = sorted(set(expected) - up)
                    self.say(f"startup timeout: no liveliness token from {', '.join(missing)}", "bold red")
                    interrupted = True
                    break
                sim = next(p for p in self.procs.values() if p.svc.role == "simhost")
                if sim.popen.poll() is not None:
                    failed += self._reap()
                    break
                time.sleep(0.05)
            if not interrupted:
                # The sim-host is done; agents finish on the clock's "finished". Give them time.
                grace = time.monotonic() + max(p.svc.stop_grace_period_s for p in self.procs.values())
                while time.monotonic() < grace and any(p.popen.poll() is None for p in self.procs.values()):
                    time.sleep(0.05)
                failed += self._reap()
        except _OneShotFailed as exc:
            self.say(f"{exc.args[0]} failed: nothing else was started", "bold red")
        finally:
            self.stop_all()
            failed += self._reap()
            signal.signal(signal.SIGINT, prev)
            signal.signal(signal.SIGTERM, prev_term)
            token.close()
            observer.close()
            for p in self.procs.values():
                for t in p.threads:
                    t.join(timeout=2.0)
        return self._finish(failed, interrupted)

    def _finish(self, failed: list[Proc], interrupted: bool) -> int:
        assert self.run_dir is not None
        path = self.run_dir / "summary.json"
        summary = json.loads(path.read_text()) if path.exists() else None
        procs = {}
        for n, p in self.procs.items():
            rc = p.returncode
            procs[n] = {"pid": p.pid, "exit_code": rc,
                        "signal": signal.Signals(-rc).name if rc is not None and rc < 0 else None}
        if summary is None:
            summary = {"success": False, "completed": False, "note": "the sim-host wrote no summary"}
        summary["processes"] = procs
        summary["failed_processes"] = [p.name for p in failed]
        summary["interrupted"] = interrupted
        if failed or interrupted:
            summary["success"] = False
        path.write_text(json.dumps(summary, indent=2) + "\n")
        if failed:
            first = failed[0]
            rc = first.returncode or 1
            code = 128 - rc if rc < 0 else rc
            self.say(f"failed: {', '.join(p.name for p in failed)}; exit {code}", "bold red")
            return code
        if interrupted:
            return 130
        ok = bool(summary.get("success"))
        self.say(f"summary {path}: success={ok}", "bold green" if ok else "bold red")
        return 0 if ok else 1
