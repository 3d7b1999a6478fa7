"""Synthetic top-view scenes of coloured wooden pieces on a table (seed 000's setting).

Each scene holds one piece of the target colour, whose top face (square, circle, rectangle
or triangle) is the class, and a few distractor pieces of other colours. Pieces are prisms
seen from slightly off-axis, so their darker side faces show; they cast soft shadows. The
light changes from scene to scene (gradients, hot spots of direct light, dim scenes, a
colour cast), and the camera adds blur, sensor noise and JPEG artefacts.

A `Style` holds every random range. `STYLES["lab"]` is the training look; `"shifted"`
renders differently on purpose (other tables, harsher light, more blur and stronger JPEG,
more distractors that may touch, a slight perspective tilt) to measure generalisation.
Each scene draws from its own generator seeded by (seed, class, index), so any subset of
a dataset renders the same bits in any order or process.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

from toolchain.artifacts import refuse_foreign, staged_folder
from toolchain.data.bin_scenes import pixel_grid
from toolchain.data.scene_noise import expose
from toolchain.errors import UserError
from toolchain.parallel import ordered_map

SHAPES = ("square", "circle", "rectangle", "triangle")

# Paint colours as OpenCV HSV centres (H 0-179); red's hue straddles 0.
PAINTS = {
    "red": (178, 205, 205),
    "green": (62, 170, 160),
    "blue": (108, 190, 170),
    "yellow": (26, 200, 215),
    "violet": (138, 140, 150),
    "white": (20, 25, 225),
}


@dataclass(frozen=True)
class Style:
    """The random ranges of one family of scenes."""

    tables: tuple = ("wood", "plain")
    distractor_colours: tuple = ("green", "blue", "yellow")
    size: tuple = (48.0, 88.0)            # equivalent side of the top face, pixels at 320 x 240
    rectangle_aspect: tuple = (1.6, 2.4)
    side_shade: tuple = (0.35, 0.6)       # side-face brightness relative to the top face
    tilt: tuple = (0.08, 0.22)            # visible side depth per unit of piece size
    dim_chance: float = 0.25
    dim: tuple = (0.38, 0.6)
    bright: tuple = (0.8, 1.1)
    gradient: tuple = (0.0, 0.35)
    hot_spot_chance: float = 0.4
    hot_spot: tuple = (0.15, 0.45)
    warmth: float = 0.07                  # colour temperature: red gain 1 + t, blue 1 - t, t up to this
    blur: tuple = (0.0, 1.2)              # Gaussian sigma, pixels
    noise: tuple = (1.0, 5.0)             # sensor noise sigma at full light, grey levels
    jpeg: tuple = (70, 95)
    perspective: float = 0.02             # corner jitter as a fraction of the image size (a hand-held camera is never square-on)
    touching: bool = False                # distractors may touch the target piece


STYLES = {
    "lab": Style(),
    "shifted": Style(
        tables=("dark", "mat", "cloth", "wood"),
        distractor_colours=("green", "blue", "yellow", "violet", "white"),
        size=(42.0, 96.0),
        side_shade=(0.3, 0.6),
        tilt=(0.1, 0.28),
        dim_chance=0.4,
        dim=(0.32, 0.55),
        gradient=(0.1, 0.5),
        hot_spot_chance=0.6,
        hot_spot=(0.2, 0.5),
        warmth=0.1,
        blur=(0.4, 1.8),
        noise=(2.0, 7.0),
        jpeg=(35, 75),
        perspective=0.05,
        touching=True,
    ),
}


@dataclass
class Piece:
    shape: str
    paint: str
    centre: tuple
    size: float
    angle: float
    aspect: float = 1.0
    top: np.ndarray = field(default=None, repr=False)   # (k, 2) float polygon of the top face


@dataclass
class Scene:
    image: np.ndarray         # BGR uint8, after the camera (blur, noise), before JPEG
    target_mask: np.ndarray   # bool, the target piece's visible top face
    jpeg_quality: int


def top_face(shape: str, centre, size: float, angle: float, aspect: float) -> np.ndarray:
    """Polygon of a top face; `size` is the side of a square of the same area."""
    if shape == "square":
        half = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * size / 2
    elif shape == "rectangle":
        short = size / math.sqrt(aspect)
        half = np.array([[-aspect, -1], [aspect, -1], [aspect, 1], [-aspect, 1]]) * short / 2
    elif shape == "circle":
        radius = size / math.sqrt(math.pi)
        t = np.linspace(0, 2 * math.pi, 96, endpoint=False)
        half = np.stack([np.cos(t), np.sin(t)], 1) * radius
    elif shape == "triangle":
        side = size * math.sqrt(4 / math.sqrt(3))          # equilateral of the same area
        t = np.array([90, 210, 330]) * math.pi / 180
        half = np.stack([np.cos(t), -np.sin(t)], 1) * side / math.sqrt(3)
        half[:, 1] -= half[:, 1].mean()
    else:
        raise ValueError(f"unknown shape {shape!r}")
    c, s = math.cos(angle), math.sin(angle)
    return half @ np.array([[c, s], [-s, c]]) + np.asarray(centre, float)


def _hsv_to_bgr(h, s, v) -> np.ndarray:
    pixel = np.uint8([[[int(round(h)) % 180, int(np.clip(round(s), 0, 255)), int(np.clip(round(v), 0, 255))]]])
    return cv2.cvtColor(pixel, cv2.COLOR_HSV2BGR)[0, 0].astype(np.float32)


def _paint_bgr(paint: str, rng) -> np.ndarray:
    h, s, v = PAINTS[paint]
    return _hsv_to_bgr(h + rng.uniform(-3, 3), s + rng.uniform(-25, 25), v + rng.uniform(-20, 20))


def _table(kind: str, height: int, width: int, rng) -> np.ndarray:
    yy, xx = pixel_grid(height, width)
    theta = rng.uniform(0, math.pi)
    u = xx * math.cos(theta) + yy * math.sin(theta)
    v = -xx * math.sin(theta) + yy * math.cos(theta)
    if kind == "wood":
        base = _hsv_to_bgr(rng.uniform(16, 24), rng.uniform(55, 95), rng.uniform(150, 205))
        shade = 1 + 0.07 * np.sin(u * rng.uniform(0.15, 0.4) + 3 * np.sin(v * rng.uniform(0.01, 0.03)))
    elif kind == "plain":
        base = _hsv_to_bgr(rng.uniform(0, 179), rng.uniform(0, 30), rng.uniform(120, 215))
        shade = 1 + 0.03 * np.sin(u * 0.02 + rng.uniform(0, 6))
    elif kind == "dark":                       # brushed metal
        base = _hsv_to_bgr(rng.uniform(90, 120), rng.uniform(5, 30), rng.uniform(60, 110))
        shade = 1 + 0.08 * np.sin(v * rng.uniform(1.0, 2.0)) * np.sin(u * 0.05)
    elif kind == "mat":                        # green cutting mat with a grid
        base = _hsv_to_bgr(rng.uniform(60, 80), rng.uniform(90, 150), rng.uniform(80, 130))
        pitch = rng.uniform(18, 30)
        shade = np.where(((xx % pitch) < 1.2) | ((yy % pitch) < 1.2), 1.6, 1.0)
    elif kind == "cloth":                      # woven blue or grey cloth
        blue = rng.random() < 0.5
        base = _hsv_to_bgr(105 + rng.uniform(-5, 5), rng.uniform(40, 90) if blue else rng.uniform(0, 20),
                           rng.uniform(110, 190))
        shade = 1 + 0.06 * np.sin(xx * 1.7) * np.sin(yy * 1.7)
    else:
        raise ValueError(f"unknown table {kind!r}")
    return cv2.merge([shade.astype(np.float32) * float(c) for c in base])


def _fill(canvas: np.ndarray, polygon: np.ndarray, colour) -> None:
    cv2.fillPoly(canvas, [np.round(polygon * 16).astype(np.int32)], colour, cv2.LINE_AA, shift=4)


def _coverage(polygon: np.ndarray, height: int, width: int) -> np.ndarray:
    mask = np.zeros((height, width), np.float32)
    _fill(mask, polygon, 1.0)
    return mask


def _box(points: np.ndarray, pad: int, width: int, height: int) -> tuple[int, int, int, int]:
    (x0, y0), (x1, y1) = np.floor(points.min(0)) - pad, np.ceil(points.max(0)) + pad
    return max(int(x0), 0), max(int(y0), 0), min(int(x1), width), min(int(y1), height)


def _place(rng, style: Style, shape: str, paint: str, width: int, height: int, scale: float,
           others: list[Piece]) -> Piece | None:
    for _ in range(40):
        size = rng.uniform(*style.size) * scale
        aspect = rng.uniform(*style.rectangle_aspect) if shape == "rectangle" else 1.0
        reach = size * math.sqrt(aspect) * 0.8 + 6
        if 2 * reach >= min(width, height):
            continue
        centre = (rng.uniform(reach, width - reach), rng.uniform(reach, height - reach))
        piece = Piece(shape, paint, centre, size, rng.uniform(0, 2 * math.pi), aspect)
        gap = -0.25 if style.touching else 0.15
        if all(math.dist(centre, o.centre) > (size * math.sqrt(aspect) + o.size * math.sqrt(o.aspect)) * (0.75 + gap)
               for o in others):
            piece.top = top_face(shape, centre, size, piece.angle, aspect)
            return piece
    return None


def render(shape: str, rng: np.random.Generator, width: int = 320, height: int = 240,
           target: str = "red", distractors: tuple = (1, 4), style: Style = STYLES["lab"]) -> Scene:
    """Render one scene whose target-coloured piece has the given top-face shape.

    A scene whose target ends up touching the image border (the perspective tilt can push
    it out) is drawn again from the same generator, so its label stays true.
    """
    for _ in range(20):
        scene = _render_once(shape, rng, width, height, target, distractors, style)
        edge = scene.target_mask
        if not (edge[0].any() or edge[-1].any() or edge[:, 0].any() or edge[:, -1].any()):
            return scene
    raise ValueError(f"could not keep a {shape} inside a {width}x{height} scene")


def _render_once(shape, rng, width, height, target, distractors, style) -> Scene:
    scale = min(width / 320, height / 240)
    image = _table(rng.choice(style.tables), height, width, rng)
    target_piece = _place(rng, style, shape, target, width, height, scale, [])
    if target_piece is None:
        raise ValueError(f"a {shape} does not fit in {width}x{height}")
    pieces = [target_piece]
    colours = [c for c in style.distractor_colours if c != target]
    for _ in range(rng.integers(distractors[0], distractors[1] + 1)):
        piece = _place(rng, style, rng.choice(SHAPES), rng.choice(colours), width, height, scale, pieces)
        if piece is not None:
            pieces.append(piece)

    # Light from above and a little aside: shadows fall one way, side faces show the other.
    light = rng.uniform(0, 2 * math.pi)
    view = np.array([width / 2, height / 2]) + rng.normal(0, 0.15, 2) * (width, height)
    target_top = np.zeros((height, width), bool)
    for piece in pieces[1:] + pieces[:1]:        # the target last: distractors never cover it
        depth = rng.uniform(*style.tilt) * piece.size
        away = np.asarray(piece.centre) - view
        base = piece.top + away / (np.linalg.norm(away) + 1e-6) * depth * (0.4 + np.linalg.norm(away) / width)
        shadow = piece.top + np.array([math.cos(light), math.sin(light)]) * depth * 1.2
        # Work inside the piece's bounding box: whole-image passes per piece are slow.
        x0, y0, x1, y1 = _box(np.vstack([piece.top, base, shadow]), 10, width, height)
        roi, offset = image[y0:y1, x0:x1], np.array([x0, y0])
        cast_shadow = cv2.convexHull(np.vstack([piece.top, shadow]).astype(np.float32))[:, 0] - offset
        shade = cv2.GaussianBlur(_coverage(cast_shadow, y1 - y0, x1 - x0), (0, 0), 3)
        roi *= (1 - 0.35 * shade)[..., None]
        colour = _paint_bgr(piece.paint, rng)
        sides = cv2.convexHull(np.vstack([piece.top, base]).astype(np.float32))[:, 0] - offset
        _fill(roi, sides, tuple(float(c) for c in colour * rng.uniform(*style.side_shade)))
        top = _coverage(piece.top - offset, y1 - y0, x1 - x0)
        grain = 1 + 0.04 * np.sin(np.arange(x0, x1, dtype=np.float32) * rng.uniform(0.2, 0.5) + rng.uniform(0, 6))
        roi += top[..., None] * (grain[None, :, None] * colour[None, None, :] - roi)
        if piece is target_piece:
            target_top[y0:y1, x0:x1] = top > 0.5

    yy, xx = pixel_grid(height, width)
    level = rng.uniform(*style.dim) if rng.random() < style.dim_chance else rng.uniform(*style.bright)
    g_angle = rng.uniform(0, 2 * math.pi)
    ramp = ((xx - width / 2) * math.cos(g_angle) + (yy - height / 2) * math.sin(g_angle)) / max(width, height)
    lighting = np.float32(level) * (1 + np.float32(rng.uniform(*style.gradient) * 2) * ramp)
    # Light sources differ along the warm-cool axis, with a slight green-magenta tint.
    warm = rng.uniform(-style.warmth, style.warmth)
    gains = (1 - warm, 1 + rng.uniform(-0.25, 0.25) * style.warmth, 1 + warm)     # B, G, R
    image = cv2.multiply(image, cv2.merge([lighting * np.float32(g) for g in gains]))
    if rng.random() < style.hot_spot_chance:
        cx, cy = rng.uniform(0, width), rng.uniform(0, height)
        radius = rng.uniform(0.1, 0.3) * width
        spot = np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / np.float32(2 * radius ** 2))
        image += (np.float32(rng.uniform(*style.hot_spot) * 255) * spot)[..., None]

    if style.perspective > 0:
        src = np.float32([[0, 0], [width, 0], [width, height], [0, height]])
        dst = src + rng.uniform(-1, 1, (4, 2)).astype(np.float32) * style.perspective * np.float32([width, height])
        warp = cv2.getPerspectiveTransform(src, dst)
        image = cv2.warpPerspective(image, warp, (width, height), borderMode=cv2.BORDER_REFLECT)
        target_top = cv2.warpPerspective(target_top.astype(np.uint8), warp, (width, height)) > 0

    blur = rng.uniform(*style.blur)
    # Sensor noise grows as the light dims (more gain).
    sigma = rng.uniform(*style.noise) / math.sqrt(min(level, 1.0))
    noise = np.empty_like(image)
    cv2.setRNGSeed(int(rng.integers(2**31)))     # OpenCV's generator is 3x faster than NumPy's here
    cv2.randn(noise, (0, 0, 0), (sigma,) * 3)
    image = expose(image, blur, noise)
    return Scene(image, target_top, int(rng.integers(style.jpeg[0], style.jpeg[1] + 1)))


def _render_file(job) -> bytes:
    label, index, shape, seed, width, height, target, distractors, style = job
    scene = render(shape, np.random.default_rng([seed, label, index]), width, height, target, distractors, STYLES[style])
    ok, data = cv2.imencode(".jpg", scene.image, [cv2.IMWRITE_JPEG_QUALITY, scene.jpeg_quality])
    return data.tobytes()


def write_dataset(root: Path, classes: list[str], per_class: int, seed: int, width: int, height: int,
                  target: str, distractors: tuple, style: str, workers: int) -> dict:
    """Render `per_class` scenes of each class into `root/<class>/`; return a summary card.

    The folder is written beside its final place and moved there when complete.
    """
    unknown = [c for c in classes if c not in SHAPES]
    if unknown:
        raise UserError(f"data.classes: the scene generator renders {', '.join(SHAPES)}, not {', '.join(unknown)}; "
                        f"set data.path to a folder of your own images for other classes")
    root = Path(root)
    refuse_foreign(root)
    jobs = [(label, i, shape, seed, width, height, target, tuple(distractors), style)
            for label, shape in enumerate(classes) for i in range(per_class)]
    files = ordered_map(_render_file, jobs, workers, "render scenes")
    card = {
        "dataset": "wooden-pieces",
        "what": "synthetic top views of coloured wooden pieces; the class is the top face of the one piece of the target colour",
        "layout": "one folder of JPEG images per class",
        "classes": list(classes),
        "images_per_class": per_class,
        "size": [width, height],
        "target_colour": target,
        "distractors": list(distractors),
        "style": style,
        "seed": seed,
    }
    with staged_folder(root) as tmp:
        for (label, i, *_), data in zip(jobs, files):
            path = tmp / classes[label] / f"{classes[label]}_{i:05d}.jpg"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
        (tmp / "card.yaml").write_text(yaml.safe_dump(card, sort_keys=False))
    return card
