"""Fused SLAM on short simulated recordings, fault-free and with faults injected by the bag
filter (`msotq.io.bag_faults`).

The recordings are made here with the recorder (LiDAR, stereo and IMU; the A1 on its kinematic
walk, which is cheaper to simulate than the trot). Ground truth is read for evaluation only.
Fast: a 3 s recording, the filter's effect and a fused run through both faults at once.
Slow (`-m slow`): a 10 s recording with the issue's faults, the LiDAR dropped for 3 s and the
camera black for 5 s, each within 2x the fault-free APE.
"""

from __future__ import annotations

import json

import pytest

from msotq.config import load_config
from msotq.config.sim import FaultConfig

DURATION_S = 10.0
LIDAR_DROP = (4.0, 3.0)  # start, duration [s]
CAMERA_BLACK = (3.0, 5.0)


def record(out, duration_s: float):
    from msotq.sim.bag_recorder import record_run

    cfg = load_config(overrides={"sim": {"a1_motion": {"mode": "kinematic"}}})
    record_run(cfg, seed=2, duration_s=duration_s, out_dir=out, progress=False,
               sensors=frozenset({"lidar", "stereo", "imu"}))
    return out


@pytest.fixture(scope="module")
def short_recording(tmp_path_factory):
    return record(tmp_path_factory.mktemp("fusion_short") / "rec", 3.0)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return record(tmp_path_factory.mktemp("fusion_rec") / "rec", DURATION_S)


def fused_ape(path, out_dir):
    from msotq.eval.ape import ape
    from msotq.io import open_dataset
    from msotq.slam.runner import RunOptions, run_odometry

    ds = open_dataset(path)
    res = run_odometry(ds, "fused", load_config(), out_dir, RunOptions(), progress=False)
    gt = ds.ground_truth()
    return ape(gt, res.trajectory()).rmse, ape(gt, res.smoothed).rmse, res


@pytest.fixture(scope="module")
def clean(recording, tmp_path_factory):
    return fused_ape(recording, tmp_path_factory.mktemp("clean"))


SHORT_LIDAR_DROP = (1.0, 1.0)
SHORT_CAMERA_BLACK = (1.8, 1.0)


def test_filter_drops_lidar_and_blacks_camera_and_fusion_rides_through(short_recording, tmp_path) -> None:
    from msotq.errors import InputError
    from msotq.eval.ape import ape
    from msotq.io import open_dataset
    from msotq.io.bag_faults import inject_faults
    from msotq.slam.runner import RunOptions, run_odometry

    faults = FaultConfig(lidar_dropout_start_s=SHORT_LIDAR_DROP[0], lidar_dropout_duration_s=SHORT_LIDAR_DROP[1],
                         camera_blackout_start_s=SHORT_CAMERA_BLACK[0],
                         camera_blackout_duration_s=SHORT_CAMERA_BLACK[1])
    rep = inject_faults(short_recording, tmp_path / "f", faults)
    # 10 Hz LiDAR: the 1 s window holds 10 sweep starts; the sweep that ends in it goes too.
    assert rep.dropped["/lidar/points"] in (10, 11)
    # 10 Hz stereo: 10 frames of each camera in the 1 s blackout.
    assert rep.blacked["/stereo/left/image_raw"] == rep.blacked["/stereo/right/image_raw"] == 10
    assert json.loads((tmp_path / "f" / "faults.json").read_text())["faults"]["lidar_dropout_start_s"] == 1.0
    ds = open_dataset(tmp_path / "f")
    for scan in ds.lidar_scans():
        assert not (SHORT_LIDAR_DROP[0] <= scan.stamp_s < sum(SHORT_LIDAR_DROP)), scan.stamp_s
    for pair in ds.stereo_frames():
        black = not pair.left.any() and not pair.right.any()
        assert black == (SHORT_CAMERA_BLACK[0] <= pair.stamp_s < sum(SHORT_CAMERA_BLACK)), pair.stamp_s
    with pytest.raises(InputError, match="not empty"):
        inject_faults(short_recording, tmp_path / "f", faults)
    # Both faults overlap from 1.8 to 2 s (IMU only): the fused track rides through on the IMU
    # and stays within centimetres (a diverging one would be off by metres).
    res = run_odometry(ds, "fused", load_config(), tmp_path / "run", RunOptions(), progress=False)
    assert ape(ds.ground_truth(), res.trajectory()).rmse < 0.03
    assert res.stats["odometry_keyframes_without_lio"] >= 3  # camera keyframes during the dropout
    # The health log and its figure are written next to the trajectory.
    csv = (tmp_path / "run" / "health.csv").read_text().splitlines()
    assert csv[0] == "stamp_s,source,ok,chi,reason" and {r.split(",")[1] for r in csv[1:]} == {"lio", "vo"}
    png = (tmp_path / "run" / "health.png").read_bytes()
    assert png.startswith(b"\x89PNG") and res.files["health.png"] == tmp_path / "run" / "health.png"


@pytest.mark.slow
def test_fused_beats_lio_on_recording(recording, clean, tmp_path) -> None:
    from msotq.eval.ape import ape
    from msotq.io import open_dataset
    from msotq.slam.runner import RunOptions, run_odometry

    online, smoothed, res = clean
    ds = open_dataset(recording)
    lio = run_odometry(ds, "lio", load_config(), tmp_path, RunOptions(), progress=False)
    e_lio = ape(ds.ground_truth(), lio.trajectory()).rmse
    # The ratio (0.8) is for 60 s recordings; on 10 s the smoother's window is a third
    # of the run, so here the smoothed track only has to beat the LIO.
    assert smoothed < e_lio, (smoothed, e_lio)
    assert (res.out_dir / "trajectory_smoothed.tum").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["lidar", "camera"])
def test_fault_keeps_ape_within_twice_fault_free(recording, clean, tmp_path, kind) -> None:
    from msotq.io.bag_faults import inject_faults

    if kind == "lidar":
        faults = FaultConfig(lidar_dropout_start_s=LIDAR_DROP[0], lidar_dropout_duration_s=LIDAR_DROP[1])
    else:
        faults = FaultConfig(camera_blackout_start_s=CAMERA_BLACK[0], camera_blackout_duration_s=CAMERA_BLACK[1])
    inject_faults(recording, tmp_path / "f", faults)
    online, smoothed, res = fused_ape(tmp_path / "f", tmp_path / "run")
    clean_online, clean_smoothed, _ = clean
    # The bound: within 2x the fault-free APE, online and smoothed; and no divergence,
    # which the same bound (a few mm) already rules out.
    assert online <= 2.0 * clean_online, (online, clean_online)
    assert smoothed <= 2.0 * clean_smoothed, (smoothed, clean_smoothed)
    stats = json.loads((res.out_dir / "stats.json").read_text())
    missing = "odometry_keyframes_without_lio" if kind == "lidar" else "odometry_keyframes_without_vo"
    assert stats[missing] >= 25, stats  # the fault did reach the fusion
