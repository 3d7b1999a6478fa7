"""Seed 002's recognition front end in integers, each step as the FPGA computes it.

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
    reclaim       a pale fruit's outer part, which the shadow test takes for shadow (as dark, nearly
                  the platform's chromaticity), back: each region of the cleaned mask measures the
                  shift of its chromaticity from the background's (`chromaticity_shift`, sums over
                  it), and up to `steps` 3x3 steps around it a candidate pixel (foreground by the
                  difference, not in the mask) joins it when its own chromaticity (3x3 sums) is
                  nearer the region's than the background's: a shadow only darkens, it does not
                  move the chromaticity, so it stays out
    separate      touching fruits, by dynamics (`separate_by_dynamics`, the hardware form of the
                  h-maxima of a distance transform): the mask is eroded level by level, up to
                  `depth` levels ("square": 3x3 squares, the chessboard distance; "octagon": the
                  4-neighbour cross and the square in turn, the octagonal distance, so that a
                  diagonal body thins as fast as an upright one). The 8-connected components of
                  the levels form a tree (a component at level k holds those of level k + 1
                  inside it); walking down it from each object, an only child is followed, and
                  where a component splits, each child lasting at least `dynamic` more levels is
                  a fruit of its own, shorter-lived children (a pear's lobe, a spike's root,
                  a noise bridge's remains) are ignored; a component with no such child is a
                  marker, numbered in raster order of its first pixel. The markers are then
                  flooded back from the deepest level down: at each level its markers are
                  placed and every labelled region grows within that level, 3x3 steps (`grow`:
                  the lowest label where several reach a pixel in the same step) until nothing
                  changes, so that two fruits meet at the neck between them whatever their
                  sizes. Objects under `min_area` pixels are then dropped. The older fixed-depth
                  form (`separate`: the cores of exactly `times` erosions, grown back `times`
                  steps) remains as the front end's split "depth".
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
    """1 where |Y_frame - Y_background| * 256 > threshold * Y_background (uint8 0/1): the
    threshold in 1/256 of the background's level (so 25 is about 10%)."""
    background = y_background.astype(np.int32)
    difference = np.abs(y_frame.astype(np.int32) - background)
    return (difference * 256 > threshold * background).astype(np.uint8)


def box3(image: np.ndarray) -> np.ndarray:
    """3x3 sums (zero outside the image), int32, per channel."""
    padded = np.pad(image.astype(np.int32), ((1, 1), (1, 1)) + ((0, 0),) * (image.ndim - 2))
    h, w = image.shape[:2]
    return sum(padded[j:j + h, i:i + w] for j in range(3) for i in range(3))


def box(image: np.ndarray, radius: int) -> np.ndarray:
    """(2 radius + 1)^2 sums (zero outside the image), int32, per channel (radius 1: `box3`)."""
    padded = np.pad(image.astype(np.int32), ((radius, radius), (radius, radius)) + ((0, 0),) * (image.ndim - 2))
    h, w, n = image.shape[0], image.shape[1], 2 * radius + 1
    return sum(padded[j:j + h, i:i + w] for j in range(n) for i in range(n))


def share_moves(f: np.ndarray, b: np.ndarray) -> np.ndarray:
    """F_c * sum(B) - B_c * sum(F) per channel c (the last axis) of int64 sums F, B of the frame
    and the background: the move of each channel's share of the sum, times sum(F) sum(B)."""
    return f * b.sum(axis=-1, keepdims=True) - b * f.sum(axis=-1, keepdims=True)


def chromatic(rgb_frame: np.ndarray, rgb_background: np.ndarray, chroma: int, radius: int = 1) -> np.ndarray:
    """1 where the frame's chromaticity differs from the background's (uint8 0/1): on 3x3 sums
    F, B of each channel c (noise averages out), some channel's share of the sum changes by
    more than chroma / 256 of itself, |F_c * sum(B) - B_c * sum(F)| * 256 > chroma * B_c * sum(F).
    A shadow or a change of the light's level keeps the chromaticity; a fruit changes it."""
    f, b = box(rgb_frame, radius).astype(np.int64), box(rgb_background, radius).astype(np.int64)
    moved = np.abs(share_moves(f, b)) * 256 > chroma * b * f.sum(axis=2, keepdims=True)
    return moved.any(axis=2).astype(np.uint8)


def shadow(rgb_frame: np.ndarray, rgb_background: np.ndarray, y_frame: np.ndarray, y_background: np.ndarray,
           depth: int, chroma: int, radius: int = 1) -> np.ndarray:
    """1 where the frame is the background in a shadow (uint8 0/1): darker, by at most `depth`
    (Y_b - Y_f) * 256 <= depth * Y_b, and not `chromatic` at `chroma` (on sums of `radius`)."""
    yf, yb = y_frame.astype(np.int32), y_background.astype(np.int32)
    dark = (yf < yb) & ((yb - yf) * 256 <= depth * yb)
    return (dark & (chromatic(rgb_frame, rgb_background, chroma, radius) == 0)).astype(np.uint8)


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
    return _raster_order(labels, count, min_area)


