"""The fruit sorter's chain so far (seed 002), without the CLI: rendered scenes -> integer
front end -> threshold classifier, beside the two cv2.ml baselines.

    python benchmarks/fruit_features.py [--out /tmp/fruit-bench] [--scenes 400] [--shifted 150]
        [--set field=value ...]

Renders --scenes lab pairs (seed 0) and --shifted shifted pairs (seed 1) into --out (kept
and reused while their card matches the renderer's current settings), turns them into
labelled feature rows (`features.fruit_dataset`, the default FrontEnd, or with --set a field
of it changed: `--set separation=0 --set light=none` is the paper's front end), splits the
lab scenes 80/20 by scene (seed 0), fits the intervals (trim 0.01, margin 0.15) and prints
the table in the paper's form and the accuracies of the threshold classifier, the decision
tree and kNN on the lab test split and on the shifted scenes, per kind too. Accuracy is
correctly named fruits over ALL labelled fruits: a fruit no object holds, or one merged with
others into one object, counts as an error (`Rows.misses`). The speed is labelled_rows' scene
pairs per second on one core (this process; OpenCV's own threads limited to 1).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import yaml

from toolchain.data import fruit_scenes
from toolchain.features.fruit_dataset import FEATURES, FrontEnd, labelled_rows
from toolchain.models import threshold_classifier as tc
from toolchain.train.threshold_classifier import fit_intervals
from toolchain.train.feature_baselines import DecisionTree, NearestNeighbours


def _current(folder: Path, count: int, seed: int, style: str) -> bool:
    """Whether `folder` holds the scenes this run asks for, from the renderer as it is now."""
    try:
        card = yaml.safe_load((folder / "card.yaml").read_text())
    except (OSError, yaml.YAMLError):
        return False
    generator = {k: list(v) if isinstance(v, tuple) else v
                 for k, v in dataclasses.asdict(fruit_scenes._STYLE[style]).items()}
    return (isinstance(card, dict) and card.get("scenes") == count and card.get("seed") == seed
            and card.get("generator") == generator)


def _front(settings: list[str]) -> FrontEnd:
    changes = {}
    for item in settings:
        key, _, text = item.partition("=")
        default = getattr(FrontEnd(), key)
        changes[key] = (tuple(int(v) for v in text.split(",")) if isinstance(default, tuple)
                        else int(text) if isinstance(default, int) else text)
    return dataclasses.replace(FrontEnd(), **changes)


def _accuracy(predicted: np.ndarray, truth: np.ndarray, misses: int) -> float:
    return float((predicted == truth).sum()) / max(len(truth) + misses, 1)


def _reasons(misses: list[str]) -> str:
    merged = sum("merged" in m for m in misses)
    return f"{len(misses)} missed fruits ({len(misses) - merged} with no object, {merged} merged)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("/tmp/fruit-bench"))
    parser.add_argument("--scenes", type=int, default=400)
    parser.add_argument("--shifted", type=int, default=150)
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="a FrontEnd field changed from its default (repeatable)")
    args = parser.parse_args()
    for style, count, seed in (("lab", args.scenes, 0), ("shifted", args.shifted, 1)):
        if not _current(args.out / style, count, seed, style):
            fruit_scenes.write_dataset(args.out / style, count, seed, style=style)
    cv2.setNumThreads(1)
    front = _front(args.set)
    print(f"front end: {front}")
    kinds = list(fruit_scenes.KINDS)
    started = time.perf_counter()
    rows = labelled_rows(args.out / "lab", kinds, front)
    seconds = time.perf_counter() - started
    print(f"{args.scenes} lab scenes: {len(rows.labels)} labelled objects in {seconds:.1f} s "
          f"({args.scenes / seconds:.0f} scene pairs/s on 1 core), {_reasons(rows.misses)}, "
          f"{len(rows.unlabelled)} objects holding no fruit, {len(rows.skipped)} scenes skipped")
    scenes = sorted({p.name for p in (args.out / "lab").iterdir() if p.is_dir()})
    order = np.random.default_rng(0).permutation(len(scenes))
    train_scenes = {scenes[i] for i in order[:int(0.8 * len(scenes))]}
    train = np.array([s in train_scenes for s in rows.scenes])
    test = ~train
    test_misses = [m for m in rows.misses if m.split(":")[0] not in train_scenes]
    fitted = fit_intervals(rows.values[train], rows.labels[train], kinds, list(FEATURES), trim=0.01, margin=0.15)
    for line in tc.table(fitted, {"roundness": 256, "eccentricity": 256, "ratio": 256}):
        print(line)
    tree = DecisionTree(rows.values[train], rows.labels[train])
    knn = NearestNeighbours(rows.values[train], rows.labels[train])
    shifted = labelled_rows(args.out / "shifted", kinds, front)
    for name, values, truth, misses in (("lab test", rows.values[test], rows.labels[test], test_misses),
                                        ("shifted", shifted.values, shifted.labels, shifted.misses)):
        predicted = tc.predict(values, fitted)
        print(f"{name} ({len(truth) + len(misses)} fruits, {_reasons(misses)}): threshold classifier "
              f"{_accuracy(predicted, truth, len(misses)):.4f}, decision tree "
              f"{_accuracy(tree.predict(values), truth, len(misses)):.4f}, kNN "
              f"{_accuracy(knn.predict(values), truth, len(misses)):.4f}")
        missed = Counter(m.split(": ")[1].split(" ")[0] for m in misses)
        per_kind = []
        for i, k in enumerate(kinds):
            total = int((truth == i).sum()) + missed[k]
            if total:
                per_kind.append(f"{k} {int((predicted[truth == i] == i).sum()) / total:.2f}")
        print("  per kind: " + ", ".join(per_kind))
    print(f"shifted: {len(shifted.unlabelled)} objects holding no fruit, {len(shifted.skipped)} scenes skipped")


if __name__ == "__main__":
    main()
