"""The VO's local bundle adjustment: the C++ core against GTSAM on the same real windows.

    .venv/bin/python -m bench.vo_window --sim /work/data_slam/walk_s1 [--frames 300]

Runs the stereo VIO (`msotq.slam.vo`, default settings, "core" backend) over the first
`--frames` pairs of each sim recording and keeps every window it hands to
`vo_window.optimise_window`. Each window is then solved again by both backends, from the
same inputs, one after the other in this process (so machine load falls on both alike):
CPU time per window (`thread_time`; OpenCV and BLAS on one thread) and how far the two
results are apart (largest pose difference over the window's keyframes, in mm and degrees,
and the largest landmark difference). GTSAM is the reference the core is tested against
(tests/test_core_stereo_ba.py); this is the same comparison on windows from the sim's walk.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import copy  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

import msotq.slam.vo as vo_mod  # noqa: E402
from bench._common import markdown_table, save_results  # noqa: E402
from msotq.config.vo import VoConfig  # noqa: E402
from msotq.io import open_dataset  # noqa: E402
from msotq.slam.vo import StereoVO  # noqa: E402
from msotq.slam.vo_window import optimise_window  # noqa: E402


def capture_windows(path: Path, n_frames: int) -> list[tuple[tuple, dict]]:
    """The (args, kwargs) of every window BA the VIO runs on the recording's first frames."""
    ds = open_dataset(path)
    imu = ds.imu()
    windows: list[tuple[tuple, dict]] = []

    def recording(*args, **kwargs):
        windows.append((copy.deepcopy(args), dict(kwargs)))
        return optimise_window(*args, **kwargs)

    vo_mod.optimise_window = recording
    try:
        vo = StereoVO(VoConfig(), ds.calibration, use_imu=True)
        prev = -np.inf
        for k, pair in enumerate(ds.stereo_frames()):
            if k >= n_frames:
                break
            vo.process(pair, imu.between(prev, pair.stamp_s) if len(imu) else imu)
            prev = pair.stamp_s
    finally:
        vo_mod.optimise_window = optimise_window
    return windows


def pose_gap(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Translation (mm) and rotation (deg) between two 4x4 poses."""
    dR = a[:3, :3].T @ b[:3, :3]
    ang = float(np.degrees(np.arccos(np.clip((np.trace(dR) - 1.0) / 2.0, -1.0, 1.0))))
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3]) * 1e3), ang


def compare(windows: list[tuple[tuple, dict]]) -> dict:
    cpu = {"core": [], "gtsam": []}
    n_obs, gaps_mm, gaps_deg, gaps_pt_mm = [], [], [], []
    for args, kwargs in windows:
        out = {}
        for backend in ("core", "gtsam"):
            a = copy.deepcopy(args)
            c0 = time.thread_time()
            out[backend] = optimise_window(*a, **{**kwargs, "backend": backend})
            cpu[backend].append((time.thread_time() - c0) * 1e3)
        (pc, xc), (pg, xg) = out["core"], out["gtsam"]
        n_obs.append(sum(len(kf.landmark_ids) for kf in args[0]))
        gaps = [pose_gap(a, b) for a, b in zip(pc, pg)]
        gaps_mm.append(max(g[0] for g in gaps))
        gaps_deg.append(max(g[1] for g in gaps))
        common = set(xc) & set(xg)
        gaps_pt_mm.append(max((float(np.linalg.norm(xc[j] - xg[j])) * 1e3 for j in common), default=0.0))
    c, g = np.asarray(cpu["core"]), np.asarray(cpu["gtsam"])
    return {
        "windows": len(windows), "observations_median": float(np.median(n_obs)),
        "core_cpu_ms_median": float(np.median(c)), "core_cpu_ms_p95": float(np.percentile(c, 95)),
        "gtsam_cpu_ms_median": float(np.median(g)), "gtsam_cpu_ms_p95": float(np.percentile(g, 95)),
        "core_over_gtsam_median": float(np.median(c / g)),
        "pose_gap_mm_max": float(np.max(gaps_mm)), "pose_gap_deg_max": float(np.max(gaps_deg)),
        "pose_gap_mm_median": float(np.median(gaps_mm)), "point_gap_mm_median": float(np.median(gaps_pt_mm)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim", type=Path, nargs="+", required=True, help="sim recording folders")
    ap.add_argument("--frames", type=int, default=300, help="stereo pairs per recording")
    ap.add_argument("--name", default="vo_window")
    a = ap.parse_args(argv)
    cv2.setNumThreads(1)
    rows, results = [], []
    for path in a.sim:
        r = {"data": path.name, **compare(capture_windows(path, a.frames))}
        results.append(r)
        rows.append([r["data"], r["windows"], r["observations_median"], r["core_cpu_ms_median"], r["core_cpu_ms_p95"],
                     r["gtsam_cpu_ms_median"], r["gtsam_cpu_ms_p95"], r["core_over_gtsam_median"],
                     r["pose_gap_mm_median"], r["pose_gap_mm_max"], r["pose_gap_deg_max"], r["point_gap_mm_median"]])
    print(markdown_table(["data", "windows", "observations (median)", "core CPU ms", "core p95 ms", "GTSAM CPU ms",
                          "GTSAM p95 ms", "core / GTSAM", "pose gap mm (median)", "pose gap mm (max)",
                          "pose gap deg (max)", "point gap mm (median)"], rows))
    print(f"saved {save_results(a.name, results)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
