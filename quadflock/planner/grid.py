"""Obstacle geometry and the occupancy grid the A* searches.

Obstacles are circles ``(x, y, radius)``. Each gets a keep-out radius
``R = d_th + margin (+ radius)``: the planner's paths keep ``||p - o|| >= R``, which is the
paper's safe set SO (Sec. II, ``||g(x) - o|| >= d_th``) with a margin, and with the
obstacle's own radius counted unless ``include_radius`` is off.

Clearances are computed exactly on the circles (points, segments, arcs), never from the
grid. The grid over-approximates the keep-out discs by half a cell diagonal, so every
8-connected edge between two free cell centres is itself clear (a point on an edge is at
most half a diagonal from one of its ends).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

TOL = 1e-9  # m: clearances down to -TOL count as touching, not entering (float rounding)


def obstacle_array(obstacles) -> np.ndarray:
    """(m, 3) float array ``x, y, radius`` from ObstacleCfg-like objects, mappings or rows."""
    if obstacles is None:
        return np.zeros((0, 3))
    rows = []
    for o in obstacles:
        if hasattr(o, "x"):
            rows.append((o.x, o.y, o.radius))
        elif isinstance(o, dict):
            rows.append((o["x"], o["y"], o["radius"]))
        else:
            rows.append(tuple(o))
    arr = np.asarray(rows, dtype=float).reshape(-1, 3) if rows else np.zeros((0, 3))
    if not np.all(np.isfinite(arr)):
        raise ValueError("obstacles: non-finite x, y or radius")
    if np.any(arr[:, 2] < 0):
        raise ValueError("obstacles: negative radius")
    return arr


def keepout_radii(obstacles: np.ndarray, d_th: float, margin: float, include_radius: bool = True) -> np.ndarray:
    """R_l = d_th + margin (+ r_l): the distance every path point keeps from obstacle l's centre."""
    r = obstacles[:, 2] if include_radius else np.zeros(len(obstacles))
    return d_th + margin + r


