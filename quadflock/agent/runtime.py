"""Agent runtime: the edge where threads, pub/sub and the clock meet the controller.

Two threads (DESIGN.md): the WBC thread answers LowState k with LowCmd k; the NMPC
thread runs every ``ticks_per_step`` ticks and publishes a Plan on ``agent/<i>/plan``.
The WBC thread blocks on its queue, never spins (the GIL measurement in DESIGN.md).
In lockstep, the plan due at a step boundary is awaited before that tick's torques,
so a run does not depend on the machine's speed.

``threaded=False`` runs the same core synchronously inside the transport's callbacks:
with the in-process transport a whole episode is then one deterministic thread.
"""
from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Any

import numpy as np

from ..common import msgs
from ..common import plausibility as plaus
from ..common.config import FaultsCfg, RobotConfig
from ..common.faults import FaultyTransport
from ..common.keys import Keys, parse_alive
from ..common.ratelimit import IntakeBudget
from ..common.threads import name_os_thread
from ..common.timing import LoopTimer
from ..common.transport import Transport
from . import slots
from .consensus import consensus_cost
from .controller import Controller, PlanContext
from .nmpc_process import PlannerTimeout
from .osdcp import PlanBuffer
from .safety import SafetyChecker
from .state import Measurement, measure

log = logging.getLogger("quadflock.agent")

STATUS_EVERY = 100  # ticks: agent/<i>/status at 10 Hz

# What an agent receives, by topic: rejected_messages is counted per topic (AgentStatus.rejected_<topic>)
RECEIVED_TOPICS = ("lowstate", "odom", "plan", "obstacles", "clock")
OBSTACLES_MAX = 1000  # perceived obstacles one world/obstacles may carry (config.OBSTACLES_MAX)
FINISH_GRACE_S = 1.0  # after the clock's "finished": exit once LowState has been silent this long
FALLBACK_REASON_CHARS = 200  # AgentStatus.nmpc_fallback_reason: one line, at most this long
# What one key may bring in (ratelimit.IntakeBudget: samples per tick of the agent's clock, a burst saved),
# far above the genuine streams: LowState/Odom one a tick plus a resend, a plan every ticks_per_step ticks
# per neighbour, the clock every few ticks (every 20 ms at the end), obstacles now and then. Beyond it a
# sample is dropped before it is decoded, counted as <topic>.rate.
INTAKE_BUDGET = {"lowstate": (3.0, 1000), "odom": (3.0, 1000), "plan": (1.0, 100), "clock": (1.0, 100),
                 "obstacles": (1.0, 100)}
PLAN_KEYS_MAX = 256  # plan budgets kept per key (agent ids are u8); more keys share one


def plan_consensus_cost(x: np.ndarray, neighbours, robot: RobotConfig) -> float:
    """Eq. 15's consensus term, w sum_{k<N} U(x_k, p_hat_k), of a plan x (N+1, 12) against the neighbours'
    OSDCP estimates, taken as the NMPC's term takes them: the live ones whose prediction comes within
    ``hocbf.neighbour_range_m``, the nearest ``hocbf.max_neighbours`` (paper Fig. 6c; 0 with w = 0)."""
    c, hc = robot.consensus, robot.hocbf
    live = [e.xy for e in neighbours if e.alive]
    if not c.w or not live or not hc.max_neighbours:
        return 0.0
    x = np.asarray(x, float)
    pts = np.stack(live, axis=1)  # (N+1, M, 2)
    n = min(x.shape[0], pts.shape[0]) - 1
    pk = slots.pick(slots.approach_sq(pts[:n + 1], x[0, :2]), hc.neighbour_range_m ** 2, hc.max_neighbours)
    if not pk.used or n < 1:
        return 0.0
    return consensus_cost(x[:n, :2], pts[:n, pk.idx], c.w, c.eps, c.sigma, rho_lin=c.rho_lin_m)


