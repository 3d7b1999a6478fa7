"""Synthetic top views into a bin of forged workpieces (seed 001's bin-picking setting).

The camera looks straight down into a steel bin from a fixed height, as the paper's robot
does before each pick. Workpieces of four kinds lie at random on the floor and on each
other, rotated, some leaning (foreshortened), partly hidden: `blank` (a round, square or
lying billet), `ring`, `flange` (disc with a raised hub, a bore and bolt holes) and
`bracket` (a bent L- or U-shaped bar). Now and then a gloved `hand` reaches in over the bin
edge; the paper labels body parts so the robot can stop. Parts are dark forged scale with
rounded, shiny edges; a few still glow from the press. The plant is dim and unevenly lit
(one lamp, gradients), and the camera adds graphite dust, blur, sensor noise and JPEG.

Labels are the axis-aligned box of each object's VISIBLE pixels, read from the occlusion
map the renderer keeps (`Scene.owner`). An object of which less than `MIN_VISIBLE` (30%)
is visible is left out of the labels but still drawn: a sliver shows too little of its
shape to be learnt, and a detector should not be taught that it must find one. (Scored
against the same labels, a detection of such a sliver counts as a false positive: the
price of the rule.)
Workpieces and gloves always lie wholly inside the frame, so the visible fraction measures
occlusion only. A hand's box covers the glove up to its cuff; the sleeve behind it, which
crosses the image edge, occludes what lies under it but is never labelled.

A `Style` holds every random range. `STYLES["lab"]` is the training look; `"shifted"`
renders differently on purpose (other bins, harsher and dimmer light, another camera
height and so another object scale, more clutter, more blur, stronger JPEG) to measure
generalisation. Each image draws from its own generator seeded by (seed, index), so any
subset of a dataset renders the same bytes in any order or process.

`write_dataset` also writes style `"tote"`, the held-out renderer of `data/tote_scenes.py`
(written apart from this one and never tuned to: plastic totes, pallets and cartons, bright
machined parts of other shapes, clutter, an oblique camera), labelled by the same rules.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import yaml

from toolchain.artifacts import refuse_foreign, staged_folder
from toolchain.data import tote_scenes
from toolchain.data.yolo_writer import yolo_label_text
from toolchain.data.image_folder import split_counts
from toolchain.data.scene_noise import expose, opencv_normal, value_noise
from toolchain.errors import UserError
from toolchain.parallel import ordered_map

CLASSES = ("blank", "ring", "flange", "bracket", "hand")
WORKPIECES = CLASSES[:4]
MIN_VISIBLE = 0.3              # smallest visible fraction of an object that still gets a label
BACKGROUND, SLEEVE = -1, -2    # `Scene.owner` values of pixels that belong to no labelled object
SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class Style:
    """The random ranges of one family of scenes. Lengths are fractions of the shorter image side."""

    bins: tuple = ("steel", "rusty")
    scale: tuple = (0.92, 1.08)       # object size factor; the paper's camera shoots from one fixed height
    wall: tuple = (0.05, 0.11)        # band of bin wall seen on each side
    off_centre: float = 0.03          # camera offset from the bin centre
    workpieces: tuple = (3, 9)
    hand_chance: float = 0.35
    overlap: float = 0.4              # how far two footprints may run into each other, fraction of their radii
    tilt: tuple = (0.0, 0.3)          # foreshortening of parts that lean on others: 1 - squash
    hot_chance: float = 0.04          # a workpiece still glowing from the press
    light: tuple = (0.5, 0.85)        # overall light level; 1 is a well-lit lab
    gradient: tuple = (0.15, 0.45)    # linear fall-off across the image
    lamp: tuple = (0.25, 0.6)         # strength of the one lamp's pool of light
    blur: tuple = (0.0, 0.9)          # Gaussian sigma, pixels at 256 x 256
    noise: tuple = (2.0, 5.0)         # sensor noise sigma at full light, grey levels
    dust: tuple = (0.0, 0.25)         # graphite dust (release agent) over everything
    jpeg: tuple = (75, 95)


STYLES = {
    "lab": Style(),
    "shifted": Style(
        bins=("painted", "galvanised", "dark"),
        scale=(0.72, 1.3),
        wall=(0.0, 0.16),
        off_centre=0.1,
        workpieces=(4, 9),
        hand_chance=0.45,
        overlap=0.5,
        tilt=(0.0, 0.4),
        hot_chance=0.08,
        light=(0.38, 1.0),
        gradient=(0.3, 0.75),
        lamp=(0.5, 1.0),
        blur=(0.3, 1.5),
        noise=(3.0, 8.0),
        dust=(0.1, 0.5),
        jpeg=(40, 80),
    ),
}


@dataclass
class Part:
    """One solid piece of an object's top view, in object coordinates (pixels, centre at 0, 0)."""

    solids: list               # (k, 2) polygons, filled
    holes: list                # (k, 2) polygons cut out of the solids
    bevel: float               # width of the rounded edge, pixels
    colour: np.ndarray         # BGR albedo at full light
    shine: float               # specular strength


