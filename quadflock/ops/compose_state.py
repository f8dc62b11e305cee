"""Detached compose groups and the commands that look at a running one: ``quadflock up -d``,
``ps``, ``logs``, ``down``.

``up -d`` starts a supervisor (``python -m quadflock.ops.compose_state supervise ...``: the
ordinary launcher, in a session of its own, its console in ``RUN_DIR/launcher.log``) and
writes a pointer ``<runs>/.quadflock/<project>.json`` {project, run_dir, supervisor_pid}.
The supervisor keeps ``RUN_DIR/run.json`` up to date (each service's pid, state, restarts,
start time); ``ps`` and ``logs`` read it and the log files, ``down`` sends the supervisor
SIGINT (it stops the group: SIGINT, SIGTERM, SIGKILL per process group, each after the stop
grace period) and then makes sure that no process of the group is left.
"""
from __future__ import annotations

import datetime as _dt
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
from rich.console import Console
from rich.table import Table

from .launcher import LaunchError, Launcher, group_members, new_run_dir, prefixed, shell_code

STATE_DIR = ".quadflock"
SUPERVISOR_LOG = "launcher.log"
console = Console(highlight=False, soft_wrap=True)


# --------------------------------------------------------------------------- where a group is
def state_path(runs_root: Path, project: str) -> Path:
    return Path(runs_root) / STATE_DIR / f"{project}.json"


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise LaunchError(f"{path}: cannot read: {exc}") from None


def same_process(pid: int | None, create_time: float | None) -> bool:
    """Whether ``pid`` is still the process that was started (not a reused pid, not a zombie)."""
    if not pid:
        return False
    try:
        p = psutil.Process(pid)
        if p.status() == psutil.STATUS_ZOMBIE:
            return False
        return create_time is None or abs(p.create_time() - create_time) < 1.0
    except psutil.Error:
        return False


def resolve_run(runs_root: Path, run_dir: Path | None = None, project: str | None = None) -> Path:
    """The run folder a command works on: RUN_DIR, the project's pointer, or the newest pointer."""
    if run_dir is not None:
        if not (Path(run_dir) / "run.json").is_file():
            raise LaunchError(f"{run_dir}: not a run folder (no run.json)")
        return Path(run_dir)
    if project is not None:
        sp = state_path(runs_root, project)
        if not sp.is_file():
            raise LaunchError(f"--project {project}: no detached group of that name under {runs_root} ({sp} missing)")
        return Path(_read_json(sp)["run_dir"])
    pointers = sorted(Path(runs_root, STATE_DIR).glob("*.json"), key=lambda p: p.stat().st_mtime)
    if not pointers:
        raise LaunchError(f"no detached group under {runs_root} (quadflock up -d starts one; or give RUN_DIR)")
    return Path(_read_json(pointers[-1])["run_dir"])


def run_meta(run_dir: Path) -> dict:
    return _read_json(Path(run_dir) / "run.json")


def supervisor_alive(meta: dict) -> bool:
    return same_process(meta.get("launcher_pid"), meta.get("launcher_create_time"))


# --------------------------------------------------------------------------- up -d
def detach(compose_path: Path, runs_root: Path, wait_s: float = 30.0) -> tuple[Path, int]:
    """Start the compose file's group under a detached supervisor; return (run folder, supervisor pid) once the
    supervisor has written run.json."""
    compose_path, runs_root = Path(compose_path).resolve(), Path(runs_root).resolve()
    launcher = Launcher.from_file(compose_path, runs_root=runs_root, quiet=True)  # a bad file fails here
    project = launcher.compose.name
    sp = state_path(runs_root, project)
    if sp.is_file():
        old = _read_json(sp)
        run = Path(old.get("run_dir", ""))
        if (run / "run.json").is_file() and supervisor_alive(run_meta(run)):
            raise LaunchError(f"project {project} is already up (run folder {run}): quadflock down --project "
                              f"{project} first")
    run_dir = new_run_dir(runs_root, project)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with open(run_dir / SUPERVISOR_LOG, "ab") as log:
        sup = subprocess.Popen([sys.executable, "-m", "quadflock.ops.compose_state", "supervise", str(compose_path),
                                str(run_dir), str(runs_root)], stdout=log, stderr=subprocess.STDOUT,
                               stdin=subprocess.DEVNULL, env=env, start_new_session=True)
    sp.parent.mkdir(parents=True, exist_ok=True)
    sp.write_text(json.dumps({"project": project, "run_dir": str(run_dir), "supervisor_pid": sup.pid,
                              "compose": str(compose_path), "started": _dt.datetime.now().isoformat()}, indent=2)
                  + "\n")
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        if (run_dir / "run.json").is_file():
            return run_dir, sup.pid
        if sup.poll() is not None:
            tail = (run_dir / SUPERVISOR_LOG).read_text(errors="replace").strip().splitlines()[-1:] or [""]
            raise LaunchError(f"up -d: the supervisor exited {sup.returncode} at once: {tail[0]}")
        time.sleep(0.05)
    raise LaunchError(f"up -d: the supervisor (pid {sup.pid}) wrote no run.json in {wait_s:g} s; see "
                      f"{run_dir / SUPERVISOR_LOG}")


