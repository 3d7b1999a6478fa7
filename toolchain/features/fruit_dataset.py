"""A folder of sorting-platform scene pairs as labelled feature rows for the threshold classifier.

Each scene folder holds `background.<ext>`, `frame.<ext>` and `labels.json` (the layout of
`data.fruit_scenes.write_dataset`, which writes .jpg); <ext> is any of .jpg, .jpeg, .png or
.bmp (any case; where a folder holds several, the first in that order). `scene_features` runs
the integer front end (`features.fruit_vision`) on one pair; `labelled_rows` runs it on every
scene and gives each object found the label of the one labelled fruit whose centre it holds
(the object under the centre, else the one box around it).

Scoring: every labelled fruit of a scene read either has a feature row or is a miss, so that
accuracy = correct rows / (rows + misses), the fruits the sorter names right out of all of
them. A miss is "scene: kind (no object)" (no object holds its centre: the sorter would not
pick it) or "scene: kind (merged with N others)" (one object holds its centre and N other
fruits': touching fruits the front end did not separate). An object holding no fruit's centre
(a shadow, a fragment) is listed in `unlabelled` and not scored. A scene that cannot be read
(a background or frame missing, unreadable or of different sizes, a labels.json that is not a
labels file or names a kind not asked for) is listed in `skipped` as "path: reason" and left
out.
"""

from __future__ import annotations

import difflib
import json
import math
import numbers
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from toolchain.data.image_folder import DEFAULT_MAX_PIXELS, read_image
from toolchain.errors import UserError
from toolchain.features import fruit_pixels, fruit_segmentation, fruit_vision
from toolchain.messages import MOST, quote
from toolchain.parallel import ordered_map

FEATURES = ("hue", "saturation", "value", "roundness", "eccentricity", "ratio")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")
LABELS_FORM = '{"objects": [{"kind": "<one of data.kinds>", "centre": [x, y]}, ...]}'
NOT_LABELS = "not a labels file"
LIGHTS = ("platform", "none")
DRIFTS = ("outside", "none")
SPLITS = ("dynamics", "depth")
DISTANCES = ("octagon", "square")


