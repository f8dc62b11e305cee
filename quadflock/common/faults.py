"""Network faults in the transport layer (issue 7, part 1).

``FaultyTransport`` wraps any Transport and, per key expression, delays (fixed + jitter),
drops (a probability) or cuts (a partition over a time window) the samples its
subscribers receive. Faults act where a sample arrives, so one process's view of the
network is faulted and nobody else's. Every injected fault is published on
``qf/<team>/faults`` (a ``Fault`` message) so the MCAP log, and a replay, shows it.

Reproducible: whether sample n on key k is dropped, and how much jitter it gets, is a
hash of (seed, rule, k, n), never a shared random stream; and with ``clock="sim"``
times are sim time: "now" is the newest stamp seen on the sim-host's clock and LowState
topics, a sample's own time is its stamp (Plan.sim_time, ...), and a delayed sample is
handed on once a later sample brings the clock to its due time. A lockstep chaos run
therefore sees the same faults at the same steps on every run, whatever the machine.
``clock="wall"`` (realtime runs, the transport benchmark) uses the wall clock since the
wrapper opened, with a delivery thread.

Fault specs (CLI ``--delay/--drop/--partition`` and a scenario's ``faults:``)::

    delay      TARGET:DURATION[~JITTER][@T0..T1]    plan:50ms   plan:50ms~20ms   odom:2ms@5..6
    drop       TARGET:PERCENT%[@T0..T1]             plan:30%    plan:2:100%@8..9
    partition  TARGET@T0..T1                        agent:1@5.0..7.0   plan@3..4

TARGET is a topic (lowstate, odom, lowcmd, plan, status, obstacles, clock, all), one
robot's or agent's topic (``plan:2``), ``agent:I`` (agent I cut off from the team: its
plans and status reach no other agent and theirs do not reach it), or a key expression
under ``qf/<team>/`` (``agent/2/plan``). Jitter is uniform in [0, JITTER]. T0..T1 are
seconds of the wrapper's clock, T1 excluded.
"""
from __future__ import annotations

import hashlib
import heapq
import itertools
import math
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from . import msgs
from .keys import Keys
from .faultspec import FaultSpec, FaultSpecError, parse_fault, parse_faults  # noqa: F401 - the grammar, re-exported
from .transport import AliveCallback, DataCallback, Handle, Transport

def _uniform(seed: int, rule: int, key: str, n: int) -> float:
    """A uniform [0, 1) number fixed by (seed, rule, key, n): the same on every run and thread."""
    h = hashlib.blake2b(f"{seed}/{rule}/{key}/{n}".encode(), digest_size=8).digest()
    return int.from_bytes(h, "little") / 2.0**64


# Offset of the float64 sim_time in the CDR body (after the 4-byte header) per message type;
# the faults read a sample's stamp without decoding it.
_STAMP_AT = {"Plan": 8, "LowState": 8, "Odom": 8, "Clock": 8, "AgentStatus": 0, "Obstacles": 0, "Fault": 0}
_CLOCK_TYPES = ("Clock", "LowState")  # the sim-host's: they move a wrapper's sim clock


def sample_stamp(short: str | None, payload: bytes) -> float | None:
    off = _STAMP_AT.get(short) if short else None
    if off is None or not isinstance(payload, (bytes, bytearray, memoryview)) or len(payload) < 4 + off + 8:
        return None
    fmt = "<d" if payload[1] == 1 else ">d"
    (t,) = struct.unpack_from(fmt, payload, 4 + off)
    return t if math.isfinite(t) else None


WithheldCallback = Callable[[str, bytes, str], None]


