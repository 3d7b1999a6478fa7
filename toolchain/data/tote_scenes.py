"""A second, independent renderer of bin-picking detection scenes (style "tote").

Held out: written apart from `bin_scenes` (none of its drawing code was read or is shared) and
used only to report how a detector trained on `bin_scenes` ("lab", "shifted") carries to a look
it never saw, and how well a detector trains on this look. Only the five class names and what
they stand for are shared. What a scene holds:

* Surface, one per image: a plastic tote (blue, grey, black or green) with a ribbed floor and its
  walls and rim showing near the edges; a wooden pallet (planks of one wood, each its own tone,
  with grain, knots and dark gaps); or a corrugated cardboard box with a taped seam, its walls
  showing like the tote's.
* Workpieces, 3-10 per image, in machined bright metals (bright steel, aluminium, brass, blued
  steel, clear or yellow zinc plating) with drawn or turned marks. Each is a height field lit by
  one or two directional lights (ambient + Lambert + Blinn-Phong highlight + a banded reflection
  of the room on polished metal) and casts a hard-ish shadow offset away from each light by its
  height. Longer side 12-35 % of the shorter image side.
  - blank: hexagonal, octagonal or round bar stock lying on its side (faceted or cylindrical
    shading across it, chamfered ends), or a hexagonal/octagonal offcut standing on end;
  - ring: flat washer or bearing race (with a raceway groove) with chamfered edges, or a split
    lock washer with a gap and a twist;
  - flange: square plate with rounded corners, four corner holes, a central bore and a raised
    spigot round it;
  - bracket: a flat straight, T- or Z-shaped bar with 2-4 holes;
  - hand (about 30 % of images, 30-50 % of the shorter side): a bare hand (skin tones) or a
    nitrile glove (purple, black, blue), palm and five spread finger capsules, its forearm and
    sleeve reaching in from an image edge. The label covers the hand up to the wrist; the arm
    is drawn but never labelled.
* Clutter, never labelled (owner -2): bolts and screws lying on their side, a cable, paper tags
  with text-like lines or a barcode, pieces of tape (some see-through), oil stains.
* Light: an LED tint (cool or warm), an overall level of 0.6-1.3, vignetting.
* Camera: an oblique view (a homography whose frame corners are jittered by 4-12 % of the side)
  at any yaw, applied to the whole rendered world; a short linear motion blur; read and shot
  noise; a JPEG quality of 55-92 for the caller to encode with.

Every labelled object lies wholly inside the frame; `owner` is warped with the image by the same
homography (nearest neighbour), and `areas` count each object's whole footprint warped alike.

What each object is, its shape and finish, is `tote_parts`; this module lays out the world, places,
lights, shades and paints those objects in it, and photographs it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from toolchain.data import tote_parts as parts

STYLES = ("tote",)
CLASSES = ("blank", "ring", "flange", "bracket", "hand")
UNLABELLED = -2
BACKGROUND = -1
HAND_CHANCE = 0.3


@dataclass
class ToteView:
    image: np.ndarray      # BGR uint8 (height, width, 3), after the camera, before JPEG
    owner: np.ndarray      # int16 (height, width): index into kinds, -1 background, -2 unlabelled things
    kinds: list            # class name of each labelled object, bottom to top
    areas: list            # each labelled object's whole footprint in image pixels (int)
    jpeg_quality: int


@dataclass(frozen=True)
class Camera:
    to_image: np.ndarray   # 3x3 homography, world canvas pixel -> image pixel
    to_world: np.ndarray   # its inverse
    size: tuple            # world canvas (width, height): just covers what the image sees


@dataclass(frozen=True)
class Lights:
    directions: np.ndarray  # (k, 3) unit vectors towards each lamp
    strengths: np.ndarray   # (k,)
    ambient: float
    eye: np.ndarray         # camera position in world pixels, for the highlights
    bands: tuple            # (x frequency, y frequency, phase) of the room seen in polished metal
    darkness: float         # how much of a lamp's light a shadow takes away

    @property
    def flat(self) -> float:
        """Brightness of an upward-facing surface, so a flat floor keeps its albedo."""
        return self.ambient + float(np.sum(self.strengths * self.directions[:, 2]))


@dataclass
class Piece:
    x0: int
    y0: int
    sd: np.ndarray
    height: np.ndarray
    shade: object
    lift: float = 0.0


@dataclass
class World:
    colour: np.ndarray      # float32 (h, w, 3) BGR
    owner: np.ndarray       # int16 (h, w)
    lights: Lights
    kinds: list = field(default_factory=list)
    footprints: list = field(default_factory=list)  # (mask, x0, y0) of each labelled object, uncovered


# ---------------------------------------------------------------- camera

def map_points(matrix: np.ndarray, points) -> np.ndarray:
    """Points (n, 2) through a 3x3 homography."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    m = np.asarray(matrix, dtype=np.float64)
    return (points @ m[:2, :2].T + m[:2, 2]) / (points @ m[2, :2] + m[2, 2])[:, None]


