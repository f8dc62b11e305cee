"""Benchmarks (figures, not pass/fail): ``quadflock bench transport|loop``."""
from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from ..common import msgs
from ..common.config import CONFIG_DIR
from ..common.keys import Keys
from ..common.transport import InprocBus, InprocTransport, Transport, ZenohTransport
from .procs import CpuSampler

console = Console()


def _lowstate(tick: int) -> bytes:
    m = msgs.cls("LowState")(tick=tick, sim_time=tick * 1e-3, robot_id=1, q=np.zeros(12), dq=np.zeros(12),
                             tau_est=np.zeros(12), imu_quaternion=np.array([1.0, 0, 0, 0]), imu_gyroscope=np.zeros(3),
                             imu_accelerometer=np.zeros(3), foot_contact=np.ones(4, bool), foot_force=np.zeros(4))
    return msgs.encode(m, "LowState")


def echo_agent(tx: Transport, keys: Keys) -> None:
    """What an agent's edge does per tick, without a controller: decode LowState, answer LowCmd."""
    LowCmd = msgs.cls("LowCmd")
    pub = tx.publisher(keys.lowcmd(1))
    z = np.zeros(12)

    def on_state(_k: str, payload: bytes) -> None:
        ls = msgs.decode(payload, "LowState")
        pub(msgs.encode(LowCmd(tick=ls.tick, robot_id=1, tau=z, q_des=ls.q, dq_des=z, kp=z, kd=z), "LowCmd"))

    tx.subscribe(keys.lowstate(1), on_state)
    tx.declare_token(keys.alive("agent", 1))


def _round_trips(tx: Transport, keys: Keys, samples: int, rate_hz: float, sync: bool) -> np.ndarray:
    got: queue.SimpleQueue = queue.SimpleQueue()
    tx.subscribe(keys.lowcmd(1), lambda _k, b: got.put((time.perf_counter(), msgs.decode(b, "LowCmd").tick)))
    pub = tx.publisher(keys.lowstate(1))
    period = 1.0 / rate_hz
    lat = np.full(samples, np.nan)
    nxt = time.perf_counter()
    for k in range(samples):
        payload = _lowstate(k)
        t0 = time.perf_counter()
        pub(payload)
        deadline = t0 + 0.1
        while True:
            try:
                t1, tick = got.get(timeout=max(deadline - time.perf_counter(), 0) if not sync else 0)
            except queue.Empty:
                break
            if tick == k:
                lat[k] = t1 - t0
                break
        nxt += period
        d = nxt - time.perf_counter()
        if d > 0:
            time.sleep(d)  # block, never spin (DESIGN.md, the GIL)
        else:
            nxt = time.perf_counter()
    return lat


class _SocketLink:
    """One end of a Unix SOCK_SEQPACKET connection as the three calls ``echo_agent`` and
    ``_round_trips`` make (a reader thread calls the subscriber, as Zenoh's callback thread does):
    the same bytes and the same thread hop as over Zenoh, without its runtime, for comparing the
    transport's CPU per round trip. One peer, every key on the one connection."""

    def __init__(self, sock):
        self.sock = sock
        self._callback = None

    def publisher(self, _key: str):
        return self.sock.send

    def subscribe(self, key: str, callback) -> None:
        """The newest subscriber gets every message (one reader thread, started on the first call)."""
        import threading

        first = self._callback is None
        self._callback = lambda b: callback(key, b)
        if not first:
            return

        def rx() -> None:
            while True:
                try:
                    b = self.sock.recv(65536)
                except OSError:
                    return
                if not b:
                    return
                self._callback(b)

        threading.Thread(target=rx, name="socket-rx", daemon=True).start()

    def declare_token(self, _key: str) -> None:
        pass


def _wait_alive(tx: Transport, key: str, timeout: float) -> bool:
    seen: queue.SimpleQueue = queue.SimpleQueue()
    h = tx.watch_alive(key, lambda _k, alive: seen.put(alive) if alive else None)
    try:
        seen.get(timeout=timeout)
        return True
    except queue.Empty:
        return False
    finally:
        h.close()


def _cpu_of(pids: tuple[int, ...]) -> tuple[float, ...]:
    """Each process's CPU seconds so far (user + system, all its threads)."""
    import psutil

    return tuple(sum(psutil.Process(p).cpu_times()[:2]) for p in pids)


