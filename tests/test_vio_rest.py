"""A VIO at rest stays at rest: zero-velocity detection and pose hold on a synthetic still rig, and
on a EuRoC-like rig in the simulator (camera frames rotated as EuRoC's cam0, the IMU 7 cm away)
standing and moving, judged against the simulator's ground truth."""

from __future__ import annotations

import json

import numpy as np
import pytest

from msotq.calibration import R_BASE_OPTICAL, T_base_mount
from msotq.config import load_config
from msotq.config.vo import VoConfig
from msotq.geometry.se3 import make_T
from msotq.sim.a1_motion import StandStill
from msotq.sim.rigs import EUROC_T_BS_CAM0, euroc_like_mounts
from msotq.slam.vo import StereoVO
from msotq.slam.vo_zupt import imu_is_still
from msotq.slam.vo_synth import make_sequence, walking_pose


def test_default_mounts_are_the_forward_camera_and_the_urdf_imu():
    from msotq.sim.sensors import R_base_optical, sensor_calibration

    cfg = load_config().sim
    T_urdf = make_T(np.eye(3), np.array([0.01, 0.0, -0.02]))
    cal = sensor_calibration(cfg, T_urdf)
    assert np.array_equal(cal.T_base_cam_left, make_T(R_base_optical(0.0), np.array([0.20, 0.0, 0.04])))
    assert np.array_equal(cal.T_base_imu, T_urdf)


def test_euroc_like_mounts_give_euroc_camera_imu_extrinsic():
    from msotq.sim.sensors import sensor_calibration

    cfg = load_config(overrides={"sim": {"mounts": euroc_like_mounts()}}).sim
    cal = sensor_calibration(cfg, np.eye(4))
    T_imu_cam = cal.T_sensor("imu", "cam_left")
    assert np.allclose(T_imu_cam, EUROC_T_BS_CAM0, atol=1e-6)
    assert 0.05 <= np.linalg.norm(T_imu_cam[:3, 3]) <= 0.10
    # Pitch down by 10 deg: the optical axis tilts below the horizon by that much.
    T = T_base_mount((0.0, 0.0, 0.0), (0.0, 10.0, 0.0), R_BASE_OPTICAL)
    assert np.isclose(np.degrees(np.arcsin(-T[2, 2])), 10.0)


def test_imu_is_still_separates_noise_from_a_trot():
    rng = np.random.default_rng(0)
    g, a = rng.normal(0, 3.4e-3, (60, 3)), rng.normal(0, 0.027, (60, 3)) + [0, 0, 9.81]
    assert imu_is_still(g, a, 0.01, 0.08)
    t = np.arange(60) / 200.0
    bounce = 1.6 * np.sin(2 * np.pi * 2 * t)[:, None] * [0, 0, 1]  # 1 cm at 2 Hz
    assert not imu_is_still(g, a + bounce, 0.01, 0.08)


def _still_pose(t_s: float) -> np.ndarray:
    return walking_pose(0.0)


def _run_vio(seq, cfg: VoConfig):
    vo = StereoVO.from_config(cfg, seq.calibration, use_imu=True)
    poses, still, prev = [], [], -np.inf
    for p in seq.pairs:
        poses.append(vo.process(p, seq.imu.between(prev, p.stamp_s)).T_world_base)
        still.append(vo.status.stationary)
        prev = p.stamp_s
    return poses, still, vo


ZUPT_ON = VoConfig(zupt={"enabled": True})  # the hold is off by default (docs/decisions/slam-vio-rest.md)


def test_synthetic_rig_at_rest_is_held_and_learns_the_gyro_bias():
    """4 s still with noisy images and a 0.01 rad/s gyro bias: the position holds to 0.1 mm where the
    VIO without the hold wanders by millimetres, the bias is learnt to 1 mrad/s, and the levelled
    tilt matches the true one to 0.05 deg."""
    bias = np.array([0.01, -0.005, 0.008])
    seq = make_sequence(40, seed=3, supersample=1, pose_fn=_still_pose, gyro_bias=bias)

    def drift_m(poses):
        return max(np.linalg.norm(T[:3, 3] - poses[0][:3, 3]) for T in poses)

    poses, still, vo = _run_vio(seq, ZUPT_ON)
    assert sum(still) >= 35 and drift_m(poses) <= 1e-4, (sum(still), drift_m(poses))
    assert np.linalg.norm(vo._gyro_bias - bias) <= 1e-3, vo._gyro_bias
    tilt_deg = [np.degrees(np.arccos(T[2, 2])) for T in (poses[-1], seq.gt_T_world_base[-1])]
    assert abs(tilt_deg[0] - tilt_deg[1]) <= 0.05, tilt_deg
    off, _, _ = _run_vio(seq, VoConfig(zupt={"enabled": False}))
    assert drift_m(off) >= 1e-3, drift_m(off)


