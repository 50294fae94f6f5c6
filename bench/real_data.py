"""SLAM on real recordings: every case found under a folder the user names, beside a peer.

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.real_data --root DIR [--only NAME,...] [--max-scans N]

Each sub-folder of DIR is one case, read with `msotq.io.open_dataset` (a folder holding one `.pcap`:
that capture, e.g. an Ouster's with its metadata `.json`); docs/benchmarks.md ("Real data") says how to
assemble DIR. LiDAR cases run `--mode lo` beside KISS-ICP on the same scans, with and without the loop-closure back end,
scored against `T_target_source.txt` (a scan pair), `reference.tum` or `optimized_poses.txt` +
`times.txt` (APE after SE(3) alignment), and by map sharpness (`msotq.eval.map_quality`).
Stereo cases run `--mode vo` against the dataset's ground truth; RGB-D cases `--mode rgbd` beside
OpenCV's odometries (`bench.rgbd_vs_opencv`). Writes bench/results/real_data.json.
"""

from __future__ import annotations

import argparse
import logging
import tempfile
from itertools import islice
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from bench._common import markdown_table, save_results
from bench.rgbd_vs_opencv import run_case as run_rgbd_case
from msotq.app.kiss_peer import run_kiss_icp
from msotq.config import MsotqConfig, load_config
from msotq.errors import MsotqError
from msotq.eval.ape import ape, ape_clock_offset, ape_in_gt_frame
from msotq.eval.map_quality import map_sharpness_m
from msotq.io import open_dataset
from msotq.io.tum import read_kitti_poses, read_times, read_tum
from msotq.slam.runner import run_odometry
from msotq.types import Trajectory

log = logging.getLogger(__name__)


class _FirstScans:
    """The first `n` scans of a dataset, as a dataset (`events`, `lidar_scans`, `len`)."""

    def __init__(self, ds, n: int | None) -> None:
        self._ds, self._n = ds, n
        self.path, self.sensors, self.calibration, self.stats = ds.path, ds.sensors, ds.calibration, ds.stats
        self.format_name = getattr(ds, "format_name", "")

    def __len__(self) -> int:
        return len(self._ds) if self._n is None else min(self._n, len(self._ds))

    def lidar_scans(self):
        return islice(self._ds.lidar_scans(), len(self))

    def events(self):
        return iter(self.lidar_scans())

    def map_points(self):
        return None


def reference_of(case: Path) -> tuple[str, object] | None:
    """("pair", T_target_source) or ("trajectory", Trajectory) from the case folder, else None."""
    if (case / "T_target_source.txt").is_file():
        return "pair", np.loadtxt(case / "T_target_source.txt").reshape(4, 4)
    if (case / "reference.tum").is_file():
        return "trajectory", read_tum(case / "reference.tum")
    if (case / "optimized_poses.txt").is_file():
        stamps = read_times(case / "times.txt") if (case / "times.txt").is_file() else None
        return "trajectory", read_kitti_poses(case / "optimized_poses.txt", stamps)
    return None


def pair_error(traj: Trajectory, T_target_source: np.ndarray) -> dict[str, float]:
    """The second pose relative to the first, against the reference transform."""
    if len(traj) < 2:
        return {"pair_error_cm": float("nan"), "pair_error_deg": float("nan")}
    rel = np.linalg.inv(traj.poses[0]) @ traj.poses[1]
    err = np.linalg.inv(T_target_source) @ rel
    return {"pair_error_cm": 100.0 * float(np.linalg.norm(err[:3, 3])),
            "pair_error_deg": float(np.degrees(Rotation.from_matrix(err[:3, :3]).magnitude()))}


def trajectory_error(traj: Trajectory, ref: Trajectory) -> dict[str, float]:
    if len(traj) < 3:
        return {"ape_rmse_m": float("nan"), "ape_pct_path": float("nan")}
    res = ape(ref, traj, align=True, max_time_diff_s=0.05)
    return {"ape_rmse_m": res.rmse, "ape_pct_path": 100.0 * res.rmse / max(ref.path_length_m(), 1e-9)}


def score(traj: Trajectory, reference, scans: list[np.ndarray], T_base_lidar: np.ndarray) -> dict[str, float]:
    out: dict[str, float] = {"poses": len(traj), "path_m": traj.path_length_m()}
    if reference is not None and reference[0] == "pair":
        out.update(pair_error(traj, reference[1]))
    elif reference is not None:
        out.update(trajectory_error(traj, reference[1]))
    if len(traj) == len(scans) and len(scans) > 0:
        out["map_sharpness_m"] = map_sharpness_m(scans, (T @ T_base_lidar for T in traj.poses))
    return out


