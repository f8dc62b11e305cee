"""The agent's 1 kHz fast paths (issue 18 item 2) against the straightforward array forms they
replaced, bit for bit on random inputs: each reference below is the code as it was."""
from __future__ import annotations

import numpy as np
import pytest

from quadflock.agent import gait as G
from quadflock.agent.swing import SwingLegs, min_jerk, swing_point


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


# --------------------------------------------------------------------------- swing
def _swing_point_ref(p0, p1, apex_height, duration, s):
    p0 = np.asarray(p0, dtype=float)
    p1 = np.asarray(p1, dtype=float)
    s = min(max(float(s), 0.0), 1.0)
    inv_t = 1.0 / duration
    m, dm, ddm = min_jerk(s)
    d = p1 - p0
    pos = p0 + m * d
    vel = (dm * inv_t) * d
    acc = (ddm * inv_t * inv_t) * d
    apex = max(p0[2], p1[2]) + apex_height
    if s <= 0.5:
        za, zb, u = p0[2], apex, 2.0 * s
    else:
        za, zb, u = apex, p1[2], 2.0 * s - 1.0
    mz, dmz, ddmz = min_jerk(u)
    dz = zb - za
    pos[2] = za + mz * dz
    vel[2] = dmz * 2.0 * inv_t * dz
    acc[2] = ddmz * 4.0 * inv_t * inv_t * dz
    return pos, vel, acc


class _SwingLegsRef:
    def __init__(self, apex_height, swing_s):
        self.apex, self.swing_s = float(apex_height), float(swing_s)
        self.extra = np.zeros(4)
        self.lift_off = np.zeros((4, 3))
        self.target = np.zeros((4, 3))
        self._was_stance = np.ones(4, dtype=bool)
        self.pos, self.vel, self.acc = np.zeros((4, 3)), np.zeros((4, 3)), np.zeros((4, 3))

    def update(self, in_stance, progress, feet_now, footholds):
        for i in range(4):
            if in_stance[i]:
                self.pos[i] = feet_now[i]
                self.vel[i] = 0.0
                self.acc[i] = 0.0
            else:
                if self._was_stance[i]:
                    self.lift_off[i] = feet_now[i]
                    self.extra[i] = 0.0
                self.target[i] = footholds[i]
                self.pos[i], self.vel[i], self.acc[i] = _swing_point_ref(
                    self.lift_off[i], footholds[i], self.apex + self.extra[i], self.swing_s, progress[i])
            self._was_stance[i] = bool(in_stance[i])
        return self.pos, self.vel, self.acc


def test_swing_point_is_the_array_form_bit_for_bit():
    rng = np.random.default_rng(1)
    for _ in range(2000):
        p0, p1 = rng.normal(size=3) * rng.choice([1e-3, 1.0, 1e3]), rng.normal(size=3)
        s = rng.uniform(-0.3, 1.3) if rng.random() < 0.9 else rng.choice([0.0, 0.5, 1.0])
        apex, dur = rng.uniform(0.0, 0.2), rng.uniform(0.05, 0.5)
        for a, b in zip(swing_point(p0, p1, apex, dur, s), _swing_point_ref(p0, p1, apex, dur, s)):
            assert _same(a, b)


def test_swing_legs_update_is_the_array_form_bit_for_bit():
    rng = np.random.default_rng(2)
    new, ref = SwingLegs(0.08, 0.18), _SwingLegsRef(0.08, 0.18)
    stance = np.ones(4, dtype=bool)
    for k in range(3000):
        if rng.random() < 0.1:
            stance = rng.random(4) < 0.5
        if rng.random() < 0.05:
            lift = rng.random(4) < 0.5
            new.extra[lift] = 0.06
            ref.extra[lift] = 0.06
        prog, feet, holds = rng.uniform(0, 1, 4), rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
        as_lists = k % 2 == 0  # the controller hands lists (GaitScheduler.stance_progress); others arrays
        out = new.update(stance.tolist() if as_lists else stance, prog.tolist() if as_lists else prog, feet, holds)
        for a, b in zip(out, ref.update(stance, prog, feet, holds)):
            assert _same(a, b)
        for name in ("lift_off", "target", "extra", "_was_stance"):
            assert _same(getattr(new, name), getattr(ref, name))


# --------------------------------------------------------------------------- gait
def _leg_phase_ref(g: G.Gait, t):
    if g.duty >= 1.0:
        return np.ones(4, dtype=bool), np.zeros(4), np.full(4, np.inf)
    with np.errstate(invalid="ignore"):
        ph = np.mod(t / g.period_s + np.asarray(g.offsets) + 1e-9, 1.0)
    stance = ph < g.duty
    prog = np.where(stance, ph / g.duty, (ph - g.duty) / (1.0 - g.duty))
    left = np.where(stance, (g.duty - ph) * g.period_s, (1.0 - ph) * g.period_s)
    return stance, prog, left


@pytest.mark.parametrize("gait", [G.trot(0.18), G.trot(0.2), G.STAND, G.Gait("odd", 0.37, 0.62, (0.0, 0.25, 0.7, 0.999))])
def test_leg_phase_is_the_array_form_bit_for_bit(gait):
    rng = np.random.default_rng(3)
    ts = np.concatenate([rng.uniform(-5, 50, 3000), np.arange(0, 3, 1e-3), np.arange(-1, 1, 0.09),
                         [0.0, -0.0, 0.18, 0.36, 1e6 + 0.18, np.nan, np.inf]])
    for t in ts:
        t = float(t)
        for a, b in zip(gait.leg_phase(t), _leg_phase_ref(gait, t)):
            assert _same(a, b) or (np.isnan(a).all() and np.isnan(b).all())


def test_stance_progress_is_leg_phase():
    s = G.GaitScheduler(0.18)
    s.request("trot", 0.3)
    for k in range(2000):
        t = 0.3 + k * 1e-3
        if k == 1200:
            s.request("stand", t)
        st, pr = s.stance_progress(t)
        a, b, _ = s.leg_phase(t)
        assert _same(np.array(st), a) and _same(np.array(pr), b)
        s.update(t)
