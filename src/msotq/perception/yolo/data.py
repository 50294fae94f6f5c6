"""Training samples from a YOLO-format folder, with mosaic, scale/translate, flip and HSV jitter.

NumPy and OpenCV only; `collate` turns samples into torch tensors. Boxes are xyxy pixels of
the network input.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from msotq.errors import DataError
from msotq.perception.detector import letterbox

PAD_VALUE = 114


def read_split(data_dir: Path, split: str) -> tuple[list[Path], list[np.ndarray]]:
    """Image paths of a split and their boxes (K, 4) xyxy in image pixels."""
    img_dir = data_dir / "images" / split
    if not img_dir.is_dir():
        raise DataError(f"{img_dir}: no such folder (expected DIR/images/{split} from `msotq detector dataset`)")
    images = sorted(img_dir.glob("*.png")) + sorted(img_dir.glob("*.jpg"))
    boxes = []
    for p in images:
        lab = data_dir / "labels" / split / (p.stem + ".txt")
        img_wh = image_size(p)
        rows = []
        if lab.exists():
            for ln, line in enumerate(lab.read_text().splitlines()):
                if not line.strip():
                    continue
                parts = line.split()
                try:
                    _, cx, cy, w, h = (float(v) for v in parts)
                except ValueError as e:
                    raise DataError(f"{lab}: line {ln + 1}: expected 'class cx cy w h', got {line!r}") from e
                rows.append([(cx - w / 2) * img_wh[0], (cy - h / 2) * img_wh[1],
                             (cx + w / 2) * img_wh[0], (cy + h / 2) * img_wh[1]])
        boxes.append(np.array(rows, dtype=np.float64).reshape(-1, 4))
    if not images:
        raise DataError(f"{img_dir}: no .png or .jpg images")
    return images, boxes


def image_size(path: Path) -> tuple[int, int]:
    # PNG header holds width and height at bytes 16..24; avoids decoding every image twice.
    if path.suffix == ".png":
        head = path.read_bytes()[:24]
        return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    img = cv2.imread(str(path))
    return img.shape[1], img.shape[0]


def load_rgb(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise DataError(f"{path}: cannot decode image")
    return img[..., ::-1]


def augment_hsv(img: np.ndarray, rng: np.random.Generator, h: float = 0.015, s: float = 0.7,
                v: float = 0.4) -> np.ndarray:
    gains = rng.uniform(-1, 1, 3) * [h, s, v] + 1
    hue, sat, val = cv2.split(cv2.cvtColor(img, cv2.COLOR_RGB2HSV))
    x = np.arange(256, dtype=np.float64)
    lut_h = ((x * gains[0]) % 180).astype(np.uint8)
    lut_s = np.clip(x * gains[1], 0, 255).astype(np.uint8)
    lut_v = np.clip(x * gains[2], 0, 255).astype(np.uint8)
    hsv = cv2.merge((cv2.LUT(hue, lut_h), cv2.LUT(sat, lut_s), cv2.LUT(val, lut_v)))
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


def _affine_boxes(boxes: np.ndarray, M: np.ndarray, out_hw: tuple[int, int]) -> np.ndarray:
    if not len(boxes):
        return boxes
    corners = boxes[:, [0, 1, 2, 1, 2, 3, 0, 3]].reshape(-1, 2)
    xy = (np.c_[corners, np.ones(len(corners))] @ M.T).reshape(-1, 8)
    new = np.c_[xy[:, 0::2].min(1), xy[:, 1::2].min(1), xy[:, 0::2].max(1), xy[:, 1::2].max(1)]
    area_before = (new[:, 2] - new[:, 0]) * (new[:, 3] - new[:, 1])
    new[:, [0, 2]] = new[:, [0, 2]].clip(0, out_hw[1])
    new[:, [1, 3]] = new[:, [1, 3]].clip(0, out_hw[0])
    w, h = new[:, 2] - new[:, 0], new[:, 3] - new[:, 1]
    # Keep a box only where enough of it stays in view to be recognisable.
    keep = (w > 2) & (h > 2) & (w * h > 0.25 * np.maximum(area_before, 1e-9))
    return new[keep]


def random_affine(img: np.ndarray, boxes: np.ndarray, out_hw: tuple[int, int], rng: np.random.Generator,
                  scale: tuple[float, float], translate: float, centre_xy: tuple[float, float]) -> tuple:
    """Scale about `centre_xy` of `img`, put it at the output centre, and shift by ±translate."""
    s = rng.uniform(*scale)
    tx = out_hw[1] / 2 + rng.uniform(-translate, translate) * out_hw[1]
    ty = out_hw[0] / 2 + rng.uniform(-translate, translate) * out_hw[0]
    M = np.array([[s, 0, tx - s * centre_xy[0]], [0, s, ty - s * centre_xy[1]]])
    out = cv2.warpAffine(img, M, (out_hw[1], out_hw[0]), flags=cv2.INTER_LINEAR,
                         borderValue=(PAD_VALUE,) * 3)
    return out, _affine_boxes(boxes, M, out_hw)


class TrainSamples:
    """Indexable augmented samples: (RGB uint8 (H, W, 3) at the network input, boxes (K, 4))."""

    def __init__(self, images: list[Path], boxes: list[np.ndarray], input_hw: tuple[int, int],
                 augment: bool, mosaic_p: float = 1.0) -> None:
        self.images, self.boxes, self.input_hw = images, boxes, input_hw
        self.augment, self.mosaic_p = augment, mosaic_p

    def __len__(self) -> int:
        return len(self.images)

    def _letterboxed(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        img, ratio, pad = letterbox(load_rgb(self.images[i]), self.input_hw)
        return img, self.boxes[i] * ratio + np.array([pad[0], pad[1], pad[0], pad[1]])

    def get(self, i: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        h, w = self.input_hw
        if not self.augment:
            return self._letterboxed(i)
        if rng.random() < self.mosaic_p:
            img, boxes = self._mosaic(i, rng)
            img, boxes = random_affine(img, boxes, self.input_hw, rng, (0.5, 1.5), 0.1, (w, h))
        else:
            img, boxes = self._letterboxed(i)
            img, boxes = random_affine(img, boxes, self.input_hw, rng, (0.6, 1.4), 0.1, (w / 2, h / 2))
        img = augment_hsv(img, rng)
        if rng.random() < 0.5:
            img = np.ascontiguousarray(img[:, ::-1])
            boxes = np.c_[w - boxes[:, 2], boxes[:, 1], w - boxes[:, 0], boxes[:, 3]] if len(boxes) else boxes
        return img, boxes

    def _mosaic(self, i: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Four images around a random centre of a (2H, 2W) canvas (YOLOv4's mosaic)."""
        h, w = self.input_hw
        xc, yc = int(rng.uniform(0.5 * w, 1.5 * w)), int(rng.uniform(0.5 * h, 1.5 * h))
        canvas = np.full((2 * h, 2 * w, 3), PAD_VALUE, np.uint8)
        all_boxes = []
        for q, j in enumerate([i, *rng.integers(0, len(self), 3)]):
            img, boxes = self._letterboxed(int(j))
            ih, iw = img.shape[:2]
            x0, y0 = (xc - iw, yc - ih) if q == 0 else (xc, yc - ih) if q == 1 else \
                (xc - iw, yc) if q == 2 else (xc, yc)
            cx0, cy0 = max(x0, 0), max(y0, 0)
            cx1, cy1 = min(x0 + iw, 2 * w), min(y0 + ih, 2 * h)
            canvas[cy0:cy1, cx0:cx1] = img[cy0 - y0:cy1 - y0, cx0 - x0:cx1 - x0]
            if len(boxes):
                b = boxes + np.array([x0, y0, x0, y0])
                b_clip = np.c_[b[:, [0, 2]].clip(cx0, cx1)[:, :1], b[:, [1, 3]].clip(cy0, cy1)[:, :1],
                               b[:, [0, 2]].clip(cx0, cx1)[:, 1:], b[:, [1, 3]].clip(cy0, cy1)[:, 1:]]
                area = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
                area_c = (b_clip[:, 2] - b_clip[:, 0]).clip(0) * (b_clip[:, 3] - b_clip[:, 1]).clip(0)
                all_boxes.append(b_clip[area_c > 0.25 * area])
        boxes = np.concatenate(all_boxes) if all_boxes else np.zeros((0, 4))
        return canvas, boxes


def collate(samples: list[tuple[np.ndarray, np.ndarray]]):
    """Images (B, 3, H, W) float in [0, 1] and targets (M, 5): batch index, x0 y0 x1 y1."""
    import torch

    imgs = torch.from_numpy(np.stack([s[0] for s in samples])).permute(0, 3, 1, 2).float().div_(255.0)
    rows = [np.c_[np.full(len(b), k), b] for k, (_, b) in enumerate(samples) if len(b)]
    targets = torch.from_numpy(np.concatenate(rows)).float() if rows else torch.zeros((0, 5))
    return imgs, targets


def epoch_batches(n: int, batch: int, rng: np.random.Generator) -> list[np.ndarray]:
    order = rng.permutation(n)
    return [order[k:k + batch] for k in range(0, n - batch + 1, batch)] or [order]


def n_batches(n: int, batch: int) -> int:
    return max(1, math.floor(n / batch))
