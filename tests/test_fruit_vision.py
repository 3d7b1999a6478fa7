"""Seed 002's integer vision front end (toolchain/features/fruit_pixels.py, fruit_segmentation.py, fruit_vision.py).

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

from toolchain.features import fruit_pixels as px
from toolchain.features import fruit_segmentation as seg
from toolchain.features import fruit_vision as fv


def test_luma_by_hand_and_against_opencv():
    rgb = np.array([[[255, 255, 255], [0, 0, 0], [255, 0, 0], [0, 255, 0], [0, 0, 255], [10, 200, 90]]], np.uint8)
    assert px.luma(rgb).tolist() == [[255, 0, 77, 149, 29, (77 * 10 + 150 * 200 + 29 * 90 + 128) >> 8]]
    noise = np.random.default_rng(0).integers(0, 256, (40, 50, 3), dtype=np.uint8)
    assert np.abs(px.luma(noise).astype(int) - cv2.cvtColor(noise, cv2.COLOR_RGB2GRAY).astype(int)).max() <= 1


def test_foreground_is_the_difference_relative_to_the_background_level():
    # |d| * 256 > t * Y_b: t = 32 is 1/8 of the background's level
    frame = np.array([[96, 112, 113, 75, 20, 0, 1, 255]], np.uint8)
    background = np.array([[128, 128, 128, 64, 16, 0, 0, 200]], np.uint8)
    # 32*256 > 32*128 yes; 16*256 = 4096 = 32*128 not above; 15 no; 11*256 = 2816 > 2048 yes;
    # 4*256 = 1024 > 512 yes; 0 > 0 no; a black background: any difference; 55*256 > 6400 yes
    assert px.foreground(frame, background, 32).tolist() == [[1, 0, 0, 1, 1, 0, 1, 1]]
    # at 64 (1/4): 4*256 = 1024 = 64*16 is not above; 55*256 = 14080 > 64*200 = 12800
    assert px.foreground(frame, background, 64).tolist() == [[0, 0, 0, 0, 0, 0, 1, 1]]


def literal_box3(image):
    h, w = image.shape[:2]
    return np.array([[sum(image[yy, xx].astype(np.int64) for yy in range(y - 1, y + 2) for xx in range(x - 1, x + 2)
                          if 0 <= yy < h and 0 <= xx < w) for x in range(w)] for y in range(h)])


def test_chromatic_and_shadow_by_hand_and_literal():
    background = np.full((3, 3, 3), [200, 200, 100], np.uint8)
    frame = background.copy()
    frame[:] = [100, 100, 50]                  # the same chromaticity at half the level: a shadow
    y = lambda im: px.luma(im)
    assert px.chromatic(frame, background, 1).sum() == 0
    # Y 94 against 189: (189 - 94) * 256 = 24320 <= 129 * 189 = 24381, > 128 * 189 = 24192
    assert (int(y(frame)[0, 0]), int(y(background)[0, 0])) == (94, 189)
    assert px.shadow(frame, background, y(frame), y(background), 129, 8).tolist() == [[1] * 3] * 3
    assert px.shadow(frame, background, y(frame), y(background), 128, 8).sum() == 0     # deeper than 128/256
    frame[:] = [100, 100, 60]                  # blue's share 60/260 against 100/500: +15.4% of itself
    # |F_b * sum(B) - B_b * sum(F)| * 256 = |540 * 4500 - 900 * 2340| * 256 = 324000 * 256 = 82944000,
    # chroma * B_b * sum(F) = c * 900 * 2340 = c * 2106000: above for c <= 39
    assert px.chromatic(frame, background, 39).tolist() == [[1] * 3] * 3
    assert px.chromatic(frame, background, 40).sum() == 0
    assert px.shadow(frame, background, y(frame), y(background), 200, 39).sum() == 0
    rng = np.random.default_rng(3)
    a, b = rng.integers(0, 256, (6, 7, 3), dtype=np.uint8), rng.integers(0, 256, (6, 7, 3), dtype=np.uint8)
    assert px.box3(a).tolist() == literal_box3(a).tolist()
    fa, fb = literal_box3(a), literal_box3(b)
    expected = [[int(any(abs(int(fa[y_, x, c]) * int(fb[y_, x].sum()) - int(fb[y_, x, c]) * int(fa[y_, x].sum())) * 256
                         > 30 * int(fb[y_, x, c]) * int(fa[y_, x].sum()) for c in range(3)))
                 for x in range(7)] for y_ in range(6)]
    assert px.chromatic(a, b, 30).tolist() == expected


def test_box_sums_and_the_wider_chromatic_window_equal_literal_loops():
    rng = np.random.default_rng(5)
    a, b = rng.integers(0, 256, (7, 8, 3), dtype=np.uint8), rng.integers(0, 256, (7, 8, 3), dtype=np.uint8)
    h, w = a.shape[:2]

    def literal_box(image, r):
        return np.array([[sum(image[yy, xx].astype(np.int64) for yy in range(y - r, y + r + 1)
                              for xx in range(x - r, x + r + 1) if 0 <= yy < h and 0 <= xx < w)
                          for x in range(w)] for y in range(h)])

    assert px.box(a, 1).tolist() == px.box3(a).tolist()
    assert px.box(a, 2).tolist() == literal_box(a, 2).tolist()
    assert px.box(a[..., 0], 2).tolist() == literal_box(a[..., 0], 2).tolist()
    assert int(px.box(np.full((5, 5), 255, np.uint8), 2)[2, 2]) == 25 * 255      # 5x5 window, no overflow
    fa, fb = literal_box(a, 2), literal_box(b, 2)
    expected = [[int(any(abs(int(fa[y, x, c]) * int(fb[y, x].sum()) - int(fb[y, x, c]) * int(fa[y, x].sum())) * 256
                         > 30 * int(fb[y, x, c]) * int(fa[y, x].sum()) for c in range(3)))
                 for x in range(w)] for y in range(h)]
    assert px.chromatic(a, b, 30, 2).tolist() == expected
    ya, yb = px.luma(a), px.luma(b)
    dark = (ya.astype(int) < yb) & ((yb.astype(int) - ya) * 256 <= 100 * yb.astype(int))
    assert px.shadow(a, b, ya, yb, 100, 30, 2).tolist() == (dark & (np.array(expected) == 0)).astype(int).tolist()
    # a shadow whose one noisy pixel moves the 3x3 chromaticity past `chroma` is still neutral on 5x5 sums
    background = np.full((7, 7, 3), [200, 200, 100], np.uint8)
    frame = np.full((7, 7, 3), [100, 100, 50], np.uint8)
    frame[3, 3] = [100, 100, 150]
    assert px.chromatic(frame, background, 30, 1)[3, 3] == 1
    assert px.chromatic(frame, background, 30, 2)[3, 3] == 0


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
    assert px.erode(mask, 1).tolist() == literal_morphology(mask, min).tolist()
    assert px.dilate(mask, 1).tolist() == literal_morphology(mask, max).tolist()
    twice = literal_morphology(literal_morphology(mask, min), min)
    assert px.erode(mask, 2).tolist() == twice.tolist()


def test_sobel_equals_the_literal_kernels_and_opencv():
    image = np.random.default_rng(1).integers(0, 256, (13, 9)).astype(np.uint8)
    kx = [[-1, 0, 1], [-2, 0, 2], [-1, 0, 1]]
    h, w = image.shape
    get = lambda y, x: int(image[y, x]) if 0 <= y < h and 0 <= x < w else 0
    expected = [[abs(sum(kx[j][i] * get(y + j - 1, x + i - 1) for j in range(3) for i in range(3)))
                 + abs(sum(kx[i][j] * get(y + j - 1, x + i - 1) for j in range(3) for i in range(3)))
                 for x in range(w)] for y in range(h)]
    assert px.sobel(image).tolist() == expected
    f = image.astype(np.float64)
    opencv = (np.abs(cv2.Sobel(f, -1, 1, 0, ksize=3, borderType=cv2.BORDER_CONSTANT))
              + np.abs(cv2.Sobel(f, -1, 0, 1, ksize=3, borderType=cv2.BORDER_CONSTANT)))
    assert np.array_equal(px.sobel(image), opencv.astype(np.int32))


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
        assert seg.objects(mask, min_area).tolist() == literal_labels(mask, min_area).tolist()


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
    (f,) = fv.features(seg.objects(mask, 1), np.zeros(mask.shape + (3,), np.uint8))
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
    (f,) = fv.features(seg.objects(mask, 1), np.zeros(mask.shape + (3,), np.uint8))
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


def literal_grow(labels, mask, steps):
    h, w = labels.shape
    out = labels.copy()
    for _ in range(steps):
        before = out.copy()
        for y in range(h):
            for x in range(w):
                if mask[y, x] and not before[y, x]:
                    near = [before[yy, xx] for yy in range(y - 1, y + 2) for xx in range(x - 1, x + 2)
                            if 0 <= yy < h and 0 <= xx < w and before[yy, xx]]
                    out[y, x] = min(near) if near else 0
    return out


@pytest.mark.parametrize("seed", range(3))
def test_grow_equals_the_literal_loop(seed):
    rng = np.random.default_rng(seed)
    mask = (rng.random((19, 24)) < 0.7).astype(np.uint8)
    labels = np.where(rng.random(mask.shape) < 0.05, rng.integers(1, 6, mask.shape), 0) * mask
    for steps in (0, 1, 3):
        assert seg.grow(labels, mask, steps).tolist() == literal_grow(labels, mask, steps).tolist()


def test_chromaticity_shift_by_hand():
    labels = np.array([[1, 1, 0, 3]])
    frame = np.array([[[150, 100, 50], [150, 100, 50], [9, 9, 9], [100, 100, 100]]], np.uint8)
    background = np.full((1, 4, 3), 100, np.uint8)
    # label 1: F = (300, 200, 100), B = (200, 200, 200), both summing to 600:
    # v = round(4096 * (F_c * 600 - B_c * 600) / 360000) = round(4096 * (100, 0, -100) / 600) = (683, 0, -683)
    assert seg.chromaticity_shift(labels, frame, background).tolist() == [[0, 0, 0], [683, 0, -683], [0, 0, 0], [0, 0, 0]]


def _reclaim_row(candidate_colour):
    """A 5 x 12 grey platform (120 each); a yellow object (180, 150, 60) on columns 0-2 is label
    1; columns 3-11 hold `candidate_colour` and are the candidates."""
    background = np.full((5, 12, 3), 120, np.uint8)
    frame = background.copy()
    frame[:, :3] = [180, 150, 60]
    frame[:, 3:] = candidate_colour
    labels = np.zeros((5, 12), np.int32)
    labels[:, :3] = 1
    candidates = np.zeros((5, 12), np.uint8)
    candidates[:, 3:] = 1
    return labels, frame, background, candidates


def test_reclaim_takes_a_pale_part_and_leaves_a_shadow():
    # the object's shift from the grey (1/3 each): (180, 150, 60) / 390 - 1/3 = (0.128, 0.051, -0.179)
    # a pale part (140, 130, 80) / 350 - 1/3 = (0.067, 0.038, -0.105): along the object's 0.57 of
    # its length (past half), so it is nearer the object's chromaticity: taken, one column a step
    labels, frame, background, candidates = _reclaim_row([140, 130, 80])
    out = seg.reclaim(labels, frame, background, candidates, 4)
    assert (out[:, :7] == 1).all() and (out[:, 7:] == 0).all()
    assert (seg.reclaim(labels, frame, background, candidates, 20)[:, 3:] == 1).all()
    # a shadow (60, 60, 60) keeps the grey chromaticity: only column 3, whose 3x3 window still
    # holds a column of the object, (3 * (180, 150, 60) + 6 * 60) / 2250 - 1/3 = (0.067, 0.027, -0.093),
    # 0.52 along: the one ring where the window sees the object
    labels, frame, background, candidates = _reclaim_row([60, 60, 60])
    out = seg.reclaim(labels, frame, background, candidates, 20)
    assert (out[:, :4] == 1).all() and (out[:, 4:] == 0).all()
    # an object of the background's own chromaticity has no direction: nothing is taken
    frame[:, :3] = 200
    assert (seg.reclaim(labels, frame, background, candidates, 20)[:, 3:] == 0).all()


def literal_reclaim(labels, frame, background, candidates, steps):
    h, w = labels.shape
    shift = {}
    for label in set(labels.ravel().tolist()) - {0}:
        ys, xs = np.nonzero(labels == label)
        f = [sum(int(frame[y, x, c]) for y, x in zip(ys, xs)) for c in range(3)]
        b = [sum(int(background[y, x, c]) for y, x in zip(ys, xs)) for c in range(3)]
        d = sum(f) * sum(b)
        shift[label] = [(2 * 4096 * (f[c] * sum(b) - b[c] * sum(f)) + d) // (2 * d) if d else 0 for c in range(3)]
    fs, bs = literal_box3(frame), literal_box3(background)
    out = labels.astype(np.int64).copy()
    for _ in range(steps):
        before = out.copy()
        for y in range(h):
            for x in range(w):
                if not candidates[y, x] or before[y, x]:
                    continue
                near = [before[yy, xx] for yy in range(y - 1, y + 2) for xx in range(x - 1, x + 2)
                        if 0 <= yy < h and 0 <= xx < w and before[yy, xx]]
                if not near:
                    continue
                v = shift[min(near)]
                f, b = [int(c) for c in fs[y, x]], [int(c) for c in bs[y, x]]
                along = sum(v[c] * (f[c] * sum(b) - b[c] * sum(f)) for c in range(3))
                if any(v) and 8192 * along >= sum(c * c for c in v) * sum(f) * sum(b):
                    out[y, x] = min(near)
    return out


@pytest.mark.parametrize("seed", range(3))
def test_reclaim_equals_the_literal_rule(seed):
    rng = np.random.default_rng(seed)
    h, w = 14, 17
    background = rng.integers(90, 140, (h, w, 3)).astype(np.uint8)
    frame = (background * rng.uniform(0.5, 1.0, (h, w, 1))).astype(np.uint8)
    labels = np.zeros((h, w), np.int32)
    for label, (y, x, colour) in enumerate([(3, 4, (200, 150, 40)), (9, 12, (40, 120, 60)), (10, 3, (150, 140, 120))], 1):
        labels[y - 2:y + 2, x - 2:x + 2] = label
        frame[y - 2:y + 2, x - 2:x + 2] = colour
    pale = rng.random((h, w)) < 0.4
    frame[pale] = (frame[pale] * [1.1, 1.0, 0.8]).clip(0, 255).astype(np.uint8)
    candidates = ((rng.random((h, w)) < 0.8) & (labels == 0)).astype(np.uint8)
    taken = []
    for steps in (1, 3, 8):
        out = seg.reclaim(labels, frame, background, candidates, steps)
        assert out.tolist() == literal_reclaim(labels, frame, background, candidates, steps).tolist()
        taken.append(int((out != labels).sum()))
    assert 0 < taken[0] <= taken[2] < candidates.sum()       # the rule takes some candidates, not all


def test_separate_two_touching_disks():
    """Two disks of radius 6 whose edges meet in one column: one object without separation;
    with it, two (the cores of 2 erosions do not meet), grown back to cover the disks, the
    contact going to the lowest label, numbered in raster order."""
    mask = np.zeros((17, 30), np.uint8)
    cv2.circle(mask, (8, 8), 6, 1, -1)         # columns 2..14
    cv2.circle(mask, (21, 8), 6, 1, -1)        # columns 15..27: 8-adjacent to the first
    assert seg.objects(mask, 1).max() == 1
    cores = seg.objects(px.erode(mask, 2), 1)
    assert cores.max() == 2 and (cores[:, :15] != 2).all() and (cores[:, 15:] != 1).all()
    split = seg.separate(mask, 2, 1)
    assert split.max() == 2
    assert split.tolist() == literal_grow(cores, mask, 2).tolist()
    assert ((split > 0) <= (mask > 0)).all()
    left, right = split[:, :15], split[:, 15:]
    assert set(np.unique(left)) <= {0, 1} and set(np.unique(right)) <= {0, 2}
    assert (left == 1).sum() == (right == 2).sum()                          # mirror images
    # the opening of each disk comes back: 2 erosions then 2 grown steps lose only the 4 tips
    # of each disk's outline (a radius-6 digital disk's one-pixel caps)
    assert 0 < mask.sum() - (split > 0).sum() <= 8
    assert seg.separate(mask, 0, 1).tolist() == seg.objects(mask, 1).tolist()
    assert seg.separate(mask, 2, (left == 1).sum() + 1).max() == 0            # min_area on the grown objects


def slow_features(labels, rgb, background=None, platform=None):
    """The per-object Python-int sums the fast path replaced (the colour part only)."""
    count = int(labels.max())
    out = []
    for k in range(1, count + 1):
        ys, xs = np.nonzero(labels == k)
        s = len(ys)
        frame = [sum(int(v) for v in rgb[ys, xs, c]) for c in range(3)]
        if background is None:
            mean = [(f + s // 2) // s for f in frame]
        else:
            under = [sum(int(v) for v in background[ys, xs, c]) for c in range(3)]
            mean = [min(255, max(0, round(f * p / u))) if u else 255 for f, u, p in zip(frame, under, platform)]
        out.append({"area": s, "rgb": mean, "box": [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1],
                    "sx": sum(int(x) for x in xs), "sxx": sum(int(x) * int(x) for x in xs)})
    return out


def test_features_fast_sums_equal_python_int_sums():
    rng = np.random.default_rng(5)
    mask = (rng.random((40, 60)) < 0.5).astype(np.uint8)
    labels = seg.objects(px.dilate(px.erode(mask, 1), 1), 1)
    rgb = rng.integers(0, 256, (40, 60, 3), dtype=np.uint8)
    background = rng.integers(1, 256, (40, 60, 3), dtype=np.uint8)
    for bg, platform in ((None, None), (background, (208, 204, 196))):
        fast = fv.features(labels, rgb, 8, bg, platform)
        slow = slow_features(labels, rgb, bg, platform)
        assert len(fast) == len(slow) == labels.max()
        for f, s in zip(fast, slow):
            assert (f["area"], f["rgb"], f["box"]) == (s["area"], s["rgb"], s["box"])
            assert (f["hue"], f["saturation"], f["value"]) == fv.hue_saturation_value(*s["rgb"])


def test_light_correction_by_hand():
    """Two pixels: frame (100, 50, 20) and (110, 60, 30) over a background of (150, 150, 100) and
    (160, 140, 100): sums 210, 110, 50 over 310, 290, 200; times P = (208, 204, 196):
    round(210 * 208 / 310) = round(140.9) = 141, round(110 * 204 / 290) = round(77.38) = 77,
    round(50 * 196 / 200) = 49. A pixel of platform outside, frame 2% darker than the
    background, corrects the drift: (102, 99, 98) over (104, 101, 100): 141 * 104 / 102 ..."""
    labels = np.array([[1, 1, 0]], np.int32)
    rgb = np.array([[[100, 50, 20], [110, 60, 30], [102, 99, 98]]], np.uint8)
    background = np.array([[[150, 150, 100], [160, 140, 100], [104, 101, 100]]], np.uint8)
    (f,) = fv.features(labels, rgb, 8, background, (208, 204, 196))
    assert f["rgb"] == [141, 77, 49]
    assert (f["hue"], f["saturation"], f["value"]) == fv.hue_saturation_value(141, 77, 49)
    (raw,) = fv.features(labels, rgb)
    assert raw["rgb"] == [105, 55, 25]
    outside = np.array([[0, 0, 1]], bool)
    (d,) = fv.features(labels, rgb, 8, background, (208, 204, 196), outside)
    # round(210 * 208 * 104 / (310 * 102)) = round(143.6) = 144; round(110 * 204 * 101 / (290 * 99)) = round(78.94)
    # = 79; round(50 * 196 * 100 / (200 * 98)) = 50
    assert d["rgb"] == [144, 79, 50]
    bright = fv.features(labels, np.full((1, 3, 3), 250, np.uint8), 8, np.full((1, 3, 3), 100, np.uint8), (208, 204, 196))
    assert bright[0]["rgb"] == [255, 255, 255]                               # clamped


def literal_markers(mask, depth, dynamic, shape="square", core=0):
    """The marker rule of the module text, written out: per level the components (literal raster
    labels), each child's last level by walking down, the walk from each component of the mask."""
    cross = [(0, -1), (-1, 0), (0, 0), (1, 0), (0, 1)]
    square = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1)]
    h, w = mask.shape
    levels, level = [], (mask != 0).astype(np.uint8)
    while level.any() and len(levels) <= depth:
        levels.append(level)
        kernel = cross if shape == "octagon" and len(levels) % 2 == 1 else square
        level = np.array([[int(all(0 <= y + dy < h and 0 <= x + dx < w and level[y + dy, x + dx]
                                   for dy, dx in kernel)) for x in range(w)] for y in range(h)], np.uint8)
    comps = [literal_labels(lv, 1) for lv in levels]

    def last(k, c):
        if k + 1 == len(levels):
            return k
        kids = set(np.unique(comps[k + 1][comps[k] == c])) - {0}
        return max([last(k + 1, d) for d in kids], default=k)
    found = []

    def walk(k, c):
        kids = sorted(set(np.unique(comps[k + 1][comps[k] == c])) - {0}) if k + 1 < len(levels) else []
        lasting = kids if len(kids) == 1 else [d for d in kids if last(k + 1, d) - k >= dynamic
                                               and last(k + 1, d) >= core]
        if len(lasting) >= 2:
            for d in lasting:
                walk(k + 1, d)
        elif lasting:
            walk(k + 1, lasting[0])
        else:
            found.append((k, c))
    for c in range(1, int(comps[0].max()) + 1) if levels else []:
        walk(0, c)
    out = np.zeros((h, w), np.int32)
    found.sort(key=lambda kc: int(np.flatnonzero((comps[kc[0]] == kc[1]).ravel())[0]))
    for n, (k, c) in enumerate(found, start=1):
        out[comps[k] == c] = n
    return out, [k for k, _ in found]


