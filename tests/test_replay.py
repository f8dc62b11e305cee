"""``quadflock replay`` (issue 5, item 2): a log replayed to ``.rrd`` holds the same entities as
the live dashboard of the same run (one code path); ``--from/--to`` cut the timeline; a log cut
off (truncated by hand, or by SIGKILLing the sim-host) replays what is complete and says how
much; ``--zenoh`` puts the logged bytes back on their topics at the logged timing / speed."""
from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from conftest import VENV_BIN, ProcGroup, new_team, scenario_dict, write_yaml
from quadflock.common.config import ScenarioConfig, load_robot, parse
from quadflock.common.keys import Keys
from quadflock.common.transport import InprocBus, InprocTransport, ZenohTransport
from quadflock.ops.cli import app
from quadflock.ops.logs import LogReadStats, iter_log
from quadflock.viz.dashboard import read_rrd, rrd_scalars, start_live

DURATION_S = 2.0
IDS = (1, 2)
WORLD = ["world/terrain/floor", "world/obstacles/true", "world/obstacles/perceived"] + [
    f"world/robot{i}/{p}" for i in IDS
    for p in ("trunk", "trunk/body", "feet", "legs", "nmpc_path", "grf", "footprint", "footprint/d_th")]
SERIES = [f"plots/robot{i}/{p}" for i in IDS for p in (
    "vx/measured", "vx/reference", "vy/measured", "vy/reference", "grf_z", "nmpc_ms", "wbc_ms", "deadline_misses")] + [
    "plots/team/distance", "plots/team/min_h"]

runner = CliRunner()