@dataclass(frozen=True)
class FrontEnd:
    """The front end's settings (recipe keys `features.<field>`, one to one)."""

    # foreground where |Y_frame - Y_background| * 256 > threshold * Y_background: the
    # threshold in 1/256 of the background's own level (25: about 10% of the platform's level)
    threshold: int = 25
    erosions: int = 2             # 3x3 erosions of the foreground mask (noise specks go)
    dilations: int = 2            # then 3x3 dilations (the outline comes back)
    min_area: int = 60            # pixels; smaller objects (after separation's growth) are noise
    fraction_bits: int = 8        # of ratio and eccentricity
    # touching fruits: the deepest erosion level of `split` (for "dynamics" the most levels
    # computed, for "depth" the one erosion depth); 0: the plain connected objects of the paper
    separation: int = 16
    # the colour: "platform" corrects each object's mean colour by the light measured on the
    # stored background frame under it, "none" is the paper's raw mean colour of the frame
    light: str = "platform"
    # the platform's R, G, B under the reference light (the lab board as rendered), what
    # "platform" light maps the background under each object to
    platform: tuple = (208, 204, 196)
    # "outside" also corrects the light change between the background and the frame exposures,
    # measured on the platform pixels outside every object; "none" does not (only with "platform")
    drift: str = "outside"
    # shadows: a pixel darker than the background by at most shadow_depth / 256 of its level,
    # with the chromaticity of the background (each channel's share of 3x3 sums within
    # shadow_chroma / 256), is a shadow on the platform, not foreground (depth 0: none)
    shadow_depth: int = 144
    shadow_chroma: int = 16
    # colour: foreground also where the chromaticity changes by more than colour / 256
    # (`fruit_pixels.chromatic`), however small the change of level (0: off)
    colour: int = 24
    # how touching fruits are split: "dynamics" erodes up to `separation` levels and keeps a core
    # per branch of the erosion tree lasting `dynamic` levels, flooded back level by level
    # (fruit_segmentation.separate_by_dynamics); "depth" keeps the cores of exactly `separation`
    # erosions, grown back as many steps (fruit_segmentation.separate, the earlier front end)
    split: str = "dynamics"
    dynamic: int = 2              # levels a branch of the erosion tree must last to be a fruit of its own
    # the erosion of split "dynamics": "octagon" (cross and square in turn) or "square" (3x3 only)
    distance: str = "octagon"
    smooth: int = 1               # 1: foreground and shadow tests on 3x3 sums of Y (0: per pixel)
    rim: int = 3                  # outer pixel rings of each object left out of its colour sums
    # the shadow test's chromaticity on (2 r + 1)^2 sums: 1 the 3x3 sums, 2 the 5x5 sums (less noise,
    # keeps more of a pale fruit but lets more real shadow bridge touching fruits; not the default)
    shadow_radius: int = 1
    # a pale fruit's outer part the shadow test took for shadow: up to `reclaim` 3x3 steps around
    # each object of the cleaned mask, a pixel of the difference test's foreground joins the object when
    # its chromaticity is nearer the object's than the background's (`fruit_segmentation.reclaim`; 0: off)
    reclaim: int = 6
    # a branch of the erosion tree must reach this level to be a fruit of its own ("dynamics"):
    # the thinnest fruit's core (a grape's reaches 5 at 320 x 240); a bract or a stalk cut off
    # at a notch does not
    core: int = 5
    # pieces of one pale fruit cut apart at a notch, joined again (`fruit_segmentation.join`): two
    # touching regions whose neck reaches `join` % of the thinner one's deepest level and whose
    # colours differ by at most join_hue degrees, join_saturation and join_value (0..255); 0: off
    join: int = 60
    join_hue: int = 8
    join_saturation: int = 12
    join_value: int = 16

    def __post_init__(self):
        if self.light not in LIGHTS:
            raise UserError(f"features.light: {self.light!r} is not one of {', '.join(LIGHTS)}")
        if self.split not in SPLITS:
            raise UserError(f"features.split: {self.split!r} is not one of {', '.join(SPLITS)}")
        if self.distance not in DISTANCES:
            raise UserError(f"features.distance: {self.distance!r} is not one of {', '.join(DISTANCES)}")
        if self.smooth not in (0, 1):
            raise UserError(f"features.smooth: 0 or 1, not {self.smooth!r}")
        if self.drift not in DRIFTS:
            raise UserError(f"features.drift: {self.drift!r} is not one of {', '.join(DRIFTS)}")
        if len(tuple(self.platform)) != 3 or not all(isinstance(v, int) and 0 < v <= 255 for v in self.platform):
            raise UserError(f"features.platform: three integers 1..255 (R, G, B), not {self.platform!r}")
        for name in ("threshold", "erosions", "dilations", "min_area", "fraction_bits", "separation", "shadow_depth",
                     "shadow_chroma", "colour", "dynamic", "rim", "shadow_radius", "reclaim", "core", "join",
                     "join_hue", "join_saturation", "join_value"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 0:
                raise UserError(f"features.{name}: a whole number >= 0, not {getattr(self, name)!r}")
        if self.shadow_radius not in (1, 2):
            raise UserError(f"features.shadow_radius: 1 or 2, not {self.shadow_radius!r}")


@dataclass
class Rows:
    values: np.ndarray                       # (N, len(FEATURES)) int64
    labels: np.ndarray                       # (N,) class indices
    scenes: list[str]                        # the scene of each row
    misses: list[str] = field(default_factory=list)       # "scene: kind (no object)" / "(merged with N others)"
    unlabelled: list[str] = field(default_factory=list)   # "scene: box" of objects holding no fruit's centre
    skipped: list[str] = field(default_factory=list)      # "path: reason" of scenes that could not be read
    unknown: list[tuple[str, str]] = field(default_factory=list)   # (scene, kind) of fruits of a kind not asked for
    missed_labels: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))   # the kind of each miss
    scenes_read: int = 0


