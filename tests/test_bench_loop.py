"""``quadflock bench loop``'s CPU budget (ops/procs.py's CpuSampler, ops/bench.py): per kind of process
and per process, CPU s per simulated s, summing to about the stack's rusage total."""
from __future__ import annotations

import pytest

from quadflock.ops.bench import _cpu_budget


def test_cpu_budget_sums_processes_per_kind_and_keeps_the_remainder():
    by = {"simhost": ("simhost", 4.0), "agent1": ("agent", 2.0), "agent2": ("agent", 1.0),
          "agent1/python:7": ("nmpc", 0.5), "launcher": ("other", 0.5)}
    res = _cpu_budget(by, cpu_s=9.0, sim_s=2.0)
    assert res["cpu_by_kind"] == {"simhost": 2.0, "agent": 1.5, "nmpc": 0.25, "other": 0.25}
    assert list(res["cpu_by_kind"]) == ["simhost", "agent", "nmpc", "other"]  # the table's order
    assert res["cpu_by_process"]["agent2"] == {"kind": "agent", "cpu_s_per_sim_s": 0.5}
    assert res["cpu_attributed_s_per_sim_s"] == 4.0 and res["cpu_unattributed_s_per_sim_s"] == 0.5
    assert res["cpu_by_thread"] == {}
    th = _cpu_budget(by, 9.0, 2.0, {"agent1": {"Zenoh runtime": 0.4, "WBC loop": 1.2, "other Python": 0.2}})
    assert th["cpu_by_thread"] == {"agent1": {"WBC loop": 0.6, "Zenoh runtime": 0.2, "other Python": 0.1}}
    assert list(th["cpu_by_thread"]["agent1"]) == ["WBC loop", "Zenoh runtime", "other Python"]  # largest first


@pytest.mark.zenoh
def test_bench_loop_reports_cpu_by_kind_and_by_process():
    """2 simulated s of the stand scenario: the sim-host's and the agents' CPU are seen, each agent's
    process is named as in the compose, and the kinds add up to the rusage total within 25 %."""
    from quadflock.ops.bench import loop_bench

    res = loop_bench(2.0, record=False, progress=False)
    assert res["exit_code"] == 0, res
    kinds, procs = res["cpu_by_kind"], res["cpu_by_process"]
    assert kinds["simhost"] > 0 and kinds["agent"] > 0, kinds
    assert procs["agent1"]["kind"] == procs["agent2"]["kind"] == "agent"
    assert procs["agent1"]["cpu_s_per_sim_s"] > 0 and procs["agent2"]["cpu_s_per_sim_s"] > 0
    assert sum(kinds.values()) == pytest.approx(res["cpu_s_per_sim_s"], rel=0.25), res
    assert res["agent_timing"]["agent1"]["wbc_tick_ms"]["count"] > 0
    # each agent's threads: its 1 kHz loop (named qf-wbc-1 for the OS) and the transport's (Zenoh's runtime,
    # its callbacks into Python; how Zenoh names its threads is its own, so not which group)
    threads = res["cpu_by_thread"]["agent1"]
    assert threads["WBC loop"] > 0 and set(threads) & {"Zenoh runtime", "other Python"}, threads
    assert sum(threads.values()) == pytest.approx(procs["agent1"]["cpu_s_per_sim_s"], rel=0.25), (threads, procs)
    assert "main" in res["cpu_by_thread"]["simhost"]


def test_bench_loop_set_overrides_the_scenario_robot_and_refuses_an_undeclared_deviation():
    """``bench loop --set``: the override joins the scenario's own (intersect keeps consensus.w = 0),
    is resolved before anything starts, and an undeclared deviation is one line and exit 2."""
    from typer.testing import CliRunner

    from quadflock.common.config import CONFIG_DIR, robot_for
    from quadflock.ops.bench import loop_scenario
    from quadflock.ops.cli import app

    scn, name = loop_scenario(CONFIG_DIR / "scenarios" / "intersect.yaml", 1.0,
                        {"wbc": {"hold_ticks": 2}, "deviations": {"wbc.hold_ticks": "test"}})
    robot = robot_for(scn)
    assert name == "intersect" and scn.duration_s == 1.0 and robot.wbc.hold_ticks == 2 and robot.consensus.w == 0.0
    r = CliRunner().invoke(app, ["bench", "loop", "--duration", "0.5", "--scenario",
                                 str(CONFIG_DIR / "scenarios" / "intersect.yaml"), "--set", "wbc.hold_ticks=2"])
    assert r.exit_code == 2 and "wbc.hold_ticks = 2 differs from the paper's 1" in r.output, r.output
