"""COCO detection files: one JSON of images, annotations and categories for a folder of images.

`read_coco` reads one into `LabelledImage`s and one-line problems and `coco_names` lists its
categories in class order, by the rules `toolchain.data.labelled_image` sets for every reader.
"""

from __future__ import annotations

import math
from pathlib import Path

from toolchain.data.image_folder import DEFAULT_MAX_PIXELS
from toolchain.data.labelled_image import SKIPPED, BadLabel, checked_samples, entry_image, read_json
from toolchain.errors import UserError


def _coco_file(json_path: Path) -> dict:
    json_path = Path(json_path)
    try:
        data = read_json(json_path)
    except BadLabel as bad:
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
        except BadLabel as bad:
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
        except BadLabel as bad:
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
    return checked_samples(list(images.values()), problems, check_images, workers, max_pixels, "width x height"), problems


def _coco_image(where: str, entry, images_dir: Path) -> tuple:
    """(id, image, declared width, height) of one entry of a COCO file's images list."""
    if not isinstance(entry, dict) or not isinstance(entry.get("id"), int):
        raise BadLabel(f"{where}: needs a whole-number id")
    image, width, height = entry_image(where, entry, ("file_name", "width", "height"), images_dir, images_dir,
                                        missing_from=images_dir)
    return entry["id"], image, width, height


def _coco_row(where: str, annotation: dict, class_of: dict, names: list):
    """[class, x0, y0, x1, y1, where] of one annotation; None for a crowd region."""
    if annotation.get("iscrowd", 0) in (1, True):
        return None
    category = annotation.get("category_id")
    if category not in class_of:
        raise BadLabel(f"{where}: category_id {category!r} is not a category named in {', '.join(names)}")
    box = annotation.get("bbox")
    if not isinstance(box, list) or len(box) != 4 or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in box):
        raise BadLabel(f"{where}: bbox must be [x, y, width, height] numbers, not {box!r}")
    x, y, w, h = (float(v) for v in box)
    return [class_of[category], x, y, x + w, y + h, where]
