"""The sim-host's realtime mode measures how late each tick began (issue 18 item 5)."""
import time

from quadflock.common.config import robot_for
from quadflock.common.keys import Keys
from quadflock.common.transport import InprocBus, InprocTransport
from quadflock.ops.scenario_gen import random_scenario
from quadflock.simhost.sim import SimHost, SimOptions


def _sim(mode: str, seconds: float) -> SimHost:
    scn = random_scenario(0, agents=2, obstacles=2, terrain="flat", distance=2.0, controller="hocbf_dnmpc")
    scn = scn.model_copy(update={"duration_s": seconds})
    return SimHost(scn, robot_for(scn), InprocTransport(InprocBus()), Keys("rt"),
                   SimOptions(mode=mode, record=False, wait_for_agents=False, lockstep_timeout_s=0.0))


def test_realtime_ticks_are_paced_and_their_lateness_reported():
    """0.3 simulated s with no agent: paced to the wall clock (about 0.3 s, not the few ms of a free
    run), one lateness sample per tick, none negative; lockstep reports no lateness."""
    sim = _sim("realtime", 0.3)
    t0 = time.monotonic()
    s = sim.run()
    wall = time.monotonic() - t0
    assert wall >= 0.29, wall
    late = s["simhost_tick_lateness_ms"]
    assert late["count"] == sim.n_ticks and 0.0 <= late["median"] <= late["p99"] <= late["max"], late
    assert "simhost_tick_lateness_ms" not in _sim("lockstep", 0.05).run()


def test_a_stalled_sim_host_resyncs_instead_of_rushing():
    """One 60 ms stall of the sim-host at tick 100 of 300: the schedule moves on by it (one resync,
    >= 50 ms lost, the run takes >= 0.35 s of wall time) rather than stepping the missed ticks back
    to back (which would end near 0.3 s); the stalled tick's lateness is the max reported."""
    sim = _sim("realtime", 0.3)
    step = sim.step_once

    def stalling(deadline=None):
        if sim.tick == 100:
            time.sleep(0.06)
        step(deadline)

    sim.step_once = stalling
    t0 = time.monotonic()
    s = sim.run()
    wall = time.monotonic() - t0
    assert s["simhost_resyncs"] >= 1 and s["simhost_resync_lost_s"] >= 0.05, s
    assert wall >= 0.35, wall
    assert s["simhost_tick_lateness_ms"]["max"] >= 50.0, s["simhost_tick_lateness_ms"]
    assert s["simhost_tick_lateness_ms"]["median"] < 10.0, s["simhost_tick_lateness_ms"]
    assert s["sim_seconds_per_wall_second"] < 0.3 / 0.35 + 0.01, s["sim_seconds_per_wall_second"]  # from the first slot
