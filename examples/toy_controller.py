"""A controller in one file: the SRB NMPC with the HOCBF on the neighbours only (no obstacle
slots), registered under ``toy_neighbours_only``.

Importing this module registers it; a scenario may then say ``controller: toy_neighbours_only``
(in this process: ``tests/test_registry.py`` runs it in-process). To ship a controller with a
package instead, expose its module as a ``quadflock.controllers`` entry point.
"""
from __future__ import annotations

from quadflock.common.controllers import ControllerSpec, Slots, register


def neighbours_only_nmpc(robot, srb, n_neighbours: int, n_obstacles: int):
    """The SRB NMPC (eqs. 11-14) with its HOCBF slots on the neighbours; ``n_obstacles`` is 0 by
    the slots declared below."""
    from quadflock.agent.nmpc import Nmpc

    return Nmpc(robot, srb, n_neighbours=n_neighbours, n_obstacles=n_obstacles)


SPEC = register(ControllerSpec("toy_neighbours_only", help="example: HOCBF on neighbours, none on obstacles",
                               planner=neighbours_only_nmpc, slots=Slots(neighbours=True, obstacles="none")))
