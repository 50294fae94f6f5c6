"""The target's position from its detection box and the depth image (the paper's eq. 11).

Box depth pixels (LiDAR points where depth is missing) go to the world with the SLAM pose estimate;
ground is removed and the nearest dominant depth cluster is the target. Its centroid moves along the
ray by the visible-surface offset (L·W/2) / (W·|cos θ| + L·|sin θ|), whose denominator the box
width gives (`surface_to_centre_m` where the box is cut); height is half the target's above ground.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from msotq.config.perception import TargetLocatorConfig
from msotq.errors import InputError
from msotq.perception.identity import colour_histogram
from msotq.types import CameraInfo, DepthImage, Detection, LidarScan, PoseEstimate


@dataclass(frozen=True)
class TargetMeasurement:
    stamp_s: float
    position_world_m: np.ndarray  # (3,) the target's centre
    covariance: np.ndarray  # (3, 3)
    surface_centroid_world_m: np.ndarray  # (3,) before the visible-surface correction
    n_points: int
    source: str  # "depth" | "lidar"
    score: float
    box_xyxy: np.ndarray
    appearance: np.ndarray | None = None  # the box's colour histogram (`identity.colour_histogram`)


def backproject(u: np.ndarray, v: np.ndarray, z: np.ndarray, info: CameraInfo) -> np.ndarray:
    """(N, 3) points in the optical frame from pixels and depth along the optical axis."""
    return np.c_[(u - info.cx) * z / info.fx, (v - info.cy) * z / info.fy, z]


def box_depth_points(box_xyxy: np.ndarray, depth_m: np.ndarray, info: CameraInfo, shrink: float,
                     max_range_m: float) -> np.ndarray:
    x0, y0, x1, y1 = box_xyxy
    dx, dy = (x1 - x0) * shrink, (y1 - y0) * shrink
    h, w = depth_m.shape
    c0, c1 = int(np.clip(np.floor(x0 + dx), 0, w)), int(np.clip(np.ceil(x1 - dx), 0, w))
    r0, r1 = int(np.clip(np.floor(y0 + dy), 0, h)), int(np.clip(np.ceil(y1 - dy), 0, h))
    if c1 <= c0 or r1 <= r0:
        return np.zeros((0, 3))
    vv, uu = np.mgrid[r0:r1, c0:c1]
    z = depth_m[r0:r1, c0:c1].astype(np.float64)
    ok = np.isfinite(z) & (z > 0) & (z < max_range_m)
    return backproject(uu[ok].astype(float), vv[ok].astype(float), z[ok], info)


def lidar_points_in_box(box_xyxy: np.ndarray, points_lidar: np.ndarray, T_cam_lidar: np.ndarray,
                        info: CameraInfo, shrink: float, max_range_m: float) -> np.ndarray:
    p = points_lidar @ T_cam_lidar[:3, :3].T + T_cam_lidar[:3, 3]
    p = p[(p[:, 2] > 0.1) & (p[:, 2] < max_range_m)]
    u = info.fx * p[:, 0] / p[:, 2] + info.cx
    v = info.fy * p[:, 1] / p[:, 2] + info.cy
    x0, y0, x1, y1 = box_xyxy
    dx, dy = (x1 - x0) * shrink, (y1 - y0) * shrink
    inside = (u >= x0 + dx) & (u <= x1 - dx) & (v >= y0 + dy) & (v <= y1 - dy)
    return p[inside]


def fit_ground_height(points_world: np.ndarray, prior_z_m: float, window_m: float = 0.15,
                      tol_m: float = 0.02, min_support: int = 10) -> float | None:
    """The level floor's height near `prior_z_m` (a slab fit: a free plane would tilt with the target's
    bottom edge): the lowest ±tol slab holding half the densest one's points, or None."""
    z = np.sort(points_world[np.abs(points_world[:, 2] - prior_z_m) < window_m, 2])
    if len(z) < min_support:
        return None
    counts = np.searchsorted(z, z + 2 * tol_m, side="right") - np.arange(len(z))  # slab [z, z + 2 tol]
    best = int(counts.max())
    if best < min_support:
        return None
    first = int(np.argmax(counts >= 0.5 * best))
    return float(np.median(z[first:first + counts[first]]))


def surface_offset_m(apparent_width_m: float, length_m: float, width_m: float) -> float:
    """Distance along the ray from the visible faces' centroid to an L × W footprint's centre:
    (L·W/2) / apparent width, with no need for the heading (module doc)."""
    w = float(np.clip(apparent_width_m, min(length_m, width_m), np.hypot(length_m, width_m)))
    return length_m * width_m / 2.0 / w


def nearest_dominant_cluster(ranges_m: np.ndarray, gap_m: float, dominant_fraction: float) -> np.ndarray:
    """Indices of the nearest depth cluster (split at range jumps over `gap_m`) holding `dominant_fraction`
    of the points: a corner occluder or background past the target's edges falls in a small one."""
    order = np.argsort(ranges_m)
    breaks = np.where(np.diff(ranges_m[order]) > gap_m)[0] + 1
    groups = np.split(order, breaks)
    need = dominant_fraction * len(ranges_m)
    for g in groups:  # nearest first
        if len(g) >= need:
            return g
    return max(groups, key=len)


