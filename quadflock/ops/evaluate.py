"""``quadflock eval``: the paper's Monte-Carlo comparison (Sec. V-C, Fig. 7) on random worlds.

Episode ``k`` of controller ``c`` is the world ``random_scenario(seed + k, ...)`` run by ``c``
(the world does not depend on the controller). Episodes run in worker processes (a spawn
process pool, one single-threaded-BLAS episode per worker) or as Ray tasks, in-process
transport by default or, with ``zenoh``, as the full multi-process stack of ``quadflock run``.
The sim-host stops an episode once its result is decided (SimOptions.stop_when_decided).

Outputs, in ``out_dir``:

* ``results.jsonl``: one row per episode, appended and flushed as each ends. Rows already
  there are skipped on a rerun, so an interrupted eval continues where it stopped.
* ``summary.json``: per controller, success rate with a 95 % Wilson interval, failure reasons.
* ``success_vs_distance.png``: the paper's Fig. 7.
* ``eval.json``: the world parameters, the preset and the robot config overrides, the
  environments its rows ran in (``environments``: revision, versions, CPU; each row names its
  own by ``environment_id``, ops/provenance.py), and the
  deviations from the paper in force (``RobotConfig.paper_deviations``); a rerun with other
  ones is refused (one line).

``robot_overrides`` (``--set SECTION.FIELD=VALUE``) change the robot config of every episode,
as a scenario's ``robot_overrides`` do: e.g. ``--set deadlock.rule=none`` measures the
controllers without the right-hand rule. ``preset`` ``paper`` (``--preset paper``) first sets
every field of a1.yaml's ``paper:`` to the paper's value, for every controller (the baselines'
own ``baselines:`` values stay ours), except those that cannot run here (``NOT_RUNNABLE``: kept,
and recorded); ``--set`` applies on top. Both are part of what the folder holds.

Success, as the paper's: every agent reaches its goal (``distance`` away) without a robot-robot
or robot-obstacle collision and without losing gait stability. A fall is the sim-host's:
trunk height below ``safety.fall_min_height_m``, tilt beyond ``safety.fall_max_tilt_rad``, or
the trunk touching the ground. ``body-ground`` contacts (a calf or thigh brushing a block
while trotting on rough terrain) are counted in the row but are not a failure: the gait has
not been lost while the trunk stays up. A failure row names the first failure in time.

The paper's comparison (200 worlds x 3 controllers; hours on a 2-core machine, resumable)::

    quadflock eval --controllers hocbf_dnmpc,euclid_lip,wbc_cbf --episodes 200 --agents 2 \
        --obstacles 20 --workers 2 --seed 0 --out runs/eval-paper
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import sys
import time
import traceback
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

from ..simhost.metrics import ONSET_TILT_RAD, TOGETHER_M, fall_class
from . import provenance
from .procs import THREAD_ENV

FAILURES = ("robot-robot collision", "robot-obstacle collision", "fall", "timeout", "error")
LOCKSTEP_TIMEOUT_MS = 10_000.0  # --zenoh episodes (DESIGN.md "Time": results must not depend on the machine's speed)
RESULTS, SUMMARY, FIGURE, PARAMS = "results.jsonl", "summary.json", "success_vs_distance.png", "eval.json"
DIGEST = "SUMMARY.md"  # generated beside summary.json: the figures a reader wants first, in prose and a table
# fields of a row that measure the machine, not the episode (equal rows for equal seeds: all but these)
TIMING_FIELDS = ("nmpc_solve_ms", "wbc_tick_ms", "wall_time_s", "worker")


class EvalError(ValueError):
    """A bad eval argument or a results folder of another eval; the message is one line."""


def controller_names() -> tuple[str, ...]:
    """The controllers a scenario may name (the registry, common/controllers.py)."""
    from ..common import controllers

    return controllers.names()


@dataclass(frozen=True)
class EvalSpec:
    """What one eval's worlds and episodes are; ``eval.json`` keeps the world part."""

    controllers: tuple[str, ...] = ("hocbf_dnmpc",)
    episodes: int = 200
    agents: int = 2
    obstacles: int = 20
    seed: int = 0
    distance: float = 10.0
    terrain: str = "blocks"
    max_height: float = 0.05
    zenoh: bool = False
    record: bool = False
    robot_overrides: tuple[tuple[str, str, Any], ...] = ()  # (section, field, value): --set
    family: str = "team"  # ops/worlds.FAMILIES; folders from before families resume as "corridor"
    preset: str | None = None  # --preset (common/config.PRESETS): "paper"; None: a1.yaml as it is
    # --perception: "blind" (the paper's robots; the CLI's default) or "map" for every episode, set
    # after the preset and before --set; None: the robot config's (a1.yaml's perception.terrain)
    perception: str | None = None
    # --seeds: exactly these worlds (a sweep's failing seeds, rerun before and after a fix) instead of
    # seed .. seed + episodes - 1; None: the range
    seeds: tuple[int, ...] | None = None

    def seed_list(self) -> list[int]:
        """The worlds this eval runs: ``seeds``, or ``seed`` .. ``seed + episodes - 1``."""
        return list(self.seeds) if self.seeds is not None else [self.seed + k for k in range(self.episodes)]

    def overrides(self) -> dict[str, dict[str, Any]]:
        """``perception`` and ``robot_overrides`` as a scenario's ``robot_overrides`` ({section:
        {field: value}}; ``--set`` last)."""
        out: dict[str, dict[str, Any]] = {}
        if self.perception is not None:
            out["perception"] = {"terrain": self.perception}
        for section, field, value in self.robot_overrides:
            out.setdefault(section, {})[field] = value
        return out

    def world(self, robot=None) -> dict[str, Any]:
        """eval.json's world part: ``robot_overrides`` are ``--set``'s, ``perception`` the one in
        use (``--perception``, the preset's, ``--set``'s or a1.yaml's). ``robot``: ``self.robot()``
        when the caller has it already (each call otherwise loads a1.yaml)."""
        sets: dict[str, dict[str, Any]] = {}
        for section, field, value in self.robot_overrides:
            sets.setdefault(section, {})[field] = value
        return {"agents": self.agents, "obstacles": self.obstacles, "distance": self.distance,
                "terrain": self.terrain, "max_height": self.max_height, "zenoh": self.zenoh,
                "robot_overrides": sets, "family": self.family, "preset": self.preset,
                "perception": (robot or self.robot()).perception.terrain}

    def robot(self):
        """The robot config of every episode: a1, the preset's overrides, then ``--set``'s; a bad
        one is a ConfigError naming ``--preset`` or ``--set``."""
        from ..common.config import apply_robot_overrides, load_robot, preset_overrides

        robot = load_robot("a1")
        if self.preset is not None:
            robot = apply_robot_overrides(robot, preset_overrides(robot, self.preset)[0], f"--preset {self.preset}")
        return apply_robot_overrides(robot, self.overrides(), "--set")

    def robot_record(self, robot=None) -> dict[str, Any]:
        """What eval.json keeps of the robot config: the deviations from the paper in force
        ("section.field": [paper, in use]) and the preset's fields that cannot run as written."""
        from ..common.config import preset_overrides

        robot = robot or self.robot()
        kept = preset_overrides(robot, self.preset)[1] if self.preset is not None else {}
        return json.loads(json.dumps({"deviations": {k: list(v) for k, v in robot.paper_deviations().items()},
                                      "preset_not_runnable": kept}))

    def validate(self) -> None:
        known = controller_names()
        for c in self.controllers:
            if c not in known:
                raise EvalError(f"--controllers: unknown controller {c!r} (known: {', '.join(known)})")
        if not self.controllers:
            raise EvalError("--controllers: none given")
        if len(set(self.controllers)) != len(self.controllers):
            raise EvalError(f"--controllers: a name is repeated in {','.join(self.controllers)}")
        if self.episodes < 1:
            raise EvalError(f"--episodes: must be >= 1, got {self.episodes}")
        if not 1 <= self.agents <= 16:
            raise EvalError(f"--agents: must be 1..16, got {self.agents}")
        if self.obstacles < 0:
            raise EvalError(f"--obstacles: must be >= 0, got {self.obstacles}")
        if self.seed < 0:
            raise EvalError(f"--seed: must be >= 0, got {self.seed}")
        if self.seeds is not None and (not self.seeds or min(self.seeds) < 0 or len(set(self.seeds)) != len(self.seeds)):
            raise EvalError(f"--seeds: expected distinct seeds >= 0, got {','.join(map(str, self.seeds)) or 'none'}")
        if not (self.distance > 0 and math.isfinite(self.distance)):
            raise EvalError(f"--distance: must be a finite number > 0, got {self.distance}")
        from .worlds import FAMILIES

        if self.family not in FAMILIES:
            raise EvalError(f"--family: unknown {self.family!r} (known: {', '.join(FAMILIES)})")
        if self.perception not in (None, "blind", "map"):
            raise EvalError(f"--perception: unknown {self.perception!r} (known: blind, map)")
        if self.terrain not in ("flat", "blocks", "heightfield"):
            raise EvalError(f"--terrain: expected flat, blocks or heightfield, got {self.terrain!r}")
        if not 0 <= self.max_height <= 0.2:
            raise EvalError(f"--max-height: must be in [0, 0.2] m, got {self.max_height}")
        if self.robot_overrides or self.preset is not None:
            from ..common.config import ConfigError

            try:
                self.robot()
            except ConfigError as exc:
                raise EvalError(str(exc).splitlines()[0]) from None

    def jobs(self) -> list[tuple[int, str]]:
        """(seed, controller), controllers interleaved so running rates stay comparable."""
        return [(s, c) for s in self.seed_list() for c in self.controllers]


