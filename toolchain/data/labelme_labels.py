"""Labelme annotations: one JSON file per image, its shapes' labels naming the classes.

`read_labelme` reads a folder of them into `LabelledImage`s and one-line problems and
`labelme_names` lists their labels, by the rules `toolchain.data.labelled_image` sets for
every reader.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from toolchain.data.image_folder import DEFAULT_MAX_PIXELS
from toolchain.data.labelled_image import SKIPPED, BadLabel, checked_samples, entry_image, image_files, read_json
from toolchain.errors import UserError
from toolchain.messages import quote

# Fewest and most points of the Labelme shapes that enclose an area. Labelme writes a rectangle's two
# corners (other tools all four); a mask's two points are its box corners.
LABELME_POINTS = {"rectangle": (2, 4), "polygon": (3, 10**9), "circle": (2, 2), "mask": (2, 2)}


def _point_list(where: str, points) -> np.ndarray:
    try:
        array = np.array(points, float)
    except (TypeError, ValueError):
        array = None
    if array is None or array.ndim != 2 or array.shape[1] != 2 or not np.isfinite(array).all():
        raise BadLabel(f"{where}: points must be a list of [x, y] numbers")
    return array


def _shape_corners(where: str, shape: dict) -> tuple:
    """Box corners of one Labelme shape; shapes that enclose no area give no box."""
    kind = shape.get("shape_type") or "polygon"        # Labelme before 3.x wrote no shape_type: polygons
    if kind not in LABELME_POINTS:
        raise BadLabel(f"{where}: a {kind!r} shape encloses no area, so it gives no box")
    points = _point_list(where, shape.get("points"))
    fewest, most = LABELME_POINTS[kind]
    if not fewest <= len(points) <= most:
        wanted = str(fewest) if most == fewest else f"{fewest} or more" if most > 100 else f"{fewest} to {most}"
        raise BadLabel(f"{where}: a {kind} needs {wanted} points, not {len(points)}")
    if kind == "circle":                               # centre and a point on the rim
        (cx, cy), radius = points[0], float(np.linalg.norm(points[1] - points[0]))
        return float(cx - radius), float(cy - radius), float(cx + radius), float(cy + radius)
    (x0, y0), (x1, y1) = points.min(0), points.max(0)
    return float(x0), float(y0), float(x1), float(y1)


def _labelme_file(path: Path, folder: Path, names: dict[str, int]) -> tuple:
    """(image, declared width, height, [class, x0, y0, x1, y1, where] rows) of one Labelme JSON file."""
    data = read_json(path)
    if not isinstance(data, dict) or not isinstance(data.get("shapes"), list):
        raise BadLabel(f"{path}: not a Labelme file (no 'shapes' list)")
    image, width, height = entry_image(str(path), data, ("imagePath", "imageWidth", "imageHeight"), folder,
                                        path.parent)
    rows = []
    for k, shape in enumerate(data["shapes"]):
        where = f"{path}: shapes[{k}]"
        if not isinstance(shape, dict):
            raise BadLabel(f"{where}: not a shape object")
        label = shape.get("label")
        if not isinstance(label, str) or label not in names:
            known = ", ".join(list(names)[:10]) + (f" and {len(names) - 10} more" if len(names) > 10 else "")
            raise BadLabel(f"{where}: unknown label {quote(label)} (not one of {known})")
        where = f"{where} {quote(label)}"
        rows.append([names[label], *_shape_corners(where, shape), where])
    return image, width, height, rows


def labelme_names(folder: Path) -> list[str]:
    """The sorted shape labels of the Labelme JSONs under `folder`: its class names.

    Files that cannot be read are passed over here; `read_labelme` reports them."""
    labels = set()
    for path in sorted(Path(folder).rglob("*.json")):
        try:
            data = read_json(path)
        except BadLabel:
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
                raise BadLabel(f"{path}: a link that leads outside the dataset folder {folder}; refused")
            image, width, height, rows = _labelme_file(path, folder, ids)
        except BadLabel as bad:
            problems.append(f"{bad}{SKIPPED}")
            continue
        claimed.add(image)
        parsed.append((path, image, width, height, rows))
    samples = checked_samples(parsed, problems, check_images, workers, max_pixels, "imageWidth x imageHeight")
    images, refused = image_files(folder, folder)
    problems += refused
    unannotated = [p for p in images if p not in claimed and (p.parent, p.stem) not in annotated]
    if unannotated:
        shown = ", ".join(str(p.relative_to(folder)) for p in unannotated[:3])
        problems.append(f"{folder}: {len(unannotated)} images have no Labelme JSON and are not used "
                        f"({shown}{', ...' if len(unannotated) > 3 else ''})")
    return samples, problems
