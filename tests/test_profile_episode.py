"""``quadflock bench episode``: a profile's functions charged to components."""
from __future__ import annotations

import pytest

from quadflock.ops.profile_episode import COMPONENTS, charge, component_of, profile_episode


def test_component_of_paths_and_builtins():
    assert component_of("/x/site-packages/mujoco/__init__.py", "f") == "physics"
    assert component_of("~", "<built-in method mujoco._functions.mj_step>") == "physics"
    assert component_of("/r/quadflock/simhost/recorder.py", "write") == "recorder"
    assert component_of("/r/quadflock/agent/nmpc.py", "solve") == "nmpc"
    assert component_of("~", "<built-in method casadi._casadi.Function_call>") == "nmpc"
    assert component_of("/r/quadflock/agent/wbc_tasks.py", "rows") == "wbc"
    assert component_of("/x/rosbags/typesys/store.py", "serialize_cdr") == "transport"
    assert component_of("/usr/lib/python3.11/pathlib.py", "parse_parts") == "other"


def test_helpers_are_charged_to_their_callers_in_proportion():
    nmpc, wbc = ("/q/agent/nmpc.py", 1, "solve"), ("/q/agent/wbc.py", 1, "step")
    helper, deeper = ("~", 0, "<method 'dot' of 'numpy.ndarray' objects>"), ("/lib/pathlib.py", 5, "p")
    root = ("/lib/runpy.py", 1, "main")
    stats = {
        nmpc: (1, 1, 1.0, 4.0, {}), wbc: (1, 1, 1.0, 2.0, {}),
        # 3 s of the helper under the NMPC, 1 s under the WBC
        helper: (4, 4, 4.0, 4.0, {nmpc: (3, 3, 3.0, 3.0), wbc: (1, 1, 1.0, 1.0)}),
        deeper: (1, 1, 1.0, 1.0, {helper: (1, 1, 1.0, 1.0)}),  # the helper's helper: where the helper goes
        root: (1, 1, 0.5, 8.0, {}),
    }
    assert charge(stats, nmpc) == {"nmpc": 1.0}
    assert charge(stats, helper) == pytest.approx({"nmpc": 0.75, "wbc": 0.25})
    assert charge(stats, deeper) == pytest.approx({"nmpc": 0.75, "wbc": 0.25})
    assert charge(stats, root) == {"other": 1.0}  # nothing calls it
    # a cycle of helpers ends in other instead of recursing forever
    a, b = ("/lib/a.py", 1, "a"), ("/lib/b.py", 1, "b")
    cyc = {a: (1, 1, 1.0, 1.0, {b: (1, 1, 1.0, 1.0)}), b: (1, 1, 1.0, 1.0, {a: (1, 1, 1.0, 1.0)})}
    assert charge(cyc, a) == {"other": 1.0}


def test_a_short_episode_profile_splits_its_time():
    rep = profile_episode(3, agents=1, obstacles=0, distance=1.0)
    assert rep["success"]
    comps = rep["components"]
    assert set(comps) == set(COMPONENTS)
    assert sum(c["s"] for c in comps.values()) == pytest.approx(rep["profiled_s"], rel=1e-9)
    assert sum(c["share"] for c in comps.values()) == pytest.approx(1.0)
    for c in ("physics", "wbc", "nmpc", "transport", "planner"):
        assert comps[c]["s"] > 0.0, c
    assert comps["recorder"]["s"] == 0.0  # not recording
    assert comps["other"]["share"] < 0.2  # helpers go to their callers


def test_a_world_that_cannot_be_generated_is_one_line(monkeypatch):
    from typer.testing import CliRunner

    import quadflock.ops.profile_episode as pe
    from quadflock.ops.cli import app
    from quadflock.ops.scenario_gen import GenerationError

    def nowhere(*_a, **_k):
        raise GenerationError("seed 3: no reachable world in 20 draws (last: goal blocked)\nmore")

    monkeypatch.setattr(pe, "profile_episode", nowhere)
    res = CliRunner().invoke(app, ["bench", "episode", "--seed", "3"])
    assert res.exit_code == 2 and res.exception is None or isinstance(res.exception, SystemExit), res.output
    assert res.output.strip().splitlines() == ["quadflock: seed 3: no reachable world in 20 draws (last: goal blocked)"]
