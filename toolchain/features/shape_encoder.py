"""Seed 000's whole pre-processing: a camera image becomes the MLP's input codes.

colour filter -> clean-up -> largest blob (the object region) -> crack code from the
origin -> `parts` slope codes of `levels` values -> absolute or difference encoding.
`settings` is the recipe's `features` section (or anything with the same attributes).
An image with no object of the target colour is a miss with its reason, not an error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolchain.data.image_folder import read_image
from toolchain.features.colour_filter import colour_mask
from toolchain.features.crack_code import crack_code, largest_region
from toolchain.features.slope_codes import encode, slope_codes, start_elsewhere
from toolchain.recipe import Node


@dataclass
class ShapeCode:
    codes: np.ndarray | None          # (parts,) integers in [0, levels), None for a miss
    miss: str | None = None           # why no object was found
    region: np.ndarray | None = None  # bool mask of the object region
    start: tuple | None = None        # origin pixel (x, y)
    crack: np.ndarray | None = None   # the crack code's steps


def encode_image(image_bgr: np.ndarray, settings) -> ShapeCode:
    colour = settings.colour
    mask = colour_mask(image_bgr, colour.space, colour.lower, colour.upper,
                       colour.relative_value, colour.relative_radius, settings.clean_up)
    region = largest_region(mask, settings.min_area)
    if region is None:
        found = int(np.count_nonzero(mask))
        return ShapeCode(None, f"no {colour.space} colour blob of {settings.min_area}+ pixels ({found} matching pixels)")
    start, steps = crack_code(region)
    if len(steps) < settings.parts:
        return ShapeCode(None, f"contour of {len(steps)} steps is shorter than {settings.parts} parts", region)
    slopes = slope_codes(start, steps, settings.parts, settings.levels)
    return ShapeCode(encode(slopes, settings.levels, settings.encoding), None, region, start, steps)


def other_origins(result: ShapeCode, settings, count: int, rng: np.random.Generator) -> np.ndarray:
    """`count` more code vectors of the same contour, each cut from a random start step."""
    rows = []
    for offset in rng.integers(1, len(result.crack), count):
        start, steps = start_elsewhere(result.start, result.crack, int(offset))
        rows.append(encode(slope_codes(start, steps, settings.parts, settings.levels), settings.levels, settings.encoding))
    return np.asarray(rows, np.int64).reshape(count, settings.parts)


def encode_file(job: tuple) -> tuple:
    """(codes or None, why there are none, whether the file was unreadable, extra codes).

    `job` is (path, features section as a plain dict, number of extra origins, seed, largest
    image in pixels), so it travels to worker processes; the extra code vectors (for training)
    come from `other_origins` with a generator seeded by the job's seed. An image above the
    pixel limit is refused from its header (`read_image`), as an unreadable file.
    """
    path, settings, extra, seed, max_pixels = job
    image, problem = read_image(path, max_pixels)
    if image is None:
        return None, problem, True, None
    settings = Node(settings)
    result = encode_image(image, settings)
    more = None
    if extra and result.codes is not None:
        more = other_origins(result, settings, extra, np.random.default_rng(seed))
    return result.codes, result.miss, False, more
