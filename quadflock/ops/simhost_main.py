"""``quadflock-simhost`` (``python -m quadflock.ops.simhost_main``): the MuJoCo world, the shims, the clock and
the recorder, one process, and the live Rerun dashboard (``quadflock.viz``) wired to it."""
from __future__ import annotations

import json
import logging
import signal
import sys
from pathlib import Path

import typer

from ..common.config import ConfigError, process_config
from ..common.keys import Keys
from ..common.ros2 import ros2_config
from ..common.transport import ZenohTransport
from ..simhost.ros2_publisher import STD_EVERY
from ..simhost.sim import SimHost, SimOptions

log = logging.getLogger("quadflock.simhost")


def cli(
    scenario: str = typer.Option(..., "--scenario", "-s", help="scenario YAML"),
    out: str = typer.Option("", "--out", help="run folder for log.mcap and summary.json"),
    robot: str = typer.Option("", "--robot"),
    team: str = typer.Option("demo", "--team"),
    mode: str = typer.Option("lockstep", "--mode", help="lockstep | realtime"),
    lockstep_timeout_ms: float = typer.Option(200.0, "--lockstep-timeout-ms"),
    startup_timeout_s: float = typer.Option(60.0, "--startup-timeout-s"),
    record: bool = typer.Option(True, "--record/--no-record"),
    zenoh_mode: str = typer.Option("peer", "--zenoh-mode"),
    listen: list[str] = typer.Option([], "--listen"),
    connect: list[str] = typer.Option([], "--connect"),
    multicast: bool = typer.Option(True, "--multicast/--no-multicast"),
    zenoh_config: str = typer.Option("", "--zenoh-config", help="Zenoh json5 config file read first "
                                                                  "(the launcher's security config)"),
    rerun: str = typer.Option("", "--rerun", help="live Rerun dashboard: spawn | connect[:URL] | save:PATH"),
    rerun_rate_hz: float = typer.Option(25.0, "--rerun-rate-hz", help="3D view rate of the dashboard (Hz)"),
    stop_when_decided: bool = typer.Option(False, "--stop-when-decided/--full-duration",
                                           help="end once the result is decided (a fall, a collision, every goal)"),
    std_topics: bool = typer.Option(True, "--std-topics/--no-std-topics",
                                    help="ROS 2 standard messages beside ours (JointState, Odometry, /tf, ...)"),
    std_every: int = typer.Option(STD_EVERY, "--std-every", help="ticks between standard-message samples (10: 100 Hz)"),
    ros2: bool = typer.Option(False, "--ros2/--no-ros2", help="also publish them under rmw_zenoh's names"),
    ros2_domain: int = typer.Option(-1, "--ros2-domain", help="ROS domain id (default $ROS_DOMAIN_ID or 0)"),
    ros2_namespace: str = typer.Option("", "--ros2-namespace", help="topic namespace (default: the team; / for none)"),
) -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        scn, rob, zc = process_config(scenario, robot, mode, zenoh_mode, listen, connect, multicast,
                                      zenoh_config=zenoh_config)
        if std_every < 1:
            raise ConfigError(f"--std-every: must be >= 1 tick, got {std_every}")
        ros2_cfg = ros2_config(ros2, ros2_domain, ros2_namespace)
        if rerun:
            from ..viz.dashboard import parse_sink

            parse_sink(rerun)
            if not rerun_rate_hz > 0:
                raise ConfigError(f"--rerun-rate-hz: must be > 0, got {rerun_rate_hz}")
    except (ConfigError, ValueError) as exc:
        print(f"quadflock-simhost: {str(exc).splitlines()[0]}", file=sys.stderr)
        raise typer.Exit(2)
    opts = SimOptions(mode=mode, lockstep_timeout_s=lockstep_timeout_ms / 1e3, startup_timeout_s=startup_timeout_s,
                      record=record and bool(out), stop_when_decided=stop_when_decided,
                      std_every=std_every if std_topics else 0, ros2=ros2_cfg)
    tx = ZenohTransport(zc)
    sim = SimHost(scn, rob, tx, Keys(team), opts, out_dir=Path(out) if out else None)
    dash = None
    if rerun:
        from ..viz.dashboard import start_live

        dash = start_live(rerun, scn, rob, tx, Keys(team), rate_3d_hz=rerun_rate_hz, sim=sim)

    def _sig(signum, _frame):
        sim.request_stop(f"signal {signal.Signals(signum).name}")

    signal.signal(signal.SIGTERM, _sig)
    signal.signal(signal.SIGINT, _sig)
    try:
        summary = sim.run()
    finally:
        if dash is not None:
            dash.close()
        sim.close()
        tx.close()
    log.info("finished: success=%s sim %.2f s in %.2f s wall", summary["success"], summary["sim_time_s"],
             summary["wall_time_s"])
    if not out:
        print(json.dumps(summary, indent=2))
    raise typer.Exit(0 if summary["completed"] else 130)


def main() -> None:
    typer.run(cli)


if __name__ == "__main__":
    main()