def literal_flood(seeds, seed_levels, mask, shape="square"):
    """Deepest level first: place that level's markers, then literal 3x3 growth steps within the
    level until nothing changes (the levels themselves are checked against literal erosions)."""
    levels = seg.erosion_levels(mask, max(seed_levels, default=-1), shape)
    out = np.zeros(mask.shape, np.int32)
    for k in range(len(levels) - 1, -1, -1):
        for n, lv in enumerate(seed_levels, start=1):
            if lv == k:
                out[seeds == n] = n
        while True:
            grown = literal_grow(out, levels[k], 1)
            if (grown == out).all():
                break
            out = grown
    return out


def test_erosion_levels_are_repeated_literal_erosions():
    mask = disk(9)
    square = seg.erosion_levels(mask, 50)
    assert len(square) == sum(px.erode(mask, k).any() for k in range(12)) == 7    # a square fits 7 times
    assert all(np.array_equal(a, px.erode(mask, k)) for k, a in enumerate(square))
    octagon = seg.erosion_levels(mask, 50, "octagon")
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    level = mask
    for k, a in enumerate(octagon):
        assert np.array_equal(a, level)
        level = cv2.erode(level, cross if k % 2 == 0 else np.ones((3, 3), np.uint8), borderValue=0)
    assert not level.any() and seg.erosion_levels(mask * 0, 5) == []
    assert [a.tolist() for a in seg.erosion_levels(mask, 3)] == [a.tolist() for a in square[:4]]


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("shape", ["square", "octagon"])
def test_markers_and_flood_equal_the_literal_rule(seed, shape):
    rng = np.random.default_rng(seed)
    mask = np.zeros((40, 48), np.uint8)
    for _ in range(6):
        cv2.circle(mask, tuple(int(v) for v in rng.integers(4, 44, 2)), int(rng.integers(2, 9)), 1, -1)
    mask |= (rng.random(mask.shape) < 0.03).astype(np.uint8)
    for depth, dynamic, core in ((6, 1, 0), (10, 2, 0), (3, 0, 0), (10, 1, 3), (10, 2, 5)):
        seeds, levels = seg.markers(mask, depth, dynamic, shape, core)
        want_seeds, want_levels = literal_markers(mask, depth, dynamic, shape, core)
        assert seeds.tolist() == want_seeds.tolist() and levels == want_levels
        assert seg.flood(seeds, levels, mask, shape).tolist() == literal_flood(seeds, levels, mask, shape).tolist()


