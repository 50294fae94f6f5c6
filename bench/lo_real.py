"""LiDAR-only odometry on real scan folders, beside KISS-ICP in the same run.

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.lo_real --data DIR [DIR ...] [--max-scans N]

DIR is a folder of PCD scans (or one with a `Scans/` folder of them), optionally with
`times.txt` (one stamp per scan; else 10 Hz) and `optimized_poses.txt` (KITTI 3 x 4 rows, one
per scan: a reference to score APE against, after SE(3) alignment). Both systems get the
same points with no per-point time, and take turns on each scan. Map sharpness is the same
measure for both (`msotq.eval.map_quality.map_sharpness_m` over the map each trajectory builds).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from bench._common import markdown_table, save_results
from msotq.calibration import Calibration
from msotq.config import load_config
from msotq.eval.ape import ape
from msotq.eval.map_quality import map_sharpness_m
from msotq.geometry.voxel import voxel_downsample
from msotq.io.pcd import read_pcd
from msotq.slam.lio import LioOdometry
from msotq.types import ImuBatch, LidarScan, Trajectory


def load_folder(root: Path, max_scans: int | None) -> tuple[list[Path], np.ndarray, np.ndarray | None]:
    scan_dir = root / "Scans" if (root / "Scans").is_dir() else root
    files = sorted(scan_dir.glob("*.pcd"))[:max_scans]
    stamps = (np.loadtxt(root / "times.txt")[: len(files)] if (root / "times.txt").is_file()
              else np.arange(len(files)) * 0.1)
    ref = None
    if (root / "optimized_poses.txt").is_file():
        rows = np.loadtxt(root / "optimized_poses.txt")[: len(files)]
        ref = np.tile(np.eye(4), (len(rows), 1, 1))
        ref[:, :3, :4] = rows.reshape(-1, 3, 4)
    return files, stamps, ref


def run(root: Path, cfg, max_scans: int | None) -> dict:
    from kiss_icp.config import load_config as kiss_config
    from kiss_icp.kiss_icp import KissICP

    files, stamps, ref = load_folder(root, max_scans)
    ours = LioOdometry.from_config(cfg.lio, Calibration(), mode="lo")
    kcfg = kiss_config(None)
    kcfg.data.deskew = False  # no per-point times (all-zero stamps would normalise to NaN)
    kiss = KissICP(kcfg)
    poses = {"ours": [], "kiss_icp": []}
    times = {"ours": [], "kiss_icp": []}
    degenerate, clouds = [], []
    for i, f in enumerate(files):
        pts, _ = read_pcd(f)
        pts = np.array(pts[np.isfinite(pts).all(axis=1)], dtype=np.float64)
        clouds.append(voxel_downsample(pts, 0.1))
        n = len(pts)
        scan = LidarScan(float(stamps[i]), pts, np.zeros(n, np.float32), np.zeros(n), np.zeros(n, np.uint16), "lidar")
        for name in (("ours", "kiss_icp") if i % 2 == 0 else ("kiss_icp", "ours")):
            t0 = time.perf_counter()
            if name == "ours":
                poses[name].append(ours.process(scan, ImuBatch.empty()).T_world_base)
                degenerate.append(ours.last_timing_ms.get("degenerate", 0.0))
            else:
                kiss.register_frame(np.array(pts, dtype=np.float64), np.zeros(0))
                poses[name].append(kiss.last_pose.copy())
            times[name].append((time.perf_counter() - t0) * 1e3)
    row: dict = {"data": root.name, "scans": len(files), "points_per_scan": float(np.median([len(c) for c in clouds]))}
    for name in poses:
        P = np.stack(poses[name])
        steps = np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1)
        row[name] = {"median_ms": float(np.median(times[name])), "p90_ms": float(np.percentile(times[name], 90)),
                     "path_m": float(steps.sum()), "sharpness_m": map_sharpness_m(clouds, P),
                     "lost_scans": int(np.sum(~np.isfinite(P).all(axis=(1, 2))))}
        if ref is not None:
            gt = Trajectory(stamps, ref)
            res = ape(gt, Trajectory(stamps, P), align=True)
            length = gt.path_length_m()
            row[name].update({"ape_rmse_m": res.rmse, "ape_pct_path": 100.0 * res.rmse / length, "ref_path_m": length})
    row["ours"]["degenerate_scans"] = int(np.sum(degenerate))
    row["ours"]["stats"] = dict(ours.stats)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="+", type=Path, required=True)
    ap.add_argument("--max-scans", type=int, default=None)
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--name", default="lo_real")
    args = ap.parse_args()
    cfg = load_config(args.config)
    rows = []
    for d in args.data:
        rows.append(run(d, cfg, args.max_scans))
        print(f"{d.name}: done", flush=True)

    def g(r, s, k):
        return r[s].get(k, float("nan"))
    print(markdown_table(
        ["data", "scans", "ours APE m", "KISS APE m", "APE ratio", "ours % path", "ours sharp m", "KISS sharp m",
         "ours ms", "KISS ms", "degenerate"],
        [[r["data"], r["scans"], g(r, "ours", "ape_rmse_m"), g(r, "kiss_icp", "ape_rmse_m"),
          g(r, "ours", "ape_rmse_m") / g(r, "kiss_icp", "ape_rmse_m"), g(r, "ours", "ape_pct_path"),
          r["ours"]["sharpness_m"], r["kiss_icp"]["sharpness_m"], r["ours"]["median_ms"], r["kiss_icp"]["median_ms"],
          r["ours"]["degenerate_scans"]] for r in rows]))
    load = os.getloadavg()
    print(f"saved {save_results(args.name, {'rows': rows, 'config': cfg.lio.model_dump(), 'loadavg': load})}")


if __name__ == "__main__":
    main()
