"""Reading a run's MCAP log back into arrays (for tests, reports and evaluation)."""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from ..common import msgs
from ..common.keys import Keys


def iter_samples(path: str | Path, suffix: str):
    """(topic, log_time_ns, payload) for every sample whose topic ends with ``suffix``."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _schema, channel, message in reader.iter_messages():
            if channel.topic.endswith(suffix):
                yield channel.topic, message.log_time, message.data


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
