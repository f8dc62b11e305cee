"""MCAP recorder: every sample on ``qf/<team>/**``, bytes unchanged (wire bytes are log bytes).

Channels carry ``cdr`` message encoding and ``ros2msg`` schemas, so Foxglove, the
``mcap`` CLI, ``mcap_ros2`` and any ROS 2 reader open the log without project code.
Samples arrive on transport threads and are queued; one writer thread owns the file.
``log_time`` and ``publish_time`` are on one clock, the sim time of the tick during which the
sample was published or arrived (the timeline of replay; the header stamps of the standard
messages, common/ros2.py, are the same sim time). Samples on ``qf/<team>/ros/<topic>`` are
logged on channel ``/<topic>`` with their standard ROS 2 type.

Durability (the recorder as its own process, simhost/recorder_main.py): with ``chunk_s`` set,
a chunk is closed once it spans ``chunk_s`` of log (sim) time, and every written chunk is
handed to the OS after each batch, so a SIGKILL loses at most the open chunk (and the
samples still queued, a batch's worth). The file is never overwritten: ``next_log_path``
gives a restarted recorder ``log.1.mcap``, ``log.2.mcap``, ...
"""
from __future__ import annotations

import queue
import threading
import time
from pathlib import Path

from mcap.writer import CompressionType, Writer

from ..common import msgs, ros2
from ..common.keys import Keys
from ..common.threads import name_os_thread

_STOP = object()
BATCH_S = 0.005


def next_log_path(run_dir: str | Path, stem: str = "log") -> Path:
    """The first of ``log.mcap``, ``log.1.mcap``, ``log.2.mcap``, ... not in ``run_dir`` (a restarted
    recorder's new file; ops/logs.run_logs reads them back in this order)."""
    run_dir = Path(run_dir)
    p, n = run_dir / f"{stem}.mcap", 0
    while p.exists():
        n += 1
        p = run_dir / f"{stem}.{n}.mcap"
    return p


class Recorder:
    def __init__(self, path: str | Path, keys: Keys, chunk_size: int = 1 << 20, chunk_s: float | None = None,
                 overwrite: bool = True):
        """``chunk_size``: uncompressed bytes after which a chunk is closed; ``chunk_s``: also close it
        once it spans this much log time (s), and flush to the OS after each batch (None: neither,
        the in-process default). ``overwrite=False``: fail (FileExistsError) rather than replace a file."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.keys = keys
        self.chunk_size = chunk_size
        self._chunk_ns = None if chunk_s is None else int(round(chunk_s * 1e9))
        self._chunk_t0: int | None = None  # log time of the open chunk's first message
        self.chunks_closed = 0  # by the time bound
        self._file = open(self.path, "wb" if overwrite else "xb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="quadflock")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self.sim_ns = 0  # set by the sim loop each tick
        self.counts: dict[str, int] = {}
        self.unknown_topics = 0
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()
        self._closed = False

    # -- intake (any thread; the sim-host taps its own and every received sample) ----
    def record(self, key: str, payload: bytes, sim_ns: int | None = None) -> None:
        """``sim_ns``: the log time (default: the sim loop's now), taken by a caller that validates first."""
        self._q.put((key, payload, self.sim_ns if sim_ns is None else sim_ns))

    # -- writer thread -----------------------------------------------------------------
    def _channel(self, key: str) -> int | None:
        ch = self._channels.get(key)
        if ch is not None:
            return ch
        short = self.keys.topic_type(key)
        topic = key
        if short is None:
            std = ros2.log_channel(self.keys.root, key)
            if std is None:
                return None
            topic, typ = std
            sid = self._schemas.get(typ)
            if sid is None:
                sid = self._writer.register_schema(name=typ, encoding="ros2msg",
                                                   data=ros2.ros2msg_schema(typ).encode())
                self._schemas[typ] = sid
        else:
            sid = self._schemas.get(short)
            if sid is None:
                sid = self._writer.register_schema(
                    name=f"{msgs.PACKAGE}/msg/{short}", encoding="ros2msg", data=msgs.ros2msg_schema(short).encode()
                )
                self._schemas[short] = sid
        ch = self._writer.register_channel(topic=topic, message_encoding="cdr", schema_id=sid)
        self._channels[key] = ch
        return ch

    def _run(self) -> None:
        name_os_thread("qf-recorder")
        # Batches: wake, write everything queued, sleep BATCH_S. Waking per sample (6 per
        # tick at 1 kHz) cost the sim loop more in GIL hand-offs than the writing itself.
        get, get_nowait = self._q.get, self._q.get_nowait
        while True:
            batch = [get()]
            while True:
                try:
                    batch.append(get_nowait())
                except queue.Empty:
                    break
            for item in batch:
                if item is _STOP:
                    return
                self._write(*item)
            if self._chunk_ns is not None:
                self._file.flush()  # chunks the writer closed (by size) reach the OS, not just our buffer
            time.sleep(BATCH_S)

    def _write(self, key: str, payload: bytes, sim_ns: int) -> None:
        ch = self._channel(key)
        if ch is None:
            self.unknown_topics += 1
            return
        if self._chunk_ns is not None:
            if self._chunk_t0 is not None and sim_ns - self._chunk_t0 >= self._chunk_ns:
                self._writer.flush()  # close the chunk by time; a new one starts with this sample
                self.chunks_closed += 1
                self._chunk_t0 = None
            if self._chunk_t0 is None:
                self._chunk_t0 = sim_ns
        seq = self._seq.get(key, 0)
        self._seq[key] = seq + 1
        self._writer.add_message(ch, log_time=sim_ns, data=payload, publish_time=sim_ns, sequence=seq)
        self.counts[key] = seq + 1

    # -- end ---------------------------------------------------------------------------
    def close(self) -> None:
        """Finish the file (summary and index); safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._q.put(_STOP)
        self._thread.join()
        self._writer.finish()
        self._file.close()
