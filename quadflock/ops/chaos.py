"""``quadflock chaos SCENARIO``: a scenario run with faults injected (issue 7, part 1).

Network faults (``--delay/--drop/--partition``) join the scenario's ``faults:`` and act
in each agent's transport (common/faults.py): seeded, in sim time, so a lockstep chaos
run is reproducible. Every injected fault is published on ``qf/<team>/faults`` and so
lands in log.mcap; summary.json gets a ``faults`` section (the specs, and per agent how
many samples each kind hit) beside the worst neighbour-plan age the agents used.

This module runs the in-process episode (one lockstep thread, as ops/inprocess.py, with
the agents' runtimes given the faults). Process faults (``--kill agent:2@8.0``,
``--stall``) need OS processes: ``ProcessFaults`` sends the signals at sim times read
from the clock topic, to pids of the launcher's run.json. ``--kill recorder@T`` runs the
stack with the recorder as its own service (simhost/recorder_main.py, ``restart:
on-failure``): the launcher restarts it into a new log file, and summary.json's
``recorder_gaps`` says when it was down.
"""
from __future__ import annotations

import json
import os
import re
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..common import msgs
from ..common.config import ConfigError, FaultsCfg, RobotConfig, ScenarioConfig, parse
from ..common.faults import FaultSpecError, parse_faults
from ..common.keys import Keys
from ..common.transport import Transport


def with_faults(scn: ScenarioConfig, delay: list[str] = (), drop: list[str] = (), partition: list[str] = (),
                seed: int | None = None, clock: str | None = None) -> ScenarioConfig:
    """The scenario with these network faults added to its own ``faults:`` (ConfigError, one
    line, for a bad spec)."""
    try:
        parse_faults(delay, drop, partition)
    except FaultSpecError as exc:
        raise ConfigError(str(exc)) from None
    base = scn.faults.model_dump() if scn.faults is not None else FaultsCfg().model_dump()
    base["delay"] = list(base["delay"]) + list(delay)
    base["drop"] = list(base["drop"]) + list(drop)
    base["partition"] = list(base["partition"]) + list(partition)
    if seed is not None:
        base["seed"] = seed
    if clock is not None:
        base["clock"] = clock
    data = scn.model_dump()
    data["faults"] = base
    return parse(data, ScenarioConfig, f"scenario {scn.name!r} with faults")


def run_chaos_inprocess(scenario: ScenarioConfig, robot: RobotConfig, out_dir: str | Path | None, *,
                        team: str = "chaos", record: bool = True) -> dict[str, Any]:
    """One lockstep in-process episode with the scenario's faults in every agent's transport;
    summary.json (when ``out_dir``) gains ``faults``."""
    from ..simhost.metrics import write_summary
    from .inprocess import run_inprocess

    summary = run_inprocess(scenario, robot, out_dir, team=team, record=record)
    injected = summary.pop("fault_injections", {})
    late = summary.pop("late_neighbour_plans", {})
    summary["faults"] = fault_summary(scenario, injected)
    summary["late_neighbour_plans"] = late
    if out_dir is not None:
        write_summary(Path(out_dir) / "summary.json", summary)
    return summary


def fault_summary(scenario: ScenarioConfig, injected: dict[str, dict[str, int]] | None = None,
                  process: list[dict] | None = None) -> dict[str, Any]:
    f = scenario.faults
    out: dict[str, Any] = {"network": [str(s) for s in f.specs()] if f is not None else [],
                           "seed": (f.seed if f is not None and f.seed is not None else scenario.seed),
                           "clock": f.clock if f is not None else None}
    if injected is not None:
        out["injected"] = injected  # per agent: samples hit, by kind
    if process is not None:
        out["process"] = process
    return out


# --------------------------------------------------------------------------- process faults
@dataclass(frozen=True)
class ProcessFault:
    kind: str  # kill | stall
    target: str  # agent:2, recorder, nmpc:1
    t0: float
    t1: float | None = None  # stall: resumed at t1
    text: str = ""

    @property
    def service(self) -> str:
        """The compose service name the launcher gave it (agent:2 -> agent2; nmpc:1 -> agent1, whose
        NMPC child process it hits)."""
        return self.target.replace("nmpc:", "agent:").replace(":", "")

    @property
    def nmpc_child(self) -> bool:
        return self.target.startswith("nmpc:")


def parse_process_fault(kind: str, text: str) -> ProcessFault:
    """``--kill agent:2@8.0``, ``--stall agent:1@6.0..6.5``, ``--stall nmpc:1@6.0..6.5`` (agent 1's NMPC
    child only): a service and sim time(s)."""
    m = re.fullmatch(r"([A-Za-z_]+(?::\d+)?)@(\d+(?:\.\d*)?)(?:\.\.(\d+(?:\.\d*)?))?", text.strip())
    if not m:
        raise ConfigError(f"--{kind} {text!r}: expected SERVICE@T (kill) or SERVICE@T0..T1 (stall), e.g. agent:2@8.0")
    t0, t1 = float(m.group(2)), (float(m.group(3)) if m.group(3) else None)
    if kind == "kill" and t1 is not None:
        raise ConfigError(f"--kill {text!r}: a kill has one time, e.g. agent:2@8.0")
    if kind == "stall" and (t1 is None or t1 <= t0):
        raise ConfigError(f"--stall {text!r}: a stall needs T0..T1 with T1 > T0, e.g. agent:1@6.0..6.5")
    return ProcessFault(kind, m.group(1), t0, t1, text)


