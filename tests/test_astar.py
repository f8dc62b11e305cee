"""The grid A* (planner/astar.py) against networkx's ``astar_path`` on the networkx Graph the
planner used to build: the same neighbours in the same order with the same edge costs, the
same heuristic values, and node-for-node the same paths (ties broken alike), or NoPath
where networkx finds none."""
from __future__ import annotations

import math

import networkx as nx
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from quadflock.planner import astar as A
from quadflock.planner.grid import Grid, build_grid

_SQRT2 = math.sqrt(2.0)


def nx_grid_graph(grid: Grid, buffer: float = 0.0, buffer_cost: float = 0.0) -> nx.Graph:
    """The oracle: the planner's networkx graph as it was (free cells ``i * ny + j``, 8-connected)."""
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


def nx_octile(ny: int, res: float):
    """The oracle's heuristic: the octile distance between two flat cell indices."""
    k = _SQRT2 - 1.0

    def h(u: int, v: int) -> float:
        ui, uj = divmod(u, ny)
        vi, vj = divmod(v, ny)
        dx, dy = abs(ui - vi), abs(uj - vj)
        return res * (max(dx, dy) + k * min(dx, dy))

    return h


def make_grid(free: np.ndarray, clearance: np.ndarray, res: float) -> Grid:
    return Grid(origin=(0.0, 0.0), resolution=res, free=free, clearance=clearance, inflation=np.zeros(0))


@st.composite
def grids(draw) -> tuple[Grid, float, float]:
    """A small grid: a random free mask, clearances from a few values (ties) or any, buffer and cost."""
    nx_, ny = draw(st.integers(1, 10)), draw(st.integers(1, 10))
    n = nx_ * ny
    free = draw(st.lists(st.sampled_from([True, True, True, False]), min_size=n, max_size=n))
    clr = draw(st.lists(st.one_of(st.sampled_from([0.0, 0.1, 0.2, 0.3, 0.5]), st.floats(0.0, 0.5)),
                        min_size=n, max_size=n))
    res = draw(st.sampled_from([0.05, 0.1, 0.25]))
    buffer = draw(st.sampled_from([0.0, 0.3, 0.4]))
    buffer_cost = draw(st.sampled_from([0.0, 1.0, 3.0]))
    grid = make_grid(np.array(free).reshape(nx_, ny), np.array(clr).reshape(nx_, ny), res)
    return grid, buffer, buffer_cost


def free_cells(grid: Grid) -> list[int]:
    return np.flatnonzero(grid.free).tolist()


def check_same_search(grid: Grid, G: A.GridGraph, oracle: nx.Graph, s: int, g: int, weight: str) -> None:
    """Our path from s to g equals networkx's node for node, or both find none."""
    try:
        want = nx.astar_path(oracle, s, g, heuristic=nx_octile(grid.shape[1], grid.resolution), weight=weight)
    except nx.NetworkXNoPath:
        with pytest.raises(A.NoPath, match="walled off"):
            A.astar_path(G, s, g, A._octile(grid.shape, grid.resolution, g), weight)
        return
    assert A.astar_path(G, s, g, A._octile(grid.shape, grid.resolution, g), weight) == want


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(grids())
def test_neighbours_costs_and_heuristic_are_networkx_s(case):
    grid, buffer, buffer_cost = case
    G, oracle = A.grid_graph(grid, buffer, buffer_cost), nx_grid_graph(grid, buffer, buffer_cost)
    for u in range(grid.free.size):
        ours = [(u + step, length[u], weight[u])
                for step, length, weight in zip(G.steps, G.cost["length"], G.cost["weight"]) if length[u] is not None]
        theirs = [(v, d["length"], d["weight"]) for v, d in oracle.adj[u].items()] if u in oracle else []
        assert ours == theirs
        assert all((w[u] is None) == (ln[u] is None) for ln, w in zip(G.cost["length"], G.cost["weight"]))
    h = nx_octile(grid.shape[1], grid.resolution)
    for g in free_cells(grid)[:3]:
        assert A._octile(grid.shape, grid.resolution, g) == [h(u, g) for u in range(grid.free.size)]


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(grids(), st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 10**6)), min_size=1, max_size=4),
       st.sampled_from(["length", "weight"]))
def test_paths_equal_networkx_astar(case, pairs, weight):
    grid, buffer, buffer_cost = case
    cells = free_cells(grid)
    if not cells:
        return
    G, oracle = A.grid_graph(grid, buffer, buffer_cost), nx_grid_graph(grid, buffer, buffer_cost)
    for a, b in pairs:
        check_same_search(grid, G, oracle, cells[a % len(cells)], cells[b % len(cells)], weight)


@pytest.mark.parametrize("seed", range(3))
def test_paths_equal_networkx_astar_among_discs(seed):
    """A planner-sized grid built around random discs, with the buffer penalty, both weights."""
    rng = np.random.default_rng(seed)
    centres, radii = rng.uniform(0.5, 4.5, (12, 2)), rng.uniform(0.2, 0.6, 12)
    grid = build_grid((0.0, 0.0, 5.0, 5.0), 0.1, centres, radii, cap=0.4)
    G, oracle = A.grid_graph(grid, 0.4, 2.0), nx_grid_graph(grid, 0.4, 2.0)
    cells = free_cells(grid)
    for a, b in rng.choice(len(cells), (4, 2)):
        for weight in ("length", "weight"):
            check_same_search(grid, G, oracle, cells[a], cells[b], weight)


def test_a_tie_breaks_by_networkx_s_neighbour_order():
    """Two shortest paths of the same length: networkx's neighbour order picks the upper one
    (listing each direction's +(di, dj) neighbour first would pick 9, 12, 17, 18, 19)."""
    free = np.array([[1, 1, 1, 0], [1, 1, 1, 1], [1, 1, 0, 1], [1, 0, 0, 1], [1, 1, 1, 1]], bool)
    grid = make_grid(free, np.zeros(free.shape), 0.1)
    s, g = 9, 19
    path = A.astar_path(A.grid_graph(grid), s, g, A._octile(grid.shape, grid.resolution, g))
    assert path == nx.astar_path(nx_grid_graph(grid), s, g, heuristic=nx_octile(4, 0.1), weight="length")
    assert path == [9, 6, 11, 15, 19]


def test_walled_off_goal_raises_no_path():
    free = np.ones((6, 7), bool)
    free[:, 3] = False
    grid = make_grid(free, np.zeros(free.shape), 0.1)
    G = A.grid_graph(grid)
    s, g = 2 * 7 + 0, 2 * 7 + 6
    with pytest.raises(A.NoPath, match="no path on the occupancy grid: the goal is walled off by inflated obstacles"):
        A.astar_path(G, s, g, A._octile(grid.shape, grid.resolution, g))
    with pytest.raises(A.NoPath, match="walled off"):
        A.astar_polyline(grid, G, (0.25, 0.05), (0.25, 0.65), np.zeros((0, 2)), np.zeros(0))
