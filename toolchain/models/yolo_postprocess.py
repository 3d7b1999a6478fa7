"""Raw YOLO heads -> detections in original image pixels, as Darknet's `detector map` makes them.

Shared by float evaluation and the bit-true engine (which produces the raw heads from
integer arithmetic), so `detections` takes head tensors, not a model:
1. decode each head with `darknet.yolo_decode` (Darknet's decode);
2. score of (box, class) = objectness * class probability, as Darknet's
   `get_yolo_detections`; every class whose score is above `conf` gives one detection
   (Darknet's `detector map` gathers at 0.005, `DARKNET_MAP_SCORE_FLOOR`);
3. class-wise NMS at IoU 0.45 (`nms`, Darknet's `do_nms_sort` rule);
4. undo the letterbox (`Letterbox.to_original`) and clip to the image.
Rows are [x1, y1, x2, y2, score, class], best score first, what `metrics.detection.evaluate`
reads. Running a model on images and scoring it (`toolchain.evaluation.detector`) sits above
both the models and the data, and calls these.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from toolchain.models.darknet import yolo_decode
from toolchain.models.darknet_cfg import YoloHead

DARKNET_MAP_SCORE_FLOOR = 0.005     # the score `detector map` gathers detections above
DARKNET_NMS_IOU = 0.45              # and the IoU its NMS suppresses above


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


def nms(boxes, scores, classes, score_threshold: float, iou_threshold: float,
        max_detections: int | None = None) -> np.ndarray:
    """Class-wise NMS with OpenCV; returns indices of the kept boxes, best score first.

    boxes (N, 4) x1, y1, x2, y2 in pixels. A box is kept when its score > score_threshold
    and no kept box of the same class with a higher score overlaps it by IoU >
    iou_threshold (OpenCV's rule; its overlap is rounded to float32). Boxes of different
    classes never suppress each other. Equal scores keep input order.
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    scores = np.asarray(scores, np.float64).reshape(-1)
    classes = np.asarray(classes).reshape(-1)
    if not len(boxes) == len(scores) == len(classes):
        raise ValueError(f"nms: {len(boxes)} boxes, {len(scores)} scores, {len(classes)} classes")
    # Threshold and order in float64 here: OpenCV compares and sorts float32 scores, which
    # would merge scores that differ only beyond float32 precision.
    candidates = np.flatnonzero(scores > score_threshold)
    candidates = candidates[np.argsort(-scores[candidates], kind="stable")]
    xywh = np.column_stack([boxes[:, :2], boxes[:, 2:] - boxes[:, :2]])      # OpenCV takes x, y, w, h
    kept = [same[_opencv_nms(xywh[same], iou_threshold)]
            for same in _split_by_class(candidates, classes)]
    kept = np.concatenate(kept) if kept else np.zeros(0, np.int64)
    kept = kept[np.lexsort((kept, -scores[kept]))]
    return kept[:max_detections].astype(np.int64)


def _split_by_class(indices: np.ndarray, classes: np.ndarray) -> list[np.ndarray]:
    """`indices` split by class, each part in its original order."""
    labels = classes[indices]
    return [indices[labels == label] for label in np.unique(labels)]


def _opencv_nms(xywh_best_first: np.ndarray, iou_threshold: float) -> np.ndarray:
    # Boxes come filtered and sorted; falling ranks (exact in float32) as scores make OpenCV
    # keep that order, and its score threshold 0 lets every box through.
    ranks = np.arange(len(xywh_best_first), 0, -1, dtype=np.float32)
    kept = cv2.dnn.NMSBoxes(xywh_best_first, ranks, 0.0, float(iou_threshold))
    return np.asarray(kept, np.int64).reshape(-1)
