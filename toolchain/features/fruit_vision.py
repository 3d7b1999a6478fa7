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
                  steps) remains as the front end's split "depth". A child must also reach
                  level `core` to count (a bract cut off at a notch does not).
    join          the pieces of one pale fruit that the separation cut at a notch, joined again
                  (`join`): two touching regions whose neck reaches a percentage of the thinner
                  one's deepest level and whose colours are alike (touching fruits meet at a
                  narrow neck)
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

Memory: the per-pixel steps (luma, the difference, shadow and chromaticity tests, the box sums)
run band by band of rows (`BAND_PIXELS`, a window's halo rows read beyond the band), so that
their int32/int64 temporaries take a few MB whatever the frame; the separation of touching
fruits runs on each object's bounding box, its erosion levels held as one image of depths; the
per-object sums are taken band by band. Each result is the whole-frame formulation's, the same
integers (`tests/test_fruit_memory.py` compares them). The front end so peaks below
`PEAK_BYTES_PER_PIXEL` per pixel of the pair (it was 159), and the fruit recipe's default
`limits.image_pixels` keeps two busy workers within `MEMORY_BUDGET`.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

PI_OVER_4 = 201                   # round(256 * pi / 4): the perimeter's constant, 8 fraction bits
FOUR_PI = 3217                    # round(256 * 4 * pi): roundness numerator, 8 fraction bits

# The per-pixel steps work on bands of about this many values (pixels x channels): chromatic's
# int64 temporaries, some 150 bytes a value, stay near 10 MB however large the frame.
BAND_PIXELS = 1 << 16
# The peak of `fruit_dataset.scene_objects` per pixel of the pair, the decoded background and
# frame (6 bytes) included: `benchmarks/fruit_frontend_memory.py` measures 44 on rendered scenes
# and 54 on a frame one fruit fills (every pixel an object's); `tests/test_fruit_memory.py` holds it.
PEAK_BYTES_PER_PIXEL = 64
# What the fruit recipe's default `limits.image_pixels` is sized for: its default workers on a
# 2-core machine (one per core), each on a pair at that limit, within half of 24 GB.
MEMORY_BUDGET = 12 * 2 ** 30
BUDGET_WORKERS = 2


def _bands(shape) -> list[tuple[int, int]]:
    """Row ranges [y0, y1) of about BAND_PIXELS values each (a row: the product of shape[1:])
    covering shape[0] rows."""
    height, row = (shape[0], math.prod(shape[1:])) if len(shape) else (1, 1)
    rows = max(1, BAND_PIXELS // max(row, 1))
    return [(y, min(y + rows, height)) for y in range(0, height, rows)]


def luma(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (H, W) uint8 Y."""
    out = np.empty(rgb.shape[:2], np.uint8)
    for y0, y1 in _bands(rgb.shape):
        r, g, b = (rgb[y0:y1, ..., i].astype(np.int32) for i in range(3))
        out[y0:y1] = (77 * r + 150 * g + 29 * b + 128) >> 8
    return out


def foreground(y_frame: np.ndarray, y_background: np.ndarray, threshold: int) -> np.ndarray:
    """1 where |Y_frame - Y_background| * 256 > threshold * Y_background (uint8 0/1): the
    threshold in 1/256 of the background's level (so 25 is about 10%)."""
    out = np.empty(np.shape(y_frame), np.uint8)
    for y0, y1 in _bands(out.shape):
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
    for y0, y1 in _bands(image.shape):
        out[y0:y1] = _box_band(image, radius, y0, y1)
    return out


def _box_at(image: np.ndarray, radius: int, flat: np.ndarray) -> np.ndarray:
    """`box(image, radius).reshape(len, -1)[flat]` for ascending flat pixel indices, band by band
    (the sums of the other pixels are never held): (len(flat), channels) int32."""
    width = image.shape[1]
    out = np.empty((len(flat),) + image.shape[2:], np.int32)
    bands = _bands(image.shape)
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
    for y0, y1 in _bands(rgb_frame.shape):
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
    for y0, y1 in _bands(out.shape):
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


def objects(mask: np.ndarray, min_area: int) -> np.ndarray:
    """Labels 1..n of the 8-connected regions with at least `min_area` pixels, numbered in
    raster order of their first pixel (0 = background), as int32."""
    count, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8, ltype=cv2.CV_32S)
    return _raster_order(labels, count, min_area)


NO_LABEL = 65535                  # "no labelled neighbour" in `_lowest_neighbours` (labels are uint16)


def _labels16(labels, what: str) -> np.ndarray:
    """`labels` as int32, refused when they do not fit the uint16 images of the 3x3 label steps."""
    out = np.asarray(labels).astype(np.int32)
    _fits16(out, what)
    return out


def _fits16(labels: np.ndarray, what: str) -> None:
    """`_labels16`'s refusal, without its copy."""
    count = int(labels.max(initial=0))
    if count >= NO_LABEL:
        raise ValueError(f"{what}: {count} labels, at most {NO_LABEL - 1}")


def _lowest_neighbours(labels: np.ndarray) -> np.ndarray:
    """Per pixel the lowest label among its 3x3 neighbourhood (0 = none), NO_LABEL where none (uint16)."""
    key = labels.astype(np.uint16)                 # the labels fit (`_labels16`); none -> NO_LABEL
    key[labels <= 0] = NO_LABEL
    return cv2.erode(key, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=NO_LABEL)


def _counts(ids: np.ndarray, length: int) -> np.ndarray:
    """np.bincount(ids, minlength=length) of flat ints 0..length-1, BAND_PIXELS at a time (bincount
    copies its input to int64 first, 8 bytes a pixel)."""
    out = np.zeros(length, np.int64)
    for start in range(0, ids.size, BAND_PIXELS):
        out += np.bincount(ids[start:start + BAND_PIXELS], minlength=length)
    return out


def _first_pixels(ids: np.ndarray, length: int) -> np.ndarray:
    """Per id 0..length-1 the flat index of its first pixel (ids.size where it has none), int64,
    BAND_PIXELS at a time (not an int64 index of every pixel at once)."""
    first = np.full(length, ids.size, np.int64)
    for start in range(0, ids.size, BAND_PIXELS):
        part = ids[start:start + BAND_PIXELS]
        np.minimum.at(first, part, np.arange(start, start + part.size))
    return first


def grow(labels: np.ndarray, mask: np.ndarray, steps: int) -> np.ndarray:
    """`steps` 3x3 growth steps of `labels` (int, 0 = none) within `mask`: per step, every pixel
    of the mask without a label takes the lowest label among its 8 neighbours' (as they were
    before the step), if any. Labelled pixels keep theirs. int32."""
    out = _labels16(labels, "grow")
    _grow(out, mask.astype(bool) & (out == 0), steps)
    return out


def _grow(out: np.ndarray, free: np.ndarray, steps: int) -> None:
    """`grow`'s steps on `out` itself (int32 labels that fit uint16), `free` (bool: the mask's
    pixels without a label) used up."""
    for _ in range(steps):
        lowest = _lowest_neighbours(out)
        take = free & (lowest != NO_LABEL)
        if not take.any():
            break
        out[take] = lowest[take]
        free &= ~take


SHIFT_BITS = 12                   # fraction bits of an object's chromaticity shift (`chromaticity_shift`)


def chromaticity_shift(labels: np.ndarray, rgb_frame: np.ndarray, rgb_background: np.ndarray) -> np.ndarray:
    """(n + 1, 3) int64, row L for label L (row 0 and labels without pixels: zeros): how far the
    object's chromaticity (each channel's share of R + G + B) moves from the background's under
    it, over all its pixels, in SHIFT_BITS fraction bits: with F_c, B_c the frame's and the
    background's sums of channel c over the object, v_c = round(2^12 (F_c sum(B) - B_c sum(F)) /
    (sum(F) sum(B))) (halves up)."""
    ids = np.asarray(labels).ravel()
    count = int(ids.max(initial=0)) + 1
    # float64 sums of 8-bit values are exact below 2^53 (any frame of under 3.5e13 pixels), so
    # the sums of the bands add up exactly to the whole frame's
    values = [np.asarray(image).reshape(-1, 3) for image in (rgb_frame, rgb_background)]
    totals = np.zeros((6, count), np.float64)
    for start in range(0, ids.size, BAND_PIXELS):
        part = ids[start:start + BAND_PIXELS]
        for i in range(6):
            totals[i] += np.bincount(part, values[i // 3][start:start + BAND_PIXELS, i % 3].astype(np.float64), count)
    sums = totals.astype(np.int64)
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
    f = _box_at(rgb_frame, 1, free).astype(np.int64)
    b = _box_at(rgb_background, 1, free).astype(np.int64)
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


def _level_depths(mask: np.ndarray, depth: int, shape: str = "square") -> tuple[np.ndarray, int]:
    """`erosion_levels` as one image: (per pixel the number of levels holding it, the number of
    levels). The levels are nested (each erosion keeps only pixels it had), so level k is
    depths > k: one byte a pixel instead of one per level."""
    level = (np.asarray(mask) != 0).astype(np.uint8)
    depths = np.zeros(level.shape, np.uint8 if depth < 255 else np.int32)
    count = 0
    square = np.ones((3, 3), np.uint8)
    while level.any() and count <= depth:
        depths += level
        count += 1
        kernel = CROSS if shape == "octagon" and count % 2 == 1 else square
        level = cv2.erode(level, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return depths, count


def markers(mask: np.ndarray, depth: int, dynamic: int, shape: str = "square",
            core: int = 0) -> tuple[np.ndarray, list[int]]:
    """The markers of touching fruits by dynamics (see the module text): (int32 image of markers
    1..n numbered in raster order of their first pixel, the erosion level of each marker).

    The component tree of the erosion levels 0..depth: a component at level k holds its children,
    the 8-connected components of level k + 1 inside it. A child lasts from level k + 1 to its
    last level with a descendant (levels past `depth` are not computed). Walking down
    from each component of the mask: an only child is walked into; of several children, where
    at least two last `dynamic` levels or more (top - k >= dynamic) and reach level `core` (a
    fruit's core is at least that thick: a dragon fruit's bract or a stalk cut off at a notch is
    not), each of those is walked on as a fruit of its own and the others are ignored; where one
    does, the walk goes on into it; where none does (or there are no children), the component
    itself is a marker."""
    depths, levels = _level_depths(mask, depth, shape)
    if not levels:
        return np.zeros(np.shape(mask), np.int32), []
    # Per level only the components' count, first pixels and parents are kept (one int32 label
    # image at a time, not one per level); the label images of the markers' levels are computed
    # again at the end (connectedComponents gives the same labels for the same level).
    counts, parents, firsts, previous = [], [], [], None
    for k in range(levels):
        count, image = cv2.connectedComponents((depths > k).astype(np.uint8), connectivity=8, ltype=cv2.CV_32S)
        first = _first_pixels(image.ravel(), count)
        counts.append(count - 1)
        firsts.append(first)
        if k:
            # the parent: the previous level's component under the first pixel (every pixel
            # of a component lies in one component of the level above)
            parent = np.zeros(count, np.int64)
            parent[1:] = previous.ravel()[first[1:]]
            parents.append(parent)
        previous = image
    del previous, image
    last = levels - 1
    top = [np.full(counts[k] + 1, k, np.int64) for k in range(levels)]
    children = [[[] for _ in range(counts[k] + 1)] for k in range(levels)]
    for k in range(last, 0, -1):
        for c in range(1, counts[k] + 1):
            p = int(parents[k - 1][c])
            children[k - 1][p].append(c)
            top[k - 1][p] = max(top[k - 1][p], top[k][c])
    found = []                                         # (level, component) of every marker
    todo = [(0, c) for c in range(1, counts[0] + 1)]
    while todo:
        k, c = todo.pop()
        kids = children[k][c]
        lasting = kids if len(kids) == 1 else [d for d in kids
                                               if top[k + 1][d] - k >= dynamic and top[k + 1][d] >= core]
        if len(lasting) >= 2:
            todo += [(k + 1, d) for d in lasting]
        elif len(lasting) == 1:
            todo.append((k + 1, lasting[0]))
        else:
            found.append((k, c))
    order = np.argsort([int(firsts[k][c]) for k, c in found], kind="stable")
    out = np.zeros(depths.shape, np.int32)
    where = []
    numbers = {}                                       # level -> {component: marker number}
    for n, i in enumerate(order, start=1):
        k, c = found[i]
        numbers.setdefault(k, {})[c] = n
        where.append(k)
    for k, named in numbers.items():
        # markers are disjoint components, so painting them level by level is painting them one by one
        count, image = cv2.connectedComponents((depths > k).astype(np.uint8), connectivity=8, ltype=cv2.CV_32S)
        number = np.zeros(count, np.int32)
        number[list(named)] = list(named.values())
        painted = number[image]
        np.copyto(out, painted, where=painted > 0)
    return out, where


def flood(seeds: np.ndarray, seed_levels: list[int], mask: np.ndarray, shape: str = "square",
          steps: int | None = None) -> np.ndarray:
    """The markers grown back level by level (a watershed of the chessboard distance): from the
    deepest erosion level down to the mask itself, the markers of that level are placed, then
    every labelled region grows within that level by 3x3 steps (`grow`) until no pixel changes
    (or `steps` steps: by default the mask's height + width). Every mask pixel connected to a
    marker ends labelled. int32."""
    depth = max(seed_levels, default=-1)
    depths, levels = _level_depths(mask, depth, shape) if depth >= 0 else (None, 0)
    out = np.zeros(np.shape(mask), np.int32)
    steps = sum(np.shape(mask)) if steps is None else steps
    seeds = np.asarray(seeds)
    markers_at = np.asarray(seed_levels, np.int64)
    for k in range(levels - 1, -1, -1):
        if (markers_at == k).any():
            # out[seeds == n] = n for this level's markers n, in one pass over the image
            number = np.zeros(len(seed_levels) + 1, np.int32)
            number[1:][markers_at == k] = np.flatnonzero(markers_at == k) + 1
            inside = (seeds >= 0) & (seeds <= len(seed_levels))
            placed = number[np.where(inside, seeds, 0)]
            np.copyto(out, placed, where=placed > 0)
            del inside, placed
        _fits16(out, "grow")                                       # `grow`'s check (out is int32 already)
        _grow(out, (depths > k) & (out == 0), steps)               # `grow` within level k, in place
    return out


def separate_by_dynamics(mask: np.ndarray, depth: int, dynamic: int, min_area: int, shape: str = "square",
                         core: int = 0) -> np.ndarray:
    """Objects of the mask with touching fruits split by `markers` (erosion up to `depth`,
    dynamic `dynamic`, branches reaching level `core`) and `flood`; objects under `min_area` pixels dropped; numbered 1..n in
    raster order of their first pixel, int32. `depth` 0 is `objects`."""
    if depth <= 0:
        return objects(mask, min_area)
    # Object by object, on its bounding box (with the other objects' pixels cleared): erosion,
    # the component tree and the flood never cross from one 8-connected object to another, and
    # the markers of one object keep their raster order (the lowest label wins a tie in `grow`),
    # so the regions are those of the whole frame at once, without its full-frame level images.
    # The flood's step limit stays the whole frame's.
    mask = np.asarray(mask)
    count, parts, boxes, _ = cv2.connectedComponentsWithStats((mask != 0).astype(np.uint8), connectivity=8,
                                                              ltype=cv2.CV_32S)
    grown = np.zeros(mask.shape, np.int32)
    steps, total, firsts, levels = sum(mask.shape), 0, [], []
    for part in range(1, count):
        x, y, w, h = (int(v) for v in boxes[part, :4])
        window = (slice(y, y + h), slice(x, x + w))
        alone = (parts[window] == part).astype(np.uint8)
        seeds, seed_levels = markers(alone, depth, dynamic, shape, core)
        first = _first_pixels(seeds.ravel(), len(seed_levels) + 1)[1:]     # the markers' first pixels
        firsts.append((first // w + y) * mask.shape[1] + first % w + x)
        levels.append(seed_levels)
        if total + len(seed_levels) < NO_LABEL:       # else the whole frame's flood fails (below)
            local = flood(seeds, seed_levels, alone, shape, steps)
            np.copyto(grown[window], local + total, where=local > 0)
        total += len(seed_levels)
    del parts
    if total >= NO_LABEL:
        _too_many_markers(np.concatenate(firsts), np.concatenate([np.asarray(v, np.int64) for v in levels]))
    return _raster_order(grown, total + 1, min_area)


def join(labels: np.ndarray, mask: np.ndarray, colours: list[tuple[int, int, int]], percent: int,
         alike: tuple[int, int, int], shape: str = "square") -> np.ndarray:
    """Pieces of one fruit that the separation cut apart at a notch of its outline, joined again
    (int32, numbered 1..n in raster order of the first pixel; objects keep their pixels).

    Within each 8-connected object of the mask, two labelled regions a and b that touch (a pixel
    of each side by side, 4-neighbours) are joined when both hold:
        the neck is wide: 100 n >= percent min(d_a, d_b), with d the deepest erosion level a
        region reaches (levels of `erosion_levels` in `shape`, counted from 1: the mask pixel
        itself; up to 254, not limited by the separation's depth) and n the deepest level where they touch (the larger over the touching pixel
        pairs of the smaller of the two pixels' levels): touching fruits meet at a neck much
        narrower than the thinner of them, the pieces of one fruit across most of its width;
        the colours are alike: `colours[L - 1]` = (hue, saturation, value) of region L,
        |hue_a - hue_b| (around the circle) <= alike[0], |s_a - s_b| <= alike[1], |v_a - v_b| <= alike[2].
    Joins are transitive (every region of a chain of joined pairs is one object). `percent` 0
    joins nothing."""
    labels = np.asarray(labels).astype(np.int32)
    count = int(labels.max(initial=0))
    if percent <= 0 or count < 2:
        return labels
    root = np.arange(count + 1)

    def find(x: int) -> int:
        while root[x] != x:
            root[x] = root[root[x]]
            x = int(root[x])
        return x

    parts, part_image, boxes, _ = cv2.connectedComponentsWithStats((np.asarray(mask) != 0).astype(np.uint8),
                                                                   connectivity=8, ltype=cv2.CV_32S)
    for part in range(1, parts):
        x, y, w, h = (int(v) for v in boxes[part, :4])
        window = (slice(y, y + h), slice(x, x + w))
        alone = part_image[window] == part
        local = np.where(alone, labels[window], 0)
        if np.count_nonzero(np.unique(local)) < 2:    # one region: nothing to join
            continue
        depths, _ = _level_depths(alone, 254, shape)
        deepest = np.zeros(count + 1, np.int64)
        np.maximum.at(deepest, local.ravel(), depths.ravel().astype(np.int64))
        pairs, levels = [], []                         # every side-by-side pixel pair of two labels
        for a, b, da, db in ((local[:, 1:], local[:, :-1], depths[:, 1:], depths[:, :-1]),
                             (local[1:], local[:-1], depths[1:], depths[:-1])):
            side = (a != b) & (a > 0) & (b > 0)
            low, high = np.minimum(a[side], b[side]).astype(np.int64), np.maximum(a[side], b[side])
            pairs.append(low * (count + 1) + high)
            levels.append(np.minimum(da[side], db[side]).astype(np.int64))
        found, where = np.unique(np.concatenate(pairs), return_inverse=True)
        deepest_contact = np.zeros(len(found), np.int64)
        np.maximum.at(deepest_contact, where, np.concatenate(levels))
        for pair, neck in zip(found.tolist(), deepest_contact.tolist()):
            a, b = divmod(pair, count + 1)
            (ha, sa, va), (hb, sb, vb) = colours[a - 1], colours[b - 1]
            turn = abs(ha - hb) % 360
            if (100 * neck >= percent * min(deepest[a], deepest[b]) and min(turn, 360 - turn) <= alike[0]
                    and abs(sa - sb) <= alike[1] and abs(va - vb) <= alike[2]):
                ra, rb = find(a), find(b)
                root[max(ra, rb)] = min(ra, rb)
    groups = np.array([find(label) for label in range(count + 1)], np.int32)
    return _raster_order(groups[labels], count + 1, 1)


def _too_many_markers(firsts: np.ndarray, levels: np.ndarray) -> None:
    """The whole frame's `flood` fails in `grow` at the deepest level where the markers placed so
    far, numbered in raster order of their first pixels, reach NO_LABEL: its error."""
    numbers = np.empty(len(firsts), np.int64)
    numbers[np.argsort(firsts, kind="stable")] = np.arange(1, len(firsts) + 1)
    highest = 0
    for k in range(int(levels.max()), -1, -1):
        highest = max(highest, int(numbers[levels == k].max(initial=0)))
        if highest >= NO_LABEL:
            raise ValueError(f"grow: {highest} labels, at most {NO_LABEL - 1}")


def _raster_order(labels: np.ndarray, count: int, min_area: int) -> np.ndarray:
    """Labels 0..count-1 renumbered 1..n in raster order of their first pixel, those under
    `min_area` pixels (and 0) going to 0."""
    if count <= 1:
        return np.zeros(labels.shape, np.int32)
    flat = labels.ravel()
    first = _first_pixels(flat, count)
    areas = _counts(flat, count)
    kept = [k for k in np.argsort(first) if k != 0 and areas[k] >= min_area]
    renumber = np.zeros(count, np.int32)
    renumber[kept] = np.arange(1, len(kept) + 1)
    return renumber[labels]


def crack_counts(labels: np.ndarray, count: int) -> np.ndarray:
    """Per label 1..count: the pixel edges between it and anything else (image border included)."""
    labels = np.asarray(labels)
    height = labels.shape[0]
    edges = np.zeros(count + 1, np.int64)
    # band by band of rows, the labels with a ring of 0 around them: the edges within each row,
    # and those above each row of the band (below the last row too, in the last band)
    for y0, y1 in _bands((height, labels.shape[1] + 2)):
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
    for y0, y1 in _bands(labels.shape):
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
    _fits16(labels, "interior")
    kernel = np.ones((3, 3), np.uint8)
    out = labels.astype(np.uint16)
    for _ in range(rim):
        low = cv2.erode(out, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        high = cv2.dilate(out, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        out[(low != out) | (high != out)] = 0
        del low, high
    kept = _counts(out.ravel(), count + 1) > 0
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
            for y0, y1 in _bands(outside.shape):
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