def scene_objects(background_bgr: np.ndarray, frame_bgr: np.ndarray, front: FrontEnd) -> tuple[np.ndarray, list]:
    """The object labels image and the integer features of every object (fruit_vision's rows)."""
    if background_bgr.shape != frame_bgr.shape:
        raise UserError(f"background {background_bgr.shape[:2]} and frame {frame_bgr.shape[:2]} differ in size")
    rgb = np.ascontiguousarray(frame_bgr[:, :, ::-1])
    background = np.ascontiguousarray(background_bgr[:, :, ::-1])
    y_frame, y_background = fruit_pixels.luma(rgb), fruit_pixels.luma(background)
    if front.smooth:
        y_frame, y_background = fruit_pixels.box3(y_frame), fruit_pixels.box3(y_background)
    difference = fruit_pixels.foreground(y_frame, y_background, front.threshold)
    found = difference.copy()
    if front.shadow_depth:
        found &= 1 - fruit_pixels.shadow(rgb, background, y_frame, y_background, front.shadow_depth,
                                         front.shadow_chroma, front.shadow_radius)
    if front.colour:
        found |= fruit_pixels.chromatic(rgb, background, front.colour)
    mask = fruit_pixels.dilate(fruit_pixels.erode(found, front.erosions), front.dilations)
    if front.reclaim:
        grown = fruit_segmentation.reclaim(fruit_segmentation.objects(mask, 1), rgb, background,
                                           difference & (mask == 0), front.reclaim)
        mask = (grown > 0).astype(np.uint8)
    if front.split == "depth":
        labels = fruit_segmentation.separate(mask, front.separation, front.min_area)
    else:
        labels = fruit_segmentation.separate_by_dynamics(mask, front.separation, front.dynamic, front.min_area,
                                                         front.distance, front.core)
    rows = _rows(labels, rgb, background, found, mask, front)
    if front.join and front.split == "dynamics":
        joined = fruit_segmentation.join(labels, mask, [(r["hue"], r["saturation"], r["value"]) for r in rows],
                                         front.join, (front.join_hue, front.join_saturation, front.join_value),
                                         front.distance)
        if joined.max(initial=0) < labels.max(initial=0):
            labels, rows = joined, _rows(joined, rgb, background, found, mask, front)
    return labels, rows


def _rows(labels, rgb, background, found, mask, front: FrontEnd) -> list[dict]:
    """fruit_vision's feature rows of the labelled objects under the front end's light setting."""
    if front.light == "none":
        return fruit_vision.features(labels, rgb, front.fraction_bits, rim=front.rim)
    outside = (found == 0) & (mask == 0) if front.drift == "outside" else None
    return fruit_vision.features(labels, rgb, front.fraction_bits, background, tuple(front.platform), outside,
                                 front.rim)


def scene_features(background_bgr: np.ndarray, frame_bgr: np.ndarray, front: FrontEnd) -> list[dict]:
    """The integer features of every object on the platform."""
    return scene_objects(background_bgr, frame_bgr, front)[1]


def _owner(labels: np.ndarray, rows: list[dict], centre) -> int:
    """The object holding a fruit's centre: the one under it, else the one box around it (a
    crescent's centre lies outside its own pixels), else 0."""
    x, y = int(round(centre[0])), int(round(centre[1]))
    if 0 <= y < labels.shape[0] and 0 <= x < labels.shape[1] and labels[y, x]:
        return int(labels[y, x])
    around = [r["label"] for r in rows if r["box"][0] <= centre[0] < r["box"][2] and r["box"][1] <= centre[1] < r["box"][3]]
    return around[0] if len(around) == 1 else 0


def _image(folder: Path, stem: str) -> Path:
    """The folder's `stem`.<jpg|jpeg|png|bmp> (any case), the first of those suffixes present."""
    present = {p.suffix.lower(): p for p in sorted(folder.iterdir()) if p.stem == stem and p.is_file()}
    for suffix in IMAGE_SUFFIXES:
        if suffix in present:
            return _inside(folder, present[suffix])
    raise UserError(f"no {stem} image ({', '.join(stem + s for s in IMAGE_SUFFIXES)})")


