"""Config contracts (DESIGN.md "Contracts"): the shipped configs load; a bad file is refused
with ONE line naming the file, the field and the reason; the CLI exits non-zero with that
line on stderr; a1.yaml carries the paper's Section V-A values."""
from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
import yaml

from conftest import QUADFLOCK, REPO, compose_dict, scenario_dict, write_yaml
from quadflock.common.config import (CONFIG_DIR, ConfigError, RobotConfig, ScenarioConfig, load_robot,
                                     load_scenario, parse)
from quadflock.ops.compose import ComposeConfig, load_compose, resolve_scenario_path

SCENARIOS = sorted((CONFIG_DIR / "scenarios").glob("*.yaml"))
COMPOSES = sorted((CONFIG_DIR / "compose").glob("*.yaml"))


# --------------------------------------------------------------------------- shipped configs
def test_config_dir_is_the_repo_configs():
    assert CONFIG_DIR == REPO / "configs"
    assert SCENARIOS and COMPOSES


def test_robot_a1_loads():
    r = load_robot("a1")
    assert isinstance(r, RobotConfig)
    assert load_robot(CONFIG_DIR / "robots" / "a1.yaml") == r


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.name)
def test_shipped_scenarios_load(path: Path):
    scn = load_scenario(path)
    assert isinstance(scn, ScenarioConfig)
    load_robot(scn.robot)  # the robot it names exists


@pytest.mark.parametrize("path", COMPOSES, ids=lambda p: p.name)
def test_shipped_composes_load(path: Path):
    c = load_compose(path)
    assert isinstance(c, ComposeConfig)
    scn = load_scenario(resolve_scenario_path(path, c))  # the scenario it points at loads
    agent_ids = {s.id for s in c.services.values() if s.role == "agent"}
    assert agent_ids <= {a.id for a in scn.agents}


def test_scenario_by_bare_name():
    assert load_scenario("stand") == load_scenario(CONFIG_DIR / "scenarios" / "stand.yaml")


# --------------------------------------------------------------------------- paper values
def _floats(x):
    """PyYAML (YAML 1.1) reads ``1.0e5`` (no exponent sign) as a string; the schema coerces it. Do the same."""
    if isinstance(x, dict):
        return {k: _floats(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_floats(v) for v in x]
    if isinstance(x, str):
        try:
            return float(x)
        except ValueError:
            return x
    return x


def test_a1_yaml_has_the_papers_values():
    """Paper Sec. V-A. Read from the YAML itself too, so a default in config.py cannot mask a missing entry."""
    raw = _floats(yaml.safe_load((CONFIG_DIR / "robots" / "a1.yaml").read_text()))
    r = load_robot("a1")
    v_a = {"nmpc": {"q_p": [1e5, 1e5, 8e6], "q_pdot": [5e5, 5e5, 8e6], "q_theta": [1e4, 1e4, 1e4],
                    "q_omega": [1e4, 1e4, 1e4], "p_scale": 100.0, "r": 1.0, "horizon": 10, "ts_s": 0.01,
                    "solver": "ipopt", "ipopt_max_iter": 8},
           "hocbf": {"d_th": 0.6, "alpha1": 0.1, "alpha2": 0.05},
           "consensus": {"eps": 50.0, "sigma": 0.85, "w": 1e9}, "gait": {"step_time_s": 0.18},
           "model": {"paper_mass_kg": 12.45}, "wbc": {"rate_hz": 1000.0}}
    for src in (raw, r.model_dump()):
        for sec, fields in v_a.items():
            for f, v in fields.items():
                assert src["paper"][sec][f] == v, f"{sec}.{f}"  # the paper's values, verbatim and visible
        # every value in use equals the paper's unless it is a documented deviation
        for sec, fields in src["paper"].items():
            for f, v in fields.items():
                key = f"{sec}.{f}"
                if key in src["deviations"]:
                    assert src[sec][f] != v and len(src["deviations"][key]) > 20, key
                else:
                    assert src[sec][f] == v, key


def test_an_undocumented_deviation_is_refused(tmp_path):
    raw = yaml.safe_load((CONFIG_DIR / "robots" / "a1.yaml").read_text())
    raw["hocbf"]["d_th"] = 0.5
    p = tmp_path / "a1.yaml"
    p.write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError) as e:
        load_robot(p)
    assert str(p) in str(e.value) and "hocbf.d_th" in str(e.value) and "\n" not in str(e.value)


