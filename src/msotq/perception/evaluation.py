"""Evaluations against the simulator's ground truth (evaluation only, never fed to a stage).

`evaluate_detector`: AP50, AP50:95, precision, recall and FPS on a rendered split, overall and by
distance. `evaluate_target_position`: detector + locator on RGB-D frames in unseen worlds, against
the Husky's true centre.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

from msotq.calibration import T_base_mount
from msotq.config import MsotqConfig
from msotq.errors import DataError
from msotq.perception.camera_model import R_body_optical
from msotq.perception.dataset import SceneRenderer
from msotq.perception.detector import Detector
from msotq.perception.metrics import evaluate
from msotq.perception.target_locator import TargetLocator
from msotq.perception.yolo.data import load_rgb, read_split
from msotq.types import DepthImage, Detection, Image, PoseEstimate


def _split_dir(data: Path, split: str) -> str:
    if split != "auto":
        return split
    val = data / "images" / "val"
    return "val" if val.is_dir() and any(val.iterdir()) else "train"


def evaluate_detector(cfg: MsotqConfig, data: Path, split: str = "auto") -> dict:
    data = Path(data)
    split = _split_dir(data, split)
    images, gt = read_split(data, split)
    score_threshold = cfg.perception.detector.score_threshold
    # AP needs the whole score range; precision and recall use the configured threshold.
    detector = Detector.from_config(cfg.perception.detector.model_copy(update={"score_threshold": 0.001}))
    distances = _distances(data, images)
    boxes, scores, times = [], [], []
    for p in images:
        img = Image(0.0, load_rgb(p))
        t = time.perf_counter()
        dets = detector.detect(img)
        times.append(time.perf_counter() - t)
        boxes.append(np.array([d.box_xyxy for d in dets]).reshape(-1, 4))
        scores.append(np.array([d.score for d in dets]))
    overall = evaluate(gt, boxes, scores, score_threshold).to_dict()
    by_distance = {}
    for name, lo, hi in (("1-4 m", 0, 4), ("4-8 m", 4, 8), ("8-12 m", 8, 99)):
        # Each bin: its positive frames plus every negative frame (false positives count everywhere).
        idx = [i for i, d in enumerate(distances) if (len(gt[i]) == 0) or (d is not None and lo <= d < hi)]
        if any(len(gt[i]) for i in idx):
            m = evaluate([gt[i] for i in idx], [boxes[i] for i in idx], [scores[i] for i in idx], score_threshold)
            by_distance[name] = {"ap50": m.ap50, "ap50_95": m.ap50_95, "recall": m.recall, "n_boxes": m.n_boxes}
    # Husky-free frames: how many get any box at the threshold (what an empty scene shows).
    neg = [i for i in range(len(gt)) if len(gt[i]) == 0]
    neg_with_box = sum(int(np.any(scores[i] >= score_threshold)) for i in neg)
    t_ms = np.array(times[3:] if len(times) > 10 else times) * 1e3
    return {"data": str(data), "split": split, "model": detector.source, "input_hw": list(detector.input_hw),
            **overall, "negative_frames": len(neg), "negative_frames_with_box": neg_with_box,
            "by_distance": by_distance,
            "latency_ms_mean": float(t_ms.mean()), "latency_ms_p95": float(np.percentile(t_ms, 95)),
            "fps": float(1e3 / t_ms.mean()), "threads": cfg.perception.detector.num_threads,
            "timing_note": "detect() at score threshold 0.001 (for AP), wall clock; bench/detector.py times the "
                           "configured threshold"}


def _distances(data: Path, images: list[Path]) -> list[float | None]:
    frames = data / "frames.jsonl"
    by_name: dict[str, float] = {}
    if frames.exists():
        for line in frames.read_text().splitlines():
            r = json.loads(line)
            by_name[r["name"]] = r.get("distance_m")
    return [by_name.get(p.stem) for p in images]


def metrics_table(r: dict) -> str:
    rows = ["| metric | value |", "|---|---|"]
    for k in ("ap50", "ap50_95", "precision", "recall", "n_images", "n_boxes", "negative_frames",
              "negative_frames_with_box", "fps", "latency_ms_mean"):
        v = r.get(k, float("nan"))
        rows.append(f"| {k} | {v:.4f} |" if isinstance(v, float) else f"| {k} | {v} |")
    for name, m in r["by_distance"].items():
        rows.append(f"| AP50 {name} | {m['ap50']:.4f} (n={m['n_boxes']}) |")
    return "\n".join(rows)


def camera_mount(cfg: MsotqConfig) -> np.ndarray:
    """T_base_cam of the configured RGB-D mount (optical frame: x right, y down, z forward)."""
    m = cfg.sim.mounts
    return T_base_mount(m.camera_xyz_m, m.camera_rpy_deg, R_body_optical)


def evaluate_target_position(cfg: MsotqConfig, n: int, seed: int, max_distance_m: float = 8.0, source: str = "boxes",
                             frames_per_world: int = 10, truth_boxes: bool = False,
                             progress: Callable[[int], None] | None = None) -> dict:
    """Percentiles of |p_est − p_true| at the true camera pose (no SLAM error), with the detector's
    boxes or, with `truth_boxes`, the segmentation mask's (the locator alone)."""
    detector = Detector.from_config(cfg.perception.detector)
    locator = TargetLocator.from_config(cfg.perception.target)
    rgbd = cfg.sim.rgbd
    T_base_cam = camera_mount(cfg)
    # The camera where the mount puts it on the A1 standing at its nominal height (±1 cm bounce).
    cam_z = cfg.perception.target.base_height_m + float(T_base_cam[2, 3])
    rng_noise = np.random.default_rng(seed)
    errors, raw_errors, dists, missed, along = [], [], [], 0, []
    done, world = 0, 0
    with tempfile.TemporaryDirectory() as tex:
        while done < n:
            scene = SceneRenderer(cfg.sim.world, rgbd, seed + world, Path(tex), source)
            world += 1
            try:
                for _ in range(min(frames_per_world, n - done)):
                    f = scene.render(False, with_depth=True, distance_range_m=(1.0, max_distance_m),
                                     camera_height_range_m=(cam_z - 0.01, cam_z + 0.01))
                    done += 1
                    if progress:
                        progress(1)
                    z = f.depth_m
                    # The simulated sensor's noise: sigma grows with depth squared.
                    z = z + rng_noise.normal(0, 1, z.shape).astype(np.float32) * rgbd.depth_noise_m * z**2
                    T_world_base = f.T_world_optical @ np.linalg.inv(T_base_cam)
                    pose = PoseEstimate(0.0, T_world_base)
                    dets = ([Detection(f.box_xyxy, 1.0)] if truth_boxes
                            else detector.detect(Image(0.0, f.rgb)))
                    m = locator.process(dets, DepthImage(0.0, z), scene.info, T_base_cam, pose)
                    if m is None:
                        missed += 1
                        continue
                    errors.append(float(np.linalg.norm(m.position_world_m - f.husky_centre_world_m)))
                    raw_errors.append(float(np.linalg.norm(m.surface_centroid_world_m[:2] - f.husky_centre_world_m[:2])))
                    cam = f.T_world_optical[:3, 3]
                    ray = f.husky_centre_world_m[:2] - cam[:2]
                    ray /= np.linalg.norm(ray)
                    along.append(float((f.husky_centre_world_m[:2] - m.surface_centroid_world_m[:2]) @ ray))
                    dists.append(f.distance_m)
            finally:
                scene.close()
    if not errors:
        raise DataError(f"eval-target: no frame in worlds {seed}..{seed + world - 1} gave a target estimate")
    e, d = np.array(errors), np.array(dists)
    out = {"n_frames": n, "n_estimates": len(errors), "missed": missed, "world_seeds": [seed, seed + world - 1],
           "source": source, "max_distance_m": max_distance_m,
           "boxes": "segmentation mask (truth)" if truth_boxes else detector.source,
           "median_error_m": float(np.median(e)), "p90_error_m": float(np.percentile(e, 90)),
           "mean_error_m": float(e.mean()),
           "median_error_without_surface_correction_xy_m": float(np.median(raw_errors)),
           "median_surface_offset_along_ray_m": float(np.median(along)),
           "pose": "true camera pose composed with the mount (isolates perception from SLAM)"}
    for lo, hi in ((1, 4), (4, 8)):
        sel = (d >= lo) & (d < hi)
        if sel.any():
            out[f"median_error_{lo}-{hi}m"] = float(np.median(e[sel]))
    return out