@dataclass
class Body:
    kind: str | None           # class name; None for a sleeve, which is drawn but never labelled
    parts: list
    lift: float = 1.0          # height above what it lies on, as a shadow length factor
    hot: float = 0.0           # glow strength of a part fresh from the press


@dataclass
class Placed:
    """One object of a rendered scene and its label."""

    kind: str
    area: int                  # pixels it covers before anything lies on it
    visible: int               # pixels of it left visible
    box: tuple | None          # (x0, y0, x1, y1) of its visible pixels, pixel edges; None if hidden

    @property
    def labelled(self) -> bool:
        """The drop rule: labelled when at least MIN_VISIBLE of it is visible."""
        return self.area > 0 and self.visible >= MIN_VISIBLE * self.area


@dataclass
class Scene:
    image: np.ndarray          # BGR uint8, after the camera (blur, noise), before JPEG
    owner: np.ndarray          # int16 per pixel: index into `objects`, BACKGROUND or SLEEVE
    objects: list              # Placed, bottom to top
    jpeg_quality: int

    def label_lines(self) -> str:
        """The YOLO label file: `class cx cy w h`, normalised, one line per labelled object."""
        height, width = self.owner.shape
        labelled = [placed for placed in self.objects if placed.labelled]
        boxes = [((x0 + x1) / 2 / width, (y0 + y1) / 2 / height, (x1 - x0) / width, (y1 - y0) / height)
                 for x0, y0, x1, y1 in (placed.box for placed in labelled)]
        return yolo_label_text([CLASSES.index(placed.kind) for placed in labelled], boxes)


# ---- shapes -------------------------------------------------------------------------------

@lru_cache(maxsize=16)
def _unit_circle(points: int) -> np.ndarray:
    t = np.linspace(0, 2 * math.pi, points, endpoint=False)
    circle = np.stack([np.cos(t), np.sin(t)], 1)
    circle.flags.writeable = False
    return circle


def _circle(radius: float, centre=(0.0, 0.0), points: int = 40) -> np.ndarray:
    return _unit_circle(points) * radius + centre


def _rounded_rect(length: float, width: float, radius: float) -> np.ndarray:
    radius = min(radius, length / 2, width / 2)
    quarters = _unit_circle(20)[[0, 1, 2, 3, 4, 5, 5, 6, 7, 8, 9, 10, 10, 11, 12, 13, 14, 15, 15, 16, 17, 18, 19, 0]]
    corners = np.repeat([[length / 2 - radius, width / 2 - radius], [radius - length / 2, width / 2 - radius],
                         [radius - length / 2, radius - width / 2], [length / 2 - radius, radius - width / 2]], 6, 0)
    return quarters * radius + corners


def _bar(p, q, width: float) -> np.ndarray:
    p, q = np.asarray(p, float), np.asarray(q, float)
    along = (q - p) / (np.linalg.norm(q - p) + 1e-9)
    across = np.array([-along[1], along[0]]) * width / 2
    return np.array([p + across, q + across, q - across, p - across])


def _capsule(p, q, width: float) -> np.ndarray:
    p, q = np.asarray(p, float), np.asarray(q, float)
    heading = math.atan2(q[1] - p[1], q[0] - p[0])
    t_q = heading + np.linspace(-math.pi / 2, math.pi / 2, 9)
    t_p = t_q + math.pi
    return np.vstack([q + np.stack([np.cos(t_q), np.sin(t_q)], 1) * width / 2,
                      p + np.stack([np.cos(t_p), np.sin(t_p)], 1) * width / 2])


def _scale_colour(rng, value=(58, 92)) -> np.ndarray:
    """Forged scale: dark grey with a bluish or brownish cast (BGR)."""
    v, tint = rng.uniform(*value), rng.uniform(-1, 1)
    return np.float32([v * (1 + 0.1 * tint), v, v * (1 - 0.1 * tint)])


def _blank(rng, unit: float) -> Body:
    colour, shine = _scale_colour(rng), rng.uniform(0.3, 0.7)
    form = ("round", "square", "lying")[rng.integers(3)]
    if form == "round":                       # a slug standing on its end
        radius = rng.uniform(0.055, 0.09) * unit
        return Body("blank", [Part([_circle(radius)], [], radius * rng.uniform(0.2, 0.35), colour, shine)])
    if form == "square":                      # a square billet on its end
        side = rng.uniform(0.1, 0.15) * unit
        return Body("blank", [Part([_rounded_rect(side, side, side * 0.12)], [], side * 0.18, colour, shine)])
    diameter = rng.uniform(0.065, 0.095) * unit  # a round bar lying on its side: shaded like a cylinder
    length = diameter * rng.uniform(1.5, 2.4)
    return Body("blank", [Part([_rounded_rect(length, diameter, diameter * 0.15)], [], diameter / 2, colour, shine)])


