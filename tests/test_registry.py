"""The controller registry (issue 14, item 4): the built-ins are found without importing the
agent by hand, the schema validates names against it, slot sizes follow each spec, and a
controller added in one file (examples/toy_controller.py) runs an in-process episode."""
from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

from quadflock.common import controllers
from quadflock.common.config import CONFIG_DIR, ConfigError, ScenarioConfig, load_robot, load_scenario, parse

ROOT = Path(__file__).resolve().parents[1]
ROBOT = load_robot("a1")
BUILTIN = ("euclid_lip", "hocbf_dnmpc", "srb_nmpc", "stand", "wbc_cbf")


@pytest.fixture
def toy():
    """examples/toy_controller.py, registered for this test only."""
    spec = importlib.util.spec_from_file_location("toy_controller", ROOT / "examples" / "toy_controller.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    yield mod
    controllers.unregister(mod.SPEC.name)


def test_builtins_found_by_a_fresh_process_that_imports_only_common():
    code = ("import sys; from quadflock.common import controllers; n = controllers.names(); "
            "print(','.join(n)); print('quadflock.agent.nmpc' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    names, solver_loaded = r.stdout.split()
    assert set(BUILTIN) <= set(names.split(",")), r.stderr
    assert solver_loaded == "False"  # declarations only: the NMPC is imported when a planner is built


def test_unknown_controller_is_a_one_line_error(tmp_path):
    data = {"name": "x", "duration_s": 1.0, "agents": [{"id": 1, "start": [0, 0, 0]}], "controller": "teleport"}
    with pytest.raises(ConfigError) as e:
        parse(data, ScenarioConfig, "x.yaml")
    msg = str(e.value)
    assert "\n" not in msg and "controller" in msg and "teleport" in msg and "hocbf_dnmpc" in msg


@pytest.mark.parametrize("name, n_agents, n_obs, want", [
    ("stand", 3, 5, (0, 0)),
    ("srb_nmpc", 3, 5, (0, 0)),
    ("hocbf_dnmpc", 3, 5, (2, 7)),  # obstacle slots: the map's plus one per neighbour
    ("euclid_lip", 2, 40, (1, ROBOT.hocbf.max_obstacles)),
    ("wbc_cbf", 3, 40, (2, ROBOT.baselines.wbc_cbf.max_obstacles)),  # the WBC's rows: the map's only
])
def test_slot_sizes(name, n_agents, n_obs, want):
    assert controllers.get(name).slots.sizes(ROBOT, n_agents, n_obs) == want


def test_bad_declarations_are_refused():
    with pytest.raises(controllers.ControllerError, match="WBC extra"):
        controllers.ControllerSpec("x", help="", planner=print, wbc_extras=("teleport",))
    with pytest.raises(controllers.ControllerError, match="need a planner"):
        controllers.ControllerSpec("x", help="", slots=controllers.Slots(neighbours=True))
    with pytest.raises(controllers.ControllerError, match="already registered"):
        controllers.register(controllers.ControllerSpec("hocbf_dnmpc", help="another"))
    with pytest.raises(controllers.ControllerError, match="unknown controller"):
        controllers.unregister("teleport")


def test_a_controller_in_one_file_runs_an_episode(toy, tmp_path):
    from quadflock.agent.main import make_core
    from quadflock.ops.inprocess import plan_for, run_inprocess

    assert "toy_neighbours_only" in controllers.names()
    scn = load_scenario(CONFIG_DIR / "scenarios" / "consensus_on.yaml")
    scn = parse({**scn.model_dump(), "controller": "toy_neighbours_only", "duration_s": 0.6}, ScenarioConfig, "toy")
    core = make_core(1, scn, ROBOT, plan=plan_for(scn, ROBOT))
    assert (core.controller.planner.n_neighbours, core.controller.planner.n_obstacles) == (1, 0)
    assert core.controller.planner.nmpc.__class__.__name__ == "Nmpc" and toy.SPEC.wbc_extras == ()
    summary = run_inprocess(scn, ROBOT, tmp_path)
    assert summary["completed"] and not summary["collisions"], summary
    assert {a["controller"] for a in summary["agents"].values()} == {"toy_neighbours_only"}
    assert all(a["nmpc_solve_ms"]["count"] > 0 and not a["fell"] for a in summary["agents"].values()), summary
