"""PointCloud2 as the Ouster, Livox, Hesai and Velodyne ROS drivers lay it out (field names, types,
offsets, padding, time units and references): each gives the right per-point seconds."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from io_bags import SWEEP_S, _store, layout_cloud_msg, sweep_points, write_clouds  # noqa: E402

from msotq.io import open_dataset  # noqa: E402

T0_S = 1_700_000_000.0  # an epoch clock, as the drivers stamp


XYZ = [("x", "<f4", 0), ("y", "<f4", 4), ("z", "<f4", 8)]


# name: (fields (name, dtype, offset), point_step, time field, seconds per unit, absolute, header at sweep end)
DRIVERS = {
    # ouster-ros PointOS: t = ns since the scan's first column, which stamps the header
    "ouster": (XYZ + [("intensity", "<f4", 16), ("t", "<u4", 20), ("reflectivity", "<u2", 24),
                          ("ring", "<u2", 26), ("ambient", "<u2", 28), ("range", "<u4", 32)], 48,
               "t", 1e-9, False, False),
    # livox_ros_driver2 PointCloud2 (LivoxPointXyzrtlt, packed): timestamp = absolute ns, float64
    "livox_timestamp": (XYZ + [("intensity", "<f4", 12), ("tag", "u1", 16), ("line", "u1", 17),
                                   ("timestamp", "<f8", 18)], 26, "timestamp", 1e-9, True, False),
    # livox CustomPoint fields in a PointCloud2: offset_time = ns since the header's time base
    "livox_offset_time": ([("offset_time", "<u4", 0), ("x", "<f4", 4), ("y", "<f4", 8), ("z", "<f4", 12),
                           ("reflectivity", "u1", 16), ("tag", "u1", 17), ("line", "u1", 18)], 19,
                          "offset_time", 1e-9, False, False),
    # Hesai PointXYZIT: timestamp = absolute s, float64
    "hesai": (XYZ + [("intensity", "<f4", 16), ("timestamp", "<f8", 24), ("ring", "<u2", 32)], 48,
              "timestamp", 1.0, True, False),
    # velodyne_pointcloud PointXYZIRT: time = float32 s relative to the header, stamped at the last packet
    "velodyne": (XYZ + [("intensity", "<f4", 16), ("ring", "<u2", 20), ("time", "<f4", 24)], 32,
                 "time", 1.0, False, True),
}


@pytest.mark.parametrize("driver", list(DRIVERS))
def test_driver_cloud_layouts_give_per_point_seconds(tmp_path, driver):
    fields, step, tname, unit, absolute, header_at_end = DRIVERS[driver]
    ts = _store("ros2_mcap")
    clouds = []
    for k in range(3):
        pts, offs = sweep_points(k)
        start = T0_S + k * SWEEP_S
        header = start + SWEEP_S if header_at_end else start
        t = (start + offs) if absolute else (start + offs - header)
        names = {n: d for n, d, _ in fields}
        vals = {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2],
                tname: np.round(t / unit) if np.dtype(names[tname]).kind == "u" else t / unit}
        vals[next(f for f in ("ring", "line") if f in names)] = np.arange(len(pts)) % 16
        vals[next(f for f in ("intensity", "reflectivity") if f in names)] = np.arange(len(pts)) % 200
        clouds.append((start + SWEEP_S, layout_cloud_msg(ts, "ros2_mcap", header, fields, step, vals)))
    ds = open_dataset(write_clouds(tmp_path / "bag", "ros2_mcap", clouds))
    assert ds.stats["lidar_time"] == {"field": tname, "per_point_time": True, "unit_s": unit, "absolute": absolute}
    for k, scan in enumerate(ds.lidar_scans()):
        pts, offs = sweep_points(k)
        # float64 absolute ns and s keep ~0.3 us at this epoch; uint32 ns and float32 s offsets far better
        np.testing.assert_allclose(scan.time_offset_s, offs, atol=1e-6)
        assert scan.stamp_s == pytest.approx(T0_S + k * SWEEP_S, abs=1e-6)
        np.testing.assert_array_equal(scan.points_m, pts.astype(np.float64))
        np.testing.assert_array_equal(scan.ring, np.arange(len(pts)) % 16)
        np.testing.assert_array_equal(scan.intensity, np.arange(len(pts)) % 200)


def test_bag_without_time_field_through_the_cli_warns_and_keeps_every_scan(tmp_path, caplog):
    """A driver that writes no per-point time: `msotq slam` runs, says so once and in stats.json."""
    import json
    import logging

    from lio_synth import Motion, make_scan, room_boxes

    from msotq.cli import main

    ts, boxes, motion = _store("ros1"), room_boxes(), Motion(rest_s=0.0, speed_scale=0.5)
    fields = XYZ + [("intensity", "<f4", 12)]
    clouds = []
    for k in range(5):
        scan, _ = make_scan(motion, 0.1 * k, boxes, n_azimuth=180)
        vals = {"x": scan.points_m[:, 0], "y": scan.points_m[:, 1], "z": scan.points_m[:, 2],
                "intensity": scan.intensity}
        clouds.append((T0_S + 0.1 * k, layout_cloud_msg(ts, "ros1", T0_S + 0.1 * k, fields, 16, vals)))
    bag = write_clouds(tmp_path / "plain.bag", "ros1", clouds)
    with caplog.at_level(logging.WARNING):
        assert main(["slam", str(bag), "--mode", "lo", "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    warned = [r.getMessage() for r in caplog.records if "no per-point time field" in r.getMessage()]
    assert len(warned) == 1 and str(bag) in warned[0] and "/points" in warned[0]
    stats = json.loads((tmp_path / "out" / "stats.json").read_text())
    assert stats["n_poses"] == 5 and stats["lidar_time"]["per_point_time"] is False
