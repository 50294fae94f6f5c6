"""ROS 1 / ROS 2 (sqlite3, MCAP) bag loading: topics, per-point time variants, calibration, bad input.

Every bag is written here with rosbags, with known points, stamps and per-point offsets, so
each assertion compares what the loader returns with what was written.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from io_bags import (N_POINTS, STEREO_BASELINE_M, SWEEP_S, T_BASE_LIDAR, BagSpec,  # noqa: E402
                     sweep_points, write_bag)

from msotq.calibration import Calibration  # noqa: E402
from msotq.errors import DataError  # noqa: E402
from msotq.io import detect_format, event_stamp_s, open_dataset  # noqa: E402
from msotq.io.tum import write_tum  # noqa: E402
from msotq.types import Trajectory  # noqa: E402
from msotq.types import ImuSample, LidarScan, RgbdFrame, StereoPair  # noqa: E402

FORMATS = ["ros1", "ros2_sqlite3", "ros2_mcap"]


def _bag_path(tmp: Path, fmt: str, name: str = "rec") -> Path:
    return tmp / (f"{name}.bag" if fmt == "ros1" else name)


@pytest.fixture(scope="module", params=FORMATS)
def full_bag(request, tmp_path_factory) -> tuple[str, Path]:
    fmt = request.param
    p = _bag_path(tmp_path_factory.mktemp(fmt), fmt)
    write_bag(p, BagSpec(fmt=fmt, stereo=True, rgbd=True, tf_static=True, time_field="offset_time",
                         time_dtype="u4", time_unit_s=1e-9))
    return fmt, p


def test_every_format_yields_all_sensors_in_time_order(full_bag):
    fmt, path = full_bag
    assert detect_format(path) == ("rosbag1" if fmt == "ros1" else "rosbag2")
    ds = open_dataset(path)
    assert ds.sensors == {"lidar", "imu", "stereo", "rgbd"}
    assert len(ds) == 5
    events = list(ds.events())
    stamps = [event_stamp_s(e) for e in events]
    assert stamps == sorted(stamps)
    kinds = {k: sum(isinstance(e, k) for e in events) for k in (LidarScan, ImuSample, StereoPair, RgbdFrame)}
    assert kinds == {LidarScan: 5, ImuSample: 100, StereoPair: 5, RgbdFrame: 5}
    # Calibration from /tf_static (base_link -> lidar) and the CameraInfo projections.
    np.testing.assert_allclose(ds.calibration.T_base_lidar, T_BASE_LIDAR, atol=1e-9)
    assert ds.calibration.stereo_baseline_m == pytest.approx(STEREO_BASELINE_M)
    assert ds.calibration.cam_left is not None and ds.calibration.cam_left.fx == 20.0
    pair = next(e for e in events if isinstance(e, StereoPair))
    np.testing.assert_array_equal(pair.right, np.roll(pair.left, -2, axis=1))
    rgbd = next(e for e in events if isinstance(e, RgbdFrame))
    assert rgbd.image.pixels.shape == (24, 32, 3) and np.isnan(rgbd.depth.depth_m[0, 0])
    assert np.nanmax(rgbd.depth.depth_m) == pytest.approx(2.5)
    imu = ds.imu()
    assert len(imu) == 100 and imu.gyro_radps[0, 2] == pytest.approx(0.3)


def test_points_and_offsets_match_what_was_written(full_bag):
    _, path = full_bag
    ds = open_dataset(path)
    for k, scan in enumerate(ds.lidar_scans()):
        pts, offs = sweep_points(k)
        np.testing.assert_array_equal(scan.points_m, pts.astype(np.float64))
        np.testing.assert_allclose(scan.time_offset_s, offs, atol=1e-9)  # ns integers
        assert scan.stamp_s == pytest.approx(1000.0 + k * SWEEP_S, abs=1e-9)
    p3, t3 = ds[3]
    np.testing.assert_array_equal(p3, sweep_points(3)[0])
    assert t3.shape == (N_POINTS,)


# (field name, stored dtype, unit in s, absolute) as the common drivers write them.
TIME_VARIANTS = [
    ("t", "f4", 1.0, False),             # our sim, many custom drivers: float seconds since the header
    ("t", "u4", 1e-9, False),            # Ouster: uint32 ns since the header
    ("time", "f4", 1.0, False),          # Velodyne (velodyne_pointcloud): float s relative
    ("time", "f4", 1e-3, False),         # float ms relative
    ("timestamp", "f8", 1.0, True),      # Hesai: absolute float64 seconds
    ("timestamp", "f8", 1e-9, True),     # absolute float64 ns
    ("offset_time", "u4", 1e-9, False),  # Livox: uint32 ns
    ("time_offset", "f8", 1e-6, False),  # microseconds, relative
]


# Every variant on MCAP (our recordings' storage); three of them on ROS 1 and sqlite3 as well.
TIME_CASES = [("ros2_mcap", *v) for v in TIME_VARIANTS] + [
    (fmt, *TIME_VARIANTS[i]) for fmt in ("ros1", "ros2_sqlite3") for i in (0, 4, 6)]


@pytest.mark.parametrize("fmt,name,dtype,unit,absolute", TIME_CASES)
def test_time_field_variants_are_detected(tmp_path, fmt, name, dtype, unit, absolute):
    path = _bag_path(tmp_path, fmt)
    write_bag(path, BagSpec(fmt=fmt, time_field=name, time_dtype=dtype, time_unit_s=unit,
                            time_absolute=absolute, n_scans=3, imu=False))
    ds = open_dataset(path)
    assert ds.sensors == {"lidar"}
    assert ds.stats["lidar_time"] == {"field": name, "per_point_time": True, "unit_s": unit, "absolute": absolute}
    for k, scan in enumerate(ds.lidar_scans()):
        # float32 seconds keep ~1e-8 s at 0.1 s; ns and us integers round to their unit
        np.testing.assert_allclose(scan.time_offset_s, sweep_points(k)[1], atol=2e-6)
        assert scan.stamp_s == pytest.approx(1000.0 + k * SWEEP_S, abs=2e-6)


def test_header_stamped_at_sweep_end_gives_the_sweep_start(tmp_path):
    """velodyne_pointcloud stamps the last packet; its `time` offsets are negative."""
    path = _bag_path(tmp_path, "ros2_mcap")
    write_bag(path, BagSpec(time_field="time", header_at_end=True, n_scans=3, imu=False))
    ds = open_dataset(path)
    for k, scan in enumerate(ds.lidar_scans()):
        np.testing.assert_allclose(scan.time_offset_s, sweep_points(k)[1], atol=1e-6)
        assert scan.stamp_s == pytest.approx(1000.0 + k * SWEEP_S, abs=1e-6)


def test_absolute_times_on_a_clock_starting_at_zero(tmp_path):
    """A sim clock starts at 0, where absolute and relative times look alike; the loader decides on
    a later sweep, so the first sweeps are right too."""
    path = _bag_path(tmp_path, "ros2_mcap")
    write_bag(path, BagSpec(time_field="t", time_dtype="f8", time_absolute=True, t0_s=0.0, n_scans=15, imu=False))
    ds = open_dataset(path)
    assert ds.stats["lidar_time"]["absolute"] is True
    first = next(ds.lidar_scans())
    np.testing.assert_allclose(first.time_offset_s, sweep_points(0)[1], atol=1e-9)


def test_given_time_field_and_unit_override_detection(tmp_path):
    path = _bag_path(tmp_path, "ros2_mcap")
    write_bag(path, BagSpec(time_field="time", time_dtype="f4", time_unit_s=1e-3, n_scans=2, imu=False))
    ds = open_dataset(path, time_field="time", time_unit="ms")
    np.testing.assert_allclose(next(ds.lidar_scans()).time_offset_s, sweep_points(0)[1], atol=1e-6)
    with pytest.raises(DataError, match="no field 'stamp'"):
        open_dataset(path, time_field="stamp")
    with pytest.raises(DataError, match="time_unit"):
        open_dataset(path, time_unit="fortnight")


def test_cloud_without_time_field_is_read_with_a_warning_and_said_in_stats(tmp_path, caplog):
    path = _bag_path(tmp_path, "ros2_mcap")
    write_bag(path, BagSpec(time_field=None, n_scans=2, imu=False))
    with caplog.at_level(logging.WARNING, logger="msotq.io"):
        ds = open_dataset(path)
    warned = [r.getMessage() for r in caplog.records if "no per-point time field" in r.getMessage()]
    assert len(warned) == 1 and str(path) in warned[0] and "/points" in warned[0]
    assert ds.stats["lidar_time"]["per_point_time"] is False and "none" in ds.stats["lidar_time"]["deskew"]
    scans = list(ds.lidar_scans())
    assert len(scans) == 2 and all(len(s) == N_POINTS for s in scans)  # nothing dropped
    assert np.all(scans[0].time_offset_s == 0.0) and scans[0].stamp_s == pytest.approx(1000.0)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="msotq.io"):
        open_dataset(path, deskew=False)  # the user asked for no de-skew: nothing to warn about
    assert not [r for r in caplog.records if "no per-point time field" in r.getMessage()]


def test_nan_points_backwards_messages_and_imu_gaps_are_counted(tmp_path):
    path = _bag_path(tmp_path, "ros2_sqlite3")
    write_bag(path, BagSpec(fmt="ros2_sqlite3", n_scans=12, nan_points=3, backwards_scan=True, imu_gap_s=0.55))
    ds = open_dataset(path)
    scans = [e for e in ds.events() if isinstance(e, LidarScan)]
    assert len(scans) == 11  # scan 2 was stamped before scan 1: skipped
    assert ds.stats["backwards_skipped"] == 1
    assert ds.stats["nan_points_dropped"] == 3 * 11
    assert all(len(s) == N_POINTS - 3 and np.isfinite(s.points_m).all() for s in scans)
    assert len(ds.stats["imu_gaps"]) == 1 and ds.stats["imu_gaps"][0][1] == pytest.approx(0.555, abs=0.006)


@pytest.mark.parametrize("fmt", FORMATS)
def test_truncated_bag_is_a_data_error_naming_the_file(tmp_path, fmt):
    path = _bag_path(tmp_path, fmt)
    write_bag(path, BagSpec(fmt=fmt, n_scans=8))
    files = [path] if fmt == "ros1" else [f for f in path.iterdir() if f.suffix in (".db3", ".mcap")]
    data = files[0].read_bytes()
    files[0].write_bytes(data[: len(data) // 2])
    got = []
    with pytest.raises(DataError) as e:
        ds = open_dataset(path)
        for ev in ds.events():  # what was read before the damage is kept by the caller
            got.append(ev)
    assert files[0].name in str(e.value) or str(path) in str(e.value)


def test_corrupt_bytes_inside_a_bag_stop_reading_with_a_data_error(tmp_path):
    path = _bag_path(tmp_path, "ros2_mcap")
    write_bag(path, BagSpec(n_scans=8))
    f = next(path.glob("*.mcap"))
    data = bytearray(f.read_bytes())
    mid = len(data) // 2
    data[mid:mid + 2000] = b"\xff" * 2000
    f.write_bytes(bytes(data))
    with pytest.raises(DataError, match=str(path)):
        ds = open_dataset(path)
        for _ in ds.events():
            pass


def test_topics_can_be_given_and_wrong_ones_are_named(tmp_path):
    path = _bag_path(tmp_path, "ros2_mcap")
    write_bag(path, BagSpec(n_scans=2))
    ds = open_dataset(path, lidar_topic="/lidar/points", imu_topic="/imu/data")
    assert ds.sensors == {"lidar", "imu"}
    with pytest.raises(DataError, match="lidar_topic '/velodyne_points'"):
        open_dataset(path, lidar_topic="/velodyne_points")
    with pytest.raises(DataError, match="imu_topic '/lidar/points' is not a sensor_msgs/msg/Imu"):
        open_dataset(path, imu_topic="/lidar/points")


def test_calibration_yaml_beside_the_bag_wins_over_tf(tmp_path):
    path = _bag_path(tmp_path, "ros1")
    write_bag(path, BagSpec(fmt="ros1", tf_static=True, n_scans=2))
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.2, 0.3]
    Calibration(T_base_lidar=T).save_yaml(tmp_path / "calibration.yaml")
    np.testing.assert_allclose(open_dataset(path).calibration.T_base_lidar, T)


def test_sim_recording_folder(tmp_path):
    """Our recorder's layout: bag/ (ROS 2 MCAP, its topic names), calibration.yaml, gt_base.tum."""
    rec = tmp_path / "run"
    rec.mkdir()
    write_bag(rec / "bag", BagSpec(stereo=True, rgbd=True, t0_s=0.0, n_scans=4))
    cal = Calibration(T_base_lidar=T_BASE_LIDAR, stereo_baseline_m=0.06)
    cal.save_yaml(rec / "calibration.yaml")
    P = np.tile(np.eye(4), (4, 1, 1))
    P[:, 0, 3] = np.arange(4) * 0.05
    write_tum(rec / "gt_base.tum", Trajectory(np.arange(4) * 0.1, P))
    assert detect_format(rec) == "sim"
    ds = open_dataset(rec)
    assert ds.path == rec and ds.sensors == {"lidar", "imu", "stereo", "rgbd"}
    assert ds.calibration.stereo_baseline_m == 0.06
    gt = ds.ground_truth()
    assert gt is not None and len(gt) == 4 and gt.path_length_m() == pytest.approx(0.15)
    assert sum(isinstance(e, StereoPair) for e in ds.events()) == 4


