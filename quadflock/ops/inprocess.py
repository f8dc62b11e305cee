"""One episode in one process: the sim-host and every agent on an in-process bus.

Delivery is synchronous, so the whole lockstep episode runs in this thread; it is the
fast path for Monte-Carlo evaluation and gives the same trajectories as over Zenoh.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

from ..agent.main import make_core
from ..agent.runtime import AgentRuntime
from ..common.config import RobotConfig, ScenarioConfig
from ..common.keys import Keys
from ..common.planfile import save_plan
from ..common.transport import InprocBus, InprocTransport
from ..simhost.sim import SimHost, SimOptions


PLAN_MARGIN_M = 0.15  # the planner's keep-out beyond d_th (+ the perceived error): room for the HOCBF; a preference
# (planner.PathPlanner.ease_margins: reduced around an obstacle near a start or goal where h >= 0 still holds)


def plan_for(scenario: ScenarioConfig, robot: RobotConfig, *, perceived: bool = True, speed: float = 0.5):
    """The high-level plan (``quadflock plan`` and in-process runs alike): on the perceived
    obstacles, keeping d_th + PLAN_MARGIN_M + the perception error from each (the NMPC's
    HOCBF then has room to act before the path's clearance is used up)."""
    from ..common.config import obstacle_list, perceived_obstacles
    from ..common.planfile import PlannerParams
    from ..planner import plan_scenario

    radii = [o.radius for o in obstacle_list(scenario)]
    true_xy, seen_xy = perceived_obstacles(scenario)
    xy = seen_xy if perceived else true_xy
    params = PlannerParams(margin_m=PLAN_MARGIN_M + scenario.obstacle_uncertainty_m)
    return plan_scenario(scenario, robot, [(float(x), float(y), r) for (x, y), r in zip(xy, radii)], speed=speed,
                         params=params)


def run_inprocess(scenario: ScenarioConfig, robot: RobotConfig, out_dir: str | Path | None, *,
                  team: str = "inproc", record: bool = True, bus: InprocBus | None = None,
                  stop_when_decided: bool = False, core_hook: Callable[[Any], None] | None = None) -> dict[str, Any]:
    """Run one lockstep episode; writes log.mcap and summary.json to ``out_dir`` when given.
    ``bus``: a bus of the caller's (e.g. to inject samples in a test). The scenario's network
    ``faults`` (if any) sit in every agent's transport; the summary then gains
    ``fault_injections`` (per agent, samples hit by kind) and ``late_neighbour_plans``.
    ``stop_when_decided``: end the episode once its result is decided (SimOptions). ``core_hook``: called
    with each agent's ``AgentCore`` before its runtime starts (``bench wbc --replay`` wraps one's controller)."""
    bus = bus if bus is not None else InprocBus()
    keys = Keys(team)
    sim_tx = InprocTransport(bus)
    sim = SimHost(scenario, robot, sim_tx, keys, SimOptions(mode="lockstep", record=record and out_dir is not None,
                                                            startup_timeout_s=5.0, final_status_timeout_s=0.5,
                                                            stop_when_decided=stop_when_decided),
                  out_dir=out_dir)
    plan = None
    if any(a.goal is not None and a.velocity_reference is None for a in scenario.agents):
        plan = plan_for(scenario, robot)
        if out_dir is not None:
            save_plan(Path(out_dir) / "plan.json", plan)
    agents = []
    for a in scenario.agents:
        tx = InprocTransport(bus)
        core = make_core(a.id, scenario, robot, plan=plan)
        if core_hook is not None:
            core_hook(core)
        rt = AgentRuntime(core, tx, keys, threaded=False, lockstep=True,
                          faults=scenario.faults, fault_seed=scenario.seed)
        rt.start()
        agents.append((rt, tx))
    try:
        summary = sim.run()
    finally:
        injected = {str(rt.core.id): dict(rt.faults.injected) for rt, _ in agents if rt.faults is not None}
        late = {str(rt.core.id): rt.core.late_neighbour_plans for rt, _ in agents}
        for rt, tx in agents:
            rt.close()
            tx.close()
        sim.close()
        sim_tx.close()
    if plan is not None:
        from ..common.config import obstacle_list
        from .interaction import reference_interaction

        true_xy = [[o.x, o.y] for o in obstacle_list(scenario)]
        summary["reference_interaction"] = reference_interaction(plan, true_xy, robot.hocbf.d_th)
    if scenario.faults is not None and scenario.faults.any:
        summary["fault_injections"] = injected
        summary["late_neighbour_plans"] = late
    return summary

