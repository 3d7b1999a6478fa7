"""Seed 002's recognition front end in integers, each step as the FPGA computes it.

    luma          Y = (77 R + 150 G + 29 B + 128) >> 8      (BT.601 in 8 fraction bits; the
                  weights add up to 256, so white stays 255)
    difference    D = |Y_frame - Y_background|, foreground where D > threshold
    erode, dilate 3x3 squares, `erosions` then `dilations` times (outside the image counts
                  as background for erosion, so an object at the border shrinks there too)
    sobel         |Gx| + |Gy| of the 3x3 Sobel kernels (the edge image the paper draws; the
                  L1 magnitude, as hardware adds rather than squares)
    objects       8-connected regions of the mask, labelled in raster order (the first pixel
                  met names the region), smaller than `min_area` dropped
    features      per object, in integers: area S (pixels), the crack count C (pixel edges
                  between the object and the rest, counted in one raster pass), the sums of
                  x, y, x^2, y^2, xy (second moments), the mean R, G, B, and from them

        perimeter  L = C * 201 / 256                    (pi / 4 in 8 fraction bits)
        roundness  O = clamp(round(256 * 4 pi S / L^2), 1, 256)   (the paper's 1..256 scale)
        axes       H, W = 4 sqrt(l1 / S), 4 sqrt(l2 / S)  (l1 >= l2 the eigenvalues of the
                   central second moments: the axes of the ellipse with the object's moments)
        ratio      f = H / W, eccentricity e = sqrt(H^2 - W^2) / H, both in `fraction_bits`
        colour     hue (degrees 0..359), saturation and value (0..255) of the mean R, G, B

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
"""

from __future__ import annotations

import math

import cv2
import numpy as np

PI_OVER_4 = 201                   # round(256 * pi / 4): the perimeter's constant, 8 fraction bits
FOUR_PI = 3217                    # round(256 * 4 * pi): roundness numerator, 8 fraction bits


def luma(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (H, W) uint8 Y."""
    r, g, b = (rgb[..., i].astype(np.int32) for i in range(3))
    return ((77 * r + 150 * g + 29 * b + 128) >> 8).astype(np.uint8)


def foreground(y_frame: np.ndarray, y_background: np.ndarray, threshold: int) -> np.ndarray:
    """1 where |Y_frame - Y_background| > threshold (uint8 0/1)."""
    return (np.abs(y_frame.astype(np.int16) - y_background.astype(np.int16)) > threshold).astype(np.uint8)


def erode(mask: np.ndarray, times: int) -> np.ndarray:
    """3x3 erosion `times` times; outside the image is background."""
    kernel = np.ones((3, 3), np.uint8)
    return cv2.erode(mask, kernel, iterations=times, borderType=cv2.BORDER_CONSTANT, borderValue=0) if times else mask


def dilate(mask: np.ndarray, times: int) -> np.ndarray:
    """3x3 dilation `times` times; outside the image is background."""
    kernel = np.ones((3, 3), np.uint8)
    return cv2.dilate(mask, kernel, iterations=times, borderType=cv2.BORDER_CONSTANT, borderValue=0) if times else mask


def sobel(image: np.ndarray) -> np.ndarray:
    """|Gx| + |Gy| of the 3x3 Sobel kernels, zero outside the image (int32)."""
    padded = np.pad(image.astype(np.int32), 1)
    a = padded
    gx = (a[:-2, 2:] + 2 * a[1:-1, 2:] + a[2:, 2:]) - (a[:-2, :-2] + 2 * a[1:-1, :-2] + a[2:, :-2])
    gy = (a[2:, :-2] + 2 * a[2:, 1:-1] + a[2:, 2:]) - (a[:-2, :-2] + 2 * a[:-2, 1:-1] + a[:-2, 2:])
    return np.abs(gx) + np.abs(gy)


def objects(mask: np.ndarray, min_area: int) -> np.ndarray:
    """Labels 1..n of the 8-connected regions with at least `min_area` pixels, numbered in
    raster order of their first pixel (0 = background), as int32."""
    count, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8, ltype=cv2.CV_32S)
    if count <= 1:
        return np.zeros(mask.shape, np.int32)
    flat = labels.ravel()
    first = np.full(count, flat.size, np.int64)
    np.minimum.at(first, flat, np.arange(flat.size))
    areas = np.bincount(flat, minlength=count)
    kept = [k for k in np.argsort(first) if k != 0 and areas[k] >= min_area]
    renumber = np.zeros(count, np.int32)
    renumber[kept] = np.arange(1, len(kept) + 1)
    return renumber[labels]


def crack_counts(labels: np.ndarray, count: int) -> np.ndarray:
    """Per label 1..count: the pixel edges between it and anything else (image border included)."""
    padded = np.pad(labels, 1)
    edges = np.zeros(count + 1, np.int64)
    for a, b in ((padded[:, 1:], padded[:, :-1]), (padded[1:, :], padded[:-1, :])):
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


def features(labels: np.ndarray, rgb: np.ndarray, fraction_bits: int = 8) -> list[dict]:
    """The integer features of every labelled object (see the module text), in label order."""
    count = int(labels.max(initial=0))
    if count == 0:
        return []
    ys, xs = np.nonzero(labels)
    ids = labels[ys, xs]
    area = np.bincount(ids, minlength=count + 1)[1:].astype(np.int64)
    xs64, ys64 = xs.astype(np.int64), ys.astype(np.int64)
    sums = {key: np.zeros(count, dtype=object) for key in ("x", "y", "xx", "yy", "xy", "r", "g", "b")}
    channels = {"r": rgb[ys, xs, 0].astype(np.int64), "g": rgb[ys, xs, 1].astype(np.int64),
                "b": rgb[ys, xs, 2].astype(np.int64)}
    for key, values in (("x", xs64), ("y", ys64), ("xx", xs64 * xs64), ("yy", ys64 * ys64), ("xy", xs64 * ys64),
                        *channels.items()):
        for k in range(count):      # exact integer sums (Python ints), per object
            sums[key][k] = int(values[ids == k + 1].sum())
    cracks = crack_counts(labels, count)
    one = 1 << fraction_bits
    rows = []
    for k in range(count):
        s = int(area[k])
        sx, sy = sums["x"][k], sums["y"][k]
        # central moments times S^2, exact integers: S * sum(x^2) - (sum x)^2, ...
        a = s * sums["xx"][k] - sx * sx
        c = s * sums["yy"][k] - sy * sy
        b = s * sums["xy"][k] - sx * sy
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
        mean = [(sums[ch][k] + s // 2) // s for ch in ("r", "g", "b")]
        hue, saturation, value = hue_saturation_value(*mean)
        rows.append({"label": k + 1, "area": s, "cracks": int(cracks[k]), "perimeter": perimeter,
                     "long_axis": long_axis, "short_axis": short_axis, "roundness": roundness, "ratio": ratio,
                     "eccentricity": eccentricity, "hue": hue, "saturation": saturation, "value": value,
                     "box": [int(xs[ids == k + 1].min()), int(ys[ids == k + 1].min()),
                             int(xs[ids == k + 1].max()) + 1, int(ys[ids == k + 1].max()) + 1]})
    return rows