def _touches_border(box_xyxy: np.ndarray, info: CameraInfo, margin_px: float = 1.0) -> bool:
    x0, y0, x1, y1 = box_xyxy
    return bool(x0 <= margin_px or y0 <= margin_px or x1 >= info.width - margin_px or y1 >= info.height - margin_px)


class TargetLocator:
    """`process(detections, depth, info, T_base_cam, pose)` → the target's world position, or None."""

    def __init__(self, params: TargetLocatorConfig = TargetLocatorConfig()) -> None:
        t = params
        self.min_score = t.min_score
        self.box_shrink = t.box_shrink
        self.base_height_m = t.base_height_m
        self.ground_clearance_m = t.ground_clearance_m
        self.cluster_gap_m = t.cluster_gap_m
        self.dominant_fraction = t.dominant_fraction
        self.min_points = t.min_points
        self.surface_to_centre_m = t.surface_to_centre_m
        self.target_height_m = t.target_height_m
        self.target_length_m = t.target_length_m
        self.target_width_m = t.target_width_m
        self.max_range_m = t.max_range_m
        self.max_height_margin_m = t.max_height_margin_m
        self.min_box_extent_m = t.min_box_extent_m
        self.min_top_fraction = t.min_top_fraction
        self.border_cut_sigma_m = t.border_cut_sigma_m

    @staticmethod
    def from_config(cfg: TargetLocatorConfig) -> "TargetLocator":
        return TargetLocator(cfg)

    def process(self, detections: list[Detection], depth: DepthImage | None, info: CameraInfo,
                T_base_cam: np.ndarray, pose: PoseEstimate, lidar: LidarScan | None = None,
                T_base_lidar: np.ndarray | None = None) -> TargetMeasurement | None:
        """The best-scoring box's fix, or None."""
        fixes = self.process_all(detections, depth, info, T_base_cam, pose, lidar, T_base_lidar)
        return fixes[0] if fixes else None

    def process_all(self, detections: list[Detection], depth: DepthImage | None, info: CameraInfo,
                    T_base_cam: np.ndarray, pose: PoseEstimate, lidar: LidarScan | None = None,
                    T_base_lidar: np.ndarray | None = None, max_candidates: int = 1,
                    color: np.ndarray | None = None) -> list[TargetMeasurement]:
        """`process` for each of the `max_candidates` best boxes, best score first, with each box's
        colour histogram from the RGB `color` pixels when given: the gate picks the track's."""
        T_base_cam = np.asarray(T_base_cam, dtype=np.float64)
        if T_base_cam.shape != (4, 4):
            raise InputError(f"T_base_cam: expected a 4x4 transform, got shape {T_base_cam.shape}")
        if depth is not None and depth.depth_m.shape != (info.height, info.width):
            raise InputError(f"depth: expected ({info.height}, {info.width}) to match CameraInfo, "
                             f"got {depth.depth_m.shape}")
        if not pose.valid:
            return []
        good = sorted((d for d in detections if d.score >= self.min_score), key=lambda d: -d.score)
        out = []
        for det in good[:max_candidates]:
            m = self._locate(det, depth, info, T_base_cam, pose, lidar, T_base_lidar)
            if m is not None:
                out.append(m if color is None else replace(m, appearance=colour_histogram(color, det.box_xyxy)))
        return out

    def _locate(self, det: Detection, depth: DepthImage | None, info: CameraInfo, T_base_cam: np.ndarray,
                pose: PoseEstimate, lidar: LidarScan | None, T_base_lidar: np.ndarray | None
                ) -> TargetMeasurement | None:
        """One box's fix (`process`)."""
        source = "depth"
        pts_cam = (box_depth_points(det.box_xyxy, depth.depth_m, info, self.box_shrink, self.max_range_m)
                   if depth is not None else np.zeros((0, 3)))
        if len(pts_cam) < self.min_points and lidar is not None and T_base_lidar is not None:
            T_cam_lidar = np.linalg.inv(T_base_cam) @ np.asarray(T_base_lidar, dtype=np.float64)
            pts_cam = lidar_points_in_box(det.box_xyxy, lidar.points_m, T_cam_lidar, info, self.box_shrink,
                                          self.max_range_m)
            source = "lidar"
        if len(pts_cam) < self.min_points:
            return None
        T_world_cam = pose.T_world_base @ T_base_cam
        pts = pts_cam @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
        cam_w = T_world_cam[:3, 3]

        prior_z = float(pose.T_world_base[2, 3] - self.base_height_m)
        # The floor just below the box is mostly floor; inside the box the target's own low
        # parts (wheels, bumper) could pass for a plane. Fit on both, the band outnumbering.
        ground_pts = pts
        if source == "depth":
            x0, y0, x1, y1 = det.box_xyxy
            band_h = max(4.0, 0.3 * (y1 - y0))
            band = box_depth_points(np.array([x0, y1, x1, y1 + band_h]), depth.depth_m, info, 0.0,
                                    self.max_range_m)
            if len(band):
                ground_pts = np.vstack([pts, band @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]])
        fitted = fit_ground_height(ground_pts, prior_z)
        ground_z = prior_z if fitted is None else fitted
        pts = pts[pts[:, 2] - ground_z > self.ground_clearance_m]
        if len(pts) < self.min_points:
            return None
        keep = nearest_dominant_cluster(np.linalg.norm(pts - cam_w, axis=1), self.cluster_gap_m,
                                        self.dominant_fraction)
        pts = pts[keep]
        if len(pts) < self.min_points:
            return None
        T_cam_world = np.linalg.inv(T_world_cam)
        z_cam = float(np.median(pts @ T_cam_world[2, :3] + T_cam_world[2, 3]))
        if self.min_box_extent_m is not None and not _touches_border(det.box_xyxy, info):
            x0, y0, x1, y1 = det.box_xyxy
            if max((x1 - x0) * z_cam / info.fx, (y1 - y0) * z_cam / info.fy) < self.min_box_extent_m:
                return None
        top_of_points_m = float(np.quantile(pts[:, 2] - ground_z, 0.95))
        if self.min_top_fraction is not None and det.box_xyxy[1] > 1.0 and \
                top_of_points_m < self.min_top_fraction * self.target_height_m:
            return None
        if self.max_height_margin_m is not None:
            # Something clearly taller than the target is not the target: a box on a block, or
            # a block in front of the target in the same depth cluster.
            top_m = self.target_height_m + self.max_height_margin_m
            if top_of_points_m > top_m:
                return None
            # A box on the low part of something taller (a wall): the rows above it, at the
            # cluster's depth, must not hold points higher than the target.
            if source == "depth" and self._taller_above(det.box_xyxy, depth, info, T_world_cam, cam_w, pts,
                                                       ground_z, top_m):
                return None
        centroid = np.median(pts, axis=0)  # robust to the depth noise tails (sigma grows with z²)
        ray = centroid[:2] - cam_w[:2]
        dist = float(np.linalg.norm(ray))
        centre = centroid.copy()
        offset = self.surface_to_centre_m
        x0, _, x1, _ = det.box_xyxy
        side_cut = not (x0 > 1 and x1 < info.width - 1)
        if not side_cut:  # a box cut by the image border under-states the width
            z_cam = float(T_cam_world[2, :3] @ centroid + T_cam_world[2, 3])
            offset = surface_offset_m((x1 - x0) * z_cam / info.fx, self.target_length_m, self.target_width_m)
        if dist > 1e-6:
            centre[:2] += ray / dist * offset
        centre[2] = ground_z + self.target_height_m / 2
        across_floor_m = self.border_cut_sigma_m if side_cut and self.border_cut_sigma_m is not None else 0.0
        cov = self._covariance(ray / max(dist, 1e-6), dist, pose, across_floor_m)
        return TargetMeasurement(pose.stamp_s if depth is None else depth.stamp_s, centre, cov, centroid,
                                 len(pts), source, det.score, det.box_xyxy)

    def _taller_above(self, box_xyxy: np.ndarray, depth: DepthImage, info: CameraInfo, T_world_cam: np.ndarray,
                      cam_w: np.ndarray, pts: np.ndarray, ground_z: float, top_m: float) -> bool:
        """Do a third of the rows above the box (as many as it is tall) hold points at the object's
        depth higher than `top_m`? A third, so that depth noise on the background does not count."""
        x0, y0, x1, y1 = box_xyxy
        band = box_depth_points(np.array([x0, max(0.0, y0 - (y1 - y0)), x1, y0]), depth.depth_m, info,
                                self.box_shrink, self.max_range_m)
        if len(band) < self.min_points:
            return False
        band = band @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
        lo, hi = np.quantile(np.linalg.norm(pts - cam_w, axis=1), [0.1, 0.9])
        rb = np.linalg.norm(band - cam_w, axis=1)
        same = (rb >= lo - self.cluster_gap_m) & (rb <= hi + self.cluster_gap_m) & (band[:, 2] - ground_z > top_m)
        return int(np.count_nonzero(same)) >= max(self.min_points, len(band) / 3)

    def _covariance(self, ray_xy: np.ndarray, dist_m: float, pose: PoseEstimate,
                    across_floor_m: float = 0.0) -> np.ndarray:
        """Along the ray, the surface offset's spread and depth noise; across, small or `across_floor_m`;
        plus the pose's translation covariance and its yaw uncertainty spread across."""
        sigma_along = 0.10 + 0.01 * dist_m
        sigma_across = max(0.04 + 0.005 * dist_m, across_floor_m)
        R = np.array([[ray_xy[0], -ray_xy[1], 0], [ray_xy[1], ray_xy[0], 0], [0, 0, 1]])
        cov = R @ np.diag([sigma_along**2, sigma_across**2, 0.05**2]) @ R.T
        cov = cov + pose.covariance[3:6, 3:6] + np.eye(3) * pose.covariance[2, 2] * dist_m**2
        return cov
