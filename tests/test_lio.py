"""LIO: propagation, de-skew, the iterated update and short synthetic sequences.

The scenes are a ray-cast room of boxes (tests/lio_synth.py); the IMU follows from an
analytic trajectory's derivatives, with the sim's noise levels where stated.
"""

from __future__ import annotations

import numpy as np
import pytest
from tests.lio_synth import (Motion, make_imu, make_scan, room_boxes, sample_box_surfaces)
from scipy.spatial.transform import Rotation

from msotq.calibration import Calibration
from msotq.config.lio import LioConfig
from msotq.geometry.se3 import exp_so3, inv_se3, make_T
from msotq.slam import imu_propagation as ip
from msotq.slam.lio import LioOdometry, iterated_update
from msotq.slam.lio_reference import ReferenceMap, point_to_plane_terms
from msotq.types import ImuBatch, LidarScan


def _true_state(m: Motion, t: float, h: float = 1e-4) -> ip.NavState:
    v = (m.position(t + h) - m.position(t - h)) / (2 * h)
    return ip.NavState(m.R(t), m.position(t), v, np.zeros(3), np.zeros(3), np.array([0.0, 0.0, -9.81]))


def _rot_err_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.rad2deg(np.linalg.norm(Rotation.from_matrix(Ra.T @ Rb).as_rotvec())))


def test_propagation_follows_analytic_motion():
    """Feeds the true state at t0 (isolating propagation from estimation) and 1 s of ideal
    200 Hz IMU while the body loops and bounces at 4 Hz."""
    m = Motion()
    t0, t1 = 2.0, 3.0
    imu = make_imu(m, t0, t1)
    x0 = _true_state(m, t0)
    P0 = np.eye(ip.DIM) * 1e-6
    x1, P1, trace, n_gaps = ip.propagate(x0, P0, t0, t1, imu.gyro_radps[0], imu.accel_mps2[0],
                                         imu.between(t0, t1), ip.ImuNoise())
    truth = _true_state(m, t1)
    # Midpoint integration at 5 ms of a 4 Hz, 1 cm bounce: the local error per step is
    # O(dt³·jerk); over 200 steps it stays at the millimetre / 0.05° level. 5 mm, 0.1°
    # and 1 cm/s leave room while catching any sign or frame error (those give decimetres).
    assert np.linalg.norm(x1.p - truth.p) < 5e-3
    assert _rot_err_deg(x1.R, truth.R) < 0.1
    assert np.linalg.norm(x1.v - truth.v) < 1e-2
    assert n_gaps == 0
    # Covariance: symmetric, positive definite, and grown in position and attitude.
    assert np.allclose(P1, P1.T, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(P1) > 0)
    assert np.all(np.diag(P1)[:9] > np.diag(P0)[:9])
    # The trace reproduces the states it passed through.
    assert trace.t_s[0] == t0 and np.all(np.diff(trace.t_s) >= 0)


def test_imu_gap_is_counted_and_coasts():
    """A 0.8 s hole in the IMU: the filter holds velocity rather than integrating a stale sample."""
    x0 = ip.NavState(np.eye(3), np.zeros(3), np.array([0.5, 0.0, 0.0]), np.zeros(3), np.zeros(3),
                     np.array([0.0, 0.0, -9.81]))
    stale_acc = np.array([3.0, 0.0, 9.81])  # a large forward push, if it were integrated
    imu = ImuBatch(np.array([0.9]), np.zeros((1, 3)), stale_acc[None])
    x1, P1, _, n_gaps = ip.propagate(x0, np.eye(ip.DIM) * 1e-4, 0.0, 1.0, np.zeros(3), stale_acc, imu,
                                     ip.ImuNoise(), max_gap_s=0.5)
    assert n_gaps == 1
    assert np.all(np.isfinite(x1.p)) and np.all(np.isfinite(P1))
    # Coasting over the 0.9 s gap at 0.5 m/s, then 0.1 s on the fresh sample after it.
    assert x1.p[0] == pytest.approx(0.5 * 0.9 + 0.5 * 0.1 + 0.5 * 3.0 * 0.1**2, abs=1e-9)
    assert P1[3, 3] > 1e-4  # the gap left its mark on the position covariance


