"""How well the built point-cloud map (`map.pcd`) lies on the simulated world's surfaces.

Evaluation only: each map point's distance to the nearest box (`msotq.sim.world_spec.Box`) or the
floor (z = 0), in the simulator's frame, so the error holds the pose error as well as the sweeps'.
The target's trail lies off every surface: `within_fraction` says how much lies near one.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from msotq.errors import InputError


def surface_distance_m(points_m: np.ndarray, boxes: Sequence, floor_z_m: float = 0.0) -> np.ndarray:
    """(N,) distance of each point (N, 3) to the nearest surface: a box's (inside or out) or
    the floor's."""
    p = np.asarray(points_m, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"surface_distance_m: field 'points_m': expected an (N, 3) array, got shape {p.shape}")
    best = np.abs(p[:, 2] - floor_z_m)
    for box in boxes:
        c, s = np.cos(box.yaw_rad), np.sin(box.yaw_rad)
        d = p - np.asarray(box.center_m)
        local = np.column_stack([d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c, d[:, 2]])
        q = np.abs(local) - np.asarray(box.half_extents_m)
        # The box's signed distance: outside, the length of the positive part; inside, the
        # (negative) largest component.
        sdf = np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)
        np.minimum(best, np.abs(sdf), out=best)
    return best


def map_accuracy(points_m: np.ndarray, boxes: Sequence, within_m: float = 0.10) -> dict[str, float | int]:
    """Median, 90th and 95th percentiles of `surface_distance_m` [m], and the fraction of the
    points within `within_m` of a surface."""
    d = surface_distance_m(points_m, boxes)
    if not len(d):
        return {"n_points": 0}
    median, p90, p95 = np.quantile(d, [0.5, 0.9, 0.95])
    return {"n_points": int(len(d)), "median_m": float(median), "p90_m": float(p90), "p95_m": float(p95),
            "within_m": float(within_m), "within_fraction": float(np.mean(d <= within_m))}
