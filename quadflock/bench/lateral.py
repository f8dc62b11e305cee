"""The A1's sideways trot in MuJoCo (issue 19): one robot, yaw 0, commanded a world-frame
velocity (0, vy) as a step at ``command_start_s``, on flat ground and on random blocks; per
speed, whether it stays up, when it fell, its largest tilt and the mean sideways speed it made.

Each run is one in-process lockstep episode (``ops.inprocess.run_inprocess``, not recorded) with
the ``srb_nmpc`` controller (no team: the locomotion alone). ``quadflock bench lateral``.
"""
from __future__ import annotations

import time

from ..common.config import ScenarioConfig, apply_robot_overrides, load_robot

STAND_S = 1.5  # the stand-up (stand.stand_up_time_s) and the settle before the command starts


def scenario(vy: float, terrain: str, seconds: float, max_height: float = 0.05, seed: int = 0) -> ScenarioConfig:
    """One A1 at the origin, yaw 0, commanded (0, vy) m/s from STAND_S for ``seconds``, on ``terrain``
    (flat | blocks: ``max_height`` high, 0.4 m blocks over the walk's strip)."""
    if terrain not in ("flat", "blocks"):
        raise ValueError(f"bench lateral: terrain {terrain!r} is not flat or blocks")
    reach = abs(vy) * seconds + 1.0
    ter = {"type": "flat"} if terrain == "flat" else {
        "type": "blocks", "max_height_m": max_height, "seed": seed,
        "area_m": [-1.0, -reach if vy < 0 else -1.0, 1.0, reach if vy >= 0 else 1.0]}
    return ScenarioConfig.model_validate({
        "name": f"lateral-{terrain}-{abs(vy):.2f}" + ("-neg" if vy < 0 else ""), "seed": seed,
        "duration_s": STAND_S + seconds, "terrain": ter,
        "agents": [{"id": 1, "start": [0.0, 0.0, 0.0], "velocity_reference": [0.0, float(vy)],
                    "command_start_s": STAND_S}],
        "controller": "srb_nmpc"})


def run_one(vy: float, terrain: str, seconds: float, overrides: dict | None = None) -> dict:
    """One sideways run's row: fell (and when), max tilt (rad), mean sideways speed (m/s) over the
    commanded time (distance walked / time walked), wall time."""
    from ..ops.inprocess import run_inprocess

    robot = load_robot("a1")
    if overrides:
        robot = apply_robot_overrides(robot, overrides, "bench lateral --set")
    t0 = time.monotonic()
    s = run_inprocess(scenario(vy, terrain, seconds), robot, None, record=False, stop_when_decided=True)
    a = s["agents"]["1"]
    walked = (a["fell_at_s"] if a["fell"] else STAND_S + seconds) - STAND_S
    return {"terrain": terrain, "vy_cmd_mps": vy, "fell": bool(a["fell"]), "fell_at_s": a["fell_at_s"],
            "max_tilt_rad": a["max_tilt_rad"], "mean_speed_mps": a["distance_traveled_m"] / max(walked, 1e-9),
            "wall_s": round(time.monotonic() - t0, 1)}


def run(speeds: tuple[float, ...], terrains: tuple[str, ...], seconds: float, overrides: dict | None = None) -> dict:
    """Every (terrain, speed) run, and per terrain the fastest commanded speed it stayed up at with
    every slower one (None: it fell at the slowest)."""
    rows = [run_one(v, t, seconds, overrides) for t in terrains for v in sorted(speeds)]
    limit = {}
    for t in terrains:
        ok = None
        for r in (r for r in rows if r["terrain"] == t):
            if r["fell"]:
                break
            ok = r["vy_cmd_mps"]
        limit[t] = ok
    return {"runs": rows, "stays_up_to_mps": limit, "seconds": seconds}
