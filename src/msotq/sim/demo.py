"""The preview: record a short run, then draw its figures from the recording's own files."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from msotq.config import MsotqConfig
from msotq.sim.bag_recorder import record_run
from msotq.sim.preview_figures import plot_camera, plot_scan, plot_top_view
from msotq.sim.simulation import BaseMotion
from msotq.sim.world_spec import build_world_spec


def _first_of(bag: Path, topic: str, pick: int) -> object | None:
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        for k, (conn, _, raw) in enumerate(reader.messages(connections=conns)):
            if k == pick:
                return reader.deserialize(raw, conn.msgtype)
    return None


def run_demo(cfg: MsotqConfig, seed: int, duration_s: float, out_dir: Path,
             base_motion: BaseMotion | None = None) -> str:
    """Record `duration_s` into `out_dir` (replacing an earlier demo there) with the A1 moved by
    `base_motion` (None: kinematic), and draw the figures."""

    if (out_dir / "bag").exists():
        shutil.rmtree(out_dir / "bag")  # the demo folder is ours to overwrite
    summary = record_run(cfg, seed=seed, duration_s=duration_s, out_dir=out_dir, base_motion=base_motion)
    spec = build_world_spec(cfg.sim.world, seed)
    base = np.loadtxt(out_dir / "gt_base.tum", ndmin=2)
    target = np.loadtxt(out_dir / "gt_target.tum", ndmin=2)
    figs = [plot_top_view(spec, base[:, 1:3], target[:, 1:3], out_dir / "top_view.png")]
    bag = out_dir / "bag"
    n_scans = int(summary.topics["/lidar/points"]["count"])
    scan = _first_of(bag, "/lidar/points", n_scans // 2)
    if scan is not None:
        raw = np.frombuffer(scan.data, np.uint8).reshape(-1, scan.point_step)
        xyz = np.stack([raw[:, f.offset:f.offset + 4].copy().view("<f4")[:, 0] for f in scan.fields[:3]], axis=1)
        figs.append(plot_scan(xyz, out_dir / "lidar_scan.png"))
    n_frames = int(summary.topics["/camera/color/image_raw"]["count"])
    col = _first_of(bag, "/camera/color/image_raw", n_frames // 2)
    dep = _first_of(bag, "/camera/depth/image_raw", n_frames // 2)
    if col is not None and dep is not None:
        rgb = np.asarray(col.data, np.uint8).reshape(col.height, col.width, 3)
        depth = np.frombuffer(np.asarray(dep.data, np.uint8).tobytes(), "<f4").reshape(dep.height, dep.width)
        figs.append(plot_camera(rgb, depth, out_dir / "camera_frame.png"))
    return summary.to_text() + "\nfigures: " + ", ".join(str(f) for f in figs)