def _ring(rng, unit: float) -> Body:
    outer = rng.uniform(0.085, 0.135) * unit
    inner = outer * rng.uniform(0.5, 0.66)
    bevel = (outer - inner) / 2 * rng.uniform(0.7, 1.0)   # a rounded section, like a rolled ring
    return Body("ring", [Part([_circle(outer, points=48)], [_circle(inner)], bevel, _scale_colour(rng),
                              rng.uniform(0.4, 0.8))])


def _flange(rng, unit: float) -> Body:
    outer = rng.uniform(0.12, 0.18) * unit
    hub = outer * rng.uniform(0.42, 0.55)
    bore = outer * rng.uniform(0.17, 0.24)
    count = (4, 6, 8)[rng.integers(3)]
    pitch = (hub + outer) / 2
    hole = min(outer * rng.uniform(0.07, 0.1), (outer - hub) * 0.32, pitch * math.sin(math.pi / count) * 0.7)
    start = rng.uniform(0, 2 * math.pi)
    bolts = [_circle(hole, (pitch * math.cos(start + 2 * math.pi * k / count),
                            pitch * math.sin(start + 2 * math.pi * k / count)), 16) for k in range(count)]
    disc = Part([_circle(outer, points=56)], [_circle(bore)] + bolts, outer * 0.06, _scale_colour(rng),
                rng.uniform(0.3, 0.7))
    # The hub face is often machined: brighter and shinier than the scale around it.
    machined = rng.random() < 0.5
    hub_colour = _scale_colour(rng, (110, 150) if machined else (70, 100))
    raised = Part([_circle(hub)], [_circle(bore)], hub * 0.25, hub_colour, rng.uniform(0.8, 1.2) if machined else 0.6)
    return Body("flange", [disc, raised])


def _bracket(rng, unit: float) -> Body:
    """A bar bent once (L) or twice (U), with rounded bends and a hole near each end."""
    width = rng.uniform(0.055, 0.08) * unit
    legs = [rng.uniform(0.16, 0.28) * unit, rng.uniform(0.13, 0.26) * unit]
    turns = [rng.uniform(math.radians(75), math.radians(110))]
    if rng.random() < 0.45:
        legs.append(legs[0] * rng.uniform(0.8, 1.1))
        turns.append(turns[0] * rng.uniform(0.95, 1.05))
    heading, path = 0.0, [np.zeros(2)]
    for k, length in enumerate(legs):
        path.append(path[-1] + length * np.array([math.cos(heading), math.sin(heading)]))
        if k < len(turns):
            heading += turns[k]
    path = np.array(path)
    path -= (path.min(0) + path.max(0)) / 2
    solids = [_bar(p, q, width) for p, q in zip(path[:-1], path[1:])]
    solids += [_circle(width / 2, bend, 16) for bend in path[1:-1]]
    ends = [path[0] + (path[1] - path[0]) / np.linalg.norm(path[1] - path[0]) * width * 0.9,
            path[-1] + (path[-2] - path[-1]) / np.linalg.norm(path[-2] - path[-1]) * width * 0.9]
    holes = [_circle(width * 0.22, end, 12) for end in ends]
    return Body("bracket", [Part(solids, holes, width * 0.18, _scale_colour(rng), rng.uniform(0.4, 0.8))])


GLOVES = ((150, 150, 145), (105, 150, 190), (40, 115, 225), (190, 125, 50), (45, 190, 215))   # BGR
SLEEVES = ((85, 55, 35), (70, 70, 70), (45, 45, 50), (60, 75, 60))


