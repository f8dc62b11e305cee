"""Every deviation from the paper declared and enforced, and ``--preset paper`` (issue 17, items 4
and 5). The fields under test are read from a1.yaml's ``paper:`` section and the schema, never
from a hand list: a field added to ``paper:`` is tested by adding it."""
from __future__ import annotations

import json
import typing

import numpy as np
import pytest
import yaml

from quadflock.common.config import (CONFIG_DIR, NOT_RUNNABLE, ConfigError, RobotConfig, _Loader,
                                     apply_robot_overrides, load_robot, load_scenario, parse, parse_override,
                                     preset_overrides, robot_for, with_preset)

A1_YAML = CONFIG_DIR / "robots" / "a1.yaml"
ROBOT = load_robot("a1")
PAPER = ROBOT.paper_values()  # "section.field" -> the paper's value, from a1.yaml


def _raw() -> dict:
    return yaml.load(A1_YAML.read_text(), Loader=_Loader)  # noqa: S506 - a SafeLoader subclass


def _candidates(value, annotation) -> list:
    """Values of a field's type other than ``value`` (the schema's Literal choices, a flipped
    bool, scaled numbers, a number for a None)."""
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    literal = [a for a in args if isinstance(a, str)] or \
        [c for a in args for c in typing.get_args(a) if isinstance(c, str)]
    if literal:
        return [c for c in literal if c != value]
    if isinstance(value, bool):
        return [not value]
    if value is None:
        return [0.5, 1.0]
    if isinstance(value, list):
        return [[2.0 * x for x in value], [0.5 * x for x in value]]
    if isinstance(value, int):
        return [value + 1, 2 * value]
    return [2.0 * value, 0.5 * value, value + 0.5, 1.0, None]


def _set(raw: dict, key: str, value) -> dict:
    sec, f = key.split(".")
    raw[sec][f] = value
    return raw


def _away_from_paper(key: str) -> dict:
    """a1.yaml's data with ``key`` in use differing from the paper's value and declared: the
    value in use where it differs already, else the first other value of its type that loads."""
    sec, f = key.split(".")
    if getattr(getattr(ROBOT, sec), f) != PAPER[key]:
        return _raw()
    annotation = type(getattr(ROBOT, sec)).model_fields[f].annotation
    for c in _candidates(PAPER[key], annotation):
        raw = _set(_raw(), key, c)
        raw["deviations"][key] = "a test: this value differs from the paper's"
        try:
            parse(raw, RobotConfig, "test")
        except ConfigError:
            continue
        return raw
    raise AssertionError(f"{key}: no other value of its type loads")


def _refused(tmp_path, raw: dict) -> str:
    p = tmp_path / "a1.yaml"
    p.write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError) as e:
        load_robot(p)
    msg = str(e.value)
    assert "\n" not in msg and str(p) in msg, msg
    return msg


def test_paper_covers_the_mechanisms():
    """The schema-generated tests below cover the paper's V-A values and the mechanisms we differ in."""
    for key in ("nmpc.solver", "hocbf.obstacle_radius", "model.srb_mass", "consensus.rho_lin_m",
                "consensus.goal_fade_m", "consensus.while_standing", "deadlock.rule", "reference.max_lead_m",
                "gait.foot_edge_search_m", "perception.terrain", "simulator.engine", "consensus.w", "nmpc.q_theta"):
        assert key in PAPER and key in ROBOT.paper_deviations(), key
    assert set(ROBOT.deviations) == set(ROBOT.paper_deviations())


@pytest.mark.parametrize("key", sorted(PAPER))
def test_a_difference_without_its_deviation_is_refused(tmp_path, key):
    raw = _away_from_paper(key)
    parse(raw, RobotConfig, "test")  # declared: loads
    del raw["deviations"][key]
    msg = _refused(tmp_path, raw)
    assert key in msg and "differs from the paper's" in msg, msg


@pytest.mark.parametrize("key", sorted(PAPER))
def test_a_stale_deviation_in_the_file_is_refused(tmp_path, key):
    raw = _set(_raw(), key, PAPER[key])
    raw["deviations"][key] = "a test: listed, but the value is the paper's"
    msg = _refused(tmp_path, raw)
    assert f"deviations.{key}" in msg and "equals the paper's" in msg, msg


