"""Write small ROS 1 / ROS 2 (sqlite3, MCAP) bags with rosbags, for the loader tests.

A synthetic sweep: points on a sphere of known radius, each with a per-point time written
in the requested field name, dtype, unit and reference (relative or absolute).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

SWEEP_S = 0.1
N_POINTS = 64


@dataclass
class BagSpec:
    fmt: str = "ros2_mcap"  # ros1 | ros2_sqlite3 | ros2_mcap
    time_field: str | None = "t"
    time_dtype: str = "f4"  # f4 f8 u4 (PointField has no 64-bit integer type)
    time_unit_s: float = 1.0
    time_absolute: bool = False
    t0_s: float = 1000.0
    header_at_end: bool = False  # velodyne_pointcloud: header = last packet, offsets negative
    n_scans: int = 5
    imu_rate_hz: float = 200.0
    imu: bool = True
    stereo: bool = False
    rgbd: bool = False
    tf_static: bool = False
    nan_points: int = 0
    backwards_scan: bool = False  # one scan stamped before its predecessor
    imu_gap_s: float = 0.0  # a hole in the IMU stream in the middle
    accel_in_g: bool = False  # Livox's built-in IMU reports specific force in g
    extra: dict = field(default_factory=dict)


def sweep_points(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Points of scan k and their offsets from the sweep start (0 .. SWEEP_S)."""
    rng = np.random.default_rng(k)
    v = rng.normal(size=(N_POINTS, 3))
    pts = 5.0 * v / np.linalg.norm(v, axis=1, keepdims=True)
    offs = np.linspace(0.0, SWEEP_S * (N_POINTS - 1) / N_POINTS, N_POINTS)
    return pts.astype(np.float32), offs


def _store(fmt: str):
    from rosbags.typesys import Stores, get_typestore

    from rosbags.typesys import get_types_from_msg

    ts = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in ts.types:  # the noetic store lacks tf2_msgs
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    return ts


def _header(ts, stamp_s: float, frame: str, fmt: str):
    T = ts.types
    sec = int(np.floor(stamp_s))
    stamp = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((stamp_s - sec) * 1e9)))
    if fmt == "ros1":
        return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)


def cloud_msg(ts, spec: BagSpec, k: int, header_s: float, pts: np.ndarray, offs: np.ndarray):
    T = ts.types
    PF = T["sensor_msgs/msg/PointField"]
    codes = {"f4": 7, "f8": 8, "u4": 6}
    names = [("x", "<f4", 7), ("y", "<f4", 7), ("z", "<f4", 7), ("intensity", "<f4", 7)]
    if spec.time_field is not None:
        names.append((spec.time_field, "<" + spec.time_dtype, codes[spec.time_dtype]))
    names.append(("ring", "<u2", 4))
    dt = np.dtype([(n, d) for n, d, _ in names])
    rec = np.zeros(pts.shape[0], dtype=dt)
    rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    rec["intensity"] = np.arange(pts.shape[0])
    rec["ring"] = np.arange(pts.shape[0]) % 16
    if spec.time_field is not None:
        rel = offs - SWEEP_S if spec.header_at_end else offs
        t = (rel + (header_s if spec.time_absolute else 0.0)) / spec.time_unit_s
        rec[spec.time_field] = np.round(t) if spec.time_dtype.startswith("u") else t
    fields = [PF(name=n, offset=dt.fields[n][1], datatype=code, count=1) for n, _, code in names]
    return T["sensor_msgs/msg/PointCloud2"](
        header=_header(ts, header_s, "lidar", spec.fmt), height=1, width=pts.shape[0], fields=fields,
        is_bigendian=False, point_step=dt.itemsize, row_step=dt.itemsize * pts.shape[0],
        data=np.frombuffer(rec.tobytes(), dtype=np.uint8), is_dense=False)


_PF_CODES = {"i1": 1, "u1": 2, "i2": 3, "u2": 4, "i4": 5, "u4": 6, "f4": 7, "f8": 8}


