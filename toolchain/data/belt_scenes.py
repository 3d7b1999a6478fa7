"""A second, independent renderer of fruit-sorter scene pairs: fruits on a conveyor belt (style "belt").

Held out: written apart from `fruit_scenes`, after the paper's Tables 2 and 3 only, and never
used to choose a front-end setting, a classifier rule or a default. It reports how the sorter
carries to scenes it was not made for, as a user's own camera would. Nothing of the lab
renderer's look is shared; only the folder layout is (`fruit_scenes.write_dataset` writes
both):

* Outlines: superellipses (|x/a|^n + |y/b|^n = 1, n 2.0-2.8: boxier than an ellipse) bent by a
  few low Fourier terms of the radius; a banana is a tapering arc, a dragon fruit carries
  triangular bracts, a grape is small and round. Body ratio from Table 3 (its reciprocal where
  the table prints short over long), sizes from this module's own table of centimetres.
* Colour and texture: hue, saturation and value drawn inside the middle 70% of Table 2's
  intervals, then value noise on a coarse grid and, for some kinds, dark speckles.
* Light: one directional lamp (random azimuth, elevation 35-70 degrees) on a dome-shaped
  height field of each fruit: ambient plus Lambert shading, a white specular highlight, and a
  soft cast shadow on the belt away from the lamp; a vignette, a colour temperature and a
  gain per pair, and an exposure drift between the background and the frame.
* Camera: a tilted view (a keystone homography applied to both frames alike), lens blur,
  level-dependent sensor noise, JPEG at 78-92.
* Belt: a grey-blue belt, `BELT_RGB` as the camera sees it under the reference light (the
  `features.platform` a user of this camera sets), with lengthwise stripes and fine grain.
"""

from __future__ import annotations

import cv2
import numpy as np

STYLES = ("belt",)
BELT_RGB = (152, 160, 172)
SIZE_CM = {"red_apple": 7.5, "green_apple": 7.5, "banana": 17.0, "yellow_mango": 11.0, "green_mango": 10.0,
           "green_pear": 8.5, "yellow_pear": 8.5, "orange": 7.5, "dragon_fruit": 10.5, "grape": 2.2,
           "kiwifruit": 6.0, "fig": 5.0, "mangosteen": 6.0}
SPECKLED = {"green_pear": 0.004, "yellow_pear": 0.004, "kiwifruit": 0.02, "banana": 0.002, "orange": 0.01}
BELT_CM = 45.0                # what the shorter image side spans
CARD = {"renderer": "belt_scenes", "belt_rgb": list(BELT_RGB), "light": "directional lamp, elevation 35-70 deg",
        "camera": "keystone tilt, blur 0.5-1.1 px, level-dependent noise", "jpeg": [78, 92]}


def _middle(rng, low: float, high: float, part: float = 0.7) -> float:
    centre, half = (low + high) / 2, (high - low) / 2 * part
    return float(rng.uniform(centre - half, centre + half))


def _hsv(rng, kind: str, tables) -> tuple[float, float, float]:
    hues, saturation, value = tables[0][kind]
    low, high = hues[int(rng.integers(0, len(hues)))]
    return _middle(rng, low, high) % 360, _middle(rng, *saturation), _middle(rng, *value)


def _ratio(rng, kind: str, tables) -> float:
    low, high = tables[1][kind][2]
    if high < 1:                                   # short over long in the table: its reciprocal
        low, high = 1 / high, 1 / low
    return max(1.0, _middle(rng, low, high))


def _outline(rng, kind: str, long_px: float, ratio: float) -> np.ndarray:
    """Closed outline points (N, 2) around (0, 0), long axis along x."""
    theta = np.linspace(0, 2 * np.pi, 360, endpoint=False)
    if kind == "banana":
        bend = rng.uniform(0.2, 0.45)               # radians of arc per half length
        radius = long_px / 2 / bend
        t = np.linspace(-bend, bend, 90)
        thick = long_px / ratio / 2 * (1 - 0.6 * (t / bend) ** 2)
        outer = np.column_stack([(radius + thick) * np.sin(t), radius - (radius + thick) * np.cos(t)])
        inner = np.column_stack([(radius - thick) * np.sin(t), radius - (radius - thick) * np.cos(t)])[::-1]
        points = np.vstack([outer, inner])
        return points - points.mean(axis=0)
    a, b = long_px / 2, long_px / 2 / ratio
    n = rng.uniform(2.0, 2.8) if kind != "grape" else 2.0
    c, s = np.cos(theta), np.sin(theta)
    r = (np.abs(c / a) ** n + np.abs(s / b) ** n) ** (-1 / n)
    for k in (2, 3, 5):
        r *= 1 + rng.uniform(0, 0.03) * np.cos(k * theta + rng.uniform(0, 2 * np.pi))
    if kind == "dragon_fruit":
        r *= 1 + 0.18 * np.maximum(0, np.cos(9 * theta + rng.uniform(0, 2 * np.pi))) ** 6
    return np.column_stack([r * c, r * s])


