"""Recording a simulated run: a ROS 2 bag (MCAP, written with `rosbags`), ground-truth TUM files,
the calibration and a summary; the topics and their conventions are in docs/reference/sim.md.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pybullet as pb

from msotq.calibration import Calibration
from msotq.config import MsotqConfig, save_config
from msotq.errors import InputError, SimError
from msotq.sim.simulation import ALL_SENSORS, BaseMotion, Simulation
from msotq.types import CameraInfo, ImuSample, LidarScan

TOPICS = {
    "lidar": "/lidar/points",
    "imu": "/imu/data",
    "color": "/camera/color/image_raw",
    "depth": "/camera/depth/image_raw",
    "color_info": "/camera/color/camera_info",
    "left": "/stereo/left/image_raw",
    "right": "/stereo/right/image_raw",
    "left_info": "/stereo/left/camera_info",
    "right_info": "/stereo/right/camera_info",
    "tf_static": "/tf_static",
}
GT_FILES = ("base", "imu", "lidar", "cam_left", "cam_rgbd", "target")
TARGET_VISIBLE_MIN_PX = 30  # target pixels in a frame for it to count as visible


def to_ns(t_s: float) -> int:
    return int(round(t_s * 1e9))


class RosMessages:
    """Builds standard ROS 2 messages (rosbags dataclasses) from msotq types."""

    def __init__(self) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.store = get_typestore(Stores.ROS2_HUMBLE)
        self.T = self.store.types

    def header(self, t_s: float, frame_id: str) -> object:
        ns = to_ns(t_s)
        stamp = self.T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def pointcloud2(self, scan: LidarScan) -> object:
        PF = self.T["sensor_msgs/msg/PointField"]
        dtype = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("t", "<f4"), ("ring", "<u2")])
        arr = np.empty(len(scan), dtype)
        arr["x"], arr["y"], arr["z"] = scan.points_m[:, 0], scan.points_m[:, 1], scan.points_m[:, 2]
        arr["intensity"] = scan.intensity
        arr["t"] = scan.time_offset_s
        arr["ring"] = scan.ring
        fields = [PF(name=n, offset=dtype.fields[n][1], datatype=PF.UINT16 if n == "ring" else PF.FLOAT32, count=1)
                  for n in dtype.names]
        return self.T["sensor_msgs/msg/PointCloud2"](
            header=self.header(scan.stamp_s, scan.frame_id), height=1, width=len(scan), fields=fields,
            is_bigendian=False, point_step=dtype.itemsize, row_step=dtype.itemsize * len(scan),
            data=arr.view(np.uint8).reshape(-1), is_dense=True)

    def imu(self, s: ImuSample, gyro_var: float, accel_var: float) -> object:
        V3 = self.T["geometry_msgs/msg/Vector3"]
        Q = self.T["geometry_msgs/msg/Quaternion"]
        orient_cov = np.zeros(9)
        orient_cov[0] = -1.0  # REP 145: no orientation estimate
        return self.T["sensor_msgs/msg/Imu"](
            header=self.header(s.stamp_s, "imu"), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=orient_cov,
            angular_velocity=V3(x=float(s.gyro_radps[0]), y=float(s.gyro_radps[1]), z=float(s.gyro_radps[2])),
            angular_velocity_covariance=np.diag([gyro_var] * 3).reshape(-1),
            linear_acceleration=V3(x=float(s.accel_mps2[0]), y=float(s.accel_mps2[1]), z=float(s.accel_mps2[2])),
            linear_acceleration_covariance=np.diag([accel_var] * 3).reshape(-1))

    def image(self, t_s: float, frame_id: str, pixels: np.ndarray, encoding: str) -> object:
        a = np.ascontiguousarray(pixels)
        h, w = a.shape[:2]
        return self.T["sensor_msgs/msg/Image"](
            header=self.header(t_s, frame_id), height=h, width=w, encoding=encoding, is_bigendian=0,
            step=a.strides[0], data=a.view(np.uint8).reshape(-1))

    def camera_info(self, t_s: float, info: CameraInfo, frame_id: str, Tx: float = 0.0) -> object:
        K = info.K
        P = np.array([K[0, 0], 0.0, K[0, 2], Tx, 0.0, K[1, 1], K[1, 2], 0.0, 0.0, 0.0, 1.0, 0.0])
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        return self.T["sensor_msgs/msg/CameraInfo"](
            header=self.header(t_s, frame_id), height=info.height, width=info.width, distortion_model="plumb_bob",
            d=np.asarray(info.distortion, np.float64), k=K.reshape(-1).astype(np.float64),
            r=np.eye(3).reshape(-1), p=P, binning_x=0, binning_y=0, roi=roi)

    def tf_static(self, cal: Calibration) -> object:
        from scipy.spatial.transform import Rotation

        TS = self.T["geometry_msgs/msg/TransformStamped"]
        out = []
        for child in ("imu", "lidar", "cam_left", "cam_right", "cam_rgbd"):
            T = getattr(cal, f"T_base_{child}")
            q = Rotation.from_matrix(T[:3, :3]).as_quat()
            tr = self.T["geometry_msgs/msg/Transform"](
                translation=self.T["geometry_msgs/msg/Vector3"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
                rotation=self.T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))
            out.append(TS(header=self.header(0.0, "base"), child_frame_id=child, transform=tr))
        return self.T["tf2_msgs/msg/TFMessage"](transforms=out)


_MSGTYPES = {
    "lidar": "sensor_msgs/msg/PointCloud2", "imu": "sensor_msgs/msg/Imu", "color": "sensor_msgs/msg/Image",
    "depth": "sensor_msgs/msg/Image", "color_info": "sensor_msgs/msg/CameraInfo", "left": "sensor_msgs/msg/Image",
    "right": "sensor_msgs/msg/Image", "left_info": "sensor_msgs/msg/CameraInfo",
    "right_info": "sensor_msgs/msg/CameraInfo", "tf_static": "tf2_msgs/msg/TFMessage",
}


class BagWriter:
    """A ROS 2 MCAP bag of the standard topics; counts and first/last stamps per topic."""

    def __init__(self, path: Path) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.msgs = RosMessages()
        self.writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
        self.conns = {k: self.writer.add_connection(TOPICS[k], _MSGTYPES[k], typestore=self.msgs.store)
                      for k in TOPICS}
        self.count = {TOPICS[k]: 0 for k in TOPICS}
        self.stamps: dict[str, list[float]] = {TOPICS[k]: [] for k in TOPICS}
        self.closed = False

    def write(self, key: str, msg: object, stamp_s: float, log_time_s: float) -> None:
        topic = TOPICS[key]
        data = self.msgs.store.serialize_cdr(msg, _MSGTYPES[key])
        self.writer.write(self.conns[key], to_ns(log_time_s), data)
        self.count[topic] += 1
        self.stamps[topic].append(stamp_s)

    def close(self) -> None:
        if not self.closed:
            self.writer.close()
            self.closed = True


def write_tum(path: Path, t_s: np.ndarray, T_world_x: np.ndarray) -> None:
    """TUM trajectory `t x y z qx qy qz qw` (evo's format)."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(T_world_x[:, :3, :3]).as_quat() if len(t_s) else np.zeros((0, 4))
    data = np.column_stack([t_s, T_world_x[:, :3, 3], q]) if len(t_s) else np.zeros((0, 8))
    np.savetxt(path, data, fmt=["%.6f"] + ["%.6f"] * 3 + ["%.9f"] * 4)


@dataclass
class RecordSummary:
    out_dir: str
    scenario: str
    seed: int
    duration_s: float
    recorded_s: float
    wall_s: float
    interrupted: bool
    topics: dict[str, dict[str, float]] = field(default_factory=dict)  # count, rate_hz, expected_hz
    a1_path_length_m: float = 0.0
    target_path_length_m: float = 0.0
    target_visible_fraction: float = 0.0
    mean_target_distance_m: float = 0.0
    lidar_points_per_scan: float = 0.0
    a1_motion: str = "kinematic"  # walking: the trot under its path follower; kinematic: the base set each tick
    collisions: int = 0  # contacts of the A1 with walls or blocks begun (ground truth, evaluation)
    falls: int = 0  # fall events of the locomotion layer (walking only)
    motion_eval: dict[str, float] = field(default_factory=dict)  # follower vs ground truth (evaluation)

    def to_text(self) -> str:
        lines = [f"recording: {self.out_dir}/bag  ({self.scenario}, seed {self.seed})",
                 f"simulated {self.recorded_s:.2f} s of {self.duration_s:.2f} s in {self.wall_s:.1f} s wall "
                 f"({self.wall_s / max(self.recorded_s, 1e-9):.2f} s per simulated s)"
                 + ("  [INTERRUPTED]" if self.interrupted else ""),
                 f"{'topic':<28}{'count':>8}{'rate Hz':>10}{'expected':>10}"]
        for topic, d in self.topics.items():
            lines.append(f"{topic:<28}{int(d['count']):>8}{d['rate_hz']:>10.2f}{d['expected_hz']:>10.2f}")
        lines += [f"A1 path length {self.a1_path_length_m:.2f} m, target path {self.target_path_length_m:.2f} m",
                  f"target visible in {100 * self.target_visible_fraction:.1f} % of colour frames, "
                  f"mean distance {self.mean_target_distance_m:.2f} m",
                  f"LiDAR points per scan {self.lidar_points_per_scan:.0f}",
                  f"A1 motion {self.a1_motion}: {self.falls} falls, {self.collisions} collisions"]
        ev = self.motion_eval
        if "cross_track_rms_m" in ev:
            lines.append(f"cross-track error to the route {ev['cross_track_rms_m']:.3f} m RMS, "
                         f"{ev['cross_track_max_m']:.3f} m max (ground truth)")
        if "drift_final_m" in ev:
            lines.append(f"dead-reckoning drift {ev['drift_final_m']:.3f} m at the end "
                         f"({ev['drift_final_percent_of_path']:.2f} % of path), {ev['drift_max_m']:.3f} m max")
        return "\n".join(lines)

    def save(self, path: Path) -> None:
        path.write_text(json.dumps(asdict(self), indent=2))


def measured_rate_hz(stamps: list[float]) -> float:
    if len(stamps) < 2:
        return 0.0
    return (len(stamps) - 1) / (stamps[-1] - stamps[0])


def path_length_m(xy: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()) if len(xy) > 1 else 0.0


def record_run(cfg: MsotqConfig, seed: int, duration_s: float, out_dir: str | Path, progress: bool = True,
               base_motion: BaseMotion | None = None, sensors: frozenset[str] | None = None) -> RecordSummary:
    """Simulate `duration_s` of `sensors` (None: all) with the A1 moved by `base_motion` (None: kinematic)
    and write the bag, ground truth, calibration and summary to `out_dir`, also when interrupted."""
    out = Path(out_dir)
    bag_path = out / "bag"
    if bag_path.exists():
        raise InputError(f"{bag_path}: a bag exists already; choose a new --out folder")
    if base_motion is None and cfg.sim.a1_motion.mode == "walking":
        raise InputError("sim.a1_motion.mode = walking: pass the walking A1 as base_motion "
                         "(msotq.locomotion.walking.make_base_motion)")
    motion_name = "kinematic" if base_motion is None else str(getattr(base_motion, "name", type(base_motion).__name__))
    out.mkdir(parents=True, exist_ok=True)
    save_config(cfg, out)
    c = cfg.sim
    wall0 = time.perf_counter()

    sim = Simulation(cfg, seed, horizon_s=duration_s + 1.0, base_motion=base_motion,
                     sensors=ALL_SENSORS if sensors is None else sensors)
    cal = sim.calibration
    cal.save_yaml(out / "calibration.yaml")
    bag = BagWriter(bag_path)
    m = bag.msgs
    gyro_var = (c.imu.gyro_noise_density**2) * c.imu.rate_hz
    accel_var = (c.imu.accel_noise_density**2) * c.imu.rate_hz
    assert cal.cam_rgbd is not None and cal.cam_left is not None
    Tx_right = -cal.cam_left.fx * cal.stereo_baseline_m
    n_ticks = int(round(duration_s * c.physics_rate_hz))
    gt_t = np.zeros(n_ticks)
    gt = {k: np.zeros((n_ticks, 4, 4)) for k in GT_FILES}
    n_done = 0
    visible = frames = 0
    scan_points: list[int] = []
    obstacles = frozenset(sim.bodies.wall_ids + sim.bodies.block_ids)
    collisions = 0
    touching = False
    interrupted = False
    bar = _progress(progress, duration_s)
    try:
        bag.write("tf_static", m.tf_static(cal), 0.0, 0.0)
        for n in range(n_ticks):
            s = sim.step()
            gt_t[n] = s.t_s
            g = s.gt
            gt["base"][n], gt["imu"][n], gt["lidar"][n] = g.T_world_base, g.T_world_imu, g.T_world_lidar
            gt["cam_left"][n], gt["cam_rgbd"][n], gt["target"][n] = g.T_world_cam_left, g.T_world_cam_rgbd, g.T_world_target
            n_done = n + 1
            if n % 5 == 0:  # 100 Hz: a contact lasts far longer than that
                hit = in_contact(sim, obstacles)
                collisions += int(hit and not touching)
                touching = hit
            for sample in s.imu:
                bag.write("imu", m.imu(sample, gyro_var, accel_var), sample.stamp_s, s.t_s)
            if s.lidar is not None:
                bag.write("lidar", m.pointcloud2(s.lidar), s.lidar.stamp_s, s.t_s)
                scan_points.append(len(s.lidar))
            if s.rgbd is not None:
                f = s.rgbd
                t = f.color.stamp_s
                bag.write("color", m.image(t, "cam_rgbd", f.color.pixels, "rgb8"), t, t)
                bag.write("depth", m.image(t, "cam_rgbd", f.depth.depth_m, "32FC1"), t, t)
                bag.write("color_info", m.camera_info(t, cal.cam_rgbd, "cam_rgbd"), t, t)
                frames += 1
                visible += int(np.count_nonzero(f.gt_segmentation == sim.husky.body_id) >= TARGET_VISIBLE_MIN_PX)
            if s.stereo is not None:
                t = s.stereo.stamp_s
                bag.write("left", m.image(t, "cam_left", s.stereo.left, "mono8"), t, t)
                bag.write("right", m.image(t, "cam_right", s.stereo.right, "mono8"), t, t)
                bag.write("left_info", m.camera_info(t, cal.cam_left, "cam_left"), t, t)
                bag.write("right_info", m.camera_info(t, cal.cam_left, "cam_right", Tx_right), t, t)
            if bar is not None and n % 50 == 0:
                bar[0].update(bar[1], completed=s.t_s)
    except KeyboardInterrupt:
        interrupted = True
        raise
    except Exception as e:
        interrupted = True
        if isinstance(e, (SimError, InputError)):
            raise
        raise SimError(f"simulation failed at t = {n_done / c.physics_rate_hz:.3f} s: {e}") from e
    finally:
        if bar is not None:
            bar[0].stop()
        bag.close()
        for k in GT_FILES:
            write_tum(out / f"gt_{k}.tum", gt_t[:n_done], gt[k][:n_done])
        expected = {"/lidar/points": c.lidar.rate_hz, "/imu/data": c.imu.rate_hz}
        for k in ("color", "depth", "color_info"):
            expected[TOPICS[k]] = c.rgbd.rate_hz
        for k in ("left", "right", "left_info", "right_info"):
            expected[TOPICS[k]] = c.stereo.rate_hz
        topics = {t: {"count": float(bag.count[t]), "rate_hz": measured_rate_hz(bag.stamps[t]),
                      "expected_hz": float(expected.get(t, 0.0))} for t in bag.count}
        base_xy = gt["base"][:n_done:max(1, int(c.physics_rate_hz // 10)), :2, 3]
        target_xy = gt["target"][:n_done:max(1, int(c.physics_rate_hz // 10)), :2, 3]
        dist = np.linalg.norm(gt["target"][:n_done, :2, 3] - gt["base"][:n_done, :2, 3], axis=1)
        summary = RecordSummary(
            str(out), c.world.scenario, seed, duration_s, n_done / c.physics_rate_hz,
            time.perf_counter() - wall0, interrupted, topics, path_length_m(base_xy), path_length_m(target_xy),
            visible / frames if frames else 0.0, float(dist.mean()) if n_done else 0.0,
            float(np.mean(scan_points)) if scan_points else 0.0)
        summary.a1_motion, summary.collisions = motion_name, collisions
        evaluate = getattr(sim.base_motion, "evaluation", None)
        if evaluate is not None:
            summary.motion_eval = evaluate(gt_t[:n_done], gt["base"][:n_done])
            summary.falls = int(summary.motion_eval.get("falls", 0))
            t_est, T_est = sim.base_motion.estimated_tum()  # type: ignore[attr-defined]
            write_tum(out / "a1_leg_odometry.tum", t_est, T_est)
        summary.save(out / "summary.json")
        sim.close()
    return summary


def in_contact(sim: Simulation, body_ids: frozenset[int]) -> bool:
    """Whether the A1 touches any of `body_ids` now (simulator contacts: evaluation only)."""
    contacts = pb.getContactPoints(bodyA=sim.a1.body_id, physicsClientId=sim.client)
    return any(c[2] in body_ids for c in contacts)


def _progress(enabled: bool, duration_s: float) -> tuple[object, object] | None:
    if not enabled:
        return None
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    p = Progress(TextColumn("simulating"), BarColumn(), TextColumn("{task.completed:.1f}/{task.total:.1f} s"),
                 TimeElapsedColumn(), TimeRemainingColumn(), transient=True)
    p.start()
    return p, p.add_task("sim", total=duration_s)
