"""Stereo VO/VIO: matcher invariants, triangulation and PnP against a scene with known depth
and poses, short sequences against ground truth, blank frames, bad input.

The synthetic scenes (`msotq.slam.vo_synth`) ray-cast a textured room, so every pixel's depth
and every camera pose is known exactly. Ground truth is used only to judge the results,
except where a docstring says that a known pose is fed in to isolate one stage.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from msotq.calibration import Calibration
from msotq.config.vo import StereoMatchConfig, VoConfig
from msotq.errors import InputError
from msotq.eval.ape import ape
from msotq.types import Trajectory
from msotq.geometry.se3 import exp_so3, inv_se3, log_so3, make_T
from msotq.slam.vo import StereoVO, VoState, integrate_gyro
from msotq.slam.vo_features import (Features, OrbDetector, bucket, match_stereo, to_grey, triangulate,
                                    two_nearest_hamming, refine_right_klt)
from msotq.slam.vo_pose import ransac_pnp, ransac_translation, refine_pose
from msotq.slam.vo_synth import make_sequence
from msotq.types import ImuBatch, StereoPair


@pytest.fixture(scope="module")
def seq():
    # 4 s of walking at 0.5 m/s: 2 m of path, 40 stereo pairs at 10 Hz, 320x240 like the sim.
    return make_sequence(40, seed=1, supersample=1)


@pytest.fixture(scope="module")
def seq_black():
    # Frames 12..17 (0.6 s) are black: the VO must report them lost and then start again.
    return make_sequence(32, seed=2, supersample=1, black_frames=(12, 18))


def _run(seq, use_imu: bool, cfg: VoConfig = VoConfig()):
    vo = StereoVO.from_config(cfg, seq.calibration, use_imu=use_imu)
    ests, states = [], []
    prev = -np.inf
    for p in seq.pairs:
        ests.append(vo.process(p, seq.imu.between(prev, p.stamp_s)))
        states.append(vo.status.state)
        prev = p.stamp_s
    return ests, states


def _stereo_matches(seq, i=0):
    pair = seq.pairs[i]
    cam = seq.calibration.cam_left
    det = OrbDetector(VoConfig().orb)
    fl, fr = det.detect(pair.left), det.detect(pair.right)
    cfg = StereoMatchConfig()
    m = match_stereo(fl, fr, cfg, cam.fx, seq.calibration.stereo_baseline_m)
    return pair, fl, fr, m, cfg


# -- features and matching -------------------------------------------------------------

def test_bucket_keeps_the_strongest_per_cell():
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, [320, 240], (2000, 2))
    resp = rng.random(2000)
    keep = bucket(xy, resp, (240, 320), 8, 6, 480)  # at most 10 per cell
    cell = (xy[:, 1] * 6 // 240).astype(int) * 8 + (xy[:, 0] * 8 // 320).astype(int)
    counts = np.bincount(cell[keep], minlength=48)
    assert counts.max() <= 10 and counts.min() >= 10  # 2000 uniform points fill every cell
    for c in range(48):  # nothing dropped is stronger than what its cell kept
        in_cell = cell == c
        kept = np.zeros(2000, bool)
        kept[keep] = True
        assert resp[in_cell & ~kept].max() <= resp[in_cell & kept].min()


def test_two_nearest_hamming_equals_brute_force():
    rng = np.random.default_rng(1)
    a = rng.integers(0, 256, (70, 32), dtype=np.uint8)
    b = rng.integers(0, 256, (90, 32), dtype=np.uint8)
    allowed = rng.random((70, 90)) < 0.3
    dist, idx = two_nearest_hamming(a, b, allowed)
    ref = np.unpackbits(a[:, None, :] ^ b[None, :, :], axis=2).sum(2)  # eq. 7
    ref = np.where(allowed, ref, 10**6)
    ref_sorted = np.sort(ref, axis=1)[:, :2]
    has2 = allowed.sum(1) >= 2
    assert np.array_equal(dist[has2], ref_sorted[has2])
    assert np.all(allowed[np.arange(70)[has2], idx[has2, 0]])


def test_stereo_matches_obey_ratio_and_epipolar_constraints(seq):
    pair, fl, fr, m, cfg = _stereo_matches(seq)
    assert len(m) > 100
    row_diff = np.abs(fl.xy_px[m.left_idx, 1] - fr.xy_px[m.right_idx, 1])
    disparity = fl.xy_px[m.left_idx, 0] - fr.xy_px[m.right_idx, 0]
    assert np.all(row_diff <= cfg.max_row_diff_px)
    assert np.all(disparity >= cfg.min_disparity_px)
    assert np.all(m.d1 < cfg.ratio * m.d2) and np.all(m.d1 <= cfg.max_hamming)
    assert len(np.unique(m.right_idx)) == len(m)  # a right keypoint serves one left one
    # A stricter ratio keeps fewer matches.
    strict = match_stereo(fl, fr, cfg.model_copy(update={"ratio": 0.6}), seq.calibration.cam_left.fx,
                          seq.calibration.stereo_baseline_m)
    assert len(strict) < len(m)


def test_triangulated_depth_matches_the_scene(seq):
    pair, fl, fr, m, cfg = _stereo_matches(seq)
    cal = seq.calibration
    xl, xr0 = fl.xy_px[m.left_idx], fr.xy_px[m.right_idx]
    xr, ok = refine_right_klt(pair.left, pair.right, xl, xr0)
    P = triangulate(xl[ok], xr[ok], cal.cam_left.K, cal.stereo_baseline_m)
    depth = seq.depths[0]
    u, v = np.rint(xl[ok]).astype(int).T
    z_true = depth[v, u]
    near = z_true < 4.0  # beyond 4 m a disparity error of 0.25 px is already 5 % of depth
    rel = np.abs(P[near, 2] - z_true[near]) / z_true[near]
    # Sub-pixel disparity: most points within 3 %; mismatches (gross errors) are rare.
    assert np.median(rel) < 0.03
    assert np.mean(rel < 0.10) > 0.9
    # eq. 9 itself, exactly: depth = B f / d
    d = xl[ok, 0] - xr[ok, 0]
    assert np.allclose(P[:, 2], cal.stereo_baseline_m * cal.cam_left.fx / d)


def test_colour_images_are_converted(seq):
    pair = seq.pairs[0]
    rgb = np.repeat(pair.left[..., None], 3, axis=2)
    assert np.array_equal(to_grey(rgb), pair.left)
    assert to_grey(pair.left) is pair.left
    vo = StereoVO(VoConfig(), seq.calibration, use_imu=False)
    vo.process(StereoPair(0.0, rgb, np.repeat(pair.right[..., None], 3, axis=2)))
    assert vo.status.state == VoState.INITIALISING and vo.status.n_inliers > 100


# -- pose ------------------------------------------------------------------------------

def _random_problem(rng, n=200, outlier_frac=0.3, noise_px=0.5):
    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    T_cw = make_T(exp_so3(np.array([0.05, -0.1, 0.03])), np.array([0.1, -0.05, 0.3]))
    Xc = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-2, 2, n), rng.uniform(2, 10, n)])
    Xw = (Xc - T_cw[:3, 3]) @ T_cw[:3, :3]
    uv = Xc[:, :2] / Xc[:, 2:] * 300.0 + [160, 120] + rng.normal(0, noise_px, (n, 2))
    bad = rng.random(n) < outlier_frac
    uv[bad] += rng.uniform(-40, 40, (bad.sum(), 2))
    return K, T_cw, Xw, uv, bad


def _pose_err(T_a, T_b):
    E = inv_se3(T_a) @ T_b
    return np.linalg.norm(E[:3, 3]), np.degrees(np.linalg.norm(log_so3(E[:3, :3])))


def test_pnp_ransac_and_refinement_recover_a_known_pose():
    rng = np.random.default_rng(3)
    K, T_cw, Xw, uv, bad = _random_problem(rng)
    T0, inl = ransac_pnp(K, Xw, uv, np.eye(4), 200, 2.0)
    assert np.mean(inl[bad]) < 0.05 and np.mean(inl[~bad]) > 0.9
    T, cov, rms = refine_pose(K, T0, Xw[inl], uv[inl], 10, 1.5, 0.5)
    dt, dr = _pose_err(T, T_cw)
    # 140 inliers with 0.5 px noise at 2-10 m: millimetres and hundredths of a degree.
    assert dt < 0.01 and dr < 0.05
    assert rms < 1.0
    assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)
    # The 1-sigma the covariance claims is of the order of the actual error.
    assert np.sqrt(np.trace(cov[3:, 3:])) < 0.01


def test_gyro_rotation_prior_gates_outliers_with_two_point_ransac():
    """The rotation is given (as the gyro would): translation-only RANSAC finds the inliers."""
    rng = np.random.default_rng(4)
    K, T_cw, Xw, uv, bad = _random_problem(rng, outlier_frac=0.5)
    R_gyro = exp_so3(np.array([0.0005, 0.0, -0.0005])) @ T_cw[:3, :3]  # a slightly wrong prior
    T0, inl = ransac_translation(K, R_gyro, Xw, uv, 100, 2.0, rng)
    assert np.mean(inl[bad]) < 0.05 and np.mean(inl[~bad]) > 0.9
    T, _, _ = refine_pose(K, T0, Xw[inl], uv[inl], 10, 1.5, 0.5, R_prior=R_gyro, prior_sigma_rad=0.01)
    dt, dr = _pose_err(T, T_cw)
    assert dt < 0.01 and dr < 0.05  # the images correct the prior's 0.04 deg error


def test_pnp_recovers_the_relative_pose_of_two_frames(seq):
    """Known pose fed in to isolate the PnP: 3-D points triangulated in frame 0 and put in
    frame 0's camera frame; KLT carries them to frame 3; PnP must give the true relative pose."""
    pair0, fl, fr, m, _ = _stereo_matches(seq, 0)
    cal = seq.calibration
    xl = fl.xy_px[m.left_idx]
    xr, ok = refine_right_klt(pair0.left, pair0.right, xl, fr.xy_px[m.right_idx])
    X0 = triangulate(xl[ok], xr[ok], cal.cam_left.K, cal.stereo_baseline_m)
    p1, st, _ = cv2.calcOpticalFlowPyrLK(pair0.left, seq.pairs[3].left, xl[ok].astype(np.float32), None,
                                         winSize=(15, 15), maxLevel=3)
    good = st.ravel() == 1
    T_c3_c0, inl = ransac_pnp(cal.cam_left.K, X0[good], p1[good].astype(float), np.eye(4), 200, 2.0)
    T, _, _ = refine_pose(cal.cam_left.K, T_c3_c0, X0[good][inl], p1[good][inl].astype(float), 10, 1.5, 1.0)
    T_gt = inv_se3(seq.gt_T_world_base[3] @ cal.T_base_cam_left) @ (seq.gt_T_world_base[0] @ cal.T_base_cam_left)
    dt, dr = _pose_err(T, T_gt)
    # 0.15 m and 5 deg of motion, recovered to 1.5 cm and 0.3 deg (320x240, f = 169 px).
    assert dt < 0.015 and dr < 0.3


