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