@pytest.mark.parametrize("shape", ["square", "octagon"])
def test_separation_by_dynamics_on_hand_made_shapes(shape):
    """Two touching disks split (and the whole mask is covered); a disk with a small bump is not;
    a small disk alone keeps its core; a small disk touching a big one is split off, the
    boundary at the neck (the big one's flood does not eat into the small one)."""
    two = np.zeros((40, 70), np.uint8)
    cv2.circle(two, (17, 20), 14, 1, -1)
    cv2.circle(two, (46, 20), 14, 1, -1)              # 8-adjacent at one column
    assert seg.objects(two, 1).max() == 1
    split = seg.separate_by_dynamics(two, 16, 2, 1, shape)
    assert split.max() == 2 and ((split > 0) == (two > 0)).all()
    assert set(np.unique(split[:, :32])) == {0, 1} and set(np.unique(split[:, 32:])) == {0, 2}
    bump = np.zeros((44, 44), np.uint8)
    cv2.circle(bump, (20, 22), 14, 1, -1)
    cv2.circle(bump, (36, 22), 4, 1, -1)              # a lobe 9 pixels across on the disk's side
    assert seg.objects(bump, 1).max() == 1
    assert seg.separate_by_dynamics(bump, 16, 2, 1, shape).max() == 1
    assert seg.separate_by_dynamics(bump, 16, 2, 1, shape).astype(bool).sum() == bump.sum()
    small = np.zeros((20, 20), np.uint8)
    cv2.circle(small, (10, 10), 5, 1, -1)
    seeds, levels = seg.markers(small, 16, 3, shape)
    assert seeds.max() == 1 and levels == [len(seg.erosion_levels(small, 16, shape)) - 1] and seg.separate_by_dynamics(small, 16, 3, 1, shape).sum() == small.sum()
    pair = np.zeros((40, 64), np.uint8)
    cv2.circle(pair, (18, 20), 15, 1, -1)            # columns 3..33
    cv2.circle(pair, (41, 20), 7, 1, -1)             # columns 34..48
    split = seg.separate_by_dynamics(pair, 16, 2, 1, shape)
    assert split.max() == 2 and ((split > 0) == (pair > 0)).all()
    assert (split[:, 36:] != 1).all() and (split[:, :32] != 2).all()
    assert seg.separate_by_dynamics(pair, 0, 2, 1, shape).tolist() == seg.objects(pair, 1).tolist()


