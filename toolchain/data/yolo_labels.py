"""YOLO datasets as Darknet and Ultralytics read them: a data.yaml, image folders or lists, label files.

`read_yolo` reads one split into `LabelledImage`s and one-line problems and `yolo_names` the
class names, by the rules `toolchain.data.labelled_image` sets for every reader.
"""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import yaml

from toolchain.data.image_folder import DEFAULT_MAX_PIXELS
from toolchain.data.labelled_image import (SKIPPED, BadLabel, image_files, image_sizes, inside_folder,
                                           normalised_box, sample_from_rows)
from toolchain.errors import UserError
from toolchain.messages import quote
from toolchain.yaml_lines import key_lines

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
            path = inside_folder(folder, str(entry), folder)
        except BadLabel as bad:
            # Roboflow exports write `train: ../train/images` for a folder beside data.yaml; so does
            # Ultralytics' reading of them.
            if not str(entry).startswith("../"):
                raise UserError(f"{where}: {bad}") from None
            try:
                path = inside_folder(folder, str(entry)[3:], folder)
            except BadLabel:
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
        raise BadLabel(f"{label}: a link that leads outside the dataset folder {folder}; refused")
    try:
        text = label.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise BadLabel(f"{label}: not a text file") from None
    except OSError as exc:
        raise BadLabel(f"{label}: cannot read: {exc.strerror}") from None
    rows = []
    for number, line in enumerate(text.splitlines(), 1):
        fields = line.split()
        if not fields:
            continue
        where = f"{label}:{number}"
        # `class cx cy w h`, or `class x1 y1 x2 y2 ...` (a polygon, as segmentation exports write).
        if len(fields) != 5 and (len(fields) < 7 or len(fields) % 2 == 0):
            raise BadLabel(f"{where}: expected 'class cx cy w h' (or 'class x1 y1 x2 y2 ...'), got {len(fields)} fields")
        try:
            values = [float(v) for v in fields]
        except ValueError:
            raise BadLabel(f"{where}: {quote(line.strip())} is not all numbers") from None
        if not all(math.isfinite(v) for v in values):
            raise BadLabel(f"{where}: {quote(line.strip())} holds a value that is not finite")
        if not values[0].is_integer():
            raise BadLabel(f"{where}: class id {fields[0]!r} is not a whole number")
        cls = int(values[0])
        if not 0 <= cls < count:
            raise BadLabel(f"{where}: class {cls} is out of range 0..{count - 1}")
        if len(fields) == 5:
            cx, cy, w, h = values[1:]
            corners = (cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)
        else:
            xs, ys = values[1::2], values[2::2]
            corners = (min(xs), min(ys), max(xs), max(ys))
        try:
            rows.append([cls] + normalised_box(where, *corners, 1.0, 1.0))
        except BadLabel as bad:
            raise BadLabel(f"{bad} (YOLO coordinates are fractions of the image size, 0..1)") from None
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
            images, refused = image_files(entry, folder)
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
        except BadLabel as bad:
            problems.append(f"{bad}{SKIPPED}")
    samples = []
    sizes = image_sizes([x[1] for x in labelled], check_images, workers, max_pixels)
    for (rows, image, where), (width, height, problem) in zip(labelled, sizes):
        if problem:
            problems.append(f"{where}: {problem}{SKIPPED}" if where else f"{problem}{SKIPPED}")
        else:
            samples.append(sample_from_rows(image, rows, width, height))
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
            image = inside_folder(folder, line, list_file.parent)
        except BadLabel as bad:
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
