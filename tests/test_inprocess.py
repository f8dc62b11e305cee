"""One episode in one process (DESIGN.md "Transports", "Time"): the stand scenario succeeds,
runs bit for bit the same twice, and its MCAP opens with outside readers only."""
from __future__ import annotations

import json
from collections import Counter

import pytest

from conftest import mcap_raw, payloads, topic_suffix
from quadflock.common import ros2
from quadflock.common.config import CONFIG_DIR, load_robot, load_scenario
from quadflock.ops.inprocess import run_inprocess

STAND = CONFIG_DIR / "scenarios" / "stand.yaml"
IDS = (1, 2)


@pytest.fixture(scope="module")
def stand_runs(tmp_path_factory):
    """The shipped stand scenario, run twice in-process."""
    scn, robot = load_scenario(STAND), load_robot("a1")
    out = []
    for k in range(2):
        d = tmp_path_factory.mktemp(f"stand{k}")
        summary = run_inprocess(scn, robot, d)
        out.append((d, summary))
    return scn, out


def test_stand_succeeds(stand_runs):
    scn, runs = stand_runs
    d, summary = runs[0]
    assert summary == json.loads((d / "summary.json").read_text())
    assert summary["success"] and summary["completed"]
    assert summary["sim_time_s"] == pytest.approx(scn.duration_s)
    assert summary["collisions"] == []
    assert summary["deadline_misses"] == 0
    assert summary["rejected_messages"]["lowcmd"] == 0
    assert summary["mode"] == "lockstep"
    assert set(summary["agents"]) == {"1", "2"}
    for i in ("1", "2"):
        a = summary["agents"][i]
        assert not a["fell"], a
        assert 0.25 <= a["min_trunk_height_m"] <= a["max_trunk_height_m"] <= 0.32, a
        assert a["agent_died_at_s"] is None and a["damped_at_s"] is None
        assert a["rejected_commands"] == 0 and a["deadline_misses"] == 0
        assert a["controller"] == "stand"
        assert a["wbc_tick_ms"]["count"] == int(round(scn.duration_s * 1000))
    # the robots stand 1 m apart and stay about there
    assert summary["min_robot_robot_distance_m"] == pytest.approx(1.0, abs=0.05)
    for key in ("success", "agents", "min_robot_robot_distance_m", "min_robot_obstacle_distance_m", "collisions",
                "min_h", "nmpc_solve_ms", "wbc_tick_ms", "deadline_misses", "sim_time_s", "wall_time_s"):
        assert key in summary, key
    for key in ("reached", "fell", "distance_traveled_m"):
        assert key in summary["agents"]["1"], key


def test_stand_is_bit_for_bit_reproducible(stand_runs):
    _scn, runs = stand_runs
    a, b = (mcap_raw(d / "log.mcap") for d, _ in runs)
    for i in IDS:
        for kind in ("lowstate", "odom", "lowcmd"):
            topic = f"robot/{i}/{kind}"
            pa, pb = payloads(a, topic), payloads(b, topic)
            assert pa and pa == pb, topic
        # the log timeline too
        assert [t for t, _ in a[f"robot/{i}/lowstate"]] == [t for t, _ in b[f"robot/{i}/lowstate"]]
    s0, s1 = runs[0][1], runs[1][1]
    for i in ("1", "2"):
        for k in ("min_trunk_height_m", "max_trunk_height_m", "distance_traveled_m", "max_tilt_rad"):
            assert s0["agents"][i][k] == s1["agents"][i][k]


def test_mcap_has_every_topic_with_expected_counts(stand_runs):
    scn, runs = stand_runs
    d, _ = runs[0]
    raw = mcap_raw(d / "log.mcap")
    n = int(round(scn.duration_s * 1000))  # 1 kHz ticks
    for i in IDS:
        assert len(raw[f"robot/{i}/lowstate"]) == n
        assert len(raw[f"robot/{i}/odom"]) == n
        assert len(raw[f"robot/{i}/lowcmd"]) == n
        assert len(raw[f"agent/{i}/plan"]) == n // 10  # 100 Hz
        assert len(raw[f"agent/{i}/status"]) >= n // 100  # 10 Hz (plus the final one)
    assert n // 10 <= len(raw["world/clock"]) <= n // 10 + 5  # 100 Hz plus state changes
    assert len(raw["world/obstacles"]) >= 1


