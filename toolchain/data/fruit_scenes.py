"""Synthetic sorting-platform scene pairs for seed 002's FPGA fruit sorter.

What the paper's vision module sees: a camera fixed above a sorting platform first takes the
empty platform (the background frame, kept in DDR3), then the same view with several fruits
on it. The FPGA takes the Y channel of both, the difference against the background, erodes
and dilates it, finds Sobel edges, binarises, separates the objects, and per object measures
colour features (mean hue, saturation, value) and shape features: roundness O = 4 pi S / L^2
(S area, L perimeter), body ratio f = H / W (long over short axis; the paper's eq. 8 prints
H/L) and eccentricity e = sqrt(H^2 - W^2) / H; a threshold classifier with the intervals of
its Tables 2 and 3 names the fruit. This module renders such pairs, deterministically, so
that pipeline (written elsewhere) can be built and tested without the lab:

* `render_pair(rng, kinds, width, height, style, touching)` -> (background, frame, objects).
* `scene_pair(index, seed, ...)` -> scene `index` of a dataset with `seed`, with its fruits' masks.
* `write_dataset(folder, count, seed, ...)` writes `<folder>/<scene>/background.jpg`,
  `frame.jpg`, `labels.json` and `<folder>/card.yaml`; scene i is drawn from the generator
  seeded by (seed, i), so the bytes do not depend on the order or the number of workers.
* `measure(mask, frame)` is the reference (floating point, OpenCV) measurement of the six
  features, used by the tests and to calibrate the outlines; it is not the integer pipeline.

Appearance, from the paper's tables (kept below as data: `TABLE2`, `TABLE3`):

* Colour: each fruit's colour is drawn inside (the inner part of) its Table 2 interval, as
  the camera sees it under the lab reference light (gain 1, no gradient, neutral white).
  Multiplicative shading and light keep hue and saturation; in the "lab" style the light
  moves the value by only a few percent, so the mean colour stays in the interval.
* Shape: an outline in polar form, an ellipse whose axis ratio is drawn from the body-ratio
  interval (intersected with the ratio the eccentricity interval implies, e = sqrt(1 - 1/f^2))
  times an irregularity pattern of the kind (an apple's lobes, a pear's neck and dents, an
  orange's pores, a kiwi's rough skin, a fig's teardrop and ribs, a mangosteen's lobes, a
  dragon fruit's bracts as spikes, a grape as a small near-circle). The pattern's amplitude
  and the axis ratio are calibrated per fruit, on the very mask that is drawn, with
  `measure`, until roundness and body ratio hit targets drawn inside Table 3.

Where Table 3 cannot be met by a plausible shape (`SHAPE_EXCEPTIONS`):

* Body ratio below 1 (green pear, yellow pear, fig, mangosteen): a long-over-short ratio is
  >= 1 by definition. The printed values are the reciprocal (short over long): only 1/f is
  consistent with the same rows' eccentricity (e.g. green pear e 0.32-0.42 means f 1.06-1.10,
  1/0.94-1/0.89 = 1.06-1.12). These kinds are drawn with f inside the reciprocal interval.
* Banana roundness 0.01-0.09 with body ratio 5-6: even a thin ellipse of ratio 5 has O = 0.45;
  0.05 would need a perimeter three times longer than any banana's. The banana is drawn as a
  curved, tapering crescent with f in 5-6 (e 0.98); it measures O about 0.3-0.45.
* Mango roundness (yellow 0.31-0.37 at f 2.5-3.2, green 0.39-0.43 at f 1.9-2.1): a smooth
  ellipse of those ratios measures 0.70-0.85; reaching 0.34 needs a deeply crenellated outline,
  which no mango has. Mangoes are drawn as smooth, slightly egg-shaped ellipses with f and e in
  the table; they measure O about 0.6-0.85.

The reference roundness smooths the contour first (a 5-point moving average of the
8-connected boundary chain): the raw chain's arcLength overestimates a perimeter by about 6%,
so that a perfect digital disc measures 0.88 and a grape (0.90-0.99) could never be drawn.

Styles: "lab" is the training look (pale matte board, controlled light that varies by about
2% from pair to pair, a fixed camera height, little noise, light JPEG). "shifted" is what a
deployed sorter meets: dimmer light (gain 0.6-0.85) with a warm or cool colour temperature and
a stronger gradient, a lower camera (fruit about 30% larger), a bigger light drift between the
background and the frame, darker shadows, more blur and noise, stronger JPEG, and a worn
platform (more grain, belt stripes: brightness modulation only). The platform's paint keeps the
lab board's base colour (with its own per-pair jitter): the sorting platform is part of the
machine, not of the scene, and the sorter measures a fruit's colour against it (the stored
background frame shows the platform under the light of the moment). A dark belt under bright
light and a pale board under dim light give the very same frames, so a platform of another
paint could not be told from another light by any front end; a style that changed both at
once would test nothing that a deployed sorter can do.

`objects` returned by `render_pair`: a list of dicts {"kind", "box": [x0, y0, x1, y1] (pixels,
x1 and y1 exclusive), "centre": [x, y] (the mask's centroid), "mask": bool array (height,
width)}. On disk (`labels.json`) an object is {"kind", "box", "centre"}; no masks.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from toolchain.artifacts import refuse_foreign, staged_folder, write_bytes, write_json, write_text
from toolchain.data.scene_noise import expose, value_noise
from toolchain.errors import UserError
from toolchain.parallel import ordered_map

KINDS = ("red_apple", "green_apple", "banana", "yellow_mango", "green_mango", "green_pear", "yellow_pear",
         "orange", "dragon_fruit", "grape", "kiwifruit", "fig", "mangosteen")
STYLES = ("lab", "shifted", "belt")     # belt: the held-out renderer of `belt_scenes`
RED = ((0, 15), (300, 359))

# Table 2 of the paper (fruit colour H, S, V thresholds): hue in degrees 0..359 as unions of
# intervals (red wraps through 0), saturation and value on 0..255.
TABLE2 = {
    "red_apple": (RED, (200, 225), (70, 105)),
    "green_apple": (((70, 100),), (165, 185), (125, 140)),
    "banana": (((40, 70),), (40, 60), (130, 140)),
    "yellow_mango": (((40, 70),), (40, 60), (130, 175)),
    "green_mango": (((70, 100),), (200, 230), (70, 90)),
    "green_pear": (((70, 100),), (150, 165), (150, 165)),
    "yellow_pear": (((40, 70),), (150, 165), (180, 200)),
    "orange": (RED, (220, 240), (150, 170)),
    "dragon_fruit": (RED, (170, 195), (80, 100)),
    "grape": (RED, (100, 140), (30, 60)),
    "kiwifruit": (((15, 70),), (200, 220), (30, 60)),
    "fig": (((5, 30),), (120, 130), (70, 90)),
    "mangosteen": (RED, (110, 130), (10, 40)),
}

# Table 3 of the paper (shape feature thresholds): roundness, eccentricity, body ratio.
TABLE3 = {
    "red_apple": ((0.74, 0.80), (0.34, 0.51), (1.01, 1.13)),
    "green_apple": ((0.73, 0.79), (0.35, 0.52), (1.00, 1.13)),
    "banana": ((0.01, 0.09), (0.96, 0.99), (5.00, 6.00)),
    "yellow_mango": ((0.31, 0.37), (0.89, 0.95), (2.50, 3.20)),
    "green_mango": ((0.39, 0.43), (0.84, 0.94), (1.90, 2.10)),
    "green_pear": ((0.69, 0.77), (0.32, 0.42), (0.89, 0.94)),
    "yellow_pear": ((0.67, 0.76), (0.33, 0.42), (0.90, 0.92)),
    "orange": ((0.71, 0.86), (0.12, 0.21), (0.98, 1.26)),
    "dragon_fruit": ((0.05, 0.11), (0.71, 0.85), (1.68, 1.88)),
    "grape": ((0.90, 0.99), (0.09, 0.16), (0.98, 1.04)),
    "kiwifruit": ((0.82, 0.90), (0.64, 0.76), (1.20, 1.50)),
    "fig": ((0.59, 0.67), (0.54, 0.62), (0.81, 0.94)),
    "mangosteen": ((0.49, 0.58), (0.43, 0.52), (0.84, 0.92)),
}

# Where the drawn shape departs from Table 3, and why (see the module docstring).
SHAPE_EXCEPTIONS = {
    "green_pear": "body ratio < 1 in the table: drawn and measured as its reciprocal (long/short >= 1)",
    "yellow_pear": "body ratio < 1 in the table: drawn and measured as its reciprocal (long/short >= 1)",
    "fig": "body ratio < 1 in the table: drawn and measured as its reciprocal (long/short >= 1)",
    "mangosteen": "body ratio < 1 in the table: drawn and measured as its reciprocal (long/short >= 1)",
    "banana": "roundness 0.01-0.09 impossible at body ratio 5-6 (a thin ellipse is 0.45): smooth crescent",
    "yellow_mango": "roundness 0.31-0.37 needs a crenellated outline: smooth egg-shaped ellipse instead",
    "green_mango": "roundness 0.39-0.43 needs a crenellated outline: smooth egg-shaped ellipse instead",
}
ROUNDNESS_NOT_DRAWN = ("banana", "yellow_mango", "green_mango")

# Per kind: long-axis length in cm (uniform range), the outline's irregularity pattern as
# harmonics (k, weight) of the polar radius, spiky (dragon fruit bracts), and skin texture.
_SIZE_CM = {
    "red_apple": (7.0, 8.5), "green_apple": (7.0, 8.5), "banana": (17.0, 20.0), "yellow_mango": (11.0, 13.5),
    "green_mango": (10.0, 12.5), "green_pear": (7.5, 9.0), "yellow_pear": (7.5, 9.0), "orange": (7.0, 8.5),
    "dragon_fruit": (10.5, 12.5), "grape": (2.0, 2.6), "kiwifruit": (5.5, 7.0), "fig": (4.5, 5.5),
    "mangosteen": (5.5, 7.0),
}
_PATTERN = {
    "red_apple": ((5, 0.6), (11, 0.4)), "green_apple": ((5, 0.6), (11, 0.4)),
    "green_pear": ((1, 0.35), (7, 0.35), (13, 0.3)), "yellow_pear": ((1, 0.35), (7, 0.35), (13, 0.3)),
    "orange": ((13, 0.3), (29, 0.7)), "grape": ((3, 0.6), (7, 0.4)), "kiwifruit": ((17, 0.5), (31, 0.5)),
    "fig": ((1, 0.4), (9, 0.6)), "mangosteen": ((6, 0.7), (12, 0.3)),
    "yellow_mango": ((1, 1.0),), "green_mango": ((1, 1.0),),
}
_TEXTURE = {"kiwifruit": 0.08, "orange": 0.05, "dragon_fruit": 0.05, "banana": 0.04, "fig": 0.05}


@dataclass(frozen=True)
class Style:
    """The random ranges of one family of scenes (gains are factors, lengths fractions or pixels)."""

    platform: tuple          # (B, G, R) 0..255 of the platform under the reference light
    platform_jitter: float   # per-pair change of the platform colour (fraction)
    stripes: float           # amplitude of a belt's stripes (0: a plain board)
    grain: float             # amplitude of the platform's smooth texture
    gain: tuple              # global light level
    gradient: float          # largest light change from the platform's centre to its edge
    tint: float              # colour temperature: R gain 1+t, B gain 1-t, t in +-tint (warm or cool)
    drift: float             # light change between the background and the frame
    scale: tuple             # fruit size factor (camera height)
    shadow: tuple            # shadow darkness under a fruit
    blur: tuple              # optical blur sigma in pixels at 240 lines
    noise: tuple             # sensor noise sigma (0..255)
    jpeg: tuple              # JPEG quality


_STYLE = {
    "lab": Style(platform=(196, 204, 208), platform_jitter=0.02, stripes=0.0, grain=0.015, gain=(0.98, 1.02),
                 gradient=0.02, tint=0.0, drift=0.005, scale=(0.97, 1.03), shadow=(0.25, 0.35), blur=(0.4, 0.6),
                 noise=(1.0, 1.5), jpeg=(92, 95)),
    "shifted": Style(platform=(196, 204, 208), platform_jitter=0.03, stripes=0.06, grain=0.05, gain=(0.6, 0.85),
                     gradient=0.12, tint=0.12, drift=0.03, scale=(1.2, 1.4), shadow=(0.35, 0.55),
                     blur=(0.7, 1.2), noise=(3.5, 6.0), jpeg=(70, 82)),
}
PLATFORM_CM = 40.0   # what the shorter image side spans at the lab camera height


# ---- the reference measurement ----------------------------------------------------------------

def _largest_contour(mask: np.ndarray):
    contours, _ = cv2.findContours(np.ascontiguousarray(mask, dtype=np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_NONE)
    return max(contours, key=cv2.contourArea) if contours else None


def _shape(contour) -> tuple[float, float, float]:
    """(roundness, eccentricity, body ratio) of one contour."""
    points = contour[:, 0, :].astype(np.float32)
    if len(points) >= 10:   # the 8-connected staircase inflates the perimeter by ~6%: smooth it
        points = sum(np.roll(points, s, axis=0) for s in range(-2, 3)) / np.float32(5)
    area, perimeter = cv2.contourArea(points), cv2.arcLength(points, True)
    roundness = 4 * math.pi * area / perimeter ** 2 if perimeter > 0 else 0.0
    if len(contour) < 5:
        return roundness, 0.0, 1.0
    _, axes, _ = cv2.fitEllipse(contour)
    long, short = max(axes), max(min(axes), 1e-6)
    return roundness, math.sqrt(max(long * long - short * short, 0.0)) / long, long / short


def measure(mask: np.ndarray, frame: np.ndarray | None = None) -> dict:
    """Reference features of one object: roundness, eccentricity, body_ratio of `mask`'s largest
    outer contour (smoothed, see the module docstring; axes from cv2.fitEllipse), and, with the
    BGR `frame`, the mean hue (circular, degrees 0..359), saturation and value (0..255) of the
    mask's pixels less a 1-pixel rim (rim pixels mix with the platform)."""
    contour = _largest_contour(mask)
    if contour is None:
        raise ValueError("measure: empty mask")
    roundness, eccentricity, body_ratio = _shape(contour)
    out = {"roundness": roundness, "eccentricity": eccentricity, "body_ratio": body_ratio}
    if frame is not None:
        inner = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        if inner.sum() < 20:
            inner = mask.astype(bool)
        pixels = frame[inner].reshape(-1, 1, 3).astype(np.float32) / 255
        hsv = cv2.cvtColor(pixels, cv2.COLOR_BGR2HSV).reshape(-1, 3)
        angle = np.deg2rad(hsv[:, 0])
        hue = math.degrees(math.atan2(float(np.sin(angle).mean()), float(np.cos(angle).mean()))) % 360
        out.update(hue=hue, saturation=float(hsv[:, 1].mean() * 255), value=float(hsv[:, 2].mean() * 255))
    return out


