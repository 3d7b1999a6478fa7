"""Deployed (bit-true) accuracy of the MLP core against its word lengths.

    python benchmarks/mlp_word_lengths.py [--out exports/chaincode-mlp] [--data DIR]

Needs a trained run folder (`toolchain run recipes/chaincode-mlp.yaml` makes one). Each row
re-quantizes the trained network with one word length changed from the paper's (ROM1 12,
ROM2 8, ROM3 8 bits with an 8-bit address) and runs the integer graph on the test split;
the graph the engine runs here is the one export writes and verify reads back (the tests
check that round trip is bit-identical). `--data DIR` scores an image folder instead (all of
it), e.g. the differently rendered scenes of benchmarks/chaincode_accuracy.py. The last lines
name the narrowest width of each memory whose loss stays under one point alone, and then a
set that keeps it under one point together (from those, the memory whose widening by one
step gains the most is widened until the loss is under a point).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from types import SimpleNamespace

from toolchain import recipe as recipes
from toolchain.fixedpoint import engine
from toolchain.hw import mlp_core
from toolchain.pipelines import SCHEMAS
from toolchain.pipelines.chaincode import encoded_folder, encoded_split, float_classes, load_model

SWEEPS = {
    "rom1_bits": [16, 12, 10, 8, 6, 5, 4, 3],
    "rom2_bits": [12, 8, 6, 5, 4, 3],
    "lut_bits": [10, 8, 6, 5, 4, 3],
    "lut_address_bits": [10, 8, 7, 6, 5, 4, 3],
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default="recipes/chaincode-mlp.yaml")
    parser.add_argument("--out", type=Path, default=Path("exports/chaincode-mlp"))
    parser.add_argument("--data", type=Path, default=None, help="score this image folder instead of the test split")
    args = parser.parse_args()
    recipe = recipes.load(args.recipe, [], SCHEMAS)
    model, saved = load_model(args.out, recipe)
    calibration = encoded_split(recipe, args.out, saved["classes"], "train")
    test = (encoded_folder(recipe, args.data, saved["classes"]) if args.data
            else encoded_split(recipe, args.out, saved["classes"], "test"))
    codes, labels = test.codes[test.found], test.labels[test.found]
    total = len(test.paths)                  # misses count as errors, as in verify
    floating = float_classes(model, codes)
    float_accuracy = (floating == labels).sum() / total
    paper = {k: recipe.hardware[k] for k in recipe.hardware}

    def deployed(**changes) -> tuple[float, float]:
        hardware = SimpleNamespace(**{**paper, **changes})
        graph = mlp_core.build_graph(model, calibration.codes[calibration.found], hardware, recipe.quantize,
                                     saved["classes"])
        answer = engine.run(graph, {"codes": codes}, keep=["class"]).words("class")
        return (answer == labels).sum() / total, float((answer == floating).mean())

    print(f"float accuracy {float_accuracy:.4f} on {total} images of {args.data or 'the test split'}; paper widths: "
          + ", ".join(f"{k}={paper[k]}" for k in SWEEPS))
    print(f"{'memory':18s} {'bits':>4s} {'deployed':>9s} {'loss (points)':>14s} {'agreement':>10s}")
    narrowest = {}
    for key, widths in SWEEPS.items():
        holding = True                       # every wider width so far stayed under 1 point
        for bits in widths:
            accuracy, agreement = deployed(**{key: bits})
            loss = 100 * (float_accuracy - accuracy)
            print(f"{key:18s} {bits:4d} {accuracy:9.4f} {loss:14.2f} {agreement:10.4f}")
            holding = holding and loss < 1.0
            if holding:
                narrowest[key] = bits
    print("narrowest widths that keep the loss under 1 point (one at a time, the others at the paper's):")
    for key, bits in narrowest.items():
        print(f"  {key}: {bits} bits")
    together = dict(narrowest)
    accuracy = deployed(**together)[0]
    print(f"all of them at once: deployed {accuracy:.4f}, loss {100 * (float_accuracy - accuracy):.2f} points")
    while 100 * (float_accuracy - accuracy) >= 1.0:
        wider = {key: SWEEPS[key][SWEEPS[key].index(bits) - 1] for key, bits in together.items()
                 if SWEEPS[key].index(bits) > 0}
        if not wider:
            break
        tried = {key: deployed(**{**together, key: bits})[0] for key, bits in wider.items()}
        best = max(tried, key=tried.get)
        together[best], accuracy = wider[best], tried[best]
        print(f"  widen {best} to {wider[best]}: deployed {accuracy:.4f}, "
              f"loss {100 * (float_accuracy - accuracy):.2f} points")
    print("together under 1 point: " + ", ".join(f"{k}={v}" for k, v in together.items()))


if __name__ == "__main__":
    main()
