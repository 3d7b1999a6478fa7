"""Detection datasets in the formats users have (YOLO, Labelme, COCO), read into one sample type.

Every reader returns `(samples, problems)`: a list of `LabelledImage` (an image path, its boxes
as normalised cx, cy, w, h and their class ids) and a list of one-line problems, each of the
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

`convert_to_yolo` writes samples from any reader as a YOLO dataset (the layout that
`toolchain.data.bin_scenes` renders and Darknet and Ultralytics train from).
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path, PureWindowsPath

import numpy as np
import yaml

from toolchain.artifacts import staged_folder
from toolchain.data.image_folder import DEFAULT_MAX_PIXELS, IMAGE_SUFFIXES, read_image
from toolchain.errors import UserError
from toolchain.messages import quote
from toolchain.parallel import ordered_map
from toolchain.yaml_lines import key_lines

TOLERANCE = 0.01      # how far a box may overhang the image, fraction of its width / height, before it is an error
SKIPPED = " (image skipped)"
# Fewest and most points of the Labelme shapes that enclose an area. Labelme writes a rectangle's two
# corners (other tools all four); a mask's two points are its box corners.
LABELME_POINTS = {"rectangle": (2, 4), "polygon": (3, 10**9), "circle": (2, 2), "mask": (2, 2)}


@dataclass
class LabelledImage:
    image: Path                 # resolved path of the image file
    boxes: np.ndarray           # (M, 4) float32: cx, cy, w, h as fractions of the image width / height
    classes: np.ndarray         # (M,) int64 class ids, indices into the dataset's names
    width: int | None = None    # pixels, where known (declared by the labels or read from the image)
    height: int | None = None


class _Bad(Exception):
    """What is wrong with one image's labels, already prefixed with file and line."""


# ---- paths ----------------------------------------------------------------------------------

def _inside(folder: Path, text, base: Path) -> Path:
    """A path from a label file, resolved against `base`; it must lead to a place inside `folder`."""
    if not isinstance(text, str) or not text.strip():
        raise _Bad("empty path")
    raw = text.strip().replace("\\", "/")
    absolute = raw.startswith("/") or bool(PureWindowsPath(text.strip()).drive)
    try:
        resolved = (Path(raw) if absolute else base / raw).resolve()
    except (OSError, ValueError, RuntimeError):        # NUL bytes, symlink loops
        raise _Bad(f"{text!r} is not a usable path") from None
    if not resolved.is_relative_to(folder):
        raise _Bad(f"{text!r} leads outside the dataset folder {folder}; refused")
    return resolved


def _image_files(folder: Path, top: Path) -> tuple[list[Path], list[str]]:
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

def _normalised_box(where: str, x0: float, y0: float, x1: float, y1: float, width: float, height: float) -> list:
    """cx, cy, w, h as fractions of the image from corners in the same units as width / height."""
    values = (x0, y0, x1, y1)
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values):
        raise _Bad(f"{where}: coordinates {list(values)} are not all numbers")
    if x1 <= x0 or y1 <= y0:
        raise _Bad(f"{where}: box ({_fmt(x0)}, {_fmt(y0)}) - ({_fmt(x1)}, {_fmt(y1)}) has no width or height")
    slack_x, slack_y = TOLERANCE * width, TOLERANCE * height
    if x0 < -slack_x or y0 < -slack_y or x1 > width + slack_x or y1 > height + slack_y:
        raise _Bad(f"{where}: box ({_fmt(x0)}, {_fmt(y0)}) - ({_fmt(x1)}, {_fmt(y1)}) lies outside the "
                   f"{_fmt(width)} x {_fmt(height)} image")
    x0, x1 = min(max(x0, 0.0), width), min(max(x1, 0.0), width)
    y0, y1 = min(max(y0, 0.0), height), min(max(y1, 0.0), height)
    if x1 <= x0 or y1 <= y0:
        raise _Bad(f"{where}: box lies on the image border, no width or height inside the image")
    return [(x0 + x1) / 2 / width, (y0 + y1) / 2 / height, (x1 - x0) / width, (y1 - y0) / height]


def _fmt(value: float) -> str:
    return f"{value:g}"


