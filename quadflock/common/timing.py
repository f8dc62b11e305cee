"""Loop timing: every loop reports its own figures (median, p95, p99, max in ms).

A ``LoopTimer`` lives as long as its loop (a soak runs for hours at 1 kHz), so it keeps no
per-sample history: its memory (about 23 KB) and the cost of reading it are fixed, whatever
the run's length, and ``add`` is O(1) and writes into preallocated buffers only.

* Whole run: a log-spaced histogram (HDR-style), ``BINS_PER_DECADE`` bins a decade from
  ``LOW_MS`` (1 µs) to ``HIGH_MS`` (10 s), plus an underflow and an overflow bin. ``count``,
  ``min`` and ``max`` are exact. A percentile is within ``REL_ERROR`` (0.9 %) of numpy's
  ``np.percentile`` (linear) over every sample: each of the two order statistics it
  interpolates between is its bin's harmonic midpoint, clipped to the exact min and max, and
  the first and last order statistics are the exact min and max. The end bins' value is the
  exact min (below 1 µs) / max (10 s and over): there the error is not relative (under 1 µs
  below the range).
* Recent: a ring of the last ``RECENT`` samples; its figures (``recent_stats``) are exact.

``stats()`` and ``to_msg()`` report the whole run: the agent's live 10 Hz ``AgentStatus``
carries the same kind of figures as its final one (the episode summary is built from an
agent's last status, which is a live one if the final one never arrived; dashboards and
reports plot the series), computed from the histogram at a fixed cost of about 15 µs.
``recent_stats()`` / ``to_msg(recent=True)`` give the exact figures of the last ``RECENT``
samples, for a view of the loop now.

Samples that are not a duration (NaN, ±inf, negative) are not recorded: they are counted in
``rejected`` and change nothing else (``len``, ``count``, min, max, the ring).

Threads: one thread adds (the loop), any other may read, and ``add`` takes no lock. A read
copies the histogram / ring in one C call under the GIL (never a numpy view of a live buffer:
the loop's next write would meet an exported buffer and raise BufferError), and ``recent``
checks the sample count before and after its copy, so a read concurrent with adds sees the
state of one moment, give or take the one sample being added.
"""
from __future__ import annotations

import math
from array import array

import numpy as np

LOW_MS, HIGH_MS = 1e-3, 1e4  # the histogram's range: 1 µs to 10 s
BINS_PER_DECADE = 128
REL_ERROR = (10 ** (1 / BINS_PER_DECADE) - 1) / (10 ** (1 / BINS_PER_DECADE) + 1)  # 0.0090
RECENT = 2048  # samples in the recent window

_NB = BINS_PER_DECADE * round(math.log10(HIGH_MS / LOW_MS))  # log bins; +1 underflow (0), +1 overflow
_K = BINS_PER_DECADE / math.log(10.0)
_C = math.log(LOW_MS) * _K - 1.0  # bin of LOW_MS <= x < HIGH_MS: floor(log(x) * _K - _C)
_log, _floor, _INF = math.log, math.floor, math.inf
_R = 10 ** (1 / BINS_PER_DECADE)
_EDGES = LOW_MS * _R ** np.arange(_NB)  # lower edge of log bin 1.._NB
# a bin's value: the harmonic midpoint of its edges (equal relative error at both); the end bins'
# are -inf / +inf, clipped to the exact min / max
_VALUE = np.concatenate([[-np.inf], 2 * _EDGES * _R / (1 + _R), [np.inf]])
_RING = RECENT + 1  # one slot more than the window: the one the loop may be writing while a read copies
_Q = np.array([50.0, 95.0, 99.0])
_EMPTY = {"count": 0, "median": 0.0, "p95": 0.0, "p99": 0.0, "max": 0.0}