@pytest.mark.parametrize("shape", ["square", "octagon"])
def test_a_branch_thinner_than_the_core_is_not_a_fruit(shape):
    """A disk with a small knob on a neck 3 pixels wide: the knob lasts the dynamic (split off
    without `core`), but its core reaches only level 2 or 3, so with core 5 the walk ignores it
    and the flood gives its pixels to the disk."""
    knob = np.zeros((40, 60), np.uint8)
    cv2.circle(knob, (18, 20), 14, 1, -1)              # columns 4..32
    knob[19:22, 33:38] = 1                             # the neck
    cv2.circle(knob, (42, 20), 5, 1, -1)               # columns 37..47
    top = len(seg.erosion_levels(knob[:, 36:], 16, shape)) - 1     # the knob's own deepest level
    assert 2 <= top < 5
    assert seg.separate_by_dynamics(knob, 16, 2, 1, shape).max() == 2
    assert seg.separate_by_dynamics(knob, 16, 2, 1, shape, core=top).max() == 2
    whole = seg.separate_by_dynamics(knob, 16, 2, 1, shape, core=top + 1)
    assert whole.max() == 1 and ((whole > 0) == (knob > 0)).all()


def literal_join(labels, mask, colours, percent, alike, shape):
    """`join` written from its docstring: each pixel's level by counting the whole frame's erosion
    levels holding it, every 4-neighbour pair of pixels of two regions, joined pairs merged
    until nothing changes, then renumbered in raster order of the first pixel."""
    levels = seg.erosion_levels(mask, 254, shape)
    h, w = labels.shape
    level = [[sum(int(lv[y, x]) for lv in levels) for x in range(w)] for y in range(h)]
    deepest, neck = {}, {}
    for y in range(h):
        for x in range(w):
            a = int(labels[y, x])
            if a:
                deepest[a] = max(deepest.get(a, 0), level[y][x])
            for yy, xx in ((y, x + 1), (y + 1, x)):
                if yy < h and xx < w and a and labels[yy, xx] and labels[yy, xx] != a:
                    pair = tuple(sorted((a, int(labels[yy, xx]))))
                    neck[pair] = max(neck.get(pair, 0), min(level[y][x], level[yy][xx]))
    group = {a: a for a in deepest}
    for (a, b), n in neck.items():
        (ha, sa, va), (hb, sb, vb) = colours[a - 1], colours[b - 1]
        turn = min(abs(ha - hb), 360 - abs(ha - hb))
        if (percent and 100 * n >= percent * min(deepest[a], deepest[b]) and turn <= alike[0]
                and abs(sa - sb) <= alike[1] and abs(va - vb) <= alike[2]):
            old, new = max(group[a], group[b]), min(group[a], group[b])
            group = {k: new if g == old else g for k, g in group.items()}
    firsts = {}
    for y in range(h):
        for x in range(w):
            if labels[y, x]:
                firsts.setdefault(group[int(labels[y, x])], len(firsts) + 1)
    return np.array([[firsts[group[int(v)]] if v else 0 for v in row] for row in labels], np.int32)