def _fruit_layers(rng, kind: str, pixels_per_cm: float, tables):
    """(mask uint8, BGR float image, height field) of one fruit in its own square tile."""
    long_px = SIZE_CM[kind] * pixels_per_cm * rng.uniform(0.85, 1.15)
    points = _outline(rng, kind, long_px, _ratio(rng, kind, tables))
    angle = rng.uniform(0, np.pi)
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    points = points @ rotation.T
    size = int(np.ceil(np.abs(points).max() * 2)) + 8
    mask = np.zeros((size, size), np.uint8)
    cv2.fillPoly(mask, [np.round(points + size / 2).astype(np.int32)], 1)
    depth = cv2.distanceTransform(mask, cv2.DIST_L2, 5)
    height = np.sqrt(np.clip(depth / max(depth.max(), 1), 0, 1))        # a dome over the outline
    h, s, v = _hsv(rng, kind, tables)
    colour = cv2.cvtColor(np.float32([[[h, s / 255, v / 255]]]), cv2.COLOR_HSV2BGR)[0, 0]
    grid = rng.normal(1, 0.06, (6, 6)).astype(np.float32)
    texture = cv2.resize(grid, (size, size), interpolation=cv2.INTER_CUBIC)
    if kind in SPECKLED:
        texture *= np.where(rng.random((size, size)) < SPECKLED[kind], 0.6, 1.0).astype(np.float32)
    image = colour[None, None, :] * texture[..., None]
    return mask, image, height


def _shade(image: np.ndarray, height: np.ndarray, lamp: np.ndarray) -> np.ndarray:
    """Ambient + Lambert on the height field's normals, plus a white specular highlight."""
    gy, gx = np.gradient(height * 6)
    normal = np.dstack([-gx, -gy, np.ones_like(height)])
    normal /= np.linalg.norm(normal, axis=2, keepdims=True)
    lambert = np.clip(normal @ lamp, 0, 1)
    half = lamp + np.array([0, 0, 1.0])
    half /= np.linalg.norm(half)
    specular = np.clip(normal @ half, 0, 1) ** 40 * 0.25
    return image * (0.62 + 0.45 * lambert)[..., None] + specular[..., None]


def _belt(rng, height: int, width: int) -> np.ndarray:
    base = np.array(BELT_RGB[::-1], np.float32) / 255 * rng.uniform(0.97, 1.03, 3)
    stripes = 1 + 0.02 * np.sin(np.arange(height) / rng.uniform(3, 7) + rng.uniform(0, 6))[:, None]
    grain = rng.normal(1, 0.015, (height, width))
    return base[None, None, :] * (stripes * grain)[..., None].astype(np.float32)


def _light_field(rng, height: int, width: int) -> np.ndarray:
    """Vignette x gain x colour temperature: what multiplies the scene's true colours."""
    y, x = np.mgrid[0:height, 0:width].astype(np.float32)
    cx, cy = width * rng.uniform(0.35, 0.65), height * rng.uniform(0.35, 0.65)
    falloff = 1 - 0.25 * (((x - cx) / width) ** 2 + ((y - cy) / height) ** 2) * 2
    warm = rng.uniform(-0.05, 0.05)
    tint = np.array([1 - warm, 1.0, 1 + warm], np.float32)        # B, G, R
    return falloff[..., None] * tint[None, None, :] * rng.uniform(0.85, 1.1)


