"""The fruit front end's memory bound (issue 26, case 6: it took 159 bytes a pixel of the pair).

What this proves: `fruit_dataset.scene_objects`' NumPy peak (tracemalloc), the decoded pair
included, stays below `fruit_vision.PEAK_BYTES_PER_PIXEL` on a rendered scene and on a frame one
fruit fills; the fruit recipe's default `limits.image_pixels` keeps two busy workers at that peak
within `MEMORY_BUDGET` and still takes a 12 MP photo; and every function rewritten for the bound
(bands of rows, objects' bounding boxes, erosion levels as depths) gives exactly what its
whole-frame formulation gave. Those formulations are kept below verbatim (`old_*`), compared on
small inputs cut into bands of a row or two, and through `scene_objects` on rendered scenes.
`benchmarks/fruit_frontend_memory.py` measures the same peak at the scale of camera frames.
"""

import inspect
import math
import tracemalloc

import cv2
import numpy as np
import pytest

from toolchain.data import fruit_scenes
from toolchain.data.image_folder import DEFAULT_MAX_PIXELS
from toolchain.features import fruit_dataset
from toolchain.features import fruit_pixels as px
from toolchain.features import fruit_segmentation as seg
from toolchain.features import fruit_vision as fv
from toolchain.features.fruit_dataset import FrontEnd, scene_objects
from toolchain.pipelines.fruit_schema import SCHEMA

PAIR_BYTES_PER_PIXEL = 6          # the decoded background and frame, BGR uint8


