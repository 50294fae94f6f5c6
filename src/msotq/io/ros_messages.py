"""ROS message decoding at the edge: stamps to float seconds, PointCloud2 records and their
per-point time encoding, Image pixels, CameraInfo and the TF tree."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from msotq.errors import DataError
from msotq.io.base import finite_points
from msotq.io.point_time import NO_TIME, TimeEncoding, absolute_times_s, encoding_from_times, time_field_of
from msotq.types import CameraInfo, LidarScan

_POINTFIELD_DTYPES = {1: np.int8, 2: np.uint8, 3: np.int16, 4: np.uint16, 5: np.int32, 6: np.uint32,
                      7: np.float32, 8: np.float64}


def stamp_to_s(stamp: object) -> float:
    """builtin_interfaces/Time (sec, nanosec) or ROS 1 time to float seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)  # type: ignore[attr-defined]


def cloud_array(msg: object, where: str) -> np.ndarray:
    """The PointCloud2's points as a structured array (one record per point, padding kept out)."""
    fields = msg.fields  # type: ignore[attr-defined]
    names, formats, offsets = [], [], []
    endian = ">" if msg.is_bigendian else "<"  # type: ignore[attr-defined]
    for f in fields:
        base = _POINTFIELD_DTYPES.get(int(f.datatype))
        if base is None:
            raise DataError(f"{where}: PointCloud2 field '{f.name}': unknown datatype {f.datatype}")
        if f.name in names or not f.name:
            continue
        dt = np.dtype(base).newbyteorder(endian)
        names.append(f.name)
        formats.append((dt, (int(f.count),)) if int(f.count) > 1 else dt)
        offsets.append(int(f.offset))
    step = int(msg.point_step)  # type: ignore[attr-defined]
    n = int(msg.width) * int(msg.height)  # type: ignore[attr-defined]
    try:
        dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": step})
    except ValueError as e:
        raise DataError(f"{where}: PointCloud2 fields do not fit point_step {step} ({e})") from e
    data = np.asarray(msg.data, dtype=np.uint8)  # type: ignore[attr-defined]
    row_step = int(msg.row_step)  # type: ignore[attr-defined]
    h, w = int(msg.height), int(msg.width)  # type: ignore[attr-defined]
    if h > 1 and row_step != w * step:
        if data.shape[0] < h * row_step:
            raise DataError(f"{where}: PointCloud2 data shorter than height x row_step")
        data = data[: h * row_step].reshape(h, row_step)[:, : w * step].reshape(-1)
    if data.shape[0] < n * step:
        raise DataError(f"{where}: PointCloud2 data has {data.shape[0]} bytes, expected {n * step}")
    return np.frombuffer(np.ascontiguousarray(data[: n * step]), dtype=dtype, count=n)


def detect_time_encoding(rec: np.ndarray, header_s: float, *, time_field: str | None = None,
                         time_unit: str | None = None, where: str = "cloud") -> TimeEncoding:
    """Find the time field of one sweep's records and decide its unit and reference
    (see `point_time.encoding_from_times`); no field gives `NO_TIME`."""
    field = time_field_of(rec.dtype.names or (), time_field, f"{where}: PointCloud2")
    if field is None:
        return NO_TIME
    is_float = bool(np.issubdtype(rec.dtype[field].base, np.floating))
    return encoding_from_times(field, rec[field], is_float, header_s, time_unit)


def scan_from_cloud(msg: object, enc: TimeEncoding, where: str) -> tuple[LidarScan, int]:
    """A LidarScan (stamp = earliest point time) and the number of non-finite points dropped."""
    header_s = stamp_to_s(msg.header.stamp)  # type: ignore[attr-defined]
    rec = cloud_array(msg, where)
    names = rec.dtype.names or ()
    for axis in ("x", "y", "z"):
        if axis not in names:
            raise DataError(f"{where}: PointCloud2 has no field '{axis}'; expected x, y, z")
    pts = np.empty((rec.shape[0], 3))
    pts[:, 0], pts[:, 1], pts[:, 2] = rec["x"], rec["y"], rec["z"]
    inten_name = next((n for n in ("intensity", "reflectivity", "i") if n in names), None)
    inten = rec[inten_name].astype(np.float32) if inten_name else np.zeros(pts.shape[0], np.float32)
    ring_name = next((n for n in ("ring", "line", "channel") if n in names), None)
    ring = rec[ring_name].astype(np.uint16) if ring_name else np.zeros(pts.shape[0], np.uint16)
    t_abs = absolute_times_s(rec[enc.field] if enc.field else None, enc, header_s, pts.shape[0])
    pts, (inten, ring, t_abs), dropped = finite_points(pts, inten, ring, t_abs)
    good_t = np.isfinite(t_abs)
    if not good_t.all():
        dropped += int((~good_t).sum())
        pts, inten, ring, t_abs = pts[good_t], inten[good_t], ring[good_t], t_abs[good_t]
    # The sweep starts at its earliest point: drivers stamp the header at the start or the end.
    start_s = float(t_abs.min()) if t_abs.size else header_s
    frame = msg.header.frame_id or "lidar"  # type: ignore[attr-defined]
    return LidarScan(start_s, pts, inten, t_abs - start_s, ring, frame), dropped


