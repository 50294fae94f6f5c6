"""Synthetic box worlds and a ray-cast LiDAR for planner tests and benchmarks.

Not used by the live planner (which maps real or simulated scans); this exists so tests
and `bench/` can build an OctoMap through the same ray insertion without the simulator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from msotq.config.planning import OccupancyConfig
from msotq.planning.occupancy import BLOCKED, FREE, OCCUPIED, OccupancyMap, body_band


@dataclass(frozen=True)
class BoxWorld:
    boxes_m: np.ndarray  # (B, 6): xmin ymin zmin xmax ymax zmax
    floor_z_m: float = 0.0


def wall(x0: float, y0: float, x1: float, y1: float, thickness_m: float = 0.2, height_m: float = 1.0) -> np.ndarray:
    """An axis-aligned wall between two corners (one row of BoxWorld.boxes_m)."""
    h = 0.5 * thickness_m
    return np.array([min(x0, x1) - h, min(y0, y1) - h, 0.0, max(x0, x1) + h, max(y0, y1) + h, height_m])


def arena(size_m: float = 20.0, blocks: int = 14, seed: int = 0) -> BoxWorld:
    """A square arena with perimeter walls and random blocks (like sim's default scenario)."""
    rng = np.random.default_rng(seed)
    a = 0.5 * size_m
    boxes = [wall(-a, -a, a, -a), wall(-a, a, a, a), wall(-a, -a, -a, a), wall(a, -a, a, a)]
    for _ in range(blocks):
        c = rng.uniform(-a + 2, a - 2, size=2)
        if np.hypot(*c) < 2.5:  # keep the start area clear
            continue
        w = rng.uniform(0.4, 1.2, size=2)
        boxes.append(np.array([c[0] - w[0] / 2, c[1] - w[1] / 2, 0.0, c[0] + w[0] / 2, c[1] + w[1] / 2, 0.8]))
    return BoxWorld(np.array(boxes))


def lidar_directions(n_beams: int = 16, vertical_fov_deg: float = 30.0, azimuth_steps: int = 720) -> np.ndarray:
    el = np.deg2rad(np.linspace(-vertical_fov_deg / 2, vertical_fov_deg / 2, n_beams))
    az = np.linspace(-np.pi, np.pi, azimuth_steps, endpoint=False)
    A, E = np.meshgrid(az, el)
    return np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)


def cast_rays(world: BoxWorld, origin_m: np.ndarray, directions: np.ndarray, max_range_m: float) -> np.ndarray:
    """Hit points of unit rays against the boxes and the floor; rays that hit nothing within
    range are dropped (as a LiDAR returns nothing)."""
    o = np.asarray(origin_m, dtype=np.float64)
    d = directions
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t0 = (world.boxes_m[None, :, :3] - o) * inv[:, None, :]
        t1 = (world.boxes_m[None, :, 3:] - o) * inv[:, None, :]
        tmin = np.nanmax(np.minimum(t0, t1), axis=2)
        tmax = np.nanmin(np.maximum(t0, t1), axis=2)
        hit = (tmax >= np.maximum(tmin, 0.0)) & (tmin > 0)
        t_box = np.where(hit, tmin, np.inf).min(axis=1)
        t_floor = np.where(d[:, 2] < -1e-9, (world.floor_z_m - o[2]) / d[:, 2], np.inf)
    t = np.minimum(t_box, t_floor)
    keep = t <= max_range_m
    return o + d[keep] * t[keep, None]


def map_world(occupancy: OccupancyMap, world: BoxWorld, origins_m: np.ndarray,
              azimuth_steps: int = 720, max_range_m: float | None = None) -> None:
    """Scan `world` from each origin (a 16-beam, ±15° LiDAR) into the map: ray insertion
    through known sensor poses (a test fixture: the live system uses the SLAM pose)."""
    dirs = lidar_directions(azimuth_steps=azimuth_steps)
    rng = occupancy.cfg.max_range_m if max_range_m is None else max_range_m
    for o in np.atleast_2d(origins_m):
        occupancy.update(cast_rays(world, o, dirs, rng), o)


