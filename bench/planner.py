"""Planner cycle time on a map of the whole arena, with the full peacock library.

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.planner

A synthetic 20 m arena with blocks is scanned into the OctoMap from nine sensor
positions (ray insertion, 16 × 720 rays each). Then the planner runs cycles from random
free poses toward random moving targets with their velocity (scoring M over the 6 × 37
trajectories × 36 samples, D toward the predicted target, S = M ∘ D, selection, ESCAPE
when nothing is valid; an A* carrot at 1 Hz when the target is behind an
obstacle), A* paths between random free cells (recovery), and, for comparison, the
same trajectory samples queried cell by cell through pyoctomap instead of the cache.
The map rows time each scan's update, the incremental cache refresh after it, and the
full leaf-walk rebuild it replaces, on the same tree (the bench checks that both give the
same cache). Times are thread CPU time (the machine is shared) and wall time.
"""

from __future__ import annotations

import os
import time

import numpy as np

from bench._common import markdown_table, save_results
from msotq.config.planning import PlanningConfig
from msotq.planning.occupancy import TRAVERSABLE, OccupancyMap
from msotq.planning.peacock import to_world
from msotq.planning.planner import Planner, PlannerMode
from msotq.planning.recovery import plan_path
from msotq.planning.synthetic import arena, cast_rays, lidar_directions
from msotq.types import PoseEstimate, TargetState, TrackStatus


def pose(x: np.ndarray, t: float) -> PoseEstimate:
    T = np.eye(4)
    T[:2, :2] = [[np.cos(x[2]), -np.sin(x[2])], [np.sin(x[2]), np.cos(x[2])]]
    T[:2, 3] = x[:2]
    return PoseEstimate(t, T)


def stats(samples_s: list[float]) -> tuple[float, float, float]:
    a = 1e3 * np.asarray(samples_s)
    return float(np.median(a)), float(np.percentile(a, 95)), float(a.max())


class Timer:
    """Wall and thread-CPU time of a block (the machine is shared: CPU time is the figure)."""

    def __init__(self) -> None:
        self.wall: list[float] = []
        self.cpu: list[float] = []

    def __enter__(self) -> "Timer":
        self._c0, self._t0 = time.thread_time(), time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall.append(time.perf_counter() - self._t0)
        self.cpu.append(time.thread_time() - self._c0)

    def row(self, name: str) -> list:
        return [name, len(self.wall), *stats(self.cpu), *stats(self.wall)]


