"""Our sim recordings through `open_dataset`: bags written by the recorder's own writer.

The fast test writes a tiny recording with `msotq.sim.bag_recorder.BagWriter` (the recorder's
exact topics and message layout) from known messages; the slow one records 2 s of the real
simulation and checks rates, order and calibration.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from msotq.calibration import Calibration
from msotq.errors import DataError
from msotq.io import event_stamp_s, open_dataset
from msotq.io.rosbag import SimRecording
from msotq.types import CameraInfo, ImuSample, LidarScan, RgbdFrame, StereoPair

SWEEP_S = 0.1


def _calibration() -> Calibration:
    def T(rotvec, t):
        M = np.eye(4)
        M[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
        M[:3, 3] = t
        return M

    K = np.array([[160.0, 0, 79.5], [0, 160.0, 59.5], [0, 0, 1]])
    left = T([-np.pi / 2, 0, -np.pi / 2], [0.25, 0.06, 0.05])
    right = left.copy()
    right[:3, 3] += left[:3, :3] @ np.array([0.12, 0, 0])
    return Calibration(T_base_imu=T([0, 0, 0.01], [0.0, 0.0, 0.02]), T_base_lidar=T([0, 0.05, 0], [0.05, 0, 0.13]),
                       T_base_cam_left=left, T_base_cam_right=right, T_base_cam_rgbd=left,
                       cam_left=CameraInfo(160, 120, K, frame_id="cam_left"),
                       cam_rgbd=CameraInfo(160, 120, K, frame_id="cam_rgbd"), stereo_baseline_m=0.12)


def _scan(k: int) -> LidarScan:
    rng = np.random.default_rng(k)
    n = 500
    offs = np.sort(rng.uniform(0, SWEEP_S * 0.98, n))
    return LidarScan(k * SWEEP_S, rng.normal(0, 4, (n, 3)), rng.uniform(0, 1, n), offs, rng.integers(0, 16, n))


def write_recording(out: Path, n_scans: int = 8) -> Calibration:
    from msotq.sim.bag_recorder import BagWriter, write_tum

    cal = _calibration()
    out.mkdir(parents=True)
    cal.save_yaml(out / "calibration.yaml")
    bag = BagWriter(out / "bag")
    m = bag.msgs
    bag.write("tf_static", m.tf_static(cal), 0.0, 0.0)
    for step in range(int(n_scans * SWEEP_S * 200)):
        t = step / 200.0
        bag.write("imu", m.imu(ImuSample(t, [0.0, 0.0, 0.1], [0.0, 0.0, 9.81]), 1e-6, 1e-4), t, t)
        if step % 20 == 19:  # a sweep is complete at its last slice
            s = _scan(step // 20)
            bag.write("lidar", m.pointcloud2(s), s.stamp_s, t)
        if step % 20 == 10:
            grey = np.full((120, 160), step % 256, np.uint8)
            bag.write("left", m.image(t, "cam_left", grey, "mono8"), t, t)
            bag.write("right", m.image(t, "cam_right", grey[:, ::-1].copy(), "mono8"), t, t)
            bag.write("left_info", m.camera_info(t, cal.cam_left, "cam_left"), t, t)
            bag.write("right_info", m.camera_info(t, cal.cam_left, "cam_right", -160.0 * 0.12), t, t)
            rgb = np.zeros((120, 160, 3), np.uint8)
            rgb[..., 0] = 200
            depth = np.full((120, 160), 3.0, np.float32)
            depth[:10] = np.nan
            bag.write("color", m.image(t, "cam_rgbd", rgb, "rgb8"), t, t)
            bag.write("depth", m.image(t, "cam_rgbd", depth, "32FC1"), t, t)
            bag.write("color_info", m.camera_info(t, cal.cam_rgbd, "cam_rgbd"), t, t)
    bag.close()
    P = np.tile(np.eye(4), (10, 1, 1))
    P[:, 0, 3] = np.linspace(0, 0.5, 10)
    write_tum(out / "gt_base.tum", np.linspace(0, 0.8, 10), P)
    return cal


def test_recorder_bags_load_exactly(tmp_path):
    cal = write_recording(tmp_path / "rec")
    ds = open_dataset(tmp_path / "rec")
    assert isinstance(ds, SimRecording) and ds.sensors == {"lidar", "imu", "stereo", "rgbd"} and len(ds) == 8
    events = list(ds.events())
    stamps = [event_stamp_s(e) for e in events]
    assert stamps == sorted(stamps)
    scans = [e for e in events if isinstance(e, LidarScan)]
    for k, s in enumerate(scans):
        ref = _scan(k)
        np.testing.assert_allclose(s.points_m, ref.points_m, atol=1e-5)  # float32 in the bag
        np.testing.assert_allclose(s.time_offset_s - s.time_offset_s[0], ref.time_offset_s - ref.time_offset_s[0],
                                   atol=1e-7)
        assert s.stamp_s == pytest.approx(ref.stamp_s + ref.time_offset_s[0], abs=1e-7)
        np.testing.assert_array_equal(s.ring, ref.ring)
    assert sum(isinstance(e, ImuSample) for e in events) == 160
    pairs = [e for e in events if isinstance(e, StereoPair)]
    assert len(pairs) == 8 and np.array_equal(pairs[0].right, pairs[0].left[:, ::-1])
    rgbd = [e for e in events if isinstance(e, RgbdFrame)]
    assert len(rgbd) == 8 and np.isnan(rgbd[0].depth.depth_m[:10]).all() and rgbd[0].image.pixels[0, 0, 0] == 200
    assert ds.ground_truth() is not None and ds.ground_truth().path_length_m() == pytest.approx(0.5)
    for name in ("T_base_imu", "T_base_lidar", "T_base_cam_left"):
        np.testing.assert_allclose(getattr(ds.calibration, name), getattr(cal, name))


def test_recorder_tf_static_and_camera_info_give_the_same_calibration(tmp_path):
    """Without calibration.yaml (a bag copied on its own), /tf_static and CameraInfo carry it all."""
    cal = write_recording(tmp_path / "rec", n_scans=3)
    shutil.copytree(tmp_path / "rec" / "bag", tmp_path / "alone" / "bag")
    ds = open_dataset(tmp_path / "alone" / "bag")
    for name in ("T_base_imu", "T_base_lidar", "T_base_cam_left", "T_base_cam_right"):
        np.testing.assert_allclose(getattr(ds.calibration, name), getattr(cal, name), atol=1e-9)
    assert ds.calibration.stereo_baseline_m == pytest.approx(0.12)
    np.testing.assert_allclose(ds.calibration.cam_left.K, cal.cam_left.K)
    np.testing.assert_allclose(ds.calibration.cam_rgbd.K, cal.cam_rgbd.K)


@pytest.mark.slow
def test_two_second_simulated_recording(tmp_path):
    from msotq.config import load_config
    from msotq.locomotion.walking import make_base_motion
    from msotq.sim.bag_recorder import record_run

    cfg = load_config()
    record_run(cfg, seed=1, duration_s=2.0, out_dir=tmp_path / "rec", progress=False, base_motion=make_base_motion(cfg))
    ds = open_dataset(tmp_path / "rec")
    assert ds.sensors == {"lidar", "imu", "stereo", "rgbd"}
    assert ds.stats["lidar_time"] == {"field": "t", "per_point_time": True, "unit_s": 1.0, "absolute": False}
    events = list(ds.events())
    stamps = [event_stamp_s(e) for e in events]
    assert stamps == sorted(stamps)
    scans = [e for e in events if isinstance(e, LidarScan)]
    assert len(scans) == 20  # 10 Hz for 2 s
    # a sweep spans its 0.1 s period, less one slice
    assert all(0.08 <= s.time_offset_s.max() < SWEEP_S for s in scans)
    assert len(ds.imu()) >= 395 and ds.stats["imu_gaps"] == []  # 200 Hz
    assert ds.stats["backwards_skipped"] == 0
    gt = ds.ground_truth()
    assert gt is not None and gt.stamps_s[-1] == pytest.approx(2.0, abs=0.01)
    assert ds.calibration.cam_left is not None and ds.calibration.stereo_baseline_m > 0


def test_recording_cut_short_is_read_up_to_the_damage(tmp_path):
    """A recorder killed mid-run leaves an MCAP with no footer and no metadata.yaml: the intact
    chunks are read, then a DataError names the file, so a runner can keep what it computed."""
    write_recording(tmp_path / "rec", n_scans=24)
    bag = tmp_path / "rec" / "bag"
    mcap = next(bag.glob("*.mcap"))
    data = mcap.read_bytes()
    assert len(data) > 3 * 2**20  # several 1 MiB chunks, so some survive the cut
    mcap.write_bytes(data[: int(len(data) * 0.7)])
    (bag / "metadata.yaml").unlink()
    ds = open_dataset(tmp_path / "rec")
    got = []
    with pytest.raises(DataError, match="bag.mcap: bag is truncated or corrupt at byte"):
        for ev in ds.events():
            got.append(ev)
    scans = [e for e in got if isinstance(e, LidarScan)]
    assert 5 <= len(scans) < 24
    for k, s in enumerate(scans):  # what came through is intact
        np.testing.assert_allclose(s.points_m, _scan(k).points_m, atol=1e-5)
    assert ds.stats["corrupt"] is not None
