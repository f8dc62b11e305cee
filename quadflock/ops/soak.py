"""``quadflock bench soak``: many agents in lockstep over Zenoh for minutes of simulated time,
with network faults injected periodically, watching every process's resources.

Each process of the run (the sim-host, every agent and each agent's NMPC child) is sampled
with psutil every ``sample_s`` wall seconds: resident memory, threads, open file
descriptors. The figures: per process, RSS, threads and fds at the first sample after the
warm-up and at the last one, and RSS growth per simulated minute; the run's exit codes,
missed ticks and rejected messages from summary.json. A leak shows as growth that does not
level off; a process that does not exit cleanly as a non-zero code.
"""
from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import psutil
import yaml
from rich.console import Console
from rich.table import Table

from ..agent.consensus import lj_equilibrium
from ..common.config import ScenarioConfig, load_robot, parse
from .procs import stack_processes

console = Console()


def soak_spacing_m(robot: str = "a1") -> float:
    """The soak row's spacing: the Lennard-Jones equilibrium 2^(1/6) sigma (0.954 m for the A1), where
    the consensus term pulls no robot of the row sideways. (At 1.2 m, the spacing up to session 4,
    the LJ drew a row of four together: the robots trotted sideways at 0.5-1.2 m/s and all four fell
    within 2.5 s, after which every fallen robot's WBC spent 35-140 ms per tick in failing QPs; the
    soak then measured a pile of fallen robots at 0.024 simulated s per wall s.)"""
    return round(lj_equilibrium(load_robot(robot).consensus.sigma), 3)


def soak_scenario(agents: int, duration_s: float, controller: str = "hocbf_dnmpc", spacing_m: float | None = None,
                  fault_every_s: float = 60.0, drop_plan: float = 0.05, delay_ms: float = 20.0,
                  seed: int = 0) -> ScenarioConfig:
    """``agents`` A1s standing in a row ``spacing_m`` apart (default ``soak_spacing_m()``; each NMPC
    solving its HOCBF problem against its neighbours every 10 ms, OSDCP between them); on top of
    ``drop_plan`` of the plans dropped and ``delay_ms`` added, every ``fault_every_s`` one agent in
    turn is cut off from the network for one second (partition)."""
    if spacing_m is None:
        spacing_m = soak_spacing_m()
    rows = [{"id": i + 1, "start": [0.0, spacing_m * (i - (agents - 1) / 2), 0.0],
             "velocity_reference": [0.0, 0.0]} for i in range(agents)]
    partitions = []
    t, k = fault_every_s, 0
    while t + 1.0 < duration_s:
        partitions.append(f"agent:{k % agents + 1}@{t:.1f}..{t + 1.0:.1f}")
        t, k = t + fault_every_s, k + 1
    faults = {"drop": [f"plan:{100 * drop_plan:g}%"] if drop_plan > 0 else [],
              "delay": [f"plan:{delay_ms:g}ms"] if delay_ms > 0 else [], "partition": partitions}
    return parse({"name": f"soak-{agents}", "seed": seed, "duration_s": duration_s, "terrain": {"type": "flat"},
                  "agents": rows, "controller": controller, "faults": faults}, ScenarioConfig, "soak")


@dataclass
class ProcTrack:
    name: str
    pid: int
    samples: list[tuple[float, float, int, int]] = field(default_factory=list)  # (wall s, rss MiB, threads, fds)


class Sampler(threading.Thread):
    """Samples the run's processes (``procs.stack_processes``: the services and their children) until stopped."""

    def __init__(self, run_dir: Path, period_s: float):
        super().__init__(name="soak-sampler", daemon=True)
        self.run_dir, self.period_s = run_dir, period_s
        self.tracks: dict[int, ProcTrack] = {}
        self.stop = threading.Event()
        self.t0 = time.monotonic()

    def sample(self) -> None:
        now = time.monotonic() - self.t0
        for name, p in stack_processes(self.run_dir):
            try:
                with p.oneshot():
                    row = (now, p.memory_info().rss / 2**20, p.num_threads(), p.num_fds())
            except psutil.Error:
                continue
            self.tracks.setdefault(p.pid, ProcTrack(name, p.pid)).samples.append(row)

    def run(self) -> None:
        while not self.stop.wait(self.period_s):
            self.sample()