class LoopTimer:
    """Durations (ms) of one loop: O(1) to add to at 1 kHz, fixed memory, fixed-cost reads (module doc)."""

    __slots__ = ("_hist", "_ring", "_n", "_min", "_max", "rejected")

    def __init__(self) -> None:
        self._hist = array("q", bytes(8 * (_NB + 2)))
        self._ring = array("d", bytes(8 * _RING))
        self._n = 0  # samples recorded (the ring's write position is _n % _RING)
        self._min, self._max = math.inf, -math.inf
        self.rejected = 0  # non-finite or negative samples, not recorded

    def add(self, ms: float) -> None:
        if LOW_MS <= ms < HIGH_MS:
            i = _floor(_log(ms) * _K - _C)  # 1.._NB (_NB + 1, the overflow bin, at the top edge)
        elif 0.0 <= ms < _INF:
            i = 0 if ms < LOW_MS else _NB + 1
        else:  # NaN, inf, negative
            self.rejected += 1
            return
        # min / max before the histogram: a read that copies the histogram then reads them
        # has min <= and max >= every sample it counted
        if ms > self._max:
            self._max = ms
        if ms < self._min:
            self._min = ms
        self._hist[i] += 1
        n = self._n
        self._ring[n % _RING] = ms
        self._n = n + 1

    def __len__(self) -> int:
        """Samples recorded over the whole run (the rejected ones not counted)."""
        return self._n

    @property
    def min(self) -> float | None:
        return None if self._n == 0 else self._min

    @property
    def max(self) -> float | None:
        return None if self._n == 0 else self._max

    def stats(self) -> dict[str, float] | None:
        """The whole run's count, median, p95, p99 and max (ms); None before the first sample.

        count and max are exact, the percentiles within ``REL_ERROR`` of numpy's (module doc).
        """
        h = np.frombuffer(self._hist[:], dtype=np.int64)  # a copy: one C call under the GIL
        lo, hi = self._min, self._max  # read after the copy: they bound every sample in it
        c = np.cumsum(h)
        n = int(c[-1])
        if n == 0:
            return None
        k = _Q / 100.0 * (n - 1)  # np.percentile's (linear) rank
        k0 = np.floor(k)
        ranks = np.concatenate([k0, np.minimum(k0 + 1, n - 1)])
        v = np.clip(_VALUE[np.searchsorted(c, ranks, side="right")], lo, hi)
        v[ranks == 0] = lo
        v[ranks == n - 1] = hi
        p = v[:3] + (k - k0) * (v[3:] - v[:3])
        return {"count": n, "median": float(p[0]), "p95": float(p[1]), "p99": float(p[2]), "max": float(hi)}

    def recent(self) -> np.ndarray:
        """The last ``RECENT`` samples (fewer before there are that many), oldest first; a copy."""
        for _ in range(100):
            n0 = self._n
            r = self._ring[:]  # one C call under the GIL
            n1 = self._n
            if n0 == n1:
                break
        # valid: samples n1 - _RING + 1 .. n0 - 1 (the newer ones written since n0 was read
        # overwrote the oldest; the slot of sample n0 may be mid-write)
        first = max(0, n1 - _RING + 1)
        a = np.frombuffer(r, dtype=np.float64)
        idx = np.arange(first, n0) % _RING
        return a[idx]

    def recent_stats(self) -> dict[str, float] | None:
        """Exact count, median, p95, p99 and max (ms) of the last ``RECENT`` samples; None if none."""
        a = self.recent()
        if not len(a):
            return None
        p50, p95, p99 = np.percentile(a, _Q)
        return {"count": len(a), "median": float(p50), "p95": float(p95), "p99": float(p99), "max": float(a.max())}

    def to_msg(self, recent: bool = False):
        """A ``TimingStats`` of the whole run (``stats``), or of the recent window if ``recent``."""
        from . import msgs

        s = (self.recent_stats() if recent else self.stats()) or _EMPTY
        return msgs.cls("TimingStats")(count=int(s["count"]), median=s["median"], p95=s["p95"], p99=s["p99"], max=s["max"])
