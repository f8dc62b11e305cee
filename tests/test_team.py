"""Team safety in MuJoCo, lockstep (paper Sec. V-B): HOCBF-DNMPC with OSDCP keeps d_th
between robots and from obstacles, every robot reaches its goal, nobody falls."""
from __future__ import annotations

import numpy as np
import pytest

from quadflock.common.config import CONFIG_DIR, load_scenario, robot_for
from quadflock.ops.inprocess import run_inprocess
from quadflock.ops.logs import odom_tracks

TOL_M = 0.05  # the stated tolerance on d_th (COM to COM / obstacle centre, xy)


def _run(name: str, tmp_path):
    scn = load_scenario(CONFIG_DIR / "scenarios" / f"{name}.yaml")
    robot = robot_for(scn)
    s = run_inprocess(scn, robot, tmp_path / name)
    return scn, robot, s


def _check_safe_and_arrived(scn, robot, s):
    d_th = robot.hocbf.d_th
    physical = [c for c in s["collisions"] if c["kind"] in ("robot-robot", "robot-obstacle", "trunk-ground")]
    assert not physical, physical
    for i, a in s["agents"].items():
        assert a["reached"] and not a["fell"], (i, a)
    assert s["min_robot_robot_distance_m"] >= d_th - TOL_M, s["min_robot_robot_distance_m"]
    if s["min_robot_obstacle_distance_m"] is not None:
        assert s["min_robot_obstacle_distance_m"] >= d_th - TOL_M
    assert s["min_h"] is not None and s["min_h"] >= -TOL_M
    assert s["success"]


# slow (150 s: push_pair's two-robot walk; the default suite's team safety is test_cbf's and test_consensus's closed loops and test_determinism's team over Zenoh)
@pytest.mark.slow
@pytest.mark.parametrize("name", ["push_pair"])
def test_team_scenario_is_safe_and_arrives(name, tmp_path):
    scn, robot, s = _run(name, tmp_path)
    _check_safe_and_arrived(scn, robot, s)


@pytest.mark.slow
def test_intersect_bends_the_crossing_references_apart(tmp_path):
    """Without the HOCBF the references would bring the COMs to 0 m at t ~ 7 s."""
    scn, robot, s = _run("intersect", tmp_path)
    _check_safe_and_arrived(scn, robot, s)
    tr = odom_tracks(tmp_path / "intersect" / "log.mcap")
    d = np.hypot(*(tr[1]["pos"][:, :2] - tr[2]["pos"][:, :2]).T)
    assert d.min() >= robot.hocbf.d_th - TOL_M
    assert s["agents"]["1"]["reached"] and s["agents"]["2"]["reached"]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["uncertain_obstacles", "four_agents"])
def test_long_team_scenarios(name, tmp_path):
    scn, robot, s = _run(name, tmp_path)
    _check_safe_and_arrived(scn, robot, s)


@pytest.mark.slow
def test_consensus_keeps_the_pair_nearer_the_lj_equilibrium(tmp_path):
    """Paper Fig. 6: once clear of the obstacles, w > 0 keeps the distance nearer 2^(1/6) sigma."""
    out = {}
    for name in ("consensus_on", "consensus_off"):
        scn, robot, s = _run(name, tmp_path)
        assert s["success"], s
        tr = odom_tracks(tmp_path / name / "log.mcap")
        clear = tr[1]["pos"][:, 0] > 6.0  # past the obstacles (region x < 5 m)
        d = np.hypot(*(tr[1]["pos"][clear, :2] - tr[2]["pos"][clear, :2]).T)
        eq = 2 ** (1 / 6) * robot.consensus.sigma
        out[name] = float(np.mean(np.abs(d - eq)))
    assert out["consensus_on"] < out["consensus_off"], out


def _standing_row(agents: int, seconds: float, spacing: float, while_standing: bool, out):
    from quadflock.common.config import apply_robot_overrides, load_robot
    from quadflock.ops.soak import soak_scenario

    # True is the paper's value: the override drops the deviation consensus.while_standing
    robot = apply_robot_overrides(load_robot(), {"consensus": {"while_standing": while_standing}}, "test")
    scn = soak_scenario(agents, seconds, spacing_m=spacing, drop_plan=0.0, delay_ms=0.0, fault_every_s=1e9)
    s = run_inprocess(scn, robot, out)
    tr = odom_tracks(out / "log.mcap")
    moved = max(float(np.abs(d["pos"][:, 1] - d["pos"][0, 1]).max()) for d in tr.values())
    return s, moved


def test_robots_told_to_stand_are_not_drawn_by_the_lj_term(tmp_path):
    """consensus.while_standing (ours): a pair standing 1.2 m apart (LJ equilibrium 0.95 m) stays put;
    with the paper's LJ term always on, the same pair leans into it within a second."""
    s, moved = _standing_row(2, 1.0, 1.2, False, tmp_path / "off")
    assert not s["collisions"] and moved < 0.005, (moved, s["collisions"])
    s, moved = _standing_row(2, 1.0, 1.2, True, tmp_path / "on")
    assert moved > 0.02, moved


@pytest.mark.slow
def test_a_standing_row_of_four_stays_up(tmp_path):
    """The soak's row at 1.2 m: with the LJ on while standing all four leaned 15 cm, tipped over
    their feet's edge and fell by 2.5 s (measured); now none moves."""
    s, moved = _standing_row(4, 4.0, 1.2, False, tmp_path / "row")
    assert not s["collisions"] and moved < 0.005 and s["min_robot_robot_distance_m"] > 1.19, (moved, s)


def test_the_status_counts_the_nmpc_steps_answered_with_the_fallback_plan():
    """AgentStatus.nmpc_fallbacks: one per NMPC step whose plan is the fallback, none for the others;
    nmpc_fallback_reason: the latest fallback's time and the solver's first line, kept until the next."""
    import numpy as np

    from quadflock.agent.controller import PlanResult
    from quadflock.agent.runtime import AgentCore
    from quadflock.agent.state import Measurement
    from quadflock.common import msgs
    from quadflock.common.config import load_robot

    robot = load_robot("a1")
    Plan = msgs.cls("Plan")
    N = robot.nmpc.horizon

    class FixedStatuses:  # a controller whose plans carry these statuses in turn
        name, mode = "fixed_statuses", "trot"
        statuses = [Plan.STATUS_OPTIMAL, Plan.STATUS_FALLBACK, Plan.STATUS_ACCEPTABLE, Plan.STATUS_FALLBACK]

        def plan(self, m, ctx=None):
            st = self.statuses.pop(0)
            why = f"hpipm: return status 3 (at step {len(self.statuses)})\nsecond line" if st == Plan.STATUS_FALLBACK else ""
            return PlanResult(np.zeros((N + 1, 12)), np.zeros((N, 12)), st, "fixed", message=why)

    core = AgentCore(1, robot, FixedStatuses(), np.zeros(3), ticks_per_step=10)
    m = Measurement(0, 0.0, np.zeros(12), np.zeros(12), np.ones(4, bool), np.zeros(3), np.array([1.0, 0, 0, 0]),
                    np.zeros(3), np.zeros(3))
    seen = []
    for k in range(4):
        m.tick, m.t = 10 * k, 0.01 * k
        core.plan(m)
        st = msgs.decode(core.status(m.t), "AgentStatus")
        seen.append((st.nmpc_fallbacks, st.nmpc_fallback_reason))
    assert seen == [(0, ""), (1, "0.010 s: hpipm: return status 3 (at step 2)"),
                    (1, "0.010 s: hpipm: return status 3 (at step 2)"), (2, "0.030 s: hpipm: return status 3 (at step 0)")]
