"""`--record`: a short closed-loop run writes a rerun `.rrd` and a ROS 2 bag (MCAP) that read back
with the expected topics and counts; the bag is a sim recording `msotq.io` opens."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from msotq.config import load_config
from msotq.io import open_dataset
from msotq.io.tum import read_tum
from msotq.mission import run_mission
from msotq.planning.planner import PlannerMode

DURATION_S = 3.0


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("recorded")
    res = run_mission(load_config(), seed=1, duration_s=DURATION_S, out_dir=out, progress=False, record=True)
    return res.report, out


def test_bag_reads_back_as_a_sim_recording(recorded) -> None:
    _, out = recorded
    cfg = load_config()
    ds = open_dataset(out)  # bag/ + calibration.yaml: the layout `msotq sim record` writes
    assert ds.format_name == "sim"
    scans = list(ds.lidar_scans())
    # One sweep per 0.1 s; the last may still be open when the run ends.
    assert abs(len(scans) - DURATION_S * cfg.sim.lidar.rate_hz) <= 1
    for sc in scans:  # per-point time survives the round trip: within one sweep period
        assert sc.time_offset_s.min() >= 0 and sc.time_offset_s.max() < 1.0 / cfg.sim.lidar.rate_hz + 1e-6
        assert len(sc) > 1000
    assert abs(len(ds.imu().stamp_s) - DURATION_S * cfg.sim.imu.rate_hz) <= 2
    assert abs(len(list(ds.rgbd_frames())) - DURATION_S * cfg.sim.rgbd.rate_hz) <= 1
    assert abs(len(list(ds.stereo_frames())) - DURATION_S * cfg.sim.stereo.rate_hz) <= 1


def test_bag_holds_the_estimates(recorded) -> None:
    from rosbags.highlevel import AnyReader

    report, out = recorded
    counts: dict[str, int] = {}
    odom_t, odom_xyz, modes = [], [], []
    with AnyReader([out / "bag"]) as reader:
        for conn in reader.connections:
            counts[conn.topic] = counts.get(conn.topic, 0) + conn.msgcount
        conns = [c for c in reader.connections if c.topic in ("/msotq/odometry", "/msotq/planner/mode")]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/msotq/odometry":
                p = msg.pose.pose.position
                odom_t.append(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)
                odom_xyz.append((p.x, p.y, p.z))
            else:
                modes.append(msg.data)
    # What the bag holds is what the writer counted (its summary in report.json).
    assert {k: v for k, v in counts.items() if v} == report["record"]["bag_messages"]
    log_ticks = int(DURATION_S * load_config().mission.log_rate_hz)
    assert counts["/msotq/target/status"] == log_ticks
    # Odometry from the first fused pose to the end: SLAM takes the IMU once the A1 stands and
    # its first sweep imu_init_s later; a tick or two of slack for the first keyframe's wait.
    m = load_config().mission
    first_pose_ticks = int(np.ceil((m.slam_start_s + m.imu_init_s) * m.log_rate_hz))
    assert log_ticks - first_pose_ticks - 2 <= counts["/msotq/odometry"] <= log_ticks - first_pose_ticks + 1
    assert counts["/msotq/target"] > 0
    # The planner runs at 10 Hz once the start-up stand is over.
    cfg = load_config().mission
    assert abs(len(modes) - (DURATION_S - cfg.startup_s) * cfg.plan_rate_hz) <= 2
    assert set(modes) <= {m.value for m in PlannerMode}
    # The recorded pose is the estimate: its displacement matches the truth's within the
    # in-loop SLAM accuracy (test_mission: 5 cm RMSE), over the same stretch of time.
    gt = read_tum(out / "robot_gt.tum")
    odom_xyz = np.asarray(odom_xyz)
    i0, i1 = (int(np.argmin(np.abs(gt.stamps_s - t))) for t in (odom_t[0], odom_t[-1]))
    d_est = np.linalg.norm(odom_xyz[-1, :2] - odom_xyz[0, :2])
    d_gt = np.linalg.norm(gt.positions[i1, :2] - gt.positions[i0, :2])
    assert abs(d_est - d_gt) <= 0.05


def test_rrd_loads_with_every_entity(recorded) -> None:
    from rerun.chunk import RrdReader

    report, out = recorded
    rrd = out / "run.rrd"
    assert rrd.stat().st_size > 0
    reader = RrdReader(rrd)
    assert len(reader.recordings()) == 1
    rows: dict[str, int] = {}
    for chunk in reader.stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    for path in ("/world/lidar", "/camera/rgb", "/camera/rgb/detections", "/world/plan/candidates",
                 "/world/plan/chosen", "/world/robot/estimate", "/world/robot/truth", "/world/target/estimate",
                 "/world/target/truth", "/world/trajectories/robot_estimate", "/world/trajectories/robot_truth"):
        assert rows.get(path, 0) > 0, (path, sorted(rows))
    logged = report["record"]["rerun"]
    assert rows["/camera/rgb/detections"] == logged["images"]
    assert rows["/world/plan/chosen"] == logged["plans"]
    assert rows["/world/lidar"] == logged["lidar"]