def point_clearance(points, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """min_l (||p - o_l|| - R_l) for each point (k, 2); +inf without obstacles."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(centres) == 0:
        return np.full(len(p), np.inf)
    d = np.hypot(p[:, None, 0] - centres[None, :, 0], p[:, None, 1] - centres[None, :, 1])
    return np.min(d - radii[None, :], axis=1)


def segment_clearance(a, b, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Exact min over each whole segment a_k -> b_k (k, 2) of min_l (||p - o_l|| - R_l)."""
    a = np.asarray(a, dtype=float).reshape(-1, 2)
    b = np.asarray(b, dtype=float).reshape(-1, 2)
    if len(centres) == 0:
        return np.full(max(len(a), len(b)), np.inf)
    ab = b - a  # (k, 2)
    ao = centres[None, :, :] - a[:, None, :]  # (k, m, 2)
    L2 = np.einsum("ij,ij->i", ab, ab)[:, None]
    t = np.where(L2 > 0, np.einsum("ikj,ij->ik", ao, ab) / np.where(L2 > 0, L2, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    q = a[:, None, :] + t[..., None] * ab[:, None, :]
    d = np.hypot(q[..., 0] - centres[None, :, 0], q[..., 1] - centres[None, :, 1])
    return np.min(d - radii[None, :], axis=1)


def path_clearance(path, centres: np.ndarray, radii: np.ndarray) -> float:
    """Exact clearance of a piecewise-linear path (M, 2): its minimum over every segment."""
    p = np.asarray(path, dtype=float).reshape(-1, 2)
    if len(p) == 1:
        return float(point_clearance(p, centres, radii)[0])
    return float(np.min(segment_clearance(p[:-1], p[1:], centres, radii)))


def nearest_violation(point, centres: np.ndarray, radii: np.ndarray) -> tuple[int, float] | None:
    """(index, distance to centre) of the obstacle whose keep-out disc holds ``point`` most deeply."""
    if len(centres) == 0:
        return None
    d = np.hypot(centres[:, 0] - point[0], centres[:, 1] - point[1])
    depth = radii - d
    k = int(np.argmax(depth))
    return (k, float(d[k])) if depth[k] > TOL else None


@dataclass(frozen=True)
class Grid:
    """Occupancy grid: cell (i, j) has centre ``origin + (i + 1/2, j + 1/2) * resolution``."""

    origin: tuple[float, float]
    resolution: float
    free: np.ndarray  # (nx, ny) bool
    clearance: np.ndarray  # (nx, ny) exact clearance of each cell centre beyond the keep-out radii, capped
    inflation: np.ndarray  # (m,) keep-out radii the grid was built for (before the half diagonal)

    @property
    def shape(self) -> tuple[int, int]:
        return self.free.shape

    def centre(self, i, j) -> np.ndarray:
        i, j = np.asarray(i), np.asarray(j)
        return np.stack([self.origin[0] + (i + 0.5) * self.resolution,
                         self.origin[1] + (j + 0.5) * self.resolution], axis=-1)

    def cell_of(self, xy) -> tuple[int, int]:
        i = int(math.floor((xy[0] - self.origin[0]) / self.resolution))
        j = int(math.floor((xy[1] - self.origin[1]) / self.resolution))
        nx, ny = self.shape
        return min(max(i, 0), nx - 1), min(max(j, 0), ny - 1)

    def describe(self) -> dict:
        return {"origin": [float(self.origin[0]), float(self.origin[1])],
                "resolution_m": float(self.resolution), "shape": [int(s) for s in self.shape],
                "free_fraction": float(self.free.mean())}


def bounding_box(points, centres: np.ndarray, radii: np.ndarray, padding: float) -> tuple[float, float, float, float]:
    """xmin, ymin, xmax, ymax over the points, and the keep-out discs, plus ``padding``."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    if len(centres):
        lo = np.minimum(lo, (centres - radii[:, None]).min(axis=0))
        hi = np.maximum(hi, (centres + radii[:, None]).max(axis=0))
    return float(lo[0] - padding), float(lo[1] - padding), float(hi[0] + padding), float(hi[1] + padding)


def build_grid(bbox: tuple[float, float, float, float], resolution: float, centres: np.ndarray,
               radii: np.ndarray, cap: float = 0.0) -> Grid:
    """Cells whose centre lies within ``R_l + resolution * sqrt(2) / 2`` of a centre are occupied.

    ``clearance`` holds each centre's exact clearance ``min_l ||c - o_l|| - R_l``, capped at
    ``cap + resolution`` (only values below the cap are computed exactly).
    """
    x0, y0, x1, y1 = bbox
    nx = max(1, int(math.ceil((x1 - x0) / resolution)))
    ny = max(1, int(math.ceil((y1 - y0) / resolution)))
    top = float(cap) + resolution
    clr = np.full((nx, ny), top)
    half_diag = resolution * math.sqrt(0.5)
    for (cx, cy), R in zip(centres, radii):
        Rw = R + max(top, half_diag)
        i0 = max(0, int(math.floor((cx - Rw - x0) / resolution)))
        i1 = min(nx, int(math.ceil((cx + Rw - x0) / resolution)) + 1)
        j0 = max(0, int(math.floor((cy - Rw - y0) / resolution)))
        j1 = min(ny, int(math.ceil((cy + Rw - y0) / resolution)) + 1)
        if i0 >= i1 or j0 >= j1:
            continue
        xs = x0 + (np.arange(i0, i1) + 0.5) * resolution
        ys = y0 + (np.arange(j0, j1) + 0.5) * resolution
        d = np.hypot(xs[:, None] - cx, ys[None, :] - cy) - R
        np.minimum(clr[i0:i1, j0:j1], d, out=clr[i0:i1, j0:j1])
    free = clr >= half_diag
    return Grid(origin=(x0, y0), resolution=float(resolution), free=free, clearance=clr,
                inflation=np.asarray(radii, float))
