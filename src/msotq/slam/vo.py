"""Stereo visual(-inertial) odometry: the paper's §III.A.b.

Per frame KLT tracks keyframe points (forward-backward checked) and PnP RANSAC plus Gauss-Newton
gives the pose, with a gyro prior in VIO mode. Keyframes match ORB stereo (ratio test, epipolar),
triangulate depth = B f / d and run a small window BA; a blank view is lost and the pose coasts.
In VIO mode a still IMU and a still image hold the pose and zero the velocity (a zero-velocity
update), take the gyro bias from the still samples, and level the start from their gravity.
"""

from __future__ import annotations

from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from enum import Enum

import time

import cv2
import numpy as np

from msotq.calibration import Calibration
from msotq.config.vo import VoConfig
from msotq.errors import InputError
from msotq.geometry.se3 import exp_so3, inv_se3, make_T
from msotq.slam.vo_features import OrbDetector, match_stereo, refine_right_klt, to_grey, triangulate
from msotq.slam.vo_pose import (adjoint_rot_trans, log_so3_small, ransac_pnp, ransac_translation,
                                refine_pose, reprojection_errors)
from msotq.slam.vo_window import Keyframe, optimise_window
from msotq.slam.vo_zupt import ZeroVelocityDetector
from msotq.types import ImuBatch, PoseEstimate, StereoPair


class VoState(str, Enum):
    INITIALISING = "initialising"
    TRACKING = "tracking"
    LOST = "lost"
    REINITIALISED = "reinitialised"


@dataclass(frozen=True)
class VoStatus:
    """Health of the last `process` call."""

    stamp_s: float
    state: VoState
    n_tracked: int  # points KLT carried into this frame
    n_inliers: int  # of those, consistent with the pose
    rms_px: float
    keyframe: bool
    frames_lost: int  # consecutive frames without a visual pose
    stationary: bool = False  # at rest: the pose held by the zero-velocity update

    @property
    def tracking_lost(self) -> bool:
        return self.state == VoState.LOST


def integrate_gyro(imu: ImuBatch, t0_s: float, t1_s: float, bias_radps: np.ndarray,
                   last_gyro_radps: np.ndarray | None) -> tuple[np.ndarray, int]:
    """R_imu(t0)_imu(t1) from gyro samples, each held over the interval it ends; the last
    sample also covers any gap up to t1. Returns the rotation and the samples used."""
    m = (imu.stamp_s > t0_s) & (imu.stamp_s <= t1_s)
    stamps, gyro = imu.stamp_s[m], imu.gyro_radps[m]
    if len(stamps) == 0:
        if last_gyro_radps is None:
            return np.eye(3), 0
        return exp_so3((last_gyro_radps - bias_radps) * (t1_s - t0_s)), 0
    edges = np.concatenate([[t0_s], stamps])
    dts = np.diff(edges)
    R = np.eye(3)
    for w, dt in zip(gyro, dts):
        R = R @ exp_so3((w - bias_radps) * dt)
    if stamps[-1] < t1_s:
        R = R @ exp_so3((gyro[-1] - bias_radps) * (t1_s - stamps[-1]))
    return R, int(len(stamps))


_ORB_POOL: ThreadPoolExecutor | None = None


def _orb_pool() -> ThreadPoolExecutor:
    """One worker for the right images' ORB, shared by every StereoVO of the process (each
    waits for its own job before it returns)."""
    global _ORB_POOL
    if _ORB_POOL is None:
        _ORB_POOL = ThreadPoolExecutor(1, thread_name_prefix="msotq-vo-orb")
    return _ORB_POOL


def _is_blank(grey: np.ndarray, min_std: float) -> bool:
    """A black or featureless view (grey-level spread of a sparse sample below `min_std`)."""
    return float(grey[::4, ::4].std()) < min_std


def gravity_aligned_R_world_base(accel_imu_mps2: np.ndarray, R_base_imu: np.ndarray) -> np.ndarray:
    """The smallest rotation taking the measured 'up' (mean specific force) to world +z."""
    up_base = R_base_imu @ accel_imu_mps2
    up_base = up_base / np.linalg.norm(up_base)
    axis = np.cross(up_base, [0.0, 0.0, 1.0])
    s, c = np.linalg.norm(axis), float(up_base[2])
    if s < 1e-9:
        return np.eye(3)
    return exp_so3(axis / s * np.arctan2(s, c))