def inside(value: float, interval) -> bool:
    return interval[0] <= value <= interval[1]


def hue_inside(hue: float, ranges) -> bool:
    """Whether a hue (degrees) lies in a union of Table 2 intervals; 359..360 counts as 359."""
    return any(lo <= hue <= hi + 1 for lo, hi in ranges)


def body_ratio_interval(kind: str) -> tuple[float, float]:
    """Table 3's body ratio as long/short (>= 1): a printed interval below 1 is inverted."""
    lo, hi = TABLE3[kind][2]
    return (1 / hi, 1 / lo) if hi < 1 else (lo, hi)


def _ratio_targets(kind: str) -> tuple[float, float]:
    """Body ratios that satisfy both the body-ratio and the eccentricity interval."""
    lo, hi = body_ratio_interval(kind)
    e_lo, e_hi = TABLE3[kind][1]
    return max(lo, 1 / math.sqrt(1 - e_lo ** 2)), min(hi, 1 / math.sqrt(1 - e_hi ** 2))


# ---- outlines ---------------------------------------------------------------------------------

def _inner(rng, interval, part: float = 0.6) -> float:
    lo, hi = interval
    middle, half = (lo + hi) / 2, (hi - lo) * part / 2
    return float(rng.uniform(middle - half, middle + half))