def _measured(pids: tuple[int, ...], fn, *args) -> tuple[np.ndarray, tuple[float, ...]]:
    """``fn(*args)``'s latencies, and the CPU seconds each of ``pids`` spent meanwhile."""
    c0 = _cpu_of(pids)
    lat = fn(*args)
    return lat, tuple(b - a for a, b in zip(c0, _cpu_of(pids)))


def _row(table: Table, name: str, lat_s: np.ndarray, cpu_s: tuple[float, ...] = ()) -> dict:
    """``cpu_s``: the measuring side's CPU seconds over the samples, then the echo's when it is
    another process: reported per round trip (the transport's CPU floor per lockstep tick)."""
    ok = lat_s[np.isfinite(lat_s)] * 1e3
    lost = int(np.isnan(lat_s).sum())
    st = {"samples": int(len(lat_s)), "lost": lost, "median_ms": float(np.median(ok)),
          "p95_ms": float(np.percentile(ok, 95)), "p99_ms": float(np.percentile(ok, 99)), "max_ms": float(ok.max())}
    per = [c * 1e3 / len(lat_s) for c in cpu_s]
    if per:
        st["cpu_ms_per_trip"] = per[0]
    if len(per) > 1:
        st["echo_cpu_ms_per_trip"] = per[1]
    cells = [name, str(st["samples"]), str(lost), f"{st['median_ms']:.3f}", f"{st['p95_ms']:.3f}",
             f"{st['p99_ms']:.3f}", f"{st['max_ms']:.3f}"]
    if len(table.columns) > len(cells):  # the table has a CPU column
        cells.append(" / ".join(f"{c:.3f}" for c in per))
    table.add_row(*cells)
    return st


def transport_bench(samples: int, rate_hz: float, delay: tuple[str, ...] = (), drop: tuple[str, ...] = (),
                    seed: int = 0) -> dict:
    """``delay``/``drop``: fault specs (common/faults.py, wall clock) on what the measuring side
    receives, e.g. lowcmd:2ms, lowcmd:10%; each transport is then measured clean and faulted."""
    from ..common.faults import FaultyTransport, parse_faults

    specs = parse_faults(delay, drop)
    keys = Keys(f"bench{uuid.uuid4().hex[:8]}")

    def faulted(tx: Transport) -> Transport:
        return FaultyTransport(tx, specs, keys, seed=seed, owner="bench", clock="wall", log=False, owns_inner=False)

    title = f"LowState -> LowCmd round trip, {samples} samples paced at {rate_hz:.0f} Hz"
    if specs:
        title += "; faults: " + ", ".join(str(f) for f in specs)
    table = Table(title=title)
    for c in ("transport", "samples", "lost", "median ms", "p95 ms", "p99 ms", "max ms", "CPU ms / trip (here / echo)"):
        table.add_column(c, justify="right")
    out = {}
    me = (os.getpid(),)
    # In-process: the agent's edge answers inside the publisher's call.
    bus = InprocBus()
    a, b = InprocTransport(bus), InprocTransport(bus)
    echo_agent(b, keys)
    out["inproc"] = _row(table, "in-process", *_measured(me, _round_trips, a, keys, samples, rate_hz, True))
    a.close()
    if specs:
        fa = faulted(InprocTransport(bus))
        out["inproc_faults"] = _row(table, "in-process, faults", _round_trips(fa, keys, samples, rate_hz, sync=False))
        out["inproc_faults"]["injected"] = dict(fa.injected)
        fa.close()
    b.close()
    # Zenoh: a second OS process on loopback.
    child = subprocess.Popen([sys.executable, "-m", "quadflock.ops.bench", "echo", keys.team],
                             stdin=subprocess.PIPE, stdout=subprocess.DEVNULL)
    tx = ZenohTransport()
    try:
        if not _wait_alive(tx, keys.alive("agent", 1), 20.0):
            raise RuntimeError("bench transport: the echo process never came up")
        time.sleep(0.5)  # let the subscription routes settle
        _round_trips(tx, keys, min(200, samples), rate_hz, sync=False)  # warm-up
        both = (os.getpid(), child.pid)
        out["zenoh"] = _row(table, "zenoh (2 processes)", *_measured(both, _round_trips, tx, keys, samples, rate_hz, False))
        if specs:
            fz = faulted(tx)
            out["zenoh_faults"] = _row(table, "zenoh, faults", *_measured(both, _round_trips, fz, keys, samples,
                                                                           rate_hz, False))
            out["zenoh_faults"]["injected"] = dict(fz.injected)
            fz.close()
    finally:
        tx.close()
        child.stdin.close()
        child.wait(timeout=10)
    out["unix_socket"] = _socket_row(table, keys, samples, rate_hz)
    console.print(table)
    console.print(json.dumps(out))
    return out


