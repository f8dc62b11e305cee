"""The processes of a running stack, read from its run folder's run.json (ops/launcher.py).

A service is named as in the compose (``simhost``, ``agent1``, ...); a descendant of a service
(an agent's NMPC child, agent/nmpc_process.py; multiprocessing's resource tracker) as
``service/<executable>:<pid>``; the launcher itself as ``launcher`` and any other descendant of it
as ``launcher/<executable>:<pid>``. ``quadflock bench soak`` and ``bench loop`` both name them so.
"""
from __future__ import annotations

import json
import os
import re
import threading
from dataclasses import dataclass, field
from pathlib import Path

import psutil

LAUNCHER = "launcher"

# One BLAS / OpenMP thread per process: every quadflock process does its numerics on small
# matrices in one thread, and the pools' idle spinning cost a lockstep intersect run 20 % of its
# CPU (bench loop, 10 sim s: 8.9 -> 7.1 CPU s per sim s; docs/notes/cpu_budget.md)
THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _parents(procs: list[psutil.Process]) -> dict[int, int]:
    """pid -> parent pid of each of ``procs`` still there."""
    out = {}
    for p in procs:
        try:
            out[p.pid] = p.ppid()
        except psutil.Error:
            continue
    return out


def stack_processes(run_dir: Path, with_launcher: bool = False) -> list[tuple[str, psutil.Process]]:
    """The run's live processes as (name, process), found in one scan of the descendants of run.json's
    launcher: each service and the descendants of each; with ``with_launcher``, the launcher and its
    descendants outside the services too. Empty before run.json is written or after the launcher exits."""
    try:
        run = json.loads((run_dir / "run.json").read_text())
        root = psutil.Process(run["launcher_pid"])
        kids = root.children(recursive=True)
    except (OSError, ValueError, KeyError, psutil.Error):
        return []
    service_of = {svc["pid"]: name for name, svc in run.get("services", {}).items() if svc.get("pid")}
    parent = _parents(kids)
    out = [(LAUNCHER, root)] if with_launcher else []
    for p in kids:
        if p.pid in service_of:
            out.append((service_of[p.pid], p))
            continue
        up = parent.get(p.pid)
        while up is not None and up not in service_of:
            up = parent.get(up)
        if up is None and not with_launcher:
            continue
        try:
            out.append((f"{service_of.get(up, LAUNCHER)}/{p.name()}:{p.pid}", p))
        except psutil.Error:
            continue
    return out


def process_kind(name: str, roles: dict[str, str], proc: psutil.Process) -> str:
    """The kind of the process ``name`` of ``stack_processes``: its service's role (``simhost``, ``agent``,
    ``recorder``, ``planner``) for a service; ``nmpc`` for an agent's multiprocessing child (``spawn_main``
    in its command line, as ops/chaos.py's ``nmpc_children``); ``other`` for the launcher and the rest."""
    service, _, child = name.partition("/")
    role = roles.get(service)
    if not child:
        return role or "other"
    if role == "agent":
        try:
            if "spawn_main" in " ".join(proc.cmdline()):
                return "nmpc"
        except psutil.Error:
            pass
    return "other"


# A thread's group, by the name the OS has for it (common/threads.py names ours): the agent's 1 kHz loop
# and NMPC hand-off, the recorder's writer, Zenoh's runtime (its Rust threads name themselves tx-0,
# rx-1, net-0, acc-0, app-0, ...), the process's main thread (the sim-host's step loop), and the rest
# (Zenoh's callbacks into Python, the status and other Python threads: all "python" to the OS)
THREAD_GROUPS = (("qf-wbc", "WBC loop"), ("qf-nmpc", "NMPC hand-off"), ("qf-recorder", "recorder"))
_ZENOH_THREAD = re.compile(r"^(tx|rx|net|acc|app|zenoh)[-_]")
_CLK_TCK = float(os.sysconf("SC_CLK_TCK")) if hasattr(os, "sysconf") else 100.0


def thread_group(comm: str, main: bool) -> str:
    """The group of a thread named ``comm`` by the OS (``main``: the process's first thread)."""
    for prefix, group in THREAD_GROUPS:
        if comm.startswith(prefix):
            return group
    if _ZENOH_THREAD.match(comm):
        return "Zenoh runtime"
    return "main" if main else "other Python"


