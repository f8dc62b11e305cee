"""The live Rerun dashboard (issue 5, item 1): the demo over Zenoh with ``--rerun save:PATH``
writes an ``.rrd`` that the Rerun SDK opens, holding the 3D entities and the time series on
the ``sim_time`` timeline; the tap never blocks and decimates before decoding; bad sinks are
refused in one line."""
from __future__ import annotations

import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import QUADFLOCK, VENV_BIN, ProcGroup, compose_dict, new_team, scenario_dict, write_yaml
from quadflock.common import msgs
from quadflock.common.config import load_robot, parse, ScenarioConfig
from quadflock.viz.dashboard import (NMPC_BUDGET_MS, WBC_BUDGET_MS, Dashboard, LiveDashboard, Scene,
                                         open_recording, parse_sink, peek_head, read_rrd, rrd_scalars)

DURATION_S = 2.0
IDS = (1, 2)
WORLD_STATIC = ["world/terrain/floor", "world/obstacles/true"] + [
    f"world/robot{i}/{p}" for i in IDS for p in ("trunk/body", "footprint/d_th", "reference")]
WORLD_FRAMES = [f"world/robot{i}/{p}" for i in IDS for p in ("trunk", "feet", "legs", "nmpc_path", "grf", "footprint")]
SERIES = [f"plots/robot{i}/{p}" for i in IDS for p in (
    "vx/measured", "vx/reference", "vy/measured", "vy/reference", "grf_z", "nmpc_ms", "wbc_ms", "deadline_misses",
    "consensus_cost")] + [
    "plots/team/distance", "plots/team/min_h"]


def check_dashboard(rrd: Path, duration_s: float, rate_hz: float = 25.0) -> dict:
    """The entities and series the issue names, on the sim_time timeline, at the configured rates.
    Shared with tests/test_replay.py by copy of the expectations, not of this code."""
    e = read_rrd(rrd)
    for p in WORLD_STATIC:
        assert p in e and e[p]["static"], p
    assert "Cylinders3D:radii" in e["world/obstacles/true"]["components"]
    assert "world/obstacles/perceived" in e and "Cylinders3D:centers" in e["world/obstacles/perceived"]["components"]
    n3d = duration_s * rate_hz
    for p in WORLD_FRAMES:
        assert p in e, p
        assert e[p]["timelines"] == {"sim_time"}, (p, e[p]["timelines"])  # sim time is the timeline
        assert 0.9 * n3d <= e[p]["rows"] <= n3d + 2, (p, e[p]["rows"], n3d)
        assert 0.0 <= e[p]["t"][0] and e[p]["t"][-1] <= duration_s + 1e-6
    for i in IDS:
        assert {"Transform3D:translation", "Transform3D:quaternion"} <= e[f"world/robot{i}/trunk"]["components"]
        assert "Points3D:positions" in e[f"world/robot{i}/feet"]["components"]
        assert "LineStrips3D:strips" in e[f"world/robot{i}/legs"]["components"]
        assert "LineStrips3D:strips" in e[f"world/robot{i}/nmpc_path"]["components"]
        assert {"Arrows3D:origins", "Arrows3D:vectors"} <= e[f"world/robot{i}/grf"]["components"]
    for p in SERIES:
        assert p in e and "Scalars:scalars" in e[p]["components"], p
        assert e[p]["timelines"] == {"sim_time"}
    for i in IDS:
        assert e[f"plots/robot{i}/grf_z"]["names"] == ["FL", "FR", "RL", "RR"]
        assert e[f"plots/robot{i}/nmpc_ms"]["names"] == ["solve", "budget"]
        assert e[f"plots/robot{i}/wbc_ms"]["names"] == ["median", "p99", "budget"]
        # the odom velocity at 100 Hz, the NMPC's at its 100 Hz
        assert abs(e[f"plots/robot{i}/vx/measured"]["rows"] - 100 * duration_s) <= 2
        assert abs(e[f"plots/robot{i}/vx/reference"]["rows"] - 100 * duration_s) <= 2
        _t, v = rrd_scalars(rrd, f"plots/robot{i}/nmpc_ms")
        assert np.all(v[:, 1] == NMPC_BUDGET_MS)
        _t, v = rrd_scalars(rrd, f"plots/robot{i}/wbc_ms")
        assert len(v) >= 0.9 * 10 * duration_s and np.all(v[:, 2] == WBC_BUDGET_MS)
    assert e["plots/team/distance"]["names"] == ["robot1-robot2", "d_th"]
    assert e["plots/team/min_h"]["names"] == ["robot1", "robot2", "h = 0 (d_th)"]
    for i in IDS:
        assert "LineStrips3D:strips" in e[f"world/robot{i}/reference"]["components"]
        assert len(e[f"plots/robot{i}/consensus_cost"]["t"]) >= 0.9 * 10 * duration_s  # AgentStatus, 10 Hz
    return e


