"""Detection samples as network tensors: letterbox, training augmentation, batches.

`DetectionImages` decodes every image once, letterbox-resized to fit the network input,
and keeps it in memory as RGB uint8 (a 256 x 256 image is 192 KiB), so an epoch costs
the network's time, not JPEG decoding. Channels are RGB, as Darknet feeds its networks.

Letterbox (Darknet's `letterbox_image`): the image is scaled by one factor to fit the
network size, new_w = w * net_h // h or new_h = h * net_w // w (integer, as Darknet), and
placed at ((net_w - new_w) // 2, (net_h - new_h) // 2) on grey. Darknet's grey is 0.5;
here it is 127 in uint8, 127/255 = 0.498 as a float (uint8 cannot hold 127.5, and the
images stay uint8 until the batch is made). `Letterbox` records the transform so
detections map back to original pixels (`to_original`); box edges are continuous pixel
coordinates (pixel i covers [i, i + 1)), in which the resize is an exact scale.
Shrinking uses INTER_AREA (Darknet's bilinear resize aliases when it shrinks a lot),
enlarging INTER_LINEAR; the augmentation warp is bilinear (its zoom stays near 1).

Training augmentation (`Augment`, data/augmentation.py), drawn from a generator seeded by (seed, epoch, index)
so any image of any epoch comes out the same in any process and after a resume:
- HSV jitter as Darknet's `random_distort_image`: hue shifted by U(-hue, hue) of the full
  circle, saturation and value scaled by `rand_scale` (U(1, s), or its inverse half of
  the time); done by lookup tables on uint8 HSV;
- one affine warp (cv2.warpAffine, grey border) that combines the letterbox placement, a
  random scale U(1 - scale, 1 + scale), an aspect change U(1 - aspect, 1 + aspect)
  (Darknet's jitter changes the aspect too), a shift of up to `translate` of the network
  size and a horizontal flip (vertical too, when `flip_vertical` > 0: a camera looking
  straight down has no up). There is no rotation, so boxes stay exact;
- boxes are clipped to the image; a box is dropped when it ends narrower or lower than
  `min_box_pixels`, or keeps less than `min_box_kept` of its area (a sliver at the edge
  shows too little of its object to be learnt).
- mosaic (with chance `mosaic`, off by default; YOLOv4's): the canvas is cut into four
  rectangles at a centre drawn in the middle half of each side, and each shows an image (this
  one, then three drawn from the same generator) HSV-distorted, zoomed, stretched and flipped
  as above (its shift is drawn too, and discarded), placed with its inner corner at the
  centre, so each keeps its own scale; its boxes
  are clipped to its rectangle and kept by the same two rules. A user's few images then show
  objects in new company, cut at new edges and at new places;
- then, on the warped canvas, the photometric steps of `data/photometric.py` (brightness,
  contrast, gamma, colour temperature, blur, sensor noise, occlusion; all off by default).
A strength of 0 draws nothing, so a recipe without a newer key draws the numbers it drew before.

`DetectionImages.batch` gives images float [0, 1] NCHW in channels_last memory order (free:
the uint8 batch is NHWC) and targets (K, 6) [batch_index, class, cx, cy, w, h] normalised
to the network input.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from toolchain.data import photometric
from toolchain.data.augmentation import Augment
from toolchain.data.labelled_image import LabelledImage
from toolchain.data.image_folder import DEFAULT_MAX_PIXELS, read_image
from toolchain.errors import UserError

GREY = 127


@dataclass(frozen=True)
class Letterbox:
    """Original image -> network input: x_net = x * scale_x + pad_x (box edges, pixels)."""

    width: int          # original image size
    height: int
    scale_x: float      # new_w / width
    scale_y: float      # new_h / height
    pad_x: int
    pad_y: int

    def to_original(self, boxes: np.ndarray) -> np.ndarray:
        """(N, 4) x1, y1, x2, y2 in network pixels -> original pixels, clipped to the image."""
        boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
        x = (boxes[:, 0::2] - self.pad_x) / self.scale_x
        y = (boxes[:, 1::2] - self.pad_y) / self.scale_y
        out = np.empty_like(boxes)
        out[:, 0::2] = np.clip(x, 0, self.width)
        out[:, 1::2] = np.clip(y, 0, self.height)
        return out


def letterbox_geometry(width: int, height: int, net_w: int, net_h: int) -> Letterbox:
    """Darknet's letterbox_image arithmetic (integer sizes and offsets)."""
    if net_w / width < net_h / height:
        new_w, new_h = net_w, height * net_w // width
    else:
        new_w, new_h = width * net_h // height, net_h
    new_w, new_h = max(new_w, 1), max(new_h, 1)
    return Letterbox(width, height, new_w / width, new_h / height, (net_w - new_w) // 2, (net_h - new_h) // 2)


class DetectionImages(torch.utils.data.Dataset):
    """Samples decoded once and letterbox-resized for a `net_w` x `net_h` network.

    `dataset[i]` is (RGB uint8 image net_h x net_w x 3, labels (k, 5) [class, cx, cy, w, h]
    normalised to the network input): augmented when `augment` is set (for the epoch given
    to `set_epoch`), else the plain letterbox. An image that does not decode, or has more
    than `max_pixels` pixels (checked from its header first), is a `UserError`.
    """

    def __init__(self, samples: list[LabelledImage], net_w: int, net_h: int, augment: Augment | None = None,
                 seed: int = 0, threads: int = 2, max_pixels: int = DEFAULT_MAX_PIXELS):
        self.samples = list(samples)
        self.max_pixels = max_pixels
        self.net_w, self.net_h = int(net_w), int(net_h)
        self.augment, self.seed, self.epoch = augment, seed, 0
        with ThreadPoolExecutor(max(threads, 1)) as pool:      # cv2 decodes without the GIL
            loaded = list(pool.map(self._load, self.samples))
        self.images = [image for image, _ in loaded]
        self.letterboxes = [box for _, box in loaded]
        self.labels = [_corner_labels(s, box) for s, box in zip(self.samples, self.letterboxes)]

    def _load(self, sample: LabelledImage) -> tuple[np.ndarray, Letterbox]:
        image, problem = read_image(sample.image, self.max_pixels)
        if image is None:
            raise UserError(problem)
        height, width = image.shape[:2]
        box = letterbox_geometry(width, height, self.net_w, self.net_h)
        new_w, new_h = round(width * box.scale_x), round(height * box.scale_y)
        if (new_w, new_h) != (width, height):
            shrink = new_w * new_h < width * height
            image = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
        return np.ascontiguousarray(image[:, :, ::-1]), box

    def __len__(self) -> int:
        return len(self.samples)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __getitem__(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        canvas = np.empty((self.net_h, self.net_w, 3), np.uint8)
        labels = self.render(index, canvas)
        return canvas, labels

    def render(self, index: int, canvas: np.ndarray) -> np.ndarray:
        """Draw image `index` into `canvas` (net_h x net_w x 3); return its labels."""
        image, corners, classes = self.images[index], *self.labels[index]
        whole = (0, 0, self.net_w, self.net_h)
        if self.augment is None:
            matrix = self._placement(index)
            _warp(image, matrix, canvas)
            corners = _moved_corners(corners, matrix)
            # Without augmentation only the default box-keeping thresholds apply (nothing else is read).
            keep = _kept_boxes(corners, whole, Augment())
            return _yolo_labels(corners[keep], classes[keep], self.net_w, self.net_h)
        rng = np.random.default_rng([self.seed, self.epoch, index])
        if self.augment.mosaic > 0 and rng.random() < self.augment.mosaic:
            corners, classes = self._mosaic(index, rng, canvas)
        else:
            corners, classes = self._placed(index, rng, canvas, whole)
        photometric.apply(canvas, rng, self.augment.photometric())
        return _yolo_labels(corners, classes, self.net_w, self.net_h)

    def _placed(self, index: int, rng: np.random.Generator, canvas: np.ndarray, region: tuple,
                pin: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Image `index` HSV-distorted and warped into `region` (x0, y0, x1, y1) of `canvas`; its
        boxes clipped to the region and kept by the two rules, and their classes.

        `pin` (x, y, left, above) moves the warped image so that it ends at the point (x, y):
        its right edge there when `left` (else its left edge), its bottom edge when `above`."""
        image, corners, classes = self.images[index], *self.labels[index]
        image = _distort_hsv(image, rng, self.augment)
        height, width = image.shape[:2]
        matrix = _random_affine(rng, self.augment, width, height, self.net_w, self.net_h)
        if pin is not None:
            x, y, left, above = pin
            xs = (matrix[0, 2], matrix[0, 0] * width + matrix[0, 2])
            ys = (matrix[1, 2], matrix[1, 1] * height + matrix[1, 2])
            matrix[0, 2] += x - (max(xs) if left else min(xs))
            matrix[1, 2] += y - (max(ys) if above else min(ys))
        x0, y0, x1, y1 = region
        if (x0, y0, x1, y1) == (0, 0, self.net_w, self.net_h):
            _warp(image, matrix, canvas)
        else:
            part = np.empty((y1 - y0, x1 - x0, 3), np.uint8)
            _warp(image, matrix - np.array([[0.0, 0.0, x0], [0.0, 0.0, y0]]), part)
            canvas[y0:y1, x0:x1] = part
        corners = _moved_corners(corners, matrix)
        keep = _kept_boxes(corners, region, self.augment)
        return corners[keep], classes[keep]

    def _mosaic(self, index: int, rng: np.random.Generator, canvas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Four images around a centre in the middle half of the canvas (see the module notes)."""
        chosen = [index, *(int(i) for i in rng.integers(0, len(self.images), 3))]
        xc = int(round(rng.uniform(0.25, 0.75) * self.net_w))
        yc = int(round(rng.uniform(0.25, 0.75) * self.net_h))
        regions = [(0, 0, xc, yc), (xc, 0, self.net_w, yc), (0, yc, xc, self.net_h), (xc, yc, self.net_w, self.net_h)]
        corners, classes = [], []
        for quadrant, (image, region) in enumerate(zip(chosen, regions)):
            pin = (xc, yc, quadrant in (0, 2), quadrant in (0, 1))
            kept, kinds = self._placed(image, rng, canvas, region, pin)
            corners.append(kept)
            classes.append(kinds)
        return np.concatenate(corners), np.concatenate(classes)

    def _placement(self, index: int) -> np.ndarray:
        box = self.letterboxes[index]
        return np.array([[1.0, 0.0, box.pad_x], [0.0, 1.0, box.pad_y]])

    def batch(self, indices) -> tuple[torch.Tensor, torch.Tensor]:
        """(images (N, 3, H, W) float [0, 1] channels_last, targets (K, 6)) of `indices`, in that order."""
        canvas, targets = self.rendered(indices)
        return _to_tensor(canvas), targets

    def rendered(self, indices) -> tuple[np.ndarray, torch.Tensor]:
        """(images (N, H, W, 3) uint8, targets (K, 6)): `batch` as bytes, what an integer graph reads."""
        canvas = np.empty((len(indices), self.net_h, self.net_w, 3), np.uint8)
        labels = [self.render(int(i), canvas[k]) for k, i in enumerate(indices)]
        return canvas, _targets(labels)


def _corner_labels(sample: LabelledImage, box: Letterbox) -> tuple[np.ndarray, np.ndarray]:
    """Boxes as x1, y1, x2, y2 in pixels of the resized (not yet padded) image, and classes."""
    xywh = np.asarray(sample.boxes, np.float64).reshape(-1, 4)
    new_w, new_h = box.width * box.scale_x, box.height * box.scale_y
    corners = np.column_stack([(xywh[:, 0] - xywh[:, 2] / 2) * new_w, (xywh[:, 1] - xywh[:, 3] / 2) * new_h,
                               (xywh[:, 0] + xywh[:, 2] / 2) * new_w, (xywh[:, 1] + xywh[:, 3] / 2) * new_h])
    return corners, np.asarray(sample.classes, np.int64).reshape(-1)


def _rand_scale(rng: np.random.Generator, s: float) -> float:
    """Darknet's rand_scale: U(1, s), inverted half of the time."""
    scale = rng.uniform(1, s) if s > 1 else 1.0
    return scale if rng.random() < 0.5 else 1 / scale


def _distort_hsv(image: np.ndarray, rng: np.random.Generator, augment: Augment) -> np.ndarray:
    hue = rng.uniform(-augment.hue, augment.hue) if augment.hue > 0 else 0.0
    saturation, exposure = _rand_scale(rng, augment.saturation), _rand_scale(rng, augment.exposure)
    if hue == 0 and saturation == 1 and exposure == 1:
        return image
    h, s, v = cv2.split(cv2.cvtColor(image, cv2.COLOR_RGB2HSV))
    levels = np.arange(256, dtype=np.float32)
    # OpenCV's uint8 hue runs 0..179 for the full circle.
    lut_h = np.mod(levels + round(hue * 180), 180).astype(np.uint8)
    lut_s = np.clip(levels * saturation + 0.5, 0, 255).astype(np.uint8)
    lut_v = np.clip(levels * exposure + 0.5, 0, 255).astype(np.uint8)
    hsv = cv2.merge([cv2.LUT(h, lut_h), cv2.LUT(s, lut_s), cv2.LUT(v, lut_v)])
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


def _random_affine(rng: np.random.Generator, augment: Augment, width: int, height: int, net_w: int,
                   net_h: int) -> np.ndarray:
    """2x3 matrix on box-edge coordinates: resized image -> network input."""
    zoom = rng.uniform(1 - augment.scale, 1 + augment.scale)
    aspect = math.sqrt(rng.uniform(1 - augment.aspect, 1 + augment.aspect))
    sx, sy = zoom * aspect, zoom / aspect
    shift_x = rng.uniform(-augment.translate, augment.translate) * net_w
    shift_y = rng.uniform(-augment.translate, augment.translate) * net_h
    # The scaled image is centred, then shifted; a flip mirrors it about its own centre.
    tx = (net_w - sx * width) / 2 + shift_x
    ty = (net_h - sy * height) / 2 + shift_y
    if rng.random() < augment.flip:
        sx, tx = -sx, tx + abs(sx) * width
    if rng.random() < augment.flip_vertical:
        sy, ty = -sy, ty + abs(sy) * height
    return np.array([[sx, 0.0, tx], [0.0, sy, ty]])


def _warp(image: np.ndarray, matrix: np.ndarray, canvas: np.ndarray) -> None:
    sx, tx, sy, ty = matrix[0, 0], matrix[0, 2], matrix[1, 1], matrix[1, 2]
    if sx == 1 and sy == 1 and float(tx).is_integer() and float(ty).is_integer():
        _paste(image, int(tx), int(ty), canvas)
        return
    # warpAffine maps pixel indices, whose centres sit half a pixel inside the edges.
    index_matrix = matrix.copy()
    index_matrix[0, 2] += 0.5 * (sx - 1)
    index_matrix[1, 2] += 0.5 * (sy - 1)
    cv2.warpAffine(image, index_matrix, (canvas.shape[1], canvas.shape[0]), dst=canvas,
                   flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                   borderValue=(GREY, GREY, GREY))


def _paste(image: np.ndarray, x: int, y: int, canvas: np.ndarray) -> None:
    """The letterbox without interpolation: the image on grey at (x, y), cut at the canvas edges."""
    canvas[...] = GREY
    height, width = canvas.shape[:2]
    x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + image.shape[1], width), min(y + image.shape[0], height)
    if x1 > x0 and y1 > y0:
        canvas[y0:y1, x0:x1] = image[y0 - y:y1 - y, x0 - x:x1 - x]


def _moved_corners(corners: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    xs = corners[:, 0::2] * matrix[0, 0] + matrix[0, 2]
    ys = corners[:, 1::2] * matrix[1, 1] + matrix[1, 2]
    return np.column_stack([xs.min(1), ys.min(1), xs.max(1), ys.max(1)])


def _kept_boxes(corners: np.ndarray, region: tuple, augment: Augment) -> np.ndarray:
    """Clip `corners` in place to `region` (x0, y0, x1, y1); True for the boxes worth keeping."""
    area = (corners[:, 2] - corners[:, 0]) * (corners[:, 3] - corners[:, 1])
    x0, y0, x1, y1 = region
    np.clip(corners[:, 0::2], x0, x1, out=corners[:, 0::2])
    np.clip(corners[:, 1::2], y0, y1, out=corners[:, 1::2])
    w, h = corners[:, 2] - corners[:, 0], corners[:, 3] - corners[:, 1]
    return (w >= augment.min_box_pixels) & (h >= augment.min_box_pixels) & \
        (w * h >= augment.min_box_kept * np.maximum(area, 1e-12))


def _yolo_labels(corners: np.ndarray, classes: np.ndarray, net_w: int, net_h: int) -> np.ndarray:
    labels = np.empty((len(classes), 5), np.float32)
    labels[:, 0] = classes
    labels[:, 1] = (corners[:, 0] + corners[:, 2]) / (2 * net_w)
    labels[:, 2] = (corners[:, 1] + corners[:, 3]) / (2 * net_h)
    labels[:, 3] = (corners[:, 2] - corners[:, 0]) / net_w
    labels[:, 4] = (corners[:, 3] - corners[:, 1]) / net_h
    return labels


def _to_tensor(canvas: np.ndarray) -> torch.Tensor:
    # NHWC uint8 permuted to NCHW is channels_last already; .float() keeps that layout.
    return torch.from_numpy(canvas).permute(0, 3, 1, 2).float().mul_(1 / 255)


def _targets(labels: list[np.ndarray]) -> torch.Tensor:
    counts = [len(x) for x in labels]
    rows = np.concatenate(labels) if labels else np.zeros((0, 5), np.float32)
    index = np.repeat(np.arange(len(labels), dtype=np.float32), counts)
    return torch.from_numpy(np.column_stack([index, rows]).astype(np.float32)).reshape(-1, 6)


def epoch_order(count: int, seed: int, epoch: int) -> np.ndarray:
    """The shuffled image order of one epoch, the same in every process."""
    return np.random.default_rng([seed, epoch, 0x5EED]).permutation(count)