def _camera(image: np.ndarray, homography: np.ndarray, rng, blur: float) -> np.ndarray:
    size = image.shape[1], image.shape[0]
    warped = cv2.warpPerspective(image, homography, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    soft = cv2.GaussianBlur(warped, (0, 0), blur)
    noisy = soft + rng.normal(0, 1, soft.shape).astype(np.float32) * (0.006 + 0.02 * np.sqrt(np.clip(soft, 0, 1)))
    return np.clip(noisy * 255 + 0.5, 0, 255).astype(np.uint8)


def _keystone(rng, width: int, height: int) -> np.ndarray:
    tilt = rng.uniform(0.02, 0.07) * width
    corners = np.float32([[0, 0], [width, 0], [width, height], [0, height]])
    moved = corners + np.float32([[tilt, 0], [-tilt, 0], [0, 0], [0, 0]]) + rng.uniform(-3, 3, (4, 2)).astype(
        np.float32)
    return cv2.getPerspectiveTransform(corners, moved)


def scene_pair(index: int, seed: int, width: int, height: int, kinds, per_scene, touching: float, tables):
    """(background BGR, frame BGR, objects [{kind, box, centre, mask}], touching, JPEG quality) of
    scene `index`; `tables` = (TABLE2, TABLE3) of the paper."""
    rng = np.random.default_rng([seed, index, 7])
    count = int(rng.integers(per_scene[0], per_scene[1] + 1))
    chosen = [kinds[int(k)] for k in rng.integers(0, len(kinds), count)]
    touch = bool(rng.random() < touching) and count > 1
    quality = int(rng.integers(78, 93))
    pixels_per_cm = min(width, height) / BELT_CM
    azimuth, elevation = rng.uniform(0, 2 * np.pi), np.deg2rad(rng.uniform(35, 70))
    lamp = np.array([np.cos(azimuth) * np.cos(elevation), np.sin(azimuth) * np.cos(elevation), np.sin(elevation)])
    belt = _belt(rng, height, width)
    scene = belt.copy()
    shadow = np.zeros((height, width), np.float32)
    occupied = np.zeros((height, width), np.uint8)
    placed = []
    for kind in chosen:
        mask, image, dome = _fruit_layers(rng, kind, pixels_per_cm, tables)
        size = mask.shape[0]
        spot = _place(rng, mask, occupied, touch and bool(placed), placed, width, height)
        if spot is None:
            continue
        x0, y0 = spot
        window = (slice(y0, y0 + size), slice(x0, x0 + size))
        lift = size * 0.18 / np.tan(elevation)          # how far the shadow falls from the fruit
        dx, dy = -lamp[0] / np.linalg.norm(lamp[:2]) * lift, -lamp[1] / np.linalg.norm(lamp[:2]) * lift
        moved = cv2.warpAffine(mask.astype(np.float32), np.float32([[1, 0, dx], [0, 1, dy]]), (size, size))
        shadow[window] = np.maximum(shadow[window], cv2.GaussianBlur(moved, (0, 0), size * 0.05 + 1))
        shaded = _shade(image, dome, lamp)
        inside = mask.astype(bool)
        scene[window][inside] = shaded[inside]
        occupied[window] |= mask
        placed.append((kind, x0, y0, mask))
    shadow *= 1 - occupied                               # a fruit is not in its own shadow
    scene *= (1 - 0.35 * shadow)[..., None]
    homography = _keystone(rng, width, height)
    blur = rng.uniform(0.5, 1.1)
    light = _light_field(rng, height, width)
    background = _camera(belt * light, homography, rng, blur)
    frame = _camera(scene * light * rng.uniform(0.97, 1.03), homography, rng, blur)
    objects = []
    for kind, x0, y0, mask in placed:
        full = np.zeros((height, width), np.uint8)
        full[y0:y0 + mask.shape[0], x0:x0 + mask.shape[1]] = mask
        seen = cv2.warpPerspective(full, homography, (width, height), flags=cv2.INTER_NEAREST)
        ys, xs = np.nonzero(seen)
        if not len(xs):
            continue
        objects.append({"kind": kind, "box": [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1],
                        "centre": [round(float(xs.mean()), 1), round(float(ys.mean()), 1)], "mask": seen.astype(bool)})
    return background, frame, objects, touch, quality


def _place(rng, mask: np.ndarray, occupied: np.ndarray, touch: bool, placed: list, width: int, height: int):
    """Top-left corner of a free spot (beside an earlier fruit when `touch`), or None."""
    size = mask.shape[0]
    if size + 4 >= min(width, height):
        return None
    grown = cv2.dilate(occupied, np.ones((5, 5), np.uint8))
    for _ in range(200):
        if touch:
            _, px, py, other = placed[int(rng.integers(0, len(placed)))]
            angle = rng.uniform(0, 2 * np.pi)
            reach = (other.shape[0] + size) / 2 * 0.62
            x0 = int(px + other.shape[0] / 2 + reach * np.cos(angle) - size / 2)
            y0 = int(py + other.shape[0] / 2 + reach * np.sin(angle) - size / 2)
        else:
            x0, y0 = int(rng.integers(2, width - size - 2)), int(rng.integers(2, height - size - 2))
        if not (2 <= x0 <= width - size - 2 and 2 <= y0 <= height - size - 2):
            continue
        overlap = (grown[y0:y0 + size, x0:x0 + size] & mask) if not touch else (
            occupied[y0:y0 + size, x0:x0 + size] & mask)
        if not overlap.any():
            return x0, y0
    return None
