"""Stereo visual(-inertial) odometry settings (`msotq.slam.vo`)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from msotq.config.base import Section


class OrbConfig(Section):
    """ORB features: fewer than ORB-SLAM2's 1000-2000 at 752x480, since KLT tracks between keyframes."""

    n_features: int = Field(600, ge=20, description="ORB features detected per image.")
    scale_factor: float = Field(1.2, gt=1.0, lt=2.0, description="Scale between pyramid levels.")
    n_levels: int = Field(4, ge=1, le=12, description="Pyramid levels.")
    fast_threshold: int = Field(12, ge=1, le=100, description="FAST corner threshold, grey levels.")
    edge_threshold_px: int = Field(15, ge=3, description="Border where no features are detected, px.")
    grid_cols: int = Field(8, ge=1, description="Bucketing grid columns: features spread over its cells.")
    grid_rows: int = Field(6, ge=1, description="Bucketing grid rows.")


class StereoMatchConfig(Section):
    """Left-right matching of ORB features on a rectified pair."""

    ratio: float = Field(0.8, gt=0, le=1.0, description="Lowe's ratio test d1/d2 bound (eq. 8).")
    max_hamming: int = Field(64, ge=1, le=256, description="Largest descriptor distance of a match, bits.")
    max_row_diff_px: float = Field(
        1.5, ge=0, description="Largest row difference of a match (epipolar constraint on rectified pairs), px.")
    min_disparity_px: float = Field(1.0, gt=0, description="Smallest disparity of a match, px.")
    min_depth_m: float = Field(0.2, gt=0, description="Nearest triangulated depth kept, m.")
    max_depth_m: float = Field(25.0, gt=0, description="Farthest triangulated depth kept, m.")


class KltConfig(Section):
    """Pyramidal Lucas-Kanade tracking between frames, checked forward and backward."""

    window_px: int = Field(11, ge=5, description="Search window edge, px.")
    pyramid_levels: int = Field(3, ge=0, le=8, description="Pyramid levels above the image.")
    max_iterations: int = Field(10, ge=1, description="Iterations per level.")
    fb_max_px: float = Field(1.0, gt=0, description="Largest forward-backward round-trip error of a track, px.")


class PoseConfig(Section):
    """Frame pose from 3D-2D matches: RANSAC, robust refinement, the gyro prior and sanity gates."""

    ransac_iterations: int = Field(100, ge=10, description="RANSAC iterations.")
    ransac_reproj_px: float = Field(2.0, gt=0, description="RANSAC inlier reprojection threshold, px.")
    min_inliers: int = Field(15, ge=6, description="Fewest inliers for a pose to be accepted.")
    pixel_sigma_px: float = Field(1.0, gt=0, description="Reprojection noise assumed for the pose covariance, px.")
    huber_px: float = Field(1.5, gt=0, description="Huber threshold of the refinement, px.")
    refine_iterations: int = Field(5, ge=1, description="Gauss-Newton iterations of the refinement.")
    gyro_prior_sigma_radps: float = Field(
        0.003, gt=0, description="VIO: the gyro-integrated rotation over dt is trusted to this times dt, rad/s "
                                 "(a rate error such as an uncorrected bias; MEMS white noise is far smaller).")
    gyro_gate_deg: float = Field(
        3.0, gt=0, description="VIO: a visual rotation farther than this from the gyro's is rejected, deg.")
    max_speed_mps: float = Field(
        2.0, gt=0, description="A pose moving the camera faster than this from the prediction is a wrong PnP "
                               "solution, m/s (a quadruped trots at under 2 m/s).")
    max_rate_radps: float = Field(
        3.0, gt=0, description="A pose turning faster than this from the prediction is a wrong PnP solution, "
                               "rad/s (a quadruped turns at under 3 rad/s).")
    gyro_ransac: bool = Field(
        True, description="VIO: 2-point translation RANSAC under the gyro's rotation, else P3P.")
    gyro_bias_gain: float = Field(
        0.02, ge=0, le=1, description="Online gyro bias: fraction of each frame's gyro-vs-visual rotation gap "
                                      "taken up (a slow low-pass; 0 turns it off).")