def main() -> None:
    cfg = PlanningConfig()
    rng = np.random.default_rng(0)
    world = arena(20.0, blocks=14, seed=0)
    occ = OccupancyMap.from_config(cfg.occupancy)
    dirs = lidar_directions(azimuth_steps=720)
    insert_t, refresh_t, rebuild_t, refresh_cells = Timer(), Timer(), Timer(), []
    for x in (-6.0, 0.0, 6.0):
        for y in (-6.0, 0.0, 6.0):
            o = np.array([x, y, 0.35])
            pts = cast_rays(world, o, dirs, cfg.occupancy.max_range_m)
            with insert_t:
                occ.update(pts, o, refresh=False)  # insertPointCloud + the C++ ray-cell sets
            with refresh_t:
                refresh_cells.append(occ.refresh())
            incremental = occ.cells.copy()
            with rebuild_t:
                occ.rebuild()  # the full leaf walk, for comparison
            assert np.array_equal(incremental, occ.cells), "incremental cache differs from the leaf walk"
    prune_t = Timer()
    with prune_t:
        n_pruned = occ.prune()
    grid = occ.grid
    free = np.argwhere((grid.classes == TRAVERSABLE) & (grid.clearance_m > 0.6))
    planner = Planner.from_config(cfg, occ)
    # 40 episodes of 10 cycles at 10 Hz: the robot and the target each move 5 cm per cycle,
    # so a target behind an obstacle costs one A* (carrot path) per second, as in operation.
    track_t, astar_cycles, modes = Timer(), 0, []
    k = 0
    for _ in range(40):
        c = free[rng.integers(len(free))]
        x = np.array([*grid.cell_centre(c[0], c[1]), rng.uniform(-np.pi, np.pi)])
        g = free[rng.integers(len(free))]
        tgt = np.array([*grid.cell_centre(g[0], g[1]), 0.3])
        step_tgt = 0.05 * np.array([*rng.normal(size=2), 0.0])
        for _ in range(10):
            k += 1
            t = 0.1 * k
            ts = TargetState(t, TrackStatus.VISIBLE, tgt, step_tgt / 0.1, np.eye(6), t, tgt)
            path_stamp = planner.path_stamp_s
            with track_t:
                res = planner.plan(pose(x, t), ts)
            astar_cycles += planner.path_stamp_s != path_stamp
            modes.append(res.mode)
            x = x + 0.05 * np.array([np.cos(x[2]), np.sin(x[2]), 0.0])
            tgt = tgt + step_tgt
    astar_t, found = Timer(), 0
    for _ in range(30):
        a, b = free[rng.integers(len(free))], free[rng.integers(len(free))]
        with astar_t:
            path = plan_path(grid, grid.cell_centre(a[0], a[1]), grid.cell_centre(b[0], b[1]),
                             cfg.scoring.robot_radius_m, cfg.recovery.unknown_cell_cost)
        found += path is not None
    # The same trajectory samples queried through pyoctomap one by one (what the cache avoids).
    samples = to_world(planner.library.poses_body, np.array([0.0, 0.0, 0.0]))[..., :2].reshape(-1, 2)
    pts = np.column_stack([samples, np.full(len(samples), 0.3)])
    per_cell_t = Timer()
    with per_cell_t:
        for p in pts:
            node = occ.tree.search(p)
            if node is not None:
                occ.tree.isNodeOccupied(node)
    R, C, K = planner.library.poses_body.shape[:3]

    n_track = sum(m == PlannerMode.TRACK for m in modes)
    n_escape = sum(m == PlannerMode.ESCAPE for m in modes)
    rows = [
        track_t.row(f"planner cycle (TRACK or ESCAPE: M, D, S, select; A* carrot when blocked), "
                    f"{R} × {C} × {K} samples"),
        astar_t.row("A* recovery path, arena grid"),
        insert_t.row("map: update = insertPointCloud + ray-cell sets (C++), 16 × 720 rays"),
        refresh_t.row(f"map: incremental cache refresh (median {int(np.median(refresh_cells))} cells read back "
                      "+ 2.5D projection + clearance)"),
        rebuild_t.row("map: full cache rebuild (walk every leaf + projection): the previous refresh"),
        prune_t.row(f"map: prune pass over the whole tree ({n_pruned} nodes left to prune)"),
        per_cell_t.row(f"pyoctomap per-cell queries of the same {len(pts)} samples (no cache)"),
    ]
    headers = ["operation", "runs", "median CPU ms", "p95 CPU ms", "max CPU ms", "median wall ms", "p95 wall ms",
               "max wall ms"]
    print(markdown_table(headers, rows))
    print(f"\nTRACK cycles: {n_track}/{len(modes)}, ESCAPE {n_escape} (others STOP within the following distance); "
          f"cycles that ran A* for a carrot: {astar_cycles}; "
          f"A* found {found}/{len(astar_t.wall)} paths; grid {grid.shape} at {grid.resolution_m} m; "
          f"load average {os.getloadavg()}")
    save_results("planner", {"rows": [dict(zip(headers, r)) for r in rows], "grid_shape": grid.shape,
                             "nodes_pruned": n_pruned, "track_cycles": n_track, "escape_cycles": n_escape, "astar_cycles": astar_cycles, "astar_found": found, "load_average": os.getloadavg(),
                             "library_shape": planner.library.shape, "samples_per_trajectory":
                             int(planner.library.poses_body.shape[2])})


if __name__ == "__main__":
    main()