def test_deskew_restores_the_undistorted_scan():
    """A sweep taken while moving (0.1 s, ~0.5 m/s, yawing, bouncing) is de-skewed with the
    trace of ideal-IMU propagation from the true start state (given, to isolate de-skew);
    every point must land where the end pose sees it."""
    m = Motion(speed_scale=2.0)
    boxes = room_boxes()
    t_start = 3.0
    scan, times = make_scan(m, t_start, boxes)
    t_end = scan.end_stamp_s
    imu = make_imu(m, t_start - 0.05, t_end + 0.05)
    x0 = _true_state(m, t_start)
    i0 = np.searchsorted(imu.stamp_s, t_start, side="right") - 1
    x1, _, trace, _ = ip.propagate(x0, np.eye(ip.DIM) * 1e-6, t_start, t_end, imu.gyro_radps[i0],
                                   imu.accel_mps2[i0], imu.between(t_start, t_end), ip.ImuNoise())
    desk = ip.deskew_to_end(scan.points_m, times, trace, x1.R, x1.p)
    # Ground truth: each point mapped through its own true pose, then into the true end pose.
    T_end_inv = inv_se3(m.T(t_end))
    world = np.einsum("nij,nj->ni", m.R(times), scan.points_m) + m.position(times)
    truth = world @ T_end_inv[:3, :3].T + T_end_inv[:3, 3]
    err = np.linalg.norm(desk - truth, axis=1)
    raw_err = np.linalg.norm(scan.points_m - truth, axis=1)
    # Residual error is the propagation's own over 0.1 s (sub-mm) plus the bias-free midpoint
    # rule's; 5 mm at the 99th percentile. The raw sweep is off by decimetres at its start.
    assert np.percentile(err, 99) < 5e-3
    assert np.percentile(raw_err, 99) > 0.05


def test_deskew_gives_the_other_stages_the_sweep_at_its_end():
    """`LioOdometry.deskew`, for the map and the LiDAR follower: the sweep the filter last
    processed, every point moved by the filter's own motion (not a given true state) to the
    frame at the sweep's end, against each point's true pose; a NaN point stays NaN and any
    other sweep comes back as it is."""
    rng = np.random.default_rng(3)
    m = Motion(speed_scale=2.0)
    boxes = room_boxes()
    imu = make_imu(m, 0.0, 3.2, rng=rng)
    odo = LioOdometry(LioConfig(), Calibration(), mode="lio", backend="core")
    for k in range(30):
        scan, times = make_scan(m, k * 0.1, boxes, rng=rng, range_noise_m=0.02)
        odo.process(scan, imu.between(k * 0.1 - 0.1, scan.end_stamp_s))
    pts = scan.points_m.copy()
    pts[0] = np.nan
    scan = LidarScan(scan.stamp_s, pts, scan.intensity, scan.time_offset_s, scan.ring)
    desk = odo.deskew(scan)
    T_end_inv = inv_se3(m.T(scan.end_stamp_s))
    world = np.einsum("nij,nj->ni", m.R(times), pts) + m.position(times)
    truth = world @ T_end_inv[:3, :3].T + T_end_inv[:3, 3]
    err = np.linalg.norm(desk.points_m[1:] - truth[1:], axis=1)
    raw_err = np.linalg.norm(pts[1:] - truth[1:], axis=1)
    # What is left is the filter's own velocity and attitude error over 0.1 s after 3 s of
    # noisy IMU: about 1 mm at the 99th percentile here, 1 cm leaves room; the raw sweep is
    # off by decimetres at its start.
    assert np.percentile(err, 99) < 0.01 and np.percentile(raw_err, 99) > 0.05
    assert np.all(np.isnan(desk.points_m[0]))
    assert np.array_equal(desk.ring, scan.ring) and desk.stamp_s == scan.stamp_s
    earlier, _ = make_scan(m, 1.0, boxes)
    assert odo.deskew(earlier) is earlier


