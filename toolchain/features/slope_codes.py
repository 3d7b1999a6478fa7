"""Seed 000's normalisation: a crack code of any length becomes a fixed number of slope codes.

The walk is cut into `parts` runs of (as near as possible) equal numbers of steps; each run
becomes the direction of the chord between its end corners, quantised to `levels` equal
sectors of the circle. Direction 0 is east and codes grow counter-clockwise (north is
levels / 4), like the crack code's own numbering, so an axis-aligned run is exact:
east 0, north levels/4, west levels/2, south 3 levels/4. With 32 levels each code fits the
5 bits the paper sends per input on its 8-bit bus.

The `difference` encoding sends each run's turn from the previous run instead, which does
not change when the object is turned. The turn is offset by levels/2 (modulo levels), so a
straight run is mid-scale and slight left and right turns are neighbouring codes; without
the offset the most common turn, none, would sit on the wrap between 0 and levels - 1.
"""

from __future__ import annotations

import math

import numpy as np

from toolchain.features.crack_code import corners

ENCODINGS = ("absolute", "difference")


def part_bounds(steps: int, parts: int) -> np.ndarray:
    """Step indices where each run starts, plus the end: round(k * steps / parts), halves up."""
    k = np.arange(parts + 1, dtype=np.int64)
    return (2 * k * steps + parts) // (2 * parts)


def slope_codes(start: tuple[int, int], codes: np.ndarray, parts: int = 16, levels: int = 32) -> np.ndarray:
    """The `parts` chord directions of a crack code, each an integer in [0, levels)."""
    if len(codes) < parts:
        raise ValueError(f"a walk of {len(codes)} steps cannot be cut into {parts} parts")
    points = corners(start, codes)[part_bounds(len(codes), parts)]
    chord = np.diff(points, axis=0)
    angle = np.arctan2(-chord[:, 1], chord[:, 0]) % (2 * math.pi)   # y grows downwards in images
    return (np.floor(angle / (2 * math.pi / levels) + 0.5).astype(np.int64) % levels)


def start_elsewhere(start: tuple[int, int], codes: np.ndarray, offset: int) -> tuple[tuple[int, int], np.ndarray]:
    """The same closed walk begun `offset` steps later: (its start corner, its steps).

    The origin rule picks the start from the top row, which jumps along a nearly level top
    edge with a pixel of tilt; training on walks begun elsewhere teaches the network that
    the cut points move.
    """
    corner = corners(start, codes)[offset % len(codes)]
    return (int(corner[0]), int(corner[1])), np.roll(codes, -offset)


def encode(slopes: np.ndarray, levels: int, encoding: str) -> np.ndarray:
    """Absolute slope codes, or each code's difference from the one before it (cyclically)."""
    if encoding == "absolute":
        return slopes
    if encoding == "difference":
        return (slopes - np.roll(slopes, 1) + levels // 2) % levels
    raise ValueError(f"unknown encoding {encoding!r}; expected one of {', '.join(ENCODINGS)}")
