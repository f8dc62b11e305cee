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
        stance, prog, left = self.leg_phase_lists(t)
        return np.array(stance), np.array(prog), np.array(left)

    def leg_phase_lists(self, t: float) -> tuple[list[bool], list[float], list[float]]:
        """``leg_phase`` as Python lists, on floats (the 1 kHz path): per leg the same IEEE
        operations as ``phases`` (t / period + offset + 1e-9, mod 1: Python's % and numpy's mod
        agree, both fmod then the divisor's sign) and the arm of each ``np.where`` it selects."""
        if self.duty >= 1.0:
            return [True] * 4, [0.0] * 4, [np.inf] * 4
        duty, period = self.duty, self.period_s
        x = t / period
        swing = 1.0 - duty
        stance, prog, left = [], [], []
        for off in self.offsets:
            ph = (x + off + 1e-9) % 1.0
            if ph < duty:
                stance.append(True)
                prog.append(ph / duty)
                left.append((duty - ph) * period)
            else:
                stance.append(False)
                prog.append((ph - duty) / swing)
                left.append((1.0 - ph) * period)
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

    def pause(self, dt: float) -> None:
        """Hold the trot's clock for ``dt`` (its anchor, and a pending stop, move on by ``dt``):
        every leg's phase at t is then the one it had at t - dt. Standing: nothing to hold."""
        if self.active is self.trot:
            self._anchor += dt
            if self._stop_at is not None:
                self._stop_at += dt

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

    def stance_progress(self, t: float) -> tuple[list[bool], list[float]]:
        """``leg_phase``'s (in_stance, progress) as Python lists (the WBC's 1 kHz path; the time
        left, which it does not read, is not made)."""
        stance, prog, _ = self._gait_at(t).leg_phase_lists(t - self._anchor)
        return stance, prog

    def schedule(self, t0: float, n: int, dt: float) -> np.ndarray:
        return np.array([self.contact(t0 + k * dt) for k in range(n)])


# --------------------------------------------------------------------------- blind: touch-down by contact
# ours (the paper's robots are blind; it gives no numbers): a swing foot pressed by more than
# TOUCHDOWN_FORCE_N after EARLY_TOUCHDOWN_FRAC of its swing has landed early; a stance foot
# that has not yet pressed that hard is late. (No config field yet: #17 item 3.)
TOUCHDOWN_FORCE_N = 5.0
EARLY_TOUCHDOWN_FRAC = 0.5


def touching(foot_contact, foot_force=None, threshold_n: float = TOUCHDOWN_FORCE_N) -> np.ndarray:
    """(4,) bool: the feet pressed by more than ``threshold_n`` (LowState.foot_force), or, with
    no force given, LowState.foot_contact (the sim's > 1 N)."""
    if foot_force is None:
        return np.asarray(foot_contact, dtype=bool).copy()
    return np.asarray(foot_force, dtype=float) > threshold_n


# ours (blind): a late foot this far above its descending reference is held up by something
# (a block's edge under its calf, which no foot sensor feels): it is down. Measured on
# walk_rough blind: a foot stalled 1 cm under its planned touch-down, 4 cm above the ground.
BLOCKED_M = 0.01


def blocked(late, feet_z, ref_z, margin_m: float = BLOCKED_M) -> np.ndarray:
    """(4,) bool: the ``late`` legs whose foot (``feet_z`` (4, 3) or (4,)) stands more than
    ``margin_m`` above its reference of the last tick (``ref_z``, same shape): a proprioceptive
    touch-down (the leg cannot extend further)."""
    fz, rz = np.asarray(feet_z, float), np.asarray(ref_z, float)
    if fz.ndim == 2:
        fz, rz = fz[:, 2], rz[:, 2]
    return np.asarray(late, dtype=bool) & (fz - rz > margin_m)


# ours (blind): a pressed swing foot this far from its reference horizontally, or this far below
# it, is stubbed against a step's side, not landed (intersect blind: FL jammed at 4 cm, its
# reference 12 cm, 310 N, read as an early touch-down, and the trunk pitched over). The planner,
# without the swing reference, measures to the foothold with STUB_FOOTHOLD_M (a press more than
# 5 cm short of it, e.g. before ~60% of a 17 cm swing, is not yet a touch-down for the NMPC).
# 3 cm each was too tight: on intersect blind a foot lagging the blind swing's fast rise while still
# loaded read as a stub, retracted to 16 cm, and robot 1 fell at 4.86 s
STUB_XY_M = 0.04
STUB_Z_M = 0.05
STUB_FOOTHOLD_M = 0.05


