"""The hardware-interface shim: what a real A1's low-level board does, per robot.

Takes LowCmd (validated: right robot, finite, right shape; anything else is dropped and
counted), turns it into motor torques at every physics step as Unitree's LowCmd
defines them, ``tau + kp (q_des - q) + kd (dq_des - dq)``, and falls back to the
damping mode ``-kd_damp * dq`` whenever no live agent commands the robot, and whenever
its newest command is more than ``command_timeout_ticks`` older than the tick being
stepped (a live but silent agent: stalled, cut off, or its commands dropped), as a real
A1's board does when commands stop. A real robot
replaces this module (and the MuJoCo world) with a bridge that speaks the same topics.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from ..common import msgs
from ..common.ratelimit import TickBudget

LOWCMD_PER_TICK = 16  # LowCmd samples a robot's key may bring per tick (genuine: 1-3); the rest dropped undecoded

LOWCMD_BYTES = msgs.fixed_size("LowCmd")  # every LowCmd's CDR length


@dataclass
class Command:
    tick: int
    tau: np.ndarray
    q_des: np.ndarray
    dq_des: np.ndarray
    kp: np.ndarray
    kd: np.ndarray


@dataclass
class RobotShim:
    """Command state of one robot. ``offer`` runs on transport threads; the rest on the sim loop."""

    robot_id: int
    tau_limit: np.ndarray
    damping_kd: float
    cond: threading.Condition = field(default_factory=threading.Condition)
    latest: Command | None = None
    applied: Command | None = None
    alive: bool = False
    damping: bool = True
    rejected: int = 0
    reject_reasons: dict[str, int] = field(default_factory=dict)
    received: int = 0
    deadline_misses: int = 0
    late_commands: int = 0  # realtime: answered one tick late (used for the next step)
    died_at: float | None = None
    damped_at: float | None = None
    current_tick: int | None = None  # set by the sim loop; a command for a later tick is refused
    command_timeout_ticks: int = 50  # 50 ms at 1 kHz: an older command is not applied, the robot is damped
    stale_ticks: int = 0  # physics steps damped because the newest command was too old
    budget: TickBudget = field(default_factory=lambda: TickBudget(LOWCMD_PER_TICK))

    def begin_tick(self, tick: int) -> None:
        with self.cond:
            self.current_tick = tick

    def offer(self, payload: bytes) -> bool:
        """Validate a LowCmd payload; keep it if good (True), count it if not (False). Over this tick's
        budget or of the wrong length, it is refused before it is decoded."""
        try:
            if self.current_tick is not None and not self.budget.take(self.current_tick):
                raise msgs.MessageError(f"rate: over {LOWCMD_PER_TICK} LowCmd samples in tick {self.current_tick}")
            if not isinstance(payload, (bytes, bytearray, memoryview)) or len(payload) != LOWCMD_BYTES:
                raise msgs.MessageError(f"LowCmd: {len(payload) if hasattr(payload, '__len__') else '?'} bytes, "
                                        f"not {LOWCMD_BYTES}")
            m = msgs.decode(payload, "LowCmd")
            if int(m.robot_id) != self.robot_id:
                raise msgs.MessageError(f"LowCmd.robot_id: {m.robot_id} on robot {self.robot_id}'s topic")
            if min(m.kp.tolist()) < 0.0 or min(m.kd.tolist()) < 0.0:  # finite (decode checks): some gain < 0
                raise msgs.MessageError("LowCmd.kp/kd: negative gain")
            now = self.current_tick
            if now is not None and int(m.tick) > now:
                raise msgs.MessageError(f"LowCmd.tick: {m.tick} answers a tick not yet published (now {now})")
        except msgs.MessageError as exc:
            with self.cond:
                self.rejected += 1
                reason = str(exc).split(":", 1)[0]
                self.reject_reasons[reason] = self.reject_reasons.get(reason, 0) + 1
            return False
        cmd = Command(int(m.tick), m.tau, m.q_des, m.dq_des, m.kp, m.kd)
        with self.cond:
            if self.latest is None or cmd.tick >= self.latest.tick:
                self.latest = cmd
            self.received += 1
            self.cond.notify_all()
        return True

    def has_tick(self, tick: int) -> bool:
        return self.latest is not None and self.latest.tick == tick

    def torques(self, q: np.ndarray, dq: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Motor torques for this physics step (wire order), finite and within limits; into ``out``
        (a float64 array of dq's shape) if given."""
        cmd = self.applied
        stale = (cmd is not None and self.current_tick is not None
                 and self.current_tick - cmd.tick > self.command_timeout_ticks)
        if stale and not self.damping:
            self.stale_ticks += 1
        if self.damping or cmd is None or stale:
            tau = -self.damping_kd * dq
        else:
            tau = cmd.tau + cmd.kp * (cmd.q_des - q) + cmd.kd * (cmd.dq_des - dq)
            if not _finite(tau):  # finite inputs can still overflow
                tau = -self.damping_kd * dq
        return tau.clip(-self.tau_limit, self.tau_limit, out=out)


def _finite(a: np.ndarray) -> bool:
    """Whether every value of the float array ``a`` is finite: its dot product with zeros is
    (inf * 0 and nan * 0 are nan; a finite value times 0 is 0)."""
    return math.isfinite(a.dot(_zeros(a.size))) if a.ndim == 1 else bool(np.isfinite(a).all())


@lru_cache(maxsize=8)
def _zeros(n: int) -> np.ndarray:
    return np.zeros(n)
