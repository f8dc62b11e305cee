"""``quadflock-agent --id I``: one robot's controller process."""
from __future__ import annotations

import logging
import signal
import sys
from typing import Optional

import numpy as np
import typer

from ..common import controllers, msgs, ros2
from ..common.config import (ConfigError, RobotConfig, ScenarioConfig, obstacle_list, perceived_obstacles,
                             process_config)
from ..common.keys import Keys
from ..common.robot_model import robot_model
from ..common.ros2 import Ros2Cfg, ros2_config
from ..common.ros2_node import Ros2Node
from ..common.transport import Transport, ZenohTransport
from .runtime import AgentCore, AgentRuntime
from .stand import StandController

log = logging.getLogger("quadflock.agent")


def make_core(agent_id: int, scenario: ScenarioConfig, robot: RobotConfig, nmpc_process: bool = False,
              plan_path: str | None = None, plan=None) -> AgentCore:
    """``nmpc_process``: run the NMPC in a child process (the multi-process agent's default;
    the in-process Monte-Carlo runner keeps it in this process)."""
    ids = [a.id for a in scenario.agents]
    if agent_id not in ids:
        raise ConfigError(f"--id: agent {agent_id} is not in scenario {scenario.name!r} (agents {ids})")
    srb = robot_model(robot).srb_params(robot)
    agent = next(a for a in scenario.agents if a.id == agent_id)
    radii = [o.radius for o in obstacle_list(scenario)]
    obstacles = np.c_[perceived_obstacles(scenario)[1], radii] if radii else np.zeros((0, 3))
    spec = controllers.get(scenario.controller)
    if spec.planner is None:
        controller = StandController(robot, srb.mass)
    else:
        from .locomotion import LocomotionController, known_terrain

        # the plan half's fixed slots (the nearest in range fill them): never more than the scenario has
        n_nb, n_ob = spec.slots.sizes(robot, len(ids), len(obstacles))
        planner = None
        if nmpc_process:
            from .nmpc_process import RemotePlanner

            planner = RemotePlanner(robot, agent, scenario, n_neighbours=n_nb, n_obstacles=n_ob, plan_path=plan_path)
        elif plan is None and plan_path:
            from ..common.planfile import load_plan

            plan = load_plan(plan_path)
        controller = LocomotionController(robot, srb, agent, name=scenario.controller, terrain=known_terrain(scenario, robot),
                                          planner=planner, n_neighbours=n_nb, n_obstacles=n_ob, plan=plan)
    ticks_per_step = int(round(robot.nmpc.ts_s * robot.wbc.rate_hz))
    return AgentCore(agent_id, robot, controller, srb.com_offset_body, ticks_per_step,
                     neighbour_ids=tuple(i for i in ids if i != agent_id), obstacles=obstacles)


def ros2_plans(agent_id: int, transport: Transport, keys: Keys, cfg: Ros2Cfg, every: int = 10):
    """The ``--ros2`` mode: this agent's node in rmw_zenoh's graph, publishing every ``every``-th of
    its own plans as ``/robot_<i>/planned_path`` (a MarkerArray of the predicted COM path)."""
    node = Ros2Node(transport, f"quadflock_agent_{agent_id}", cfg, keys.team)
    topic = ros2.planned_path_topic(agent_id)

    def on_plan(_key: str, payload: bytes) -> None:
        step = ros2.plan_step(payload)
        if step is None or step % every:
            return
        try:
            plan = msgs.decode_checked(payload, "Plan")
        except msgs.MessageError:
            return
        node.publish(topic, ros2.MARKERS, ros2.encode(ros2.planned_path(plan), ros2.MARKERS))

    transport.subscribe(keys.plan(agent_id), on_plan)
    return node


def nmpc_in_child(lockstep: bool, flag: bool | None = None) -> bool:
    """Where the multi-process agent runs its NMPC: ``flag`` (``--nmpc-process`` True, ``--nmpc-thread``
    False) if given; else a child process in realtime, where a solve must not hold the interpreter lock
    the 1 kHz WBC needs, and a thread of the agent in lockstep, where the WBC waits for each plan anyway:
    the child's hand-off (pickled inputs and plans, a fifth process waking every 10 ms) then buys nothing
    and costs ~15 % of the stack's CPU (docs/notes/cpu_budget.md, session 18); the plans are the same."""
    return (not lockstep) if flag is None else bool(flag)