def test_integrate_gyro_matches_a_constant_rate():
    w = np.array([0.1, -0.2, 0.3])
    t = np.arange(0.005, 0.1001, 0.005)
    imu = ImuBatch(t, np.tile(w, (len(t), 1)), np.zeros((len(t), 3)))
    R, n = integrate_gyro(imu, 0.0, 0.1, np.zeros(3), None)
    assert n == 20
    assert np.allclose(R, exp_so3(w * 0.1), atol=1e-12)


# -- sequences -------------------------------------------------------------------------

@pytest.mark.parametrize("use_imu", [False, True])
def test_short_sequence_tracked_within_ape(seq, use_imu):
    ests, states = _run(seq, use_imu)
    assert all(e.valid for e in ests) and VoState.LOST not in states
    est = Trajectory.from_poses([e.stamp_s for e in ests], [e.T_world_base for e in ests])
    gt = Trajectory.from_poses([p.stamp_s for p in seq.pairs], seq.gt_T_world_base)
    res = ape(gt, est)
    # 2 m of walking with 1 px image noise and a 0.12 m baseline: the window BA keeps the
    # aligned error at a centimetre or so; 3 cm (1.5 % of the path) leaves room for seeds.
    assert res.n == len(seq.pairs)
    assert res.rmse < 0.03, res
    for e in ests[1:]:
        assert np.allclose(e.covariance, e.covariance.T) and np.all(np.linalg.eigvalsh(e.covariance) > 0)