def test_a1_model_values_and_types():
    r = load_robot("a1")
    assert isinstance(r.nmpc.horizon, int) and isinstance(r.nmpc.ipopt_max_iter, int)
    assert r.model.paper_mass_kg == 12.45
    # one NMPC step spans an integer number of WBC ticks
    assert r.nmpc.ts_s * r.wbc.rate_hz == pytest.approx(round(r.nmpc.ts_s * r.wbc.rate_hz))


# --------------------------------------------------------------------------- bad files
def _err(tmp_path: Path, loader, data=None, text: str | None = None, name="bad.yaml") -> tuple[str, Path]:
    p = tmp_path / name
    if text is not None:
        p.write_text(text)
    elif data is not None:
        write_yaml(p, data)
    with pytest.raises(ConfigError) as ei:
        loader(p)
    msg = str(ei.value)
    assert "\n" not in msg and "\r" not in msg, f"not one line: {msg!r}"
    assert str(p) in msg, msg
    return msg, p


def _agents_with(**agent0) -> list[dict]:
    a = scenario_dict()["agents"]
    a[0] = {**a[0], **agent0}
    return a


SCENARIO_BAD = [
    # (case, modification, field path, reason words)
    ("unknown-top", {"speeed": 1.0}, "speeed", "unknown field"),
    ("unknown-nested", {"agents": _agents_with(colour="red")}, "agents.0.colour", "unknown field"),
    ("unknown-terrain", {"terrain": {"type": "flat", "roughness": 1}}, "terrain.roughness", "unknown field"),
    ("type-duration", {"duration_s": "long"}, "duration_s", "valid number"),
    ("type-start", {"agents": _agents_with(start="here")}, "agents.0.start", "valid list"),
    ("type-start-elem", {"agents": _agents_with(start=[0.0, "x", 0.0])}, "agents.0.start.1", "valid number"),
    ("type-agents", {"agents": {"id": 1}}, "agents", "valid list"),
    ("type-terrain", {"terrain": {"type": "lava"}}, "terrain.type", "flat"),
    ("len-start", {"agents": _agents_with(start=[0.0, 0.0])}, "agents.0.start", "at least 3"),
    ("range-duration", {"duration_s": -1.0}, "duration_s", "greater than 0"),
    ("range-duration-inf", {"duration_s": float("inf")}, "duration_s", "finite"),
    ("range-start-nan", {"agents": _agents_with(start=[0.0, float("nan"), 0.0])}, "agents.0.start.1", "finite"),
    ("range-id", {"agents": _agents_with(id=0)}, "agents.0.id", "greater than or equal to 1"),
    ("range-id-high", {"agents": _agents_with(id=256)}, "agents.0.id", "less than or equal to 255"),
    ("range-radius", {"obstacles": [{"x": 1.0, "y": 0.0, "radius": 0.0}]}, "obstacles.0.radius", "greater than 0"),
    ("range-terrain-height", {"terrain": {"type": "blocks", "max_height_m": 5.0}}, "terrain.max_height_m",
     "less than or equal to 0.2"),
    ("range-no-agents", {"agents": []}, "agents", "at least 1"),
    ("range-name", {"name": "has space"}, "name", "pattern"),
    ("dup-ids", {"agents": _agents_with(id=2)}, "<root>", "unique"),
    ("disturbance-agent", {"disturbances": [{"agent": 9, "t": 0.0, "force": [1, 0, 0], "duration_s": 0.1}]},
     "<root>", "agent 9"),
    ("missing-required", {"duration_s": None}, "duration_s", ""),
]


@pytest.mark.parametrize("case,mod,field,reason", SCENARIO_BAD, ids=[c[0] for c in SCENARIO_BAD])
def test_bad_scenario_is_refused_in_one_line(tmp_path, case, mod, field, reason):
    data = scenario_dict()
    data.update(mod)
    data = {k: v for k, v in data.items() if v is not None}
    msg, p = _err(tmp_path, load_scenario, data)
    # "<file>: <field path>: <reason>"
    assert msg.startswith(f"{p}: {field}: "), msg
    assert reason.lower() in msg.lower(), msg


def test_missing_required_field_names_it(tmp_path):
    data = scenario_dict()
    del data["agents"]
    msg, _ = _err(tmp_path, load_scenario, data)
    assert ": agents: " in msg and "required" in msg.lower(), msg