class ProcessFaults:
    """Signals to processes at sim times: SIGKILL (kill); SIGSTOP then SIGCONT (stall). The sim
    time is the clock topic's; pids come from ``pids()`` (e.g. the launcher's run.json) at the
    moment of the fault, so a restarted service is hit under its new pid. Each one is
    published on the faults topic."""

    def __init__(self, faults: list[ProcessFault], transport: Transport, keys: Keys, pids):
        self.faults, self.tx, self.keys, self.pids = list(faults), transport, keys, pids
        self.done: list[dict] = []
        self._pending = sorted(((f.t0, "start", f) for f in faults), key=lambda x: x[0])
        self._lock = threading.Lock()
        self._pub = transport.publisher(keys.faults)
        self._Fault = msgs.cls("Fault")
        self.sim_time = 0.0
        self._sub = transport.subscribe(keys.clock, self._on_clock)

    def _on_clock(self, _key: str, payload: bytes) -> None:
        try:
            c = msgs.decode_checked(payload, "Clock")
        except msgs.MessageError:
            return
        t = float(c.sim_time)
        self.sim_time = t
        with self._lock:
            due = [p for p in self._pending if p[0] <= t]
            self._pending = [p for p in self._pending if p[0] > t]
        for _, phase, f in due:
            self._fire(f, phase, t)

    def _fire(self, f: ProcessFault, phase: str, t: float) -> None:
        pid = self.pids().get(f.service)
        kind = f.kind if phase == "start" else "resume"
        sig = {"kill": signal.SIGKILL, "stall": signal.SIGSTOP, "resume": signal.SIGCONT}[kind]
        ok = False
        if pid:
            try:
                if f.nmpc_child:  # only the agent's NMPC child (agent/nmpc_process.py, multiprocessing spawn)
                    kids = nmpc_children(pid)
                    for k in kids:
                        os.kill(k, sig)
                    ok = bool(kids)
                else:
                    os.killpg(os.getpgid(pid), sig)  # the launcher starts each service in its own group
                    ok = True
            except (ProcessLookupError, PermissionError):
                ok = False
        self.done.append({"kind": kind, "target": f.target, "sim_time": round(t, 4), "pid": pid, "sent": ok})
        try:
            self._pub(msgs.encode(self._Fault(sim_time=t, wall_time=time.time(), injector="chaos", kind=kind,
                                              key=f"{self.keys.root}/{f.target.replace(':', '/')}",
                                              spec=f"{f.kind} {f.text}", seq=0, delay_s=0.0), "Fault"))
        except Exception:
            pass
        if f.kind == "stall" and phase == "start":
            with self._lock:
                self._pending.append((f.t1, "end", f))
                self._pending.sort(key=lambda x: x[0])

    def close(self) -> None:
        self._sub.close()


def nmpc_children(pid: int) -> list[int]:
    """The NMPC child processes of an agent process (spawned by multiprocessing: spawn_main)."""
    import psutil

    try:
        kids = psutil.Process(pid).children(recursive=True)
    except psutil.Error:
        return []
    out = []
    for k in kids:
        try:
            if "spawn_main" in " ".join(k.cmdline()):
                out.append(k.pid)
        except psutil.Error:
            pass
    return out


def pids_from_run_json(run_dir: Path):
    """A ``pids()`` for ProcessFaults: the service -> pid map of the launcher's run.json, read anew each time."""
    def pids() -> dict[str, int]:
        try:
            data = json.loads((Path(run_dir) / "run.json").read_text())
        except (OSError, ValueError):
            return {}
        out = {}
        for name, svc in (data.get("services") or {}).items():
            pid = svc.get("pid") if isinstance(svc, dict) else None
            if isinstance(pid, int):
                out[name] = pid
                if RECORDER_MODULE in (svc.get("argv") or []):  # ``recorder``: the recorder service, any name
                    out.setdefault(RECORDER, pid)
        return out

    return pids


RECORDER = "recorder"  # the --kill/--stall target, and the service name with_recorder_service gives it
RECORDER_MODULE = "quadflock.simhost.recorder_main"


