"""The closed-loop WBC tick, replayed (issue 18 item 2): what one tick of the 1 kHz path costs on a
real episode's inputs, and whether a change to that path changed the episode.

``record`` runs one eval world in-process (``ops.inprocess.run_inprocess``, lockstep, not logged)
for ``seconds`` simulated seconds and keeps, for agent 1, every plan it was handed (the
``PlanPacket``), every tick's ``Measurement`` and the torques it answered, in order. ``replay``
builds that agent's controller afresh and answers the same ticks in the same order, each
``command()`` timed on the thread's CPU clock (``time.thread_time``: another process on the core
does not count), its torques compared bit for bit with the recorded ones.

The figure is the controller's own tick (plan interpolation, gait, swing legs, the WBC's model
update, QP refill and solve, torques), without the decode, the checks and the publish around it
(``bench loop`` has those). ``mismatched_ticks`` = 0 says the replayed path is the recorded one to
the last bit: a change meant to make the tick cheaper changes no eval row where it stays 0 (the
controller is deterministic given its inputs, and its outputs are all the episode sees of it).
``quadflock bench wbc --replay``.
"""
from __future__ import annotations

import copy
import time

import numpy as np

from ..common.config import RobotConfig

REPLAY_AGENT_INDEX = 0  # the scenario's first agent is recorded


class _Recorder:
    """Wraps one agent's controller: forwards everything, keeps its plans and ticks in order."""

    def __init__(self, inner):
        self.__dict__["_inner"] = inner
        self.__dict__["events"] = []

    def plan(self, m, ctx=None):
        res = self._inner.plan(m, ctx)
        self.events.append(("plan", copy.deepcopy(self._inner.packet)))
        return res

    def command(self, m):
        out = self._inner.command(m)
        self.events.append(("tick", copy.deepcopy(m), np.array(out.tau, dtype=float)))
        return out

    def __getattr__(self, name):
        return getattr(self._inner, name)

    def __setattr__(self, name, value):
        setattr(self._inner, name, value)


def record(scenario, robot: RobotConfig, seconds: float) -> list[tuple]:
    """The first agent's ("plan", PlanPacket) and ("tick", Measurement, tau) events over ``seconds``
    simulated seconds of ``scenario`` (a locomotion controller's)."""
    from ..ops.inprocess import run_inprocess

    scn = scenario.model_copy(update={"duration_s": float(seconds)})
    aid = scn.agents[REPLAY_AGENT_INDEX].id
    rec: list[_Recorder] = []

    def wrap(core) -> None:
        if core.id == aid:
            if not hasattr(core.controller, "take_plan"):
                raise ValueError(f"bench wbc --replay: controller {scn.controller!r} has no WBC to replay")
            core.controller = _Recorder(core.controller)
            rec.append(core.controller)

    run_inprocess(scn, robot, None, record=False, core_hook=wrap)
    return rec[0].events


def replay(scenario, robot: RobotConfig, events: list[tuple]) -> dict:
    """Answer the recorded ticks with a fresh controller of the first agent: per tick, its CPU time
    (ms) and whether its torques equal the recorded ones bit for bit; the WBC's own phase split
    (wall ms, ``WbcOutput.phases_s``: model update, QP build, solve + torques) of every solved tick."""
    from ..agent.main import make_core
    from ..ops.inprocess import plan_for

    path = plan_for(scenario, robot) if any(a.goal is not None and a.velocity_reference is None
                                            for a in scenario.agents) else None
    ctl = make_core(scenario.agents[REPLAY_AGENT_INDEX].id, scenario, robot, plan=path).controller
    cpu, phases, bad, first_bad = [], [], 0, None
    clock = time.thread_time
    for ev in events:
        if ev[0] == "plan":
            ctl.take_plan(ev[1])
            continue
        _, m, tau = ev
        last = ctl.wbc.last
        t0 = clock()
        out = ctl.command(m)
        cpu.append(clock() - t0)
        if ctl.wbc.last is not last and ctl.wbc.last.ok:
            phases.append(ctl.wbc.last.phases_s)
        if not np.array_equal(out.tau, tau):
            bad += 1
            first_bad = int(m.tick) if first_bad is None else first_bad
    ms = np.asarray(cpu) * 1e3
    ph = np.asarray(phases) * 1e3 if phases else np.zeros((0, 3))
    return {"ticks": len(ms), "mismatched_ticks": bad, "first_mismatch_tick": first_bad,
            "cpu_ms": _stats(ms),
            "wbc_phases_ms_median": {k: float(np.median(ph[:, i])) if len(ph) else None
                                     for i, k in enumerate(("model_update", "qp_build", "solve_and_torques"))}}


def run(scenario, robot: RobotConfig, seconds: float = 6.0, repeats: int = 3,
        replay_robot: RobotConfig | None = None) -> dict:
    """Record ``seconds`` of ``scenario`` once, replay it ``repeats`` times (``replay_robot``: the
    controller's config for the replay, e.g. to see a changed gain break the check). The report's
    ``cpu_ms`` is the replay with the smallest median (the least disturbed by the machine)."""
    if repeats < 1:
        raise ValueError(f"bench wbc --replay: --repeats must be >= 1, got {repeats}")
    t0 = time.perf_counter()
    events = record(scenario, robot, seconds)
    rec_s = time.perf_counter() - t0
    runs = [replay(scenario, replay_robot or robot, events) for _ in range(repeats)]
    best = min(runs, key=lambda r: r["cpu_ms"]["median"])
    return {"scenario": scenario.name, "controller": scenario.controller, "seconds": float(seconds),
            "plans": sum(1 for e in events if e[0] == "plan"), "record_wall_s": rec_s,
            "ticks": best["ticks"], "mismatched_ticks": max(r["mismatched_ticks"] for r in runs),
            "first_mismatch_tick": next((r["first_mismatch_tick"] for r in runs if r["mismatched_ticks"]), None),
            "cpu_ms": best["cpu_ms"], "cpu_ms_median_per_repeat": [r["cpu_ms"]["median"] for r in runs],
            "wbc_phases_ms_median": best["wbc_phases_ms_median"]}


def _stats(ms: np.ndarray) -> dict[str, float]:
    """bench/nmpc.py's median / p95 / p99 / max / mean, NaN for no ticks."""
    from .nmpc import _stats as stats

    return stats(ms) if len(ms) else dict.fromkeys(("median", "p95", "p99", "max", "mean"), float("nan"))