class KeyframeConfig(Section):
    """When a frame becomes a keyframe, and where new points are added."""

    min_tracked: int = Field(50, ge=10, description="Fewer tracked points than this makes a new keyframe.")
    min_tracked_ratio: float = Field(
        0.6, gt=0, le=1.0, description="Tracked fraction of the keyframe's starting count below which a "
                                       "new keyframe is made.")
    max_translation_m: float = Field(0.3, gt=0, description="Travel since the keyframe that makes a new one, m.")
    max_rotation_deg: float = Field(10.0, gt=0, description="Rotation since the keyframe that makes a new one, deg.")
    max_frames: int = Field(10, ge=1, description="Frames since the keyframe that make a new one.")
    min_new_point_spacing_px: float = Field(
        10.0, ge=0, description="Smallest distance of a new point from a tracked one, px.")


class WindowConfig(Section):
    """The local bundle adjustment over the last keyframes."""

    enabled: bool = Field(True, description="Run the local bundle adjustment.")
    n_keyframes: int = Field(5, ge=2, description="Keyframes in the window.")
    max_iterations: int = Field(5, ge=1, description="Solver iterations per window.")
    huber_px: float = Field(1.5, gt=0, description="Huber threshold of the reprojection residuals, px.")
    backend: Literal["core", "gtsam"] = Field(
        "core", description="Solver: 'core' (C++, ~1 ms per window) or 'gtsam' (the same graph, its reference).")


class ZuptConfig(Section):
    """VIO: zero-velocity detection (still IMU and still image) and the pose hold it triggers."""

    enabled: bool = Field(False, description="Detect rest and hold the pose there (VIO only); off by default until the closed-loop sweep is rerun with it (docs/decisions/slam-vio-rest.md).")
    window_s: float = Field(0.3, gt=0, description="IMU samples up to this far before a frame judge its stillness, s.")
    min_samples: int = Field(10, ge=2, description="Fewest IMU samples in the window for a stillness verdict.")
    gyro_std_radps: float = Field(
        0.01, gt=0, description="Largest per-axis gyro standard deviation at rest, rad/s (about 3x a MEMS "
                                "gyro's white noise at 200 Hz).")
    accel_std_mps2: float = Field(
        0.08, gt=0, description="Largest per-axis accelerometer standard deviation at rest, m/s^2 (about 3x "
                                "a MEMS accelerometer's white noise at 200 Hz).")
    max_flow_px: float = Field(
        0.3, gt=0, description="Largest median KLT motion of the tracked points at rest, px.")
    learn_after_s: float = Field(
        1.0, ge=0, description="Rest that must have lasted before the gyro bias and gravity are learnt from it, s "
                               "(a one-frame lull may be a slow turn).")
    gyro_bias_gain: float = Field(
        0.2, ge=0, le=1, description="Fraction of the gap between the still window's mean gyro and the bias "
                                     "taken up per still frame.")


class RgbdAnchorConfig(Section):
    """`--mode rgbd`: keyframe views kept as anchors that a view seen again is pulled back toward."""

    enabled: bool = Field(True, description="Match each keyframe to the anchors and correct the pose toward them.")
    spacing_deg: float = Field(
        5.0, gt=0, description="A keyframe whose optical axis is farther than this from every anchor's becomes "
                               "one, deg (docs/decisions/slam-rgbd-anchors.md).")
    view_deg: float = Field(20.0, gt=0, description="Anchors within this angle of the keyframe's optical axis are "
                                                    "matched, deg.")
    candidates: int = Field(4, ge=1, description="Nearest anchors (by view angle) matched per keyframe.")
    min_inliers: int = Field(40, ge=6, description="Fewest PnP inliers for an anchor's pose to be used.")
    ratio: float = Field(0.8, gt=0, le=1.0, description="Lowe's ratio test bound of the descriptor matches.")
    max_hamming: int = Field(64, ge=1, le=256, description="Largest descriptor distance of a match, bits.")
    ransac_iterations: int = Field(200, ge=10, description="RANSAC iterations of the PnP against an anchor.")
    gain: float = Field(
        0.3, gt=0, le=1.0, description="Fraction of the way to the anchor's pose taken per keyframe: the anchor's "
                                       "own pose is noisy too (docs/decisions/slam-rgbd-anchors.md).")
    max_jump_m: float = Field(0.2, gt=0, description="An anchor's pose farther than this from the VO's is a wrong "
                                                     "match, m.")
    max_turn_deg: float = Field(10.0, gt=0, description="An anchor's pose turned more than this from the VO's is a "
                                                        "wrong match, deg.")