def _polar(kind: str, rng, long: float, ratio: float, amount: float, phases, theta) -> np.ndarray:
    """(N, 2) outline centred on 0: ellipse of semi-axes long/2 and long/2/ratio times the kind's pattern."""
    a, b = long / 2, long / 2 / ratio
    radius = a * b / np.sqrt((b * np.cos(theta)) ** 2 + (a * np.sin(theta)) ** 2)
    if kind == "dragon_fruit":
        spikes = np.maximum(np.cos(13 * theta + phases[0]), 0) ** 8 * (0.8 + 0.4 * np.cos(5 * theta + phases[1]))
        radius = radius * (1 + amount * spikes)
    else:
        pattern = sum(w * np.cos(k * theta + p) for (k, w), p in zip(_PATTERN[kind], phases))
        radius = radius * (1 + amount * pattern)
    return np.stack([radius * np.cos(theta), radius * np.sin(theta)], axis=1)


def _crescent(long: float, thick: float, bend: float) -> np.ndarray:
    """A banana: a centre line bent through `bend` radians, thickness tapering to blunt ends."""
    t = np.linspace(0, 1, 60)
    if bend > 1e-3:
        radius = long / bend
        angle = (t - 0.5) * bend
        centre = np.stack([radius * np.sin(angle), radius * (1 - np.cos(angle))], axis=1)
        normal = np.stack([-np.sin(angle), np.cos(angle)], axis=1)
    else:
        centre = np.stack([(t - 0.5) * long, 0 * t], axis=1)
        normal = np.stack([0 * t, 1 + 0 * t], axis=1)
    half = thick / 2 * (0.18 + 0.82 * np.sin(np.pi * t) ** 0.55)
    outline = np.concatenate([centre + normal * half[:, None], (centre - normal * half[:, None])[::-1]])
    return outline - outline.mean(axis=0)


