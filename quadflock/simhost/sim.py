"""The sim-host: the clock, the MuJoCo world, the per-robot shims, the recorder.

Time model (DESIGN.md, "Time"):

* ``lockstep``: tick k publishes LowState k / odom k for every robot, then waits until
  every robot with a live agent answered LowCmd k (or the wall-clock timeout passed:
  then the last command is reused and a deadline miss counted), then steps physics.
  Nothing depends on the machine's speed, so a run is reproducible bit for bit.
* ``realtime``: ticks are paced to the wall clock, as a robot's motor board is: LowState k
  goes out at k dt, and physics steps at (k+1) dt with the newest command. A command for
  tick k that arrives after that is late and drives the next step (an asynchronous
  pipeline's one tick of latency, counted as ``late_commands``); a robot whose newest
  command is older than tick k-1 misses its deadline. A sim-host that itself falls more than
  ``SimOptions.realtime_resync_ms`` behind its slots resyncs (the simulated world runs slower than
  the wall clock for a moment; a real robot's world never waits, so the count is reported).

A robot without a live agent (no liveliness token) is in damping mode.

A recorder of its own (simhost/recorder_main.py, the compose role ``recorder``) is watched by
its token: each time it vanishes and comes back, summary.json's ``recorder_gaps`` gets
``{"from_s", "to_s"}`` in sim time (``to_s`` null when it never came back before the end).
"""
from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from ..common import msgs, ros2
from ..common import plausibility as plaus
from ..common.config import RobotConfig, ScenarioConfig, obstacle_list, perceived_obstacles
from ..common.keys import Keys, parse_alive
from ..common.timing import LoopTimer
from ..common.ros2 import Ros2Cfg
from ..common.transport import InprocTransport, Transport
from . import world as W
from .metrics import EpisodeMetrics, build_summary, write_summary
from .recorder import Recorder
from .ros2_publisher import STD_EVERY, StandardTopics
from .shim import RobotShim

log = logging.getLogger("quadflock.simhost")

CLOCK_EVERY = 10  # ticks: world/clock at 100 Hz
_MAX_STD_BYTES = 1 << 20  # a standard-topic sample from another process (an agent's planned path) at most this big
OBSTACLES_EVERY = 1000  # ticks: perceived obstacles re-sent at 1 Hz for late joiners


@dataclass
class SimOptions:
    mode: str = "lockstep"
    lockstep_timeout_s: float = 0.2
    startup_timeout_s: float = 60.0
    wait_for_agents: bool = True
    final_status_timeout_s: float = 2.0
    record: bool = True
    # End the episode once its result is decided (EpisodeMetrics.decided: a fall or collision,
    # or every goal reached and settle_s passed): summary's stop_reason says which; completed
    # stays true (the result is complete), sim_time_s is when it stopped. Off: the full duration
    # (``quadflock eval`` turns it on: run_inprocess's argument, the sim-host's --stop-when-decided).
    stop_when_decided: bool = False
    settle_s: float = 1.0
    # ROS 2 standard messages beside ours (simhost/ros2_publisher.py), every std_every ticks (0: off);
    # ros2: the --ros2 naming mode (rmw_zenoh's keys, attachment and graph tokens) for them
    std_every: int = STD_EVERY
    ros2: Ros2Cfg | None = None
    # realtime: a tick that begins more than this late moves the schedule on by its lateness (the
    # world slows down, as MuJoCo's simulate resyncs) instead of stepping the missed ticks back to
    # back, which would give the agents less wall time per tick than real time exactly when they
    # are starved; counted in summary.json's simhost_resyncs / simhost_resync_lost_s
    realtime_resync_ms: float = 10.0


