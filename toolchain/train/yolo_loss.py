"""The YOLOv3 loss, as Darknet's `forward_yolo_layer` computes its deltas, vectorised.

Per [yolo] head, with anchors, mask and `ignore_thresh` from the cfg (`yolo_heads`):

- Assignment: each truth goes to the anchor whose shape (w, h on a common centre) has
  the highest IoU with it among ALL the head's anchors (`num` of them, not only its
  mask); if that anchor is not in the head's mask the head ignores the truth (another
  head takes it). Its cell is (floor(cx * W), floor(cy * H)). When two truths fall on
  the same cell and anchor, the later one's box wins and both classes are set (Darknet
  walks truths in order and overwrites).
- Objectness: logistic + BCE. A cell with a truth is pulled to 1. Every other prediction
  is pulled to 0 unless its decoded box overlaps some truth of its image by IoU >
  `ignore_thresh`; there it gets no objectness loss at all.
- Classes: logistic + BCE per class on the assigned cells (not softmax), as Darknet.
- Box, `box_loss="mse"` (Darknet's `delta_yolo_box`): targets tx = cx * W - col,
  tw = log(w * net_w / anchor_w), weighted by scale = 2 - w * h (w, h normalised).
  Darknet's deltas are scale * (tx - sigmoid(x)) for x, y and scale * (tw - w) for w, h,
  applied to the raw outputs (its yolo backward does not multiply by the logistic's
  slope). Those are exactly the gradients of scale * BCE(sigmoid(x), tx) for x, y and of
  scale * (tw - w)^2 / 2 for w, h, which is what is minimised here; the x, y term is
  reported minus its minimum (the entropy of tx), so it is a KL divergence that reaches 0.
- Box, `box_loss="giou"` (AlexeyAB `iou_loss=giou`): iou_normalizer * (1 - GIoU) of the
  decoded box against the truth, differentiated through the decode by autograd.

Normalisation: every term is summed over cells, anchors and heads, and divided by the
number of images in the batch. That is Darknet's: it sums deltas over its batch and its
update divides the learning rate by the batch size. So the loss scale does not depend on
the batch size, and Darknet's learning rates carry over.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from toolchain.data.anchors import shape_iou
from toolchain.models.darknet import decode_boxes, split_head
from toolchain.models.darknet_cfg import YoloHead
from toolchain.train.detector_settings import BOX_LOSSES

MAX_LOG_SCALE = 8.0     # exp(tw) is clamped here in the GIoU decode: an early wild tw would overflow


@dataclass
class Assignment:
    """The truths one head is responsible for, one row each after duplicates are resolved."""

    image: torch.Tensor     # (P,) batch index
    anchor: torch.Tensor    # (P,) index into the head's mask
    row: torch.Tensor       # (P,) cell row j
    col: torch.Tensor       # (P,) cell column i
    boxes: torch.Tensor     # (P, 4) cx, cy, w, h normalised
    classes: torch.Tensor   # (K,) class of every truth of the head (before dedup), for the class targets
    class_cells: tuple      # (image, anchor, row, col) of those truths


def _corners(boxes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(x1, y1) and (x2, y2) of cx, cy, w, h boxes."""
    return boxes[..., :2] - boxes[..., 2:] / 2, boxes[..., :2] + boxes[..., 2:] / 2


