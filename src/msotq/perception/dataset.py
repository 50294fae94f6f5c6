"""Rendered detector data: RGB(-D) frames from the A1's camera pose with exact Husky boxes.

Each world seed builds one world; its frames vary the camera and Husky poses, an occluding box and
the lighting, with boxes from pybullet's segmentation mask (ground truth for training only).
`write_dataset` writes `images/` and `labels/` (YOLO "0 cx cy w h", empty = negative) per split,
`frames.jsonl` (one record per frame) and `dataset.json` (parameters and world seeds).
"""

from __future__ import annotations

import json
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import pybullet as pb
import pybullet_data

from msotq.config.sim import RgbdConfig, WorldConfig
from msotq.perception.camera_model import (R_body_optical, camera_info, depth_from_buffer,
                                            projection_matrix, view_matrix)
from msotq.sim.robots import load_husky
from msotq.sim.world_spec import build_world_spec, spawn_world

# The Husky's chassis box (from its URDF's link AABBs at the identity pose): the centre lies
# this high above base_footprint, which sits on the ground.
HUSKY_CENTRE_HEIGHT_M = 0.201
HUSKY_SIZE_M = (1.01, 0.69, 0.41)
CAMERA_HEIGHT_RANGE_M = (0.30, 0.45)  # A1 trunk at 0.30 m plus the camera mount, while trotting


@dataclass(frozen=True)
class RenderedFrame:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth_m: np.ndarray | None  # (H, W) float32, NaN where nothing is hit
    husky_mask: np.ndarray  # (H, W) bool
    box_xyxy: np.ndarray | None  # exact box of the visible Husky pixels; None if under the minimum
    visible_px: int
    T_world_optical: np.ndarray  # (4, 4) camera pose (ground truth, for evaluation)
    husky_centre_world_m: np.ndarray  # (3,) ground truth
    distance_m: float


def procedural_texture(rng: np.random.Generator, size_px: int) -> np.ndarray:
    """A random RGB texture: blotches, stripes or checks over a base colour, with grain."""
    base = rng.uniform(40, 220, size=3)
    yy, xx = np.mgrid[0:size_px, 0:size_px] / size_px
    kind = rng.integers(3)
    if kind == 0:
        low = rng.uniform(-1, 1, size=(8, 8))
        pattern = cv2.resize(low, (size_px, size_px), interpolation=cv2.INTER_CUBIC)
    elif kind == 1:
        f = rng.uniform(3, 12)
        pattern = np.sin(2 * np.pi * f * (xx * math.cos(rng.uniform(0, np.pi)) + yy))
    else:
        n = int(rng.integers(2, 8))
        pattern = ((np.floor(xx * n) + np.floor(yy * n)) % 2) * 2.0 - 1.0
    amp = rng.uniform(15, 60, size=3)
    img = base + pattern[..., None] * amp + rng.normal(0, rng.uniform(2, 12), size=(size_px, size_px, 3))
    return np.clip(img, 0, 255).astype(np.uint8)


def _box_body(client: int, half_extents: np.ndarray, pos: np.ndarray, yaw: float, rgba: list[float]) -> int:
    col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half_extents.tolist(), physicsClientId=client)
    vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half_extents.tolist(), rgbaColor=rgba,
                               physicsClientId=client)
    return pb.createMultiBody(0, col, vis, pos.tolist(), pb.getQuaternionFromEuler([0, 0, yaw]),
                              physicsClientId=client)


SCENARIOS = ("default", "corridor", "blocks", "open")


