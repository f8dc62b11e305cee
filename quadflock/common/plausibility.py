"""Plausibility of well-formed messages: stamps against the receiver's own clock, states
against physical bounds (DESIGN.md, "Contracts": well-formed is not enough).

``msgs.decode_checked`` refuses what is malformed or non-finite; this module refuses what is
finite and well-formed but cannot be a robot's: a tick far ahead of (or behind) the clock the
receiver keeps, a position outside the world, a velocity no A1 reaches. Each check raises
``Implausible`` (a ``MessageError``) whose text starts with the reason the receiver counts it
under (``tick_window``, ``bounds``, ``id``), so a rejected message is dropped and counted,
never acted on and never "the latest".
"""
from __future__ import annotations

import time

import numpy as np

from .msgs import MessageError

# A receiver's clock lets a stamp lead its newest accepted tick by SLACK_TICKS plus twice the
# ticks the wall clock allows since then (a sim-host faster than wall time waits for its
# agents in lockstep, so genuine ticks never lead by more); before the first tick, stamps up to
# START_TICKS are taken (the sim-host starts at 0). Stamps more than PAST_TICKS behind are refused.
SLACK_TICKS = 20
START_TICKS = 1000
PAST_TICKS = 10_000

# Physical bounds, generous for an A1 in MuJoCo (falls and impacts included); finite values
# beyond them (1e300) would stall the controller's QP.
WORLD_HALF_EXTENT_M = 1.0e4   # |x|, |y| of a position
WORLD_Z_M = (-1.0e3, 1.0e3)
LINEAR_VELOCITY_MAX = 100.0   # m/s
ANGULAR_VELOCITY_MAX = 1.0e3  # rad/s (trunk, and joints)
JOINT_POSITION_MAX = 50.0     # rad (the A1's joints turn less than one revolution; wrapped encoders aside)
OBSTACLE_RADIUS_MAX_M = 1.0e3
FOOT_FORCE_MAX_N = 1.0e4      # N: a touch sensor's normal force (an A1 weighs ~135 N; a hard landing is < 1e3)


class Implausible(MessageError):
    """Well-formed, finite, and not a robot's: its text starts with the reason (``reason: detail``)."""


def reason(exc: Exception) -> str:
    """The counting key of a rejection: an Implausible's reason, else ``malformed``."""
    if isinstance(exc, Implausible):
        return str(exc).split(":", 1)[0]
    return "malformed"


class TickClock:
    """The receiver's own clock: the newest tick it accepted, and when (wall, monotonic)."""

    __slots__ = ("rate_hz", "latest", "_wall")

    def __init__(self, rate_hz: float):
        self.rate_hz = float(rate_hz)
        self.latest: int | None = None
        self._wall = 0.0

    def horizon(self, now: float | None = None) -> int:
        """The largest tick a genuine stamp can carry now."""
        if self.latest is None:
            return START_TICKS
        now = time.monotonic() if now is None else now
        return self.latest + SLACK_TICKS + int(2.0 * self.rate_hz * max(now - self._wall, 0.0))

    def check(self, tick: int, what: str) -> None:
        """Raise Implausible unless ``tick`` lies within the window around this clock."""
        if tick > self.horizon():
            raise Implausible(f"tick_window: {what} {tick} leads the receiver's tick {self.latest}")
        if self.latest is not None and tick < self.latest - PAST_TICKS:
            raise Implausible(f"tick_window: {what} {tick} trails the receiver's tick {self.latest}")

    def advance(self, tick: int) -> None:
        """A tick was accepted and acted on."""
        if self.latest is None or tick > self.latest:
            self.latest = tick
        self._wall = time.monotonic()


def _max_abs(v) -> float:
    return max(map(abs, v.tolist()), default=0.0)


def _within(v, bound: float, what: str) -> None:
    m = _max_abs(v)
    if m > bound:
        raise Implausible(f"bounds: {what} |value| {m:.3g} > {bound:g}")


def check_position(p, what: str) -> None:
    x, y, z = p.tolist()
    if abs(x) > WORLD_HALF_EXTENT_M or abs(y) > WORLD_HALF_EXTENT_M or not WORLD_Z_M[0] <= z <= WORLD_Z_M[1]:
        raise Implausible(f"bounds: {what} {[x, y, z]} outside the world")


def check_odom(m) -> None:
    check_position(m.position, "Odom.position")
    _within(m.linear_velocity, LINEAR_VELOCITY_MAX, "Odom.linear_velocity")
    _within(m.angular_velocity, ANGULAR_VELOCITY_MAX, "Odom.angular_velocity")