def _figures(tracks: dict[int, ProcTrack], warmup_s: float, sim_per_wall: float) -> list[dict]:
    out = []
    for tr in tracks.values():
        s = [r for r in tr.samples if r[0] >= warmup_s] or tr.samples
        if len(s) < 2:
            continue
        (t0, rss0, th0, fd0), (t1, rss1, th1, fd1) = s[0], s[-1]
        sim_min = max((t1 - t0) * sim_per_wall / 60.0, 1e-9)
        out.append({"process": tr.name, "pid": tr.pid, "samples": len(s),
                    "rss_mib": [round(rss0, 1), round(rss1, 1)], "rss_max_mib": round(max(r[1] for r in s), 1),
                    "rss_growth_mib_per_sim_min": round((rss1 - rss0) / sim_min, 3),
                    "threads": [th0, th1], "fds": [fd0, fd1]})
    return sorted(out, key=lambda r: r["process"])


def soak(agents: int, duration_s: float, out_dir: Path, *, controller: str = "hocbf_dnmpc", sample_s: float = 5.0,
         warmup_s: float = 30.0, fault_every_s: float = 60.0, drop_plan: float = 0.05, delay_ms: float = 20.0,
         record: bool = True, spacing_m: float | None = None, progress: bool = True) -> dict:
    from .compose import generated_compose
    from .launcher import Launcher

    spacing_m = soak_spacing_m() if spacing_m is None else spacing_m
    scn = soak_scenario(agents, duration_s, controller, spacing_m, fault_every_s=fault_every_s, drop_plan=drop_plan,
                        delay_ms=delay_ms)
    compose = generated_compose(scn, "lockstep")
    d = compose.model_dump()
    for s in d["services"].values():  # each agent's NMPC in its child, as deployed (realtime), under the watch
        if s["role"] == "agent":
            s["args"] = [*s["args"], "--nmpc-process"]
    if not record:
        d["services"]["simhost"]["args"] = ["--no-record"]
    compose = parse(d, type(compose), "soak")
    run_dir = Path(out_dir) / "run"
    launcher = Launcher(compose, scn, compose_text=yaml.safe_dump(compose.model_dump(), sort_keys=False),
                        scenario_text=yaml.safe_dump(scn.model_dump(), sort_keys=False), out_dir=run_dir, quiet=True)
    sampler = Sampler(run_dir, sample_s)
    sampler.start()
    from .progress import ZenohClockProgress

    t0 = time.monotonic()
    with ZenohClockProgress(f"soak ({agents} agents)", duration_s, compose.team, enabled=progress):
        code = launcher.up()
    wall = time.monotonic() - t0
    sampler.stop.set()
    sampler.join()
    summary = json.loads((run_dir / "summary.json").read_text()) if (run_dir / "summary.json").exists() else {}
    run = json.loads((run_dir / "run.json").read_text()) if (run_dir / "run.json").exists() else {}
    sim_per_wall = float(summary.get("sim_seconds_per_wall_second") or 0.0) or duration_s / max(wall, 1e-9)
    res = {"agents": agents, "controller": controller, "sim_s": summary.get("sim_time_s"), "wall_s": round(wall, 1),
           "sim_seconds_per_wall_second": sim_per_wall, "exit_code": code,
           "service_exit_codes": {n: s.get("exit_code") for n, s in run.get("services", {}).items()},
           "spacing_m": spacing_m, "success": summary.get("success"),
           "falls": sorted(i for i, a in (summary.get("agents") or {}).items() if a.get("fell")),
           "contacts": len(summary.get("collisions") or []),
           "min_robot_robot_distance_m": summary.get("min_robot_robot_distance_m"), "deadline_misses": summary.get("deadline_misses"),
           "missed_tick_share": (summary.get("deadline_misses") or 0) / max(1000 * duration_s * agents, 1),
           "rejected_messages": summary.get("rejected_messages"), "faults": scn.faults.model_dump() if scn.faults else None,
           "processes": _figures(sampler.tracks, warmup_s, sim_per_wall)}
    (Path(out_dir) / "soak.json").write_text(json.dumps(res, indent=1))
    table = Table(title=f"soak: {agents} agents ({controller}), {duration_s:.0f} simulated s over Zenoh, lockstep")
    for c in ("process", "RSS MiB start→end", "MiB / sim min", "threads", "fds"):
        table.add_column(c, justify="right")
    for p in res["processes"]:
        table.add_row(p["process"], f"{p['rss_mib'][0]:.0f} → {p['rss_mib'][1]:.0f}",
                      f"{p['rss_growth_mib_per_sim_min']:+.2f}", f"{p['threads'][0]} → {p['threads'][1]}",
                      f"{p['fds'][0]} → {p['fds'][1]}")
    console.print(table)
    console.print(json.dumps({k: v for k, v in res.items() if k != "processes"}))
    return res
