"""A detector evaluated on images: forward passes, detections in original pixels, Darknet's mAP.

This sits above the models and the data (it reads `data.detection_batches` images and runs
`models.darknet` models), so neither of those imports the other for it:
`evaluate_images` does predict -> truths -> `metrics.detection.evaluate` in one call, with
Darknet's `detector map` settings by default.

Any of them can use a subset of the heads (`heads=`, positions 0..k-1 in cfg order): only
those heads' boxes are decoded and put through NMS (`models.yolo_postprocess.detections`),
which is what the model degraded to them finds. `head_contributions` scores each head alone,
and the model without it, from one forward pass per batch.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from toolchain.data.detection_batches import DetectionImages
from toolchain.errors import UserError
from toolchain.metrics.detection import DARKNET_CONF_THRESHOLD, evaluate
from toolchain.models.darknet import DarknetModel
from toolchain.models.darknet_cfg import layer_shapes
from toolchain.models.yolo_postprocess import DARKNET_MAP_SCORE_FLOOR, DARKNET_NMS_IOU, detections


def predict_images(model: DarknetModel, images: DetectionImages, batch_size: int = 16,
                   conf: float = DARKNET_MAP_SCORE_FLOOR, nms_iou: float = DARKNET_NMS_IOU,
                   device: str | torch.device = "cpu", heads=None) -> list[np.ndarray]:
    """Detections of the model on already letterboxed images, in original pixels, from the
    heads at positions `heads` (0..k-1 in cfg order; None: all of them)."""
    return predict_head_sets(model, images, [heads], batch_size, conf, nms_iou, device)[0]


@torch.inference_mode()
def predict_head_sets(model: DarknetModel, images: DetectionImages, head_sets, batch_size: int = 16,
                      conf: float = DARKNET_MAP_SCORE_FLOOR, nms_iou: float = DARKNET_NMS_IOU,
                      device: str | torch.device = "cpu") -> list[list[np.ndarray]]:
    """`predict_images` for each set of head positions (None: all), one forward pass per batch.

    A set's detections are those of its heads' outputs only, decoded and put through NMS
    together, which is what the model degraded to those heads (`compress.degrade.degrade`) finds; an
    empty set finds nothing.
    """
    sets = [head_positions(model, heads) for heads in head_sets]
    was_training = model.training
    model.eval()
    found: list[list[np.ndarray]] = [[] for _ in sets]
    try:
        for start in range(0, len(images), batch_size):
            indices = range(start, min(start + batch_size, len(images)))
            batch, _ = images.batch(indices)
            raws = model(batch.to(device, non_blocking=True))
            letterboxes = [images.letterboxes[i] for i in indices]
            for positions, into in zip(sets, found):
                if not positions:
                    into += [np.zeros((0, 6))] * len(indices)
                    continue
                into += detections([raws[p] for p in positions], [model.yolo_heads[p] for p in positions],
                                   images.net_w, images.net_h, letterboxes, conf, nms_iou)
    finally:
        model.train(was_training)
    return found


def head_positions(model: DarknetModel, heads=None) -> tuple[int, ...]:
    """`heads` as sorted, distinct head positions (None: all); a `UserError` for one that is not a head."""
    count = len(model.yolo_heads)
    positions = tuple(range(count)) if heads is None else tuple(sorted(set(heads)))
    outside = [p for p in positions if not 0 <= p < count]
    if outside:
        raise UserError(f"no heads {outside}: the model has heads 0..{count - 1} "
                        f"([yolo] layers {[h.layer for h in model.yolo_heads]}, in cfg order)")
    return positions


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
                    batch_size: int = 16, heads=None) -> ImageEvaluation:
    """`metrics.detection.evaluate` of the model's detections on letterboxed images (Darknet's
    `detector map` settings by default); `threshold` is where precision and recall are reported.
    `heads` (positions 0..k-1 in cfg order; None: all) keeps only those heads' detections."""
    found = predict_images(model, images, batch_size, conf, nms_iou, device, heads)
    truths = truths_in_pixels(images)
    return ImageEvaluation(evaluate(found, truths, model.yolo_heads[0].classes, names, threshold), found, truths)


class HeadContribution(NamedTuple):
    """One row of `head_contributions`: a head alone, or (heads = all of them) the whole model."""

    heads: tuple[int, ...]          # head positions evaluated together
    layer: int | None               # the head's [yolo] layer; None on the all-heads row
    grid: str                       # the head's map, "13x13" (W x H); "all" on the all-heads row
    map50: float                    # Darknet mAP@0.5 of these heads' detections
    map50_95: float | None          # COCO mAP@[.5:.95] (None without truths)
    drop_map50: float | None        # all heads minus all but this one: what removing it costs
    drop_map50_95: float | None


def head_contributions(model: DarknetModel, images: DetectionImages, names: list[str] | None = None,
                       conf: float = DARKNET_MAP_SCORE_FLOOR, nms_iou: float = DARKNET_NMS_IOU,
                       threshold: float = DARKNET_CONF_THRESHOLD, device: str | torch.device = "cpu",
                       batch_size: int = 16) -> list[HeadContribution]:
    """What each head adds (the degradation study's table): one row per head with the mAP of
    its detections alone and the drop when it is removed, then a row for all heads together.

    The model runs once per batch (`predict_head_sets`), every subset scored by `evaluate`.
    """
    everyone = head_positions(model)
    alone = [(p,) for p in everyone]
    others = [tuple(q for q in everyone if q != p) for p in everyone]
    subsets = list(dict.fromkeys([everyone, *alone, *others]))
    found = predict_head_sets(model, images, subsets, batch_size, conf, nms_iou, device)
    truths = truths_in_pixels(images)
    classes = model.yolo_heads[0].classes
    scores = {s: evaluate(f, truths, classes, names, threshold) for s, f in zip(subsets, found)}
    shapes = layer_shapes(model.sections, images.net_h, images.net_w)
    full = scores[everyone]
    rows = []
    for p, head in enumerate(model.yolo_heads):
        mine, rest = scores[alone[p]], scores[others[p]]
        _, height, width = shapes[head.layer]
        rows.append(HeadContribution(alone[p], head.layer, f"{width}x{height}", mine["map50"], mine["map50_95"],
                                     _minus(full["map50"], rest["map50"]),
                                     _minus(full["map50_95"], rest["map50_95"])))
    rows.append(HeadContribution(everyone, None, "all", full["map50"], full["map50_95"], None, None))
    return rows


def _minus(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else a - b