def _socket_row(table: Table, keys: Keys, samples: int, rate_hz: float) -> dict:
    """The same round trip over a Unix socket to a second process (``_SocketLink``): what the
    1 kHz loop's messages cost without a pub/sub runtime."""
    import socket

    with tempfile.TemporaryDirectory(prefix="qf-bench-") as d:
        path = str(Path(d) / "echo.sock")
        srv = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        srv.bind(path)
        srv.listen(1)
        srv.settimeout(20.0)
        child = subprocess.Popen([sys.executable, "-m", "quadflock.ops.bench", "socket-echo", path],
                                 stdin=subprocess.PIPE, stdout=subprocess.DEVNULL)
        try:
            conn, _ = srv.accept()
            link = _SocketLink(conn)
            _round_trips(link, keys, min(200, samples), rate_hz, sync=False)  # warm-up
            row = _row(table, "unix socket (2 processes)", *_measured((os.getpid(), child.pid), _round_trips,
                                                                       link, keys, samples, rate_hz, False))
        finally:
            child.stdin.close()
            child.wait(timeout=10)
            srv.close()
    return row


def security_bench(samples: int, rate_hz: float = 1000.0) -> dict:
    """The round trip between a router session (the sim-host's role) and a client echo (agent 1) in
    this process over loopback: plain TCP, user/password + the team's ACL, mutual TLS + the ACL
    (ops/zenoh_acl.py; throw-away certificates). The overhead of access control and TLS."""
    import socket

    from ..common.config import ZenohCfg, parse
    from .compose import ComposeConfig
    from .zenoh_acl import make_certs, service_zenoh_cfg, write_security

    def port() -> int:
        with socket.socket() as so:
            so.bind(("127.0.0.1", 0))
            return so.getsockname()[1]

    table = Table(title=f"router <-> client round trip, {samples} samples at {rate_hz:.0f} Hz, loopback")
    for c in ("security", "samples", "lost", "median ms", "p95 ms", "p99 ms", "max ms"):
        table.add_column(c, justify="right")
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label in ("plain", "usrpwd+acl", "mtls+acl"):
            keys = Keys(f"bench{uuid.uuid4().hex[:8]}")
            comp = parse({"name": "bench", "team": keys.team, "scenario": "x.yaml", "services": {
                "simhost": {"role": "simhost"}, "agent1": {"role": "agent", "id": 1}}}, ComposeConfig, "bench")
            scheme, host = ("tls", "localhost") if label.startswith("mtls") else ("tcp", "127.0.0.1")
            ep = f"{scheme}/{host}:{port()}"
            listen, connect = ZenohCfg(listen=[ep], multicast=False), ZenohCfg(connect=[ep], multicast=False)
            if label == "plain":
                sim_cfg, ag_cfg = listen.model_copy(update={"mode": "router"}), connect.model_copy(update={"mode": "client"})
            else:
                certs = make_certs(Path(tmp) / "certs", ["simhost", "agent1", "tool"]) if scheme == "tls" else None
                files = write_security(comp, Path(tmp) / label, identity="tls" if certs else "usrpwd", certs=certs)
                sim_cfg, ag_cfg = service_zenoh_cfg(listen, files, "simhost"), service_zenoh_cfg(connect, files, "agent1")
            sim = ZenohTransport(sim_cfg)
            ag = ZenohTransport(ag_cfg)
            try:
                echo_agent(ag, keys)
                time.sleep(0.5)
                _round_trips(sim, keys, min(200, samples), rate_hz, sync=False)  # warm-up
                out[label] = _row(table, label, _round_trips(sim, keys, samples, rate_hz, sync=False))
            finally:
                ag.close()
                sim.close()
    base = out["plain"]["median_ms"]
    for label in ("usrpwd+acl", "mtls+acl"):
        out[label]["median_ratio_to_plain"] = out[label]["median_ms"] / base
    console.print(table)
    console.print(json.dumps(out))
    return out


