"""Image-folder classification datasets: one sub-folder of images per class.

This is the layout `toolchain data` writes and the one a user's own photos come in:
`<root>/<class>/<any name>.jpg|png|bmp|tif|webp`. Class folders are matched to the recipe's
class names; folders of other names are reported and left out. An image that cannot be
decoded (corrupt, empty, not an image) or is larger than the pixel limit (checked from its
header, before it is decoded) is reported by name and skipped, never used.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from toolchain.data.image_header import image_size
from toolchain.errors import UserError

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"}
# Largest image read (width x height): a 50-megapixel photo decodes to 150 MB of BGR. The
# recipes' limits.image_pixels sets it per run.
DEFAULT_MAX_PIXELS = 50_000_000
# A file larger than this many bytes per allowed pixel (16: uncompressed 16-bit RGBA), plus
# room for metadata, holds more than an image within the limit: it is not read in.
MAX_BYTES_PER_PIXEL, SPARE_BYTES = 16, 64 << 20
NOT_AN_IMAGE = "not a readable image (not a JPEG, PNG, BMP, TIFF or WebP header, or a damaged one)"


@dataclass
class ImageFolder:
    root: Path
    classes: list[str]
    paths: list[Path] = field(default_factory=list)
    labels: list[int] = field(default_factory=list)
    ignored: list[str] = field(default_factory=list)     # folders and files that are not images of a class


def scan(root: Path, classes: list[str]) -> ImageFolder:
    """List the images of each class folder, in class order and then by file name."""
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"{root}: no such dataset folder (expected one sub-folder of images per class)")
    found = ImageFolder(root, list(classes))
    for entry in sorted(root.iterdir()):
        if entry.is_dir() and entry.name not in classes and not entry.name.startswith("."):
            found.ignored.append(f"{entry}: folder is not one of the classes {', '.join(classes)}")
    for label, name in enumerate(classes):
        folder = root / name
        if not folder.is_dir():
            continue
        for path in sorted(folder.iterdir()):
            if path.is_file() and path.suffix.lower() in IMAGE_SUFFIXES:
                found.paths.append(path)
                found.labels.append(label)
            elif path.is_file() and not path.name.startswith("."):
                found.ignored.append(f"{path}: not an image file")
    if not found.paths:
        raise UserError(f"{root}: no images in class folders {', '.join(classes)}")
    return found


def read_image(path: Path, max_pixels: int = DEFAULT_MAX_PIXELS) -> tuple[np.ndarray | None, str | None]:
    """(BGR image, None), or (None, why it cannot be used) on one line.

    The header is read first: an image of more than `max_pixels` pixels, a header that is
    not a JPEG, PNG, BMP, TIFF or WebP one, or a file larger than any image within the limit
    takes, is refused before the file is read in or decoded.
    """
    try:
        with open(path, "rb") as file:
            size = image_size(file)
            file.seek(0)
            if size is None:
                return None, f"{path}: {NOT_AN_IMAGE}" if file.read(1) else f"{path}: empty file"
            if size[0] * size[1] > max_pixels:
                return None, f"{path}: {size[0]} x {size[1]} pixels is more than limits.image_pixels ({max_pixels})"
            length = os.fstat(file.fileno()).st_size
            if length > MAX_BYTES_PER_PIXEL * max_pixels + SPARE_BYTES:
                return None, (f"{path}: {length} bytes is more than an image within limits.image_pixels "
                              f"({max_pixels}) takes")
            data = np.frombuffer(file.read(), np.uint8)
    except OSError as exc:
        return None, f"{path}: cannot read: {exc.strerror}"
    try:
        image = cv2.imdecode(data, cv2.IMREAD_COLOR)
    except cv2.error as exc:
        # OpenCV's message is "OpenCV(version) source:line: error: (code) what"; keep what.
        reason = " ".join(str(exc).split()).partition("error: ")
        return None, f"{path}: not a readable image (OpenCV: {reason[2] or reason[0]})"
    if image is None:
        return None, f"{path}: not a readable image (corrupt data)"
    return image, None


def image_problem(path: Path, max_pixels: int = DEFAULT_MAX_PIXELS) -> str | None:
    """Why an image cannot be used (see `read_image`), or None if it decodes."""
    return read_image(path, max_pixels)[1]


def split_counts(count: int, splits) -> dict:
    """Items per split: train and val are round(fraction * count), test takes the rest.

    The one split rule of the toolchain: rendered, converted and image-folder datasets all
    follow it, so one recipe key means the same counts wherever it is used.
    """
    fractions = [float(f) for f in splits]
    if len(fractions) != 3 or min(fractions) < 0 or sum(fractions) <= 0:
        raise UserError(f"data.split: give three non-negative train / val / test fractions, not {list(splits)}")
    total = sum(fractions)
    n_train = int(round(fractions[0] / total * count))
    n_val = min(int(round(fractions[1] / total * count)), count - n_train)
    return {"train": n_train, "val": n_val, "test": count - n_train - n_val}


def split_order(order: np.ndarray, splits) -> dict[str, np.ndarray]:
    """Cut a (shuffled) order of items into train / val / test, in that order, by `split_counts`."""
    parts, start = {}, 0
    for name, n in split_counts(len(order), splits).items():
        parts[name], start = order[start:start + n], start + n
    return parts


def split_indices(labels: list[int], fractions, seed: int) -> dict[str, np.ndarray]:
    """Per-class seeded split into train / val / test index arrays (the paper's 60/20/20).

    Each class is shuffled on its own and cut by `split_counts`, so every split keeps the
    class balance and adding images to one class does not move the others.
    """
    labels = np.asarray(labels)
    parts = {"train": [], "val": [], "test": []}
    for label in np.unique(labels):
        members = np.flatnonzero(labels == label)
        order = members[np.random.default_rng([seed, int(label)]).permutation(len(members))]
        for name, chunk in split_order(order, fractions).items():
            parts[name].append(chunk)
    return {name: np.sort(np.concatenate(chunks)) if chunks else np.zeros(0, int) for name, chunks in parts.items()}
