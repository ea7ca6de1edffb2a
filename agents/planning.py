"""Geometry on the LiDAR's returns (whether a segment keeps clear of points) and a local path
planner: the way round an obstacle that the MPC, which sees only its horizon, cannot find (it
presses against a box while the person walks away).

:func:`plan_path` is A* on a grid laid over the robot and the goal (robot frame), a cell
blocked where a return lies within ``clearance_m`` of its centre, with 8 neighbours; cells
nearer than ``comfort_m`` to a return cost more, so the path keeps its distance where the way
is wide. :func:`waypoint` takes the farthest point of the path the robot sees in a straight
line (clear of every return by ``clearance_m``), up to ``reach_m`` away: the point to steer to.
"""

from __future__ import annotations

import heapq
import math
from typing import Any

import numpy as np
from numba import njit

from accompany_gym.config_base import ConfigError

_SQRT2 = math.sqrt(2.0)


def min_dist2(wx: np.ndarray, wy: np.ndarray, ex: Any, ey: Any, len2: float) -> float:
    """The smallest squared distance of points ``w`` (relative to segments' starts) to the
    segments ``e`` of squared length ``len2`` (broadcast)."""
    return float(np.min(min_dist2_each(wx, wy, ex, ey, len2)))


def min_dist2_each(wx: np.ndarray, wy: np.ndarray, ex: Any, ey: Any, len2: float) -> np.ndarray:
    """The squared distances of points ``w`` (relative to segments' starts) to the segments
    ``e`` of squared length ``len2``, each (broadcast shape)."""
    u = np.clip((wx * ex + wy * ey) / len2, 0.0, 1.0)
    gx, gy = wx - u * ex, wy - u * ey
    return gx * gx + gy * gy


def segment_clear(
    points_xy: np.ndarray, a: tuple[float, float], b: tuple[float, float], clearance_m: float
) -> bool:
    """No point of ``points_xy`` (N, 2) within ``clearance_m`` of the segment a-b."""
    pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return True
    ex, ey = b[0] - a[0], b[1] - a[1]
    wx, wy = pts[:, 0] - a[0], pts[:, 1] - a[1]
    d2 = min_dist2(wx, wy, ex, ey, max(ex * ex + ey * ey, 1e-12))
    return d2 > clearance_m * clearance_m


@njit(cache=True)
def _distance_field(
    pts: np.ndarray, x0: float, y0: float, cell_m: float, nx: int, ny: int, reach_m: float
) -> np.ndarray:
    """Per cell (nx, ny): the distance from its centre to the nearest point of ``pts``,
    ``reach_m`` where none is nearer."""
    near = np.full((nx, ny), reach_m)
    reach = int(math.ceil(reach_m / cell_m)) + 1
    for k in range(pts.shape[0]):
        px, py = pts[k, 0], pts[k, 1]
        ci = int(math.floor((px - x0) / cell_m))
        cj = int(math.floor((py - y0) / cell_m))
        for i in range(max(ci - reach, 0), min(ci + reach + 1, nx)):
            cx = x0 + (i + 0.5) * cell_m
            for j in range(max(cj - reach, 0), min(cj + reach + 1, ny)):
                cy = y0 + (j + 0.5) * cell_m
                d = math.sqrt((cx - px) ** 2 + (cy - py) ** 2)
                if d < near[i, j]:
                    near[i, j] = d
    return near


