"""``python -m quadflock.simhost.recorder_main``: the MCAP recorder as its own process (issue 7, "a dead
recorder").

It subscribes to every team topic ``qf/<team>/**`` over Zenoh and writes them with the sim-host's
writer (recorder.py: same channels, schemas and bytes) into the run folder's first free
``log.mcap``, ``log.1.mcap``, ... so a restarted recorder never overwrites what the previous
one wrote. Chunks are small and closed by sim time (``--chunk-s``): a SIGKILL loses at most
the open chunk. ``log_time`` is the sim time of the newest LowState, Odom or Clock received
(their second CDR field), as the in-process recorder stamps the tick during which a sample
arrived; a restarted recorder holds what comes before the first of those and gives it that time. Its liveliness token ``alive/recorder/0`` goes up once the subscriber is declared
(the launcher's ``service_healthy``; the sim-host writes the token's gaps into summary.json).
It exits 0 when the sim-host's token goes away after having been seen, or on SIGINT/SIGTERM,
finishing the file either way.
"""
from __future__ import annotations

import logging
import signal
import struct
import sys
import threading
from pathlib import Path

import typer

from ..common import msgs, ros2
from ..common.config import ConfigError, process_config
from ..common.keys import Keys, parse_alive
from ..common.ratelimit import TickBudget
from ..common.transport import ZenohTransport
from .recorder import Recorder, next_log_path

log = logging.getLogger("quadflock.recorder")

CHUNK_SIZE = 256 << 10  # uncompressed bytes: the size bound of a chunk in this mode (in-process: 1 MiB)
CHUNK_S = 0.05  # sim seconds: the time bound (2 robots: at most 100 LowStates lost to a SIGKILL)
# The timeline: the sim-host's per-tick messages, uint64 tick then float64 sim_time (CDR: byte 12).
_STAMPED = ("/lowstate", "/odom", "/clock")
_SIM_TIME = struct.Struct("<d")
EARLY_MAX = 10_000  # samples held until the first timeline sample stamps them (a restart mid-run)
RECORD_PER_TICK = 16  # samples one key may add to the log per sim tick (genuine: 1-3); the rest refused
_FIXED = {"LowState", "Odom", "LowCmd"}  # fixed-size types: another length is junk, refused unwritten


def _sim_time(payload: bytes, offset: int) -> float | None:
    if len(payload) < offset + 8 or payload[1] != 1:  # little-endian CDR only
        return None
    t = _SIM_TIME.unpack_from(payload, offset)[0]
    return t if 0.0 <= t < 1e9 else None  # NaN fails too: a garbage sample never moves the timeline


class RecorderService:
    """The subscriber, the sim-time stamp and the token around a ``Recorder``."""

    def __init__(self, tx, keys: Keys, run_dir: Path, chunk_size: int = CHUNK_SIZE, chunk_s: float = CHUNK_S):
        self.tx, self.keys = tx, keys
        self.path = next_log_path(run_dir)
        self.recorder = Recorder(self.path, keys, chunk_size=chunk_size, chunk_s=chunk_s, overwrite=False)
        self.done = threading.Event()
        self.reason = ""
        self._simhost_seen = False
        self._stamped = False  # a timeline sample seen; until then samples wait in _early
        self._budget: dict[str, TickBudget] = {}
        self._sizes = {t: msgs.fixed_size(t) for t in _FIXED}
        self.refused: dict[str, int] = {}  # samples not written, by topic kind (junk floods stay bounded)
        self._early: list[tuple[str, bytes]] = []
        self._early_lock = threading.Lock()
        self._sub = tx.subscribe(keys.all, self._on_sample)
        self._watch = tx.watch_alive(keys.alive("simhost", "*"), self._on_alive)
        # declared after the subscriber: whoever sees the token up knows its samples are recorded
        self._token = tx.declare_token(keys.alive("recorder", 0))

    def _refuse(self, key: str, kind: str | None) -> None:
        k = kind or "unknown"
        self.refused[k] = self.refused.get(k, 0) + 1

    def _on_sample(self, key: str, payload: bytes) -> None:
        rec = self.recorder
        kind = self.keys.topic_type(key)
        if kind is None and ros2.log_channel(self.keys.root, key) is not None:
            kind = "ros"  # a standard ROS 2 topic (common/ros2.py), logged on its /<topic> channel
        if kind is None or (kind in self._sizes and len(payload) != self._sizes[kind]):
            self._refuse(key, kind)
            return
        budget = self._budget.get(key)
        if budget is None:
            budget = self._budget[key] = TickBudget(RECORD_PER_TICK)
        if not budget.take(rec.sim_ns):
            self._refuse(key, kind)
            return
        t = _sim_time(payload, 12) if key.endswith(_STAMPED) else None
        if t is not None:
            rec.sim_ns = int(round(t * 1e9))
        if not self._stamped:
            # A restarted recorder's first samples (often a LowCmd) would be stamped 0: they wait
            # for the first timeline sample and take its time, the tick during which they arrived.
            with self._early_lock:
                if not self._stamped:
                    if t is None:
                        if len(self._early) < EARLY_MAX:
                            self._early.append((key, bytes(payload)))
                        return
                    self._flush_early()
        rec.record(key, bytes(payload))

    def _flush_early(self) -> None:
        self._stamped = True
        for k, b in self._early:
            self.recorder.record(k, b)
        self._early.clear()

    def _on_alive(self, key: str, alive: bool) -> None:
        if parse_alive(key) is None:
            return
        if alive:
            self._simhost_seen = True
        elif self._simhost_seen:
            self.stop("the sim-host is gone")

    def stop(self, reason: str) -> None:
        if not self.done.is_set():
            self.reason = reason
            self.done.set()

    def close(self) -> None:
        self._token.close()
        self._sub.close()
        self._watch.close()
        with self._early_lock:
            if not self._stamped:
                self._flush_early()  # never stamped (no sim-host): kept at log time 0
        self.recorder.close()


