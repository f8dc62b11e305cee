"""Reading a run's MCAP log back into arrays (for tests, reports and evaluation)."""
from __future__ import annotations

import struct
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from ..common import msgs
from ..common.keys import Keys


MCAP_MAGIC = b"\x89MCAP0\r\n"


def is_complete(path: str | Path) -> bool:
    """Whether the log was finished (it ends with the MCAP magic after its footer)."""
    with open(path, "rb") as f:
        f.seek(0, 2)
        if f.tell() < 2 * len(MCAP_MAGIC):
            return False
        f.seek(-len(MCAP_MAGIC), 2)
        return f.read() == MCAP_MAGIC


class LogCorrupt(ValueError):
    """A log with chunks that cannot be read (bit flips): what could be read was used; one line says how much."""


def iter_samples(path: str | Path, suffix: str):
    """(topic, log_time_ns, payload) for every sample whose topic ends with ``suffix``; from a log
    cut off by a killed process, every sample of its complete chunks (``iter_log``); from a log
    with a corrupt chunk, every sample of the others (the indexed read goes on record by record)."""
    if not is_complete(path):
        yield from iter_log(path, None, (suffix,))
        return
    done: dict[tuple[str, int], int] = defaultdict(int)  # yielded so far, should the indexed read fail
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            for _schema, channel, message in reader.iter_messages():
                if channel.topic.endswith(suffix):
                    done[(channel.topic, message.log_time)] += 1
                    yield channel.topic, message.log_time, message.data
    except Exception:  # noqa: BLE001 - any decompression or record error: read on, chunk by chunk
        for topic, t, data in iter_log(path, None, (suffix,)):
            if done.get((topic, t)):
                done[(topic, t)] -= 1
                continue
            yield topic, t, data


def run_logs(run_dir: str | Path) -> list[Path]:
    """A run folder's MCAP logs in recording order: ``log.mcap``, then ``log.1.mcap``, ``log.2.mcap``, ...
    (a recorder service writes a new file on each restart; simhost/recorder.py next_log_path)."""
    run_dir = Path(run_dir)
    found = []
    for p in run_dir.glob("log*.mcap"):
        if p.name == "log.mcap":
            found.append((0, p))
        else:
            mid = p.name[len("log."):-len(".mcap")]
            if mid.isdigit():
                found.append((int(mid), p))
    return [p for _n, p in sorted(found)]


def iter_run_samples(run_dir: str | Path, suffix: str):
    """``iter_samples`` over every log of a run folder in order (each file read as far as it is readable)."""
    for path in run_logs(run_dir):
        yield from iter_samples(path, suffix)


def _robot_of(topic: str) -> int:
    return int(topic.split("/")[-2])