def _rotated(points: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return points @ np.array([[c, s], [-s, c]])


def _raster(outline: np.ndarray, size: int, offset) -> tuple[np.ndarray, np.ndarray]:
    """(coverage float32 0..1, mask bool) of an outline drawn at `offset` on a size x size canvas."""
    canvas = np.zeros((size, size), np.uint8)
    cv2.fillPoly(canvas, [np.round((outline + offset) * 16).astype(np.int32)], 255, cv2.LINE_AA, shift=4)
    return canvas.astype(np.float32) / 255, canvas >= 128


@dataclass
class Fruit:
    kind: str
    coverage: np.ndarray     # float32 (size, size), local canvas
    mask: np.ndarray         # bool (size, size)
    colour: np.ndarray       # float32 (3,) BGR 0..255 under the reference light
    texture: float
    long: float              # long axis in pixels


def _fruit(kind: str, rng, pixels_per_cm: float) -> Fruit:
    """Draw one fruit: its outline calibrated on its own mask so roundness and body ratio hit targets."""
    long = float(rng.uniform(*_SIZE_CM[kind])) * pixels_per_cm
    ratios = _ratio_targets(kind)
    ratio_target = _inner(rng, ratios)
    ratio_tolerance = (ratios[1] - ratios[0]) * 0.3 / ratio_target    # within the middle 60% of the interval
    roundness_target = None if kind in ROUNDNESS_NOT_DRAWN else _inner(rng, TABLE3[kind][0])
    phases = rng.uniform(0, 2 * math.pi, 3)
    theta = np.linspace(0, 2 * math.pi, 360 if kind == "dragon_fruit" else 180, endpoint=False)
    bend = float(rng.uniform(0.4, 0.7))    # gently curved: fitEllipse of a strong crescent is not monotonic
    egg = float(rng.uniform(0.03, 0.07))    # mangoes: a slight egg shape, not calibrated
    best = None
    for _ in range(8):    # a small fruit's pixel grid may defeat the targets: try another pose
        angle = float(rng.uniform(0, 2 * math.pi))
        fraction = rng.uniform(0, 1, 2)
        ratio, low, high = ratio_target, 0.0, (1.5 if kind == "dragon_fruit" else 0.6)
        amount = egg if roundness_target is None else (low + high) / 2
        for _ in range(16):
            if kind == "banana":
                outline = _crescent(long, long / ratio, bend)
            else:
                outline = _polar(kind, rng, long, ratio, amount, phases, theta)
            outline = _rotated(outline, angle)
            size = int(math.ceil(2 * np.abs(outline).max())) + 6
            coverage, mask = _raster(outline, size, size / 2 + fraction)
            roundness, _, body = _shape(_largest_contour(mask))
            error = abs(body / ratio_target - 1) / ratio_tolerance
            if roundness_target is not None:
                error = max(error, abs(roundness - roundness_target) / 0.01)
            if best is None or error < best[0]:
                best = (error, coverage, mask)
            if error < 1:
                break
            ratio = float(np.clip(ratio * (ratio_target / body) ** 0.8, 0.9, 9.0))
            if roundness_target is not None:
                if roundness > roundness_target:
                    low = amount
                else:
                    high = amount
                amount = (low + high) / 2
        if best[0] < 1:
            break
    hues, saturation, value = TABLE2[kind]
    hue_range = hues[int(rng.integers(len(hues)))] if len(hues) > 1 else hues[0]
    hue = _inner(rng, hue_range) % 360
    hsv = np.float32([[[hue, _inner(rng, saturation) / 255, _inner(rng, value, 0.5) / 255]]])
    colour = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0] * 255
    return Fruit(kind, best[1], best[2], colour.astype(np.float32), _TEXTURE.get(kind, 0.02), long)