_ITEM_KEYS = ("scenario", "name", "controller", "solver")


def _items(items: list[dict]) -> list[tuple[str, dict]]:
    """Each item's label and the fields left to print under it (``_flat``)."""
    key = next((f for f in _ITEM_KEYS if any(f in x for x in items)), None)
    labels = [str(x[key]) if key in x else str(i) for i, x in enumerate(items)]
    if key is None or len(set(labels)) < len(labels):
        return [(str(i), x) for i, x in enumerate(items)]
    return [(lb, {f: v for f, v in x.items() if f != key}) for lb, x in zip(labels, items)]


def _flat(d: dict, prefix: str = "") -> list[tuple[str, str]]:
    """A nested report's rows as (dotted name, value); a list of dicts (one per scenario, run, ...) is
    flattened item by item, each named by its ``scenario`` / ``name`` / ... field (an item without it by
    its index; every item by its index, the field kept among its rows, where two share a name)."""
    rows = []
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            rows += _flat(v, name + ".")
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for label, item in _items(v):
                rows += _flat(item, f"{name}.{label}.")
        elif isinstance(v, float):
            rows.append((name, f"{v:.4g}"))
        else:
            rows.append((name, str(v)))
    return rows


def print_report(title: str, report: dict, out: Path | None = None) -> None:
    """A nested report as a two-column table (and JSON to ``out``)."""
    table = Table(title=title)
    table.add_column("figure")
    table.add_column("value", justify="right")
    for k, v in _flat(report):
        table.add_row(k, v)
    console.print(table)
    if out is not None:
        out.write_text(json.dumps(report, indent=2, default=float) + "\n")
        console.print(f"report written to {out}")


LOOP_SECURITY = ("none", "usrpwd", "tls")


def loop_scenario(scenario: Path | None, duration_s: float, robot_overrides: dict[str, dict] | None = None):
    """bench loop's ScenarioConfig (named bench-loop) and the scenario's own name: ``scenario``
    (default the stand scenario) for ``duration_s``, with ``robot_overrides`` over its own; its robot
    config is resolved once here, so an undeclared deviation fails in one line before any process starts."""
    from ..common.config import ScenarioConfig, load_scenario, merge_overrides, parse, robot_for

    base = load_scenario(scenario or CONFIG_DIR / "scenarios" / "stand.yaml")
    over = merge_overrides(base.robot_overrides, robot_overrides)
    scn = parse({**base.model_dump(), "duration_s": duration_s, "name": "bench-loop", "robot_overrides": over},
                ScenarioConfig, "bench")
    robot_for(scn)
    return scn, base.name


