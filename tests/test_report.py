"""``quadflock report RUN_DIR`` (issue 5, item 4): PNG figures of velocity tracking, NMPC
vertical GRFs, inter-agent distances and min h (more than one robot), solve and tick times,
and a Markdown page embedding them with the summary table; a cut-off log is reported as such."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from conftest import scenario_dict
from quadflock.common.config import ScenarioConfig, load_robot, parse
from quadflock.ops.cli import app
from quadflock.ops.report import load_run, team_distances

runner = CliRunner()
PNG = b"\x89PNG\r\n\x1a\n"


def _run(d: Path, data: dict) -> Path:
    from quadflock.ops.inprocess import run_inprocess

    d.mkdir(parents=True, exist_ok=True)
    (d / "scenario.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    run_inprocess(parse(data, ScenarioConfig, "test"), load_robot("a1"), d)
    return d


@pytest.fixture(scope="module")
def two(tmp_path_factory) -> Path:
    data = scenario_dict(duration_s=1.5, name="two_walk", controller="srb_nmpc",
                         agents=[{"id": 1, "start": [0.0, 0.4, 0.0], "velocity_reference": [0.3, 0.0],
                                  "command_start_s": 0.3},
                                 {"id": 2, "start": [0.0, -0.4, 0.0], "velocity_reference": [0.3, 0.0],
                                  "command_start_s": 0.3}])
    return _run(tmp_path_factory.mktemp("two"), data)


@pytest.fixture(scope="module")
def one(tmp_path_factory) -> Path:
    data = scenario_dict(duration_s=1.0, name="one_walk", controller="srb_nmpc", obstacles=[],
                         agents=[{"id": 1, "start": [0.0, 0.0, 0.0], "velocity_reference": [0.3, 0.0],
                                  "command_start_s": 0.3}])
    return _run(tmp_path_factory.mktemp("one"), data)


def _is_png(p: Path) -> bool:
    b = p.read_bytes()
    return b[:8] == PNG and len(b) > 10_000


def test_report_of_two_robots(two):
    r = runner.invoke(app, ["report", str(two)])
    assert r.exit_code == 0, r.output
    out = two / "report"
    figs = ("velocity.png", "grf.png", "distances.png", "topdown.png", "consensus.png", "timing.png")
    for f in figs:
        assert _is_png(out / f), f
    md = (out / "report.md").read_text()
    assert str(out / "report.md") in r.output
    for f in figs:
        assert f"]({f})" in md  # embedded
    summary = json.loads((two / "summary.json").read_text())
    assert "# Run report: two_walk" in md and "log complete" in md
    for k in ("success", "min_robot_robot_distance_m", "min_h", "nmpc_solve_ms", "sim_time_s"):
        assert f"| {k} |" in md, k
    assert f"| min_h | {summary['min_h']:.4g} |" in md
    assert "| agent | reached | fell |" in md and "| 1 |" in md and "| 2 |" in md


def test_report_numbers_agree_with_the_summary(two):
    d = load_run(two)
    assert sorted(d.odom) == [1, 2] and sorted(d.plans) == [1, 2] and sorted(d.status) == [1, 2]
    assert d.plans[1]["fz"].shape[1] == 4 and len(d.plans[1]["t"]) == pytest.approx(150, abs=2)
    t, dist, h = team_distances(d.odom, d.obstacles_xy, d.d_th)
    s = json.loads((two / "summary.json").read_text())
    # the summary measures COM to COM, we base to base: within a couple of cm
    assert min(dist[(1, 2)]) == pytest.approx(s["min_robot_robot_distance_m"], abs=0.03)
    assert min(min(v) for v in h.values()) == pytest.approx(s["min_h"], abs=0.03)
    cmd = d.commanded[1](d.plans[1]["t"])
    assert cmd[0, 0] == 0.0 and cmd[-1, 0] == pytest.approx(0.3)  # ramped from 0 after command_start_s


def test_report_of_one_robot_without_obstacles_has_no_distance_figure(one, tmp_path):
    out = tmp_path / "rep"
    r = runner.invoke(app, ["report", str(one), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert _is_png(out / "velocity.png") and _is_png(out / "grf.png") and _is_png(out / "timing.png")
    assert not (out / "distances.png").exists()
    assert "distances.png" not in (out / "report.md").read_text()


@pytest.mark.parametrize("keep", [0.6, 0.01])
def test_report_of_a_cut_off_log(two, tmp_path, keep):
    """A log cut at 60 % (complete chunks recovered) or at 1 % (nothing but the header)."""
    d = tmp_path / "cut"
    d.mkdir()
    data = (two / "log.mcap").read_bytes()
    (d / "log.mcap").write_bytes(data[: int(len(data) * keep)])
    (d / "scenario.yaml").write_bytes((two / "scenario.yaml").read_bytes())
    r = runner.invoke(app, ["report", str(d)])
    assert r.exit_code == 0, r.output
    md = (d / "report" / "report.md").read_text()
    assert "cut off" in md and "recovered" in md and "(no summary.json)" in md
    assert _is_png(d / "report" / "velocity.png") and _is_png(d / "report" / "timing.png")
    d_ = load_run(d)
    assert (len(d_.odom) == 2 and d_.stats.messages > 1000) if keep > 0.5 else d_.stats.messages < 1000


def test_report_of_a_missing_run_fails_in_one_line(tmp_path):
    r = runner.invoke(app, ["report", str(tmp_path / "nothing")])
    assert r.exit_code == 2 and r.output.startswith("quadflock: report:") and r.output.strip().count("\n") == 0
    assert not (tmp_path / "nothing").exists()  # nothing made before the run folder was found wanting
    r = runner.invoke(app, ["report", str(tmp_path / "nothing"), "--out", str(tmp_path / "rep")])
    assert r.exit_code == 2 and not (tmp_path / "rep").exists()


def test_report_md_lists_processes_as_a_table():
    from quadflock.ops.report import _summary_md

    md = _summary_md({"success": True, "processes": {"simhost": {"pid": 11, "exit_code": 0, "restarts": 0, "signal": None},
                                                     "agent1": {"pid": 12, "exit_code": -9, "restarts": 1,
                                                                "signal": "SIGKILL"}}})
    assert "| process | pid | exit_code | restarts | signal |" in md
    assert "| simhost | 11 | 0 | 0 | - |" in md and "| agent1 | 12 | -9 | 1 | SIGKILL |" in md
    assert not any(line.startswith("| processes |") for line in md)


def test_topdown_and_consensus_figures(two, tmp_path):
    """The top-down view (paths, obstacle, closest approach) and Fig. 6 c, the latter drawn only when the
    consensus cost is not zero throughout (two robots 0.8 m apart: the Lennard-Jones term is on)."""
    import numpy as np

    from quadflock.ops.report import closest_approach, fig_consensus, fig_topdown

    d = load_run(two)
    assert len(d.obstacles_xy) == 1 and d.obstacles_r.tolist() == [0.15]
    assert fig_topdown(d, tmp_path / "top.png") and _is_png(tmp_path / "top.png")
    t, dist, _h = team_distances(d.odom, d.obstacles_xy, d.d_th)
    tc, a, b, dc = closest_approach(t, dist)
    assert (a, b) == (1, 2) and dc == pytest.approx(float(dist[(1, 2)].min())) and t[0] <= tc <= t[-1]
    assert all(np.any(s["consensus"] != 0) for s in d.status.values())
    assert fig_consensus(d, tmp_path / "c.png") and _is_png(tmp_path / "c.png")
    for s in d.status.values():
        s["consensus"] = np.zeros_like(s["consensus"])
    assert not fig_consensus(d, tmp_path / "none.png") and not (tmp_path / "none.png").exists()
