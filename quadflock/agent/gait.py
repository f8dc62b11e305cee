"""Gaits as contact schedules (paper V-A: trot, 180 ms steps).

A ``Gait`` is periodic: leg ``l`` is in stance while its phase
``frac(t / period + offset[l])`` is below ``duty``. The trot moves the diagonal pairs
FL+RR and FR+RL together; each pair's stance is one 180 ms step. Standing is the gait
with every leg always in stance. ``GaitScheduler`` switches between them at pair
boundaries, so a start or a stop never cuts a swing short.

Pure functions of time: the NMPC's horizon schedule (``schedule``) and the WBC's
per-leg phase (``leg_phase``) come from one source.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LEGS = ("FL", "FR", "RL", "RR")


@dataclass(frozen=True)
class Gait:
    name: str
    period_s: float
    duty: float  # fraction of the period in stance
    offsets: tuple[float, float, float, float]  # phase offset per leg, wire order

    @property
    def stance_s(self) -> float:
        return self.duty * self.period_s

    @property
    def swing_s(self) -> float:
        return (1.0 - self.duty) * self.period_s

    def phases(self, t: float) -> np.ndarray:
        """Gait phase of each leg in [0, 1): stance while below ``duty``."""
        # 1e-9: a leg exactly at a boundary has entered the next phase (float noise aside)
        return np.mod(t / self.period_s + np.asarray(self.offsets) + 1e-9, 1.0)

    def contact(self, t: float) -> np.ndarray:
        if self.duty >= 1.0:
            return np.ones(4, dtype=bool)
        return self.phases(t) < self.duty

    def leg_phase(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(in_stance (4,), progress in the current stance or swing in [0, 1) (4,), time left in it (4,))."""
        if self.duty >= 1.0:
            return np.ones(4, dtype=bool), np.zeros(4), np.full(4, np.inf)
        ph = self.phases(t)
        stance = ph < self.duty
        prog = np.where(stance, ph / self.duty, (ph - self.duty) / (1.0 - self.duty))
        left = np.where(stance, (self.duty - ph) * self.period_s, (1.0 - ph) * self.period_s)
        return stance, prog, left

    def schedule(self, t0: float, n: int, dt: float) -> np.ndarray:
        """(n, 4) contact flags at t0, t0 + dt, ... (the NMPC's E(t) pattern over its horizon)."""
        return np.array([self.contact(t0 + k * dt) for k in range(n)])


def trot(step_time_s: float) -> Gait:
    """Diagonal pairs FL+RR then FR+RL, each in stance for one step of ``step_time_s``."""
    return Gait("trot", 2.0 * step_time_s, 0.5, (0.0, 0.5, 0.5, 0.0))


STAND = Gait("stand", 1.0, 1.0, (0.0, 0.0, 0.0, 0.0))


class GaitScheduler:
    """Stand <-> trot with clean transitions.

    ``request(name, t)``: a start takes effect at once with the FL+RR pair lifting first
    (the trot's clock is re-anchored at the request); a stop waits for the next instant at
    which all four feet are down, i.e. the next step boundary.
    """

    def __init__(self, step_time_s: float):
        self.trot = trot(step_time_s)
        self.step_s = step_time_s
        self.active: Gait = STAND
        self._anchor = 0.0  # trot time origin
        self._stop_at: float | None = None

    def state(self) -> tuple[bool, float, float | None]:
        """(trotting, anchor, pending stop time): enough to mirror this scheduler elsewhere."""
        return self.active is self.trot, self._anchor, self._stop_at

    def set_state(self, state: tuple[bool, float, float | None]) -> None:
        trotting, self._anchor, self._stop_at = state
        self.active = self.trot if trotting else STAND

    def request(self, name: str, t: float) -> None:
        if name == "trot":
            self._stop_at = None
            if self.active is STAND:
                # anchor so that at t the FR+RL pair is mid-stance-start: FL+RR lifts first
                self._anchor = t - self.trot.period_s * self.trot.duty
                self.active = self.trot
        elif name == "stand":
            if self.active is self.trot and self._stop_at is None:
                k = np.ceil((t - self._anchor) / self.step_s - 1e-9)
                self._stop_at = self._anchor + k * self.step_s
        else:
            raise ValueError(f"gait: unknown gait {name!r} (expected 'trot' or 'stand')")

    def _gait_at(self, t: float) -> Gait:
        if self._stop_at is not None and t >= self._stop_at:
            return STAND
        return self.active

    def update(self, t: float) -> None:
        """Commit a pending stop once its time has come."""
        if self._stop_at is not None and t >= self._stop_at:
            self.active, self._stop_at = STAND, None

    def contact(self, t: float) -> np.ndarray:
        g = self._gait_at(t)
        return g.contact(t - self._anchor)

    def leg_phase(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        g = self._gait_at(t)
        stance, prog, left = g.leg_phase(t - self._anchor)
        if self._stop_at is not None and g is self.trot:  # a stance ending in a stop lasts until it
            left = np.where(stance, np.minimum(left, np.maximum(self._stop_at - t, 0.0)), left)
        return stance, prog, left

    def schedule(self, t0: float, n: int, dt: float) -> np.ndarray:
        return np.array([self.contact(t0 + k * dt) for k in range(n)])
