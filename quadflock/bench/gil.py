"""The two agent threads in one interpreter (DESIGN.md, "The GIL"): a 1 kHz WBC loop paced to
the wall clock (blocking sleeps, never spinning) beside the NMPC thread solving every 10 ms.

Figures: each loop alone and both together — WBC tick time, lateness against its 1 ms
slot and the share of slots missed (the tick finished after the slot ended), NMPC solve
times and achieved rate — for the interpreter's switch interval as given.
"""
from __future__ import annotations

import sys
import threading
import time

import numpy as np

from ..agent.gait import GaitScheduler
from ..agent.nmpc import Nmpc
from ..agent.wbc import Wbc, WbcReference
from ..common import a1
from ..common.config import RobotConfig


def _stats(ms) -> dict:
    a = np.asarray(ms, float)
    if not len(a):
        return {}
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max()), "count": int(len(a))}


class _Fixture:
    def __init__(self, robot: RobotConfig):
        self.srb = a1.srb_params(robot)
        self.nmpc = Nmpc(robot, self.srb)
        self.wbc = Wbc(robot)
        self.N = robot.nmpc.horizon
        q = a1.stand_q(robot)
        self.q, self.v = q, np.zeros(a1.NV)
        self.x0 = np.r_[q[:3] + self.srb.com_offset_body, np.zeros(9)]
        self.x_ref = np.tile(self.x0, (self.N + 1, 1))
        self.x_ref[:, 3] = 0.5
        self.gait = GaitScheduler(robot.gait.step_time_s)
        self.gait.request("trot", 0.0)
        feet = a1.foot_positions(a1.load_pinocchio(robot.model), q)
        feet[:, 2] = 0.0
        self.feet = np.tile(feet, (self.N, 1, 1))
        self.ref = WbcReference(com_pos=self.x0[:3], grf=np.tile([0.0, 0.0, self.srb.mass * 9.81 / 4], (4, 1)))

    def solve(self, k: int) -> float:
        t0 = time.perf_counter()
        self.nmpc.solve(self.x0, self.x_ref, self.gait.schedule(k * 0.01, self.N, 0.01), self.feet)
        return (time.perf_counter() - t0) * 1e3

    def tick(self) -> float:
        t0 = time.perf_counter()
        self.wbc.step(self.q, self.v, self.ref)
        return (time.perf_counter() - t0) * 1e3


def _wbc_loop(fx: _Fixture, seconds: float, out: dict) -> None:
    n = int(seconds * 1000)
    ticks, late = [], []
    start = time.perf_counter() + 0.01
    for k in range(n):
        slot = start + k * 1e-3
        d = slot - time.perf_counter()
        if d > 0:
            time.sleep(d)
        ticks.append(fx.tick())
        late.append((time.perf_counter() - slot) * 1e3)  # done this long after the slot began
    late_a = np.asarray(late)
    out.update(wbc_tick_ms=_stats(ticks), wbc_done_after_slot_start_ms=_stats(late_a),
               wbc_missed_share=float((late_a > 1.0).mean()))


def _nmpc_loop(fx: _Fixture, stop: threading.Event, out: dict) -> None:
    solves = []
    k = 0
    nxt = time.perf_counter()
    t0 = nxt
    while not stop.is_set():
        solves.append(fx.solve(k))
        k += 1
        nxt += 0.01
        d = nxt - time.perf_counter()
        if d > 0:
            time.sleep(d)
        else:
            nxt = time.perf_counter()
    out.update(nmpc_solve_ms=_stats(solves), nmpc_rate_hz=k / (time.perf_counter() - t0))


def _child(robot: RobotConfig, seconds: float, conn) -> None:
    fx = _Fixture(robot)
    for k in range(20):
        fx.solve(k)
    conn.send("ready")
    conn.recv()
    out: dict = {}
    stop = threading.Event()
    threading.Timer(seconds, stop.set).start()
    _nmpc_loop(fx, stop, out)
    conn.send(out)


def run_child(robot: RobotConfig, seconds: float = 5.0) -> dict:
    """The WBC loop here, the NMPC in a child process (the agent's default, ``nmpc_process``)."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    a, b = ctx.Pipe()
    p = ctx.Process(target=_child, args=(robot, seconds + 0.5, b), daemon=True)
    p.start()
    fx = _Fixture(robot)
    for _ in range(20):
        fx.tick()
    assert a.recv() == "ready"
    a.send("go")
    both: dict = {}
    _wbc_loop(fx, seconds, both)
    both.update(a.recv())
    p.join(timeout=5)
    return {"together_nmpc_in_child_process": both}


def run(robot: RobotConfig, seconds: float = 5.0, switch_interval_s: float | None = None) -> dict:
    fx = _Fixture(robot)
    for k in range(20):  # warm both
        fx.solve(k)
        fx.tick()
    prev = sys.getswitchinterval()
    if switch_interval_s is not None:
        sys.setswitchinterval(switch_interval_s)
    try:
        alone_w: dict = {}
        _wbc_loop(fx, seconds, alone_w)
        alone_n: dict = {}
        stop = threading.Event()
        th = threading.Thread(target=_nmpc_loop, args=(fx, stop, alone_n))
        th.start()
        time.sleep(seconds)
        stop.set()
        th.join()
        both: dict = {}
        stop = threading.Event()
        th = threading.Thread(target=_nmpc_loop, args=(fx, stop, both))
        th.start()
        _wbc_loop(fx, seconds, both)
        stop.set()
        th.join()
    finally:
        sys.setswitchinterval(prev)
    return {"switch_interval_ms": (switch_interval_s or prev) * 1e3, "wbc_alone": alone_w, "nmpc_alone": alone_n,
            "together": both}