def _inside(folder: Path, path: Path) -> Path:
    """`path`, unless it is a link leading out of its scene folder (a scene's files are its own)."""
    if path.is_symlink() and not path.resolve().is_relative_to(folder.resolve()):
        raise UserError(f"{path.name} is a link out of the scene folder; refusing to follow it")
    return path


def _truth(folder: Path, kinds: list[str]) -> list[dict]:
    """The labelled fruits of labels.json, checked: each {"kind": a name, "centre": [x, y] finite}.
    A kind not in `kinds` is kept (the caller leaves that fruit out and says so, once per kind)."""
    try:
        objects = json.loads(_inside(folder, folder / "labels.json").read_text())["objects"]
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as exc:
        raise UserError(f"{NOT_LABELS} ({type(exc).__name__}: {str(exc)[:200]})") from None
    except RecursionError:
        raise UserError(f"{NOT_LABELS} (nested too deeply to read)") from None
    if not isinstance(objects, list):
        raise UserError(f"{NOT_LABELS} (objects is not a list)")
    for i, o in enumerate(objects):
        centre = o.get("centre") if isinstance(o, dict) else None
        if not (isinstance(centre, list) and len(centre) == 2
                and all(isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)
                        for v in centre)):
            raise UserError(f"{NOT_LABELS} (object {i} has no centre [x, y] of two finite numbers)")
        if not isinstance(o.get("kind"), str):
            raise UserError(f"{NOT_LABELS} (object {i}'s kind {quote(o.get('kind'))} is not a name)")
    return objects


def skipped_lines(skipped: list[str]) -> list[str]:
    """The lines that report skipped scenes: one per scene, but those whose labels.json is not a
    labels file at all (another tool's format, say) in one line with their count and the form."""
    malformed = [line for line in skipped if NOT_LABELS in line]
    lines = [f"skipped {line}" for line in skipped if NOT_LABELS not in line]
    if len(malformed) == 1:
        lines.append(f"skipped {malformed[0]}; a labels.json holds {LABELS_FORM}")
    elif malformed:
        lines.append(f"skipped {len(malformed)} scenes whose labels.json is {NOT_LABELS} (first: {malformed[0]}); "
                     f"each holds {LABELS_FORM} (see datasets/README.md)")
    return lines


def unknown_kind_counts(unknown: list[tuple[str, str]]) -> dict[str, int]:
    """How many fruits of each unknown kind name (at most 20 names, each cut to 60 characters)."""
    return dict(Counter(kind[:MOST] for _, kind in unknown).most_common(20))


def unknown_kind_lines(unknown: list[tuple[str, str]], kinds: list[str]) -> list[str]:
    """One line per kind name not among `kinds`: how many fruits, a did-you-mean, the kinds."""
    lines = []
    for kind, count in Counter(kind for _, kind in unknown).most_common():
        scenes = sorted({scene for scene, k in unknown if k == kind})
        close = difflib.get_close_matches(kind, kinds, n=1, cutoff=0.6)
        lines.append(f"{count} fruits of kind {quote(kind)} in {len(scenes)} scenes (first {scenes[0]}) are not "
                     f"among data.kinds" + (f" (did you mean {close[0]!r}?)" if close else "")
                     + f"; left out of every figure, the scenes' other fruits kept; kinds: {', '.join(kinds)}")
    return lines


def is_scene(folder: Path) -> bool:
    """Whether `folder` is a scene folder: it holds a labels.json, a background or a frame."""
    return folder.is_dir() and any((p.name == "labels.json" or p.stem in ("background", "frame"))
                                   for p in folder.iterdir())


def scene_names(root: Path) -> list[str]:
    """The scene folders under `root`, sorted by name: every folder holding a labels.json, a
    background or a frame (one missing the others is then reported as skipped, not ignored)."""
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"{root}: no such folder of scenes")
    names = sorted(p.name for p in root.iterdir() if is_scene(p))
    if not names:
        raise UserError(f"{root}: no scene folders (each needs background, frame and labels.json; "
                        f"see datasets/README.md)")
    return names