def test_opencv_threads_set_the_pool_and_leave_the_poses_unchanged(seq):
    # `vo.opencv_threads` is a CPU saving only (OpenCV's KLT splits its points over the
    # pool): one thread or two must give the same poses, bit for bit.
    before = cv2.getNumThreads()
    try:
        poses = {}
        for n in (2, 1):
            ests, _ = _run(seq, use_imu=True, cfg=VoConfig(opencv_threads=n))
            assert cv2.getNumThreads() == n
            poses[n] = np.stack([e.T_world_base for e in ests])
        assert np.array_equal(poses[1], poses[2])
        StereoVO.from_config(VoConfig(opencv_threads=0), seq.calibration, use_imu=True)
        assert cv2.getNumThreads() == 1  # 0 leaves the pool as it is
    finally:
        cv2.setNumThreads(before)


def test_the_right_image_orb_thread_leaves_the_poses_unchanged(seq):
    # `vo.stereo_orb_thread` only moves the right image's detection to another thread.
    poses = {}
    for threaded in (True, False):
        ests, _ = _run(seq, use_imu=True, cfg=VoConfig(stereo_orb_thread=threaded))
        poses[threaded] = np.stack([e.T_world_base for e in ests])
    assert np.array_equal(poses[True], poses[False])


def test_black_frames_are_reported_lost_then_reinitialised(seq_black):
    ests, states = _run(seq_black, use_imu=True)
    assert states[:12].count(VoState.LOST) == 0
    assert all(s == VoState.LOST for s in states[12:18])
    assert not any(e.valid for e in ests[12:19])  # coasted poses and the restart frame
    assert states[18] == VoState.REINITIALISED
    assert all(s == VoState.TRACKING for s in states[19:])
    assert all(np.all(np.isfinite(e.T_world_base)) for e in ests)
    # Coasting 0.6 s on the gyro and the last velocity: the pose stays near the truth
    # (0.3 m travelled) instead of diverging; afterwards tracking holds the offset.
    gt0, e0 = seq_black.gt_T_world_base[0], ests[0].T_world_base
    for i in (17, 18, 31):
        err = np.linalg.norm((inv_se3(e0) @ ests[i].T_world_base)[:3, 3] - (inv_se3(gt0) @ seq_black.gt_T_world_base[i])[:3, 3])
        assert err < 0.15, (i, err)


