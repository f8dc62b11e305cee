"""A per-key budget on what a receiver takes in, counted against its own clock (issue 15, floods).

A receiver that knows its tick (the sim-host's shims) gives each key ``per_tick`` samples per
tick; beyond that a sample is dropped before it is decoded, at the cost of a counter, so a flood
on one key costs the rest of the team next to nothing. The budget is far above any genuine
stream (one LowCmd per tick, its resend answer, a late one in realtime).
"""
from __future__ import annotations


class TickBudget:
    """``take(tick)``: True while this tick's budget lasts; the count restarts when the tick changes."""

    __slots__ = ("per_tick", "_tick", "_n", "dropped")

    def __init__(self, per_tick: int):
        if per_tick < 1:
            raise ValueError(f"TickBudget.per_tick: must be >= 1, got {per_tick}")
        self.per_tick = int(per_tick)
        self._tick: int | None = None
        self._n = 0
        self.dropped = 0

    def take(self, tick: int | None) -> bool:
        if tick != self._tick:
            self._tick, self._n = tick, 0
        self._n += 1
        if self._n > self.per_tick:
            self.dropped += 1
            return False
        return True


class IntakeBudget:
    """A token bucket a receiver without its own clock (an agent) keeps per key: ``per_tick`` samples
    for every tick the receiver's clock advances or every ``1/rate_hz`` s of wall time, whichever is
    more, up to ``burst`` saved. Tick-refilled, a lockstep run faster than wall time never runs dry;
    wall-refilled, neither does a receiver whose clock stalls (a slow solve: the sim-host resends) or
    that is handed a backlog at once. A flood on the key gets ``burst`` samples through, then
    ``per_tick`` a tick; the rest cost a counter (``take`` False) and are never decoded."""

    __slots__ = ("per_tick", "burst", "rate_hz", "_tokens", "_tick", "_wall", "dropped")

    def __init__(self, per_tick: float, burst: int, rate_hz: float):
        if per_tick <= 0 or burst < 1 or rate_hz <= 0:
            raise ValueError(f"IntakeBudget: per_tick > 0, burst >= 1, rate_hz > 0; got {per_tick}, {burst}, {rate_hz}")
        self.per_tick, self.burst, self.rate_hz = float(per_tick), float(burst), float(rate_hz)
        self._tokens = self.burst
        self._tick = 0
        self._wall: float | None = None
        self.dropped = 0

    def take(self, tick: int | None, now: float) -> bool:
        """``tick``: the receiver's newest tick (None before its first); ``now``: time.monotonic()."""
        t = 0 if tick is None else tick
        if self._wall is None:
            self._tick, self._wall = t, now
        ticks = max(t - self._tick, (now - self._wall) * self.rate_hz)
        if ticks > 0:
            self._tokens = min(self.burst, self._tokens + ticks * self.per_tick)
            self._tick, self._wall = max(self._tick, t), now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        self.dropped += 1
        return False
