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
reads; `evaluate_images` does predict -> truths -> evaluate in one call.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from toolchain.data.detection_batches import DetectionImages, Letterbox
from toolchain.metrics.detection import (DARKNET_CONF_THRESHOLD, DARKNET_MAP_SCORE_FLOOR, DARKNET_NMS_IOU,
                                         evaluate, nms)
from toolchain.models.darknet import DarknetModel, yolo_decode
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
               letterboxes: list[Letterbox] | None = None, conf: float = DARKNET_MAP_SCORE_FLOOR,
               nms_iou: float = DARKNET_NMS_IOU) -> list[np.ndarray]:
    """Per image (N, 6) [x1, y1, x2, y2, score, class]: original pixels when `letterboxes`
    are given, else network pixels."""
    found = []
    for k, (boxes, scores, classes) in enumerate(candidates(raws, heads, net_w, net_h, conf)):
        kept = nms(boxes, scores, classes, conf, nms_iou)
        boxes = boxes[kept] if letterboxes is None else letterboxes[k].to_original(boxes[kept])
        found.append(np.column_stack([boxes, scores[kept], classes[kept]]).reshape(-1, 6))
    return found


@torch.inference_mode()
def predict_images(model: DarknetModel, images: DetectionImages, batch_size: int = 16,
                   conf: float = DARKNET_MAP_SCORE_FLOOR, nms_iou: float = DARKNET_NMS_IOU,
                   device: str | torch.device = "cpu") -> list[np.ndarray]:
    """Detections of the model on already letterboxed images, in original pixels."""
    was_training = model.training
    model.eval()
    found = []
    try:
        for start in range(0, len(images), batch_size):
            indices = range(start, min(start + batch_size, len(images)))
            batch, _ = images.batch(indices)
            raws = model(batch.to(device, non_blocking=True))
            found += detections(raws, model.yolo_heads, images.net_w, images.net_h,
                                [images.letterboxes[i] for i in indices], conf, nms_iou)
    finally:
        model.train(was_training)
    return found


def truths_in_pixels(images: DetectionImages) -> list[np.ndarray]:
    """Per image (M, 5) [x1, y1, x2, y2, class] in original pixels: what `evaluate` compares with."""
    truths = []
    for sample, box in zip(images.samples, images.letterboxes):
        xywh = np.asarray(sample.boxes, np.float64).reshape(-1, 4) * [box.width, box.height, box.width, box.height]
        corners = np.column_stack([xywh[:, :2] - xywh[:, 2:] / 2, xywh[:, :2] + xywh[:, 2:] / 2])
        truths.append(np.column_stack([corners, np.asarray(sample.classes).reshape(-1)]))
    return truths


class ImageEvaluation(NamedTuple):
    """`evaluate_images`' result: the report and what it was computed from (per image, pixels)."""

    report: dict                    # metrics.detection.evaluate's
    detections: list[np.ndarray]    # (N, 6) [x1, y1, x2, y2, score, class]
    truths: list[np.ndarray]        # (M, 5) [x1, y1, x2, y2, class]


def evaluate_images(model: DarknetModel, images: DetectionImages, names: list[str] | None = None,
                    conf: float = DARKNET_MAP_SCORE_FLOOR, nms_iou: float = DARKNET_NMS_IOU,
                    threshold: float = DARKNET_CONF_THRESHOLD, device: str | torch.device = "cpu",
                    batch_size: int = 16) -> ImageEvaluation:
    """`metrics.detection.evaluate` of the model's detections on letterboxed images (Darknet's
    `detector map` settings by default); `threshold` is where precision and recall are reported."""
    found = predict_images(model, images, batch_size, conf, nms_iou, device)
    truths = truths_in_pixels(images)
    return ImageEvaluation(evaluate(found, truths, model.yolo_heads[0].classes, names, threshold), found, truths)