class FaultyTransport(Transport):
    """Faults on what this process receives; publishing, liveliness: passed through unchanged.

    ``owner``: who injects (``agent/1``), written in every Fault message; ``owner_id`` the
    agent id for ``agent:I`` partitions; samples an agent published itself are never faulted.
    ``owns_inner``: close the wrapped transport on close (else its creator does)."""

    def __init__(self, inner: Transport, specs: Iterable[FaultSpec], keys: Keys, *, seed: int = 0,
                 owner: str = "", owner_id: int | None = None, clock: str = "sim", log: bool = True,
                 owns_inner: bool = True):
        if clock not in ("sim", "wall"):
            raise ValueError(f"FaultyTransport clock: expected sim or wall, got {clock!r}")
        self.inner, self.specs, self.keys = inner, tuple(specs), keys
        self.seed, self.owner, self.owner_id, self.clock = seed, owner, owner_id, clock
        self.owns_inner = owns_inner
        self.injected: Counter[str] = Counter()  # kind -> samples hit
        self._pub_log = inner.publisher(keys.faults) if log else None
        self._Fault = msgs.cls("Fault")
        self._lock = threading.Condition()
        self._heap: list[tuple[float, int, DataCallback, str, bytes]] = []
        self._order = itertools.count()
        self._rules: dict[str, tuple[tuple[int, FaultSpec], ...]] = {}
        self._types: dict[str, str | None] = {}
        self._listeners: list[WithheldCallback] = []
        self._now = 0.0
        self._t0 = time.monotonic()
        self._closed = False
        self._thread = None
        if clock == "wall":
            self._thread = threading.Thread(target=self._deliver_loop, name="faults", daemon=True)
            self._thread.start()

    # -- clock -------------------------------------------------------------------------
    def now(self) -> float:
        return self._now if self.clock == "sim" else time.monotonic() - self._t0

    def advance(self, t: float) -> None:
        """Sim clock: move now to ``t`` (never back) and hand on every delayed sample due by then."""
        if self.clock != "sim":
            return
        with self._lock:
            if t > self._now:
                self._now = t
            due = self._pop_due(self._now)
        for cb, key, payload in due:
            cb(key, payload)

    def _pop_due(self, t: float) -> list[tuple[DataCallback, str, bytes]]:
        out = []
        while self._heap and self._heap[0][0] <= t + 1e-9:
            _, _, cb, key, payload = heapq.heappop(self._heap)
            out.append((cb, key, payload))
        return out

    def _deliver_loop(self) -> None:
        with self._lock:
            while not self._closed:
                if not self._heap:
                    self._lock.wait()
                    continue
                left = self._heap[0][0] - self.now()
                if left > 0:
                    self._lock.wait(left)
                    continue
                due = self._pop_due(self.now())
                self._lock.release()
                try:
                    for cb, key, payload in due:
                        try:
                            cb(key, payload)
                        except Exception:  # a subscriber's bug must not stop deliveries
                            pass
                finally:
                    self._lock.acquire()

    @property
    def pending(self) -> int:
        with self._lock:
            return len(self._heap)

    # -- rules -------------------------------------------------------------------------
    def on_withheld(self, cb: WithheldCallback) -> None:
        """``cb(key, payload, kind)`` for every sample dropped, cut or delayed, when it is withheld
        (a lockstep agent then need not wait for a plan that is not coming yet)."""
        self._listeners.append(cb)

    def _rules_for(self, key: str) -> tuple[tuple[int, FaultSpec], ...]:
        rules = self._rules.get(key)
        if rules is None:
            root = self.keys.root + "/"
            rel = key[len(root):] if key.startswith(root) else None
            own = self.owner_id is not None and rel is not None and rel.startswith(f"agent/{self.owner_id}/")
            rules = () if rel is None or own or rel == "faults" else tuple(
                (n, s) for n, s in enumerate(self.specs) if s.matches(rel, self.owner_id))
            self._rules[key] = rules
            self._types[key] = self.keys.topic_type(key)
        return rules

    def _arrive(self, key: str, payload: bytes, n: int, cb: DataCallback) -> None:
        rules = self._rules_for(key)
        short = self._types.get(key)
        stamp = sample_stamp(short, payload) if self.clock == "sim" else None
        due_now: list = []
        if self.clock == "sim" and short in _CLOCK_TYPES and stamp is not None:
            with self._lock:
                if stamp > self._now:
                    self._now = stamp
                due_now = self._pop_due(self._now)
        for dcb, dkey, dpayload in due_now:  # samples due by this one's time go first
            dcb(dkey, dpayload)
        if not rules:
            cb(key, payload)
            return
        now = self.now()
        # a sample's own time is its stamp (reproducible); a forged or missing one is replaced by now
        t = stamp if stamp is not None and abs(stamp - now) < 1.0 else now
        delay, applied = 0.0, []
        for idx, spec in rules:
            if not spec.active(t):
                continue
            if spec.kind == "partition" or (spec.kind == "drop" and _uniform(self.seed, idx, key, n) < spec.p):
                self._withhold(spec.kind, key, payload, spec, n, t, 0.0)
                return
            if spec.kind == "delay":
                d = spec.delay_s + spec.jitter_s * _uniform(self.seed, idx, key, n)
                delay += d
                applied.append((spec, d))
        if delay <= 0:
            cb(key, payload)
            return
        for spec, d in applied:
            self._withhold("delay", key, payload, spec, n, t, d)
        with self._lock:
            heapq.heappush(self._heap, (t + delay, next(self._order), cb, key, payload))
            due = self._pop_due(self.now()) if self.clock == "sim" else []
            self._lock.notify_all()
        for dcb, dkey, dpayload in due:
            dcb(dkey, dpayload)

    def _withhold(self, kind: str, key: str, payload: bytes, spec: FaultSpec, n: int, t: float, d: float) -> None:
        with self._lock:
            self.injected[kind] += 1
        if self._pub_log is not None:
            f = self._Fault(sim_time=float(t), wall_time=time.time(), injector=self.owner, kind=kind, key=key,
                            spec=str(spec), seq=n, delay_s=float(d))
            try:
                self._pub_log(msgs.encode(f, "Fault"))
            except Exception:  # a closing session: the fault still applies
                pass
        for cb in self._listeners:
            cb(key, payload, kind)

    # -- Transport ----------------------------------------------------------------------
    def publisher(self, key: str) -> Callable[[bytes], None]:
        return self.inner.publisher(key)

    def subscribe(self, key_expr: str, callback: DataCallback, remote_only: bool = False) -> Handle:
        seqs: dict[str, int] = {}
        lock = threading.Lock()

        def wrapped(key: str, payload: bytes) -> None:
            with lock:
                n = seqs.get(key, 0)
                seqs[key] = n + 1
            self._arrive(key, payload, n, callback)

        return self.inner.subscribe(key_expr, wrapped, remote_only)

    def declare_token(self, key: str) -> Handle:
        return self.inner.declare_token(key)

    def watch_alive(self, key_expr: str, callback: AliveCallback) -> Handle:
        return self.inner.watch_alive(key_expr, callback)

    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._heap.clear()
            self._lock.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self.owns_inner:
            self.inner.close()