class SceneRenderer:
    """One pybullet world per seed with the Husky and an occluder: the mission's (`source="sim"`, the
    scenario cycling with the seed) or an arena of textured boxes that widens the training data."""

    def __init__(self, world: WorldConfig, rgbd: RgbdConfig, seed: int, texture_dir: Path,
                 source: str = "sim") -> None:
        self.rgbd = rgbd
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.client = pb.connect(pb.DIRECT)
        self.info = camera_info(rgbd.width, rgbd.height, rgbd.hfov_deg)
        self._proj = projection_matrix(rgbd.width, rgbd.height, rgbd.hfov_deg, rgbd.near_m, rgbd.far_m)
        self._obstacles_xy: list[tuple[np.ndarray, np.ndarray]] = []  # (centre, half extent) boxes
        self.half_arena_m = world.arena_size_m / 2.0
        self._textures = self._make_textures(world.texture_px, texture_dir)
        self._spec = None
        if source == "sim":
            self._build_sim_world(world, texture_dir)
        elif source == "boxes":
            self._build_world(world)
        else:
            raise ValueError(f"SceneRenderer: source must be 'sim' or 'boxes', got {source!r}")
        self.husky = load_husky(self.client, (0.0, 0.0)).body_id
        self.occluder = _box_body(self.client, np.array([0.25, 0.25, 0.4]), np.array([0, 0, -50.0]), 0.0,
                                  [1, 1, 1, 1])

    def close(self) -> None:
        pb.disconnect(self.client)

    def _make_textures(self, size_px: int, texture_dir: Path) -> list[int]:
        ids = []
        for k in range(6):
            path = texture_dir / f"tex_{self.seed}_{k}.png"
            cv2.imwrite(str(path), procedural_texture(self.rng, size_px))
            ids.append(pb.loadTexture(str(path), physicsClientId=self.client))
        return ids

    def _texture(self, body: int) -> None:
        pb.changeVisualShape(body, -1, textureUniqueId=int(self.rng.choice(self._textures)),
                             rgbaColor=[1, 1, 1, 1], physicsClientId=self.client)

    def _build_world(self, world: WorldConfig) -> None:
        c, rng, h = self.client, self.rng, self.half_arena_m
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
        plane = pb.loadURDF("plane.urdf", physicsClientId=c)
        if rng.random() < 0.8:
            self._texture(plane)
        # Walls built from short segments so that a texture is not stretched along a wall.
        n_seg = int(math.ceil(2 * h / world.wall_segment_m))
        seg = 2 * h / n_seg
        wall_tex = int(rng.choice(self._textures))
        for sign in (1.0, -1.0):
            for k in range(n_seg):
                along = -h + (k + 0.5) * seg
                z = world.wall_height_m / 2
                for pos, half in (([along, sign * h, z], [seg / 2, 0.1, z]), ([sign * h, along, z], [0.1, seg / 2, z])):
                    b = _box_body(c, np.array(half), np.array(pos), 0.0, [1, 1, 1, 1])
                    pb.changeVisualShape(b, -1, textureUniqueId=wall_tex, physicsClientId=c)
        n_blocks = world.n_blocks if world.scenario != "open" else 0
        for _ in range(n_blocks):
            half = np.array([rng.uniform(0.2, 1.0), rng.uniform(0.2, 1.0), rng.uniform(0.2, 0.8)])
            xy = rng.uniform(-h + 1.5, h - 1.5, size=2)
            b = _box_body(c, half, np.array([xy[0], xy[1], half[2]]), 0.0, [1, 1, 1, 1])
            self._texture(b)
            self._obstacles_xy.append((xy, half[:2]))

    def _build_sim_world(self, world: WorldConfig, texture_dir: Path) -> None:
        cfg = world.model_copy(update={"scenario": SCENARIOS[self.seed % len(SCENARIOS)]})
        self._spec = build_world_spec(cfg, self.seed)
        self.half_arena_m = self._spec.arena_size_m / 2.0
        spawn_world(self.client, self._spec, self.rng, texture_px=world.texture_px,
                    texture_cache_dir=texture_dir / "sim")

    def _free(self, xy: np.ndarray, radius_m: float) -> bool:
        if self._spec is not None:
            return bool(self._spec.is_free(xy, radius_m)[0])
        if np.any(np.abs(xy) > self.half_arena_m - 0.2 - radius_m):
            return False
        return all(np.any(np.abs(xy - c) > half + radius_m) for c, half in self._obstacles_xy)

    def _sample_poses(self, negative: bool, distance_range_m: tuple[float, float]
                      ) -> tuple[np.ndarray, float, np.ndarray, float, float]:
        rng = self.rng
        for _ in range(200):
            cam_xy = rng.uniform(-self.half_arena_m + 1, self.half_arena_m - 1, size=2)
            if not self._free(cam_xy, 0.4):
                continue
            cam_yaw = rng.uniform(-np.pi, np.pi)
            if negative:
                return cam_xy, cam_yaw, np.array([500.0, 500.0]), 0.0, 0.0
            dist = rng.uniform(*distance_range_m)
            bearing = cam_yaw + rng.uniform(-1.0, 1.0) * math.radians(self.rgbd.hfov_deg / 2 + 5)
            husky_xy = cam_xy + dist * np.array([math.cos(bearing), math.sin(bearing)])
            if self._free(husky_xy, 0.6):
                return cam_xy, cam_yaw, husky_xy, rng.uniform(-np.pi, np.pi), dist
        raise RuntimeError(f"world seed {self.seed}: no free camera/Husky placement found")

    def _place_occluder(self, cam_xy: np.ndarray, husky_xy: np.ndarray) -> None:
        rng, c = self.rng, self.client
        if rng.random() < 0.3 and np.linalg.norm(husky_xy - cam_xy) > 2.0:
            d = husky_xy - cam_xy
            dist = float(np.linalg.norm(d))
            normal = np.array([-d[1], d[0]]) / dist
            xy = cam_xy + d * rng.uniform(0.3, 0.8) + normal * rng.uniform(-0.8, 0.8)
            z_half = rng.uniform(0.15, 0.5)
            pb.removeBody(self.occluder, physicsClientId=c)
            half = np.array([rng.uniform(0.1, 0.5), rng.uniform(0.1, 0.5), z_half])
            self.occluder = _box_body(c, half, np.array([xy[0], xy[1], z_half]), rng.uniform(0, np.pi),
                                      [1, 1, 1, 1])
            self._texture(self.occluder)
        else:
            pb.resetBasePositionAndOrientation(self.occluder, [0, 0, -50.0], [0, 0, 0, 1],
                                               physicsClientId=c)

    def render(self, negative: bool, with_depth: bool = False, min_visible_px: int = 30,
               jitter: bool = True, distance_range_m: tuple[float, float] = (1.0, 12.0),
               camera_height_range_m: tuple[float, float] = CAMERA_HEIGHT_RANGE_M) -> RenderedFrame:
        """One frame; a positive one whose Husky shows under `min_visible_px` pixels is re-drawn, so no
        frame holds an unlabelled sliver and the share of negatives is the one asked for."""
        rng, c = self.rng, self.client
        for _ in range(50):
            cam_xy, cam_yaw, husky_xy, husky_yaw, dist = self._sample_poses(negative, distance_range_m)
            pb.resetBasePositionAndOrientation(self.husky, [husky_xy[0], husky_xy[1], 0.003],
                                               pb.getQuaternionFromEuler([0, 0, husky_yaw]),
                                               physicsClientId=c)
            self._place_occluder(cam_xy, husky_xy)
            cam_z = rng.uniform(*camera_height_range_m)
            R_world_body = _rpy(rng.normal(0, 0.03), rng.normal(0, 0.05), cam_yaw)
            T_world_optical = np.eye(4)
            T_world_optical[:3, :3] = R_world_body @ R_body_optical
            T_world_optical[:3, 3] = [cam_xy[0], cam_xy[1], cam_z]
            rgb, depth, seg = self._capture(T_world_optical, with_depth)
            mask = (seg >= 0) & ((seg & 0xFFFFFF) == self.husky)
            visible = int(mask.sum())
            if visible < min_visible_px and (visible > 0 or not negative):
                continue
            box = None
            if visible:
                ys, xs = np.nonzero(mask)
                box = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=np.float64)
            if jitter:
                rgb = colour_jitter(rgb, rng)
            centre = np.array([husky_xy[0], husky_xy[1], HUSKY_CENTRE_HEIGHT_M])
            return RenderedFrame(rgb, depth, mask, box, visible, T_world_optical, centre, dist)
        raise RuntimeError(f"world seed {self.seed}: could not render a frame with a clear label")

    def _capture(self, T_world_optical: np.ndarray, with_depth: bool) -> tuple:
        rng = self.rng
        elev, azim = rng.uniform(0.3, 1.4), rng.uniform(-np.pi, np.pi)
        light_dir = [math.cos(elev) * math.cos(azim), math.cos(elev) * math.sin(azim), math.sin(elev)]
        w, h = self.rgbd.width, self.rgbd.height
        out = pb.getCameraImage(
            w, h, view_matrix(T_world_optical), self._proj,
            lightDirection=light_dir, lightColor=np.clip(rng.normal(1.0, 0.08, 3), 0.7, 1.0).tolist(),
            lightDistance=10.0, shadow=int(rng.random() < 0.5),
            lightAmbientCoeff=rng.uniform(0.35, 0.7), lightDiffuseCoeff=rng.uniform(0.3, 0.7),
            lightSpecularCoeff=rng.uniform(0.0, 0.3),
            renderer=pb.ER_TINY_RENDERER, flags=pb.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
            physicsClientId=self.client)
        rgb = np.asarray(out[2], dtype=np.uint8).reshape(h, w, 4)[..., :3].copy()
        depth = depth_from_buffer(np.asarray(out[3]).reshape(h, w), self.rgbd.near_m, self.rgbd.far_m) \
            if with_depth else None
        seg = np.asarray(out[4], dtype=np.int64).reshape(h, w)
        return rgb, depth, seg