class StereoVO:
    """Stereo VO (use_imu=False) or VIO (gyro-aided, use_imu=True) on rectified pairs."""

    def __init__(self, cfg: VoConfig, calibration: Calibration, use_imu: bool) -> None:
        cam, baseline_m, T_base_cam = self._camera(cfg, calibration)
        self.cfg = cfg
        self.use_imu = use_imu
        if cfg.opencv_threads:
            cv2.setNumThreads(cfg.opencv_threads)
        self.K = cam.K.copy()
        self._hw = (int(cam.height), int(cam.width))
        self.baseline_m = float(baseline_m)
        self.T_base_cam = np.asarray(T_base_cam, dtype=np.float64)
        self.T_cam_base = inv_se3(self.T_base_cam)
        T_cam_imu = self.T_cam_base @ np.asarray(calibration.T_base_imu)
        self.R_cam_imu = T_cam_imu[:3, :3]
        self.R_base_imu = np.asarray(calibration.T_base_imu)[:3, :3]
        self._depth_range_m = (cfg.stereo.min_depth_m, cfg.stereo.max_depth_m)
        self._right_is_image = True  # the second view is a right image (not a depth map)
        self._detector = OrbDetector(cfg.orb)
        self._detector_right = OrbDetector(cfg.orb)  # its own cv2.ORB: it may run on another thread
        self._rng = np.random.default_rng(0)
        self._klt_criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, cfg.klt.max_iterations, 0.01)
        self._reset_map()
        self._T_world_cam: np.ndarray | None = None
        self._velocity_world_mps = np.zeros(3)  # of the base
        self._velocity_cam_mps = np.zeros(3)
        self._dt = 0.0
        self._prev_stamp: float | None = None
        self._last_gyro: np.ndarray | None = None
        self._gyro_bias = np.zeros(3)
        self._zupt = ZeroVelocityDetector(cfg.zupt)
        self._moved = False  # a frame has been tracked in motion since the start
        self._still_accel_sum = np.zeros(3)
        self._still_windows = 0
        self._last_cov_cw = np.eye(6) * 1e-6
        self._frames_lost = 0
        self._frame_index = 0
        self._next_landmark_id = 0
        self.status: VoStatus | None = None
        self.last_timing_ms: dict[str, float] = {}

    @classmethod
    def from_config(cls, cfg: VoConfig, calibration: Calibration, use_imu: bool) -> "StereoVO":
        """The VO (or VIO with `use_imu`) of the `vo` section and the stereo calibration."""
        return cls(cfg, calibration, use_imu)

    @staticmethod
    def _camera(cfg: VoConfig, calibration: Calibration):
        """(intrinsics, baseline in m, T_base_cam) of the left camera of the rectified pair."""
        if calibration.cam_left is None:
            raise InputError("calibration: field 'cam_left': expected the rectified stereo intrinsics, got none")
        if not calibration.stereo_baseline_m > 0:
            raise InputError(f"calibration: field 'stereo_baseline_m': expected > 0, "
                             f"got {calibration.stereo_baseline_m}")
        return calibration.cam_left, calibration.stereo_baseline_m, calibration.T_base_cam_left

    # -- state ------------------------------------------------------------------------
    def _reset_map(self) -> None:
        self._landmarks: dict[int, np.ndarray] = {}
        self._track_ids = np.zeros(0, dtype=int)
        self._track_xy = np.zeros((0, 2))
        self._end_rest()
        self._prev_grey: np.ndarray | None = None
        self._window: deque[Keyframe] = deque(maxlen=self.cfg.window.n_keyframes)
        self._kf_T_world_cam: np.ndarray | None = None
        self._kf_stamp = 0.0
        self._kf_start_count = 0
        self._frames_since_kf = 0
        self._R_since_kf_gyro = np.eye(3)

    # -- the one method ---------------------------------------------------------------
    def _views(self, frame: StereoPair) -> tuple[np.ndarray, np.ndarray]:
        """(grey left image, what gives depth: the grey right image)."""
        if frame.left.shape[:2] != self._hw:
            raise InputError(f"StereoPair.left: expected {self._hw[1]}x{self._hw[0]} pixels "
                             f"(calibration cam_left), got {frame.left.shape[1]}x{frame.left.shape[0]}")
        return to_grey(frame.left), to_grey(frame.right)

    def process(self, pair: StereoPair, imu: ImuBatch | None = None) -> PoseEstimate:
        """The base pose in the world for this pair. `imu` holds (at least) the samples since
        the previous pair; it is ignored in VO mode."""
        t_start = time.perf_counter()
        self.last_timing_ms = {}
        stamp = float(pair.stamp_s)
        self._stamp = stamp
        if self._prev_stamp is not None and stamp <= self._prev_stamp:
            raise InputError(f"{type(pair).__name__}.stamp_s: expected increasing stamps, got {stamp} "
                             f"after {self._prev_stamp}")
        grey_l, grey_r = self._views(pair)
        imu = imu if (imu is not None and self.use_imu) else None

        R_prev_cur_cam = None  # gyro rotation of the left camera since the previous frame
        if imu is not None and len(imu):
            self._zupt.add(imu, stamp)
            if self._T_world_cam is None:
                self._initial_attitude = gravity_aligned_R_world_base(imu.accel_mps2.mean(0), self.R_base_imu)
            if self._prev_stamp is not None:
                R_imu, _ = integrate_gyro(imu, self._prev_stamp, stamp, self._gyro_bias, self._last_gyro)
                R_prev_cur_cam = self.R_cam_imu @ R_imu @ self.R_cam_imu.T
            upto = imu.stamp_s <= stamp
            if upto.any():
                self._last_gyro = imu.gyro_radps[upto][-1]
        elif imu is not None and self._prev_stamp is not None and self._last_gyro is not None:
            R_imu, _ = integrate_gyro(imu, self._prev_stamp, stamp, self._gyro_bias, self._last_gyro)
            R_prev_cur_cam = self.R_cam_imu @ R_imu @ self.R_cam_imu.T

        if self._T_world_cam is None:
            out = self._first_frame(stamp, grey_l, grey_r)
        else:
            out = self._track(stamp, grey_l, grey_r, R_prev_cur_cam)
        self._prev_stamp = stamp
        self._frame_index += 1
        self.last_timing_ms["total"] = (time.perf_counter() - t_start) * 1e3
        return out

    # -- stages -----------------------------------------------------------------------
    def _first_frame(self, stamp: float, grey_l: np.ndarray, grey_r: np.ndarray) -> PoseEstimate:
        R0 = getattr(self, "_initial_attitude", np.eye(3))
        T_world_base = make_T(R0, np.zeros(3))
        self._T_world_cam = T_world_base @ self.T_base_cam
        ok = self._start_map(stamp, grey_l, grey_r)
        state = VoState.INITIALISING if ok else VoState.LOST
        if not ok:
            self._frames_lost += 1
        self._set_status(stamp, state, 0, len(self._track_ids), 0.0, ok)
        return self._estimate(stamp, np.eye(6) * 1e-6, valid=ok)

    def _start_map(self, stamp: float, grey_l: np.ndarray, grey_r: np.ndarray) -> bool:
        """A fresh map from this frame's stereo points, at the current pose; False if blank."""
        self._reset_map()
        if _is_blank(grey_l, self.cfg.min_texture_std):
            return False
        n = self._add_keyframe(grey_l, grey_r, np.zeros(0, dtype=int), np.zeros((0, 2)), None)
        if n < self.cfg.min_init_points:
            self._reset_map()
            return False
        self._set_prev(grey_l)
        return True

    def _set_prev(self, grey_l: np.ndarray) -> None:
        self._prev_grey = grey_l

    def _predict(self, R_prev_cur_cam: np.ndarray | None) -> np.ndarray:
        """T_world_cam now, from the last pose: gyro rotation (or none) and constant velocity."""
        T = self._T_world_cam
        T_pred = T.copy()
        if R_prev_cur_cam is not None:
            T_pred[:3, :3] = T[:3, :3] @ R_prev_cur_cam
        T_pred[:3, 3] = T[:3, 3] + self._velocity_cam_mps * self._dt
        return T_pred

    def _track(self, stamp: float, grey_l: np.ndarray, grey_r: np.ndarray,
               R_prev_cur_cam: np.ndarray | None) -> PoseEstimate:
        self._dt = stamp - self._prev_stamp
        T_pred = self._predict(R_prev_cur_cam)
        T_prev = self._T_world_cam.copy()
        blank = _is_blank(grey_l, self.cfg.min_texture_std)

        if self._prev_grey is None or len(self._track_ids) == 0 or blank:
            return self._lost_or_restart(stamp, grey_l, grey_r, T_pred, T_prev, blank)

        t0 = time.perf_counter()
        ids, xy = self._klt(self._prev_grey, grey_l, self._track_xy)
        t1 = time.perf_counter()
        self.last_timing_ms["klt"] = (t1 - t0) * 1e3
        ok = ids >= 0
        tracked_ids = self._track_ids[ok]
        tracked_xy = xy[ok]
        n_tracked = len(tracked_ids)
        # Image motion since the rest began, not since the last frame: a slow start adds up.
        rest_xy = (self._track_xy if self._rest_xy is None else self._rest_xy)[ok]
        if self.use_imu and self._zupt.still(tracked_xy, rest_xy):
            held = self._hold(stamp, tracked_ids, tracked_xy, rest_xy, grey_l, grey_r, n_tracked)
            if held is not None:
                return held
        self._end_rest()
        fit = None
        if n_tracked >= self.cfg.pose.min_inliers:
            X = np.stack([self._landmarks[j] for j in tracked_ids.tolist()])
            fit = self._solve_pose(X, tracked_xy, T_pred, R_prev_cur_cam)
        self.last_timing_ms["pose"] = (time.perf_counter() - t1) * 1e3
        if fit is None:
            return self._lost_or_restart(stamp, grey_l, grey_r, T_pred, T_prev, blank)

        T_cam_world, inliers, cov_cw, rms = fit
        self._moved = True
        self._last_cov_cw = cov_cw
        self._T_world_cam = inv_se3(T_cam_world)
        self._track_ids, self._track_xy = tracked_ids[inliers], tracked_xy[inliers]
        self._frames_since_kf += 1
        if R_prev_cur_cam is not None:
            self._R_since_kf_gyro = self._R_since_kf_gyro @ R_prev_cur_cam
            self._update_gyro_bias(T_prev, R_prev_cur_cam)
        self._update_velocity(T_prev)

        is_kf = self._need_keyframe()
        state = VoState.TRACKING
        if is_kf:
            t2 = time.perf_counter()
            self._add_keyframe(grey_l, grey_r, self._track_ids, self._track_xy, R_prev_cur_cam)
            self.last_timing_ms["keyframe"] = (time.perf_counter() - t2) * 1e3
        self._frames_lost = 0
        self._set_prev(grey_l)
        self._set_status(stamp, state, n_tracked, int(inliers.sum()), rms, is_kf)
        cov_base = self._cov_base(cov_cw)
        return self._estimate(stamp, cov_base, valid=True)

    def _hold(self, stamp: float, tracked_ids: np.ndarray, tracked_xy: np.ndarray, rest_xy: np.ndarray,
              grey_l: np.ndarray, grey_r: np.ndarray, n_tracked: int) -> PoseEstimate | None:
        """Zero-velocity update: keep the last pose, zero the velocity, learn the gyro bias (and, still
        since the start, gravity); None where too few tracks agree with the held pose."""
        pc = self.cfg.pose
        X = np.stack([self._landmarks[j] for j in tracked_ids.tolist()])
        err = reprojection_errors(self.K, inv_se3(self._T_world_cam), X, tracked_xy)
        inliers = err < pc.ransac_reproj_px
        if inliers.sum() < pc.min_inliers:
            return None
        self._track_ids, self._track_xy = tracked_ids[inliers], tracked_xy[inliers]
        rest_xy = rest_xy[inliers]
        self._velocity_cam_mps = np.zeros(3)
        self._velocity_world_mps = np.zeros(3)
        if self._rest_since_s is None:
            self._rest_since_s = self._prev_stamp
        # A brief lull may still turn slowly: learn from rest only once it has lasted.
        if stamp - self._rest_since_s >= self.cfg.zupt.learn_after_s:
            g = self.cfg.zupt.gyro_bias_gain
            self._gyro_bias = self._gyro_bias + g * (self._zupt.gyro_radps.mean(0) - self._gyro_bias)
            if not self._moved:  # still since the start: gravity from every still window so far
                self._still_accel_sum = self._still_accel_sum + self._zupt.accel_mps2.mean(0)
                self._still_windows += 1
                self._level(self._still_accel_sum / self._still_windows)
        is_kf = self._need_keyframe()
        if is_kf:  # the new points start their rest here
            self._add_keyframe(grey_l, grey_r, self._track_ids, self._track_xy, None)
            rest_xy = np.concatenate([rest_xy, self._track_xy[len(rest_xy):]])
        self._rest_xy = rest_xy
        self._frames_lost = 0
        self._set_prev(grey_l)
        rms = float(np.sqrt(np.mean(err[inliers] ** 2)))
        self._set_status(stamp, VoState.TRACKING, n_tracked, int(inliers.sum()), rms, is_kf, stationary=True)
        return self._estimate(stamp, self._cov_base(self._last_cov_cw), valid=True)

    def _end_rest(self) -> None:
        self._rest_xy: np.ndarray | None = None  # the tracks' pixels where the current rest began
        self._rest_since_s: float | None = None

    def _level(self, accel_imu_mps2: np.ndarray) -> None:
        """Turn the map about the base, the least, so that the mean specific force points up."""
        T_wb = self._T_world_cam @ self.T_cam_base
        R = gravity_aligned_R_world_base(accel_imu_mps2, T_wb[:3, :3] @ self.R_base_imu)
        p = T_wb[:3, 3]
        self._move_world(make_T(R, p - R @ p))

    def _move_world(self, T_fix: np.ndarray) -> None:
        """Apply a world-frame correction T_fix to the landmarks, the window and the pose."""
        R, t = T_fix[:3, :3], T_fix[:3, 3]
        for j, X in self._landmarks.items():
            self._landmarks[j] = R @ X + t
        for kf in self._window:
            kf.T_world_cam = T_fix @ kf.T_world_cam
        self._kf_T_world_cam = T_fix @ self._kf_T_world_cam
        self._T_world_cam = T_fix @ self._T_world_cam

    def _lost_or_restart(self, stamp: float, grey_l: np.ndarray, grey_r: np.ndarray,
                         T_pred: np.ndarray, T_prev: np.ndarray, blank: bool) -> PoseEstimate:
        """No visual pose: coast on the prediction, and try a fresh map from this view."""
        self._end_rest()
        self._T_world_cam = T_pred
        self._update_velocity(T_prev, damp=True)
        restarted = (not blank) and self._start_map(stamp, grey_l, grey_r)
        if restarted:
            self._set_status(stamp, VoState.REINITIALISED, 0, len(self._track_ids), 0.0, True)
            self._frames_lost = 0
        else:
            self._frames_lost += 1
            self._prev_grey = None
            self._set_status(stamp, VoState.LOST, 0, 0, float("inf"), False)
        # A coasted pose carries the drift of dead reckoning: large covariance, not valid.
        grow = 0.01 * max(self._frames_lost, 1)
        cov = np.diag([grow * 0.1] * 3 + [grow] * 3)
        return self._estimate(stamp, cov, valid=False)

    # -- pieces -----------------------------------------------------------------------
    def _klt(self, prev: np.ndarray, cur: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forward-backward KLT; returns indices (or -1 where lost) and the new positions."""
        c = self.cfg.klt
        win = (c.window_px, c.window_px)
        p0 = xy.astype(np.float32).reshape(-1, 1, 2)
        p1, st1, _ = cv2.calcOpticalFlowPyrLK(prev, cur, p0, None, winSize=win, maxLevel=c.pyramid_levels,
                                              criteria=self._klt_criteria)
        p0b, st2, _ = cv2.calcOpticalFlowPyrLK(cur, prev, p1, None, winSize=win, maxLevel=c.pyramid_levels,
                                               criteria=self._klt_criteria)
        p1 = p1.reshape(-1, 2).astype(np.float64)
        fb = np.linalg.norm(p0b.reshape(-1, 2) - xy, axis=1)
        h, w = cur.shape[:2]
        ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < c.fb_max_px)
        ok &= (p1[:, 0] >= 0) & (p1[:, 0] <= w - 1) & (p1[:, 1] >= 0) & (p1[:, 1] <= h - 1)
        idx = np.where(ok, np.arange(len(xy)), -1)
        return idx, p1

    def _solve_pose(self, X_world: np.ndarray, uv: np.ndarray, T_world_cam_pred: np.ndarray,
                    R_prev_cur_cam: np.ndarray | None):
        pc = self.cfg.pose
        T_cw_pred = inv_se3(T_world_cam_pred)
        R_prior = T_cw_pred[:3, :3] if R_prev_cur_cam is not None else None
        if R_prior is not None and pc.gyro_ransac:
            hyp = ransac_translation(self.K, R_prior, X_world, uv, pc.ransac_iterations,
                                     pc.ransac_reproj_px, self._rng)
        else:
            hyp = ransac_pnp(self.K, X_world, uv, T_cw_pred, pc.ransac_iterations, pc.ransac_reproj_px)
        if hyp is None:
            return None
        T0, inl = hyp
        if inl.sum() < pc.min_inliers:
            return None
        T, cov, _ = refine_pose(self.K, T0, X_world[inl], uv[inl], pc.refine_iterations, pc.huber_px,
                                pc.pixel_sigma_px, R_prior, self._gyro_sigma_rad(self._dt))
        # Re-select inliers under the refined pose, then polish once more on them.
        err = reprojection_errors(self.K, T, X_world, uv)
        inl = err < pc.ransac_reproj_px
        if inl.sum() < pc.min_inliers:
            return None
        T, cov, rms = refine_pose(self.K, T, X_world[inl], uv[inl], 2, pc.huber_px,
                                  pc.pixel_sigma_px, R_prior, self._gyro_sigma_rad(self._dt))
        if R_prior is not None:
            gap_deg = np.degrees(np.linalg.norm(log_so3_small(T[:3, :3] @ R_prior.T)))
            if gap_deg > pc.gyro_gate_deg:
                return None
        # Motion gate: a jump no walking robot makes means a wrong solution, not motion.
        dt = max(self._dt, 1e-3)
        jump_m = np.linalg.norm(inv_se3(T)[:3, 3] - T_world_cam_pred[:3, 3])
        turn_rad = np.linalg.norm(log_so3_small(T[:3, :3] @ T_world_cam_pred[:3, :3]))
        if jump_m > pc.max_speed_mps * dt + 0.05 or turn_rad > pc.max_rate_radps * dt + 0.02:
            return None
        return T, inl, cov, rms

    def _need_keyframe(self) -> bool:
        k = self.cfg.keyframe
        n = len(self._track_ids)
        if n < k.min_tracked or n < k.min_tracked_ratio * self._kf_start_count:
            return True
        if self._frames_since_kf >= k.max_frames:
            return True
        T_rel = inv_se3(self._kf_T_world_cam) @ self._T_world_cam
        if np.linalg.norm(T_rel[:3, 3]) > k.max_translation_m:
            return True
        return np.degrees(np.linalg.norm(log_so3_small(T_rel[:3, :3]))) > k.max_rotation_deg

    def _add_keyframe(self, grey_l: np.ndarray, grey_r: np.ndarray, track_ids: np.ndarray,
                      track_xy: np.ndarray, R_prev_cur_cam: np.ndarray | None) -> int:
        """Stereo-observe the tracked points, add new ORB stereo points, run the window BA.
        Returns the number of points the new keyframe tracks."""
        T_wc = self._T_world_cam
        # The right image's features depend on nothing below: found meanwhile, elsewhere.
        right_job = _orb_pool().submit(self._detector_right.detect, grey_r) \
            if self.cfg.stereo_orb_thread and self._right_is_image else None
        # 1. Right-image positions of the tracked points.
        obs_r = self._right_u_of_tracked(grey_l, grey_r, track_ids, track_xy)
        # 2. New stereo points away from the tracked ones.
        mask = np.full(grey_l.shape[:2], 255, dtype=np.uint8)
        r = int(self.cfg.keyframe.min_new_point_spacing_px)
        for x, y in track_xy.astype(int):
            cv2.circle(mask, (int(x), int(y)), r, 0, -1)
        fl = self._detector.detect(grey_l, mask)
        xl, xr = self._new_stereo_points(grey_l, grey_r, fl, right_job)
        min_z, max_z = self._depth_range_m
        P_cam = triangulate(xl, xr, self.K, self.baseline_m) if len(xl) else np.zeros((0, 3))
        good = np.isfinite(P_cam).all(1) & (P_cam[:, 2] >= min_z) & (P_cam[:, 2] <= max_z) \
            if len(xl) else np.zeros(0, dtype=bool)
        xl, xr, P_cam = xl[good], xr[good], P_cam[good]
        new_ids = np.arange(self._next_landmark_id, self._next_landmark_id + len(xl))
        self._next_landmark_id += len(xl)
        P_world = P_cam @ T_wc[:3, :3].T + T_wc[:3, 3]
        for j, p in zip(new_ids.tolist(), P_world):
            self._landmarks[j] = p
        # 3. The keyframe and its window.
        ids = np.concatenate([track_ids, new_ids]).astype(int)
        obs = np.concatenate([np.column_stack([track_xy[:, 0], obs_r, track_xy[:, 1]]),
                              np.column_stack([xl[:, 0], xr[:, 0], xl[:, 1]])])
        kf = Keyframe(self._frame_index, T_wc.copy(), ids, obs,
                      self._R_since_kf_gyro.copy() if R_prev_cur_cam is not None else None,
                      self._stamp - self._kf_stamp, new_ids)
        self._window.append(kf)
        if self.cfg.window.enabled and len(self._window) >= 2:
            t0 = time.perf_counter()
            self._run_window()
            self.last_timing_ms["window"] = (time.perf_counter() - t0) * 1e3
        self._track_ids = ids
        self._track_xy = np.concatenate([track_xy, xl])
        self._kf_T_world_cam = self._T_world_cam.copy()
        self._kf_stamp = self._stamp
        self._kf_start_count = len(ids)
        self._frames_since_kf = 0
        self._R_since_kf_gyro = np.eye(3)
        self._forget_landmarks()
        return len(ids)

    def _right_u_of_tracked(self, grey_l: np.ndarray, grey_r: np.ndarray, track_ids: np.ndarray,
                            track_xy: np.ndarray) -> np.ndarray:
        """Right-image column of each tracked point (NaN where not found), KLT from its predicted depth."""
        sc, fx = self.cfg.stereo, self.K[0, 0]
        obs_r = np.full(len(track_ids), np.nan)
        if len(track_ids):
            T_cw = inv_se3(self._T_world_cam)
            X = np.stack([self._landmarks[j] for j in track_ids.tolist()])
            z = (X @ T_cw[:3, :3].T + T_cw[:3, 3])[:, 2]
            guess = track_xy.copy()
            guess[:, 0] -= fx * self.baseline_m / np.maximum(z, sc.min_depth_m)
            xr, ok = refine_right_klt(grey_l, grey_r, track_xy, guess, max_row_diff_px=sc.max_row_diff_px)
            d = track_xy[:, 0] - xr[:, 0]
            ok &= (d >= sc.min_disparity_px) & (d <= fx * self.baseline_m / sc.min_depth_m)
            obs_r[ok] = xr[ok, 0]
        return obs_r

    def _new_stereo_points(self, grey_l: np.ndarray, grey_r: np.ndarray, fl, right_job) -> tuple[np.ndarray, np.ndarray]:
        """Left and right pixels (N, 2) of the new left features matched in the right image."""
        sc, fx = self.cfg.stereo, self.K[0, 0]
        fr = right_job.result() if right_job is not None else self._detector_right.detect(grey_r)
        m = match_stereo(fl, fr, sc, fx, self.baseline_m)
        xl, xr0 = fl.xy_px[m.left_idx], fr.xy_px[m.right_idx]
        xr, ok = refine_right_klt(grey_l, grey_r, xl, xr0, max_row_diff_px=sc.max_row_diff_px)
        xl, xr = xl[ok], xr[ok]
        xr[:, 1] = xl[:, 1]  # rectified: the same row by construction
        return xl, xr

    def _run_window(self) -> None:
        w = self.cfg.window
        kfs = list(self._window)
        K = self.K
        poses, points = optimise_window(
            kfs, self._landmarks, K[0, 0], K[1, 1], K[0, 2], K[1, 2], self.baseline_m,
            self.cfg.pose.pixel_sigma_px, w.huber_px, w.max_iterations,
            self.cfg.pose.gyro_prior_sigma_radps if self.use_imu else None, backend=w.backend)
        if not points:
            return
        for kf, T in zip(kfs, poses):
            # Points this keyframe triangulated that the BA left out (seen once so far) must
            # move with it, or they would disagree with the refined pose.
            T_fix = T @ inv_se3(kf.T_world_cam)
            for j in kf.new_ids.tolist():
                if j not in points and j in self._landmarks:
                    self._landmarks[j] = T_fix[:3, :3] @ self._landmarks[j] + T_fix[:3, 3]
            kf.T_world_cam = T
        self._landmarks.update(points)
        self._T_world_cam = poses[-1].copy()

    def _forget_landmarks(self) -> None:
        """Keep the landmarks that the window or the tracks still refer to."""
        keep = set(self._track_ids.tolist())
        for kf in self._window:
            keep.update(kf.landmark_ids.tolist())
        if len(keep) < len(self._landmarks):
            self._landmarks = {j: p for j, p in self._landmarks.items() if j in keep}

    def _update_velocity(self, T_prev: np.ndarray, damp: bool = False) -> None:
        """Smoothed camera and base velocities in the world (the gait's bob averages out)."""
        if damp:  # coasting: let the guess fade rather than carry the robot away
            self._velocity_cam_mps = 0.9 * self._velocity_cam_mps
            self._velocity_world_mps = 0.9 * self._velocity_world_mps
            return
        dt = max(self._dt, 1e-6)
        v_cam = (self._T_world_cam[:3, 3] - T_prev[:3, 3]) / dt
        p_base = (self._T_world_cam @ self.T_cam_base)[:3, 3]
        p_base_prev = (T_prev @ self.T_cam_base)[:3, 3]
        v_base = (p_base - p_base_prev) / dt
        self._velocity_cam_mps = 0.5 * self._velocity_cam_mps + 0.5 * v_cam
        self._velocity_world_mps = 0.5 * self._velocity_world_mps + 0.5 * v_base

    def _update_gyro_bias(self, T_prev: np.ndarray, R_prev_cur_cam: np.ndarray) -> None:
        """Slow estimate of the gyro bias from the visual rotations (in the imu frame)."""
        R_vis = T_prev[:3, :3].T @ self._T_world_cam[:3, :3]
        err_cam = log_so3_small(R_prev_cur_cam.T @ R_vis)  # what the gyro missed, rad
        err_imu = self.R_cam_imu.T @ err_cam
        dt = max(self._dt, 1e-6)
        self._gyro_bias = self._gyro_bias - self.cfg.pose.gyro_bias_gain * err_imu / dt

    def _gyro_sigma_rad(self, dt_s: float) -> float:
        return max(self.cfg.pose.gyro_prior_sigma_radps * dt_s, 1e-6)

    def _cov_base(self, cov_cam_world: np.ndarray) -> np.ndarray:
        """Covariance of T_world_base's right perturbation from T_cam_world's left one."""
        Ad = adjoint_rot_trans(self.T_base_cam)
        return Ad @ cov_cam_world @ Ad.T

    def _estimate(self, stamp: float, cov: np.ndarray, valid: bool) -> PoseEstimate:
        T_world_base = self._T_world_cam @ self.T_cam_base
        v = self._velocity_world_mps
        return PoseEstimate(stamp, T_world_base, cov, v, valid)

    def _set_status(self, stamp: float, state: VoState, n_tracked: int, n_inliers: int, rms: float,
                    keyframe: bool, stationary: bool = False) -> None:
        self.status = VoStatus(stamp, state, n_tracked, n_inliers, rms, keyframe, self._frames_lost, stationary)
