"""One episode in one process: the sim-host and every agent on an in-process bus.

Delivery is synchronous, so the whole lockstep episode runs in this thread; it is the
fast path for Monte-Carlo evaluation and gives the same trajectories as over Zenoh.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from ..agent.main import make_core
from ..agent.runtime import AgentRuntime
from ..common.config import RobotConfig, ScenarioConfig
from ..common.keys import Keys
from ..common.transport import InprocBus, InprocTransport
from ..simhost.sim import SimHost, SimOptions


def run_inprocess(scenario: ScenarioConfig, robot: RobotConfig, out_dir: str | Path | None, *,
                  team: str = "inproc", record: bool = True, bus: InprocBus | None = None) -> dict[str, Any]:
    """Run one lockstep episode; writes log.mcap and summary.json to ``out_dir`` when given.
    ``bus``: a bus of the caller's (e.g. to inject samples in a test)."""
    bus = bus if bus is not None else InprocBus()
    keys = Keys(team)
    sim_tx = InprocTransport(bus)
    sim = SimHost(scenario, robot, sim_tx, keys, SimOptions(mode="lockstep", record=record and out_dir is not None,
                                                            startup_timeout_s=5.0, final_status_timeout_s=0.5),
                  out_dir=out_dir)
    agents = []
    for a in scenario.agents:
        tx = InprocTransport(bus)
        rt = AgentRuntime(make_core(a.id, scenario, robot), tx, keys, threaded=False, lockstep=True)
        rt.start()
        agents.append((rt, tx))
    try:
        summary = sim.run()
    finally:
        for rt, tx in agents:
            rt.close()
            tx.close()
        sim.close()
        sim_tx.close()
    return summary