def _sample(image: Path, rows: list, width=None, height=None) -> LabelledImage:
    boxes = np.array([r[1:] for r in rows], np.float32).reshape(-1, 4)
    return LabelledImage(image, boxes, np.array([r[0] for r in rows], np.int64), width, height)


def _image_size(job: tuple) -> tuple:
    """(width, height, None) of a readable image, or (None, None, why not); `job` is (path, max pixels).

    `read_image` refuses an image above the limit from its header, before decoding. The size
    is then the decoded one, not the header's: OpenCV turns a JPEG, PNG or TIFF by its EXIF
    orientation, and the boxes are on the image as it is decoded for training.
    """
    image, problem = read_image(*job)
    return (None, None, problem) if image is None else (image.shape[1], image.shape[0], None)


def _sizes(paths: list, check_images: bool, workers: int, max_pixels: int) -> list:
    if not check_images:
        return [(None, None, None)] * len(paths)
    return ordered_map(_image_size, [(path, max_pixels) for path in paths], workers, "check images")


# ---- YOLO -----------------------------------------------------------------------------------

# libyaml's loader where PyYAML has it (the same safe constructor, about 20 times faster: a
# data.yaml listing a hundred thousand names is read in a second, not a minute).
_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def _load_with_lines(text: str) -> tuple[object, dict]:
    """(contents, line of each top-level key) of YAML text, parsed once with the safe loader."""
    loader = _SAFE_LOADER(text)
    try:
        node = loader.get_single_node()
        config = loader.construct_document(node) if node is not None else None
    finally:
        loader.dispose()
    return config, key_lines(node, nested=False)[0]


def _data_yaml(root: Path) -> tuple[Path, Path, dict, dict]:
    """(data.yaml, dataset folder, its contents, line of each key)."""
    root = Path(root)
    yaml_path = root if root.is_file() else root / "data.yaml"
    if not yaml_path.is_file():
        raise UserError(f"{yaml_path}: no such file (a YOLO dataset folder holds a data.yaml with names and splits)")
    try:
        text = yaml_path.read_text(encoding="utf-8-sig")
        config, lines = _load_with_lines(text)
    except UnicodeDecodeError:
        raise UserError(f"{yaml_path}: not UTF-8 text") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f":{mark.line + 1}" if mark else ""
        raise UserError(f"{yaml_path}{line}: not valid YAML: {getattr(exc, 'problem', exc)}") from None
    if not isinstance(config, dict):
        raise UserError(f"{yaml_path}: expected a mapping with names and train / val / test entries")
    folder = yaml_path.parent.resolve()
    if config.get("path"):
        # `path:` names the dataset folder, relative to data.yaml's folder; it is the user's configuration.
        folder = (folder / str(config["path"])).resolve()
        if not folder.is_dir():
            raise UserError(f"{yaml_path}:{lines.get('path', 1)}: path: {config['path']!r}: no such folder")
    return yaml_path, folder, config, lines


def yolo_names(root: Path) -> list[str]:
    """Class names of a YOLO dataset (`names` as a list or an {id: name} mapping) from its data.yaml."""
    yaml_path, _, config, lines = _data_yaml(root)
    return _names(config, yaml_path, lines)


def _names(config: dict, yaml_path: Path, lines: dict) -> list[str]:
    where = f"{yaml_path}:{lines.get('names', 1)}: names"
    names = config.get("names")
    if isinstance(names, dict):
        try:
            ids = sorted(int(k) for k in names)
        except (TypeError, ValueError):
            raise UserError(f"{where}: the keys of a names mapping must be class ids 0, 1, 2 ...") from None
        if ids != list(range(len(names))):
            raise UserError(f"{where}: class ids must run 0..{len(names) - 1} without gaps, not {ids}")
        names = [names[k] if k in names else names[str(k)] for k in ids]
    if not isinstance(names, list) or not names or not all(isinstance(n, (str, int)) for n in names):
        raise UserError(f"{where}: expected a list of class names or an {{id: name}} mapping")
    names = [str(n) for n in names]
    repeated = sorted(n for n, count in Counter(names).items() if count > 1)
    if repeated:
        raise UserError(f"{where}: {', '.join(map(repr, repeated))[:80]} listed twice; class names must differ")
    if "nc" in config and config["nc"] != len(names):
        raise UserError(f"{yaml_path}:{lines.get('nc', 1)}: nc is {config['nc']} but names lists {len(names)} classes")
    return names