def _homography(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    rows, values = [], []
    for (x, y), (u, v) in zip(source, target):
        rows += [[x, y, 1, 0, 0, 0, -u * x, -u * y], [0, 0, 0, x, y, 1, -v * x, -v * y]]
        values += [u, v]
    return np.append(np.linalg.solve(np.array(rows), np.array(values)), 1.0).reshape(3, 3)


def _frame(width: int, height: int) -> np.ndarray:
    """The image's outer corners (pixel centres are integers)."""
    return np.array([[-0.5, -0.5], [width - 0.5, -0.5], [width - 0.5, height - 0.5], [-0.5, height - 0.5]])


def _shift(dx: float, dy: float) -> np.ndarray:
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def camera_matrix(width: int, height: int, yaw: float, offsets, margin: int = 2) -> Camera:
    """The camera for frame-corner `offsets` (4, 2) in pixels and a `yaw` in radians.

    Image to world: the frame's corners go to the jittered corners (the keystone), then turn by
    `yaw` about the frame centre, then shift so the world canvas starts `margin` pixels before
    what the image sees. With no offsets, no yaw and no margin it is the identity."""
    frame = _frame(width, height)
    keystone = _homography(frame, frame + np.asarray(offsets, dtype=np.float64))
    c, s = math.cos(yaw), math.sin(yaw)
    cx, cy = (width - 1) / 2, (height - 1) / 2
    turn = _shift(cx, cy) @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ _shift(-cx, -cy)
    to_world = turn @ keystone
    seen = map_points(to_world, frame)
    # whole pixels, not fooled by rounding error when a corner falls exactly on a pixel edge
    low = np.floor(seen.min(0) + 0.5 + 1e-9) - margin
    size = np.ceil(seen.max(0) + 0.5 - low - 1e-9) + margin
    to_world = _shift(-low[0], -low[1]) @ to_world
    return Camera(np.linalg.inv(to_world), to_world, (int(size[0]), int(size[1])))


def _random_camera(rng, width: int, height: int) -> Camera:
    reach = rng.uniform(0.04, 0.12, 4)
    heading = rng.uniform(0, 2 * math.pi, 4)
    offsets = np.c_[reach * np.cos(heading) * width, reach * np.sin(heading) * height]
    return camera_matrix(width, height, rng.uniform(0, 2 * math.pi), offsets)


def _scale_at(camera: Camera, point) -> float:
    """Image pixels per world pixel near `point`: the root of the homography's Jacobian there."""
    m = camera.to_image
    w = m[2, 0] * point[0] + m[2, 1] * point[1] + m[2, 2]
    return math.sqrt(abs(np.linalg.det(m) / w ** 3))


def _world_point(camera: Camera, x: float, y: float) -> np.ndarray:
    return map_points(camera.to_world, [[x, y]])[0]


def _photograph(world: World, camera: Camera, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """The world as the image sees it; owner by nearest neighbour so boxes match the pixels."""
    image = cv2.warpPerspective(world.colour, camera.to_world, (width, height),
                                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
    owner = cv2.warpPerspective(world.owner, camera.to_world, (width, height),
                                flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=BACKGROUND)
    return image, owner


def _image_areas(world: World, camera: Camera, width: int, height: int) -> list:
    """Each labelled footprint warped like owner, so visible <= area up to rounding."""
    areas = []
    for mask, x0, y0 in world.footprints:
        h, w = mask.shape
        seen = map_points(camera.to_image, _frame(w, h) + (x0, y0))
        bx0, by0 = (max(0, int(math.floor(v))) for v in seen.min(0))
        bx1, by1 = min(width, int(math.ceil(seen[:, 0].max())) + 1), min(height, int(math.ceil(seen[:, 1].max())) + 1)
        if bx1 <= bx0 or by1 <= by0:
            areas.append(0)
            continue
        back = _shift(-x0, -y0) @ camera.to_world @ _shift(bx0, by0)
        warped = cv2.warpPerspective(mask.view(np.uint8), back, (bx1 - bx0, by1 - by0),
                                     flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP, borderValue=0)
        areas.append(int(cv2.countNonZero(warped)))
    return areas


# ---------------------------------------------------------------- light

def _tinted(value: np.ndarray, bgr) -> np.ndarray:
    """A (h, w) field times a colour, as (h, w, 3); cv2.merge is far quicker than numpy's outer."""
    value = np.asarray(value, np.float32)
    return cv2.merge([value * np.float32(c) for c in bgr])


def _random_lights(rng, camera: Camera, width: int, height: int) -> Lights:
    count = 1 if rng.random() < 0.5 else 2
    azimuth = rng.uniform(0, 2 * math.pi) + np.array([0.0, rng.uniform(0.6, 1.4) * math.pi])[:count]
    elevation = np.array([rng.uniform(0.7, 1.3), rng.uniform(0.8, 1.4)])[:count]
    directions = np.c_[np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)]
    strengths = np.array([1.0, rng.uniform(0.25, 0.6)])[:count]
    centre = _world_point(camera, (width - 1) / 2, (height - 1) / 2)
    eye = np.array([centre[0], centre[1], 1.6 * max(width, height)])
    bands = (rng.uniform(2, 6) * rng.choice([-1, 1]), rng.uniform(2, 6) * rng.choice([-1, 1]),
             rng.uniform(0, 2 * math.pi))
    return Lights(directions, strengths, rng.uniform(0.25, 0.42), eye, bands, rng.uniform(0.7, 0.9))


def _lobe(cosine: np.ndarray, shininess: float) -> np.ndarray:
    """cosine ** shininess, the exponent rounded to a power of two: squaring is far quicker than pow."""
    for _ in range(max(1, round(math.log2(shininess)))):
        cosine = cosine * cosine
    return cosine


def _shade(piece: Piece, finish: parts.Finish, lights: Lights) -> np.ndarray:
    """Colour of a height field: Lambert per lamp plus a Blinn-Phong highlight seen from the camera."""
    h, w = piece.height.shape
    # the way to the eye as (x, y, 1) per column and row: near enough unit for a camera this high
    vx = (lights.eye[0] - np.arange(piece.x0, piece.x0 + w, dtype=np.float32))[None, :] / np.float32(lights.eye[2])
    vy = (lights.eye[1] - np.arange(piece.y0, piece.y0 + h, dtype=np.float32))[:, None] / np.float32(lights.eye[2])
    flat = not piece.height.any()
    if flat:
        nx = ny = np.float32(0.0)
        nz = np.float32(1.0)
    else:
        gx = cv2.Sobel(piece.height, cv2.CV_32F, 1, 0, ksize=1, scale=0.5, borderType=cv2.BORDER_REPLICATE)
        gy = cv2.Sobel(piece.height, cv2.CV_32F, 0, 1, ksize=1, scale=0.5, borderType=cv2.BORDER_REPLICATE)
        nz = 1.0 / np.sqrt(1.0 + gx * gx + gy * gy)
        nx, ny = -gx * nz, -gy * nz
    diffuse = np.float32(lights.ambient)
    highlight = np.float32(0.0)
    for (lx, ly, lz), strength in zip(lights.directions.astype(np.float32), lights.strengths.astype(np.float32)):
        diffuse = diffuse + strength * np.maximum(nx * lx + ny * ly + nz * lz, 0)
        hx, hy, hz = vx + lx, vy + ly, np.float32(1.0) + lz
        facing = (nx * hx + ny * hy + nz * hz) / np.sqrt(hx * hx + hy * hy + hz * hz)
        highlight = highlight + strength * _lobe(np.maximum(facing, 0), finish.shininess)
    value = (diffuse * np.float32(1.0 / lights.flat)) * piece.shade
    if finish.mirror and not flat:
        fx, fy, phase = lights.bands
        value = value + (finish.mirror * 0.5) * (1.0 + np.cos(fx * nx + fy * ny + phase))
    diffused = _tinted(np.broadcast_to(value, (h, w)), finish.albedo)
    return diffused + _tinted(np.broadcast_to(highlight, (h, w)), finish.specular)


def _cast_shadows(world: World, piece: Piece, alpha: np.ndarray) -> None:
    """Darken what lies below, the silhouette moved away from each lamp by the object's height."""
    top = float(piece.height.max()) + piece.lift
    if top < 1.5:
        return
    soft = cv2.blur(alpha, (3, 3))
    lights = world.lights
    ch, cw = world.owner.shape
    h, w = alpha.shape
    for (lx, ly, lz), strength in zip(lights.directions, lights.strengths):
        across = math.hypot(lx, ly)
        reach = top * across / lz
        dx, dy = int(round(-lx / across * reach)), int(round(-ly / across * reach))
        x0, y0 = piece.x0 + dx, piece.y0 + dy
        ax0, ay0, ax1, ay1 = max(x0, 0), max(y0, 0), min(x0 + w, cw), min(y0 + h, ch)
        if ax1 <= ax0 or ay1 <= ay0:
            continue
        cut = soft[ay0 - y0:ay1 - y0, ax0 - x0:ax1 - x0]
        loss = lights.darkness * strength * lz / lights.flat
        keep = 1.0 - np.float32(loss) * cut
        world.colour[ay0:ay1, ax0:ax1] *= cv2.merge([keep, keep, keep])


# ---------------------------------------------------------------- painting

def _world_box(shape: parts.Shape, centre, angle: float) -> tuple:
    """Axis-aligned world box of the turned extent, one pixel wider all round for rounding."""
    u0, u1, v0, v1 = shape.extent
    c, s = math.cos(angle), math.sin(angle)
    xs = [centre[0] + u * c - v * s for u in (u0, u1) for v in (v0, v1)]
    ys = [centre[1] + u * s + v * c for u in (u0, u1) for v in (v0, v1)]
    return min(xs) - 1, min(ys) - 1, max(xs) + 1, max(ys) + 1


def _sample(shape: parts.Shape, centre, angle: float, canvas: tuple) -> Piece | None:
    x_lo, y_lo, x_hi, y_hi = _world_box(shape, centre, angle)
    x0, y0 = max(int(math.floor(x_lo)), 0), max(int(math.floor(y_lo)), 0)
    x1, y1 = min(int(math.ceil(x_hi)) + 1, canvas[1]), min(int(math.ceil(y_hi)) + 1, canvas[0])
    if x1 <= x0 or y1 <= y0:
        return None
    xs = (np.arange(x0, x1, dtype=np.float32) - np.float32(centre[0]))[None, :]
    ys = (np.arange(y0, y1, dtype=np.float32) - np.float32(centre[1]))[:, None]
    c, s = np.float32(math.cos(angle)), np.float32(math.sin(angle))
    sd, height, shade = shape.draw(xs * c + ys * s, ys * c - xs * s)
    # a turned box holds much empty corner: keep only what the shape touches
    touched = sd < 0.5
    rows, cols = np.flatnonzero(touched.any(1)), np.flatnonzero(touched.any(0))
    if rows.size == 0:
        return None
    cut = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
    height = np.broadcast_to(height, sd.shape)[cut]
    shade = shade[cut] if np.ndim(shade) == 2 else shade
    return Piece(x0 + int(cols[0]), y0 + int(rows[0]), np.ascontiguousarray(sd[cut], np.float32),
                 np.ascontiguousarray(height, np.float32), shade, shape.lift)


def _lay(world: World, piece: Piece, finish: parts.Finish, owner: int) -> np.ndarray:
    """Composite a piece over the world (anti-aliased) and claim its pixels; returns its mask."""
    h, w = piece.sd.shape
    region = (slice(piece.y0, piece.y0 + h), slice(piece.x0, piece.x0 + w))
    alpha = np.clip(0.5 - piece.sd, 0.0, 1.0) * np.float32(finish.opacity)
    _cast_shadows(world, piece, alpha)
    canvas = world.colour[region]
    cv2.blendLinear(_shade(piece, finish, world.lights), canvas, alpha, 1.0 - alpha, dst=canvas)
    mask = piece.sd < 0
    world.owner[region][mask] = owner
    return mask


def _paint(world: World, shape: parts.Shape, centre, angle: float, kind: str | None = None) -> Piece | None:
    """Draw a shape; `kind` labels it (its index is its place in world.kinds), None leaves it -2."""
    piece = _sample(shape, centre, angle, world.owner.shape)
    if piece is None:
        return None
    owner = UNLABELLED if kind is None else len(world.kinds)
    mask = _lay(world, piece, shape.finish, owner)
    if kind is not None:
        world.kinds.append(kind)
        world.footprints.append((mask, piece.x0, piece.y0))
    return piece


def _empty_world(camera: Camera, lights: Lights, grey: float = 0.5) -> World:
    w, h = camera.size
    return World(np.full((h, w, 3), grey, np.float32), np.full((h, w), BACKGROUND, np.int16), lights)


# ---------------------------------------------------------------- the cable
# clutter like tote_parts' bolts and tags, but rasterised straight into the world from its centre
# line rather than drawn as a Shape, so it needs the world and the camera and lives here

def _cable(rng, world: World, camera: Camera, width: int, height: int) -> None:
    """A thick rubber cable along a random cubic curve, drawn by its distance to the centre line."""
    short = min(width, height)
    radius = max(2.0, short * rng.uniform(0.012, 0.03))
    start = _world_point(camera, rng.uniform(0, width), rng.uniform(0, height))
    heading, step = rng.uniform(0, 2 * math.pi), short * rng.uniform(0.5, 1.2) / 3
    controls = [start]
    for _ in range(3):
        heading += rng.uniform(-1.0, 1.0)
        controls.append(controls[-1] + step * np.array([math.cos(heading), math.sin(heading)]))
    t = np.linspace(0, 1, 40)[:, None]
    p0, p1, p2, p3 = controls
    line = (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t * t * p2 + t ** 3 * p3
    ch, cw = world.owner.shape
    x0, y0 = (max(int(v - radius - 2), 0) for v in line.min(0))
    x1, y1 = min(int(line[:, 0].max() + radius + 3), cw), min(int(line[:, 1].max() + radius + 3), ch)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return
    raster = np.full((y1 - y0, x1 - x0), 255, np.uint8)
    cv2.polylines(raster, [np.round(line - (x0, y0)).astype(np.int32)], False, 0, 1)
    distance = cv2.distanceTransform(raster, cv2.DIST_L2, 5)
    height = np.sqrt(np.maximum(radius * radius - distance * distance, 0.0))
    colours = ((0.08, 0.08, 0.09), (0.35, 0.35, 0.36), (0.1, 0.4, 0.9),
               (0.7, 0.4, 0.1), (0.1, 0.1, 0.7), (0.1, 0.6, 0.5))
    finish = parts.finish(parts.colour(rng, colours), (0.2, 0.2, 0.2), 12)
    _lay(world, Piece(x0, y0, distance - radius, height.astype(np.float32), 1.0), finish, UNLABELLED)


# ---------------------------------------------------------------- surfaces

def _smooth(rng, height: int, width: int, cell_y: float, cell_x: float) -> np.ndarray:
    small = rng.random((max(2, int(height / cell_y) + 2), max(2, int(width / cell_x) + 2)), dtype=np.float32)
    return cv2.resize(small, (width, height), interpolation=cv2.INTER_LINEAR)


def _rib_light(count: int, period: float, phase: float, raised: float, lights: Lights, axis: int) -> np.ndarray:
    """Brightness across ribs moulded into a floor (1-D), lit like any height field."""
    x = (np.arange(count) + phase) % period - period / 2
    profile = raised * np.clip((0.3 * period - np.abs(x)) / max(1.0, 0.15 * period), 0.0, 1.0)
    slope = np.gradient(profile)
    norm = 1.0 / np.sqrt(1.0 + slope * slope)
    value = np.full(count, lights.ambient)
    for direction, strength in zip(lights.directions, lights.strengths):
        value += strength * np.maximum((-slope * direction[axis] + direction[2]) * norm, 0.0)
    return (value / lights.flat).astype(np.float32)


def _inner_box(rng, camera: Camera, width: int, height: int) -> tuple:
    centre = _world_point(camera, (width - 1) / 2, (height - 1) / 2) + rng.normal(0, 0.04 * min(width, height), 2)
    half = rng.uniform(0.42, 0.65, 2) * np.array([width, height])[rng.permutation(2)]
    return centre[0] - half[0], centre[1] - half[1], centre[0] + half[0], centre[1] + half[1]


def _fill_outside(colour: np.ndarray, rect: tuple, value, limit: tuple) -> None:
    """Fill what lies inside `limit` but outside `rect` (both axis-aligned, so plain slices)."""
    h, w = colour.shape[:2]
    lx0, ly0, lx1, ly1 = (int(np.clip(round(v), 0, m)) for v, m in zip(limit, (w, h, w, h)))
    lows, highs = (lx0, ly0, lx0, ly0), (lx1, ly1, lx1, ly1)
    x0, y0, x1, y1 = (int(np.clip(round(v), lo, hi)) for v, lo, hi in zip(rect, lows, highs))
    colour[ly0:y0, lx0:lx1] = value
    colour[y1:ly1, lx0:lx1] = value
    colour[y0:y1, lx0:x0] = value
    colour[y0:y1, x1:lx1] = value


def _grown(box: tuple, by: float) -> tuple:
    return box[0] - by, box[1] - by, box[2] + by, box[3] + by


def _walls(colour: np.ndarray, box: tuple, wall: np.ndarray, lights: Lights, depth: float, lip: float,
           ground: np.ndarray) -> None:
    """Walls rise outside the floor box, each side lit by its slope and darker where it meets the
    floor; a rim on top; then the ground. Sides are trapezoids, so the corners are mitred."""
    h, w = colour.shape[:2]
    rim = _grown(box, depth + lip)
    _fill_outside(colour, rim, ground, (0, 0, w, h))
    _fill_outside(colour, _grown(box, depth), wall * 1.15, rim)
    bands = 4
    for side, normal in enumerate(((0.8, 0, 0.6), (0, 0.8, 0.6), (-0.8, 0, 0.6), (0, -0.8, 0.6))):
        direct = sum(s * max(0.0, float(np.dot(d, normal))) for d, s in zip(lights.directions, lights.strengths))
        lit = (lights.ambient + direct) / lights.flat
        for band in range(bands):
            a, b = _grown(box, depth * band / bands), _grown(box, depth * (band + 1) / bands)
            corners = [((a[0], a[1]), (a[0], a[3]), (b[0], b[3]), (b[0], b[1])),   # left wall faces +x
                       ((a[0], a[1]), (a[2], a[1]), (b[2], b[1]), (b[0], b[1])),   # top wall faces +y
                       ((a[2], a[1]), (a[2], a[3]), (b[2], b[3]), (b[2], b[1])),
                       ((a[0], a[3]), (a[2], a[3]), (b[2], b[3]), (b[0], b[3]))][side]
            tone = wall * lit * (0.7 + 0.3 * (band + 0.5) / bands)
            cv2.fillConvexPoly(colour, np.round(np.array(corners) * 16).astype(np.int32), tone.tolist(), cv2.LINE_8, 4)


def _ground(rng) -> np.ndarray:
    return np.full(3, rng.uniform(0.15, 0.35), np.float32) + rng.normal(0, 0.02, 3).astype(np.float32)


def _tote(rng, camera: Camera, lights: Lights, width: int, height: int) -> tuple:
    w, h = camera.size
    short = min(width, height)
    plastic = parts.colour(rng, ((0.55, 0.30, 0.10), (0.45, 0.45, 0.46), (0.11, 0.11, 0.12), (0.22, 0.45, 0.16)))
    plastic = plastic.astype(np.float32)
    period = short * rng.uniform(0.03, 0.07)
    shade = _rib_light(w, period, rng.uniform(0, period), rng.uniform(1, 3), lights, 0)[None, :]
    if rng.random() < 0.5:
        shade = shade * _rib_light(h, period, rng.uniform(0, period), rng.uniform(1, 3), lights, 1)[:, None]
    shade = shade * (0.93 + 0.14 * _smooth(rng, h, w, 40, 40))
    colour = _tinted(shade, plastic)
    box = _inner_box(rng, camera, width, height)
    depth, lip = short * rng.uniform(0.06, 0.15), short * rng.uniform(0.02, 0.04)
    _walls(colour, box, plastic, lights, depth, lip, _ground(rng))
    return colour, box


def _pallet(rng, camera: Camera, lights: Lights, width: int, height: int) -> tuple:
    w, h = camera.size
    short = min(width, height)
    lengthwise = rng.random() < 0.5
    along, across = (w, h) if lengthwise else (h, w)
    tone, edge = np.ones(across, np.float32), np.zeros(across, np.float32)
    at = -rng.uniform(0, 0.2 * short)
    while at < across:
        board, gap = short * rng.uniform(0.14, 0.28), short * rng.uniform(0.015, 0.06)
        rows = np.arange(max(int(at), 0), min(int(at + board + gap), across))
        tone[rows] = np.where(rows < at + board, rng.uniform(0.82, 1.15), 0.18)  # gaps show the dark below
        edge[rows] = np.minimum(rows - at, at + board - rows)
        at += board + gap
    wood = parts.colour(rng, ((0.45, 0.65, 0.80), (0.50, 0.55, 0.58), (0.25, 0.38, 0.52))).astype(np.float32)
    grain = _smooth(rng, across, along, rng.uniform(1.5, 3), rng.uniform(40, 90))
    period = rng.uniform(3, 7)
    # growth rings: stripes along the board, wandering with a coarse noise
    wander = 4 * _smooth(rng, across, along, 30, 60)
    rings = np.sin((np.arange(across, dtype=np.float32)[:, None] / period + wander) * np.float32(2 * math.pi))
    bevel = np.clip(0.55 + 0.25 * edge, 0.55, 1.0)  # board edges are rounded off and catch less light
    shade = (tone * bevel)[:, None] * (0.8 + 0.2 * grain) * (0.94 + 0.06 * rings)
    colour = _tinted(shade if lengthwise else np.ascontiguousarray(shade.T), wood)
    for _ in range(int(rng.integers(0, 4))):
        axes = (int(short * rng.uniform(0.01, 0.03)) + 1, int(short * rng.uniform(0.02, 0.06)) + 1)
        cv2.ellipse(colour, (int(rng.uniform(0, w)), int(rng.uniform(0, h))), axes, 90 if lengthwise else 0,
                    0, 360, (wood * 0.45).tolist(), -1, cv2.LINE_AA)
    return colour, None


def _carton(rng, camera: Camera, lights: Lights, width: int, height: int) -> tuple:
    w, h = camera.size
    short = min(width, height)
    kraft = parts.colour(rng, ((0.32, 0.48, 0.62), (0.42, 0.58, 0.72), (0.28, 0.40, 0.52))).astype(np.float32)
    flutes = 1.0 + 0.04 * np.sin(np.arange(w, dtype=np.float32) * (2 * math.pi / rng.uniform(4, 8)))
    shade = flutes[None, :] * (0.88 + 0.2 * _smooth(rng, h, w, 30, 30)) * (0.96 + 0.08 * _smooth(rng, h, w, 2, 2))
    colour = _tinted(shade, kraft)
    seam, half = int(rng.uniform(0.3, 0.7) * h), int(short * rng.uniform(0.04, 0.06))
    colour[max(seam - half, 0):seam + half] = colour[max(seam - half, 0):seam + half] * 0.85 + kraft * 0.25
    colour[seam:seam + 1] *= 0.4  # where the two flaps meet under the tape
    box = _inner_box(rng, camera, width, height)
    depth, lip = short * rng.uniform(0.06, 0.15), short * rng.uniform(0.01, 0.02)
    _walls(colour, box, kraft * 1.1, lights, depth, lip, _ground(rng))
    return colour, box


# ---------------------------------------------------------------- placing

def _fits(camera: Camera, shape: parts.Shape, centre, angle: float, floor: tuple | None,
          width: int, height: int) -> bool:
    """Wholly inside the frame (a pixel clear of its border) and on the floor; the mapped box's
    hull holds the mapped shape because a homography keeps straight lines straight."""
    x0, y0, x1, y1 = _world_box(shape, centre, angle)
    if floor is not None and (x0 < floor[0] or y0 < floor[1] or x1 > floor[2] or y1 > floor[3]):
        return False
    m = camera.to_image.tolist()
    for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1)):
        w = m[2][0] * x + m[2][1] * y + m[2][2]
        u, v = (m[0][0] * x + m[0][1] * y + m[0][2]) / w, (m[1][0] * x + m[1][1] * y + m[1][2]) / w
        if not (1 <= u <= width - 2 and 1 <= v <= height - 2):
            return False
    return True


def _crowding(world: World, shape: parts.Shape, centre, angle: float) -> float:
    x0, y0, x1, y1 = (int(v) for v in _world_box(shape, centre, angle))
    patch = world.owner[max(y0, 0):y1, max(x0, 0):x1]
    return float((patch >= 0).mean()) if patch.size else 1.0


def _place_workpiece(rng, world: World, camera: Camera, kind: str, floor, width: int, height: int) -> None:
    """Least crowded of a few spots that fit; a smaller piece if none does."""
    middle = _world_point(camera, (width - 1) / 2, (height - 1) / 2)
    size = rng.uniform(0.12, 0.35) * min(width, height) / _scale_at(camera, middle)
    for _ in range(2):
        shape, best = parts.BUILDERS[kind](rng, size), None
        for _ in range(10):
            centre = _world_point(camera, rng.uniform(0, width), rng.uniform(0, height))
            angle = rng.uniform(0, 2 * math.pi)
            if not _fits(camera, shape, centre, angle, floor, width, height):
                continue
            crowd = _crowding(world, shape, centre, angle)
            if best is None or crowd < best[0]:
                best = (crowd, centre, angle)
            if crowd < 0.1:
                break
        if best is not None:
            _paint(world, shape, best[1], best[2], kind)
            return
        size *= 0.7


def _edge_entry(rng, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """A point on a random image edge and a direction pointing into the image from it."""
    t, edge = rng.uniform(0.2, 0.8), rng.integers(4)
    along_x, along_y = t * (width - 1), t * (height - 1)
    entry = [(along_x, 0.0), (width - 1.0, along_y), (along_x, height - 1.0), (0.0, along_y)][edge]
    inward = [(0, 1), (-1, 0), (0, -1), (1, 0)][edge]
    turn = rng.uniform(-0.6, 0.6)
    c, s = math.cos(turn), math.sin(turn)
    return np.array(entry), np.array([inward[0] * c - inward[1] * s, inward[0] * s + inward[1] * c])


def _place_hand(rng, world: World, camera: Camera, width: int, height: int) -> None:
    """A hand inside the frame whose arm comes in over the nearest image edge, drawn on top."""
    short = min(width, height)
    skin, sleeve = parts.hand_finishes(rng)
    folds = parts.marks(rng, 0.08)
    for _ in range(20):
        entry, inward = _edge_entry(rng, width, height)
        wrist_image = entry + inward * rng.uniform(0.04, 0.3) * short
        door, wrist = map_points(camera.to_world, [entry, wrist_image])
        length = rng.uniform(0.3, 0.5) * short / _scale_at(camera, wrist)
        angle = math.atan2(wrist[1] - door[1], wrist[0] - door[0])
        hand = parts.hand_shape(rng, length, skin)
        if not _fits(camera, hand, wrist, angle, None, width, height):
            continue
        reach = float(np.hypot(*(wrist - door))) + length
        cuff = -length * rng.uniform(0.05, 0.35)
        _paint(world, parts.arm_shape(cuff, reach, 0.19 * length, sleeve, folds, hand.lift), wrist, angle)
        # the bare forearm or the glove's cuff between sleeve and wrist, tucked under the palm
        forearm = parts.arm_shape(0.03 * length, -cuff, 0.16 * length, skin, lambda u: 1.0, hand.lift)
        _paint(world, forearm, wrist, angle)
        _paint(world, hand, wrist, angle, "hand")
        return


def _clutter(rng, short: int) -> list:
    """Sizes of the unlabelled things, at least one of them."""
    items = [("bolt", rng.uniform(0.06, 0.14) * short) for _ in range(int(rng.integers(0, 4)))]
    items += [("tag", rng.uniform(0.1, 0.18) * short) for _ in range(int(rng.integers(0, 3)))]
    items += [("tape", rng.uniform(0.1, 0.25) * short) for _ in range(int(rng.integers(0, 3)))]
    items += [("cable", 0.0)] * int(rng.random() < 0.35)
    return items or [("bolt", rng.uniform(0.06, 0.14) * short)]


def _scatter(rng, world: World, camera: Camera, name: str, size: float, width: int, height: int) -> None:
    """One unlabelled thing anywhere in view; it may run off the frame."""
    if name == "cable":
        _cable(rng, world, camera, width, height)
        return
    if name == "tape":
        shape = parts.tape(rng, size, min(width, height))
    else:
        shape = (parts.bolt if name == "bolt" else parts.tag)(rng, size)
    centre = _world_point(camera, rng.uniform(0, width), rng.uniform(0, height))
    _paint(world, shape, centre, rng.uniform(0, 2 * math.pi))


# ---------------------------------------------------------------- camera effects

def _motion_blur(image: np.ndarray, rng) -> np.ndarray:
    length = rng.uniform(0.0, 5.0)
    if length < 1.2:
        return image
    size = int(math.ceil(length)) | 1
    kernel = np.zeros((size, size), np.float32)
    turn, mid = rng.uniform(0, math.pi), size // 2
    dx, dy = 0.5 * length * math.cos(turn), 0.5 * length * math.sin(turn)
    start, end = (int(round(mid - dx)), int(round(mid - dy))), (int(round(mid + dx)), int(round(mid + dy)))
    cv2.line(kernel, start, end, 1.0, 1)
    return cv2.filter2D(image, -1, kernel / kernel.sum(), borderType=cv2.BORDER_REFLECT)


def _sensor_noise(rng, height: int, width: int) -> np.ndarray:
    """Unit normal noise per pixel and channel. One plane is drawn and each channel reads it
    shifted by its own offset: independent at every pixel, at a third of the cost of drawing."""
    cv2.setRNGSeed(int(rng.integers(2 ** 31)))
    plane = cv2.randn(np.empty((height, width), np.float32), 0.0, 1.0)
    down, across = int(rng.integers(1, max(2, height // 2))), int(rng.integers(0, width))
    shifts = [(0, 0), (down, across), (2 * down, 2 * across)]  # 0 < down < 2 down < height: all differ
    return cv2.merge([np.roll(plane, shift, axis=(0, 1)) for shift in shifts])


def _expose(rng, image: np.ndarray) -> np.ndarray:
    """LED tint and level, vignette, motion blur, then read and shot noise, as the sensor saw it."""
    h, w = image.shape[:2]
    warmth = rng.choice([-1.0, 1.0]) * rng.uniform(0.03, 0.14)   # warm lifts red, cool lifts blue
    tint = np.array([1 - warmth, 1 + rng.uniform(-0.03, 0.03), 1 + warmth], np.float32)
    tint *= np.float32(rng.uniform(0.6, 1.3))  # the overall level
    cx, cy = w * rng.uniform(0.4, 0.6), h * rng.uniform(0.4, 0.6)
    rx = ((np.arange(w, dtype=np.float32) - cx) / (0.5 * w)) ** 2
    ry = ((np.arange(h, dtype=np.float32) - cy) / (0.5 * h)) ** 2
    fall = 1.0 - np.float32(rng.uniform(0.1, 0.35) / 2) * (ry[:, None] + rx[None, :])
    image *= _tinted(fall, tint)
    image = _motion_blur(image, rng)
    # shot noise grows with the signal; a straight line through read noise is close enough
    read, shot = rng.uniform(0.004, 0.02), rng.uniform(0.008, 0.025)
    image += _sensor_noise(rng, h, w) * (np.float32(read) + np.float32(shot) * image)
    np.maximum(image, 0, out=image)
    return cv2.convertScaleAbs(image, alpha=255.0)


# ---------------------------------------------------------------- scene

def render(rng: np.random.Generator, width: int = 256, height: int = 256) -> ToteView:
    """One tote scene, drawn from `rng` alone."""
    camera = _random_camera(rng, width, height)
    lights = _random_lights(rng, camera, width, height)
    surface = (_tote, _pallet, _carton)[rng.integers(3)]
    colour, floor = surface(rng, camera, lights, width, height)
    world = World(colour.astype(np.float32), np.full(colour.shape[:2], BACKGROUND, np.int16), lights)
    short = min(width, height)
    for _ in range(int(rng.integers(0, 3))):
        _paint(world, parts.oil(rng, rng.uniform(0.08, 0.2) * short),
               _world_point(camera, rng.uniform(0, width), rng.uniform(0, height)), 0.0)
    workpieces = rng.choice(list(parts.BUILDERS), int(rng.integers(3, 11)))
    jobs = [("work", kind) for kind in workpieces] + _clutter(rng, short)
    for job in (jobs[i] for i in rng.permutation(len(jobs))):
        if job[0] == "work":
            _place_workpiece(rng, world, camera, str(job[1]), floor, width, height)
        else:
            _scatter(rng, world, camera, job[0], job[1], width, height)
    if rng.random() < HAND_CHANCE:
        _place_hand(rng, world, camera, width, height)
    image, owner = _photograph(world, camera, width, height)
    areas = _image_areas(world, camera, width, height)
    return ToteView(_expose(rng, image), owner, list(world.kinds), areas, int(rng.integers(55, 93)))
