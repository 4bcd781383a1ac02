"""TTFNet-style targets and losses: focal loss on Gaussian centre maps, GIoU inside the Gaussian."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from vlmvac.student.model import STRIDE

ALPHA = 0.54  # heatmap Gaussian size relative to the box (TTFNet)
BETA = 0.54  # box-regression region relative to the box (TTFNet)
POS_RADIUS = 0.75  # the student's default: see build_targets


def build_targets(
    boxes_list: list[np.ndarray], size: int, pos_radius: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per batch: heatmap (B,1,H,W), regression boxes xyxy (B,4,H,W), regression weights (B,1,H,W).

    pos_radius > 0 makes every cell within that many cells of the exact centre (per axis) a positive,
    so a centre on a cell border does not split the peak between two half-confident cells.
    """
    n = size // STRIDE
    b = len(boxes_list)
    hm = np.zeros((b, 1, n, n), np.float32)
    reg = np.zeros((b, 4, n, n), np.float32)
    wts = np.zeros((b, 1, n, n), np.float32)
    grid = (np.arange(n, dtype=np.float32) + 0.5) * STRIDE  # cell centres in pixels
    for i, boxes in enumerate(boxes_list):
        boxes = np.asarray(boxes, np.float32).reshape(-1, 4)
        if len(boxes) == 0:
            continue
        area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
        # Large boxes first, so a smaller overlapping box owns the shared regression cells.
        for box in boxes[np.argsort(-area)]:
            x0, y0, x1, y1 = box
            w, h = max(x1 - x0, 1.0), max(y1 - y0, 1.0)
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            # The centre cell gets exactly 1.0, the positive of the focal loss.
            ci = min(max(int(cx // STRIDE), 0), n - 1)
            cj = min(max(int(cy // STRIDE), 0), n - 1)
            gx = (grid - grid[ci]) ** 2
            gy = (grid - grid[cj]) ** 2
            sx, sy = max(ALPHA * w / 6, 0.5 * STRIDE / 3), max(ALPHA * h / 6, 0.5 * STRIDE / 3)
            g = np.exp(-gy[:, None] / (2 * sy**2) - gx[None, :] / (2 * sx**2))
            if pos_radius > 0:
                near = (np.abs(grid - cx)[None, :] < pos_radius * STRIDE) & (
                    np.abs(grid - cy)[:, None] < pos_radius * STRIDE
                )
                g = np.where(near, 1.0, np.minimum(g, 0.99))
                g[cj, ci] = 1.0
            hm[i, 0] = np.maximum(hm[i, 0], g)
            bx, by = max(BETA * w / 6, STRIDE / 3), max(BETA * h / 6, STRIDE / 3)
            gb = np.exp(-gy[:, None] / (2 * by**2) - gx[None, :] / (2 * bx**2))
            inside = (np.abs(grid - cx)[None, :] <= max(BETA * w / 2, STRIDE / 2)) & (
                np.abs(grid - cy)[:, None] <= max(BETA * h / 2, STRIDE / 2)
            )
            inside[cj, ci] = True
            wb = np.where(inside, gb, 0.0)
            wb *= np.log(max(w * h, 2.0)) / max(wb.sum(), 1e-6)
            reg[i, :, inside] = box
            wts[i, 0, inside] = wb[inside]
    return hm, reg, wts


def focal_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """CenterNet focal loss on a Gaussian target, normalised by the number of peaks (at least 1)."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target.eq(1.0).float()
    pos_loss = -torch.log(p) * (1 - p) ** 2 * pos
    neg_loss = -torch.log(1 - p) * p**2 * (1 - target) ** 4 * (1 - pos)
    return (pos_loss.sum() + neg_loss.sum()) / pos.sum().clamp(min=1.0)


def giou_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """1 - GIoU for paired xyxy boxes (N, 4)."""
    area_p = (pred[:, 2] - pred[:, 0]).clamp(min=0) * (pred[:, 3] - pred[:, 1]).clamp(min=0)
    area_t = (target[:, 2] - target[:, 0]) * (target[:, 3] - target[:, 1])
    lt = torch.max(pred[:, :2], target[:, :2])
    rb = torch.min(pred[:, 2:], target[:, 2:])
    inter = (rb - lt).clamp(min=0).prod(1)
    union = area_p + area_t - inter
    iou = inter / union.clamp(min=1e-6)
    elt = torch.min(pred[:, :2], target[:, :2])
    erb = torch.max(pred[:, 2:], target[:, 2:])
    enclose = (erb - elt).clamp(min=0).prod(1).clamp(min=1e-6)
    return 1 - (iou - (enclose - union) / enclose)


def pred_boxes(ltrb: torch.Tensor) -> torch.Tensor:
    """Every cell's xyxy box (B,4,H,W) from its ltrb distances."""
    _, _, h, w = ltrb.shape
    ys = (torch.arange(h, dtype=ltrb.dtype) + 0.5) * STRIDE
    xs = (torch.arange(w, dtype=ltrb.dtype) + 0.5) * STRIDE
    cy, cx = ys.view(1, h, 1), xs.view(1, 1, w)
    return torch.stack([cx - ltrb[:, 0], cy - ltrb[:, 1], cx + ltrb[:, 2], cy + ltrb[:, 3]], dim=1)


def detection_loss(
    hm_logits: torch.Tensor,
    ltrb: torch.Tensor,
    suck_logit: torch.Tensor,
    hm_t: torch.Tensor,
    reg_t: torch.Tensor,
    reg_w: torch.Tensor,
    suck_t: torch.Tensor,
    box_weight: float = 5.0,
    suck_weight: float = 1.0,
) -> tuple[torch.Tensor, dict[str, float]]:
    """Total loss and its parts: focal (heatmap) + GIoU (boxes) + BCE (suck)."""
    l_hm = focal_loss(hm_logits, hm_t)
    m = reg_w[:, 0] > 0
    if m.any():
        pb = pred_boxes(ltrb).permute(0, 2, 3, 1)[m]
        tb = reg_t.permute(0, 2, 3, 1)[m]
        w = reg_w[:, 0][m]
        l_box = (giou_loss(pb, tb) * w).sum() / w.sum().clamp(min=1e-6)
    else:
        l_box = ltrb.sum() * 0.0
    l_suck = F.binary_cross_entropy_with_logits(suck_logit, suck_t)
    total = l_hm + box_weight * l_box + suck_weight * l_suck
    parts = {"hm": l_hm, "box": l_box, "suck": l_suck}
    return total, {k: float(v.detach()) for k, v in parts.items()}
