"""``quadflock up`` with no argument (issue 16, "the demo is the mission"): two robots under the
HOCBF-DNMPC crossing on 5 cm blocks past an obstacle, over Zenoh; the run succeeds and the log
shows them keep d_th apart (to 5 cm); the command says where the log, summary and report are."""
from __future__ import annotations

import json
import subprocess

import pytest

from conftest import QUADFLOCK
from quadflock.common.config import load_robot
from quadflock.ops import logs
from quadflock.ops.report import team_distances


@pytest.mark.slow  # 16 simulated s: 64 s wall on an idle 2-core machine
@pytest.mark.zenoh
def test_quadflock_up_runs_the_mission(tmp_path):
    p = subprocess.run([QUADFLOCK, "up", "--runs", str(tmp_path / "runs"), "--no-report"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-2000:]
    (run,) = (tmp_path / "runs").glob("demo-*")
    lines = p.stdout.splitlines()
    for head, what in (("log", run / "log.mcap"), ("summary", run / "summary.json")):
        assert f"{head:<8} {what}" in lines, lines[-6:]
    assert f"report   quadflock report {run}" in lines and any(s.startswith("live     quadflock up --rerun spawn")
                                                               for s in lines), lines[-6:]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["success"] and summary["controller"] == "hocbf_dnmpc"
    assert all(a["reached"] and not a["fell"] for a in summary["agents"].values())
    d_th = load_robot("a1").hocbf.d_th
    t, dist, _h = team_distances(logs.odom_tracks(run / "log.mcap"), [], d_th)
    assert len(t) > 1000 and float(min(v.min() for v in dist.values())) >= d_th - 0.05
