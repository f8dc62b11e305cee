"""``quadflock eval`` (issue 6): a short Monte-Carlo run, its outputs, resuming, determinism
across processes and backends, and the CLI's one-line refusals."""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from typer.testing import CliRunner

from conftest import QUADFLOCK, VENV_BIN
from quadflock.ops import evaluate as E
from quadflock.ops.cli import app

# the eval machinery (resume, determinism, backends) on the quick corridor family's short worlds;
# the team family's worlds: tests/test_worlds.py
N = 2  # episodes: one a worker
SHORT = dict(controllers=("hocbf_dnmpc",), episodes=N, agents=2, obstacles=2, seed=0, distance=2.0, family="corridor")
SHORT_ARGS = ["--controllers", "hocbf_dnmpc", "--episodes", str(N), "--agents", "2", "--obstacles", "2", "--seed", "0",
              "--distance", "2", "--family", "corridor", "--workers", "2", "-q"]


def same_episode(a: dict, b: dict) -> None:
    """Two rows of one (seed, controller): equal but for the machine's timings, distances to 1e-6."""
    assert (a["seed"], a["controller"], a["success"], a["failure"]) == (b["seed"], b["controller"], b["success"], b["failure"])
    for k in set(a) | set(b):
        if k in E.TIMING_FIELDS:
            continue
        va, vb = a[k], b[k]
        if isinstance(va, dict):
            assert va.keys() == vb.keys(), k
            for kk in va:
                assert va[kk] == pytest.approx(vb[kk], abs=1e-6), (k, kk)
        elif isinstance(va, float):
            assert va == pytest.approx(vb, abs=1e-6), k
        else:
            assert va == vb, k


def _rows(out):
    return {(r["seed"], r["controller"]): r for r in E.load_rows(out / E.RESULTS)}


