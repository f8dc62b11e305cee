"""Issue 19's stress scenarios: teams pressed sideways by each other and by obstacles.

``SCENARIOS`` are shipped in configs/scenarios/: three robots swapping across a circle through
five obstacles (swap_circle), four crossing a square through its centre (cross_square), two
passing head-on between two walls of obstacles with their lanes within d_th (squeeze_wall).
Each runs as one in-process lockstep episode (``ops.inprocess.run_inprocess``, not recorded,
stopped once decided); its row says whether every robot reached its goal without a fall or a
contact, and the least robot-robot and robot-obstacle distances against d_th.
``quadflock bench stress``; the slow suite's tests/test_stress.py asserts ``passed``.
"""
from __future__ import annotations

import time

from ..common.config import CONFIG_DIR, RobotConfig, apply_robot_overrides, load_robot, load_scenario, robot_for

SCENARIOS = ("swap_circle", "cross_square", "squeeze_wall")
SLACK_M = 0.05  # a distance counts as kept down to d_th - SLACK_M (the "d_th - 0.05 m")


def verdict(summary: dict, d_th: float, obstacle_radius_m: float) -> dict:
    """A stress row from an episode's summary.json: every robot reached and none fell, no contact,
    min robot-robot distance and min robot-obstacle clearance (to the surface: the centre distance
    less ``obstacle_radius_m``, the largest radius, 0 for the paper's point obstacles) each
    >= d_th - SLACK_M; ``passed`` is all of them."""
    agents = summary["agents"].values()
    rr, ro = summary["min_robot_robot_distance_m"], summary["min_robot_obstacle_distance_m"]
    clearance = None if ro is None else ro - obstacle_radius_m
    row = {
        "reached": all(bool(a["reached"]) for a in agents),
        "fell": [i for i, a in summary["agents"].items() if a["fell"]],
        "contacts": sorted({c["kind"] for c in summary["collisions"] if c["kind"] in ("robot-robot", "robot-obstacle")}),
        "min_robot_robot_m": rr,
        "min_obstacle_clearance_m": None if clearance is None else round(clearance, 4),
        "d_th_m": d_th,
        "rr_kept": rr is None or rr >= d_th - SLACK_M,
        "obstacle_kept": clearance is None or clearance >= d_th - SLACK_M,
        "sim_time_s": summary["sim_time_s"],
    }
    row["passed"] = row["reached"] and not row["fell"] and not row["contacts"] and row["rr_kept"] and row["obstacle_kept"]
    return row


def run_one(name: str, robot: RobotConfig | None = None) -> dict:
    """One stress scenario (configs/scenarios/NAME.yaml) under ``robot`` (default: the scenario's)."""
    from ..ops.inprocess import run_inprocess

    scn = load_scenario(CONFIG_DIR / "scenarios" / f"{name}.yaml")
    robot = robot if robot is not None else robot_for(scn)
    t0 = time.monotonic()
    s = run_inprocess(scn, robot, None, record=False, stop_when_decided=True)
    radius = max((o.radius for o in scn.obstacles), default=0.0) if robot.hocbf.obstacle_radius else 0.0
    return {"scenario": name, "agents": len(scn.agents), **verdict(s, robot.hocbf.d_th, radius),
            "wall_s": round(time.monotonic() - t0, 1)}


def run(names: tuple[str, ...] = SCENARIOS, overrides: dict | None = None) -> dict:
    """Every named stress scenario's row, how many passed, and the environment they ran in (revision,
    versions, CPU: ops/provenance.py, as an eval row names its own)."""
    from ..ops import provenance

    unknown = [n for n in names if not (CONFIG_DIR / "scenarios" / f"{n}.yaml").is_file()]
    if unknown:
        raise ValueError(f"bench stress: no scenario {unknown[0]!r} in {CONFIG_DIR / 'scenarios'}")
    robot = None
    if overrides:
        robot = apply_robot_overrides(load_robot("a1"), overrides, "bench stress --set")
    rows = [run_one(n, robot) for n in names]
    env = provenance.environment()
    return {"runs": rows, "passed": sum(r["passed"] for r in rows), "of": len(rows),
            "environment_id": provenance.environment_id(env), "environment": env}
