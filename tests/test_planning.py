"""The local path planner (agents/planning.py) against independent computations: Dijkstra
of scipy on the same grid graph, the exact shortest way round a wall, the clearance along the
path, and the straight-line waypoint."""

from __future__ import annotations

import math

import numpy as np
import pytest

from accompany_gym.config_base import ConfigError
from agents.planning import _distance_field, plan_path, waypoint


def _wall(x: float, y0: float, y1: float, n: int = 60) -> np.ndarray:
    return np.column_stack([np.full(n, x), np.linspace(y0, y1, n)])


def _min_dist(path: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return np.min(np.hypot(path[:, None, 0] - pts[None, :, 0], path[:, None, 1] - pts[None, :, 1]), axis=1)


def test_the_path_keeps_its_clearance_and_is_near_the_shortest_way_round_a_wall():
    wall = _wall(1.0, -1.0, 1.0)
    clearance = 0.35
    path = plan_path(wall, (2.5, 0.0), clearance, comfort_cost=0.0)
    assert path is not None
    assert tuple(path[0]) == (0.0, 0.0) and math.hypot(path[-1, 0] - 2.5, path[-1, 1]) <= 0.3
    # Every cell centre on it is clear (the start is the robot, clear as well here).
    assert np.all(_min_dist(path, wall) > clearance)
    # The exact shortest way to the tolerance circle passes the wall's end grown by the
    # clearance; the 8-connected grid is at most 8 % longer (22.5 degree directions) plus a cell.
    end = np.array([1.0, 1.0 + clearance])
    exact = np.hypot(*end) + np.hypot(2.5 - end[0], end[1]) - 0.3
    length = float(np.sum(np.hypot(*np.diff(path, axis=0).T)))
    assert exact - 0.1 <= length <= 1.09 * exact + 0.2, (length, exact)
    # Round the nearer end (the wall is symmetric: either; moved down it goes round the top).
    lower = plan_path(wall - [0.0, 0.5], (2.5, 0.0), clearance, comfort_cost=0.0)
    assert lower is not None and lower[:, 1].max() > 0.5 + clearance


def test_the_path_cost_equals_scipy_dijkstra_on_the_same_grid():
    """The A* cost (lengths weighted by the comfort term) against scipy's Dijkstra on the
    same 8-connected graph of free cells, on random scatters of returns."""
    sp = pytest.importorskip("scipy.sparse")
    csgraph = pytest.importorskip("scipy.sparse.csgraph")
    rng = np.random.default_rng(7)
    cell, clearance, comfort, cost, margin, tol = 0.1, 0.3, 0.6, 3.0, 1.0, 0.3
    checked = 0
    for trial in range(12):
        pts = rng.uniform([-0.5, -1.5], [3.0, 1.5], (rng.integers(5, 40), 2))
        goal = (2.6, float(rng.uniform(-1.0, 1.0)))
        # The robot and the goal start clear.
        pts = pts[(np.hypot(pts[:, 0], pts[:, 1]) > 0.6) & (np.hypot(pts[:, 0] - goal[0], pts[:, 1] - goal[1]) > 0.7)]
        path = plan_path(pts, goal, clearance, comfort, cell, margin, tol, cost)
        # The same grid, built here.
        x0, y0 = min(0.0, goal[0]) - margin, min(0.0, goal[1]) - margin
        nx = int(math.ceil((max(0.0, goal[0]) + margin - x0) / cell))
        ny = int(math.ceil((max(0.0, goal[1]) + margin - y0) / cell))
        cx = x0 + (np.arange(nx) + 0.5) * cell
        cy = y0 + (np.arange(ny) + 0.5) * cell
        gx, gy = np.meshgrid(cx, cy, indexing="ij")
        d = np.min(np.hypot(gx[..., None] - pts[:, 0], gy[..., None] - pts[:, 1]), axis=2)
        free = d > clearance
        extra = np.where(d < comfort, (comfort - d) / (comfort - clearance), 0.0)
        rows, cols, w = [], [], []
        for i in range(nx):
            for j in range(ny):
                if not free[i, j]:
                    continue
                for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)):
                    a, b = i + di, j + dj
                    if not (0 <= a < nx and 0 <= b < ny and free[a, b]):
                        continue
                    if di and dj and not (free[i + di, j] and free[i, j + dj]):
                        continue
                    rows.append(i * ny + j)
                    cols.append(a * ny + b)
                    w.append(math.hypot(di, dj) * cell * (1.0 + cost * extra[a, b]))
        graph = sp.csr_matrix((w, (rows, cols)), shape=(nx * ny, nx * ny))
        si, sj = int(-x0 / cell), int(-y0 / cell)
        dist = csgraph.dijkstra(graph, indices=si * ny + sj)
        goal_cells = ((gx - goal[0]) ** 2 + (gy - goal[1]) ** 2 <= tol * tol).ravel()
        best = float(np.min(dist[goal_cells]))
        if not math.isfinite(best):
            assert path is None
            continue
        assert path is not None
        # The planned path's cost along its cells (the first step from the robot's cell).
        ij = np.column_stack([np.floor((path[:, 0] - x0) / cell), np.floor((path[:, 1] - y0) / cell)]).astype(int)
        ij[0] = (si, sj)
        got = sum(
            math.hypot(*(ij[k + 1] - ij[k])) * cell * (1.0 + cost * extra[ij[k + 1][0], ij[k + 1][1]])
            for k in range(len(ij) - 1)
        )
        assert got == pytest.approx(best, rel=1e-9, abs=1e-9), trial
        checked += 1
    assert checked >= 9  # found paths, each of the optimal cost