def _pair(width: int, height: int, close_up: bool = False, index: int = 0, style: str = "lab"):
    """A rendered pair through its JPEG quality; `close_up`: the frame one fruit-coloured ellipse."""
    background, frame, _, _, quality = fruit_scenes.scene_pair(index, 0, width, height, style, per_scene=(3, 4),
                                                               touching=1.0)
    if close_up:
        frame = background.copy()
        cv2.ellipse(frame, (width // 2, height // 2), (width // 2, height // 2), 10, 0, 360, (40, 120, 200), -1)
    encode = [cv2.IMWRITE_JPEG_QUALITY, quality]
    return [cv2.imdecode(cv2.imencode(".jpg", image, encode)[1], cv2.IMREAD_COLOR) for image in (background, frame)]


@pytest.mark.parametrize("close_up", [False, True], ids=["rendered", "close-up"])
def test_the_front_end_peaks_below_its_bound(close_up):
    background, frame = _pair(1152, 864, close_up)                  # 1 M pixels
    scene_objects(background[:64, :64].copy(), frame[:64, :64].copy(), FrontEnd())   # first-call allocations
    started = not tracemalloc.is_tracing()
    if started:
        tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        labels, rows = scene_objects(background, frame, FrontEnd())
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        if started:
            tracemalloc.stop()
    assert rows                                                     # the front end found the fruit
    per_pixel = peak / labels.size + PAIR_BYTES_PER_PIXEL
    assert per_pixel <= fv.PEAK_BYTES_PER_PIXEL, f"{per_pixel:.1f} bytes a pixel"


def test_the_default_limit_fits_two_busy_workers():
    limit = SCHEMA.children["limits"].children["image_pixels"].default
    assert fv.BUDGET_WORKERS * fv.PEAK_BYTES_PER_PIXEL * limit <= fv.MEMORY_BUDGET
    assert limit >= 4000 * 3000                                     # a 12 MP phone photo
    assert limit >= SCHEMA.children["data"].children["scenes"].children["width"].default * \
        SCHEMA.children["data"].children["scenes"].children["height"].default
    # what a scene folder is read with when no recipe says
    assert inspect.signature(fruit_dataset.read_scene).parameters["max_pixels"].default == DEFAULT_MAX_PIXELS <= limit


@pytest.mark.parametrize("band", [1, 7, 40, 1 << 16])
def test_banded_pixel_steps_equal_the_whole_frame_ones(monkeypatch, band):
    monkeypatch.setattr(px, "BAND_PIXELS", band)
    rng = np.random.default_rng(band)
    for h, w in ((1, 1), (1, 9), (9, 1), (2, 3), (13, 11), (24, 17)):
        frame = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        background = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        shade = rng.random((h, w)) < 0.4                          # shadows: the background at half its level
        frame[shade] = background[shade] // 2
        yf, yb = old_luma(frame), old_luma(background)
        assert np.array_equal(px.luma(frame), yf) and px.luma(frame).dtype == np.uint8
        for radius in (1, 2):
            for image in (frame, frame[..., 1], yf):
                got = px.box(image, radius)
                assert got.dtype == np.int32 and np.array_equal(got, old_box(image, radius))
            assert np.array_equal(px.box3(frame), old_box(frame, 1))
            for chroma in (0, 16, 48):
                assert np.array_equal(px.chromatic(frame, background, chroma, radius),
                                      old_chromatic(frame, background, chroma, radius))
        for y_frame, y_background in ((yf, yb), (old_box(yf, 1), old_box(yb, 1))):
            for threshold in (0, 25, 200):
                got = px.foreground(y_frame, y_background, threshold)
                assert got.dtype == np.uint8 and np.array_equal(got, old_foreground(y_frame, y_background, threshold))
            for depth, chroma, radius in ((144, 16, 1), (200, 30, 2), (0, 0, 1)):
                assert np.array_equal(px.shadow(frame, background, y_frame, y_background, depth, chroma, radius),
                                      old_shadow(frame, background, y_frame, y_background, depth, chroma, radius))
        flat = np.flatnonzero(rng.random(h * w) < 0.4)
        assert np.array_equal(px.box_at(frame, 1, flat), old_box(frame, 1).reshape(-1, 3)[flat])


def _mask(rng, h, w):
    mask = np.zeros((h, w), np.uint8)
    for _ in range(int(rng.integers(1, 9))):
        centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        cv2.circle(mask, centre, int(rng.integers(1, 10)), 1, -1)
    mask |= (rng.random(mask.shape) < 0.03).astype(np.uint8)
    return mask


@pytest.mark.parametrize("seed", range(3))
def test_label_steps_equal_the_whole_frame_ones(monkeypatch, seed):
    monkeypatch.setattr(px, "BAND_PIXELS", 5 + 40 * seed)
    rng = np.random.default_rng(seed)
    for h, w in ((40, 48), (31, 23), (1, 30)):
        mask = _mask(rng, h, w)
        frame = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        background = rng.integers(40, 256, (h, w, 3), dtype=np.uint8)
        for shape in ("square", "octagon"):
            for depth, dynamic in ((16, 2), (6, 1), (3, 0)):
                seeds, levels = seg.markers(mask, depth, dynamic, shape)
                want_seeds, want_levels = old_markers(mask, depth, dynamic, shape)
                assert np.array_equal(seeds, want_seeds) and levels == want_levels
                assert np.array_equal(seg.flood(seeds, levels, mask, shape), old_flood(seeds, levels, mask, shape))
                for min_area in (1, 30):
                    got = seg.separate_by_dynamics(mask, depth, dynamic, min_area, shape)
                    assert got.dtype == np.int32
                    assert np.array_equal(got, old_separate_by_dynamics(mask, depth, dynamic, min_area, shape))
        labels = seg.objects(mask, 1)
        count = int(labels.max())
        for min_area in (0, 1, 12):
            assert np.array_equal(seg._raster_order(labels, count + 1, min_area),
                                  old_raster_order(labels, count + 1, min_area))
        assert np.array_equal(seg._lowest_neighbours(labels), old_lowest_neighbours(labels))
        assert np.array_equal(seg.chromaticity_shift(labels, frame, background),
                              old_chromaticity_shift(labels, frame, background))
        candidates = (rng.random((h, w)) < 0.6).astype(np.uint8)
        for steps in (1, 4):
            assert np.array_equal(seg.reclaim(labels, frame, background, candidates, steps),
                                  old_reclaim(labels, frame, background, candidates, steps))
        for rim in (0, 1, 3):
            assert np.array_equal(fv.interior(labels, rim), old_interior(labels, rim))
        assert np.array_equal(fv.crack_counts(labels, count), old_crack_counts(labels, count))
        outside = (labels == 0) & (rng.random((h, w)) < 0.7)
        for options in ({}, {"rim": 2}, {"background": background, "platform": (208, 204, 196)},
                        {"background": background, "platform": (200, 190, 180), "outside": outside, "rim": 1}):
            assert fv.features(labels, frame, 8, **options) == old_features(labels, frame, 8, **options)


@pytest.mark.parametrize("no_label", [3, 4, 6, 40])
def test_too_many_markers_fail_as_the_whole_frame_flood_did(monkeypatch, no_label):
    """The label limit of the 3x3 steps (65535) moved low: the objects' markers together reach it
    as the whole frame's did, with the same error, or the regions are the same."""
    monkeypatch.setattr(seg, "NO_LABEL", no_label)
    rng = np.random.default_rng(no_label)
    for _ in range(4):
        mask = _mask(rng, 40, 48)
        try:
            want = old_separate_by_dynamics(mask, 16, 2, 1, "octagon")
        except ValueError as error:
            with pytest.raises(ValueError, match=f"^{error}$"):
                seg.separate_by_dynamics(mask, 16, 2, 1, "octagon")
        else:
            assert np.array_equal(seg.separate_by_dynamics(mask, 16, 2, 1, "octagon"), want)


REWRITTEN = {px: ("luma", "foreground", "box", "chromatic", "shadow"),
             seg: ("_lowest_neighbours", "chromaticity_shift", "reclaim", "markers", "flood", "separate_by_dynamics",
                   "_raster_order"),
             fv: ("crack_counts", "interior", "features")}


def test_scene_objects_equal_the_whole_frame_front_end(monkeypatch):
    fronts = [FrontEnd(), FrontEnd(split="depth", separation=3, shadow_radius=2, light="none"),
              FrontEnd(drift="none", rim=0, smooth=0, distance="square")]
    pairs = [_pair(320, 240, index=i, style=style) for i, style in ((0, "lab"), (1, "shifted"), (2, "lab"))]
    pairs.append(_pair(200, 150, close_up=True))
    new = [[scene_objects(b, f, front) for front in fronts] for b, f in pairs]
    with monkeypatch.context() as whole_frame:
        for module, names in REWRITTEN.items():
            for name in names:
                whole_frame.setattr(module, name, globals()["old" + ("" if name.startswith("_") else "_") + name])
        whole_frame.setattr(px, "box3", lambda image: old_box(image, 1))
        old = [[scene_objects(b, f, front) for front in fronts] for b, f in pairs]
    for got, want in zip(new, old):
        for (labels, rows), (want_labels, want_rows) in zip(got, want):
            assert labels.dtype == want_labels.dtype and np.array_equal(labels, want_labels) and rows == want_rows
    assert any(len(rows) > 1 for got in new for _, rows in got)


# ---- the whole-frame formulations before the memory bound, verbatim (less their docstrings; the
# markers with the later `core` rule, one condition, so that the comparison covers it) ----

def old_luma(rgb: np.ndarray) -> np.ndarray:
    r, g, b = (rgb[..., i].astype(np.int32) for i in range(3))
    return ((77 * r + 150 * g + 29 * b + 128) >> 8).astype(np.uint8)


def old_foreground(y_frame: np.ndarray, y_background: np.ndarray, threshold: int) -> np.ndarray:
    background = y_background.astype(np.int32)
    difference = np.abs(y_frame.astype(np.int32) - background)
    return (difference * 256 > threshold * background).astype(np.uint8)


def old_box(image: np.ndarray, radius: int) -> np.ndarray:
    padded = np.pad(image.astype(np.int32), ((radius, radius), (radius, radius)) + ((0, 0),) * (image.ndim - 2))
    h, w, n = image.shape[0], image.shape[1], 2 * radius + 1
    return sum(padded[j:j + h, i:i + w] for j in range(n) for i in range(n))


def old_chromatic(rgb_frame: np.ndarray, rgb_background: np.ndarray, chroma: int, radius: int = 1) -> np.ndarray:
    f, b = old_box(rgb_frame, radius).astype(np.int64), old_box(rgb_background, radius).astype(np.int64)
    moved = np.abs(px.share_moves(f, b)) * 256 > chroma * b * f.sum(axis=2, keepdims=True)
    return moved.any(axis=2).astype(np.uint8)


def old_shadow(rgb_frame: np.ndarray, rgb_background: np.ndarray, y_frame: np.ndarray, y_background: np.ndarray,
           depth: int, chroma: int, radius: int = 1) -> np.ndarray:
    yf, yb = y_frame.astype(np.int32), y_background.astype(np.int32)
    dark = (yf < yb) & ((yb - yf) * 256 <= depth * yb)
    return (dark & (old_chromatic(rgb_frame, rgb_background, chroma, radius) == 0)).astype(np.uint8)


def old_lowest_neighbours(labels: np.ndarray) -> np.ndarray:
    key = np.where(labels > 0, labels, seg.NO_LABEL).astype(np.uint16)
    return cv2.erode(key, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=seg.NO_LABEL)


def old_chromaticity_shift(labels: np.ndarray, rgb_frame: np.ndarray, rgb_background: np.ndarray) -> np.ndarray:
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
            out[label] = [(((f[c] * sum(b) - b[c] * sum(f)) << (seg.SHIFT_BITS + 1)) + denominator) // (2 * denominator)
                          for c in range(3)]
    return out


def old_reclaim(labels: np.ndarray, rgb_frame: np.ndarray, rgb_background: np.ndarray, candidates: np.ndarray,
            steps: int) -> np.ndarray:
    out = seg._labels16(labels, "reclaim")
    free = np.flatnonzero(np.asarray(candidates).astype(bool) & (out == 0))
    if not steps or not out.any() or not len(free):
        return out
    shift = old_chromaticity_shift(out, rgb_frame, rgb_background)
    length = (shift * shift).sum(axis=1)
    # the 3x3 sums at the candidate pixels only (the rest never join)
    f = old_box(rgb_frame, 1).reshape(-1, 3)[free].astype(np.int64)
    b = old_box(rgb_background, 1).reshape(-1, 3)[free].astype(np.int64)
    moved = px.share_moves(f, b)
    scale = f.sum(axis=1) * b.sum(axis=1)
    flat = out.reshape(-1)
    for _ in range(steps):
        lowest = old_lowest_neighbours(out).reshape(-1)[free]
        label = np.where(lowest != seg.NO_LABEL, lowest, 0).astype(np.int64)
        along = (shift[label] * moved).sum(axis=1)
        take = (length[label] > 0) & ((along << (seg.SHIFT_BITS + 1)) >= length[label] * scale)
        if not take.any():
            break
        flat[free[take]] = label[take]
        keep = ~take
        free, moved, scale = free[keep], moved[keep], scale[keep]
    return out


def old_markers(mask: np.ndarray, depth: int, dynamic: int, shape: str = "square",
                core: int = 0) -> tuple[np.ndarray, list[int]]:
    levels = seg.erosion_levels(mask, depth, shape)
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
        lasting = kids if len(kids) == 1 else [d for d in kids
                                               if top[k + 1][d] - k >= dynamic and top[k + 1][d] >= core]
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


def old_flood(seeds: np.ndarray, seed_levels: list[int], mask: np.ndarray, shape: str = "square") -> np.ndarray:
    depth = max(seed_levels, default=-1)
    levels = seg.erosion_levels(mask, depth, shape) if depth >= 0 else []
    out = np.zeros(np.shape(mask), np.int32)
    steps = sum(np.shape(mask))
    for k in range(len(levels) - 1, -1, -1):
        for n, level in enumerate(seed_levels, start=1):
            if level == k:
                out[seeds == n] = n
        out = seg.grow(out, levels[k], steps)
    return out


def old_separate_by_dynamics(mask: np.ndarray, depth: int, dynamic: int, min_area: int, shape: str = "square",
                             core: int = 0) -> np.ndarray:
    if depth <= 0:
        return seg.objects(mask, min_area)
    seeds, seed_levels = old_markers(mask, depth, dynamic, shape, core)
    grown = old_flood(seeds, seed_levels, mask, shape)
    return old_raster_order(grown, int(grown.max(initial=0)) + 1, min_area)


def old_raster_order(labels: np.ndarray, count: int, min_area: int) -> np.ndarray:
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


def old_crack_counts(labels: np.ndarray, count: int) -> np.ndarray:
    padded = np.pad(labels, 1)
    edges = np.zeros(count + 1, np.int64)
    for a, b in ((padded[:, 1:], padded[:, :-1]), (padded[1:, :], padded[:-1, :])):
        differ = a != b
        edges += np.bincount(a[differ], minlength=count + 1)
        edges += np.bincount(b[differ], minlength=count + 1)
    return edges[1:]


def old_sums(ids: np.ndarray, values: np.ndarray, count: int) -> np.ndarray:
    starts = np.searchsorted(ids, np.arange(count))
    return np.add.reduceat(values.astype(np.int64), starts)


def old_interior(labels: np.ndarray, rim: int) -> np.ndarray:
    labels = np.asarray(labels).astype(np.int32)
    count = int(labels.max(initial=0))
    if rim <= 0 or count == 0:
        return labels
    seg._labels16(labels, "interior")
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


def old_features(labels: np.ndarray, rgb: np.ndarray, fraction_bits: int = 8, background: np.ndarray | None = None,
             platform=None, outside: np.ndarray | None = None, rim: int = 0) -> list[dict]:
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
    sums = {"x": old_sums(ids, xs, count), "y": old_sums(ids, ys, count), "xx": old_sums(ids, xs * xs, count),
            "yy": old_sums(ids, ys * ys, count), "xy": old_sums(ids, xs * ys, count)}
    if rim > 0:                                                  # the colour of the interior only
        inner = old_interior(labels, rim).ravel()
        cpixels = np.flatnonzero(inner)
        cids = inner[cpixels].astype(np.int64)
        corder = np.argsort(cids, kind="stable")
        cpixels, cids = cpixels[corder], cids[corder] - 1
    else:
        cpixels, cids = pixels, ids
    csize = np.bincount(cids, minlength=count)
    frame = rgb.reshape(-1, 3)[cpixels]
    colour = [old_sums(cids, frame[:, c], count) for c in range(3)]
    light = None
    if background is not None and platform is not None:
        under = background.reshape(-1, 3)[cpixels]
        light = [old_sums(cids, under[:, c], count) for c in range(3)]
        reference = [int(v) for v in platform]
        if outside is not None and outside.any():
            out_frame = rgb[outside.astype(bool)].astype(np.int64).sum(axis=0)
            out_background = background[outside.astype(bool)].astype(np.int64).sum(axis=0)
        else:
            out_frame = out_background = np.ones(3, np.int64)
    starts = np.searchsorted(ids, np.arange(count))
    box = [np.minimum.reduceat(xs, starts), np.minimum.reduceat(ys, starts),
           np.maximum.reduceat(xs, starts), np.maximum.reduceat(ys, starts)]
    cracks = old_crack_counts(labels, count)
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
        perimeter = int(cracks[k]) * fv.PI_OVER_4                     # L in 8 fraction bits
        roundness = (fv.FOUR_PI * s * 256 * 256 + (perimeter * perimeter) // 2) // (perimeter * perimeter)
        roundness = min(256, max(1, roundness))
        ratio = (long_axis * one + short_axis // 2) // short_axis if short_axis else 0
        eccentricity = ((math.isqrt(max(long_axis * long_axis - short_axis * short_axis, 0)) * one
                         + long_axis // 2) // long_axis) if long_axis else 0
        if light is None:
            n = int(csize[k])
            mean = [(int(colour[ch][k]) + n // 2) // n for ch in range(3)]
        else:
            mean = [fv._corrected(int(colour[ch][k]) * int(out_background[ch]), int(light[ch][k]) * int(out_frame[ch]),
                               reference[ch]) for ch in range(3)]
        hue, saturation, value = fv.hue_saturation_value(*mean)
        rows.append({"label": k + 1, "area": s, "cracks": int(cracks[k]), "perimeter": perimeter,
                     "long_axis": long_axis, "short_axis": short_axis, "roundness": roundness, "ratio": ratio,
                     "eccentricity": eccentricity, "hue": hue, "saturation": saturation, "value": value,
                     "rgb": mean, "box": [int(box[0][k]), int(box[1][k]), int(box[2][k]) + 1, int(box[3][k]) + 1]})
    return rows
