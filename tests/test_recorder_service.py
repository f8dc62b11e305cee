"""The recorder as its own service (issue 7, "a dead recorder"): configs/compose/demo-recorder.yaml runs
simhost/recorder_main.py as a service with ``restart: on-failure``; SIGKILLed mid-run (its pid from
run.json, at a sim time), it is restarted into log.1.mcap while the run goes on; log.mcap, cut
off, is readable up to the kill; summary.json's ``recorder_gaps`` opens when the sim-host sees
the recorder's token vanish (at most 0.2 s of sim after the kill) and closes when the new one
comes up; and the LowStates in neither file before the kill or after the gap are at most one
chunk's worth (counted, printed). What is published between the kill and the sim-host seeing
it is lost too and lies before the gap's ``from_s``: 3-12 ticks in runs here, 71 ticks
once in a loaded CI run (the liveliness notice is late when the sim runs fast relative to it)."""
from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest
import yaml
from mcap.records import Channel, Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from conftest import QUADFLOCK, ProcGroup, new_team, scenario_dict, write_yaml
from quadflock.common.config import CONFIG_DIR
from quadflock.ops.compose import load_compose
from quadflock.common.keys import Keys
from quadflock.ops.logs import LogReadStats, iter_log, run_logs
from quadflock.simhost.recorder import Recorder, next_log_path

DT = 0.001  # the sim-host's tick (1 kHz)
KILL_T = 1.23  # sim s: off the 0.05 s chunk grid, so the open chunk holds samples when it dies
DURATION_S = 5.0


def lowstate_ticks(path: Path) -> tuple[dict[str, set[int]], LogReadStats]:
    """Per robot topic, the ticks of the LowStates a (possibly cut-off) log holds."""
    st = LogReadStats()
    out: dict[str, set[int]] = {}
    for topic, _t, data in iter_log(path, st, ("/lowstate",)):
        out.setdefault(topic, set()).add(struct.unpack_from("<Q", data, 4)[0])  # CDR: uint64 tick first
    return out, st


def lowstates_per_chunk(path: Path) -> list[int]:
    """LowState messages in each complete chunk of a log, in file order (a cut-off tail ends the list)."""
    topics: dict[int, str] = {}
    out = []
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, emit_chunks=True).records:
                if isinstance(rec, Chunk):
                    n = 0
                    for r in breakup_chunk(rec):
                        if isinstance(r, Channel):
                            topics[r.id] = r.topic
                        elif isinstance(r, Message) and topics.get(r.channel_id, "").endswith("/lowstate"):
                            n += 1
                    out.append(n)
        except Exception:  # the truncated tail of a killed recorder's file
            pass
    return out


def only_run_dir(runs: Path) -> Path | None:
    dirs = [d for d in runs.iterdir() if d.is_dir()] if runs.is_dir() else []
    return dirs[0] if len(dirs) == 1 else None


def test_next_log_path_and_run_logs_order(tmp_path):
    assert next_log_path(tmp_path).name == "log.mcap"
    for name in ("log.mcap", "log.1.mcap", "log.10.mcap", "log.2.mcap", "log.x.mcap", "other.mcap"):
        (tmp_path / name).write_bytes(b"")
    assert next_log_path(tmp_path).name == "log.3.mcap"
    assert [p.name for p in run_logs(tmp_path)] == ["log.mcap", "log.1.mcap", "log.2.mcap", "log.10.mcap"]
    with pytest.raises(FileExistsError):
        Recorder(tmp_path / "log.mcap", Keys("t"), overwrite=False)