def image_pixels(msg: object, where: str) -> np.ndarray:
    """An Image message as a NumPy array: uint8 (H,W) or (H,W,3) RGB, or float32 depth in metres."""
    h, w = int(msg.height), int(msg.width)  # type: ignore[attr-defined]
    enc = str(msg.encoding).lower()  # type: ignore[attr-defined]
    step = int(msg.step)  # type: ignore[attr-defined]
    data = np.asarray(msg.data, dtype=np.uint8)  # type: ignore[attr-defined]
    layouts = {"mono8": (np.uint8, 1), "8uc1": (np.uint8, 1), "rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3),
               "32fc1": (np.float32, 1), "16uc1": (np.uint16, 1), "mono16": (np.uint16, 1)}
    if enc not in layouts:
        raise DataError(f"{where}: image encoding '{msg.encoding}': expected one of "  # type: ignore[attr-defined]
                        f"{', '.join(layouts)}")
    dt, ch = layouts[enc]
    row_bytes = w * ch * np.dtype(dt).itemsize
    if step < row_bytes or data.shape[0] < h * step:
        raise DataError(f"{where}: image data has {data.shape[0]} bytes, expected {h} rows of {step}")
    rows = data[: h * step].reshape(h, step)[:, :row_bytes]
    endian = ">" if msg.is_bigendian else "<"  # type: ignore[attr-defined]
    arr = np.frombuffer(rows.tobytes(), dtype=np.dtype(dt).newbyteorder(endian)).reshape(h, w, ch)
    if enc == "bgr8":
        arr = arr[:, :, ::-1]
    arr = arr[:, :, 0] if ch == 1 else arr
    if enc == "32fc1":
        return arr.astype(np.float32)
    if dt == np.uint16:  # depth in mm; 0 means no return
        d = arr.astype(np.float32) / 1000.0
        d[arr == 0] = np.nan
        return d
    return np.ascontiguousarray(arr)


def camera_info_from_msg(msg: object, frame_id: str) -> tuple[CameraInfo, np.ndarray]:
    """(CameraInfo from K and D, the 3x4 projection P) of a sensor_msgs/CameraInfo (ROS 2 fields k, d, p;
    ROS 1 K, D, P)."""
    def field(name: str) -> np.ndarray:
        return np.asarray(getattr(msg, name.lower(), None) if hasattr(msg, name.lower()) else getattr(msg, name),
                          dtype=np.float64)

    K, D, P = field("K"), field("D"), field("P")
    dist = np.zeros(5)
    dist[: min(5, D.size)] = D[:5]
    return CameraInfo(int(msg.width), int(msg.height), K.reshape(3, 3), dist, frame_id), P.reshape(3, 4)  # type: ignore


def tf_to_matrix(tf: object) -> np.ndarray:
    """T_parent_child of one geometry_msgs/TransformStamped."""
    tr, q = tf.transform.translation, tf.transform.rotation  # type: ignore[attr-defined]
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    T[:3, 3] = [tr.x, tr.y, tr.z]
    return T


def resolve_tf(edges: dict[tuple[str, str], np.ndarray], a: str, b: str) -> np.ndarray | None:
    """T_a_b through a tree of (parent, child) -> T_parent_child edges, or None if unconnected."""
    adj: dict[str, list[tuple[str, np.ndarray]]] = {}
    for (parent, child), T in edges.items():
        adj.setdefault(parent, []).append((child, T))
        adj.setdefault(child, []).append((parent, np.linalg.inv(T)))
    frontier = [(a, np.eye(4))]
    seen = {a}
    while frontier:
        node, T_a_node = frontier.pop()
        if node == b:
            return T_a_node
        for nxt, T_node_nxt in adj.get(node, []):
            if nxt not in seen:
                seen.add(nxt)
                frontier.append((nxt, T_a_node @ T_node_nxt))
    return None
