"""The fusion graph on a known motion.

Inputs are synthetic measurements generated from an analytic trajectory (the measurement
models: an IMU; an LIO whose error is bounded, jitter on a slow offset, as our LIO's is on
the sim recordings; a VO that integrates noisy relative steps, so it drifts). The trajectory
is used for evaluation only.
"""

from __future__ import annotations

import numpy as np
import pytest

from msotq.calibration import Calibration
from msotq.config.fusion import FusionConfig
from msotq.geometry import R_from_rpy, make_T
from msotq.slam.fusion import FusionGraph, gravity_aligned_rotation
from msotq.types import ImuBatch, PoseEstimate
from tests.synthetic_motion import (
    aligned_rmse,
    anchored_odometry,
    drifting_odometry,
    imu_from_poses,
    trajectory,
)

DURATION_S = 20.0
IMU_HZ = 200.0
KF_HZ = 10.0


@pytest.fixture(scope="module")
def motion():
    imu_t, imu_poses = trajectory(DURATION_S, IMU_HZ)
    imu = imu_from_poses(imu_t, imu_poses, gyro_sigma=2e-3, accel_sigma=2e-2, seed=3)
    step = int(IMU_HZ / KF_HZ)
    kf_t, kf_poses = imu_t[::step], imu_poses[::step]
    # LIO: 3 mm / 1.5 mrad jitter on a 2 mm slow offset; VO: drifts (independent steps).
    lio = anchored_odometry(kf_poses, 1.5e-3, 0.003, 0.002, seed=1)
    vo = drifting_odometry(kf_poses, 3e-4, 0.0015, seed=2)
    return imu, kf_t, kf_poses, lio, vo


def run_fusion(motion, lio_ok=lambda t: True, vo_ok=lambda t: True, use_vo=True, cfg=None, lio=None):
    imu, kf_t, _, lio_poses, vo = motion
    lio_poses = lio_poses if lio is None else lio
    graph = FusionGraph.from_config(cfg or FusionConfig(), Calibration())
    out, last_t = [], -1.0
    for t, T_lio, T_vo in zip(kf_t, lio_poses, vo):
        # The first sample after the keyframe too, as FusedDriver passes it.
        batch = imu.between(last_t, t + 1.0 / IMU_HZ)
        last_t = t
        e_lio = PoseEstimate(t, T_lio) if lio_ok(t) else None
        e_vo = PoseEstimate(t, T_vo) if (use_vo and vo_ok(t)) else None
        out.append(graph.process(t, batch, e_lio, e_vo).T_world_base)
    return np.stack(out), graph


@pytest.fixture(scope="module")
def clean_rmse(motion) -> float:
    """The fault-free filtered RMSE, that the fault tests compare with."""
    fused, _ = run_fusion(motion)
    return rmse(motion[2], fused)


def rmse(gt: np.ndarray, est: np.ndarray) -> float:
    return aligned_rmse(gt[:, :3, 3], est[:, :3, 3])


def test_gravity_alignment_levels_the_imu() -> None:
    accel = np.array([0.5, -0.3, 9.7])
    R = gravity_aligned_rotation(accel)
    up = R @ (accel / np.linalg.norm(accel))
    np.testing.assert_allclose(up, [0, 0, 1], atol=1e-9)
    assert abs(np.arctan2(R[1, 0], R[0, 0])) < 1e-9


def test_fused_beats_each_odometry(motion) -> None:
    _, kf_t, gt, lio, vo = motion
    fused, graph = run_fusion(motion)
    stamps, smoothed = graph.smoothed_trajectory()
    np.testing.assert_allclose(stamps, kf_t)  # one smoothed pose per keyframe, in order
    e_lio, e_vo = rmse(gt, lio), rmse(gt, vo)
    e_fused, e_smooth = rmse(gt, fused), rmse(gt, smoothed)
    # The IMU and the VO's smooth steps average the LIO's jitter away; its slow offset stays.
    # The bound is 0.8x the better odometry; the smoother must reach it here.
    assert e_fused < min(e_lio, e_vo), (e_fused, e_lio, e_vo)
    assert e_smooth < 0.8 * min(e_lio, e_vo), (e_smooth, e_lio, e_vo)
    assert graph.stats.keyframes == len(gt)


def test_between_mode_fuses_two_drifting_odometries(motion) -> None:
    imu, kf_t, gt, _, _ = motion
    lio_drift = drifting_odometry(gt, 0.002, 0.008, seed=1)
    vo_drift = drifting_odometry(gt, 0.004, 0.025, seed=2)
    # Sigmas as the two odometries' step noise.
    cfg = FusionConfig(lio_factor="between", vo_sigma_rot_rad=0.006, vo_sigma_trans_m=0.03)
    fused, _ = run_fusion((imu, kf_t, gt, lio_drift, vo_drift), cfg=cfg)
    # Two independent random-walk drifts fused with an IMU: below the better one.
    e = rmse(gt, fused), rmse(gt, lio_drift), rmse(gt, vo_drift)
    assert e[0] < min(e[1], e[2]), e