@pytest.mark.zenoh
def test_demo_with_live_dashboard_saves_the_entities(tmp_path):
    """quadflock up (sim-host + 2 agents as processes over Zenoh) with --rerun save:PATH."""
    rrd = tmp_path / "live.rrd"
    scn = write_yaml(tmp_path / "scenario.yaml", scenario_dict(duration_s=DURATION_S))
    comp = compose_dict(new_team(), scn.name)
    comp["services"]["simhost"]["args"] = ["--rerun", f"save:{rrd}", "--rerun-rate-hz", "25"]
    comp_path = write_yaml(tmp_path / "compose.yaml", comp)
    p = ProcGroup([QUADFLOCK, "up", str(comp_path), "--runs", str(tmp_path / "runs"), "--quiet"], cwd=tmp_path)
    try:
        rc = p.wait(120)
    finally:
        p.kill()
    assert rc == 0, p.output[-3000:]
    e = check_dashboard(rrd, DURATION_S)
    # values: two robots standing 1 m apart (y = +-0.5), trunks at standing height
    t, d = rrd_scalars(rrd, "plots/team/distance")
    assert np.allclose(d[:, 0], 1.0, atol=0.05) and np.all(d[:, 1] == 0.6)
    _t, h = rrd_scalars(rrd, "plots/team/min_h")
    assert np.allclose(h[:, :2], 0.4, atol=0.05) and np.all(h[:, 2] == 0.0)
    _t, vx = rrd_scalars(rrd, "plots/robot1/vx/measured")
    assert np.all(np.abs(vx) < 0.3)
    assert e["world/robot1/trunk"]["t"][:2] == pytest.approx([0.0, 0.04])  # 25 Hz on sim time
    from rerun.chunk import RrdReader

    assert RrdReader(str(rrd)).blueprints(), "no blueprint in the .rrd"


