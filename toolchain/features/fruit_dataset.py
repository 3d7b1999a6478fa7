"""A folder of sorting-platform scene pairs as labelled feature rows for the threshold classifier.

Each scene folder holds `background.jpg`, `frame.jpg` and `labels.json` (the layout of
`data.fruit_scenes.write_dataset`). `scene_features` runs the integer front end
(`features.fruit_vision`) on one pair; `labelled_rows` runs it on every scene and gives each
object found the label of the one labelled fruit whose centre it holds (the object under the
centre, else the one box around it). An object
with no such fruit, or with several (touching fruits the scan could not separate), is left
unlabelled and counted; a labelled fruit no object holds is a miss (it counts as an error in
the accuracy, as a fruit the sorter would not pick).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from toolchain.errors import UserError
from toolchain.features import fruit_vision

FEATURES = ("hue", "saturation", "value", "roundness", "eccentricity", "ratio")


@dataclass(frozen=True)
class FrontEnd:
    threshold: int = 20           # |Y_frame - Y_background| above this is foreground
    erosions: int = 1
    dilations: int = 1
    min_area: int = 60            # pixels; smaller objects are noise
    fraction_bits: int = 8        # of ratio and eccentricity


@dataclass
class Rows:
    values: np.ndarray                       # (N, len(FEATURES)) int64
    labels: np.ndarray                       # (N,) class indices
    scenes: list[str]                        # the scene of each row
    misses: list[str] = field(default_factory=list)       # "scene: kind" of fruits no object holds
    unlabelled: list[str] = field(default_factory=list)   # "scene: box" of objects with 0 or 2+ fruits


def _read(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise UserError(f"{path}: not a readable image")
    return image


def scene_objects(background_bgr: np.ndarray, frame_bgr: np.ndarray, front: FrontEnd) -> tuple[np.ndarray, list]:
    """The object labels image and the integer features of every object (fruit_vision's rows)."""
    if background_bgr.shape != frame_bgr.shape:
        raise UserError(f"background {background_bgr.shape[:2]} and frame {frame_bgr.shape[:2]} differ in size")
    rgb = np.ascontiguousarray(frame_bgr[:, :, ::-1])
    mask = fruit_vision.foreground(fruit_vision.luma(rgb), fruit_vision.luma(background_bgr[:, :, ::-1]),
                                   front.threshold)
    mask = fruit_vision.dilate(fruit_vision.erode(mask, front.erosions), front.dilations)
    labels = fruit_vision.objects(mask, front.min_area)
    return labels, fruit_vision.features(labels, rgb, front.fraction_bits)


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


def labelled_rows(root: Path, kinds: list[str], front: FrontEnd, scenes: list[str] | None = None) -> Rows:
    """Feature rows of every (or each named) scene under `root`, labelled from labels.json."""
    root = Path(root)
    names = scenes if scenes is not None else sorted(p.name for p in root.iterdir() if (p / "labels.json").is_file())
    values, labels, where, misses, unlabelled = [], [], [], [], []
    for name in names:
        folder = root / name
        try:
            truth = json.loads((folder / "labels.json").read_text())["objects"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise UserError(f"{folder / 'labels.json'}: not a labels file ({exc})") from None
        image, found = scene_objects(_read(folder / "background.jpg"), _read(folder / "frame.jpg"), front)
        owners = [_owner(image, found, t["centre"]) for t in truth]
        held = set()
        for row in found:
            inside = [i for i, owner in enumerate(owners) if owner == row["label"]]
            if len(inside) != 1 or truth[inside[0]]["kind"] not in kinds:
                unlabelled.append(f"{name}: {row['box']}")
                held.update(inside)
                continue
            held.add(inside[0])
            values.append([row[f] for f in FEATURES])
            labels.append(kinds.index(truth[inside[0]]["kind"]))
            where.append(name)
        misses += [f"{name}: {t['kind']}" for i, t in enumerate(truth) if i not in held]
    return Rows(np.asarray(values, np.int64).reshape(-1, len(FEATURES)), np.asarray(labels, np.int64), where,
                misses, unlabelled)
