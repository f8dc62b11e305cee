"""``srb_nmpc``: the SRB NMPC over the WBC (paper eqs. 11-14) with no team slots, so no
collision terms and no consensus."""
from __future__ import annotations

from ...common.controllers import ControllerSpec, register


def srb_nmpc(robot, srb, n_neighbours: int, n_obstacles: int):
    """The SRB NMPC (``agent/nmpc.py``); with slots, its HOCBF and LJ terms (eqs. 8, 14-16)."""
    from ..nmpc import Nmpc

    return Nmpc(robot, srb, n_neighbours=n_neighbours, n_obstacles=n_obstacles)


SPEC = register(ControllerSpec("srb_nmpc", help="the SRB NMPC over the WBC, no team terms", planner=srb_nmpc))
