"""Keeps a fresh target track on LiDAR alone while the camera (87° ahead) does not see the target.

`process`, while the camera's track is VISIBLE or PREDICTED, clusters the sweep near the prediction,
drops the mapped static world and objects too tall (people), low or wide, takes the one nearest the
prediction unless another is about as near, and fixes its median moved by the visible-surface offset
(or an own edge when occluded). `search`, for a track LOST or quiet, takes the target-shaped moving
cluster nearest where it was lost, likewise; the tracker confirms it over three fixes.
"""

from __future__ import annotations

from collections.abc import Callable
import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from msotq.config.perception import LidarFollowConfig, PerceptionConfig, TargetLocatorConfig
from msotq.perception.identity import hides, nearest_unambiguous
from msotq.perception.target_locator import TargetMeasurement
from msotq.types import LidarScan, LidarSpec, PoseEstimate, TargetState


class LidarTargetFollower:
    """`process(scan, pose, T_base_lidar, target, stamp_s, is_static)` → a fix or None."""

    def __init__(self, follow: LidarFollowConfig, target: TargetLocatorConfig, lidar: LidarSpec,
                 ambiguity_margin_m: float = 0.5) -> None:
        f, t = follow, target
        self.ambiguity_margin_m = ambiguity_margin_m
        self.gate_radius_m = f.gate_radius_m
        self.min_points = f.min_points
        self.min_height_m = f.min_height_m
        self.height_margin_m = f.height_margin_m
        self.sigma_m = f.sigma_m
        self.base_height_m = t.base_height_m
        self.target_height_m = t.target_height_m
        self.target_half_diagonal_m = 0.5 * float(np.hypot(t.target_length_m, t.target_width_m))
        self.surface_to_centre_m = t.surface_to_centre_m
        self.max_height_margin_m = t.max_height_margin_m
        self.search_radius_m = f.search_radius_m
        self.search_cell_m = f.search_cell_m
        self.search_top_above_m = f.search_top_above_m
        self.search_top_below_m = f.search_top_below_m
        self.search_max_static_fraction = f.search_max_static_fraction
        self.search_max_range_m = f.search_max_range_m
        self.search_speed_mps = f.search_speed_mps
        self.target_length_m = t.target_length_m
        self.target_width_m = t.target_width_m
        self.occlusion_anchor = f.occlusion_anchor
        self.edge_window_rad = float(np.deg2rad(f.edge_window_deg))
        self.edge_depth_gap_m = f.edge_depth_gap_m
        self.anchor_min_speed_mps = f.anchor_min_speed_mps
        self.static_columns = f.static_columns
        self.min_top_fraction = f.min_top_fraction
        self.ring_spacing_rad = float(np.deg2rad(lidar.ring_spacing_deg))

    @staticmethod
    def from_config(cfg: PerceptionConfig, lidar: LidarSpec) -> "LidarTargetFollower":
        """From the perception section (the follower's own settings and the target's geometry)."""
        return LidarTargetFollower(cfg.lidar_follow, cfg.target, lidar, cfg.tracker.ambiguity_margin_m)

    def process(self, scan: LidarScan, pose: PoseEstimate, T_base_lidar: np.ndarray, target: TargetState,
                stamp_s: float, is_static: Callable[[np.ndarray], np.ndarray] | None = None
                ) -> TargetMeasurement | None:
        if not pose.valid or len(scan.points_m) == 0 or not np.all(np.isfinite(target.position_world_m)):
            return None
        # Where the track says the target is now (the state may be a cycle old).
        dt = max(0.0, stamp_s - target.stamp_s)
        guess = target.position_world_m + np.nan_to_num(target.velocity_world_mps) * dt
        T_world_lidar = pose.T_world_base @ np.asarray(T_base_lidar, dtype=np.float64)
        pts = scan.points_m @ T_world_lidar[:3, :3].T + T_world_lidar[:3, 3]
        floor_z = float(pose.T_world_base[2, 3] - self.base_height_m)
        h = pts[:, 2] - floor_z
        above_floor = pts[h >= self.min_height_m]  # what may hide part of the target, for `_fix`
        # The gate and, around it, as far as an object in the gate can reach beyond it.
        r = np.hypot(pts[:, 0] - guess[0], pts[:, 1] - guess[1])
        keep = (r <= self.gate_radius_m + 2.0 * self.target_half_diagonal_m) & (h >= self.min_height_m)
        pts, h, r = pts[keep], h[keep], r[keep]
        if len(pts) and is_static is not None:
            static = np.asarray(is_static(pts), dtype=bool)
            if self.static_columns:
                # Under a mapped cell above the target's height stands something taller than
                # the target, whose lower face the track's exclusion zone keeps out of the map.
                above = pts.copy()
                above[:, 2] = floor_z + self.target_height_m + (self.max_height_margin_m or 0.0) + self.search_cell_m
                static |= np.asarray(is_static(above), dtype=bool)
            moving = ~static
            if static.any() and moving.any():
                # Nor the fringe of what the map holds: a wall's face read just off its mapped
                # cells is "unmapped" (docs/decisions/perception-static-fringe.md).
                d_m, _ = cKDTree(pts[static, :2]).query(pts[moving, :2], distance_upper_bound=self.search_cell_m)
                moving[moving] = ~np.isfinite(d_m)
            pts, h, r = pts[moving], h[moving], r[moving]
        near = r <= self.gate_radius_m
        if not near.any():
            return None
        # Each object the gate touches, whole: fixes on the trailing end that a lagging
        # track's gate sees would lag further each sweep until the gate loses the target.
        labels, _ = _clusters(pts[:, :2], self.search_cell_m)
        candidates = []
        for k in np.unique(labels[near]):
            candidates += self._candidates(pts, h, labels == k, near, T_world_lidar[:3, 3], floor_z)
        # Target-sized objects beside each other (the look-alike): the one nearest the prediction
        # by the ambiguity margin, else none and the track coasts; one in front of it hides the target.
        eye = T_world_lidar[:2, 3]
        candidates = [c for c in candidates if not hides(self._centre_xy(c, T_world_lidar), guess, eye,
                                                         self.target_half_diagonal_m)]
        pick = nearest_unambiguous(np.array([self._distance_m(c, T_world_lidar, guess) for c in candidates]),
                                   self.ambiguity_margin_m)
        if pick is None:
            return None
        return self._fix(candidates[pick], T_world_lidar, floor_z, pose, stamp_s, "lidar track", above_floor,
                         target.velocity_world_mps[:2])

    def _candidates(self, pts: np.ndarray, h: np.ndarray, whole: np.ndarray, near: np.ndarray,
                    sensor_m: np.ndarray, floor_z: float) -> list[np.ndarray]:
        """The target-sized objects of one cluster: itself; else its parts at half the cell (two objects
        side by side, the look-alike beside the target); else, too large or tall, its part in the gate."""
        fix = self._target_points(pts[whole], h[whole], sensor_m, floor_z)
        if fix is not None:
            return [fix]
        idx = np.flatnonzero(whole)
        sub, n_sub = _clusters(pts[idx, :2], 0.5 * self.search_cell_m)
        parts = []
        for j in range(n_sub):
            part = idx[sub == j]
            if near[part].any():
                fix = self._target_points(pts[part], h[part], sensor_m, floor_z)
                parts += [] if fix is None else [fix]
        if len(parts) > 0 and n_sub > 1:
            return parts
        sel = whole & near
        fix = self._target_points(pts[sel], h[sel], sensor_m, floor_z)
        return [] if fix is None else [fix]

    def _centre_xy(self, pts: np.ndarray, T_world_lidar: np.ndarray) -> np.ndarray:
        """An object's centre: its median moved along the ray by the surface offset."""
        c = np.median(pts[:, :2], axis=0)
        ray = c - T_world_lidar[:2, 3]
        return c + ray / max(float(np.linalg.norm(ray)), 1e-6) * self.surface_to_centre_m

    def _distance_m(self, pts: np.ndarray, T_world_lidar: np.ndarray, guess_m: np.ndarray) -> float:
        """How far an object's centre lies from the prediction."""
        return float(np.hypot(*(self._centre_xy(pts, T_world_lidar) - guess_m[:2])))

    def _target_points(self, pts: np.ndarray, h: np.ndarray, sensor_m: np.ndarray, floor_z: float
                       ) -> np.ndarray | None:
        """The points of one target-sized object, or None."""
        if self.max_height_margin_m is not None and len(pts) >= self.min_points \
                and float(np.quantile(h, 0.95)) > self.target_height_m + self.max_height_margin_m:
            # Something taller than the target is not the target: the map keeps points near
            # the track out, so a track slid onto a block would otherwise feed on the block.
            return None
        pts = pts[h <= self.target_height_m + self.height_margin_m]
        if len(pts) < self.min_points:
            return None
        # One object of about the target's size, not a stretch of something larger (an
        # unmapped wall through the gate).
        if self._extent_m(pts) > 2.0 * self.target_half_diagonal_m + 0.1:
            return None
        if self.min_top_fraction is not None:
            # Where the target's top band spans a ring spacing or more as seen from the sensor,
            # some ring hits it: an object whose points all lie lower is something else.
            range_m = float(np.median(np.hypot(pts[:, 0] - sensor_m[0], pts[:, 1] - sensor_m[1])))
            sensor_h_m = float(sensor_m[2] - floor_z)
            band_rad = np.arctan2(self.target_height_m - sensor_h_m, range_m) \
                - np.arctan2(self.min_top_fraction * self.target_height_m - sensor_h_m, range_m)
            if band_rad >= self.ring_spacing_rad and \
                    float(pts[:, 2].max()) - floor_z < self.min_top_fraction * self.target_height_m:
                return None
        return pts

    def search(self, scan: LidarScan, pose: PoseEstimate, T_base_lidar: np.ndarray, target: TargetState,
               stamp_s: float, is_static: Callable[[np.ndarray], np.ndarray] | None = None
               ) -> TargetMeasurement | None:
        """The target-shaped object nearest a quiet track's prediction, within reach of where it was
        last seen (module doc); `is_static` answers for the map as it was before this sweep."""
        if not pose.valid or len(scan.points_m) == 0 or not np.all(np.isfinite(target.position_world_m)):
            return None
        centre = target.position_world_m[:2]
        seen = target.last_seen_position_world_m[:2]
        if not np.all(np.isfinite(seen)) or not np.isfinite(target.last_seen_stamp_s):
            seen, reach_m = centre, self.gate_radius_m
        else:
            reach_m = self.gate_radius_m + self.search_speed_mps * max(0.0, stamp_s - target.last_seen_stamp_s)
        reach_m = min(reach_m, self.search_radius_m)
        T_world_lidar = pose.T_world_base @ np.asarray(T_base_lidar, dtype=np.float64)
        pts = scan.points_m @ T_world_lidar[:3, :3].T + T_world_lidar[:3, 3]
        floor_z = float(pose.T_world_base[2, 3] - self.base_height_m)
        h = pts[:, 2] - floor_z
        sensor = T_world_lidar[:2, 3]
        keep = (np.hypot(pts[:, 0] - seen[0], pts[:, 1] - seen[1]) <= reach_m) \
            & (np.hypot(pts[:, 0] - sensor[0], pts[:, 1] - sensor[1]) <= self.search_max_range_m) \
            & (h >= self.min_height_m)
        pts, h = pts[keep], h[keep]
        if len(pts) < self.min_points:
            return None
        static = np.zeros(len(pts), bool) if is_static is None else np.asarray(is_static(pts), dtype=bool)
        labels, n = _clusters(pts[:, :2], self.search_cell_m)
        cands, dists = [], []
        for k in range(n):
            sel = labels == k
            if sel.sum() < self.min_points or static[sel].mean() > self.search_max_static_fraction:
                continue
            top = float(h[sel].max())
            if not (self.target_height_m - self.search_top_below_m <= top
                    <= self.target_height_m + self.search_top_above_m):
                continue
            cand = pts[sel]
            if self._extent_m(cand) > 2.0 * self.target_half_diagonal_m + 0.1:
                continue
            cands.append(cand)
            dists.append(float(np.hypot(*(np.median(cand[:, :2], axis=0) - centre))))
        # Two target-shaped objects about as near: the look-alike may be either, so neither.
        pick = nearest_unambiguous(np.array(dists), self.ambiguity_margin_m)
        if pick is None:
            return None
        return self._fix(cands[pick], T_world_lidar, floor_z, pose, stamp_s, "lidar search")

    @staticmethod
    def _extent_m(pts: np.ndarray) -> float:
        """The points' spread along their main horizontal axis."""
        xy = pts[:, :2] - pts[:, :2].mean(axis=0)
        axis = np.linalg.eigh(xy.T @ xy)[1][:, -1]
        return float(np.ptp(xy @ axis))

    def _fix(self, pts: np.ndarray, T_world_lidar: np.ndarray, floor_z: float, pose: PoseEstimate,
             stamp_s: float, source: str, scan_world: np.ndarray | None = None,
             velocity_xy: np.ndarray | None = None) -> TargetMeasurement:
        """The target's centre: its points' median moved along the ray by the surface offset and,
        with `scan_world` (the sweep above the floor), across it from a free edge (`occlusion_anchor`)."""
        centroid = np.median(pts, axis=0)
        sensor_xy = T_world_lidar[:2, 3]
        ray = centroid[:2] - sensor_xy
        dist = float(np.linalg.norm(ray))
        centre = centroid.copy()
        sigma_across_m = self.sigma_m
        if dist > 1e-6:
            u = ray / dist
            centre[:2] += u * self.surface_to_centre_m
            if self.occlusion_anchor and scan_world is not None:
                shift_m, sigma_across_m = self._across_correction(pts[:, :2], scan_world, sensor_xy, u, velocity_xy)
                centre[:2] += shift_m * np.array([-u[1], u[0]])
        centre[2] = floor_z + self.target_height_m / 2
        cov = np.diag([self.sigma_m**2, self.sigma_m**2, 0.05**2])
        if dist > 1e-6 and sigma_across_m > self.sigma_m:
            n = np.array([-ray[1], ray[0]]) / dist
            cov[:2, :2] += (sigma_across_m**2 - self.sigma_m**2) * np.outer(n, n)
        cov = cov + pose.covariance[3:6, 3:6] + np.eye(3) * pose.covariance[2, 2] * dist**2
        return TargetMeasurement(stamp_s, centre, cov, centroid, len(pts), source, 1.0, np.full(4, np.nan))

    def _across_correction(self, obj_xy: np.ndarray, scan_world: np.ndarray, sensor_xy: np.ndarray,
                           u: np.ndarray, velocity_xy: np.ndarray | None) -> tuple[float, float]:
        """(shift across the ray from the median to the centre, the across-ray sigma) for an
        object that something hides in part (`LidarFollowConfig.occlusion_anchor`)."""
        n = np.array([-u[1], u[0]])  # left of the ray
        rel = obj_xy - sensor_xy
        across, along = rel @ n, rel @ u
        med_across = float(np.median(across))
        bearing = np.arctan2(across, along)
        lo, hi = float(bearing.min()), float(bearing.max())
        rel_s = scan_world[:, :2] - sensor_xy
        b_s = np.arctan2(rel_s @ n, rel_s @ u)
        r_s = np.hypot(rel_s[:, 0], rel_s[:, 1])
        r_obj = np.hypot(rel[:, 0], rel[:, 1])
        w = self.edge_window_rad

        def own_edge(past: np.ndarray, at_edge: np.ndarray) -> bool:
            # The beams just past the edge see beyond the object's edge, or return nothing.
            return not np.any(r_s[past] < float(r_obj[at_edge].min()) + self.edge_depth_gap_m)

        left_own = own_edge((b_s > hi + 1e-9) & (b_s <= hi + w), bearing >= hi - w)
        right_own = own_edge((b_s < lo - 1e-9) & (b_s >= lo - w), bearing <= lo + w)
        if left_own and right_own:
            return 0.0, self.sigma_m
        seen_m = float(across.max() - across.min())
        v = np.zeros(2) if velocity_xy is None else np.nan_to_num(np.asarray(velocity_xy, dtype=np.float64)[:2])
        if left_own != right_own and float(np.linalg.norm(v)) >= self.anchor_min_speed_mps:
            # The target's width across the ray at its heading (it drives along its length).
            c = abs(float(v @ u)) / float(np.linalg.norm(v))
            half_m = 0.5 * (self.target_length_m * np.sqrt(max(0.0, 1.0 - c * c)) + self.target_width_m * c)
            if seen_m < 2.0 * half_m:
                centre = float(across.max()) - half_m if left_own else float(across.min()) + half_m
                return centre - med_across, self.sigma_m
            return 0.0, self.sigma_m
        # Hidden at both edges, or no heading: the centre is somewhere within what is missing.
        return 0.0, max(self.sigma_m, 0.5 * max(0.0, 2.0 * self.target_half_diagonal_m - seen_m))


def _clusters(xy: np.ndarray, cell_m: float) -> tuple[np.ndarray, int]:
    """Each point's 8-connected component of occupied `cell_m` cells, and their count."""
    ij = np.floor((xy - xy.min(axis=0)) / cell_m).astype(np.int64)
    grid = np.zeros(ij.max(axis=0) + 1, dtype=bool)
    grid[ij[:, 0], ij[:, 1]] = True
    labels, n = ndimage.label(grid, structure=np.ones((3, 3), dtype=bool))
    return labels[ij[:, 0], ij[:, 1]] - 1, int(n)