@pytest.mark.parametrize("shape", ["square", "octagon"])
def test_join_rejoins_the_pieces_of_one_fruit_and_keeps_touching_fruits_apart(shape):
    """A banana-like bar cut across its middle (the neck is the bar's full width: 100% of its
    depth) is one object again when the colours are alike, two when they are not; two disks
    touching at a narrow neck stay two however alike; a third region far away keeps its place
    in the raster order."""
    mask = np.zeros((40, 90), np.uint8)
    labels = np.zeros(mask.shape, np.int32)
    mask[4:16, 4:60] = 1                                # the bar, 12 rows
    labels[4:16, 4:30], labels[4:16, 30:60] = 1, 2
    cv2.circle(mask, (15, 29), 9, 1, -1)
    cv2.circle(mask, (34, 29), 9, 1, -1)                # two disks meeting in a narrow neck
    disks = np.zeros(mask.shape, np.uint8)
    cv2.circle(disks, (15, 29), 9, 1, -1)
    labels[(disks > 0) & (labels == 0)] = 3
    labels[(mask > 0) & (labels == 0)] = 4
    mask[30:36, 70:80] = 1
    labels[30:36, 70:80] = 5
    assert seg.objects(mask, 1).max() == 3               # the bar, the disk pair, the block
    same = [(60, 100, 200)] * 5
    joined = seg.join(labels, mask, same, 60, (8, 12, 16), shape)
    assert joined.max() == 4 and len(np.unique(joined[4:16, 4:60])) == 1
    assert joined[29, 15] != joined[29, 34] and joined[4, 4] == 1 and joined[30, 70] == 4
    assert joined.tolist() == literal_join(labels, mask, same, 60, (8, 12, 16), shape).tolist()
    for other in ((69, 100, 200), (60, 113, 200), (60, 100, 183), (300, 100, 200)):   # one difference too many
        colours = [(60, 100, 200), other, (60, 100, 200), (60, 100, 200), (60, 100, 200)]
        apart = seg.join(labels, mask, colours, 60, (8, 12, 16), shape)
        assert apart.max() == 5 and apart.tolist() == literal_join(labels, mask, colours, 60, (8, 12, 16), shape).tolist()
    around = [(355, 100, 200), (3, 100, 200)] + same[2:]       # 8 degrees apart across 0
    assert seg.join(labels, mask, around, 60, (8, 12, 16), shape).max() == 4
    assert seg.join(labels, mask, same, 0, (8, 12, 16), shape).tolist() == labels.tolist()
    assert seg.join(labels, mask, same, 101, (8, 12, 16), shape).max() == 5   # no neck is wider than the bar