def _supervise(compose_path: str, run_dir: str, runs_root: str) -> int:
    launcher = Launcher.from_file(compose_path, runs_root=runs_root, out_dir=run_dir)
    return launcher.up()


# --------------------------------------------------------------------------- ps
def _fmt_age(s: float) -> str:
    s = int(s)
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s"


def service_rows(meta: dict, now: float | None = None) -> list[dict]:
    """One row per service: name, state (running | exited(code) | restarting | created | gone), pid, restarts,
    uptime_s (running only), healthy."""
    now = time.time() if now is None else now
    rows = []
    for name, s in meta["services"].items():
        state, pid, uptime = s["state"], s.get("pid"), None
        if state == "running":
            if same_process(pid, s.get("create_time")):
                uptime = now - s["started_at"] if s.get("started_at") else None
            else:  # the supervisor is gone without recording it
                state = "gone"
        elif state == "exited":
            rc = s.get("exit_code")
            state = f"exited({shell_code(rc) if rc is not None else '?'})"
        rows.append({"name": name, "state": state, "pid": pid if state != "created" else None,
                     "restarts": s.get("restarts", 0), "uptime_s": uptime,
                     "healthy": s.get("healthy_at") is not None and state == "running"})
    return rows


def ps(run_dir: Path) -> list[dict]:
    meta = run_meta(run_dir)
    rows = service_rows(meta)
    sup = "running" if supervisor_alive(meta) else "gone"
    code = f", exit {meta['exit_code']}" if meta.get("exit_code") is not None else ""
    title = (f"{meta.get('project', '?')}: {meta.get('state', '?')}{code}; supervisor pid "
             f"{meta.get('launcher_pid')} ({sup}); run folder {run_dir}")
    table = Table(title=title, title_justify="left")
    for c in ("NAME", "STATE", "PID", "RESTARTS", "UPTIME", "HEALTH"):
        table.add_column(c)
    for r in rows:
        table.add_row(r["name"], r["state"], str(r["pid"] or "-"), str(r["restarts"]),
                      _fmt_age(r["uptime_s"]) if r["uptime_s"] is not None else "-",
                      "healthy" if r["healthy"] else "-")
    console.print(table)
    return rows