@pytest.mark.parametrize("key", ["nmpc.cost_scale", "nosuch.field", "nmpc"])
def test_a_deviation_naming_no_paper_field_is_refused(tmp_path, key):
    raw = _raw()
    raw["deviations"][key] = "a test: no paper value"
    msg = _refused(tmp_path, raw)
    assert f"deviations.{key}" in msg and "names no field of paper" in msg, msg


@pytest.mark.parametrize("sec, fields, what", [("nosuch", {"x": 1}, "paper.nosuch"),
                                               ("nmpc", {"nosuch": 1}, "paper.nmpc.nosuch"),
                                               ("nmpc", {"horizon": "ten"}, "paper.nmpc.horizon")])
def test_a_bad_paper_field_is_refused(tmp_path, sec, fields, what):
    raw = _raw()
    raw["paper"].setdefault(sec, {}).update(fields)
    assert what in _refused(tmp_path, raw)


def test_set_back_to_the_papers_value_drops_the_deviation():
    """``--set consensus.w=1e9`` (refused before: "listed, but the value equals the paper's")
    runs w = 1e9, and the deviation is no longer in force; every other field the same way."""
    sec, f, v = parse_override("consensus.w=1e9")
    r = apply_robot_overrides(ROBOT, {sec: {f: v}}, "--set")
    assert r.consensus.w == 1e9 and "consensus.w" not in r.paper_deviations()
    assert "consensus.w" not in r.deviations
    assert set(r.paper_deviations()) == set(ROBOT.paper_deviations()) - {"consensus.w"}
    for key, value in PAPER.items():
        if key in NOT_RUNNABLE or key not in ROBOT.paper_deviations():
            continue
        sec, f = key.split(".")
        r = apply_robot_overrides(ROBOT, {sec: {f: value}}, "--set")
        assert key not in r.paper_deviations() and getattr(getattr(r, sec), f) == value, key
    assert parse_override("consensus.rho_lin_m=null") == ("consensus", "rho_lin_m", None)


def test_set_away_from_the_paper_needs_a_reason():
    with pytest.raises(ConfigError, match="hocbf.d_th"):
        apply_robot_overrides(ROBOT, {"hocbf": {"d_th": 0.5}}, "--set")
    sets = [parse_override("hocbf.d_th=0.5"), parse_override("deviations.hocbf.d_th=a sweep of d_th")]
    over: dict = {}
    for s, f, v in sets:
        over.setdefault(s, {})[f] = v
    r = apply_robot_overrides(ROBOT, over, "--set")
    assert r.paper_deviations()["hocbf.d_th"] == (0.6, 0.5)


def test_a_deviation_reason_is_taken_as_written():
    """A reason may hold YAML's ": " (it once parsed as a mapping and was refused)."""
    assert parse_override("deviations.hocbf.d_th=issue 19: a sweep, 0.5 m") == \
        ("deviations", "hocbf.d_th", "issue 19: a sweep, 0.5 m")