def _split_entries(config: dict, split: str, yaml_path: Path, folder: Path, lines: dict) -> list[Path]:
    entries = config.get(split)
    if entries is None:
        present = [s for s in ("train", "val", "test") if config.get(s)]
        raise UserError(f"{yaml_path}: no {split!r} entry (it has {', '.join(present) or 'no splits'})")
    where = f"{yaml_path}:{lines.get(split, 1)}: {split}"
    paths = []
    for entry in entries if isinstance(entries, list) else [entries]:
        try:
            path = _inside(folder, str(entry), folder)
        except _Bad as bad:
            # Roboflow exports write `train: ../train/images` for a folder beside data.yaml; so does
            # Ultralytics' reading of them.
            if not str(entry).startswith("../"):
                raise UserError(f"{where}: {bad}") from None
            try:
                path = _inside(folder, str(entry)[3:], folder)
            except _Bad:
                raise UserError(f"{where}: {bad}") from None
        if not path.exists():
            raise UserError(f"{where}: {entry!r}: no such folder or list file in {folder}")
        paths.append(path)
    return paths


def _label_file(image: Path, folder: Path) -> Path:
    """Where an image's label file is: its last `images` folder swapped for `labels`, else beside it."""
    parts = list(image.relative_to(folder).parts)
    for k in range(len(parts) - 2, -1, -1):
        if parts[k] == "images":
            parts[k] = "labels"
            break
    return (folder.joinpath(*parts)).with_suffix(".txt")


def _yolo_rows(label: Path, count: int, folder: Path) -> list:
    """[class, cx, cy, w, h] rows of a YOLO label file; a missing file is an image with no objects."""
    if not label.is_file():
        return []
    if not label.resolve().is_relative_to(folder):
        raise _Bad(f"{label}: a link that leads outside the dataset folder {folder}; refused")
    try:
        text = label.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise _Bad(f"{label}: not a text file") from None
    except OSError as exc:
        raise _Bad(f"{label}: cannot read: {exc.strerror}") from None
    rows = []
    for number, line in enumerate(text.splitlines(), 1):
        fields = line.split()
        if not fields:
            continue
        where = f"{label}:{number}"
        # `class cx cy w h`, or `class x1 y1 x2 y2 ...` (a polygon, as segmentation exports write).
        if len(fields) != 5 and (len(fields) < 7 or len(fields) % 2 == 0):
            raise _Bad(f"{where}: expected 'class cx cy w h' (or 'class x1 y1 x2 y2 ...'), got {len(fields)} fields")
        try:
            values = [float(v) for v in fields]
        except ValueError:
            raise _Bad(f"{where}: {quote(line.strip())} is not all numbers") from None
        if not all(math.isfinite(v) for v in values):
            raise _Bad(f"{where}: {quote(line.strip())} holds a value that is not finite")
        if not values[0].is_integer():
            raise _Bad(f"{where}: class id {fields[0]!r} is not a whole number")
        cls = int(values[0])
        if not 0 <= cls < count:
            raise _Bad(f"{where}: class {cls} is out of range 0..{count - 1}")
        if len(fields) == 5:
            cx, cy, w, h = values[1:]
            corners = (cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)
        else:
            xs, ys = values[1::2], values[2::2]
            corners = (min(xs), min(ys), max(xs), max(ys))
        try:
            rows.append([cls] + _normalised_box(where, *corners, 1.0, 1.0))
        except _Bad as bad:
            raise _Bad(f"{bad} (YOLO coordinates are fractions of the image size, 0..1)") from None
    return rows