# --------------------------------------------------------------------------- one episode
def episode_dir(out_dir: str | Path, controller: str, seed: int) -> Path:
    return Path(out_dir) / "episodes" / f"{controller}-{seed}"


def _first_failure(summary: dict[str, Any]) -> tuple[str | None, str | None, float | None, dict | None]:
    """(reason, detail, time, the fall's context) of the earliest fall or robot-robot / robot-obstacle
    collision; the context (a fall's only): the fallen robot's id, ``fall_class`` and its onset
    (simhost/metrics.py ``RobotTrack.onset``: neighbours, obstacle, speed where its tilt began)."""
    events = []
    for i, a in summary["agents"].items():
        if a.get("fell"):
            onset = a.get("fall_onset")
            ctx = {"robot": int(i), "class": fall_class(onset), **(onset or {})}
            events.append((a.get("fell_at_s") or 0.0, "fall", f"robot {i}: {a.get('fall_reason')}", ctx))
    for c in summary.get("collisions", []):
        if c["kind"] in ("robot-robot", "robot-obstacle"):
            other = f"robot {c['b']}" if c["kind"] == "robot-robot" else f"obstacle {c['b']}"
            events.append((c["t"], f"{c['kind']} collision", f"robot {c['a']} hit {other}", None))
    if not events:
        return None, None, None, None
    t, reason, detail, ctx = min(events, key=lambda e: e[0])
    return reason, detail, t, ctx