def box_at(centre_xy_m: np.ndarray, size_m: tuple[float, float, float], floor_z_m: float = 0.0) -> np.ndarray:
    """An axis-aligned box standing on the floor (one row of BoxWorld.boxes_m): length, width, height."""
    cx, cy = float(centre_xy_m[0]), float(centre_xy_m[1])
    lx, ly, lz = size_m
    return np.array([cx - lx / 2, cy - ly / 2, floor_z_m, cx + lx / 2, cy + ly / 2, floor_z_m + lz])


def walk_through(occupancy: OccupancyMap, static: np.ndarray, mover: tuple[float, float, float],
                 path_m: np.ndarray, speed_mps: float, origins_m: np.ndarray, scan_rate_hz: float,
                 insert_rate_hz: float, duration_s: float, hold_s: float = 0.0, azimuth_steps: int = 720,
                 sensor_range_m: float = 30.0) -> dict:
    """Scan `static` boxes and a `mover` (l, w, h) that stands `hold_s` then walks `path_m` at `speed_mps`,
    inserting at `insert_rate_hz`; returns {'t_s': (T,), 'cells': [(nx, ny, nz) int8], 'mover_xy': (T, 2)}."""
    dirs = lidar_directions(azimuth_steps=azimuth_steps)
    a, b = np.asarray(path_m, dtype=np.float64)
    length_m = float(np.linalg.norm(b - a))
    origins_m = np.atleast_2d(np.asarray(origins_m, dtype=np.float64))
    n = int(round(duration_s * scan_rate_hz))
    out: dict = {"t_s": [], "cells": [], "mover_xy": []}
    last_insert_s = -np.inf
    for k in range(n):
        t = k / scan_rate_hz
        if t - last_insert_s < 1.0 / insert_rate_hz - 1e-9:
            continue
        last_insert_s = t
        s = min(1.0, speed_mps * max(0.0, t - hold_s) / max(length_m, 1e-9))
        xy = a + (b - a) * s
        f = t / max(duration_s, 1e-9) * (len(origins_m) - 1)
        i = min(int(f), len(origins_m) - 2) if len(origins_m) > 1 else 0
        o = origins_m[0] if len(origins_m) == 1 else origins_m[i] + (origins_m[i + 1] - origins_m[i]) * (f - i)
        world = BoxWorld(np.vstack([static, box_at(xy, mover)]))
        occupancy.update(cast_rays(world, o, dirs, sensor_range_m), o)
        out["t_s"].append(t)
        out["cells"].append(occupancy.cells.copy())
        out["mover_xy"].append(xy)
    out["t_s"] = np.asarray(out["t_s"])
    out["mover_xy"] = np.asarray(out["mover_xy"])
    return out


def clearing_times_s(occupancy: OccupancyMap, run: dict, mover_lw_m: tuple[float, float],
                     z_range_m: tuple[float, float]) -> np.ndarray:
    """For each cell with its centre in `z_range_m` that was OCCUPIED while the mover covered it (`walk_through`'s
    `run`), the time from the mover's footprint leaving it to the cache calling it FREE (inf: never)."""
    cells, t, xy = np.stack(run["cells"]), run["t_s"], run["mover_xy"]
    res, lo = occupancy.cfg.resolution_m, occupancy.grid.origin_xy_m
    half = 0.5 * np.asarray(mover_lw_m) + 0.5 * res  # a cell centre this near the mover's centre overlaps it
    out = []
    z = occupancy.z_centres_m
    ii, jj, kk = np.nonzero((cells == OCCUPIED).any(axis=0) & ((z > z_range_m[0]) & (z <= z_range_m[1]))[None, None, :])
    for i, j, k in zip(ii, jj, kk):
        c = lo + (np.array([i, j]) + 0.5) * res
        covered = np.all(np.abs(xy - c) < half, axis=1)
        if not covered.any() or covered[-1]:
            continue  # a hit off the mover (the floor's edge, a wall), or where it still stands
        left = int(np.flatnonzero(covered).max()) + 1
        free = np.flatnonzero(cells[left:, i, j, k] == FREE)
        out.append(t[left + free[0]] - t[left - 1] if free.size else np.inf)
    return np.asarray(out)