def check_lowstate(m) -> None:
    """The fields the controller acts on (agent/state.py measure: q, dq; foot_force, which blind
    locomotion's touch-down reads, gait.touching); the IMU is logged only."""
    _within(m.q, JOINT_POSITION_MAX, "LowState.q")
    _within(m.dq, ANGULAR_VELOCITY_MAX, "LowState.dq")
    _within(m.foot_force, FOOT_FORCE_MAX_N, "LowState.foot_force")


def check_plan_states(x: np.ndarray) -> None:
    """A plan's predicted states (N+1, 12): positions in the world, velocities within limits."""
    if np.abs(x[:, 0:2]).max() > WORLD_HALF_EXTENT_M:
        raise Implausible("bounds: Plan.x position outside the world")
    if np.abs(x[:, 3:6]).max() > LINEAR_VELOCITY_MAX:
        raise Implausible(f"bounds: Plan.x velocity > {LINEAR_VELOCITY_MAX:g}")
    if np.abs(x[:, 9:12]).max() > ANGULAR_VELOCITY_MAX:
        raise Implausible(f"bounds: Plan.x angular velocity > {ANGULAR_VELOCITY_MAX:g}")


def check_obstacles(m, max_count: int) -> None:
    if m.x.size > max_count:
        raise Implausible(f"bounds: Obstacles: {m.x.size} obstacles > {max_count}")
    for v, bound, what in ((m.x, WORLD_HALF_EXTENT_M, "x"), (m.y, WORLD_HALF_EXTENT_M, "y"),
                           (m.radius, OBSTACLE_RADIUS_MAX_M, "radius")):
        if v.size and np.abs(v).max() > bound:
            raise Implausible(f"bounds: Obstacles.{what} > {bound:g}")


def check_id(got: int, expected: int, what: str) -> None:
    if int(got) != int(expected):
        raise Implausible(f"id: {what} {got} on the key of {expected}")


# AgentStatus counters by what they count: one per WBC tick at most, one per NMPC step at most
STATUS_TICK_COUNTS = ("deadline_misses", "wbc_fallbacks", "wbc_stale_plan_ticks", "wbc_held_ticks")
STATUS_STEP_COUNTS = ("nmpc_timeouts", "nmpc_accel_releases", "nmpc_overruns", "worst_plan_age_steps",
                      "nmpc_fallbacks")
# AgentStatus text fields, each at most STATUS_TEXT_CHARS long (they end in summary.json)
STATUS_TEXTS = ("mode", "controller", "note", "rejected_reasons", "nmpc_fallback_reason")
STATUS_TEXT_CHARS = 4096


def check_status_counts(st, ticks: int, ticks_per_step: int) -> None:
    """An AgentStatus's counters against the receiver's clock: with ``ticks`` ticks run (plus
    SLACK_TICKS of lead), an agent cannot have counted more WBC ticks (nor more NMPC steps) than
    that; timing statistics are ordered (median <= p95 <= p99 <= max) and count no more samples;
    text fields (STATUS_TEXTS) are at most STATUS_TEXT_CHARS long.
    The rejection counters are not bounded (a flood of forged messages counts as it comes)."""
    n_ticks = int(ticks) + SLACK_TICKS
    n_steps = n_ticks // max(int(ticks_per_step), 1) + 1
    for bound, names in ((n_ticks, STATUS_TICK_COUNTS), (n_steps, STATUS_STEP_COUNTS)):
        for name in names:
            v = int(getattr(st, name))
            if v > bound:
                raise Implausible(f"bounds: AgentStatus.{name} {v} > {bound} at tick {ticks}")
    for name in STATUS_TEXTS:
        n = len(str(getattr(st, name)))
        if n > STATUS_TEXT_CHARS:
            raise Implausible(f"bounds: AgentStatus.{name} is {n} characters > {STATUS_TEXT_CHARS}")
    for name, bound in (("wbc_tick_ms", n_ticks), ("nmpc_solve_ms", n_steps)):
        t = getattr(st, name)
        if int(t.count) > bound:
            raise Implausible(f"bounds: AgentStatus.{name}.count {int(t.count)} > {bound} at tick {ticks}")
        if not 0.0 <= t.median <= t.p95 <= t.p99 <= t.max:
            raise Implausible(f"bounds: AgentStatus.{name}: median, p95, p99, max not ordered and >= 0")