def test_several_errors_still_one_line(tmp_path):
    data = scenario_dict(duration_s=-1.0, seed=-3, bogus=1)
    msg, _ = _err(tmp_path, load_scenario, data)
    assert "more)" in msg, msg


def _compose(**over) -> dict:
    return compose_dict("tbad", "scn.yaml", **over)


def _svc(name: str, **fields) -> dict:
    d = _compose()["services"]
    d[name] = {**d[name], **fields}
    return d


COMPOSE_BAD = [
    ("unknown-top", {"teem": "x"}, "teem", "unknown field"),
    ("unknown-service-field", {"services": _svc("agent1", idd=3)}, "services.agent1.idd", "unknown field"),
    ("unknown-zenoh-field", {"services": _svc("simhost", zenoh={"listn": []})}, "services.simhost.zenoh.listn",
     "unknown field"),
    ("type-timeout", {"lockstep_timeout_ms": "fast"}, "lockstep_timeout_ms", "valid number"),
    ("type-depends", {"services": _svc("agent1", depends_on="simhost")}, "services.agent1.depends_on", "valid list"),
    ("type-multicast", {"services": _svc("agent1", zenoh={"multicast": "sometimes"})},
     "services.agent1.zenoh.multicast", "valid boolean"),
    ("type-role", {"services": _svc("agent1", role="dancer")}, "services.agent1.role", "simhost"),
    ("type-mode", {"mode": "fast"}, "mode", "lockstep"),
    ("range-id", {"services": _svc("agent1", id=300)}, "services.agent1.id", "less than or equal to 255"),
    ("range-timeout", {"lockstep_timeout_ms": 0}, "lockstep_timeout_ms", "greater than 0"),
    ("range-team", {"team": "a/b"}, "team", "pattern"),
    ("range-no-services", {"services": {}}, "services", "at least 1"),
    ("agent-without-id", {"services": _svc("agent1", id=None)}, "services.agent1", "needs an id"),
    ("unknown-dep", {"services": _svc("agent1", depends_on=["nobody"])}, "<root>", "nobody"),
]


@pytest.mark.parametrize("case,mod,field,reason", COMPOSE_BAD, ids=[c[0] for c in COMPOSE_BAD])
def test_bad_compose_is_refused_in_one_line(tmp_path, case, mod, field, reason):
    data = _compose()
    data.update(mod)
    msg, p = _err(tmp_path, load_compose, data)
    assert msg.startswith(f"{p}: {field}: "), msg
    assert reason.lower() in msg.lower(), msg


def test_two_simhosts_refused(tmp_path):
    data = _compose()
    data["services"]["simhost2"] = {"role": "simhost"}
    msg, p = _err(tmp_path, load_compose, data)
    assert "simhost" in msg


@pytest.mark.parametrize("loader", [load_scenario, load_compose, load_robot], ids=["scenario", "compose", "robot"])
def test_invalid_yaml_is_refused_in_one_line(tmp_path, loader):
    text = "name: x\nagents: [\n  {id: 1, start: [0, 0, 0]\nduration_s: 1\n"
    msg, p = _err(tmp_path, loader, text=text)
    assert "invalid yaml" in msg.lower(), msg
    assert "line " in msg, msg


@pytest.mark.parametrize("loader", [load_scenario, load_compose], ids=["scenario", "compose"])
def test_tab_indented_yaml_is_refused(tmp_path, loader):
    msg, _ = _err(tmp_path, loader, text="name: x\nterrain:\n\ttype: flat\n")
    assert "invalid yaml" in msg.lower(), msg


@pytest.mark.parametrize("loader", [load_scenario, load_compose, load_robot], ids=["scenario", "compose", "robot"])
def test_missing_file_is_refused_in_one_line(tmp_path, loader):
    p = tmp_path / "nope" / "missing.yaml"
    with pytest.raises(ConfigError) as ei:
        loader(p)
    msg = str(ei.value)
    assert "\n" not in msg and str(p) in msg and "cannot read" in msg, msg


@pytest.mark.parametrize("text,kind", [("- a\n- b\n", "list"), ("42\n", "int"), ("", "NoneType")])
def test_non_mapping_root_is_refused(tmp_path, text, kind):
    msg, p = _err(tmp_path, load_scenario, text=text)
    assert msg == f"{p}: <root>: expected a mapping, got {kind}", msg


