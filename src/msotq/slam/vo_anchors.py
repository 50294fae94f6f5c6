"""View anchors for the RGB-D VO: keyframe views kept with their ORB features and depth points.

A view seen again pulls the pose back toward where it was first seen. Each keyframe's ORB
features are matched (ratio test) to the anchors whose optical axes lie within `view_deg` of
its own; the anchor with the most PnP inliers gives a pose, and the VO moves a fraction `gain`
of the way to it. A keyframe farther than `spacing_deg` from every anchor becomes one.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from msotq.config.vo import RgbdAnchorConfig
from msotq.geometry.se3 import exp_so3, inv_se3, make_T
from msotq.slam.vo_pose import log_so3_small, ransac_pnp, refine_pose


@dataclass(frozen=True)
class Anchor:
    """A keyframe view: its pose, its features' points in its camera frame, their descriptors."""

    T_world_cam: np.ndarray
    X_cam_m: np.ndarray  # (N, 3)
    descriptors: np.ndarray  # (N, 32) uint8


def partial_correction(T_world_cam: np.ndarray, T_world_cam_measured: np.ndarray, gain: float) -> np.ndarray:
    """The world-frame T_fix that moves the camera `gain` of the way (rotation about its centre, then
    translation) from `T_world_cam` toward `T_world_cam_measured`."""
    R = exp_so3(gain * log_so3_small(T_world_cam_measured[:3, :3] @ T_world_cam[:3, :3].T))
    p = T_world_cam[:3, 3]
    return make_T(R, p + gain * (T_world_cam_measured[:3, 3] - p) - R @ p)


def view_angles_deg(T_world_cam: np.ndarray, anchors: list[Anchor]) -> np.ndarray:
    """Angle between this camera's optical axis and each anchor's, deg."""
    if not anchors:
        return np.zeros(0)
    axes = np.stack([a.T_world_cam[:3, 2] for a in anchors])
    return np.degrees(np.arccos(np.clip(axes @ T_world_cam[:3, 2], -1.0, 1.0)))


class ViewAnchors:
    """The anchors of one RGB-D VO, and the pose a keyframe's features give against them."""

    def __init__(self, cfg: RgbdAnchorConfig, K: np.ndarray, ransac_reproj_px: float, huber_px: float) -> None:
        self.cfg = cfg
        self.K = np.asarray(K, dtype=np.float64)
        self.ransac_reproj_px, self.huber_px = ransac_reproj_px, huber_px
        self.anchors: list[Anchor] = []
        self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING)

    def locate(self, T_world_cam: np.ndarray, xy_px: np.ndarray, X_cam_m: np.ndarray,
               descriptors: np.ndarray) -> np.ndarray | None:
        """T_world_cam from the best-matching nearby anchor, or None (no anchor in view, too few
        inliers, or a jump past `max_jump_m` / `max_turn_deg`: a wrong match, not drift)."""
        c = self.cfg
        angles = view_angles_deg(T_world_cam, self.anchors)
        best, best_inliers = None, c.min_inliers - 1
        for i in np.argsort(angles)[:c.candidates].tolist():
            if angles[i] > c.view_deg or len(descriptors) < 2:
                break
            a = self.anchors[i]
            pairs = [(m[0].queryIdx, m[0].trainIdx) for m in self._matcher.knnMatch(descriptors, a.descriptors, k=2)
                     if len(m) == 2 and m[0].distance < c.ratio * m[1].distance and m[0].distance <= c.max_hamming]
            if len(pairs) <= best_inliers:
                continue
            q, t = np.array(pairs).T
            X_world = a.X_cam_m[t] @ a.T_world_cam[:3, :3].T + a.T_world_cam[:3, 3]
            hyp = ransac_pnp(self.K, X_world, xy_px[q], inv_se3(T_world_cam), c.ransac_iterations,
                             self.ransac_reproj_px)
            if hyp is None or hyp[1].sum() <= best_inliers:
                continue
            inl = hyp[1]
            T_cw, _, _ = refine_pose(self.K, hyp[0], X_world[inl], xy_px[q][inl], 5, self.huber_px, 1.0)
            best, best_inliers = inv_se3(T_cw), int(inl.sum())
        if best is None:
            return None
        jump_m = np.linalg.norm(best[:3, 3] - T_world_cam[:3, 3])
        turn_deg = np.degrees(np.linalg.norm(log_so3_small(best[:3, :3] @ T_world_cam[:3, :3].T)))
        return best if jump_m <= c.max_jump_m and turn_deg <= c.max_turn_deg else None

    def add_if_new(self, T_world_cam: np.ndarray, X_cam_m: np.ndarray, descriptors: np.ndarray) -> bool:
        """Keep this view as an anchor if no anchor looks within `spacing_deg` of it."""
        angles = view_angles_deg(T_world_cam, self.anchors)
        if len(angles) and angles.min() <= self.cfg.spacing_deg:
            return False
        self.anchors.append(Anchor(T_world_cam.copy(), X_cam_m, descriptors))
        return True
