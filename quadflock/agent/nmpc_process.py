"""The NMPC in a child process of the agent.

Measured (``quadflock bench wbc``'s GIL figures, DESIGN.md "The GIL"): CasADi holds the
interpreter lock while it evaluates, so an NMPC thread beside the 1 kHz WBC thread made
the WBC miss ~12 % of its 1 ms slots. A child process has its own interpreter: the WBC
thread is never blocked by a solve. The agent's NMPC thread hands the child one
``Measurement`` per step over a pipe and blocks (lock released) until the ``PlanPacket``
comes back; the child runs the same code on the same inputs (pickled exactly) as the in-process planner.
"""
from __future__ import annotations

import multiprocessing as mp
import signal
import time
from typing import Any

from ..common.config import AgentCfg, RobotConfig, ScenarioConfig
from .state import Measurement

PLAN_TIMEOUT_S = 2.0  # one plan from the child (solves take 2-15 ms): beyond this the step falls back


class PlannerTimeout(RuntimeError):
    """The child did not answer within its bound: this NMPC step publishes no plan (the previous one stays)."""


def _serve(conn, robot: RobotConfig, agent: AgentCfg, scenario: ScenarioConfig, n_neighbours: int,
           n_obstacles: int, plan_path: str | None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent owns the lifecycle
    from ..common import a1
    from .locomotion import LocomotionPlanner, known_terrain

    from ..common.planfile import load_plan

    plan = load_plan(plan_path) if plan_path else None
    planner = LocomotionPlanner(robot, a1.srb_params(robot), agent, known_terrain(scenario, robot), n_neighbours=n_neighbours,
                                n_obstacles=n_obstacles, plan=plan, controller=scenario.controller)
    conn.send("ready")
    while True:
        try:
            m = conn.recv()
        except (EOFError, OSError):
            return
        if m is None:
            return
        try:
            conn.send(planner.plan(*m))
        except Exception as exc:  # report, keep serving
            conn.send(RuntimeError(f"NMPC child: {type(exc).__name__}: {exc}"))


class RemotePlanner:
    """``LocomotionPlanner``'s interface, served by a child process."""

    def __init__(self, robot: RobotConfig, agent: AgentCfg, scenario: ScenarioConfig, n_neighbours: int = 0,
                 n_obstacles: int = 0, plan_path: str | None = None, start_timeout_s: float = 60.0,
                 timeout_s: float = PLAN_TIMEOUT_S):
        self.timeout_s = timeout_s
        self.timeouts = 0  # plans not answered within timeout_s (each a fallback)
        self._stale = 0  # answers still owed for those: discarded when they come
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_serve, args=(child, robot, agent, scenario, n_neighbours, n_obstacles, plan_path), name=f"nmpc-{agent.id}",
                                daemon=True)
        self.proc.start()
        child.close()
        if not self._conn.poll(start_timeout_s) or self._conn.recv() != "ready":
            self.close()
            raise RuntimeError(f"NMPC child for agent {agent.id} did not start within {start_timeout_s:.0f} s")

    def plan(self, m: Measurement, ctx: Any = None) -> Any:
        """The child's plan for ``m``, within ``timeout_s`` (else PlannerTimeout; its late answer is dropped)."""
        deadline = time.monotonic() + self.timeout_s
        self._conn.send((m, ctx))
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or not self._conn.poll(left):
                self._stale += 1
                self.timeouts += 1
                raise PlannerTimeout(f"NMPC child: no plan within {self.timeout_s:g} s")
            out = self._conn.recv()
            if self._stale:  # an answer to a request that timed out
                self._stale -= 1
                continue
            break
        if isinstance(out, Exception):
            raise out
        return out

    def close(self) -> None:
        try:
            self._conn.send(None)
        except (OSError, BrokenPipeError):
            pass
        self.proc.join(timeout=2.0)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(timeout=2.0)
        self._conn.close()