def test_bad_robot_field_is_refused(tmp_path):
    raw = yaml.safe_load((CONFIG_DIR / "robots" / "a1.yaml").read_text())
    raw["hocbf"]["alpha1"] = 2.0
    msg, p = _err(tmp_path, load_robot, raw)
    assert msg.startswith(f"{p}: hocbf.alpha1: "), msg


def test_compose_pointing_at_a_bad_scenario_names_the_scenario_file(tmp_path):
    from quadflock.ops.launcher import Launcher

    scn = write_yaml(tmp_path / "scn.yaml", scenario_dict(duration_s="soon"))
    comp = write_yaml(tmp_path / "compose.yaml", _compose())
    with pytest.raises(ConfigError) as ei:
        Launcher.from_file(comp, runs_root=tmp_path / "runs", quiet=True)
    msg = str(ei.value)
    assert "\n" not in msg and str(scn) in msg and "duration_s" in msg, msg
    assert not (tmp_path / "runs").exists()  # refused before anything started


# --------------------------------------------------------------------------- CLI
def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([QUADFLOCK, *args], capture_output=True, text=True, timeout=60, cwd=cwd)


def test_cli_run_bad_scenario_one_line_on_stderr(tmp_path):
    bad = write_yaml(tmp_path / "bad.yaml", scenario_dict(agents=_agents_with(start=[0.0, 0.0])))
    r = _cli("run", str(bad), "--inprocess", "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert str(bad) in lines[0] and "agents.0.start" in lines[0], lines[0]
    assert not (tmp_path / "out").exists()
    assert not (tmp_path / "runs").exists()


def test_cli_run_missing_scenario(tmp_path):
    r = _cli("run", str(tmp_path / "missing.yaml"), "--inprocess", cwd=tmp_path)
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "missing.yaml" in lines[0], r.stderr


def test_cli_up_bad_compose_one_line_on_stderr(tmp_path):
    write_yaml(tmp_path / "scn.yaml", scenario_dict())
    bad = write_yaml(tmp_path / "compose.yaml", _compose(lockstep_timeout_ms=-5))
    r = _cli("up", str(bad), "--runs", str(tmp_path / "runs"), cwd=tmp_path)
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert str(bad) in lines[0] and "lockstep_timeout_ms" in lines[0], lines[0]
    assert not (tmp_path / "runs").exists()


def test_cli_run_bad_controller_override(tmp_path):
    good = write_yaml(tmp_path / "scn.yaml", scenario_dict())
    r = _cli("run", str(good), "--inprocess", "--controller", "teleport", cwd=tmp_path)
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "controller" in lines[0] and str(good) in lines[0], r.stderr


@pytest.mark.parametrize("mod,field", [({"duration_s": True}, "duration_s"), ({"seed": True}, "seed"),
                                       ({"duration_s": "2"}, "duration_s")], ids=["bool-float", "bool-int", "str-float"])
def test_wrong_scalar_type_is_not_coerced(tmp_path, mod, field):
    msg, p = _err(tmp_path, load_scenario, scenario_dict(**mod))
    assert msg.startswith(f"{p}: {field}: "), msg


def test_a_scenario_with_goals_and_no_controller_line_gets_hocbf_dnmpc():
    base = {"name": "c", "duration_s": 1.0}
    goal = {"id": 1, "start": [0.0, 0.0, 0.0], "goal": [3.0, 0.0]}
    walk = {"id": 2, "start": [0.0, 1.0, 0.0], "velocity_reference": [0.3, 0.0]}
    still = {"id": 3, "start": [0.0, 2.0, 0.0], "velocity_reference": [0.0, 0.0]}
    get = lambda agents, **kw: parse({**base, "agents": agents, **kw}, ScenarioConfig, "t").controller  # noqa: E731
    assert get([goal, still]) == "hocbf_dnmpc" and get([walk]) == "hocbf_dnmpc"
    assert get([still]) == "stand" and get([{"id": 1, "start": [0.0, 0.0, 0.0]}]) == "stand"
    assert get([goal], controller="stand") == "stand" and get([still], controller="srb_nmpc") == "srb_nmpc"
    # a round trip keeps what was chosen
    scn = parse({**base, "agents": [goal]}, ScenarioConfig, "t")
    assert parse(scn.model_dump(), ScenarioConfig, "t") == scn


def test_the_demo_is_the_mission_and_the_stand_demo_stays():
    from quadflock.ops.cli import DEFAULT_COMPOSE

    assert DEFAULT_COMPOSE == CONFIG_DIR / "compose" / "demo.yaml"
    scn = load_scenario(resolve_scenario_path(DEFAULT_COMPOSE, load_compose(DEFAULT_COMPOSE)))
    assert scn.controller == "hocbf_dnmpc" and len(scn.agents) == 2 and len(scn.obstacles) >= 1
    assert scn.terrain.type == "blocks" and scn.terrain.max_height_m == 0.05
    roles = sorted(s.role for s in load_compose(DEFAULT_COMPOSE).services.values())
    assert roles == ["agent", "agent", "simhost"]
    stand = CONFIG_DIR / "compose" / "demo-stand.yaml"
    assert load_scenario(resolve_scenario_path(stand, load_compose(stand))).controller == "stand"


def test_version_and_init(tmp_path):
    from typer.testing import CliRunner

    from quadflock import __version__
    from quadflock.ops.cli import app

    runner = CliRunner()
    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0 and r.output.strip() == f"quadflock {__version__}"
    r = runner.invoke(app, ["init", str(tmp_path / "cfg")])
    assert r.exit_code == 0, r.output
    shipped = sorted(p.relative_to(CONFIG_DIR) for p in CONFIG_DIR.glob("*/*.yaml"))
    assert sorted(p.relative_to(tmp_path / "cfg") for p in (tmp_path / "cfg").glob("*/*.yaml")) == shipped
    assert load_compose(tmp_path / "cfg" / "compose" / "demo.yaml") == load_compose(CONFIG_DIR / "compose" / "demo.yaml")
    r = runner.invoke(app, ["init", str(tmp_path / "cfg")])  # no silent overwrite
    assert r.exit_code == 2 and "exists" in r.output and r.output.strip().count("\n") == 0
    assert runner.invoke(app, ["init", str(tmp_path / "cfg"), "--force"]).exit_code == 0


def test_up_refuses_a_bad_live_view_sink_before_starting(tmp_path):
    from typer.testing import CliRunner

    from quadflock.ops.cli import app

    r = CliRunner().invoke(app, ["up", "--rerun", "bogus", "--runs", str(tmp_path / "runs")])
    assert r.exit_code == 2 and "--rerun" in r.output and r.output.strip().count("\n") == 0, r.output
    assert not (tmp_path / "runs").exists()


def test_merge_overrides_lays_the_second_over_a_copy_of_the_first_field_by_field():
    from quadflock.common.config import merge_overrides

    base = {"consensus": {"w": 1e5, "eps": 1.0}, "deadlock": {"rule": "right_hand"}}
    extra = {"consensus": {"w": 1e9}, "nmpc": {"solver": "ipopt"}}
    got = merge_overrides(base, extra)
    assert got == {"consensus": {"w": 1e9, "eps": 1.0}, "deadlock": {"rule": "right_hand"}, "nmpc": {"solver": "ipopt"}}
    assert base == {"consensus": {"w": 1e5, "eps": 1.0}, "deadlock": {"rule": "right_hand"}}
    assert extra == {"consensus": {"w": 1e9}, "nmpc": {"solver": "ipopt"}}
    got["deadlock"]["rule"] = "none"
    assert base["deadlock"]["rule"] == "right_hand"
    assert merge_overrides(None, None) == {} and merge_overrides(None, extra) == extra


@pytest.mark.parametrize("over, names", [
    ({"reference": {"held_footholds": True}}, "held_still_block_m"),  # footholds for a block nobody defined
    ({"wbc": {"swing_accel_max_mps2": 0.5}}, "swing_accel_max_mps2"),  # well-formed, but no foot could lift
    ({"reference": {"held_still_block_m": 5.0}}, "held_still_block_m"),  # a 'block' 5 m away
    ({"reference": {"arrive_stand_m": 0.5}}, "arrive_stand_m"),  # 'arrived' farther than the goal tolerance
    ({"gait": {"foothold_velocity_tau_s": 2.0}}, "foothold_velocity_tau_s"),  # footholds for a 2 s old velocity
    ({"nmpc": {"hpipm_interface": "ctypes"}}, "hpipm_interface"),  # an interface that is not there
])
def test_the_ours_options_refuse_well_formed_lies_in_one_line(over, names):
    from quadflock.common.config import apply_robot_overrides
    with pytest.raises(ConfigError) as ei:
        apply_robot_overrides(load_robot("a1"), over, "--set")
    msg = str(ei.value)
    assert names in msg and "\n" not in msg