LIDAR_RATE_HZ = 10.0  # the simulated LiDAR's sweep rate
SENSOR_Z_M = 0.43  # the A1's LiDAR above the floor
PERSON_M = (0.4, 0.4, 1.7)


def arena_walls(half_m: float = 9.0, height_m: float = 2.0) -> list[np.ndarray]:
    a = half_m
    return [wall(-a, -a, a, -a, height_m=height_m), wall(-a, a, a, a, height_m=height_m),
            wall(-a, -a, -a, a, height_m=height_m), wall(a, -a, a, a, height_m=height_m)]


def person_clearing_s(cfg: OccupancyConfig, insert_hz: float, hold_s: float, moving: bool) -> tuple[float, float]:
    """The slowest walked-through cell's time from the person leaving it to FREE, s: in the body band
    (what the planner reads), and up to 0.8 m (what the follower's static test reads)."""
    m = OccupancyMap(cfg)
    origins = np.array([[-1.0, -1.0, SENSOR_Z_M], [0.5, 1.0, SENSOR_Z_M]]) if moving else \
        np.array([[0.0, 0.0, SENSOR_Z_M]])
    run = walk_through(m, np.array(arena_walls()), PERSON_M, np.array([[3.0, -2.0], [3.0, 6.0]]), 1.2, origins,
                       LIDAR_RATE_HZ, insert_hz, hold_s + 9.0, hold_s=hold_s)
    floor = cfg.ground_z_m
    band = clearing_times_s(m, run, PERSON_M[:2], (floor + cfg.step_height_m, floor + cfg.body_height_m))
    low = clearing_times_s(m, run, PERSON_M[:2], (floor + cfg.step_height_m, floor + 0.8))
    return float(np.max(band)), float(np.max(low))


def wall_erosion(cfg: OccupancyConfig, insert_hz: float, distance_m: float) -> dict:
    """A 1 m tall wall `distance_m` beside a 20 s walk along it: its body-band cells lost at the end."""
    m = OccupancyMap(cfg)
    static = np.array([wall(-8, distance_m, 8, distance_m, height_m=1.0)] + arena_walls())
    run = walk_through(m, static, (0.1, 0.1, 0.1), np.array([[50.0, 50.0], [50.0, 50.0]]), 0.0,
                       np.array([[-4.0, 0.0, SENSOR_Z_M], [4.0, 0.0, SENSOR_Z_M]]), LIDAR_RATE_HZ, insert_hz, 20.0)
    xs = np.arange(-6.0, 6.0, cfg.resolution_m) + 0.5 * cfg.resolution_m
    i, j, _ = m.grid.cell_of(np.column_stack([xs, np.full_like(xs, distance_m)]))
    band = body_band(m.z_centres_m, cfg.ground_z_m, cfg.step_height_m, cfg.body_height_m)
    cells = np.stack(run["cells"])[:, i[:, None], j[:, None] + np.arange(-1, 2)][..., band]  # (T, x, 3, band)
    ever = (cells == OCCUPIED).any(axis=0)
    lost = ever & (cells[-1] != OCCUPIED)
    blocked = np.array([m.grid.classes[a, b - 1:b + 2].max() == BLOCKED for a, b in zip(i, j)])
    return {"wall_cells": int(ever.sum()), "lost_cells": int(lost.sum()), "columns_blocked": int(blocked.sum()),
            "columns": int(len(xs))}
