"""The object region and its 4-connected crack code (seed 000's external chain code).

The crack code walks along the edges between pixels, one unit step at a time, so a 1-pixel
object has 4 steps and a w x h rectangle 2(w + h). Steps are numbered as Freeman's
4-direction code, counter-clockwise from east: 0 = east, 1 = north, 2 = west, 3 = south
(north is up on the screen). The walk starts at the top-left corner of the origin pixel
(the left-most white pixel of the object's first row), heads east and goes clockwise as
seen on the screen, keeping the object on its right, until it is back at the start.

The region is the largest 8-connected blob of the mask (the "densest white region"), and
the walk treats diagonal neighbours as connected too, so it encloses the whole blob and
visits the same border pixels as OpenCV's `findContours`.
"""

from __future__ import annotations

import cv2
import numpy as np

# (dx, dy) of each step with y pointing down the image rows.
STEPS = ((1, 0), (0, -1), (-1, 0), (0, 1))


def largest_region(mask: np.ndarray, min_area: int = 1) -> np.ndarray | None:
    """The largest 8-connected white blob as a bool mask, or None if none has min_area pixels."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats((mask > 0).astype(np.uint8), connectivity=8)
    if count < 2:
        return None
    areas = stats[1:, cv2.CC_STAT_AREA]
    best = int(np.argmax(areas))
    if areas[best] < min_area:
        return None
    return labels == best + 1


def origin(region: np.ndarray) -> tuple[int, int]:
    """(x, y) of the left-most white pixel of the region's first row."""
    rows = np.flatnonzero(region.any(axis=1))
    y = int(rows[0])
    x = int(np.flatnonzero(region[y])[0])
    return x, y


def crack_code(region: np.ndarray) -> tuple[tuple[int, int], np.ndarray]:
    """Trace the outer boundary of a one-blob bool mask.

    Returns the origin pixel (x, y), which is also the start corner, and the step codes
    (uint8, values 0-3).
    """
    height, width = region.shape
    x0, y0 = origin(region)
    # A one-pixel frame of background lets the walk look outside the image without checks.
    stride = width + 2
    cells = np.zeros((height + 2, stride), np.uint8)
    cells[1:-1, 1:-1] = region
    flat = cells.tobytes()

    def white(px: int, py: int) -> bool:
        return flat[(py + 1) * stride + px + 1] != 0

    # At corner (vx, vy) heading d, the pixels ahead on the left and on the right.
    ahead = (
        lambda vx, vy: ((vx, vy - 1), (vx, vy)),          # east
        lambda vx, vy: ((vx - 1, vy - 1), (vx, vy - 1)),  # north
        lambda vx, vy: ((vx - 1, vy), (vx - 1, vy - 1)),  # west
        lambda vx, vy: ((vx, vy), (vx - 1, vy)),          # south
    )
    codes = [0]
    vx, vy, d = x0 + 1, y0, 0
    while (vx, vy) != (x0, y0):
        left, right = ahead[d](vx, vy)
        if white(*left):
            d = (d + 1) % 4      # the blob goes on to the left (diagonal neighbours included)
        elif not white(*right):
            d = (d + 3) % 4      # the blob ends ahead: turn right around its corner
        dx, dy = STEPS[d]
        vx, vy = vx + dx, vy + dy
        codes.append(d)
    return (x0, y0), np.asarray(codes, np.uint8)


def corners(start: tuple[int, int], codes: np.ndarray) -> np.ndarray:
    """The corner points (x, y) the walk passes, from the start corner back to it."""
    steps = np.asarray(STEPS, np.int64)[codes]
    return np.vstack([np.asarray(start, np.int64)[None], np.asarray(start, np.int64) + np.cumsum(steps, axis=0)])


def boundary_pixels(start: tuple[int, int], codes: np.ndarray) -> np.ndarray:
    """The object pixel (x, y) on the right of each step: the pixels the walk borders."""
    points = corners(start, codes)[:-1]
    # East borders the pixel below-right of its corner, north the one above-right, and so on.
    offset = np.array([(0, 0), (0, -1), (-1, -1), (-1, 0)], np.int64)[codes]
    return points + offset