def test_no_way_out_gives_none_and_a_robot_brushing_an_obstacle_can_leave():
    ring = np.column_stack([np.cos(t := np.linspace(0, 2 * np.pi, 200)) * 2.0, np.sin(t) * 2.0])
    assert plan_path(ring, (4.0, 0.0), 0.3) is None
    # The robot 0.2 m from a wall in front (inside the 0.35 m clearance), the goal beyond it.
    wall = _wall(0.2, -1.0, 1.0)
    path = plan_path(wall, (1.5, 0.0), 0.35)
    assert path is not None
    d = _min_dist(path, wall)
    assert np.all(d[1:] >= 0.2 - 0.05 - 1e-9)  # never nearer than it was (half a cell)
    assert np.all(d[d.size // 2:] > 0.35) or d[-1] > 0.35


def test_distance_field_is_the_nearest_return():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-1, 1, (25, 2))
    near = _distance_field(pts, -1.0, -1.0, 0.1, 20, 20, 0.5)
    c = -1.0 + (np.arange(20) + 0.5) * 0.1
    gx, gy = np.meshgrid(c, c, indexing="ij")
    exact = np.min(np.hypot(gx[..., None] - pts[:, 0], gy[..., None] - pts[:, 1]), axis=2)
    np.testing.assert_allclose(near, np.minimum(exact, 0.5), rtol=0, atol=1e-12)


def test_waypoint_is_the_farthest_point_in_sight():
    wall = _wall(1.0, -1.0, 1.0)
    path = plan_path(wall, (2.5, 0.0), 0.35)
    assert path is not None
    wx, wy = waypoint(path, wall, 0.3, reach_m=10.0)
    k = int(np.argmin(np.hypot(path[:, 0] - wx, path[:, 1] - wy)))
    seg = np.linspace([0.0, 0.0], [wx, wy], 200)
    assert np.min(_min_dist(seg, wall)) > 0.3
    if k + 1 < len(path):  # the next point along is out of sight
        nxt = np.linspace([0.0, 0.0], path[k + 1], 200)
        assert np.min(_min_dist(nxt, wall)) <= 0.3
    near = waypoint(path, wall, 0.3, reach_m=0.5)
    assert math.hypot(*near) <= 0.5 + 1e-9


def test_bad_input_is_refused():
    with pytest.raises(ConfigError, match="cell_m"):
        plan_path(np.zeros((0, 2)), (1.0, 0.0), 0.3, cell_m=0.0)
    with pytest.raises(ConfigError, match="finite"):
        plan_path(np.zeros((0, 2)), (math.nan, 0.0), 0.3)
    free = plan_path(np.zeros((0, 2)), (2.0, 0.0), 0.3)
    assert free is not None and free[-1, 0] >= 1.7 - 1e-9
