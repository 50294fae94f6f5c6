"""Our LIO against KISS-ICP on the same scans, in one process: APE RMSE and per-scan time.

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.lio_vs_kiss --data out/rec_s1 out/rec_s2 out/rec_s3
    OMP_NUM_THREADS=1 .venv/bin/python -m bench.lio_vs_kiss --synthetic 30    # ray-cast room, no sim needed

Each recording is a `msotq sim record` folder (or anything `msotq.io.open_dataset` reads
that has ground truth). Ground truth is read here only to score both systems. KISS-ICP
runs with `load_config(None)` (voxel = max_range / 100), the scans given as N x 3 float64
points in the lidar frame with their per-point times; its poses (first lidar frame) are
mapped to the base with the calibration. Both are scored with `msotq.eval.ape` after SE(3)
alignment, against ground truth interpolated at each estimate's stamp (the sweep end).
Per-scan time is wall time of the call that registers the scan (ours: `LioOdometry.process`;
theirs: `register_frame`), 2 shared cores, OMP_NUM_THREADS=1; the systems take turns on each
scan (rotating order) so that a shared machine's load falls on each alike. CPU time
(`process_time`, all threads: KISS-ICP runs its own thread pool) is reported beside wall time. KISS-ICP also runs
at voxel 0.5 m (REFERENCES.md's setting on our scans) for a second, tuned comparison.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from bench._common import markdown_table, save_results
from msotq.calibration import Calibration
from msotq.config import load_config
from msotq.eval.ape import ape
from msotq.io import open_dataset
from msotq.slam.lio import LioOdometry
from msotq.types import ImuBatch, LidarScan, Trajectory


def interpolate(gt: Trajectory, stamps_s: np.ndarray) -> tuple[Trajectory, np.ndarray]:
    """Ground truth at `stamps_s` (linear in position, slerp in rotation); mask of stamps inside it."""
    inside = (stamps_s >= gt.stamps_s[0]) & (stamps_s <= gt.stamps_s[-1])
    t = stamps_s[inside]
    pos = np.stack([np.interp(t, gt.stamps_s, gt.positions[:, k]) for k in range(3)], axis=1)
    rot = Slerp(gt.stamps_s, Rotation.from_matrix(gt.poses[:, :3, :3]))(t).as_matrix()
    P = np.tile(np.eye(4), (t.shape[0], 1, 1))
    P[:, :3, :3], P[:, :3, 3] = rot, pos
    return Trajectory(t, P), inside


def score(gt: Trajectory, stamps_s: np.ndarray, poses: np.ndarray) -> dict[str, float]:
    gt_i, inside = interpolate(gt, stamps_s)
    est = Trajectory(stamps_s[inside], poses[inside])
    res = ape(gt_i, est, align=True)
    length = gt_i.path_length_m()
    return {"rmse_m": res.rmse, "max_m": res.max, "n": res.n, "path_m": length,
            "rmse_pct_path": 100.0 * res.rmse / max(length, 1e-9)}


class _Ours:
    def __init__(self, imu: ImuBatch, calibration, cfg) -> None:
        self.odo = LioOdometry.from_config(cfg.lio, calibration, mode="lio" if len(imu) else "lo")
        self.imu, self.t_prev = imu, -np.inf
        self.stamps, self.poses, self.times, self.parts, self.cpu = [], [], [], [], []

    def step(self, scan: LidarScan) -> None:
        batch = self.imu.between(self.t_prev, scan.end_stamp_s)
        t0, c0 = time.perf_counter(), time.process_time()
        est = self.odo.process(scan, batch)
        self.times.append((time.perf_counter() - t0) * 1e3)
        self.cpu.append((time.process_time() - c0) * 1e3)
        self.parts.append(dict(self.odo.last_timing_ms))
        self.t_prev = scan.end_stamp_s
        if est.valid:
            self.stamps.append(est.stamp_s)
            self.poses.append(est.T_world_base)

    def breakdown(self) -> dict[str, float]:
        keys = ("propagate", "deskew", "update", "map", "iterations", "n_valid", "n_points", "n_searched")
        return {k: float(np.median([p[k] for p in self.parts if k in p])) for k in keys}


class _Kiss:
    def __init__(self, T_lidar_base: np.ndarray, voxel_m: float | None = None) -> None:
        from kiss_icp.config import load_config as kiss_config
        from kiss_icp.kiss_icp import KissICP

        config = kiss_config(None)
        if voxel_m is not None:  # a tuned variant: REFERENCES.md measured 0.5 m on our scans
            config.mapping.voxel_size = voxel_m
        self.kiss, self.T_lidar_base = KissICP(config), T_lidar_base
        self.stamps, self.poses, self.times, self.cpu = [], [], [], []

    def step(self, scan: LidarScan) -> None:
        ok = np.isfinite(scan.points_m).all(axis=1)
        pts = np.ascontiguousarray(scan.points_m[ok], dtype=np.float64)
        ts = np.ascontiguousarray(scan.time_offset_s[ok], dtype=np.float64)
        t0, c0 = time.perf_counter(), time.process_time()
        self.kiss.register_frame(pts, ts)
        self.times.append((time.perf_counter() - t0) * 1e3)
        self.cpu.append((time.process_time() - c0) * 1e3)
        self.stamps.append(scan.end_stamp_s)
        self.poses.append(self.kiss.last_pose @ self.T_lidar_base)


def bench_one(name: str, scans: list[LidarScan], imu: ImuBatch, calibration, gt: Trajectory, cfg) -> dict[str, Any]:
    """All three systems step through the scans together, in rotating order, so that the
    load of a shared machine falls on each alike."""
    T_lidar_base = calibration.T_sensor("lidar", "base")
    systems = {"ours": _Ours(imu, calibration, cfg), "kiss_icp": _Kiss(T_lidar_base),
               "kiss_icp_voxel_0.5": _Kiss(T_lidar_base, 0.5)}
    order = list(systems.values())
    for i, scan in enumerate(scans):
        for sys_ in order[i % 3:] + order[:i % 3]:
            sys_.step(scan)
    ours_sys = systems["ours"]
    ours = score(gt, np.array(ours_sys.stamps), np.array(ours_sys.poses))
    sweep = np.array([s.end_stamp_s - s.stamp_s for s in scans])
    kisses = {}
    for label in ("kiss_icp", "kiss_icp_voxel_0.5"):
        k_sys = systems[label]
        s_k, p_k = np.array(k_sys.stamps), np.array(k_sys.poses)
        kiss = score(gt, s_k, p_k)
        # KISS-ICP's pose may refer to mid-sweep rather than the end: score both, keep its best.
        kiss_mid = score(gt, s_k - 0.5 * sweep, p_k)
        if kiss_mid["rmse_m"] < kiss["rmse_m"]:
            kiss = {**kiss_mid, "stamp": "mid-sweep"}
        kisses[label] = {**kiss, "median_ms": float(np.median(k_sys.times)),
                         "p90_ms": float(np.percentile(k_sys.times, 90)),
                         "median_cpu_ms": float(np.median(k_sys.cpu))}
    k = kisses["kiss_icp"]
    t_o = ours_sys.times
    stats = {**ours_sys.odo.stats, "median_breakdown_ms": ours_sys.breakdown()}
    return {
        "dataset": name, "n_scans": len(scans), "points_per_scan": float(np.median([len(s) for s in scans])),
        "ours": {**ours, "median_ms": float(np.median(t_o)), "p90_ms": float(np.percentile(t_o, 90)),
                 "median_cpu_ms": float(np.median(ours_sys.cpu)), "stats": stats},
        **kisses,
        "rmse_ratio": ours["rmse_m"] / max(k["rmse_m"], 1e-12),
        "time_ratio": float(np.median(t_o) / k["median_ms"]),
        "cpu_ratio": float(np.median(ours_sys.cpu) / k["median_cpu_ms"]),
    }


def load_recording(path: Path) -> tuple[list[LidarScan], ImuBatch, object, Trajectory]:
    ds = open_dataset(path)
    gt = ds.ground_truth()
    if gt is None:
        raise SystemExit(f"{path}: no ground truth to score against")
    return list(ds.lidar_scans()), ds.imu(), ds.calibration, gt


def synthetic(duration_s: float, seed: int) -> tuple[list[LidarScan], ImuBatch, object, Trajectory]:
    """The ray-cast room of tests/lio_synth.py: 16 x 1024 sweeps at 10 Hz, BMI088-class IMU noise."""
    from tests.lio_synth import Motion, make_imu, make_scan, room_boxes

    rng = np.random.default_rng(seed)
    m, boxes = Motion(), room_boxes()
    imu = make_imu(m, 0.0, duration_s + 0.2, rng=rng, gyro_bias=np.array([0.003, -0.002, 0.004]),
                   acc_bias=np.array([0.02, -0.03, 0.01]))
    scans = [make_scan(m, k * 0.1, boxes, rng=rng, range_noise_m=0.02, n_azimuth=1024)[0]
             for k in range(int(duration_s / 0.1))]
    t = np.arange(0.0, duration_s + 0.1, 0.005)
    gt = Trajectory(t, np.array([m.T(x) for x in t]))
    return scans, imu, Calibration(), gt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="*", type=Path, default=[], help="sim recording folders")
    ap.add_argument("--synthetic", type=float, default=0.0, help="also run a synthetic sequence of this many s")
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--name", default="lio_vs_kiss")
    args = ap.parse_args()
    cfg = load_config(args.config)
    rows = []
    for path in args.data:
        scans, imu, calib, gt = load_recording(path)
        rows.append(bench_one(path.name, scans, imu, calib, gt, cfg))
        print(f"{path.name}: done", flush=True)
    if args.synthetic > 0:
        scans, imu, calib, gt = synthetic(args.synthetic, seed=0)
        rows.append(bench_one(f"synthetic room {args.synthetic:.0f} s", scans, imu, calib, gt, cfg))
    table = markdown_table(
        ["data", "scans", "pts/scan", "path m", "ours RMSE m", "ours % path", "KISS RMSE m", "RMSE ratio",
         "ours median ms", "KISS median ms", "time ratio"],
        [[r["dataset"], r["n_scans"], int(r["points_per_scan"]), r["ours"]["path_m"], r["ours"]["rmse_m"],
          r["ours"]["rmse_pct_path"], r["kiss_icp"]["rmse_m"], r["rmse_ratio"], r["ours"]["median_ms"],
          r["kiss_icp"]["median_ms"], r["time_ratio"]] for r in rows])
    print(table)
    print()
    print(markdown_table(
        ["data", "ours CPU ms", "KISS CPU ms", "CPU ratio", "KISS voxel 0.5 RMSE m", "RMSE ratio",
         "KISS voxel 0.5 median ms", "time ratio"],
        [[r["dataset"], r["ours"]["median_cpu_ms"], r["kiss_icp"]["median_cpu_ms"], r["cpu_ratio"],
          r["kiss_icp_voxel_0.5"]["rmse_m"], r["ours"]["rmse_m"] / r["kiss_icp_voxel_0.5"]["rmse_m"],
          r["kiss_icp_voxel_0.5"]["median_ms"], r["ours"]["median_ms"] / r["kiss_icp_voxel_0.5"]["median_ms"]]
         for r in rows]))
    for r in rows:
        print(f"{r['dataset']}: ours median breakdown (ms; iterations, points used): "
              f"{r['ours']['stats']['median_breakdown_ms']}")
    load = os.getloadavg()
    print(f"load average at the end (1/5/15 min): {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}")
    print(f"saved {save_results(args.name, {'rows': rows, 'config': cfg.lio.model_dump(), 'loadavg': load})}")


if __name__ == "__main__":
    main()
