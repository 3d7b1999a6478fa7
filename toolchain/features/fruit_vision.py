"""Seed 002's recognition front end in integers: its steps, and the features it measures per object.

The FPGA takes the Y channel of a frame and of the stored background, finds the fruits and
measures each. The steps, in order (`features.fruit_dataset.scene_objects` runs them):
`fruit_pixels` (luma, the difference against the background, the shadow test, erosion
and dilation: a mask), `fruit_segmentation` (reclaim, separate, join: the mask's objects)
and here, per object:

    features      per object, in integers: area S (pixels), the crack count C (pixel edges
                  between the object and the rest, counted in one raster pass), the sums of
                  x, y, x^2, y^2, xy (second moments), the mean R, G, B, and from them

        perimeter  L = C * 201 / 256                    (pi / 4 in 8 fraction bits)
        roundness  O = clamp(round(256 * 4 pi S / L^2), 1, 256)   (the paper's 1..256 scale)
        axes       H, W = 4 sqrt(l1 / S), 4 sqrt(l2 / S)  (l1 >= l2 the eigenvalues of the
                   central second moments: the axes of the ellipse with the object's moments)
        ratio      f = H / W, eccentricity e = sqrt(H^2 - W^2) / H, both in `fraction_bits`
        colour     hue (degrees 0..359), saturation and value (0..255) of the mean R, G, B
                   (with `rim`, over the object's `interior` only: its outer `rim` rings, whose
                   pixels mix the fruit with the platform under the optics' blur, left out),
                   or, with the background frame and the platform's reference colour P, of the
                   light-corrected mean c' = clamp(round(sum_frame_c * P_c / sum_background_c),
                   0, 255) per channel c: the same accumulators run over the stored background
                   frame under the object's pixels measure the light (level, gradient, colour
                   temperature) that falls on the fruit, so the colour comes out as under the
                   reference light. With `drift`, also divided by the frame/background ratio
                   of the platform pixels outside every object (a light change between the two
                   exposures): c' = round(sum_frame_c P_c Bo_c / (sum_background_c Fo_c)).

Why this perimeter: a digital boundary's crack count (or its 8-connected chain) overestimates
a curve's length. The crack code of a digital disk of radius r is 8r long, so 4 pi S / C^2
comes out near pi^2/16 = 0.62 for a circle. For a curve at a random angle the crack count is
(|cos| + |sin|) times the length, 4/pi on average, so C x pi/4 is an unbiased length for
isotropic outlines (Cauchy-Crofton), and a digital disk's roundness comes out at 1. It needs
only a counter and one constant multiplier in a raster scan, no boundary tracing.
`tests/test_fruit_vision.py` checks disks and ellipses of known perimeter against it and
against OpenCV's contour length.

Every function takes and returns NumPy integer arrays; `fast` paths use OpenCV where its
result is exactly the integer definition above (the tests compare each with a literal loop).

Memory: the per-pixel steps (`fruit_pixels`: luma, the difference, shadow and chromaticity
tests, the box sums) run band by band of rows (`BAND_PIXELS`, a window's halo rows read beyond
the band), so that their int32/int64 temporaries take a few MB whatever the frame; the
separation of touching fruits (`fruit_segmentation`) runs on each object's bounding box, its
erosion levels held as one image of depths; the per-object sums here are taken band by band.
Each result is the whole-frame formulation's, the same integers (`tests/test_fruit_memory.py`
compares them). The front end so peaks below `PEAK_BYTES_PER_PIXEL` per pixel of the pair (it
was 159), and the fruit recipe's default `limits.image_pixels` keeps two busy workers within
`MEMORY_BUDGET`.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from toolchain.features.fruit_pixels import label_counts, row_bands
from toolchain.features.fruit_segmentation import fits16

PI_OVER_4 = 201                   # round(256 * pi / 4): the perimeter's constant, 8 fraction bits
FOUR_PI = 3217                    # round(256 * 4 * pi): roundness numerator, 8 fraction bits
# The peak of `fruit_dataset.scene_objects` per pixel of the pair, the decoded background and
# frame (6 bytes) included: `benchmarks/fruit_frontend_memory.py` measures 44 on rendered scenes
# and 54 on a frame one fruit fills (every pixel an object's); `tests/test_fruit_memory.py` holds it.
PEAK_BYTES_PER_PIXEL = 64
# What the fruit recipe's default `limits.image_pixels` is sized for: its default workers on a
# 2-core machine (one per core), each on a pair at that limit, within half of 24 GB.
MEMORY_BUDGET = 12 * 2 ** 30
BUDGET_WORKERS = 2


def crack_counts(labels: np.ndarray, count: int) -> np.ndarray:
    """Per label 1..count: the pixel edges between it and anything else (image border included)."""
    labels = np.asarray(labels)
    height = labels.shape[0]
    edges = np.zeros(count + 1, np.int64)
    # band by band of rows, the labels with a ring of 0 around them: the edges within each row,
    # and those above each row of the band (below the last row too, in the last band)
    for y0, y1 in row_bands((height, labels.shape[1] + 2)):
        rows = np.pad(labels[y0:y1], ((0, 0), (1, 1)))
        last = y1 == height
        column = np.pad(labels[max(y0 - 1, 0):y1], ((1 if y0 == 0 else 0, 1 if last else 0), (0, 0)))
        for a, b in ((rows[:, 1:], rows[:, :-1]), (column[1:], column[:-1])):
            differ = a != b
            edges += np.bincount(a[differ], minlength=count + 1)
            edges += np.bincount(b[differ], minlength=count + 1)
    return edges[1:]


def hue_saturation_value(r: int, g: int, b: int) -> tuple[int, int, int]:
    """Integer HSV of one colour: hue in degrees 0..359, saturation and value 0..255
    (the usual hardware form: max, min, their difference, one division each)."""
    high, low = max(r, g, b), min(r, g, b)
    delta = high - low
    value = high
    saturation = 0 if high == 0 else (255 * delta + high // 2) // high
    if delta == 0:
        return 0, saturation, value
    if high == r:
        hue = (60 * (g - b) + delta // 2) // delta
    elif high == g:
        hue = 120 + (60 * (b - r) + delta // 2) // delta
    else:
        hue = 240 + (60 * (r - g) + delta // 2) // delta
    return hue % 360, saturation, value


def _label_sums(labels: np.ndarray, count: int, images=(), shape: bool = True) -> dict:
    """Per label 1..count (row L - 1 for label L), band by band of rows, exact int64: "area" (pixels),
    with `shape` the sums "x", "y", "xx", "yy", "xy" of the pixels' coordinates and "low", "high"
    (min and max x, y), and for each (H, W, 3) image of `images` "colour" i: its (3, count) sums
    of each channel over the label's pixels."""
    width = labels.shape[1]
    out = {"area": np.zeros(count, np.int64)}
    if shape:
        out.update({name: np.zeros(count, np.int64) for name in ("x", "y", "xx", "yy", "xy")})
        out["low"], out["high"] = np.full((2, count), np.iinfo(np.int64).max), np.full((2, count), -1, np.int64)
    for i in range(len(images)):
        out[f"colour {i}"] = np.zeros((3, count), np.int64)
    for y0, y1 in row_bands(labels.shape):
        band = labels[y0:y1].ravel()
        pixels = np.flatnonzero(band)
        if not len(pixels):
            continue
        ids = band[pixels].astype(np.int64) - 1
        out["area"] += np.bincount(ids, minlength=count)
        if shape:
            ys, xs = np.divmod(pixels, width)
            ys += y0
            for name, values in (("x", xs), ("y", ys), ("xx", xs * xs), ("yy", ys * ys), ("xy", xs * ys)):
                np.add.at(out[name], ids, values)
            for row, values in enumerate((xs, ys)):
                np.minimum.at(out["low"][row], ids, values)
                np.maximum.at(out["high"][row], ids, values)
        for i, image in enumerate(images):
            values = image[y0:y1].reshape(-1, 3)[pixels].astype(np.int64)
            for c in range(3):
                np.add.at(out[f"colour {i}"][c], ids, values[:, c])
    return out