@pytest.mark.zenoh
def test_killed_recorder_restarts_and_loses_at_most_the_open_chunk(tmp_path):
    from quadflock.common.transport import ZenohTransport
    from quadflock.ops.chaos import ProcessFaults, parse_process_fault, pids_from_run_json

    d = yaml.safe_load((CONFIG_DIR / "compose" / "demo-recorder.yaml").read_text())
    assert d["services"]["recorder"]["restart"] in ("on-failure", "always")
    scn = write_yaml(tmp_path / "scenario.yaml", scenario_dict(duration_s=DURATION_S))
    team = new_team()
    d.update(team=team, scenario=scn.name)
    comp = write_yaml(tmp_path / "compose.yaml", d)
    load_compose(comp)
    runs = tmp_path / "runs"

    def pids() -> dict[str, int]:
        run = only_run_dir(runs)
        return pids_from_run_json(run)() if run is not None else {}

    tx = ZenohTransport()
    pf = ProcessFaults([parse_process_fault("kill", f"recorder@{KILL_T}")], tx, Keys(team), pids)
    p = ProcGroup([QUADFLOCK, "up", str(comp), "--runs", str(runs), "--quiet"], cwd=tmp_path,
                  env={"QUADFLOCK_UP_TEAM": team})
    try:
        rc = p.wait(150)
    finally:
        p.kill()
        pf.close()
        tx.close()
    assert rc == 0, p.output[-3000:]
    assert len(pf.done) == 1 and pf.done[0]["sent"], pf.done
    kill_t = pf.done[0]["sim_time"]
    run = only_run_dir(runs)
    summary = json.loads((run / "summary.json").read_text())
    sv = json.loads((run / "run.json").read_text())["services"]
    assert summary["success"] is True and summary["completed"] is True
    assert summary["processes"]["recorder"]["restarts"] == 1 and sv["recorder"]["exit_code"] == 0
    assert "--no-record" in sv["simhost"]["argv"]

    # the gap: opened when the token vanished (just after the kill), closed when the new one came up
    gaps = summary["recorder_gaps"]
    assert len(gaps) == 1, gaps
    g = gaps[0]
    assert kill_t - 0.011 <= g["from_s"] <= kill_t + 0.2, (kill_t, g)
    assert g["from_s"] < g["to_s"] < summary["sim_time_s"], g

    logs = run_logs(run)
    assert [x.name for x in logs] == ["log.mcap", "log.1.mcap"]
    first, st0 = lowstate_ticks(logs[0])
    second, st1 = lowstate_ticks(logs[1])
    assert not st0.complete and st1.complete, (st0.describe(), st1.describe())
    assert st1.first_ns / 1e9 >= g["from_s"], st1.describe()  # the new file's timeline starts after the gap opened
    n_ticks = int(round(summary["sim_time_s"] / DT))
    chunk = max(lowstates_per_chunk(logs[0]) + lowstates_per_chunk(logs[1]))  # one chunk's worth, measured
    robots = sorted(second)
    assert len(robots) == 2 and sorted(first) == robots
    lost = 0
    for topic in robots:
        # log.mcap: every tick from 0 up to the kill, less at most the open chunk
        assert min(first[topic]) == 0 and first[topic] == set(range(max(first[topic]) + 1))
        assert max(first[topic]) <= g["from_s"] / DT + 1e-6  # nothing after the sim-host saw it gone
        # log.1.mcap: from the restart to the end
        # (1e-6 of a tick: 1.763 / 0.001 is 1762.9999999999998 in floating point, which failed CI once)
        assert min(second[topic]) <= g["to_s"] / DT + 1 + 1e-6 and max(second[topic]) == n_ticks - 1
        seen = first[topic] | second[topic]
        # outside [kill, to_s): from the kill to the sim-host's notice is the liveliness latency (bounded above)
        missing = [k for k in range(n_ticks) if k not in seen and not kill_t <= k * DT < g["to_s"]]
        lost += len(missing)
    print(f"\nrecorder killed at sim {kill_t:.3f} s; gap {g['from_s']:.3f}-{g['to_s']:.3f} s; "
          f"log.mcap {st0.describe()}; log.1.mcap {st1.describe()}; "
          f"LowStates lost before the kill or after the gap: {lost} (one chunk: {chunk})")
    assert lost <= chunk, (lost, chunk)


# slow (30 s: the default suite's recorder kill is test_killed_recorder_restarts_and_loses_at_most_the_open_chunk)
@pytest.mark.slow
@pytest.mark.zenoh
def test_chaos_kill_recorder(tmp_path):
    """``quadflock chaos SCENARIO --kill recorder@T``: the stack runs with a recorder service, the kill hits its
    pid from run.json, the launcher restarts it, summary.json has the gap and the fault."""
    scn = write_yaml(tmp_path / "scenario.yaml", scenario_dict(duration_s=4.0))
    out = tmp_path / "run"
    p = ProcGroup([QUADFLOCK, "chaos", str(scn), "--kill", "recorder@1.0", "--out", str(out), "--quiet"],
                  cwd=tmp_path)
    try:
        rc = p.wait(150)
    finally:
        p.kill()
    assert rc == 0, p.output[-3000:]
    s = json.loads((out / "summary.json").read_text())
    [fault] = s["faults"]["process"]
    assert fault["target"] == "recorder" and fault["sent"] and isinstance(fault["pid"], int)
    assert s["processes"]["recorder"]["restarts"] == 1
    assert len(s["recorder_gaps"]) == 1 and s["recorder_gaps"][0]["from_s"] >= 1.0
    assert [x.name for x in run_logs(out)] == ["log.mcap", "log.1.mcap"]