def test_reference_jacobian_matches_finite_differences():
    """The kernel's H (right perturbation) against central differences of r at fixed planes."""
    rng = np.random.default_rng(1)
    tree = ReferenceMap(0.05)
    tree.add_points(sample_box_surfaces(room_boxes(), 0.05))
    m = Motion()
    scan, _ = make_scan(m, 0.0, room_boxes())
    pts = scan.points_m[rng.choice(len(scan), 300, replace=False)]
    R, p = m.R(0.0), m.position(0.0)
    terms = point_to_plane_terms(tree, pts, R, p, return_rows=True)
    ok = terms.valid
    assert ok.sum() > 200
    n, d = terms.normal_world[ok], (terms.residual_m[ok] - np.einsum("ni,ni->n", pts[ok] @ R.T + p, terms.normal_world[ok]))
    eps = 1e-6
    for k in range(6):
        dx = np.zeros(6)
        dx[k] = eps
        rp = np.einsum("ni,ni->n", pts[ok] @ (R @ exp_so3(dx[:3])).T + p + dx[3:], n) + d
        dx[k] = -eps
        rm = np.einsum("ni,ni->n", pts[ok] @ (R @ exp_so3(dx[:3])).T + p + dx[3:], n) + d
        assert np.allclose((rp - rm) / (2 * eps), terms.H[ok, k], atol=1e-6)
    assert np.allclose(terms.HtRinvH, terms.H.T @ terms.H / 0.001)


def test_iekf_converges_from_a_perturbed_pose():
    """Known map (dense box surfaces), a scan from the true pose, and a prior 0.25 m / 4° off
    with a matching covariance: the iterated update must recover the pose."""
    boxes = room_boxes()
    tree = ReferenceMap(0.1)
    tree.add_points(sample_box_surfaces(boxes, 0.05))
    m = Motion()
    t = 2.5
    scan, _ = make_scan(m, t, boxes, moving=False)
    R_true, p_true = m.R(t), m.position(t)
    prior = ip.NavState(R_true @ exp_so3(np.deg2rad([2.0, -2.0, 3.0])), p_true + np.array([0.15, -0.15, 0.1]),
                        np.zeros(3), np.zeros(3), np.zeros(3), np.array([0.0, 0.0, -9.81]))
    P0 = np.eye(ip.DIM) * 1e-2
    P0[:3, :3] = np.eye(3) * np.deg2rad(5.0) ** 2
    P0[3:6, 3:6] = np.eye(3) * 0.3**2
    cfg = LioConfig(max_iterations=10, plane_threshold_m=0.1)
    pts = scan.points_m[::4]

    def terms(p_body, R, p):
        return point_to_plane_terms(tree, p_body, R, p)

    x, P, info = iterated_update(prior, P0, pts, lambda s: (s.R, s.p), ip.boxplus, ip.boxminus, terms, cfg)
    # Points are noise-free and the map is a 5 cm sampling of the exact surfaces thinned to
    # 0.1 m voxels, so the planes are exact up to sampling: millimetres and hundredths of a degree.
    assert info.converged and not info.degenerate
    assert np.linalg.norm(x.p - p_true) < 0.01
    assert _rot_err_deg(x.R, R_true) < 0.1
    # The posterior is tighter than the prior in every pose direction.
    assert np.all(np.diag(P)[:6] < np.diag(P0)[:6])


def _run_sequence(mode: str, duration_s: float, seed: int, n_azimuth: int = 360):
    rng = np.random.default_rng(seed)
    m = Motion()
    boxes = room_boxes()
    imu = make_imu(m, 0.0, duration_s + 0.2, rng=rng, gyro_bias=np.array([0.003, -0.002, 0.004]),
                   acc_bias=np.array([0.02, -0.03, 0.01]))
    # 360 columns are a third of the sim's 1024: without decimation the points per sweep are
    # about those of a sim sweep decimated by 4.
    odo = LioOdometry(LioConfig(point_decimation=1), Calibration(), mode=mode, backend="core")
    T0_inv = inv_se3(m.T(0.0))  # the filter's world is the start pose (gravity-aligned)
    errs, path, last = [], 0.0, None
    for k in range(int(round(duration_s / 0.1))):
        scan, _ = make_scan(m, k * 0.1, boxes, rng=rng, range_noise_m=0.02, n_azimuth=n_azimuth)
        est = odo.process(scan, imu.between(k * 0.1 - 0.1, scan.end_stamp_s))
        T_true = T0_inv @ m.T(scan.end_stamp_s)
        if last is not None:
            path += float(np.linalg.norm(T_true[:3, 3] - last))
        last = T_true[:3, 3]
        if est.valid:
            errs.append(np.linalg.norm(est.T_world_base[:3, 3] - T_true[:3, 3]))
    return np.array(errs), path, odo


