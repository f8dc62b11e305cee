"""One small transport interface, two implementations (DESIGN.md, "Transports").

* ``ZenohTransport``: the default for every process split. Peer mode unless configured;
  listen/connect endpoints and multicast scouting per process, so a process on another
  machine joins by config alone.
* ``InprocTransport``: every participant in one process shares an ``InprocBus``;
  ``put`` delivers synchronously, in the caller's thread, to every matching subscriber
  in subscription order. That makes an in-process lockstep run one deterministic
  thread, and, because the lockstep protocol fixes every input, the same trajectory as
  over Zenoh.

Callbacks receive ``(key, payload_bytes)``. Liveliness callbacks receive
``(key, alive)``; watching with history reports tokens that already exist.
"""
from __future__ import annotations

import json
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field

import zenoh

from .config import ZenohCfg
from .keys import key_matches  # noqa: F401 - re-exported: the transport's matching rule

DataCallback = Callable[[str, bytes], None]
AliveCallback = Callable[[str, bool], None]


class Handle(ABC):
    @abstractmethod
    def close(self) -> None: ...


class Transport(ABC):
    """What agents, the sim-host and tools use to talk; nothing else touches zenoh."""

    @abstractmethod
    def publisher(self, key: str) -> Callable[[bytes], None]:
        """Declare once, call per sample."""

    @abstractmethod
    def subscribe(self, key_expr: str, callback: DataCallback, remote_only: bool = False) -> Handle:
        """``remote_only``: skip samples this transport itself published."""

    @abstractmethod
    def declare_token(self, key: str) -> Handle:
        """A liveliness token, present while the handle (or the process) lives."""

    @abstractmethod
    def watch_alive(self, key_expr: str, callback: AliveCallback) -> Handle: ...

    @abstractmethod
    def close(self) -> None: ...

    def put(self, key: str, payload: bytes) -> None:
        self.publisher(key)(payload)

    def attached_publisher(self, key: str) -> Callable[[bytes, bytes], None]:
        """Declare once, call per sample with ``(payload, attachment)`` (rmw_zenoh's per-sample
        metadata, common/ros2.py). Default: the attachment is dropped."""
        pub = self.publisher(key)
        return lambda payload, _attachment: pub(payload)

    def session_id(self) -> str:
        """This participant's id as 32 hex digits (Zenoh's session id; rmw_zenoh's graph names it)."""
        return f"{id(self):032x}"


# --------------------------------------------------------------------------- zenoh
def zenoh_config(cfg: ZenohCfg | None) -> zenoh.Config:
    """``cfg.config_file`` (a Zenoh json5 file) first, then ``cfg.json5`` keys, then the fields."""
    cfg = cfg or ZenohCfg()
    conf = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()
    for path, value in cfg.json5.items():
        try:
            conf.insert_json5(path, json.dumps(value))
        except zenoh.ZError as exc:
            raise ValueError(f"zenoh config {path!r}: {str(exc).splitlines()[0]}") from None
    conf.insert_json5("mode", json.dumps(cfg.mode))
    if cfg.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    if cfg.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(cfg.multicast)))
    return conf


class _ZHandle(Handle):
    def __init__(self, obj):
        self._obj = obj

    def close(self) -> None:
        if self._obj is not None:
            try:
                self._obj.undeclare()
            except zenoh.ZError:
                pass
            self._obj = None


