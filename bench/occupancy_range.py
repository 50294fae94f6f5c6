"""OctoMap insertion cost against the ray cut-off (`planning.occupancy.max_range_m`).

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.occupancy_range

The mission inserts a LiDAR scan into the OctoMap at 5 Hz (voxel-downsampled at half the map
resolution, as `Mission._on_keyframe` does) and a depth image at the same rate. Each ray is
traced to its end or to the cut-off, so the cost grows with the cut-off. This bench casts
16 × 1024 rays (the simulated LiDAR's pattern) from 20 positions along a walk through the
synthetic arena of `bench.planner`, inserts each scan at each cut-off into its own map, and
reports the CPU time per insertion and how much of the floor around the path the map knows
(traversable or blocked columns within 4 m and 8 m of the path: what the planner's 3 m
trajectories and the recovery A* read). Times are thread CPU time: the machine is shared.

A second table, at the default cut-off, compares two ways of thinning a scan with inserting
every ray: a voxel grid of half the map resolution in the sensor frame and merging the ray
ends per map cell in the world frame (`occupancy.merge_endpoints`, the default), each inserted
into its own map, and counts
the cells whose state differs from the every-ray map's. A third table times insertion with
OctoMap's inner nodes updated at once against lazily (`occupancy.lazy_inner_updates`).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from bench._common import markdown_table, save_results
from msotq.config.planning import PlanningConfig
from msotq.geometry import voxel_downsample
from msotq.planning.occupancy import TRAV_UNKNOWN, OccupancyMap
from msotq.planning.synthetic import arena, cast_rays, lidar_directions


def known_within(occ: OccupancyMap, path_xy: np.ndarray, radius_m: float) -> float:
    """Fraction of the grid columns within radius_m of the path that are not unknown."""
    g = occ.grid
    nx, ny = g.shape
    centres = g.cell_centre(*np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij"))
    d = np.min(np.linalg.norm(centres[:, :, None, :] - path_xy[None, None], axis=-1), axis=2)
    near = d <= radius_m
    return float(np.mean(g.classes[near] != TRAV_UNKNOWN))


def merge_table(cfg: PlanningConfig, clouds: list, path: np.ndarray) -> list[dict]:
    """Every ray, sensor-frame voxels of half the map resolution, and ray ends merged per map
    cell, at the default cut-off, each into its own map; prints the table and returns its rows.
    The map from every ray is the reference the other two are compared with, cell by cell."""
    res_m = cfg.occupancy.resolution_m
    modes = (("every ray", False, 0), ("sensor-frame voxels of half the resolution", False, 1),
             ("ends merged per map cell", True, 0))
    out, rows, reference = [], [], None
    for name, merge, which in modes:
        occ = OccupancyMap.from_config(cfg.occupancy.model_copy(update={"merge_endpoints": merge}))
        cpu, n_in = [], []
        for o, half, raw in clouds:
            pts = half if which else raw
            c0 = time.thread_time()
            occ.update(pts, o, refresh=False)
            cpu.append(time.thread_time() - c0)
            n_in.append(len(voxel_downsample(pts, res_m)) if merge else len(pts))
        occ.refresh()
        if reference is None:
            reference = occ.cells.copy()
        r = {"mode": name, "merge_endpoints": merge, "rays_per_scan": float(np.mean(n_in)),
             "cpu_ms_median": 1e3 * float(np.median(cpu)), "cpu_ms_mean": 1e3 * float(np.mean(cpu)),
             "known_within_4m": known_within(occ, path, 4.0), "known_within_8m": known_within(occ, path, 8.0),
             "occupied_cells": int(np.sum(occ.cells == 1)),
             "cells_differing_from_every_ray": int(np.sum(occ.cells != reference)),
             "occupied_differing_from_every_ray": int(np.sum((occ.cells == 1) != (reference == 1)))}
        out.append(r)
    for r in out:
        r["cpu_ratio_to_every_ray"] = r["cpu_ms_mean"] / out[0]["cpu_ms_mean"]
        rows.append([r["mode"], round(r["rays_per_scan"]), r["cpu_ms_median"], r["cpu_ms_mean"],
                     r["cpu_ratio_to_every_ray"], f"{100 * r['known_within_4m']:.1f} %",
                     f"{100 * r['known_within_8m']:.1f} %", r["occupied_cells"], r["cells_differing_from_every_ray"],
                     r["occupied_differing_from_every_ray"]])
    print(markdown_table(["thinning", "rays per scan", "median CPU ms", "mean CPU ms", "CPU / every ray",
                          "known ≤ 4 m of the path", "known ≤ 8 m of the path", "occupied cells",
                          f"cells ≠ every ray (of {reference.size})", "occupied ≠ every ray"], rows))
    return out


def lazy_table(cfg: PlanningConfig, clouds: list, path: np.ndarray) -> list[dict]:
    """Insertion with the inner nodes updated at once against lazily (`lazy_inner_updates`),
    default cut-off and merging, the two maps taking turns on each scan so that machine load
    falls on both alike; the two caches must agree cell for cell."""
    maps = {lazy: OccupancyMap.from_config(cfg.occupancy.model_copy(update={"lazy_inner_updates": lazy}))
            for lazy in (False, True)}
    cpu: dict[bool, list[float]] = {False: [], True: []}
    for o, _, raw in clouds:
        for lazy, occ in maps.items():
            c0 = time.thread_time()
            occ.update(raw, o, refresh=False)
            cpu[lazy].append(time.thread_time() - c0)
    for occ in maps.values():
        occ.refresh()
    differ = int(np.sum(maps[True].cells != maps[False].cells))
    out, rows = [], []
    for lazy in (False, True):
        r = {"lazy_inner_updates": lazy, "cpu_ms_median": 1e3 * float(np.median(cpu[lazy])),
             "cpu_ms_mean": 1e3 * float(np.mean(cpu[lazy])), "cells_differing": differ}
        r["cpu_ratio_to_eager"] = r["cpu_ms_mean"] / (1e3 * float(np.mean(cpu[False])))
        out.append(r)
        rows.append(["lazy" if lazy else "at once", r["cpu_ms_median"], r["cpu_ms_mean"], r["cpu_ratio_to_eager"], differ])
    print(markdown_table(["inner nodes", "median CPU ms", "mean CPU ms", "CPU / at once",
                          f"cells ≠ (of {maps[True].cells.size})"], rows))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ranges", type=float, nargs="+", default=[6.0, 8.0, 10.0, 12.0])
    ap.add_argument("--scans", type=int, default=20)
    args = ap.parse_args(argv)
    cfg = PlanningConfig()
    world = arena(20.0, blocks=14, seed=0)
    dirs = lidar_directions(azimuth_steps=1024)
    # A walk from the south-west to the north-east corner region, through the blocks.
    s = np.linspace(0.0, 1.0, args.scans)
    path = np.column_stack([-7.0 + 14.0 * s, -6.0 + 12.0 * s + 1.5 * np.sin(6.0 * s)])
    clouds = []
    for xy in path:
        o = np.array([xy[0], xy[1], 0.35])
        pts = cast_rays(world, o, dirs, 30.0)  # the full cloud; each map cuts it at its own range
        raw = pts[np.all(np.isfinite(pts), axis=1)]
        # The bench's sensor frame is the world frame shifted to o (the arena's walk is level).
        half = voxel_downsample(raw - o, 0.5 * cfg.occupancy.resolution_m) + o
        clouds.append((o, half, raw))
    rows, results = [], []
    for r in args.ranges:
        occ = OccupancyMap.from_config(cfg.occupancy.model_copy(update={"max_range_m": r, "merge_endpoints": False}))
        cpu = []
        for o, pts, _ in clouds:
            c0 = time.thread_time()
            occ.update(pts, o, refresh=False)
            cpu.append(time.thread_time() - c0)
        occ.refresh()
        k4, k8 = known_within(occ, path, 4.0), known_within(occ, path, 8.0)
        res = {"max_range_m": r, "insertions": len(cpu), "points_per_scan": float(np.mean([len(p) for _, p, _ in clouds])),
               "cpu_ms_median": 1e3 * float(np.median(cpu)), "cpu_ms_mean": 1e3 * float(np.mean(cpu)),
               "known_within_4m": k4, "known_within_8m": k8}
        results.append(res)
        rows.append([r, res["insertions"], round(res["points_per_scan"]), res["cpu_ms_median"], res["cpu_ms_mean"],
                     f"{100 * k4:.1f} %", f"{100 * k8:.1f} %"])
    base = results[-1]["cpu_ms_mean"]
    for row, res in zip(rows, results):
        res["cpu_ratio_to_longest"] = res["cpu_ms_mean"] / base
        row.append(res["cpu_ratio_to_longest"])
    print(markdown_table(["max range [m]", "insertions", "points per scan", "median CPU ms", "mean CPU ms",
                          "known ≤ 4 m of the path", "known ≤ 8 m of the path", "CPU / longest range"], rows))
    merge = merge_table(cfg, clouds, path)
    lazy = lazy_table(cfg, clouds, path)
    p = save_results("occupancy_range", {"world": "bench.planner's synthetic 20 m arena, 14 blocks",
                                         "rays_per_scan": int(len(dirs)), "results": results, "merge": merge,
                                         "lazy": lazy})
    print(f"saved {p}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
