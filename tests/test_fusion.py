"""The fusion graph on a known motion.

Inputs are synthetic measurements generated from an analytic trajectory (the measurement
models: an IMU, and two odometries that integrate noisy relative steps, so they drift like
real ones). The trajectory is used for evaluation only.
"""

from __future__ import annotations

import numpy as np
import pytest

from msotq.calibration import Calibration
from msotq.config.fusion import FusionConfig
from msotq.slam.fusion import FusionGraph, gravity_aligned_rotation
from msotq.types import PoseEstimate
from tests.synthetic_motion import aligned_rmse, drifting_odometry, imu_from_poses, trajectory

DURATION_S = 20.0
IMU_HZ = 200.0
KF_HZ = 10.0


@pytest.fixture(scope="module")
def motion():
    imu_t, imu_poses = trajectory(DURATION_S, IMU_HZ)
    imu = imu_from_poses(imu_t, imu_poses, gyro_sigma=2e-3, accel_sigma=2e-2, seed=3)
    step = int(IMU_HZ / KF_HZ)
    kf_t, kf_poses = imu_t[::step], imu_poses[::step]
    # LIO drifts slowly; VO drifts about three times faster, independently.
    lio = drifting_odometry(kf_poses, 0.002, 0.008, seed=1)
    vo = drifting_odometry(kf_poses, 0.004, 0.025, seed=2)
    return imu, kf_t, kf_poses, lio, vo


def run_fusion(motion, lio_ok=lambda t: True, vo_ok=lambda t: True, use_vo=True):
    imu, kf_t, _, lio, vo = motion
    graph = FusionGraph.from_config(FusionConfig(), Calibration())
    out, last_t = [], -1.0
    for t, T_lio, T_vo in zip(kf_t, lio, vo):
        batch = imu.between(last_t, t)
        last_t = t
        e_lio = PoseEstimate(t, T_lio) if lio_ok(t) else None
        e_vo = PoseEstimate(t, T_vo) if (use_vo and vo_ok(t)) else None
        out.append(graph.process(t, batch, e_lio, e_vo).T_world_base)
    return np.stack(out), graph


def test_gravity_alignment_levels_the_imu() -> None:
    accel = np.array([0.5, -0.3, 9.7])
    R = gravity_aligned_rotation(accel)
    up = R @ (accel / np.linalg.norm(accel))
    np.testing.assert_allclose(up, [0, 0, 1], atol=1e-9)
    assert abs(np.arctan2(R[1, 0], R[0, 0])) < 1e-9


def test_fused_beats_each_odometry(motion) -> None:
    _, _, gt, lio, vo = motion
    fused, graph = run_fusion(motion)
    rmse_lio = aligned_rmse(gt[:, :3, 3], lio[:, :3, 3])
    rmse_vo = aligned_rmse(gt[:, :3, 3], vo[:, :3, 3])
    rmse_fused = aligned_rmse(gt[:, :3, 3], fused[:, :3, 3])
    # Two independent drifts fused with an IMU: the fused error must be below the better one.
    assert rmse_fused < min(rmse_lio, rmse_vo), (rmse_fused, rmse_lio, rmse_vo)
    assert graph.stats.keyframes == len(gt)


def test_lidar_dropout_follows_vo(motion) -> None:
    _, _, gt, _, _ = motion
    clean, _ = run_fusion(motion)
    dropped, graph = run_fusion(motion, lio_ok=lambda t: not (8.0 <= t < 11.0))
    e_clean = aligned_rmse(gt[:, :3, 3], clean[:, :3, 3])
    e_drop = aligned_rmse(gt[:, :3, 3], dropped[:, :3, 3])
    # The bound: a 3 s LiDAR dropout keeps APE within 2x its fault-free value.
    assert e_drop <= 2.0 * e_clean + 0.01, (e_drop, e_clean)


def test_camera_blackout_follows_lio(motion) -> None:
    _, _, gt, _, _ = motion
    clean, _ = run_fusion(motion)
    black, _ = run_fusion(motion, vo_ok=lambda t: not (5.0 <= t < 10.0))
    e_clean = aligned_rmse(gt[:, :3, 3], clean[:, :3, 3])
    e_black = aligned_rmse(gt[:, :3, 3], black[:, :3, 3])
    assert e_black <= 2.0 * e_clean + 0.01, (e_black, e_clean)


def test_failing_odometry_is_outweighed_and_reported(motion) -> None:
    imu, kf_t, gt, lio, vo = motion
    vo_bad = vo.copy()
    # From 10 s on the VO jumps 0.5 m sideways every keyframe: a diverging odometry.
    jump = np.cumsum((kf_t >= 10.0) * 0.5)
    vo_bad[:, 1, 3] += jump
    graph = FusionGraph.from_config(FusionConfig(), Calibration())
    fused, last_t = [], -1.0
    for t, T_lio, T_vo in zip(kf_t, lio, vo_bad):
        fused.append(graph.process(t, imu.between(last_t, t), PoseEstimate(t, T_lio), PoseEstimate(t, T_vo)).T_world_base)
        last_t = t
    fused = np.stack(fused)
    e_lio = aligned_rmse(gt[:, :3, 3], lio[:, :3, 3])
    e_fused = aligned_rmse(gt[:, :3, 3], fused[:, :3, 3])
    # Huber weighting keeps the fused track near the healthy LIO (within 2x its error).
    assert e_fused < 2.0 * e_lio + 0.02, (e_fused, e_lio)
    bad = [h for h in graph.stats.health if h.source == "vo" and h.stamp_s > 10.5]
    assert bad and all(not h.ok for h in bad)


def test_predict_propagates_between_keyframes(motion) -> None:
    imu, kf_t, gt, lio, vo = motion
    graph = FusionGraph.from_config(FusionConfig(), Calibration())
    last_t = -1.0
    for t, T_lio, T_vo in zip(kf_t[:51], lio[:51], vo[:51]):
        graph.process(t, imu.between(last_t, t), PoseEstimate(t, T_lio), PoseEstimate(t, T_vo))
        last_t = t
    t_mid = kf_t[50] + 0.05
    pred = graph.predict(t_mid, imu.between(kf_t[50], t_mid))
    # Prediction 50 ms ahead moves with the robot: the step matches ground truth to 1 cm.
    from tests.synthetic_motion import base_pose

    gt_step = base_pose(t_mid)[0][:3, 3] - gt[50][:3, 3]
    est_step = pred.T_world_base[:3, 3] - graph.predict(kf_t[50], imu.between(0, 0)).T_world_base[:3, 3]
    np.testing.assert_allclose(est_step, gt_step, atol=0.01)


def test_non_increasing_stamp_raises(motion) -> None:
    imu, kf_t, _, lio, _ = motion
    graph = FusionGraph.from_config(FusionConfig(), Calibration())
    graph.process(kf_t[0], imu.between(-1, kf_t[0]), PoseEstimate(kf_t[0], lio[0]))
    with pytest.raises(ValueError, match="not after"):
        graph.process(kf_t[0], imu.between(0, 0), PoseEstimate(kf_t[0], lio[0]))
