"""YOLOv4's loss for one class: CIoU on the positive boxes plus objectness BCE.

Positives follow Scaled-YOLOv4: each anchor within 4× of the target's width/height takes it, at its
cell and the two nearest neighbours (the 2σ−0.5 centre reaches them). A positive's objectness
target is its CIoU (clamped at 0), so the score ranks boxes by fit.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from msotq.perception.yolo.model import STRIDES

ANCHOR_RATIO_MAX = 4.0
BOX_GAIN = 0.075  # YOLOv5's 0.05 scaled by 3 / (number of heads)
OBJ_GAIN = 0.375  # 1.0 × (320 / 640)² × 3 / (number of heads)
LEVEL_BALANCE = (1.0, 0.4)  # the 1/16 map carries the small, distant Husky


def bbox_ciou(a: torch.Tensor, b: torch.Tensor, eps: float = 1e-7) -> torch.Tensor:
    """CIoU of (N, 4) cxcywh boxes (Zheng et al. 2020): IoU − ρ²/c² − αv."""
    a0, a1 = a[:, :2] - a[:, 2:] / 2, a[:, :2] + a[:, 2:] / 2
    b0, b1 = b[:, :2] - b[:, 2:] / 2, b[:, :2] + b[:, 2:] / 2
    inter = (torch.min(a1, b1) - torch.max(a0, b0)).clamp(0).prod(1)
    union = a[:, 2:].prod(1) + b[:, 2:].prod(1) - inter + eps
    iou = inter / union
    c2 = ((torch.max(a1, b1) - torch.min(a0, b0)) ** 2).sum(1) + eps
    rho2 = ((a[:, :2] - b[:, :2]) ** 2).sum(1)
    v = (4 / math.pi**2) * (torch.atan(b[:, 2] / (b[:, 3] + eps)) - torch.atan(a[:, 2] / (a[:, 3] + eps))) ** 2
    with torch.no_grad():
        alpha = v / (v - iou + (1 + eps))
    return iou - (rho2 / c2 + v * alpha)


class YoloLoss:
    def __init__(self, anchors_px: torch.Tensor) -> None:
        self.anchors_px = anchors_px.view(2, 3, 2)
        self.bce = nn.BCEWithLogitsLoss()

    def __call__(self, raw: list[torch.Tensor], targets: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        """raw: per-level (B, 3, H, W, 5) logits; targets: (M, 5) batch index, x0 y0 x1 y1 pixels."""
        device = raw[0].device
        lbox = torch.zeros((), device=device)
        lobj = torch.zeros((), device=device)
        batch = raw[0].shape[0]
        t_cxcywh = torch.cat([(targets[:, 1:3] + targets[:, 3:5]) / 2, targets[:, 3:5] - targets[:, 1:3]], 1)
        for level, (p, stride) in enumerate(zip(raw, STRIDES)):
            _, _, h, w, _ = p.shape
            tobj = torch.zeros(p.shape[:4], device=device)
            b, a, gj, gi, tbox = self._assign(targets[:, 0].long(), t_cxcywh / stride,
                                              self.anchors_px[level] / stride, h, w)
            if len(b):
                ps = p[b, a, gj, gi]
                anchor = self.anchors_px[level][a] / stride
                pxy = ps[:, :2].sigmoid() * 2 - 0.5
                pwh = (ps[:, 2:4].sigmoid() * 2) ** 2 * anchor
                ciou = bbox_ciou(torch.cat([pxy, pwh], 1), tbox)
                lbox = lbox + (1.0 - ciou).mean()
                tobj[b, a, gj, gi] = ciou.detach().clamp(0).to(tobj.dtype)
            lobj = lobj + self.bce(p[..., 4], tobj) * LEVEL_BALANCE[level]
        loss = (BOX_GAIN * lbox + OBJ_GAIN * lobj) * batch
        return loss, {"box": float(lbox.detach()), "obj": float(lobj.detach())}

    @staticmethod
    def _assign(bidx: torch.Tensor, t: torch.Tensor, anchors: torch.Tensor, h: int, w: int):
        """Positives (batch, anchor, row, col) and their target boxes relative to the cell."""
        if not len(t):
            e = torch.zeros(0, dtype=torch.long)
            return e, e, e, e, torch.zeros((0, 4))
        ratio = t[:, None, 2:] / anchors[None]
        ok = torch.max(ratio, 1 / ratio).max(2).values < ANCHOR_RATIO_MAX  # (M, 3)
        m_idx, a_idx = ok.nonzero(as_tuple=True)
        gxy = t[m_idx, :2]
        frac = gxy % 1.0
        offsets = [torch.zeros(2)]
        masks = [torch.ones(len(gxy), dtype=torch.bool)]
        for axis, limit in ((0, w), (1, h)):
            for side in (-1, 1):
                off = torch.zeros(2)
                off[axis] = side
                near = (frac[:, axis] < 0.5) if side < 0 else (frac[:, axis] > 0.5)
                inside = ((gxy[:, axis] + side) >= 0) & ((gxy[:, axis] + side) < limit)
                offsets.append(off)
                masks.append(near & inside)
        b_all, a_all, cell_all, tgt_all = [], [], [], []
        for off, mask in zip(offsets, masks):
            cell = (gxy[mask] + off).floor().long()
            b_all.append(bidx[m_idx[mask]])
            a_all.append(a_idx[mask])
            cell_all.append(cell)
            tgt_all.append(torch.cat([gxy[mask] - cell, t[m_idx[mask], 2:]], 1))
        cell = torch.cat(cell_all)
        gi = cell[:, 0].clamp(0, w - 1)
        gj = cell[:, 1].clamp(0, h - 1)
        return torch.cat(b_all), torch.cat(a_all), gj, gi, torch.cat(tgt_all)