def read_yolo(root: Path, split: str, check_images: bool = True, workers: int = 1,
              max_pixels: int = DEFAULT_MAX_PIXELS) -> tuple[list, list]:
    """Read one split of a YOLO dataset: `root` is its folder (holding data.yaml) or the data.yaml.

    A split entry is a folder of images (searched recursively) or a text file listing one image
    path per line, relative to that file's folder. Each image's labels are in the same place
    with its last `images` folder named `labels` and the suffix `.txt` (beside it when there is
    no `images` folder). An image without a label file has no objects, as Darknet and
    Ultralytics treat it. A `path:` key names the dataset folder (relative to data.yaml's
    folder); entries are relative to it, and `../x` that leaves it is read as `x` inside it
    (Roboflow exports). Label lines are `class cx cy w h` or a polygon `class x1 y1 x2 y2 ...`,
    whose box is taken. Class names: `yolo_names(root)`. With `check_images`, every image must
    decode and have at most `max_pixels` pixels (read from its header first).
    """
    yaml_path, folder, config, lines = _data_yaml(root)
    names = _names(config, yaml_path, lines)
    candidates, problems = [], []          # (image, where it was listed or None)
    for entry in _split_entries(config, split, yaml_path, folder, lines):
        if entry.is_dir():
            images, refused = _image_files(entry, folder)
            candidates += [(image, None) for image in images]
            problems += refused + _orphan_labels(entry, images, folder)
        else:
            found, bad = _listed_images(entry, folder)
            candidates += found
            problems += bad
    labelled = []
    for image, where in candidates:
        try:
            labelled.append((_yolo_rows(_label_file(image, folder), len(names), folder), image, where))
        except _Bad as bad:
            problems.append(f"{bad}{SKIPPED}")
    samples = []
    sizes = _sizes([x[1] for x in labelled], check_images, workers, max_pixels)
    for (rows, image, where), (width, height, problem) in zip(labelled, sizes):
        if problem:
            problems.append(f"{where}: {problem}{SKIPPED}" if where else f"{problem}{SKIPPED}")
        else:
            samples.append(_sample(image, rows, width, height))
    return samples, problems


def _listed_images(list_file: Path, folder: Path) -> tuple[list, list]:
    try:
        text = list_file.read_text(encoding="utf-8-sig")
    except (UnicodeDecodeError, OSError):
        raise UserError(f"{list_file}: not a readable text list of image paths") from None
    found, problems = [], []
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        where = f"{list_file}:{number}"
        try:
            image = _inside(folder, line, list_file.parent)
        except _Bad as bad:
            problems.append(f"{where}: {bad}{SKIPPED}")
            continue
        if not image.is_file():
            problems.append(f"{where}: {line.strip()!r}: no such image{SKIPPED}")
        else:
            found.append((image, where))
    return found, problems


def _orphan_labels(images_folder: Path, images: list, folder: Path) -> list:
    """Label files in a split's label folder that belong to no image: reported, not silently unused."""
    labels_folder = _label_file(images_folder / "any.jpg", folder).parent
    if labels_folder == images_folder or not labels_folder.is_dir():
        return []
    expected = {_label_file(image, folder) for image in images}
    return [f"{label}: label file without an image (not used)" for label in sorted(labels_folder.rglob("*.txt"))
            if label not in expected and label.name != "classes.txt"]


# ---- Labelme ------------------------------------------------------------------------------

