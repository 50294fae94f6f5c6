"""RGB-D visual odometry: `StereoVO`'s tracking, PnP, keyframes and window, depth from the sensor.

A keyframe's points take their depth from the registered depth image instead of stereo
matching; each gets a virtual right-image column u - f b / z (ORB-SLAM2's RGB-D trick,
b = `vo.rgbd.virtual_baseline_m`), so the window's stereo factors hold the depth as they hold
a disparity. Points on a depth edge (3x3 spread over `max_depth_step` of the depth) are not used.
Each keyframe is also matched to the view anchors (`vo_anchors`), which bound the drift of a camera
that keeps returning to the views it has seen.
"""

from __future__ import annotations

import time

import numpy as np

from msotq.calibration import Calibration
from msotq.config.vo import VoConfig
from msotq.errors import InputError
from msotq.slam.vo import StereoVO
from msotq.slam.vo_anchors import ViewAnchors, partial_correction
from msotq.slam.vo_features import Features, to_grey
from msotq.types import RgbdFrame


def depth_at(depth_m: np.ndarray, xy_px: np.ndarray, max_step: float) -> np.ndarray:
    """Depth (m) at each pixel's nearest grid point, NaN where it or a 3x3 neighbour has none,
    or where the neighbourhood spans more than `max_step` times the depth."""
    h, w = depth_m.shape
    if len(xy_px) == 0:
        return np.zeros(0)
    u = np.clip(np.rint(xy_px[:, 0]).astype(int), 1, w - 2)
    v = np.clip(np.rint(xy_px[:, 1]).astype(int), 1, h - 2)
    patch = np.stack([depth_m[v + dv, u + du] for dv in (-1, 0, 1) for du in (-1, 0, 1)], axis=1)
    z = depth_m[v, u].astype(np.float64)
    with np.errstate(invalid="ignore"):
        spread = patch.max(axis=1) - patch.min(axis=1)
        ok = np.isfinite(patch).all(axis=1) & (spread <= max_step * z) & (z > 0)
    return np.where(ok, z, np.nan)


class RgbdVO(StereoVO):
    """Visual odometry on RGB-D frames (colour + registered depth, `calibration.cam_rgbd`)."""

    def __init__(self, cfg: VoConfig, calibration: Calibration) -> None:
        r = cfg.rgbd
        cfg = cfg.model_copy(update={
            "pose": cfg.pose.model_copy(update={"ransac_reproj_px": r.ransac_reproj_px, "huber_px": r.huber_px}),
            "window": cfg.window.model_copy(update={"huber_px": r.huber_px})})
        super().__init__(cfg, calibration, use_imu=False)
        self._depth_range_m = (cfg.rgbd.min_depth_m, cfg.rgbd.max_depth_m)
        self._right_is_image = False
        self._anchors = ViewAnchors(r.anchors, self.K, r.ransac_reproj_px, r.huber_px)
        self.anchor_corrections = 0  # keyframes moved toward an anchor

    @classmethod
    def from_config(cls, cfg: VoConfig, calibration: Calibration, use_imu: bool = False) -> "RgbdVO":
        """The RGB-D VO of the `vo` section (no IMU) and the RGB-D camera's calibration."""
        if use_imu:
            raise InputError("RgbdVO: the RGB-D mode uses no IMU")
        return cls(cfg, calibration)

    @staticmethod
    def _camera(cfg: VoConfig, calibration: Calibration):
        cam = calibration.cam_rgbd
        if cam is None:
            raise InputError("calibration: field 'cam_rgbd': expected the RGB-D camera's intrinsics, got none")
        if np.any(cam.distortion != 0):
            raise InputError("calibration: field 'cam_rgbd.distortion': expected undistorted images (all zero)")
        return cam, cfg.rgbd.virtual_baseline_m, calibration.T_base_cam_rgbd

    def _views(self, frame: RgbdFrame) -> tuple[np.ndarray, np.ndarray]:
        if not isinstance(frame, RgbdFrame):
            raise InputError(f"RgbdVO.process: expected an RgbdFrame, got {type(frame).__name__}")
        grey, depth = to_grey(frame.image.pixels), frame.depth.depth_m
        if grey.shape[:2] != self._hw or depth.shape != self._hw:
            raise InputError(f"RgbdFrame: expected {self._hw[1]}x{self._hw[0]} colour and depth images "
                             f"(calibration cam_rgbd), got {grey.shape[1]}x{grey.shape[0]} and "
                             f"{depth.shape[1]}x{depth.shape[0]}")
        return grey, depth

    def _virtual_right_u(self, xy_px: np.ndarray, depth: np.ndarray) -> np.ndarray:
        z = depth_at(depth, xy_px, self.cfg.rgbd.max_depth_step)
        lo, hi = self._depth_range_m
        z = np.where((z >= lo) & (z <= hi), z, np.nan)
        return xy_px[:, 0] - self.K[0, 0] * self.baseline_m / z

    def _right_u_of_tracked(self, grey_l: np.ndarray, depth: np.ndarray, track_ids: np.ndarray,
                            track_xy: np.ndarray) -> np.ndarray:
        return self._virtual_right_u(track_xy, depth) if len(track_ids) else np.zeros(0)

    def _new_stereo_points(self, grey_l: np.ndarray, depth: np.ndarray, fl: Features,
                           right_job) -> tuple[np.ndarray, np.ndarray]:
        ur = self._virtual_right_u(fl.xy_px, depth)
        ok = np.isfinite(ur)
        xl = fl.xy_px[ok]
        return xl, np.column_stack([ur[ok], xl[:, 1]])

    def _add_keyframe(self, grey_l: np.ndarray, depth: np.ndarray, track_ids: np.ndarray,
                      track_xy: np.ndarray, R_prev_cur_cam: np.ndarray | None) -> int:
        n = super()._add_keyframe(grey_l, depth, track_ids, track_xy, R_prev_cur_cam)
        if self.cfg.rgbd.anchors.enabled:
            t0 = time.perf_counter()
            self._anchor(grey_l, depth)
            self.last_timing_ms["anchors"] = (time.perf_counter() - t0) * 1e3
        return n

    def _anchor(self, grey: np.ndarray, depth: np.ndarray) -> None:
        """Move the pose (and the map) toward the anchors' view of this keyframe; keep it if new."""
        fl = self._detector.detect(grey)
        z = depth_at(depth, fl.xy_px, self.cfg.rgbd.max_depth_step)
        lo, hi = self._depth_range_m
        ok = np.isfinite(z) & (z >= lo) & (z <= hi)
        xy, z = fl.xy_px[ok], z[ok]
        K = self.K
        X_cam = np.column_stack([(xy[:, 0] - K[0, 2]) / K[0, 0] * z, (xy[:, 1] - K[1, 2]) / K[1, 1] * z, z])
        T_meas = self._anchors.locate(self._T_world_cam, xy, X_cam, fl.descriptors[ok])
        if T_meas is not None:
            self._move_world(partial_correction(self._T_world_cam, T_meas, self.cfg.rgbd.anchors.gain))
            self.anchor_corrections += 1
        self._anchors.add_if_new(self._T_world_cam, X_cam, fl.descriptors[ok])
