"""The random fields the training-scene renderers share: smooth value noise and the camera's read-out.

`bin_scenes`, `fruit_scenes` and `wooden_pieces` texture their surfaces with value noise (a
coarse grid of random draws resized to the image) and end with the same camera: a defocus
blur, additive sensor noise, then 8 bits. Each renderer keeps its own random source and noise
model (OpenCV's generator, seeded per scene, or the scene's NumPy generator), so its pixels
are its own; what they share is how those draws become an image. The held-out renderers
(`tote_scenes`, `belt_scenes`) share none of this on purpose: they are written apart to
measure how a model carries to a look it never saw.
"""

from __future__ import annotations

import math

import cv2
import numpy as np


def opencv_normal(shape: tuple) -> np.ndarray:
    """float32 unit normal draws from OpenCV's per-thread generator (the caller seeds it per scene)."""
    values = np.empty(shape, np.float32)
    cv2.randn(values, 0, 1)
    return values


def value_noise(draw, height: int, width: int, cell_y: float, cell_x: float | None = None, margin: int = 0,
                interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
    """Noise with features about `cell_y` pixels tall and `cell_x` (default `cell_y`) wide.

    `draw(shape)` gives the coarse grid (float32), at least 2 x 2 and `margin` cells more each
    way than the image holds whole cells; it is resized to height x width with `interpolation`.
    """
    cell_x = cell_y if cell_x is None else cell_x
    grid = draw((max(2, int(height / cell_y) + margin), max(2, int(width / cell_x) + margin)))
    return cv2.resize(grid, (width, height), interpolation=interpolation)


def expose(image: np.ndarray, sigma: float, noise, reach: float | None = None) -> np.ndarray:
    """The 8-bit image a camera reads from `image` (floats on the 0..255 scale).

    Defocus is a Gaussian of `sigma` pixels (none at 0.3 or below, too little to see), cut at
    `reach` sigmas or, left None, where OpenCV cuts it; then `noise` (anything that adds to
    the image) is added and the sum rounded (ties to even) and saturated to 0..255.
    """
    if sigma > 0.3:
        size = 0 if reach is None else 2 * math.ceil(reach * sigma) + 1
        image = cv2.GaussianBlur(image, (size, size), sigma)
    return np.clip(np.rint(image + noise), 0, 255).astype(np.uint8)
