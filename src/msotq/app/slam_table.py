"""The paper's Table 1 analogue: APE (mean, median, min, RMSE) of each SLAM mode per recording.

Runs fused, LIO, VIO and KISS-ICP on the same data and aligns each to ground truth with SE(3)
Umeyama (as `evo_ape -a`) over the span all cover. `fused` is the smoother's keyframe trajectory,
`fused-online` the filtered pose at each keyframe; the real-time factor uses CPU seconds."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from msotq.app.kiss_peer import run_kiss_icp
from msotq.errors import DataError
from msotq.eval.ape import ape
from msotq.io import open_dataset
from msotq.slam.runner import RunOptions, run_odometry
from msotq.types import Trajectory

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
    cpu_s: float = float("nan")
    error: str | None = None
    extra: dict = field(default_factory=dict)

    @property
    def real_time_factor(self) -> float:
        """Recorded seconds per CPU second: > 1 is faster than real time."""
        return self.duration_s / self.cpu_s if self.cpu_s > 0 else float("nan")

    @property
    def real_time_factor_wall(self) -> float:
        return self.duration_s / self.wall_s if self.wall_s > 0 else float("nan")

    def to_dict(self) -> dict:
        return {"dataset": self.dataset, "mode": self.mode, "ape": self.ape, "n_poses": self.n_poses,
                "path_length_m": self.path_length_m, "wall_s": self.wall_s, "cpu_s": self.cpu_s,
                "duration_s": self.duration_s, "real_time_factor_cpu": self.real_time_factor,
                "real_time_factor_wall": self.real_time_factor_wall, "error": self.error, **self.extra}


def common_span(trajectories) -> tuple[float, float]:
    """[latest start, earliest end] over the non-empty trajectories."""
    nonempty = [t for t in trajectories if len(t)]
    if not nonempty:
        return 0.0, -1.0
    return max(float(t.stamps_s[0]) for t in nonempty), min(float(t.stamps_s[-1]) for t in nonempty)


def clip_to_span(traj, t0: float, t1: float, tol_s: float = 0.01):
    """The poses of `traj` whose stamps lie in [t0 - tol, t1 + tol]."""
    keep = (traj.stamps_s >= t0 - tol_s) & (traj.stamps_s <= t1 + tol_s)
    return Trajectory(traj.stamps_s[keep], traj.poses[keep])


def _run_mode(ds, path: Path, mode: str, cfg, out_dir: Path, progress: bool) -> dict[str, tuple]:
    """{row name: (trajectory, extra)} for one mode."""
    if mode == "kiss-icp":
        traj, times_ms = run_kiss_icp(list(ds.lidar_scans()), ds.calibration.T_base_lidar)
        return {mode: (traj, {"median_frame_ms": float(np.median(times_ms))})}
    res = run_odometry(ds, mode, cfg, out_dir / Path(path).name / mode, RunOptions(), progress=progress)
    tot = [t.get("wall", np.nan) for t in res.timing]
    extra = {"median_frame_ms": float(np.nanmedian(tot)) if tot else float("nan"), "stats": res.stats}
    fusion_cpu = [t["fusion_cpu"] for t in res.timing if "fusion_cpu" in t]
    if fusion_cpu:
        extra["fusion_update_cpu_ms_median"] = float(np.median(fusion_cpu))
        extra["fusion_update_wall_ms_median"] = float(np.median([t["fusion"] for t in res.timing if "fusion" in t]))
    if res.smoothed is not None:
        return {mode: (res.smoothed, extra), f"{mode}-online": (res.trajectory(), extra)}
    return {mode: (res.trajectory(), extra)}


def bench_dataset(path: Path, cfg, out_dir: Path, modes=MODES, progress: bool = False) -> list[SlamBenchRow]:
    ds = open_dataset(path)
    gt = ds.ground_truth()
    if gt is None:
        raise DataError(f"{path}: no ground truth in the data; the SLAM benchmark needs it")
    imu = ds.imu() if "imu" in ds.sensors else None
    stamps = [imu.stamp_s[[0, -1]]] if imu is not None and len(imu) else []
    duration = float(np.ptp(np.concatenate(stamps))) if stamps else float(np.ptp(gt.stamps_s))
    name = Path(path).name
    runs: list[tuple[str, object, dict, float, float]] = []  # (row, trajectory, extra, wall, cpu)
    rows: list[SlamBenchRow] = []
    for mode in modes:
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            got = _run_mode(ds, path, mode, cfg, out_dir, progress)
        except Exception as e:  # noqa: BLE001 - one failing mode must not hide the others' numbers
            rows.append(SlamBenchRow(name, mode, None, 0, gt.path_length_m(), time.perf_counter() - t0, duration,
                                     time.process_time() - c0, error=f"{type(e).__name__}: {e}"))
            continue
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        runs += [(row, traj, extra, wall, cpu) for row, (traj, extra) in got.items()]
    t_lo, t_hi = common_span([r[1] for r in runs])
    for row, traj, extra, wall, cpu in runs:
        clipped = clip_to_span(traj, t_lo, t_hi)
        try:
            stats = ape(gt, clipped, align=True).to_dict() if len(clipped) >= 3 else None
            err = None if stats is not None else f"only {len(clipped)} poses in the common span"
        except Exception as e:  # noqa: BLE001
            stats, err = None, f"{type(e).__name__}: {e}"
        rows.append(SlamBenchRow(name, row, stats, len(clipped), gt.path_length_m(), wall, duration, cpu, error=err,
                                 extra={**extra, "span_s": [t_lo, t_hi], "load_avg_1min": os.getloadavg()[0]}))
    return rows


def ratios(rows: list[SlamBenchRow]) -> list[dict]:
    """Per recording: fused RMSE over the better of LIO and VIO, and over KISS-ICP."""
    out = []
    for ds in dict.fromkeys(r.dataset for r in rows):
        rmse = {r.mode: r.ape["rmse"] for r in rows if r.dataset == ds and r.ape is not None}
        own = [rmse[m] for m in ("lio", "vio") if m in rmse]
        for fused in ("fused", "fused-online"):
            if fused in rmse and own:
                d = {"dataset": ds, "mode": fused, "over_best_of_lio_vio": rmse[fused] / min(own)}
                if "kiss-icp" in rmse:
                    d["over_kiss_icp"] = rmse[fused] / rmse["kiss-icp"]
                out.append(d)
    return out


def markdown(rows: list[SlamBenchRow]) -> str:
    head = "| dataset | mode | MEAN [m] | MEDIAN [m] | MIN [m] | RMSE [m] | RMSE % path | real-time factor (CPU) |"
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r.ape is None:
            lines.append(f"| {r.dataset} | {r.mode} | failed: {r.error} | | | | | |")
            continue
        a = r.ape
        pct = 100 * a["rmse"] / r.path_length_m if r.path_length_m > 0 else float("nan")
        lines.append(f"| {r.dataset} | {r.mode} | {a['mean']:.4f} | {a['median']:.4f} | {a['min']:.4f} | "
                     f"{a['rmse']:.4f} | {pct:.3f} | {r.real_time_factor:.2f} |")
    rat = ratios(rows)
    if rat:
        lines += ["", "| dataset | fused row | RMSE / best of LIO, VIO | RMSE / KISS-ICP |", "|---|---|---|---|"]
        lines += [f"| {d['dataset']} | {d['mode']} | {d['over_best_of_lio_vio']:.2f} | "
                  f"{d.get('over_kiss_icp', float('nan')):.2f} |" for d in rat]
    fus = [r for r in rows if r.mode == "fused" and "fusion_update_cpu_ms_median" in r.extra]
    if fus:
        lines += ["", "| dataset | fusion update per keyframe, median CPU [ms] | fused SLAM real-time factor (CPU) |",
                  "|---|---|---|"]
        lines += [f"| {r.dataset} | {r.extra['fusion_update_cpu_ms_median']:.2f} | {r.real_time_factor:.2f} |"
                  for r in fus]
    return "\n".join(lines)
