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
from typing import Any

from ..common.config import AgentCfg, RobotConfig, ScenarioConfig
from .state import Measurement


def _serve(conn, robot: RobotConfig, agent: AgentCfg, scenario: ScenarioConfig, n_neighbours: int,
           n_obstacles: int, plan_path: str | None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent owns the lifecycle
    from ..common import a1
    from ..common.terrain import height_map
    from .locomotion import LocomotionPlanner

    from ..common.planfile import load_plan

    plan = load_plan(plan_path) if plan_path else None
    planner = LocomotionPlanner(robot, a1.srb_params(robot), agent, height_map(scenario), n_neighbours=n_neighbours,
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
                 n_obstacles: int = 0, plan_path: str | None = None, start_timeout_s: float = 60.0):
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
        self._conn.send((m, ctx))
        out = self._conn.recv()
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
