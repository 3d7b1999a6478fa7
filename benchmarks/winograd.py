"""Winograd F(2x2, 3x3) against direct convolution on a trained detector, word for word.

    python benchmarks/winograd.py --recipe recipes/tydet-cpu.yaml --out exports/tydet-cpu

Needs a run folder that `toolchain run` has taken through quantize. It quantizes the model
twice with the recipe's formats, once with every conv direct and once with
`quantize.default.conv=winograd` (3x3 stride-1 layers in F(2x2, 3x3)), runs both over the
whole test split and prints, per conv layer, its form, the Winograd word lengths, the
mismatching accumulator words (the conv's output before its activation) and the
multiplications per image of each form; then the totals and the engine time of the
Winograd graph over the direct one on the same images (one run each).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path


from toolchain import recipe as recipes
from toolchain.fixedpoint import engine
from toolchain.hw import accelerator_cost, darknet_accelerator
from toolchain.pipelines import SCHEMAS
from toolchain.pipelines.detector_deployment import calibration_words, quantized_graph
from toolchain.pipelines.detector_folder import evaluation_set, images_of, load_model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default="recipes/tydet-cpu.yaml")
    parser.add_argument("--out", type=Path, default=Path("exports/tydet-cpu"))
    args = parser.parse_args()
    recipe = recipes.load(args.recipe, [], SCHEMAS)
    model, names = load_model(recipe, args.out)
    calibration = calibration_words(recipe, args.out, model)
    direct, _ = quantized_graph(model, names, calibration, recipe.quantize)
    q = recipes.load(args.recipe, ["quantize.default.conv=winograd"], SCHEMAS).quantize
    fast, _ = quantized_graph(model, names, calibration, q)
    samples, _, _, _ = evaluation_set(recipe, args.out, names, None)
    images = images_of(recipe, samples, model)
    convs = [op for op in fast.ops if op.kind == "conv2d"]
    keep = [op.output for op in convs]
    step = engine.chunk_size(fast)
    chunks = [darknet_accelerator.image_words(images, range(s, min(s + step, len(images))))
              for s in range(0, len(images), step)]
    mismatches = dict.fromkeys(keep, 0)
    words = dict.fromkeys(keep, 0)
    for chunk in chunks:
        a = engine.run(direct, {"image": chunk}, keep=keep)
        b = engine.run(fast, {"image": chunk}, keep=keep)
        for name in keep:
            mismatches[name] += int((a.words(name) != b.words(name)).sum())
            words[name] += a.words(name).size
    started = time.perf_counter()
    for chunk in chunks:
        engine.run(direct, {"image": chunk}, keep=direct.outputs)
    direct_time = time.perf_counter() - started
    started = time.perf_counter()
    for chunk in chunks:
        engine.run(fast, {"image": chunk}, keep=fast.outputs)
    fast_time = time.perf_counter() - started

    print(f"{args.recipe}: {len(images)} test images")
    print(f"{'layer':>12} {'form':>9} {'U V M bits':>11} {'words':>12} {'mismatches':>10} {'direct mult':>12} "
          f"{'winograd':>12} {'saving':>7}")
    # the multiplications per image of each form, as the export's cost table counts them
    costs = {row["op"]: row for row in accelerator_cost.layer_costs(fast, tuple(recipe.export.tiles),
                                                                    recipe.export.bytes_per_cycle)}
    total = {"direct": 0, "deployed": 0}
    for op in convs:
        form = op.attrs.get("algorithm", "direct")
        bits = " ".join(str(op.attrs[k]) for k in ("u_bits", "v_bits", "m_bits")) if form == "winograd" else "-"
        d, f = costs[op.name]["direct_multiplications"], costs[op.name]["multiplications"]
        total["direct"] += d
        total["deployed"] += f
        print(f"{op.name:>12} {form:>9} {bits:>11} {words[op.output]:>12,} {mismatches[op.output]:>10} {d:>12,} "
              f"{f:>12,} {d / f:>6.2f}x")
    print(f"mismatching accumulator words over all layers: {sum(mismatches.values())} of {sum(words.values()):,}")
    print(f"multiplications per image: direct {total['direct']:,}, with Winograd {total['deployed']:,} "
          f"({total['direct'] / total['deployed']:.2f}x fewer; 36 / 16 = 2.25x on the 3x3 stride-1 layers' interiors)")
    print(f"engine: Winograd graph {fast_time:.1f} s, direct {direct_time:.1f} s: {fast_time / direct_time:.2f}x")


if __name__ == "__main__":
    main()
