"""A bag filter that injects sensor faults into a recording: the LiDAR dropped, the camera black.

`inject_faults(src, dst, faults)` copies a sim recording to `dst`, cheaper than re-simulating;
within each fault's window (header stamps, s) it drops every LiDAR sweep that starts or ends there
and blacks out every image (zero pixels, depth NaN or 0), as `sim.faults` does.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from msotq.config.sim import FaultConfig
from msotq.errors import DataError, InputError
from msotq.io.ros_messages import cloud_array

_LIDAR_TYPE = "sensor_msgs/msg/PointCloud2"
_IMAGE_TYPE = "sensor_msgs/msg/Image"
_FLOAT_DEPTH = ("32FC1", "64FC1")


@dataclass
class FaultInjection:
    """What the filter did: counts per topic, and the windows it used."""

    faults: dict
    dropped: dict[str, int] = field(default_factory=dict)
    blacked: dict[str, int] = field(default_factory=dict)
    copied: int = 0

    def save(self, path: Path) -> Path:
        path.write_text(json.dumps(asdict(self), indent=1))
        return path


def black_image_data(encoding: str, data: np.ndarray) -> np.ndarray:
    """The pixel buffer of a black frame: NaN for float depth, zero for everything else."""
    if encoding.upper() in _FLOAT_DEPTH:
        dtype = np.float32 if encoding.upper() == "32FC1" else np.float64
        return np.full(data.shape[0] // np.dtype(dtype).itemsize, np.nan, dtype=dtype).view(np.uint8)
    return np.zeros_like(data)


def _stamp_s(msg: object) -> float:
    st = msg.header.stamp  # type: ignore[attr-defined]
    return float(st.sec) + 1e-9 * float(st.nanosec)


def _sweep_end_s(msg: object, start_s: float) -> float:
    """The end of a sweep: the largest per-point time offset added to the header stamp (start)."""
    rec = cloud_array(msg, "bag filter")
    names = rec.dtype.names or ()
    for name in ("t", "time", "timestamp", "offset_time"):
        if name in names and len(rec):
            off = np.asarray(rec[name], dtype=np.float64)
            off = off[np.isfinite(off)]
            if off.size == 0:
                return start_s
            mx = float(off.max())
            # Offsets in ns (offset_time, uint) or s (float): a sweep lasts well under 10 s.
            return start_s + (mx * 1e-9 if mx > 10.0 else mx)
    return start_s


def inject_faults(src: str | Path, dst: str | Path, faults: FaultConfig) -> FaultInjection:
    """Copy the recording `src` to `dst` with `faults` applied to its bag; return what was done."""
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    src, dst = Path(src), Path(dst)
    if not (src / "bag").is_dir() or not (src / "calibration.yaml").is_file():
        raise InputError(f"{src}: expected a recording folder with bag/ and calibration.yaml")
    if dst.exists() and any(dst.iterdir()):
        raise InputError(f"{dst}: exists and is not empty; choose a new output folder")
    if dst.resolve() == src.resolve():
        raise InputError(f"{dst}: the output must differ from the input {src}")
    dst.mkdir(parents=True, exist_ok=True)
    for f in src.iterdir():
        if f.is_file():
            shutil.copy2(f, dst / f.name)
    store = get_typestore(Stores.ROS2_HUMBLE)
    report = FaultInjection(faults=faults.model_dump())
    try:
        reader = Reader(src / "bag")
        reader.open()
    except Exception as e:  # rosbags raises several unrelated types for damaged bags
        raise DataError(f"{src / 'bag'}: cannot read the bag ({type(e).__name__}: {e})") from e
    writer = Writer(dst / "bag", version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    try:
        conns = {}
        for c in reader.connections:
            conns[c.id] = writer.add_connection(c.topic, c.msgtype, typestore=store)
        for conn, t_ns, raw in reader.messages():
            out = conns[conn.id]
            if conn.msgtype == _LIDAR_TYPE and faults.lidar_dropout_start_s >= 0:
                msg = store.deserialize_cdr(raw, conn.msgtype)
                t0 = _stamp_s(msg)
                if faults.lidar_out(t0) or faults.lidar_out(_sweep_end_s(msg, t0)):
                    report.dropped[conn.topic] = report.dropped.get(conn.topic, 0) + 1
                    continue
            elif conn.msgtype == _IMAGE_TYPE and faults.camera_blackout_start_s >= 0:
                msg = store.deserialize_cdr(raw, conn.msgtype)
                if faults.camera_out(_stamp_s(msg)):
                    msg.data = black_image_data(msg.encoding, np.asarray(msg.data))
                    raw = store.serialize_cdr(msg, conn.msgtype)
                    report.blacked[conn.topic] = report.blacked.get(conn.topic, 0) + 1
            writer.write(out, t_ns, raw)
            report.copied += 1
    finally:
        writer.close()
        reader.close()
    report.save(dst / "faults.json")
    return report


__all__ = ["FaultInjection", "black_image_data", "inject_faults"]