def _json_file(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8-sig"))
    except UnicodeDecodeError:
        raise _Bad(f"{path}: not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise _Bad(f"{path}:{exc.lineno}: not valid JSON: {exc.msg}") from None
    except OSError as exc:
        raise _Bad(f"{path}: cannot read: {exc.strerror}") from None


def _entry_image(where: str, entry: dict, keys: tuple, folder: Path, base: Path,
                 missing_from: Path | None = None) -> tuple:
    """(image, declared width, height) of a JSON entry (Labelme file, COCO image) that names its image.

    `keys` are the entry's (path, width, height) keys. The path, relative to `base`, must lead
    to an image file inside `folder`; the size may be left out, else both are positive whole
    numbers. `missing_from`, where given, is named when the image is not there.
    """
    path_key, width_key, height_key = keys
    try:
        image = _inside(folder, entry.get(path_key), base)
    except _Bad as bad:
        raise _Bad(f"{where}: {path_key}: {bad}") from None
    if not image.is_file():
        searched = f" in {missing_from}" if missing_from is not None else ""
        raise _Bad(f"{where}: {path_key}: {entry[path_key]!r}: no such image{searched}")
    width, height = entry.get(width_key), entry.get(height_key)
    if width is not None or height is not None:
        if not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in (width, height)):
            raise _Bad(f"{where}: {width_key} / {height_key} must be positive whole numbers, "
                       f"not {width!r} / {height!r}")
    return image, width, height


def _point_list(where: str, points) -> np.ndarray:
    try:
        array = np.array(points, float)
    except (TypeError, ValueError):
        array = None
    if array is None or array.ndim != 2 or array.shape[1] != 2 or not np.isfinite(array).all():
        raise _Bad(f"{where}: points must be a list of [x, y] numbers")
    return array


def _shape_corners(where: str, shape: dict) -> tuple:
    """Box corners of one Labelme shape; shapes that enclose no area give no box."""
    kind = shape.get("shape_type") or "polygon"        # Labelme before 3.x wrote no shape_type: polygons
    if kind not in LABELME_POINTS:
        raise _Bad(f"{where}: a {kind!r} shape encloses no area, so it gives no box")
    points = _point_list(where, shape.get("points"))
    fewest, most = LABELME_POINTS[kind]
    if not fewest <= len(points) <= most:
        wanted = str(fewest) if most == fewest else f"{fewest} or more" if most > 100 else f"{fewest} to {most}"
        raise _Bad(f"{where}: a {kind} needs {wanted} points, not {len(points)}")
    if kind == "circle":                               # centre and a point on the rim
        (cx, cy), radius = points[0], float(np.linalg.norm(points[1] - points[0]))
        return float(cx - radius), float(cy - radius), float(cx + radius), float(cy + radius)
    (x0, y0), (x1, y1) = points.min(0), points.max(0)
    return float(x0), float(y0), float(x1), float(y1)


def _labelme_file(path: Path, folder: Path, names: dict[str, int]) -> tuple:
    """(image, declared width, height, [class, x0, y0, x1, y1, where] rows) of one Labelme JSON file."""
    data = _json_file(path)
    if not isinstance(data, dict) or not isinstance(data.get("shapes"), list):
        raise _Bad(f"{path}: not a Labelme file (no 'shapes' list)")
    image, width, height = _entry_image(str(path), data, ("imagePath", "imageWidth", "imageHeight"), folder,
                                        path.parent)
    rows = []
    for k, shape in enumerate(data["shapes"]):
        where = f"{path}: shapes[{k}]"
        if not isinstance(shape, dict):
            raise _Bad(f"{where}: not a shape object")
        label = shape.get("label")
        if not isinstance(label, str) or label not in names:
            known = ", ".join(list(names)[:10]) + (f" and {len(names) - 10} more" if len(names) > 10 else "")
            raise _Bad(f"{where}: unknown label {quote(label)} (not one of {known})")
        where = f"{where} {quote(label)}"
        rows.append([names[label], *_shape_corners(where, shape), where])
    return image, width, height, rows


def labelme_names(folder: Path) -> list[str]:
    """The sorted shape labels of the Labelme JSONs under `folder`: its class names.

    Files that cannot be read are passed over here; `read_labelme` reports them."""
    labels = set()
    for path in sorted(Path(folder).rglob("*.json")):
        try:
            data = _json_file(path)
        except _Bad:
            continue
        shapes = data.get("shapes") if isinstance(data, dict) else None
        labels |= {str(s["label"]) for s in shapes or [] if isinstance(s, dict) and s.get("label")}
    return sorted(labels)


def read_labelme(folder: Path, names: list, check_images: bool = True, workers: int = 1,
                 max_pixels: int = DEFAULT_MAX_PIXELS) -> tuple[list, list]:
    """Read every Labelme JSON under `folder` (recursively), one image each; class ids follow `names`.

    Rectangles, polygons, circles and masks become the box around their points; a point, line
    or line strip encloses no area, so its image is skipped and reported. `imagePath` is relative
    to the JSON file. Images with no JSON beside them are not used and are counted in one
    problem line: Labelme writes no file for an image nobody annotated, so they are not known
    to be empty (save an annotation with no shapes to mark an empty image). `check_images` and
    `max_pixels` as in `read_yolo`.
    """
    folder = Path(folder).resolve()
    if not folder.is_dir():
        raise UserError(f"{folder}: no such folder of Labelme annotations")
    names = [str(n) for n in names]
    ids = {name: i for i, name in enumerate(names)}
    parsed, problems, claimed = [], [], set()
    jsons = sorted(folder.rglob("*.json"))
    annotated = {(path.parent.resolve(), path.stem) for path in jsons}   # Labelme saves a.json beside a.jpg
    for path in jsons:
        try:
            if not path.resolve().is_relative_to(folder):
                raise _Bad(f"{path}: a link that leads outside the dataset folder {folder}; refused")
            image, width, height, rows = _labelme_file(path, folder, ids)
        except _Bad as bad:
            problems.append(f"{bad}{SKIPPED}")
            continue
        claimed.add(image)
        parsed.append((path, image, width, height, rows))
    samples = _checked(parsed, problems, check_images, workers, max_pixels, "imageWidth x imageHeight")
    images, refused = _image_files(folder, folder)
    problems += refused
    unannotated = [p for p in images if p not in claimed and (p.parent, p.stem) not in annotated]
    if unannotated:
        shown = ", ".join(str(p.relative_to(folder)) for p in unannotated[:3])
        problems.append(f"{folder}: {len(unannotated)} images have no Labelme JSON and are not used "
                        f"({shown}{', ...' if len(unannotated) > 3 else ''})")
    return samples, problems


def _checked(parsed: list, problems: list, check_images: bool, workers: int, max_pixels: int, declared: str) -> list:
    """Samples from (label file, image, declared size, absolute-corner rows): sizes checked, boxes normalised."""
    samples = []
    sizes = _sizes([p[1] for p in parsed], check_images, workers, max_pixels)
    for (source, image, width, height, rows), (real_width, real_height, problem) in zip(parsed, sizes):
        try:
            if problem:
                raise _Bad(f"{source}: {problem}")
            if real_width is not None:
                if width is not None and (width, height) != (real_width, real_height):
                    raise _Bad(f"{source}: {declared} is {width} x {height} but the image is "
                               f"{real_width} x {real_height}")
                width, height = real_width, real_height
            if width is None:
                raise _Bad(f"{source}: no image size given ({declared}) and images are not read")
            boxes = [[row[0]] + _normalised_box(row[5], *row[1:5], width, height) for row in rows]
        except _Bad as bad:
            problems.append(f"{bad}{SKIPPED}")
            continue
        samples.append(_sample(image, boxes, width, height))
    return samples


# ---- COCO -----------------------------------------------------------------------------------

def _coco_file(json_path: Path) -> dict:
    json_path = Path(json_path)
    try:
        data = _json_file(json_path)
    except _Bad as bad:
        raise UserError(str(bad)) from None
    if not isinstance(data, dict) or not all(isinstance(data.get(k), list) for k in ("images", "annotations",
                                                                                        "categories")):
        raise UserError(f"{json_path}: not a COCO detection file (needs images, annotations and categories lists)")
    return data


def _categories(data: dict, json_path: Path) -> list:
    """(id, name) of each category in ascending id order."""
    found = {}
    for k, category in enumerate(data["categories"]):
        if not isinstance(category, dict) or not isinstance(category.get("id"), int) or \
                not isinstance(category.get("name"), str):
            raise UserError(f"{json_path}: categories[{k}]: needs a whole-number id and a name")
        if category["id"] in found:
            raise UserError(f"{json_path}: categories[{k}]: id {category['id']} appears twice")
        if category["name"] in found.values():
            raise UserError(f"{json_path}: categories[{k}]: name {category['name']!r} appears twice")
        found[category["id"]] = category["name"]
    return sorted(found.items())


def coco_names(json_path: Path) -> list[str]:
    """Category names of a COCO file in ascending category id: the class order `read_coco` uses by default."""
    json_path = Path(json_path)
    return [name for _, name in _categories(_coco_file(json_path), json_path)]


def read_coco(json_path: Path, images_dir: Path, names: list | None = None, check_images: bool = True,
              workers: int = 1, max_pixels: int = DEFAULT_MAX_PIXELS) -> tuple[list, list]:
    """Read a COCO detection file; `file_name`s are relative to `images_dir`.

    Class ids: categories in ascending category id (`coco_names`), so COCO's 80 classes with
    ids 1..90 become 0..79 in their usual order; or, with `names`, the index of each
    category's name in `names` (a category not in it is an unknown label). Boxes are COCO's
    absolute [x, y, width, height] from the top-left corner. Crowd annotations (`iscrowd: 1`)
    mark a region of many objects, not one, so they give no box; like Ultralytics' converter
    we leave them out, and one problem line counts them. Images with no annotations have no
    objects. `check_images` and `max_pixels` as in `read_yolo`.
    """
    json_path, images_dir = Path(json_path), Path(images_dir).resolve()
    data = _coco_file(json_path)
    categories = _categories(data, json_path)
    names = [str(n) for n in names] if names is not None else [name for _, name in categories]
    class_of = {cid: names.index(name) for cid, name in categories if name in names}
    problems, images = [], {}
    broken = set()          # ids of images skipped whole: their annotations are neither used nor orphans
    for k, entry in enumerate(data["images"]):
        where = f"{json_path}: images[{k}]"
        try:
            image_id, image, width, height = _coco_image(where, entry, images_dir)
        except _Bad as bad:
            problems.append(f"{bad}{SKIPPED}")
            if isinstance(entry, dict) and isinstance(entry.get("id"), int):
                broken.add(entry["id"])
            continue
        if image_id in images or image_id in broken:
            problems.append(f"{where}: image id {image_id} appears twice (all its images skipped)")
            broken.add(image_id)
            images.pop(image_id, None)
            continue
        images[image_id] = (where, image, width, height, [])
    crowd = 0
    for k, annotation in enumerate(data["annotations"]):
        where = f"{json_path}: annotations[{k}]"
        image_id = annotation.get("image_id") if isinstance(annotation, dict) else None
        if not isinstance(image_id, int):
            problems.append(f"{where}: needs a whole-number image_id, not {image_id!r} (annotation not used)")
            continue
        if image_id in broken:
            continue
        if image_id not in images:
            problems.append(f"{where}: image_id {image_id!r} is not in images (annotation not used)")
            continue
        try:
            row = _coco_row(where, annotation, class_of, names)
        except _Bad as bad:
            problems.append(f"{bad}{SKIPPED}")
            broken.add(image_id)
            del images[image_id]
            continue
        if row is None:
            crowd += 1
        else:
            images[image_id][4].append(row)
    if crowd:
        problems.append(f"{json_path}: {crowd} crowd annotations (iscrowd: 1) left out; their images are kept")
    return _checked(list(images.values()), problems, check_images, workers, max_pixels, "width x height"), problems


def _coco_image(where: str, entry, images_dir: Path) -> tuple:
    """(id, image, declared width, height) of one entry of a COCO file's images list."""
    if not isinstance(entry, dict) or not isinstance(entry.get("id"), int):
        raise _Bad(f"{where}: needs a whole-number id")
    image, width, height = _entry_image(where, entry, ("file_name", "width", "height"), images_dir, images_dir,
                                        missing_from=images_dir)
    return entry["id"], image, width, height


def _coco_row(where: str, annotation: dict, class_of: dict, names: list):
    """[class, x0, y0, x1, y1, where] of one annotation; None for a crowd region."""
    if annotation.get("iscrowd", 0) in (1, True):
        return None
    category = annotation.get("category_id")
    if category not in class_of:
        raise _Bad(f"{where}: category_id {category!r} is not a category named in {', '.join(names)}")
    box = annotation.get("bbox")
    if not isinstance(box, list) or len(box) != 4 or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in box):
        raise _Bad(f"{where}: bbox must be [x, y, width, height] numbers, not {box!r}")
    x, y, w, h = (float(v) for v in box)
    return [class_of[category], x, y, x + w, y + h, where]


# ---- writing --------------------------------------------------------------------------------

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
