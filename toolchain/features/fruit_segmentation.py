"""Seed 002's front end, the mask cut into objects in integers, each step as the FPGA computes it.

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
    objects       8-connected regions of the mask, labelled in raster order (the first pixel
                  met names the region), smaller than `min_area` dropped

The mask comes from `fruit_pixels`' steps; `fruit_vision.features` measures the objects.
Every function takes and returns NumPy integer arrays (labels: int32, 0 the background);
the 3x3 label steps hold labels in uint16 images, so at most `NO_LABEL` - 1 labels.

Memory: the separation of touching fruits runs on each object's bounding box, its erosion
levels held as one image of depths, so that no full-frame image per level is kept; the
regions are the whole frame's (`tests/test_fruit_memory.py` compares them).
"""

from __future__ import annotations

import cv2
import numpy as np

from toolchain.features import fruit_pixels
from toolchain.features.fruit_pixels import box_at, erode, first_pixels, label_counts, share_moves


def objects(mask: np.ndarray, min_area: int) -> np.ndarray:
    """Labels 1..n of the 8-connected regions with at least `min_area` pixels, numbered in
    raster order of their first pixel (0 = background), as int32."""
    count, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8, ltype=cv2.CV_32S)
    return _raster_order(labels, count, min_area)


NO_LABEL = 65535                  # "no labelled neighbour" in `_lowest_neighbours` (labels are uint16)


def _labels16(labels, what: str) -> np.ndarray:
    """`labels` as int32, refused when they do not fit the uint16 images of the 3x3 label steps."""
    out = np.asarray(labels).astype(np.int32)
    fits16(out, what)
    return out


def fits16(labels: np.ndarray, what: str) -> None:
    """`_labels16`'s refusal, without its copy."""
    count = int(labels.max(initial=0))
    if count >= NO_LABEL:
        raise ValueError(f"{what}: {count} labels, at most {NO_LABEL - 1}")


def _lowest_neighbours(labels: np.ndarray) -> np.ndarray:
    """Per pixel the lowest label among its 3x3 neighbourhood (0 = none), NO_LABEL where none (uint16)."""
    key = labels.astype(np.uint16)                 # the labels fit (`_labels16`); none -> NO_LABEL
    key[labels <= 0] = NO_LABEL
    return cv2.erode(key, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=NO_LABEL)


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
    band = fruit_pixels.BAND_PIXELS           # read at each call: a test narrows the bands
    for start in range(0, ids.size, band):
        part = ids[start:start + band]
        for i in range(6):
            totals[i] += np.bincount(part, values[i // 3][start:start + band, i % 3].astype(np.float64), count)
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
    f = box_at(rgb_frame, 1, free).astype(np.int64)
    b = box_at(rgb_background, 1, free).astype(np.int64)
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
        first = first_pixels(image.ravel(), count)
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
        fits16(out, "grow")                                       # `grow`'s check (out is int32 already)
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
        first = first_pixels(seeds.ravel(), len(seed_levels) + 1)[1:]     # the markers' first pixels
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
    first = first_pixels(flat, count)
    areas = label_counts(flat, count)
    kept = [k for k in np.argsort(first) if k != 0 and areas[k] >= min_area]
    renumber = np.zeros(count, np.int32)
    renumber[kept] = np.arange(1, len(kept) + 1)
    return renumber[labels]