def loop_bench(duration_s: float, record: bool, rerun: str = "", scenario: Path | None = None,
               security: str = "none", progress: bool = True, std_topics: bool = True,
               robot_overrides: dict[str, dict] | None = None) -> dict:
    """The whole multi-process stack in lockstep over Zenoh for ``duration_s`` simulated seconds,
    on ``scenario`` (default: the stand scenario, two PD agents; e.g. walk_flat: one walking agent).
    ``rerun``: the sim-host's live dashboard sink (``save:PATH`` etc.; empty: off). ``security``:
    ``none`` (peers), or the compose ``security.identity`` (``usrpwd``: user/password, ``tls``:
    mutual TLS), both with the team's ACL on the sim-host as router (loopback, a free port).
    ``std_topics``: the sim-host's ROS 2 standard messages (simhost/ros2_publisher.py) on or off.
    ``robot_overrides``: over the scenario's (``--set``; checked as a run's are, deviations declared).
    The CPU budget (docs/notes/cpu_budget.md): CPU s per simulated s per process and per kind of process
    (``cpu_by_process``, ``cpu_by_kind``; procs.CpuSampler's samples, 5 a second), beside each agent's
    WBC tick and NMPC solve times (``agent_timing``) and the rusage total (``cpu_s_per_sim_s``)."""
    import yaml

    from ..common.config import parse
    from .compose import generated_compose
    from .launcher import Launcher

    scn, name = loop_scenario(scenario, duration_s, robot_overrides)
    compose = generated_compose(scn, "lockstep")
    sim_args = ([] if record else ["--no-record"]) + (["--rerun", rerun] if rerun else []) + \
        ([] if std_topics else ["--no-std-topics"])
    if security not in LOOP_SECURITY:
        raise ValueError(f"--security: expected one of {', '.join(LOOP_SECURITY)}, got {security!r}")
    if sim_args or security != "none":
        svcs = compose.model_dump()
        svcs["services"]["simhost"]["args"] = sim_args
        if security != "none":
            scheme = "tls" if security == "tls" else "tcp"
            svcs["services"]["simhost"]["zenoh"] = {"listen": [f"{scheme}/127.0.0.1:0"], "multicast": False}
            svcs["security"] = {"identity": security}
        from .compose import ComposeConfig

        compose = parse(svcs, ComposeConfig, "bench")
    with tempfile.TemporaryDirectory() as tmp:
        launcher = Launcher(compose, scn, compose_text=yaml.safe_dump(compose.model_dump()),
                            scenario_text=yaml.safe_dump(scn.model_dump()), out_dir=Path(tmp) / "run", quiet=True)
        from .progress import ZenohClockProgress

        # the bar's peer joins only a security-less team (under the ACL it would need an identity)
        with ZenohClockProgress("bench loop", duration_s, compose.team, enabled=progress and security == "none"):
            cpu0 = _cpu_s()
            sampler = CpuSampler(Path(tmp) / "run", {n: s.role for n, s in compose.services.items()})
            sampler.start()
            try:
                code = launcher.up()
            finally:
                sampler.stop()
            cpu_s = _cpu_s() - cpu0
        summary = json.loads((Path(tmp) / "run" / "summary.json").read_text())
    ticks = summary["sim_time_s"] * 1000.0
    miss = summary["deadline_misses"] / max(ticks * len(scn.agents), 1)
    res = {"exit_code": code, "sim_s": summary["sim_time_s"], "record": record, "rerun": rerun or None,
           "security": security, "std_topics": std_topics,
           "sim_seconds_per_wall_second": summary["sim_seconds_per_wall_second"],
           # CPU (user + sys) of every process of the stack and the launcher per simulated second: the cost,
           # less sensitive than the wall clock to what else the machine runs
           "cpu_s_per_sim_s": cpu_s / summary["sim_time_s"] if summary["sim_time_s"] else None,
           "missed_tick_share": miss, "deadline_misses": summary["deadline_misses"],
           "wbc_tick_ms": summary["wbc_tick_ms"], "nmpc_solve_ms": summary.get("nmpc_solve_ms"),
           # OSDCP: the stalest neighbour plan any agent's NMPC used (steps beyond the one-step delay; age stamp to use)
           "worst_neighbour_plan_age_steps": summary.get("worst_neighbour_plan_age_steps"),
           "worst_neighbour_plan_age_s": summary.get("worst_neighbour_plan_age_s")}
    table = Table(title=f"sim-host + {len(scn.agents)} agents ({name}), lockstep over Zenoh, {duration_s:.0f} simulated s")
    for c in ("security", "record", "sim s / wall s", "CPU s / sim s", "missed ticks", "agent tick ms (median / p99)",
              "worst plan age (steps / s)"):
        table.add_column(c, justify="right")
    w = summary["wbc_tick_ms"] or {}
    cpu = res["cpu_s_per_sim_s"]
    table.add_row(security, str(record), f"{res['sim_seconds_per_wall_second']:.3f}",
                  "-" if cpu is None else f"{cpu:.3f}", f"{miss:.2%}",
                  f"{w.get('median', float('nan')):.3f} / {w.get('p99', float('nan')):.3f}",
                  "-" if res["worst_neighbour_plan_age_steps"] is None
                  else f"{res['worst_neighbour_plan_age_steps']} / {res['worst_neighbour_plan_age_s']:.3f}")
    console.print(table)
    if summary["sim_time_s"]:
        res.update(_cpu_budget(sampler.by_process(), cpu_s, summary["sim_time_s"], sampler.by_thread()))
        res["agent_timing"] = _agent_timing(summary, compose)
        console.print(_budget_table(res))
        if res["cpu_by_thread"]:
            console.print(_thread_table(res))
    console.print(json.dumps(res))
    return res


