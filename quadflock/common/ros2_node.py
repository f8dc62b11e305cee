"""A process's face in rmw_zenoh's graph (the ``--ros2`` naming mode): one node token, one
publisher token per topic, and per sample rmw_zenoh's key expression and attachment
(formats in common/ros2.py; docs/notes/ros2.md)."""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from . import ros2
from .ros2 import Ros2Cfg
from .transport import Handle, Transport


@dataclass
class _Pub:
    put: Callable[[bytes, bytes], None]
    gid: bytes
    seq: int = 0


class Ros2Node:
    """Publishes standard-typed CDR payloads under rmw_zenoh's names; ``publish(topic, typ, payload)``
    declares the topic on first use. The attachment's timestamp is the wall clock (ns since the
    epoch, as rmw_zenoh's source timestamp); the message's header stamp stays sim time."""

    def __init__(self, transport: Transport, node_name: str, cfg: Ros2Cfg, team: str, node_id: int = 0):
        self.tx, self.cfg, self.node, self.nid = transport, cfg, node_name, node_id
        self.domain = cfg.domain_id
        self.namespace = cfg.resolved_namespace(team)
        self.zid = transport.session_id()
        self._tokens: list[Handle] = [transport.declare_token(
            ros2.node_token(self.domain, self.zid, node_id, self.namespace, node_name))]
        self._pubs: dict[str, _Pub] = {}
        self._next_id = node_id + 1

    def _declare(self, topic: str, typ: str) -> _Pub:
        fq = ros2.fq_name(self.namespace, topic)
        token = ros2.publisher_token(self.domain, self.zid, self.nid, self._next_id, self.namespace, self.node, fq, typ)
        self._next_id += 1
        self._tokens.append(self.tx.declare_token(token))
        pub = _Pub(self.tx.attached_publisher(ros2.topic_key(self.domain, fq, typ)), ros2.entity_gid(token))
        self._pubs[topic] = pub
        return pub

    def publish(self, topic: str, typ: str, payload: bytes) -> None:
        pub = self._pubs.get(topic) or self._declare(topic, typ)
        pub.seq += 1  # rmw_zenoh's sequence numbers start at 1
        pub.put(payload, ros2.attachment(pub.seq, time.time_ns(), pub.gid))

    def close(self) -> None:
        for h in reversed(self._tokens):
            h.close()
        self._tokens.clear()
