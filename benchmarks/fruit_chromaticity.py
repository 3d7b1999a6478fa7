"""Why the fruit sorter reclaims by the direction of a chromaticity shift (seed 002): how far a
pixel's chromaticity moves from the board's, on a banana's outer rings, on its cast shadow and
on the shadows of the other fruits, measured with the renderer's own fruit masks.

    python benchmarks/fruit_chromaticity.py [--scenes 200] [--seed 1] [--style shifted]

Renders the scenes `toolchain data ... data.scenes.style=shifted seed=1` writes (the same pairs,
through the same JPEG encoding), runs the front end's difference and shadow-depth tests, and
prints percentiles of
- the shadow test's measure, the largest relative change of a channel's share of R + G + B on
  3x3 sums (`fruit_pixels.chromatic`, in 1/256; the test calls a pixel shadow below
  `shadow_chroma`, 16): on the banana's 3 outer rings and its core, and on the shadow pixels
  (foreground by the difference, darker within `shadow_depth`, more than a pixel from any
  fruit) within 12 pixels of a banana and of any other fruit;
- the same pixels' shift projected on their fruit's mean shift (over its core), as a fraction
  of that mean shift's length: `fruit_segmentation.reclaim` takes a pixel past 0.5.
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np

from toolchain.data import fruit_scenes
from toolchain.features import fruit_pixels as px
from toolchain.features.fruit_dataset import FrontEnd

PERCENTILES = (5, 10, 25, 50, 75, 90, 95, 99)


def _shift(frame: np.ndarray, background: np.ndarray) -> np.ndarray:
    """Per pixel and channel the relative change of the channel's share, x 256, on 3x3 sums."""
    f, b = px.box3(frame).astype(np.int64), px.box3(background).astype(np.int64)
    return px.share_moves(f, b) * 256 / (b * f.sum(axis=2, keepdims=True))


def _decoded(image: np.ndarray, quality: int) -> np.ndarray:
    encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])[1]
    return np.ascontiguousarray(cv2.imdecode(encoded, cv2.IMREAD_COLOR)[:, :, ::-1])


def _line(name: str, values: list, spec: str) -> str:
    if not values:
        return f"  {name:<22} no such pixels in these scenes"
    return f"  {name:<22} {len(values):>8} pixels  " + " ".join(format(v, spec) for v in np.percentile(values, PERCENTILES))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--style", default="shifted", choices=fruit_scenes.STYLES)
    args = parser.parse_args()
    if args.scenes < 1:
        parser.error("--scenes: at least 1")
    front = FrontEnd()
    square = np.ones((3, 3), np.uint8)
    measure = {k: [] for k in ("banana core", "banana outer rings", "shadow near a banana", "shadow near others")}
    along = {k: [] for k in ("banana core", "banana outer rings", "shadow near a banana", "shadow near others")}
    for index in range(args.scenes):
        background, frame, objects, _, quality = fruit_scenes.scene_pair(index, args.seed, style=args.style)
        rgb, back = _decoded(frame, quality), _decoded(background, quality)
        y_frame, y_background = px.box3(px.luma(rgb)), px.box3(px.luma(back))
        found = px.foreground(y_frame, y_background, front.threshold).astype(bool)
        dark = (y_frame < y_background) & ((y_background - y_frame) * 256 <= front.shadow_depth * y_background)
        shift = _shift(rgb, back)
        largest = np.abs(shift).max(axis=2)
        fruit = np.zeros(found.shape, np.uint8)
        for o in objects:
            fruit |= o["mask"].astype(np.uint8)
        shadow = found & dark & (cv2.dilate(fruit, square) == 0)
        for o in objects:
            mask = o["mask"].astype(np.uint8)
            core = cv2.erode(mask, square, iterations=3).astype(bool)
            if not core.any():
                continue
            rings = mask.astype(bool) & ~core
            near = cv2.dilate(mask, square, iterations=12).astype(bool) & shadow
            mean = shift[core].mean(axis=0)
            fraction = lambda where: list(shift[where] @ mean / (mean @ mean))        # noqa: E731
            if o["kind"] == "banana":
                for name, where in (("banana core", core), ("banana outer rings", rings), ("shadow near a banana", near)):
                    measure[name] += list(largest[where])
                    along[name] += fraction(where)
            else:
                measure["shadow near others"] += list(largest[near])
                along["shadow near others"] += fraction(near)
    print(f"{args.scenes} {args.style} scenes (seed {args.seed}); percentiles {', '.join(map(str, PERCENTILES))}")
    print("largest relative change of a channel's share (1/256; the shadow test's shadow_chroma is "
          f"{front.shadow_chroma}):")
    for name, values in measure.items():
        print(_line(name, values, "6.1f"))
    print("shift along the fruit's own mean shift, as a fraction of its length (reclaim takes past 0.5):")
    for name, values in along.items():
        print(_line(name, values, "6.2f"))


if __name__ == "__main__":
    main()