def _hand(rng, unit: float) -> tuple[Body, Body]:
    """A gloved hand reaching along +x, wrist at the origin; and the sleeve behind it."""
    palm = rng.uniform(0.1, 0.13) * unit                  # palm length
    span = palm * rng.uniform(0.85, 1.0)                  # palm width
    side = 1 if rng.random() < 0.5 else -1                # left or right hand: which side the thumb is on
    cuff = palm * rng.uniform(0.3, 0.45)
    finger = span / 4.4
    curl = rng.uniform(0.45, 1.0)                          # curled fingers look shorter from above
    solids = [_rounded_rect(cuff + palm * 0.2, span * 1.08, span * 0.2) + [cuff / 2 + palm * 0.05, 0],
              _rounded_rect(palm, span, span * 0.35) + [cuff + palm / 2, 0]]
    spread = rng.uniform(0.0, 0.12)
    for k, length in enumerate((0.7, 0.8, 0.75, 0.6)):
        y = (k - 1.5) * span / 4
        root = np.array([cuff + palm * 0.85, y])
        angle = (k - 1.5) * spread
        tip = root + palm * length * curl * np.array([math.cos(angle), math.sin(angle)])
        solids.append(_capsule(root, tip, finger))
    thumb_root = np.array([cuff + palm * 0.35, side * span * 0.4])
    thumb_angle = side * rng.uniform(0.5, 1.0)
    solids.append(_capsule(thumb_root, thumb_root + palm * 0.55 * np.array([math.cos(thumb_angle),
                                                                            math.sin(thumb_angle)]), finger * 1.15))
    colour = np.float32(GLOVES[rng.integers(len(GLOVES))]) * rng.uniform(0.85, 1.1)
    glove = Body("hand", [Part(solids, [], finger * 0.6, colour, 0.1)], lift=rng.uniform(3.0, 5.0))
    sleeve_colour = np.float32(SLEEVES[rng.integers(len(SLEEVES))]) * rng.uniform(0.85, 1.15)
    sleeve = Body(None, [Part([_bar((palm * 0.2, 0), (-4 * unit, 0), span * 1.3)], [], span * 0.45, sleeve_colour,
                              0.05)], lift=glove.lift)
    return glove, sleeve


SHAPES = {"blank": _blank, "ring": _ring, "flange": _flange, "bracket": _bracket}


def _mapped(body: Body, move) -> Body:
    parts = [dataclasses.replace(p, solids=[move(q) for q in p.solids], holes=[move(q) for q in p.holes])
             for p in body.parts]
    return dataclasses.replace(body, parts=parts)


def _posed(body: Body, angle: float, squash: float, centre) -> Body:
    """The body rotated, foreshortened by `squash` along its own y axis and moved to `centre`."""
    c, s = math.cos(angle), math.sin(angle)
    matrix = (np.array([[c, -s], [s, c]]) @ np.diag([1.0, squash])).T
    return _mapped(body, lambda polygon: polygon @ matrix + centre)


def _extent(body: Body) -> tuple[np.ndarray, np.ndarray]:
    points = np.vstack([q for p in body.parts for q in p.solids])
    return points.min(0), points.max(0)


# ---- the bin --------------------------------------------------------------------------------