@pytest.mark.parametrize("seed", range(3))
def test_join_equals_the_literal_rule_on_random_blobs(seed):
    rng = np.random.default_rng(seed)
    mask = np.zeros((40, 48), np.uint8)
    for _ in range(7):
        cv2.circle(mask, tuple(int(v) for v in rng.integers(4, 44, 2)), int(rng.integers(3, 10)), 1, -1)
    labels = seg.separate_by_dynamics(mask, 16, 1, 1, "octagon")
    count = int(labels.max())
    colours = [tuple(int(v) for v in (rng.integers(0, 360), rng.integers(0, 40), rng.integers(0, 40)))
               for _ in range(count)]
    for percent in (30, 60, 90):
        got = seg.join(labels, mask, colours, percent, (180, 20, 20), "octagon")
        assert got.tolist() == literal_join(labels, mask, colours, percent, (180, 20, 20), "octagon").tolist()


def test_interior_takes_off_the_rim_and_keeps_tiny_objects():
    labels = np.zeros((9, 12), np.int32)
    labels[1:8, 1:6] = 1                  # 7 x 5: its interior after one ring is 5 x 3
    labels[1:8, 6:11] = 2                 # touching 1: the pixels along the contact are rim too
    labels[0, 11] = 3                     # one pixel: no interior, kept whole
    inner = fv.interior(labels, 1)
    assert (inner == 1).sum() == 5 * 3 and (inner == 2).sum() == 5 * 3 and inner[0, 11] == 3
    assert ((inner == 1) <= (labels == 1)).all() and fv.interior(labels, 0).tolist() == labels.tolist()
    rgb = np.zeros((9, 12, 3), np.uint8)
    rgb[labels == 1] = 250
    rgb[2:7, 2:5] = 100                   # the interior of object 1 is darker than its rim
    rows = fv.features(labels, rgb, rim=1)
    assert rows[0]["rgb"] == [100, 100, 100] and rows[0]["area"] == 35
    assert fv.features(labels, rgb)[0]["rgb"] == [(15 * 100 + 20 * 250 + 17) // 35] * 3

