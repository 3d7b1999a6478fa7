"""Raw YOLO heads -> detections in original image pixels, as Darknet's `detector map` makes them.

Shared by float evaluation and the bit-true engine (which produces the raw heads from
integer arithmetic), so `detections` takes head tensors, not a model:
1. decode each head with `darknet.yolo_decode` (Darknet's decode);
2. score of (box, class) = objectness * class probability, as Darknet's
   `get_yolo_detections`; every class whose score is above `conf` gives one detection
   (Darknet's `detector map` gathers at 0.005, `DARKNET_MAP_SCORE_FLOOR`);
3. class-wise NMS at IoU 0.45 (`metrics.detection.nms`, Darknet's `do_nms_sort` rule);
4. undo the letterbox (`Letterbox.to_original`) and clip to the image.
Rows are [x1, y1, x2, y2, score, class], best score first, what `metrics.detection.evaluate`
reads. Running a model on images and scoring it (`toolchain.evaluation.detector`) sits above
both the models and the data, and calls these.
"""

from __future__ import annotations

import numpy as np
import torch

from toolchain.metrics.detection import DARKNET_MAP_SCORE_FLOOR, DARKNET_NMS_IOU, nms
from toolchain.models.darknet import yolo_decode
from toolchain.models.darknet_cfg import YoloHead


def candidates(raws: list[torch.Tensor], heads: list[YoloHead], net_w: int, net_h: int,
               conf: float) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per image: (boxes (K, 4) x1 y1 x2 y2 network pixels, scores (K,), classes (K,)) above conf."""
    boxes, scores = [], []
    for raw, head in zip(raws, heads):
        decoded = yolo_decode(raw.float(), head, net_w, net_h)
        n = raw.shape[0]
        boxes.append(decoded.boxes.reshape(n, -1, 4))
        scores.append((decoded.objectness[..., None] * decoded.class_probs).reshape(n, -1, head.classes))
    boxes, scores = torch.cat(boxes, 1), torch.cat(scores, 1)
    scale = torch.tensor([net_w, net_h], dtype=boxes.dtype, device=boxes.device)
    half = boxes[..., 2:] / 2
    corners = torch.cat([(boxes[..., :2] - half) * scale, (boxes[..., :2] + half) * scale], -1)
    image, box, cls = torch.nonzero(scores > conf, as_tuple=True)
    picked_boxes = corners[image, box].double().cpu().numpy()
    picked_scores = scores[image, box, cls].double().cpu().numpy()
    image, cls = image.cpu().numpy(), cls.cpu().numpy()
    split = np.searchsorted(image, np.arange(1, raws[0].shape[0]))   # nonzero lists images in order
    return list(zip(np.split(picked_boxes, split), np.split(picked_scores, split), np.split(cls, split)))


def detections(raws: list[torch.Tensor], heads: list[YoloHead], net_w: int, net_h: int,
               letterboxes: list | None = None, conf: float = DARKNET_MAP_SCORE_FLOOR,
               nms_iou: float = DARKNET_NMS_IOU) -> list[np.ndarray]:
    """Per image (N, 6) [x1, y1, x2, y2, score, class]: original pixels when `letterboxes`
    (one `data.detection_batches.Letterbox` per image) are given, else network pixels."""
    found = []
    for k, (boxes, scores, classes) in enumerate(candidates(raws, heads, net_w, net_h, conf)):
        kept = nms(boxes, scores, classes, conf, nms_iou)
        boxes = boxes[kept] if letterboxes is None else letterboxes[k].to_original(boxes[kept])
        found.append(np.column_stack([boxes, scores[kept], classes[kept]]).reshape(-1, 6))
    return found
