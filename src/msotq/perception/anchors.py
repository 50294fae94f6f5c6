"""Anchor boxes by k-means on the training boxes with the IoU distance (YOLOv2's d = 1 − IoU).

Pure NumPy, so that it runs without torch. Boxes and anchors are (w, h) pairs compared as if
they shared a centre.
"""

from __future__ import annotations

import numpy as np


def wh_iou(wh: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """(N, K) IoU of centred boxes (N, 2) against anchors (K, 2)."""
    inter = np.minimum(wh[:, None, 0], anchors[None, :, 0]) * np.minimum(wh[:, None, 1], anchors[None, :, 1])
    union = wh[:, None].prod(-1) + anchors[None].prod(-1) - inter
    return inter / union


def kmeans_anchors(wh: np.ndarray, k: int = 6, seed: int = 0, iters: int = 300) -> np.ndarray:
    """k anchors sorted by area; k-means++ start, then Lloyd steps on d = 1 − IoU (median update)."""
    wh = np.asarray(wh, dtype=np.float64)
    if wh.ndim != 2 or wh.shape[1] != 2 or len(wh) < k:
        raise ValueError(f"kmeans_anchors: need at least {k} (w, h) boxes, got shape {wh.shape}")
    rng = np.random.default_rng(seed)
    centres = [wh[rng.integers(len(wh))]]
    for _ in range(1, k):
        d = 1.0 - wh_iou(wh, np.array(centres)).max(1)
        centres.append(wh[rng.choice(len(wh), p=d**2 / (d**2).sum())])
    anchors = np.array(centres)
    for _ in range(iters):
        assign = wh_iou(wh, anchors).argmax(1)
        new = np.array([np.median(wh[assign == j], 0) if np.any(assign == j) else anchors[j] for j in range(k)])
        if np.allclose(new, anchors):
            break
        anchors = new
    return anchors[np.argsort(anchors.prod(1))]


def mean_best_iou(wh: np.ndarray, anchors: np.ndarray) -> float:
    return float(wh_iou(np.asarray(wh, float), np.asarray(anchors, float)).max(1).mean())
