"""Target-loss recovery: A* on the 2D traversability projection of the OctoMap.

The paper's future work asks for "a robust global planner to reduce the risk of target
loss". When the tracker reports LOST, the planner drives to the last seen (or predicted)
target position along an A* path, then scans for the target on arrival.
"""

from __future__ import annotations

import heapq

import numpy as np

from msotq.planning.occupancy import TRAV_UNKNOWN, TraversabilityGrid
from msotq.planning.scoring import footprint_ok

_STEPS = [(1, 0, 1.0), (-1, 0, 1.0), (0, 1, 1.0), (0, -1, 1.0),
          (1, 1, np.sqrt(2)), (1, -1, np.sqrt(2)), (-1, 1, np.sqrt(2)), (-1, -1, np.sqrt(2))]


def step_costs(grid: TraversabilityGrid, robot_radius_m: float, unknown_cell_cost: float,
               comfort_clearance_m: float | None = None, near_obstacle_cost: float = 0.0) -> np.ndarray:
    """Cost of entering each cell: 1 free, `unknown_cell_cost` unknown, inf within the robot radius of a
    block, up to `near_obstacle_cost` more under `comfort_clearance_m`; all >= 1 so octile stays admissible."""
    cost = np.where(grid.classes == TRAV_UNKNOWN, unknown_cell_cost, 1.0)
    if comfort_clearance_m is not None and comfort_clearance_m > robot_radius_m and near_obstacle_cost > 0:
        short = np.clip((comfort_clearance_m - grid.clearance_m) / (comfort_clearance_m - robot_radius_m), 0.0, 1.0)
        cost = cost + near_obstacle_cost * short
    return np.where(footprint_ok(grid.clearance_m, grid.classes, robot_radius_m), cost, np.inf)


def nearest_passable(cost: np.ndarray, ij: tuple[int, int], max_cells: int) -> tuple[int, int] | None:
    """The passable cell nearest to ij within max_cells (ij itself if passable)."""
    i0, j0 = ij
    lo_i, lo_j = max(0, i0 - max_cells), max(0, j0 - max_cells)
    sub = cost[lo_i: i0 + max_cells + 1, lo_j: j0 + max_cells + 1]
    ii, jj = np.nonzero(np.isfinite(sub))
    if ii.size == 0:
        return None
    k = int(np.argmin((ii + lo_i - i0) ** 2 + (jj + lo_j - j0) ** 2))
    return int(ii[k] + lo_i), int(jj[k] + lo_j)


def astar(cost: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]] | None:
    """8-connected A* with the octile heuristic (admissible: every step costs >= 1 per cell).
    The start cell may be impassable (the robot can stand near a wall); the path leaves it."""
    nx, ny = cost.shape
    g = np.full(cost.shape, np.inf)
    parent = -np.ones(cost.shape + (2,), dtype=np.int64)
    g[start] = 0.0
    gi, gj = goal

    def h(i: int, j: int) -> float:
        di, dj = abs(i - gi), abs(j - gj)
        return (di + dj) + (np.sqrt(2) - 2) * min(di, dj)

    heap = [(h(*start), 0.0, start)]
    closed = np.zeros(cost.shape, dtype=bool)
    while heap:
        _, gc, (i, j) = heapq.heappop(heap)
        if closed[i, j]:
            continue
        closed[i, j] = True
        if (i, j) == goal:
            path = [(i, j)]
            while (i, j) != start:
                i, j = parent[i, j]
                path.append((int(i), int(j)))
            return path[::-1]
        for di, dj, w in _STEPS:
            a, b = i + di, j + dj
            if 0 <= a < nx and 0 <= b < ny and not closed[a, b] and np.isfinite(cost[a, b]):
                ng = gc + w * cost[a, b]
                if ng < g[a, b]:
                    g[a, b] = ng
                    parent[a, b] = (i, j)
                    heapq.heappush(heap, (ng + h(a, b), ng, (a, b)))
    return None


