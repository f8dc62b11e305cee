"""The one-step-delay communication protocol (OSDCP, paper Sec. III).

Every agent publishes its optimal (x*, u*) at every NMPC step t on ``agent/<i>/plan``; at
step t agent i estimates neighbour j's predicted COMs over its horizon from the plan j
stamped t-1, shifted by one step: x_hat^j_{t+k|t} = x^{j,*}_{t+k|t-1} (the paper's
approximation). Picked by stamp, never "whatever arrived".

When the plan stamped t-1 is missing, the newest older one (stamp s) is used, shifted by
t - s steps and extrapolated beyond its horizon at its last predicted velocity; the
estimate's ``age`` (steps beyond the one-step delay) is reported and the safety margin
grows with it (``margin_per_s`` times the age in seconds) — a stale plan is trusted less.
A neighbour whose liveliness token is gone keeps its last plan's position, held (no
further extrapolation: a dead robot's motors are damped). A neighbour that never
published is not an obstacle: it is simply absent.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np

from .slots import extrapolate

KEEP = 8  # plans kept per neighbour
DEAD_EXTRAPOLATION_S = 0.2  # a vanished neighbour's last plan is followed this far, then held


@dataclass
class NeighbourEstimate:
    agent_id: int
    xy: np.ndarray  # (N+1, 2) predicted COM xy at t, t+1, ..., t+N
    age_steps: int  # 0: the plan stamped t-1 (the protocol's own delay); more: stale
    alive: bool
    margin_m: float  # extra safety distance for this neighbour
    yaw: float = float("nan")  # its trunk yaw at xy[0] (the plan's Theta_z at the shifted knot; nan: not known)


@dataclass
class _Neighbour:
    plans: dict[int, tuple[np.ndarray, float]] = field(default_factory=dict)  # step -> (x (N+1, 12), ts)
    alive: bool = True
    withheld: set[int] = field(default_factory=set)  # steps a fault injector dropped or is delaying


class PlanBuffer:
    """Neighbours' plans by stamp. ``offer`` on transport threads; ``estimate`` on the NMPC's."""

    def __init__(self, own_id: int, horizon: int, ts: float, margin_per_s: float = 0.5):
        self.own_id = own_id
        self.N, self.ts = horizon, ts
        self.margin_per_s = margin_per_s
        self._nb: dict[int, _Neighbour] = {}
        self.cond = threading.Condition()

    def offer(self, agent_id: int, step: int, x: np.ndarray, ts: float) -> None:
        if agent_id == self.own_id:
            return
        with self.cond:
            nb = self._nb.setdefault(agent_id, _Neighbour())
            nb.plans[step] = (x, ts)
            if len(nb.plans) > KEEP:
                for s in sorted(nb.plans)[:-KEEP]:
                    del nb.plans[s]
            self.cond.notify_all()

    def set_alive(self, agent_id: int, alive: bool) -> None:
        if agent_id == self.own_id:
            return
        with self.cond:
            nb = self._nb.setdefault(agent_id, _Neighbour())
            nb.alive = alive
            self.cond.notify_all()

    def withhold(self, agent_id: int, step: int) -> None:
        """A fault injector (common/faults.py) dropped or delayed ``agent_id``'s plan ``step``:
        a lockstep ``wait_for`` does not wait for it (it would only wait out its timeout in
        wall time, and a chaos run would depend on the machine's speed)."""
        if agent_id == self.own_id:
            return
        with self.cond:
            nb = self._nb.setdefault(agent_id, _Neighbour())
            nb.withheld.add(step)
            if len(nb.withheld) > 4 * KEEP:
                for s in sorted(nb.withheld)[:-4 * KEEP]:
                    nb.withheld.discard(s)
            self.cond.notify_all()

    def known(self) -> list[int]:
        with self.cond:
            return sorted(i for i, nb in self._nb.items() if nb.plans)

    def wait_for(self, step: int, ids: list[int], timeout_s: float) -> list[int]:
        """Lockstep: wait until every live neighbour in ``ids`` has published ``step``; return the late."""
        import time

        deadline = time.monotonic() + timeout_s
        with self.cond:
            while True:
                late = [i for i in ids if self._nb.get(i) is not None and self._nb[i].alive
                        and step not in self._nb[i].plans and step not in self._nb[i].withheld]
                left = deadline - time.monotonic()
                if not late or left <= 0:
                    return late
                self.cond.wait(left)

    def estimate(self, step: int) -> list[NeighbourEstimate]:
        """Every neighbour that ever published, estimated for NMPC step ``step`` (uses stamp step-1)."""
        out = []
        with self.cond:
            items = [(i, nb.alive, dict(nb.plans)) for i, nb in sorted(self._nb.items()) if nb.plans]
        for i, alive, plans in items:
            usable = [s for s in plans if s <= step - 1]
            if not usable:
                continue
            s = max(usable)
            x, ts = plans[s]
            age = step - s - 1  # steps beyond the protocol's own one-step delay
            shift = step - s
            if not alive:  # gone: extrapolated at most DEAD_EXTRAPOLATION_S past its last plan, then held
                shift = min(shift, 1 + int(round(DEAD_EXTRAPOLATION_S / ts)))
            xy = shifted_xy(x, shift, self.N, ts, held=not alive)
            # the margin grows with the time the estimate is extrapolated over (a held one stops growing)
            yaw = float(x[min(shift, x.shape[0] - 1), 8]) if x.shape[1] > 8 else float("nan")
            out.append(NeighbourEstimate(i, xy, age, alive, self.margin_per_s * (shift - 1) * ts, yaw))
        return out


def shifted_xy(x: np.ndarray, shift: int, n: int, ts: float, held: bool = False) -> np.ndarray:
    """(n+1, 2) COM xy of plan ``x`` (M+1, 12, knots ``ts`` apart) advanced by ``shift`` steps: its own
    predictions where it has them, then constant velocity (its last predicted one) — or,
    ``held``, its first shifted position held over the whole horizon."""
    m = x.shape[0] - 1
    k = shift + np.arange(n + 1)
    xy = np.empty((n + 1, 2))
    inside = k <= m
    xy[inside] = x[k[inside], 0:2]
    if (~inside).any():
        xy[~inside] = extrapolate(x[m, 0:2], x[m, 3:5], k[~inside] - m, ts)
    if held:
        xy[:] = xy[0]
    return xy