def test_lio_tracks_a_synthetic_sequence():
    """6 s in the room (1 s at rest, then a bouncing loop), IMU with the sim's noise and
    constant biases, 2 cm range noise."""
    errs, path, odo = _run_sequence("lio", 6.0, seed=0)
    # ~2.5 m of path. No alignment: the filter's world is the start pose, gravity-aligned from a
    # biased accelerometer (0.03 m/s² -> 3 mrad of tilt, 1.5 cm at 5 m), so 2 cm worst case and
    # 1 cm RMSE are what a correct filter reaches here; a frame or sign error gives decimetres.
    assert path > 2.0
    assert len(errs) >= 55
    assert errs.max() < 0.02
    assert np.sqrt(np.mean(errs**2)) < 0.01
    assert odo.stats["degenerate_updates"] == 0


def test_lo_mode_tracks_without_imu():
    """The same sequence without the IMU: constant velocity prior and scan-to-map update."""
    errs, path, odo = _run_sequence("lo", 5.0, seed=1)
    # Without gravity and IMU the 4 Hz bounce and sway break the constant-velocity prediction
    # for a scan or two (a known weakness of constant-velocity models on shaky motion); the
    # scan match pulls it back: 6 cm worst case, 2.5 cm RMSE.
    assert errs.max() < 0.06
    assert np.sqrt(np.mean(errs**2)) < 0.025
    assert odo.stats["imu_samples"] == 0


def test_bad_points_are_dropped_and_counted():
    m = Motion()
    scan, _ = make_scan(m, 0.0, room_boxes())
    pts = scan.points_m.copy()
    pts[:7, 0] = np.nan
    pts[7:10, 1] = np.inf
    bad = LidarScan(scan.stamp_s, pts, scan.intensity, scan.time_offset_s, scan.ring)
    odo = LioOdometry(LioConfig(), Calibration(), mode="lo", backend="reference")
    est = odo.process(bad, ImuBatch.empty())
    assert est.valid and np.all(np.isfinite(est.T_world_base))
    assert odo.stats["nan_points_dropped"] == 10


def test_clouds_already_motion_compensated_pass_through():
    """Zero offsets (KITTI odometry publishes compensated scans; a cloud without a time field is
    read with offsets 0 and a warning): de-skew is then the identity, with or without it."""
    m = Motion(rest_s=10.0)
    scan, _ = make_scan(m, 0.0, room_boxes())
    flat = LidarScan(scan.stamp_s, scan.points_m, scan.intensity, np.zeros(len(scan)), scan.ring)
    poses = []
    for deskew in (True, False):
        odo = LioOdometry(LioConfig(deskew=deskew), Calibration(), mode="lo", backend="reference")
        odo.process(flat, ImuBatch.empty())
        poses.append(odo.process(LidarScan(0.1, flat.points_m, flat.intensity, flat.time_offset_s, flat.ring),
                                 ImuBatch.empty()).T_world_base)
    assert np.allclose(poses[0], poses[1]) and np.allclose(poses[0], np.eye(4), atol=1e-3)


def test_scans_going_back_in_time_are_skipped():
    m = Motion()
    boxes = room_boxes()
    odo = LioOdometry(LioConfig(), Calibration(), mode="lo", backend="reference")
    odo.process(make_scan(m, 0.2, boxes)[0], ImuBatch.empty())
    est = odo.process(make_scan(m, 0.0, boxes)[0], ImuBatch.empty())
    assert not est.valid
    assert odo.stats["backwards_skipped"] == 1


