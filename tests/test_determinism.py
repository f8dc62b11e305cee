"""Bit-reproducibility: the same scenario gives the same motor commands in any process.

Found the hard way: ProxSuite's AVX builds rounded with their heap workspace's placement,
so a walk changed in its last bits with the size of the environment (agent/proxsuite_portable.py).
"""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from quadflock.agent.proxsuite_portable import PORTABLE, proxqp

ROOT = Path(__file__).resolve().parents[1]

_EPISODE = r"""
import hashlib, json, sys
from pathlib import Path
from quadflock.common import msgs
from quadflock.common.config import ScenarioConfig, load_scenario, parse, robot_for
from quadflock.ops.inprocess import run_inprocess
from quadflock.ops.logs import iter_samples
base = load_scenario(sys.argv[1])
scn = parse({**base.model_dump(), "duration_s": float(sys.argv[2])}, ScenarioConfig, "det")
out = Path(sys.argv[3])
run_inprocess(scn, robot_for(scn), out)
rows = sorted((t, int(msgs.decode(d, "LowCmd").tick), hashlib.sha1(d).hexdigest())
              for t, _, d in iter_samples(out / "log.mcap", "/lowcmd"))
print(json.dumps(rows))
"""


def test_portable_proxsuite_build_is_loaded():
    assert PORTABLE, "the WBC must use ProxSuite's portable build (see agent/proxsuite_portable.py)"


def test_qp_answer_does_not_depend_on_heap_layout():
    """Twelve fresh solvers, with allocations of random size between them, give one answer
    (with the AVX-512 build this gave two answers 1e-13 apart)."""
    rng = np.random.default_rng(0)
    n, neq, nin = 30, 18, 32
    M = rng.standard_normal((n, n))
    H = M @ M.T + np.eye(n)
    g, A, b = rng.standard_normal(n), rng.standard_normal((neq, n)), rng.standard_normal(neq)
    C = rng.standard_normal((nin, n))
    l, u = -np.abs(rng.standard_normal(nin)), np.abs(rng.standard_normal(nin))
    keep, xs = [], []
    for _ in range(12):
        keep.append(bytearray(int(rng.integers(1, 5000))))
        qp = proxqp.dense.QP(n, neq, nin)
        qp.settings.eps_abs, qp.settings.eps_rel = 1e-9, 0.0
        qp.init(H, g, A, b, C, l, u)
        qp.solve()
        keep.append(qp)
        xs.append(qp.results.x.copy())
    assert all(np.array_equal(x, xs[0]) for x in xs)


def test_walk_is_bit_identical_across_processes(tmp_path):
    """walk_flat past the first stance switch (tick 500, where the runs used to part), in four
    processes whose environments differ in size (so their heaps lie differently)."""
    runs = []
    for pad in (37, 111, 185, 222):
        env = {**os.environ, "QF_TEST_PAD": "x" * pad}
        out = subprocess.run([sys.executable, "-c", _EPISODE, str(ROOT / "configs/scenarios/walk_flat.yaml"), "0.8",
                              str(tmp_path / f"r{pad}")], capture_output=True, text=True, env=env, timeout=300)
        assert out.returncode == 0, out.stderr[-2000:]
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    a = runs[0]
    assert len(a) == 800
    for b in runs[1:]:
        first = next((x for x, y in zip(a, b) if x != y), None)
        assert first is None, f"LowCmd differs first at {first}"
        assert len(b) == len(a)


def _lowcmd_hashes(log: Path) -> list:
    from quadflock.common import msgs
    from quadflock.ops.logs import iter_samples

    # (robot, tick, hash): the team names differ; a lockstep resend of a tick is the same bytes
    rows = {(t.split("/")[-2], int(msgs.decode(d, "LowCmd").tick), hashlib.sha1(d).hexdigest())
            for t, _, d in iter_samples(log, "/lowcmd")}
    return sorted(rows)


@pytest.mark.zenoh
def test_zenoh_team_equals_inprocess_team(tmp_path):
    """uncertain_obstacles (two HOCBF-DNMPC agents on planned references, OSDCP between them,
    the NMPC in each agent's child process) for 3 simulated seconds: every LowCmd of the
    multi-process run over Zenoh is bit-identical to the in-process run's."""
    import yaml

    d = yaml.safe_load((ROOT / "configs/scenarios/uncertain_obstacles.yaml").read_text())
    d.update(duration_s=3.0, name="det-uo")
    scn = tmp_path / "uo.yaml"
    scn.write_text(yaml.safe_dump(d))
    logs = {}
    for flag in ("--inprocess", None):
        out = tmp_path / (flag or "zenoh").strip("-")
        argv = [sys.executable, "-m", "quadflock.ops", "run", str(scn), "--out", str(out), "-q"]
        res = subprocess.run(argv + ([flag] if flag else []), capture_output=True, text=True, timeout=600)
        assert (out / "summary.json").exists(), res.stdout[-2000:] + res.stderr[-2000:]
        logs[flag] = _lowcmd_hashes(out / "log.mcap")
    a, b = logs["--inprocess"], logs[None]
    assert len(a) == len(b) == 2 * 3000
    first = next((x for x, y in zip(a, b) if x != y), None)
    assert first is None, f"LowCmd differs first at {first}"
