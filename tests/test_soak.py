"""The soak harness (``quadflock bench soak``) on a short run: it samples every process of the
team (sim-host, agents, their NMPC children), and the run ends with every process exiting 0."""
from __future__ import annotations

import json

import pytest

from quadflock.ops.soak import soak, soak_scenario


def test_soak_scenario_partitions_each_agent_in_turn():
    scn = soak_scenario(3, 250.0, fault_every_s=60.0)
    assert [a.id for a in scn.agents] == [1, 2, 3]
    assert scn.faults.partition == ["agent:1@60.0..61.0", "agent:2@120.0..121.0", "agent:3@180.0..181.0",
                                    "agent:1@240.0..241.0"]
    ys = [a.start[1] for a in scn.agents]
    assert ys == sorted(ys) and abs(sum(ys)) < 1e-9


@pytest.mark.zenoh
def test_short_soak_samples_every_process_and_exits_cleanly(tmp_path):
    res = soak(2, 4.0, tmp_path, sample_s=0.5, warmup_s=0.0, fault_every_s=2.0, record=False)
    assert res["exit_code"] == 0 and set(res["service_exit_codes"].values()) == {0}
    assert json.loads((tmp_path / "soak.json").read_text())["agents"] == 2
    names = {p["process"].split("/")[0] for p in res["processes"]}
    assert {"simhost", "agent1", "agent2"} <= names
    # each agent's NMPC child process is watched too
    assert sum("/" in p["process"] for p in res["processes"]) >= 2
    for p in res["processes"]:
        assert p["samples"] >= 2 and p["fds"][0] > 0 and p["threads"][0] >= 1
    assert res["deadline_misses"] is not None  # reported (a loaded machine may miss a lockstep deadline)


def test_loop_timer_stats_while_another_thread_adds():
    """The agent's status thread reads a loop's timer while the loop appends to it: no BufferError."""
    import threading
    import time

    from quadflock.common.timing import LoopTimer

    lt, errors, n = LoopTimer(), [], 200_000

    def loop():
        try:
            for i in range(n):
                lt.add(0.1)
                if i % 50 == 0:
                    time.sleep(0)  # hand the interpreter over, as the 1 kHz loop does between ticks
        except Exception as exc:  # noqa: BLE001 - the failure under test
            errors.append(exc)

    th = threading.Thread(target=loop)
    th.start()
    reads = 0
    while th.is_alive():
        lt.stats()
        reads += 1
    th.join()
    assert not errors, errors
    assert reads > 10 and lt.stats()["count"] == len(lt) == n


def test_soak_row_is_spaced_at_the_lj_equilibrium():
    """At 1.2 m the consensus term drew a row of four together, sideways, until all four fell; at
    2^(1/6) sigma no robot of the row is pulled."""
    from quadflock.agent.consensus import lj_equilibrium
    from quadflock.common.config import load_robot

    eq = lj_equilibrium(load_robot().consensus.sigma)
    ys = [a.start[1] for a in soak_scenario(4, 10.0).agents]
    assert all(abs((b - a) - eq) < 1e-3 for a, b in zip(ys, ys[1:])), (ys, eq)
    assert [a.start[1] for a in soak_scenario(2, 10.0, spacing_m=1.5).agents] == [-0.75, 0.75]
