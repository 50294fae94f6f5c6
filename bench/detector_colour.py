"""The shipped detector on the simulator's two colour paths: held-out frames (world seeds the model never
saw, the scenario cycling with the seed as in `msotq detector dataset`) drawn as the simulator's RGB-D
camera draws them, by PyBullet's tiny renderer and by Embree rays shaded alike (`sim.camera_colour`), at
the same camera and Husky poses; AP50, AP50:95, precision and recall of each, and the images' difference.

    OMP_NUM_THREADS=1 .venv/bin/python -m bench.detector_colour            # 150 frames, seeds 940000-940014
    OMP_NUM_THREADS=1 .venv/bin/python -m bench.detector_colour --jitter   # the dataset's camera jitter on both

Boxes are the exact bounds of each image's own Husky mask; a positive pose showing under 30 Husky pixels
(in the renderer's mask) is drawn again; `--jitter` applies the training data's colour jitter (gain, gamma,
noise, blur), the same draw to both images. Writes bench/results/detector_colour[_jitter].json.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import pybullet as pb

from bench._common import markdown_table, save_results
from msotq.config import load_config
from msotq.perception.camera_model import R_body_optical
from msotq.perception.dataset import CAMERA_HEIGHT_RANGE_M, SCENARIOS, colour_jitter
from msotq.perception.detector import Detector
from msotq.perception.metrics import evaluate
from msotq.sim.sensors import RENDER_FAR_M, cast_image, pixel_rays, render
from msotq.sim.simulation import Simulation
from msotq.types import Image


def _box(mask: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return np.zeros((0, 4))
    return np.array([[xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]], float)


def _poses(sim: Simulation, rng: np.random.Generator, negative: bool, hfov_deg: float) -> tuple:
    """A free camera pose (optical frame in the world) and a Husky (x, y, yaw) 1-12 m away within the view."""
    half = sim.spec.arena_size_m / 2 - 1.0
    for _ in range(500):
        cam_xy = rng.uniform(-half, half, 2)
        if not sim.spec.is_free(cam_xy, 0.4)[0]:
            continue
        yaw = rng.uniform(-np.pi, np.pi)
        R = np.array(pb.getMatrixFromQuaternion(pb.getQuaternionFromEuler(
            [rng.normal(0, 0.03), rng.normal(0, 0.05), yaw]))).reshape(3, 3)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R @ R_body_optical, [cam_xy[0], cam_xy[1], rng.uniform(*CAMERA_HEIGHT_RANGE_M)]
        if negative:
            return T, (500.0, 500.0, 0.0), 0.0
        dist = rng.uniform(1.0, 12.0)
        bearing = yaw + rng.uniform(-1.0, 1.0) * math.radians(hfov_deg / 2 + 5)
        xy = cam_xy + dist * np.array([math.cos(bearing), math.sin(bearing)])
        if sim.spec.is_free(xy, 0.6)[0]:
            return T, (xy[0], xy[1], rng.uniform(-np.pi, np.pi)), dist
    raise RuntimeError(f"world seed {sim.seed}: no free camera and Husky poses")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=150, help="frames")
    ap.add_argument("--seed", type=int, default=940000, help="first world seed (held out from training)")
    ap.add_argument("--frames-per-world", type=int, default=10)
    ap.add_argument("--negative-fraction", type=float, default=0.15)
    ap.add_argument("--jitter", action="store_true", help="the dataset's colour jitter on both images")
    args = ap.parse_args()
    cfg = load_config()
    rc = cfg.sim.rgbd
    det = Detector.from_config(cfg.perception.detector.model_copy(update={"score_threshold": 0.001}))
    out = {k: {"gt": [], "boxes": [], "scores": []} for k in ("renderer", "rays")}
    husky_mad, world_mad, distances = [], [], []
    done, w = 0, 0
    while done < args.n:
        seed = args.seed + w
        w += 1
        world = cfg.sim.world.model_copy(update={"scenario": SCENARIOS[seed % len(SCENARIOS)]})
        sim = Simulation(cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"world": world})}), seed,
                         horizon_s=1.0, sensors=frozenset())
        rng, jitter_rng = np.random.default_rng([seed, 39]), np.random.default_rng([seed, 40])
        caster = sim.visual_caster()
        shader, info = sim.colour_shader(caster), sim.rgbd.info
        rays = pixel_rays(info)
        z = pb.getBasePositionAndOrientation(sim.husky.body_id, physicsClientId=sim.client)[0][2]
        for _ in range(min(args.frames_per_world, args.n - done)):
            negative = bool(rng.random() < args.negative_fraction)
            for _ in range(50):
                T, (x, y, yaw), dist = _poses(sim, rng, negative, rc.hfov_deg)
                pb.resetBasePositionAndOrientation(sim.husky.body_id, [x, y, z], pb.getQuaternionFromEuler([0, 0, yaw]),
                                                   physicsClientId=sim.client)
                rgb_r, _, seg_r = render(sim.client, info, T, rc.near_m, RENDER_FAR_M)
                visible = int(np.sum(seg_r == sim.husky.body_id))
                if negative or visible >= 30:
                    break
            _, seg_e, rgb_e = cast_image(caster, info, rays, T, rc.near_m, RENDER_FAR_M, shader)
            err = np.abs(rgb_r.astype(int) - rgb_e.astype(int))
            on = seg_r == sim.husky.body_id
            if on.any():
                husky_mad.append(float(err[on].mean()))
            world_mad.append(float(err[~on].mean()))
            distances.append(dist)
            jitter_seed = int(jitter_rng.integers(2**31))  # its own stream: the poses are the same either way
            for name, rgb, seg in (("renderer", rgb_r, seg_r), ("rays", rgb_e, seg_e)):
                if args.jitter:
                    rgb = colour_jitter(rgb, np.random.default_rng(jitter_seed))
                dets = det.detect(Image(0.0, rgb))
                out[name]["gt"].append(_box(seg == sim.husky.body_id))
                out[name]["boxes"].append(np.array([d.box_xyxy for d in dets]).reshape(-1, 4))
                out[name]["scores"].append(np.array([d.score for d in dets]))
            done += 1
        sim.close()
    thr = cfg.perception.detector.score_threshold
    results: dict = {"n_frames": done, "seed": args.seed, "jitter": args.jitter, "n_worlds": w, "score_threshold": thr,
                     "husky_mad_mean": float(np.mean(husky_mad)), "husky_mad_p95": float(np.percentile(husky_mad, 95)),
                     "world_mad_mean": float(np.mean(world_mad)), "world_mad_max": float(np.max(world_mad))}
    rows = []
    for name, o in out.items():
        m = evaluate(o["gt"], o["boxes"], o["scores"], thr)
        results[name] = m.to_dict()
        rows.append([name, m.ap50, m.ap50_95, m.precision, m.recall, m.n_boxes])
    print(f"{done} frames from world seeds {args.seed}-{args.seed + w - 1}, shipped model, threshold {thr}\n")
    print(markdown_table(["colour", "AP50", "AP50:95", "precision", "recall", "boxes"], rows))
    print(f"\nper-frame MAD (0-255) renderer vs rays: Husky pixels mean {results['husky_mad_mean']:.3f} "
          f"(p95 {results['husky_mad_p95']:.3f}), the rest mean {results['world_mad_mean']:.3f} "
          f"(max {results['world_mad_max']:.3f})")
    print(f"\nsaved {save_results('detector_colour_jitter' if args.jitter else 'detector_colour', results)}")


if __name__ == "__main__":
    main()
