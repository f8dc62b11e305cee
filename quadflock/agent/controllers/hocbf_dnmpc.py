"""``hocbf_dnmpc``: the paper's controller, the SRB NMPC with the HOCBF (eq. 8) on the
neighbours' OSDCP predictions and the perceived obstacles (eq. 14) and the LJ consensus cost
(eqs. 15-16)."""
from __future__ import annotations

from ...common.controllers import ControllerSpec, Slots, register
from .srb_nmpc import srb_nmpc

SPEC = register(ControllerSpec("hocbf_dnmpc", help="the paper's HOCBF-DNMPC", planner=srb_nmpc,
                               slots=Slots(neighbours=True, obstacles="nmpc")))
