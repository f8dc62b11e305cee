"""``quadflock bench simhost``: the sim-host's per-step cost without agents (issue 18 item 3).

One eval world (2 robots, 20 obstacles, 5 cm blocks, seed 0) with no agent attached: each
``step_once`` steps the physics, damps the robots (no LowCmd arrives), updates the metrics and
publishes every robot's LowState and Odom on an in-process bus nobody listens to. Reported, as
the best of ``repeats`` runs of ``steps`` steps each (us per step): ``step_once``, MuJoCo's
``mj_step`` alone on the same model, the sim-host's own time (the difference), ``_measure``
(metrics) and one robot's ``_publish_robot``. Best-of: the machine's noise only adds time.

A harness (``quadflock.bench`` may import simhost).
"""
from __future__ import annotations

import os
import time

from ..common.config import robot_for
from ..common.keys import Keys
from ..common.transport import InprocBus, InprocTransport


def _best(fn, steps: int) -> float:
    t0 = time.perf_counter()
    for _ in range(steps):
        fn()
    return (time.perf_counter() - t0) / steps * 1e6


def run(steps: int = 2000, repeats: int = 3, seed: int = 0, agents: int = 2, obstacles: int = 20) -> dict:
    """us per step of the sim-host's parts, best of ``repeats`` (see the module doc)."""
    import mujoco  # noqa: PLC0415 - the bench's own import

    from ..ops.evaluate import THREAD_ENV
    from ..ops.scenario_gen import random_scenario
    from ..simhost.sim import SimHost, SimOptions

    os.environ.update(THREAD_ENV)
    scn = random_scenario(seed, agents=agents, obstacles=obstacles, terrain="blocks", max_height=0.05,
                          distance=2.0, controller="hocbf_dnmpc")
    sim = SimHost(scn, robot_for(scn), InprocTransport(InprocBus()), Keys("bench"),
                  SimOptions(mode="lockstep", record=False, wait_for_agents=False, lockstep_timeout_s=0.0))
    for _ in range(200):  # past the start-up
        sim.step_once()
    best: dict[str, float] = {}
    rid = sim.ids[0]
    for _ in range(repeats):
        t = sim.tick * sim.dt
        parts = {"step_once_us": lambda: sim.step_once(),
                 "mj_step_us": lambda: mujoco.mj_step(sim.model, sim.data),
                 "measure_us": lambda: sim._measure(t),
                 "publish_robot_us": lambda: sim._publish_robot(rid, sim._states[rid], t)}
        for name, fn in parts.items():
            best[name] = min(best.get(name, float("inf")), _best(fn, steps))
    best["own_us"] = best["step_once_us"] - best["mj_step_us"]
    return {"config": {"steps": steps, "repeats": repeats, "seed": seed, "agents": agents, "obstacles": obstacles},
            **{k: round(v, 2) for k, v in best.items()}}


__all__ = ["run"]
