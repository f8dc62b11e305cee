"""``euclid_lip``: the paper's V-C baseline, a DNMPC on the LIP with Euclidean distance
constraints on the neighbours and obstacles (``agent/lip_nmpc.py``)."""
from __future__ import annotations

from ...common.controllers import ControllerSpec, Slots, register


def lip_nmpc(robot, srb, n_neighbours: int, n_obstacles: int):
    from ..lip_nmpc import LipNmpc

    return LipNmpc(robot, srb, n_neighbours=n_neighbours, n_obstacles=n_obstacles)


SPEC = register(ControllerSpec("euclid_lip", help="baseline: LIP DNMPC with distance constraints", planner=lip_nmpc,
                               slots=Slots(neighbours=True, obstacles="nmpc")))