def cli(
    team: str = typer.Option("demo", "--team"),
    out: str = typer.Option(..., "--out", help="run folder: log.mcap, or log.N.mcap after a restart"),
    scenario: str = typer.Option("", "--scenario", "-s", help="scenario YAML (checked only, as every process does)"),
    robot: str = typer.Option("", "--robot"),
    mode: str = typer.Option("lockstep", "--mode", help="lockstep | realtime"),
    chunk_size: int = typer.Option(CHUNK_SIZE, "--chunk-size", help="close a chunk after this many bytes"),
    chunk_s: float = typer.Option(CHUNK_S, "--chunk-s", help="close a chunk once it spans this much sim time (s)"),
    zenoh_mode: str = typer.Option("peer", "--zenoh-mode"),
    listen: list[str] = typer.Option([], "--listen"),
    connect: list[str] = typer.Option([], "--connect"),
    multicast: bool = typer.Option(True, "--multicast/--no-multicast"),
    zenoh_config: str = typer.Option("", "--zenoh-config", help="Zenoh json5 config file read first"),
) -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        if not chunk_size > 0:
            raise ConfigError(f"--chunk-size: must be > 0, got {chunk_size}")
        if not chunk_s > 0:
            raise ConfigError(f"--chunk-s: must be > 0, got {chunk_s}")
        if scenario:
            _scn, _rob, zc = process_config(scenario, robot, mode, zenoh_mode, listen, connect, multicast,
                                            zenoh_config=zenoh_config)
        else:
            from ..common.config import ZenohCfg

            if zenoh_mode not in ("peer", "client", "router"):
                raise ConfigError(f"--zenoh-mode: expected peer, client or router, got {zenoh_mode!r}")
            zc = ZenohCfg(mode=zenoh_mode, listen=listen, connect=connect, multicast=multicast,
                          config_file=zenoh_config or None)
        keys = Keys(team)
    except (ConfigError, ValueError) as exc:
        print(f"quadflock-recorder: {str(exc).splitlines()[0]}", file=sys.stderr)
        raise typer.Exit(2)
    tx = ZenohTransport(zc)
    svc = RecorderService(tx, keys, Path(out), chunk_size=chunk_size, chunk_s=chunk_s)
    log.info("recording qf/%s/** to %s (chunks: %d B or %g s)", team, svc.path, chunk_size, chunk_s)

    def _sig(signum, _frame):
        svc.stop(f"signal {signal.Signals(signum).name}")

    signal.signal(signal.SIGTERM, _sig)
    signal.signal(signal.SIGINT, _sig)
    try:
        while not svc.done.wait(0.2):
            pass
    finally:
        svc.close()
        tx.close()
    counts = svc.recorder.counts
    log.info("finished (%s): %d messages on %d topics in %s; refused (junk, floods) %s", svc.reason,
             sum(counts.values()), len(counts), svc.path.name, svc.refused or "none")
    raise typer.Exit(0)


def main() -> None:
    typer.run(cli)


if __name__ == "__main__":
    main()