class SimHost:
    def __init__(self, scenario: ScenarioConfig, robot: RobotConfig, transport: Transport, keys: Keys,
                 options: SimOptions, out_dir: str | Path | None = None):
        self.scn, self.robot, self.tx, self.keys, self.opt = scenario, robot, transport, keys, options
        self.out_dir = Path(out_dir) if out_dir else None
        self.world = W.build_world(scenario, robot)
        self.model = self.world.model
        self.data = mujoco.MjData(self.model)
        self.dt = float(self.model.opt.timestep)
        self._plan_ticks = max(1, round(robot.nmpc.ts_s / self.dt))  # sim ticks per NMPC step (a plan's stamp)
        self.ids = [a.id for a in scenario.agents]
        self.n_ticks = int(round(scenario.duration_s / self.dt))
        self.tick = 0
        self._stop = threading.Event()
        self.stop_reason: str | None = None
        self.decided: str | None = None
        self.shims = {i: RobotShim(i, self.world.robots[i].tau_max, robot.safety.damping_kd) for i in self.ids}
        rob = [self.world.robots[i] for i in self.ids]
        self._io = W.RobotsIO(self.data, rob)  # every robot's state and torques, batched
        self._pushed = True  # _disturb: the last tick wrote a push (the first writes the zeros)
        self._states = dict(zip(self.ids, self._io.states))  # the same objects every tick, refilled
        # _measure's gathers: each trunk's COM (x, y) from subtree_com, each base's (z, qx, qy) from qpos
        self._com_xy_idx = np.array([[3 * r.trunk_body, 3 * r.trunk_body + 1] for r in rob], dtype=np.intp)
        self._z_qx_qy_adr = np.array([r.qpos_adr[[2, 4, 5]] for r in rob], dtype=np.intp).reshape(-1, 3)
        self.tick_timer, self.wait_timer = LoopTimer(), LoopTimer()  # whole tick; lockstep wait within it
        self.late_timer = LoopTimer()  # realtime: how late each tick began after its wall-clock slot
        self.resyncs, self.resync_lost_s = 0, 0.0  # realtime: schedule moves (SimOptions.realtime_resync_ms)
        self.agent_status: dict[int, Any] = {}
        self._final_status: set[int] = set()
        self.rejected_status = 0
        self.rejected_status_reasons: dict[str, int] = {}
        self.recorder_refused: dict[str, int] = {}  # remote samples not recorded (invalid), by topic
        self._status_lock = threading.Lock()
        self.recorder_gaps: list[dict[str, float | None]] = []  # the recorder service's, in sim time
        self._recorder_seen = False
        self.obstacles_true, self.obstacles_perceived = perceived_obstacles(scenario)
        self.metrics = EpisodeMetrics(scenario, robot, self.obstacles_true)
        self.recorder = Recorder(self.out_dir / "log.mcap", keys) if (self.out_dir and options.record) else None
        # Optional tap on every sample the recorder records, (key, payload) on the publishing or
        # receiving thread (the live dashboard); it must return at once, never block.
        self.sample_observer = None
        self.std: StandardTopics | None = None
        self._spawn()
        self._wire()
        self.std = self._standard_topics()

    # -- setup ---------------------------------------------------------------------------
    def _spawn(self) -> None:
        self.world.reset(self.data, self.scn.spawn_pose)

    def _pub(self, key: str):
        raw = self.tx.publisher(key)
        rec = self.recorder
        if rec is None:
            return raw

        def pub(payload: bytes) -> None:
            rec.record(key, payload)
            if self.sample_observer is not None:
                self.sample_observer(key, payload)
            raw(payload)

        return pub

    def _wire(self) -> None:
        k = self.keys
        self._pub_state = {i: self._pub(k.lowstate(i)) for i in self.ids}
        self._pub_odom = {i: self._pub(k.odom(i)) for i in self.ids}
        self._pub_clock = self._pub(k.clock)
        self._pub_obstacles = self._pub(k.obstacles)
        self._cmd_route = {k.lowcmd(i): self.shims[i].offer for i in self.ids}
        if self.recorder is None:
            for key, offer in self._cmd_route.items():
                self.tx.subscribe(key, lambda _k, b, offer=offer: offer(b))
            self.tx.subscribe(k.status("*"), self._on_status)
        else:
            # One subscriber for everything other processes publish: record it, then hand
            # commands to their shim and statuses to the summary (one callback per sample).
            self.tx.subscribe(k.all, self._on_remote, remote_only=True)
        self.tx.watch_alive(k.alive("agent", "*"), self._on_alive)
        self.tx.watch_alive(k.alive("recorder", "*"), self._on_recorder_alive)
        self._token = self.tx.declare_token(k.alive("simhost", 0))
        self._Clock = msgs.cls("Clock")
        self._pack_lowstate, self._pack_odom = msgs.packer("LowState"), msgs.packer("Odom")

    def _standard_topics(self) -> StandardTopics | None:
        ros2_on = self.opt.ros2 is not None and self.opt.ros2.enabled
        # nobody could hear them: no log, no ROS, an in-process bus (e.g. an evaluation episode)
        heard = self.recorder is not None or ros2_on or not isinstance(self.tx, InprocTransport)
        if self.opt.std_every <= 0 or not heard:
            return None
        node = None
        if ros2_on:
            from ..common.ros2_node import Ros2Node

            node = Ros2Node(self.tx, "quadflock_simhost", self.opt.ros2, self.keys.team)
        std = StandardTopics(self.ids, {i: self.world.robots[i].foot_geoms for i in self.ids}, self.keys.root,
                             self._pub, node, every=self.opt.std_every)
        if self.recorder is None:  # else _on_remote hands it every plan
            self.tx.subscribe(self.keys.plan("*"), lambda _k, b: std.on_plan(b), remote_only=True)
        return std

    def _on_alive(self, key: str, alive: bool) -> None:
        parsed = parse_alive(key)
        if parsed is None:
            return
        try:
            i = int(parsed[1])
        except ValueError:
            return
        sh = self.shims.get(i)
        if sh is None:
            return
        with sh.cond:
            sh.alive = alive
            sh.cond.notify_all()
        log.info("agent %d %s", i, "is up" if alive else "is gone")

    def _on_recorder_alive(self, key: str, alive: bool) -> None:
        t = round(self.tick * self.dt, 6)
        with self._status_lock:
            open_gap = bool(self.recorder_gaps) and self.recorder_gaps[-1]["to_s"] is None
            if alive:
                self._recorder_seen = True
                if open_gap:
                    self.recorder_gaps[-1]["to_s"] = t
                    log.warning("the recorder is back at t=%.3f s (gap from %.3f s)", t,
                                self.recorder_gaps[-1]["from_s"])
            elif self._recorder_seen and not open_gap:
                self.recorder_gaps.append({"from_s": t, "to_s": None})
                log.warning("the recorder is gone at t=%.3f s", t)

    def _on_remote(self, key: str, payload: bytes) -> None:
        """What other processes publish: validated first (the shim, the status handler, or the topic's
        decode), then recorded, so junk never grows the log (``recorder_refused`` counts it by topic)."""
        sim_ns = self.recorder.sim_ns  # its arrival, not when validation ends (the tick may move meanwhile)
        offer = self._cmd_route.get(key)
        if offer is not None:
            ok = offer(payload)
        elif key.endswith("/status"):
            ok = self._on_status(key, payload)
        else:
            ok = self._valid_remote(key, payload)
        if not ok:
            kind = key.rsplit("/", 1)[-1] if self.keys.topic_type(key) is not None else "unknown"
            with self._status_lock:
                self.recorder_refused[kind] = self.recorder_refused.get(kind, 0) + 1
            return
        self.recorder.record(key, payload, sim_ns)
        if self.sample_observer is not None:
            self.sample_observer(key, payload)
        if self.std is not None and key.endswith("/plan"):
            self.std.on_plan(payload)

    def _valid_remote(self, key: str, payload: bytes) -> bool:
        short = self.keys.topic_type(key)
        if short is None:  # a standard ROS 2 topic under qf/<team>/ros/ (an agent's planned path)
            return ros2.log_channel(self.keys.root, key) is not None and len(payload) <= _MAX_STD_BYTES
        try:
            m = msgs.decode_checked(payload, short)
        except msgs.MessageError:
            return False
        if short == "Plan":  # an agent's own id on its own key, stamped within this clock's window
            if key != self.keys.plan(int(m.agent_id)) or int(m.agent_id) not in self.shims:
                return False
            t = int(m.step) * self._plan_ticks
            return self.tick - plaus.PAST_TICKS <= t <= self.tick + plaus.SLACK_TICKS + self._plan_ticks
        return True

    def _on_status(self, key: str, payload: bytes) -> bool:
        try:
            st = msgs.decode(payload, "AgentStatus")
            # the id is the key's (an agent may publish only under its own key, under the ACL too)
            if key != self.keys.status(int(st.agent_id)) or int(st.agent_id) not in self.shims:
                raise plaus.Implausible(f"id: AgentStatus.agent_id {st.agent_id} on {key}")
            now = self.tick * self.dt
            if not -self.dt <= float(st.sim_time) <= now + plaus.SLACK_TICKS * self.dt:
                raise plaus.Implausible(f"tick_window: AgentStatus.sim_time {st.sim_time} at sim time {now}")
            plaus.check_status_counts(st, self.tick, self._plan_ticks)
        except msgs.MessageError as exc:
            r = plaus.reason(exc)
            with self._status_lock:
                self.rejected_status += 1
                self.rejected_status_reasons[r] = self.rejected_status_reasons.get(r, 0) + 1
            return False
        with self._status_lock:
            self.agent_status[int(st.agent_id)] = st
            if st.mode == "final":
                self._final_status.add(int(st.agent_id))
            else:  # a final status the agent took back (its clock's end was contradicted)
                self._final_status.discard(int(st.agent_id))
        return True

    # -- messages --------------------------------------------------------------------------
    def _publish_world(self, t: float) -> None:
        ob = msgs.cls("Obstacles")(
            sim_time=t, x=self.obstacles_perceived[:, 0].copy(), y=self.obstacles_perceived[:, 1].copy(),
            radius=np.array([o.radius for o in obstacle_list(self.scn)], float),
            uncertainty_m=float(self.scn.obstacle_uncertainty_m))
        self._pub_obstacles(msgs.encode(ob, "Obstacles"))
        if self.std is not None:
            self.std.publish_obstacles(t, np.c_[ob.x, ob.y, ob.radius])

    def _publish_clock(self, state: str) -> None:
        c = self._Clock(tick=self.tick, sim_time=self.tick * self.dt, mode=self.opt.mode, state=state)
        self._pub_clock(msgs.encode(c, "Clock"))

    def _publish_robot(self, i: int, st: W.RobotState, t: float) -> None:
        """Odom and LowState of tick ``self.tick``, packed straight from the state's arrays (contiguous
        float64 / bool views of RobotsIO's buffers, of the fields' lengths): ``msgs.encode``'s bytes."""
        tick = self.tick
        self._pub_odom[i](self._pack_odom(tick, t, i, st.pos.tobytes(), st.quat.tobytes(), st.vel.tobytes(),
                                          st.omega.tobytes()))
        self._pub_state[i](self._pack_lowstate(
            tick, t, i, st.q.tobytes(), st.dq.tobytes(), st.tau.tobytes(), st.quat.tobytes(), st.gyro.tobytes(),
            st.acc.tobytes(), st.contact.tobytes(), st.foot_force.tobytes()))

    # -- the loop -----------------------------------------------------------------------------
    def request_stop(self, reason: str = "stop requested") -> None:
        self.stop_reason = reason
        self._stop.set()

    def wait_for_agents(self) -> list[int]:
        """Block until every scenario agent's token is up (or the startup timeout); return the missing."""
        deadline = time.monotonic() + self.opt.startup_timeout_s
        while not self._stop.is_set():
            missing = [i for i in self.ids if not self.shims[i].alive]
            if not missing or time.monotonic() > deadline:
                return missing
            self._publish_clock("waiting")
            time.sleep(0.02)
        return [i for i in self.ids if not self.shims[i].alive]

    def _await_commands(self, t: float, states: dict[int, W.RobotState], deadline: float | None = None) -> None:
        """Wait for every live agent's LowCmd of this tick, until ``deadline`` (monotonic; default
        the lockstep timeout from now). Lockstep re-sends a LowState once if its answer is slow."""
        lockstep = deadline is None
        if lockstep:
            deadline = time.monotonic() + self.opt.lockstep_timeout_s
        resend_at = time.monotonic() + self.opt.lockstep_timeout_s / 4 if lockstep else math.inf
        for i in self.ids:
            sh = self.shims[i]
            with sh.cond:
                while sh.alive and not sh.has_tick(self.tick) and not self._stop.is_set():
                    now = time.monotonic()
                    if now >= deadline:
                        break
                    if now >= resend_at:  # a lost sample costs a resend, not a miss
                        resend_at = deadline
                        sh.cond.release()
                        try:
                            self._publish_robot(i, states[i], t)
                        finally:
                            sh.cond.acquire()
                        continue
                    sh.cond.wait(min(deadline, resend_at) - now)

    def _select_commands(self, t: float) -> None:
        for i in self.ids:
            sh = self.shims[i]
            with sh.cond:
                if not sh.alive:
                    if not sh.damping:
                        sh.damping, sh.damped_at = True, t
                        if sh.died_at is None:
                            sh.died_at = t
                            log.warning("agent %d died at t=%.3f s: robot %d in damping mode", i, t, i)
                    continue
                if sh.latest is None:
                    sh.damping = True  # alive but nothing commanded yet
                    sh.deadline_misses += 1
                    continue
                if sh.latest.tick != self.tick:  # late: the newest command is used
                    # lockstep: every late answer is a miss. realtime: a command one tick old
                    # is the asynchronous pipeline's normal latency (counted as late); older is a miss
                    if self.opt.mode == "lockstep" or sh.latest.tick < self.tick - 1:
                        sh.deadline_misses += 1
                    else:
                        sh.late_commands += 1
                sh.damping = False
                sh.applied = sh.latest

    def _disturb(self, t: float) -> None:
        """Each trunk's push at ``t``: the sum of the scenario's disturbances active then (zero: none).
        A tick with none active after one with none writes nothing (the zeros are there already)."""
        active = any(d.t <= t < d.t + d.duration_s for d in self.scn.disturbances)
        if not active and not self._pushed:
            return
        self._pushed = active
        forces = {i: np.zeros(3) for i in self.ids}
        for d in self.scn.disturbances:
            if d.t <= t < d.t + d.duration_s:
                forces[d.agent] += np.asarray(d.force, float)
        for i, f in forces.items():
            W.apply_push(self.data, self.world.robots[i], f)

    def step_once(self, deadline: float | None = None) -> None:
        """One tick: publish, measure, await the commands (lockstep: all of them, or the
        timeout; realtime: until ``deadline``), apply, step."""
        t = self.tick * self.dt
        m, d = self.model, self.data
        self._io.read()
        states = self._states
        for i in self.ids:
            self.shims[i].begin_tick(self.tick)
            self._publish_robot(i, states[i], t)
        if self.std is not None and self.std.due(self.tick):
            self.std.publish_state(t, states, d.geom_xpos)
        if self.tick % CLOCK_EVERY == 0:
            self._publish_clock("running")
        if self.tick % OBSTACLES_EVERY == 0:
            self._publish_world(t)
        self._measure(t)  # the state at t, measured while the agents compute their answers
        w0 = time.perf_counter()
        self._await_commands(t, states, None if self.opt.mode == "lockstep" else deadline)
        self.wait_timer.add((time.perf_counter() - w0) * 1e3)
        self._select_commands(t)
        for i, st, tau in zip(self.ids, self._io.states, self._io.tau_cmd):
            self.shims[i].torques(st.q, st.dq, out=tau)
        self._io.write_torques()
        self._disturb(t)
        mujoco.mj_step(m, d)
        self.tick += 1
        if self.recorder is not None:
            self.recorder.sim_ns = int(round(self.tick * self.dt * 1e9))

    def _measure(self, t: float) -> None:
        """The metrics of the state at ``t``: each trunk's COM (x, y), base height and tilt
        arccos(clip(1 - 2 (qx^2 + qy^2), -1, 1)) (numpy's arccos, over the n robots at once), the contacts."""
        d = self.data
        com = d.subtree_com.take(self._com_xy_idx)
        z, cos_tilt = [], []
        for bz, qx, qy in d.qpos.take(self._z_qx_qy_adr).tolist():
            c = 1.0 - 2.0 * (qx * qx + qy * qy)
            if c > 1.0:
                c = 1.0
            elif c < -1.0:
                c = -1.0
            z.append(bz)
            cos_tilt.append(c)
        tilt = np.arccos(np.array(cos_tilt, dtype=float))
        self.metrics.update(t, self.ids, com, z, tilt, W.classify_contacts(self.model, d, self.world))

    def run(self) -> dict[str, Any]:
        wall0 = time.monotonic()
        missing = self.wait_for_agents() if self.opt.wait_for_agents else []
        if missing:
            log.warning("agents %s never came up: their robots stay in damping mode", missing)
        self._publish_world(0.0)
        start = start0 = time.monotonic()  # start: tick 0's slot, moved on by each resync
        realtime = self.opt.mode == "realtime"
        resync_s = self.opt.realtime_resync_ms / 1e3
        while self.tick < self.n_ticks and not self._stop.is_set():
            t0 = time.perf_counter()
            if realtime:  # tick k's slot begins at start + k dt (0 when on time)
                late = time.monotonic() - (start + self.tick * self.dt)
                self.late_timer.add(max(late, 0.0) * 1e3)
                if late > resync_s:  # the world slows: this tick's slot is now
                    start += late
                    self.resyncs += 1
                    self.resync_lost_s += late
            self.step_once(start + (self.tick + 1) * self.dt if realtime else None)
            self.tick_timer.add((time.perf_counter() - t0) * 1e3)
            if self.opt.stop_when_decided and self.tick % CLOCK_EVERY == 0:
                self.decided = self._decided(self.tick * self.dt)
                if self.decided is not None:
                    break
            if realtime:
                ahead = start + self.tick * self.dt - time.monotonic()
                if ahead > 0:
                    time.sleep(ahead)
        completed = self.tick >= self.n_ticks or self.decided is not None
        self._measure(self.tick * self.dt)
        self._publish_clock("finished" if completed else "aborted")
        self._await_final_status()
        summary = build_summary(self.metrics, sim_time=self.tick * self.dt, wall_time=time.monotonic() - wall0,
                                completed=completed, shims=self.shims, agent_status=self.agent_status)
        summary["mode"] = self.opt.mode
        decided = self.decided
        if decided is None and completed and self.opt.stop_when_decided:
            # the duration ran out within settle_s of the last goal: decided at the end
            decided = self.metrics.decided(self.tick * self.dt, settle_s=0.0)
        summary["stop_reason"] = f"decided: {decided}" if decided is not None else \
            (None if completed else self.stop_reason)
        summary["rejected_messages"]["status"] = self.rejected_status
        summary["rejected_reasons"] = self._rejected_reasons()
        if self.recorder is not None:
            with self._status_lock:
                summary["recorder_refused"] = dict(sorted(self.recorder_refused.items()))
        if self._recorder_seen:
            with self._status_lock:
                summary["recorder_gaps"] = [dict(g) for g in self.recorder_gaps]
        summary["simhost_tick_ms"] = self.tick_timer.stats()
        summary["simhost_wait_ms"] = self.wait_timer.stats()
        if realtime:
            summary["simhost_tick_lateness_ms"] = self.late_timer.stats()
            summary["simhost_resyncs"] = self.resyncs
            summary["simhost_resync_lost_s"] = round(self.resync_lost_s, 6)
        summary["sim_seconds_per_wall_second"] = round(self.tick * self.dt / max(time.monotonic() - start0, 1e-9), 4)
        if self.out_dir is not None:
            write_summary(self.out_dir / "summary.json", summary)
        return summary

    def _rejected_reasons(self) -> dict[str, int]:
        """Every rejection by "<topic>.<reason>": the shims' (lowcmd), this loop's (status), the agents' statuses'."""
        out: dict[str, int] = {}

        def add(k: str, n: int) -> None:
            out[k] = out.get(k, 0) + n

        for sh in self.shims.values():
            with sh.cond:
                for r, n in sh.reject_reasons.items():
                    add(f"lowcmd.{r}", n)
        with self._status_lock:
            for r, n in self.rejected_status_reasons.items():
                add(f"status.{r}", n)
            for st in self.agent_status.values():
                for item in filter(None, str(getattr(st, "rejected_reasons", "")).split(",")):
                    k, _, n = item.partition("=")
                    if n.isdigit():
                        add(k, int(n))
        return dict(sorted(out.items()))

    def _await_final_status(self) -> None:
        deadline = time.monotonic() + self.opt.final_status_timeout_s
        while time.monotonic() < deadline:
            live = {i for i in self.ids if self.shims[i].alive}
            with self._status_lock:
                if live <= self._final_status:
                    return
            self._publish_clock("finished" if self.tick >= self.n_ticks or self.decided is not None else "aborted")
            time.sleep(0.02)

    def _decided(self, t: float) -> str | None:
        died = [i for i in self.ids if self.shims[i].died_at is not None]
        if died:
            return f"agent {died[0]} died"
        return self.metrics.decided(t, self.opt.settle_s)

    def close(self) -> None:
        if self.std is not None:
            self.std.close()
        if self.recorder is not None:
            self.recorder.close()
        self._token.close()

    # -- trajectories (tests, determinism) ----------------------------------------------------
    def qpos(self) -> np.ndarray:
        return self.data.qpos.copy()

