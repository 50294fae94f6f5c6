"""RGB-D odometry: ours (`msotq slam --mode rgbd`) beside OpenCV's `cv2.rgbd` odometries, same frames.

    .venv/bin/python -m bench.rgbd_vs_opencv --root DIR [--frames N]

DIR is a TUM RGB-D folder (rgb.txt, depth.txt, groundtruth.txt), or a folder of them. Every
method gets the frames `msotq.io.open_dataset` yields (undistorted colour and depth in
metres) and is scored by the translation APE after SE(3) Umeyama alignment, evo's
association (0.01 s). OpenCV's odometries (`RgbdOdometry`: photometric, `ICPOdometry`,
`RgbdICPOdometry`) run frame to frame with their defaults, as `cv2.rgbd` ships them.
Everything runs on one thread; times are wall ms per frame.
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
from msotq.config import load_config  # noqa: E402
from msotq.eval.ape import ape  # noqa: E402
from msotq.io import open_dataset  # noqa: E402
from msotq.slam.vo_rgbd import RgbdVO  # noqa: E402
from msotq.types import Trajectory  # noqa: E402

OPENCV = {"opencv-rgbd": "RgbdOdometry_create", "opencv-icp": "ICPOdometry_create",
          "opencv-rgbd-icp": "RgbdICPOdometry_create"}


def ours(frames: list, calibration) -> tuple[Trajectory, list[float], int]:
    """`--mode rgbd`'s odometry (what its driver calls per frame)."""
    vo = RgbdVO.from_config(load_config().vo, calibration)
    poses, times, lost = [], [], 0
    for f in frames:
        t0 = time.perf_counter()
        est = vo.process(f)
        times.append((time.perf_counter() - t0) * 1e3)
        poses.append(est.T_world_base)
        lost += int(vo.status.tracking_lost)
    return Trajectory(np.array([f.stamp_s for f in frames]), np.stack(poses)), times, lost


def opencv_odometry(frames: list, K: np.ndarray, kind: str) -> tuple[Trajectory, list[float], int]:
    """Frame-to-frame `cv2.rgbd` odometry; a failed step keeps the last motion (counted)."""
    odo = getattr(cv2.rgbd, OPENCV[kind])(K.astype(np.float64))
    T = np.eye(4)
    poses, times, prev = [T.copy()], [], None
    fails = 0
    for f in frames:
        grey = cv2.cvtColor(np.ascontiguousarray(f.image.pixels), cv2.COLOR_RGB2GRAY)
        depth = np.nan_to_num(f.depth.depth_m, nan=0.0).astype(np.float32)
        mask = (depth > 0).astype(np.uint8)
        if prev is not None:
            t0 = time.perf_counter()
            ok, Rt = odo.compute(prev[0], prev[1], prev[2], grey, depth, mask)
            times.append((time.perf_counter() - t0) * 1e3)
            if not ok:
                fails += 1
                Rt = last
            last = Rt
            T = T @ np.linalg.inv(Rt)  # Rt takes points of the previous frame into the new one's
            poses.append(T.copy())
        else:
            last = np.eye(4)
        prev = (grey, depth, mask)
    return Trajectory(np.array([f.stamp_s for f in frames]), np.stack(poses)), times, fails


def run_case(path: Path, n_frames: int | None) -> list[dict]:
    ds = open_dataset(path)
    gt = ds.ground_truth()
    frames = list(ds.rgbd_frames())[:n_frames]
    rows = []
    runs = {"msotq-rgbd": lambda: ours(frames, ds.calibration)}
    runs.update({kind: (lambda k=kind: opencv_odometry(frames, ds.calibration.cam_rgbd.K, k)) for kind in OPENCV})
    for method, run in runs.items():
        traj, times, failed = run()
        rows.append({"sequence": path.name, "method": method, **ape(gt, traj).to_dict(),
                     "ms_per_frame": float(np.median(times)), "failed_frames": failed})
    best_cv = min(r["rmse"] for r in rows if r["method"] in OPENCV)
    for r in rows:
        r["rmse_over_best_opencv"] = r["rmse"] / best_cv
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, required=True, help="A TUM RGB-D folder, or a folder of them.")
    ap.add_argument("--frames", type=int, default=None, help="Use only the first N frames.")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    root = args.root
    cases = [root] if (root / "rgb.txt").is_file() else sorted(d for d in root.iterdir() if (d / "rgb.txt").is_file())
    if not cases:
        raise SystemExit(f"{root}: no TUM RGB-D folder (rgb.txt + depth.txt) here or one level down")
    rows = [r for c in cases for r in run_case(c, args.frames)]
    print(markdown_table(["sequence", "method", "APE RMSE m", "max m", "poses", "ms/frame", "failed", "/ best OpenCV"],
                         [[r["sequence"], r["method"], r["rmse"], r["max"], r["n"], r["ms_per_frame"],
                           r["failed_frames"], r["rmse_over_best_opencv"]] for r in rows]))
    print(f"saved {save_results('rgbd_vs_opencv', {'root': str(root), 'frames': args.frames, 'rows': rows})}")


if __name__ == "__main__":
    main()