class RgbdConfig(Section):
    """`--mode rgbd`: the stereo machinery with depth read from a registered depth image."""

    virtual_baseline_m: float = Field(
        0.5, gt=0, description="Baseline of the virtual right camera that turns depth into a right-image column "
                               "for the window's stereo factors (ORB-SLAM2's bf), m: sets depth's weight there.")
    min_depth_m: float = Field(0.3, gt=0, description="Nearest depth used, m (a Kinect sees from about 0.5 m).")
    max_depth_m: float = Field(4.0, gt=0, description="Farthest depth used, m (Kinect noise grows as depth squared).")
    max_depth_step: float = Field(
        0.05, gt=0, description="Largest depth spread in a pixel's 3x3 neighbourhood, as a fraction of its depth: "
                                "a point on a depth edge is not used.")
    ransac_reproj_px: float = Field(
        4.0, gt=0, description="RANSAC inlier threshold in this mode, px (replaces pose.ransac_reproj_px): a "
                               "rolling-shutter, blurred Kinect image turning fast fits a rigid pose loosely.")
    huber_px: float = Field(3.0, gt=0, description="Huber threshold of the pose refinement and the window in "
                                                   "this mode, px (replaces pose.huber_px and window.huber_px).")
    anchors: RgbdAnchorConfig = Field(RgbdAnchorConfig(), description="View anchors against drift.")
    tum_camera: Literal["auto", "freiburg1", "freiburg2", "freiburg3"] = Field(
        "auto", description="TUM RGB-D folders: the published intrinsics to use; auto reads the sequence name in "
                            "groundtruth.txt's header.")


class VoConfig(Section):
    """Stereo visual(-inertial) odometry: features, tracking, pose, keyframes, window and threads."""

    orb: OrbConfig = Field(OrbConfig(), description="ORB detection.")
    stereo: StereoMatchConfig = Field(StereoMatchConfig(), description="Left-right matching.")
    klt: KltConfig = Field(KltConfig(), description="KLT tracking.")
    pose: PoseConfig = Field(PoseConfig(), description="Pose estimation.")
    keyframe: KeyframeConfig = Field(KeyframeConfig(), description="Keyframe selection.")
    window: WindowConfig = Field(WindowConfig(), description="Local bundle adjustment.")
    rgbd: RgbdConfig = Field(RgbdConfig(), description="RGB-D mode: depth from the depth image.")
    zupt: ZuptConfig = Field(ZuptConfig(), description="VIO: zero-velocity detection and pose hold.")
    min_init_points: int = Field(30, ge=6, description="Stereo points needed to (re)start tracking.")
    min_texture_std: float = Field(
        3.0, ge=0, description="Grey-level standard deviation below which a view counts as blank.")
    opencv_threads: int = Field(
        1, ge=0, description="OpenCV's thread pool for the process (cv2.setNumThreads; 0 leaves OpenCV's "
                             "default); one thread saves CPU on 2 cores (docs/decisions/slam-vo-threads.md).")
    stereo_orb_thread: bool = Field(
        True, description="Detect a keyframe's right-image ORB on a thread of its own while the left one "
                          "tracks: the same features, about one detection less wall time "
                          "(docs/decisions/slam-vo-threads.md).")
