"""Synthetic box worlds and a ray-cast LiDAR for planner tests and benchmarks.

Not used by the live planner (which maps real or simulated scans); this exists so tests
and `bench/` can build an OctoMap through the same ray insertion without the simulator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from msotq.planning.occupancy import OccupancyMap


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