def read_scene(folder: Path, kinds: list[str], max_pixels: int = DEFAULT_MAX_PIXELS):
    """(labelled fruits, background BGR, frame BGR) of one scene folder; UserError (without the
    folder's name) when it cannot be used. Each image's header is read first (`limits.image_pixels`)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError("not a folder")
    truth = _truth(folder, kinds)
    pair = []
    for stem in ("background", "frame"):
        image, problem = read_image(_image(folder, stem), max_pixels)
        if problem:
            raise UserError(problem.replace(f"{folder}/", "", 1))
        pair.append(image)
    if pair[0].shape != pair[1].shape:
        raise UserError(f"background {pair[0].shape[1]} x {pair[0].shape[0]} and frame {pair[1].shape[1]} x "
                        f"{pair[1].shape[0]} pixels differ in size")
    return truth, pair[0], pair[1]


def _scene_rows(job) -> dict:
    """One scene's rows, misses and unlabelled objects, or the reason it was skipped."""
    folder, name, kinds, front, max_pixels = job
    try:
        truth, background, frame = read_scene(folder, kinds, max_pixels)
        image, found = scene_objects(background, frame, front)
    except (UserError, OSError) as exc:
        return {"skipped": f"{folder}: {exc}"}
    except cv2.error:               # an image OpenCV decodes but cannot process: this scene only
        return {"skipped": f"{folder}: OpenCV could not process its images"}
    values, labels, misses, missed, unlabelled = [], [], [], [], []
    owners = [_owner(image, found, t["centre"]) for t in truth]
    known = [t["kind"] in kinds for t in truth]
    for row in found:
        inside = [i for i, owner in enumerate(owners) if owner == row["label"]]
        named = [i for i in inside if known[i]]
        if len(inside) == 1 and named:
            values.append([row[f] for f in FEATURES])
            labels.append(kinds.index(truth[inside[0]]["kind"]))
        elif not inside:
            unlabelled.append(f"{name}: {row['box']}")
        elif named:                 # an object of an unknown kind alone is neither scored nor extra
            misses += [f"{name}: {truth[i]['kind']} (merged with {len(inside) - 1} others)" for i in named]
            missed += [kinds.index(truth[i]["kind"]) for i in named]
    lost = [t for t, owner, k in zip(truth, owners, known) if owner == 0 and k]
    misses += [f"{name}: {t['kind']} (no object)" for t in lost]
    missed += [kinds.index(t["kind"]) for t in lost]
    unknown = [(name, t["kind"]) for t, k in zip(truth, known) if not k]
    return {"values": values, "labels": labels, "misses": misses, "missed": missed, "unlabelled": unlabelled,
            "unknown": unknown}


def labelled_rows(root: Path, kinds: list[str], front: FrontEnd, scenes: list[str] | None = None,
                  max_pixels: int = DEFAULT_MAX_PIXELS, workers: int = 1) -> Rows:
    """Feature rows of every (or each named) scene under `root`, labelled from labels.json;
    misses, unlabelled objects and skipped scenes as the module text says. `workers`
    processes share the scenes (0: one per CPU core); the rows come in scene order."""
    root = Path(root)
    names = scenes if scenes is not None else scene_names(root)
    jobs = [(root / name, name, list(kinds), front, max_pixels) for name in names]
    rows = Rows(np.zeros((0, len(FEATURES)), np.int64), np.zeros(0, np.int64), [])
    values, labels, missed = [], [], []
    for name, done in zip(names, ordered_map(_scene_rows, jobs, workers, "fruit front end")):
        if "skipped" in done:
            rows.skipped.append(done["skipped"])
            continue
        values += done["values"]
        labels += done["labels"]
        rows.scenes += [name] * len(done["labels"])
        rows.misses += done["misses"]
        rows.unlabelled += done["unlabelled"]
        rows.unknown += done["unknown"]
        missed += done["missed"]
    rows.values = np.asarray(values, np.int64).reshape(-1, len(FEATURES))
    rows.labels = np.asarray(labels, np.int64)
    rows.missed_labels = np.asarray(missed, np.int64)
    rows.scenes_read = len(names) - len(rows.skipped)
    return rows