def _intersection_union(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Areas of the intersection and the union of cx, cy, w, h boxes, broadcasting."""
    (a0, a1), (b0, b1) = _corners(a), _corners(b)
    inter = (torch.minimum(a1, b1) - torch.maximum(a0, b0)).clamp(min=0).prod(-1)
    return inter, a[..., 2:].prod(-1) + b[..., 2:].prod(-1) - inter


def box_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """IoU of cx, cy, w, h boxes, broadcasting over leading dimensions."""
    inter, union = _intersection_union(a, b)
    return inter / (union + 1e-12)


def giou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Generalised IoU (Rezatofighi et al. 2019) of cx, cy, w, h boxes, row-wise."""
    inter, union = _intersection_union(a, b)
    (a0, a1), (b0, b1) = _corners(a), _corners(b)
    hull = (torch.maximum(a1, b1) - torch.minimum(a0, b0)).prod(-1)
    return inter / (union + 1e-12) - (hull - union) / (hull + 1e-12)


def assign(head: YoloHead, targets: torch.Tensor, grid_h: int, grid_w: int, net_w: int, net_h: int) -> Assignment:
    """Which anchor and cell of `head` each truth of `targets` (K, 6) trains."""
    device = targets.device
    anchors = torch.tensor(head.all_anchors, dtype=torch.float32, device=device)
    wh = targets[:, 4:6] * torch.tensor([net_w, net_h], dtype=torch.float32, device=device)
    best = shape_iou(wh, anchors).argmax(1)                 # first of equal IoUs, as Darknet's strict >
    in_mask = torch.full((head.num,), -1, dtype=torch.long, device=device)
    in_mask[list(head.mask)] = torch.arange(len(head.mask), device=device)
    anchor = in_mask[best]
    mine = anchor >= 0
    targets, anchor = targets[mine], anchor[mine]
    image = targets[:, 0].long()
    col = (targets[:, 2] * grid_w).long().clamp(0, grid_w - 1)
    row = (targets[:, 3] * grid_h).long().clamp(0, grid_h - 1)
    cell = ((image * len(head.mask) + anchor) * grid_h + row) * grid_w + col
    order = torch.arange(len(cell), device=device)
    last = torch.full((int(cell.max()) + 1 if len(cell) else 1,), -1, dtype=torch.long, device=device)
    last.scatter_reduce_(0, cell, order, "amax")
    keep = last[cell] == order
    return Assignment(image[keep], anchor[keep], row[keep], col[keep], targets[keep, 2:6],
                      targets[:, 1].long(), (image, anchor, row, col))


def padded_truths(targets: torch.Tensor, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, T, 4) truth boxes per image, zero-padded, and (N, T) which entries are real."""
    image = targets[:, 0].long()
    counts = torch.bincount(image, minlength=batch)
    most = int(counts.max()) if len(targets) else 0
    order = torch.argsort(image, stable=True)
    start = torch.cumsum(counts, 0) - counts
    slot = torch.arange(len(targets), device=targets.device) - start[image[order]]
    boxes = torch.zeros(batch, max(most, 1), 4, device=targets.device)
    real = torch.zeros(batch, max(most, 1), dtype=torch.bool, device=targets.device)
    boxes[image[order], slot] = targets[order, 2:6]
    real[image[order], slot] = True
    return boxes, real


class YoloLoss:
    """loss(raw_heads, targets) -> (total, parts): total is what to backpropagate; parts
    {"box", "obj", "cls"} are detached per-image sums for logging."""

    def __init__(self, heads: list[YoloHead], net_w: int, net_h: int, box_loss: str = "mse",
                 iou_normalizer: float = 0.75):
        if box_loss not in BOX_LOSSES:
            raise ValueError(f"box_loss {box_loss!r} is not one of {', '.join(BOX_LOSSES)}")
        self.heads, self.net_w, self.net_h = list(heads), int(net_w), int(net_h)
        self.box_loss, self.iou_normalizer = box_loss, iou_normalizer

    def __call__(self, raws: list[torch.Tensor], targets: torch.Tensor,
                 net_size: tuple[int, int] | None = None) -> tuple[torch.Tensor, dict]:
        """`net_size` (width, height): the input the raws came from, when not the cfg's (multi-scale
        training; the anchors stay in pixels, as Darknet's do when `random=1` resizes the network)."""
        batch = raws[0].shape[0]
        net_w, net_h = net_size or (self.net_w, self.net_h)
        targets = targets.to(raws[0].device, torch.float32)
        truths, real = padded_truths(targets, batch)
        parts = {"box": 0.0, "obj": 0.0, "cls": 0.0}
        for raw, head in zip(raws, self.heads):
            for name, value in self._head_loss(raw.float(), head, targets, truths, real, net_w, net_h).items():
                parts[name] = parts[name] + value
        total = (parts["box"] + parts["obj"] + parts["cls"]) / batch
        return total, {name: float(value.detach()) / batch for name, value in parts.items()}

    def _head_loss(self, raw, head, targets, truths, real, net_w: int, net_h: int) -> dict:
        p = split_head(raw, head)
        n, a, h, w, _ = p.shape
        found = assign(head, targets, h, w, net_w, net_h)
        boxes = decode_boxes(p, head, net_w, net_h, MAX_LOG_SCALE)
        ignore = self._ignored(boxes.detach(), truths, real, head)
        positive = (found.image, found.anchor, found.row, found.col)
        obj_target = torch.zeros(n, a, h, w, device=raw.device)
        obj_target[positive] = 1.0
        obj_weight = (~ignore).float()
        obj_weight[positive] = 1.0
        obj = (F.binary_cross_entropy_with_logits(p[..., 4], obj_target, reduction="none") * obj_weight).sum()
        cls = self._class_loss(p, found)
        box = self._box_loss(p[positive], boxes[positive], found, head, h, w, net_w, net_h)
        return {"box": box, "obj": obj, "cls": cls}

    def _ignored(self, boxes, truths, real, head) -> torch.Tensor:
        """(N, A, H, W) True where a prediction overlaps a truth of its image above the cfg's ignore_thresh."""
        n = boxes.shape[0]
        iou = box_iou(boxes.reshape(n, -1, 1, 4), truths[:, None])          # (N, AHW, T)
        best = iou.masked_fill(~real[:, None], 0.0).amax(-1)
        return (best > head.ignore_thresh).view(boxes.shape[:4])

    def _class_loss(self, p, found: Assignment) -> torch.Tensor:
        if not len(found.image):
            return p.sum() * 0.0
        cells = torch.stack(found.class_cells, 1)
        unique, slot = torch.unique(cells, dim=0, return_inverse=True)
        target = torch.zeros(len(unique), p.shape[-1] - 5, device=p.device)
        target[slot, found.classes] = 1.0
        logits = p[tuple(unique.t())][:, 5:]
        return F.binary_cross_entropy_with_logits(logits, target, reduction="sum")

    def _box_loss(self, pred, decoded, found: Assignment, head, h: int, w: int, net_w: int,
                  net_h: int) -> torch.Tensor:
        if not len(found.image):
            return pred.sum() * 0.0
        if self.box_loss == "giou":
            return self.iou_normalizer * (1 - giou(decoded, found.boxes)).sum()
        scale = 2 - found.boxes[:, 2] * found.boxes[:, 3]
        s = head.scale_x_y
        fraction = torch.stack([found.boxes[:, 0] * w - found.col, found.boxes[:, 1] * h - found.row], 1)
        target_xy = ((fraction + 0.5 * (s - 1)) / s).clamp(0, 1)
        anchors = torch.tensor(head.anchors, device=pred.device)[found.anchor]
        size = found.boxes[:, 2:4].clamp(min=1e-9) * torch.tensor([net_w, net_h], device=pred.device)
        target_wh = torch.log(size / anchors)
        xy = F.binary_cross_entropy_with_logits(pred[:, 0:2], target_xy, reduction="none") - _entropy(target_xy)
        wh = 0.5 * (pred[:, 2:4] - target_wh) ** 2
        return (scale[:, None] * (xy + wh)).sum()


def _entropy(p: torch.Tensor) -> torch.Tensor:
    q = p.clamp(1e-12, 1 - 1e-12)
    return -(q * torch.log(q) + (1 - q) * torch.log(1 - q))