def test_base_pose_uses_the_calibration():
    """With the imu mounted 0.1 m ahead of and rotated from the base, the pose reported is still
    the base's: at rest it stays at the world origin, level."""
    T_base_imu = make_T(exp_so3(np.array([0.0, 0.0, 0.3])), np.array([0.1, 0.0, 0.05]))
    calib = Calibration(T_base_imu=T_base_imu, T_base_lidar=np.eye(4))
    m = Motion(rest_s=10.0)  # at rest throughout
    boxes = room_boxes()
    # The IMU at rest measures gravity in its own (rotated) frame.
    n = 100
    acc = np.tile(T_base_imu[:3, :3].T @ np.array([0.0, 0.0, 9.81]), (n, 1))
    imu = ImuBatch(np.arange(n) * 0.005, np.zeros((n, 3)), acc)
    odo = LioOdometry(LioConfig(), calib, mode="lio", backend="reference")
    est = None
    for k in range(4):
        scan, _ = make_scan(m, k * 0.1, boxes)
        est = odo.process(scan, imu.between(-1, scan.end_stamp_s))
    assert est is not None and est.valid
    assert np.allclose(est.T_world_base, np.eye(4), atol=5e-3)


def test_core_kernel_matches_the_reference():
    """The C++ ikd-tree + kernel against the NumPy reference on the same map and scan: the same
    accepted points and the same normal equations (the PCA plane and the rules are the same)."""
    from msotq.slam.ikdtree import IkdTree
    from msotq.slam.lio_kernel import point_to_plane_terms as core_terms

    surfaces = sample_box_surfaces(room_boxes(), 0.05)
    ref, core = ReferenceMap(0.1), IkdTree(0.1)
    ref.add_points(surfaces)
    core.add_points(surfaces)
    m = Motion()
    scan, _ = make_scan(m, 2.0, room_boxes(), moving=False, rng=np.random.default_rng(3), range_noise_m=0.02)
    R, p = m.R(2.0) @ exp_so3(np.array([0.01, -0.01, 0.02])), m.position(2.0) + 0.03
    a = point_to_plane_terms(ref, scan.points_m, R, p, return_rows=True)
    b = core_terms(core, scan.points_m, R, p, return_rows=True)
    # Voxel keepers can differ where two points tie for a voxel centre; allow 1 % of points.
    agree = a.valid == b.valid
    assert agree.mean() > 0.99
    both = a.valid & b.valid
    assert np.allclose(np.abs(a.residual_m[both]), np.abs(b.residual_m[both]), atol=1e-9)
    assert np.allclose(a.HtRinvH, b.HtRinvH, rtol=0.02, atol=1e-3 * np.abs(a.HtRinvH).max())


def test_fast_log_so3_matches_scipy():
    """The filter's log map against SciPy's, from 1e-9 rad to just under π."""
    rng = np.random.default_rng(2)
    for theta in (1e-9, 1e-6, 1e-3, 0.1, 1.0, 2.0, 3.0, 3.1, 3.14159):
        for _ in range(4):
            w = rng.normal(size=3)
            w *= theta / np.linalg.norm(w)
            R = exp_so3(w)
            assert np.allclose(ip.log_so3(R), Rotation.from_matrix(R).as_rotvec(), atol=1e-9)


@pytest.mark.parametrize("mode", ["lio", "lo"])
def test_each_mode_reads_its_own_point_settings(mode: str) -> None:
    """"lio" reads the plain range cap, decimation and voxels, "lo" the `lo_*` ones; the other set is ignored."""
    scan, _ = make_scan(Motion(), 0.0, room_boxes(), rng=np.random.default_rng(3), n_azimuth=360)
    plain = dict(max_range_m=5.0, point_decimation=4, scan_downsample_m=0.7, map_downsample_m=0.2)
    lo = dict(lo_max_range_m=7.0, lo_point_decimation=2, lo_scan_downsample_m=0.3, lo_map_downsample_m=0.05)
    odo = LioOdometry(LioConfig(**plain, **lo), Calibration(), mode=mode, backend="reference")
    pts, _ = odo._preprocess(scan)
    want = plain if mode == "lio" else {k[3:]: v for k, v in lo.items()}
    r = np.linalg.norm(scan.points_m[:: want["point_decimation"]], axis=1)
    assert pts.shape[0] == int(np.sum((r >= 0.5) & (r <= want["max_range_m"])))
    assert odo._scale["scan_voxel_m"] == want["scan_downsample_m"]
    assert odo._map_voxel_m == want["map_downsample_m"]