class AgentCore:
    """Per-agent logic with no threads: LowState k + Odom k -> LowCmd k (and a Plan at step boundaries)."""

    def __init__(self, agent_id: int, robot: RobotConfig, controller: Controller, com_offset_body: np.ndarray,
                 ticks_per_step: int, neighbour_ids: tuple[int, ...] = (), obstacles: np.ndarray | None = None):
        self.id = agent_id
        # the team (OSDCP): neighbours' plans by stamp; the world: perceived obstacles (x, y, r),
        # known from the scenario at start and replaced by world/obstacles online
        self.neighbour_ids = tuple(neighbour_ids)
        self.team = PlanBuffer(agent_id, robot.nmpc.horizon, robot.nmpc.ts_s)
        self.obstacles = np.zeros((0, 3)) if obstacles is None else np.asarray(obstacles, float).reshape(-1, 3)
        self.late_neighbour_plans = 0
        self.worst_plan_age_steps = 0  # the stalest live neighbour plan any NMPC step used
        self.team_note = ""
        self.robot = robot
        self.controller = controller
        self.com_offset = np.asarray(com_offset_body, float)
        self.ticks_per_step = ticks_per_step
        self.wbc_timer = LoopTimer()
        self.nmpc_timer = LoopTimer()
        self.deadline_misses = 0
        self.rejected: dict[str, int] = {}
        self.rejected_reasons: dict[str, int] = {}  # "<topic>.<reason>" -> count
        self._reject_lock = threading.Lock()  # rejections come from the transport's threads and the WBC's
        self._LowCmd, self._Plan = msgs.cls("LowCmd"), msgs.cls("Plan")
        self.last_plan: Any = None
        self.placeholder_plan = False
        self.stale_plan_inputs = 0  # realtime: measurements replaced before the NMPC took them
        self.consensus_cost = 0.0  # of the newest NMPC plan (AgentStatus.consensus_cost)
        self.accel_releases = 0  # NMPC steps solved without the acceleration bound (AgentStatus.nmpc_accel_releases)
        self.nmpc_overruns = 0  # plans that took longer than nmpc.ts_s (AgentStatus.nmpc_overruns)
        self.nmpc_fallbacks = 0  # NMPC steps answered with the fallback plan (AgentStatus.nmpc_fallbacks)
        self.nmpc_fallback_reason = ""  # the latest fallback's step time and why (AgentStatus.nmpc_fallback_reason)
        self._step_ms = robot.nmpc.ts_s * 1e3
        self._degraded_seen = (0, 0, 0)  # overruns, ticks past the horizon, skipped inputs at the last status
        self.safety = SafetyChecker(robot.safety.stop_max_tilt_rad)
        self._damp_kd = np.full(12, float(robot.safety.damping_kd))
        self._zeros12 = np.zeros(12)

    def reject(self, topic: str, reason: str = "malformed") -> None:
        """One received sample dropped, never acted on; ``topic`` one of RECEIVED_TOPICS, ``reason``
        plausibility.reason's (malformed, tick_window, bounds, id, ...)."""
        key = f"{topic}.{reason}"
        with self._reject_lock:
            self.rejected[topic] = self.rejected.get(topic, 0) + 1
            self.rejected_reasons[key] = self.rejected_reasons.get(key, 0) + 1

    def is_plan_tick(self, tick: int) -> bool:
        return tick % self.ticks_per_step == 0

    def measure(self, ls: Any, od: Any) -> Measurement:
        return measure(ls, od, self.com_offset)

    def context(self, step: int) -> PlanContext:
        est = self.team.estimate(step)
        ages = [e.age_steps for e in est if e.alive]
        if ages and max(ages) > self.worst_plan_age_steps:
            self.worst_plan_age_steps = max(ages)
        stale = [f"{e.agent_id}: {'gone, held' if not e.alive else f'{e.age_steps} steps old'}"
                 for e in est if e.age_steps > 0 or not e.alive]
        self.team_note = ("stale neighbours " + ", ".join(stale)) if stale else ""
        return PlanContext(step, est, self.obstacles)

    def plan(self, m: Measurement) -> bytes:
        t0 = time.perf_counter()
        ctx = self.context(m.tick // self.ticks_per_step)
        r = self.controller.plan(m, ctx)
        ms = (time.perf_counter() - t0) * 1e3
        self.consensus_cost = (plan_consensus_cost(r.x, ctx.neighbours, self.robot) * r.consensus_gain
                               if r.timed else 0.0)
        if r.timed:
            self.nmpc_timer.add(ms)
        self.accel_releases += bool(r.accel_released)
        if r.timed and ms > self._step_ms:  # longer than the 100 Hz step it plans (realtime: a deadline missed)
            self.nmpc_overruns += 1
        self.placeholder_plan = not r.timed
        if int(r.status) == self._Plan.STATUS_FALLBACK:
            self.nmpc_fallbacks += 1
            why = r.message.splitlines()[0] if r.message else "no reason given"
            self.nmpc_fallback_reason = f"{m.t:.3f} s: {why}"[:FALLBACK_REASON_CHARS]
        self.last_plan = self._Plan(step=m.tick // self.ticks_per_step, sim_time=m.t, agent_id=self.id,
                                    horizon=r.x.shape[0] - 1, ts=self.robot.nmpc.ts_s, x=r.x.ravel(),
                                    u=r.u.ravel(), status=r.status, solver=r.solver, solve_ms=ms)
        return msgs.encode(self.last_plan, "Plan")

    def command(self, m: Measurement) -> bytes:
        if self.safety.check(m.t, m.base_quat) is not None:  # latched: joint damping, no controller
            z = self._zeros12
            cmd = self._LowCmd(tick=m.tick, robot_id=self.id, tau=z, q_des=z, dq_des=z, kp=z, kd=self._damp_kd)
            return msgs.encode(cmd, "LowCmd")
        c = self.controller.command(m)
        cmd = self._LowCmd(tick=m.tick, robot_id=self.id, tau=c.tau, q_des=c.q_des, dq_des=c.dq_des,
                           kp=c.kp, kd=c.kd)
        return msgs.encode(cmd, "LowCmd")

    def degraded_note(self) -> str:
        """What slipped since the previous call (realtime): NMPC steps longer than their step, NMPC
        inputs replaced before the solver took them (a step skipped, not queued), WBC ticks past the
        own plan's horizon (its last knot held); "" when nothing did."""
        stale = int(getattr(self.controller, "stale_plan_ticks", 0))
        now = (self.nmpc_overruns, stale, self.stale_plan_inputs)
        over, past, skipped = (a - b for a, b in zip(now, self._degraded_seen))
        self._degraded_seen = now
        parts = [f"{over} NMPC steps over {self._step_ms:g} ms" if over else "",
                 f"{skipped} NMPC inputs skipped" if skipped else "",
                 f"{past} WBC ticks past the plan's horizon" if past else ""]
        parts = [p for p in parts if p]
        return ("degraded: " + ", ".join(parts)) if parts else ""

    def status(self, sim_time: float, final: bool = False, realtime: bool = False) -> bytes:
        """The AgentStatus; ``realtime``: its note also says what slipped since the last one
        (``degraded_note``; in lockstep nothing waits on the NMPC, so nothing degrades)."""
        stopped = self.safety.reason
        mode = "final" if final else ("safety_stop" if stopped else self.controller.mode)
        degraded = self.degraded_note() if realtime and not final else ""
        note = stopped or ("NMPC placeholder: the plan repeats the measured state" if self.placeholder_plan
                           else "; ".join(n for n in (degraded, self.team_note) if n))
        with self._reject_lock:
            rejected, reasons = dict(self.rejected), sorted(self.rejected_reasons.items())
        st = msgs.cls("AgentStatus")(
            sim_time=sim_time, agent_id=self.id, mode=mode, controller=self.controller.name,
            nmpc_solve_ms=self.nmpc_timer.to_msg(), wbc_tick_ms=self.wbc_timer.to_msg(),
            deadline_misses=self.deadline_misses, feasible=True,
            rejected_messages=sum(rejected.values()), note=note,
            **{f"rejected_{t}": rejected.get(t, 0) for t in RECEIVED_TOPICS},
            worst_plan_age_steps=self.worst_plan_age_steps,
            worst_plan_age_s=(self.worst_plan_age_steps + 1) * self.robot.nmpc.ts_s,
            consensus_cost=self.consensus_cost,
            rejected_reasons=",".join(f"{k}={v}" for k, v in reasons),
            nmpc_timeouts=int(getattr(getattr(self.controller, "planner", None), "timeouts", 0)),
            wbc_fallbacks=int(getattr(self.controller, "wbc_failures", 0)),
            nmpc_accel_releases=self.accel_releases, nmpc_overruns=self.nmpc_overruns,
            wbc_stale_plan_ticks=int(getattr(self.controller, "stale_plan_ticks", 0)),
            wbc_held_ticks=int(getattr(self.controller, "held_ticks", 0)), nmpc_fallbacks=self.nmpc_fallbacks,
            nmpc_fallback_reason=self.nmpc_fallback_reason)
        return msgs.encode(st, "AgentStatus")


class AgentRuntime:
    """``faults``: network faults on what this agent receives (a scenario's ``faults:``); the
    transport is then wrapped in a FaultyTransport (seeded by ``faults.seed``, else
    ``fault_seed``) that this runtime closes. A FaultyTransport given as ``transport`` works too."""

    def __init__(self, core: AgentCore, transport: Transport, keys: Keys, *, threaded: bool = True,
                 lockstep: bool = True, idle_timeout_s: float = 30.0, plan_wait_s: float = 0.2,
                 faults: FaultsCfg | None = None, fault_seed: int = 0):
        self.plan_wait_s = plan_wait_s
        self._own_faults = False
        if faults is not None and faults.any:
            seed = faults.seed if faults.seed is not None else fault_seed
            transport = FaultyTransport(transport, faults.specs(), keys, seed=seed * 1000 + core.id,
                                        owner=f"agent/{core.id}", owner_id=core.id, clock=faults.clock,
                                        owns_inner=False)
            self._own_faults = True
        self.faults = transport if isinstance(transport, FaultyTransport) else None
        if self.faults is not None:
            self.faults.on_withheld(self._on_withheld)
        self.core, self.tx, self.keys = core, transport, keys
        self.threaded, self.lockstep = threaded, lockstep
        self.idle_timeout_s = idle_timeout_s
        i = core.id
        self._pub_cmd = transport.publisher(keys.lowcmd(i))
        self._pub_plan = transport.publisher(keys.plan(i))
        self._pub_status = transport.publisher(keys.status(i))
        self._ls: dict[int, Any] = {}
        self._od: dict[int, Any] = {}
        self._answered: tuple[int, bytes] | None = None
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._nmpc_in: queue.SimpleQueue = queue.SimpleQueue()
        self._nmpc_done = threading.Event()
        self._nmpc_slot_lock = threading.Lock()
        self._nmpc_pending: Measurement | None = None
        self.done = threading.Event()
        self.exit_code = 0
        self.exit_reason = ""
        self._simhost_seen = False
        self._last_t = 0.0
        # the receiver's own clock (plausibility.TickClock): every stamp is checked against it
        self.clock = plaus.TickClock(core.robot.wbc.rate_hz)
        self._sizes = {"ls": msgs.fixed_size("LowState"), "od": msgs.fixed_size("Odom")}
        rate = core.robot.wbc.rate_hz
        self.budgets = {t: IntakeBudget(n, b, rate) for t, (n, b) in INTAKE_BUDGET.items()}
        self._plan_budgets: dict[str, IntakeBudget] = {}  # per neighbour key
        self._finish_pending: tuple[str, int, float] | None = None  # a clock's (state, tick, sim_time)
        self._threads: list[threading.Thread] = []

    # -- intake ---------------------------------------------------------------------------
    def start(self) -> None:
        k, i = self.keys, self.core.id
        if self.threaded:
            self._threads = [threading.Thread(target=self._wbc_loop, name=f"wbc-{i}", daemon=True),
                             threading.Thread(target=self._nmpc_loop, name=f"nmpc-{i}", daemon=True)]
            for t in self._threads:
                t.start()
        self.tx.subscribe(k.lowstate(i), lambda _k, b: self._on_state("ls", b))
        self.tx.subscribe(k.odom(i), lambda _k, b: self._on_state("od", b))
        self.tx.subscribe(k.clock, self._on_clock)
        self.tx.subscribe(k.plan("*"), self._on_plan)
        self.tx.subscribe(k.obstacles, self._on_obstacles)
        self.tx.watch_alive(k.alive("agent", "*"), self._on_agent_alive)
        self.tx.watch_alive(k.alive("simhost", "*"), self._on_simhost)
        self._token = self.tx.declare_token(k.alive("agent", i))

    def _on_state(self, kind: str, payload: bytes) -> None:
        """LowState (``ls``) or Odom (``od``) off the transport: within its key's budget, to the WBC
        thread's queue (threaded) or straight into the intake."""
        if not self._within("lowstate" if kind == "ls" else "odom"):
            return
        if self.threaded:
            self._q.put((kind, payload))
        else:
            self._intake(kind, payload)

    def _within(self, topic: str, budget: IntakeBudget | None = None) -> bool:
        """The key's intake budget (INTAKE_BUDGET) allows one more sample; else it is counted as ``rate``."""
        if (budget or self.budgets[topic]).take(self.clock.latest, time.monotonic()):
            return True
        self.core.reject(topic, "rate")
        return False

    def _plan_budget(self, key: str) -> IntakeBudget:
        b = self._plan_budgets.get(key)
        if b is None:
            if len(self._plan_budgets) >= PLAN_KEYS_MAX:
                return self.budgets["plan"]
            n, burst = INTAKE_BUDGET["plan"]
            b = self._plan_budgets[key] = IntakeBudget(n, burst, self.clock.rate_hz)
        return b

    def _on_plan(self, key: str, payload: bytes) -> None:
        if not self._within("plan", self._plan_budget(key)):
            return
        try:
            p = msgs.decode_checked(payload, "Plan")
            if key != self.keys.plan(int(p.agent_id)):
                raise plaus.Implausible(f"id: Plan.agent_id {p.agent_id} on {key}")
            # a step beyond the receiver's clock would evict the genuine plans (PlanBuffer keeps the newest)
            self.clock.check(int(p.step) * self.core.ticks_per_step - self.core.ticks_per_step, "Plan.step")
            x = p.x.reshape(int(p.horizon) + 1, 12)
            plaus.check_plan_states(x)
        except (msgs.MessageError, ValueError) as exc:
            self.core.reject("plan", plaus.reason(exc))
            return
        self.core.team.offer(int(p.agent_id), int(p.step), x, float(p.ts))

    def _on_withheld(self, key: str, payload: bytes, _kind: str) -> None:
        """A plan the fault injector dropped or delays: lockstep does not wait for it."""
        if not key.endswith("/plan"):
            return
        try:
            p = msgs.decode_checked(payload, "Plan")
        except msgs.MessageError:
            return  # it would be rejected on arrival anyway
        if key == self.keys.plan(int(p.agent_id)):
            self.core.team.withhold(int(p.agent_id), int(p.step))

    def _on_obstacles(self, _key: str, payload: bytes) -> None:
        if not self._within("obstacles"):
            return
        try:
            o = msgs.decode_checked(payload, "Obstacles")
            plaus.check_obstacles(o, OBSTACLES_MAX)
        except msgs.MessageError as exc:
            self.core.reject("obstacles", plaus.reason(exc))
            return
        self.core.obstacles = np.c_[o.x, o.y, o.radius]

    def _on_agent_alive(self, key: str, alive: bool) -> None:
        parsed = parse_alive(key)
        if parsed is not None and parsed[1].isdigit():
            self.core.team.set_alive(int(parsed[1]), alive)

    def _on_clock(self, _key: str, payload: bytes) -> None:
        if not self._within("clock"):
            return
        try:
            c = msgs.decode_checked(payload, "Clock")
            self.clock.check(int(c.tick), "Clock.tick")
            if c.state in ("finished", "aborted") and self.clock.latest is not None and int(c.tick) <= self.clock.latest:
                raise plaus.Implausible(f"tick_window: Clock {c.state} at tick {c.tick}, "
                                        f"not after the last tick answered ({self.clock.latest})")
        except msgs.MessageError as exc:
            self.core.reject("clock", plaus.reason(exc))
            return
        if c.state in ("finished", "aborted") and not self.done.is_set() and self._finish_pending is None:
            # Only the sim-host ends a run: a genuine end is followed by silence (no LowState at or after
            # its tick) and the sim-host's exit; a forged one is contradicted by the next ticks. Until
            # then the agent keeps answering; its final status goes out now (the sim-host waits for it).
            self._finish_pending = (str(c.state), int(c.tick), float(c.sim_time))
            try:
                self._pub_status(self.core.status(float(c.sim_time), final=True))
            except Exception:  # the session may already be closing
                pass
            if not self.threaded:  # in-process: one bus, no outsider; the run ends with the callback
                self._finish(0, f"sim-host says {c.state}", float(c.sim_time))
            else:  # the WBC loop now waits FINISH_GRACE_S, not idle_timeout_s
                self._q.put(("wake", b""))

    def _confirm_finish(self) -> None:
        if self._finish_pending is not None and not self.done.is_set():
            state, _tick, t = self._finish_pending
            self._finish(0, f"sim-host says {state}", t)

    def _on_simhost(self, _key: str, alive: bool) -> None:
        if alive:
            self._simhost_seen = True
        elif self._finish_pending is not None:
            self._confirm_finish()
        elif self._simhost_seen and not self.done.is_set():
            self._finish(2, "the sim-host vanished", self._last_t)

    def _finish(self, code: int, reason: str, t: float) -> None:
        self.exit_code, self.exit_reason = code, reason
        try:
            self._pub_status(self.core.status(t, final=True))
        except Exception:  # the session may already be closing
            pass
        self.done.set()
        self._q.put(("stop", b""))
        self._nmpc_in.put(None)

    def _intake(self, kind: str, payload: bytes, act: bool = True) -> None:
        """Decode one sample; when LowState k and Odom k are both in, answer tick k
        (``act=False``: only store it; the WBC loop answers the newest tick of a backlog)."""
        short = "LowState" if kind == "ls" else "Odom"
        try:
            if not isinstance(payload, (bytes, bytearray, memoryview)) or len(payload) != self._sizes[kind]:
                # fixed-size types: junk of another length costs no decode
                raise msgs.MessageError(f"{short}: not {self._sizes[kind]} bytes")
            m = msgs.decode_checked(payload, short)
            plaus.check_id(m.robot_id, self.core.id, f"{short}.robot_id")
            self.clock.check(int(m.tick), f"{short}.tick")
            (plaus.check_lowstate if kind == "ls" else plaus.check_odom)(m)
        except msgs.MessageError as exc:
            self.core.reject("lowstate" if kind == "ls" else "odom", plaus.reason(exc))
            return
        tick = int(m.tick)
        if self._finish_pending is not None and tick >= self._finish_pending[1]:
            # a tick at or after the clock's end: that end was not the sim-host's
            self._finish_pending = None
            self.core.reject("clock", "contradicted")
        if self._answered is not None and tick == self._answered[0]:
            if kind == "ls":  # a resend: answer the same
                self._pub_cmd(self._answered[1])
            return
        if self._answered is not None and tick < self._answered[0]:
            return  # stale
        (self._ls if kind == "ls" else self._od)[tick] = m
        if act and tick in self._ls and tick in self._od:
            ls, od = self._ls.pop(tick), self._od.pop(tick)
            for d in (self._ls, self._od):  # anything older is stale now
                for k in [k for k in d if k < tick]:
                    del d[k]
            self._tick(ls, od)

    def _tick(self, ls: Any, od: Any) -> None:
        t0 = time.perf_counter()
        core = self.core
        tick = int(ls.tick)
        self._last_t = float(ls.sim_time)
        self.clock.advance(tick)
        m = core.measure(ls, od)
        if core.is_plan_tick(tick) and self.lockstep and tick > 0 and core.neighbour_ids:
            # OSDCP in lockstep: the plans stamped t-1 of every live neighbour, by stamp
            late = core.team.wait_for(tick // core.ticks_per_step - 1, list(core.neighbour_ids),
                                      self.plan_wait_s)
            core.late_neighbour_plans += len(late)
        if core.is_plan_tick(tick):
            if self.threaded:
                if self.lockstep:
                    self._nmpc_done.clear()
                    self._nmpc_in.put(m)
                    self._nmpc_done.wait()
                else:  # the newest measurement replaces one the NMPC has not started on
                    with self._nmpc_slot_lock:
                        stale = self._nmpc_pending is not None
                        self._nmpc_pending = m
                    if stale:
                        self.core.stale_plan_inputs += 1
                    else:
                        self._nmpc_in.put("slot")
            else:
                self._pub_plan(core.plan(m))
        t1 = time.perf_counter()  # the WBC tick: measurement to published command, the plan excluded
        payload = core.command(m)
        self._pub_cmd(payload)
        self._answered = (tick, payload)
        core.wbc_timer.add((time.perf_counter() - t1 + (t1 - t0 if not core.is_plan_tick(tick) else 0.0)) * 1e3)
        if tick % STATUS_EVERY == 0:
            self._pub_status(core.status(float(ls.sim_time), realtime=not self.lockstep))

    # -- threads -----------------------------------------------------------------------
    def _wbc_loop(self) -> None:
        name_os_thread(f"qf-wbc-{self.core.id}")
        while not self.done.is_set():
            try:
                kind, payload = self._q.get(timeout=self.idle_timeout_s if self._finish_pending is None
                                            else FINISH_GRACE_S)
            except queue.Empty:
                if self._finish_pending is not None:
                    self._confirm_finish()
                    return
                if not self.done.is_set():
                    self._finish(3, f"no LowState for {self.idle_timeout_s:.0f} s", self._last_t)
                return
            if kind == "stop":
                return
            if kind == "wake":
                continue
            # Behind the clock (realtime): take everything that is waiting and answer only the
            # newest complete tick; answering a backlog in order would never catch up.
            backlog = []
            while True:
                try:
                    backlog.append(self._q.get_nowait())
                except queue.Empty:
                    break
            if not backlog:
                self._intake(kind, payload)
                continue
            backlog.insert(0, (kind, payload))
            if any(k == "stop" for k, _ in backlog):
                return
            for k, p in backlog:
                if k != "wake":
                    self._intake(k, p, act=False)
            both = sorted(set(self._ls) & set(self._od))
            if both:
                tick = both[-1]
                ls, od = self._ls.pop(tick), self._od.pop(tick)
                for d in (self._ls, self._od):
                    for old in [o for o in d if o < tick]:
                        del d[old]
                self._tick(ls, od)

    def _nmpc_loop(self) -> None:
        name_os_thread(f"qf-nmpc-{self.core.id}")
        while True:
            item = self._nmpc_in.get()
            if item is None:
                self._nmpc_done.set()
                return
            if item == "slot":
                with self._nmpc_slot_lock:
                    item, self._nmpc_pending = self._nmpc_pending, None
            try:
                self._pub_plan(self.core.plan(item))
            except PlannerTimeout as exc:  # bounded: counted (AgentStatus.nmpc_timeouts), the last plan stays
                log.warning("agent %d: %s", self.core.id, exc)
            except Exception:
                log.exception("agent %d: NMPC step failed", self.core.id)
            finally:
                self._nmpc_done.set()

    def wait(self, timeout: float | None = None) -> int:
        self.done.wait(timeout)
        for t in self._threads:
            t.join(timeout=2.0)
        return self.exit_code

    def close(self) -> None:
        self._token.close()
        if self._own_faults:
            self.faults.close()
