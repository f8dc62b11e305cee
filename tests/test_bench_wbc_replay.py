"""``quadflock bench wbc --replay`` (bench/wbc_replay.py): a recorded episode's ticks replayed through a
fresh controller give the recorded torques bit for bit, and a changed controller is caught."""
from __future__ import annotations

import numpy as np
import pytest

from quadflock.bench import wbc_replay
from quadflock.common.config import apply_robot_overrides, robot_for
from quadflock.ops.evaluate import EvalSpec, episode_scenario


@pytest.fixture(scope="module")
def recorded():
    spec = EvalSpec(controllers=("hocbf_dnmpc",), agents=2, obstacles=20, family="corridor", perception="map")
    scn = episode_scenario(0, "hocbf_dnmpc", spec)
    robot = robot_for(scn)
    return scn, robot, wbc_replay.record(scn, robot, 1.5)


def test_replayed_ticks_give_the_recorded_torques_bit_for_bit(recorded):
    scn, robot, events = recorded
    ticks = [e for e in events if e[0] == "tick"]
    plans = [e for e in events if e[0] == "plan"]
    assert len(ticks) == 1500 and len(plans) == 150  # every tick and every 10 ms plan of agent 1
    assert any(np.abs(e[2]).max() > 1.0 for e in ticks)  # torques that hold a robot up, not zeros
    rep = wbc_replay.replay(scn, robot, events)
    assert rep["ticks"] == 1500 and rep["mismatched_ticks"] == 0 and rep["first_mismatch_tick"] is None
    assert 0.0 < rep["cpu_ms"]["median"] <= rep["cpu_ms"]["p99"] <= rep["cpu_ms"]["max"]
    assert all(v is not None and v > 0.0 for v in rep["wbc_phases_ms_median"].values())


def test_a_changed_controller_is_caught_at_the_first_tick_it_changes(recorded):
    scn, robot, events = recorded
    other = apply_robot_overrides(robot, {"wbc": {"kp_pos": [100.0, 100.0, 151.0]}}, "test")
    rep = wbc_replay.replay(scn, other, events)
    assert rep["mismatched_ticks"] > 0 and rep["first_mismatch_tick"] is not None


def test_a_controller_without_a_wbc_is_refused_in_one_line():
    spec = EvalSpec(controllers=("stand",), agents=1, obstacles=0, family="corridor", perception="map")
    scn = episode_scenario(0, "stand", spec)
    with pytest.raises(ValueError, match="no WBC to replay"):
        wbc_replay.record(scn, robot_for(scn), 0.1)