def plan_path(
    obstacles_xy: np.ndarray,
    goal_xy: tuple[float, float],
    clearance_m: float,
    comfort_m: float | None = None,
    cell_m: float = 0.1,
    margin_m: float = 1.5,
    goal_tolerance_m: float = 0.3,
    comfort_cost: float = 3.0,
) -> np.ndarray | None:
    """The shortest path (K, 2) from the robot (the origin) to within ``goal_tolerance_m`` of
    ``goal_xy`` that keeps ``clearance_m`` from every point of ``obstacles_xy`` (N, 2), all in
    one frame [m]; None when there is none inside the grid (the bounding box of the robot and
    the goal grown by ``margin_m``). Cells within ``comfort_m`` (default ``clearance_m`` +
    0.3 m) of a point cost up to ``1 + comfort_cost`` times their length. The path's first point
    is the origin, its last the goal cell's centre. A robot already inside ``clearance_m``
    may leave through the cells around it that are no nearer to the returns than it is."""
    if not (clearance_m >= 0.0 and cell_m > 0.0 and margin_m >= 0.0 and goal_tolerance_m >= 0.0):
        raise ConfigError(
            "plan_path: clearance_m, margin_m and goal_tolerance_m must be >= 0 and cell_m > 0 "
            f"[m], got {clearance_m}, {margin_m}, {goal_tolerance_m}, {cell_m}"
        )
    comfort = clearance_m + 0.3 if comfort_m is None else comfort_m
    gx, gy = float(goal_xy[0]), float(goal_xy[1])
    if not (math.isfinite(gx) and math.isfinite(gy)):
        raise ConfigError(f"plan_path: the goal must be finite, got {goal_xy!r}")
    x0 = min(0.0, gx) - margin_m
    y0 = min(0.0, gy) - margin_m
    nx = int(math.ceil((max(0.0, gx) + margin_m - x0) / cell_m))
    ny = int(math.ceil((max(0.0, gy) + margin_m - y0) / cell_m))
    pts = np.asarray(obstacles_xy, dtype=np.float64).reshape(-1, 2)
    soft = max(comfort, clearance_m + 1e-9)
    near = _distance_field(pts, x0, y0, cell_m, nx, ny, soft)
    blocked = near <= clearance_m
    extra = np.where(blocked, 0.0, (soft - near) / (soft - clearance_m))
    si, sj = int((0.0 - x0) / cell_m), int((0.0 - y0) / cell_m)
    if blocked[si, sj]:
        # A robot inside the clearance (brushing an obstacle) may leave it: within
        # ``clearance_m`` of itself, the cells no nearer to the returns than the robot is.
        here = float(np.min(np.hypot(pts[:, 0], pts[:, 1]))) if len(pts) else soft
        cx = x0 + (np.arange(nx)[:, None] + 0.5) * cell_m
        cy = y0 + (np.arange(ny)[None, :] + 0.5) * cell_m
        around = cx * cx + cy * cy <= (clearance_m + cell_m) ** 2
        blocked &= ~(around & (near >= here - 0.5 * cell_m))
        blocked[si, sj] = False
    goal, parent = _astar(
        blocked, extra, si, sj, gx, gy, x0, y0, cell_m, goal_tolerance_m, comfort_cost
    )
    if goal < 0:
        return None
    cells = [goal]
    while parent[cells[-1]] >= 0:
        cells.append(int(parent[cells[-1]]))
    idx = np.array(cells[::-1], dtype=np.int64)
    path = np.column_stack([x0 + (idx // ny + 0.5) * cell_m, y0 + (idx % ny + 0.5) * cell_m])
    path[0] = (0.0, 0.0)
    return path


@njit(cache=True)
def _astar(
    blocked: np.ndarray,
    extra: np.ndarray,
    si: int,
    sj: int,
    gx: float,
    gy: float,
    x0: float,
    y0: float,
    cell_m: float,
    tol_m: float,
    comfort_cost: float,
) -> tuple[int, np.ndarray]:
    """A* over the free cells from (si, sj) to any cell whose centre is within ``tol_m`` of
    (gx, gy); the heuristic (straight-line distance less the tolerance) never overestimates.
    Returns the goal cell's index (i * ny + j; -1: none reached) and every cell's parent."""
    nx, ny = blocked.shape
    tol2 = tol_m * tol_m
    best = np.full((nx, ny), np.inf)
    parent = np.full(nx * ny, -1, dtype=np.int64)
    done = np.zeros((nx, ny), dtype=np.bool_)
    best[si, sj] = 0.0
    cx, cy = x0 + (si + 0.5) * cell_m, y0 + (sj + 0.5) * cell_m
    heap = [(max(math.sqrt((cx - gx) ** 2 + (cy - gy) ** 2) - tol_m, 0.0), 0.0, si, sj)]
    di_ = (1, -1, 0, 0, 1, 1, -1, -1)
    dj_ = (0, 0, 1, -1, 1, -1, 1, -1)
    while len(heap) > 0:
        _, g, i, j = heapq.heappop(heap)
        if done[i, j]:
            continue
        done[i, j] = True
        cx, cy = x0 + (i + 0.5) * cell_m, y0 + (j + 0.5) * cell_m
        if (cx - gx) ** 2 + (cy - gy) ** 2 <= tol2:
            return i * ny + j, parent
        for n in range(8):
            di, dj = di_[n], dj_[n]
            a, b = i + di, j + dj
            if a < 0 or b < 0 or a >= nx or b >= ny or blocked[a, b] or done[a, b]:
                continue
            length = 1.0
            if di != 0 and dj != 0:
                if blocked[i + di, j] or blocked[i, j + dj]:
                    continue  # no corner cutting between two blocked cells
                length = _SQRT2
            ng = g + length * cell_m * (1.0 + comfort_cost * extra[a, b])
            if ng < best[a, b]:
                best[a, b] = ng
                parent[a * ny + b] = i * ny + j
                ax, ay = x0 + (a + 0.5) * cell_m, y0 + (b + 0.5) * cell_m
                hh = max(math.sqrt((ax - gx) ** 2 + (ay - gy) ** 2) - tol_m, 0.0)
                heapq.heappush(heap, (ng + hh, ng, a, b))
    return -1, parent


def waypoint(
    path: np.ndarray, obstacles_xy: np.ndarray, clearance_m: float, reach_m: float = 1.5
) -> tuple[float, float]:
    """The farthest point of ``path`` (K, 2; its first point the robot, the origin) that lies
    within ``reach_m`` of the robot and that the straight line from the robot to it keeps
    ``clearance_m`` from every point of ``obstacles_xy`` (a robot nearer than that to one:
    no nearer than it is); the path's second point when none farther is."""
    p = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    if len(p) < 2:
        return (float(p[0, 0]), float(p[0, 1]))
    pts = np.asarray(obstacles_xy, dtype=np.float64).reshape(-1, 2)
    if len(pts):  # inside the clearance already: no nearer than it is now
        clearance_m = min(clearance_m, float(np.min(np.hypot(pts[:, 0], pts[:, 1]))) - 1e-6)
    best = 1
    for k in range(1, len(p)):
        if p[k, 0] ** 2 + p[k, 1] ** 2 > reach_m * reach_m:
            break
        if segment_clear(pts, (0.0, 0.0), (float(p[k, 0]), float(p[k, 1])), clearance_m):
            best = k
    return float(p[best, 0]), float(p[best, 1])

