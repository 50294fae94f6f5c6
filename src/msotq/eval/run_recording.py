"""`--record`: a rerun `.rrd` and a ROS 2 bag (MCAP) of one closed-loop run.

The bag holds the sensor topics as `msotq sim record` writes them (so `msotq slam` reads it back)
plus `ESTIMATE_TOPICS` in `world`, the fused SLAM frame. The rerun file shows sweeps, detections,
paths and plan candidates; ground truth, mapped in via the first estimated pose, is only shown.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from msotq.calibration import Calibration
from msotq.config import MsotqConfig
from msotq.errors import ConfigError, InputError
from msotq.geometry import voxel_downsample
from msotq.planning.peacock import to_world
from msotq.sim.bag_recorder import TOPICS, RosMessages, to_ns
from msotq.types import Detection, PoseEstimate, TargetState, TrackStatus

BAG_DIR = "bag"
_CANDIDATE_SAMPLE_STRIDE = 3  # the viewer needs the fan's shape, not every sample
RRD_FILE = "run.rrd"
# The message type of each of `msotq.sim.bag_recorder.TOPICS`, by its key.
SENSOR_MSGTYPES = {
    "lidar": "sensor_msgs/msg/PointCloud2", "imu": "sensor_msgs/msg/Imu", "color": "sensor_msgs/msg/Image",
    "depth": "sensor_msgs/msg/Image", "color_info": "sensor_msgs/msg/CameraInfo", "left": "sensor_msgs/msg/Image",
    "right": "sensor_msgs/msg/Image", "left_info": "sensor_msgs/msg/CameraInfo",
    "right_info": "sensor_msgs/msg/CameraInfo", "tf_static": "tf2_msgs/msg/TFMessage",
}
ESTIMATE_TOPICS = {
    "odometry": ("/msotq/odometry", "nav_msgs/msg/Odometry"),
    "target": ("/msotq/target", "geometry_msgs/msg/PointStamped"),
    "target_status": ("/msotq/target/status", "std_msgs/msg/String"),
    "planner_mode": ("/msotq/planner/mode", "std_msgs/msg/String"),
}


def _quat_xyzw(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat()


def _transform(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ T[:3, :3].T + T[:3, 3]


class McapRunWriter:
    """The run's ROS 2 bag: sensor topics as `msotq.sim.bag_recorder` writes them, and the estimates."""

    def __init__(self, path: Path, cfg: MsotqConfig, calibration: Calibration, camera_rate_hz: float) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.msgs = RosMessages()
        self.T = self.msgs.store.types
        self.writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
        self.types = {**{TOPICS[k]: SENSOR_MSGTYPES[k] for k in TOPICS}, **dict(ESTIMATE_TOPICS.values())}
        self.conns = {topic: self.writer.add_connection(topic, msgtype, typestore=self.msgs.store)
                      for topic, msgtype in self.types.items()}
        self.count = {topic: 0 for topic in self.types}
        self.topics = TOPICS
        self.cal = calibration
        imu = cfg.sim.imu
        self._gyro_var = imu.gyro_noise_density**2 * imu.rate_hz
        self._accel_var = imu.accel_noise_density**2 * imu.rate_hz
        self._Tx_right = -calibration.cam_left.fx * calibration.stereo_baseline_m if calibration.cam_left else 0.0
        # Every k-th frame: frames come on whole physics ticks, so their spacing jitters by a tick.
        self._rgbd_every = max(1, round(cfg.sim.rgbd.rate_hz / camera_rate_hz))
        self._stereo_every = max(1, round(cfg.sim.stereo.rate_hz / camera_rate_hz))
        self._n_rgbd = self._n_stereo = 0
        self.closed = False
        self._write("/tf_static", self.msgs.tf_static(calibration), 0.0)

    def _write(self, topic: str, msg: object, log_time_s: float) -> None:
        self.writer.write(self.conns[topic], to_ns(log_time_s), self.msgs.store.serialize_cdr(msg, self.types[topic]))
        self.count[topic] += 1

    def sensors(self, s) -> None:  # noqa: ANN001 - msotq.sim.simulation.SimStep
        m, K = self.msgs, self.topics
        for sample in s.imu:
            self._write(K["imu"], m.imu(sample, self._gyro_var, self._accel_var), s.t_s)
        if s.lidar is not None:
            self._write(K["lidar"], m.pointcloud2(s.lidar), s.t_s)
        if s.rgbd is not None and self.cal.cam_rgbd is not None and self._due("_n_rgbd", self._rgbd_every):
            t = s.rgbd.color.stamp_s
            self._write(K["color"], m.image(t, "cam_rgbd", s.rgbd.color.pixels, "rgb8"), t)
            self._write(K["depth"], m.image(t, "cam_rgbd", s.rgbd.depth.depth_m, "32FC1"), t)
            self._write(K["color_info"], m.camera_info(t, self.cal.cam_rgbd, "cam_rgbd"), t)
        if s.stereo is not None and self.cal.cam_left is not None and self._due("_n_stereo", self._stereo_every):
            t = s.stereo.stamp_s
            self._write(K["left"], m.image(t, "cam_left", s.stereo.left, "mono8"), t)
            self._write(K["right"], m.image(t, "cam_right", s.stereo.right, "mono8"), t)
            self._write(K["left_info"], m.camera_info(t, self.cal.cam_left, "cam_left"), t)
            self._write(K["right_info"], m.camera_info(t, self.cal.cam_left, "cam_right", self._Tx_right), t)

    def _due(self, counter: str, every: int) -> bool:
        n = getattr(self, counter)
        setattr(self, counter, n + 1)
        return n % every == 0

    def odometry(self, t_s: float, pose: PoseEstimate) -> None:
        T = self.T
        P, V3 = pose.T_world_base[:3, 3], T["geometry_msgs/msg/Vector3"]
        q = _quat_xyzw(pose.T_world_base[:3, :3])
        cov = np.asarray(pose.covariance, np.float64).reshape(-1) if np.size(pose.covariance) == 36 else np.zeros(36)
        msg = T["nav_msgs/msg/Odometry"](
            header=self.msgs.header(t_s, "world"), child_frame_id="base",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=float(P[0]), y=float(P[1]), z=float(P[2])),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))),
                covariance=cov),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=V3(*(float(v) for v in pose.velocity_world_mps)),
                                                   angular=V3(x=0.0, y=0.0, z=0.0)),
                covariance=np.zeros(36)))
        self._write(ESTIMATE_TOPICS["odometry"][0], msg, t_s)

    def target(self, t_s: float, target: TargetState) -> None:
        T = self.T
        self._write(ESTIMATE_TOPICS["target_status"][0], T["std_msgs/msg/String"](data=target.status.value), t_s)
        p = target.position_world_m
        if target.status in (TrackStatus.VISIBLE, TrackStatus.PREDICTED) and np.all(np.isfinite(p)):
            msg = T["geometry_msgs/msg/PointStamped"](header=self.msgs.header(t_s, "world"),
                                                      point=T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])))
            self._write(ESTIMATE_TOPICS["target"][0], msg, t_s)

    def planner_mode(self, t_s: float, mode: str) -> None:
        self._write(ESTIMATE_TOPICS["planner_mode"][0], self.T["std_msgs/msg/String"](data=mode), t_s)

    def close(self) -> None:
        if not self.closed:
            self.writer.close()
            self.closed = True