def with_recorder_service(compose):
    """The compose with the MCAP recorder as its own service (restart: on-failure) that the sim-host
    waits for (service_healthy); the launcher then runs the sim-host with --no-record."""
    from .compose import ComposeConfig

    if any(s.role == "recorder" for s in compose.services.values()):
        return compose
    data = compose.model_dump()
    services = {RECORDER: {"role": "recorder", "restart": "on-failure"}}
    for n, s in data["services"].items():
        if s["role"] == "simhost":
            s["depends_on"] = {**s["depends_on"], RECORDER: {"condition": "service_healthy"}}
        services[n] = s
    data["services"] = services
    return parse(data, ComposeConfig, "<generated compose with a recorder>")


def with_nmpc_children(compose, agents: set[str]):
    """The compose with each of ``agents``' (service names) NMPC in a child process (``--nmpc-process``):
    an ``nmpc:I`` fault signals that child, which a lockstep agent does not start by default
    (agent/main.py ``nmpc_in_child``)."""
    from .compose import ComposeConfig

    if not agents:
        return compose
    data = compose.model_dump()
    for name in agents:
        args = data["services"][name]["args"]
        if "--nmpc-process" not in args:
            data["services"][name]["args"] = [*args, "--nmpc-process"]
    return parse(data, ComposeConfig, "<generated compose with NMPC children>")


# --------------------------------------------------------------------------- the command
def check_process_faults(scn: ScenarioConfig, kill: list[str] = (), stall: list[str] = ()) -> None:
    """ConfigError (one line) for a bad --kill/--stall, before anything is started or written."""
    known = {"simhost", RECORDER} | {f"agent{a.id}" for a in scn.agents}  # nmpc:I names agent I's NMPC child
    for kind, texts in (("kill", kill), ("stall", stall)):
        for t in texts:
            f = parse_process_fault(kind, t)
            if f.service not in known:
                raise ConfigError(f"--{kind} {t!r}: no service {f.service!r} (services: {', '.join(sorted(known))})")


def run_chaos(scn: ScenarioConfig, robot: RobotConfig, out_dir: Path, *, kill: list[str] = (),
              stall: list[str] = (), mode: str = "lockstep", quiet: bool = False) -> tuple[dict[str, Any] | None, int]:
    """``quadflock chaos``: in-process when there are only network faults; with process faults
    the multi-process stack (the launcher's), with ``ProcessFaults`` signalling its services.
    Returns (summary or None, exit code)."""
    import yaml

    check_process_faults(scn, kill, stall)
    procs = [parse_process_fault("kill", t) for t in kill] + [parse_process_fault("stall", t) for t in stall]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "scenario.yaml").write_text(yaml.safe_dump(scn.model_dump(), sort_keys=False))
    if not procs:
        if mode != "lockstep":
            raise ConfigError("--mode: the in-process chaos run is lockstep only (process faults run the stack)")
        s = run_chaos_inprocess(scn, robot, out_dir)
        return s, 0 if not [c for c in s["collisions"] if c["kind"] in ("robot-robot", "robot-obstacle")] else 1
    from ..common.transport import ZenohTransport
    from .compose import generated_compose
    from .launcher import Launcher

    compose = generated_compose(scn, mode)
    if any(f.service == RECORDER for f in procs):
        compose = with_recorder_service(compose)
    compose = with_nmpc_children(compose, {f.service for f in procs if f.nmpc_child})
    launcher = Launcher(compose, scn, compose_text=yaml.safe_dump(compose.model_dump(), sort_keys=False),
                        scenario_text=yaml.safe_dump(scn.model_dump(), sort_keys=False), out_dir=out_dir, quiet=quiet)
    keys = Keys(compose.team)
    tx = ZenohTransport()
    pf = ProcessFaults(procs, tx, keys, pids_from_run_json(out_dir))
    try:
        code = launcher.up()
    finally:
        pf.close()
        tx.close()
    summary = None
    path = out_dir / "summary.json"
    if path.exists():
        from ..simhost.metrics import write_summary

        summary = json.loads(path.read_text())
        injected = logged_network_faults(out_dir)
        summary["faults"] = fault_summary(scn, injected=injected, process=pf.done)
        if scn.faults is not None and scn.faults.any and not injected:
            # the agent processes apply the scenario's faults only where agent/main.py passes
            # them to AgentRuntime(faults=...); say so rather than report a clean run as faulted
            summary["faults"]["warning"] = "network faults requested, none logged by the agents"
        write_summary(path, summary)
    return summary, code


def logged_network_faults(log: Path) -> dict[str, dict[str, int]]:
    """Per agent (injector agent/<i>), the network faults in a run's log by kind (``log``: an MCAP
    file, or a run folder: all its log*.mcap)."""
    from .logs import iter_run_samples, iter_samples

    out: dict[str, dict[str, int]] = {}
    if not Path(log).exists():
        return out
    samples = iter_run_samples(log, "/faults") if Path(log).is_dir() else iter_samples(log, "/faults")
    for _, _, data in samples:
        try:
            f = msgs.decode(data, "Fault")
        except msgs.MessageError:
            continue
        if f.injector.startswith("agent/"):
            d = out.setdefault(f.injector.split("/", 1)[1], {})
            d[f.kind] = d.get(f.kind, 0) + 1
    return out
