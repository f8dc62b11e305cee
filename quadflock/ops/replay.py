"""``quadflock replay LOG.mcap``: a logged run back as the live dashboard, and/or back on Zenoh.

The log's samples go through the same ``viz.dashboard.Dashboard.feed`` as the live
view's, so a replay shows the same entities. ``--zenoh`` re-publishes every logged sample on
its logged topic at the logged timing (``log_time`` is sim time, ns) scaled by ``--speed``,
so a live dashboard or any other subscriber takes a replay for a run. It publishes under a
fresh team (``replay-<hex>``) unless ``--team`` names one, and refuses a team with a live
process (a liveliness token under ``qf/<team>/alive/``): a replay never drives a live run. A log cut off by a
killed process is read as far as it is complete (``logs.iter_log``) and the replay says how
much that was.
"""
from __future__ import annotations

import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from ..common import ros2
from ..common.config import ConfigError, RobotConfig, ScenarioConfig, load_robot, load_scenario, robot_for
from .logs import LogCorrupt, LogReadStats, iter_log


@dataclass
class ReplayResult:
    stats: LogReadStats
    replayed: int = 0  # samples within [from, to]
    shown: int = 0  # samples the dashboard decoded
    published: int = 0  # samples put on Zenoh
    wall_s: float = 0.0
    scenario: str | None = None

    def describe(self) -> str:
        parts = [self.stats.describe(), f"{self.replayed} replayed"]
        if self.shown:
            parts.append(f"{self.shown} decoded for the dashboard")
        if self.published:
            parts.append(f"{self.published} re-published on Zenoh")
        parts.append(f"scenario {self.scenario or 'unknown (no scenario.yaml beside the log)'}")
        return "; ".join(parts) + f"; {self.wall_s:.2f} s wall"


