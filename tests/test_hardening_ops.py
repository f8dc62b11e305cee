"""Issue 15's smaller findings, each reproduced: rates and sizes in configs, service names, the run
folder of `run --out`, a process group tracked by its group id, every `up` its own team, a replay
that never drives a live team."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import new_team, scenario_dict, write_yaml
from quadflock.common.config import (OBSTACLES_MAX, ConfigError, RobotConfig, ScenarioConfig, load_robot, parse)

ROOT = Path(__file__).resolve().parents[1]


def test_wbc_rate_that_is_no_whole_tick_count_is_refused():
    d = load_robot("a1").model_dump()
    d["deviations"]["wbc.rate_hz"] = "a rate the paper does not give (its WBC runs at 1 kHz)"
    d["wbc"]["rate_hz"] = 40.0  # 0.4 WBC ticks per NMPC step: was a ZeroDivisionError at run time
    with pytest.raises(ConfigError, match=r"wbc\.rate_hz 40 x nmpc\.ts_s 0\.01"):
        parse(d, RobotConfig, "a1.yaml")
    d["wbc"]["rate_hz"] = 1e6
    with pytest.raises(ConfigError, match=r"wbc\.rate_hz: 1e\+06 > 10000"):
        parse(d, RobotConfig, "a1.yaml")


def test_obstacle_count_capped():
    d = scenario_dict(obstacles=[{"x": 5.0 + i, "y": 0.0, "radius": 0.1} for i in range(OBSTACLES_MAX + 1)])
    with pytest.raises(ConfigError, match=r"obstacles: List should have at most 1000 items"):
        parse(d, ScenarioConfig, "big.yaml")
    d = scenario_dict(obstacles=[{"x": 5.0, "y": 0.0, "radius": 0.1}],
                      random_obstacles={"count": OBSTACLES_MAX, "region": [3, 3, 9, 9], "radius": 0.1})
    with pytest.raises(ConfigError, match=r"obstacles \+ random_obstacles.count: 1001 > 1000"):
        parse(d, ScenarioConfig, "big.yaml")


@pytest.mark.parametrize("name", ["../../x", "a/b", ".hidden"])
def test_service_name_must_be_a_file_name(tmp_path, name):
    from quadflock.ops.launcher import LaunchError, Launcher

    scn = write_yaml(tmp_path / "s.yaml", scenario_dict())
    comp = write_yaml(tmp_path / "c.yaml", {"name": "c", "scenario": "s.yaml", "services": {
        "simhost": {"role": "simhost"}, name: {"role": "agent", "id": 1}, "agent2": {"role": "agent", "id": 2}}})
    assert scn.exists()
    with pytest.raises(LaunchError, match=r"a service name is a file name"):
        Launcher.from_file(comp, runs_root=tmp_path / "runs", quiet=True)


def test_every_up_gets_its_own_team(tmp_path, monkeypatch):
    from quadflock.ops.launcher import TEAM_ENV, LaunchError, Launcher

    monkeypatch.delenv(TEAM_ENV, raising=False)
    a = Launcher.from_file(ROOT / "configs/compose/demo.yaml", runs_root=tmp_path, quiet=True)
    b = Launcher.from_file(ROOT / "configs/compose/demo.yaml", runs_root=tmp_path, quiet=True)
    assert a.compose.team != b.compose.team
    assert a.compose.team.startswith("demo-") and a.keys.team == a.compose.team
    monkeypatch.setenv(TEAM_ENV, "mine")
    assert Launcher.from_file(ROOT / "configs/compose/demo.yaml", runs_root=tmp_path, quiet=True).compose.team == "mine"
    monkeypatch.setenv(TEAM_ENV, "a/b")
    with pytest.raises(LaunchError, match=TEAM_ENV):
        Launcher.from_file(ROOT / "configs/compose/demo.yaml", runs_root=tmp_path, quiet=True)


def test_group_with_a_zombie_leader_is_still_tracked():
    """The thread-group leader exits (a zombie) while another thread runs: the group is alive."""
    from quadflock.ops.launcher import group_members

    code = ("import ctypes, threading, time; threading.Thread(target=time.sleep, args=(30,)).start(); "
            "ctypes.CDLL(None).pthread_exit(None)")
    p = subprocess.Popen([sys.executable, "-c", code], start_new_session=True)
    try:
        deadline = time.monotonic() + 10
        state = b""
        while time.monotonic() < deadline:
            stat = Path(f"/proc/{p.pid}/stat").read_bytes()
            state = stat[stat.rindex(b")") + 2:].split()[0]
            if state == b"Z":
                break
            time.sleep(0.05)
        assert state == b"Z", "the leader did not become a zombie"
        assert p.poll() is None and group_members(p.pid) == [p.pid]
    finally:
        os.killpg(p.pid, 9)
        p.wait(timeout=10)
    assert group_members(p.pid) == []


def test_run_out_refuses_a_non_empty_folder(tmp_path):
    from typer.testing import CliRunner

    from quadflock.ops.cli import _clear_out, app

    scn = write_yaml(tmp_path / "s.yaml", scenario_dict(0.1))
    out = tmp_path / "run"
    (out / "logs").mkdir(parents=True)
    (out / "summary.json").write_text("{}")
    r = CliRunner().invoke(app, ["run", str(scn), "--inprocess", "--out", str(out), "-q"])
    assert r.exit_code != 0 and "not empty" in r.output and "--force" in r.output
    assert (out / "summary.json").read_text() == "{}"
    _clear_out(out, force=True)
    assert list(out.iterdir()) == []


def test_replay_onto_a_live_team_is_refused(tmp_path):
    from quadflock.common.transport import ZenohTransport
    from quadflock.ops.replay import replay

    from mcap.writer import Writer

    log = tmp_path / "log.mcap"
    with open(log, "wb") as f:  # an empty but valid log: replay checks the MCAP magic first
        w = Writer(f)
        w.start()
        w.finish()
    team = new_team()
    tx = ZenohTransport()
    tok = tx.declare_token(f"qf/{team}/alive/simhost/0")
    try:
        with pytest.raises(ConfigError, match=f"team {team!r} is live"):
            replay(log, zenoh=True, team=team)
    finally:
        tok.close()
        tx.close()


def _corrupt_log(tmp_path) -> tuple[Path, int]:
    """A finished log of 3000 odom + clock samples in small chunks, one chunk bit-flipped; its message count."""
    import numpy as np
    from mcap.reader import make_reader

    from quadflock.common import msgs
    from quadflock.common.keys import Keys
    from quadflock.simhost.recorder import Recorder

    k = Keys("corrupt")
    path = tmp_path / "log.mcap"
    rec = Recorder(path, k, chunk_size=16 << 10)
    n = 0
    for tick in range(3000):
        od = msgs.cls("Odom")(tick=tick, sim_time=tick * 1e-3, robot_id=1, position=np.array([tick * 1e-3, 0.5, 0.28]),
                              orientation=np.array([1.0, 0, 0, 0]), linear_velocity=np.zeros(3),
                              angular_velocity=np.zeros(3))
        rec.record(k.odom(1), msgs.encode(od, "Odom"), tick * 10**6)
        n += 1
        if tick % 10 == 0:
            c = msgs.cls("Clock")(tick=tick, sim_time=tick * 1e-3, mode="lockstep", state="running")
            rec.record(k.clock, msgs.encode(c, "Clock"), tick * 10**6)
            n += 1
    rec.close()
    with open(path, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 3
    c = chunks[1]
    raw = bytearray(path.read_bytes())
    mid = c.chunk_start_offset + c.chunk_length // 2
    raw[mid:mid + 8] = bytes(b ^ 0xFF for b in raw[mid:mid + 8])
    path.write_bytes(bytes(raw))
    return path, n


def test_corrupt_chunk_is_skipped_and_the_rest_read(tmp_path):
    from quadflock.ops.logs import LogReadStats, iter_log, iter_samples

    path, n = _corrupt_log(tmp_path)
    st = LogReadStats()
    got = sum(1 for _ in iter_log(path, st))
    assert st.corrupt_chunks == 1 and st.complete and 0 < got == st.messages < n
    assert "corrupt chunk" in st.describe()
    odom = [t for _k, t, _d in iter_samples(path, "/odom")]
    assert 0 < len(odom) < 3000 and len(odom) == len(set(odom))  # none twice after the fallback


def test_replay_and_report_of_a_corrupt_log_exit_non_zero_with_one_line(tmp_path):
    from typer.testing import CliRunner

    from quadflock.ops.cli import app

    path, _n = _corrupt_log(tmp_path)
    r = CliRunner().invoke(app, ["replay", str(path), "--zenoh", "--speed", "1e6"])
    assert r.exit_code != 0 and (r.exception is None or isinstance(r.exception, SystemExit)), r.output
    last = r.output.strip().splitlines()[-1]
    assert "corrupt chunk(s) skipped" in last and "Traceback" not in r.output
    r = CliRunner().invoke(app, ["report", str(tmp_path), "--out", str(tmp_path / "rep")])
    assert r.exit_code != 0 and "Traceback" not in r.output, r.output
    assert "corrupt chunk(s) skipped" in r.output.strip().splitlines()[-1]
    assert (tmp_path / "rep" / "report.md").exists()  # what could be read is reported


def test_recorder_service_refuses_junk_and_caps_a_flood(tmp_path):
    """Finding 7: the recorder stored before validation, so junk grew the log without bound."""
    import numpy as np

    from conftest import mcap_raw
    from quadflock.common import msgs
    from quadflock.common.keys import Keys
    from quadflock.common.transport import InprocBus, InprocTransport
    from quadflock.simhost.recorder_main import RECORD_PER_TICK, RecorderService

    k = Keys("rec")
    bus = InprocBus()
    svc = RecorderService(InprocTransport(bus), k, tmp_path)
    pub = InprocTransport(bus)
    z = np.zeros(12)
    rng = np.random.default_rng(0)
    for tick in range(20):
        c = msgs.cls("Clock")(tick=tick, sim_time=tick * 1e-3, mode="lockstep", state="running")
        pub.put(k.clock, msgs.encode(c, "Clock"))
        good = msgs.cls("LowCmd")(tick=tick, robot_id=1, tau=z, q_des=z, dq_des=z, kp=z, kd=z)
        pub.put(k.lowcmd(1), msgs.encode(good, "LowCmd"))
        for _ in range(50):  # junk of random length, and of the right length beyond the per-tick cap
            pub.put(k.lowcmd(1), rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes())
            pub.put(k.lowcmd(1), rng.integers(0, 256, msgs.fixed_size("LowCmd"), dtype=np.uint8).tobytes())
        pub.put(f"{k.root}/not/a/topic", b"x")
    svc.close()
    raw = mcap_raw(svc.path)
    assert len(raw["robot/1/lowcmd"]) == 20 * RECORD_PER_TICK  # the good one first, then the cap
    assert svc.refused["LowCmd"] == 20 * (100 + 1 - RECORD_PER_TICK) and svc.refused["unknown"] == 20