def run_agent(agent_id: int, scenario: ScenarioConfig, robot: RobotConfig, transport: Transport, team: str,
              lockstep: bool, nmpc_process: bool = True, plan_path: str | None = None,
              ros2_cfg: Ros2Cfg | None = None) -> int:
    core = make_core(agent_id, scenario, robot, nmpc_process=nmpc_process, plan_path=plan_path)
    node = ros2_plans(agent_id, transport, Keys(team), ros2_cfg) if ros2_cfg is not None else None
    rt = AgentRuntime(core, transport, Keys(team), threaded=True, lockstep=lockstep,
                      faults=scenario.faults, fault_seed=scenario.seed)  # a chaos scenario's network faults

    def _sig(signum, _frame):
        rt._finish(0 if signum == signal.SIGINT else 143, f"signal {signal.Signals(signum).name}", rt._last_t)

    signal.signal(signal.SIGTERM, _sig)
    signal.signal(signal.SIGINT, _sig)
    rt.start()
    log.info("agent %d up (team %s, %s)", agent_id, team, "lockstep" if lockstep else "realtime")
    code = rt.wait()
    log.info("agent %d exits %d: %s", agent_id, code, rt.exit_reason)
    rt.close()
    if node is not None:
        node.close()
    close = getattr(core.controller, "close", None)
    if close is not None:
        close()
    return code


def cli(
    id: int = typer.Option(..., "--id", help="agent id (the scenario's agents[].id)"),
    scenario: str = typer.Option(..., "--scenario", "-s", help="scenario YAML"),
    robot: str = typer.Option("", "--robot", help="robot YAML or name (default: the scenario's)"),
    team: str = typer.Option("demo", "--team"),
    mode: str = typer.Option("lockstep", "--mode", help="lockstep | realtime"),
    zenoh_mode: str = typer.Option("peer", "--zenoh-mode"),
    listen: list[str] = typer.Option([], "--listen", help="Zenoh listen endpoint (repeatable)"),
    connect: list[str] = typer.Option([], "--connect", help="Zenoh connect endpoint (repeatable)"),
    multicast: bool = typer.Option(True, "--multicast/--no-multicast"),
    zenoh_config: str = typer.Option("", "--zenoh-config", help="Zenoh json5 config file read first "
                                                                  "(the launcher's security config)"),
    plan: str = typer.Option("", "--plan", help="plan file of quadflock plan (agents with a goal, no velocity reference)"),
    nmpc_process: Optional[bool] = typer.Option(None, "--nmpc-process/--nmpc-thread",
                                                help="the NMPC in a child process or a thread of this one (default: "
                                                     "a child in realtime, a thread in lockstep)"),
    ros2: bool = typer.Option(False, "--ros2/--no-ros2", help="publish the planned path under rmw_zenoh's names"),
    ros2_domain: int = typer.Option(-1, "--ros2-domain", help="ROS domain id (default $ROS_DOMAIN_ID or 0)"),
    ros2_namespace: str = typer.Option("", "--ros2-namespace", help="topic namespace (default: the team; / for none)"),
) -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        scn, rob, zc = process_config(scenario, robot, mode, zenoh_mode, listen, connect, multicast,
                                      zenoh_config=zenoh_config)
        ros2_cfg = ros2_config(ros2, ros2_domain, ros2_namespace)
    except (ConfigError, ValueError) as exc:
        print(f"quadflock-agent: {str(exc).splitlines()[0]}", file=sys.stderr)
        raise typer.Exit(2)
    tx = ZenohTransport(zc)
    try:
        lockstep = mode == "lockstep"
        code = run_agent(id, scn, rob, tx, team, lockstep=lockstep, nmpc_process=nmpc_in_child(lockstep, nmpc_process),
                         plan_path=plan or None, ros2_cfg=ros2_cfg)
    finally:
        tx.close()
    raise typer.Exit(code)


def main() -> None:
    typer.run(cli)
