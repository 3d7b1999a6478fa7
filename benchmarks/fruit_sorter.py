"""The fruit sorter's figures through the CLI (seed 002): `toolchain run` wall time, test and
shifted accuracy from the exported files, per kind beside the paper's Table 5, the cv2.ml
baselines, and the recognition pipeline's frames per second on the CPU.

    python benchmarks/fruit_sorter.py [--recipe recipes/fruit-sorter.yaml] [--out /tmp/fruit-run]
                                      [--shifted 200] [--shifted-seed 1] [KEY=VALUE ...]

Runs `toolchain run RECIPE --out OUT` (timed, from a clean folder), renders --shifted scene
pairs in the shifted style with seed --shifted-seed (`toolchain data ... data.scenes.style=shifted`,
kept in OUT-shifted, or OUT-shifted<seed> for a seed other than 1) and
runs `toolchain verify RECIPE --data <them>`; then times the pipeline one scene pair after
another on one process (decode both JPEGs, the integer front end, the classifier's graph in
the engine) over the test split's scenes. KEY=VALUE overrides go to every command.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from toolchain import recipe as recipes
from toolchain.fixedpoint import engine
from toolchain.hw import fruit_classifier
from toolchain.export import hardware_files
from toolchain.features import fruit_dataset
from toolchain.pipelines import SCHEMAS, fruit_sorter
from toolchain.provenance import data_suffix


def _toolchain(*args: str) -> float:
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "toolchain", *args], capture_output=True, text=True)
    lines = [line for line in done.stdout.splitlines() if not line.startswith(("render", "\r"))]
    print("\n".join(lines[-3:]))
    if done.returncode not in (0, 1):
        raise SystemExit(done.stderr)
    return time.perf_counter() - started


def _frames_per_second(recipe, out: Path) -> tuple[float, int]:
    cv2.setNumThreads(1)
    root = fruit_sorter.dataset_root(recipe, out)
    scenes = fruit_sorter.split_scenes(recipe, root)["test"]
    graph = hardware_files.read(out / "export", recipe.verify.source)
    front = fruit_sorter.front_end(recipe)
    bits = graph.tensors["features"].format.bits
    started = time.perf_counter()
    fruits = 0
    for name in scenes:
        _, background, frame = fruit_dataset.read_scene(root / name, list(recipe.data.kinds))
        rows = fruit_dataset.scene_features(background, frame, front)
        if rows:
            values = np.array([[r[f] for f in fruit_dataset.FEATURES] for r in rows])
            engine.run(graph, {"features": fruit_classifier.feature_words(values, bits)})
            fruits += len(rows)
    return len(scenes) / (time.perf_counter() - started), fruits


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default="recipes/fruit-sorter.yaml")
    parser.add_argument("--out", type=Path, default=Path("/tmp/fruit-run"))
    parser.add_argument("--shifted", type=int, default=200)
    parser.add_argument("--shifted-seed", type=int, default=1)
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_args()
    if args.out.exists():
        shutil.rmtree(args.out)
    seconds = _toolchain("run", args.recipe, *args.overrides, "--out", str(args.out))
    shifted = args.out.parent / (args.out.name + "-shifted" + ("" if args.shifted_seed == 1 else str(args.shifted_seed)))
    if not (shifted / "data" / "stage.json").exists():
        _toolchain("data", args.recipe, *args.overrides, "data.scenes.style=shifted", f"data.scenes.count={args.shifted}",
                   f"seed={args.shifted_seed}", "--out", str(shifted))
    _toolchain("verify", args.recipe, *args.overrides, "--data", str(shifted / "data" / "scenes"), "--out", str(args.out))
    recipe = recipes.load(Path(args.recipe), list(args.overrides), SCHEMAS)
    trained = json.loads((args.out / "train" / "metrics.json").read_text())
    test = json.loads((args.out / "verify" / "metrics.json").read_text())
    moved = json.loads((args.out / f"verify{data_suffix(shifted / 'data' / 'scenes')}" / "metrics.json").read_text())
    fps, fruits = _frames_per_second(recipe, args.out)
    print(f"\n`toolchain run {args.recipe}`: {seconds:.1f} s wall on {os.cpu_count()} cores")
    print(f"test split: deployed accuracy {test['deployed_accuracy']:.4f} over {test['count']} fruits "
          f"(trained {test['trained_accuracy']:.4f}, agreement {test['agreement']:.4f}); decision tree "
          f"{trained['baselines']['decision_tree']['accuracy']:.4f}, kNN {trained['baselines']['knn']['accuracy']:.4f}; "
          f"paper {fruit_sorter.PAPER_ACCURACY}")
    print(f"shifted ({args.shifted} scenes, seed {args.shifted_seed}): deployed accuracy {moved['deployed_accuracy']:.4f} over "
          f"{moved['count']} fruits (agreement {moved['agreement']:.4f}, "
          f"{moved['front_end']['missed_fruits']} missed or merged)")
    print(f"{'kind':<14}{'test':>7}{'shifted':>9}{'paper':>7}  tree, kNN (test split)")
    for kind, paper in fruit_sorter.PAPER_TABLE5.items():
        cell = lambda v: f"{v:.2f}" if v is not None else "  -"          # noqa: E731
        print(f"{kind:<14}{cell(test['per_class'][kind]['accuracy']):>7}{cell(moved['per_class'][kind]['accuracy']):>9}"
              f"{paper:>7.2f}{cell(trained['baselines']['decision_tree']['per_class'][kind]):>7}"
              f"{cell(trained['baselines']['knn']['per_class'][kind]):>7}")
    print(f"pipeline on one process (decode 2 JPEGs, front end, classifier graph): {fps:.1f} scene pairs/s "
          f"({fruits} fruits found in the test split's scenes)")


if __name__ == "__main__":
    main()
