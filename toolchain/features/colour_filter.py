"""The colour filter of seed 000: pixels of the target colour become white, the rest black.

Bounds are given in HSV (OpenCV's ranges: H 0-179, S and V 0-255) or RGB. In HSV a lower
hue above the upper hue wraps through 0, which is how red is selected. The paper filters
the top face, which the light from above makes the deepest shade of the piece; under
changing light a fixed brightness bound cannot tell the top face from the darker side
faces. `relative_value` therefore keeps only pixels at least that fraction as bright as the
brightest matched pixel within `relative_radius` pixels: a side face lies next to its
brighter top face and drops out, while the smooth fall-off of the light across one face
(gradients, hot spots) stays well above the fraction.
"""

from __future__ import annotations

import cv2
import numpy as np


def colour_mask(image_bgr: np.ndarray, space: str, lower, upper, relative_value: float = 0.0,
                relative_radius: int = 12, clean_up: int = 0) -> np.ndarray:
    """Binary mask (uint8, 0 or 255) of the pixels inside the colour bounds."""
    if space == "hsv":
        hsv = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2HSV)
        hue, sat, val = hsv[..., 0], hsv[..., 1], hsv[..., 2]
        if lower[0] <= upper[0]:
            hue_ok = (hue >= lower[0]) & (hue <= upper[0])
        else:
            hue_ok = (hue >= lower[0]) | (hue <= upper[0])
        match = hue_ok & (sat >= lower[1]) & (sat <= upper[1]) & (val >= lower[2]) & (val <= upper[2])
        brightness = val
    elif space == "rgb":
        rgb = image_bgr[..., ::-1]
        match = np.all((rgb >= np.asarray(lower)) & (rgb <= np.asarray(upper)), axis=-1)
        brightness = rgb.max(axis=-1)
    else:
        raise ValueError(f"unknown colour space {space!r}")
    if relative_value > 0 and match.any():
        smooth = cv2.blur(brightness.astype(np.float32), (5, 5))    # so noise sets no local maximum
        size = 2 * relative_radius + 1
        nearby_best = cv2.dilate(np.where(match, smooth, 0), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)))
        match &= smooth >= relative_value * nearby_best
    mask = match.astype(np.uint8) * 255
    if clean_up > 1:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (clean_up, clean_up))
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel)
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kernel)
    return mask