def thread_cpu(pid: int) -> dict[int, tuple[str, float]]:
    """Each live thread of process ``pid``: tid -> (group, CPU s user + sys), from /proc (Linux; {} where
    there is none or the process is gone)."""
    out: dict[int, tuple[str, float]] = {}
    base = Path(f"/proc/{pid}/task")
    try:
        tids = [int(t) for t in os.listdir(base)]
    except OSError:
        return out
    for tid in tids:
        try:
            comm = (base / str(tid) / "comm").read_text().strip()
            stat = (base / str(tid) / "stat").read_text()
        except OSError:
            continue
        f = stat[stat.rfind(")") + 2:].split()  # fields after the (comm): state is field 3, utime 14, stime 15
        out[tid] = (thread_group(comm, tid == pid), (int(f[11]) + int(f[12])) / _CLK_TCK)
    return out


THREADED_KINDS = ("simhost", "agent", "nmpc", "recorder")  # kinds whose threads the sampler splits


@dataclass
class ProcCpu:
    """One process's CPU as the sampler saw it, and (THREADED_KINDS) each thread's: tid -> (group, CPU s)
    at the last sample that found it."""

    name: str
    kind: str
    base_s: float  # CPU s (user + sys) when the sampler was made: the launcher's, which ran before; else 0
    last_s: float  # CPU s at the last sample that found the process
    threads: dict[int, tuple[str, float]] = field(default_factory=dict)


class CpuSampler(threading.Thread):
    """Every ``period_s`` wall seconds, each live process of the run's CPU time (user + sys, its own
    threads, not its children's), kept per process (pid and start time) until stopped; ``stop()``
    samples once more. Made in the launcher's process (``Launcher.up`` runs in it): the launcher's CPU
    counts from then on, every other process's from its start. The CPU a process spends between the
    last sample that finds it and its exit is lost (at most one interval), as is all of a process that
    lives less than one interval."""

    def __init__(self, run_dir: Path, roles: dict[str, str], period_s: float = 0.2):
        super().__init__(name="cpu-sampler", daemon=True)
        self.run_dir, self.roles, self.period_s = run_dir, roles, period_s
        self.procs: dict[tuple[int, float], ProcCpu] = {}
        me = psutil.Process()
        t = me.cpu_times()
        self._base = {(me.pid, me.create_time()): t.user + t.system}
        self._done = threading.Event()

    def sample(self) -> None:
        """One pass over the run's processes: each one's CPU time so far."""
        for name, p in stack_processes(self.run_dir, with_launcher=True):
            try:
                t = p.cpu_times()
                key = (p.pid, p.create_time())
            except psutil.Error:
                continue
            tr = self.procs.get(key)
            if tr is None or tr.name != name:  # first seen, or named by run.json since
                tr = self.procs[key] = ProcCpu(name, process_kind(name, self.roles, p), self._base.get(key, 0.0),
                                               t.user + t.system, {} if tr is None else tr.threads)
            else:
                tr.last_s = t.user + t.system
            if tr.kind in THREADED_KINDS:
                tr.threads.update(thread_cpu(p.pid))

    def run(self) -> None:
        while not self._done.wait(self.period_s):
            self.sample()

    def stop(self) -> None:
        """Stops the thread and takes the last sample."""
        self._done.set()
        self.join()
        self.sample()

    def by_thread(self) -> dict[str, dict[str, float]]:
        """name -> {thread group: CPU s} (THREADED_KINDS' processes; a thread counts with its last sample)."""
        out: dict[str, dict[str, float]] = {}
        for tr in self.procs.values():
            if not tr.threads:
                continue
            groups = out.setdefault(tr.name, {})
            for group, s in tr.threads.values():
                groups[group] = groups.get(group, 0.0) + s
        return out

    def by_process(self) -> dict[str, tuple[str, float]]:
        """name -> (kind, CPU s since the sampler was made), summed over a name's processes (a restarted service's)."""
        out: dict[str, tuple[str, float]] = {}
        for tr in self.procs.values():
            _, s = out.get(tr.name, (tr.kind, 0.0))
            out[tr.name] = (tr.kind, s + tr.last_s - tr.base_s)
        return out
