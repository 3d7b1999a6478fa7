"""Seed 002's integer vision front end (toolchain/features/fruit_vision.py).

What this proves: each step equals a literal loop written from the module text (erosion,
dilation, Sobel, the raster-order labelling, the crack count) and agrees with OpenCV where
OpenCV computes the same thing (grey level, Sobel, HSV); the perimeter estimate gives a
digital disk a roundness near 1 (the crack count alone gives pi^2/16 = 0.62) and ellipses their
analytic roundness, axes, ratio and eccentricity; hand-counted cases pin the integers.
"""

import math

import cv2
import numpy as np
import pytest

from toolchain.features import fruit_vision as fv


def test_luma_by_hand_and_against_opencv():
    rgb = np.array([[[255, 255, 255], [0, 0, 0], [255, 0, 0], [0, 255, 0], [0, 0, 255], [10, 200, 90]]], np.uint8)
    assert fv.luma(rgb).tolist() == [[255, 0, 77, 149, 29, (77 * 10 + 150 * 200 + 29 * 90 + 128) >> 8]]
    noise = np.random.default_rng(0).integers(0, 256, (40, 50, 3), dtype=np.uint8)
    assert np.abs(fv.luma(noise).astype(int) - cv2.cvtColor(noise, cv2.COLOR_RGB2GRAY).astype(int)).max() <= 1


def test_foreground_is_the_thresholded_absolute_difference():
    frame, background = np.array([[10, 200, 50, 0]], np.uint8), np.array([[30, 180, 50, 255]], np.uint8)
    assert fv.foreground(frame, background, 20).tolist() == [[0, 0, 0, 1]]       # 20 is not above 20
    assert fv.foreground(frame, background, 19).tolist() == [[1, 1, 0, 1]]


def literal_morphology(mask, op):
    h, w = mask.shape
    out = np.zeros_like(mask)
    for y in range(h):
        for x in range(w):
            window = [mask[yy, xx] if 0 <= yy < h and 0 <= xx < w else 0
                      for yy in range(y - 1, y + 2) for xx in range(x - 1, x + 2)]
            out[y, x] = op(window)
    return out


@pytest.mark.parametrize("seed", range(3))
def test_erosion_and_dilation_equal_the_literal_3x3_loops(seed):
    mask = (np.random.default_rng(seed).random((17, 23)) < 0.6).astype(np.uint8)
    assert fv.erode(mask, 1).tolist() == literal_morphology(mask, min).tolist()
    assert fv.dilate(mask, 1).tolist() == literal_morphology(mask, max).tolist()
    twice = literal_morphology(literal_morphology(mask, min), min)
    assert fv.erode(mask, 2).tolist() == twice.tolist()


def test_sobel_equals_the_literal_kernels_and_opencv():
    image = np.random.default_rng(1).integers(0, 256, (13, 9)).astype(np.uint8)
    kx = [[-1, 0, 1], [-2, 0, 2], [-1, 0, 1]]
    h, w = image.shape
    get = lambda y, x: int(image[y, x]) if 0 <= y < h and 0 <= x < w else 0
    expected = [[abs(sum(kx[j][i] * get(y + j - 1, x + i - 1) for j in range(3) for i in range(3)))
                 + abs(sum(kx[i][j] * get(y + j - 1, x + i - 1) for j in range(3) for i in range(3)))
                 for x in range(w)] for y in range(h)]
    assert fv.sobel(image).tolist() == expected
    f = image.astype(np.float64)
    opencv = (np.abs(cv2.Sobel(f, -1, 1, 0, ksize=3, borderType=cv2.BORDER_CONSTANT))
              + np.abs(cv2.Sobel(f, -1, 0, 1, ksize=3, borderType=cv2.BORDER_CONSTANT)))
    assert np.array_equal(fv.sobel(image), opencv.astype(np.int32))


def literal_labels(mask, min_area):
    """A raster scan with union-find, 8-connected; regions numbered by their first pixel."""
    h, w = mask.shape
    parent = {}
    label = np.zeros((h, w), int)

    def find(a):
        while parent[a] != a:
            a = parent[a]
        return a
    nxt = 1
    for y in range(h):
        for x in range(w):
            if not mask[y, x]:
                continue
            seen = [label[yy, xx] for yy, xx in ((y - 1, x - 1), (y - 1, x), (y - 1, x + 1), (y, x - 1))
                    if 0 <= yy < h and 0 <= xx < w and label[yy, xx]]
            if not seen:
                parent[nxt] = nxt
                label[y, x] = nxt
                nxt += 1
            else:
                roots = sorted({find(s) for s in seen})
                label[y, x] = roots[0]
                for r in roots[1:]:
                    parent[r] = roots[0]
    roots = np.vectorize(lambda v: find(v) if v else 0)(label) if nxt > 1 else label
    order, out = {}, np.zeros((h, w), np.int32)
    areas = {r: int((roots == r).sum()) for r in set(roots.ravel()) - {0}}
    for y in range(h):
        for x in range(w):
            r = roots[y, x]
            if r and areas[r] >= min_area and r not in order:
                order[r] = len(order) + 1
    for r, k in order.items():
        out[roots == r] = k
    return out