def stubbed(swing, touch, feet, ref, xy_m: float = STUB_XY_M, z_m: float = STUB_Z_M) -> np.ndarray:
    """(4,) bool: the ``swing`` legs ``touch``ing while their foot (``feet`` (4, 3)) is more than
    ``xy_m`` from ``ref`` (4, 3) horizontally or more than ``z_m`` below it: held by a step's
    side (blind; not a touch-down, the swing retracts)."""
    f, r = np.asarray(feet, float), np.asarray(ref, float)
    gap_xy = np.hypot(f[:, 0] - r[:, 0], f[:, 1] - r[:, 1])
    off = (gap_xy > xy_m) | (r[:, 2] - f[:, 2] > z_m)
    return np.asarray(swing, dtype=bool) & np.asarray(touch, dtype=bool) & off


def touchdown_step(down, stance, progress, touch, early_frac: float = EARLY_TOUCHDOWN_FRAC,
                   hold_frac: float = 0.0) -> np.ndarray:
    """The legs on the ground by contact (4,) bool, one update (blind locomotion). A scheduled
    swing leg before ``early_frac`` of its swing is up (lift-off by the schedule); after it, it
    is down once it touches (an early touch-down) and stays down; a scheduled stance leg is down
    once it touches (a late one waits for contact) and stays down until its swing.

    ``hold_frac`` (``gait.support_hold_frac``, ours): while a scheduled stance leg is late, a
    leg whose swing has begun less than ``hold_frac`` of its swing ago and that was down and
    still touches stays down (it keeps supporting the trunk: a late touch-down must not leave
    it with no foot on the ground); it lifts once no stance leg is late."""
    down = np.asarray(down, dtype=bool)
    stance = np.asarray(stance, dtype=bool)
    touch = np.asarray(touch, dtype=bool)
    progress = np.asarray(progress, float)
    latch = down | touch
    out = np.where(stance, latch, (progress >= early_frac) & latch)
    if hold_frac > 0.0 and (stance & ~out).any():
        out |= ~stance & down & touch & (progress < hold_frac)
    return out


class TouchDown:
    """Each leg's touch-down by contact (blind): ``down`` (4,) bool, all four at the start
    (a robot starts standing), and ``since`` (4,) the time its scheduled stance began (for a
    late foot's extension). ``hold_frac``: ``touchdown_step``'s support hold (0: none)."""

    def __init__(self, early_frac: float = EARLY_TOUCHDOWN_FRAC, hold_frac: float = 0.0):
        self.early_frac = float(early_frac)
        self.hold_frac = float(hold_frac)
        self.down = np.ones(4, dtype=bool)
        self.since = np.zeros(4)
        self._stance = np.ones(4, dtype=bool)
        self._early = np.zeros(4, dtype=bool)

    def update(self, t: float, stance, progress, touch) -> np.ndarray:
        """``down`` after this tick's schedule (``GaitScheduler.leg_phase``) and contact."""
        stance = np.asarray(stance, dtype=bool)
        self.since[stance & ~self._stance] = t
        self._stance[:] = stance
        self.down[:] = touchdown_step(self.down, stance, progress, touch, self.early_frac, self.hold_frac)
        self._early[:] = np.asarray(progress, float) >= self.early_frac
        return self.down

    def late(self) -> np.ndarray:
        """(4,) bool: scheduled stance, not yet touched down."""
        return self._stance & ~self.down

    def held(self) -> np.ndarray:
        """(4,) bool: scheduled swing, still down early in the swing (the support hold)."""
        return ~self._stance & self.down & ~self._early

    def support(self) -> np.ndarray:
        """The WBC's stance set: the legs down; the schedule's when none is (never an empty set)."""
        return self.down.copy() if self.down.any() else self._stance.copy()


def measured_schedule(contacts, stance_now, down, held=None) -> tuple[np.ndarray, np.ndarray]:
    """The NMPC's contact schedule (N, 4) following the measured contact (blind), as two
    schedules: ``feet`` (where each leg stands over the horizon: an early leg is in contact
    from knot 0 on, where it stands, until and through its scheduled stance) and ``force``
    (which legs may push: ``feet``, and a late leg, scheduled stance but not down, carries no
    force at knot 0). ``held`` (4,) bool (``TouchDown.held``): legs kept down by the support
    hold, in contact at knot 0 only (they lift once the late legs are down)."""
    c = np.array(contacts, dtype=bool)
    stance_now, down = np.asarray(stance_now, bool), np.asarray(down, bool)
    held = np.zeros(4, dtype=bool) if held is None else np.asarray(held, bool)
    for leg in np.flatnonzero(down & ~stance_now & ~held):
        k = int(np.argmax(c[:, leg])) if c[:, leg].any() else len(c)
        c[:k, leg] = True
    c[0, held] = True
    force = c.copy()
    force[0, stance_now & ~down] = False
    return c, force