@lru_cache(maxsize=4)
def pixel_grid(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Read-only float32 (y, x) pixel coordinates of an image, kept for the next image of its size."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    yy.flags.writeable = xx.flags.writeable = False
    return yy, xx


def _floor(kind: str, rng, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """(BGR colour, per-pixel brightness) of the bin floor and walls before the light."""
    blotch = value_noise(opencv_normal, height, width, 24)
    if rng.random() < 0.5:                     # brushed along x or along y
        streak = value_noise(opencv_normal, height, width, 4, 4 * 12)
    else:
        streak = value_noise(opencv_normal, width, height, 4, 4 * 12).T
    if kind == "steel":
        colour = np.float32([118, 114, 108]) * rng.uniform(0.85, 1.15)
        shade = 1 + 0.06 * blotch + 0.05 * streak
    elif kind == "rusty":
        colour = np.float32([70, 88, 112]) * rng.uniform(0.85, 1.15)
        shade = 1 + 0.14 * blotch + 0.04 * streak
    elif kind == "painted":                    # worn industrial paint
        hue = (60, 100, 20)[rng.integers(3)]
        pixel = np.uint8([[[hue + rng.integers(-6, 7), rng.integers(70, 140), rng.integers(100, 150)]]])
        colour = cv2.cvtColor(pixel, cv2.COLOR_HSV2BGR)[0, 0].astype(np.float32)
        shade = 1 + 0.08 * blotch + 0.03 * streak
    elif kind == "galvanised":                 # bright zinc spangle: flat cells of different grey
        colour = np.float32([150, 150, 146]) * rng.uniform(0.9, 1.1)
        cells = value_noise(opencv_normal, height, width, 10, interpolation=cv2.INTER_NEAREST)
        shade = 1 + 0.07 * cells + 0.03 * blotch
    elif kind == "dark":                       # sooty black steel
        colour = np.float32([74, 72, 70]) * rng.uniform(0.9, 1.2)
        shade = 1 + 0.18 * blotch + 0.05 * streak
    else:
        raise ValueError(f"unknown bin {kind!r}")
    return colour, shade


def _scratches(image: np.ndarray, rng, count: int) -> None:
    height, width = image.shape[:2]
    for _ in range(count):
        start = rng.uniform(0, 1, 2) * (width, height)
        heading, length = rng.uniform(0, 2 * math.pi), rng.uniform(0.05, 0.3) * min(width, height)
        end = start + length * np.array([math.cos(heading), math.sin(heading)])
        gain = rng.uniform(1.1, 1.35)
        colour = tuple(float(v) for v in np.clip(image[int(start[1]), int(start[0])] * gain, 0, 255))
        cv2.line(image, tuple(np.round(start * 16).astype(int)), tuple(np.round(end * 16).astype(int)), colour, 1,
                 cv2.LINE_AA, shift=4)


def _bin(kind: str, rng, style: Style, width: int, height: int) -> tuple[np.ndarray, tuple]:
    """The empty bin: floor in the middle, its four walls as trapezoids out to the image edge."""
    side = min(width, height)
    colour, shade = _floor(kind, rng, height, width)
    shift = rng.uniform(-1, 1, 2) * style.off_centre * side
    left, right, top, bottom = (max(0.0, rng.uniform(*style.wall) * side + d) for d in
                                (shift[0], -shift[0], shift[1], -shift[1]))
    floor = (left, top, width - right, height - bottom)
    outer = np.float32([[0, 0], [width, 0], [width, height], [0, height]])
    inner = np.float32([[left, top], [width - right, top], [width - right, height - bottom], [left, height - bottom]])
    walls = np.ones((height, width), np.float32)
    for k in range(4):
        wall = np.vstack([outer[k], outer[(k + 1) % 4], inner[(k + 1) % 4], inner[k]])
        # The walls slope up towards the camera: each catches the light at its own angle.
        cv2.fillPoly(walls, [np.round(wall * 16).astype(np.int32)], float(rng.uniform(0.55, 1.35)), cv2.LINE_AA,
                     shift=4)
    shade *= walls
    image = cv2.merge([shade * float(c) for c in colour])
    _scratches(image, rng, int(rng.integers(3, 12)))
    seam = tuple(float(v) * 0.55 for v in colour)
    cv2.polylines(image, [np.round(inner * 16).astype(np.int32)], True, seam, 1, cv2.LINE_AA, shift=4)
    for k in range(4):                             # the bin's corner edges
        cv2.line(image, tuple(np.round(outer[k] * 16).astype(int)), tuple(np.round(inner[k] * 16).astype(int)),
                 seam, 1, cv2.LINE_AA, shift=4)
    return image, floor


# ---- drawing ---------------------------------------------------------------------------------

_REACH = 2.5         # sigmas at which a float image's Gaussian blur is cut


def _soften(image: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian-like blur that stays fast for soft shadows.

    8-bit masks take two box filters of the same variance, whose cost does not grow with sigma
    (OpenCV's stack blur would be as fast, but its result changes with the thread count).
    Floats take a Gaussian cut at +-2.5 sigma, plenty, where OpenCV's default is +-4 sigma.
    """
    if image.dtype == np.uint8:
        size = 2 * round((math.sqrt(6 * sigma * sigma + 1) - 1) / 2) + 1
        return cv2.blur(cv2.blur(image, (size, size)), (size, size))
    size = 2 * math.ceil(_REACH * sigma) + 1
    return cv2.GaussianBlur(image, (size, size), sigma)


def _fixed(polygon: np.ndarray, offset) -> np.ndarray:
    return np.round((polygon - offset) * 16).astype(np.int32)


def _coverage(part: Part, offset, shape) -> np.ndarray:
    """uint8 anti-aliased coverage of a part in its region of interest."""
    mask = np.zeros(shape, np.uint8)
    for polygon in part.solids:                 # one call per polygon: overlaps must add up, not cancel
        cv2.fillPoly(mask, [_fixed(polygon, offset)], 255, cv2.LINE_AA, shift=4)
    for polygon in part.holes:
        cv2.fillPoly(mask, [_fixed(polygon, offset)], 0, cv2.LINE_AA, shift=4)
    return mask


def _shade(part: Part, coverage: np.ndarray, light: np.ndarray, texture: np.ndarray) -> np.ndarray:
    """BGR of a part: a rounded edge `bevel` wide, lit by `light`, with a specular highlight."""
    inside = cv2.distanceTransform((coverage >= 128).view(np.uint8), cv2.DIST_L2, 3)
    t = np.minimum(inside * np.float32(1 / max(part.bevel, 1.0)), 1)
    height = np.float32(part.bevel) * (1 - (1 - t) ** 2)
    gx = cv2.Sobel(height, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
    gy = cv2.Sobel(height, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
    norm = cv2.sqrt(gx * gx + gy * gy + 1)
    lx, ly, lz = (float(v) for v in light)
    diffuse = np.maximum((lz - gx * lx - gy * ly) / norm, 0)
    half = light + (0, 0, 1)
    hx, hy, hz = (float(v) for v in half / np.linalg.norm(half))
    spec = np.maximum((hz - gx * hx - gy * hy) / norm, 0)
    spec = cv2.pow(spec, 24) * np.float32(part.shine * 150)
    value = (0.35 + 0.75 * diffuse) * texture
    return cv2.merge([value * float(c) + spec for c in part.colour])


def _draw(image, owner, body: Body, index: int, light_at, texture) -> tuple[int, tuple, np.ndarray]:
    """Composite a posed body over the image; return (its pixel area, region, coverage)."""
    height, width = owner.shape
    low, high = _extent(body)
    centre = (low + high) / 2
    direction = light_at(centre)
    drop = -direction[:2] / max(direction[2], 0.3) * body.lift * 2.5   # shadow offset, pixels
    blur = 1.5 + body.lift
    margin = np.abs(drop) + 3 * blur + 2
    x0, y0 = np.maximum(np.floor(low - margin), 0).astype(int)
    x1, y1 = np.minimum(np.ceil(high + margin), (width, height)).astype(int)
    roi, shape, offset = image[y0:y1, x0:x1], (y1 - y0, x1 - x0), np.array([x0, y0])
    covers = [_coverage(part, offset, shape) for part in body.parts]
    union = covers[0] if len(covers) == 1 else np.maximum.reduce(covers)
    shadow = cv2.warpAffine(union, np.float32([[1, 0, drop[0]], [0, 1, drop[1]]]), shape[::-1])
    shadow = _soften(shadow, blur).astype(np.float32) * np.float32(0.6 / 255)
    roi *= (1 - shadow)[..., None]
    patch = texture[y0:y1, x0:x1]
    for part, cover in zip(body.parts, covers):
        # Shade only the part's own box (plus a pixel of background): the region also holds the shadow.
        points = np.vstack(part.solids) - offset
        (px0, py0), (px1, py1) = np.maximum(np.floor(points.min(0)) - 1, 0).astype(int), \
            np.minimum(np.ceil(points.max(0)) + 2, shape[::-1]).astype(int)
        inner = (slice(py0, py1), slice(px0, px1))
        alpha = cover[inner].astype(np.float32) * np.float32(1 / 255)
        roi[inner] += alpha[..., None] * (_shade(part, cover[inner], direction, patch[inner]) - roi[inner])
    solid = union >= 128
    owner[y0:y1, x0:x1][solid] = index
    return int(np.count_nonzero(solid)), (x0, y0, x1, y1), union


def visible_objects(owner: np.ndarray, kinds: list, areas: list, regions: list | None = None) -> list:
    """Placed objects from the occlusion map: each one's visible pixels and their box.

    `regions` (x0, y0, x1, y1), where given, bound where each object can be: a faster search.
    """
    height, width = owner.shape
    placed = []
    for index, (kind, area) in enumerate(zip(kinds, areas)):
        x0, y0, x1, y1 = regions[index] if regions else (0, 0, width, height)
        ys, xs = np.nonzero(owner[y0:y1, x0:x1] == index)
        box = (x0 + int(xs.min()), y0 + int(ys.min()), x0 + int(xs.max()) + 1, y0 + int(ys.max()) + 1) \
            if len(xs) else None
        placed.append(Placed(kind, int(area), len(xs), box))
    return placed


def _place_workpieces(rng, style: Style, unit: float, floor: tuple, width: int, height: int) -> list:
    bodies, footprints = [], []
    for _ in range(rng.integers(style.workpieces[0], style.workpieces[1] + 1)):
        kind = WORKPIECES[rng.integers(len(WORKPIECES))]
        squash = 1 - rng.uniform(*style.tilt) if rng.random() < 0.5 else 1.0
        body = _posed(SHAPES[kind](rng, unit), rng.uniform(0, 2 * math.pi), squash, (0, 0))
        low, high = _extent(body)
        radius = float(np.max(high - low)) / 2
        for _ in range(30):
            centre = floor[:2] + rng.random(2) * (floor[2] - floor[0], floor[3] - floor[1])
            if (centre + low >= 1).all() and (centre + high <= (width - 1, height - 1)).all() and all(
                    math.dist(centre, c) >= (1 - style.overlap) * (radius + r) for c, r in footprints):
                bodies.append(_mapped(body, lambda polygon: polygon + centre))
                footprints.append((centre, radius))
                break
    return bodies


def _place_hand(rng, unit: float, width: int, height: int) -> list:
    """A glove (whole inside the image) and its sleeve reaching in over one image edge."""
    glove, sleeve = _hand(rng, unit)
    for _ in range(20):
        edge = rng.integers(4)
        inward = (0.0, math.pi / 2, math.pi, -math.pi / 2)[edge] + rng.uniform(-0.6, 0.6)
        depth = rng.uniform(0.02, 0.12) * unit
        along = rng.uniform(0.2, 0.8)
        wrist = [(depth, along * height), (along * width, depth), (width - depth, along * height),
                 (along * width, height - depth)][edge]
        posed = _posed(glove, inward, 1.0, wrist)
        low, high = _extent(posed)
        if (low >= 1).all() and (high <= (width - 1, height - 1)).all():
            return [_posed(sleeve, inward, 1.0, wrist), posed]
    return []


def _lighting(rng, style: Style, width: int, height: int):
    """(per-pixel light level, direction-of-light function, mean level) of one dim, uneven scene."""
    side = max(width, height)
    level = rng.uniform(*style.light)
    heading = rng.uniform(0, 2 * math.pi)
    lamp = np.array([rng.uniform(-0.2, 1.2) * width, rng.uniform(-0.2, 1.2) * height])
    reach = rng.uniform(0.3, 0.7) * side
    strength = rng.uniform(*style.lamp)
    gradient = rng.uniform(*style.gradient)
    # The light varies slowly: work it out on a coarse grid and upscale.
    step = 8
    yy, xx = pixel_grid((height + step - 1) // step + 1, (width + step - 1) // step + 1)
    xx, yy = xx * step, yy * step
    ramp = ((xx - width / 2) * math.cos(heading) + (yy - height / 2) * math.sin(heading)) * np.float32(1 / side)
    pool = np.exp(((xx - lamp[0]) ** 2 + (yy - lamp[1]) ** 2) * np.float32(-0.5 / reach ** 2))
    coarse = np.float32(level) * (1 + np.float32(gradient) * ramp) * (1 - np.float32(strength * 0.5)
                                                                       + np.float32(strength) * pool)
    light = cv2.resize(coarse, (coarse.shape[1] * step, coarse.shape[0] * step), interpolation=cv2.INTER_LINEAR)
    light = light[step // 2: step // 2 + height, step // 2: step // 2 + width]
    lamp_height = rng.uniform(0.6, 1.2) * side

    def light_at(point) -> np.ndarray:
        towards = np.array([lamp[0] - point[0], lamp[1] - point[1], lamp_height])
        return towards / np.linalg.norm(towards)

    return light, light_at, level


def render(rng: np.random.Generator, width: int = 256, height: int = 256, style: Style = STYLES["lab"]) -> Scene:
    """Render one scene of workpieces in a bin (and maybe a hand) with its visible-box labels."""
    # Textures and noise come from OpenCV's generator (3x faster than NumPy's for this); it is
    # per thread and outlives the call, so seed it from this scene's generator first.
    cv2.setRNGSeed(int(rng.integers(2**31)))
    unit = min(width, height) * rng.uniform(*style.scale)
    image, floor = _bin(style.bins[rng.integers(len(style.bins))], rng, style, width, height)
    light, light_at, level = _lighting(rng, style, width, height)
    texture = 1 + 0.15 * value_noise(opencv_normal, height, width, 3)
    bodies = _place_workpieces(rng, style, unit, floor, width, height)
    for body in bodies:
        if rng.random() < style.hot_chance:
            body.hot = rng.uniform(0.35, 0.8)
    if rng.random() < style.hand_chance:
        bodies += _place_hand(rng, unit, width, height)   # above the bin, so over every workpiece

    owner = np.full((height, width), BACKGROUND, np.int16)
    kinds, areas, drawn = [], [], []
    for body in bodies:
        index = SLEEVE if body.kind is None else len(kinds)
        area, region, cover = _draw(image, owner, body, index, light_at, texture)
        if body.kind is not None:
            kinds.append(body.kind)
            areas.append(area)
            drawn.append((body, region, cover))

    image *= light[..., None]
    _glow(image, owner, drawn, texture)
    image = _camera(image, rng, style, level)
    objects = visible_objects(owner, kinds, areas, [region for _, region, _ in drawn])
    return Scene(image, owner, objects, int(rng.integers(style.jpeg[0], style.jpeg[1] + 1)))


def _glow(image: np.ndarray, owner: np.ndarray, drawn: list, texture: np.ndarray) -> None:
    """Hot parts shine rather than reflect, so their glow is added after the light."""
    for index, (body, (x0, y0, x1, y1), cover) in enumerate(drawn):
        if body.hot > 0:
            # Only where the part is seen, and scale flakes stay darker than the steel under them.
            seen = cover.astype(np.float32) * (owner[y0:y1, x0:x1] == index) * np.float32(body.hot / 255) \
                * texture[y0:y1, x0:x1] ** 3
            glow = seen + 0.4 * _soften(seen, 3)
            image[y0:y1, x0:x1] += cv2.merge([glow * 25, glow * 110, glow * 255])


def _camera(image: np.ndarray, rng, style: Style, level: float) -> np.ndarray:
    """Dust on the lens housing, defocus and sensor noise: the 8-bit image before JPEG."""
    height, width = image.shape[:2]
    _dust(image, rng, rng.uniform(*style.dust))
    sigma = rng.uniform(*style.blur) * min(width, height) / 256
    # Sensor noise grows as the light dims (more gain). One field for all three channels:
    # demosaicing and JPEG's chroma subsampling leave little colour noise, and one channel
    # costs a fifth of three.
    noise = np.empty((height, width), np.float32)
    cv2.randn(noise, 0, rng.uniform(*style.noise) / math.sqrt(min(level, 1.0)))
    return expose(image, sigma, noise[..., None], reach=_REACH)     # cut as _soften cuts a float image


def _dust(image: np.ndarray, rng, amount: float) -> None:
    """Graphite release agent: a dark haze in patches and fine dark specks."""
    if amount <= 0:
        return
    height, width = image.shape[:2]
    haze = np.clip(value_noise(opencv_normal, height, width, 40), 0, None) * np.float32(0.35 * amount)
    specks = np.empty((height, width), np.uint8)
    cv2.randu(specks, 0, 256)
    dark = 1 - haze - (specks > 255 - int(12 * amount)).astype(np.float32) * np.float32(0.5)
    image *= dark[..., None]


# ---- the dataset --------------------------------------------------------------------------------

def _render_file(job) -> tuple[bytes, str]:
    index, seed, width, height, style = job
    rng = np.random.default_rng([seed, index])
    if style in tote_scenes.STYLES:
        view = tote_scenes.render(rng, width, height)
        scene = Scene(view.image, view.owner, visible_objects(view.owner, view.kinds, view.areas), view.jpeg_quality)
    else:
        scene = render(rng, width, height, STYLES[style])
    ok, data = cv2.imencode(".jpg", scene.image, [cv2.IMWRITE_JPEG_QUALITY, scene.jpeg_quality])
    return data.tobytes(), scene.label_lines()


def write_dataset(root: Path, count: int, splits, seed: int, width: int, height: int, style: str,
                  workers: int) -> dict:
    """Render `count` scenes into the YOLO layout under `root`; return the dataset card.

    `root/images/<split>/NNNNNN.jpg`, `root/labels/<split>/NNNNNN.txt` and `root/data.yaml`.
    Image NNNNNN is drawn from the generator seeded by (seed, NNNNNN) and images are dealt to
    train, val and test in index order. The folder is written beside its final place and
    moved there when complete.
    """
    if style not in STYLES and style not in tote_scenes.STYLES:
        raise UserError(f"data.scenes.style: {style!r} is not one of {', '.join((*STYLES, *tote_scenes.STYLES))}")
    if count < 1 or width < 64 or height < 64:
        raise UserError(f"data.scenes: need at least 1 image of at least 64 x 64 pixels, not {count} of "
                        f"{width} x {height}")
    counts = split_counts(count, splits)
    root = Path(root)
    refuse_foreign(root)
    jobs = [(i, seed, width, height, style) for i in range(count)]
    files = ordered_map(_render_file, jobs, workers, "render bin scenes")
    card = _card(counts, width, height, style, seed)
    with staged_folder(root) as tmp:
        for split in SPLITS:
            (tmp / "images" / split).mkdir(parents=True)
            (tmp / "labels" / split).mkdir(parents=True)
        names = [name for name, n in counts.items() for _ in range(n)]
        for (index, *_), split, (jpeg, labels) in zip(jobs, names, files):
            (tmp / "images" / split / f"{index:06d}.jpg").write_bytes(jpeg)
            (tmp / "labels" / split / f"{index:06d}.txt").write_text(labels)
        (tmp / "data.yaml").write_text(yaml.safe_dump(card, sort_keys=False, default_flow_style=None))
    return card


def _card(counts: dict, width: int, height: int, style: str, seed: int) -> dict:
    """The data.yaml of a rendered dataset: what Darknet and Ultralytics read, and how it was made."""
    tote = style in tote_scenes.STYLES
    return {
        "dataset": "bin-scenes",
        "what": ("held-out scenes (data/tote_scenes.py): bright machined parts in a plastic tote, on a pallet or "
                 "in a carton, with clutter, seen obliquely, sometimes a bare or gloved hand" if tote else
                 "synthetic top views into a bin of forged workpieces lying at random, dim uneven light, "
                 "sometimes a gloved hand reaching in (seed 001's bin-picking setting)"),
        "labels": f"YOLO boxes (class cx cy w h, normalised) of each object's visible pixels; objects less than "
                  f"{MIN_VISIBLE:.0%} visible are drawn but not labelled; a hand's box ends at the glove's cuff",
        "names": list(CLASSES),
        "nc": len(CLASSES),
        "train": "images/train",
        "val": "images/val",
        "test": "images/test",
        "images": counts,
        "size": [width, height],
        "style": style,
        "seed": seed,
        "generator": {"renderer": "tote_scenes"} if tote else
        {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(STYLES[style]).items()},
    }