@pytest.mark.parametrize("seed", range(4))
def test_objects_are_the_literal_raster_scan_labels(seed):
    mask = (np.random.default_rng(seed).random((21, 26)) < 0.45).astype(np.uint8)
    for min_area in (1, 4):
        assert fv.objects(mask, min_area).tolist() == literal_labels(mask, min_area).tolist()


def test_crack_counts_by_hand():
    labels = np.zeros((6, 8), np.int32)
    labels[1, 1] = 1                      # one pixel: 4 edges
    labels[3:5, 3:6] = 2                  # a 3 x 2 block: 2 (3 + 2) = 10
    labels[0, 6], labels[1, 7] = 3, 3     # two diagonal pixels, one 8-connected object: 8
    assert fv.crack_counts(labels, 3).tolist() == [4, 10, 8]


def disk(r):
    m = np.zeros((2 * r + 9, 2 * r + 9), np.uint8)
    cv2.circle(m, (r + 4, r + 4), r, 1, -1)
    return m


@pytest.mark.parametrize("r, low", [(8, 0.85), (15, 0.92), (30, 0.95), (60, 0.97)])
def test_a_digital_disk_is_round(r, low):
    """Near 1, and nearer the larger the disk (the digitised outline's corners matter less)."""
    mask = disk(r)
    (f,) = fv.features(fv.objects(mask, 1), np.zeros(mask.shape + (3,), np.uint8))
    assert low * 256 <= f["roundness"] <= 256
    raw = 4 * math.pi * f["area"] / f["cracks"] ** 2               # the crack count alone: 8r long, ~pi^2 / 16
    assert raw < 0.65 and abs(f["roundness"] / 256 - min(1.0, raw * 16 / math.pi ** 2)) < 0.01
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    opencv = 4 * math.pi * cv2.contourArea(contours[0]) / cv2.arcLength(contours[0], True) ** 2
    assert abs(f["roundness"] / 256 - 1) < abs(opencv - 1) + 0.02    # as close to 1 as OpenCV's contour gets
    assert abs(f["long_axis"] / 256 - 2 * r) <= 0.05 * r + 1 and f["ratio"] == 256 and f["eccentricity"] < 40


@pytest.mark.parametrize("a, b, angle", [(60, 30, 0), (60, 30, 30), (50, 40, 70), (80, 20, 15)])
def test_ellipses_give_their_analytic_features(a, b, angle):
    size = 2 * a + 10
    mask = np.zeros((size, size), np.uint8)
    cv2.ellipse(mask, (size // 2, size // 2), (a, b), angle, 0, 360, 1, -1)
    (f,) = fv.features(fv.objects(mask, 1), np.zeros(mask.shape + (3,), np.uint8))
    h = ((a - b) / (a + b)) ** 2
    perimeter = math.pi * (a + b) * (1 + 3 * h / (10 + math.sqrt(4 - 3 * h)))    # Ramanujan
    roundness = 4 * math.pi * math.pi * a * b / perimeter ** 2
    assert abs(f["roundness"] / 256 - roundness) < 0.08
    assert abs(f["long_axis"] / 256 - 2 * a) < 0.03 * 2 * a and abs(f["short_axis"] / 256 - 2 * b) < 0.05 * 2 * b
    assert abs(f["ratio"] / 256 - a / b) < 0.05 * a / b
    assert abs(f["eccentricity"] / 256 - math.sqrt(a * a - b * b) / a) < 0.02


@pytest.mark.parametrize("rgb", [(255, 0, 0), (200, 30, 40), (30, 200, 40), (40, 30, 200), (120, 120, 120),
                                 (250, 220, 10), (90, 60, 30), (10, 10, 11)])
def test_integer_hsv_agrees_with_opencv(rgb):
    hue, saturation, value = fv.hue_saturation_value(*rgb)
    ch, cs, cv = cv2.cvtColor(np.array([[rgb]], np.uint8), cv2.COLOR_RGB2HSV)[0, 0].astype(int)   # hue in 2 degrees
    assert min(abs(hue - 2 * ch), 360 - abs(hue - 2 * ch)) <= 2
    assert abs(saturation - cs) <= 1 and value == cv


def test_colour_features_are_the_mean_colours_hsv():
    labels = np.zeros((4, 4), np.int32)
    labels[:2, :2] = 1
    rgb = np.zeros((4, 4, 3), np.uint8)
    rgb[:2, :2] = [[[200, 0, 0], [220, 0, 0]], [[200, 20, 0], [220, 20, 0]]]   # mean (210, 10, 0)
    (f,) = fv.features(labels, rgb)
    assert (f["hue"], f["saturation"], f["value"]) == fv.hue_saturation_value(210, 10, 0) == (3, 255, 210)
    assert (f["area"], f["cracks"], f["box"]) == (4, 8, [0, 0, 2, 2])
