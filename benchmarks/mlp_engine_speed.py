"""Speed of the bit-true engine on the MLP core, beside float PyTorch on the same samples.

    python benchmarks/mlp_engine_speed.py [--out exports/chaincode-mlp] [--samples 4000000]

Uses the quantized graph of a run folder when there is one (toolchain run
recipes/chaincode-mlp.yaml makes it), otherwise quantizes a freshly initialised 16-32-4
network. Samples are random 5-bit code vectors. Before timing, the engine's answers on the
first 20,000 samples are checked against the same graph run in int64 arithmetic, so the
figure is for bit-exact results. The engine keeps only the class codes (and the saturation
counts), as a classifying run needs; float PyTorch returns the argmax. Both engines use every
core torch is given.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from toolchain import recipe as recipes
from toolchain.fixedpoint import engine, exact
from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.hw import mlp_core
from toolchain.models.mlp import MLP, build
from toolchain.pipelines import SCHEMAS
from toolchain.pipelines.chaincode import architecture, load_model

RECIPE = "recipes/chaincode-mlp.yaml"


def load(out: Path) -> tuple[IntegerGraph, MLP, str]:
    recipe = recipes.load(RECIPE, [], SCHEMAS)
    if (out / "quantize" / "graph.json").exists():
        return IntegerGraph.load(out / "quantize"), load_model(out, recipe)[0], str(out)
    model = build(architecture(recipe), recipe.model.init, 0)
    codes = np.random.default_rng(0).integers(0, 32, (5000, 16))
    return mlp_core.build_graph(model, codes, recipe.hardware, recipe.quantize, list(recipe.data.classes)), \
        model.eval(), "a fresh 16-32-4 network"


def int64_reference(graph: IntegerGraph, codes: np.ndarray) -> np.ndarray:
    """The same graph with every op computing in int64, no float kernels."""
    keep = exact.exact_dtype
    exact.exact_dtype = lambda bound: torch.int64
    try:
        return engine.run(graph, {"codes": codes}).words("class")
    finally:
        exact.exact_dtype = keep


def best_of(repeats: int, fn) -> float:
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        fn()
        times.append(time.perf_counter() - started)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("exports/chaincode-mlp"))
    parser.add_argument("--samples", type=int, default=4_000_000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    graph, model, source = load(args.out)
    codes = np.random.default_rng(1).integers(0, 32, (args.samples, graph.tensors["codes"].shape[0]))
    fast = engine.run(graph, {"codes": codes[:20000]}).words("class")
    assert np.array_equal(fast, int64_reference(graph, codes[:20000])), "engine is not bit-exact"

    engine_s = best_of(args.repeats, lambda: engine.run(graph, {"codes": codes}, keep=["class"]))
    as_float = torch.from_numpy(codes).float()

    def float_forward():
        with torch.no_grad():
            for start in range(0, len(as_float), 1 << 15):
                model(as_float[start:start + (1 << 15)]).argmax(1)

    float_s = best_of(args.repeats, float_forward)
    print(f"graph: {source}; {args.samples:,} samples; torch threads {torch.get_num_threads()}")
    print(f"bit-true engine : {args.samples / engine_s / 1e6:6.2f} M samples/s  ({engine_s:.3f} s)")
    print(f"float PyTorch   : {args.samples / float_s / 1e6:6.2f} M samples/s  ({float_s:.3f} s)")
    print(f"engine / float  : {float_s / engine_s:.2f}")


if __name__ == "__main__":
    main()
