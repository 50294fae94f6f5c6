"""The paper's Table 1 analogue: APE (mean, median, min, RMSE) of each SLAM mode per recording.

Runs fused, LIO and VIO (our own) and KISS-ICP (the LiDAR peer) on the same data, aligns
each estimate to the ground truth with SE(3) Umeyama (as `evo_ape -a`) and reports the
statistics, the per-frame compute and the real-time factor. Ground truth is read here for
evaluation only.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

MODES = ("fused", "lio", "vio", "kiss-icp")


@dataclass
class SlamBenchRow:
    dataset: str
    mode: str
    ape: dict[str, float] | None
    n_poses: int
    path_length_m: float
    wall_s: float
    duration_s: float
    error: str | None = None
    extra: dict = field(default_factory=dict)

    @property
    def real_time_factor(self) -> float:
        """Simulated (recorded) seconds per wall second: > 1 is faster than real time."""
        return self.duration_s / self.wall_s if self.wall_s > 0 else float("nan")

    def to_dict(self) -> dict:
        return {"dataset": self.dataset, "mode": self.mode, "ape": self.ape, "n_poses": self.n_poses,
                "path_length_m": self.path_length_m, "wall_s": self.wall_s, "duration_s": self.duration_s,
                "real_time_factor": self.real_time_factor, "error": self.error, **self.extra}


def bench_dataset(path: Path, cfg, out_dir: Path, modes=MODES, progress: bool = False) -> list[SlamBenchRow]:
    from msotq.eval.ape import ape
    from msotq.io import open_dataset
    from msotq.slam.runner import RunOptions, run_odometry

    ds = open_dataset(path)
    gt = ds.ground_truth()
    if gt is None:
        from msotq.errors import DataError

        raise DataError(f"{path}: no ground truth in the data; the SLAM benchmark needs it")
    imu = ds.imu() if "imu" in ds.sensors else None
    stamps = [imu.stamp_s[[0, -1]]] if imu is not None and len(imu) else []
    duration = float(np.ptp(np.concatenate(stamps))) if stamps else float(np.ptp(gt.stamps_s))
    rows: list[SlamBenchRow] = []
    for mode in modes:
        t0 = time.perf_counter()
        try:
            if mode == "kiss-icp":
                from msotq.eval.kiss_peer import run_kiss_icp

                traj, times_ms = run_kiss_icp(list(ds.lidar_scans()), ds.calibration.T_base_lidar)
                extra = {"median_frame_ms": float(np.median(times_ms))}
            else:
                res = run_odometry(ds, mode, cfg, out_dir / Path(path).name / mode, RunOptions(), progress=progress)
                traj = res.trajectory()
                tot = [t.get("wall", np.nan) for t in res.timing]
                extra = {"median_frame_ms": float(np.nanmedian(tot)) if tot else float("nan"), "stats": res.stats}
            wall = time.perf_counter() - t0
            stats = ape(gt, traj, align=True).to_dict() if len(traj) >= 3 else None
            rows.append(SlamBenchRow(Path(path).name, mode, stats, len(traj), gt.path_length_m(), wall, duration,
                                     extra=extra))
        except Exception as e:  # noqa: BLE001 - one failing mode must not hide the others' numbers
            rows.append(SlamBenchRow(Path(path).name, mode, None, 0, gt.path_length_m(), time.perf_counter() - t0,
                                     duration, error=f"{type(e).__name__}: {e}"))
    return rows


def markdown(rows: list[SlamBenchRow]) -> str:
    head = "| dataset | mode | MEAN [m] | MEDIAN [m] | MIN [m] | RMSE [m] | RMSE % path | real-time factor |"
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r.ape is None:
            lines.append(f"| {r.dataset} | {r.mode} | failed: {r.error} | | | | | |")
            continue
        a = r.ape
        pct = 100 * a["rmse"] / r.path_length_m if r.path_length_m > 0 else float("nan")
        lines.append(f"| {r.dataset} | {r.mode} | {a['mean']:.3f} | {a['median']:.3f} | {a['min']:.3f} | "
                     f"{a['rmse']:.3f} | {pct:.2f} | {r.real_time_factor:.2f} |")
    return "\n".join(lines)
