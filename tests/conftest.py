"""Shared test helpers: unique Zenoh teams, short scenarios, raw MCAP reading, and child
processes that are always cleaned up (process groups killed in a finally)."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path
from uuid import uuid4

import psutil
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent
QUADFLOCK = str(VENV_BIN / "quadflock")

TWO_STANDING = [
    {"id": 1, "start": [0.0, 0.5, 0.0], "velocity_reference": [0.0, 0.0]},
    {"id": 2, "start": [0.0, -0.5, 0.0], "velocity_reference": [0.0, 0.0]},
]


def new_team() -> str:
    return f"t{uuid4().hex[:8]}"


@pytest.fixture
def team() -> str:
    return new_team()


def scenario_dict(duration_s: float = 1.0, **over) -> dict:
    """The shipped stand scenario, shortened."""
    d = {
        "name": "stand",
        "seed": 0,
        "duration_s": duration_s,
        "robot": "a1",
        "terrain": {"type": "flat"},
        "obstacles": [{"x": 2.0, "y": 0.0, "radius": 0.15}],
        "obstacle_uncertainty_m": 0.0,
        "agents": [dict(a) for a in TWO_STANDING],
        "controller": "stand",
    }
    d.update(over)
    return d


def write_yaml(path: Path, data) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def compose_dict(team: str, scenario: str, simhost_zenoh: dict | None = None, agent_zenoh: dict | None = None,
                 **over) -> dict:
    """A copy of configs/compose/demo.yaml with its own team and scenario."""
    sim = {"role": "simhost"}
    if simhost_zenoh:
        sim["zenoh"] = simhost_zenoh
    services = {"simhost": sim}
    for i in (1, 2):
        a = {"role": "agent", "id": i, "depends_on": ["simhost"]}
        if agent_zenoh:
            a["zenoh"] = agent_zenoh
        services[f"agent{i}"] = a
    d = {"name": "demo", "team": team, "scenario": scenario, "mode": "lockstep", "lockstep_timeout_ms": 200,
         "services": services}
    d.update(over)
    return d


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# --------------------------------------------------------------------------- MCAP
def topic_suffix(topic: str) -> str:
    """``qf/<team>/robot/1/lowstate`` -> ``robot/1/lowstate``; a standard topic (``/tf``) stays as it is."""
    return topic.split("/", 2)[2] if topic.startswith("qf/") else topic


def mcap_raw(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    """Raw (log_time ns, payload bytes) per topic (team stripped), with the plain ``mcap`` reader."""
    from mcap.reader import make_reader

    out: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out[topic_suffix(channel.topic)].append((message.log_time, bytes(message.data)))
    return dict(out)


def payloads(raw: dict[str, list[tuple[int, bytes]]], topic: str) -> list[bytes]:
    return [b for _t, b in raw.get(topic, [])]


# --------------------------------------------------------------------------- processes
class ProcGroup:
    """A launched command (own session) plus every descendant it was seen to have.

    ``kill()`` SIGKILLs the process group of the command and of each descendant (the
    launcher gives each service its own session), so nothing outlives the test."""

    def __init__(self, argv: list[str], cwd: Path | None = None, env: dict | None = None):
        e = dict(os.environ)
        e.update(env or {})
        e.setdefault("PYTHONUNBUFFERED", "1")
        self.argv = argv
        self.popen = subprocess.Popen(argv, cwd=cwd, env=e, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, start_new_session=True)
        self.seen: dict[int, list[str]] = {}
        self.parent: dict[int, int] = {}
        self._procs: dict[int, psutil.Process] = {}
        self._out: list[bytes] = []
        import threading

        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in iter(self.popen.stdout.readline, b""):
            self._out.append(line)

    @property
    def output(self) -> str:
        return b"".join(self._out).decode(errors="replace")

    def poll_children(self) -> None:
        try:
            for c in psutil.Process(self.popen.pid).children(recursive=True):
                try:
                    # updated on every poll: a fresh fork shows its parent's command line until it execs
                    self.seen[c.pid] = c.cmdline()
                    self.parent[c.pid] = c.ppid()
                    self._procs.setdefault(c.pid, c)  # remembers its create time: is_running() is identity-checked
                except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
                    pass
        except (psutil.NoSuchProcess, psutil.ZombieProcess):
            pass

    def direct_children(self) -> dict[int, list[str]]:
        return {pid: argv for pid, argv in self.seen.items() if self.parent.get(pid) == self.popen.pid}

    def child_pid(self, *needles: str) -> int | None:
        """The pid of a (seen) descendant whose command line contains every needle as consecutive args."""
        self.poll_children()
        for pid, argv in self.seen.items():
            joined = " " + " ".join(argv) + " "
            if all(f" {n} " in joined for n in needles):
                return pid
        return None

    def wait(self, timeout: float, poll: float = 0.05) -> int:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.poll_children()
            rc = self.popen.poll()
            if rc is not None:
                self._reader.join(timeout=2.0)
                return rc
            time.sleep(poll)
        raise TimeoutError(f"{self.argv} still running after {timeout} s; output:\n{self.output[-4000:]}")

    def kill(self) -> None:
        """SIGKILL what is still ours: the command's group while it is unreaped, and each descendant (and its
        group, when it leads one) only while it is the same process we saw (pids are never reused blindly)."""
        self.poll_children()
        if self.popen.poll() is None:
            try:
                os.killpg(self.popen.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        for pid, proc in self._procs.items():
            try:
                if not proc.is_running():
                    continue
                if os.getpgid(pid) == pid:
                    os.killpg(pid, signal.SIGKILL)
                else:
                    proc.kill()
            except (psutil.NoSuchProcess, ProcessLookupError, PermissionError):
                pass
        try:
            self.popen.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass
        for proc in self._procs.values():
            try:
                proc.wait(timeout=5)
            except (psutil.NoSuchProcess, psutil.TimeoutExpired, ChildProcessError):
                pass
        self._reader.join(timeout=2.0)


@pytest.fixture
def procs():
    """Start commands with ``procs(argv)``; all are killed (with their process groups) at teardown."""
    started: list[ProcGroup] = []

    def start(argv: list[str], **kw) -> ProcGroup:
        p = ProcGroup(argv, **kw)
        started.append(p)
        return p

    try:
        yield start
    finally:
        for p in started:
            p.kill()


@pytest.fixture(scope="session")
def robot():
    """The shipped A1 config (configs/robots/a1.yaml)."""
    from quadflock.common.config import load_robot

    return load_robot("a1")


@pytest.fixture(scope="session")
def srb(robot):
    """SRB mass, inertia and COM offset from the URDF at the stand pose."""
    from quadflock.common import a1

    return a1.srb_params(robot)