def layout_cloud_msg(ts, fmt: str, header_s: float, fields: list[tuple[str, str, int]], point_step: int,
                     values: dict[str, np.ndarray]):
    """A PointCloud2 with a driver's exact field layout: (name, dtype, byte offset) and point_step."""
    T = ts.types
    n = len(next(iter(values.values())))
    dt = np.dtype({"names": [f[0] for f in fields], "formats": [f[1] for f in fields],
                   "offsets": [f[2] for f in fields], "itemsize": point_step})
    rec = np.zeros(n, dtype=dt)
    for name, v in values.items():
        rec[name] = v
    PF = T["sensor_msgs/msg/PointField"]
    pfs = [PF(name=name, offset=off, datatype=_PF_CODES[np.dtype(d).str[1:]], count=1) for name, d, off in fields]
    return T["sensor_msgs/msg/PointCloud2"](
        header=_header(ts, header_s, "lidar", fmt), height=1, width=n, fields=pfs, is_bigendian=False,
        point_step=point_step, row_step=point_step * n, data=np.frombuffer(rec.tobytes(), dtype=np.uint8),
        is_dense=True)


def write_clouds(path: Path, fmt: str, clouds: list[tuple[float, object]]) -> Path:
    """A bag of (log time s, PointCloud2) on /points."""
    _write(path, fmt, _store(fmt), [("/points", "sensor_msgs/msg/PointCloud2", t, m) for t, m in clouds])
    return path


def imu_msg(ts, stamp_s: float, fmt: str, accel_scale: float = 1.0):
    T = ts.types
    V = T["geometry_msgs/msg/Vector3"]
    Q = T["geometry_msgs/msg/Quaternion"]
    return T["sensor_msgs/msg/Imu"](
        header=_header(ts, stamp_s, "imu", fmt), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=np.zeros(9), angular_velocity=V(x=0.01, y=-0.02, z=0.3),
        angular_velocity_covariance=np.zeros(9), linear_acceleration=V(x=0.1 * accel_scale, y=0.0, z=9.81 * accel_scale),
        linear_acceleration_covariance=np.zeros(9))


def image_msg(ts, stamp_s: float, frame: str, fmt: str, pixels: np.ndarray, encoding: str):
    T = ts.types
    h, w = pixels.shape[:2]
    row = pixels.reshape(h, -1).view(np.uint8).shape[1]
    return T["sensor_msgs/msg/Image"](header=_header(ts, stamp_s, frame, fmt), height=h, width=w,
                                      encoding=encoding, is_bigendian=0, step=row,
                                      data=np.ascontiguousarray(pixels).view(np.uint8).reshape(-1))


def info_msg(ts, stamp_s: float, frame: str, fmt: str, w: int, h: int, fx: float, tx: float = 0.0):
    T = ts.types
    K = np.array([fx, 0, w / 2, 0, fx, h / 2, 0, 0, 1.0])
    P = np.array([fx, 0, w / 2, -fx * tx, 0, fx, h / 2, 0, 0, 0, 1.0, 0])
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    kw = dict(header=_header(ts, stamp_s, frame, fmt), height=h, width=w, distortion_model="plumb_bob",
              binning_x=0, binning_y=0, roi=roi)
    if fmt == "ros1":
        kw.update(D=np.zeros(5), K=K, R=np.eye(3).reshape(-1), P=P)
    else:
        kw.update(d=np.zeros(5), k=K, r=np.eye(3).reshape(-1), p=P)
    return T["sensor_msgs/msg/CameraInfo"](**kw)


def tf_static_msg(ts, fmt: str, T_base_lidar: np.ndarray):
    from scipy.spatial.transform import Rotation

    T = ts.types
    x, y, z, w = Rotation.from_matrix(T_base_lidar[:3, :3]).as_quat()
    tr = T["geometry_msgs/msg/Transform"](
        translation=T["geometry_msgs/msg/Vector3"](x=float(T_base_lidar[0, 3]), y=float(T_base_lidar[1, 3]),
                                                   z=float(T_base_lidar[2, 3])),
        rotation=T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w))
    ident = T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                             rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
    TS = T["geometry_msgs/msg/TransformStamped"]
    return T["tf2_msgs/msg/TFMessage"](transforms=[
        TS(header=_header(ts, 0.0, "base_link", fmt), child_frame_id="lidar", transform=tr),
        TS(header=_header(ts, 0.0, "base_link", fmt), child_frame_id="imu", transform=ident)])


T_BASE_LIDAR = np.array([[0.0, -1.0, 0.0, 0.2], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.15], [0, 0, 0, 1.0]])
STEREO_W, STEREO_H, STEREO_FX, STEREO_BASELINE_M = 32, 24, 20.0, 0.1