@pytest.fixture(scope="module")
def short_eval(tmp_path_factory):
    """`quadflock eval --episodes 2 --distance 2 --workers 2`, as a user runs it."""
    out = tmp_path_factory.mktemp("eval")
    proc = subprocess.run([QUADFLOCK, "eval", *SHORT_ARGS, "--out", str(out)], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return out, proc


def test_short_eval_writes_results_summary_and_figure(short_eval):
    out, proc = short_eval
    rows = E.load_rows(out / E.RESULTS)
    assert sorted(r["seed"] for r in rows) == list(range(N))
    for r in rows:
        assert r["controller"] == "hocbf_dnmpc" and isinstance(r["success"], bool)
        assert (r["failure"] is None) == r["success"] and (r["failure"] in E.FAILURES or r["failure"] is None)
        assert set(r["distance_traveled_m"]) == {"1", "2"} and r["min_distance_traveled_m"] > 0
        for k in ("min_robot_robot_distance_m", "min_robot_obstacle_distance_m", "min_h", "wall_time_s"):
            assert isinstance(r[k], float)
        assert r["nmpc_solve_ms"]["median"] > 0
        assert (r["stop_reason"] or "").startswith("decided:") or r["failure"] == "timeout"
    summary = json.loads((out / E.SUMMARY).read_text())
    s = summary["controllers"]["hocbf_dnmpc"]
    k = sum(r["success"] for r in rows)
    assert s["episodes"] == N and s["successes"] == k and s["success_rate"] == k / N
    lo, hi = s["ci95"]
    assert 0 <= lo <= k / N <= hi <= 1
    assert sum(s["failures"].values()) == N - k
    assert summary["session"]["episodes"] == N and summary["session"]["episodes_per_hour"] > 0
    assert (out / E.FIGURE).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "hocbf_dnmpc: " in proc.stdout
    # the distance rule beside the contact rule: each row's clear_of_d_th from its own distances
    for r in rows:
        assert r["d_th_m"] == 0.6
        assert r["clear_of_d_th"] == (min(r["min_robot_robot_distance_m"], r["min_robot_obstacle_distance_m"]) >= 0.6)
    rule = s["distance_rule"]
    assert rule["episodes"] == N and rule["successes"] == sum(r["success"] and r["clear_of_d_th"] for r in rows)
    assert rule["below_d_th"] == sum(not r["clear_of_d_th"] for r in rows)
    digest = (out / E.DIGEST).read_text()
    assert f"| hocbf_dnmpc | {k} / {N} |" in digest and "distance rule" in digest
    # where the rows ran: eval.json's one environment, named by every row
    envs = json.loads((out / E.PARAMS).read_text())["environments"]
    assert len(envs) == 1 and {r["environment_id"] for r in rows} == set(envs)
    env = next(iter(envs.values()))
    assert env["versions"]["numpy"] and env["cpu"]["cores"] >= 1
    (env_id,) = envs
    assert summary["environments"] == [{"environment_id": env_id, "rows": N, "git_revision": env["git_revision"],
                                        "cpu": env["cpu"]["model"], "simd": env["cpu"]["simd"]}]
    assert f"{N} in `{env_id}`" in digest


def test_a_folder_resumed_in_another_environment_says_so_and_keeps_both(tmp_path, monkeypatch, capsys):
    """Rows are bit-reproducible within one environment only (ops/provenance.py): resuming a
    folder elsewhere warns in one line naming what differs, and eval.json keeps both."""
    from quadflock.ops import provenance

    spec = E.EvalSpec(**SHORT)
    first = E._check_params(tmp_path, spec)
    assert E._check_params(tmp_path, spec) == first and capsys.readouterr().err == ""
    other = provenance.environment()
    other["versions"] = {**other["versions"], "numpy": "0.0.1"}
    monkeypatch.setattr(provenance, "environment", lambda: other)
    second = E._check_params(tmp_path, spec)
    err = capsys.readouterr().err
    assert second != first and "another environment" in err and "versions.numpy" in err and err.count("\n") == 1
    assert set(json.loads((tmp_path / E.PARAMS).read_text())["environments"]) == {first, second}
    # a well-formed lie in eval.json's environments: refused in one line, not a traceback
    params = json.loads((tmp_path / E.PARAMS).read_text())
    params["environments"] = {first: "a string, not an environment"}
    (tmp_path / E.PARAMS).write_text(json.dumps(params))
    with pytest.raises(E.EvalError, match="'environments' must map environment ids to objects"):
        E._check_params(tmp_path, spec)


def _copy_of(short_eval, tmp_path) -> tuple[Path, list[str]]:
    """A copy of the two-episode folder's rows and eval.json in tmp_path/eval, and its rows' lines."""
    out, _ = short_eval
    work = tmp_path / "eval"
    work.mkdir()
    for name in (E.RESULTS, E.PARAMS):
        (work / name).write_bytes((out / name).read_bytes())
    return work, (work / E.RESULTS).read_text().splitlines()


def test_resume_runs_only_the_missing_episode(short_eval, tmp_path):
    """Delete one row and tear the last line (an eval killed mid-write): the rerun runs that one
    episode only, in another process, and gets the same result (runs are deterministic)."""
    work, lines = _copy_of(short_eval, tmp_path)
    gone = json.loads(lines[1])
    kept = [ln for k, ln in enumerate(lines) if k != 1]
    (work / E.RESULTS).write_text("\n".join(kept) + "\n" + kept[-1][: len(kept[-1]) // 2])
    proc = subprocess.run([QUADFLOCK, "eval", *SHORT_ARGS, "--out", str(work)], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = E.load_rows(work / E.RESULTS)
    assert len(rows) == N
    assert json.loads((work / E.SUMMARY).read_text())["session"]["episodes"] == 1
    again = _rows(work)[(gone["seed"], gone["controller"])]
    assert again["worker"] != gone["worker"]
    same_episode(gone, again)
    # a finished eval reruns nothing
    proc = subprocess.run([QUADFLOCK, "eval", *SHORT_ARGS, "--out", str(work)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0 and len(E.load_rows(work / E.RESULTS)) == N


def test_other_world_parameters_are_refused(short_eval):
    out, _ = short_eval
    proc = subprocess.run([QUADFLOCK, "eval", *SHORT_ARGS[:-3], "--distance", "5", "-q", "--out", str(out)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "distance=2.0" in proc.stderr


@pytest.mark.parametrize("args, what", [
    (["--controllers", "hocbf_dnmpc,nope"], "unknown controller 'nope'"),
    (["--episodes", "0"], "--episodes"),
    (["--workers", "0"], "--workers"),
    (["--backend", "spark"], "--backend"),
    (["--address", "ray://x:10001"], "--address"),
    (["--set", "deadlock.rule=bogus"], "deadlock.rule"),
    (["--set", "deadlock"], "SECTION.FIELD=VALUE"),
    (["--set", "nosuch.field=1"], "no such robot config section"),
    (["--preset", "bogus"], "--preset: unknown"),
    (["--set", "hocbf.d_th=0.5"], "hocbf.d_th"),
])
def test_bad_arguments_one_line(tmp_path, args, what):
    res = CliRunner().invoke(app, ["eval", *args, "--out", str(tmp_path / "x")])
    assert res.exit_code == 2
    assert what in res.output and res.output.strip().count("\n") == 0


def test_robot_overrides_reach_every_episode_and_bind_the_folder(short_eval, tmp_path):
    """--set deadlock.rule=none: each episode's robot config has it (in-process and, through the
    scenario text, every process of a --zenoh episode); a folder holds one set of overrides, and
    a folder written before --set existed resumes as one without."""
    from quadflock.common.config import parse_override, robot_for

    spec = E.EvalSpec(**{**SHORT, "controllers": ("wbc_cbf",)},
                      robot_overrides=(parse_override("deadlock.rule=none"), parse_override("deadlock.speed_mps=0.1")))
    spec.validate()
    for seed in (0, 3):
        scn = E.episode_scenario(seed, "wbc_cbf", spec)
        robot = robot_for(scn)
        assert (robot.deadlock.rule, robot.deadlock.speed_mps, scn.controller) == ("none", 0.1, "wbc_cbf")
        plain = E.episode_scenario(seed, "wbc_cbf", E.EvalSpec(**SHORT))
        assert robot_for(plain).deadlock.rule == "right_hand"
        assert plain.model_dump(exclude={"robot_overrides"}) == scn.model_dump(exclude={"robot_overrides"})
    out, _ = short_eval
    proc = subprocess.run([QUADFLOCK, "eval", *SHORT_ARGS, "--set", "deadlock.rule=none", "--out", str(out)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "robot_overrides" in proc.stderr
    old = tmp_path / "old"
    old.mkdir()
    for name in (E.RESULTS, E.PARAMS):
        (old / name).write_bytes((out / name).read_bytes())
    params = json.loads((old / E.PARAMS).read_text())
    del params["robot_overrides"], params["family"]  # a folder from before --set and --family
    (old / E.PARAMS).write_text(json.dumps(params))
    proc = subprocess.run([QUADFLOCK, "eval", *SHORT_ARGS, "--out", str(old)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert len(E.load_rows(old / E.RESULTS)) == N


def test_ray_backend_without_ray_says_so(tmp_path, monkeypatch):
    monkeypatch.setattr(E, "ray_available", lambda: False)
    res = CliRunner().invoke(app, ["eval", "--backend", "ray", "--out", str(tmp_path / "x")])
    assert res.exit_code == 2
    assert "Ray is not installed" in res.output and res.output.strip().count("\n") == 0


def test_wilson_interval():
    assert E.wilson(0, 0) == (0.0, 1.0)
    lo, hi = E.wilson(188, 200)  # the paper's 93.8 % (187.6 of 200)
    assert lo == pytest.approx(0.8978, abs=1e-3) and hi == pytest.approx(0.9653, abs=1e-3)
    assert E.wilson(10, 10)[1] == 1.0 and E.wilson(0, 10)[0] == 0.0


def test_survival_curve():
    rows = [{"success": True, "min_progress_m": 10.0}, {"success": False, "min_progress_m": 4.0},
            {"success": False, "min_progress_m": 0.0}, {"success": False, "min_progress_m": 9.5}]
    ds, ss = E.survival_curve(rows, 10.0, n=11)
    assert ss[0] == 0.75 and ss[4] == 0.5 and ss[9] == 0.5 and ss[10] == 0.25


def _ray_head(temp_dir: str, port: int, env: dict) -> None:
    """``ray start --head`` on loopback: a real local cluster, as a lab's would be (a token of its own:
    Ray >= 2.52 may refuse to start without one)."""
    proc = subprocess.run([str(VENV_BIN / "ray"), "start", "--head", f"--port={port}", "--num-cpus=2",
                           "--node-ip-address=127.0.0.1", "--include-dashboard=false", "--disable-usage-stats",
                           f"--temp-dir={temp_dir}"], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]


def _stop_ray_head(temp_dir: str) -> None:
    """Stop the head's processes (those naming its temp dir, and their children) by pid: not ``ray stop``,
    which stops every Ray on the machine."""
    import psutil

    mine = [p for p in psutil.process_iter(["cmdline"]) if any(temp_dir in c for c in (p.info["cmdline"] or []))]
    procs = {p.pid: p for p in mine}
    for p in mine:
        try:
            procs.update({c.pid: c for c in p.children(recursive=True)})
        except psutil.NoSuchProcess:
            pass
    for p in procs.values():
        try:
            p.terminate()
        except psutil.NoSuchProcess:
            pass
    _, alive = psutil.wait_procs(list(procs.values()), timeout=10)
    for p in alive:
        try:
            p.kill()
        except psutil.NoSuchProcess:
            pass
    psutil.wait_procs(alive, timeout=5)


# slow (100 s: a Ray head's start and an eval on it): the local backend's rows are the contract the
# default suite checks; the cluster extra's run is `pytest -m slow tests/test_eval.py -k ray`
@pytest.mark.slow
def test_ray_backend_on_a_local_ray_head_gives_the_local_rows(short_eval, tmp_path):
    """``quadflock eval --backend ray --address`` joins a Ray head started for the test (``ray start --head``):
    the same seeds as Ray tasks give the local backend's rows. .ci/run installs the cluster extra: there
    (CI set) a missing Ray fails; elsewhere it skips."""
    import os
    import secrets
    import shutil
    import tempfile

    from conftest import free_port

    if os.environ.get("CI"):
        import ray  # noqa: F401
    else:
        pytest.importorskip("ray", reason="ray is not installed (pip install 'quadflock[cluster]')")
    out, _ = short_eval
    local = _rows(out)
    env = {**os.environ, "RAY_AUTH_TOKEN": secrets.token_hex(32)}
    temp_dir = tempfile.mkdtemp(prefix="qfray")  # short: Ray's socket paths live under it
    port = free_port()
    try:
        _ray_head(temp_dir, port, env)
        proc = subprocess.run([QUADFLOCK, "eval", *SHORT_ARGS, "--backend", "ray", "--address", f"127.0.0.1:{port}",
                               "--out", str(tmp_path / "ray")], env=env, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert "Connected to Ray cluster" in proc.stderr or "existing Ray cluster" in proc.stderr, proc.stderr[-2000:]
    finally:
        _stop_ray_head(temp_dir)
        shutil.rmtree(temp_dir, ignore_errors=True)
    rows = _rows(tmp_path / "ray")
    assert set(rows) == {(0, "hocbf_dnmpc"), (1, "hocbf_dnmpc")}
    for key, r in rows.items():
        same_episode(local[key], r)


# slow (55 s): the default suite's Zenoh-equals-in-process check is tests/test_determinism.py's
# team (the same LowCmds byte for byte); this one is the eval's --zenoh path on top of it
@pytest.mark.slow
@pytest.mark.zenoh
def test_zenoh_episode_gives_the_inprocess_row(short_eval, tmp_path, monkeypatch):
    """One episode as the full multi-process stack over Zenoh (planner, sim-host, agents): the
    in-process row."""
    for k, v in E.THREAD_ENV.items():  # run_episode sets them; restored after the test
        monkeypatch.setenv(k, v)
    out, _ = short_eval
    local = _rows(out)[(0, "hocbf_dnmpc")]
    row = E.run_episode(0, "hocbf_dnmpc", E.EvalSpec(**{**SHORT, "zenoh": True}), str(tmp_path))
    assert row["transport"] == "zenoh" and row["failure"] != "error", row["failure_detail"]
    same_episode({**local, "transport": "zenoh"}, row)


@pytest.mark.slow
def test_four_agents(tmp_path):
    """`--agents 4`: one episode of a four-robot team (about 75 s on the 2-core machine)."""
    proc = subprocess.run([QUADFLOCK, "eval", "--controllers", "hocbf_dnmpc", "--episodes", "1", "--agents", "4",
                           "--obstacles", "8", "--distance", "4", "--workers", "1", "-q", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (row,) = E.load_rows(tmp_path / E.RESULTS)
    assert set(row["distance_traveled_m"]) == {"1", "2", "3", "4"} and row["failure"] != "error", row["failure_detail"]


def test_a_killed_worker_stops_the_eval_without_rows_for_unrun_episodes(tmp_path):
    """A worker SIGKILLed mid-eval breaks the whole pool: every pending episode's future fails with it,
    run or not. The eval stops in one line and writes no row for them (the rows of finished
    episodes stay), so a rerun continues with exactly the missing ones. (Each once was an
    ``error`` row: 42 of a 200-episode sweep were lost to one killed worker.)"""
    import os
    import signal
    import time

    import psutil

    out = tmp_path / "ev"
    args = ["--controllers", "hocbf_dnmpc", "--episodes", "6", "--agents", "1", "--obstacles", "0", "--distance", "1",
            "--workers", "2", "-q", "--out", str(out)]
    proc = subprocess.Popen([QUADFLOCK, "eval", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300
        while not (out / E.RESULTS).exists() or not (out / E.RESULTS).read_text().strip():
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[1][-2000:]
            time.sleep(0.2)
        workers = [c for c in psutil.Process(proc.pid).children(recursive=True)
                   if "spawn_main" in " ".join(c.cmdline()) and "resource_tracker" not in " ".join(c.cmdline())]
        assert workers
        os.kill(workers[0].pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 2 and "a worker process died" in err and "rerun the same command" in err, err[-2000:]
    rows = E.load_rows(out / E.RESULTS)
    assert rows and all(r["failure"] != "error" for r in rows), rows
    assert len(rows) < 6


def test_a_folder_joined_by_several_runs_plots_and_summarises_every_controller(tmp_path):
    """``--controllers A`` then ``--controllers B,C`` into one folder: the last run's outputs
    (summary.json and Fig. 7) cover every controller with rows there, not only its own."""
    rows = [{"seed": s, "controller": c, "success": ok, "failure": None if ok else "fall",
             "min_progress_m": 10.0 if ok else 3.0, "wall_time_s": 60.0}
            for s in range(3) for c, ok in (("hocbf_dnmpc", True), ("wbc_cbf", s != 1))]
    spec = E.EvalSpec(controllers=("euclid_lip", "wbc_cbf"), episodes=3)
    summary = E.write_outputs(tmp_path, rows, spec)
    assert list(summary["controllers"]) == ["euclid_lip", "wbc_cbf", "hocbf_dnmpc"]
    assert summary["controllers"]["hocbf_dnmpc"]["successes"] == 3
    labels = E.plot(rows, spec, tmp_path / E.FIGURE)
    assert labels == ["wbc_cbf (66.7 %, n=3)", "hocbf_dnmpc (100.0 %, n=3)"]  # euclid_lip: no rows, no curve


def test_rows_are_counted_by_environment_and_old_rows_as_unrecorded():
    known = {"abc": {"git_revision": "f" * 40, "cpu": {"model": "CPU X", "simd": ["avx2"]}}}
    envs = E.environments_of([{"environment_id": "abc"}, {"environment_id": "abc"}, {}], known)
    assert envs == [{"environment_id": "abc", "rows": 2, "git_revision": "f" * 40, "cpu": "CPU X", "simd": ["avx2"]},
                    {"environment_id": None, "rows": 1, "git_revision": None, "cpu": None, "simd": None}]
    text = E.digest({"world": {"agents": 2, "obstacles": 0, "terrain": "flat"}, "episodes": 3, "seed": 0,
                     "controllers": {}, "environments": envs})
    assert "2 in `abc` (revision fffffff, CPU X, avx2); 1 unrecorded" in text


def test_mcnemar_exact_p_values():
    assert E.mcnemar_p(0, 0) == 1.0
    assert E.mcnemar_p(3, 3) == 1.0
    assert E.mcnemar_p(0, 6) == pytest.approx(2 / 64)  # every discordant world one way: 2 x (1/2)^6
    assert E.mcnemar_p(1, 9) == pytest.approx(2 * 11 / 1024)  # (C(10,0) + C(10,1)) / 2^10, both tails
    assert E.mcnemar_p(9, 1) == E.mcnemar_p(1, 9)


def test_paired_comparison_and_timing_in_the_summary(tmp_path):
    """Pairs count only the seeds both controllers ran; SUMMARY.md prints them and the timing."""
    outcome = {"hocbf_dnmpc": [True] * 10, "wbc_cbf": [True, False, False, True, False, True, False, True, False, True]}
    rows = [{"seed": s, "controller": c, "success": ok, "failure": None if ok else "fall",
             "min_progress_m": 10.0, "wall_time_s": 60.0, "nmpc_fallbacks": s % 3 == 0 and c == "wbc_cbf",
             "nmpc_solve_ms": {"median": 1.0 + s, "p95": 2.0, "p99": 3.0}, "wbc_tick_ms": {"median": 0.5, "p95": 0.6, "p99": 0.9}}
            for c, oks in outcome.items() for s, ok in enumerate(oks)]
    rows.append({**rows[-1], "seed": 99, "controller": "hocbf_dnmpc"})  # a seed wbc_cbf has not run
    spec = E.EvalSpec(controllers=("hocbf_dnmpc", "wbc_cbf"), episodes=10)
    summary = E.write_outputs(tmp_path, rows, spec)
    (pair,) = summary["paired"]
    assert pair == {"a": "hocbf_dnmpc", "b": "wbc_cbf", "seeds": 10, "both": 5, "only_a": 5, "only_b": 0,
                    "neither": 0, "mcnemar_p": round(E.mcnemar_p(5, 0), 6)}
    t = summary["controllers"]["hocbf_dnmpc"]["timing"]
    assert t["nmpc_solve_ms"]["median"] == pytest.approx(6.0)  # 1 .. 10 and seed 99's 10 and t["wbc_tick_ms"]["p99"] == 0.9
    assert summary["controllers"]["wbc_cbf"]["timing"]["nmpc_fallbacks"] == {"episodes": 10, "total": 4, "episodes_with": 4}
    text = (tmp_path / E.DIGEST).read_text()
    assert "| hocbf_dnmpc | wbc_cbf | 10 | 5 | 5 | 0 | 0 | 0.0625 |" in text
    assert "| wbc_cbf | 5.500 / 2.000 / 3.000 | 0.500 / 0.600 / 0.900 | 4 / 4 |" in text


def test_a_falls_row_carries_its_context_and_summary_md_lists_every_failure(tmp_path):
    """The row of a fall names the fallen robot's onset (simhost/metrics.py) and its class; the
    summary counts the classes per controller and SUMMARY.md lists every failed episode."""
    onset = {"t_s": 5.9, "tilt_rad": 0.41, "height_m": 0.28, "nearest_neighbour": 5, "nearest_neighbour_m": 0.81,
             "neighbours_within_m": 1.5, "neighbours_within": 2, "nearest_obstacle_centre_m": 2.18, "speed_mps": 0.55}
    agent = {"distance_traveled_m": 3.0, "progress_m": 2.0, "reached": False}
    summary = {"success": False, "completed": True, "sim_time_s": 6.1, "collisions": [],
               "agents": {"3": {**agent, "fell": True, "fell_at_s": 6.2, "fall_reason": "tilt 1.00 rad > 1.0 rad",
                                "fall_onset": {**onset, "t_s": 6.0}},
                          "4": {**agent, "fell": True, "fell_at_s": 6.045, "fall_reason": "tilt 1.00 rad > 1.0 rad",
                                "fall_onset": onset},
                          "5": {**agent, "fell": False, "fall_onset": None}}}
    spec = E.EvalSpec(controllers=("hocbf_dnmpc",), episodes=2, agents=3)
    row = E.row_from_summary(18, "hocbf_dnmpc", spec, summary, 90.0)
    assert row["failure"] == "fall" and row["failed_at_s"] == 6.045
    assert row["fall_context"] == {"robot": 4, "class": "crowd", **onset}
    ok = {**row, "seed": 19, "success": True, "failure": None, "failure_detail": None, "failed_at_s": None,
          "fall_context": None, "min_progress_m": 10.0}
    old = {"seed": 20, "controller": "hocbf_dnmpc", "success": False, "failure": "timeout",
           "min_progress_m": 9.0, "wall_time_s": 60.0}  # a row from before the field
    summ = E.write_outputs(tmp_path, [row, ok, old], spec)
    assert summ["controllers"]["hocbf_dnmpc"]["fall_classes"] == {"crowd": 1}
    assert [f["seed"] for f in summ["failed_episodes"]] == [18, 20]
    text = (tmp_path / E.DIGEST).read_text()
    assert "| 18 | hocbf_dnmpc | fall | 6.045 | robot 4: tilt 1.00 rad > 1.0 rad | crowd | 5.900 | 0.810 | 2 | 2.180 | 0.550 |" in text
    assert "| 20 | hocbf_dnmpc | timeout | - | - | - | - | - | - | - | - |" in text
    assert "Falls by situation at their onset (`fall_class`): hocbf_dnmpc crowd 1." in text


def test_seeds_runs_exactly_those_worlds(short_eval, tmp_path):
    """``--seeds 1`` on a copy of the two-episode folder with its seed-1 row deleted runs that
    world alone and gets the same row; SUMMARY.md names the seeds."""
    work, lines = _copy_of(short_eval, tmp_path)
    gone = next(json.loads(ln) for ln in lines if json.loads(ln)["seed"] == 1)
    (work / E.RESULTS).write_text("\n".join(ln for ln in lines if json.loads(ln)["seed"] != 1) + "\n")
    args = [a for a in SHORT_ARGS]
    k = args.index("--episodes")
    del args[k:k + 2]
    proc = subprocess.run([QUADFLOCK, "eval", *args, "--seeds", "1", "--out", str(work)], capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((work / E.SUMMARY).read_text())
    assert summary["session"]["episodes"] == 1 and summary["seeds"] == [1] and summary["episodes_requested"] == 1
    same_episode(gone, _rows(work)[(1, "hocbf_dnmpc")])
    assert "episodes of seeds 1;" in (work / E.DIGEST).read_text()


def test_seed_lists():
    from quadflock.ops.cli import _seed_list

    assert _seed_list("6,8,11-13") == (6, 8, 11, 12, 13)
    assert E.EvalSpec(controllers=("a", "b"), seeds=(5, 3)).jobs() == [(5, "a"), (5, "b"), (3, "a"), (3, "b")]
    assert E.EvalSpec(episodes=2, seed=7).jobs() == [(7, "hocbf_dnmpc"), (8, "hocbf_dnmpc")]
    for bad, what in (((), "none"), ((1, 1), "1,1"), ((-1,), "-1")):
        with pytest.raises(E.EvalError, match="--seeds"):
            E.EvalSpec(seeds=bad).validate()
    res = CliRunner().invoke(app, ["eval", "--seeds", "4,x", "--out", "/tmp/never"])
    assert res.exit_code == 2 and "--seeds" in res.output and res.output.strip().count("\n") == 0
    res = CliRunner().invoke(app, ["eval", "--seeds", "4,13-11", "--out", "/tmp/never"])  # a range that drops nothing silently
    assert res.exit_code == 2 and "runs backwards" in res.output and res.output.strip().count("\n") == 0


def test_the_papers_line_rule_passes_timeouts_past_the_line_and_nothing_else():
    """V-C's rule (every robot 10 m along, no contact, no fall) beside ours (every robot at its goal
    in time): a timeout whose robots all got past the line, or reached, passes; a timeout with a
    robot short of both, and a fall past the line, do not."""
    def row(success, failure, prog, reached):
        return {"success": success, "failure": failure, "distance_m": 10.0,
                "progress_m": dict(enumerate(prog)), "reached": dict(enumerate(reached))}
    rows = [row(True, None, [9.8, 10.2], [True, True]),
            row(False, "timeout", [10.9, 10.1], [False, True]),  # robot 0 past the line, not at its goal
            row(False, "timeout", [9.7, 10.3], [True, False]),  # robot 0 at its goal short of 10 m, 1 past
            row(False, "timeout", [9.5, 10.3], [False, True]),  # robot 0 short of both
            row(False, "fall", [10.5, 10.5], [False, False])]
    rule = E.paper_line_rule(rows)
    assert (rule["episodes"], rule["successes"], rule["past_the_line"]) == (5, 3, 2)
    lo, hi = rule["ci95"]
    assert lo < 0.6 < hi and rule["success_rate"] == 0.6
    assert E.paper_line_rule([])["success_rate"] is None
