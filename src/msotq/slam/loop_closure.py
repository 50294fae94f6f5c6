"""Loop closure over LiDAR keyframes: Scan Context candidates, ICP verification, a GTSAM pose graph.

Scan Context (Kim & Kim 2018): a ring x sector grid of the highest point above the scan's floor; candidates
by ring key, then the column-shift cosine distance, whose best shift seeds the yaw of a point-to-point ICP.
A loop whose inlier fraction passes `min_fitness` becomes an edge beside the odometry chain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from msotq.config.lio import LoopClosureConfig
from msotq.geometry.voxel import voxel_downsample


@dataclass(frozen=True)
class LoopEdge:
    """A verified loop: `T_i_j` places scan j in scan i's frame."""

    i: int
    j: int
    descriptor_distance: float
    fitness: float
    rmse_m: float
    T_i_j: np.ndarray


def scan_context(points: np.ndarray, rings: int, sectors: int, max_radius_m: float) -> np.ndarray:
    """(rings, sectors) grid of the highest point above the scan's 1st-percentile height; 0 where empty."""
    p = np.asarray(points, dtype=np.float64)
    if p.shape[0] == 0:
        return np.zeros((rings, sectors))
    r = np.hypot(p[:, 0], p[:, 1])
    keep = r < max_radius_m
    h = p[keep, 2] - np.percentile(p[:, 2], 1) + 1e-3
    ring = np.minimum((r[keep] / max_radius_m * rings).astype(int), rings - 1)
    az = np.arctan2(p[keep, 1], p[keep, 0]) + np.pi
    sector = np.minimum((az / (2 * np.pi) * sectors).astype(int), sectors - 1)
    sc = np.zeros((rings, sectors))
    np.maximum.at(sc, (ring, sector), np.maximum(h, 0.0))
    return sc


def ring_key(sc: np.ndarray) -> np.ndarray:
    """Rotation-invariant key: each ring's occupied fraction."""
    return (sc > 0).mean(axis=1)


def sc_distance(a: np.ndarray, b: np.ndarray) -> tuple[float, int]:
    """Least 1 - mean column cosine over column shifts of `b`, and the shift s: a[:, k] ~ b[:, k - s]."""
    na, nb = np.linalg.norm(a, axis=0), np.linalg.norm(b, axis=0)
    best, shift = 1.0, 0
    for s in range(a.shape[1]):
        bs, nbs = np.roll(b, s, axis=1), np.roll(nb, s)
        both = (na > 0) & (nbs > 0)
        if not both.any():
            continue
        cos = (a[:, both] * bs[:, both]).sum(axis=0) / (na[both] * nbs[both])
        d = 1.0 - float(cos.mean())
        if d < best:
            best, shift = d, s
    return best, shift


def icp_point_to_point(source: np.ndarray, target: np.ndarray, T0: np.ndarray, start_m: float,
                       final_m: float, iterations: int = 40) -> np.ndarray:
    """T_target_source from `T0`, the correspondence distance shrinking from `start_m` to `final_m`."""
    tree = cKDTree(target)
    T = np.array(T0, dtype=np.float64)
    for it in range(iterations):
        max_d = max(final_m, start_m * (final_m / start_m) ** (it / max(iterations // 2, 1)))
        src = source @ T[:3, :3].T + T[:3, 3]
        d, idx = tree.query(src, distance_upper_bound=max_d)
        ok = np.isfinite(d)
        if ok.sum() < 10:
            break
        a, b = src[ok], target[idx[ok]]
        ma, mb = a.mean(axis=0), b.mean(axis=0)
        U, _, Vt = np.linalg.svd((a - ma).T @ (b - mb))
        D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
        R = Vt.T @ D @ U.T
        step = np.eye(4)
        step[:3, :3], step[:3, 3] = R, mb - R @ ma
        T = step @ T
    return T


def _yaw(rad: float) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(rad), np.sin(rad)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def within_drift(positions: np.ndarray, cfg: LoopClosureConfig) -> np.ndarray:
    """(N, N) bool: the odometry puts scans i and j within `loop_radius_m` plus `drift_per_m` of the path
    between them, as a true revisit must be; otherwise a look-alike place (a straight road) would pass."""
    p = np.asarray(positions, dtype=np.float64)
    along = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
    gap = np.linalg.norm(p[:, None] - p[None], axis=2)
    return gap <= cfg.loop_radius_m + cfg.drift_per_m * np.abs(along[:, None] - along[None])


def detect_loops(scans: list[np.ndarray], cfg: LoopClosureConfig,
                 positions: np.ndarray | None = None) -> list[LoopEdge]:
    """Verified loops between scans (sensor frame, z up) at least `min_index_gap` apart; with the
    odometry's `positions`, only pairs `within_drift`."""
    pts = [voxel_downsample(np.asarray(s, dtype=np.float64), cfg.icp_voxel_m) for s in scans]
    allowed = within_drift(positions, cfg) if positions is not None else np.ones((len(scans),) * 2, bool)
    scs = [scan_context(p, cfg.rings, cfg.sectors, cfg.max_radius_m) for p in pts]
    keys = np.array([ring_key(sc) for sc in scs]) if scs else np.zeros((0, cfg.rings))
    edges: list[LoopEdge] = []
    for j in range(cfg.min_index_gap, len(scans)):
        old = np.flatnonzero(allowed[j, : j - cfg.min_index_gap + 1])
        if old.size == 0:
            continue
        near = old[np.argsort(np.linalg.norm(keys[old] - keys[j], axis=1))[: cfg.candidates]]
        scored = [(sc_distance(scs[i], scs[j]), int(i)) for i in near]
        (dist, shift), i = min(scored)
        if dist > cfg.max_descriptor_distance:
            continue
        T0 = _yaw(2.0 * np.pi * shift / cfg.sectors)
        T = icp_point_to_point(pts[j], pts[i], T0, cfg.icp_start_correspondence_m, cfg.inlier_distance_m)
        d, _ = cKDTree(pts[i]).query(pts[j] @ T[:3, :3].T + T[:3, 3])
        inl = d < cfg.inlier_distance_m
        fitness = float(inl.mean()) if d.size else 0.0
        if fitness >= cfg.min_fitness:
            edges.append(LoopEdge(i, j, dist, fitness, float(np.sqrt(np.mean(d[inl] ** 2))), T))
    return edges