# ---- scenes -----------------------------------------------------------------------------------

def _smooth_noise(rng, height: int, width: int, cell: float) -> np.ndarray:
    """Unit value noise from the scene's generator, on a grid two cells wider, smoothed bicubically."""
    def draw(shape):
        return rng.standard_normal(shape).astype(np.float32)
    return value_noise(draw, height, width, cell, margin=2, interpolation=cv2.INTER_CUBIC)


def _platform(rng, style: Style, height: int, width: int) -> np.ndarray:
    colour = np.float32(style.platform) * (1 + rng.uniform(-style.platform_jitter, style.platform_jitter, 3))
    shade = 1 + style.grain * _smooth_noise(rng, height, width, 24)
    if style.stripes:
        period = rng.uniform(5, 9) * height / 240
        rows = np.arange(height, dtype=np.float32)[:, None]
        shade = shade + style.stripes * np.sin(2 * np.pi * rows / period + rng.uniform(0, 6.3)).astype(np.float32)
    return shade[..., None] * colour


def _light(rng, style: Style, height: int, width: int) -> np.ndarray:
    """Light field (H, W, 3): global gain, a smooth linear gradient, colour temperature."""
    gain = rng.uniform(*style.gain)
    direction = rng.uniform(0, 2 * math.pi)
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
    half = math.hypot(width, height) / 2
    along = ((xs - width / 2) * math.cos(direction) + (ys - height / 2) * math.sin(direction)) / half
    level = gain * (1 + style.gradient * rng.uniform(0.5, 1.0) * along)
    tint = rng.uniform(0.5, 1.0) * style.tint * (1 if rng.random() < 0.5 else -1)
    return level[..., None] * np.float32([1 - tint, 1.0, 1 + tint])