def plan_path(grid: TraversabilityGrid, start_xy: np.ndarray, goal_xy: np.ndarray, robot_radius_m: float,
              unknown_cell_cost: float, goal_search_m: float = 1.0, margin_m: float = 5.0,
              comfort_clearance_m: float | None = None, near_obstacle_cost: float = 0.0) -> np.ndarray | None:
    """A collision-free path (P, 2) of cell centres from start to (near) goal, or None, searched within
    start and goal's box grown by `margin_m` so that an unreachable goal does not expand the whole map."""
    cost = step_costs(grid, robot_radius_m, unknown_cell_cost, comfort_clearance_m, near_obstacle_cost)
    si, sj, s_in = grid.cell_of(np.asarray(start_xy, dtype=np.float64))
    gi, gj, g_in = grid.cell_of(np.asarray(goal_xy, dtype=np.float64))
    if not (s_in and g_in):
        return None
    goal = nearest_passable(cost, (int(gi), int(gj)), int(np.ceil(goal_search_m / grid.resolution_m)))
    if goal is None:
        return None
    m = int(np.ceil(margin_m / grid.resolution_m))
    lo_i, lo_j = max(0, min(int(si), goal[0]) - m), max(0, min(int(sj), goal[1]) - m)
    hi_i, hi_j = max(int(si), goal[0]) + m + 1, max(int(sj), goal[1]) + m + 1
    cells = astar(cost[lo_i:hi_i, lo_j:hi_j], (int(si) - lo_i, int(sj) - lo_j), (goal[0] - lo_i, goal[1] - lo_j))
    if cells is None:
        return None
    ij = np.asarray(cells) + [lo_i, lo_j]
    path = grid.cell_centre(ij[:, 0], ij[:, 1])
    path[0] = np.asarray(start_xy)[:2]
    return path


# The reference faces a point this far ahead along the path: that smooths the staircase of
# A* cell centres into a heading the robot can follow.
HEADING_LOOKAHEAD_M = 0.4


def path_arc_length_m(path_xy: np.ndarray) -> np.ndarray:
    """Distance along the path at each vertex (n,), starting at 0."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path_xy, axis=0), axis=1))])


def path_point_ahead(path_xy: np.ndarray, s_along: np.ndarray, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """The path's point HEADING_LOOKAHEAD_M on from arc length s (clamped to the end): where a
    robot at s should face."""
    ahead = np.minimum(np.asarray(s) + HEADING_LOOKAHEAD_M, s_along[-1])
    return np.interp(ahead, s_along, path_xy[:, 0]), np.interp(ahead, s_along, path_xy[:, 1])


def path_reference_poses(path_xy: np.ndarray, yaw0: float, speed_mps: float, dt_s: float,
                         n_samples: int, vertex_speed_mps: np.ndarray | None = None) -> np.ndarray:
    """Poses (n, 3) moving along the path, facing along it: at speed_mps, or at the speed
    given per path vertex (interpolated along the path) with `vertex_speed_mps`."""
    s_along = path_arc_length_m(path_xy)
    if vertex_speed_mps is None:
        s = np.minimum(speed_mps * dt_s * np.arange(n_samples), s_along[-1])
    else:
        v = np.asarray(vertex_speed_mps, dtype=np.float64)
        if v.shape != (len(path_xy),) or not np.all(v > 0):
            raise ValueError(f"path_reference_poses: vertex_speed_mps must be ({len(path_xy)},) and > 0, "
                             f"got shape {v.shape}")
        s = np.zeros(n_samples)
        for k in range(1, n_samples):  # explicit Euler along the path: speed where the sample is
            s[k] = min(s[k - 1] + float(np.interp(s[k - 1], s_along, v)) * dt_s, s_along[-1])
    x = np.interp(s, s_along, path_xy[:, 0])
    y = np.interp(s, s_along, path_xy[:, 1])
    if path_xy.shape[0] >= 2:
        ax, ay = path_point_ahead(path_xy, s_along, s)
        hx, hy = ax - x, ay - y
        yaw = np.where(np.hypot(hx, hy) > 1e-6, np.arctan2(hy, hx), np.nan)
        yaw = np.where(np.isnan(yaw), yaw0, yaw)
        for k in range(1, n_samples):
            if np.hypot(hx[k], hy[k]) <= 1e-6:
                yaw[k] = yaw[k - 1]
    else:
        yaw = np.full(n_samples, yaw0)
    yaw = np.unwrap(np.concatenate([[yaw0], yaw]))[1:]
    return np.stack([x, y, yaw], axis=1)
