"""The detector in dynamic fixed point: deployed mAP, bit-exactness, word lengths, engine speed.

    python benchmarks/detector_fixed_point.py --recipe recipes/tydet-cpu.yaml --out exports/tydet-cpu \\
        [--data DIR] [--sweep] [--reference-images 30] [--literal-images 1] [--only speed]

Needs a run folder that `toolchain run` of the recipe has taken through export (it reads
quantize/ and export/). It prints, on the test split (and on --data DIR, a YOLO folder such
as the 300 shifted scenes of benchmarks/tydet_cpu.py):
- float and deployed (8-bit, the recipe's formats) mAP@0.5 and mAP@[.5:.95], and the drop;
- mismatching head words between the graph in memory (quantize/), the graph rebuilt from
  the exported weights.bin and from the C header, over every test image; against the
  engine's int64 path (per-tap integer products in int64, no float kernels) on the first
  --reference-images images; and against the slow literal reference the tests use
  (`engine.run_reference`, the ops' own literal references: nested Python loops over every output word, Python ints) on
  the first --literal-images images (about a minute each);
- the time of the bit-true engine over float32 PyTorch on the same images (one run each,
  same threads) and the wall time of `toolchain verify`;
- with --sweep, deployed mAP@0.5 against the word length 4..16 of the weights alone
  (activations 16), of the activations alone (weights 16), and of both; accumulators are
  2 bits + 16 wide and biases max(16, 2 bits), so that they never limit the row. The table
  is printed and drawn into <out>/benchmarks/word_lengths.png.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

from toolchain import recipe as recipes
from toolchain.artifacts import write_with
from toolchain.cli import main as toolchain
from toolchain.evaluation.detector import predict_images, truths_in_pixels
from toolchain.export import hardware_files
from toolchain.fixedpoint import engine, exact
from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.hw import darknet_accelerator
from toolchain.metrics.detection import evaluate
from toolchain.pipelines import SCHEMAS
from toolchain.pipelines.detector_deployment import calibration_words, deployed_detections, quantized_graph
from toolchain.pipelines.detector_folder import evaluation_set, images_of, load_model

SWEEP_BITS = (4, 5, 6, 7, 8, 10, 12, 16)
TESTS = Path(__file__).resolve().parents[1] / "tests"


def heads(graph: IntegerGraph, images, indices) -> list[np.ndarray]:
    words = darknet_accelerator.image_words(images, indices)
    result = engine.run(graph, {"image": words}, keep=graph.outputs)
    return [result.words(name) for name in graph.outputs]


def mismatches(a: IntegerGraph, b: IntegerGraph, images, indices, step: int = 8) -> int:
    count = 0
    for start in range(0, len(indices), step):
        chunk = indices[start:start + step]
        count += sum(int((x != y).sum()) for x, y in zip(heads(a, images, chunk), heads(b, images, chunk)))
    return count


def int64_mismatches(graph: IntegerGraph, images, indices) -> int:
    saved = exact.EXACT_FLOAT32, exact.EXACT_FLOAT64
    try:
        fast = [heads(graph, images, [i]) for i in indices]
        exact.EXACT_FLOAT32 = exact.EXACT_FLOAT64 = 0        # every kernel takes its int64 path
        slow = [heads(graph, images, [i]) for i in indices]
    finally:
        exact.EXACT_FLOAT32, exact.EXACT_FLOAT64 = saved
    return sum(int((x != y).sum()) for f, s in zip(fast, slow) for x, y in zip(f, s))


def literal_mismatches(graph: IntegerGraph, images, indices) -> int:
    sys.path.insert(0, str(TESTS))
    
    count = 0
    for i in indices:
        words = darknet_accelerator.image_words(images, [i])
        expected, _ = engine.run_reference(graph, {"image": words})
        count += sum(int((np.asarray(expected[name]) != got).sum())
                     for name, got in zip(graph.outputs, heads(graph, images, [i])))
    return count


def map_of(graph: IntegerGraph, images, recipe, names) -> tuple[float, float]:
    found, _ = deployed_detections(graph, images, recipe.eval.conf, recipe.eval.nms_iou)
    report = evaluate(found, truths_in_pixels(images), len(names), names, recipe.eval.threshold)
    return report["map50"], report["map50_95"]


def speed(model, graph: IntegerGraph, images) -> tuple[float, float]:
    """One timed run of each over all images, after one warm-up batch of each. Both get their
    inputs ready beforehand (the engine the image bytes, PyTorch the float tensors), so only
    the arithmetic is timed; both take the same batches (the engine's chunk)."""
    step = engine.chunk_size(graph)
    batches = [range(start, min(start + step, len(images))) for start in range(0, len(images), step)]
    words = [darknet_accelerator.image_words(images, batch) for batch in batches]
    tensors = [images.batch(batch)[0] for batch in batches]
    engine.run(graph, {"image": words[0][:4]}, keep=graph.outputs)
    with torch.inference_mode():
        model(tensors[0][:4])
    started = time.perf_counter()
    for chunk in words:
        engine.run(graph, {"image": chunk}, keep=graph.outputs)
    bit_true = time.perf_counter() - started
    started = time.perf_counter()
    with torch.inference_mode():
        for batch in tensors:
            model(batch)
    return bit_true, time.perf_counter() - started


def sweep(recipe_path: str, out: Path, model, names, images, calibration, recipe) -> dict:
    rows = {}
    for bits in SWEEP_BITS:
        wide = {"accumulator_bits": min(62, 2 * 16 + 16), "bias_bits": 32}
        settings = {"weights": {"weight_bits": bits, "activation_bits": 16, **wide},
                    "activations": {"weight_bits": 16, "activation_bits": bits, **wide},
                    "both": {"weight_bits": bits, "activation_bits": bits,
                             "accumulator_bits": min(62, 2 * bits + 16), "bias_bits": max(16, 2 * bits)}}
        row = {}
        for what, keys in settings.items():
            overrides = [f"quantize.default.{k}={v}" for k, v in keys.items()]
            q = recipes.load(recipe_path, overrides, SCHEMAS).quantize
            graph, _ = quantized_graph(model, names, calibration, q)
            row[what] = map_of(graph, images, recipe, names)[0]
        rows[bits] = row
        print(f"  {bits:2d} bits: weights {row['weights']:.4f}  activations {row['activations']:.4f}  "
              f"both {row['both']:.4f}", flush=True)
    return rows


def plot(rows: dict, float_map: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    bits = sorted(rows)
    for what in ("weights", "activations", "both"):
        ax.plot(bits, [rows[b][what] for b in bits], marker="o", label=f"{what} at this width")
    ax.axhline(float_map, color="black", linewidth=1, linestyle="--", label="float")
    ax.set_xlabel("word length, bits")
    ax.set_ylabel("deployed test mAP@0.5")
    ax.legend()
    fig.tight_layout()
    write_with(path, lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default="recipes/tydet-cpu.yaml")
    parser.add_argument("--out", type=Path, default=Path("exports/tydet-cpu"))
    parser.add_argument("--data", type=Path, default=None, help="also a YOLO folder (e.g. the shifted scenes)")
    parser.add_argument("--sweep", action="store_true", help="the word-length sweep 4..16 bits")
    parser.add_argument("--reference-images", type=int, default=30)
    parser.add_argument("--literal-images", type=int, default=1)
    parser.add_argument("--only", choices=("speed",), help="only the engine's time over float's (on a quiet machine)")
    args = parser.parse_args()
    recipe = recipes.load(args.recipe, [], SCHEMAS)
    if not (args.out / "export" / "manifest.json").exists():
        raise SystemExit(f"{args.out}: no export here; run `toolchain run {args.recipe} --out {args.out}` first")
    model, names = load_model(recipe, args.out)
    samples, _, _, _ = evaluation_set(recipe, args.out, names, None)
    images = images_of(recipe, samples, model)
    in_memory = IntegerGraph.load(args.out / "quantize")
    from_bin = hardware_files.read(args.out / "export", "bin")
    from_c = hardware_files.read(args.out / "export", "c")
    every = list(range(len(images)))
    if args.only == "speed":
        bit_true, float_time = speed(model, in_memory, images)
        print(f"engine {bit_true:.1f} s, float32 PyTorch {float_time:.1f} s on {len(images)} images: "
              f"{bit_true / float_time:.2f}x ({torch.get_num_threads()} threads)")
        return

    started = time.perf_counter()
    assert toolchain(["verify", args.recipe, "--out", str(args.out)]) in (0, 1)
    verify_seconds = time.perf_counter() - started
    floating = evaluate(predict_images(model, images, conf=recipe.eval.conf, nms_iou=recipe.eval.nms_iou),
                        truths_in_pixels(images), len(names), names, recipe.eval.threshold)
    deployed = map_of(from_bin, images, recipe, names)
    print(f"test split ({len(images)} images): float mAP@0.5 {floating['map50']:.4f}, mAP@[.5:.95] "
          f"{floating['map50_95']:.4f}; deployed {deployed[0]:.4f}, {deployed[1]:.4f}; drop "
          f"{floating['map50'] - deployed[0]:+.4f}, {floating['map50_95'] - deployed[1]:+.4f}")
    if args.data:
        other, _, _, what = evaluation_set(recipe, args.out, names, args.data)
        other_images = images_of(recipe, other, model)
        f = evaluate(predict_images(model, other_images, conf=recipe.eval.conf, nms_iou=recipe.eval.nms_iou),
                     truths_in_pixels(other_images), len(names), names, recipe.eval.threshold)
        d = map_of(from_bin, other_images, recipe, names)
        print(f"{what} ({len(other)} images): float mAP@0.5 {f['map50']:.4f}, mAP@[.5:.95] {f['map50_95']:.4f}; "
              f"deployed {d[0]:.4f}, {d[1]:.4f}; drop {f['map50'] - d[0]:+.4f}, {f['map50_95'] - d[1]:+.4f}")
    words = sum(int(np.prod(in_memory.tensors[n].shape)) for n in in_memory.outputs) * len(images)
    print(f"head words of {len(images)} test images ({words:,}): in memory vs weights.bin "
          f"{mismatches(in_memory, from_bin, images, every)} mismatches, vs the C header "
          f"{mismatches(in_memory, from_c, images, every)}; engine vs its int64 path on "
          f"{min(args.reference_images, len(images))} images: "
          f"{int64_mismatches(in_memory, images, every[:args.reference_images])}", flush=True)
    if args.literal_images:
        started = time.perf_counter()
        count = literal_mismatches(in_memory, images, every[:args.literal_images])
        print(f"engine vs the literal reference on {args.literal_images} images: {count} mismatches "
              f"({time.perf_counter() - started:.0f} s)", flush=True)
    bit_true, float_time = speed(model, in_memory, images)
    print(f"engine {bit_true:.1f} s, float32 PyTorch {float_time:.1f} s on {len(images)} images: "
          f"{bit_true / float_time:.2f}x; toolchain verify {verify_seconds:.1f} s ({torch.get_num_threads()} threads)")
    if args.sweep:
        calibration = calibration_words(recipe, args.out, model)
        print("deployed test mAP@0.5 against the word length:")
        rows = sweep(args.recipe, args.out, model, names, images, calibration, recipe)
        plot(rows, floating["map50"], args.out / "benchmarks" / "word_lengths.png")
        print(f"plot: {args.out / 'benchmarks' / 'word_lengths.png'}")


if __name__ == "__main__":
    main()
