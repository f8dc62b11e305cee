"""Global waypoints: A* over the 8-connected occupancy grid, then line-of-sight pruning.

The search is networkx's ``astar_path`` with the octile heuristic. Each edge carries its
``length`` (m) and a ``weight``: the length times ``1 + buffer_cost * (pen_u + pen_v) / 2``,
where a cell's penalty ``pen = max(0, 1 - clearance / buffer)`` grows from 0 at ``buffer``
beyond the keep-out circles to 1 on them. Searching by ``length`` gives a shortest
8-connected path (the octile heuristic is admissible and consistent); by ``weight`` a path
that keeps ``buffer`` of room where that is cheap and still threads narrow gaps. The graph
is built once per grid, from numpy edge lists, and shared by every agent.
"""
from __future__ import annotations

import math

import networkx as nx
import numpy as np

from .grid import TOL, Grid, segment_clearance

_SQRT2 = math.sqrt(2.0)


class NoPath(Exception):
    """No grid path; the message says why (a caller turns it into a PlanningError)."""


def grid_graph(grid: Grid, buffer: float = 0.0, buffer_cost: float = 0.0) -> nx.Graph:
    """Free cells as nodes (flat index ``i * ny + j``), 8-connected; edge ``length`` and ``weight``."""
    nx_, ny = grid.shape
    free = grid.free
    if buffer > 0 and buffer_cost > 0:
        pen = buffer_cost * np.clip(1.0 - grid.clearance / buffer, 0.0, 1.0)
    else:
        pen = np.zeros(grid.shape)
    idx = np.arange(nx_ * ny).reshape(nx_, ny)
    G = nx.Graph()
    G.add_nodes_from(idx[free].tolist())
    for di, dj, w in ((1, 0, 1.0), (0, 1, 1.0), (1, 1, _SQRT2), (1, -1, _SQRT2)):
        ja, jb = (slice(0, ny - dj), slice(dj, ny)) if dj >= 0 else (slice(-dj, ny), slice(0, ny + dj))
        ia, ib = slice(0, nx_ - di), slice(di, nx_)
        ok = free[ia, ja] & free[ib, jb]
        length = w * grid.resolution
        weight = length * (1.0 + 0.5 * (pen[ia, ja][ok] + pen[ib, jb][ok]))
        G.add_edges_from((int(u), int(v), {"length": length, "weight": float(c)})
                         for u, v, c in zip(idx[ia, ja][ok].tolist(), idx[ib, jb][ok].tolist(), weight.tolist()))
    return G


def _octile(ny: int, res: float):
    k = _SQRT2 - 1.0

    def h(u: int, v: int) -> float:
        ui, uj = divmod(u, ny)
        vi, vj = divmod(v, ny)
        dx, dy = abs(ui - vi), abs(uj - vj)
        return res * (max(dx, dy) + k * min(dx, dy))

    return h


def connect(grid: Grid, xy, centres: np.ndarray, radii: np.ndarray, reach_cells: int = 4) -> int:
    """The nearest free cell whose straight segment to ``xy`` is clear (its flat index)."""
    ci, cj = grid.cell_of(xy)
    nx_, ny = grid.shape
    i0, i1 = max(0, ci - reach_cells), min(nx_, ci + reach_cells + 1)
    j0, j1 = max(0, cj - reach_cells), min(ny, cj + reach_cells + 1)
    ii, jj = np.meshgrid(np.arange(i0, i1), np.arange(j0, j1), indexing="ij")
    ii, jj = ii[grid.free[i0:i1, j0:j1]], jj[grid.free[i0:i1, j0:j1]]
    if ii.size == 0:
        raise NoPath(f"no free grid cell within {reach_cells} cells of ({xy[0]:.2f}, {xy[1]:.2f})")
    c = grid.centre(ii, jj)
    order = np.argsort(np.hypot(c[:, 0] - xy[0], c[:, 1] - xy[1]), kind="stable")
    clr = segment_clearance(np.broadcast_to(np.asarray(xy, float), c.shape), c, centres, radii)
    for k in order:
        if clr[k] >= -TOL:
            return int(ii[k] * ny + jj[k])
    raise NoPath(f"no free grid cell in straight sight of ({xy[0]:.2f}, {xy[1]:.2f})")


def astar_polyline(grid: Grid, G: nx.Graph, start, goal, centres: np.ndarray, radii: np.ndarray,
                   weight: str = "length") -> np.ndarray:
    """``[start, cell centres..., goal]`` (k, 2): the cheapest 8-connected path by ``weight``.

    Every segment of it is clear of the keep-out discs (the half-diagonal inflation).
    """
    s = connect(grid, start, centres, radii)
    g = connect(grid, goal, centres, radii)
    ny = grid.shape[1]
    try:
        nodes = nx.astar_path(G, s, g, heuristic=_octile(ny, grid.resolution), weight=weight)
    except nx.NetworkXNoPath:
        raise NoPath("no path on the occupancy grid: the goal is walled off by inflated obstacles") from None
    ij = np.array([divmod(n, ny) for n in nodes])
    cells = grid.centre(ij[:, 0], ij[:, 1])
    return np.vstack([np.asarray(start, float)[None], cells, np.asarray(goal, float)[None]])


def polyline_length(p: np.ndarray) -> float:
    p = np.asarray(p, float).reshape(-1, 2)
    return float(np.sum(np.hypot(*np.diff(p, axis=0).T))) if len(p) > 1 else 0.0


def prune(poly: np.ndarray, centres: np.ndarray, radii: np.ndarray, buffer: float = 0.0) -> np.ndarray:
    """Line-of-sight shortcutting: from each kept vertex, jump to the farthest vertex in sight.

    "In sight" is the exact segment-to-disc test: the shortcut keeps at least
    ``min(buffer, the least clearance of the path it replaces)`` beyond the keep-out radii,
    so pruning never brings the path nearer an obstacle than A* did, nor within ``buffer``
    where A* kept that much room. Every kept segment is clear in the continuous sense.
    """
    poly = np.asarray(poly, float)
    n = len(poly)
    if n <= 2:
        return poly.copy()
    edge_clr = segment_clearance(poly[:-1], poly[1:], centres, radii)  # (n-1,)
    keep = [0]
    i = 0
    while i < n - 1:
        need = np.minimum(np.minimum.accumulate(edge_clr[i:]), buffer)  # for j = i+1 .. n-1
        clr = segment_clearance(np.broadcast_to(poly[i], (n - i - 1, 2)), poly[i + 1:], centres, radii)
        ok = np.nonzero(clr >= need - TOL)[0]
        j = i + 1 + (int(ok.max()) if ok.size else 0)
        keep.append(j)
        i = j
    return poly[keep]
