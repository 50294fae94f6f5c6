"""Stereo VO / VIO: per-frame time on one core and accuracy (APE) against ground truth.

    .venv/bin/python -m bench.vo [--frames 60] [--sim DIR ...]

Synthetic sequences (`msotq.slam.vo_synth`: a ray-cast textured room, walking loop):
320x240 at 10 Hz like the sim's stereo pair, and 752x480 at 20 Hz with EuRoC's field of view
and baseline. `--sim DIR` adds sim recordings (`msotq sim record`), read through
`msotq.io.open_dataset`. OpenCV and BLAS run on one thread. Each frame's time is taken as
wall time (`perf_counter`) and as this thread's CPU time (`thread_time`): on a shared
machine the wall time also counts waiting for a core, the CPU time does not.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from bench._common import markdown_table, save_results  # noqa: E402
from msotq.config.vo import VoConfig  # noqa: E402
from msotq.eval.ape import ape  # noqa: E402
from msotq.io import open_dataset  # noqa: E402
from msotq.slam.vo import StereoVO  # noqa: E402
from msotq.slam.vo_synth import make_sequence  # noqa: E402
from msotq.types import ImuBatch, Trajectory  # noqa: E402


def run_sequence(pairs, imu: ImuBatch, calibration, use_imu: bool, gt: Trajectory | None) -> dict:
    vo = StereoVO(VoConfig(), calibration, use_imu=use_imu)
    wall, cpu, stamps, poses = [], [], [], []
    n_kf = n_lost = n_reinit = 0
    prev = -np.inf
    for pair in pairs:
        batch = imu.between(prev, pair.stamp_s) if len(imu) else imu
        c0, w0 = time.thread_time(), time.perf_counter()
        est = vo.process(pair, batch)
        wall.append((time.perf_counter() - w0) * 1e3)
        cpu.append((time.thread_time() - c0) * 1e3)
        prev = pair.stamp_s
        stamps.append(est.stamp_s)
        poses.append(est.T_world_base)
        st = vo.status
        n_kf += int(bool(st.keyframe))
        n_lost += int(st.tracking_lost)
        n_reinit += int(st.state.value == "reinitialised")
    out = {
        "mode": "vio" if use_imu else "vo", "frames": len(wall),
        "wall_ms_median": float(np.median(wall[1:])), "wall_ms_mean": float(np.mean(wall[1:])),
        "wall_ms_p90": float(np.percentile(wall[1:], 90)),
        "cpu_ms_median": float(np.median(cpu[1:])), "cpu_ms_mean": float(np.mean(cpu[1:])),
        "keyframe_fraction": n_kf / len(wall), "frames_lost": n_lost, "reinitialisations": n_reinit,
    }
    if gt is not None and len(gt):
        est_traj = Trajectory.from_poses(stamps, poses)
        res = ape(gt, est_traj, max_time_diff_s=0.02)
        path = gt.path_length_m()
        out.update({"ape_rmse_m": res.rmse, "ape_n": res.n, "path_m": path,
                    "ape_rmse_percent_of_path": 100.0 * res.rmse / path if path > 0 else float("nan")})
    return out


def synthetic_cases(frames: int) -> list[tuple[str, object]]:
    return [
        ("synthetic 320x240 @10 Hz", make_sequence(frames, rate_hz=10.0, width=320, height=240, hfov_deg=87.0,
                                                   baseline_m=0.12, seed=1, supersample=1)),
        ("synthetic 752x480 @20 Hz (EuRoC-like)", make_sequence(frames, rate_hz=20.0, width=752, height=480,
                                                                hfov_deg=78.8, baseline_m=0.11, seed=1,
                                                                supersample=1)),
    ]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60, help="frames per synthetic sequence")
    ap.add_argument("--sim", type=Path, nargs="*", default=[], help="sim recording folders")
    ap.add_argument("--no-synthetic", action="store_true")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)

    results = []
    if not args.no_synthetic:
        for name, seq in synthetic_cases(args.frames):
            gt = Trajectory.from_poses([p.stamp_s for p in seq.pairs], seq.gt_T_world_base)
            for use_imu in (False, True):
                r = run_sequence(seq.pairs, seq.imu, seq.calibration, use_imu, gt)
                results.append({"data": name, **r})
                print(name, r, flush=True)
    for path in args.sim:
        ds = open_dataset(path)
        pairs = list(ds.stereo_frames())
        imu = ds.imu()
        gt = ds.ground_truth()  # evaluation only
        h, w = pairs[0].left.shape[:2]
        for use_imu in (False, True):
            r = run_sequence(pairs, imu, ds.calibration, use_imu, gt)
            results.append({"data": f"sim {path.name} {w}x{h}", **r})
            print(path, r, flush=True)

    headers = ["data", "mode", "frames", "median ms (wall)", "median ms (CPU)", "mean ms (CPU)", "p90 ms (wall)",
               "keyframes", "lost", "APE RMSE m", "APE % of path"]
    rows = [[r["data"], r["mode"], r["frames"], r["wall_ms_median"], r["cpu_ms_median"], r["cpu_ms_mean"],
             r["wall_ms_p90"], f"{100 * r['keyframe_fraction']:.0f} %", r["frames_lost"],
             r.get("ape_rmse_m", float("nan")), r.get("ape_rmse_percent_of_path", float("nan"))] for r in results]
    print(markdown_table(headers, rows))
    p = save_results("vo", {"one_thread": True, "cases": results})
    print(f"saved {p}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
