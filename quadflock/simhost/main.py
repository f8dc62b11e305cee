"""``quadflock-simhost``: the MuJoCo world, the shims, the clock and the recorder, one process."""
from __future__ import annotations

import json
import logging
import signal
import sys
from pathlib import Path

import typer

from ..common.config import ConfigError, ZenohCfg, load_robot, load_scenario
from ..common.keys import Keys
from ..common.transport import ZenohTransport
from .sim import SimHost, SimOptions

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
) -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        if mode not in ("lockstep", "realtime"):
            raise ConfigError(f"--mode: expected lockstep or realtime, got {mode!r}")
        scn = load_scenario(scenario)
        rob = load_robot(robot or scn.robot)
        zc = ZenohCfg(mode=zenoh_mode, listen=listen, connect=connect, multicast=multicast)
    except (ConfigError, ValueError) as exc:
        print(f"quadflock-simhost: {str(exc).splitlines()[0]}", file=sys.stderr)
        raise typer.Exit(2)
    opts = SimOptions(mode=mode, lockstep_timeout_s=lockstep_timeout_ms / 1e3, startup_timeout_s=startup_timeout_s,
                      record=record and bool(out))
    tx = ZenohTransport(zc)
    sim = SimHost(scn, rob, tx, Keys(team), opts, out_dir=Path(out) if out else None)

    def _sig(signum, _frame):
        sim.request_stop(f"signal {signal.Signals(signum).name}")

    signal.signal(signal.SIGTERM, _sig)
    signal.signal(signal.SIGINT, _sig)
    try:
        summary = sim.run()
    finally:
        sim.close()
        tx.close()
    log.info("finished: success=%s sim %.2f s in %.2f s wall", summary["success"], summary["sim_time_s"],
             summary["wall_time_s"])
    if not out:
        print(json.dumps(summary, indent=2))
    raise typer.Exit(0 if summary["completed"] else 130)


def main() -> None:
    typer.run(cli)
