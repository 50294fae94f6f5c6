"""Keeping the target's identity: the nearest-unambiguous rule and a colour-histogram appearance model.

Continuity picks the candidate nearest the track's prediction, but only when the runner-up lies a
margin farther (else none: the track coasts), and never one standing in front of the prediction. Appearance, a hue-saturation histogram of the box learnt
on confident fixes, drops boxes unlike the target and breaks ties between look-alikes when it can.
"""

from __future__ import annotations

import cv2
import numpy as np

HIST_BINS = (16, 8)  # hue, saturation


def nearest_unambiguous(distances_m: np.ndarray, margin_m: float) -> int | None:
    """Index of the smallest distance when the next one exceeds it by `margin_m`, else None."""
    d = np.asarray(distances_m, dtype=np.float64)
    if d.size == 0:
        return None
    order = np.argsort(d, kind="stable")
    if d.size > 1 and d[order[1]] - d[order[0]] < margin_m:
        return None
    return int(order[0])


def hides(candidate_xy: np.ndarray, guess_xy: np.ndarray, eye_xy: np.ndarray, half_diagonal_m: float) -> bool:
    """Whether a candidate stands in front of the track's prediction as seen from `eye_xy`: nearer by more
    than the target's half diagonal, its silhouette over the target's. An occluder, not the target."""
    a = np.asarray(candidate_xy, dtype=np.float64)[:2] - eye_xy
    b = np.asarray(guess_xy, dtype=np.float64)[:2] - eye_xy
    ra, rb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if not (np.isfinite(rb) and 1e-6 < ra < rb - half_diagonal_m):
        return False
    return abs(float(a[0] * b[1] - a[1] * b[0])) / ra < 2.0 * half_diagonal_m


def colour_histogram(rgb: np.ndarray, box_xyxy: np.ndarray, shrink: float = 0.15) -> np.ndarray | None:
    """The box's (shrunk by `shrink` per side) normalised hue-saturation histogram, or None if empty."""
    h, w = rgb.shape[:2]
    x0, y0, x1, y1 = np.asarray(box_xyxy, dtype=np.float64)
    dx, dy = (x1 - x0) * shrink, (y1 - y0) * shrink
    c0, c1 = int(np.clip(x0 + dx, 0, w)), int(np.clip(np.ceil(x1 - dx), 0, w))
    r0, r1 = int(np.clip(y0 + dy, 0, h)), int(np.clip(np.ceil(y1 - dy), 0, h))
    if c1 - c0 < 2 or r1 - r0 < 2 or rgb.ndim != 3:
        return None
    hsv = cv2.cvtColor(np.ascontiguousarray(rgb[r0:r1, c0:c1]), cv2.COLOR_RGB2HSV)
    hist = cv2.calcHist([hsv], [0, 1], None, list(HIST_BINS), [0, 180, 0, 256]).astype(np.float64).ravel()
    total = float(hist.sum())
    return hist / total if total > 0 else None


def similarity(a: np.ndarray, b: np.ndarray) -> float:
    """Bhattacharyya coefficient of two normalised histograms: 1 the same, 0 disjoint."""
    return float(np.sum(np.sqrt(np.maximum(a, 0.0) * np.maximum(b, 0.0))))


class AppearanceModel:
    """The track's running colour histogram, learnt only from confident fixes."""

    def __init__(self, rate: float, learn_fixes: int) -> None:
        self.rate = rate
        self.learn_fixes = learn_fixes
        self.hist: np.ndarray | None = None
        self.n_updates = 0

    @property
    def ready(self) -> bool:
        return self.hist is not None and self.n_updates >= self.learn_fixes

    def similarity(self, hist: np.ndarray | None) -> float:
        """How like the track a histogram is (1.0 while the model is not ready or without one)."""
        if not self.ready or hist is None:
            return 1.0
        return similarity(self.hist, hist)

    def update(self, hist: np.ndarray | None) -> None:
        if hist is None:
            return
        self.hist = hist.copy() if self.hist is None else (1.0 - self.rate) * self.hist + self.rate * hist
        self.n_updates += 1

    def reset(self) -> None:
        self.hist, self.n_updates = None, 0
