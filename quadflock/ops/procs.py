"""The processes of a running stack, read from its run folder's run.json (ops/launcher.py).

A service is named as in the compose (``simhost``, ``agent1``, ...); a descendant of a service
(an agent's NMPC child, agent/nmpc_process.py; multiprocessing's resource tracker) as
``service/<executable>:<pid>``; the launcher itself as ``launcher`` and any other descendant of it
as ``launcher/<executable>:<pid>``. ``quadflock bench soak`` and ``bench loop`` both name them so.
"""
from __future__ import annotations

import json
from pathlib import Path

import psutil

LAUNCHER = "launcher"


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