def _shading(fruit: Fruit, rng) -> np.ndarray:
    """Dome shading (bright middle, darker rim) with skin texture, mean 1 over the mask less its rim."""
    mask = fruit.mask.astype(np.uint8)
    depth = cv2.distanceTransform(mask, cv2.DIST_L2, 3)
    depth = depth / max(float(depth.max()), 1.0)
    shade = 0.72 + 0.38 * np.sqrt(np.clip(2 * depth - depth * depth, 0, 1))
    if fruit.texture:
        size = mask.shape[0]
        shade = shade * (1 + fruit.texture * _smooth_noise(rng, size, size, 2.5))
    inner = cv2.erode(mask, np.ones((3, 3), np.uint8)).astype(bool)
    if inner.sum() < 20:
        inner = fruit.mask
    return (shade / float(shade[inner].mean())).astype(np.float32)


def _place(rng, fruit: Fruit, occupied: np.ndarray, touching: bool, gap: int, placed: list):
    """Top-left corner of the fruit's canvas, or None when it does not fit."""
    height, width = occupied.shape
    size = fruit.mask.shape[0]
    if size + 4 > min(width, height):
        return None
    ys, xs = np.nonzero(fruit.mask)

    def free(x, y):
        return not occupied[y:y + size, x:x + size][ys, xs].any()

    def within(x, y):
        return 2 <= x and 2 <= y and x + size <= width - 2 and y + size <= height - 2

    if touching and placed:
        for _ in range(60):
            px, py, psize = placed[int(rng.integers(len(placed)))]
            direction = rng.uniform(0, 2 * math.pi)
            cx, cy = px + psize / 2 - size / 2, py + psize / 2 - size / 2
            for step in range(0, 2 * (size + psize)):
                x, y = int(round(cx + step * math.cos(direction))), int(round(cy + step * math.sin(direction)))
                if not within(x, y):
                    break
                if free(x, y):
                    return x, y
        return None
    near = cv2.dilate(occupied.astype(np.uint8), np.ones((2 * gap + 1, 2 * gap + 1), np.uint8)) > 0
    for _ in range(300):
        x, y = int(rng.integers(2, width - size - 1)), int(rng.integers(2, height - size - 1))
        if not near[y:y + size, x:x + size][ys, xs].any():
            return x, y
    return None