def row_from_summary(seed: int, controller: str, spec: EvalSpec, summary: dict[str, Any], wall_s: float) -> dict[str, Any]:
    reason, detail, failed_at, fall_ctx = _first_failure(summary)
    agents = summary["agents"]
    if summary.get("success"):
        reason = detail = fall_ctx = None
    elif reason is None:
        died = [i for i, a in agents.items() if a.get("agent_died_at_s") is not None]
        missed = [i for i, a in agents.items() if a.get("reached") is False]
        if died or summary.get("failed_processes") or summary.get("interrupted") or not summary.get("completed"):
            reason = "error"
            detail = (f"agent {died[0]} died" if died else
                      f"processes failed: {summary.get('failed_processes')}" if summary.get("failed_processes") else
                      f"episode not completed: {summary.get('stop_reason') or summary.get('note')}")
        else:
            reason, detail = "timeout", f"robot(s) {', '.join(missed)} short of the goal after {summary['sim_time_s']} s"
    dist = {i: a["distance_traveled_m"] for i, a in agents.items()}
    prog = {i: a.get("progress_m") for i, a in agents.items()}
    return {
        "seed": seed, "controller": controller, "success": bool(summary.get("success")) and reason is None,
        "failure": reason, "failure_detail": detail, "failed_at_s": failed_at,
        "fall_context": fall_ctx,
        "agents": spec.agents, "obstacles": spec.obstacles, "distance_m": spec.distance,
        "transport": "zenoh" if spec.zenoh else "inprocess",
        "distance_traveled_m": dist, "min_distance_traveled_m": min(dist.values()),
        "progress_m": prog, "min_progress_m": min((p for p in prog.values() if p is not None), default=None),
        "reached": {i: a.get("reached") for i, a in agents.items()},
        "min_robot_robot_distance_m": summary.get("min_robot_robot_distance_m"),
        "min_robot_obstacle_distance_m": summary.get("min_robot_obstacle_distance_m"),
        "min_h": summary.get("min_h"),
        "d_th_m": summary.get("d_th_m"), "clear_of_d_th": summary.get("clear_of_d_th"),
        "family": spec.family,
        "interaction": {**(summary.get("reference_interaction") or {}), **(summary.get("interaction") or {})} or None,
        "body_ground_contacts": sum(1 for c in summary.get("collisions", []) if c["kind"] == "body-ground"),
        "deadline_misses": summary.get("deadline_misses"),
        "nmpc_accel_releases": summary.get("nmpc_accel_releases"),
        "nmpc_fallbacks": summary.get("nmpc_fallbacks"),
        # per robot with a fallback, the latest one's plan time and why (AgentStatus.nmpc_fallback_reason)
        "nmpc_fallback_reasons": {i: a["nmpc_fallback_reason"] for i, a in agents.items()
                                  if a.get("nmpc_fallbacks") and a.get("nmpc_fallback_reason")},
        "stop_reason": summary.get("stop_reason"),
        "sim_time_s": summary.get("sim_time_s"),
        "nmpc_solve_ms": summary.get("nmpc_solve_ms"), "wbc_tick_ms": summary.get("wbc_tick_ms"),
        "wall_time_s": round(wall_s, 3), "worker": os.getpid(),
    }


def error_row(seed: int, controller: str, spec: EvalSpec, detail: str, wall_s: float) -> dict[str, Any]:
    return {"seed": seed, "controller": controller, "success": False, "failure": "error", "failure_detail": detail,
            "failed_at_s": None, "fall_context": None, "agents": spec.agents, "obstacles": spec.obstacles, "distance_m": spec.distance,
            "transport": "zenoh" if spec.zenoh else "inprocess", "distance_traveled_m": {},
            "min_distance_traveled_m": None, "progress_m": {}, "min_progress_m": None, "reached": {},
            "min_robot_robot_distance_m": None, "min_robot_obstacle_distance_m": None, "min_h": None,
            "d_th_m": None, "clear_of_d_th": None,
            "body_ground_contacts": None, "deadline_misses": None, "nmpc_accel_releases": None,
            "nmpc_fallbacks": None, "nmpc_fallback_reasons": {},
            "stop_reason": None, "sim_time_s": None,
            "nmpc_solve_ms": None, "wbc_tick_ms": None, "wall_time_s": round(wall_s, 3), "worker": os.getpid()}


def _run_zenoh(scn, out: Path, record: bool) -> dict[str, Any]:
    """The episode as ``quadflock run`` runs it: planner, sim-host and agents as OS processes over Zenoh."""
    import yaml

    from ..common.config import parse
    from .compose import ComposeConfig
    from .compose import generated_compose
    from .launcher import PLAN_FILE, Launcher

    data = generated_compose(scn, "lockstep").model_dump()
    # lockstep waits for every answer: a loaded machine (two stacks per two cores) may answer a tick
    # later than the default 200 ms, and a miss reuses the last command, so the run would no longer
    # be the in-process one. A dead agent is seen by its liveliness token, not by this timeout.
    data["lockstep_timeout_ms"] = LOCKSTEP_TIMEOUT_MS
    sim = data["services"]["simhost"]  # one BLAS thread per service: run_episode's environment, via the launcher
    sim["args"] = [*sim["args"], "--stop-when-decided"]
    if not record:
        sim["args"] = [*sim["args"], "--no-record"]
    compose = parse(data, ComposeConfig, "<eval compose>")
    launcher = Launcher(compose, scn, compose_text=yaml.safe_dump(compose.model_dump(), sort_keys=False),
                        scenario_text=yaml.safe_dump(scn.model_dump(), sort_keys=False), out_dir=out, quiet=True)
    launcher.up()
    summary = json.loads((out / "summary.json").read_text())
    plan_path = out / PLAN_FILE
    if plan_path.exists():  # the planner service's plan: the same check as an in-process run's
        from ..common.config import obstacle_list, robot_for
        from ..common.planfile import load_plan
        from .interaction import reference_interaction

        summary["reference_interaction"] = reference_interaction(
            load_plan(plan_path), [[o.x, o.y] for o in obstacle_list(scn)], robot_for(scn).hocbf.d_th)
    return summary