def run_lidar_case(ds, case: Path, cfg: MsotqConfig, max_scans: int | None, work: Path) -> list[dict]:
    ds = _FirstScans(ds, max_scans)
    reference = reference_of(case)
    cal = ds.calibration
    sweeps = list(ds.lidar_scans())
    scans = [s.points_m for s in sweeps]
    timed = any(s.time_offset_s.size and np.ptp(s.time_offset_s[np.isfinite(s.time_offset_s)]) > 0 for s in sweeps)
    # The loop-closure back end changes no online pose: one run scores both.
    loops_on = cfg.lio.model_copy(update={"loop_closure": cfg.lio.loop_closure.model_copy(update={"enabled": True})})
    res = run_odometry(ds, "lo", cfg.model_copy(update={"lio": loops_on}), work / case.name, progress=False)
    ours = res.trajectory()
    ours_ms = float(np.median([t["wall"] for t in res.timing])) if res.timing else float("nan")
    kiss, kiss_times = run_kiss_icp(ds.lidar_scans(), cal.T_base_lidar)
    rows = []
    for system, traj, ms in (("msotq lo", ours, ours_ms), ("KISS-ICP", kiss, float(np.median(kiss_times)))):
        rows.append({"case": case.name, "system": system, "scans": len(scans), "ms_per_scan": ms,
                     **score(traj, reference, scans, cal.T_base_lidar)})
    rows[0]["degenerate_scans"] = int(res.stats.get("odometry_degenerate_scans", 0))
    rows[0]["restarts"] = int(res.stats.get("odometry_lo_restarts", 0))
    rows[0]["deskew"] = str(res.stats.get("odometry_deskew", ""))
    rows[1]["deskew"] = "per-point time" if timed else "none"  # as run_kiss_icp passes them
    if res.smoothed is not None and len(res.smoothed) == len(ours):
        rows.insert(1, {"case": case.name, "system": "msotq lo + loops", "scans": len(scans), "ms_per_scan": ours_ms,
                        "loops": int(res.stats.get("odometry_loop_edges", 0)),
                        **score(res.smoothed, reference, scans, cal.T_base_lidar)})
    return rows


def run_stereo_case(ds, case: Path, cfg: MsotqConfig, work: Path) -> list[dict]:
    """`--mode vo` against the dataset's ground truth; a tracker on its own clock (EuRoC's Leica)
    is also scored with its clock offset fitted."""
    res = run_odometry(ds, "vo", cfg, work / case.name, progress=False)
    traj, gt = res.trajectory(), ds.ground_truth()
    row = {"case": case.name, "system": "msotq vo", "poses": len(traj), "path_m": traj.path_length_m(),
           "ms_per_scan": float(np.median([t["wall"] for t in res.timing])) if res.timing else float("nan"),
           "images_missing": int(ds.stats.get("images_missing", 0))}
    if gt is not None and len(traj) >= 3:
        row["ape_rmse_m"] = ape_in_gt_frame(gt, traj, ds.T_base_gt).rmse
        if ds.gt_positions_only:
            off = ape_clock_offset(gt, traj, ds.T_base_gt)
            row["ape_rmse_offset_fitted_m"], row["gt_clock_offset_s"] = off.result.rmse, off.offset_s
    return [row]


def recording_of(case: Path) -> Path:
    """The case folder, or its one `.pcap` (an Ouster capture, its metadata `.json` beside it)."""
    pcaps = sorted(case.glob("*.pcap"))
    return pcaps[0] if len(pcaps) == 1 else case


def run_case(case: Path, cfg: MsotqConfig, max_scans: int | None, work: Path) -> list[dict]:
    ds = open_dataset(recording_of(case), deskew=False)
    if "lidar" in ds.sensors:
        return run_lidar_case(ds, case, cfg, max_scans, work)
    if "rgbd" in ds.sensors:
        return [{"case": r["sequence"], "system": r["method"], "poses": r["n"], "ape_rmse_m": r["rmse"],
                 "ms_per_scan": r["ms_per_frame"], "over_best_opencv": r["rmse_over_best_opencv"]}
                for r in run_rgbd_case(case, max_scans)]
    return run_stereo_case(ds, case, cfg, work)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, required=True, help="the folder holding one sub-folder per case")
    ap.add_argument("--only", default="", help="comma-separated case names (default: all)")
    ap.add_argument("--max-scans", type=int, default=None, help="the first N scans (RGB-D: frames) of each case")
    ap.add_argument("--config", type=Path, default=None, help="YAML overrides, for tuning on the tuning cases")
    ap.add_argument("--name", default="real_data", help="results file bench/results/<name>.json")
    args = ap.parse_args()
    only = {n for n in args.only.split(",") if n}
    cases = sorted(p for p in args.root.iterdir() if p.is_dir() and (not only or p.name in only))
    cfg = load_config(args.config)
    rows: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        for case in cases:
            try:
                rows += run_case(case, cfg, args.max_scans, Path(tmp))
            except MsotqError as e:  # a case this code cannot read yet: said, not hidden
                rows.append({"case": case.name, "system": "-", "error": str(e)})
    keys = ["case", "system", "scans", "poses", "path_m", "pair_error_cm", "pair_error_deg", "ape_rmse_m",
            "ape_pct_path", "ape_rmse_offset_fitted_m", "over_best_opencv", "map_sharpness_m", "loops", "degenerate_scans", "restarts",
            "deskew", "ms_per_scan", "error"]
    keys = [k for k in keys if any(k in r for r in rows)]
    print(markdown_table(keys, [[r.get(k, "") for k in keys] for r in rows]))
    saved = save_results(args.name, {"root": str(args.root), "max_scans": args.max_scans, "rows": rows,
                                     "config_overrides": str(args.config) if args.config else None})
    print(f"saved {saved}")


if __name__ == "__main__":
    main()
