"""Accuracy of the chain-code MLP (seed 000) against the textbook OpenCV shape classifier.

Trains the default recipe (turn-angle codes, contours cut from several start points) and
the paper's absolute slopes, each with and without the start-point augmentation, on one
rendered dataset, then scores on
  - the recipe's test split (lab scenes), and
  - scenes rendered differently (style `shifted`, another seed: other tables, harsher light,
    more blur and stronger JPEG, touching distractors of more colours, perspective tilt).
The OpenCV method classifies the same colour-filtered masks: largest contour,
approxPolyDP vertex count (3 triangle, 4 square or rectangle by the minAreaRect aspect
ratio, more circle).

    python benchmarks/chaincode_accuracy.py            # about 3 minutes on 2 cores
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from toolchain import recipe as recipes
from toolchain.artifacts import read_json
from toolchain.cli import main as toolchain
from toolchain.data import image_folder
from toolchain.features.colour_filter import colour_mask
from toolchain.pipelines import SCHEMAS
from toolchain.provenance import data_suffix

RECIPE = "recipes/chaincode-mlp.yaml"


def opencv_shape(image: np.ndarray, features, epsilon: float = 0.04, square_max_aspect: float = 1.3) -> int:
    """Class index (square 0, circle 1, rectangle 2, triangle 3) or -1 for no object."""
    c = features.colour
    mask = colour_mask(image, c.space, c.lower, c.upper, c.relative_value, c.relative_radius, features.clean_up)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return -1
    contour = max(contours, key=cv2.contourArea)
    if cv2.contourArea(contour) < features.min_area:
        return -1
    vertices = len(cv2.approxPolyDP(contour, epsilon * cv2.arcLength(contour, True), True))
    if vertices == 3:
        return 3
    if vertices == 4:
        (_, _), (w, h), _ = cv2.minAreaRect(contour)
        return 0 if max(w, h) / max(min(w, h), 1e-6) <= square_max_aspect else 2
    return 1


def opencv_accuracy(root: Path, recipe, index=None) -> float:
    found = image_folder.scan(root, recipe.data.classes)
    index = np.arange(len(found.paths)) if index is None else index
    right = 0
    for i in index:
        image, _ = image_folder.read_image(found.paths[i])
        right += image is not None and opencv_shape(image, recipe.features) == found.labels[i]
    return right / len(index)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("exports/bench-chaincode"))
    parser.add_argument("--shifted-per-class", type=int, default=400)
    args = parser.parse_args()
    recipe = recipes.load(RECIPE, [], SCHEMAS)
    shifted, lab = args.out / "shifted", args.out / "lab"
    variants = {  # name: overrides
        "MLP, turn angles + start points (default)": [],
        "MLP, turn angles": ["train.origin_shifts=0"],
        "MLP, absolute slopes (paper)": ["features.encoding=absolute", "train.origin_shifts=0"],
        "MLP, absolute slopes + start points": ["features.encoding=absolute"],
    }
    checks = [toolchain(["data", RECIPE, "data.scenes.style=shifted", "seed=1",
                         f"data.scenes.per_class={args.shifted_per_class}", "--out", str(shifted)]),
              toolchain(["data", RECIPE, "--out", str(lab)])]
    rows = []
    for i, (name, overrides) in enumerate(variants.items()):
        out = args.out / f"mlp{i}"
        common = [*overrides, f"data.path={lab / 'data' / 'images'}", "--out", str(out)]
        checks.append(toolchain(["train", RECIPE, *common]))
        checks.append(toolchain(["eval", RECIPE, *common]))
        checks.append(toolchain(["eval", RECIPE, *common, "--data", str(shifted / "data" / "images")]))
        if any(checks):
            sys.exit("a toolchain command failed")
        rows.append((name, read_json(out / "eval" / "metrics.json")["accuracy"],
                     read_json(out / f"eval{data_suffix(shifted / 'data' / 'images')}" / "metrics.json")["accuracy"]))

    lab_root = lab / "data" / "images"
    found = image_folder.scan(lab_root, recipe.data.classes)
    test = image_folder.split_indices(found.labels, recipe.data.split, recipe.seed)["test"]
    rows.append(("OpenCV approxPolyDP + minAreaRect", opencv_accuracy(lab_root, recipe, test),
                 opencv_accuracy(shifted / "data" / "images", recipe)))
    print(f"\n{'classifier':44s} {'test split':>10s} {'shifted scenes':>15s}")
    for name, on_lab, on_shifted in rows:
        print(f"{name:44s} {on_lab:10.4f} {on_shifted:15.4f}")
    print(f"(test split: {len(test)} lab images; shifted: {4 * args.shifted_per_class} images, seed 1)")
    best = max(rows[:-1], key=lambda r: (r[2], r[1]))[0]
    print(f"generalises best: {best}")


if __name__ == "__main__":
    main()
