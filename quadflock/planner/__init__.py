"""Offline high-level planner (paper Sec. IV; DESIGN.md layer 1 "Planner").

A* on an occupancy grid of the inflated obstacles gives global waypoints; a potential
field bridges them with a smooth path that keeps every keep-out radius
``R = d_th + margin (+ obstacle radius)`` (checked exactly; the pruned A* polyline with
fillets is the fallback); the path is time-parameterised at the commanded speed into
per-agent x_ref(t), saved as a JSON plan file. The margin is a preference: a start or goal
inside ``R`` but outside ``d_th (+ radius)`` (h >= 0) gets that obstacle's ``R`` eased to
halfway (logged, in the agent's ``note`` and the plan's ``keepout_m``); only h < 0 is refused.

    plan = plan_scenario(scenario, robot, obstacles_xy_r=perceived, speed=0.5)
    save_plan("plan.json", plan); plan = load_plan("plan.json")
    x_ref = plan.reference(agent_id, t0, n, dt)      # (n, 12) SRB states
"""
from ..common.planfile import AgentPlan, Plan, PlanFileError, PlannerParams, PlanningError, load_plan, save_plan
from .planner import PathPlanner, PathResult, plan_scenario

__all__ = ["AgentPlan", "PathPlanner", "PathResult", "Plan", "PlanFileError", "PlannerParams", "PlanningError",
           "load_plan", "plan_scenario", "save_plan"]