def test_run_set_reaches_the_run_and_its_folder(tmp_path):
    """``quadflock run --set``: the override (and a declared deviation) is in the run folder's
    scenario.yaml, which every process of a run reads; a bad one is one line, exit 2."""
    import subprocess

    from conftest import QUADFLOCK, scenario_dict, write_yaml

    scn = write_yaml(tmp_path / "s.yaml", scenario_dict(duration_s=0.3))
    out = tmp_path / "run"
    proc = subprocess.run([QUADFLOCK, "run", str(scn), "--inprocess", "-q", "--out", str(out),
                           "--set", "hocbf.d_th=0.5", "--set", "deviations.hocbf.d_th=a test: 0.5 m"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    written = load_scenario(out / "scenario.yaml")
    assert written.robot_overrides["hocbf"]["d_th"] == 0.5
    assert robot_for(written).paper_deviations()["hocbf.d_th"] == (0.6, 0.5)
    proc = subprocess.run([QUADFLOCK, "run", str(scn), "--inprocess", "-q", "--out", str(tmp_path / "bad"),
                           "--set", "hocbf.d_th=0.5"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0 and "hocbf.d_th" in proc.stderr


def test_the_preset_resolves_to_the_papers_values():
    """Every field the paper gives is the paper's value under the preset, but the declared
    not-runnable ones (kept as ours, and named); also over a scenario's own overrides
    (intersect's w = 0) and in the eval's episodes."""
    from quadflock.ops import evaluate as E

    overrides, kept = preset_overrides(ROBOT, "paper")
    assert set(kept) == set(NOT_RUNNABLE) & set(PAPER) and "simulator.engine" in kept
    for robot in (apply_robot_overrides(ROBOT, overrides, "--preset paper"),
                  robot_for(with_preset(load_scenario("intersect"), "paper")),
                  robot_for(E.episode_scenario(0, "wbc_cbf", E.EvalSpec(preset="paper")))):
        for key, value in PAPER.items():
            sec, f = key.split(".")
            if key in kept:
                assert getattr(getattr(robot, sec), f) == getattr(getattr(ROBOT, sec), f), key
            else:
                assert getattr(getattr(robot, sec), f) == value, key
        assert set(robot.paper_deviations()) == set(kept)
        assert robot.baselines == ROBOT.baselines  # the baselines' own values stay ours
    with pytest.raises(ConfigError, match="--preset"):
        preset_overrides(ROBOT, "nosuch")


def test_simulator_engine_cannot_be_switched(tmp_path):
    raw = _set(_raw(), "simulator.engine", "raisim")
    del raw["deviations"]["simulator.engine"]
    assert "simulator.engine: raisim cannot run here" in _refused(tmp_path, raw)


def test_srb_mass_and_point_obstacles_switches():
    """model.srb_mass paper: the SRB model's mass is 12.45 kg, the inertia the URDF's; hocbf.
    obstacle_radius false: h^{i,l} = ||p - o|| - d_th (eq. 6), true: - r_l too."""
    from quadflock.agent.nmpc import Nmpc
    from quadflock.common import a1

    urdf, paper = a1.srb_params(ROBOT), a1.srb_params(apply_robot_overrides(ROBOT, {"model": {"srb_mass": "paper"}},
                                                                            "test"))
    assert urdf.mass == pytest.approx(13.74, abs=0.01) and paper.mass == 12.45
    assert np.array_equal(urdf.inertia_body, paper.inertia_body)
    x = np.zeros((ROBOT.nmpc.horizon + 1, 12))
    obs = np.array([[1.0, 0.0, 0.2]])
    h = {}
    for radius in (True, False):
        r = apply_robot_overrides(ROBOT, {"hocbf": {"obstacle_radius": radius}}, "test")
        h[radius] = Nmpc(r, urdf, n_obstacles=1).barrier(x, obstacles=obs)[0]
    assert h[True] == pytest.approx(1.0 - 0.6 - 0.2) and h[False] == pytest.approx(1.0 - 0.6)


def test_eval_json_binds_the_preset_and_records_the_deviations(tmp_path):
    from quadflock.ops import evaluate as E

    plain, paper = E.EvalSpec(), E.EvalSpec(preset="paper")
    E._check_params(tmp_path, paper)
    saved = json.loads((tmp_path / E.PARAMS).read_text())
    assert saved["preset"] == "paper" and set(saved["deviations"]) == set(NOT_RUNNABLE)
    assert saved["preset_not_runnable"] == {k: NOT_RUNNABLE[k] for k in sorted(NOT_RUNNABLE)}
    page = E.digest(E.summarise([], paper))  # SUMMARY.md says it too
    assert "preset: paper (cannot run as written, ours kept: " in page and "simulator.engine" in page
    with pytest.raises(E.EvalError, match="preset"):
        E._check_params(tmp_path, plain)
    E._check_params(tmp_path, paper)  # the same preset resumes
    other = tmp_path / "other"
    other.mkdir()
    E._check_params(other, plain)
    assert set(json.loads((other / E.PARAMS).read_text())["deviations"]) == set(ROBOT.paper_deviations())
    with pytest.raises(E.EvalError, match="robot_overrides"):
        E._check_params(other, E.EvalSpec(robot_overrides=(parse_override("consensus.w=1e9"),)))
    # a folder written under another a1.yaml (here: w in use 1e6) holds other deviations in force
    saved = json.loads((other / E.PARAMS).read_text())
    saved["deviations"]["consensus.w"] = [1e9, 1e6]
    (other / E.PARAMS).write_text(json.dumps(saved))
    with pytest.raises(E.EvalError, match="consensus.w"):
        E._check_params(other, plain)
    del saved["deviations"], saved["preset"], saved["preset_not_runnable"]  # a folder from before both
    (other / E.PARAMS).write_text(json.dumps(saved))
    E._check_params(other, plain)
