"""Photometric training augmentation of a detector's input: light, colour temperature, optics,
sensor and occlusion, the changes a user's own camera and bin bring that the geometry and
Darknet's HSV jitter do not.

Each runs on the network-sized uint8 RGB canvas after the warp (`detection_batches`), with
strengths from `Photometric` (every strength 0 by default: nothing is drawn then, so a recipe
without these keys draws the very numbers it drew before they existed). The draws come from the
image's own generator, seeded by (seed, epoch, index), in the order below, so any image of any
epoch is the same after a resume or in another process:

- brightness and contrast: v' = (v - 127.5) * c + 127.5 + 255 * b, c = U(1 - contrast,
  1 + contrast), b = U(-brightness, brightness);
- gamma: v' = 255 (v / 255)^g, g = exp(U(-log(1 + gamma), log(1 + gamma))) (as often
  brighter as darker);
- colour temperature: R scaled by 1 + t, B by 1 - t, t = U(-temperature, temperature)
  (a warmer or a bluer light; G, which carries most of the luma, stays);
- blur: a Gaussian of sigma U(0, blur) pixels (out of focus, motion);
- sensor noise: Gaussian, sigma U(0, noise) grey levels, per pixel and channel;
- occlusion: with chance `occlusion`, one rectangle of U(0.1, 0.3) of the network size on
  each side, at a uniform place, filled with one random colour (an arm, a tool, a label);
  the boxes stay, as the objects are still there.
Every step rounds to the nearest level and clips to 0..255 (one lookup table for the first
three, which depend on the level alone).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import cv2
import numpy as np


@dataclass(frozen=True)
class Photometric:
    brightness: float = 0.0     # shift up to this fraction of full scale
    contrast: float = 0.0       # contrast scaled by U(1 - contrast, 1 + contrast)
    gamma: float = 0.0          # gamma up to 1 + gamma or its inverse
    temperature: float = 0.0    # R x (1 + t), B x (1 - t), |t| up to this
    blur: float = 0.0           # Gaussian blur, sigma up to this many pixels
    noise: float = 0.0          # Gaussian sensor noise, sigma up to this many grey levels
    occlusion: float = 0.0      # chance of one occluding rectangle

    def active(self) -> bool:
        return any(getattr(self, f.name) > 0 for f in fields(self))


NAMES = tuple(f.name for f in fields(Photometric))


def level_table(brightness: float, contrast: float, gamma: float) -> np.ndarray:
    """The uint8 lookup table of brightness, contrast and gamma (in that order), rounded to the
    nearest level and clipped."""
    levels = np.arange(256, dtype=np.float64)
    levels = (levels - 127.5) * contrast + 127.5 + 255.0 * brightness
    levels = 255.0 * (np.clip(levels, 0, 255) / 255.0) ** gamma
    return np.clip(np.floor(levels + 0.5), 0, 255).astype(np.uint8)


def apply(canvas: np.ndarray, rng: np.random.Generator, strengths: Photometric) -> None:
    """Augment `canvas` (H x W x 3 uint8 RGB) in place with draws from `rng` (see the module text)."""
    if not strengths.active():
        return
    s = strengths
    contrast = rng.uniform(1 - s.contrast, 1 + s.contrast) if s.contrast > 0 else 1.0
    brightness = rng.uniform(-s.brightness, s.brightness) if s.brightness > 0 else 0.0
    gamma = math.exp(rng.uniform(-math.log1p(s.gamma), math.log1p(s.gamma))) if s.gamma > 0 else 1.0
    if (contrast, brightness, gamma) != (1.0, 0.0, 1.0):
        cv2.LUT(canvas, level_table(brightness, contrast, gamma), dst=canvas)
    if s.temperature > 0:
        t = rng.uniform(-s.temperature, s.temperature)
        for channel, gain in ((0, 1 + t), (2, 1 - t)):
            table = np.clip(np.floor(np.arange(256) * gain + 0.5), 0, 255).astype(np.uint8)
            canvas[:, :, channel] = table[canvas[:, :, channel]]
    if s.blur > 0:
        sigma = rng.uniform(0, s.blur)
        if sigma > 0.3:                 # below that the 3-tap kernel is nearly the identity
            cv2.GaussianBlur(canvas, (0, 0), sigma, dst=canvas, borderType=cv2.BORDER_REFLECT)
    if s.noise > 0:
        sigma = rng.uniform(0, s.noise)
        noisy = canvas.astype(np.float32) + rng.standard_normal(canvas.shape, dtype=np.float32) * sigma
        np.copyto(canvas, np.clip(np.floor(noisy + 0.5), 0, 255).astype(np.uint8))
    if s.occlusion > 0 and rng.random() < s.occlusion:
        height, width = canvas.shape[:2]
        w, h = (max(1, round(rng.uniform(0.1, 0.3) * size)) for size in (width, height))
        x, y = int(rng.integers(0, width - w + 1)), int(rng.integers(0, height - h + 1))
        canvas[y:y + h, x:x + w] = rng.integers(0, 256, 3, dtype=np.uint8)
