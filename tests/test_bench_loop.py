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
