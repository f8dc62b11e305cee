"""``quadflock bench lateral`` (bench/lateral.py): its scenarios and its limit rule, without
running an episode (each one is a MuJoCo episode; the bench itself is run by hand)."""
from __future__ import annotations

import pytest

from quadflock.bench import lateral


def test_scenario_commands_a_sideways_step_on_the_asked_terrain():
    s = lateral.scenario(0.6, "blocks", 3.0)
    a = s.agents[0]
    assert a.velocity_reference == [0.0, 0.6] and a.start == [0.0, 0.0, 0.0]
    assert a.command_start_s == lateral.STAND_S and s.duration_s == pytest.approx(lateral.STAND_S + 3.0)
    assert s.terrain.type == "blocks" and s.terrain.max_height_m == 0.05
    assert s.terrain.area_m[1] <= 0.0 and s.terrain.area_m[3] >= 0.6 * 3.0  # blocks under the whole walk
    assert lateral.scenario(-0.6, "blocks", 3.0).terrain.area_m[1] <= -0.6 * 3.0
    assert lateral.scenario(0.3, "flat", 2.0).terrain.type == "flat"
    with pytest.raises(ValueError, match="terrain 'ice'"):
        lateral.scenario(0.3, "ice", 2.0)


def test_limit_is_the_fastest_speed_below_the_first_fall(monkeypatch):
    falls = {("flat", 0.9), ("blocks", 0.6)}
    monkeypatch.setattr(lateral, "run_one", lambda v, t, s, o=None: {"terrain": t, "vy_cmd_mps": v,
                                                                       "fell": (t, v) in falls})
    rep = lateral.run((0.9, 0.3, 0.6, 1.2), ("flat", "blocks"), 3.0)
    assert rep["stays_up_to_mps"] == {"flat": 0.6, "blocks": 0.3}
    assert [r["vy_cmd_mps"] for r in rep["runs"] if r["terrain"] == "flat"] == [0.3, 0.6, 0.9, 1.2]