class ZenohTransport(Transport):
    def __init__(self, cfg: ZenohCfg | None = None):
        self.session = zenoh.open(zenoh_config(cfg))
        self._publishers: dict[str, Callable[[bytes], None]] = {}
        self._handles: list[Handle] = []

    def publisher(self, key: str) -> Callable[[bytes], None]:
        pub = self._publishers.get(key)
        if pub is None:
            # Blocking congestion control: a lockstep peer must never silently lose a
            # command. Not express: measured here, express puts cost the publishing thread
            # 8-20 us each (vs ~1.5 us) for a 20 us gain in round-trip latency.
            p = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
            self._handles.append(_ZHandle(p))
            pub = p.put
            self._publishers[key] = pub
        return pub

    def attached_publisher(self, key: str) -> Callable[[bytes, bytes], None]:
        p = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        self._handles.append(_ZHandle(p))
        return lambda payload, attachment: p.put(payload, attachment=attachment)

    def session_id(self) -> str:
        return str(self.session.zid())

    def subscribe(self, key_expr: str, callback: DataCallback, remote_only: bool = False) -> Handle:
        def _cb(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes())

        origin = zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY
        h = _ZHandle(self.session.declare_subscriber(key_expr, _cb, allowed_origin=origin))
        self._handles.append(h)
        return h

    def declare_token(self, key: str) -> Handle:
        h = _ZHandle(self.session.liveliness().declare_token(key))
        self._handles.append(h)
        return h

    def watch_alive(self, key_expr: str, callback: AliveCallback) -> Handle:
        def _cb(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        h = _ZHandle(self.session.liveliness().declare_subscriber(key_expr, _cb, history=True))
        self._handles.append(h)
        return h

    def close(self) -> None:
        for h in reversed(self._handles):
            h.close()
        self._handles.clear()
        self._publishers.clear()
        if not self.session.is_closed():
            self.session.close()


# --------------------------------------------------------------------------- in-process
@dataclass
class InprocBus:
    """The shared medium of every InprocTransport in one process."""

    subs: list[tuple[str, DataCallback, object, object | None]] = field(default_factory=list)
    tokens: dict[str, int] = field(default_factory=dict)
    watchers: list[tuple[str, AliveCallback, object]] = field(default_factory=list)
    lock: threading.RLock = field(default_factory=threading.RLock)
    _route_cache: dict[tuple[str, int], list[DataCallback]] = field(default_factory=dict)

    def route(self, key: str, origin: object) -> list[DataCallback]:
        """Callbacks for a sample on ``key`` published by transport ``origin``."""
        ck = (key, id(origin))
        cbs = self._route_cache.get(ck)
        if cbs is None:
            with self.lock:
                cbs = [cb for expr, cb, _, skip in self.subs if skip is not origin and key_matches(expr, key)]
                self._route_cache[ck] = cbs
        return cbs

    def invalidate(self) -> None:
        self._route_cache = {}


class _InprocHandle(Handle):
    def __init__(self, close: Callable[[], None]):
        self._close: Callable[[], None] | None = close

    def close(self) -> None:
        if self._close is not None:
            self._close()
            self._close = None


class InprocTransport(Transport):
    def __init__(self, bus: InprocBus):
        self.bus = bus
        self._handles: list[Handle] = []

    def publisher(self, key: str) -> Callable[[bytes], None]:
        bus = self.bus

        def put(payload: bytes) -> None:
            for cb in bus.route(key, self):
                cb(key, payload)

        return put

    def subscribe(self, key_expr: str, callback: DataCallback, remote_only: bool = False) -> Handle:
        tag = object()
        with self.bus.lock:
            self.bus.subs.append((key_expr, callback, tag, self if remote_only else None))
            self.bus.invalidate()

        def close() -> None:
            with self.bus.lock:
                self.bus.subs = [s for s in self.bus.subs if s[2] is not tag]
                self.bus.invalidate()

        h = _InprocHandle(close)
        self._handles.append(h)
        return h

    def declare_token(self, key: str) -> Handle:
        with self.bus.lock:
            n = self.bus.tokens.get(key, 0)
            self.bus.tokens[key] = n + 1
            watchers = list(self.bus.watchers) if n == 0 else []
        for expr, cb, _ in watchers:
            if key_matches(expr, key):
                cb(key, True)

        def close() -> None:
            with self.bus.lock:
                n = self.bus.tokens.get(key, 0) - 1
                if n <= 0:
                    self.bus.tokens.pop(key, None)
                else:
                    self.bus.tokens[key] = n
                watchers = list(self.bus.watchers) if n <= 0 else []
            for expr, cb, _ in watchers:
                if key_matches(expr, key):
                    cb(key, False)

        h = _InprocHandle(close)
        self._handles.append(h)
        return h

    def watch_alive(self, key_expr: str, callback: AliveCallback) -> Handle:
        tag = object()
        with self.bus.lock:
            self.bus.watchers.append((key_expr, callback, tag))
            existing = [k for k in self.bus.tokens if key_matches(key_expr, k)]
        for k in existing:
            callback(k, True)

        def close() -> None:
            with self.bus.lock:
                self.bus.watchers = [w for w in self.bus.watchers if w[2] is not tag]

        h = _InprocHandle(close)
        self._handles.append(h)
        return h

    def close(self) -> None:
        for h in reversed(self._handles):
            h.close()
        self._handles.clear()


def open_transport(kind: str, zenoh_cfg: ZenohCfg | None = None, bus: InprocBus | None = None) -> Transport:
    if kind == "zenoh":
        return ZenohTransport(zenoh_cfg)
    if kind == "inproc":
        if bus is None:
            raise ValueError("transport 'inproc': needs a shared InprocBus")
        return InprocTransport(bus)
    raise ValueError(f"transport: unknown kind {kind!r} (expected 'zenoh' or 'inproc')")