KIND_ORDER = ("simhost", "agent", "nmpc", "planner", "recorder", "other")
KIND_LABEL = {"simhost": "sim-host", "agent": "agent", "nmpc": "NMPC child", "planner": "planner",
              "recorder": "recorder", "other": "launcher / other"}


def _cpu_budget(by_process: dict[str, tuple[str, float]], cpu_s: float, sim_s: float,
                by_thread: dict[str, dict[str, float]] | None = None) -> dict:
    """CPU s per simulated s per process (``CpuSampler.by_process``) and summed per kind, their sum, and
    the remainder of the rusage total ``cpu_s`` that the samples missed (processes' last interval);
    ``cpu_by_thread``: the same per thread group of each process that has them (``CpuSampler.by_thread``:
    the WBC loop, the NMPC hand-off, Zenoh's runtime, ...), largest first."""
    procs = {n: {"kind": k, "cpu_s_per_sim_s": c / sim_s} for n, (k, c) in sorted(by_process.items())}
    kinds: dict[str, float] = {}
    for p in procs.values():
        kinds[p["kind"]] = kinds.get(p["kind"], 0.0) + p["cpu_s_per_sim_s"]
    attributed = sum(kinds.values())
    threads = {n: {g: c / sim_s for g, c in sorted(groups.items(), key=lambda gc: -gc[1])}
               for n, groups in sorted((by_thread or {}).items())}
    return {"cpu_by_kind": {k: kinds[k] for k in sorted(kinds, key=KIND_ORDER.index)}, "cpu_by_process": procs,
            "cpu_by_thread": threads,
            "cpu_attributed_s_per_sim_s": attributed, "cpu_unattributed_s_per_sim_s": cpu_s / sim_s - attributed}


def _agent_timing(summary: dict, compose) -> dict:
    """Each agent service's own figures from summary.json: WBC tick and NMPC solve ms (median, p99, count)."""
    out = {}
    for n, svc in compose.services.items():
        a = summary["agents"].get(str(svc.id)) if svc.role == "agent" else None
        if a is not None:
            out[n] = {"wbc_tick_ms": a.get("wbc_tick_ms"), "nmpc_solve_ms": a.get("nmpc_solve_ms")}
    return out


def _timing_cells(st: dict | None) -> list[str]:
    """'median / p99' and the count of a TimingStats figure, or dashes."""
    if not st:
        return ["-", "-"]
    return [f"{st['median']:.3f} / {st['p99']:.3f}", str(st["count"])]


def _budget_table(res: dict) -> Table:
    """``loop_bench``'s CPU budget: per kind and per process, CPU s per sim s and share of the total,
    beside each agent's WBC tick and NMPC solve times; the sum, the rusage total, the remainder."""
    total = res["cpu_s_per_sim_s"]
    table = Table(title="CPU budget: CPU s (user + sys) per simulated s; agents' WBC tick and NMPC solve, "
                        "ms median / p99")
    table.add_column("kind / process")
    for c in ("CPU s / sim s", "share", "WBC tick ms", "ticks", "NMPC solve ms", "solves"):
        table.add_column(c, justify="right")
    for kind, cpu in res["cpu_by_kind"].items():
        table.add_row(KIND_LABEL.get(kind, kind), f"{cpu:.3f}", f"{cpu / total:.1%}", *[""] * 4, style="bold")
        for name, p in res["cpu_by_process"].items():
            if p["kind"] == kind:
                t = res["agent_timing"].get(name, {})
                cells = _timing_cells(t.get("wbc_tick_ms")) + _timing_cells(t.get("nmpc_solve_ms")) if t else [""] * 4
                table.add_row(f"  {name}", f"{p['cpu_s_per_sim_s']:.3f}", f"{p['cpu_s_per_sim_s'] / total:.1%}", *cells)
    att, rest = res["cpu_attributed_s_per_sim_s"], res["cpu_unattributed_s_per_sim_s"]
    table.add_section()
    table.add_row("sum over kinds", f"{att:.3f}", f"{att / total:.1%}", *[""] * 4)
    table.add_row("total (rusage)", f"{total:.3f}", "100.0%", *[""] * 4)
    table.add_row("unattributed", f"{rest:.3f}", f"{rest / total:.1%}", *[""] * 4)
    return table


