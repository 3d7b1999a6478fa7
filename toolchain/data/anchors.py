"""Anchor boxes for a dataset at a network size: k-means on box shapes with IoU distance.

As Darknet's `detector calc_anchors`: every labelled box becomes a (w, h) pair in pixels
of the network input, boxes are clustered with distance 1 - IoU of the two shapes placed
on the same centre (so a big box is not favoured over a small one as Euclidean k-means
would), each centre is the mean of its members, and the anchors come out sorted by area
with the mean IoU they reach (each box against its best anchor). Darknet starts from
random boxes; here k-means++ seeding and a few restarts, all from one seeded generator,
so the same dataset and seed give the same anchors. The box sizes follow the letterbox
this toolchain trains with (Darknet's own calc_anchors stretches to the network size;
the two agree for square images on a square network).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolchain.data.detection_batches import letterbox_geometry
from toolchain.data.labelled_image import LabelledImage
from toolchain.errors import UserError

RESTARTS = 5
MAX_ITERATIONS = 300


@dataclass(frozen=True)
class Anchors:
    sizes: np.ndarray       # (k, 2) w, h in network pixels, ascending area
    mean_iou: float         # mean over boxes of the IoU with their best anchor

    def as_cfg_values(self, decimals: int = 0) -> list[float]:
        """Flat w, h list as a [yolo] anchors= line holds them (Darknet prints whole pixels);
        `models.darknet_cfg.set_anchors` writes it into a cfg."""
        return [float(v) for v in np.round(self.sizes, decimals).reshape(-1)]


def box_shapes(samples: list[LabelledImage], net_w: int, net_h: int) -> np.ndarray:
    """(n, 2) w, h of every labelled box in pixels of the letterboxed network input."""
    shapes = []
    for sample in samples:
        boxes = np.asarray(sample.boxes, np.float64).reshape(-1, 4)
        if not len(boxes):
            continue
        if sample.width is None or sample.height is None:
            raise UserError(f"{sample.image}: image size unknown; read the dataset with check_images on")
        box = letterbox_geometry(sample.width, sample.height, net_w, net_h)
        shapes.append(boxes[:, 2:] * [sample.width * box.scale_x, sample.height * box.scale_y])
    return np.concatenate(shapes) if shapes else np.zeros((0, 2))


def shape_iou(shapes, centres):
    """(n, k) IoU of (n, 2) and (k, 2) w, h pairs placed on a common centre.

    Written with what NumPy arrays and torch tensors both have (broadcasting, `clip`, `prod`),
    so the k-means here and the loss's anchor assignment (`train.yolo_loss.assign`, tensors on
    any device) share it. `clip(max=)` picks the smaller value exactly, as `minimum` does.
    """
    inter = shapes[:, None, 0].clip(max=centres[None, :, 0]) * shapes[:, None, 1].clip(max=centres[None, :, 1])
    union = shapes[:, None].prod(-1) + centres[None].prod(-1) - inter
    return inter / union


def mean_iou(shapes: np.ndarray, anchors: np.ndarray) -> float:
    """How well `anchors` (k, 2) fit the box `shapes` (n, 2): the mean of each box's best IoU; 0 for no boxes."""
    return float(shape_iou(shapes, anchors).max(1).mean()) if len(shapes) else 0.0


def kmeans_anchors(shapes: np.ndarray, count: int, seed: int = 0) -> Anchors:
    """`count` anchors for the box `shapes` (n, 2), pixels."""
    shapes = np.asarray(shapes, np.float64).reshape(-1, 2)
    shapes = shapes[(shapes > 0).all(1)]
    if len(shapes) < count:
        raise UserError(f"anchors: {len(shapes)} labelled boxes cannot give {count} anchors")
    rng = np.random.default_rng(seed)
    best = None
    for _ in range(RESTARTS):
        centres = _cluster(shapes, _kmeans_plus_plus(shapes, count, rng), rng)
        score = mean_iou(shapes, centres)
        if best is None or score > best[1]:
            best = (centres, score)
    centres, score = best
    return Anchors(centres[np.argsort(centres.prod(1), kind="stable")], score)


def dataset_anchors(samples: list[LabelledImage], count: int, net_w: int, net_h: int, seed: int = 0) -> Anchors:
    return kmeans_anchors(box_shapes(samples, net_w, net_h), count, seed)


def _kmeans_plus_plus(shapes: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    centres = [shapes[rng.integers(len(shapes))]]
    for _ in range(count - 1):
        distance = 1 - shape_iou(shapes, np.array(centres)).max(1)
        weights = distance ** 2
        total = weights.sum()
        pick = rng.choice(len(shapes), p=weights / total) if total > 0 else rng.integers(len(shapes))
        centres.append(shapes[pick])
    return np.array(centres)


def _cluster(shapes: np.ndarray, centres: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    assigned = None
    for _ in range(MAX_ITERATIONS):
        nearest = shape_iou(shapes, centres).argmax(1)
        if assigned is not None and np.array_equal(nearest, assigned):
            break
        assigned = nearest
        for k in range(len(centres)):
            members = shapes[assigned == k]
            # An empty cluster restarts on a random box rather than vanishing.
            centres[k] = members.mean(0) if len(members) else shapes[rng.integers(len(shapes))]
    return centres