def _rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    return np.array(pb.getMatrixFromQuaternion(pb.getQuaternionFromEuler([roll, pitch, yaw]))).reshape(3, 3)


def colour_jitter(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Camera-like variation: per-channel gain, gamma, sensor noise and, sometimes, blur."""
    img = rgb.astype(np.float32) / 255.0
    img = img * rng.uniform(0.85, 1.15, size=3) * rng.uniform(0.8, 1.2)
    img = np.clip(img, 0, 1) ** rng.uniform(0.8, 1.25)
    img = img * 255.0 + rng.normal(0, rng.uniform(0, 4), size=img.shape)
    out = np.clip(img, 0, 255).astype(np.uint8)
    if rng.random() < 0.2:
        out = cv2.GaussianBlur(out, (3, 3), 0)
    return out


def yolo_label(box_xyxy: np.ndarray | None, width: int, height: int) -> str:
    if box_xyxy is None:
        return ""
    x0, y0, x1, y1 = box_xyxy
    return f"0 {(x0 + x1) / 2 / width:.6f} {(y0 + y1) / 2 / height:.6f} " \
           f"{(x1 - x0) / width:.6f} {(y1 - y0) / height:.6f}\n"


def split_of(world_index: int, val_every: int) -> str:
    """Whole worlds go to validation, so that no validation frame shares a world with training."""
    return "val" if val_every > 0 and world_index % val_every == val_every - 1 else "train"


def write_dataset(world: WorldConfig, rgbd: RgbdConfig, n_frames: int, seed: int, out_dir: Path,
                  frames_per_world: int = 20, val_every: int = 10, negative_fraction: float = 0.15,
                  source: str = "sim", progress: Callable[[int], None] | None = None) -> dict:
    """Render `n_frames` frames from worlds seed, seed+1, ...; returns the summary it writes."""
    for split in ("train", "val"):
        (out_dir / "images" / split).mkdir(parents=True, exist_ok=True)
        (out_dir / "labels" / split).mkdir(parents=True, exist_ok=True)
    n_worlds = int(math.ceil(n_frames / frames_per_world))
    seeds: dict[str, list[int]] = {"train": [], "val": []}
    counts = {"train": 0, "val": 0, "negative": 0}
    done = 0
    with tempfile.TemporaryDirectory() as tex_dir, open(out_dir / "frames.jsonl", "w") as log:
        for w in range(n_worlds):
            world_seed = seed + w
            split = split_of(w, val_every)
            seeds[split].append(world_seed)
            scene = SceneRenderer(world, rgbd, world_seed, Path(tex_dir), source)
            try:
                for k in range(min(frames_per_world, n_frames - done)):
                    negative = bool(scene.rng.random() < negative_fraction)
                    f = scene.render(negative)
                    name = f"{world_seed:06d}_{k:03d}"
                    cv2.imwrite(str(out_dir / "images" / split / f"{name}.png"), f.rgb[..., ::-1])
                    (out_dir / "labels" / split / f"{name}.txt").write_text(
                        yolo_label(f.box_xyxy, rgbd.width, rgbd.height))
                    counts[split] += 1
                    counts["negative"] += int(f.box_xyxy is None)
                    log.write(json.dumps({
                        "name": name, "split": split, "world_seed": world_seed,
                        "box_xyxy": None if f.box_xyxy is None else f.box_xyxy.tolist(),
                        "visible_px": f.visible_px, "distance_m": round(f.distance_m, 3), "source": source}) + "\n")
                    done += 1
                    if progress:
                        progress(1)
            finally:
                scene.close()
    summary = {"n_frames": done, "seed": seed, "source": source, "frames_per_world": frames_per_world, "val_every": val_every,
               "negative_fraction": negative_fraction, "width": rgbd.width, "height": rgbd.height,
               "counts": counts, "world_seeds": seeds}
    (out_dir / "dataset.json").write_text(json.dumps(summary, indent=1))
    return summary