def test_walking_is_never_taken_for_rest():
    seq = make_sequence(30, seed=1, supersample=1)
    _, still, _ = _run_vio(seq, ZUPT_ON)
    assert not any(still)


def _record_and_run(tmp_path, duration_s: float, base_motion, overrides: dict):
    from msotq.io import open_dataset
    from msotq.sim.bag_recorder import record_run
    from msotq.slam.runner import run_odometry

    cfg = load_config(overrides={"sim": {"mounts": euroc_like_mounts(), **overrides}, "vo": {"zupt": {"enabled": True}}})
    record_run(cfg, seed=1, duration_s=duration_s, out_dir=tmp_path / "rec", progress=False,
               base_motion=base_motion, sensors=frozenset({"stereo", "imu"}))
    ds = open_dataset(tmp_path / "rec")
    assert np.allclose(ds.calibration.T_sensor("imu", "cam_left"), EUROC_T_BS_CAM0, atol=1e-6)
    res = run_odometry(ds, "vio", cfg, tmp_path / "vio", progress=False)
    assert res.error is None
    stats = json.loads((tmp_path / "vio" / "stats.json").read_text())
    return ds, res, stats


@pytest.mark.slow
def test_euroc_like_rig_standing_10_s_vio_drift_within_1_cm(tmp_path):
    """The issue's bar: the A1 standing 10 s on the EuRoC-like rig, VIO drift <= 1 cm."""
    ds, res, stats = _record_and_run(tmp_path, 10.0, StandStill(), {})
    p = np.array([T[:3, 3] for T in res.poses])
    drift_m = float(np.max(np.linalg.norm(p - p[0], axis=1)))
    assert drift_m <= 0.01, drift_m
    assert stats["odometry_stationary_frames"] >= 0.9 * stats["odometry_frames"], stats
    # Levelled from the still accelerometer: the base's z axis is the world's up to 0.5 deg.
    assert np.degrees(np.arccos(np.clip(res.poses[-1][2, 2], -1, 1))) <= 0.5


@pytest.mark.slow
def test_euroc_like_rig_moving_vio_within_half_a_percent_of_path(tmp_path):
    """The kinematic A1 (gait sway and vibration, 5 m in 12 s) on the same rig: APE RMSE <= 0.5 % of
    the path, half the VIO's 1 % walking bar (it reaches 1.1 cm, 0.2 %)."""
    from msotq.eval.ape import ape
    from msotq.types import Trajectory

    ds, res, stats = _record_and_run(tmp_path, 12.0, None, {"a1_motion": {"mode": "kinematic"}})
    gt = ds.ground_truth()
    r = ape(gt, Trajectory.from_poses(res.stamps_s, res.poses), max_time_diff_s=0.02)
    assert gt.path_length_m() > 4.0 and stats["odometry_frames_lost"] == 0
    assert r.rmse <= 0.005 * gt.path_length_m(), (r.rmse, gt.path_length_m())


def test_stereo_driver_passes_over_rgbd_frames_of_a_recording_with_both():
    """A sim recording holds RGB-D frames beside the stereo pairs: `--mode vio` takes only the pairs."""
    from msotq.slam.vo_driver import StereoOdometryDriver
    from msotq.types import DepthImage, Image, RgbdFrame

    seq = make_sequence(3, seed=1, supersample=1)
    drv = StereoOdometryDriver(StereoVO.from_config(VoConfig(), seq.calibration, use_imu=True))
    h, w = seq.pairs[0].left.shape[:2]
    rgbd = RgbdFrame(Image(0.05, np.zeros((h, w, 3), np.uint8)), DepthImage(0.05, np.ones((h, w), np.float32)),
                     seq.calibration.cam_left)
    ests = [drv.feed(e) for e in (seq.pairs[0], rgbd, seq.pairs[1])]
    assert ests[1] is None and ests[0] is not None and ests[2] is not None
    assert drv.stats["frames"] == 2