def test_bad_rerun_sink_is_refused_in_one_line(tmp_path):
    scn = write_yaml(tmp_path / "s.yaml", scenario_dict(duration_s=0.1))
    r = subprocess.run([str(VENV_BIN / "quadflock-simhost"), "--scenario", str(scn), "--rerun", "save"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "--rerun" in r.stderr and "save:PATH" in r.stderr
    for bad in ("", "spawn:x", "save:", "file:/x"):
        with pytest.raises(ValueError):
            parse_sink(bad)
    assert parse_sink("save:/a/b.rrd") == ("save", "/a/b.rrd")
    assert parse_sink("connect") == ("connect", None)
    assert parse_sink("connect:rerun+http://127.0.0.1:9876/proxy") == ("connect", "rerun+http://127.0.0.1:9876/proxy")


def _odom(tick: int, x: float = 0.0) -> bytes:
    m = msgs.cls("Odom")(tick=tick, sim_time=tick * 1e-3, robot_id=1, position=np.array([x, 0.0, 0.3]),
                         orientation=np.array([1.0, 0, 0, 0]), linear_velocity=np.array([0.5, 0, 0]),
                         angular_velocity=np.zeros(3))
    return msgs.encode(m, "Odom")


_Q_STAND = None


def _lowstate(tick: int) -> bytes:
    from quadflock.common import a1

    global _Q_STAND
    if _Q_STAND is None:
        _Q_STAND = np.tile(load_robot("a1").stand.q_leg, len(a1.LEGS))
    q = _Q_STAND
    m = msgs.cls("LowState")(tick=tick, sim_time=tick * 1e-3, robot_id=1, q=q, dq=np.zeros(12), tau_est=np.zeros(12),
                             imu_quaternion=np.array([1.0, 0, 0, 0]), imu_gyroscope=np.zeros(3),
                             imu_accelerometer=np.zeros(3), foot_contact=np.ones(4, bool), foot_force=np.zeros(4))
    return msgs.encode(m, "LowState")


def test_peek_head_matches_decode():
    for payload, typ in ((_odom(1234), "Odom"), (_lowstate(77), "LowState")):
        m = msgs.decode(payload, typ)
        assert peek_head(payload) == (m.tick, m.sim_time)
    assert peek_head(b"\x00\x01\x00\x00" + bytes(4)) is None  # too short
    assert peek_head(b"\x00\x00\x00\x00" + bytes(40)) is None  # big-endian CDR: decode instead


def _scene() -> Scene:
    scn = parse({**scenario_dict(duration_s=1.0), "agents": [{"id": 1, "start": [0.0, 0.0, 0.0]}]}, ScenarioConfig, "t")
    return Scene.from_scenario(scn, load_robot("a1"))


def test_decimation_before_decoding(tmp_path, monkeypatch):
    """1 s of 1 kHz odom and LowState: 25 trunk and feet frames, 100 velocity rows; the rest is
    never decoded."""
    rrd = tmp_path / "d.rrd"
    dash = Dashboard(_scene(), open_recording(f"save:{rrd}"), rate_3d_hz=25.0)
    decoded = []
    real = msgs.decode_checked
    monkeypatch.setattr(msgs, "decode_checked", lambda p, t: decoded.append(t) or real(p, t))
    for k in range(1000):
        dash.feed("qf/x/robot/1/odom", _odom(k, 0.001 * k))
        dash.feed("qf/x/robot/1/lowstate", _lowstate(k))
        if k % 40 == 0:  # the lockstep loop re-sends a tick whose answer is slow: shown once
            dash.feed("qf/x/robot/1/odom", _odom(k, 0.001 * k))
            dash.feed("qf/x/robot/1/lowstate", _lowstate(k))
        dash.feed("qf/x/robot/1/lowcmd", b"\x00\x01\x00\x00" + bytes(400))  # not shown: never decoded
    dash.close()
    assert decoded.count("Odom") == 100 and decoded.count("LowState") == 25 and "LowCmd" not in decoded
    e = read_rrd(rrd)
    assert e["world/robot1/trunk"]["rows"] == 25 and e["world/robot1/feet"]["rows"] == 25
    assert e["plots/robot1/vx/measured"]["rows"] == 100
    t, v = rrd_scalars(rrd, "plots/robot1/vx/measured")
    assert np.allclose(v[:, 0], 0.5) and t[1] - t[0] == pytest.approx(0.01)
    # feet from the joints through Pinocchio: on the ground below a 0.3 m base, inside the footprint
    from rerun.chunk import RrdReader

    for ch in RrdReader(str(rrd)).stream():
        if ch.entity_path == "/world/robot1/feet" and not ch.is_static:
            feet = np.array(ch.to_record_batch().column("Points3D:positions").to_pylist()[0])
            assert feet.shape == (4, 3) and np.all(np.abs(feet[:, 1]) < 0.25) and np.all(feet[:, 2] < 0.1)
            break


def test_live_tap_never_blocks_and_drops_when_full(tmp_path):
    """A worker that is far too slow: ``offer`` still returns at once, the queue stays bounded,
    samples beyond it are dropped and counted, and the frames of a backlog are skipped."""
    dash = Dashboard(_scene(), open_recording(f"save:{tmp_path / 'slow.rrd'}"))
    gate = threading.Event()
    real_feed = dash.feed

    def slow_feed(key, payload, frames=True):
        gate.wait()
        real_feed(key, payload, frames)

    dash.feed = slow_feed
    live = LiveDashboard(dash, maxsize=100, behind=10, period_s=0.01)
    payloads = [_odom(40 * k) for k in range(1000)]  # all at the 3D rate: all wanted
    t0 = time.perf_counter()
    for p in payloads:
        live.offer("qf/x/robot/1/odom", p)
    dt = time.perf_counter() - t0
    assert dt < 0.5, dt
    assert live.dropped >= 1000 - 101
    gate.set()
    live.close()
    assert dash.frames_skipped > 0
    e = read_rrd(tmp_path / "slow.rrd")
    assert e["plots/robot1/vx/measured"]["rows"] == 1000 - live.dropped  # every kept sample's series row
    assert e["world/robot1/trunk"]["rows"] < 1000 - live.dropped  # frames of the backlog skipped


# --------------------------------------------------------------------------- reference paths, consensus cost
def _static_strips(rrd: Path, entity: str) -> list[np.ndarray]:
    from rerun.chunk import RrdReader

    for ch in RrdReader(str(rrd)).stream():
        if ch.entity_path.lstrip("/") == entity and ch.is_static:
            rb = ch.to_record_batch()
            if "LineStrips3D:strips" in rb.schema.names:
                return [np.asarray(strip, float) for strip in rb.column("LineStrips3D:strips").to_pylist()[0]]
    return []


def _plan_msg(i: int, t: float, x0: float = 0.0) -> bytes:
    x = np.zeros((11, 12))
    x[:, 0], x[:, 2] = x0, 0.3
    return msgs.encode(msgs.cls("Plan")(step=int(round(t * 100)), sim_time=t, agent_id=i, horizon=10, ts=0.01,
                                        x=x.ravel(), u=np.zeros(120), status=0, solver="test", solve_ms=1.0),
                       "Plan")


def test_reference_paths_and_consensus_cost(tmp_path):
    """Robot 1 goes to a goal (the planner's x_ref(t), read from the plan file once it is there), robot 2
    follows a velocity reference (its straight line); the consensus cost w U comes from AgentStatus."""
    from types import SimpleNamespace

    from quadflock.agent.runtime import AgentCore
    from quadflock.common.planfile import save_plan
    from quadflock.ops.inprocess import plan_for

    scn = parse({**scenario_dict(duration_s=4.0), "agents": [
        {"id": 1, "start": [0.0, 1.0, 0.0], "goal": [2.0, 1.0]},
        {"id": 2, "start": [0.0, -1.0, 0.0], "velocity_reference": [0.25, 0.0]}]}, ScenarioConfig, "t")
    robot = load_robot("a1")
    plan = plan_for(scn, robot)
    plan_path = tmp_path / "plan.json"  # not there yet: the planner service is still running
    rrd = tmp_path / "ref.rrd"
    dash = Dashboard(Scene.from_scenario(scn, robot), open_recording(f"save:{rrd}"), plan_path=plan_path)
    dash.log_static()
    dash.feed("qf/x/agent/1/plan", _plan_msg(1, 0.0))
    assert 1 not in dash.scene.references and 2 in dash.scene.references
    save_plan(plan_path, plan)
    dash.feed("qf/x/agent/1/plan", _plan_msg(1, 0.5))  # looked for 0.5 s ago: not yet again
    assert 1 not in dash.scene.references
    dash.feed("qf/x/agent/1/plan", _plan_msg(1, 1.0))
    assert 1 in dash.scene.references
    core = AgentCore(2, robot, SimpleNamespace(mode="trot", name="hocbf_dnmpc"), np.zeros(3), 10)
    costs = [0.0, -1.5e6, -2.5e6]
    for k, c in enumerate(costs):
        core.consensus_cost = c
        dash.feed("qf/x/agent/2/status", core.status(0.1 * k))
    dash.close()

    e = read_rrd(rrd)
    for i in (1, 2):
        assert e[f"world/robot{i}/reference"]["static"]
    (ref1,) = _static_strips(rrd, "world/robot1/reference")
    _t, x_ref = plan.table(1)
    np.testing.assert_allclose(ref1, x_ref[:, :3])
    assert np.linalg.norm(ref1[-1, :2] - [2.0, 1.0]) < 0.1  # it ends at the goal
    (ref2,) = _static_strips(rrd, "world/robot2/reference")
    np.testing.assert_allclose(ref2[:, :2], [[0.0, -1.0], [1.0, -1.0]])  # 0.25 m/s over the 4 s run
    t, v = rrd_scalars(rrd, "plots/robot2/consensus_cost")
    np.testing.assert_allclose(t, [0.0, 0.1, 0.2])
    np.testing.assert_allclose(v[:, 0], costs)


def test_status_consensus_cost_is_the_nmpcs():
    """AgentStatus.consensus_cost (runtime.plan_consensus_cost on the OSDCP estimates) is the NMPC's own
    consensus term (Nmpc.consensus_cost) on the same plan and neighbours; 0 for neighbours out of range."""
    from quadflock.agent.nmpc import Nmpc
    from quadflock.agent.osdcp import NeighbourEstimate
    from quadflock.agent.runtime import plan_consensus_cost
    from quadflock.common import a1

    robot = load_robot("a1")
    nm = Nmpc(robot, a1.srb_params(robot), n_neighbours=3, n_obstacles=0)
    n = nm.N
    rng = np.random.default_rng(3)
    x = np.zeros((n + 1, 12))
    x[:, 0] = np.linspace(0.0, 0.1, n + 1)
    nbs = [np.c_[np.full(n + 1, 0.3), np.full(n + 1, 0.9 + 0.6 * j)] + rng.normal(0, 0.01, (n + 1, 2))
           for j in range(3)]
    est = [NeighbourEstimate(j + 2, nbs[j], 0, True, 0.0) for j in range(3)]
    ours = plan_consensus_cost(x, est, robot)
    assert ours != 0.0
    assert ours == pytest.approx(nm.consensus_cost(x, np.stack(nbs, axis=1)), rel=1e-9)
    far = [NeighbourEstimate(2, nbs[0] + 100.0, 0, True, 0.0)]
    assert plan_consensus_cost(x, far, robot) == 0.0
    assert plan_consensus_cost(x, [NeighbourEstimate(2, nbs[0], 0, False, 0.0)], robot) == 0.0  # gone: held
