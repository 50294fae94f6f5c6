"""ORB features with grid bucketing, stereo matching (eq. 7-8) and triangulation (eq. 9).

Pure functions over grey images and arrays; `msotq.slam.vo.StereoVO` strings them together.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from msotq.config.vo import OrbConfig, StereoMatchConfig


def to_grey(img: np.ndarray) -> np.ndarray:
    """Grey images pass through; colour (RGB, as our messages carry it) is converted."""
    if img.ndim == 2:
        return img
    return cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)


@dataclass(frozen=True)
class Features:
    """Keypoints (N, 2) in pixels, their pyramid octave, response and 32-byte ORB descriptors."""

    xy_px: np.ndarray
    octave: np.ndarray
    response: np.ndarray
    descriptors: np.ndarray  # (N, 32) uint8

    def __len__(self) -> int:
        return int(self.xy_px.shape[0])

    @staticmethod
    def empty() -> "Features":
        return Features(np.zeros((0, 2)), np.zeros(0, int), np.zeros(0), np.zeros((0, 32), np.uint8))


class OrbDetector:
    """`cv2.ORB` in a scale pyramid; each grid cell keeps its strongest keypoints only."""

    def __init__(self, cfg: OrbConfig) -> None:
        self.cfg = cfg
        # Detect more than needed so that bucketing has something to choose from.
        self._orb = cv2.ORB_create(nfeatures=int(cfg.n_features * 2), scaleFactor=cfg.scale_factor,
                                   nlevels=cfg.n_levels, edgeThreshold=cfg.edge_threshold_px,
                                   patchSize=31, fastThreshold=cfg.fast_threshold,
                                   scoreType=cv2.ORB_FAST_SCORE)

    def detect(self, grey: np.ndarray, mask: np.ndarray | None = None) -> Features:
        kps, desc = self._orb.detectAndCompute(grey, mask)
        if not kps or desc is None:
            return Features.empty()
        xy = np.array([k.pt for k in kps], dtype=np.float64)
        resp = np.array([k.response for k in kps])
        octave = np.array([k.octave for k in kps], dtype=int)
        keep = bucket(xy, resp, grey.shape, self.cfg.grid_cols, self.cfg.grid_rows, self.cfg.n_features)
        return Features(xy[keep], octave[keep], resp[keep], desc[keep])


def bucket(xy_px: np.ndarray, response: np.ndarray, shape: tuple[int, ...], cols: int, rows: int,
           n_total: int) -> np.ndarray:
    """Indices of at most n_total / (cols*rows) strongest points per grid cell."""
    if len(xy_px) == 0:
        return np.zeros(0, dtype=int)
    h, w = shape[:2]
    per_cell = max(1, int(np.ceil(n_total / (cols * rows))))
    cx = np.clip((xy_px[:, 0] * cols / w).astype(int), 0, cols - 1)
    cy = np.clip((xy_px[:, 1] * rows / h).astype(int), 0, rows - 1)
    cell = cy * cols + cx
    order = np.lexsort((-response, cell))  # by cell, strongest first
    sorted_cell = cell[order]
    start = np.searchsorted(sorted_cell, sorted_cell, side="left")
    rank = np.arange(len(order)) - start
    return np.sort(order[rank < per_cell])


def two_nearest_hamming(desc_a: np.ndarray, desc_b: np.ndarray,
                        allowed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 7 under a mask: for each row of `desc_a`, the two smallest Hamming distances to the
    allowed rows of `desc_b` and their indices, (Na, 2) each; missing ones are (INT_MAX, -1)."""
    dist, idx = cv2.batchDistance(desc_a, desc_b, cv2.CV_32S, normType=cv2.NORM_HAMMING, K=2,
                                  mask=allowed.astype(np.uint8))
    return dist, idx


@dataclass(frozen=True)
class StereoMatches:
    """Left-right correspondences: left index, right index, the two best distances."""

    left_idx: np.ndarray
    right_idx: np.ndarray
    d1: np.ndarray
    d2: np.ndarray

    def __len__(self) -> int:
        return int(self.left_idx.shape[0])


