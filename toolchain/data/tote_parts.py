"""The objects of a tote scene (`tote_scenes` says what a scene holds): workpieces, the hand and
its arm, and clutter, each a `Shape` (signed distance, height field and albedo shade about its own
origin, in world pixels) with the `Finish` it is lit by. Nothing here knows the camera, the lights
or the world canvas: `tote_scenes` places, shades and paints these.

The builders draw from `rng` in a fixed order; changing that order changes every rendered scene.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Finish:
    albedo: np.ndarray      # BGR 0-1
    specular: np.ndarray    # BGR strength of the highlight
    shininess: float
    mirror: float = 0.0     # weight of the banded room reflection
    opacity: float = 1.0


@dataclass(frozen=True)
class Shape:
    draw: object            # (u, v) -> (signed distance, height, albedo shade), pixels about its origin
    extent: tuple           # (u_min, u_max, v_min, v_max) holding everything it covers
    finish: Finish
    lift: float = 0.0       # height it hovers at, which lengthens its shadow


# ---------------------------------------------------------------- signed distances (negative inside)

def _sd_box(u, v, half_u: float, half_v: float, radius: float = 0.0):
    qu = np.abs(u) - (half_u - radius)
    qv = np.abs(v) - (half_v - radius)
    return np.hypot(np.maximum(qu, 0), np.maximum(qv, 0)) + np.minimum(np.maximum(qu, qv), 0) - radius


def _sd_circle(u, v, radius: float, cu: float = 0.0, cv: float = 0.0):
    return np.hypot(u - cu, v - cv) - radius


def _sd_capsule(u, v, a, b, radius: float):
    du, dv = b[0] - a[0], b[1] - a[1]
    pu, pv = u - a[0], v - a[1]
    t = np.clip((pu * du + pv * dv) / (du * du + dv * dv), 0.0, 1.0)
    return np.hypot(pu - t * du, pv - t * dv) - radius


def _sd_strip(u, v, a, b, half_width: float, radius: float = 0.0):
    """A box from a to b (its ends exactly there), half_width either side."""
    du, dv = b[0] - a[0], b[1] - a[1]
    length = math.hypot(du, dv)
    du, dv = du / length, dv / length
    pu, pv = u - (a[0] + b[0]) / 2, v - (a[1] + b[1]) / 2
    return _sd_box(pu * du + pv * dv, pv * du - pu * dv, length / 2, half_width, radius)


def _sd_polygon(u, v, sides: int, apothem: float):
    """Regular polygon with a face normal along +v."""
    out = None
    for k in range(sides):
        t = math.pi / 2 + 2 * math.pi * k / sides
        d = u * math.cos(t) + v * math.sin(t) - apothem
        out = d if out is None else np.maximum(out, d)
    return out


def _smooth_union(a, b, k: float):
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def _chamfered(sd, thickness: float, chamfer: float):
    return thickness * np.clip(-sd / chamfer, 0.0, 1.0)


def _lying_profile(v, sides: int, apothem: float):
    """Top height of a prism (sides 6 or 8) or a round bar (0) lying on the floor, across its axis."""
    if sides == 0:
        return apothem + np.sqrt(np.maximum(apothem * apothem - v * v, 0.0))
    top = None
    for k in range(sides):
        t = -math.pi / 2 + 2 * math.pi * k / sides
        if math.sin(t) > 1e-6:
            z = apothem + (apothem - v * math.cos(t)) / math.sin(t)
            top = z if top is None else np.minimum(top, z)
    return np.maximum(top, 0.0)


def _lying_half_width(sides: int, apothem: float) -> float:
    # a hexagon on a face shows its corners at the sides, an octagon shows upright faces
    return apothem / math.cos(math.pi / 6) if sides == 6 else apothem


# ---------------------------------------------------------------- finishes and marks

_METALS = (  # BGR albedo, highlight tint, shininess range, mirror weight
    ((0.55, 0.56, 0.58), (1.0, 1.0, 1.0), (25, 60), 0.35),   # bright steel
    ((0.70, 0.71, 0.72), (0.9, 0.9, 0.9), (8, 20), 0.2),     # aluminium
    ((0.22, 0.55, 0.72), (0.55, 0.8, 1.0), (20, 50), 0.3),   # brass
    ((0.38, 0.21, 0.13), (0.8, 0.7, 0.65), (15, 40), 0.15),  # blued steel
    ((0.66, 0.66, 0.63), (0.95, 0.95, 1.0), (10, 30), 0.25),  # clear zinc
    ((0.28, 0.58, 0.70), (0.6, 0.85, 1.0), (10, 30), 0.25),  # yellow zinc
)


def finish(albedo, specular, shininess: float, mirror: float = 0.0, opacity: float = 1.0) -> Finish:
    return Finish(np.asarray(albedo, np.float32), np.asarray(specular, np.float32), float(shininess), mirror, opacity)


def _metal(rng) -> Finish:
    albedo, tint, shininess, mirror = _METALS[rng.integers(len(_METALS))]
    albedo = np.clip(np.array(albedo) * rng.uniform(0.85, 1.12) + rng.normal(0, 0.02, 3), 0, 1)
    specular = np.array(tint) * rng.uniform(0.35, 0.8)
    return finish(albedo, specular, rng.uniform(*shininess), mirror * rng.uniform(0.6, 1.3))


def marks(rng, amount: float):
    """Tool marks as a lookup by one coordinate: drawn (along a bar) or turned (round a centre)."""
    table = (1.0 + amount * rng.uniform(-1, 1, 97)).astype(np.float32)
    pitch = rng.uniform(0.5, 1.2)
    return lambda coordinate: table[(np.abs(coordinate) * pitch).astype(np.int32) % 97]


def colour(rng, choices) -> np.ndarray:
    base = np.array(choices[rng.integers(len(choices))], np.float64)
    return np.clip(base * rng.uniform(0.85, 1.15) + rng.normal(0, 0.02, 3), 0, 1)


# ---------------------------------------------------------------- workpieces

def _bar_stock(length: float, across: float, sides: int, finish: Finish, marks) -> Shape:
    apothem = across / 2
    half_width = _lying_half_width(sides, apothem)
    chamfer = max(1.0, 0.08 * across)

    def draw(u, v):
        sd = _sd_box(u, v, length / 2, half_width)
        top = _lying_profile(v, sides, apothem)
        ends = np.clip((length / 2 - np.abs(u)) / chamfer, 0.0, 1.0)
        return sd, top - chamfer * (1.0 - ends), marks(v)
    return Shape(draw, (-length / 2, length / 2, -half_width, half_width), finish)


def _offcut(across_corners: float, sides: int, thickness: float, finish: Finish, marks) -> Shape:
    radius = across_corners / 2
    apothem = radius * math.cos(math.pi / sides)
    chamfer = max(1.0, 0.1 * radius)

    def draw(u, v):
        sd = _sd_polygon(u, v, sides, apothem)
        return sd, _chamfered(sd, thickness, chamfer), marks(u)
    return Shape(draw, (-radius, radius, -radius, radius), finish)


def _blank(rng, size: float) -> Shape:
    finish, pattern = _metal(rng), marks(rng, rng.uniform(0.03, 0.1))
    if rng.random() < 0.25:
        return _offcut(size, int(rng.choice([6, 8])), size * rng.uniform(0.15, 0.3), finish, pattern)
    return _bar_stock(size, size * rng.uniform(0.2, 0.45), int(rng.choice([6, 8, 0])), finish, pattern)


def washer(outer: float, inner: float, thickness: float, chamfer: float, finish: Finish,
           marks=None, gap: float = 0.0, twist: float = 0.0, groove: float = 0.0) -> Shape:
    middle, half = (outer + inner) / 2, (outer - inner) / 2

    def draw(u, v):
        rho = np.hypot(u, v)
        sd = np.abs(rho - middle) - half
        if gap > 0:
            sd = np.maximum(sd, -np.maximum(np.abs(v) - gap / 2, -u))
        height = _chamfered(sd, thickness, chamfer)
        if twist:
            # a lock washer climbs once round its circle, from one side of the gap to the other
            turn = np.mod(np.arctan2(v, u), 2 * math.pi) / (2 * math.pi)
            height = height + twist * turn * (sd < 0)
        if groove:
            height = height - groove * np.exp(-((rho - middle) / (0.3 * half)) ** 2)
        return sd, height, 1.0 if marks is None else marks(rho)
    return Shape(draw, (-outer, outer, -outer, outer), finish)


def _ring(rng, size: float) -> Shape:
    outer = size / 2
    finish, pattern = _metal(rng), marks(rng, rng.uniform(0.03, 0.09))
    chamfer = max(1.0, outer * rng.uniform(0.03, 0.08))
    pick = rng.random()
    if pick < 0.45:
        inner = outer * rng.uniform(0.35, 0.6)
        return washer(outer, inner, outer * rng.uniform(0.08, 0.16), chamfer, finish, pattern)
    if pick < 0.75:
        inner = outer * rng.uniform(0.6, 0.8)
        return washer(outer, inner, outer * rng.uniform(0.15, 0.3), chamfer, finish, pattern,
                      groove=(outer - inner) * rng.uniform(0.1, 0.2))
    inner = outer * rng.uniform(0.5, 0.68)
    thickness = outer * rng.uniform(0.12, 0.2)
    return washer(outer, inner, thickness, chamfer, finish, pattern,
                  gap=outer * rng.uniform(0.06, 0.14), twist=thickness * rng.uniform(0.2, 0.5))


def _flange_plate(side: float, corner: float, hole_inset: float, hole: float, bore: float, spigot: float,
                  thickness: float, rise: float, chamfer: float, finish: Finish, marks) -> Shape:
    corner_centre = side / 2 - hole_inset

    def draw(u, v):
        sd = _sd_box(u, v, side / 2, side / 2, corner)
        # the four corner holes are one circle in the folded quadrant
        sd = np.maximum(sd, -_sd_circle(np.abs(u), np.abs(v), hole, corner_centre, corner_centre))
        rho = np.hypot(u, v)
        sd = np.maximum(sd, bore - rho)
        plate = _chamfered(sd, thickness, chamfer)
        boss = thickness + rise * np.clip(np.minimum(spigot - rho, rho - bore) / chamfer, 0.0, 1.0)
        height = np.where(rho < spigot, np.maximum(plate, boss), plate)
        return sd, height, marks(rho)
    return Shape(draw, (-side / 2, side / 2, -side / 2, side / 2), finish)


def _flange(rng, size: float) -> Shape:
    bore = size * rng.uniform(0.1, 0.17)
    corner, inset = size * rng.uniform(0.08, 0.22), size * rng.uniform(0.14, 0.2)
    hole = size * rng.uniform(0.045, 0.075)
    spigot, thickness = bore + size * rng.uniform(0.07, 0.14), size * rng.uniform(0.05, 0.09)
    return _flange_plate(size, corner, inset, hole, bore, spigot, thickness, size * rng.uniform(0.06, 0.15),
                         max(1.0, size * 0.02), _metal(rng), marks(rng, rng.uniform(0.03, 0.09)))


def _perforated(strips: list, holes: list, hole: float, thickness: float, extent: tuple,
                finish: Finish, marks) -> Shape:
    """A flat plate: a union of strips (a, b, half width) less round holes."""
    chamfer = max(1.0, thickness * 0.4)

    def draw(u, v):
        sd = None
        for a, b, half in strips:
            d = _sd_strip(u, v, a, b, half, 0.3 * half)
            sd = d if sd is None else np.minimum(sd, d)
        for cu, cv in holes:
            sd = np.maximum(sd, -_sd_circle(u, v, hole, cu, cv))
        return sd, _chamfered(sd, thickness, chamfer), marks(v)
    return Shape(draw, extent, finish)


def bar(length: float, width: float, holes: int, thickness: float, finish: Finish, marks) -> Shape:
    """A straight perforated bar along u, holes spread evenly along its middle."""
    inset = length / 2 - 0.8 * width
    centres = [(p, 0.0) for p in np.linspace(-inset, inset, holes)]
    return _perforated([((-length / 2, 0.0), (length / 2, 0.0), width / 2)], centres, 0.28 * width, thickness,
                       (-length / 2, length / 2, -width / 2, width / 2), finish, marks)


def _bracket(rng, size: float) -> Shape:
    width = size * rng.uniform(0.14, 0.26)
    thickness = max(1.5, size * rng.uniform(0.03, 0.07))
    finish, pattern = _metal(rng), marks(rng, rng.uniform(0.03, 0.1))
    pick = rng.random()
    if pick < 0.4:
        return bar(size, width, int(rng.integers(2, 5)), thickness, finish, pattern)
    tall = size * rng.uniform(0.45, 0.85)
    end = size / 2 - 0.8 * width
    top = -tall / 2 + width / 2
    if pick < 0.7:  # T: a cross bar with a stem down its middle
        strips = [((-size / 2, top), (size / 2, top), width / 2), ((0.0, top), (0.0, tall / 2), width * 0.45)]
        holes = [(-end, top), (end, top)] + [(0.0, tall / 2 - 0.8 * width)] * int(rng.integers(0, 2))
    else:  # Z: two offset flanges joined by a slanted web
        bottom, knee = tall / 2 - width / 2, size * rng.uniform(0.0, 0.15)
        strips = [((-size / 2, top), (knee + width / 2, top), width / 2),
                  ((knee, top), (-knee, bottom), width / 2),
                  ((-knee - width / 2, bottom), (size / 2, bottom), width / 2)]
        extra = [(-end + 1.1 * width, top), (end - 1.1 * width, bottom)]
        holes = [(-end, top), (end, bottom)] + extra[:int(rng.integers(0, 3))]
    extent = (-size / 2, size / 2, -tall / 2, tall / 2)
    return _perforated(strips, holes, 0.28 * width, thickness, extent, finish, pattern)


BUILDERS = {"blank": _blank, "ring": _ring, "flange": _flange, "bracket": _bracket}


# ---------------------------------------------------------------- hands and arms

_SKIN = ((0.58, 0.68, 0.88), (0.45, 0.57, 0.80), (0.32, 0.44, 0.64), (0.20, 0.29, 0.45), (0.47, 0.62, 0.85))
_GLOVES = ((0.62, 0.25, 0.45), (0.10, 0.10, 0.11), (0.85, 0.52, 0.22))   # purple, black, blue nitrile
_SLEEVES = ((0.35, 0.16, 0.10), (0.40, 0.40, 0.41), (0.10, 0.10, 0.11),   # navy, grey, black
            (0.10, 0.45, 0.95), (0.22, 0.36, 0.25), (0.55, 0.36, 0.22))   # hi-vis orange, olive, denim


def hand_shape(rng, length: float, finish: Finish) -> Shape:
    """Palm from the wrist (u = 0) to the knuckles, four spread fingers and a thumb, along +u."""
    side = 1.0 if rng.random() < 0.5 else -1.0
    spread = rng.uniform(0.06, 0.3)
    digits = []
    for k, (reach, radius) in enumerate(((0.36, 0.047), (0.42, 0.05), (0.38, 0.047), (0.30, 0.042))):
        base = np.array([0.5 - 0.03 * abs(k - 1.5), side * (0.15 - 0.1 * k)]) * length
        turn = side * (1.5 - k) * spread + rng.normal(0, 0.06)
        tip = base + reach * length * rng.uniform(0.9, 1.1) * np.array([math.cos(turn), math.sin(turn)])
        digits.append((base, tip, radius * length))
    thumb = rng.uniform(0.6, 1.25)
    knuckle = np.array([0.14, side * 0.17]) * length
    joint = knuckle + 0.18 * length * np.array([math.cos(side * thumb), math.sin(side * thumb)])
    bent = side * (thumb - rng.uniform(0.1, 0.5))
    digits += [(knuckle, joint, 0.065 * length),
               (joint, joint + 0.15 * length * np.array([math.cos(bent), math.sin(bent)]), 0.055 * length)]
    blend, rim, thick = 0.03 * length, 0.045 * length, 0.11 * length
    palm = [[0, -0.2 * length], [0.54 * length, 0.2 * length]]
    points = np.array([p for a, b, r in digits for p in (a - r, a + r, b - r, b + r)] + palm)
    low, high = points.min(0) - blend, points.max(0) + blend

    def draw(u, v):
        sd = _sd_box(u - 0.27 * length, v, 0.27 * length, 0.2 * length, 0.09 * length)
        for a, b, r in digits:
            sd = _smooth_union(sd, _sd_capsule(u, v, a, b, r), blend)
        return sd, thick * np.sqrt(np.clip(-sd / rim, 0.0, 1.0)), 1.0
    return Shape(draw, (low[0], high[0], low[1], high[1]), finish, lift=0.25 * length)


def arm_shape(start: float, reach: float, half_width: float, finish: Finish, folds, lift: float) -> Shape:
    """A forearm or sleeve from u = start back to u = -reach, widening away from the wrist."""
    widest = 1.35 * half_width

    def draw(u, v):
        half = np.minimum(half_width + 0.12 * np.maximum(start - u, 0.0), widest)
        sd = np.maximum(np.maximum(np.abs(v) - half, u - start), -reach - u)
        across = np.clip(1.0 - (v / half) ** 2, 0.0, 1.0)
        return sd, 0.9 * half * np.sqrt(across), folds(u)
    return Shape(draw, (-reach, start, -widest, widest), finish, lift)


def hand_finishes(rng) -> tuple[Finish, Finish]:
    """(hand, sleeve): bare skin, matt with a faint sheen, or nitrile, glossier."""
    if rng.random() < 0.5:
        hand = finish(colour(rng, _SKIN), (0.12, 0.12, 0.12), rng.uniform(4, 9))
    else:
        hand = finish(colour(rng, _GLOVES), np.full(3, rng.uniform(0.25, 0.5)), rng.uniform(12, 30))
    return hand, finish(colour(rng, _SLEEVES), (0.02, 0.02, 0.02), 3.0)


# ---------------------------------------------------------------- clutter

def bolt(rng, size: float) -> Shape:
    """A bolt or screw lying on its side: head at -u, threaded shank to +u."""
    head_len, head_half = size * rng.uniform(0.18, 0.3), size * rng.uniform(0.16, 0.24)
    shank = size * rng.uniform(0.07, 0.11)
    sides = int(rng.choice([6, 0]))
    pitch = max(1.5, shank * rng.uniform(0.5, 0.8))
    start = -size / 2 + head_len
    look = finish(colour(rng, ((0.6, 0.6, 0.6), (0.12, 0.12, 0.13), (0.3, 0.58, 0.7))), (0.6, 0.6, 0.6), 25, 0.2)

    def draw(u, v):
        head = _sd_box(u - (-size / 2 + head_len / 2), v, head_len / 2, _lying_half_width(sides, head_half))
        body = _sd_box(u - (start + size / 2) / 2, v, (size / 2 - start) / 2, shank)
        thread = 1.0 - 0.25 * (np.sin(u * (2 * math.pi / pitch)) > 0)
        height = np.where(u < start, _lying_profile(v, sides, head_half),
                          head_half - shank + _lying_profile(v, 0, shank) * thread)
        return np.minimum(head, body), height, 1.0
    reach = _lying_half_width(sides, head_half)
    return Shape(draw, (-size / 2, size / 2, -reach, reach), look)


def _text(rng, width: int, height: int) -> np.ndarray:
    """Albedo of a printed tag: rows of dark word-like dashes, sometimes a barcode."""
    page = np.ones((height, width), np.float32)
    ink = rng.uniform(0.12, 0.4)
    margin = max(1, int(0.1 * width))
    if rng.random() < 0.3 and width > 12:
        bars = rng.random(width - 2 * margin) < 0.45
        page[int(0.55 * height):int(0.85 * height), margin:width - margin][:, bars] = ink
        bottom = int(0.5 * height)
    else:
        bottom = height - margin
    row, pitch = margin, rng.uniform(3.5, 6.0)
    while row + 2 <= bottom:
        x = margin
        while x < width - margin - 2:
            word = int(rng.integers(2, 10))
            page[int(row):int(row) + 2, x:min(x + word, width - margin)] = ink
            x += word + int(rng.integers(2, 4))
        row += pitch
    return page


def tag(rng, size: float) -> Shape:
    width, height = size, size * rng.uniform(0.45, 0.7)
    page = _text(rng, int(width) + 1, int(height) + 1)
    hole = height * 0.12 if rng.random() < 0.5 else 0.0
    paper = colour(rng, ((0.92, 0.93, 0.93), (0.55, 0.75, 0.85), (0.3, 0.85, 0.95), (0.8, 0.75, 0.9)))
    look = finish(paper, (0.05, 0.05, 0.05), 5)

    def draw(u, v):
        sd = _sd_box(u, v, width / 2, height / 2, 1.0)
        if hole:
            sd = np.maximum(sd, -_sd_circle(u, v, hole, -width / 2 + 2.2 * hole, 0.0))
        iu = np.clip((u + width / 2).astype(np.int32), 0, page.shape[1] - 1)
        iv = np.clip((v + height / 2).astype(np.int32), 0, page.shape[0] - 1)
        return sd, 1.2 * ((u / width + 0.5) ** 2) * (sd < 0), page[iv, iu]
    return Shape(draw, (-width / 2, width / 2, -height / 2, height / 2), look)


def tape(rng, size: float, short: int) -> Shape:
    length, half = size, short * rng.uniform(0.015, 0.035)
    tears = rng.uniform(0, rng.uniform(0.6, 2.5), (2, 64)).astype(np.float32)
    pick = rng.integers(5)
    albedo = ((0.1, 0.8, 0.95), (0.15, 0.15, 0.8), (0.25, 0.45, 0.65), (0.55, 0.55, 0.56), (0.8, 0.55, 0.3))[pick]
    opacity = rng.uniform(0.35, 0.6) if pick == 2 else rng.uniform(0.85, 1.0)
    look = finish(colour(rng, (albedo,)), (0.35, 0.35, 0.35), 30, 0.0, opacity)

    def draw(u, v):
        # torn ends: a ragged offset per row across the tape, its own for each end
        index = (np.abs(v) * 0.9).astype(np.int32) % 64
        torn = np.where(u > 0, tears[0][index], tears[1][index])
        sd = np.maximum(np.abs(v) - half, np.abs(u) - (length / 2 - torn))
        return sd, np.zeros_like(sd), 1.0
    return Shape(draw, (-length / 2, length / 2, -half, half), look)


def oil(rng, size: float) -> Shape:
    blobs = [(rng.normal(0, size * 0.2, 2), size * rng.uniform(0.15, 0.35)) for _ in range(int(rng.integers(2, 5)))]
    wobble, lobes = size * rng.uniform(0.01, 0.04), int(rng.integers(3, 7))
    look = finish(colour(rng, ((0.05, 0.07, 0.08), (0.04, 0.09, 0.14))), (0.3, 0.3, 0.3), 40, 0.0,
                  rng.uniform(0.35, 0.65))
    reach = max(abs(c).max() + 1.1 * r for c, r in blobs) + wobble + 1  # 0.1 r for the smooth joins

    def draw(u, v):
        sd = None
        for (cu, cv), r in blobs:
            d = _sd_circle(u, v, r, cu, cv)
            sd = d if sd is None else _smooth_union(sd, d, 0.3 * r)
        sd = sd + wobble * np.sin(lobes * np.arctan2(v, u))
        return sd, np.zeros_like(sd), 1.0
    return Shape(draw, (-reach, reach, -reach, reach), look)
