"""Issue 19's stress scenarios (quadflock/bench/stress.py): the verdict from a summary, and, in
the slow suite, each shipped scenario walked by the default config."""
from __future__ import annotations

import pytest

from quadflock.bench import stress
from quadflock.common.config import CONFIG_DIR, load_scenario


def _summary(rr=0.7, ro=0.9, fell=False, reached=True, collisions=()):
    return {"agents": {"1": {"reached": reached, "fell": fell}, "2": {"reached": True, "fell": False}},
            "min_robot_robot_distance_m": rr, "min_robot_obstacle_distance_m": ro,
            "collisions": [{"kind": k} for k in collisions], "sim_time_s": 12.0}


def test_verdict_passes_only_a_clean_arrival_that_kept_d_th():
    assert stress.verdict(_summary(), 0.6, 0.12)["passed"]
    assert stress.verdict(_summary(rr=0.551), 0.6, 0.12)["passed"]  # d_th - 0.05 is kept
    for bad, why in ((_summary(rr=0.54), "rr_kept"), (_summary(ro=0.66), "obstacle_kept"),
                     (_summary(fell=True), "fell"), (_summary(reached=False), "reached"),
                     (_summary(collisions=("robot-robot",)), "contacts")):
        row = stress.verdict(bad, 0.6, 0.12)
        assert not row["passed"], why
    # a shin on a block is walking, not a contact; point obstacles measure to the centre
    assert stress.verdict(_summary(collisions=("body-ground",)), 0.6, 0.12)["passed"]
    assert stress.verdict(_summary(ro=0.66), 0.6, 0.0)["passed"]


@pytest.mark.parametrize("name", stress.SCENARIOS)
def test_stress_scenarios_are_shipped_and_crowded(name):
    """Each is a team of at least two whose straight lines meet: some pair of start-goal segments
    comes within d_th of each other (the references alone would not keep the team apart)."""
    import numpy as np

    scn = load_scenario(CONFIG_DIR / "scenarios" / f"{name}.yaml")
    assert len(scn.agents) >= 2 and scn.controller == "hocbf_dnmpc"
    s = np.linspace(0.0, 1.0, 201)[:, None]
    lines = [np.asarray(a.start[:2]) + s * (np.asarray(a.goal) - np.asarray(a.start[:2])) for a in scn.agents]
    nearest = min(float(np.min(np.hypot(*(lines[i] - lines[j]).T)))
                  for i in range(len(lines)) for j in range(i + 1, len(lines)))
    assert nearest < 0.6


# every scenario passes since the acceleration bound's default (6 m/s^2 per axis; docs/notes/lateral.md)
KNOWN: dict[str, str] = {}


# slow: each is a whole team episode (22-40 simulated seconds of two to four robots)
@pytest.mark.slow
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=KNOWN[n])) if n in KNOWN
                                  else n for n in stress.SCENARIOS])
def test_stress_scenario_every_robot_reaches_clear_of_d_th(name):
    row = stress.run_one(name)
    assert row["passed"], row


def test_a_reports_list_of_runs_prints_one_row_per_figure_named_by_its_scenario():
    """bench stress's report (a list of per-scenario dicts) is flattened for the table item by item,
    each named by its scenario (or its index), not printed as one cell holding the list."""
    from quadflock.ops.bench import _flat

    report = {"runs": [{"scenario": "swap_circle", "passed": True, "min_robot_robot_m": 0.8639931},
                       {"passed": False}], "passed": 1, "of": 2}
    assert _flat(report) == [("runs.swap_circle.passed", "True"), ("runs.swap_circle.min_robot_robot_m", "0.864"),
                             ("runs.1.passed", "False"), ("passed", "1"), ("of", "2")]


def test_the_report_names_the_environment_it_ran_in(monkeypatch):
    """bench stress's report carries the revision, versions and CPU (ops/provenance.py) and their id,
    as an eval row does, so a stress folder says where its figures came from."""
    from quadflock.ops import provenance

    monkeypatch.setattr(stress, "run_one", lambda name, robot=None: {"scenario": name, "passed": True})
    report = stress.run(("swap_circle",))
    env = provenance.environment()
    assert report["environment"] == env and report["environment_id"] == provenance.environment_id(env)
    assert (report["passed"], report["of"]) == (1, 1)


def test_runs_a_field_does_not_name_apart_are_named_by_index():
    """bench nmpc's runs share a solver name across configurations: each is then named by its index,
    its solver kept among its rows, so no two rows of the table have one name."""
    from quadflock.ops.bench import _flat

    rows = _flat({"runs": [{"solver": "ipopt", "agents": 2}, {"solver": "ipopt", "agents": 4}]})
    assert rows == [("runs.0.solver", "ipopt"), ("runs.0.agents", "2"), ("runs.1.solver", "ipopt"),
                    ("runs.1.agents", "4")]