class RerunRunWriter:
    """The run as a rerun recording, streamed to an `.rrd` file (no viewer, no network)."""

    def __init__(self, path: Path, calibration: Calibration, lidar_voxel_m: float, jpeg_quality: int,
                 application_id: str = "msotq_track") -> None:
        try:
            import rerun as rr
        except ImportError as e:  # an optional extra: say which, not a traceback
            raise ConfigError(f"--record: writing {path} needs rerun-sdk; install it with "
                              "pip install 'msotq[viz]'") from e

        self.rr = rr
        self.rec = rr.RecordingStream(application_id, send_properties=False)
        self.rec.save(str(path))
        self.cal = calibration
        self.lidar_voxel_m = lidar_voxel_m
        self.jpeg_quality = jpeg_quality
        self.path = path
        self.logged = {"lidar": 0, "images": 0, "plans": 0, "states": 0}
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._tracks: dict[str, list[np.ndarray]] = {"robot/estimate": [], "robot/truth": [],
                                                     "target/estimate": [], "target/truth": []}
        self.closed = False

    def _time(self, t_s: float) -> None:
        self.rec.set_time("sim_time", duration=float(t_s))

    def lidar(self, t_s: float, points_lidar: np.ndarray, T_world_base: np.ndarray) -> None:
        if len(points_lidar) == 0:
            return
        pts = voxel_downsample(points_lidar, self.lidar_voxel_m) if self.lidar_voxel_m > 0 else points_lidar
        self._time(t_s)
        self.rec.log("world/lidar", self.rr.Points3D(_transform(T_world_base @ self.cal.T_base_lidar, pts),
                                                      radii=0.02, colors=[120, 180, 255]))
        self.logged["lidar"] += 1

    def detections(self, t_s: float, rgb: np.ndarray, dets: list[Detection]) -> None:
        rr = self.rr
        self._time(t_s)
        import cv2

        # OpenCV's encoder is ~10x faster than rerun's own compress() here.
        ok, jpg = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if ok:
            self.rec.log("camera/rgb", rr.EncodedImage(contents=jpg.tobytes(), media_type="image/jpeg"))
        boxes = np.array([d.box_xyxy for d in dets]).reshape(-1, 4)
        self.rec.log("camera/rgb/detections", rr.Boxes2D(array=boxes, array_format=rr.Box2DFormat.XYXY,
                                                          labels=[f"husky {d.score:.2f}" for d in dets],
                                                          colors=[255, 60, 60]))
        self.logged["images"] += 1

    def plan(self, t_s: float, candidates_world: np.ndarray | None, scores_S: np.ndarray | None,
             chosen_xyyaw: np.ndarray, z_m: float) -> None:
        """`candidates_world` (R, C, K, 3) poses, `scores_S` (R, C), `chosen_xyyaw` (K, 3)."""
        rr = self.rr
        self._time(t_s)
        if candidates_world is not None:
            R, C, K, _ = candidates_world.shape
            strips = np.concatenate([candidates_world[..., :2], np.full((R, C, K, 1), z_m)], axis=-1).reshape(R * C, K, 3)
            S = np.zeros(R * C) if scores_S is None else np.asarray(scores_S, np.float64).reshape(-1)
            smax = max(float(S.max()), 1e-9)
            colors = np.where((S > 0)[:, None], np.stack([255 * (1 - S / smax), 255 * S / smax, np.full_like(S, 60)], 1),
                              [[110, 110, 110]]).astype(np.uint8)
            self.rec.log("world/plan/candidates", rr.LineStrips3D(list(strips), colors=colors, radii=0.005))
        else:
            self.rec.log("world/plan/candidates", rr.Clear(recursive=False))
        chosen = np.column_stack([chosen_xyyaw[:, :2], np.full(len(chosen_xyyaw), z_m)])
        self.rec.log("world/plan/chosen", rr.LineStrips3D([chosen], colors=[40, 220, 40], radii=0.02))
        self.logged["plans"] += 1

    def state(self, t_s: float, T_world_base_est: np.ndarray | None, T_world_base_truth: np.ndarray | None,
              target_est: np.ndarray | None, target_truth: np.ndarray | None) -> None:
        """Positions in the fused frame; the truths already mapped into it by the caller."""
        rr = self.rr
        self._time(t_s)
        colors = {"robot/estimate": [255, 160, 0], "robot/truth": [40, 40, 40],
                  "target/estimate": [220, 40, 220], "target/truth": [90, 90, 90]}
        if T_world_base_est is not None:
            self.rec.log("world/robot/estimate/base", rr.Transform3D(translation=T_world_base_est[:3, 3],
                                                                     mat3x3=T_world_base_est[:3, :3]))
        for name, p in (("robot/estimate", None if T_world_base_est is None else T_world_base_est[:3, 3]),
                        ("robot/truth", None if T_world_base_truth is None else T_world_base_truth[:3, 3]),
                        ("target/estimate", target_est), ("target/truth", target_truth)):
            if p is None or not np.all(np.isfinite(p)):
                continue
            self._tracks[name].append(np.array(p, np.float64))
            self.rec.log(f"world/{name}", rr.Points3D([p], radii=0.08, colors=[colors[name]]))
        self.logged["states"] += 1

    def close(self) -> None:
        if self.closed:
            return
        rr = self.rr
        for name, pts in self._tracks.items():
            if len(pts) >= 2:
                self.rec.log(f"world/trajectories/{name.replace('/', '_')}",
                             rr.LineStrips3D([np.stack(pts)], radii=0.02), static=True)
        self.rec.flush()
        self.rec.disconnect()
        self.closed = True


