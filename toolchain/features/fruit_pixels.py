"""Seed 002's front end, its per-pixel steps in integers, each as the FPGA computes it.

    luma          Y = (77 R + 150 G + 29 B + 128) >> 8      (BT.601 in 8 fraction bits; the
                  weights add up to 256, so white stays 255)
    difference    D = |Y_frame - Y_background|, foreground where D * 256 > threshold * Y_background
                  (with the front end's `smooth`, Y taken as 3x3 sums of Y, `box3`, for the
                  difference and the shadow test alike: the sensor noise averages out, the
                  outline comes out smoother)
    shadow        not foreground where darker than the background by at most `shadow_depth` / 256
                  and not `chromatic` at `shadow_chroma` on (2 r + 1)^2 sums of R, G, B (`box`,
                  r = the front end's `shadow_radius`: 1 the 3x3 sums, the default; 2 the 5x5 sums)
                  (the threshold in 1/256 of the background's own level: under dim light the
                  difference a fruit makes shrinks with the light, and so does the threshold;
                  one multiplier and one comparator, no division)
    erode, dilate 3x3 squares, `erosions` then `dilations` times (outside the image counts
                  as background for erosion, so an object at the border shrinks there too)
    sobel         |Gx| + |Gy| of the 3x3 Sobel kernels (the edge image the paper draws; the
                  L1 magnitude, as hardware adds rather than squares)

The mask these steps give is cut into objects by `fruit_segmentation`, and
`fruit_vision.features` measures them. Every function takes and returns NumPy integer
arrays; `fast` paths use OpenCV where its result is exactly the integer definition above
(the tests compare each with a literal loop).

Memory: every step here runs band by band of rows (`row_bands`, `BAND_PIXELS` values each, a
window's halo rows read beyond the band), so that its int32/int64 temporaries take a few MB
whatever the frame; each result is the whole-frame formulation's, the same integers
(`tests/test_fruit_memory.py` compares them). `label_counts` and `first_pixels` are the
band-by-band reductions the later steps count labels with.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

# The per-pixel steps work on bands of about this many values (pixels x channels): chromatic's
# int64 temporaries, some 150 bytes a value, stay near 10 MB however large the frame.
BAND_PIXELS = 1 << 16


def row_bands(shape) -> list[tuple[int, int]]:
    """Row ranges [y0, y1) of about BAND_PIXELS values each (a row: the product of shape[1:])
    covering shape[0] rows."""
    height, row = (shape[0], math.prod(shape[1:])) if len(shape) else (1, 1)
    rows = max(1, BAND_PIXELS // max(row, 1))
    return [(y, min(y + rows, height)) for y in range(0, height, rows)]


def luma(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (H, W) uint8 Y."""
    out = np.empty(rgb.shape[:2], np.uint8)
    for y0, y1 in row_bands(rgb.shape):
        r, g, b = (rgb[y0:y1, ..., i].astype(np.int32) for i in range(3))
        out[y0:y1] = (77 * r + 150 * g + 29 * b + 128) >> 8
    return out


def foreground(y_frame: np.ndarray, y_background: np.ndarray, threshold: int) -> np.ndarray:
    """1 where |Y_frame - Y_background| * 256 > threshold * Y_background (uint8 0/1): the
    threshold in 1/256 of the background's level (so 25 is about 10%)."""
    out = np.empty(np.shape(y_frame), np.uint8)
    for y0, y1 in row_bands(out.shape):
        background = y_background[y0:y1].astype(np.int32)
        difference = np.abs(y_frame[y0:y1].astype(np.int32) - background)
        out[y0:y1] = difference * 256 > threshold * background
    return out


def _box_sums(image: np.ndarray, radius: int) -> np.ndarray:
    """`box` of the whole of `image` at once (its temporaries: a few int32 copies of it)."""
    padded = np.pad(image.astype(np.int32), ((radius, radius), (radius, radius)) + ((0, 0),) * (image.ndim - 2))
    h, w, n = image.shape[0], image.shape[1], 2 * radius + 1
    return sum(padded[j:j + h, i:i + w] for j in range(n) for i in range(n))


def _box_band(image: np.ndarray, radius: int, y0: int, y1: int) -> np.ndarray:
    """`box(image, radius)`'s rows y0..y1-1, from the band and the `radius` rows around it."""
    lo, hi = max(y0 - radius, 0), min(y1 + radius, image.shape[0])
    return _box_sums(image[lo:hi], radius)[y0 - lo:y1 - lo]


