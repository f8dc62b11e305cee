"""The per-robot NMPC of paper eq. 14 on the SRB model (eq. 11), built once, solved many times,
as problem + solver + data (after Crocoddyl and acados):

- ``problem.SrbOcp``: the pure description (stages, named constraints ``dynamics``,
  ``friction_cone/<leg>``, ``hocbf/<slot|min>``, the eq. 15 cost with the LJ term of eq. 16,
  the team slots);
- ``ipopt.IpoptSolver`` (the paper's, Sec. V-A) and ``rti_hpipm.RtiHpipmSolver`` (one SQP
  real-time iteration, HPIPM): one protocol, ``create_data()`` and ``solve(data, ...)``;
- ``data.NmpcData``: one agent's warm start, multipliers and counters;
- ``facade.Nmpc``: the three together, the planners' interface.

The design and its measurements: docs/notes/nmpc.md.
"""
from .data import FALLBACK, MAX_ITER, OK, NmpcData, NmpcResult, PlanEvaluation, RawSolution
from .facade import ACCEPT_VIOLATION_N, BACKENDS, SOLVERS, Nmpc
from .problem import FORMULATIONS, H_PARKED, PARK_M, SrbOcp, cost_weights
from .rti_hpipm import PSI2_ROW_SCALE
from ...common.contact import FrictionCone

_H_PARKED = H_PARKED  # the name the tests and benches knew


def force_bounds(contacts, mu: float, fz_max: float):
    """Box bounds (lb, ub) (n, 12) on the GRFs for a contact schedule (n, 4) (``FrictionCone.bounds``)."""
    return FrictionCone("box", mu, fz_max).bounds(contacts)


def force_violation(u, contacts, mu: float, fz_max: float, friction: str = "box") -> dict:
    """Worst violations (N, >= 0) of a GRF plan (``FrictionCone.violation`` of shape ``friction``)."""
    return FrictionCone(friction, mu, fz_max).violation(u, contacts)


__all__ = ["OK", "MAX_ITER", "FALLBACK", "NmpcResult", "PlanEvaluation", "NmpcData", "RawSolution", "Nmpc", "SOLVERS", "BACKENDS",
           "ACCEPT_VIOLATION_N", "FORMULATIONS", "H_PARKED", "PARK_M", "PSI2_ROW_SCALE", "SrbOcp", "cost_weights",
           "force_bounds", "force_violation"]