def match_stereo(left: Features, right: Features, cfg: StereoMatchConfig, fx_px: float,
                 baseline_m: float) -> StereoMatches:
    """Eq. 8 on rectified images: the best right candidate within `max_row_diff_px` and a plausible disparity,
    kept if d1 < ratio * d2 and small; each right keypoint is used at most once."""
    if len(left) == 0 or len(right) == 0:
        z = np.zeros(0, dtype=int)
        return StereoMatches(z, z, z, z)
    disparity = left.xy_px[:, None, 0] - right.xy_px[None, :, 0]
    row_diff = np.abs(left.xy_px[:, None, 1] - right.xy_px[None, :, 1])
    max_disp = fx_px * baseline_m / cfg.min_depth_m
    min_disp = max(cfg.min_disparity_px, fx_px * baseline_m / cfg.max_depth_m)
    allowed = (row_diff <= cfg.max_row_diff_px) & (disparity >= min_disp) & (disparity <= max_disp)
    dist, idx = two_nearest_hamming(left.descriptors, right.descriptors, allowed)
    best = idx[:, 0]
    d1 = dist[:, 0].astype(np.int64)
    d2 = dist[:, 1].astype(np.int64)
    # A lone candidate in the band (d2 = INT_MAX) passes the ratio test: nothing competes with it.
    keep = (best >= 0) & (d1 <= cfg.max_hamming) & (d1 < cfg.ratio * d2)
    li = np.flatnonzero(keep)
    ri = best[li]
    # Each right keypoint may be claimed by one left keypoint: the closest claim wins.
    order = np.lexsort((d1[li], ri))
    li, ri = li[order], ri[order]
    first = np.ones(len(ri), dtype=bool)
    first[1:] = ri[1:] != ri[:-1]
    li, ri = li[first], ri[first]
    return StereoMatches(li, ri, d1[li], d2[li])


def triangulate(xy_left_px: np.ndarray, xy_right_px: np.ndarray, K: np.ndarray,
                baseline_m: float) -> np.ndarray:
    """Eq. 9, depth = B f / d, and the 3-D points (N, 3) in the left camera frame."""
    disparity = xy_left_px[:, 0] - xy_right_px[:, 0]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    z = fx * baseline_m / disparity
    y_px = 0.5 * (xy_left_px[:, 1] + xy_right_px[:, 1])
    return np.stack([(xy_left_px[:, 0] - cx) * z / fx, (y_px - cy) * z / fy, z], axis=1)


def refine_right_klt(grey_left: np.ndarray, grey_right: np.ndarray, xy_left_px: np.ndarray,
                     xy_right_guess_px: np.ndarray, window_px: int = 11, levels: int = 1,
                     max_row_diff_px: float = 1.0,
                     max_shift_px: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel right positions by KLT from the left patch, so coarse-level ORB keypoints do not quantise
    disparity; returns the positions and a mask of those that converged on the same row."""
    if len(xy_left_px) == 0:
        return xy_right_guess_px.copy(), np.zeros(0, dtype=bool)
    p0 = xy_left_px.astype(np.float32).reshape(-1, 1, 2)
    p1 = xy_right_guess_px.astype(np.float32).reshape(-1, 1, 2).copy()
    p1, st, _ = cv2.calcOpticalFlowPyrLK(
        grey_left, grey_right, p0, p1, winSize=(window_px, window_px), maxLevel=levels,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 10, 0.01),
        flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    p1 = p1.reshape(-1, 2).astype(np.float64)
    ok = (st.ravel() == 1) & (np.abs(p1[:, 1] - xy_left_px[:, 1]) <= max_row_diff_px)
    ok &= np.abs(p1[:, 0] - xy_right_guess_px[:, 0]) <= max_shift_px  # stayed near the guess
    return p1, ok
