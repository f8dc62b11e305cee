"""Team slots (ours; the paper sums over every neighbour and obstacle, eqs. 6 and 16): which
neighbours and obstacles a controller's fixed-size problem takes this step.

One rule for the SRB NMPC, the ``euclid_lip`` baseline, the ``wbc_cbf`` baseline's CBF points and
the consensus cost a plan is reported with:

- range cut: a neighbour is kept when its predicted COM comes within a range at some knot of the
  horizon (``approach_sq``), an obstacle when its surface is within a range of the robot
  (``surface_distance``); ``None`` keeps all;
- nearest first: the kept fill the slots in order of that distance (ties: input order);
- masks and parking: an unused slot is masked (active 0) and its position parked where the
  caller says (the NMPC far away, the LIP at the robot), so the problem's size is fixed by the
  slots, never by the map.

``pick`` returns the chosen indices; the callers lay them out for their solver.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PARK_M = 1.0e3  # the NMPC's unused slots sit this far (x and y) from the robot


@dataclass(frozen=True)
class Pick:
    """The slots' choice: ``idx`` (used,) indices into the candidates, nearest first when sorted;
    ``dropped`` the candidates in range without a slot."""

    idx: np.ndarray
    dropped: int

    @property
    def used(self) -> int:
        return len(self.idx)


def approach_sq(pred: np.ndarray, p0: np.ndarray) -> np.ndarray:
    """Squared nearest approach of each neighbour's predicted COM xy (K+1, M, 2) to p0 (2,) over
    the knots: (M,)."""
    e = pred - p0
    return (e * e).sum(axis=2).min(axis=0)


def surface_distance(obs: np.ndarray, p0: np.ndarray, hypot: bool = True) -> np.ndarray:
    """Distance from p0 (2,) to each obstacle's surface, obs (M, 3) x y r: (M,). ``hypot`` False
    takes sqrt(dx^2 + dy^2) (the NMPC's rounding; np.hypot may differ in the last bit)."""
    e = obs[:, :2] - p0
    d = np.hypot(*e.T) if hypot else np.sqrt((e * e).sum(axis=1))
    return d - obs[:, 2]


def pick(dist: np.ndarray, limit: float | None, n_slots: int, sort_all: bool = True) -> Pick:
    """The candidates with ``dist <= limit`` (all when ``limit`` is None), nearest first, into
    ``n_slots``. ``sort_all`` False sorts only when there are more in range than slots (the
    candidates then keep their input order, as the SRB NMPC's parameters always have)."""
    near = np.flatnonzero(dist <= limit) if limit is not None else np.arange(len(dist))
    if sort_all or len(near) > n_slots:
        near = near[np.argsort(dist[near], kind="stable")]
    return Pick(near[:n_slots], max(len(near) - n_slots, 0))


def as_obstacles(obstacles) -> np.ndarray:
    """Obstacles (M, 2) xy or (M, 3) xy + radius as (M, 3) (radius 0 where none is given)."""
    o = np.asarray(obstacles, dtype=float)
    if o.shape[1] == 3:
        return o
    return np.concatenate([o, np.zeros((len(o), 1))], axis=1)


def extrapolate(p_last: np.ndarray, v: np.ndarray, steps: np.ndarray, dt: float = 1.0) -> np.ndarray:
    """Constant-velocity continuation (OSDCP beyond a plan's horizon): p_last + steps v dt, for
    ``steps`` (n,) and p_last, v of one shape S: (n,) + S. ``v`` per ``dt`` (per knot when dt = 1)."""
    return p_last + np.multiply.outer(steps, v) * dt


def resample(pred: np.ndarray, n: int) -> np.ndarray:
    """Predictions (K+1, M, 2) on n+1 knots: cut, or continued at the last predicted velocity
    (the last two knots' difference)."""
    if pred.shape[0] < n + 1:
        v = pred[-1] - pred[-2] if pred.shape[0] > 1 else np.zeros_like(pred[-1])
        extra = extrapolate(pred[-1], v, np.arange(1, n + 2 - pred.shape[0]))
        pred = np.concatenate([pred, extra])
    return pred[:n + 1]
