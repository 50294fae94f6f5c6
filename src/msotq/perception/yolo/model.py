"""YOLOv4-tiny in PyTorch: CSPDarknet53-tiny backbone, an FPN neck and two YOLO heads.

The layers follow darknet's `yolov4-tiny.cfg`; `width` scales every channel count (1.0 is the
published network), one class. Heads decode as Scaled-YOLOv4 (`new_coords=1`): xy = 2·σ(t) − 0.5 +
cell, wh = (2·σ(t))² · anchor, which trains stably from scratch where exp(t) can blow up.
"""

from __future__ import annotations

import torch
from torch import nn

STRIDES = (16, 32)  # head 0 on the 1/16 map (small anchors), head 1 on the 1/32 map (large anchors)


class ConvBnLeaky(nn.Module):
    def __init__(self, c_in: int, c_out: int, k: int, s: int = 1) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, k, s, k // 2, bias=False)
        self.bn = nn.BatchNorm2d(c_out, momentum=0.03, eps=1e-3)
        self.act = nn.LeakyReLU(0.1, inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.conv(x)))


class CspTinyBlock(nn.Module):
    """CSPDarknet53-tiny stage: conv, keep the second half of the channels through two convs,
    join, 1x1, join with the stage input, 2x2 max-pool. Returns (pooled, pre-pool 1x1 features)."""

    def __init__(self, c: int) -> None:
        super().__init__()
        self.conv_in = ConvBnLeaky(c, c, 3)
        self.conv_a = ConvBnLeaky(c // 2, c // 2, 3)
        self.conv_b = ConvBnLeaky(c // 2, c // 2, 3)
        self.conv_join = ConvBnLeaky(c, c, 1)
        self.pool = nn.MaxPool2d(2, 2)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.conv_in(x)
        half = x.shape[1] // 2
        a = self.conv_a(x[:, half:])
        b = self.conv_b(a)
        feat = self.conv_join(torch.cat([b, a], 1))
        return self.pool(torch.cat([x, feat], 1)), feat


class YoloV4Tiny(nn.Module):
    def __init__(self, anchors_px: list[tuple[float, float]], width: float = 1.0) -> None:
        super().__init__()
        if len(anchors_px) != 6:
            raise ValueError(f"YoloV4Tiny: expected 6 anchors (3 per head), got {len(anchors_px)}")
        c = [max(8, int(round(ch * width))) for ch in (32, 64, 128, 256, 512)]
        self.width = width
        self.stem = nn.Sequential(ConvBnLeaky(3, c[0], 3, 2), ConvBnLeaky(c[0], c[1], 3, 2))
        self.csp1 = CspTinyBlock(c[1])
        self.csp2 = CspTinyBlock(c[2])
        self.csp3 = CspTinyBlock(c[3])
        self.conv5 = ConvBnLeaky(c[4], c[4], 3)
        self.neck = ConvBnLeaky(c[4], c[3], 1)
        self.head_large = nn.Sequential(ConvBnLeaky(c[3], c[4], 3), nn.Conv2d(c[4], 3 * 5, 1))
        self.lateral = ConvBnLeaky(c[3], c[2], 1)
        self.up = nn.Upsample(scale_factor=2, mode="nearest")
        self.head_small = nn.Sequential(ConvBnLeaky(c[2] + c[3], c[3], 3), nn.Conv2d(c[3], 3 * 5, 1))
        self.register_buffer("anchors", torch.tensor(anchors_px, dtype=torch.float32).view(2, 3, 2))
        self._init_bias()

    def _init_bias(self) -> None:
        # Objectness starts near the prior of ~1 object per image (YOLOv5's initialisation), so
        # that the first steps do not drown in confident background boxes.
        for head, stride in ((self.head_small, 16), (self.head_large, 32)):
            conv = head[-1]
            b = conv.bias.view(3, 5).detach()
            b[:, 4] = -torch.log(torch.tensor((320 / stride) ** 2 / 1.0))
            conv.bias = nn.Parameter(b.view(-1))

    def raw(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Head outputs as (B, 3, H, W, 5) logits: tx ty tw th obj; [small-stride, large-stride]."""
        x = self.stem(x)
        x, _ = self.csp1(x)
        x, _ = self.csp2(x)
        x, route = self.csp3(x)
        p5 = self.neck(self.conv5(x))
        out_large = self.head_large(p5)
        out_small = self.head_small(torch.cat([self.up(self.lateral(p5)), route], 1))
        outs = []
        for o in (out_small, out_large):
            b, _, h, w = o.shape
            outs.append(o.view(b, 3, 5, h, w).permute(0, 1, 3, 4, 2).contiguous())
        return outs

    def decode(self, raw: list[torch.Tensor]) -> torch.Tensor:
        """(B, N, 5): cx cy w h in input pixels and the objectness probability."""
        out = []
        for level, (p, stride) in enumerate(zip(raw, STRIDES)):
            b, _, h, w, _ = p.shape
            gy, gx = torch.meshgrid(torch.arange(h, dtype=p.dtype), torch.arange(w, dtype=p.dtype),
                                    indexing="ij")
            grid = torch.stack([gx, gy], -1).view(1, 1, h, w, 2)
            s = p.sigmoid()
            xy = (s[..., :2] * 2.0 - 0.5 + grid) * stride
            wh = (s[..., 2:4] * 2.0) ** 2 * self.anchors[level].view(1, 3, 1, 1, 2)
            out.append(torch.cat([xy, wh, s[..., 4:5]], -1).view(b, -1, 5))
        return torch.cat(out, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.decode(self.raw(x))