def render_pair(rng: np.random.Generator, kinds_in_scene, width: int = 320, height: int = 240,
                style: str = "lab", touching: bool = False):
    """Render (background BGR uint8, frame BGR uint8, objects) of one scene; see the module docstring.

    Fruits are placed at random, largest first, apart by a gap (about 3% of the shorter side) or,
    with `touching`, each one against an earlier one (masks 8-adjacent, never overlapping). A fruit
    that finds no room is left out (never in a sensible scene size). `objects` follow the order of
    `kinds_in_scene`."""
    if style not in STYLES:
        raise UserError(f"fruit scenes: style {style!r} is not one of {', '.join(STYLES)}")
    unknown = [k for k in kinds_in_scene if k not in TABLE2]
    if unknown:
        raise UserError(f"fruit scenes: unknown fruit kind(s) {', '.join(map(str, unknown))}")
    look = _STYLE[style]
    short = min(width, height)
    pixels_per_cm = short / PLATFORM_CM * rng.uniform(*look.scale)
    fruits = [_fruit(kind, rng, pixels_per_cm) for kind in kinds_in_scene]
    platform = _platform(rng, look, height, width)
    light = _light(rng, look, height, width)
    order = sorted(range(len(fruits)), key=lambda i: -fruits[i].mask.shape[0])
    occupied = np.zeros((height, width), bool)
    placed, corners = [], {}
    gap = max(3, int(round(0.03 * short)))
    for i in order:
        corner = _place(rng, fruits[i], occupied, touching, gap, placed)
        if corner is None:
            continue
        x, y = corner
        size = fruits[i].mask.shape[0]
        occupied[y:y + size, x:x + size] |= fruits[i].mask
        placed.append((x, y, size))
        corners[i] = corner

    # Soft shadows: each fruit's footprint, moved away from the light and blurred.
    direction = rng.uniform(0, 2 * math.pi)
    shadow = np.zeros((height, width), np.float32)
    sizes = []
    for i, (x, y) in corners.items():
        f = fruits[i]
        size = f.mask.shape[0]
        drop = 0.07 * f.long
        dx, dy = int(round(drop * math.cos(direction))), int(round(drop * math.sin(direction)))
        x0, y0 = max(x + dx, 0), max(y + dy, 0)
        x1, y1 = min(x + dx + size, width), min(y + dy + size, height)
        if x1 > x0 and y1 > y0:
            piece = f.coverage[y0 - y - dy:y1 - y - dy, x0 - x - dx:x1 - x - dx]
            shadow[y0:y1, x0:x1] = np.maximum(shadow[y0:y1, x0:x1], piece)
        sizes.append(f.long)
    if sizes:
        shadow = cv2.GaussianBlur(shadow, (0, 0), 0.08 * float(np.mean(sizes)) + 1)
    darkness = rng.uniform(*look.shadow)
    scene = platform * (1 - darkness * np.minimum(shadow, 1))[..., None]

    objects = []
    for i, kind in enumerate(kinds_in_scene):
        if i not in corners:
            continue
        f, (x, y) = fruits[i], corners[i]
        size = f.mask.shape[0]
        cover = f.coverage[..., None]
        colour = _shading(f, rng)[..., None] * f.colour
        window = scene[y:y + size, x:x + size]
        window[:] = window * (1 - cover) + colour * cover
        mask = np.zeros((height, width), bool)
        mask[y:y + size, x:x + size] = f.mask
        ys, xs = np.nonzero(mask)
        objects.append({"kind": kind, "box": [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1],
                        "centre": [round(float(xs.mean()), 1), round(float(ys.mean()), 1)], "mask": mask})

    blur = rng.uniform(*look.blur) * short / 240
    noise = rng.uniform(*look.noise)
    drift = 1 + rng.uniform(-look.drift, look.drift)

    def sensor_noise():          # per pixel and channel, from the scene's generator
        return rng.standard_normal(platform.shape, dtype=np.float32) * np.float32(noise)

    background = expose(platform * light, blur, sensor_noise())
    frame = expose(scene * light * np.float32(drift), blur, sensor_noise())
    return background, frame, objects


# ---- the dataset ------------------------------------------------------------------------------

def scene_pair(index: int, seed: int, width: int = 320, height: int = 240, style: str = "lab", kinds=KINDS,
               per_scene=(1, 4), touching: float = 0.2):
    """Scene `index` of `write_dataset(..., seed, ...)` before its JPEG encoding: (background,
    frame, objects with their masks as `render_pair` gives them, whether they touch, the JPEG
    quality it is stored at)."""
    if style == "belt":                 # the independent renderer, after the same tables
        from toolchain.data import belt_scenes
        return belt_scenes.scene_pair(index, seed, width, height, kinds, per_scene, touching, (TABLE2, TABLE3))
    rng = np.random.default_rng([seed, index])
    count = int(rng.integers(per_scene[0], per_scene[1] + 1))
    chosen = [kinds[int(k)] for k in rng.integers(0, len(kinds), count)]
    touch = bool(rng.random() < touching) and count > 1
    quality = int(rng.integers(_STYLE[style].jpeg[0], _STYLE[style].jpeg[1] + 1))
    background, frame, objects = render_pair(rng, chosen, width, height, style, touch)
    return background, frame, objects, touch, quality


