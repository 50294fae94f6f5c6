"""A short recording read back with rosbags: topic rates, PointCloud2 fields and times, image
encodings, tf_static, TUM ground truth readable by evo; an interrupted run leaves a readable bag."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from msotq.cli import main
from msotq.config import load_config

DURATION_S = 2.0
RATES = {"/lidar/points": 10.0, "/imu/data": 200.0, "/camera/color/image_raw": 30.0,
         "/camera/depth/image_raw": 30.0, "/camera/color/camera_info": 30.0,
         "/stereo/left/image_raw": 10.0, "/stereo/right/image_raw": 10.0,
         "/stereo/left/camera_info": 10.0, "/stereo/right/camera_info": 10.0}


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from msotq.locomotion.walking import make_base_motion
    from msotq.sim.bag_recorder import record_run

    out = tmp_path_factory.mktemp("rec")
    cfg = load_config()
    record_run(cfg, seed=1, duration_s=DURATION_S, out_dir=out, progress=False, base_motion=make_base_motion(cfg))
    return out


def _read(bag: Path) -> dict[str, list]:
    from rosbags.highlevel import AnyReader

    msgs: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        for conn, t_ns, raw in reader.messages():
            msgs.setdefault(conn.topic, []).append((t_ns, reader.deserialize(raw, conn.msgtype)))
    return msgs


def _stamp(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def test_topics_at_their_rates(recording: Path) -> None:
    msgs = _read(recording / "bag")
    for topic, rate in RATES.items():
        stamps = np.array([_stamp(m) for _, m in msgs[topic]])
        # Count within 2 % of rate x duration (one message may fall at either end), and the
        # rate over the stamps within 2 %.
        assert abs(len(stamps) - rate * DURATION_S) <= max(1, 0.02 * rate * DURATION_S), topic
        measured = (len(stamps) - 1) / (stamps[-1] - stamps[0])
        assert abs(measured - rate) / rate < 0.02, (topic, measured)
        assert np.all(np.diff(stamps) > 0)
    assert len(msgs["/tf_static"]) == 1
    children = {t.child_frame_id for t in msgs["/tf_static"][0][1].transforms}
    assert children == {"imu", "lidar", "cam_left", "cam_right", "cam_rgbd"}
    summary = json.loads((recording / "summary.json").read_text())
    assert summary["topics"]["/imu/data"]["count"] == len(msgs["/imu/data"])


def test_pointcloud_fields_and_point_times(recording: Path) -> None:
    msgs = _read(recording / "bag")
    _, pc = msgs["/lidar/points"][5]
    assert pc.header.frame_id == "lidar" and pc.is_dense
    f = {x.name: (x.offset, x.datatype) for x in pc.fields}
    assert f["x"][1] == f["intensity"][1] == f["t"][1] == 7 and f["ring"][1] == 4  # FLOAT32, UINT16
    raw = np.frombuffer(bytes(pc.data), np.uint8).reshape(-1, pc.point_step)

    def col(name: str, dt: str) -> np.ndarray:
        o = f[name][0]
        return raw[:, o:o + np.dtype(dt).itemsize].copy().view(dt)[:, 0]

    t = col("t", "<f4")
    ring = col("ring", "<u2")
    # The sweep lasts 100 ms: offsets from the header stamp (sweep start) span [0, 0.1).
    assert t.min() == 0.0 and 0.09 < t.max() < 0.1
    assert set(np.unique(ring)) <= set(range(16)) and len(np.unique(ring)) >= 12
    xyz = np.stack([col(a, "<f4") for a in "xyz"], axis=1)
    r = np.linalg.norm(xyz, axis=1)
    assert r.min() >= 0.3 - 0.1 and r.max() <= 100.0
    log_ns, _ = msgs["/lidar/points"][5]
    # Logged when the sweep is complete, stamped at its start.
    assert log_ns * 1e-9 >= _stamp(pc) + t.max() - 1e-6


def test_images_and_camera_info(recording: Path) -> None:
    msgs = _read(recording / "bag")
    _, col = msgs["/camera/color/image_raw"][10]
    _, dep = msgs["/camera/depth/image_raw"][10]
    _, info = msgs["/camera/color/camera_info"][10]
    assert col.encoding == "rgb8" and dep.encoding == "32FC1" and _stamp(col) == _stamp(dep) == _stamp(info)
    depth = np.frombuffer(bytes(dep.data), "<f4").reshape(dep.height, dep.width)
    assert np.isfinite(depth).mean() > 0.5 and np.nanmin(depth) > 0.05
    _, left = msgs["/stereo/left/image_raw"][3]
    _, rinfo = msgs["/stereo/right/camera_info"][3]
    _, linfo = msgs["/stereo/left/camera_info"][3]
    assert left.encoding == "mono8" and left.step == left.width
    # Right projection: P[3] = -fx * B with the configured 0.12 m baseline.
    assert np.isclose(rinfo.p[3], -linfo.p[0] * 0.12) and linfo.p[3] == 0.0
    imu = msgs["/imu/data"][0][1]
    assert imu.header.frame_id == "imu" and imu.orientation_covariance[0] == -1.0


def test_ground_truth_is_evo_readable(recording: Path) -> None:
    from evo.tools.file_interface import read_tum_trajectory_file

    for name in ("base", "imu", "lidar", "cam_left", "cam_rgbd", "target"):
        traj = read_tum_trajectory_file(str(recording / f"gt_{name}.tum"))
        # Every physics tick at 500 Hz.
        assert traj.num_poses == int(DURATION_S * 500)
        assert np.allclose(np.diff(traj.timestamps), 0.002)
    base = read_tum_trajectory_file(str(recording / "gt_base.tum"))
    lidar = read_tum_trajectory_file(str(recording / "gt_lidar.tum"))
    from msotq.calibration import Calibration

    cal = Calibration.load_yaml(recording / "calibration.yaml")
    # T_world_lidar = T_world_base T_base_lidar at every tick.
    assert np.allclose(base.poses_se3[-1] @ cal.T_base_lidar, lidar.poses_se3[-1], atol=1e-5)


def test_interrupted_recording_closes_the_bag(tmp_path: Path) -> None:
    """Ctrl-C midway (raised from the A1's motion source): the bag is closed and readable and the
    summary says it was interrupted."""
    from msotq.sim.a1_motion import KinematicFollower
    from msotq.sim.bag_recorder import record_run

    class Interrupting:
        def __init__(self) -> None:
            self.inner: KinematicFollower | None = None

        def before_step(self, sim, t_s: float) -> None:
            if t_s >= 0.3:
                raise KeyboardInterrupt

        def after_step(self, sim, t_s: float) -> None:
            if self.inner is None:
                self.inner = KinematicFollower(sim.cfg.a1_motion, sim.spec.a1_start_xyyaw, sim.target.path,
                                               sim.cfg.physics_rate_hz, 1.0)
            self.inner.after_step(sim, t_s)

    cfg = load_config(overrides={"sim": {"world": {"scenario": "open"}}})
    with pytest.raises(KeyboardInterrupt):
        record_run(cfg, seed=1, duration_s=5.0, out_dir=tmp_path, progress=False, base_motion=Interrupting())
    msgs = _read(tmp_path / "bag")
    assert 2 <= len(msgs["/lidar/points"]) <= 3 and len(msgs["/imu/data"]) >= 55
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["interrupted"] and 0.29 < summary["recorded_s"] < 0.32


def test_cli_record_refuses_existing_bag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "bag").mkdir()
    assert main(["sim", "record", "--duration", "1", "--out", str(tmp_path)]) == 2
    assert "bag exists" in capsys.readouterr().err


def test_cli_demo_bad_duration_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--duration", "0", "--out", str(tmp_path)]) == 2
    assert "--duration" in capsys.readouterr().err
