"""Stereo visual(-inertial) odometry settings (`msotq.slam.vo`)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from msotq.config.base import Section


class OrbConfig(Section):
    # ORB-SLAM2 uses 1000-2000 features at 752x480 with 8 levels at scale 1.2; we need fewer
    # because we also track with KLT between keyframes.
    n_features: int = Field(600, ge=20)
    scale_factor: float = Field(1.2, gt=1.0, lt=2.0)
    n_levels: int = Field(4, ge=1, le=12)
    fast_threshold: int = Field(12, ge=1, le=100)
    edge_threshold_px: int = Field(15, ge=3)
    grid_cols: int = Field(8, ge=1)  # bucketing: features spread over a grid of cells
    grid_rows: int = Field(6, ge=1)


class StereoMatchConfig(Section):
    ratio: float = Field(0.8, gt=0, le=1.0)  # Lowe's d1/d2 test, eq. 8
    max_hamming: int = Field(64, ge=1, le=256)
    max_row_diff_px: float = Field(1.5, ge=0)  # epipolar constraint on rectified pairs
    min_disparity_px: float = Field(1.0, gt=0)
    min_depth_m: float = Field(0.2, gt=0)
    max_depth_m: float = Field(25.0, gt=0)


class KltConfig(Section):
    window_px: int = Field(11, ge=5)
    pyramid_levels: int = Field(3, ge=0, le=8)
    max_iterations: int = Field(10, ge=1)
    fb_max_px: float = Field(1.0, gt=0)  # forward-backward round-trip error allowed


class PoseConfig(Section):
    ransac_iterations: int = Field(100, ge=10)
    ransac_reproj_px: float = Field(2.0, gt=0)
    min_inliers: int = Field(15, ge=6)
    pixel_sigma_px: float = Field(1.0, gt=0)  # reprojection noise for the covariance
    huber_px: float = Field(1.5, gt=0)
    refine_iterations: int = Field(5, ge=1)
    # Gyro prior (VIO): the integrated rotation over dt seconds is trusted to
    # gyro_prior_sigma_radps * dt (a rate error, e.g. an uncorrected bias; MEMS white noise
    # over 0.1 s is far smaller), and a visual rotation further than gyro_gate_deg from it is
    # rejected.
    gyro_prior_sigma_radps: float = Field(0.003, gt=0)
    gyro_gate_deg: float = Field(3.0, gt=0)
    # A pose that moves the camera faster than this from the prediction is a wrong PnP
    # solution (a quadruped trots at under 2 m/s and turns at under 3 rad/s).
    max_speed_mps: float = Field(2.0, gt=0)
    max_rate_radps: float = Field(3.0, gt=0)
    gyro_ransac: bool = True  # VIO: 2-point translation RANSAC under the gyro's rotation (else P3P)
    # Online gyro bias: the fraction of each frame's gyro-vs-visual rotation gap taken up
    # (a slow low-pass; 0 turns it off).
    gyro_bias_gain: float = Field(0.02, ge=0, le=1)


class KeyframeConfig(Section):
    min_tracked: int = Field(50, ge=10)  # fewer tracked points than this: new keyframe
    min_tracked_ratio: float = Field(0.6, gt=0, le=1.0)  # of the keyframe's starting count
    max_translation_m: float = Field(0.3, gt=0)
    max_rotation_deg: float = Field(10.0, gt=0)
    max_frames: int = Field(10, ge=1)
    min_new_point_spacing_px: float = Field(10.0, ge=0)


class WindowConfig(Section):
    enabled: bool = True
    n_keyframes: int = Field(5, ge=2)  # the local bundle adjustment's window
    max_iterations: int = Field(5, ge=1)
    huber_px: float = Field(1.5, gt=0)
    # "core": the C++ solver (~1 ms/window); "gtsam": the same graph in GTSAM, its reference.
    backend: Literal["core", "gtsam"] = "core"


class VoConfig(Section):
    orb: OrbConfig = OrbConfig()
    stereo: StereoMatchConfig = StereoMatchConfig()
    klt: KltConfig = KltConfig()
    pose: PoseConfig = PoseConfig()
    keyframe: KeyframeConfig = KeyframeConfig()
    window: WindowConfig = WindowConfig()
    min_init_points: int = Field(30, ge=6)  # stereo points needed to (re)start tracking
    min_texture_std: float = Field(3.0, ge=0)  # grey-level spread below which a view is blank
    # OpenCV's thread pool for the process (cv2.setNumThreads; 0 leaves OpenCV's default).
    # On 2 cores a pool of two cost the closed loop's slam stage CPU time (0.41 against 0.33 s
    # per simulated s, seed 3) and saved it no wall time, while the other core is busy with
    # the rest of the stack anyway; a KLT alone costs 1.1-1.3x the CPU on two threads
    # (`bench.stack_parts`). The results are the same either way.
    opencv_threads: int = Field(1, ge=0)
    # A keyframe's ORB on the right image runs on a thread of its own while this one tracks
    # and detects on the left (OpenCV releases the GIL): the same features, a keyframe's
    # wall time shorter by about one detection (7 ms on 320 x 240), for a little more CPU
    # (threads side by side run 10-20 % slower on a 2-vCPU machine: docs/benchmarks.md).
    stereo_orb_thread: bool = True
