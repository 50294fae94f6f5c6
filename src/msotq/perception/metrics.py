"""Detection metrics: COCO-style AP at IoU 0.50 and averaged over 0.50:0.95, precision, recall.

Pure NumPy. Each image contributes its ground-truth boxes and its scored detections;
detections are matched greedily by score to the unmatched box of highest IoU.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

IOU_THRESHOLDS = np.round(np.arange(0.50, 0.951, 0.05), 2)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) IoU of xyxy boxes."""
    a = np.asarray(a, float).reshape(-1, 4)
    b = np.asarray(b, float).reshape(-1, 4)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(rb - lt, 0, None).prod(-1)
    area_a = (a[:, 2:] - a[:, :2]).clip(0).prod(-1)
    area_b = (b[:, 2:] - b[:, :2]).clip(0).prod(-1)
    return inter / np.maximum(area_a[:, None] + area_b[None] - inter, 1e-12)


def average_precision(recall: np.ndarray, precision: np.ndarray) -> float:
    """Area under the interpolated precision-recall curve, 101-point (COCO)."""
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[1.0], precision, [0.0]])
    mpre = np.flip(np.maximum.accumulate(np.flip(mpre)))
    x = np.linspace(0, 1, 101)
    idx = np.searchsorted(mrec, x, side="left")
    return float(np.mean(mpre[np.clip(idx, 0, len(mpre) - 1)]))


@dataclass(frozen=True)
class DetectionMetrics:
    ap50: float
    ap50_95: float
    precision: float  # at `score_threshold`, IoU 0.5
    recall: float
    score_threshold: float
    n_images: int
    n_boxes: int

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def evaluate(gt_boxes: list[np.ndarray], det_boxes: list[np.ndarray], det_scores: list[np.ndarray],
             score_threshold: float = 0.25) -> DetectionMetrics:
    """Per-image lists of (G, 4) ground truth, (D, 4) detections and (D,) scores."""
    n_gt = int(sum(len(g) for g in gt_boxes))
    scores, tps = [], []  # tps: (D, n_thresholds) true-positive flags
    for gt, det, sc in zip(gt_boxes, det_boxes, det_scores):
        order = np.argsort(-np.asarray(sc))
        det, sc = np.asarray(det, float).reshape(-1, 4)[order], np.asarray(sc, float)[order]
        tp = np.zeros((len(det), len(IOU_THRESHOLDS)), bool)
        if len(gt) and len(det):
            iou = box_iou(det, gt)
            for t, thr in enumerate(IOU_THRESHOLDS):
                taken = np.zeros(len(gt), bool)
                for d in range(len(det)):
                    cand = np.where(~taken & (iou[d] >= thr))[0]
                    if len(cand):
                        g = cand[np.argmax(iou[d, cand])]
                        taken[g] = True
                        tp[d, t] = True
        scores.append(sc)
        tps.append(tp)
    scores_all = np.concatenate(scores) if scores else np.zeros(0)
    tp_all = np.concatenate(tps) if tps else np.zeros((0, len(IOU_THRESHOLDS)), bool)
    order = np.argsort(-scores_all, kind="stable")
    tp_all, scores_all = tp_all[order], scores_all[order]
    aps = []
    for t in range(len(IOU_THRESHOLDS)):
        ctp = np.cumsum(tp_all[:, t])
        cfp = np.cumsum(~tp_all[:, t])
        recall = ctp / max(n_gt, 1)
        precision = ctp / np.maximum(ctp + cfp, 1)
        aps.append(average_precision(recall, precision) if n_gt else 0.0)
    keep = scores_all >= score_threshold
    tp50 = int(tp_all[keep, 0].sum())
    n_det = int(keep.sum())
    return DetectionMetrics(ap50=aps[0], ap50_95=float(np.mean(aps)),
                            precision=tp50 / n_det if n_det else 1.0, recall=tp50 / n_gt if n_gt else 1.0,
                            score_threshold=score_threshold, n_images=len(gt_boxes), n_boxes=n_gt)
