"""``quadflock report RUN_DIR``: the paper's Figs. 5 and 6 from a run's own log, and a page.

Reads ``RUN_DIR/log.mcap`` (a log cut off by a killed process as far as it is complete),
``summary.json`` and ``scenario.yaml``; writes PNGs (matplotlib, Agg) and ``report.md``
embedding them beside the summary table:

* ``velocity.png``: COM velocity vx, vy measured (odom) vs the NMPC's x*_1 (Fig. 5 a-b);
* ``grf.png``: the NMPC's vertical GRFs, Plan.u[0] z per leg (Fig. 5 c);
* ``distances.png`` (more than one robot, or obstacles): inter-agent distances with d_th,
  and per robot min h with h = 0 (Fig. 6 d);
* ``timing.png``: NMPC solve time per step against its 10 ms budget, WBC tick time
  (AgentStatus running median / p99 / max) against 1 ms, deadline misses;
* ``topdown.png``: the robots' paths seen from above, the obstacles with their safe-set
  boundaries d_th + r, and the closest robot-robot approach with a d_th circle;
* ``consensus.png`` (a run whose consensus term is on): AgentStatus.consensus_cost, the
  consensus term of eq. 15 on each robot's newest plan, over time (Fig. 6 c).

Legends sit outside the axes.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..common import msgs
from ..common.a1 import LEGS
from ..common.config import ConfigError
from ..viz.dashboard import NMPC_BUDGET_MS, WBC_BUDGET_MS, Scene, barrier_h
from . import logs
from .replay import find_scenario


@dataclass
class RunData:
    odom: dict[int, dict[str, np.ndarray]]
    plans: dict[int, dict[str, np.ndarray]]  # t, v_ref (n, 2), fz (n, 4), solve_ms
    status: dict[int, dict[str, np.ndarray]]  # t, wbc median/p99/max, deadline_misses
    obstacles_xy: np.ndarray
    d_th: float
    stats: logs.LogReadStats
    summary: dict = field(default_factory=dict)
    scenario: str | None = None
    commanded: dict[int, callable] = field(default_factory=dict)  # t (array) -> (n, 2) commanded v_xy
    obstacles_r: np.ndarray = field(default_factory=lambda: np.zeros(0))  # radius per obstacle (0: unknown)


def load_run(run_dir: Path) -> RunData:
    log = run_dir / "log.mcap"
    if not log.exists():
        raise ConfigError(f"report: {log}: no such file")
    stats = logs.LogReadStats()
    for _ in logs.iter_log(log, stats, ("/clock",)):  # how much of the log there is
        pass
    scn, robot = find_scenario(log)
    scene = Scene.from_scenario(scn, robot) if scn is not None else Scene(robot=robot)
    odom = logs.odom_tracks(log)
    plans = {}
    for i, ps in logs.plans(log).items():
        ps = [p for p in ps if p.horizon >= 1]
        x1 = np.array([p.x[12:24] for p in ps]).reshape(-1, 12)
        plans[i] = {"t": np.array([p.sim_time for p in ps]), "v_ref": x1[:, 3:5],
                    "fz": np.array([p.u[2:12:3] for p in ps]).reshape(-1, 4),
                    "solve_ms": np.array([p.solve_ms for p in ps])}
    status = {}
    for i, ss in logs.statuses(log).items():
        status[i] = {"t": np.array([s.sim_time for s in ss]),
                     "median": np.array([s.wbc_tick_ms.median for s in ss]),
                     "p99": np.array([s.wbc_tick_ms.p99 for s in ss]),
                     "max": np.array([s.wbc_tick_ms.max for s in ss]),
                     "misses": np.array([s.deadline_misses for s in ss], float),
                     "consensus": np.array([float(getattr(s, "consensus_cost", 0.0)) for s in ss])}
    obstacles = scene.obstacles_true[:, :2]
    radii = scene.obstacles_true[:, 2]
    if not len(obstacles):  # no scenario: the perceived ones from the log
        for _topic, _t, data in logs.iter_samples(log, "/obstacles"):
            m = msgs.decode(data, "Obstacles")
            obstacles = np.c_[m.x, m.y]
            radii = np.asarray(m.radius, float).reshape(-1)
    summary_path = run_dir / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    commanded = {a.id: _commanded(a) for a in scn.agents if a.velocity_reference is not None} if scn else {}
    return RunData(odom, plans, status, obstacles, scene.d_th, stats, summary, scn.name if scn else None, commanded,
                   np.resize(radii, len(obstacles)) if len(radii) else np.zeros(len(obstacles)))


def _commanded(agent):
    """The scenario's velocity command as the agent ramps it (``agent.command``: trapezoidal start
    and stop at ``accel``, from ``command_start_s``, stopping at the goal's projection), without
    the lead limits that slide it after a push."""
    from ..agent.command import CommandReference, trapezoid

    c = CommandReference.from_agent(agent, height=0.0)
    speed = float(np.hypot(*c.v_world))
    u = c.v_world / speed if speed > 0 else np.zeros(2)
    start = np.asarray(agent.start[:2], float)
    dist = np.inf if c.goal is None else max(float((c.goal - start) @ u), 0.0)

    def at(t: np.ndarray) -> np.ndarray:
        s = np.array([trapezoid(dist, speed, c.accel, tk - c.t_start)[1] if tk >= c.t_start else 0.0 for tk in t])
        return s[:, None] * u[None, :]

    return at


def team_distances(odom: dict[int, dict[str, np.ndarray]], obstacles_xy: np.ndarray, d_th: float):
    """On the ticks every robot has: t, {(i, j): distance}, {i: min h} (xy, summary.json's h)."""
    ids = sorted(odom)
    ticks = None
    for i in ids:
        k = np.round(odom[i]["t"] * 1000).astype(np.int64)
        ticks = k if ticks is None else np.intersect1d(ticks, k)
    if ticks is None or not len(ticks):
        return np.zeros(0), {}, {}
    xy = {}
    for i in ids:
        k = np.round(odom[i]["t"] * 1000).astype(np.int64)
        xy[i] = odom[i]["pos"][np.searchsorted(k, ticks), :2]
    dist = {(a, b): np.linalg.norm(xy[a] - xy[b], axis=1) for n, a in enumerate(ids) for b in ids[n + 1:]}
    h = {}
    for i in ids:
        others = np.stack([xy[j] for j in ids if j != i], axis=1) if len(ids) > 1 else np.zeros((len(ticks), 0, 2))
        h[i] = np.array([barrier_h(xy[i][k], others[k], obstacles_xy, d_th) for k in range(len(ticks))])
    return ticks / 1000.0, dist, h


_LEGEND = dict(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=8)  # outside the data


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def fig_velocity(d: RunData, path: Path) -> None:
    plt = _plt()
    ids = sorted(set(d.odom) | set(d.plans))
    fig, axes = plt.subplots(max(len(ids), 1), 2, figsize=(11, 2.6 * max(len(ids), 1)), squeeze=False, sharex=True)
    if not ids:
        axes[0, 0].set_title("no odometry in the log")
    for r, i in enumerate(ids):
        for c, (axis, name) in enumerate(((0, "v_x"), (1, "v_y"))):
            ax = axes[r, c]
            if i in d.odom:
                ax.plot(d.odom[i]["t"], d.odom[i]["vel"][:, axis], lw=0.8, label="measured (odom)")
            if i in d.plans:
                ax.plot(d.plans[i]["t"], d.plans[i]["v_ref"][:, axis], "--", lw=1.0, label="NMPC x*_1")
            if i in d.commanded and i in d.plans:
                ax.plot(d.plans[i]["t"], d.commanded[i](d.plans[i]["t"])[:, axis], "k:", lw=1.2,
                        label="commanded (scenario)")
            ax.set_ylabel(f"robot {i}: ${name}$ (m/s)")
            ax.grid(alpha=0.3)
            ax.legend(**_LEGEND)
    for ax in axes[-1]:
        ax.set_xlabel("sim time (s)")
    fig.suptitle("COM velocity tracking (paper Fig. 5 a-b)")
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def fig_grf(d: RunData, path: Path) -> None:
    plt = _plt()
    ids = sorted(d.plans)
    fig, axes = plt.subplots(max(len(ids), 1), 1, figsize=(11, 2.6 * max(len(ids), 1)), squeeze=False, sharex=True)
    for r, i in enumerate(ids):
        ax = axes[r, 0]
        for k, leg in enumerate(LEGS):
            ax.plot(d.plans[i]["t"], d.plans[i]["fz"][:, k], lw=0.8, label=leg)
        ax.set_ylabel(f"robot {i}: $f_z$ (N)")
        ax.grid(alpha=0.3)
        ax.legend(**_LEGEND)
    axes[-1, 0].set_xlabel("sim time (s)")
    fig.suptitle("NMPC vertical ground reaction forces, u*_0 (paper Fig. 5 c)")
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def fig_distances(d: RunData, path: Path) -> bool:
    t, dist, h = team_distances(d.odom, d.obstacles_xy, d.d_th)
    if not len(t) or (len(d.odom) < 2 and not len(d.obstacles_xy)):
        return False
    plt = _plt()
    rows = 2 if dist else 1
    fig, axes = plt.subplots(rows, 1, figsize=(11, 3.0 * rows), squeeze=False, sharex=True)
    r = 0
    if dist:
        ax = axes[0, 0]
        for (a, b), v in dist.items():
            ax.plot(t, v, lw=0.9, label=f"robot {a} - robot {b}")
        ax.axhline(d.d_th, color="k", ls="--", lw=1, label=f"d_th = {d.d_th:g} m")
        ax.set_ylabel("distance (m)")
        ax.grid(alpha=0.3)
        ax.legend(**_LEGEND)
        r = 1
    ax = axes[r, 0]
    for i, v in h.items():
        ax.plot(t, v, lw=0.9, label=f"robot {i}")
    ax.axhline(0.0, color="k", ls="--", lw=1, label="h = 0")
    ax.set_ylabel("min h (m)")
    ax.set_xlabel("sim time (s)")
    ax.grid(alpha=0.3)
    ax.legend(**_LEGEND)
    fig.suptitle("Inter-agent distances and the barrier h (paper Fig. 6 d)")
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return True


def closest_approach(t: np.ndarray, dist: dict) -> tuple[float, int, int, float] | None:
    """(t, i, j, distance) of the smallest robot-robot distance over the run."""
    if not dist or not len(t):
        return None
    (a, b), v = min(dist.items(), key=lambda kv: float(np.min(kv[1])))
    k = int(np.argmin(v))
    return float(t[k]), a, b, float(v[k])


def fig_topdown(d: RunData, path: Path) -> bool:
    """Paths from above; each obstacle and its safe-set boundary d_th + r; at the closest approach
    the two robots, the segment between them and a d_th circle around each."""
    if not d.odom:
        return False
    plt = _plt()
    from matplotlib.patches import Circle

    fig, ax = plt.subplots(figsize=(8, 6))
    colours = {}
    for i in sorted(d.odom):
        xy = d.odom[i]["pos"][:, :2]
        (line,) = ax.plot(xy[:, 0], xy[:, 1], lw=1.2, label=f"robot {i}")
        colours[i] = line.get_color()
        ax.plot(*xy[0], "o", color=colours[i], ms=5)
        ax.plot(*xy[-1], "s", color=colours[i], ms=5)
    for n, ((x, y), r) in enumerate(zip(d.obstacles_xy, d.obstacles_r)):
        ax.add_patch(Circle((x, y), max(r, 0.02), color="0.35", label="obstacle" if n == 0 else None))
        ax.add_patch(Circle((x, y), r + d.d_th, fill=False, ls="--", lw=0.9, color="0.35",
                            label="d_th + r (safe-set boundary)" if n == 0 else None))
    t, dist, _h = team_distances(d.odom, d.obstacles_xy, d.d_th)
    ca = closest_approach(t, dist)
    if ca is not None:
        tc, a, b, dc = ca
        p = {}
        for i in (a, b):
            k = int(np.argmin(np.abs(d.odom[i]["t"] - tc)))
            p[i] = d.odom[i]["pos"][k, :2]
            ax.add_patch(Circle(p[i], d.d_th, fill=False, lw=1.0, color=colours[i],
                                label=f"d_th = {d.d_th:g} m at t = {tc:.2f} s" if i == a else None))
            ax.plot(*p[i], "x", color=colours[i], ms=8, mew=2)
        ax.plot([p[a][0], p[b][0]], [p[a][1], p[b][1]], "k-", lw=0.8,
                label=f"closest approach {dc:.3f} m (robots {a}, {b})")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(alpha=0.3)
    ax.legend(**_LEGEND)
    ax.set_title("Paths from above (start o, end s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return True


def fig_consensus(d: RunData, path: Path) -> bool:
    """AgentStatus.consensus_cost over time per robot (paper Fig. 6 c); False when it is zero throughout."""
    series = {i: s for i, s in d.status.items() if len(s["t"]) and np.any(s["consensus"] != 0)}
    if not series:
        return False
    plt = _plt()
    fig, ax = plt.subplots(figsize=(11, 3.2))
    for i, s in sorted(series.items()):
        ax.plot(s["t"], s["consensus"], lw=1.0, label=f"robot {i}")
    ax.set_xlabel("sim time (s)")
    ax.set_ylabel("consensus cost w sum U")
    ax.grid(alpha=0.3)
    ax.legend(**_LEGEND)
    fig.suptitle("Consensus cost over time (paper Fig. 6 c)")
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return True


def fig_timing(d: RunData, path: Path) -> None:
    plt = _plt()
    ids = sorted(set(d.plans) | set(d.status))
    fig, axes = plt.subplots(max(len(ids), 1), 3, figsize=(13, 2.6 * max(len(ids), 1)), squeeze=False, sharex=True)
    for r, i in enumerate(ids):
        ax = axes[r, 0]
        if i in d.plans:
            ax.plot(d.plans[i]["t"], d.plans[i]["solve_ms"], ".", ms=2, label="solve")
        ax.axhline(NMPC_BUDGET_MS, color="r", ls="--", lw=1, label=f"budget {NMPC_BUDGET_MS:g} ms")
        ax.set_ylabel(f"robot {i}: NMPC (ms)")
        ax.legend(**_LEGEND)
        ax = axes[r, 1]
        if i in d.status:
            s = d.status[i]
            for k in ("median", "p99", "max"):
                ax.plot(s["t"], s[k], lw=0.9, label=k)
        ax.axhline(WBC_BUDGET_MS, color="r", ls="--", lw=1, label=f"budget {WBC_BUDGET_MS:g} ms")
        ax.set_yscale("log")
        ax.set_ylabel("WBC tick (ms, running)")
        ax.legend(**_LEGEND)
        ax = axes[r, 2]
        if i in d.status:
            ax.step(d.status[i]["t"], d.status[i]["misses"], where="post")
        ax.set_ylabel("deadline misses")
        for ax in axes[r]:
            ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("sim time (s)")
    fig.suptitle("Solve and tick times against their budgets")
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, dict) and {"median", "p99"} <= set(v):
        return " / ".join(f"{v.get(k, float('nan')):.3g}" for k in ("median", "p95", "p99", "max")) + " (median/p95/p99/max)"
    if v is None:
        return "-"
    return str(v)


def _summary_md(summary: dict) -> list[str]:
    if not summary:
        return ["(no summary.json)"]
    out = ["| key | value |", "|---|---|"]
    for k, v in summary.items():
        if k in ("agents", "collisions", "rejected_messages", "processes"):
            continue
        out.append(f"| {k} | {_fmt(v)} |")
    procs = summary.get("processes") or {}
    if procs:
        cols = ["pid", "exit_code", "restarts", "signal"]
        out += ["", "| process | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
        for name, p in procs.items():
            out.append(f"| {name} | " + " | ".join(_fmt(p.get(c)) if isinstance(p, dict) else "-" for c in cols) + " |")
    agents = summary.get("agents") or {}
    if agents:
        cols = ["reached", "fell", "distance_traveled_m", "deadline_misses", "nmpc_solve_ms", "wbc_tick_ms"]
        out += ["", "| agent | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
        for aid, a in agents.items():
            out.append(f"| {aid} | " + " | ".join(_fmt(a.get(c)) for c in cols) + " |")
    coll = summary.get("collisions") or []
    out += ["", f"Collisions: {len(coll)}" + (f" (first: {coll[0]})" if coll else "")]
    return out


def write_report(run_dir: Path, out: Path | None = None) -> Path:
    """Write the figures and ``report.md`` to ``out`` (default ``RUN_DIR/report``); return the page."""
    run_dir = Path(run_dir)
    out = Path(out) if out is not None else run_dir / "report"
    d = load_run(run_dir)  # before anything is written: a wrong folder leaves nothing behind
    out.mkdir(parents=True, exist_ok=True)
    figs = [("velocity.png", "COM velocity tracking (Fig. 5 a-b)")]
    fig_velocity(d, out / "velocity.png")
    if d.plans:
        fig_grf(d, out / "grf.png")
        figs.append(("grf.png", "NMPC vertical GRFs (Fig. 5 c)"))
    if fig_distances(d, out / "distances.png"):
        figs.append(("distances.png", "Inter-agent distances and min h (Fig. 6 d)"))
    if fig_topdown(d, out / "topdown.png"):
        figs.append(("topdown.png", "Paths from above, obstacles, d_th at the closest approach"))
    consensus = fig_consensus(d, out / "consensus.png")
    if consensus:
        figs.append(("consensus.png", "Consensus cost over time (Fig. 6 c)"))
    fig_timing(d, out / "timing.png")
    figs.append(("timing.png", "NMPC solve and WBC tick times"))
    lines = [f"# Run report: {d.summary.get('scenario') or d.scenario or run_dir.name}", "",
             f"Run folder `{run_dir}`; log: {d.stats.describe()}.", ""]
    if not d.stats.complete:
        lines += ["**The log was cut off** (the recorder did not finish it): the figures show what was recovered.", ""]
    lines += ["## Summary", ""] + _summary_md(d.summary) + [""]
    if d.status and not consensus:
        lines += ["Consensus cost: 0 throughout (the consensus term is off in this run, w = 0): no Fig. 6 c.", ""]
    for name, title in figs:
        lines += [f"## {title}", "", f"![{title}]({name})", ""]
    page = out / "report.md"
    page.write_text("\n".join(lines))
    if d.stats.corrupt_chunks:  # the page shows what could be read; the command still fails
        raise logs.LogCorrupt(f"report: {run_dir / 'log.mcap'}: {d.stats.describe()}; report written to {page}")
    return page