def test_mcap_opens_with_mcap_ros2_alone(stand_runs):
    """Read with mcap / mcap_ros2 only: channels are cdr with ros2msg schemas and every message decodes."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    scn, runs = stand_runs
    path = runs[0][0] / "log.mcap"
    n = int(round(scn.duration_s * 1000))
    with open(path, "rb") as f:
        reader = make_reader(f)
        summ = reader.get_summary()
        assert reader.get_header().profile == "ros2"
    assert summ is not None and summ.statistics is not None
    for ch in summ.channels.values():
        sch = summ.schemas[ch.schema_id]
        assert ch.message_encoding == "cdr" and sch.encoding == "ros2msg"
        assert sch.name.startswith("quadflock_msgs/msg/") or sch.name in ros2.STD_TYPES  # ours, or ROS 2's beside them
    counts: Counter = Counter()
    ticks: dict[str, list[int]] = {}
    answered: dict[str, list[int]] = {}
    with open(path, "rb") as f:
        decoded = list(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
    for _schema, channel, message, msg in decoded:
        topic = topic_suffix(channel.topic)
        counts[topic] += 1
        if topic.endswith("lowstate"):
            ticks.setdefault(topic, []).append(msg.tick)
            assert msg.robot_id == int(topic.split("/")[1])
            assert len(msg.q) == 12 and len(msg.foot_contact) == 4
            assert message.log_time == msg.tick * 1_000_000  # log time is the sim time of the tick
        elif topic.endswith("lowcmd"):
            answered.setdefault(topic, []).append(msg.tick)
            assert len(msg.tau) == 12 and len(msg.kp) == 12
        elif topic.endswith("plan"):
            assert len(msg.x) == (msg.horizon + 1) * 12 and len(msg.u) == msg.horizon * 12
    assert sum(counts.values()) == summ.statistics.message_count
    for i in IDS:
        assert ticks[f"robot/{i}/lowstate"] == list(range(n))
        assert answered[f"robot/{i}/lowcmd"] == list(range(n))  # LowCmd k answers LowState k, every tick
        for kind in ("lowstate", "lowcmd", "odom"):
            assert counts[f"robot/{i}/{kind}"] == n
        assert counts[f"agent/{i}/plan"] == n // 10
    assert counts["world/clock"] >= n // 10


def test_no_out_dir_records_nothing(tmp_path):
    from conftest import scenario_dict
    from quadflock.common.config import ScenarioConfig

    scn = ScenarioConfig.model_validate(scenario_dict(duration_s=0.2))
    summary = run_inprocess(scn, load_robot("a1"), None)
    assert summary["completed"] and summary["sim_time_s"] == pytest.approx(0.2)


def test_cli_run_inprocess_writes_the_run_folder(tmp_path):
    import subprocess

    from conftest import QUADFLOCK, scenario_dict, write_yaml

    scn = write_yaml(tmp_path / "scn.yaml", scenario_dict(duration_s=0.5))
    out = tmp_path / "out"
    r = subprocess.run([QUADFLOCK, "run", str(scn), "--inprocess", "--out", str(out), "--seed", "3", "-q"],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    for f in ("log.mcap", "summary.json", "scenario.yaml"):
        assert (out / f).is_file(), f
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"] and summary["seed"] == 3 and summary["sim_time_s"] == pytest.approx(0.5)
    assert load_scenario(out / "scenario.yaml").seed == 3  # the run folder records the override
    assert not (tmp_path / "runs").exists()


def test_a_safe_goal_inside_the_planning_margin_is_planned_and_reached(tmp_path, caplog):
    """The goal 0.8 m from a 0.15 m obstacle: h = 0.8 - (d_th 0.6 + 0.15) = 0.05 >= 0, inside the planner's
    d_th + margin + r keep-out. The margin is eased there (said in a log line and the plan), the robot
    (hocbf_dnmpc by default: the scenario names no controller) walks there and keeps h >= 0."""
    from quadflock.common.config import ScenarioConfig, parse, robot_for
    from quadflock.common.planfile import load_plan

    scn = parse({"name": "near-obstacle", "seed": 0, "duration_s": 9.0, "terrain": {"type": "flat"},
                 "obstacles": [{"x": 2.0, "y": 0.8, "radius": 0.15}],
                 "agents": [{"id": 1, "start": [0.0, 0.0, 0.0], "goal": [2.0, 0.0]}]}, ScenarioConfig, "t")
    assert scn.controller == "hocbf_dnmpc"
    with caplog.at_level("WARNING", logger="quadflock.planner"):
        summary = run_inprocess(scn, robot_for(scn), tmp_path)
    assert any("agent 1: goal (2.00, 0.00) is 0.80 m from obstacle #0" in r.getMessage() for r in caplog.records)
    plan = load_plan(tmp_path / "plan.json")
    assert "planning margin there reduced" in plan.agents[1].note
    assert plan.keepout_m[0] == pytest.approx(0.775)
    a = summary["agents"]["1"]
    assert summary["success"] and a["reached"] and not a["fell"], summary
    assert summary["min_robot_obstacle_distance_m"] >= 0.75 - 0.02, summary["min_robot_obstacle_distance_m"]
