"""LoopTimer: whole-run percentiles from a fixed histogram (within 1 % of numpy's), an exact
recent window, fixed memory and a read cost that does not grow with the run."""
from __future__ import annotations

import gc
import random
import threading
import time
import timeit
import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quadflock.common.timing import HIGH_MS, LOW_MS, RECENT, REL_ERROR, LoopTimer

KEYS = ("median", "p95", "p99")


def _timer(xs) -> LoopTimer:
    t = LoopTimer()
    for x in xs:
        t.add(float(x))
    return t


def _assert_close_to_numpy(t: LoopTimer, x: np.ndarray) -> None:
    s = t.stats()
    assert s["count"] == len(t) == len(x)
    assert s["max"] == x.max() and t.min == x.min()  # exact
    for k, ref in zip(KEYS, np.percentile(x, [50, 95, 99])):
        assert abs(s[k] - ref) <= REL_ERROR * ref * (1 + 1e-9), (k, s[k], ref)


def test_rel_error_is_within_one_percent():
    assert REL_ERROR <= 0.01


@settings(max_examples=60, deadline=None)
@given(mu=st.floats(-5.0, 7.0), sigma=st.floats(0.0, 2.5), n=st.integers(1, 4000), seed=st.integers(0, 2**32 - 1))
def test_whole_run_percentiles_within_one_percent_of_numpy_lognormal(mu, sigma, n, seed):
    x = np.random.default_rng(seed).lognormal(mu, sigma, n)
    x = np.clip(x, LOW_MS, HIGH_MS * 0.999)
    _assert_close_to_numpy(_timer(x), x)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(LOW_MS, HIGH_MS, exclude_max=True), min_size=1, max_size=300))
def test_whole_run_percentiles_within_one_percent_of_numpy_any_data(xs):
    """Duplicates, gaps, a handful of samples: the bound holds for any data in the range."""
    _assert_close_to_numpy(_timer(xs), np.array(xs))


def test_recent_window_is_exact():
    x = np.random.default_rng(1).lognormal(-2.0, 0.7, 5 * RECENT + 17)
    t = _timer(x)
    assert np.array_equal(t.recent(), x[-RECENT:])
    r = t.recent_stats()
    ref = np.percentile(x[-RECENT:], [50, 95, 99])
    assert r["count"] == RECENT and r["max"] == x[-RECENT:].max()
    assert [r[k] for k in KEYS] == [float(v) for v in ref]
    assert t.stats()["count"] == len(x)  # the whole run's count stays exact
    few = _timer(x[:10])
    assert np.array_equal(few.recent(), x[:10]) and few.recent_stats()["count"] == 10
    assert LoopTimer().recent_stats() is None and LoopTimer().stats() is None


def test_non_duration_samples_are_counted_apart_and_change_nothing():
    t = _timer([0.5, 0.25])
    before = t.stats()
    for bad in (float("nan"), float("inf"), float("-inf"), -1.0, -1e-9):
        t.add(bad)
    assert t.rejected == 5 and len(t) == 2 and t.stats() == before
    assert np.array_equal(t.recent(), [0.5, 0.25])


def test_samples_outside_the_range_are_counted_and_min_max_exact():
    t = _timer([0.0, 1e-5, 0.2, 2.5e4])
    s = t.stats()
    assert s["count"] == 4 and s["max"] == 2.5e4 and t.min == 0.0
    assert t.rejected == 0


def test_to_msg_whole_run_and_recent():
    x = np.random.default_rng(2).lognormal(-1.0, 0.5, RECENT + 100)
    t = _timer(x)
    m, r = t.to_msg(), t.to_msg(recent=True)
    assert m.count == len(x) and m.max == x.max() and abs(m.p99 - np.percentile(x, 99)) <= 0.01 * m.p99
    assert r.count == RECENT and r.median == float(np.median(x[-RECENT:]))
    e = LoopTimer().to_msg()
    assert (e.count, e.median, e.p95, e.p99, e.max) == (0, 0.0, 0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def vals():
    return [random.Random(3).lognormvariate(-2.0, 0.6) for _ in range(1000)]


def test_memory_is_fixed_after_a_million_adds(vals):
    t = _timer(vals)
    sizes = (t._hist.buffer_info(), t._ring.buffer_info())
    gc.collect()
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        for _ in range(999):
            for v in vals:
                t.add(v)
        grown = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
    assert len(t) == 10**6
    assert (t._hist.buffer_info(), t._ring.buffer_info()) == sizes  # same buffers, same lengths
    assert grown < 4096, grown  # nothing kept per sample (was 8 MB per 10^6 samples)


def _stats_us(t: LoopTimer) -> float:
    return min(timeit.repeat(t.stats, number=50, repeat=7)) / 50 * 1e6


def test_stats_cost_does_not_depend_on_the_number_of_samples(vals):
    small = _timer(vals)
    big = LoopTimer()
    for _ in range(1000):
        for v in vals:
            big.add(v)
    assert len(big) == 10**6
    a, b = _stats_us(small), _stats_us(big)
    assert b / a < 5, (a, b)
    ra = min(timeit.repeat(small.recent_stats, number=20, repeat=5))
    rb = min(timeit.repeat(big.recent_stats, number=20, repeat=5))
    assert rb / ra < 5, (ra, rb)  # bounded by the window (full for big, 1000 samples for small)


def test_recent_read_while_another_thread_adds_is_a_run_of_consecutive_samples():
    """The loop adds 0, 1, 2, ... while a reader copies the ring: every read is the newest
    samples in order, none torn or missing."""
    t, n, bad = LoopTimer(), 300_000, []

    def loop():
        for i in range(n):
            t.add(float(i))
            if i % 50 == 0:
                time.sleep(0)

    th = threading.Thread(target=loop)
    th.start()
    reads = 0
    while th.is_alive():
        r = t.recent()
        s = t.stats()
        reads += 1
        # (a read that kept meeting adds may give fewer than RECENT: the ones not overwritten)
        if len(r) and not (np.all(np.diff(r) == 1.0) and (len(r) > RECENT - 100 or r[0] == 0.0)):
            bad.append(r)
        if s is not None and not s["median"] <= s["p95"] <= s["p99"] <= s["max"] * (1 + 1e-12):
            bad.append(s)
    th.join()
    assert not bad, bad[:2]
    assert reads > 10 and np.array_equal(t.recent(), np.arange(n - RECENT, n, dtype=float))
