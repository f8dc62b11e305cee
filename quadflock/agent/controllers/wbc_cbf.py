"""``wbc_cbf``: the paper's V-C baseline, the SRB NMPC without CBFs (consensus kept) and a
first-order CBF on COM distances as hard rows of the WBC QP
(``wbc_tasks.com_distance_cbf_rows``), one per neighbour and obstacle slot."""
from __future__ import annotations

from ...common.controllers import ControllerSpec, Slots, register


def consensus_nmpc(robot, srb, n_neighbours: int, n_obstacles: int):
    """The SRB NMPC with the LJ term on the neighbours and no HOCBF (the obstacle slots are the
    WBC's rows, not the NMPC's)."""
    from ..nmpc import Nmpc

    return Nmpc(robot, srb, n_neighbours=n_neighbours, n_obstacles=0, cbf=False)


SPEC = register(ControllerSpec("wbc_cbf", help="baseline: SRB NMPC without CBFs, a CBF in the WBC QP",
                               planner=consensus_nmpc, wbc_extras=("com_distance_cbf",),
                               slots=Slots(neighbours=True, obstacles="wbc", nmpc_team="consensus")))
