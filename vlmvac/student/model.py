"""The student network: a small residual backbone, a light FPN, centre/box heads and a suck head."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

STRIDE = 4  # output stride of the avoid heatmap and box head
HM_PRIOR_BIAS = -2.19  # sigmoid(-2.19) = 0.1: the usual focal-loss prior for the peak logit


def conv_bn(cin: int, cout: int, k: int = 3, s: int = 1) -> nn.Sequential:
    """Conv, batch norm, ReLU."""
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, s, k // 2, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)
    )


def sep_bn(cin: int, cout: int, relu: bool = True) -> nn.Sequential:
    """Depthwise 3x3 conv, batch norm, ReLU, then pointwise 1x1 conv, batch norm (and ReLU)."""
    layers = [
        nn.Conv2d(cin, cin, 3, 1, 1, groups=cin, bias=False),
        nn.BatchNorm2d(cin),
        nn.ReLU(inplace=True),
        nn.Conv2d(cin, cout, 1, bias=False),
        nn.BatchNorm2d(cout),
    ]
    return nn.Sequential(*layers, *([nn.ReLU(inplace=True)] if relu else []))


def same_conv(cin: int, cout: int, separable: bool, relu: bool = True) -> nn.Sequential:
    """A stride-1 3x3 conv block: full, or depthwise-separable (about 8x fewer FLOPs at 32+ channels)."""
    if separable:
        return sep_bn(cin, cout, relu)
    if relu:
        return conv_bn(cin, cout)
    return nn.Sequential(nn.Conv2d(cin, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout))


class ResBlock(nn.Module):
    """Two 3x3 conv blocks with an identity shortcut."""

    def __init__(self, ch: int, separable: bool = False):
        super().__init__()
        self.c1 = same_conv(ch, ch, separable)
        self.c2 = same_conv(ch, ch, separable, relu=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.c2(self.c1(x)), inplace=True)


# The default network, named in its pretrained base's cache key (`student.pretrain`).
ARCH = {"widths": (16, 32, 64, 128), "fpn": 32, "head": None, "separable": False}


class StudentNet(nn.Module):
    """Backbone to stride 16, FPN back to stride 4; outputs heatmap logits, box ltrb, suck logit."""

    def __init__(
        self,
        widths: tuple[int, int, int, int] = ARCH["widths"],
        fpn: int = ARCH["fpn"],
        head: int | None = ARCH["head"],
        separable: bool = ARCH["separable"],
    ):
        super().__init__()
        head = head or fpn
        w0, w1, w2, w3 = widths
        sep = separable
        self.stem = conv_bn(3, w0, 3, 2)  # stride 2
        self.s4 = nn.Sequential(conv_bn(w0, w1, 3, 2), ResBlock(w1, sep))
        self.s8 = nn.Sequential(conv_bn(w1, w2, 3, 2), ResBlock(w2, sep))
        self.s16 = nn.Sequential(conv_bn(w2, w3, 3, 2), ResBlock(w3, sep), ResBlock(w3, sep))
        self.lat16 = nn.Conv2d(w3, fpn, 1)
        self.lat8 = nn.Conv2d(w2, fpn, 1)
        self.lat4 = nn.Conv2d(w1, fpn, 1)
        self.smooth = same_conv(fpn, fpn, sep)
        self.hm = nn.Sequential(same_conv(fpn, head, sep), nn.Conv2d(head, 1, 1))
        self.box = nn.Sequential(same_conv(fpn, head, sep), nn.Conv2d(head, 4, 1))
        self.suck = nn.Linear(2 * w3 + 1, 1)
        nn.init.constant_(self.hm[-1].bias, HM_PRIOR_BIAS)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Heatmap logits (B,1,H/4,W/4), box ltrb in pixels (B,4,H/4,W/4), suck logit (B,)."""
        f4 = self.s4(self.stem(x))
        f8 = self.s8(f4)
        f16 = self.s16(f8)
        p = self.lat16(f16)
        p = self.lat8(f8) + F.interpolate(p, size=f8.shape[-2:], mode="nearest")
        p = self.lat4(f4) + F.interpolate(p, size=f4.shape[-2:], mode="nearest")
        p = self.smooth(p)
        hm = self.hm(p)
        # ltrb distances from the cell centre, in units of 2 strides, kept positive.
        ltrb = F.softplus(self.box(p).float()) * (2 * STRIDE)
        # The suck head sees global appearance (avg), the strongest local evidence (max) and the
        # strongest avoid peak, so "nothing to avoid here" is judged from the same evidence.
        pooled = torch.cat([f16.mean((2, 3)), f16.amax((2, 3)), hm.detach().amax((2, 3))], dim=1)
        suck = self.suck(pooled).squeeze(1)
        return hm.float(), ltrb, suck.float()


def decode(
    hm_logits: torch.Tensor, ltrb: torch.Tensor, top_k: int = 20
) -> tuple[torch.Tensor, torch.Tensor]:
    """Peaks by 3x3 max-pool then top-k: per image peak logits (B,K) and xyxy boxes (B,K,4)."""
    b, _, h, w = hm_logits.shape
    # bf16 logits tie often; a tiny ramp keeps two equal neighbours from both being peaks.
    ramp = torch.arange(h * w, dtype=hm_logits.dtype).view(1, 1, h, w) * (1e-3 / (h * w))
    hm_logits = hm_logits.float() + ramp
    pooled = F.max_pool2d(hm_logits, 3, 1, 1)
    peaks = torch.where(pooled == hm_logits, hm_logits, torch.full_like(hm_logits, -1e4))
    k = min(top_k, h * w)
    logits, idx = peaks.view(b, -1).topk(k, dim=1)
    ys = torch.div(idx, w, rounding_mode="floor").float()
    xs = (idx % w).float()
    cx, cy = (xs + 0.5) * STRIDE, (ys + 0.5) * STRIDE
    d = ltrb.view(b, 4, -1).gather(2, idx[:, None, :].expand(b, 4, k))
    boxes = torch.stack([cx - d[:, 0], cy - d[:, 1], cx + d[:, 2], cy + d[:, 3]], dim=-1)
    return logits, boxes