def run_episode(seed: int, controller: str, spec: EvalSpec, out_dir: str | None) -> dict[str, Any]:
    """One episode's row; never raises for a failing episode (an exception is an ``error`` row).
    Runs in a worker process: stdout and stderr go to the episode's log (or nowhere)."""
    import tempfile

    os.environ.update(THREAD_ENV)
    t0 = time.monotonic()
    keep = spec.record and out_dir is not None
    ep = episode_dir(out_dir, controller, seed) if keep else Path(tempfile.mkdtemp(prefix=f"qf-eval-{controller}-{seed}-"))
    ep.mkdir(parents=True, exist_ok=True)
    sink = open(ep / "episode.log", "w") if keep else open(os.devnull, "w")
    try:
        with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
            try:
                return _episode(seed, controller, spec, ep, keep, t0)
            except Exception as exc:  # noqa: BLE001 - an episode's failure is a row, not the eval's end
                traceback.print_exc()
                return error_row(seed, controller, spec, f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}",
                                 time.monotonic() - t0)
    finally:
        sink.close()
        if not keep:
            import shutil

            shutil.rmtree(ep, ignore_errors=True)


def _episode(seed: int, controller: str, spec: EvalSpec, ep: Path, keep: bool, t0: float) -> dict[str, Any]:
    import logging

    from ..common.config import robot_for

    logging.getLogger().setLevel(logging.WARNING)
    scn = episode_scenario(seed, controller, spec)
    if spec.zenoh:
        summary = _run_zenoh(scn, ep, keep)
    else:
        from .inprocess import run_inprocess

        if keep:
            import yaml

            (ep / "scenario.yaml").write_text(yaml.safe_dump(scn.model_dump(), sort_keys=False))
        summary = run_inprocess(scn, robot_for(scn), ep if keep else None, record=keep, stop_when_decided=True)
    return row_from_summary(seed, controller, spec, summary, time.monotonic() - t0)


def episode_scenario(seed: int, controller: str, spec: EvalSpec):
    """The ScenarioConfig of episode (seed, controller): the seed's world, the controller, and
    the eval's preset, perception and robot config overrides."""
    from ..common.config import merge_overrides, with_preset
    from .worlds import world

    scn = world(spec.family, seed, agents=spec.agents, obstacles=spec.obstacles, terrain=spec.terrain,
                max_height=spec.max_height, distance=spec.distance, controller=controller)
    scn = with_preset(scn, spec.preset)
    if not spec.robot_overrides and spec.perception is None:
        return scn
    return scn.model_copy(update={"robot_overrides": merge_overrides(scn.robot_overrides, spec.overrides())})


def _job(args: tuple) -> dict[str, Any]:
    return run_episode(*args)


def _worker_init() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle


# --------------------------------------------------------------------------- results folder
def load_rows(path: Path) -> list[dict[str, Any]]:
    """Rows of results.jsonl; a torn last line (an eval killed mid-write) is cut off the file."""
    if not path.exists():
        return []
    raw = path.read_bytes()
    if raw and not raw.endswith(b"\n"):
        raw = raw[: raw.rfind(b"\n") + 1]
        path.write_bytes(raw)
    rows = []
    for n, line in enumerate(raw.decode().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError as exc:
            raise EvalError(f"{path}: line {n}: not JSON ({exc.msg})") from None
    return rows


_PARAM_DEFAULTS = {"robot_overrides": {}, "family": "corridor", "preset": None}


def _old_perception(old: dict[str, Any]) -> str:
    """The perception of a folder from before ``--perception``: its ``--set``'s, else the preset's
    (blind), else a1.yaml's then (map)."""
    terrain = (old.get("robot_overrides") or {}).get("perception", {}).get("terrain")
    return terrain or ("blind" if old.get("preset") == "paper" else "map")


def _check_params(out: Path, spec: EvalSpec) -> str:
    """Refuse a folder that holds another eval (one line); write or extend its eval.json. Returns
    this run's ``environment_id`` (ops/provenance.py), added to eval.json's ``environments``; a
    folder whose rows came from another environment gets a one-line warning on stderr."""
    p = out / PARAMS
    robot = spec.robot()
    world, record = spec.world(robot), spec.robot_record(robot)
    env = provenance.environment()
    env_id = provenance.environment_id(env)
    if p.exists():
        old = json.loads(p.read_text())
        for k, v in world.items():
            # folders from before --set hold no overrides; from before families, the corridor family;
            # from before --preset, none; from before --perception, the one their --set, preset or a1.yaml gave
            have = old.get(k, _PARAM_DEFAULTS.get(k)) if k != "perception" else old.get(k, _old_perception(old))
            if have != v:
                raise EvalError(f"{out}: holds an eval with {k}={have!r}, not {v!r}: use another --out")
        # from before the record, nothing to compare; else the deviations in force must be the same
        if "deviations" in old and old["deviations"] != record["deviations"]:
            o, n = old["deviations"], record["deviations"]
            key = min(k for k in o.keys() | n.keys() if o.get(k) != n.get(k))
            raise EvalError(f"{out}: holds an eval with other deviations from the paper in force ({key}: "
                            f"{o.get(key)!r}, not {n.get(key)!r}): the robot config changed; use another --out")
        envs = old.get("environments", {})
        if not isinstance(envs, dict) or not all(isinstance(e, dict) for e in envs.values()):
            raise EvalError(f"{p}: 'environments' must map environment ids to objects (ops/provenance.py); "
                            "the file was edited or is damaged: use another --out")
        if env_id not in envs:
            if envs:
                diff = sorted({d for e in envs.values() for d in provenance.differences(e, env)})
                print(f"eval: {out} holds rows from another environment (differs in {', '.join(diff)}): rows are "
                      "reproducible within one only; each row's environment_id says where it ran", file=sys.stderr)
            old["environments"] = {**envs, env_id: env}
            p.write_text(json.dumps(old, indent=2) + "\n")
    else:
        p.write_text(json.dumps({**world, **record, "environments": {env_id: env}}, indent=2) + "\n")
    return env_id


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate k / n."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (0.0 if k == 0 else max(0.0, mid - half), 1.0 if k == n else min(1.0, mid + half))


def controllers_of(rows: list[dict[str, Any]], spec: EvalSpec) -> list[str]:
    """The controllers a folder's outputs cover: this run's, then any other whose rows are in the
    folder (one folder joined by several runs, ``--controllers A`` then ``--controllers B,C``)."""
    return list(dict.fromkeys([*spec.controllers, *(r["controller"] for r in rows)]))


def summarise(rows: list[dict[str, Any]], spec: EvalSpec, *, session_wall_s: float | None = None,
              session_episodes: int = 0) -> dict[str, Any]:
    per: dict[str, Any] = {}
    for c in controllers_of(rows, spec):
        rs = [r for r in rows if r["controller"] == c]
        k = sum(1 for r in rs if r["success"])
        lo, hi = wilson(k, len(rs))
        walls = [r["wall_time_s"] for r in rs if r.get("wall_time_s")]
        per[c] = {
            "episodes": len(rs), "successes": k, "success_rate": round(k / len(rs), 4) if rs else None,
            "ci95": [round(lo, 4), round(hi, 4)],
            "failures": {f: sum(1 for r in rs if r["failure"] == f) for f in FAILURES},
            "mean_episode_wall_s": round(sum(walls) / len(walls), 2) if walls else None,
            "episodes_per_worker_hour": round(3600 * len(walls) / sum(walls), 1) if walls else None,
            "interaction": interaction_summary(rs),
            "distance_rule": distance_rule(rs),
            "paper_line_rule": paper_line_rule(rs),
        }
        per[c]["timing"] = timing_summary(rs)
        per[c]["fall_classes"] = dict(sorted(Counter(r["fall_context"]["class"] for r in rs if r.get("fall_context")).items()))
    robot = spec.robot()
    failed = sorted((r for r in rows if not r["success"]), key=lambda r: (r["seed"], r["controller"]))
    out = {"world": spec.world(robot), **spec.robot_record(robot), "seed": spec.seed,
           "episodes_requested": len(spec.seed_list()), **({"seeds": list(spec.seeds)} if spec.seeds is not None else {}),
           "controllers": per,
           "episodes": len(rows), "paired": paired(rows, list(per)),
           "failed_episodes": [{k: r.get(k) for k in ("seed", "controller", "failure", "failure_detail", "failed_at_s",
                                                      "fall_context")} for r in failed]}
    if session_wall_s:
        # the machine's load says how far episodes/hour is this eval's alone (others' work slows it)
        out["session"] = {"episodes": session_episodes, "wall_s": round(session_wall_s, 1),
                          "episodes_per_hour": round(3600 * session_episodes / session_wall_s, 1),
                          "cpus": os.cpu_count(), "load_average_1_5_15": [round(v, 2) for v in os.getloadavg()]}
    return out


def mcnemar_p(b: int, c: int) -> float:
    """Exact two-sided McNemar p-value of b against c discordant pairs (a binomial test with
    p = 1/2 on b + c): how likely a split this uneven is when both controllers are equally good."""
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(b, c) + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def paired(rows: list[dict[str, Any]], controllers: list[str]) -> list[dict[str, Any]]:
    """Per pair of controllers, over the seeds both ran (the same world for both): how many both
    passed, only one passed, neither; and the exact McNemar p-value of the split."""
    by = {c: {r["seed"]: bool(r["success"]) for r in rows if r["controller"] == c} for c in controllers}
    out = []
    for i, a in enumerate(controllers):
        for b in controllers[i + 1:]:
            seeds = sorted(set(by[a]) & set(by[b]))
            if not seeds:
                continue
            only_a = sum(1 for s in seeds if by[a][s] and not by[b][s])
            only_b = sum(1 for s in seeds if by[b][s] and not by[a][s])
            both = sum(1 for s in seeds if by[a][s] and by[b][s])
            out.append({"a": a, "b": b, "seeds": len(seeds), "both": both, "only_a": only_a, "only_b": only_b,
                        "neither": len(seeds) - both - only_a - only_b,
                        "mcnemar_p": round(mcnemar_p(only_a, only_b), 6)})
    return out


def timing_summary(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The medians over episodes of each row's NMPC solve and WBC tick figures (ms: each row's
    median, p95, p99 over its own ticks), and the NMPC fallbacks summed (rows that record them)."""
    out: dict[str, Any] = {}
    for key in ("nmpc_solve_ms", "wbc_tick_ms"):
        vals = [r[key] for r in rows if isinstance(r.get(key), dict)]
        if vals:
            out[key] = {q: _median([v.get(q) for v in vals]) for q in ("median", "p95", "p99")}
    fb = [r["nmpc_fallbacks"] for r in rows if r.get("nmpc_fallbacks") is not None]
    if fb:
        out["nmpc_fallbacks"] = {"episodes": len(fb), "total": sum(fb), "episodes_with": sum(1 for v in fb if v)}
    return out or None


def distance_rule(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The paper's distance rule beside ours (physical contact): episodes that succeeded and kept
    every COM distance >= d_th (rows' ``clear_of_d_th``), and those whose distances dipped below
    d_th, whatever the contact rule said. Rows from before the field are left out."""
    rs = [r for r in rows if r.get("clear_of_d_th") is not None]
    k = sum(1 for r in rs if r["success"] and r["clear_of_d_th"])
    lo, hi = wilson(k, len(rs))
    return {"episodes": len(rs), "successes": k, "success_rate": round(k / len(rs), 4) if rs else None,
            "ci95": [round(lo, 4), round(hi, 4)], "below_d_th": sum(1 for r in rs if not r["clear_of_d_th"])}


def paper_line_rule(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The paper's success rule (V-C: "both agents reaching 10 (m) without robot-to-robot or
    robot-to-obstacle collisions and maintaining gait stability") beside ours, which also asks
    every robot at its goal (within ``goal_tolerance_m``) before the episode's time is up: an
    episode passes if it succeeded, or timed out (no collision, no fall, no error all along) with
    every robot at its goal or the corridor's distance along its start -> goal line
    (``progress_m``). ``past_the_line``: the timeouts it passes."""
    def past(r: dict[str, Any]) -> bool:
        prog, reached = r.get("progress_m") or {}, r.get("reached") or {}
        return (r["failure"] == "timeout" and bool(prog)
                and all(reached.get(i) or (p is not None and p >= r["distance_m"]) for i, p in prog.items()))
    k = sum(1 for r in rows if r["success"])
    extra = sum(1 for r in rows if past(r))
    lo, hi = wilson(k + extra, len(rows))
    return {"episodes": len(rows), "successes": k + extra, "success_rate": round((k + extra) / len(rows), 4) if rows else None,
            "ci95": [round(lo, 4), round(hi, 4)], "past_the_line": extra}


def _median(values: list[float]) -> float | None:
    v = sorted(x for x in values if x is not None)
    if not v:
        return None
    m = len(v) // 2
    return round(v[m] if len(v) % 2 else 0.5 * (v[m - 1] + v[m]), 4)


def interaction_summary(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """How hard a controller's worlds were (rows' ``interaction``): the fraction of worlds whose
    references alone violate d_th, and the medians over episodes of each interaction figure."""
    inter = [r["interaction"] for r in rows if r.get("interaction")]
    if not inter:
        return None
    ref = [i["ref_violates_d_th"] for i in inter if "ref_violates_d_th" in i]
    return {
        "episodes": len(inter),
        "reference_violates_d_th_fraction": round(sum(ref) / len(ref), 4) if ref else None,
        "median_reference_min_robot_robot_m": _median([i.get("ref_min_robot_robot_m") for i in inter]),
        "median_together_fraction": _median([i.get("together_fraction") for i in inter]),
        "median_near_active_fraction": _median([i.get("near_active_fraction") for i in inter]),
        "median_team_distance_m": _median([i.get("median_team_distance_m") for i in inter]),
        "median_lj_deviation_m": _median([i.get("mean_lj_deviation_m") for i in inter]),
    }


def survival_curve(rows: list[dict[str, Any]], distance: float, n: int = 201) -> tuple[list[float], list[float]]:
    """Fraction of episodes still successful at each distance along the corridor: a failed
    episode drops out at the team's progress when it failed (the least-advanced agent's)."""
    ds = [distance * k / (n - 1) for k in range(n)]
    if not rows:
        return ds, [math.nan] * n
    ends = [math.inf if r["success"] else (r.get("min_progress_m") or 0.0) for r in rows]
    return ds, [sum(1 for e in ends if e > d or (e == math.inf)) / len(rows) for d in ds]


def plot(rows: list[dict[str, Any]], spec: EvalSpec, path: Path) -> list[str]:
    """Fig. 7 over every controller with rows in the folder (as the summary); returns the legend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for c in controllers_of(rows, spec):
        rs = [r for r in rows if r["controller"] == c]
        if not rs:
            continue
        ds, ss = survival_curve(rs, spec.distance)
        k = sum(1 for r in rs if r["success"])
        ax.plot(ds, [100 * s for s in ss], drawstyle="steps-post", label=f"{c} ({100 * k / len(rs):.1f} %, n={len(rs)})")
    ax.set_xlabel("distance travelled along the corridor (m)")
    ax.set_ylabel("episodes still successful (%)")
    ax.set_xlim(0, spec.distance)
    ax.set_ylim(0, 102)
    ax.grid(alpha=0.3)
    labels = [line.get_label() for line in ax.get_lines()]
    ax.legend(loc="lower left")
    ax.set_title(f"{spec.agents} agents, {spec.obstacles} obstacles, {spec.terrain} terrain")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return labels


