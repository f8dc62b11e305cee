"""Global waypoints: A* over the 8-connected occupancy grid, then line-of-sight pruning.

The search is A* with the octile heuristic over a :class:`GridGraph`. Each edge carries its
``length`` (m) and a ``weight``: the length times ``1 + buffer_cost * (pen_u + pen_v) / 2``,
where a cell's penalty ``pen = max(0, 1 - clearance / buffer)`` grows from 0 at ``buffer``
beyond the keep-out circles to 1 on them. Searching by ``length`` gives a shortest
8-connected path (the octile heuristic is admissible and consistent); by ``weight`` a path
that keeps ``buffer`` of room where that is cheap and still threads narrow gaps. The graph
is built once per grid, from numpy, and shared by every agent.

The search is networkx 3.x's ``astar_path`` step for step: the same queue entries, the same
rules for re-queueing and skipping, and each cell's neighbours in the order the networkx
Graph this module once built listed them, so ties break alike and the paths are the same.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from heapq import heappop, heappush
from itertools import count

import numpy as np

from .grid import TOL, Grid, segment_clearance

_SQRT2 = math.sqrt(2.0)
# (di, dj, length in cells) of the four edge directions, in the order edges were added to
# the networkx Graph: that order fixed each node's neighbour order, hence the tie-breaking
_DIRECTIONS = ((1, 0, 1.0), (0, 1, 1.0), (1, 1, _SQRT2), (1, -1, _SQRT2))


class NoPath(Exception):
    """No grid path; the message says why (a caller turns it into a PlanningError)."""


@dataclass(frozen=True)
class GridGraph:
    """The free cells of a grid (flat index ``i * ny + j``), 8-connected, as flat lists.

    ``steps[k]`` is the index offset to a cell's k-th neighbour direction, and
    ``cost[name][k][u]`` the ``"length"`` or ``"weight"`` of the edge from cell u that way,
    or None where there is no edge (a blocked or missing cell). The directions run in the
    order networkx listed a cell's neighbours when the edges were added direction by
    direction along ``_DIRECTIONS``, row-major over the first cell: per direction (di, dj),
    first the cell at -(di, dj) (its edge came with that lower-indexed cell), then +(di, dj).
    """

    steps: tuple[int, ...]
    cost: dict[str, tuple[list, ...]]


def _penalty(grid: Grid, buffer: float, buffer_cost: float) -> np.ndarray:
    """Each cell's ``buffer_cost * max(0, 1 - clearance / buffer)`` (zeros without a buffer)."""
    if buffer > 0 and buffer_cost > 0:
        return buffer_cost * np.clip(1.0 - grid.clearance / buffer, 0.0, 1.0)
    return np.zeros(grid.shape)


def _edge_slices(shape: tuple[int, int], di: int, dj: int) -> tuple[tuple[slice, slice], tuple[slice, slice]]:
    """The blocks of first cells ``u`` and of second cells ``u + (di, dj)`` of the edges along (di, dj)."""
    nx_, ny = shape
    ja, jb = (slice(0, ny - dj), slice(dj, ny)) if dj >= 0 else (slice(-dj, ny), slice(0, ny + dj))
    return (slice(0, nx_ - di), ja), (slice(di, nx_), jb)


def _per_cell(shape: tuple[int, int], block: tuple[slice, slice], ok: np.ndarray, values) -> list:
    """A flat list over all cells: ``values`` at the ``ok`` cells of ``block``, None elsewhere."""
    out = np.full(shape, None, dtype=object)
    out[block][ok] = values
    return out.ravel().tolist()


def grid_graph(grid: Grid, buffer: float = 0.0, buffer_cost: float = 0.0) -> GridGraph:
    """The GridGraph of ``grid``'s free cells, 8-connected, with each edge's ``length`` and ``weight``."""
    ny = grid.shape[1]
    pen = _penalty(grid, buffer, buffer_cost)
    steps, length, weight = [], [], []
    for di, dj, w in _DIRECTIONS:
        a, b = _edge_slices(grid.shape, di, dj)
        ok = grid.free[a] & grid.free[b]
        edge_length = w * grid.resolution
        edge_weight = (edge_length * (1.0 + 0.5 * (pen[a][ok] + pen[b][ok]))).tolist()
        for block, step in ((b, -(di * ny + dj)), (a, di * ny + dj)):  # the cell at -(di, dj), then +(di, dj)
            steps.append(step)
            length.append(_per_cell(grid.shape, block, ok, edge_length))
            weight.append(_per_cell(grid.shape, block, ok, edge_weight))
    return GridGraph(steps=tuple(steps), cost={"length": tuple(length), "weight": tuple(weight)})


def _octile(shape: tuple[int, int], res: float, target: int) -> list[float]:
    """The octile distance (m) from every cell (flat index) to ``target``: a lower bound on the path length."""
    ti, tj = divmod(target, shape[1])
    dx = np.abs(np.arange(shape[0]) - ti)[:, None]
    dy = np.abs(np.arange(shape[1]) - tj)[None, :]
    return (res * (np.maximum(dx, dy) + (_SQRT2 - 1.0) * np.minimum(dx, dy))).ravel().tolist()


def _walk_back(explored: dict, node: int) -> list[int]:
    """The path from the source to ``node`` through the parents in ``explored``."""
    path = [node]
    while (node := explored[node]) is not None:
        path.append(node)
    path.reverse()
    return path


def astar_path(G: GridGraph, source: int, target: int, h: list[float], weight: str = "length") -> list[int]:
    """The cells of a cheapest path by ``weight``, exactly as networkx's ``astar_path`` finds it.

    ``h[u]`` is the heuristic from cell u to ``target``. The queue holds ``(priority, counter,
    node, cost, parent)``; ``enqueued`` maps a node to the cost it was last queued with,
    ``explored`` a node to its parent.
    """
    edges = tuple(zip(G.steps, G.cost[weight]))
    c = count()
    queue = [(0, next(c), source, 0, None)]
    enqueued: dict[int, float] = {}
    explored: dict[int, int | None] = {}
    while queue:
        _, __, node, dist, parent = heappop(queue)
        if node == target:
            explored[node] = parent
            return _walk_back(explored, node)
        if node in explored and (explored[node] is None or enqueued[node] < dist):
            continue  # the source again, or an entry queued before a cheaper one
        explored[node] = parent
        for step, cost in edges:
            edge = cost[node]
            if edge is None:
                continue
            neighbour, ncost = node + step, dist + edge
            if enqueued.get(neighbour, math.inf) <= ncost:
                continue
            enqueued[neighbour] = ncost
            heappush(queue, (ncost + h[neighbour], next(c), neighbour, ncost, node))
    raise NoPath("no path on the occupancy grid: the goal is walled off by inflated obstacles")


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


def astar_polyline(grid: Grid, G: GridGraph, start, goal, centres: np.ndarray, radii: np.ndarray,
                   weight: str = "length") -> np.ndarray:
    """``[start, cell centres..., goal]`` (k, 2): the cheapest 8-connected path by ``weight``.

    Every segment of it is clear of the keep-out discs (the half-diagonal inflation).
    """
    s = connect(grid, start, centres, radii)
    g = connect(grid, goal, centres, radii)
    nodes = astar_path(G, s, g, _octile(grid.shape, grid.resolution, g), weight)
    ny = grid.shape[1]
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
