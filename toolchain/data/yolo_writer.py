"""Samples written as a YOLO dataset: images linked or copied, one label file each, a data.yaml.

`convert_to_yolo` writes what any reader (`yolo_labels`, `labelme_labels`, `coco_labels`)
gave, in the layout that `toolchain.data.bin_scenes` renders and Darknet and Ultralytics
train from. Every YOLO label file the toolchain writes, rendered or converted, is
`yolo_label_text`'s.
"""

from __future__ import annotations

import os
import re
import shutil
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import yaml

from toolchain.artifacts import staged_folder
from toolchain.data.labelled_image import LabelledImage
from toolchain.errors import UserError


def convert_to_yolo(samples, names: list, out_root: Path, split: str = "train", link: bool = True,
                    source: str = "") -> dict:
    """Write samples as a YOLO dataset at `out_root`; return its card (also written as data.yaml).

    `samples` is a list (written as `split`) or a {split: list} mapping, to write several splits
    at once: the whole folder is written beside its final place and moved in when complete,
    replacing what was there. Images are hard-linked where the file system allows (no copy,
    no extra space; the source files must then not be edited in place), else copied. They keep
    their file names; names that clash within a split (`a.jpg` from two folders, or `a.jpg`
    beside `a.png`, which would share a label file) get `_1`, `_2` ... appended.
    """
    splits = dict(samples) if isinstance(samples, Mapping) else {split: list(samples)}
    names = [str(n) for n in names]
    for name in splits:
        if not re.fullmatch(r"[A-Za-z0-9_-]+", name):
            raise UserError(f"split name {name!r}: use letters, digits, '-' and '_' only")
    out_root = Path(out_root)
    card = {
        "dataset": out_root.name,
        "what": f"converted to YOLO by toolchain{' from ' + source if source else ''}",
        "names": names,
        "nc": len(names),
        **{name: f"images/{name}" for name in splits},
        "images": {name: len(items) for name, items in splits.items()},
    }
    with staged_folder(out_root) as tmp:
        for name, items in splits.items():
            _write_split(tmp, name, items, len(names), link)
        (tmp / "data.yaml").write_text(yaml.safe_dump(card, sort_keys=False, default_flow_style=None))
    return card


def _write_split(root: Path, split: str, samples: list, count: int, link: bool) -> None:
    """One split's images (linked or copied, clashing names made unique) and label files under `root`."""
    images, labels = root / "images" / split, root / "labels" / split
    images.mkdir(parents=True)
    labels.mkdir(parents=True)
    taken = set()
    for sample in samples:
        stem = _free_stem(sample.image.stem, taken)
        _link_or_copy(sample.image, images / (stem + sample.image.suffix), link)
        (labels / f"{stem}.txt").write_text(_label_text(sample, count))


def _free_stem(stem: str, taken: set) -> str:
    candidate, n = stem, 0
    while candidate.casefold() in taken:        # case-folded: Windows and macOS file systems ignore case
        n += 1
        candidate = f"{stem}_{n}"
    taken.add(candidate.casefold())
    return candidate


def _link_or_copy(source: Path, target: Path, link: bool) -> None:
    if link:
        try:
            os.link(source, target)
            return
        except OSError:                         # another file system, or links not allowed: copy instead
            pass
    shutil.copyfile(source, target)


def _label_text(sample: LabelledImage, count: int) -> str:
    """The label file of a sample, whose class ids must lie in 0..count - 1 (a bug upstream if not)."""
    boxes, classes = np.asarray(sample.boxes).reshape(-1, 4), np.asarray(sample.classes).reshape(-1)
    if len(boxes) != len(classes):
        raise ValueError(f"{sample.image}: {len(boxes)} boxes but {len(classes)} class ids")
    if len(classes) and (classes.min() < 0 or classes.max() >= count):
        raise ValueError(f"{sample.image}: class ids {classes.tolist()} outside 0..{count - 1}")
    return yolo_label_text(classes, boxes)


def yolo_label_text(classes, boxes) -> str:
    """A YOLO label file: one `class cx cy w h` line per box (normalised, 6 decimals), in the given order.

    Every YOLO writer goes through here, so rendered and converted datasets format alike.
    """
    # float64, never float32: the scenes' boxes are float64 fractions, and rounding them to
    # float32 first would change some sixth decimals.
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    return "".join(f"{int(c)} {cx:.6f} {cy:.6f} {w:.6f} {h:.6f}\n" for c, (cx, cy, w, h) in zip(classes, boxes))