def environments_of(rows: list[dict[str, Any]], known: dict[str, Any]) -> list[dict[str, Any]]:
    """Which environments the rows ran in (ops/provenance.py): per ``environment_id`` its row count,
    revision and CPU from eval.json's ``environments`` (``known``); rows from before the record
    count under ``None``."""
    counts: dict[str | None, int] = {}
    for r in rows:
        counts[r.get("environment_id")] = counts.get(r.get("environment_id"), 0) + 1
    out = []
    for env_id, n in counts.items():
        env = known.get(env_id) or {}
        cpu = env.get("cpu") or {}
        out.append({"environment_id": env_id, "rows": n, "git_revision": env.get("git_revision"),
                    "cpu": cpu.get("model"), "simd": cpu.get("simd")})
    return out


def write_outputs(out: Path, rows: list[dict[str, Any]], spec: EvalSpec, **session) -> dict[str, Any]:
    summary = summarise(rows, spec, **session)
    params = out / PARAMS
    known = json.loads(params.read_text()).get("environments", {}) if params.exists() else {}
    summary["environments"] = environments_of(rows, known)
    tmp = out / (SUMMARY + ".tmp")
    tmp.write_text(json.dumps(summary, indent=2) + "\n")
    tmp.replace(out / SUMMARY)
    plot(rows, spec, out / FIGURE)
    (out / DIGEST).write_text(digest(summary))
    return summary


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f} %"


