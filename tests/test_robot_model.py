"""Robots as models (issue 14, item 5): a ``RobotModel`` is built from the robot config, the A1
is its first instance, and a second instance loaded from another robot file (the A1 URDF under
another name, tests/data/robots/a1_copy.yaml) builds and runs without the A1's files."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from quadflock.common import a1
from quadflock.common.config import CONFIG_DIR, ConfigError, ModelCfg, ScenarioConfig, load_robot, load_scenario, parse
from quadflock.common.robot_model import ModelError, RobotModel, robot_model

DATA = Path(__file__).resolve().parent / "data" / "robots"


@pytest.fixture(scope="module")
def copy_robot(tmp_path_factory):
    """The second robot's folder: its yaml and the A1 URDF copied beside it as a1_copy.urdf."""
    d = tmp_path_factory.mktemp("robot")
    shutil.copy(DATA / "a1_copy.yaml", d / "a1_copy.yaml")
    shutil.copy(a1.urdf_path(), d / "a1_copy.urdf")
    return d / "a1_copy.yaml"


def test_the_a1_is_the_first_instance():
    m = robot_model(load_robot("a1"))
    assert m is a1.A1 and m.name == "a1"
    assert (a1.JOINT_NAMES, a1.FOOT_FRAMES, a1.NQ, a1.NV) == (m.joint_names, m.foot_frames, 19, 18)
    assert a1.JOINT_NAMES[:3] == ("FL_hip_joint", "FL_thigh_joint", "FL_calf_joint") and a1.LEGS == ("FL", "FR", "RL", "RR")


def test_a_second_instance_from_its_own_file(copy_robot):
    robot = load_robot(copy_robot)
    m = robot_model(robot)
    assert m is not a1.A1 and m.name == "a1_copy"
    assert m.urdf_path() == copy_robot.parent.joinpath("a1_copy.urdf").resolve()  # relative to the yaml
    assert m.urdf_path() != a1.urdf_path()
    srb, ref = m.srb_params(robot), a1.srb_params(load_robot("a1"))
    assert srb.mass == ref.mass and np.array_equal(srb.inertia_body, ref.inertia_body)


def test_names_come_from_the_config():
    m = RobotModel.from_config(ModelCfg(legs=["LF", "RF", "LH", "RH"], joint_kinds=["haa", "hfe", "kfe"],
                                        joint_name_format="{leg}_{kind}", foot_frame_format="{leg}_FOOT"))
    assert m.joint_names[:3] == ("LF_haa", "LF_hfe", "LF_kfe") and m.foot_frames[3] == "RH_FOOT"
    with pytest.raises(ModelError, match="differ from the wire order"):
        m.load_pinocchio()  # the A1 URDF has other joint names: refused, not silently remapped


def test_a_missing_urdf_file_is_named(tmp_path):
    with pytest.raises(ModelError, match="nowhere.urdf"):
        RobotModel.from_config(ModelCfg(urdf_file=str(tmp_path / "nowhere.urdf"))).urdf_path()
    with pytest.raises(ConfigError, match="model.legs"):
        parse({**load_robot("a1").model_dump(), "model": {"legs": ["FL"]}}, type(load_robot("a1")), "r.yaml")


def test_the_second_instance_runs_an_episode(copy_robot, tmp_path):
    from quadflock.ops.inprocess import run_inprocess

    scn = load_scenario(CONFIG_DIR / "scenarios" / "walk_flat.yaml")
    scn = parse({**scn.model_dump(), "robot": str(copy_robot), "duration_s": 0.6}, ScenarioConfig, "copy")
    robot = load_robot(scn.robot)
    assert robot.model.name == "a1_copy"
    summary = run_inprocess(scn, robot, tmp_path)
    agent = summary["agents"]["1"]
    assert summary["completed"] and not agent["fell"] and agent["nmpc_solve_ms"]["count"] > 0, summary
    assert agent["min_trunk_height_m"] > 0.2, agent
