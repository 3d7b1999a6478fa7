"""The HLS accelerator in C simulation on a whole test split: mismatches, mAP from its heads, time.

    python benchmarks/hls_csim.py --recipe recipes/tydet-cpu.yaml --out RUN \\
        [--config NAME "key=value ..."]... [--images N] [--compiler g++]

Needs a run folder that `toolchain run RECIPE --out RUN` made. For each config (default: the
direct form, and Winograd F(2x2, 3x3) with fused pools) it copies the run's model stages into
RUN/benchmarks/hls-NAME/ and runs `toolchain quantize`, `export` and `verify` there as a user
does, builds the exported test bench (`make`, -O2, one core), then:

  - writes every test image's input words and the engine's head words (what verify decodes)
    in batches beside a copy of weights.bin, and runs `hls_testbench network` on each batch:
    every head word compared, and the bench's own time per image (the top function only);
  - decodes the C simulation's head words (--write-heads) as verify decodes the engine's
    (the [yolo] sections of the exported model.cfg, NMS in float) and scores them: the mAP must
    equal verify's deployed mAP, to the last digit;
  - runs `hls_testbench layers` on the exported layer vectors and prints their report (readings
    caught, proven equivalent, left; weight words pinned; saturations);
  - prints the cost table's FPS at the recipe's clock beside seed 001's (1.07 YOLOv3-tiny,
    2.11 TYDET, at 150 MHz), and the DSP / block-RAM estimate beside its Table 2.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from stage_copies import fresh_copy
from toolchain import recipe as recipes
from toolchain.evaluation.detector import truths_in_pixels
from toolchain.export import hardware_files, hls_source, test_vectors
from toolchain.fixedpoint import engine
from toolchain.hw import darknet_accelerator
from toolchain.metrics.detection import evaluate
from toolchain.models.yolo_postprocess import detections
from toolchain.pipelines import SCHEMAS
from toolchain.pipelines.detector_deployment import yolo_heads
from toolchain.pipelines.detector_folder import evaluation_set, images_of, load_model

CONFIGS = {"direct": "", "winograd-fused": "quantize.default.conv=winograd quantize.default.pool=fused"}
BATCH = 25
PAPER_FPS = {"yolov3-tiny": 1.07, "tydet": 2.11}


def toolchain(*args) -> None:
    done = subprocess.run([sys.executable, "-m", "toolchain", *map(str, args)], capture_output=True, text=True)
    for line in done.stdout.splitlines():
        if line.startswith(("export:", "verify:", "quantize:", "  HLS")):
            print("    " + line[:300], flush=True)
    if done.returncode != 0:
        raise SystemExit(f"toolchain {' '.join(map(str, args))} exited {done.returncode}:\n{done.stderr[-2000:]}")


def simulate(recipe, folder: Path, bench: Path, graph, limit: int | None) -> dict:
    """Every test image through the C simulation: mismatches against the engine, its heads' mAP."""
    model, names = load_model(recipe, folder)
    samples = evaluation_set(recipe, folder, names, None)[0]
    images = images_of(recipe, samples[:limit] if limit else samples, model)
    heads = yolo_heads(graph)
    _, net_h, net_w = graph.tensors["image"].shape
    found, mismatches, compared, seconds = [], 0, 0, 0.0
    with tempfile.TemporaryDirectory() as scratch:
        scratch = Path(scratch)
        shutil.copy(folder / "export" / "weights.bin", scratch / "weights.bin")
        for start in range(0, len(images), BATCH):
            indices = range(start, min(start + BATCH, len(images)))
            words = darknet_accelerator.image_words(images, indices)
            run = engine.run(graph, {"image": words}, keep=graph.outputs)
            test_vectors.write_images(scratch, words, graph.tensors["image"].format.bits,
                                      [(name, run.words(name), graph.tensors[name].format) for name in graph.outputs])
            done = subprocess.run([str(bench), "network", "--data", str(scratch), "--write-heads",
                                   str(scratch / "heads.bin")], capture_output=True, text=True)
            if done.returncode not in (0, 1) or "network:" not in done.stdout:
                raise SystemExit(f"the test bench failed: {done.stdout[-1000:]} {done.stderr[-1000:]}")
            line = done.stdout.strip().splitlines()[-1]
            numbers = line.split()
            compared += int(numbers[numbers.index("head") - 1])
            mismatches += int(numbers[numbers.index("mismatches,") - 1])
            seconds += float(numbers[numbers.index("s") - 1]) * len(indices)
            flat = np.fromfile(scratch / "heads.bin", "<i4").astype(np.int64)
            raws, at = [], 0
            per_image = [int(np.prod(graph.tensors[n].shape)) for n in graph.outputs]
            blocks = flat.reshape(len(indices), sum(per_image))
            for name, size in zip(graph.outputs, per_image):
                shape = (len(indices),) + tuple(graph.tensors[name].shape)
                part = blocks[:, at:at + size].reshape(shape)
                raws.append(torch.from_numpy(graph.tensors[name].format.to_float(part)).float())
                at += size
            found += detections(raws, heads, net_w, net_h, [images.letterboxes[i] for i in indices],
                                recipe.eval.conf, recipe.eval.nms_iou)
            print(f"    images {indices.stop}/{len(images)}: {mismatches} mismatching words so far", flush=True)
    truths = truths_in_pixels(images)
    scored = evaluate(found, truths, len(names), names, recipe.eval.threshold)
    return {"images": len(images), "compared": compared, "mismatches": mismatches, "map50": scored["map50"],
            "map50_95": scored["map50_95"], "seconds_per_image": seconds / len(images)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default="recipes/tydet-cpu.yaml")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--config", nargs=2, action="append", metavar=("NAME", "OVERRIDES"))
    parser.add_argument("--images", type=int, default=None, help="at most this many test images")
    parser.add_argument("--compiler", default="g++")
    args = parser.parse_args()
    configs = dict(args.config) if args.config else CONFIGS
    rows = []
    for name, overrides in configs.items():
        print(f"{name}: {overrides or '(the recipe as it is)'}", flush=True)
        folder = fresh_copy(args.out, f"hls-{name}")
        keys = overrides.split()
        for command in ("quantize", "export", "verify"):
            toolchain(command, args.recipe, *keys, "--out", folder)
        recipe = recipes.load(args.recipe, keys, SCHEMAS)
        export = folder / "export"
        started = time.perf_counter()
        built = subprocess.run(["make", "-s", f"CXX={args.compiler}"], cwd=export, capture_output=True, text=True)
        if built.returncode:
            raise SystemExit(built.stderr[-3000:])
        print(f"    built the test bench with {args.compiler} in {time.perf_counter() - started:.1f} s", flush=True)
        layers = subprocess.run(["./hls_testbench", "layers"], cwd=export, capture_output=True, text=True)
        print("    " + (layers.stdout.strip() or layers.stderr.strip()), flush=True)
        graph = hardware_files.read(export, "bin")
        result = simulate(recipe, folder, export / "hls_testbench", graph, args.images)
        verify = json.loads((folder / "verify" / "metrics.json").read_text())["deployed"]
        metrics = json.loads((export / "metrics.json").read_text())
        row = {"config": name, **result, "verify_map50": verify["map50"], "layers": layers.stdout.strip(),
               "layers_ok": layers.returncode == 0, "fps": metrics["cost"]["total"]["fps"],
               "size": int(graph.tensors["image"].shape[1]), "vectors": metrics["layer_vectors"]["summary"],
               "cases": metrics["layer_vectors"]["cases"], "estimate": metrics["hls_resources"]}
        if args.images is None:
            assert row["map50"] == row["verify_map50"], (row["map50"], row["verify_map50"])
        rows.append(row)
    print(f"\n{'config':15s} {'images':>6s} {'head words':>11s} {'mismatch':>8s} {'C-sim mAP':>9s} {'verify':>7s} "
          f"{'s/image':>8s} {'FPS@clock':>9s}  layer vectors")
    for r in rows:
        v = r["vectors"]
        print(f"{r['config']:15s} {r['images']:6d} {r['compared']:11,d} {r['mismatches']:8d} {r['map50']:9.4f} "
              f"{r['verify_map50']:7.4f} {r['seconds_per_image']:8.3f} {r['fps']:9.2f}  {r['cases']} cases, "
              f"{v['readings_caught']} readings caught, {v['readings_equivalent']} equivalent, {v['readings_left']} "
              f"left ({v['readings_reproducing']} reproducing), weight words {v['weight_words_caught']:,}/"
              f"{v['weight_words']:,}, layers {'pass' if r['layers_ok'] else 'FAIL'}")
    print(f"  at {rows[0]['size']} pixels; seed 001 measured {PAPER_FPS['yolov3-tiny']} FPS (YOLOv3-tiny) and "
          f"{PAPER_FPS['tydet']} FPS (TYDET) at 150 MHz on its XC7Z020")
    for r in rows:
        for line in hls_source.resource_lines(r["estimate"]):
            print(f"  {r['config']}: {line.strip()}")


if __name__ == "__main__":
    main()