def _m(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def _kept(summary: dict[str, Any]) -> str:
    kept = summary.get("preset_not_runnable") or {}
    return f" (cannot run as written, ours kept: {', '.join(kept)})" if kept else ""


def _env_text(e: dict[str, Any]) -> str:
    """One ``environments_of`` entry as SUMMARY.md says it."""
    if e["environment_id"] is None:
        return f"{e['rows']} unrecorded (from before the record)"
    rev = e["git_revision"] or "?"
    rev = rev[:7] + ("-dirty" if rev.endswith("-dirty") else "")
    return f"{e['rows']} in `{e['environment_id']}` (revision {rev}, {e['cpu'] or '?'}, {'/'.join(e['simd'] or []) or 'no SIMD flags read'})"


def digest(summary: dict[str, Any]) -> str:
    """SUMMARY.md: per controller, success (Wilson 95 %), failures, the distance rule, and how
    hard the worlds were (the interaction figures), from summary.json alone."""
    w = summary["world"]
    lines = [f"# Evaluation: {w.get('family', 'corridor')} family, {w['agents']} agents, {w['obstacles']} obstacles, "
             f"{w['terrain']} terrain", "",
             f"{summary['episodes']} episodes "
             f"{'of seeds ' + ', '.join(map(str, summary['seeds'])) if summary.get('seeds') else 'from seed ' + str(summary['seed'])}"
             "; perception: "
             f"{w.get('perception') or _old_perception(w)}; robot overrides: "
             f"{w.get('robot_overrides') or 'none'}; preset: {w.get('preset') or 'none'}"
             f"{_kept(summary)}. Deviations from the paper in force: "
             f"{', '.join(summary.get('deviations') or {}) or 'none'}. Generated from summary.json.", "",
             "| controller | success | Wilson 95 % | failures | distance rule (>= d_th) | the paper's line rule | "
             "references alone violate d_th | together (< 1.5 m) | median team distance (m) | "
             "mean abs(d - LJ eq) (m) | HOCBF near-active |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for c, s in summary["controllers"].items():
        inter = s.get("interaction") or {}
        fails = ", ".join(f"{n} {f}" for f, n in s["failures"].items() if n) or "-"
        rule = s.get("distance_rule") or {}
        rule_txt = "-" if not rule.get("episodes") else f"{rule['successes']} / {rule['episodes']}"
        line = s.get("paper_line_rule") or {}
        line_txt = "-" if not line.get("episodes") else f"{line['successes']} / {line['episodes']}"
        lines.append(f"| {c} | {s['successes']} / {s['episodes']} | {_pct(s['ci95'][0])} - {_pct(s['ci95'][1])} | "
                     f"{fails} | {rule_txt} | {line_txt} | {_pct(inter.get('reference_violates_d_th_fraction'))} | "
                     f"{_pct(inter.get('median_together_fraction'))} | {_m(inter.get('median_team_distance_m'))} | "
                     f"{_m(inter.get('median_lj_deviation_m'))} | {_pct(inter.get('median_near_active_fraction'))} |")
    classes = [(c, s["fall_classes"]) for c, s in summary["controllers"].items() if s.get("fall_classes")]
    if classes:
        lines += ["", "Falls by situation at their onset (`fall_class`): " + "; ".join(
            f"{c} " + ", ".join(f"{k} {n}" for k, n in fc.items()) for c, fc in classes) + "."]
    lines += ["", "Interaction columns are medians over episodes (references: the fraction of worlds). "
              "Success is the contact rule (no robot-robot or robot-obstacle contact, no fall, every goal "
              "reached); the distance rule also needs every COM distance >= d_th; the paper's line rule "
              "(V-C) passes a timeout whose robots all got the corridor's distance along their lines "
              "without contact or fall."]
    pairs = summary.get("paired") or []
    if pairs:
        lines += ["", "Paired on the same worlds (exact McNemar test on the worlds only one passed):", "",
                  "| A | B | worlds | both pass | only A | only B | neither | McNemar p |", "|---|---|---|---|---|---|---|---|"]
        lines += [f"| {p['a']} | {p['b']} | {p['seeds']} | {p['both']} | {p['only_a']} | {p['only_b']} | "
                  f"{p['neither']} | {p['mcnemar_p']:.3g} |" for p in pairs]
    timing = [(c, s["timing"]) for c, s in summary["controllers"].items() if s.get("timing")]
    if timing:
        lines += ["", "Timing (ms; medians over episodes of each episode's median / p95 / p99) and NMPC fallbacks:", "",
                  "| controller | NMPC solve | WBC tick | NMPC fallbacks (episodes with / total) |", "|---|---|---|---|"]
        for c, t in timing:
            cell = {k: " / ".join(_m(t[k].get(q)) for q in ("median", "p95", "p99")) if k in t else "-"
                    for k in ("nmpc_solve_ms", "wbc_tick_ms")}
            fb = t.get("nmpc_fallbacks")
            lines.append(f"| {c} | {cell['nmpc_solve_ms']} | {cell['wbc_tick_ms']} | "
                         f"{'-' if not fb else str(fb['episodes_with']) + ' / ' + str(fb['total'])} |")
    fails = summary.get("failed_episodes") or []
    if fails:
        lines += ["", "Every failure (a fall's situation where its tilt passed "
                  f"{ONSET_TILT_RAD} rad: the neighbours within {TOGETHER_M} m, the nearest obstacle centre, the "
                  "speed; simhost/metrics.py `fall_class`):", "",
                  "| seed | controller | failure | at (s) | detail | situation | onset (s) | nearest neighbour (m) | "
                  "neighbours within | nearest obstacle centre (m) | speed (m/s) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
        for f in fails:
            ctx = f.get("fall_context") or {}
            lines.append(f"| {f['seed']} | {f['controller']} | {f['failure']} | {_m(f.get('failed_at_s'))} | "
                         f"{f.get('failure_detail') or '-'} | {ctx.get('class') or '-'} | {_m(ctx.get('t_s'))} | "
                         f"{_m(ctx.get('nearest_neighbour_m'))} | {ctx.get('neighbours_within', '-')} | "
                         f"{_m(ctx.get('nearest_obstacle_centre_m'))} | {_m(ctx.get('speed_mps'))} |")
    envs = summary.get("environments") or []
    if envs:
        lines += ["", "Rows by environment (reproducible within one; docs/notes/reproducibility.md): "
                  + "; ".join(map(_env_text, envs)) + "."]
    if summary.get("session"):
        ses = summary["session"]
        lines += ["", f"This session: {ses['episodes']} episodes in {ses['wall_s']} s "
                  f"({ses['episodes_per_hour']} per hour), {ses['cpus']} CPUs, load {ses['load_average_1_5_15']}."]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- backends
def _local(jobs: list[tuple], workers: int) -> Iterable[dict[str, Any]]:
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    saved = {k: os.environ.get(k) for k in THREAD_ENV}
    os.environ.update(THREAD_ENV)  # spawned workers inherit it before they load numpy
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_worker_init)
    try:
        pending = {pool.submit(_job, j): j for j in jobs}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                j = pending.pop(f)
                try:
                    yield f.result()
                except BrokenProcessPool as exc:
                    # a worker died (killed, or crashed in native code): every pending future fails with
                    # it, run or not, so none of them is an episode's result; stop, keep the rows written
                    raise EvalError(f"a worker process died while seed {j[0]} ({j[1]}) or another episode ran "
                                    f"({exc}); the finished episodes are kept: rerun the same command to continue") from None
                except Exception as exc:  # noqa: BLE001 - the episode's own failure: an error row
                    yield error_row(j[0], j[1], j[2], f"worker: {type(exc).__name__}: {exc}", 0.0)
    finally:
        procs = list(getattr(pool, "_processes", {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:  # an interrupted eval: stop the episodes in flight (their rows are not written)
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join(timeout=10)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def ray_available() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def _ray(jobs: list[tuple], workers: int, address: str | None) -> Iterable[dict[str, Any]]:
    import ray

    started = False
    if not ray.is_initialized():
        kw: dict[str, Any] = {"runtime_env": {"env_vars": dict(THREAD_ENV)}, "log_to_driver": False,
                              "include_dashboard": False}
        if address:
            ray.init(address=address, **kw)
        else:
            ray.init(num_cpus=workers, **kw)
        started = True
    task = ray.remote(num_cpus=1, max_retries=0)(run_episode)
    refs = {task.remote(*j): j for j in jobs}
    try:
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1)
            for r in done:
                j = refs.pop(r)
                try:
                    yield ray.get(r)
                except Exception as exc:  # noqa: BLE001 - a task that died: the episode is an error row
                    yield error_row(j[0], j[1], j[2], f"ray: {type(exc).__name__}: {str(exc).splitlines()[0]}", 0.0)
    finally:
        for r in refs:
            ray.cancel(r, force=True)
        if started:
            ray.shutdown()


# --------------------------------------------------------------------------- the eval
def evaluate(spec: EvalSpec, out_dir: str | Path, *, workers: int = 2, backend: str = "local",
             address: str | None = None, progress: bool = True,
             on_row: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Run the eval's missing episodes into ``out_dir``; returns summary.json's content."""
    spec.validate()
    if workers < 1:
        raise EvalError(f"--workers: must be >= 1, got {workers}")
    if backend not in ("local", "ray"):
        raise EvalError(f"--backend: expected local or ray, got {backend!r}")
    if backend == "ray" and not ray_available():
        raise EvalError("--backend ray: Ray is not installed (pip install 'quadflock[cluster]')")
    if address and backend != "ray":
        raise EvalError("--address: only with --backend ray")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    env_id = _check_params(out, spec)
    results = out / RESULTS
    rows = load_rows(results)
    done = {(r["seed"], r["controller"]) for r in rows}
    todo = [(s, c, spec, str(out)) for s, c in spec.jobs() if (s, c) not in done]
    t0 = time.monotonic()
    n_new = 0
    stream = _ray(todo, workers, address) if backend == "ray" else _local(todo, workers)
    bar = _Progress(spec, rows, len(todo), enabled=progress)
    try:
        with bar, open(results, "a") as f:
            for row in (stream if todo else ()):
                row["environment_id"] = env_id
                f.write(json.dumps(row) + "\n")
                f.flush()
                os.fsync(f.fileno())
                rows.append(row)
                n_new += 1
                bar.advance(row)
                if on_row is not None:
                    on_row(row)
    finally:
        close = getattr(stream, "close", None)
        if close is not None:
            close()
        wall = time.monotonic() - t0
        summary = write_outputs(out, rows, spec, session_wall_s=wall if n_new else None, session_episodes=n_new)
    return summary


class _Progress:
    """A rich progress bar: episodes done, running success rate per controller, ETA."""

    def __init__(self, spec: EvalSpec, rows: list[dict[str, Any]], total: int, enabled: bool):
        self.spec, self.enabled = spec, enabled and total > 0
        self.k = {c: sum(1 for r in rows if r["controller"] == c and r["success"]) for c in spec.controllers}
        self.n = {c: sum(1 for r in rows if r["controller"] == c) for c in spec.controllers}
        self.total, self._p, self._task = total, None, None

    def _text(self) -> str:
        return "  ".join(f"{c} {self.k[c]}/{self.n[c]}" + (f" ({100 * self.k[c] / self.n[c]:.0f}%)" if self.n[c] else "")
                         for c in self.spec.controllers)

    def __enter__(self) -> "_Progress":
        if self.enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, \
                TimeRemainingColumn

            self._p = Progress(TextColumn("eval"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                               TextColumn("ETA"), TimeRemainingColumn(), TextColumn("{task.description}"),
                               transient=False)
            self._p.__enter__()
            self._task = self._p.add_task(self._text(), total=self.total)
        return self

    def advance(self, row: dict[str, Any]) -> None:
        c = row["controller"]
        self.n[c] = self.n.get(c, 0) + 1
        self.k[c] = self.k.get(c, 0) + int(bool(row["success"]))
        if self._p is not None:
            self._p.update(self._task, advance=1, description=self._text())

    def __exit__(self, *exc) -> None:
        if self._p is not None:
            self._p.__exit__(*exc)


__all__ = ["EvalSpec", "EvalError", "evaluate", "run_episode", "controller_names", "wilson", "survival_curve",
           "load_rows", "TIMING_FIELDS", "FAILURES", "ray_available"]