def check_mcap(log: Path) -> None:
    """A one-line ConfigError unless ``log`` is a file that starts with the MCAP magic (before any
    sink is opened or file written)."""
    from .logs import MCAP_MAGIC

    if not log.is_file():
        raise ConfigError(f"replay: {log}: not a file")
    with open(log, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise ConfigError(f"replay: {log}: not an MCAP file (it does not start with the MCAP magic)")


def find_scenario(log: Path, scenario: Path | None = None) -> tuple[ScenarioConfig | None, RobotConfig]:
    """The run's scenario: ``scenario`` if given, else ``scenario.yaml`` beside the log (the run
    folder's copy); and its robot with the scenario's overrides (a1 without a scenario)."""
    path = scenario if scenario is not None else log.parent / "scenario.yaml"
    if scenario is None and not path.exists():
        return None, load_robot("a1")
    scn = load_scenario(path)
    return scn, robot_for(scn)


def replay(log: Path, *, sink: str | None = None, speed: float | None = None, t_from: float | None = None,
           t_to: float | None = None, zenoh: bool = False, team: str | None = None, scenario: Path | None = None,
           rate_3d_hz: float = 25.0, zenoh_cfg=None, echo=None, progress: bool = False) -> ReplayResult:
    """Replay ``log`` into the Rerun sink ``sink`` (``save:PATH`` | ``spawn`` | ``connect[:URL]``)
    and/or onto Zenoh. ``speed``: sim seconds per wall second (None: as fast as possible without
    Zenoh or a viewer, 1.0 with them); ``t_from``/``t_to``: sim-time window (s); ``team``: publish
    under ``qf/<team>/`` (default: a fresh team, never the logged one; a live team is refused).
    ``progress``: a bar of sim seconds on stderr."""
    if not log.exists():
        raise ConfigError(f"replay: {log}: no such file")
    check_mcap(log)
    if speed is not None and not speed > 0:
        raise ConfigError(f"--speed: must be > 0, got {speed}")
    if t_from is not None and t_to is not None and t_to < t_from:
        raise ConfigError(f"--from/--to: empty window [{t_from}, {t_to}]")
    live_view = sink is not None and not sink.startswith("save:")
    if speed is None and (zenoh or live_view):
        speed = 1.0
    scn, robot = find_scenario(log, scenario)

    dash = None
    if sink is not None:
        from ..viz.dashboard import Dashboard, Scene, open_recording

        scene = Scene.from_scenario(scn, robot) if scn is not None else Scene(robot=robot)
        plan_file = log.parent / "plan.json"  # the run's planner output: the goal agents' references
        dash = Dashboard(scene, open_recording(sink, scene.name), rate_3d_hz=rate_3d_hz,
                         plan_path=plan_file if plan_file.is_file() else None)
        dash.log_static()
    tx, pubs = None, {}
    if zenoh:
        from ..common.transport import ZenohTransport

        tx = ZenohTransport(zenoh_cfg)
        if team is None:
            team = f"replay-{uuid.uuid4().hex[:6]}"
        try:
            live = live_tokens(tx, team)
        except BaseException:
            tx.close()
            raise
        if live:
            tx.close()
            raise ConfigError(f"replay --zenoh: team {team!r} is live ({live[0]} and {len(live) - 1} more token(s)): "
                              f"choose another --team")
        if echo is not None:
            echo(f"replay: publishing under qf/{team}/")
        time.sleep(0.5)  # let subscribers' routes reach us before the first sample

    stats = LogReadStats()
    res = ReplayResult(stats, scenario=scn.name if scn is not None else None)
    lo = None if t_from is None else int(round(t_from * 1e9))
    hi = None if t_to is None else int(round(t_to * 1e9))
    t0_ns = None
    log_root = None  # qf/<team> of the logged run
    wall0 = time.monotonic()
    next_flush = wall0 + 0.25
    from .progress import SimProgress

    end_s = t_to if t_to is not None else (scn.duration_s if scn is not None else None)
    bar = SimProgress("replay", end_s, enabled=progress).__enter__()
    shown_s = -1.0
    try:
        for topic, t_ns, data in iter_log(log, stats):
            if t_ns >= shown_s + 1e8:  # the bar at 10 Hz of sim time
                shown_s = t_ns
                bar.update(t_ns / 1e9)
            if (lo is not None and t_ns < lo) or (hi is not None and t_ns > hi):
                continue
            if t0_ns is None:
                t0_ns = t_ns
            if speed is not None:
                ahead = wall0 + (t_ns - t0_ns) / 1e9 / speed - time.monotonic()
                if ahead > 0:
                    time.sleep(ahead)
            res.replayed += 1
            if tx is not None:
                if topic.startswith("qf/") and log_root is None:
                    log_root = "/".join(topic.split("/", 2)[:2])
                key = _replay_key(topic, team, log_root)
                if key is None:  # a standard topic before any of ours named the team
                    continue
                pub = pubs.get(key)
                if pub is None:
                    pub = pubs[key] = tx.publisher(key)
                pub(data)
                res.published += 1
            if dash is not None:
                before = sum(dash.counts.values())
                dash.feed(topic, data)
                res.shown += sum(dash.counts.values()) - before
                if speed is not None and time.monotonic() >= next_flush:  # a live viewer: keep it current
                    dash.flush()
                    next_flush = time.monotonic() + 0.25
    finally:
        bar.__exit__(None, None, None)
        if dash is not None:
            dash.close()
        if tx is not None:
            tx.close()
        res.wall_s = time.monotonic() - wall0
    if echo is not None:
        echo(res.describe())
    if stats.corrupt_chunks:
        raise LogCorrupt(f"replay: {log}: {stats.describe()}")
    return res


def _replay_key(topic: str, team: str | None, log_root: str | None) -> str | None:
    """The Zenoh key of a logged channel: ours as logged (or under ``team``); a standard topic
    (``/tf``, logged from ``qf/<team>/ros/tf``, common/ros2.py) back under its qf/ key."""
    if topic.startswith("/"):
        root = f"qf/{team}" if team is not None else log_root
        return None if root is None else ros2.qf_key(root, topic)
    return topic if team is None else _retarget(topic, team)


def live_tokens(tx, team: str, wait_s: float = 0.3) -> list[str]:
    """The liveliness tokens present under ``qf/<team>/alive/`` (a watcher with history, ``wait_s`` for them)."""
    seen: list[str] = []
    lock = threading.Lock()

    def on(key: str, alive: bool) -> None:
        with lock:
            if alive and key not in seen:
                seen.append(key)

    h = tx.watch_alive(f"qf/{team}/alive/**", on)
    time.sleep(wait_s)
    h.close()
    with lock:
        return list(seen)


def _retarget(topic: str, team: str) -> str:
    parts = topic.split("/", 2)
    return f"qf/{team}/{parts[2]}" if len(parts) == 3 and parts[0] == "qf" else topic