def odom_tracks(path: str | Path) -> dict[int, dict[str, np.ndarray]]:
    """Per robot: ``t`` (s), ``pos`` (n, 3), ``quat`` (n, 4 wxyz), ``vel`` (n, 3 world), ``omega`` (n, 3 body),
    ``rpy`` (n, 3 ZYX roll, pitch, yaw), one row per tick (resends dropped)."""
    rows: dict[int, list] = defaultdict(list)
    last: dict[int, int] = {}
    for topic, _t, data in iter_samples(path, "/odom"):
        m = msgs.decode(data, "Odom")
        i = _robot_of(topic)
        if last.get(i) == int(m.tick):
            continue
        last[i] = int(m.tick)
        rows[i].append((m.sim_time, m.position, m.orientation, m.linear_velocity, m.angular_velocity))
    out = {}
    for i, r in rows.items():
        t = np.array([x[0] for x in r])
        quat = np.array([x[2] for x in r])
        w, x, y, z = quat.T
        roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
        yaw = np.unwrap(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
        out[i] = {"t": t, "pos": np.array([x[1] for x in r]), "quat": quat, "vel": np.array([x[3] for x in r]),
                  "omega": np.array([x[4] for x in r]), "rpy": np.c_[roll, pitch, yaw]}
    return out


def plans(path: str | Path) -> dict[int, list]:
    """Per agent, every Plan message in order."""
    out: dict[int, list] = defaultdict(list)
    for topic, _t, data in iter_samples(path, "/plan"):
        out[_robot_of(topic)].append(msgs.decode(data, "Plan"))
    return dict(out)


def topic_counts(path: str | Path, keys: Keys | None = None) -> dict[str, int]:
    counts: dict[str, int] = defaultdict(int)
    for topic, _t, _d in iter_samples(path, ""):
        counts[topic] += 1
    return dict(counts)


# --------------------------------------------------------------------------- robust reading
@dataclass
class LogReadStats:
    """What ``iter_log`` read: ``complete`` (the footer was reached) or cut off at ``bytes_read``
    of ``file_bytes`` (a killed recorder: its last, unwritten chunk is lost)."""

    messages: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    complete: bool = False
    error: str | None = None
    corrupt_chunks: int = 0  # chunks that could not be read (skipped; their messages lost)
    bytes_read: int = 0
    file_bytes: int = 0

    @property
    def sim_seconds(self) -> float:
        return 0.0 if self.first_ns is None else (self.last_ns - self.first_ns) / 1e9

    def describe(self) -> str:
        span = (f"sim {self.first_ns / 1e9:.3f}-{self.last_ns / 1e9:.3f} s ({self.sim_seconds:.3f} s)"
                if self.first_ns is not None else "no sim time")
        if self.corrupt_chunks:
            return (f"{self.corrupt_chunks} corrupt chunk(s) skipped ({self.error}): recovered {self.messages} "
                    f"messages, {span}")
        if self.complete:
            return f"{self.messages} messages, {span}; log complete"
        return (f"log cut off after byte {self.bytes_read} of {self.file_bytes} ({self.error}): recovered "
                f"{self.messages} messages, {span}")


def iter_log(path: str | Path, stats: LogReadStats | None = None, suffixes: tuple[str, ...] = ()):
    """(topic, log_time_ns, payload) in file (arrival) order, reading the records one by one so that
    a log cut off by a killed process yields every message of its complete chunks; ``stats`` (if
    given) says how much was read and whether the file was complete. ``suffixes``: only topics
    ending with one of them (all if empty)."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Chunk, Footer, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    st = stats if stats is not None else LogReadStats()
    st.file_bytes = Path(path).stat().st_size
    topics: dict[int, str | None] = {}
    with open(path, "rb") as f:
        reader = StreamReader(f, emit_chunks=True)

        def records():
            for rec in reader.records:
                if not isinstance(rec, Chunk):
                    yield rec
                    continue
                try:  # a bit-flipped chunk: skipped, counted; the records after it are read on
                    inner = breakup_chunk(rec, validate_crc=True)
                except Exception as exc:  # noqa: BLE001 - zstd, lz4, CRC and record errors alike
                    st.corrupt_chunks += 1
                    if st.error is None:
                        st.error = (f"chunk ending at byte {f.tell()}: {type(exc).__name__}: {exc}"
                                    .splitlines()[0][:160])
                    continue
                yield from inner

        try:
            for rec in records():
                st.bytes_read = f.tell()  # the end of the last complete record read
                if isinstance(rec, Message):
                    topic = topics.get(rec.channel_id, False)
                    if topic is False:
                        continue  # a message before its channel: not a valid log
                    st.messages += 1  # every complete message, shown or not
                    t = rec.log_time
                    st.first_ns = t if st.first_ns is None or t < st.first_ns else st.first_ns
                    st.last_ns = t if st.last_ns is None or t > st.last_ns else st.last_ns
                    if topic is not None:
                        yield topic, t, rec.data
                elif isinstance(rec, Channel):
                    keep = not suffixes or rec.topic.endswith(suffixes)
                    topics[rec.id] = rec.topic if keep else None
                elif isinstance(rec, Footer):
                    st.complete = True
        except (McapError, struct.error, EOFError, ValueError, OSError) as exc:  # a truncated tail
            st.error = (f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__).splitlines()[0][:160]
    if not st.complete and st.error is None:
        st.error = "no footer"


def statuses(path: str | Path) -> dict[int, list]:
    """Per agent, every AgentStatus message in order."""
    out: dict[int, list] = defaultdict(list)
    for topic, _t, data in iter_samples(path, "/status"):
        out[_robot_of(topic)].append(msgs.decode(data, "AgentStatus"))
    return dict(out)