NO_LABEL = 65535                  # "no labelled neighbour" in `_lowest_neighbours` (labels are uint16)


def _labels16(labels, what: str) -> np.ndarray:
    """`labels` as int32, refused when they do not fit the uint16 images of the 3x3 label steps."""
    out = np.asarray(labels).astype(np.int32)
    count = int(out.max(initial=0))
    if count >= NO_LABEL:
        raise ValueError(f"{what}: {count} labels, at most {NO_LABEL - 1}")
    return out


def _lowest_neighbours(labels: np.ndarray) -> np.ndarray:
    """Per pixel the lowest label among its 3x3 neighbourhood (0 = none), NO_LABEL where none (uint16)."""
    key = np.where(labels > 0, labels, NO_LABEL).astype(np.uint16)
    return cv2.erode(key, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=NO_LABEL)


def grow(labels: np.ndarray, mask: np.ndarray, steps: int) -> np.ndarray:
    """`steps` 3x3 growth steps of `labels` (int, 0 = none) within `mask`: per step, every pixel
    of the mask without a label takes the lowest label among its 8 neighbours' (as they were
    before the step), if any. Labelled pixels keep theirs. int32."""
    out = _labels16(labels, "grow")
    free = mask.astype(bool) & (out == 0)
    for _ in range(steps):
        lowest = _lowest_neighbours(out)
        take = free & (lowest != NO_LABEL)
        if not take.any():
            break
        out[take] = lowest[take]
        free &= ~take
    return out


SHIFT_BITS = 12                   # fraction bits of an object's chromaticity shift (`chromaticity_shift`)


def chromaticity_shift(labels: np.ndarray, rgb_frame: np.ndarray, rgb_background: np.ndarray) -> np.ndarray:
    """(n + 1, 3) int64, row L for label L (row 0 and labels without pixels: zeros): how far the
    object's chromaticity (each channel's share of R + G + B) moves from the background's under
    it, over all its pixels, in SHIFT_BITS fraction bits: with F_c, B_c the frame's and the
    background's sums of channel c over the object, v_c = round(2^12 (F_c sum(B) - B_c sum(F)) /
    (sum(F) sum(B))) (halves up)."""
    ids = np.asarray(labels).ravel()
    count = int(ids.max(initial=0)) + 1
    # float64 sums of 8-bit values are exact below 2^53 (any frame of under 3.5e13 pixels)
    sums = [np.bincount(ids, image[..., c].ravel().astype(np.float64), count).astype(np.int64)
            for image in (rgb_frame, rgb_background) for c in range(3)]
    out = np.zeros((count, 3), np.int64)
    for label in range(1, count):
        f, b = [int(sums[c][label]) for c in range(3)], [int(sums[3 + c][label]) for c in range(3)]
        denominator = sum(f) * sum(b)
        if denominator:
            out[label] = [(((f[c] * sum(b) - b[c] * sum(f)) << (SHIFT_BITS + 1)) + denominator) // (2 * denominator)
                          for c in range(3)]
    return out


def reclaim(labels: np.ndarray, rgb_frame: np.ndarray, rgb_background: np.ndarray, candidates: np.ndarray,
            steps: int) -> np.ndarray:
    """`steps` 3x3 growth steps of `labels` (int, 0 = none) into the `candidates` (0/1) whose colour
    says they belong to the object beside them (a pale fruit's outer part the shadow test took for
    shadow): per step, every candidate pixel without a label, with L the lowest label among its 8
    neighbours (as they were before the step), takes L when its chromaticity is nearer L's than
    the background's, that is, when its shift from the background, on 3x3 sums f, b (zero outside
    the image), points past half of L's (`chromaticity_shift` v_L):
        2^13 sum_c v_L,c (f_c sum(b) - b_c sum(f)) >= |v_L|^2 sum(f) sum(b),  v_L not zero.
    A shadow darkens without moving the chromaticity, so it is never nearer the object's. int32."""
    out = _labels16(labels, "reclaim")
    free = np.flatnonzero(np.asarray(candidates).astype(bool) & (out == 0))
    if not steps or not out.any() or not len(free):
        return out
    shift = chromaticity_shift(out, rgb_frame, rgb_background)
    length = (shift * shift).sum(axis=1)
    # the 3x3 sums at the candidate pixels only (the rest never join)
    f = box3(rgb_frame).reshape(-1, 3)[free].astype(np.int64)
    b = box3(rgb_background).reshape(-1, 3)[free].astype(np.int64)
    moved = share_moves(f, b)
    scale = f.sum(axis=1) * b.sum(axis=1)
    flat = out.reshape(-1)
    for _ in range(steps):
        lowest = _lowest_neighbours(out).reshape(-1)[free]
        label = np.where(lowest != NO_LABEL, lowest, 0).astype(np.int64)
        along = (shift[label] * moved).sum(axis=1)
        take = (length[label] > 0) & ((along << (SHIFT_BITS + 1)) >= length[label] * scale)
        if not take.any():
            break
        flat[free[take]] = label[take]
        keep = ~take
        free, moved, scale = free[keep], moved[keep], scale[keep]
    return out