def _thread_table(res: dict) -> Table:
    """``loop_bench``'s CPU per thread group of each process: what of an agent is its 1 kHz loop, what
    the NMPC hand-off, what Zenoh's runtime and the Python callbacks it makes (the transport)."""
    table = Table(title="CPU per thread group: CPU s per simulated s, and share of the process")
    table.add_column("process / thread group")
    for c in ("CPU s / sim s", "share"):
        table.add_column(c, justify="right")
    for name, groups in res["cpu_by_thread"].items():
        total = sum(groups.values())
        table.add_row(name, f"{total:.3f}", "", style="bold")
        for g, c in groups.items():
            table.add_row(f"  {g}", f"{c:.3f}", f"{c / total:.1%}" if total else "-")
    return table


def _cpu_s() -> float:
    """CPU seconds (user + sys) of this process and of its reaped descendants (the stack's processes)."""
    import resource

    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def loop_security_bench(duration_s: float, record: bool, securities: list[str], scenario: Path | None = None,
                        robot_overrides: dict[str, dict] | None = None) -> dict:
    """``loop_bench`` once per entry of ``securities``, in that order, in one run (alternate them,
    ``none tls none tls``, to see the machine's noise): each setting's sim s per wall s, and its
    ratio to the mean of the ``none`` runs (the overhead of access control and TLS: 1 - ratio)."""
    runs = [loop_bench(duration_s, record, scenario=scenario, security=s, robot_overrides=robot_overrides)
            for s in securities]
    by: dict[str, list[float]] = {}
    for r in runs:
        by.setdefault(r["security"], []).append(r["sim_seconds_per_wall_second"])
    base = float(np.mean(by["none"])) if "none" in by else None
    # paired: each run against the none runs just before and after it (the machine's load drifts)
    rate = [r["sim_seconds_per_wall_second"] for r in runs]
    paired: dict[str, list[float]] = {}
    for i, r in enumerate(runs):
        near = [rate[j] for j in (i - 1, i + 1) if 0 <= j < len(runs) and runs[j]["security"] == "none"]
        if r["security"] != "none" and near and min(near) > 0:
            paired.setdefault(r["security"], []).append(rate[i] / float(np.mean(near)))
    table = Table(title=f"bench loop, {duration_s:g} simulated s per run, security in turn: {' '.join(securities)}")
    for c in ("security", "runs", "sim s / wall s (each)", "mean", "ratio to none", "paired ratios (median)",
              "CPU s / sim s (median)"):
        table.add_column(c, justify="right")
    out: dict = {"order": list(securities), "runs": runs, "settings": {}}
    for sec, vals in by.items():
        mean = float(np.mean(vals))
        ratio = mean / base if base else None
        pr = paired.get(sec, [])
        cpu = [r["cpu_s_per_sim_s"] for r in runs if r["security"] == sec and r.get("cpu_s_per_sim_s") is not None]
        out["settings"][sec] = {"sim_seconds_per_wall_second": vals, "mean": mean, "ratio_to_none": ratio,
                                "paired_ratios": pr, "paired_median": float(np.median(pr)) if pr else None,
                                "cpu_s_per_sim_s": cpu, "cpu_median": float(np.median(cpu)) if cpu else None}
        table.add_row(sec, str(len(vals)), " ".join(f"{v:.3f}" for v in vals), f"{mean:.3f}",
                      "-" if ratio is None else f"{ratio:.3f}",
                      " ".join(f"{v:.2f}" for v in pr) + (f" ({np.median(pr):.3f})" if pr else "-"),
                      f"{np.median(cpu):.3f}" if cpu else "-")
    console.print(table)
    console.print(json.dumps(out["settings"]))
    return out


if __name__ == "__main__" and len(sys.argv) >= 3 and sys.argv[1] == "socket-echo":
    import socket

    _s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    _s.connect(sys.argv[2])
    echo_agent(_SocketLink(_s), Keys("bench"))
    sys.stdin.read()  # until the parent closes our stdin
    os._exit(0)

if __name__ == "__main__" and len(sys.argv) >= 3 and sys.argv[1] == "echo":
    _tx = ZenohTransport()
    echo_agent(_tx, Keys(sys.argv[2]))
    sys.stdin.read()  # until the parent closes our stdin
    _tx.close()
    os._exit(0)
