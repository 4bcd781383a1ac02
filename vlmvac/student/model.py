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


class ResBlock(nn.Module):
    """Two 3x3 convs with an identity shortcut."""

    def __init__(self, ch: int):
        super().__init__()
        self.c1 = conv_bn(ch, ch)
        self.c2 = nn.Sequential(nn.Conv2d(ch, ch, 3, 1, 1, bias=False), nn.BatchNorm2d(ch))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.c2(self.c1(x)), inplace=True)


class StudentNet(nn.Module):
    """Backbone to stride 16, FPN back to stride 4; outputs heatmap logits, box ltrb, suck logit."""

    def __init__(
        self,
        widths: tuple[int, int, int, int] = (16, 32, 64, 128),
        fpn: int = 32,
        head: int | None = None,
    ):
        super().__init__()
        head = head or fpn
        w0, w1, w2, w3 = widths
        self.stem = conv_bn(3, w0, 3, 2)  # stride 2
        self.s4 = nn.Sequential(conv_bn(w0, w1, 3, 2), ResBlock(w1))
        self.s8 = nn.Sequential(conv_bn(w1, w2, 3, 2), ResBlock(w2))
        self.s16 = nn.Sequential(conv_bn(w2, w3, 3, 2), ResBlock(w3), ResBlock(w3))
        self.lat16 = nn.Conv2d(w3, fpn, 1)
        self.lat8 = nn.Conv2d(w2, fpn, 1)
        self.lat4 = nn.Conv2d(w1, fpn, 1)
        self.smooth = conv_bn(fpn, fpn)
        self.hm = nn.Sequential(conv_bn(fpn, head), nn.Conv2d(head, 1, 1))
        self.box = nn.Sequential(conv_bn(fpn, head), nn.Conv2d(head, 4, 1))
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
