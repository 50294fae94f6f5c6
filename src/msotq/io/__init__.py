"""Dataset loaders and file formats behind one interface (`msotq.io.base.Dataset`).

`open_dataset(path)` recognises the layout: our sim recording (`rosbag.SimRecording`), ROS 1/2
bags (`rosbag.RosbagDataset`; of Ouster packets, `ouster_packets.OusterDataset`), Ouster and
Velodyne pcaps (`ouster_packets.OusterDataset`, `velodyne.VelodynePcap`), KITTI odometry and raw
(`kitti.KittiOdometry`, `kitti.KittiRaw`), EuRoC ASL with or without `mav0/` (`euroc.EurocDataset`),
TUM RGB-D (`tum_rgbd.TumRgbdDataset`) and a folder of `.pcd`/`.ply`/`.bin` scans (`folder.ScanFolder`). docs/reference/io.md has the table.
"""

from __future__ import annotations

from pathlib import Path

from msotq.errors import DataError
from msotq.io.base import Dataset, Event, event_stamp_s
from msotq.io.euroc import EurocDataset
from msotq.io.folder import ScanFolder
from msotq.io.kitti import KittiOdometry, KittiRaw
from msotq.io.ouster_packets import OusterDataset, find_metadata, is_ouster_packet_bag
from msotq.io.pcap_file import inspect_pcap
from msotq.io.rosbag import RosbagDataset, SimRecording
from msotq.io.velodyne import VelodynePcap
from msotq.io.tum_rgbd import TumRgbdDataset

_LAYOUTS = ("a sim recording (bag/ + calibration.yaml [+ gt_base.tum]), a ROS 1 .bag file, a ROS 2 bag "
            "folder (metadata.yaml + .db3/.mcap), a KITTI odometry sequence (velodyne/ or image_0/ + "
            "times.txt + calib.txt), a KITTI raw drive (velodyne_points/ + oxts/), an EuRoC mav0 folder, "
            "a TUM RGB-D folder (rgb.txt + depth.txt), an Ouster .pcap with its metadata .json, a Velodyne "
            ".pcap, or a folder of .pcd/.ply/.bin scans")


def detect_format(path: str | Path, metadata: str | Path | None = None) -> str:
    """The layout name of `path`: sim, rosbag1, rosbag2, kitti_odometry, kitti_raw, euroc, tum_rgbd,
    ouster_pcap, velodyne_pcap, scan_folder. (A bag of Ouster packets is told apart once it is open.)"""
    p = Path(path)
    if not p.exists():
        raise DataError(f"{p}: no such file or folder; expected {_LAYOUTS}")
    if p.is_file():
        if p.suffix == ".bag":
            return "rosbag1"
        if p.suffix == ".pcap":
            return _pcap_kind(p, metadata)
        if (p.suffix == ".db3" and (p.parent / "metadata.yaml").is_file()) or p.suffix == ".mcap":
            return "rosbag2"
        raise DataError(f"{p}: unknown file type; expected {_LAYOUTS}")
    if (p / "bag").is_dir() and (p / "calibration.yaml").is_file():
        return "sim"
    # A cut-short MCAP recording may lack metadata.yaml; the loader salvages it.
    if ((p / "metadata.yaml").is_file() and any(p.glob("*.db3"))) or any(p.glob("*.mcap")):
        return "rosbag2"
    if (p / "mav0").is_dir() or (p.name == "mav0" and (p / "cam0").is_dir()) or \
            ((p / "cam0" / "data.csv").is_file() and (p / "cam1" / "data.csv").is_file()):
        return "euroc"
    if (p / "rgb.txt").is_file() and (p / "depth.txt").is_file():
        return "tum_rgbd"
    if (p / "times.txt").is_file() and ((p / "velodyne").is_dir() or (p / "image_0").is_dir()):
        return "kitti_odometry"
    if (p / "velodyne_points").is_dir() or (p / "oxts").is_dir():
        return "kitti_raw"
    if any(p.glob("*.pcd")) or any(p.glob("*.ply")) or any(p.glob("*.bin")):
        return "scan_folder"
    bags = sorted(p.glob("*.bag"))
    if len(bags) == 1:
        return "rosbag1"
    # One level too high is the usual slip: name the folder to give instead.
    seqs = sorted(d for d in (p / "sequences").glob("*") if d.is_dir()) if (p / "sequences").is_dir() else []
    if seqs:
        raise DataError(f"{p}: a KITTI odometry root; give one sequence folder, e.g. {seqs[0]}")
    drives = sorted(d for d in p.glob("*_drive_*") if d.is_dir())
    if drives:
        raise DataError(f"{p}: a KITTI raw date folder; give one drive folder, e.g. {drives[0]}")
    if len(bags) > 1:
        raise DataError(f"{p}: {len(bags)} ROS 1 bags; give one .bag file")
    raise DataError(f"{p}: unrecognised dataset layout; expected {_LAYOUTS}")


def _pcap_kind(p: Path, metadata: str | Path | None) -> str:
    if metadata is not None:
        return "ouster_pcap"
    layout = inspect_pcap(p)
    if layout.looks_velodyne():
        return "velodyne_pcap"
    if find_metadata(p) is not None:
        return "ouster_pcap"
    seen = ", ".join(f"{s} B x {k}" for s, k in layout.udp_sizes.most_common(3)) or "no UDP packets"
    raise DataError(f"{p}: not Velodyne data (1206-byte UDP packets; seen: {seen}) and no Ouster metadata "
                    f"JSON beside it (looked for {p.stem}.json); give an Ouster capture's JSON with --metadata")


def open_dataset(path: str | Path, *, lidar_topic: str | None = None, imu_topic: str | None = None,
                 left_topic: str | None = None, right_topic: str | None = None,
                 time_field: str | None = None, time_unit: str | None = None,
                 deskew: bool = True, metadata: str | Path | None = None,
                 tum_camera: str | None = None) -> Dataset:
    """Open any supported recording; `time_field`/`time_unit` override per-point time detection, `metadata`
    names an Ouster JSON, `tum_camera` (freiburg1|2|3|auto) a TUM folder's published intrinsics."""
    p = Path(path)
    fmt = detect_format(p, metadata)
    if fmt in ("sim", "rosbag1", "rosbag2"):
        cls = SimRecording if fmt == "sim" else RosbagDataset
        if fmt == "rosbag1" and p.is_dir():
            p = sorted(p.glob("*.bag"))[0]
        if fmt == "rosbag2" and p.is_file():
            p = p.parent
        ds = cls(p, lidar_topic=lidar_topic, imu_topic=imu_topic, left_topic=left_topic,
                 right_topic=right_topic, time_field=time_field, time_unit=time_unit, deskew=deskew)
        if fmt != "sim" and "lidar" not in ds.sensors and lidar_topic is None and is_ouster_packet_bag(ds.topics):
            return OusterDataset(p, metadata=metadata, bag=ds)
        return ds
    if fmt == "ouster_pcap":
        return OusterDataset(p, metadata=metadata)
    if fmt == "velodyne_pcap":
        return VelodynePcap(p)
    if fmt == "kitti_odometry":
        return KittiOdometry(p)
    if fmt == "kitti_raw":
        return KittiRaw(p)
    if fmt == "euroc":
        return EurocDataset(p)
    if fmt == "tum_rgbd":
        return TumRgbdDataset(p, camera=tum_camera)
    return ScanFolder(p, time_field=time_field, time_unit=time_unit, deskew=deskew)


__all__ = ["Dataset", "Event", "event_stamp_s", "open_dataset", "detect_format"]