# --------------------------------------------------------------------------- logs
def logs(run_dir: Path, services: list[str] | None = None, follow: bool = False, tail: int | None = None,
         poll_s: float = 0.2) -> None:
    """The services' log files behind their coloured ``[name]``; ``follow``: keep printing until the supervisor
    (or launcher) has gone and nothing new came, or Ctrl-C."""
    meta = run_meta(run_dir)
    known = list(meta["services"])
    names = list(services) if services else known
    unknown = [n for n in names if n not in known]
    if unknown:
        raise LaunchError(f"logs: no service {', '.join(unknown)} in {run_dir} (services: {', '.join(known)})")
    width = max(len(n) for n in known)
    paths = {n: Path(run_dir) / meta["services"][n].get("log", f"logs/{n}.log") for n in names}
    colours = {n: meta["services"][n].get("colour", "cyan") for n in names}
    offsets: dict[str, int] = {}
    partial: dict[str, bytes] = {n: b"" for n in names}
    for n in names:
        data = paths[n].read_bytes() if paths[n].is_file() else b""
        offsets[n] = len(data)
        lines = data.split(b"\n")
        partial[n] = lines.pop()  # an unfinished last line waits for its end
        if tail is not None:
            lines = lines[-tail:] if tail > 0 else []
        for raw in lines:
            console.print(prefixed(n, colours[n], width, raw.decode(errors="replace")))
    if not follow:
        return
    try:
        while True:
            alive = supervisor_alive(run_meta(run_dir))
            got = False
            for n in names:
                if not paths[n].is_file():
                    continue
                with open(paths[n], "rb") as f:
                    f.seek(offsets[n])
                    data = f.read()
                if not data:
                    continue
                got = True
                offsets[n] += len(data)
                lines = (partial[n] + data).split(b"\n")
                partial[n] = lines.pop()
                for raw in lines:
                    console.print(prefixed(n, colours[n], width, raw.decode(errors="replace")))
            if not alive and not got:
                return
            time.sleep(poll_s)
    except KeyboardInterrupt:
        return


# --------------------------------------------------------------------------- down
def _live_groups(meta: dict) -> dict[str, int]:
    """Services whose process group has a process left: {name: pgid}."""
    out = {}
    for name, s in meta["services"].items():
        pid = s.get("pid")
        if pid and (same_process(pid, s.get("create_time")) or group_members(pid)):
            out[name] = pid
    return out


def _escalate(groups: dict[str, int], grace: dict[str, float], say) -> None:
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        live = {n: g for n, g in groups.items() if group_members(g)}
        if not live:
            return
        for g in live.values():
            try:
                os.killpg(g, sig)
            except (ProcessLookupError, PermissionError):
                pass
        deadline = time.monotonic() + (5.0 if sig == signal.SIGKILL else max(grace[n] for n in live))
        while time.monotonic() < deadline and any(group_members(g) for g in live.values()):
            time.sleep(0.05)
        still = [n for n, g in live.items() if group_members(g)]
        if still and sig != signal.SIGKILL:
            say(f"{', '.join(still)} still up after {signal.Signals(sig).name}")


def down(run_dir: Path, runs_root: Path | None = None, say=print) -> int | None:
    """Stop the group of a run folder and leave no process of it behind; return the launcher's exit code (None
    when it recorded none)."""
    meta = run_meta(run_dir)
    grace = {n: float(s.get("stop_grace_period_s", 3.0)) for n, s in meta["services"].items()}
    sup_pid = meta.get("launcher_pid")
    if supervisor_alive(meta):
        say(f"stopping {meta.get('project')} (supervisor pid {sup_pid})")
        sup = psutil.Process(sup_pid)
        budget = 2 * max(grace.values(), default=3.0) + 20.0  # its own SIGINT -> SIGTERM -> SIGKILL, and slack
        try:
            sup.send_signal(signal.SIGINT)
            sup.wait(timeout=budget)
        except psutil.TimeoutExpired:
            say(f"the supervisor (pid {sup_pid}) is still up after {budget:g} s: stopping the services here")
        except psutil.NoSuchProcess:
            pass
    else:
        say(f"{meta.get('project')}: the supervisor is not running")
    meta = run_meta(run_dir)
    left = _live_groups(meta)
    if left:
        say(f"stopping what is left: {', '.join(left)}")
        _escalate(left, grace, say)
    if same_process(sup_pid, meta.get("launcher_create_time")):
        try:
            psutil.Process(sup_pid).kill()
        except psutil.Error:
            pass
    still = _live_groups(run_meta(run_dir))
    if still:
        raise LaunchError(f"down: {', '.join(still)} could not be stopped")
    if runs_root is not None:
        sp = state_path(runs_root, meta.get("project", ""))
        if sp.is_file() and Path(_read_json(sp).get("run_dir", "")).resolve() == Path(run_dir).resolve():
            sp.unlink()
    say(f"{meta.get('project')} is down; run folder {run_dir}")
    return run_meta(run_dir).get("exit_code")


if __name__ == "__main__" and len(sys.argv) == 5 and sys.argv[1] == "supervise":
    sys.exit(_supervise(*sys.argv[2:5]))