def _corrected(frame_sum: int, background_sum: int, reference: int) -> int:
    """clamp(round(frame_sum * reference / background_sum), 0, 255), exact."""
    if frame_sum <= 0:
        return 0
    if background_sum <= 0:
        return 255
    return min(255, (2 * frame_sum * reference + background_sum) // (2 * background_sum))


def interior(labels: np.ndarray, rim: int) -> np.ndarray:
    """The labels less their `rim` outer pixel rings: `rim` times, a pixel keeps its label only
    where all its 3x3 neighbours (outside the image: none) hold the same label; an object left
    with no pixel keeps all of them. int32."""
    labels = np.asarray(labels).astype(np.int32)
    count = int(labels.max(initial=0))
    if rim <= 0 or count == 0:
        return labels
    fits16(labels, "interior")
    kernel = np.ones((3, 3), np.uint8)
    out = labels.astype(np.uint16)
    for _ in range(rim):
        low = cv2.erode(out, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        high = cv2.dilate(out, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        out[(low != out) | (high != out)] = 0
        del low, high
    kept = label_counts(out.ravel(), count + 1) > 0
    lost = ~kept[labels] & (labels > 0)
    out = out.astype(np.int32)
    out[lost] = labels[lost]
    return out


def features(labels: np.ndarray, rgb: np.ndarray, fraction_bits: int = 8, background: np.ndarray | None = None,
             platform=None, outside: np.ndarray | None = None, rim: int = 0) -> list[dict]:
    """The integer features of every labelled object (see the module text), in label order.

    `labels` (H, W) ints, objects 1..n each with at least one pixel; `rgb` the (H, W, 3) uint8
    frame. With `background` (the stored empty-platform frame, RGB) and `platform` (the
    platform's R, G, B under the reference light) the colour is the light-corrected mean; with
    `outside` too (a mask of platform pixels, outside every object) also corrected for the
    light change between the two exposures. Each row also gives "rgb", the mean colour used."""
    labels = np.asarray(labels)
    count = int(labels.max(initial=0))
    if count == 0:
        return []
    if labels.size * max(255, max(labels.shape) ** 2) >= 2 ** 63:   # the largest sum: x^2 over every pixel
        raise ValueError(f"features: an image of {labels.shape} is too large for exact int64 sums")
    # the sums band by band of rows (exact integers, so those of the whole frame), not int64
    # coordinates of every object pixel at once
    sums = _label_sums(labels, count)
    area = sums["area"]
    if (area == 0).any():
        raise ValueError(f"features: labels {(np.flatnonzero(area == 0) + 1).tolist()} have no pixels")
    light = None
    lit = background is not None and platform is not None
    # the colour of the interior only with `rim`
    inner = _label_sums(interior(labels, rim) if rim > 0 else labels, count, (rgb, background) if lit else (rgb,),
                        shape=False)
    csize, colour = inner["area"], inner["colour 0"]
    if lit:
        light = inner["colour 1"]
        reference = [int(v) for v in platform]
        if outside is not None and outside.any():
            out_frame, out_background = np.zeros(3, np.int64), np.zeros(3, np.int64)
            for y0, y1 in row_bands(outside.shape):
                where = outside[y0:y1].astype(bool)
                out_frame += rgb[y0:y1][where].sum(axis=0, dtype=np.int64)
                out_background += background[y0:y1][where].sum(axis=0, dtype=np.int64)
        else:
            out_frame = out_background = np.ones(3, np.int64)
    box = [sums["low"][0], sums["low"][1], sums["high"][0], sums["high"][1]]
    cracks = crack_counts(labels, count)
    one = 1 << fraction_bits
    rows = []
    for k in range(count):
        s = int(area[k])
        sx, sy = int(sums["x"][k]), int(sums["y"][k])
        # central moments times S^2, exact integers: S * sum(x^2) - (sum x)^2, ...
        a = s * int(sums["xx"][k]) - sx * sx
        c = s * int(sums["yy"][k]) - sy * sy
        b = s * int(sums["xy"][k]) - sx * sy
        root = math.isqrt((a - c) ** 2 + 4 * b * b)
        l1, l2 = (a + c + root), max(a + c - root, 0)            # 2 S^2 x the eigenvalues
        # the covariance's eigenvalues are l / (2 S^2), so H = 4 sqrt(l1 / (2 S^2)); in
        # `fraction_bits`: H * 2^f = isqrt(8 l1 4^f / S^2)
        long_axis = math.isqrt(8 * l1 * one * one // (s * s))
        short_axis = math.isqrt(8 * l2 * one * one // (s * s))
        perimeter = int(cracks[k]) * PI_OVER_4                     # L in 8 fraction bits
        roundness = (FOUR_PI * s * 256 * 256 + (perimeter * perimeter) // 2) // (perimeter * perimeter)
        roundness = min(256, max(1, roundness))
        ratio = (long_axis * one + short_axis // 2) // short_axis if short_axis else 0
        eccentricity = ((math.isqrt(max(long_axis * long_axis - short_axis * short_axis, 0)) * one
                         + long_axis // 2) // long_axis) if long_axis else 0
        if light is None:
            n = int(csize[k])
            mean = [(int(colour[ch][k]) + n // 2) // n for ch in range(3)]
        else:
            mean = [_corrected(int(colour[ch][k]) * int(out_background[ch]), int(light[ch][k]) * int(out_frame[ch]),
                               reference[ch]) for ch in range(3)]
        hue, saturation, value = hue_saturation_value(*mean)
        rows.append({"label": k + 1, "area": s, "cracks": int(cracks[k]), "perimeter": perimeter,
                     "long_axis": long_axis, "short_axis": short_axis, "roundness": roundness, "ratio": ratio,
                     "eccentricity": eccentricity, "hue": hue, "saturation": saturation, "value": value,
                     "rgb": mean, "box": [int(box[0][k]), int(box[1][k]), int(box[2][k]) + 1, int(box[3][k]) + 1]})
    return rows
