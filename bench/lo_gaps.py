"""The LO on tuning data made hard: keyframes at random gaps, or a Livox-like cone, with restarts off and on.

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.lo_gaps --case DIR/kitti_data_2 --gaps 8,16,24,32
    OMP_NUM_THREADS=1 .venv/bin/python -m bench.lo_gaps --case DIR/vlp16 --max-scans 250 --azimuth-deg 35 --name lo_cone

Gaps: the scans are kept at random gaps of 1..K sweeps (numpy default_rng(0)) and scored by APE against the
LO's own run at every sweep. Azimuth: each scan keeps |atan2(y, x)| <= the given angle; scored by path length
and map sharpness. Writes bench/results/lo_gaps.json (or --name) (docs/decisions/slam-lo-restarts.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from bench._common import markdown_table, save_results
from msotq.config import load_config
from msotq.eval.ape import ape
from msotq.eval.map_quality import map_sharpness_m
from msotq.io import open_dataset
from msotq.slam.lio import LioOdometry
from msotq.types import ImuBatch, LidarScan, Trajectory


def run_lo(scans: list[LidarScan], calibration, restarts: str) -> tuple[Trajectory, dict]:
    cfg = load_config().lio.model_copy(update={"lo_restarts": restarts})
    odo = LioOdometry(cfg, calibration, mode="lo")
    est = [odo.process(s, ImuBatch.empty()) for s in scans]
    return Trajectory(np.array([e.stamp_s for e in est]), np.array([e.T_world_base for e in est])), odo.stats


def gap_indices(n: int, k: int) -> np.ndarray:
    rng, idx = np.random.default_rng(0), [0]
    while idx[-1] + 1 < n:
        nxt = idx[-1] + int(rng.integers(1, k + 1))
        if nxt >= n:
            break
        idx.append(nxt)
    return np.array(idx)


def cone(scan: LidarScan, half_deg: float) -> LidarScan:
    keep = np.abs(np.degrees(np.arctan2(scan.points_m[:, 1], scan.points_m[:, 0]))) <= half_deg
    return LidarScan(scan.stamp_s, scan.points_m[keep], scan.intensity[keep], scan.time_offset_s[keep],
                     scan.ring[keep], scan.frame_id)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", type=Path, required=True, help="a LiDAR case folder (tuning data)")
    ap.add_argument("--gaps", default="", help="comma-separated largest gaps K, in sweeps")
    ap.add_argument("--azimuth-deg", type=float, default=None, help="keep points within this of the x axis")
    ap.add_argument("--max-scans", type=int, default=None, help="the first N scans")
    ap.add_argument("--name", default="lo_gaps", help="results file bench/results/<name>.json")
    args = ap.parse_args()
    ds = open_dataset(args.case, deskew=False)
    scans = list(ds.lidar_scans())[: args.max_scans]
    rows = []
    if args.gaps:
        full, _ = run_lo(scans, ds.calibration, "off")
        for k in (int(g) for g in args.gaps.split(",")):
            idx = gap_indices(len(scans), k)
            ref = Trajectory(full.stamps_s[idx], full.poses[idx])
            for restarts in ("off", "on"):
                traj, stats = run_lo([scans[i] for i in idx], ds.calibration, restarts)
                rows.append({"variant": f"gaps <= {k}", "restarts": restarts, "scans": len(idx),
                             "path_m": traj.path_length_m(), "ape_rmse_m": ape(ref, traj, max_time_diff_s=0.05).rmse,
                             "retried": stats["lo_restarts"]})
    if args.azimuth_deg is not None:
        narrow = [cone(s, args.azimuth_deg) for s in scans]
        for restarts in ("off", "on"):
            traj, stats = run_lo(narrow, ds.calibration, restarts)
            rows.append({"variant": f"azimuth <= {args.azimuth_deg:g} deg", "restarts": restarts, "scans": len(narrow),
                         "path_m": traj.path_length_m(), "retried": stats["lo_restarts"],
                         "map_sharpness_m": map_sharpness_m([s.points_m for s in narrow],
                                                            (T @ ds.calibration.T_base_lidar for T in traj.poses))})
    keys = ["variant", "restarts", "scans", "path_m", "ape_rmse_m", "map_sharpness_m", "retried"]
    print(markdown_table(keys, [[r.get(k, "") for k in keys] for r in rows]))
    print(f"saved {save_results(args.name, {'case': str(args.case), 'max_scans': args.max_scans, 'rows': rows})}")


if __name__ == "__main__":
    main()
