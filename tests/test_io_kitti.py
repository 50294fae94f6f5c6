"""KITTI odometry and raw loaders on small folders laid out as the published datasets are."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from msotq.errors import DataError
from msotq.types import Trajectory
from msotq.io import detect_format, open_dataset
from msotq.io.kitti import KittiOdometry, azimuth_time_fraction
from msotq.io.tum import write_kitti

# Sequence 00's calibration (rounded): fx 718.856, baseline 0.537 m, Tr close to the real one.
P0 = [718.856, 0, 607.1928, 0, 0, 718.856, 185.2157, 0, 0, 0, 1, 0]
P1 = [718.856, 0, 607.1928, -386.1448, 0, 718.856, 185.2157, 0, 0, 0, 1, 0]
TR = [4.276802e-04, -9.999672e-01, -8.084491e-03, -1.198459e-02, -7.210626e-03, 8.081198e-03,
      -9.999413e-01, -5.403984e-02, 9.999738e-01, 4.859485e-04, -7.206933e-03, -2.921968e-01]
N = 6
W, H = 40, 12


def _scan(k: int) -> np.ndarray:
    rng = np.random.default_rng(k)
    return rng.normal(0, 10, (100, 4)).astype(np.float32)


def _velo_truth() -> Trajectory:
    P = np.tile(np.eye(4), (N, 1, 1))
    P[:, :3, :3] = Rotation.from_euler("z", np.linspace(0, 0.3, N)[:, None]).as_matrix()
    P[:, :3, 3] = np.column_stack([np.linspace(0, 5, N), np.linspace(0, 1, N), np.zeros(N)])
    return Trajectory(np.arange(N) * 0.1, P)


def _img(k: int) -> np.ndarray:
    return ((np.arange(W * H).reshape(H, W) * 3 + k) % 256).astype(np.uint8)


def make_odometry(root: Path, stereo: bool = True, velodyne: bool = True) -> Path:
    seq = root / "dataset" / "sequences" / "07"
    seq.mkdir(parents=True)
    (seq / "times.txt").write_text("".join(f"{k * 0.103: .6e}\n" for k in range(N)))
    (seq / "calib.txt").write_text("".join(f"{k}: {' '.join(f'{v:.12e}' for v in vals)}\n"
                                           for k, vals in (("P0", P0), ("P1", P1), ("P2", P0), ("P3", P1),
                                                           ("Tr", TR))))
    if velodyne:
        (seq / "velodyne").mkdir()
        for k in range(N):
            _scan(k).tofile(seq / "velodyne" / f"{k:06d}.bin")
    if stereo:
        for cam in ("image_0", "image_1"):
            (seq / cam).mkdir()
            for k in range(N):
                cv2.imwrite(str(seq / cam / f"{k:06d}.png"), _img(k) if cam == "image_0" else _img(k + 1))
    (root / "dataset" / "poses").mkdir()
    Tr = np.vstack([np.reshape(TR, (3, 4)), [0, 0, 0, 1]])
    cam = _velo_truth().transformed(T_left=Tr, T_right=np.linalg.inv(Tr))
    write_kitti(root / "dataset" / "poses" / "07.txt", cam)
    return seq


def test_odometry_sequence_scans_stereo_calibration_and_ground_truth(tmp_path):
    seq = make_odometry(tmp_path)
    assert detect_format(seq) == "kitti_odometry"
    ds = open_dataset(seq)
    assert isinstance(ds, KittiOdometry) and ds.sensors == {"lidar", "stereo"} and len(ds) == N
    for k, scan in enumerate(ds.lidar_scans()):
        np.testing.assert_array_equal(scan.points_m, _scan(k)[:, :3].astype(np.float64))
        np.testing.assert_array_equal(scan.intensity, _scan(k)[:, 3])
        assert scan.stamp_s == pytest.approx(k * 0.103) and np.all(scan.time_offset_s == 0.0)
    pts, t = ds[2]
    np.testing.assert_array_equal(pts, _scan(2)[:, :3])
    assert t.shape == (100,)
    pairs = list(ds.stereo_frames())
    assert len(pairs) == N
    np.testing.assert_array_equal(pairs[1].left, _img(1))
    np.testing.assert_array_equal(pairs[1].right, _img(2))
    cal = ds.calibration
    assert cal.stereo_baseline_m == pytest.approx(386.1448 / 718.856)
    assert cal.cam_left is not None and (cal.cam_left.width, cal.cam_left.height) == (W, H)
    assert cal.cam_left.fx == pytest.approx(718.856)
    Tr = np.vstack([np.reshape(TR, (3, 4)), [0, 0, 0, 1]])
    np.testing.assert_allclose(cal.T_base_cam_left, np.linalg.inv(Tr), atol=1e-12)
    # Ground truth comes back in the velodyne (base) frame, at the times.txt stamps.
    gt = ds.ground_truth()
    assert gt is not None
    np.testing.assert_allclose(gt.poses, _velo_truth().poses, atol=1e-6)
    np.testing.assert_allclose(gt.stamps_s, np.arange(N) * 0.103, atol=1e-9)
    # ...and an estimate in the base frame maps back to KITTI's cam0 convention.
    back = ds.to_camera_frame(gt)
    np.testing.assert_allclose(back.poses, _velo_truth().transformed(T_left=Tr, T_right=np.linalg.inv(Tr)).poses,
                               atol=1e-6)
    ev = list(ds.events())
    assert len(ev) == 2 * N


def test_stereo_only_sequence(tmp_path):
    seq = make_odometry(tmp_path, velodyne=False)
    ds = open_dataset(seq)
    assert ds.sensors == {"stereo"} and len(ds) == N


def test_missing_right_image_is_named(tmp_path):
    seq = make_odometry(tmp_path)
    (seq / "image_1" / "000003.png").unlink()
    with pytest.raises(DataError, match="000003.png: right image missing"):
        open_dataset(seq)


def test_unreadable_image_is_named(tmp_path):
    seq = make_odometry(tmp_path)
    (seq / "image_0" / "000004.png").write_bytes(b"not a png")
    ds = open_dataset(seq)
    with pytest.raises(DataError, match="000004.png: cannot read image"):
        list(ds.stereo_frames())


def test_missing_calibration_and_count_mismatch(tmp_path):
    seq = make_odometry(tmp_path / "a")
    (seq / "calib.txt").unlink()
    with pytest.raises(DataError, match="calib.txt: missing"):
        open_dataset(seq)
    seq = make_odometry(tmp_path / "b")
    (seq / "velodyne" / "000005.bin").unlink()
    with pytest.raises(DataError, match="5 scans but 6 lines"):
        open_dataset(seq)
    seq = make_odometry(tmp_path / "c")
    (seq / "calib.txt").write_text("P0: 1 2 3\n")
    with pytest.raises(DataError, match="field 'P0': expected 12 numbers"):
        open_dataset(seq)


def test_corrupt_velodyne_file_is_named(tmp_path):
    seq = make_odometry(tmp_path)
    (seq / "velodyne" / "000001.bin").write_bytes(b"\0" * 10)
    ds = open_dataset(seq)
    with pytest.raises(DataError, match="000001.bin: velodyne scan has"):
        list(ds.lidar_scans())


# ---- KITTI raw ------------------------------------------------------------------------------
T_VELO_IMU = np.array([[1, 0, 0, -0.81], [0, 1, 0, 0.32], [0, 0, 1, -0.80], [0, 0, 0, 1.0]])
EARTH_R_M = 6378137.0
LAT0_DEG = 49.0


def _stamp_line(t_s: float) -> str:
    ns = np.datetime64("2011-09-26T13:02:25", "ns") + np.timedelta64(int(round(t_s * 1e9)), "ns")
    return str(ns).replace("T", " ") + "\n"


def make_raw(root: Path, n: int = 5, imu_rate_hz: float = 10.0) -> Path:
    date = root / "2011_09_26"
    drive = date / "2011_09_26_drive_0001_sync"
    (drive / "velodyne_points" / "data").mkdir(parents=True)
    (drive / "oxts" / "data").mkdir(parents=True)
    (date / "calib_imu_to_velo.txt").write_text(
        "calib_time: 25-May-2012 16:47:16\nR: 1 0 0 0 1 0 0 0 1\nT: -0.81 0.32 -0.80\n")
    (date / "calib_velo_to_cam.txt").write_text(
        "calib_time: 15-Mar-2012 11:37:16\nR: " + " ".join(str(v) for v in np.reshape(TR, (3, 4))[:, :3].ravel())
        + "\nT: " + " ".join(str(v) for v in np.reshape(TR, (3, 4))[:, 3]) + "\n")
    v = drive / "velodyne_points"
    (v / "timestamps.txt").write_text("".join(_stamp_line(0.1 * k) for k in range(n)))
    (v / "timestamps_start.txt").write_text("".join(_stamp_line(0.1 * k - 0.05) for k in range(n)))
    (v / "timestamps_end.txt").write_text("".join(_stamp_line(0.1 * k + 0.05) for k in range(n)))
    for k in range(n):
        pts = np.array([[10, 0, 0, 1], [0, -10, 0, 1], [-10, -1e-6, 0, 1], [0, 10, 0, 1]], np.float32)
        pts[1, 0] = np.nan if k == 0 else 0.0  # one NaN point in the first scan
        pts.tofile(v / "data" / f"{k:010d}.bin")
    m = int(n * 0.1 * imu_rate_hz)
    (drive / "oxts" / "timestamps.txt").write_text("".join(_stamp_line(k / imu_rate_hz) for k in range(m)))
    scale = np.cos(np.radians(LAT0_DEG))
    for k in range(m):
        east_m = 2.0 * k / imu_rate_hz  # 2 m/s due east, yaw 0 (x east)
        lon_deg = np.degrees(east_m / (scale * EARTH_R_M))
        vals = np.zeros(30)
        vals[:6] = [LAT0_DEG, lon_deg, 100.0, 0.0, 0.0, 0.0]
        vals[14:17] = [0.1 * k, 0.0, 9.81]  # af al au
        vals[20:23] = [0.01, 0.02, 0.5 + k]  # wf wl wu
        (drive / "oxts" / "data" / f"{k:010d}.txt").write_text(" ".join(f"{x:.12g}" for x in vals) + "\n")
    return drive


def test_raw_drive_imu_point_times_and_ground_truth(tmp_path):
    drive = make_raw(tmp_path)
    assert detect_format(drive) == "kitti_raw"
    ds = open_dataset(drive)
    assert ds.sensors == {"lidar", "imu"} and len(ds) == 5
    np.testing.assert_allclose(ds.calibration.T_base_imu, T_VELO_IMU)
    imu = ds.imu()
    assert len(imu) == 5
    np.testing.assert_allclose(imu.gyro_radps[3], [0.01, 0.02, 3.5])
    np.testing.assert_allclose(imu.accel_mps2[3], [0.3, 0.0, 9.81])
    scans = list(ds.lidar_scans())
    assert ds.stats["nan_points_dropped"] == 1 and len(scans[0]) == 3 and len(scans[1]) == 4
    s = scans[1]
    assert s.stamp_s == pytest.approx(scans[0].stamp_s + 0.1, abs=1e-6)
    # forward (+x) half way, right (-y) at 3/4, behind at the end, left (+y) at 1/4 of the 0.1 s sweep
    np.testing.assert_allclose(s.time_offset_s, [0.05, 0.075, 0.1, 0.025], atol=1e-6)
    gt = ds.ground_truth()
    assert gt is not None and len(gt) == 5
    # 2 m/s east for 0.4 s: Mercator at one latitude is metric to well under a millimetre here
    np.testing.assert_allclose(gt.positions[-1], [0.8, 0.0, 0.0], atol=1e-4)
    np.testing.assert_allclose(gt.poses[0], np.eye(4), atol=1e-12)


def test_raw_100hz_extract_variant_and_missing_calibration(tmp_path):
    drive = make_raw(tmp_path / "a", imu_rate_hz=100.0)
    ds = open_dataset(drive)
    assert len(ds.imu()) == 50
    drive = make_raw(tmp_path / "b")
    (drive.parent / "calib_imu_to_velo.txt").unlink()
    with pytest.raises(DataError, match="calib_imu_to_velo.txt: missing"):
        open_dataset(drive)


def test_azimuth_fraction_is_monotonic_clockwise():
    ang = np.linspace(np.pi - 1e-3, -np.pi + 1e-3, 50)  # clockwise from behind
    frac = azimuth_time_fraction(np.column_stack([np.cos(ang), np.sin(ang), np.zeros(50)]))
    assert np.all(np.diff(frac) > 0) and frac[0] < 0.01 and frac[-1] > 0.99


def test_one_level_too_high_names_the_folder_to_give(tmp_path):
    seq = make_odometry(tmp_path / "o")
    with pytest.raises(DataError, match=f"give one sequence folder, e.g. {seq}"):
        open_dataset(tmp_path / "o" / "dataset")
    drive = make_raw(tmp_path / "r")
    with pytest.raises(DataError, match=f"give one drive folder, e.g. {drive}"):
        open_dataset(drive.parent)