def test_indexing_a_bag_in_order_and_backwards(tmp_path):
    path = _bag_path(tmp_path, "ros2_mcap")
    write_bag(path, BagSpec(n_scans=4, imu=False))
    ds = open_dataset(path)
    seq = [ds[i][0] for i in range(len(ds))]
    again = ds[1][0]  # going back restarts the stream
    np.testing.assert_array_equal(again, seq[1])
    np.testing.assert_array_equal(ds[-1][0], sweep_points(3)[0])
    with pytest.raises(IndexError):
        ds[4]


def test_imu_in_g_is_converted_to_mps2(tmp_path):
    path = _bag_path(tmp_path, "ros2_mcap")
    write_bag(path, BagSpec(n_scans=2, accel_in_g=True))
    ds = open_dataset(path)
    assert ds.stats["imu_accel_unit"] == "g"
    np.testing.assert_allclose(ds.imu().accel_mps2[0], [0.1, 0.0, 9.81], atol=1e-9)
    write_bag(tmp_path / "b", BagSpec(n_scans=2))
    assert open_dataset(tmp_path / "b").stats["imu_accel_unit"] == "m/s^2"


def test_recording_layout_without_ground_truth(tmp_path):
    """A real robot's recording in our layout: bag/ + calibration.yaml, no gt_base.tum."""
    rec = tmp_path / "robot"
    rec.mkdir()
    write_bag(rec / "bag", BagSpec(n_scans=2))
    Calibration(T_base_lidar=T_BASE_LIDAR).save_yaml(rec / "calibration.yaml")
    with open_dataset(rec) as ds:
        assert detect_format(rec) == "sim" and ds.ground_truth() is None
        np.testing.assert_allclose(ds.calibration.T_base_lidar, T_BASE_LIDAR)
