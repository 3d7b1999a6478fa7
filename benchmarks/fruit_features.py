"""The fruit sorter's chain so far (seed 002), without the CLI: rendered scenes -> integer
front end -> threshold classifier, beside the two cv2.ml baselines.

    python benchmarks/fruit_features.py [--out /tmp/fruit-bench] [--scenes 400] [--shifted 150]

Renders --scenes lab pairs (seed 0) and --shifted shifted pairs (seed 1) into --out (kept
and reused), turns them into labelled feature rows (`features.fruit_dataset`), splits the
lab scenes 80/20 by scene (seed 0), fits the intervals (trim 0.01, margin 0.15) and prints
the table in the paper's form, the test accuracy of the threshold classifier, the decision
tree and kNN, per-kind accuracy, and the accuracy on the shifted scenes; misses (fruits no
object holds) and merged touching fruits (unlabelled objects) are counted, not yet scored.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from toolchain.data import fruit_scenes
from toolchain.features.fruit_dataset import FEATURES, FrontEnd, labelled_rows
from toolchain.train import threshold_classifier as tc
from toolchain.train.feature_baselines import DecisionTree, NearestNeighbours


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("/tmp/fruit-bench"))
    parser.add_argument("--scenes", type=int, default=400)
    parser.add_argument("--shifted", type=int, default=150)
    args = parser.parse_args()
    for style, count, seed in (("lab", args.scenes, 0), ("shifted", args.shifted, 1)):
        if not (args.out / style / "card.yaml").exists():
            fruit_scenes.write_dataset(args.out / style, count, seed, style=style)
    kinds = list(fruit_scenes.KINDS)
    started = time.perf_counter()
    rows = labelled_rows(args.out / "lab", kinds, FrontEnd())
    seconds = time.perf_counter() - started
    print(f"{args.scenes} lab scenes: {len(rows.labels)} labelled objects in {seconds:.1f} s "
          f"({args.scenes / seconds:.0f} scene pairs/s), {len(rows.misses)} missed fruits, "
          f"{len(rows.unlabelled)} merged or unlabelled objects")
    scenes = sorted(set(rows.scenes))
    order = np.random.default_rng(0).permutation(len(scenes))
    train_scenes = {scenes[i] for i in order[:int(0.8 * len(scenes))]}
    train = np.array([s in train_scenes for s in rows.scenes])
    test = ~train
    fitted = tc.fit(rows.values[train], rows.labels[train], kinds, list(FEATURES), trim=0.01, margin=0.15)
    for line in tc.table(fitted, {"roundness": 256, "eccentricity": 256, "ratio": 256}):
        print(line)
    predicted = tc.predict(rows.values[test], fitted)
    print(f"test ({test.sum()} objects): threshold classifier {(predicted == rows.labels[test]).mean():.4f}, "
          f"decision tree {(DecisionTree(rows.values[train], rows.labels[train]).predict(rows.values[test]) == rows.labels[test]).mean():.4f}, "
          f"kNN {(NearestNeighbours(rows.values[train], rows.labels[train]).predict(rows.values[test]) == rows.labels[test]).mean():.4f}")
    print("per kind: " + ", ".join(f"{k} {(predicted[rows.labels[test] == i] == i).mean():.2f}"
                                   for i, k in enumerate(kinds) if (rows.labels[test] == i).any()))
    shifted = labelled_rows(args.out / "shifted", kinds, FrontEnd())
    print(f"shifted ({len(shifted.labels)} objects, {len(shifted.misses)} missed fruits): threshold classifier "
          f"{(tc.predict(shifted.values, fitted) == shifted.labels).mean():.4f}")


if __name__ == "__main__":
    main()
