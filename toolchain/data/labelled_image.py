"""One labelled detection image, and the checks every label reader makes before it builds one.

The readers of the formats users have (`yolo_labels`, `labelme_labels`, `coco_labels`) each
return `(samples, problems)`: a list of `LabelledImage` (an image path, its boxes as
normalised cx, cy, w, h and their class ids) and a list of one-line problems, each of the
form `file:line: what is wrong (image skipped)` (JSON files name the entry, `shapes[2]`,
instead of a line). An image with anything wrong in its labels is skipped as a whole and
reported, never used with part of its objects missing: a detector taught that an unlabelled
object is background learns to miss it. What is wrong with a dataset as a whole (no
data.yaml, no such split, a COCO file that is not JSON) raises `UserError` instead.

What counts as wrong: a class id out of range or a label name not in the class list; a box
outside the image by more than `TOLERANCE` of the image size (overhang within it, usual
from annotation tools, is clipped); a box without width or height; a malformed line or
JSON entry; a missing or unreadable image, or one whose size differs from what the label
file declares; and a path in a label file that leads outside the dataset folder.

Paths in label files (YOLO list files, Labelme `imagePath`, COCO `file_name`) are data, not
configuration: they are resolved (symbolic links followed) and must stay inside the
dataset folder, so a label file cannot make us read, copy or link `/etc/passwd`. Backslashes
count as folder separators (Labelme on Windows writes them). The dataset folder itself is
what the user named (and a data.yaml `path:` key).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path, PureWindowsPath

import numpy as np

from toolchain.data.image_folder import IMAGE_SUFFIXES, read_image
from toolchain.parallel import ordered_map

TOLERANCE = 0.01      # how far a box may overhang the image, fraction of its width / height, before it is an error
SKIPPED = " (image skipped)"


@dataclass
class LabelledImage:
    image: Path                 # resolved path of the image file
    boxes: np.ndarray           # (M, 4) float32: cx, cy, w, h as fractions of the image width / height
    classes: np.ndarray         # (M,) int64 class ids, indices into the dataset's names
    width: int | None = None    # pixels, where known (declared by the labels or read from the image)
    height: int | None = None


class BadLabel(Exception):
    """What is wrong with one image's labels, already prefixed with file and line."""


# ---- paths ----------------------------------------------------------------------------------

def inside_folder(folder: Path, text, base: Path) -> Path:
    """A path from a label file, resolved against `base`; it must lead to a place inside `folder`."""
    if not isinstance(text, str) or not text.strip():
        raise BadLabel("empty path")
    raw = text.strip().replace("\\", "/")
    absolute = raw.startswith("/") or bool(PureWindowsPath(text.strip()).drive)
    try:
        resolved = (Path(raw) if absolute else base / raw).resolve()
    except (OSError, ValueError, RuntimeError):        # NUL bytes, symlink loops
        raise BadLabel(f"{text!r} is not a usable path") from None
    if not resolved.is_relative_to(folder):
        raise BadLabel(f"{text!r} leads outside the dataset folder {folder}; refused")
    return resolved


def image_files(folder: Path, top: Path) -> tuple[list[Path], list[str]]:
    """(images under `folder` sorted, problems): a link that leads outside `top` is refused and reported."""
    found, problems = [], []
    for path in sorted(folder.rglob("*")):
        if path.suffix.lower() in IMAGE_SUFFIXES and path.is_file():
            resolved = path.resolve()
            if resolved.is_relative_to(top):
                found.append(resolved)
            else:
                problems.append(f"{path}: a link that leads outside the dataset folder {top}; refused{SKIPPED}")
    return found, problems


# ---- boxes ----------------------------------------------------------------------------------

def normalised_box(where: str, x0: float, y0: float, x1: float, y1: float, width: float, height: float) -> list:
    """cx, cy, w, h as fractions of the image from corners in the same units as width / height."""
    values = (x0, y0, x1, y1)
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values):
        raise BadLabel(f"{where}: coordinates {list(values)} are not all numbers")
    if x1 <= x0 or y1 <= y0:
        raise BadLabel(f"{where}: box ({_fmt(x0)}, {_fmt(y0)}) - ({_fmt(x1)}, {_fmt(y1)}) has no width or height")
    slack_x, slack_y = TOLERANCE * width, TOLERANCE * height
    if x0 < -slack_x or y0 < -slack_y or x1 > width + slack_x or y1 > height + slack_y:
        raise BadLabel(f"{where}: box ({_fmt(x0)}, {_fmt(y0)}) - ({_fmt(x1)}, {_fmt(y1)}) lies outside the "
                   f"{_fmt(width)} x {_fmt(height)} image")
    x0, x1 = min(max(x0, 0.0), width), min(max(x1, 0.0), width)
    y0, y1 = min(max(y0, 0.0), height), min(max(y1, 0.0), height)
    if x1 <= x0 or y1 <= y0:
        raise BadLabel(f"{where}: box lies on the image border, no width or height inside the image")
    return [(x0 + x1) / 2 / width, (y0 + y1) / 2 / height, (x1 - x0) / width, (y1 - y0) / height]