def box3(image: np.ndarray) -> np.ndarray:
    """3x3 sums (zero outside the image), int32, per channel."""
    return box(image, 1)


def box(image: np.ndarray, radius: int) -> np.ndarray:
    """(2 radius + 1)^2 sums (zero outside the image), int32, per channel (radius 1: `box3`)."""
    out = np.empty(image.shape, np.int32)
    for y0, y1 in row_bands(image.shape):
        out[y0:y1] = _box_band(image, radius, y0, y1)
    return out


def box_at(image: np.ndarray, radius: int, flat: np.ndarray) -> np.ndarray:
    """`box(image, radius).reshape(len, -1)[flat]` for ascending flat pixel indices, band by band
    (the sums of the other pixels are never held): (len(flat), channels) int32."""
    width = image.shape[1]
    out = np.empty((len(flat),) + image.shape[2:], np.int32)
    bands = row_bands(image.shape)
    cuts = np.searchsorted(flat, [y0 * width for y0, _ in bands] + [image.shape[0] * width])
    for (y0, y1), start, stop in zip(bands, cuts[:-1], cuts[1:]):
        if stop > start:
            sums = _box_band(image, radius, y0, y1).reshape((-1,) + image.shape[2:])
            out[start:stop] = sums[flat[start:stop] - y0 * width]
    return out


def share_moves(f: np.ndarray, b: np.ndarray) -> np.ndarray:
    """F_c * sum(B) - B_c * sum(F) per channel c (the last axis) of int64 sums F, B of the frame
    and the background: the move of each channel's share of the sum, times sum(F) sum(B)."""
    return f * b.sum(axis=-1, keepdims=True) - b * f.sum(axis=-1, keepdims=True)


def chromatic(rgb_frame: np.ndarray, rgb_background: np.ndarray, chroma: int, radius: int = 1) -> np.ndarray:
    """1 where the frame's chromaticity differs from the background's (uint8 0/1): on 3x3 sums
    F, B of each channel c (noise averages out), some channel's share of the sum changes by
    more than chroma / 256 of itself, |F_c * sum(B) - B_c * sum(F)| * 256 > chroma * B_c * sum(F).
    A shadow or a change of the light's level keeps the chromaticity; a fruit changes it."""
    out = np.empty(rgb_frame.shape[:2], np.uint8)
    for y0, y1 in row_bands(rgb_frame.shape):
        f = _box_band(rgb_frame, radius, y0, y1).astype(np.int64)
        b = _box_band(rgb_background, radius, y0, y1).astype(np.int64)
        moved = np.abs(share_moves(f, b)) * 256 > chroma * b * f.sum(axis=2, keepdims=True)
        out[y0:y1] = moved.any(axis=2)
    return out


def shadow(rgb_frame: np.ndarray, rgb_background: np.ndarray, y_frame: np.ndarray, y_background: np.ndarray,
           depth: int, chroma: int, radius: int = 1) -> np.ndarray:
    """1 where the frame is the background in a shadow (uint8 0/1): darker, by at most `depth`
    (Y_b - Y_f) * 256 <= depth * Y_b, and not `chromatic` at `chroma` (on sums of `radius`)."""
    moved = chromatic(rgb_frame, rgb_background, chroma, radius)
    out = np.empty(np.shape(y_frame), np.uint8)
    for y0, y1 in row_bands(out.shape):
        yf, yb = y_frame[y0:y1].astype(np.int32), y_background[y0:y1].astype(np.int32)
        out[y0:y1] = (yf < yb) & ((yb - yf) * 256 <= depth * yb) & (moved[y0:y1] == 0)
    return out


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


def label_counts(ids: np.ndarray, length: int) -> np.ndarray:
    """np.bincount(ids, minlength=length) of flat ints 0..length-1, BAND_PIXELS at a time (bincount
    copies its input to int64 first, 8 bytes a pixel)."""
    out = np.zeros(length, np.int64)
    for start in range(0, ids.size, BAND_PIXELS):
        out += np.bincount(ids[start:start + BAND_PIXELS], minlength=length)
    return out


def first_pixels(ids: np.ndarray, length: int) -> np.ndarray:
    """Per id 0..length-1 the flat index of its first pixel (ids.size where it has none), int64,
    BAND_PIXELS at a time (not an int64 index of every pixel at once)."""
    first = np.full(length, ids.size, np.int64)
    for start in range(0, ids.size, BAND_PIXELS):
        part = ids[start:start + BAND_PIXELS]
        np.minimum.at(first, part, np.arange(start, start + part.size))
    return first
