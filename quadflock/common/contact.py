"""The contact model: one friction cone (paper eq. 14's FC, ``u in FC``) for the NMPC and the WBC.

A stance foot's ground reaction force f = (f_x, f_y, f_z) (world frame, on the robot) is
admissible when 0 <= f_z <= fz_max and its tangential part is inside the cone of ``mu``, of
one of three shapes:

- ``cone``:    sqrt(f_x^2 + f_y^2) <= mu f_z (Coulomb's circular cone, the paper's FC; the NMPC
  only: one smooth row per leg, exact in IPOPT, linearised each step by the RTI);
- ``box``:     |f_x| <= mu f_z and |f_y| <= mu f_z (the usual linearised FC, around the circle:
  its corners ask the ground for sqrt(2) mu f_z on the diagonals);
- ``diamond``: |f_x| + |f_y| <= mu f_z (MuJoCo's pyramidal cone, inside the circle).

A swing foot's force is 0. ``FrictionCone`` gives the same cone as CasADi rows (the NMPC), box
bounds (n, 12), a projection, worst violations, a dense row block for the WBC's QP (linear
shapes), and a containment test. Configured by the robot config's ``contact`` section.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SHAPES = ("box", "diamond", "cone")
LINEAR_SHAPES = ("box", "diamond")  # the WBC's QP takes these
N_LEGS = 4
ROWS_PER_LEG = 4  # CasADi rows per leg (<= 0) of the linear shapes, the NMPC's (FrictionCone.rows_per_leg)
WBC_ROWS_PER_FOOT = 5  # two per tangential direction (each side), one for f_z
_TANGENTS = {"box": ((1.0, 0.0), (0.0, 1.0)), "diamond": ((1.0, 1.0), (1.0, -1.0))}


@dataclass(frozen=True)
class FrictionCone:
    """The friction cone of ``shape`` ("box" | "diamond" | "cone"), coefficient ``mu``, normal
    force cap ``fz_max`` (N) and floor ``fz_min`` (N, 0 <= fz_min < fz_max: the least a stance
    foot carries; the NMPC's ``contact.nmpc_fz_min_n``, the WBC's always 0)."""

    shape: str
    mu: float
    fz_max: float
    fz_min: float = 0.0

    def __post_init__(self):
        if self.shape not in SHAPES:
            raise ValueError(f"contact: cone shape {self.shape!r} is not one of {SHAPES}")
        if not (self.mu > 0 and self.fz_max > 0):
            raise ValueError(f"contact: mu and fz_max must be > 0, got {self.mu!r}, {self.fz_max!r}")
        if not 0.0 <= self.fz_min < self.fz_max:
            raise ValueError(f"contact: fz_min must be in [0, fz_max), got {self.fz_min!r}")

    @classmethod
    def from_config(cls, contact_cfg, user: str) -> "FrictionCone":
        """The cone of ``contact_cfg`` (the robot config's ``contact``) for ``user`` "nmpc" | "wbc"."""
        if user not in ("nmpc", "wbc"):
            raise ValueError(f"contact: user {user!r} is not 'nmpc' or 'wbc'")
        shape = getattr(contact_cfg, f"{user}_cone")
        if user == "wbc" and shape not in LINEAR_SHAPES:
            raise ValueError(f"contact.wbc_cone: {shape!r}: the WBC's QP takes linear rows ({', '.join(LINEAR_SHAPES)})")
        fz_min = float(getattr(contact_cfg, "nmpc_fz_min_n", 0.0)) if user == "nmpc" else 0.0
        return cls(shape, float(contact_cfg.mu), float(contact_cfg.fz_max_n), fz_min)

    @property
    def rows_per_leg(self) -> int:
        """The NMPC's cone rows per leg (``rows``): 1 for the circular cone, 4 otherwise."""
        return 1 if self.shape == "cone" else ROWS_PER_LEG

    # ------------------------------------------------------------------ NMPC (CasADi, numpy)
    def rows(self, u_k):
        """The cone's tangential rows (<= 0) of one stage's GRFs u_k (12, CasADi), ``rows_per_leg``
        per leg: box f_x - mu f_z, -f_x - mu f_z, f_y - mu f_z, -f_y - mu f_z; diamond
        +-f_x +- f_y - mu f_z; cone (f_x^2 + f_y^2 - mu^2 f_z^2) / fz_max (N; exact with the f_z >= 0
        of the bounds, smooth, its Hessian constant)."""
        import casadi as ca  # noqa: PLC0415 - numpy users of the cone need no CasADi

        mu, rows = self.mu, []
        for i in range(N_LEGS):
            fx, fy, fz = u_k[3 * i], u_k[3 * i + 1], u_k[3 * i + 2]
            if self.shape == "cone":
                rows += [(fx * fx + fy * fy - mu * mu * fz * fz) / self.fz_max]
            elif self.shape == "diamond":
                rows += [fx + fy - mu * fz, fx - fy - mu * fz, -fx + fy - mu * fz, -fx - fy - mu * fz]
            else:
                rows += [fx - mu * fz, -fx - mu * fz, fy - mu * fz, -fy - mu * fz]
        return ca.vertcat(*rows)

    def stage_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(lb magnitudes, ub) (12,) of one stance stage's box: |f_x|, |f_y| <= mu fz_max (the
        cone rows do the rest), fz_min <= f_z <= fz_max; the lower bound is minus the first."""
        mf = self.mu * self.fz_max
        return np.tile([mf, mf, -self.fz_min], N_LEGS), np.tile([mf, mf, self.fz_max], N_LEGS)

    def bounds(self, contacts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Box bounds (lb, ub) (n, 12) on the GRFs for a contact schedule (n, 4): stance legs
        ``stage_limits``, swing legs 0."""
        c = np.repeat(np.asarray(contacts, dtype=float), 3, axis=1)  # (n, 12)
        per_lb, per_ub = self.stage_limits()
        return -c * per_lb, c * per_ub

    def tangential_excess(self, f: np.ndarray) -> np.ndarray:
        """How far each force f (..., 3) is outside the cone's tangential rows (N; <= 0 inside):
        box max(|f_x|, |f_y|) - mu f_z, diamond |f_x| + |f_y| - mu f_z, cone |f_t| - mu f_z."""
        mu = self.mu
        fx, fy, fz = f[..., 0], f[..., 1], f[..., 2]
        if self.shape == "cone":
            return np.hypot(fx, fy) - mu * fz
        if self.shape == "diamond":
            return np.abs(fx) + np.abs(fy) - mu * fz
        return np.maximum.reduce([np.abs(fx) - mu * fz, np.abs(fy) - mu * fz])

    def violation(self, u: np.ndarray, contacts: np.ndarray) -> dict:
        """Worst violations (N, >= 0) of a GRF plan u (n, 12) under contacts (n, 4): the cone
        ("pyramid"), fz_min <= f_z <= fz_max ("fz_bounds"), swing f = 0 ("swing")."""
        f = np.asarray(u, dtype=float).reshape(-1, N_LEGS, 3)
        c = np.asarray(contacts, dtype=bool)[: f.shape[0]]
        fz = f[..., 2]
        pyr = self.tangential_excess(f)
        bnd = np.maximum(self.fz_min - fz, fz - self.fz_max)
        swing = np.abs(f).max(axis=-1)
        z = np.zeros(1)
        return {
            "pyramid": float(np.max(np.concatenate([pyr[c], z]))),
            "fz_bounds": float(np.max(np.concatenate([bnd[c], z]))),
            "swing": float(np.max(np.concatenate([swing[~c], z]))),
        }

    def project(self, u: np.ndarray, contacts: np.ndarray) -> np.ndarray:
        """u (n, 12) into the cone: f_z clipped to [fz_min, fz_max], the tangential force clipped (box)
        or scaled (diamond, cone) into it, swing legs 0."""
        f = np.asarray(u, dtype=float).reshape(-1, N_LEGS, 3).copy()
        c = np.asarray(contacts, dtype=bool)
        f[..., 2] = np.clip(f[..., 2], self.fz_min, self.fz_max)
        lim = self.mu * f[..., 2]
        if self.shape in ("diamond", "cone"):  # scale the tangential force into the cone
            t = np.abs(f[..., 0]) + np.abs(f[..., 1]) if self.shape == "diamond" else np.hypot(f[..., 0], f[..., 1])
            k = np.where(t > lim, lim / np.maximum(t, 1e-12), 1.0)
            f[..., 0] *= k
            f[..., 1] *= k
        else:
            f[..., 0] = np.clip(f[..., 0], -lim, lim)
            f[..., 1] = np.clip(f[..., 1], -lim, lim)
        f[~c] = 0.0
        return f.reshape(-1, 3 * N_LEGS)

    # ------------------------------------------------------------------ WBC (dense rows)
    def qp_rows(self, nc: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(C (5 nc, 3 nc), l, u) with l <= C f <= u for nc stance feet' forces f: per foot and
        tangential direction t (box: x, y; diamond: x + y, x - y) the rows t.f - mu f_z in
        [-big, 0] and t.f + mu f_z in [0, big], then f_z in [0, fz_max]; big = 4 mu fz_max (every
        admissible force satisfies it). Linear shapes only (the circular cone is a ValueError)."""
        if self.shape not in LINEAR_SHAPES:
            raise ValueError(f"contact: the WBC's QP takes linear rows ({', '.join(LINEAR_SHAPES)}), not {self.shape!r}")
        mu = self.mu
        C = np.zeros((WBC_ROWS_PER_FOOT * nc, 3 * nc))
        l = np.zeros(WBC_ROWS_PER_FOOT * nc)
        u = np.zeros(WBC_ROWS_PER_FOOT * nc)
        big = 4.0 * mu * self.fz_max
        for k in range(nc):
            r, c = WBC_ROWS_PER_FOOT * k, 3 * k
            for a, (tx, ty) in enumerate(_TANGENTS[self.shape]):
                C[r + 2 * a, c], C[r + 2 * a, c + 1], C[r + 2 * a, c + 2] = tx, ty, -mu
                l[r + 2 * a], u[r + 2 * a] = -big, 0.0
                C[r + 2 * a + 1, c], C[r + 2 * a + 1, c + 1], C[r + 2 * a + 1, c + 2] = tx, ty, mu
                l[r + 2 * a + 1], u[r + 2 * a + 1] = 0.0, big
            C[r + 4, c + 2] = 1.0
            l[r + 4], u[r + 4] = 0.0, self.fz_max
        return C, l, u

    def contains(self, f: np.ndarray, tol: float = 1e-6) -> bool:
        """Whether every row of ``f`` (k, 3) lies in the cone, within ``tol`` (N)."""
        f = np.atleast_2d(f)
        fz = f[:, 2]
        if self.shape == "cone":
            tang = np.hypot(f[:, 0], f[:, 1]) <= self.mu * fz + tol
        elif self.shape == "diamond":
            tang = np.abs(f[:, 0]) + np.abs(f[:, 1]) <= self.mu * fz + tol
        else:
            tang = np.maximum(np.abs(f[:, 0]), np.abs(f[:, 1])) <= self.mu * fz + tol
        return bool(np.all(fz >= -tol) and np.all(fz <= self.fz_max + tol) and np.all(tang))