def _fmt(value: float) -> str:
    return f"{value:g}"


def sample_from_rows(image: Path, rows: list, width=None, height=None) -> LabelledImage:
    boxes = np.array([r[1:] for r in rows], np.float32).reshape(-1, 4)
    return LabelledImage(image, boxes, np.array([r[0] for r in rows], np.int64), width, height)


# ---- images and their declared sizes -------------------------------------------------------

def _image_size(job: tuple) -> tuple:
    """(width, height, None) of a readable image, or (None, None, why not); `job` is (path, max pixels).

    `read_image` refuses an image above the limit from its header, before decoding. The size
    is then the decoded one, not the header's: OpenCV turns a JPEG, PNG or TIFF by its EXIF
    orientation, and the boxes are on the image as it is decoded for training.
    """
    image, problem = read_image(*job)
    return (None, None, problem) if image is None else (image.shape[1], image.shape[0], None)


def image_sizes(paths: list, check_images: bool, workers: int, max_pixels: int) -> list:
    if not check_images:
        return [(None, None, None)] * len(paths)
    return ordered_map(_image_size, [(path, max_pixels) for path in paths], workers, "check images")


def checked_samples(parsed: list, problems: list, check_images: bool, workers: int, max_pixels: int, declared: str) -> list:
    """Samples from (label file, image, declared size, absolute-corner rows): sizes checked, boxes normalised."""
    samples = []
    sizes = image_sizes([p[1] for p in parsed], check_images, workers, max_pixels)
    for (source, image, width, height, rows), (real_width, real_height, problem) in zip(parsed, sizes):
        try:
            if problem:
                raise BadLabel(f"{source}: {problem}")
            if real_width is not None:
                if width is not None and (width, height) != (real_width, real_height):
                    raise BadLabel(f"{source}: {declared} is {width} x {height} but the image is "
                               f"{real_width} x {real_height}")
                width, height = real_width, real_height
            if width is None:
                raise BadLabel(f"{source}: no image size given ({declared}) and images are not read")
            boxes = [[row[0]] + normalised_box(row[5], *row[1:5], width, height) for row in rows]
        except BadLabel as bad:
            problems.append(f"{bad}{SKIPPED}")
            continue
        samples.append(sample_from_rows(image, boxes, width, height))
    return samples


# ---- JSON label files (Labelme, COCO) ------------------------------------------------------

def read_json(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8-sig"))
    except UnicodeDecodeError:
        raise BadLabel(f"{path}: not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise BadLabel(f"{path}:{exc.lineno}: not valid JSON: {exc.msg}") from None
    except OSError as exc:
        raise BadLabel(f"{path}: cannot read: {exc.strerror}") from None


def entry_image(where: str, entry: dict, keys: tuple, folder: Path, base: Path,
                 missing_from: Path | None = None) -> tuple:
    """(image, declared width, height) of a JSON entry (Labelme file, COCO image) that names its image.

    `keys` are the entry's (path, width, height) keys. The path, relative to `base`, must lead
    to an image file inside `folder`; the size may be left out, else both are positive whole
    numbers. `missing_from`, where given, is named when the image is not there.
    """
    path_key, width_key, height_key = keys
    try:
        image = inside_folder(folder, entry.get(path_key), base)
    except BadLabel as bad:
        raise BadLabel(f"{where}: {path_key}: {bad}") from None
    if not image.is_file():
        searched = f" in {missing_from}" if missing_from is not None else ""
        raise BadLabel(f"{where}: {path_key}: {entry[path_key]!r}: no such image{searched}")
    width, height = entry.get(width_key), entry.get(height_key)
    if width is not None or height is not None:
        if not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in (width, height)):
            raise BadLabel(f"{where}: {width_key} / {height_key} must be positive whole numbers, "
                       f"not {width!r} / {height!r}")
    return image, width, height