def test_lidar_dropout_follows_vo(motion, clean_rmse) -> None:
    _, _, gt, _, _ = motion
    dropped, graph = run_fusion(motion, lio_ok=lambda t: not (8.0 <= t < 11.0))
    e_clean, e_drop = clean_rmse, rmse(gt, dropped)
    # The bound: a 3 s LiDAR dropout keeps APE within 2x its fault-free value.
    assert e_drop <= 2.0 * e_clean, (e_drop, e_clean)
    # The LIO is back after the dropout, in the same world frame: no re-anchoring.
    assert graph.stats.lio_reanchors == 0


def test_camera_blackout_follows_lio(motion, clean_rmse) -> None:
    _, _, gt, _, _ = motion
    black, _ = run_fusion(motion, vo_ok=lambda t: not (5.0 <= t < 10.0))
    assert rmse(gt, black) <= 2.0 * clean_rmse, (rmse(gt, black), clean_rmse)


def test_failing_vo_is_outweighed_and_reported(motion) -> None:
    _, kf_t, gt, lio, vo = motion
    vo_bad = vo.copy()
    # From 10 s on the VO jumps 0.5 m sideways every keyframe: a diverging odometry.
    vo_bad[:, 1, 3] += np.cumsum((kf_t >= 10.0) * 0.5)
    fused, graph = run_fusion((motion[0], kf_t, gt, lio, vo_bad))
    # Gated out, so the fused track stays as good as the LIO.
    assert rmse(gt, fused) < rmse(gt, lio), (rmse(gt, fused), rmse(gt, lio))
    bad = [h for h in graph.stats.health if h.source == "vo" and h.stamp_s > 10.5]
    assert bad and all(not h.ok for h in bad)


def test_lio_world_frame_jump_is_reanchored(motion, clean_rmse) -> None:
    _, kf_t, gt, lio, _ = motion
    # At 12 s the LIO re-initialises: its world frame moves by 0.4 m and 10 degrees of yaw.
    jump = make_T(R_from_rpy(0.0, 0.0, np.radians(10.0)), np.array([0.4, -0.2, 0.0]))
    lio_jump = np.stack([jump @ T if t >= 12.0 else T for t, T in zip(kf_t, lio)])
    fused, graph = run_fusion(motion, lio=lio_jump)
    assert graph.stats.lio_reanchors == 1
    # The jump is not followed: the fused track stays within 2x its fault-free error.
    assert rmse(gt, fused) <= 2.0 * clean_rmse, (rmse(gt, fused), clean_rmse)
    gated = [h for h in graph.stats.health if h.source == "lio" and 12.0 <= h.stamp_s < 12.35]
    assert gated and not any(h.ok for h in gated)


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


def test_lio_world_frame_held_under_a_wandering_accel_error() -> None:
    """A trot adds a slowly wandering specific-force error that the accel bias tracks; the LIO's
    world frame W (whose tilt trades off against that bias) is then held after its warm-up,
    instead of wandering with the bias and taking every far LIO position with it."""
    imu_t, imu_poses = trajectory(30.0, IMU_HZ)
    imu = imu_from_poses(imu_t, imu_poses, gyro_sigma=2e-3, accel_sigma=2e-2, seed=3)
    # 0.03 m/s^2 (3 mrad of tilt) in the body's x and y, varying over 13-17 s.
    error = 0.03 * np.stack([np.sin(2 * np.pi * imu_t / 13.0), np.cos(2 * np.pi * imu_t / 17.0 + 1.0),
                             np.zeros_like(imu_t)], axis=1)
    imu = ImuBatch(imu.stamp_s, imu.gyro_radps, imu.accel_mps2 + error)
    step = int(IMU_HZ / KF_HZ)
    kf_t, gt = imu_t[::step], imu_poses[::step]
    lio = anchored_odometry(gt, 1.5e-3, 0.003, 0.002, seed=1)
    vo = drifting_odometry(gt, 3e-4, 0.0015, seed=2)
    motion = (imu, kf_t, gt, lio, vo)
    e_lio = rmse(gt, lio)
    _, held = run_fusion(motion)
    _, free = run_fusion(motion, cfg=FusionConfig(lio_world_freeze_after_s=None))
    e_held, e_free = rmse(gt, held.smoothed_trajectory()[1]), rmse(gt, free.smoothed_trajectory()[1])
    # Measured: held 2.3 mm, free 12 mm, LIO 5.5 mm (the walk spans about 10 x 10 m). The bound
    # is 0.8x the LIO; the free W misses it by far.
    assert e_held < 0.8 * e_lio, (e_held, e_lio)
    assert e_free > e_held, (e_free, e_held)


def test_health_figure_marks_the_keyframes_without_a_pose(tmp_path) -> None:
    from msotq.slam.fusion import OdometryHealth
    from msotq.slam.health_plot import missing_spans, plot_health

    kf = np.arange(0.0, 3.0, 0.1)
    present = ~((kf > 0.95) & (kf < 1.55)) & (kf < 2.85)  # out 1.0-1.5 s and at the last keyframe
    assert missing_spans(kf, present) == [(kf[10], kf[15]), (kf[29], kf[29])]
    assert missing_spans(kf, np.ones(len(kf), bool)) == []
    health = [OdometryHealth(t, "lio", t < 2.0, 1.0 if t < 2.0 else 9.0, "ok" if t < 2.0 else "disagrees with IMU (gated)")
              for t, ok in zip(kf, present) if ok]
    path = plot_health(health, kf, 6.0, tmp_path / "health.png")
    assert path.read_bytes().startswith(b"\x89PNG")