class RunRecorder:
    """Mission hook for `--record`: feeds both writers; `close()` finishes the files (also
    after Ctrl-C). The mission calls it only when recording, so a run without it pays nothing."""

    def __init__(self, out_dir: Path, cfg: MsotqConfig, calibration: Calibration) -> None:
        rc = cfg.mission.record
        out = Path(out_dir)
        bag_path = out / BAG_DIR
        if bag_path.exists():
            raise InputError(f"{bag_path}: a bag exists already; choose a new --out folder")
        calibration.save_yaml(out / "calibration.yaml")
        self.files = {"bag": bag_path, RRD_FILE: out / RRD_FILE, "calibration.yaml": out / "calibration.yaml"}
        self.bag = McapRunWriter(bag_path, cfg, calibration, rc.bag_camera_rate_hz)
        self.rerun = RerunRunWriter(out / RRD_FILE, calibration, rc.rerun_lidar_voxel_m, rc.rerun_jpeg_quality)
        self._T_est_sim: np.ndarray | None = None  # display only: truth mapped into the fused frame
        self._plan_z_m = -cfg.locomotion.gait.body_height_m  # the floor in the fused frame

    def sensors(self, s, pose: PoseEstimate | None) -> None:  # noqa: ANN001 - SimStep
        self.bag.sensors(s)
        if s.lidar is not None and pose is not None:
            self.rerun.lidar(s.t_s, s.lidar.points_m, pose.T_world_base)

    def detections(self, t_s: float, rgb: np.ndarray, dets: list[Detection]) -> None:
        self.rerun.detections(t_s, rgb, dets)

    def plan(self, t_s: float, plan, library, x_xyyaw: np.ndarray) -> None:  # noqa: ANN001 - PlanResult, PeacockLibrary
        self.bag.planner_mode(t_s, plan.mode.value)
        cands, S = None, None
        if plan.scores is not None:
            K = library.poses_body.shape[2]
            keep = np.unique(np.r_[np.arange(0, K, _CANDIDATE_SAMPLE_STRIDE), K - 1])
            cands = to_world(library.poses_body[:, :, keep], x_xyyaw)
            S = plan.scores.S
        self.rerun.plan(t_s, cands, S, plan.reference.poses_xyyaw, self._plan_z_m)

    def state(self, t_s: float, pose: PoseEstimate | None, target: TargetState | None, gt) -> None:  # noqa: ANN001
        if pose is not None and pose.valid:
            self.bag.odometry(t_s, pose)
            if self._T_est_sim is None:
                self._T_est_sim = pose.T_world_base @ np.linalg.inv(gt.T_world_base)
        if target is not None:
            self.bag.target(t_s, target)
        M = self._T_est_sim
        truth = None if M is None else M @ gt.T_world_base
        tgt_truth = None if M is None else _transform(M, gt.T_world_target[:3, 3][None])[0]
        tgt_est = None
        if target is not None and target.status in (TrackStatus.VISIBLE, TrackStatus.PREDICTED):
            tgt_est = target.position_world_m
        self.rerun.state(t_s, pose.T_world_base if pose is not None and pose.valid else None, truth, tgt_est, tgt_truth)

    def close(self) -> dict[str, Path]:
        try:
            self.bag.close()
        finally:
            self.rerun.close()
        return self.files

    def summary(self) -> dict:
        return {"bag_messages": {k: v for k, v in self.bag.count.items() if v}, "rerun": dict(self.rerun.logged)}