# -- bad input -------------------------------------------------------------------------

def test_bad_input_is_named(seq):
    with pytest.raises(InputError, match="cam_left"):
        StereoVO(VoConfig(), Calibration(stereo_baseline_m=0.12), use_imu=False)
    with pytest.raises(InputError, match="stereo_baseline_m"):
        StereoVO(VoConfig(), Calibration(cam_left=seq.calibration.cam_left), use_imu=False)
    vo = StereoVO(VoConfig(), seq.calibration, use_imu=False)
    with pytest.raises(InputError, match="320x240"):
        vo.process(StereoPair(0.0, np.zeros((10, 10), np.uint8), np.zeros((10, 10), np.uint8)))
    vo.process(seq.pairs[1])
    with pytest.raises(InputError, match="increasing"):
        vo.process(seq.pairs[0])


def test_features_empty_image_gives_no_matches():
    det = OrbDetector(VoConfig().orb)
    f = det.detect(np.zeros((240, 320), np.uint8))
    assert len(f) == 0
    m = match_stereo(f, Features.empty(), StereoMatchConfig(), 100.0, 0.1)
    assert len(m) == 0


# -- the runner ------------------------------------------------------------------------

def test_slam_runner_vo_and_vio_modes_write_outputs(seq, tmp_path):
    from msotq.config import load_config
    from msotq.io.base import Dataset
    from msotq.io.tum import read_tum
    from msotq.slam.runner import run_odometry

    class SynthDataset(Dataset):
        format_name = "synthetic"

        def __init__(self) -> None:
            super().__init__(tmp_path / "synthetic", seq.calibration, {"stereo", "imu"})

        def stereo_frames(self):
            return iter(seq.pairs[:15])

        def imu(self):
            return seq.imu

        def __len__(self) -> int:
            return 15

    for mode in ("vo", "vio"):
        res = run_odometry(SynthDataset(), mode, load_config(), tmp_path / mode, progress=False)
        assert res.mode == mode and res.error is None
        traj = read_tum(tmp_path / mode / "trajectory.tum")
        assert len(traj) == 15
        assert np.allclose(traj.stamps_s, [p.stamp_s for p in seq.pairs[:15]])
        for name in ("timing.json", "config.yaml", "stats.json"):
            assert (tmp_path / mode / name).is_file()


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
def test_sim_walk_vio_within_one_percent_and_better_than_vo(tmp_path, seed):
    """A1 walking in the simulator (20 s, stereo and IMU only): VIO APE RMSE <= 1 % of the
    path (the issue's figure), and VIO no worse than VO. Minutes of simulation: slow."""
    from msotq.config import load_config
    from msotq.io import open_dataset
    from msotq.locomotion.walking import make_base_motion
    from msotq.sim.bag_recorder import record_run

    # LiDAR and RGB-D nearly off: they cost most of the simulation time and the VO needs neither.
    cfg = load_config(overrides={"sim": {"rgbd": {"rate_hz": 0.5}, "lidar": {"rate_hz": 0.5}}})
    record_run(cfg, seed=seed, duration_s=20.0, out_dir=tmp_path / "rec", progress=False, base_motion=make_base_motion(cfg))
    ds = open_dataset(tmp_path / "rec")
    gt = ds.ground_truth()  # evaluation only
    pairs, imu = list(ds.stereo_frames()), ds.imu()
    rmse = {}
    for use_imu in (False, True):
        vo = StereoVO.from_config(cfg.vo, ds.calibration, use_imu=use_imu)
        prev, stamps, poses = -np.inf, [], []
        for p in pairs:
            e = vo.process(p, imu.between(prev, p.stamp_s))
            prev = p.stamp_s
            stamps.append(e.stamp_s)
            poses.append(e.T_world_base)
        rmse[use_imu] = ape(gt, Trajectory.from_poses(stamps, poses), max_time_diff_s=0.02).rmse
    assert rmse[True] <= 0.01 * gt.path_length_m(), rmse
    assert rmse[True] <= rmse[False] * 1.05, rmse  # 5 %: seeds where both are equally good