def write_bag(path: Path, spec: BagSpec) -> Path:
    """Write the bag described by `spec` at `path` (a .bag file for ROS 1, else a folder)."""
    ts = _store(spec.fmt)
    msgs: list[tuple[str, str, float, object]] = []  # topic, type, log time, message
    header_times = [spec.t0_s + k * SWEEP_S for k in range(spec.n_scans)]
    if spec.backwards_scan and spec.n_scans >= 3:
        header_times[2] = header_times[1] - 0.05
    for k, h in enumerate(header_times):
        pts, offs = sweep_points(k)
        if spec.nan_points:
            pts = pts.copy()
            pts[: spec.nan_points, k % 3] = np.nan if k % 2 == 0 else np.inf
        header_s = h + SWEEP_S if spec.header_at_end else h
        msgs.append(("/lidar/points", "sensor_msgs/msg/PointCloud2", spec.t0_s + (k + 1) * SWEEP_S,
                     cloud_msg(ts, spec, k, header_s, pts, offs)))
    if spec.imu:
        t_end = spec.t0_s + spec.n_scans * SWEEP_S
        stamps = np.arange(spec.t0_s, t_end, 1.0 / spec.imu_rate_hz)
        if spec.imu_gap_s > 0:
            mid = spec.t0_s + 0.5 * (t_end - spec.t0_s)
            stamps = stamps[(stamps < mid) | (stamps >= mid + spec.imu_gap_s)]
        for t in stamps:
            msgs.append(("/imu/data", "sensor_msgs/msg/Imu", t,
                         imu_msg(ts, float(t), spec.fmt, 1 / 9.80665 if spec.accel_in_g else 1.0)))
    if spec.stereo or spec.rgbd:
        for k in range(spec.n_scans):
            t = spec.t0_s + k * SWEEP_S + 0.033
            grey = ((np.arange(STEREO_W * STEREO_H).reshape(STEREO_H, STEREO_W) + k) % 251).astype(np.uint8)
            if spec.stereo:
                msgs.append(("/stereo/left/image_raw", "sensor_msgs/msg/Image", t,
                             image_msg(ts, t, "cam_left", spec.fmt, grey, "mono8")))
                msgs.append(("/stereo/right/image_raw", "sensor_msgs/msg/Image", t + 1e-4,
                             image_msg(ts, t, "cam_right", spec.fmt, np.roll(grey, -2, axis=1), "mono8")))
                msgs.append(("/stereo/left/camera_info", "sensor_msgs/msg/CameraInfo", t,
                             info_msg(ts, t, "cam_left", spec.fmt, STEREO_W, STEREO_H, STEREO_FX)))
                msgs.append(("/stereo/right/camera_info", "sensor_msgs/msg/CameraInfo", t,
                             info_msg(ts, t, "cam_right", spec.fmt, STEREO_W, STEREO_H, STEREO_FX,
                                      STEREO_BASELINE_M)))
            if spec.rgbd:
                rgb = np.stack([grey, grey // 2, 255 - grey], axis=2)
                depth = np.full((STEREO_H, STEREO_W), 2.5, np.float32)
                depth[0, 0] = np.nan
                msgs.append(("/camera/color/image_raw", "sensor_msgs/msg/Image", t,
                             image_msg(ts, t, "cam_rgbd", spec.fmt, rgb, "rgb8")))
                msgs.append(("/camera/depth/image_raw", "sensor_msgs/msg/Image", t,
                             image_msg(ts, t, "cam_rgbd", spec.fmt, depth, "32FC1")))
                msgs.append(("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", t,
                             info_msg(ts, t, "cam_rgbd", spec.fmt, STEREO_W, STEREO_H, STEREO_FX)))
    if spec.tf_static:
        msgs.append(("/tf_static", "tf2_msgs/msg/TFMessage", spec.t0_s, tf_static_msg(ts, spec.fmt, T_BASE_LIDAR)))
    msgs.sort(key=lambda m: m[2])
    _write(path, spec.fmt, ts, msgs)
    return path


def _write(path: Path, fmt: str, ts, msgs) -> None:
    topics: dict[str, str] = {}
    for topic, typ, _, _ in msgs:
        topics.setdefault(topic, typ)
    if fmt == "ros1":
        from rosbags.rosbag1 import Writer

        with Writer(path) as w:
            conns = {t: w.add_connection(t, typ, typestore=ts) for t, typ in topics.items()}
            for topic, typ, t, msg in msgs:
                w.write(conns[topic], int(round(t * 1e9)), ts.serialize_ros1(msg, typ))
        return
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.MCAP if fmt == "ros2_mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conns = {t: w.add_connection(t, typ, typestore=ts) for t, typ in topics.items()}
        for topic, typ, t, msg in msgs:
            w.write(conns[topic], int(round(t * 1e9)), ts.serialize_cdr(msg, typ))