def two_walking() -> dict:
    return scenario_dict(duration_s=DURATION_S, name="two_walk", controller="srb_nmpc",
                         obstacles=[{"x": 3.0, "y": 0.0, "radius": 0.15}],
                         agents=[{"id": 1, "start": [0.0, 0.5, 0.0], "velocity_reference": [0.3, 0.0],
                                  "command_start_s": 0.3},
                                 {"id": 2, "start": [0.0, -0.5, 0.0], "velocity_reference": [0.3, 0.0],
                                  "command_start_s": 0.3}])


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """An in-process run of two walking A1s (SRB NMPC + WBC) with the live dashboard on the bus."""
    from quadflock.ops.inprocess import run_inprocess

    d = tmp_path_factory.mktemp("run")
    data = two_walking()
    (d / "scenario.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    scn = parse(data, ScenarioConfig, "test")
    robot = load_robot("a1")
    bus = InprocBus()
    tx = InprocTransport(bus)
    live = start_live(f"save:{d / 'live.rrd'}", scn, robot, tx, Keys("inproc"))
    try:
        summary = run_inprocess(scn, robot, d, bus=bus)
    finally:
        live.close()
        tx.close()
    assert summary["completed"] and not any(a["fell"] for a in summary["agents"].values())
    return d


def test_replay_to_rrd_matches_the_live_dashboard(run, tmp_path):
    out = tmp_path / "replay.rrd"
    r = runner.invoke(app, ["replay", str(run / "log.mcap"), "--rrd", str(out)])
    assert r.exit_code == 0, r.output
    assert "log complete" in r.output and "scenario two_walk" in r.output
    live, rep = read_rrd(run / "live.rrd"), read_rrd(out)
    for p in WORLD + SERIES:
        assert p in rep, p
    for p in SERIES:
        assert "Scalars:scalars" in rep[p]["components"] and rep[p]["timelines"] == {"sim_time"}
    for i in IDS:
        assert abs(rep[f"world/robot{i}/trunk"]["rows"] - 25 * DURATION_S) <= 1
        assert rep[f"plots/robot{i}/grf_z"]["names"] == ["FL", "FR", "RL", "RR"]
    # one code path: the same entities, components and rows as the live view of the same run
    assert set(rep) == set(live)
    for p in rep:
        assert rep[p]["components"] == live[p]["components"], p
        assert rep[p]["rows"] == live[p]["rows"], (p, rep[p]["rows"], live[p]["rows"])
    # the NMPC really walks them: vx reaches the command, GRFs carry the weight, the plan is ahead
    _t, vx = rrd_scalars(out, "plots/robot1/vx/measured")
    assert vx[-20:, 0].mean() > 0.15
    _t, fz = rrd_scalars(out, "plots/robot1/grf_z")
    assert 100 < np.nanmean(fz.sum(axis=1)) < 180  # ~ m g = 135 N
    _t, d = rrd_scalars(out, "plots/team/distance")
    assert np.allclose(d[:, 0], 1.0, atol=0.1)


def test_replay_window(run, tmp_path):
    out = tmp_path / "win.rrd"
    r = runner.invoke(app, ["replay", str(run / "log.mcap"), "--rrd", str(out), "--from", "0.5", "--to", "1.0"])
    assert r.exit_code == 0, r.output
    e = read_rrd(out)
    for p in ("world/robot1/trunk", "plots/robot2/vx/measured", "plots/team/min_h"):
        assert e[p]["t"] and 0.5 - 1e-9 <= e[p]["t"][0] and e[p]["t"][-1] <= 1.0 + 1e-9, (p, e[p]["t"][:1], e[p]["t"][-1:])
    assert abs(e["world/robot1/trunk"]["rows"] - 0.5 * 25) <= 1


def test_bad_arguments_fail_in_one_line(run, tmp_path):
    for args in (["replay", str(tmp_path / "nope.mcap"), "--rrd", str(tmp_path / "x.rrd")],
                 ["replay", str(run / "log.mcap")],
                 ["replay", str(run / "log.mcap"), "--rrd", str(tmp_path / "x.rrd"), "--spawn"],
                 ["replay", str(run / "log.mcap"), "--zenoh", "--speed", "0"],
                 ["replay", str(run / "log.mcap"), "--rrd", str(tmp_path / "x.rrd"), "--from", "2", "--to", "1"]):
        r = runner.invoke(app, args)
        assert r.exit_code == 2, (args, r.output)
        assert r.output.strip().count("\n") == 0 and r.output.startswith("quadflock: "), r.output


def test_truncated_log_replays_what_is_complete(run, tmp_path):
    data = (run / "log.mcap").read_bytes()
    cut = tmp_path / "cut" / "log.mcap"
    cut.parent.mkdir()
    cut.write_bytes(data[: len(data) * 6 // 10])
    full, part = LogReadStats(), LogReadStats()
    n_full = sum(1 for _ in iter_log(run / "log.mcap", full))
    n_part = sum(1 for _ in iter_log(cut, part))
    assert full.complete and not part.complete
    assert 0 < n_part < n_full and part.messages == n_part and 0.2 < part.sim_seconds < full.sim_seconds
    out = tmp_path / "cut.rrd"
    r = runner.invoke(app, ["replay", str(cut), "--rrd", str(out), "--scenario", str(run / "scenario.yaml")])
    assert r.exit_code == 0, r.output
    assert "cut off" in r.output and f"recovered {n_part} messages" in r.output
    assert f"({part.sim_seconds:.3f} s)" in r.output
    e = read_rrd(out)
    for p in WORLD + SERIES:
        assert p in e, p
    assert e["world/robot1/trunk"]["t"][-1] <= part.last_ns / 1e9 + 1e-9
    assert abs(e["world/robot1/trunk"]["t"][-1] - part.last_ns / 1e9) < 0.1


@pytest.mark.zenoh
def test_log_of_a_sigkilled_simhost(tmp_path):
    """The sim-host (no agents: robots damped) SIGKILLed mid-run: its log has no footer and the
    recorder's last chunk is lost; replay recovers the complete chunks and says so."""
    scn = write_yaml(tmp_path / "s.yaml", scenario_dict(duration_s=120.0))
    out = tmp_path / "run"
    p = ProcGroup([str(VENV_BIN / "quadflock-simhost"), "--scenario", str(scn), "--out", str(out), "--team", new_team(),
                   "--startup-timeout-s", "0.2"])
    log = out / "log.mcap"
    try:
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline and not (log.exists() and log.stat().st_size > 300_000):
            time.sleep(0.1)
        assert log.exists() and log.stat().st_size > 300_000, p.output[-2000:]
        os.killpg(p.popen.pid, signal.SIGKILL)
        p.popen.wait(10)
    finally:
        p.kill()
    st = LogReadStats()
    n = sum(1 for _ in iter_log(log, st))
    assert not st.complete and n > 1000 and st.sim_seconds > 0.5
    r = runner.invoke(app, ["replay", str(log), "--rrd", str(tmp_path / "k.rrd"), "--scenario", str(scn)])
    assert r.exit_code == 0, r.output
    assert f"recovered {n} messages" in r.output and "cut off" in r.output
    e = read_rrd(tmp_path / "k.rrd")
    assert e["world/robot1/trunk"]["rows"] >= 0.9 * 25 * st.sim_seconds


@pytest.mark.zenoh
def test_zenoh_republishes_the_logged_bytes_at_speed(run):
    """--zenoh --speed 4 --team T: every logged sample of the window, byte for byte, on qf/T/...,
    spread over the window's sim time / 4 of wall time."""
    team = new_team()
    got: list[tuple[float, str, bytes]] = []
    lock = threading.Lock()

    def on(key: str, payload: bytes) -> None:
        with lock:
            got.append((time.monotonic(), key, bytes(payload)))

    rx = ZenohTransport()
    rx.subscribe(f"qf/{team}/**", on)
    try:
        time.sleep(0.5)
        r = runner.invoke(app, ["replay", str(run / "log.mcap"), "--zenoh", "--team", team, "--speed", "4",
                                "--from", "0.0", "--to", "1.0"])
        assert r.exit_code == 0, r.output
        time.sleep(0.5)
    finally:
        rx.close()
    logged = [(t, k, bytes(b)) for k, t, b in iter_log(run / "log.mcap") if t <= 1_000_000_000]
    assert f"{len(logged)} re-published on Zenoh" in r.output
    assert len(got) >= 0.99 * len(logged), (len(got), len(logged))
    sent = {}
    for _t, k, b in logged:
        rest = k.split("/", 2)[2] if k.startswith("qf/") else "ros" + k  # a standard topic: qf/<team>/ros/<topic>
        sent.setdefault("qf/" + team + "/" + rest, []).append(b)
    for k, bs in sent.items():
        rec = [b for _w, kk, b in got if kk == k]
        assert rec == bs[: len(rec)] and len(rec) >= 0.99 * len(bs), k  # the wire bytes, in order
    # paced at 4x: a clock sample never arrives before its slot (sim offset / 4), so 1 s of sim time takes
    # >= 0.25 s; it may lag behind its slots on a loaded machine (the suite's own workers pushed it to
    # 0.76-0.82 s), and 1x would take >= 1 s. The slots are measured from the first arrival, whose own
    # delivery delay is jitter (CI saw 25 ms on a loaded machine), so "early" allows 0.1 s: an unpaced
    # replay would be 0.25 s early and 8x 0.125 s
    clocks = [w for w, k, _b in got if k.endswith("/world/clock")]
    sim = [t for t, k, _b in logged if k.endswith("/world/clock")][: len(clocks)]
    early = max((sim[i] - sim[0]) / 1e9 / 4.0 - (clocks[i] - clocks[0]) for i in range(len(clocks)))
    assert early < 0.1, early
    span = clocks[-1] - clocks[0]
    assert 0.2 < span < 1.0, span


def _headless_viewer_available() -> bool:
    import shutil

    return shutil.which("Xvfb") is not None and Path("/usr/share/vulkan/icd.d/lvp_icd.x86_64.json").exists()


@pytest.mark.skipif(not _headless_viewer_available(), reason="needs Xvfb and Mesa's lavapipe (apt-get install xvfb "
                                                             "mesa-vulkan-drivers)")
def test_replay_screenshot(run, tmp_path):
    """``replay --rrd F --screenshot P``: the native viewer on Xvfb renders the blueprint: the 3D
    view (left, the robots in their colours on the grey floor) beside the panels (right)."""
    import matplotlib.image as mpimg

    png = tmp_path / "shot.png"
    r = runner.invoke(app, ["replay", str(run / "log.mcap"), "--rrd", str(tmp_path / "s.rrd"), "--screenshot", str(png)])
    assert r.exit_code == 0, r.output
    img = (mpimg.imread(png)[..., :3] * 255).astype(int)
    h, w, _ = img.shape
    assert w >= 1600 and h >= 900
    left, right = img[: int(h * 0.75), : w // 2], img[: int(h * 0.75), w // 2:]

    def share(part, rgb, tol=40):
        return float(np.mean(np.all(np.abs(part - np.array(rgb)) < tol, axis=-1)))

    assert share(left, (90, 90, 90), 15) > 0.1  # the floor
    assert share(left, (31, 119, 180)) > 0.001 and share(left, (44, 160, 44)) > 0.001  # robot 1 blue, robot 2 green
    assert share(right, (31, 119, 180)) > 0.0005  # robot 1's series in the panels
    assert len(np.unique(right.reshape(-1, 3) // 16, axis=0)) > 20  # plots, not a blank panel


def test_a_file_that_is_not_an_mcap_fails_in_one_line_and_writes_nothing(tmp_path):
    bad = tmp_path / "notanmcap.yaml"
    bad.write_text("a: 1\n")
    r = runner.invoke(app, ["replay", str(bad), "--rrd", str(tmp_path / "x.rrd")])
    assert r.exit_code == 2 and r.output.strip().count("\n") == 0, r.output
    assert "not an MCAP file" in r.output and not (tmp_path / "x.rrd").exists()
    r = runner.invoke(app, ["replay", str(tmp_path), "--rrd", str(tmp_path / "x.rrd")])
    assert r.exit_code == 2 and "not a file" in r.output and not (tmp_path / "x.rrd").exists()
