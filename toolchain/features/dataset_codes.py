"""A dataset run through seed 000's pre-processing, in worker processes.

`encode` returns, per image, its input codes or why there are none (no object of the target
colour, or an unreadable file, reported by name), plus, for training, extra code vectors of
the same contour cut from other start points.
"""

from __future__ import annotations

import numpy as np

from toolchain.features.shape_encoder import encode_file
from toolchain.messages import say
from toolchain.parallel import ordered_map


class Encoded:
    """A dataset run through the pre-processing: codes per image, or why there are none."""

    def __init__(self, paths, labels, results):
        self.paths, self.labels = list(paths), np.asarray(labels, np.int64)
        self.extra = [r[3] for r in results]         # more code vectors per image (training only)
        self.codes = np.zeros((len(self.paths), 0), np.int64)
        self.found = np.array([r[0] is not None for r in results], bool)
        # An unreadable file is skipped, not scored: nothing was measured on it (a miss is scored).
        self.readable = np.array([not r[2] for r in results], bool)
        self.misses = [f"{p}: {r[1]}" for p, r in zip(self.paths, results) if r[0] is None and not r[2]]
        self.unreadable = [r[1] for r in results if r[2]]
        if self.found.any():
            width = len(next(r[0] for r in results if r[0] is not None))
            self.codes = np.zeros((len(self.paths), width), np.int64)
            self.codes[self.found] = np.stack([r[0] for r in results if r[0] is not None])


def encode(paths, labels, recipe, extra_origins=None) -> Encoded:
    """Pre-process images; `extra_origins[i]` more code vectors of image i (0 = none)."""
    settings = recipe.features.to_dict()
    extra = extra_origins if extra_origins is not None else [0] * len(paths)
    max_pixels = recipe.limits.image_pixels
    jobs = [(p, settings, k, [recipe.seed, i], max_pixels) for i, (p, k) in enumerate(zip(paths, extra))]
    results = ordered_map(encode_file, jobs, recipe.workers, "pre-process")
    encoded = Encoded(paths, labels, results)
    for problem in encoded.unreadable:
        say(f"skipped {problem}")
    return encoded