def separate(mask: np.ndarray, times: int, min_area: int) -> np.ndarray:
    """Objects of the mask with touching ones split at one erosion depth (the fixed-depth form,
    `dynamic` 0 in the front end): the cores of the mask eroded `times` times, grown back `times`
    steps within it; objects under `min_area` pixels dropped; numbered 1..n in raster order of
    their first pixel, int32. `times` 0 is `objects`."""
    if times <= 0:
        return objects(mask, min_area)
    grown = grow(objects(erode(mask.astype(np.uint8), times), 1), mask, times)
    return _raster_order(grown, int(grown.max(initial=0)) + 1, min_area)


CROSS = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)


def erosion_levels(mask: np.ndarray, depth: int, shape: str = "square") -> list[np.ndarray]:
    """[mask, mask eroded once, ..., eroded `depth` times] (the empty levels left out, so every
    level holds a pixel; [] for an empty mask), uint8 0/1. "square": each erosion a 3x3 square
    (the chessboard distance); "octagon": the 4-neighbour cross at odd steps, the square at
    even ones (the octagonal distance, nearer a circle: a diagonal body thins as fast as an
    upright one)."""
    level = (np.asarray(mask) != 0).astype(np.uint8)
    levels = []
    square = np.ones((3, 3), np.uint8)
    while level.any() and len(levels) <= depth:
        levels.append(level)
        kernel = CROSS if shape == "octagon" and len(levels) % 2 == 1 else square
        level = cv2.erode(level, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return levels


def markers(mask: np.ndarray, depth: int, dynamic: int, shape: str = "square") -> tuple[np.ndarray, list[int]]:
    """The markers of touching fruits by dynamics (see the module text): (int32 image of markers
    1..n numbered in raster order of their first pixel, the erosion level of each marker).

    The component tree of the erosion levels 0..depth: a component at level k holds its children,
    the 8-connected components of level k + 1 inside it. A child lasts from level k + 1 to its
    last level with a descendant (levels past `depth` are not computed). Walking down
    from each component of the mask: an only child is walked into; of several children, where
    at least two last `dynamic` levels or more (top - k >= dynamic), each of those is walked on
    as a fruit of its own and the others are ignored; where one does, the walk goes on into it;
    where none does (or there are no children), the component itself is a marker."""
    levels = erosion_levels(mask, depth, shape)
    if not levels:
        return np.zeros(np.shape(mask), np.int32), []
    labels, parents = [], []
    for k, level in enumerate(levels):
        count, image = cv2.connectedComponents(level, connectivity=8, ltype=cv2.CV_32S)
        labels.append((count - 1, image))
        if k:
            ids, first = np.unique(image.ravel(), return_index=True)
            parent = np.zeros(count, np.int64)
            parent[ids] = labels[k - 1][1].ravel()[first]
            parents.append(parent)
    last = len(levels) - 1
    top = [np.full(labels[k][0] + 1, k, np.int64) for k in range(len(levels))]
    children = [[[] for _ in range(labels[k][0] + 1)] for k in range(len(levels))]
    for k in range(last, 0, -1):
        for c in range(1, labels[k][0] + 1):
            p = int(parents[k - 1][c])
            children[k - 1][p].append(c)
            top[k - 1][p] = max(top[k - 1][p], top[k][c])
    found = []                                         # (level, component) of every marker
    todo = [(0, c) for c in range(1, labels[0][0] + 1)]
    while todo:
        k, c = todo.pop()
        kids = children[k][c]
        lasting = kids if len(kids) == 1 else [d for d in kids if top[k + 1][d] - k >= dynamic]
        if len(lasting) >= 2:
            todo += [(k + 1, d) for d in lasting]
        elif len(lasting) == 1:
            todo.append((k + 1, lasting[0]))
        else:
            found.append((k, c))
    firsts = []
    for k, c in found:
        image = labels[k][1]
        firsts.append(int(np.flatnonzero(image.ravel() == c)[0]))
    order = np.argsort(firsts, kind="stable")
    out = np.zeros(levels[0].shape, np.int32)
    where = []
    for n, i in enumerate(order, start=1):
        k, c = found[i]
        out[labels[k][1] == c] = n
        where.append(k)
    return out, where


def flood(seeds: np.ndarray, seed_levels: list[int], mask: np.ndarray, shape: str = "square") -> np.ndarray:
    """The markers grown back level by level (a watershed of the chessboard distance): from the
    deepest erosion level down to the mask itself, the markers of that level are placed, then
    every labelled region grows within that level by 3x3 steps (`grow`) until no pixel changes.
    Every mask pixel connected to a marker ends labelled. int32."""
    depth = max(seed_levels, default=-1)
    levels = erosion_levels(mask, depth, shape) if depth >= 0 else []
    out = np.zeros(np.shape(mask), np.int32)
    steps = sum(np.shape(mask))
    for k in range(len(levels) - 1, -1, -1):
        for n, level in enumerate(seed_levels, start=1):
            if level == k:
                out[seeds == n] = n
        out = grow(out, levels[k], steps)
    return out


def separate_by_dynamics(mask: np.ndarray, depth: int, dynamic: int, min_area: int, shape: str = "square") -> np.ndarray:
    """Objects of the mask with touching fruits split by `markers` (erosion up to `depth`,
    dynamic `dynamic`) and `flood`; objects under `min_area` pixels dropped; numbered 1..n in
    raster order of their first pixel, int32. `depth` 0 is `objects`."""
    if depth <= 0:
        return objects(mask, min_area)
    seeds, seed_levels = markers(mask, depth, dynamic, shape)
    grown = flood(seeds, seed_levels, mask, shape)
    return _raster_order(grown, int(grown.max(initial=0)) + 1, min_area)


def _raster_order(labels: np.ndarray, count: int, min_area: int) -> np.ndarray:
    """Labels 0..count-1 renumbered 1..n in raster order of their first pixel, those under
    `min_area` pixels (and 0) going to 0."""
    if count <= 1:
        return np.zeros(labels.shape, np.int32)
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


def _sums(ids: np.ndarray, values: np.ndarray, count: int) -> np.ndarray:
    """Exact int64 sums of `values` per id 0..count-1 (ids ascending, every id present)."""
    starts = np.searchsorted(ids, np.arange(count))
    return np.add.reduceat(values.astype(np.int64), starts)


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
    _labels16(labels, "interior")
    kernel = np.ones((3, 3), np.uint8)
    out = labels.astype(np.uint16)
    for _ in range(rim):
        low = cv2.erode(out, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        high = cv2.dilate(out, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        out = np.where((low == out) & (high == out), out, 0).astype(np.uint16)
    kept = np.bincount(out.ravel(), minlength=count + 1) > 0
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
    flat = labels.ravel()
    pixels = np.flatnonzero(flat)
    ids = flat[pixels].astype(np.int64)
    order = np.argsort(ids, kind="stable")
    pixels, ids = pixels[order], ids[order] - 1                  # grouped by label, raster order within
    area = np.bincount(ids, minlength=count)
    if (area == 0).any():
        raise ValueError(f"features: labels {(np.flatnonzero(area == 0) + 1).tolist()} have no pixels")
    ys, xs = np.divmod(pixels, labels.shape[1])
    sums = {"x": _sums(ids, xs, count), "y": _sums(ids, ys, count), "xx": _sums(ids, xs * xs, count),
            "yy": _sums(ids, ys * ys, count), "xy": _sums(ids, xs * ys, count)}
    if rim > 0:                                                  # the colour of the interior only
        inner = interior(labels, rim).ravel()
        cpixels = np.flatnonzero(inner)
        cids = inner[cpixels].astype(np.int64)
        corder = np.argsort(cids, kind="stable")
        cpixels, cids = cpixels[corder], cids[corder] - 1
    else:
        cpixels, cids = pixels, ids
    csize = np.bincount(cids, minlength=count)
    frame = rgb.reshape(-1, 3)[cpixels]
    colour = [_sums(cids, frame[:, c], count) for c in range(3)]
    light = None
    if background is not None and platform is not None:
        under = background.reshape(-1, 3)[cpixels]
        light = [_sums(cids, under[:, c], count) for c in range(3)]
        reference = [int(v) for v in platform]
        if outside is not None and outside.any():
            out_frame = rgb[outside.astype(bool)].astype(np.int64).sum(axis=0)
            out_background = background[outside.astype(bool)].astype(np.int64).sum(axis=0)
        else:
            out_frame = out_background = np.ones(3, np.int64)
    starts = np.searchsorted(ids, np.arange(count))
    box = [np.minimum.reduceat(xs, starts), np.minimum.reduceat(ys, starts),
           np.maximum.reduceat(xs, starts), np.maximum.reduceat(ys, starts)]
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