def _render_scene(job):
    index, seed, width, height, style, kinds, per_scene, touching = job
    background, frame, objects, touch, quality = scene_pair(index, seed, width, height, style, kinds, per_scene, touching)
    encode = [cv2.IMWRITE_JPEG_QUALITY, quality]
    labels = {"scene": f"{index:06d}", "style": style, "size": [width, height], "touching": touch,
              "jpeg_quality": quality,
              "objects": [{"kind": o["kind"], "box": o["box"], "centre": o["centre"]} for o in objects]}
    return (cv2.imencode(".jpg", background, encode)[1].tobytes(), cv2.imencode(".jpg", frame, encode)[1].tobytes(),
            labels)


def _generator_card(style: str) -> dict:
    if style == "belt":
        from toolchain.data import belt_scenes
        return belt_scenes.CARD
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(_STYLE[style]).items()}


def write_dataset(folder: Path, count: int, seed: int, width: int = 320, height: int = 240, style: str = "lab",
                  kinds=KINDS, per_scene=(1, 4), touching: float = 0.2, workers: int = 0) -> dict:
    """Render `count` scene pairs into `folder`; return the dataset card (also written as card.yaml).

    `folder/<NNNNNN>/background.jpg`, `frame.jpg`, `labels.json`; scene NNNNNN draws from the
    generator seeded by (seed, NNNNNN): how many fruits (per_scene, inclusive), which kinds (with
    repetition), whether they touch (probability `touching`), the JPEG quality and the pair.
    The folder is filled beside its place and moved in when complete."""
    if style not in STYLES:
        raise UserError(f"fruit scenes: style {style!r} is not one of {', '.join(STYLES)}")
    kinds = tuple(kinds)
    if not kinds or any(k not in TABLE2 for k in kinds):
        raise UserError(f"fruit scenes: kinds must be some of {', '.join(KINDS)}")
    if count < 1 or width < 96 or height < 96 or not 1 <= per_scene[0] <= per_scene[1]:
        raise UserError(f"fruit scenes: need at least 1 scene of at least 96 x 96 pixels and 1 <= min <= max "
                        f"fruits per scene, not {count} of {width} x {height}, {per_scene}")
    folder = Path(folder)
    refuse_foreign(folder)
    jobs = [(i, seed, width, height, style, kinds, tuple(per_scene), touching) for i in range(count)]
    scenes = ordered_map(_render_scene, jobs, workers, "render fruit scenes")
    per_kind = {k: 0 for k in kinds}
    for *_, labels in scenes:
        for o in labels["objects"]:
            per_kind[o["kind"]] += 1
    card = {
        "dataset": "fruit-scenes",
        "what": "synthetic sorting-platform pairs (empty platform, then fruits on it) after seed 002's FPGA fruit "
                "sorter; colours from its Table 2, shapes from its Table 3 (exceptions in SHAPE_EXCEPTIONS)",
        "layout": "<scene>/background.jpg, <scene>/frame.jpg, <scene>/labels.json (objects: kind, box "
                  "[x0, y0, x1, y1] pixels with x1, y1 exclusive, centre [x, y])",
        "kinds": list(kinds),
        "objects": per_kind,
        "scenes": count,
        "touching_scenes": sum(labels["touching"] for *_, labels in scenes),
        "per_scene": list(per_scene),
        "touching": touching,
        "size": [width, height],
        "style": style,
        "seed": seed,
        "generator": _generator_card(style),
        "shape_exceptions": dict(SHAPE_EXCEPTIONS),
    }
    with staged_folder(folder) as tmp:
        for (index, *_), (background, frame, labels) in zip(jobs, scenes):
            scene = tmp / f"{index:06d}"
            scene.mkdir()
            write_bytes(scene / "background.jpg", background)
            write_bytes(scene / "frame.jpg", frame)
            write_json(scene / "labels.json", labels)
        write_text(tmp / "card.yaml", yaml.safe_dump(card, sort_keys=False, default_flow_style=None))
    return card
