"""Known terrain, z(x, y), from a scenario alone (seeded): the sim-host builds its MuJoCo
ground from it and an agent puts its footholds and height reference on it, so both see the
same ground without the agent importing the simulator."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from .config import ScenarioConfig, TerrainCfg

START_CLEAR_RADIUS_M = 0.6  # flat patch around each start: the A1's footprint (~0.3 m) with margin
START_BLEND_M = 0.4  # heightfield: distance over which the patch blends into the noise
BLOCKS_MARGIN_M = 2.0  # blocks cover the agents' starts and goals plus this margin
HFIELD_CELL_M = 0.05
HFIELD_FEATURE_M = 0.4  # std. dev. of the Gaussian that smooths the heightfield's white noise
HFIELD_BASE_M = 0.05  # thickness of the heightfield below z = 0; the catch floor lies there


@dataclass(frozen=True)
class HeightMap:
    """Known terrain height z(x, y): flat (0), a grid of blocks, or a MuJoCo heightfield.

    ``heights[row, col]``, rows along y, columns along x. ``cells``: cell (r, c) spans
    [x0 + c dx, x0 + (c+1) dx] x [y0 + r dy, ...] at constant height. ``hfield``: samples at
    (x0 + c dx, y0 + r dy), interpolated on MuJoCo's triangles (each cell split along the
    diagonal from (r, c) to (r+1, c+1)), so it equals MuJoCo's surface. Outside the grid,
    ``outside`` (the plane beneath).
    """

    kind: Literal["flat", "cells", "hfield"] = "flat"
    x0: float = 0.0
    y0: float = 0.0
    dx: float = 1.0
    dy: float = 1.0
    heights: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    outside: float = 0.0

    def __call__(self, x: float, y: float) -> float:
        if self.kind == "flat":
            return self.outside
        u, v = (x - self.x0) / self.dx, (y - self.y0) / self.dy
        nrow, ncol = self.heights.shape
        if self.kind == "cells":
            c, r = math.floor(u), math.floor(v)
            return float(self.heights[r, c]) if 0 <= r < nrow and 0 <= c < ncol else self.outside
        if not (0.0 <= u <= ncol - 1 and 0.0 <= v <= nrow - 1):
            return self.outside
        c, r = min(int(u), ncol - 2), min(int(v), nrow - 2)
        u, v = u - c, v - r
        h = self.heights
        h00, h10, h01, h11 = h[r, c], h[r, c + 1], h[r + 1, c], h[r + 1, c + 1]
        if u >= v:
            return float(h00 + u * (h10 - h00) + v * (h11 - h10))
        return float(h00 + v * (h01 - h00) + u * (h11 - h01))


def _starts_xy(scenario: ScenarioConfig) -> np.ndarray:
    return np.array([a.start[:2] for a in scenario.agents], dtype=float)


def _terrain_square(t: TerrainCfg) -> tuple[float, float, float, float]:
    sx, sy = t.size_m
    return (-sx / 2, -sy / 2, sx / 2, sy / 2)


def walk_area(scenario: ScenarioConfig) -> tuple[float, float, float, float]:
    """(xmin, ymin, xmax, ymax) the agents walk in, within the terrain square ``terrain.size_m``
    centred on the origin: ``terrain.area_m`` when given; else the agents' starts and goals
    plus BLOCKS_MARGIN_M; the whole square when an agent has no goal (a velocity reference can
    take it anywhere)."""
    sq = _terrain_square(scenario.terrain)
    if scenario.terrain.area_m is not None:
        lo, hi = np.array(scenario.terrain.area_m[:2]), np.array(scenario.terrain.area_m[2:])
    elif any(a.goal is None for a in scenario.agents):
        return sq
    else:
        pts = np.array([a.start[:2] for a in scenario.agents] + [a.goal for a in scenario.agents])
        lo, hi = pts.min(axis=0) - BLOCKS_MARGIN_M, pts.max(axis=0) + BLOCKS_MARGIN_M
    box = (max(lo[0], sq[0]), max(lo[1], sq[1]), min(hi[0], sq[2]), min(hi[1], sq[3]))
    if box[0] >= box[2] or box[1] >= box[3]:
        raise ValueError(f"scenario {scenario.name}: the walk area {[float(v) for v in (*lo, *hi)]} lies outside terrain.size_m {scenario.terrain.size_m}")
    return box


def block_heights(scenario: ScenarioConfig) -> HeightMap:
    """Seeded grid of block heights, uniform in [0, max_height_m], ``block_size_m`` cells over
    ``walk_area``; cells within START_CLEAR_RADIUS_M of a start are 0 (flat patch)."""
    t = scenario.terrain
    x0, y0, x1, y1 = walk_area(scenario)
    b = t.block_size_m
    ncol, nrow = max(1, math.ceil((x1 - x0) / b)), max(1, math.ceil((y1 - y0) / b))
    rng = np.random.default_rng(t.seed)
    h = rng.uniform(0.0, t.max_height_m, size=(nrow, ncol))
    # distance from each start to each cell's rectangle
    cx_lo = x0 + b * np.arange(ncol)
    cy_lo = y0 + b * np.arange(nrow)
    for sx, sy in _starts_xy(scenario):
        ddx = np.maximum(0.0, np.maximum(cx_lo - sx, sx - (cx_lo + b)))
        ddy = np.maximum(0.0, np.maximum(cy_lo - sy, sy - (cy_lo + b)))
        h[np.hypot(ddy[:, None], ddx[None, :]) < START_CLEAR_RADIUS_M] = 0.0
    return HeightMap("cells", x0, y0, b, b, h)


def smooth_noise(rng: np.random.Generator, nrow: int, ncol: int, sigma_cells: float) -> np.ndarray:
    """White noise smoothed by a Gaussian of ``sigma_cells`` (periodic, via FFT), scaled to [0, 1]."""
    w = rng.standard_normal((nrow, ncol))
    ky = np.fft.fftfreq(nrow)[:, None]
    kx = np.fft.rfftfreq(ncol)[None, :]
    g = np.exp(-2.0 * (math.pi * sigma_cells) ** 2 * (kx**2 + ky**2))
    z = np.fft.irfft2(np.fft.rfft2(w) * g, s=w.shape)
    return (z - z.min()) / (z.max() - z.min())


def heightfield_samples(scenario: ScenarioConfig) -> tuple[HeightMap, np.ndarray]:
    """Seeded smooth terrain over ``terrain.size_m`` with heights in [0, max_height_m], 0 within
    START_CLEAR_RADIUS_M of every start, blending to the noise over START_BLEND_M.

    Returns the HeightMap and the normalised samples (max 1) for MuJoCo, which rescales
    heightfield data to [0, 1] itself.
    """
    t = scenario.terrain
    x0, y0, x1, y1 = _terrain_square(t)
    ncol, nrow = round((x1 - x0) / HFIELD_CELL_M) + 1, round((y1 - y0) / HFIELD_CELL_M) + 1
    rng = np.random.default_rng(t.seed)
    z = smooth_noise(rng, nrow, ncol, HFIELD_FEATURE_M / HFIELD_CELL_M)
    xs, ys = np.linspace(x0, x1, ncol), np.linspace(y0, y1, nrow)
    d = np.full((nrow, ncol), np.inf)
    for sx, sy in _starts_xy(scenario):
        d = np.minimum(d, np.hypot(ys[:, None] - sy, xs[None, :] - sx))
    s = np.clip((d - START_CLEAR_RADIUS_M) / START_BLEND_M, 0.0, 1.0)
    z = z * s * s * (3.0 - 2.0 * s)  # smoothstep blend
    z = z / z.max()
    hm = HeightMap("hfield", x0, y0, (x1 - x0) / (ncol - 1), (y1 - y0) / (nrow - 1), z * t.max_height_m, -HFIELD_BASE_M)
    return hm, z



def height_map(scenario: ScenarioConfig) -> HeightMap:
    """The scenario's ground as the MuJoCo world has it (``simhost.world``)."""
    t = scenario.terrain
    kind = t.type if t.max_height_m > 0 else "flat"
    if kind == "heightfield":
        return heightfield_samples(scenario)[0]
    if kind == "blocks":
        return block_heights(scenario)
    return HeightMap()
