"""``quadflock bench episode``: where an eval episode's time goes, from a profile.

One Monte-Carlo episode (``scenario_gen.random_scenario``, in-process lockstep: the sim-host and
every agent in this one thread) under ``cProfile``; each function's own time (``tottime``) is
put in the component whose code it is:

- ``physics``: MuJoCo (``mj_step`` and friends) and the sim-host's own Python (contacts, metrics,
  the scene);
- ``wbc``: the 1 kHz whole-body QP and what feeds it (proxsuite, Pinocchio, the WBC tasks, gait,
  swing legs, footholds, the state estimate);
- ``nmpc``: the 100 Hz NMPC (CasADi and its solvers, the HOCBF / LJ / OSDCP inputs, the
  reference and the right-hand rule);
- ``transport``: the in-process bus, CDR encoding and decoding, keys;
- ``recorder``: MCAP writing (off unless ``--record``);
- ``planner``: the A* + potential-field reference, once at the start;
- ``other``: code of none of these (the standard library, NumPy, the launcher).

A function of none of them (a NumPy call, ``pathlib``) is charged to its callers' components, in
proportion to the time each caller spent in it (recursively: a helper's helper goes where the
helper's caller is); only what no component calls stays ``other``. The profiler's own overhead
inflates Python-heavy parts more than C-heavy ones: read the shares as an order, not as the
unprofiled split.
"""
from __future__ import annotations

import cProfile
import pstats
import time
from typing import Any

COMPONENTS = ("physics", "wbc", "nmpc", "transport", "recorder", "planner", "other")

# (component, substrings of a function's file path or, for builtins, of its name), first match wins
_RULES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("recorder", ("simhost/recorder", "/mcap", "mcap_ros2")),
    ("physics", ("mujoco", "/simhost/")),
    ("nmpc", ("casadi", "agent/nmpc", "agent/lip_nmpc", "agent/cbf", "agent/consensus", "agent/srb",
              "agent/osdcp", "agent/reference", "agent/deadlock", "agent/command")),
    ("wbc", ("proxsuite", "pinocchio", "agent/wbc", "agent/locomotion", "agent/gait", "agent/swing",
             "agent/footsteps", "agent/state", "agent/stand", "agent/controller", "agent/runtime")),
    ("transport", ("common/transport", "common/msgs", "common/keys", "common/faults", "rosbags")),
    ("planner", ("/planner/",)),
)


def component_of(path: str, name: str) -> str:
    """The component a profiled function belongs to (``path``: its file, ``~`` for builtins)."""
    key = (name if path == "~" else path).replace("\\", "/")
    for comp, marks in _RULES:
        if any(m in key for m in marks):
            return comp
    return "other"


def charge(stats: dict, fn: tuple, _memo: dict | None = None, _active: frozenset = frozenset()) -> dict[str, float]:
    """Which components pay for ``fn``'s own time, as shares summing to 1: its own component, or for
    code of none (``other``) its callers' in proportion to the time it spent under each. ``stats``:
    ``pstats.Stats.stats``. Recursion through a cycle of such helpers stops at ``other``."""
    memo = {} if _memo is None else _memo
    if fn in memo:
        return memo[fn]
    own = component_of(fn[0], fn[2])
    if own != "other" or fn in _active:
        return {own: 1.0}
    callers = stats.get(fn, (0, 0, 0.0, 0.0, {}))[4]
    total = sum(v[2] for v in callers.values())
    if not callers or total <= 0.0:
        out = {"other": 1.0}
    else:
        out: dict[str, float] = {}
        for caller, v in callers.items():
            for comp, share in charge(stats, caller, memo, _active | {fn}).items():
                out[comp] = out.get(comp, 0.0) + share * v[2] / total
    if not _active:
        memo[fn] = out
    return out


def profile_episode(seed: int = 0, controller: str = "hocbf_dnmpc", agents: int = 2, obstacles: int = 20,
                    distance: float = 10.0, terrain: str = "blocks", max_height: float = 0.05,
                    progress: bool = False) -> dict[str, Any]:
    """Run the episode of ``seed`` under cProfile; its row's facts and the time per component."""
    import os

    from ..common.config import robot_for
    from .evaluate import THREAD_ENV
    from .inprocess import run_inprocess
    from .scenario_gen import random_scenario

    os.environ.update(THREAD_ENV)
    scn = random_scenario(seed, agents=agents, obstacles=obstacles, terrain=terrain, max_height=max_height,  # type: ignore[arg-type]
                          distance=distance, controller=controller)
    from ..common.keys import Keys
    from ..common.transport import InprocBus, InprocTransport
    from .progress import SimProgress

    bus = InprocBus()
    prof = cProfile.Profile()
    with SimProgress(f"episode seed {seed}", scn.duration_s, enabled=progress) as bar:
        if progress:  # run_inprocess's team: its clock on the bus feeds the bar (a few us per 10 ms tick)
            InprocTransport(bus).subscribe(Keys("inproc").clock, bar.on_clock)
        t0 = time.perf_counter()
        prof.enable()
        summary = run_inprocess(scn, robot_for(scn), None, record=False, bus=bus, stop_when_decided=True)
        prof.disable()
        wall = time.perf_counter() - t0
    stats = pstats.Stats(prof).stats  # type: ignore[attr-defined]
    by = dict.fromkeys(COMPONENTS, 0.0)
    top: dict[str, list[tuple[float, str]]] = {c: [] for c in COMPONENTS}
    memo: dict = {}  # charge() of every function resolved so far: each caller chain is walked once
    for fn, (_cc, _nc, tottime, _ct, _callers) in stats.items():
        path, line, name = fn
        label = name if path == "~" else f"{path.rsplit('/', 1)[-1]}:{line}({name})"
        for comp, share in charge(stats, fn, memo).items():
            by[comp] += tottime * share
            top[comp].append((tottime * share, label))
    total = sum(by.values()) or 1.0
    return {"seed": seed, "controller": controller, "agents": agents, "obstacles": obstacles, "distance_m": distance,
            "success": bool(summary.get("success")), "sim_time_s": summary.get("sim_time_s"),
            "wall_s_profiled": wall, "profiled_s": total,
            "components": {c: {"s": by[c], "share": by[c] / total,
                               "top": [f"{n} {t:.2f}s" for t, n in sorted(top[c], reverse=True)[:3]]}
                           for c in COMPONENTS}}


__all__ = ["profile_episode", "component_of", "charge", "COMPONENTS"]
