"""The compose launcher (issue 5, "Launcher"): depends_on conditions (started, healthy =
liveliness token up, completed = a one-shot exited 0), restart policies with backoff,
per-service environment and stop grace period, Ctrl-C escalation that leaves no process
behind, and ``up -d`` / ``ps`` / ``logs`` / ``down``. Most services here are tiny Python
scripts (``command:``) that play a role's part (a liveliness token, an exit code); one test
runs the real demo stack."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import psutil
import pytest
import yaml

from conftest import QUADFLOCK, ProcGroup, compose_dict, new_team, scenario_dict, write_yaml
from quadflock.common.config import CONFIG_DIR, ConfigError
from quadflock.ops.compose import load_compose

pytestmark = pytest.mark.zenoh

FAKE = textwrap.dedent('''
    """A stand-in service: records its start, optionally raises a liveliness token, lives, exits."""
    import argparse, json, os, signal, subprocess, sys, time
    ap = argparse.ArgumentParser()
    ap.add_argument("--token", default="")        # role/id, e.g. simhost/0
    ap.add_argument("--delay", type=float, default=0.0)  # before the token
    ap.add_argument("--life", type=float, default=600.0)
    ap.add_argument("--exit", type=int, default=0)
    ap.add_argument("--summary", action="store_true")   # write a successful summary.json (as the sim-host does)
    ap.add_argument("--ignore", default="")       # signals to ignore: INT,TERM
    ap.add_argument("--grandchild", action="store_true")  # leave a sleeping child in the process group
    ap.add_argument("--marks", required=True)
    a = ap.parse_args()
    for name in filter(None, a.ignore.split(",")):
        signal.signal(getattr(signal, "SIG" + name), signal.SIG_IGN)
    if not a.ignore:
        signal.signal(signal.SIGINT, lambda *_: sys.exit(0))  # a clean exit on Ctrl-C, as the services do
    run, me = os.environ["QUADFLOCK_RUN_DIR"], os.environ["QUADFLOCK_SERVICE"]
    with open(a.marks, "a") as f:
        f.write(json.dumps({"name": me, "t": time.time(), "pid": os.getpid(),
                            "env": os.environ.get("QF_TEST_ENV"),
                            "blas": os.environ.get("OPENBLAS_NUM_THREADS")}) + "\\n")
    if a.grandchild:
        subprocess.Popen([sys.executable, "-c", "import time, signal; signal.signal(signal.SIGINT, signal.SIG_IGN); "
                          "time.sleep(600)"])
    print(f"{me} up", flush=True)
    time.sleep(a.delay)
    if a.token:
        from quadflock.common.keys import Keys
        from quadflock.common.transport import ZenohTransport
        tx = ZenohTransport()
        role, i = a.token.split("/")
        tok = tx.declare_token(Keys(os.environ["QUADFLOCK_TEAM"]).alive(role, i))
        print(f"{me} token up", flush=True)
    for k in range(int(a.life * 10)):
        time.sleep(0.1)
        if k % 5 == 0:
            print(f"{me} tick {k}", flush=True)
    if a.summary:
        with open(os.path.join(run, "summary.json"), "w") as f:
            json.dump({"success": True, "completed": True}, f)
    print(f"{me} done, exit {a.exit}", flush=True)
    sys.exit(a.exit)
''')


def fake(tmp: Path, **opts) -> list[str]:
    script = tmp / "fake_service.py"
    if not script.exists():
        script.write_text(FAKE)
    argv = [sys.executable, str(script), "--marks", str(tmp / "marks.jsonl")]
    for k, v in opts.items():
        flag = "--" + k.replace("_", "-")
        argv += [flag] if v is True else [flag, str(v)]
    return argv


def write_compose(tmp: Path, services: dict, **over) -> Path:
    scn = write_yaml(tmp / "scenario.yaml", scenario_dict(duration_s=1.0))
    d = {"name": "fake", "team": new_team(), "scenario": scn.name, "startup_timeout_s": 60, "services": services}
    d.update(over)
    return write_yaml(tmp / "compose.yaml", d)


def marks(tmp: Path) -> list[dict]:
    p = tmp / "marks.jsonl"
    return [json.loads(line) for line in p.read_text().splitlines()] if p.exists() else []


def only_run_dir(runs: Path) -> Path:
    dirs = [d for d in runs.iterdir() if d.is_dir() and not d.name.startswith(".")]
    assert len(dirs) == 1, dirs
    return dirs[0]


def up(comp: Path, *extra: str) -> ProcGroup:
    return ProcGroup([QUADFLOCK, "up", str(comp), "--runs", str(comp.parent / "runs"), *extra], cwd=comp.parent)


def up_to_exit(comp: Path, timeout: float) -> tuple[ProcGroup, int]:
    """``quadflock up comp`` until it exits (killed after ``timeout`` s): the group and its code."""
    p = up(comp)
    try:
        rc = p.wait(timeout)
    finally:
        p.kill()
    return p, rc


def gone(pids) -> list[int]:
    """The pids among these that still run (zombies count as gone)."""
    left = []
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                left.append(pid)
        except psutil.NoSuchProcess:
            pass
    return left


# --------------------------------------------------------------------------- schema
def test_depends_on_forms_and_docker_spellings(tmp_path):
    comp = write_compose(tmp_path, {
        "planner": {"role": "planner"},
        "simhost": {"role": "simhost", "stop_grace_period": "1m30s", "restart": False},  # YAML's bare `no`
        "agent1": {"role": "agent", "id": 1, "depends_on": ["simhost"], "restart": "on-failure:2",
                   "environment": ["A=1", "B=x=y"], "stop_grace_period": "500ms"},
        "agent2": {"role": "agent", "id": 2, "restart": "always", "environment": {"N": 3},
                   "depends_on": {"simhost": {"condition": "healthy"}, "planner": {"condition": "completed"}}},
    })
    c = load_compose(comp)
    s = c.services
    assert {d: v.condition for d, v in s["agent1"].depends_on.items()} == {"simhost": "service_started"}
    assert {d: v.condition for d, v in s["agent2"].depends_on.items()} == \
        {"simhost": "service_healthy", "planner": "service_completed_successfully"}
    assert s["simhost"].stop_grace_period_s == 90.0 and s["agent1"].stop_grace_period_s == 0.5
    assert s["simhost"].restart_policy == ("no", None)
    assert s["agent1"].restart_policy == ("on-failure", 2) and s["agent2"].restart_policy == ("always", None)
    assert s["agent1"].environment == {"A": "1", "B": "x=y"} and s["agent2"].environment == {"N": "3"}
    from quadflock.ops.launcher import effective_depends, start_order

    # a stock agent of a compose with a planner waits for it to have completed (it reads the plan file)
    assert effective_depends("agent1", c)["planner"] == "service_completed_successfully"
    order = start_order(c)
    assert order.index("planner") < order.index("agent1") and order.index("simhost") < order.index("agent2")


@pytest.mark.parametrize("svc,field,reason", [
    ({"depends_on": {"simhost": {"condition": "ready"}}}, "services.agent1.depends_on.simhost.condition",
     "service_healthy"),
    ({"depends_on": "simhost"}, "services.agent1.depends_on", "valid list"),
    ({"restart": "sometimes"}, "services.agent1.restart", "on-failure[:N]"),
    ({"stop_grace_period": "soon"}, "services.agent1", "stop_grace_period"),
    ({"stop_grace_period": "1s", "stop_grace_period_s": 2}, "services.agent1", "not both"),
    ({"depends_on": {"planner": {"condition": "healthy"}}}, "<root>", "liveliness token"),
], ids=["condition", "depends-type", "restart", "grace", "grace-twice", "healthy-planner"])
def test_bad_launcher_fields_one_line(tmp_path, svc, field, reason):
    d = compose_dict("tbad", "scn.yaml")
    d["services"]["planner"] = {"role": "planner"}
    d["services"]["agent1"].update(svc)
    p = write_yaml(tmp_path / "compose.yaml", d)
    with pytest.raises(ConfigError) as ei:
        load_compose(p)
    msg = str(ei.value)
    assert "\n" not in msg and msg.startswith(f"{p}: {field}: "), msg
    assert reason.lower() in msg.lower(), msg


def test_depends_on_cycle_refused_before_anything_starts(tmp_path):
    comp = write_compose(tmp_path, {"simhost": {"role": "simhost", "depends_on": ["agent1"]},
                                    "agent1": {"role": "agent", "id": 1, "depends_on": ["simhost"]}})
    r = subprocess.run([QUADFLOCK, "up", str(comp), "--runs", str(tmp_path / "runs")], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "cycle" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "runs").exists()


# --------------------------------------------------------------------------- depends_on, in time
def test_depends_on_conditions_are_honoured_in_time(tmp_path):
    """The agents start only once the planner has exited 0 and the sim-host's token is up (it raises it 2 s
    after starting); the planner and the sim-host start at once; environment reaches the service."""
    cond = {"simhost": {"condition": "service_healthy"}, "planner": {"condition": "service_completed_successfully"}}
    comp = write_compose(tmp_path, {
        "planner": {"role": "planner", "command": fake(tmp_path, life=1.0)},
        "simhost": {"role": "simhost", "command": fake(tmp_path, token="simhost/0", delay=2.0, life=4.0,
                                                        summary=True)},
        "agent1": {"role": "agent", "id": 1, "depends_on": cond, "environment": {"QF_TEST_ENV": "one", "OPENBLAS_NUM_THREADS": "2"},
                   "command": fake(tmp_path, token="agent/1", life=1.0)},
        "agent2": {"role": "agent", "id": 2, "depends_on": cond, "command": fake(tmp_path, token="agent/2", life=1.0)},
    })
    p, rc = up_to_exit(comp, 90)
    assert rc == 0, p.output[-3000:]
    run = only_run_dir(tmp_path / "runs")
    meta = json.loads((run / "run.json").read_text())
    sv = meta["services"]
    started = {m["name"]: m["t"] for m in marks(tmp_path)}
    assert set(started) == {"planner", "simhost", "agent1", "agent2"}
    assert abs(started["planner"] - started["simhost"]) < 1.5  # neither waits for the other
    assert sv["simhost"]["healthy_at"] - sv["simhost"]["started_at"] >= 2.0
    for a in ("agent1", "agent2"):
        assert sv[a]["started_at"] >= sv["planner"]["exited_at"], sv
        assert sv[a]["started_at"] >= sv["simhost"]["healthy_at"], sv
        assert started[a] >= sv["simhost"]["healthy_at"]
    assert sv["planner"]["exit_code"] == 0 and sv["planner"]["state"] == "exited"
    assert {m["name"]: m["env"] for m in marks(tmp_path)}["agent1"] == "one"
    # one BLAS thread per service (ops/procs.py THREAD_ENV) unless the caller or the compose says otherwise
    blas = {m["name"]: m["blas"] for m in marks(tmp_path)}
    assert blas["agent1"] == "2" and blas["agent2"] == os.environ.get("OPENBLAS_NUM_THREADS", "1"), blas
    assert meta["state"] == "down" and meta["exit_code"] == 0
    # a log file per service, and the coloured [name] prefixes on the console
    assert "agent1 tick 0" in (run / "logs" / "agent1.log").read_text()
    assert "[agent1]" in p.output and "[simhost]" in p.output


def test_failed_one_shot_stops_the_group_and_its_dependants_never_start(tmp_path):
    comp = write_compose(tmp_path, {
        "planner": {"role": "planner", "command": fake(tmp_path, life=0.5, exit=3)},
        "simhost": {"role": "simhost", "command": fake(tmp_path, token="simhost/0", life=30.0)},
        "agent1": {"role": "agent", "id": 1, "command": fake(tmp_path, life=5.0),
                   "depends_on": {"planner": {"condition": "completed"}}},
    })
    t0 = time.monotonic()
    p, rc = up_to_exit(comp, 60)
    assert rc == 3, p.output[-3000:]
    assert time.monotonic() - t0 < 30
    assert "agent1 cannot start: planner exited 3" in p.output
    assert {m["name"] for m in marks(tmp_path)} == {"planner", "simhost"}
    sv = json.loads((only_run_dir(tmp_path / "runs") / "run.json").read_text())["services"]
    assert sv["agent1"]["state"] == "created" and sv["agent1"]["pid"] is None


# --------------------------------------------------------------------------- restart
def test_restart_on_failure_2_then_the_group_goes_down_with_its_code(tmp_path):
    comp = write_compose(tmp_path, {
        "simhost": {"role": "simhost", "command": fake(tmp_path, token="simhost/0", life=120.0)},
        "agent1": {"role": "agent", "id": 1, "restart": "on-failure:2", "command": fake(tmp_path, life=0.3, exit=7)},
    }, restart_backoff_s=0.5, restart_backoff_max_s=8.0)
    t0 = time.monotonic()
    p, rc = up_to_exit(comp, 90)
    assert rc == 7, p.output[-3000:]
    assert time.monotonic() - t0 < 60  # not the sim-host's 120 s: the group went down
    starts = [m["t"] for m in marks(tmp_path) if m["name"] == "agent1"]
    assert len(starts) == 3, starts  # the first run and two restarts
    gaps = [b - a for a, b in zip(starts, starts[1:])]
    assert gaps[0] >= 0.3 + 0.5 and gaps[1] >= 0.3 + 1.0, gaps  # backoff 0.5 s, doubling
    assert "restart 1 of 2" in p.output and "restart 2 of 2" in p.output
    run = only_run_dir(tmp_path / "runs")
    meta = json.loads((run / "run.json").read_text())
    assert meta["services"]["agent1"]["restarts"] == 2 and meta["services"]["agent1"]["exit_code"] == 7
    assert meta["exit_code"] == 7
    summary = json.loads((run / "summary.json").read_text())
    assert summary["processes"]["agent1"]["restarts"] == 2 and summary["success"] is False
    assert gone(m["pid"] for m in marks(tmp_path)) == []


def test_restart_on_failure_recovers(tmp_path):
    """A service that fails once and then runs is restarted once; the run ends as it would have."""
    flag = tmp_path / "failed-once"
    script = tmp_path / "flaky.py"
    script.write_text(f"import pathlib, sys, time\nf = pathlib.Path({str(flag)!r})\n"
                      "if not f.exists():\n    f.touch(); sys.exit(5)\ntime.sleep(0.5)\n")
    comp = write_compose(tmp_path, {
        "simhost": {"role": "simhost", "command": fake(tmp_path, token="simhost/0", life=3.0, summary=True)},
        "agent1": {"role": "agent", "id": 1, "restart": "on-failure", "command": [sys.executable, str(script)]},
    }, startup_timeout_s=1.0e3)
    p, rc = up_to_exit(comp, 60)
    assert rc == 0, p.output[-3000:]
    meta = json.loads((only_run_dir(tmp_path / "runs") / "run.json").read_text())
    assert meta["services"]["agent1"]["restarts"] == 1 and meta["services"]["agent1"]["exit_code"] == 0


def test_restart_always_restarts_a_clean_exit_until_the_run_ends(tmp_path):
    comp = write_compose(tmp_path, {
        "simhost": {"role": "simhost", "command": fake(tmp_path, token="simhost/0", life=4.0, summary=True)},
        "agent1": {"role": "agent", "id": 1, "restart": "always", "command": fake(tmp_path, life=0.2)},
    }, restart_backoff_s=0.2, restart_backoff_max_s=0.4, startup_timeout_s=1.0e3)
    p, rc = up_to_exit(comp, 60)
    assert rc == 0, p.output[-3000:]
    meta = json.loads((only_run_dir(tmp_path / "runs") / "run.json").read_text())
    n = sum(m["name"] == "agent1" for m in marks(tmp_path))
    assert n >= 3 and meta["services"]["agent1"]["restarts"] == n - 1, (n, meta["services"]["agent1"])


def test_startup_timeout_names_the_service_that_never_became_healthy(tmp_path):
    comp = write_compose(tmp_path, {
        "simhost": {"role": "simhost", "command": fake(tmp_path, life=60.0)},  # never raises its token
        "agent1": {"role": "agent", "id": 1, "command": fake(tmp_path, token="agent/1"),
                   "depends_on": {"simhost": {"condition": "healthy"}}},
    }, startup_timeout_s=3.0)
    p, rc = up_to_exit(comp, 60)
    assert rc != 0
    assert "startup timeout: no liveliness token from agent1, simhost (agent1 not started: waiting on depends_on)" \
        in p.output, p.output[-3000:]
    assert {m["name"] for m in marks(tmp_path)} == {"simhost"}


# --------------------------------------------------------------------------- Ctrl-C
def test_ctrl_c_stops_everything_within_the_grace_period(tmp_path):
    """SIGINT to ``quadflock up``: a service that exits on SIGINT, one that ignores it (SIGTERM ends it), one that
    ignores both (SIGKILL), one that left a grandchild ignoring SIGINT; after 2 grace periods (SIGINT, SIGTERM)
    and the SIGKILL, no process of the group is left."""
    grace = 1.0
    comp = write_compose(tmp_path, {
        "simhost": {"role": "simhost", "command": fake(tmp_path, token="simhost/0", grandchild=True),
                    "stop_grace_period": f"{int(grace * 1000)}ms"},
        "agent1": {"role": "agent", "id": 1, "command": fake(tmp_path, ignore="INT"), "stop_grace_period_s": grace},
        "agent2": {"role": "agent", "id": 2, "command": fake(tmp_path, ignore="INT,TERM"),
                   "stop_grace_period_s": grace},
        "agent3": {"role": "agent", "id": 3, "command": fake(tmp_path), "stop_grace_period_s": grace},
    })
    p = up(comp)
    try:
        deadline = time.monotonic() + 60
        while len(marks(tmp_path)) < 4 or len(p.seen) < 5 or "simhost token up" not in p.output:
            assert p.popen.poll() is None, p.output[-3000:]
            assert time.monotonic() < deadline, p.output[-3000:]
            p.poll_children()
            time.sleep(0.1)
        time.sleep(0.5)
        p.poll_children()
        pids = set(p.seen)
        assert len(pids) >= 5, p.seen  # four services and the grandchild
        t0 = time.monotonic()
        p.popen.send_signal(signal.SIGINT)
        rc = p.wait(30)
        took = time.monotonic() - t0
    finally:
        p.kill()
    assert rc == 130 or rc > 128, p.output[-3000:]
    assert took <= 2 * grace + 3.0, took  # SIGINT, grace, SIGTERM, grace, SIGKILL (and slack for this machine)
    assert gone(pids) == [], {pid: p.seen[pid] for pid in gone(pids)}
    assert "still up after SIGINT" in p.output and "still up after SIGTERM" in p.output
    meta = json.loads((only_run_dir(tmp_path / "runs") / "run.json").read_text())
    assert meta["services"]["agent3"]["exit_code"] == 0  # it handled SIGINT itself
    assert meta["services"]["agent2"]["exit_code"] == -signal.SIGKILL


def test_second_ctrl_c_goes_straight_to_sigkill(tmp_path):
    comp = write_compose(tmp_path, {
        "simhost": {"role": "simhost", "command": fake(tmp_path, ignore="INT,TERM"), "stop_grace_period": "20s"},
        "agent1": {"role": "agent", "id": 1, "command": fake(tmp_path, ignore="INT,TERM"), "stop_grace_period": "20s"},
    })
    p = up(comp)
    try:
        deadline = time.monotonic() + 60
        while len(marks(tmp_path)) < 2:
            assert time.monotonic() < deadline and p.popen.poll() is None, p.output[-3000:]
            time.sleep(0.1)
        time.sleep(0.3)
        p.poll_children()
        pids = set(p.seen)
        t0 = time.monotonic()
        p.popen.send_signal(signal.SIGINT)
        time.sleep(1.0)
        p.popen.send_signal(signal.SIGINT)
        rc = p.wait(30)
        took = time.monotonic() - t0
    finally:
        p.kill()
    assert rc > 128 and took < 10.0, (rc, took)  # not the 2 x 20 s of grace
    assert gone(pids) == []


# --------------------------------------------------------------------------- up -d, ps, logs, down
def _cli(*args: str, cwd: Path, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([QUADFLOCK, *args], capture_output=True, text=True, timeout=timeout, cwd=cwd)


def test_up_detached_ps_logs_down(tmp_path):
    runs = tmp_path / "runs"
    comp = write_compose(tmp_path, {
        "planner": {"role": "planner", "command": fake(tmp_path, life=0.2)},
        "simhost": {"role": "simhost", "command": fake(tmp_path, token="simhost/0", grandchild=True),
                    "stop_grace_period": "1s"},
        "agent1": {"role": "agent", "id": 1, "depends_on": {"simhost": {"condition": "healthy"}},
                   "command": fake(tmp_path, token="agent/1"), "restart": "on-failure:1"},
    })
    t0 = time.monotonic()
    r = _cli("up", "-d", str(comp), "--runs", str(runs), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert time.monotonic() - t0 < 30  # it returns, the group runs on
    run = Path(r.stdout.splitlines()[0].removeprefix("run folder "))
    assert run.is_dir() and (run / "run.json").is_file()
    pointer = json.loads((runs / ".quadflock" / "fake.json").read_text())
    assert Path(pointer["run_dir"]) == run
    sup = pointer["supervisor_pid"]
    seen: set[int] = set()
    try:
        assert psutil.Process(sup).is_running()
        # a second up -d of the same project is refused while the first runs
        r2 = _cli("up", "-d", str(comp), "--runs", str(runs), cwd=tmp_path)
        assert r2.returncode == 2 and "already up" in r2.stderr, r2.stderr
        deadline = time.monotonic() + 60
        while True:
            meta = json.loads((run / "run.json").read_text())
            if meta["services"]["agent1"]["state"] == "running" and len(marks(tmp_path)) >= 3:
                break
            assert time.monotonic() < deadline, (run / "launcher.log").read_text()[-3000:]
            time.sleep(0.2)
        seen = {c.pid for c in psutil.Process(sup).children(recursive=True)}
        time.sleep(1.0)
        ps = _cli("ps", "--runs", str(runs), cwd=tmp_path)
        assert ps.returncode == 0, ps.stderr
        rows = {line.split()[1]: line for line in ps.stdout.splitlines() if line.startswith("│ ")}
        assert "running" in rows["simhost"] and "running" in rows["agent1"], ps.stdout
        assert "exited(0)" in rows["planner"], ps.stdout
        assert str(meta["services"]["agent1"]["pid"]) in rows["agent1"]
        ps2 = _cli("ps", str(run), cwd=tmp_path)  # by run folder, and by project
        ps3 = _cli("ps", "--project", "fake", "--runs", str(runs), cwd=tmp_path)
        assert ps2.returncode == 0 and ps3.returncode == 0 and "simhost" in ps2.stdout and "agent1" in ps3.stdout
        lg = _cli("logs", "agent1", "simhost", "--tail", "2", "--runs", str(runs), cwd=tmp_path)
        assert lg.returncode == 0, lg.stderr
        lines = lg.stdout.splitlines()
        assert len(lines) == 4 and sum(ln.startswith("[agent1]") for ln in lines) == 2, lines
        full = _cli("logs", "--runs", str(runs), cwd=tmp_path).stdout
        assert "[planner]" in full and "planner done, exit 0" in full and "[simhost] simhost up" in full
        bad = _cli("logs", "nobody", "--runs", str(runs), cwd=tmp_path)
        assert bad.returncode == 2 and "nobody" in bad.stderr
        follow = subprocess.Popen([QUADFLOCK, "logs", "-f", "agent1", "--runs", str(runs)], cwd=tmp_path,
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        time.sleep(2.0)
        t0 = time.monotonic()
        d = _cli("down", "--runs", str(runs), cwd=tmp_path)
        took = time.monotonic() - t0
        assert d.returncode == 0, d.stderr + d.stdout
        out, _ = follow.communicate(timeout=20)  # -f ends once the group is down
        assert "[agent1]" in out and out.count("agent1 tick") >= 2, out
    finally:
        for pid in [sup, *seen]:
            try:
                os.killpg(pid, signal.SIGKILL) if os.getpgid(pid) == pid else os.kill(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
    assert took < 2 * 1.0 + 20
    assert gone([sup, *seen]) == [], seen
    assert not (runs / ".quadflock" / "fake.json").exists()
    ps = _cli("ps", str(run), cwd=tmp_path)
    assert ps.returncode == 0 and "running" not in ps.stdout.split("supervisor")[-1].split("\n", 1)[1], ps.stdout
    nothing = _cli("down", "--runs", str(runs), cwd=tmp_path)
    assert nothing.returncode == 2 and "no detached group" in nothing.stderr


# --------------------------------------------------------------------------- the real stack
def test_demo_stack_waits_for_planner_and_healthy_simhost(tmp_path):
    """configs/compose/demo.yaml (a 1 s stand) with the planner as an ordinary service: the agents start after
    the planner has completed and the sim-host's token is up; the run succeeds."""
    d = yaml.safe_load((CONFIG_DIR / "compose" / "demo.yaml").read_text())
    assert d["services"]["agent1"]["depends_on"] == {"simhost": {"condition": "service_healthy"}}
    scn = write_yaml(tmp_path / "scenario.yaml", scenario_dict(duration_s=1.0))
    d.update(team=new_team(), scenario=scn.name)
    d["services"] = {"planner": {"role": "planner"}, **d["services"]}
    for a in ("agent1", "agent2"):
        d["services"][a]["depends_on"]["planner"] = {"condition": "completed"}
    comp = write_yaml(tmp_path / "compose.yaml", d)
    p = up(comp, "--quiet")
    try:
        rc = p.wait(180)
    finally:
        p.kill()
    assert rc == 0, p.output[-3000:]
    run = only_run_dir(tmp_path / "runs")
    sv = json.loads((run / "run.json").read_text())["services"]
    assert (run / "plan.json").is_file() and sv["planner"]["exit_code"] == 0
    for a in ("agent1", "agent2"):
        assert sv[a]["started_at"] >= sv["planner"]["exited_at"]
        assert sv[a]["started_at"] >= sv["simhost"]["healthy_at"] > sv["simhost"]["started_at"]
        assert "--plan" in sv[a]["argv"]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["success"] is True and summary["processes"]["planner"]["exit_code"] == 0
